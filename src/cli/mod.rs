//! The `torus` commands, one file each (its arguments beside its handler), and what they share.

use std::path::Path;

use anyhow::{Context, bail};
use clap::Args;
use torus_control::design::Discretisation;

pub(crate) mod alpaca;
pub(crate) mod bench;
pub(crate) mod can;
pub(crate) mod certs;
pub(crate) mod client;
pub(crate) mod design;
pub(crate) mod experiment;
pub(crate) mod fuzz;
pub(crate) mod gateway;
pub(crate) mod hw;
pub(crate) mod identify;
pub(crate) mod indi;
pub(crate) mod kinematics;
pub(crate) mod login;
pub(crate) mod lx200;
pub(crate) mod model;
pub(crate) mod node;
pub(crate) mod paper;
pub(crate) mod plot;
pub(crate) mod pointing;
pub(crate) mod pointing_model;
pub(crate) mod poles;
pub(crate) mod record;
pub(crate) mod replay;
pub(crate) mod router;
pub(crate) mod rt;
pub(crate) mod sim;
pub(crate) mod simulate;
pub(crate) mod step;
pub(crate) mod web;
pub(crate) mod workspace;

/// One worker thread: the nodes' tasks interleave as on a single core, and Zenoh (the bridge)
/// refuses tokio's current-thread scheduler.
pub(crate) fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    multi_thread_runtime(Some(1))
}

/// A worker per core, for commands that are only Zenoh clients or a router.
pub(crate) fn network_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    multi_thread_runtime(None)
}

fn multi_thread_runtime(workers: Option<usize>) -> anyhow::Result<tokio::runtime::Runtime> {
    let mut b = tokio::runtime::Builder::new_multi_thread();
    if let Some(n) = workers {
        b.worker_threads(n);
    }
    b.enable_all().build().context("starting the async runtime")
}

/// A SocketCAN interface, with the command that brings it up if it is not.
pub(crate) fn open_bus(iface: &str) -> anyhow::Result<torus_nodes::bus::SocketCanBus> {
    torus_nodes::bus::SocketCanBus::open(iface).with_context(|| {
        format!("is `{iface}` up? (`ip link show {iface}`; for tests: `ip link add {iface} type vcan && ip link set up {iface}`)")
    })
}

pub(crate) fn print_json(v: &impl serde::Serialize) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

pub(crate) fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// Settings shared by every command that runs a loop.
#[derive(Args, Clone, Copy)]
pub(crate) struct LoopTiming {
    /// Control period in s [default: control.period_s]. 0.001 emulates the paper's
    /// continuous-time simulation with the same gains.
    #[arg(long, value_name = "S")]
    period: Option<f64>,
    /// How continuous gains become discrete [default: control.discretisation].
    #[arg(long, value_enum)]
    discretisation: Option<Discretisation>,
}

pub(crate) fn apply_timing(
    b: &mut torus_control::build::LoopBuild,
    t: LoopTiming,
) -> anyhow::Result<()> {
    if let Some(p) = t.period {
        if !(p.is_finite() && p > 0.0 && p <= 1.0) {
            bail!("--period must be between 0 and 1 s, got {p}");
        }
        b.period_s = p;
    }
    if let Some(d) = t.discretisation {
        b.discretisation = d;
    }
    Ok(())
}
