//! `torus experiment`: excite one axis and log its response.

use std::path::PathBuf;

use anyhow::bail;
use clap::{Args, ValueEnum};
use torus::config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};

use super::{print_json, print_written, runtime};

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus experiment --axis ascension --loop velocity --sim --levels 50k,100k,250k,350k --out asc.csv\n  \
    torus experiment --axis declination --loop velocity --sim --input prbs --levels 200k --hold 20 --out prbs.csv\n  \
    torus experiment --axis ascension --loop position --sim --levels 10,30,-20 --hold 30 --out pos.csv\n\n\
    On the mount (--can can0) stop that axis' controller node first for velocity experiments: \
    this tool then commands the drive itself. Ctrl-C stops the axis and keeps what was recorded.")]
pub(crate) struct ExperimentCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum, default_value = "velocity")]
    lp: LoopKind,
    /// The simulated plant in this process (the default).
    #[arg(long)]
    sim: bool,
    /// Run the stack's nodes on this SocketCAN interface.
    #[arg(long, value_name = "IFACE", conflicts_with = "sim")]
    can: Option<String>,
    #[arg(long, value_enum, default_value = "steps")]
    input: InputArg,
    /// Step levels: Hz (velocity; `k` suffix = ×1000) or deg (position); PRBS uses the first.
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        default_value = "50k,100k,150k,200k,250k,300k,350k"
    )]
    levels: Vec<String>,
    /// Seconds each level is held (PRBS: per level given).
    #[arg(long, default_value_t = 2.0)]
    hold: f64,
    /// Seconds at rest between levels.
    #[arg(long, default_value_t = 1.0)]
    rest: f64,
    #[arg(long, value_name = "FILE.csv")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum InputArg {
    Steps,
    Prbs,
}

pub(crate) fn parse_level(s: &str) -> anyhow::Result<f64> {
    let t = s.trim();
    let (body, scale) = match t.strip_suffix('k') {
        Some(b) => (b, 1000.0),
        None => (t, 1.0),
    };
    let v: f64 = body
        .parse()
        .map_err(|_| anyhow::anyhow!("level {s:?} is not a number (e.g. 250k or 250000)"))?;
    if !v.is_finite() {
        bail!("level {s:?} is not finite");
    }
    Ok(v * scale)
}

pub(crate) fn experiment(cfg: &TorusConfig, a: ExperimentCliArgs) -> anyhow::Result<()> {
    let levels = a
        .levels
        .iter()
        .map(|l| parse_level(l))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let args = torus::stack::ExperimentArgs {
        axis: a.axis,
        lp: a.lp,
        levels,
        prbs: matches!(a.input, InputArg::Prbs),
        hold_s: a.hold,
        rest_s: a.rest,
        out: a.out.clone(),
        iface: a.can.clone(),
    };
    let rt = runtime()?;
    let out = rt.block_on(torus::stack::run_experiment(cfg, args))?;
    if a.json {
        return print_json(&out);
    }
    print_written(&out);
    Ok(())
}
