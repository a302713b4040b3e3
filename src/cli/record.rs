//! `torus record`: record an axis of a running stack for identification.

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use torus::config::TorusConfig;
use torus_control::axis::Axis;

use super::{print_json, print_written, runtime};

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus record --axis declination --can can0 --out dec.csv                 # until Ctrl-C\n  \
    torus record --axis ascension --can can0 --trigger setpoint --cycles 300 --out step.csv\n\n\
    With --trigger setpoint the recorder says `armed` on stderr once it holds --pretrigger \
    cycles; the next setpoint to the axis (from `torus client setpoint`, the mount node, a script) starts \
    the --cycles count. The file's `# trigger:` line names the row the setpoint went by.")]
pub(crate) struct RecordCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    #[arg(long, value_name = "FILE.csv")]
    out: PathBuf,
    /// Also write every frame here, candump -L format.
    #[arg(long, value_name = "FILE.log")]
    raw: Option<PathBuf>,
    /// Stop after N SYNC cycles (after the trigger, with --trigger) [default: until Ctrl-C].
    #[arg(long, value_name = "N")]
    cycles: Option<u32>,
    /// `setpoint`: wait for the next setpoint to this axis' controller and record from there
    /// (with the --pretrigger cycles before it), like a data logger's trigger.
    #[arg(long, value_enum)]
    trigger: Option<RecordTriggerArg>,
    /// Cycles kept from before the trigger: the steady state the response starts from.
    #[arg(long, value_name = "N", default_value_t = 100, requires = "trigger")]
    pretrigger: usize,
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum RecordTriggerArg {
    Setpoint,
}

/// `torus record`.
pub(crate) fn run(cfg: &TorusConfig, a: RecordCliArgs) -> anyhow::Result<()> {
    let args = torus::stack::RecordArgs {
        axis: a.axis,
        iface: a.can.clone().unwrap_or_else(|| cfg.bus.interface.clone()),
        out: a.out.clone(),
        raw: a.raw.clone(),
        cycles: a.cycles,
        trigger: match a.trigger {
            None => torus_nodes::recorder::Trigger::Immediate,
            Some(RecordTriggerArg::Setpoint) => torus_nodes::recorder::Trigger::Setpoint {
                pretrigger: a.pretrigger,
            },
        },
    };
    let out = runtime()?.block_on(torus::stack::record(cfg, args))?;
    if a.json {
        return print_json(&out);
    }
    print_written(&out);
    Ok(())
}
