//! Gateways: the standard protocols of observatory software, each a Zenoh client of the
//! bridge that translates onto the telescope service (`torus_bridge::MountLink`). They hold no
//! mount logic: the mount node decides, a gateway maps names, units and the protocol's rules.
//!
//! * [`alpaca`]: ASCOM Alpaca (ITelescopeV4, management API, discovery), for NINA, SharpCap,
//!   Voyager and `alpyca` scripts.

pub mod alpaca;
pub mod service;

pub use service::TelescopeService;
