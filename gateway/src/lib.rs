//! Gateways: the standard protocols of observatory software, each a Zenoh client of the
//! bridge that translates onto the telescope service (`torus_bridge::MountLink`). They hold no
//! mount logic: the mount node decides, a gateway maps names, units and the protocol's rules.
//!
//! * [`alpaca`]: ASCOM Alpaca (ITelescopeV4, management API, discovery), for NINA, SharpCap,
//!   Voyager and `alpyca` scripts.
//! * [`lx200`]: Meade's LX200 command set over TCP, for SkySafari, Stellarium, Cartes du Ciel
//!   and INDI's LX200 drivers.
//! * [`stellarium`]: Stellarium's own binary telescope protocol.
//! * [`indi`]: INDI's XML protocol, for KStars/Ekos and PHD2.
//! * [`web`]: the live dashboard for browsers: shows the mount and, for a signed-in operator, commands it.
//!
//! [`mount_client`] is what they share: a fresh status, commands with the mount's refusals,
//! settings, the mount's clock and the client's epoch; [`serving`] what the HTTP ones share
//! (the port, HTTPS, users); [`civil_time`] the date and time texts.

pub mod alpaca;
pub mod civil_time;
mod http;
pub mod indi;
pub mod lx200;
pub mod mount_client;
pub mod service;
pub mod serving;
pub mod stellarium;
pub mod tcp;
#[cfg(test)]
pub(crate) mod testing;
pub mod web;

pub use service::TelescopeService;
