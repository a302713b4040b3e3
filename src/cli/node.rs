//! `torus node`: one node of the stack in this process.

use std::path::PathBuf;

use clap::Args;
use torus::config::TorusConfig;
use torus_control::axis::Axis;

use super::runtime;

#[derive(Args)]
#[command(
    after_help = "A node runs until SIGINT/SIGTERM, then stops its motor (driver), prints a JSON \
report of what it counted and exits 0.\n\nExamples:\n  \
    torus node plant                                     # simulated telescope on bus.plant_link\n  \
    torus node driver --axis ascension --can can0\n  \
    torus node sync --can can0 --stepped                  # simulation only: SYNC as fast as the drives answer"
)]
pub(crate) struct NodeCliArgs {
    #[arg(value_enum)]
    kind: torus::stack::NodeKind,
    /// Axis of encoder, driver and controller nodes.
    #[arg(long, value_enum)]
    axis: Option<Axis>,
    /// Run this box's part ([boxes.NAME] in the config): its axis and hardware backend.
    #[arg(long = "box", value_name = "NAME")]
    box_name: Option<String>,
    /// CAN interface [default: bus.interface].
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// Stepped SYNC (simulation): no wall-clock supervision; the SYNC node waits for the drives.
    #[arg(long)]
    stepped: bool,
    /// SYNC node: stop after N cycles.
    #[arg(long, value_name = "N")]
    cycles: Option<u32>,
    /// Plant node: write the true trajectory (CSV) here on exit.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
}

/// `torus node KIND`.
pub(crate) fn run(cfg: &TorusConfig, a: NodeCliArgs) -> anyhow::Result<()> {
    let args = torus::stack::NodeArgs {
        kind: a.kind,
        axis: a.axis,
        box_name: a.box_name,
        iface: a.can.unwrap_or_else(|| cfg.bus.interface.clone()),
        stepped: a.stepped,
        cycles: a.cycles,
        record: a.record,
    };
    runtime()?.block_on(torus::stack::run_node(cfg, args))
}
