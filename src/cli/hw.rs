//! `torus hw`: commissioning a box (probe its devices, a guarded manual move).

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use torus_config::TorusConfig;
use torus_control::axis::Axis;

use super::{print_json, runtime};

#[derive(Args)]
pub(crate) struct HwArgs {
    #[command(subcommand)]
    command: HwCommand,
}

#[derive(Subcommand)]
pub(crate) enum HwCommand {
    /// Probe the box's PWM chip, GPIO lines and counter without moving anything.
    Check {
        #[arg(long = "box", value_name = "NAME")]
        box_name: String,
        #[arg(long)]
        json: bool,
    },
    /// Move the box's axis at a fixed frequency for a few seconds (commissioning). Refuses
    /// without --yes; honours the jog limit and the position limits; Ctrl-C stops it.
    Jog {
        /// The box to move [or give --axis: the box that drives it].
        #[arg(long = "box", value_name = "NAME", required_unless_present = "axis")]
        box_name: Option<String>,
        #[arg(long, value_enum, conflicts_with = "box_name")]
        axis: Option<Axis>,
        #[arg(long, allow_negative_numbers = true)]
        hz: f64,
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// The telescope is clear to move.
        #[arg(long)]
        yes: bool,
        #[arg(long)]
        json: bool,
    },
}

/// `torus hw check|jog`.
pub(crate) fn run(cfg: &TorusConfig, a: HwArgs) -> anyhow::Result<()> {
    match a.command {
        HwCommand::Check { box_name, json } => check(cfg, &box_name, json),
        HwCommand::Jog {
            box_name,
            axis,
            hz,
            seconds,
            yes,
            json,
        } => {
            let box_name = match (box_name, axis) {
                (Some(b), _) => b,
                (None, Some(axis)) => cfg
                    .boxes
                    .iter()
                    .find(|(_, b)| b.axis == axis)
                    .map(|(n, _)| n.clone())
                    .with_context(|| format!("no box in [boxes] drives the {axis} axis"))?,
                (None, None) => bail!("give --box NAME or --axis"),
            };
            let out = runtime()?.block_on(torus::hw::jog(cfg, &box_name, hz, seconds, yes))?;
            if json {
                return print_json(&out);
            }
            println!("moved {:.4}° ({})", out.moved_deg, out.stopped);
            Ok(())
        }
    }
}

fn check(cfg: &TorusConfig, box_name: &str, json: bool) -> anyhow::Result<()> {
    let out = torus::hw::check(cfg, box_name)?;
    if json {
        print_json(&out)?;
    } else {
        println!(
            "box {box_name} ({} axis, backend {}):",
            out.axis,
            out.backend.name()
        );
        for d in &out.devices {
            let (mark, text) = match (&d.found, &d.error) {
                (Some(found), _) if d.ok => ("ok  ", found.as_str()),
                (_, Some(error)) => ("FAIL", error.as_str()),
                _ => ("?   ", ""),
            };
            println!("  {mark} {:<8} {:<28} {text}", d.device, d.key);
        }
    }
    if !out.ok {
        bail!("box {box_name}: some devices are missing or unusable (see above)");
    }
    Ok(())
}
