//! The Torus mount's bus nodes, each written once against [`bus::CanBus`]:
//! [`encoder::EncoderNode`], [`driver::DriverNode`], [`controller::AxisControllerNode`],
//! [`sync::SyncNode`], and the simulated plant behind the encoder/driver hardware traits.
//! Each node is a pure core — its state and its reactions to typed events (a frame, the
//! heartbeat timer, its own deadline, a hardware outcome), with an explicit clock and no I/O —
//! run by the one shell in [`runtime`], which owns the bus port, the timers, the hardware and
//! shutdown. The cores are tested by calling them; the `torus node <kind>` commands run one
//! node per process.

pub mod bus;
pub mod clock;
pub mod controller;
pub mod driver;
pub mod encoder;
pub mod exciter;
pub mod hardware;
pub mod linux;
pub mod mount;
pub mod node;
pub mod plan;
pub mod plant;
pub mod realtime;
pub mod recorder;
pub mod relay;
pub mod runtime;
pub mod sky;
pub mod sync;
pub mod system;
pub mod timer;
pub mod timing;
