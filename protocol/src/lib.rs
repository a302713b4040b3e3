//! Wire formats of the Torus mount, and nothing else: nodes, tools and clients share these
//! definitions and no other module lays out bytes.
//!
//! * [`can`]: the CAN frame catalogue (protocol version [`can::VERSION`]);
//! * [`nodes`]: the default node-id assignment the DBC documents;
//! * [`documents`]: the bridge's JSON documents under `config/`;
//! * [`dbc`]: `torus.dbc`, generated from the catalogue, for cantools/SavvyCAN/Wireshark;
//! * [`plant_link`]: the link between simulated hardware and the plant-simulator process.
//! * [`remote`]: Zenoh payloads between the bridge and remote clients;
//! * [`telescope`]: the telescope's vocabulary (commands, places, tracking rates) and its one
//!   mapping onto CAN frames.

pub mod can;
pub mod dbc;
pub mod documents;
pub mod nodes;
pub mod plant_link;
pub mod remote;
pub mod telescope;

pub use can::{Command, DecodeError, Message, RawFrame};
