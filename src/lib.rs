//! The `torus` command-line tool's library: configuration, reports and figures. The control
//! mathematics lives in `torus-control`; this crate does the I/O around it.

pub mod certs;
pub mod clients;
pub mod clock;
pub mod data;
pub mod friction;
pub mod fuzz;
pub mod hw;
pub mod live;
pub mod logging;
pub mod plot;
pub mod remote;
pub mod report;
pub mod sysid;
pub mod telescope;
