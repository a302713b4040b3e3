//! `torus workspace`: the effective working area.

use std::path::PathBuf;

use clap::Args;
use torus_config::TorusConfig;

#[derive(Args)]
#[command(after_help = "Example:\n  torus workspace --plot workspace.svg\n\n\
    Samples every pair of axis angles, classifies each pose (reachable on pier side east or \
    west, below the horizon limit, tube against the pier or a configured zone, outside the \
    axis range) and reports how much of the sky above the horizon the mount reaches. The \
    same checks refuse targets and setpoints in the running stack.")]
pub(crate) struct WorkspaceArgs {
    /// Grid step of the axis angles, deg.
    #[arg(long, default_value_t = 2.0)]
    step: f64,
    /// Write the figure (SVG): the sky by pier side, and the tube's front end as in the paper.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

/// `torus workspace`.
pub(crate) fn run(cfg: &TorusConfig, a: WorkspaceArgs) -> anyhow::Result<()> {
    torus::telescope::workspace(cfg, a.step, a.plot.as_deref(), a.json)
}
