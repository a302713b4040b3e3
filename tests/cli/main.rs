//! The `torus` binary as a user runs it: real processes, real files, JSON parsed back. One
//! module per subject; `common` starts the binary.

#[path = "../common/mod.rs"]
mod common;

mod arguments;
mod commissioning;
mod hw;
mod one_loop;
mod paper;
mod pointing;
