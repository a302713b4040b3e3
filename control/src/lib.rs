//! Pure control mathematics for the Torus mount.
//!
//! Everything here is deterministic arithmetic: no I/O, no clocks, no async. Nodes, the CLI and
//! the tests drive it with explicit inputs and an explicit sample time, so the same code runs in
//! a 10 ms control node, in a faster-than-real-time simulation and in unit tests.
//!
//! Units used throughout: drive command `u` in Hz of PWM frequency (signed, sign = direction),
//! velocity in deg/s, position in deg, time in s.

pub mod astro;
pub mod axis;
pub mod build;
pub mod controller;
pub mod design;
pub mod encoder;
pub mod error;
pub mod friction;
pub mod friction_id;
pub mod identify;
pub mod kinematics;
pub mod lti;
pub mod mechanics;
pub mod metrics;
pub mod mount;
pub mod mpc;
pub mod noise;
pub mod paper;
pub mod pid;
pub mod place;
pub mod plant;
pub mod pointing;
pub mod poly;
pub mod rate;
pub mod scenario;
pub mod state_feedback;

pub use error::ControlError;
pub use nalgebra::Complex;
