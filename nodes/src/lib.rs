//! The Torus mount's bus nodes, each written once against [`bus::CanBus`]:
//! [`encoder::EncoderNode`], [`driver::DriverNode`], [`controller::AxisControllerNode`],
//! [`sync::SyncNode`], and the simulated plant behind the encoder/driver hardware traits.
//! Every node is a plain loop over typed events (frames, timers) with its state machine in
//! one place; the `torus node <kind>` commands run one per process.

pub mod bus;
pub mod controller;
pub mod driver;
pub mod encoder;
pub mod hardware;
pub mod linux;
pub mod mount;
pub mod node;
pub mod plant;
pub mod sync;
pub mod system;
