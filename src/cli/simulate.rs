//! `torus simulate`: one loop on the simulated axis.

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;
use torus::report::{self, Overrides};
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::scenario::TestKind;

use super::{LoopTiming, apply_timing, print_json, write_file};

#[derive(Args)]
pub(crate) struct SimulateArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum)]
    lp: LoopKind,
    #[arg(long, value_enum, default_value = "pid")]
    controller: ControllerKind,
    #[arg(long, value_enum, default_value = "tracking")]
    test: TestKind,
    /// Step size (deg/s or deg), or ramp rate for sidereal [default: Table 1 / sidereal rate].
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    reference: Option<f64>,
    /// Length of the run in s [default: from [scenario]].
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Simulate an ideal drive with no 350 kHz limit (and no controller clamp).
    #[arg(long)]
    no_saturation: bool,
    /// Quantise the encoder to whole counts (always on for sidereal).
    #[arg(long)]
    quantise: bool,
    /// The simulated axis: the paper's linear plant, or the twin (the paper's plant with
    /// `[simulation.mechanics]`: friction, backlash, periodic error, cable, wind, drive).
    #[arg(long, value_enum, default_value = "paper")]
    plant: torus_config::Plant,
    /// Leave out the position loop's `[axis.*.friction_compensation]` (dither, Coulomb
    /// feed-forward): the law alone.
    #[arg(long)]
    no_friction_compensation: bool,
    #[arg(long)]
    json: bool,
    /// Write the time series (t_s,reference,output,u_hz).
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Write an SVG figure.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    timing: LoopTiming,
}

pub(crate) fn simulate(cfg: &TorusConfig, a: &SimulateArgs) -> anyhow::Result<()> {
    let mut b = cfg.loop_build(a.axis, a.lp, a.controller);
    apply_timing(&mut b, a.timing)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration must be a positive number of seconds, got {d}");
    }
    if let Some(r) = a.reference
        && !r.is_finite()
    {
        bail!("--reference must be a finite number, got {r}");
    }
    let ov = Overrides {
        reference: a.reference,
        duration_s: a.duration,
        no_saturation: a.no_saturation,
        quantise: a.quantise,
        plant: a.plant,
        no_friction_compensation: a.no_friction_compensation,
    };
    let run = report::run(cfg, &b, a.test, ov)?;
    if let Some(p) = &a.csv {
        report::write_csv(p, &run)?;
    }
    if let Some(p) = &a.plot {
        write_file(p, &report::figure(&run))?;
    }
    if a.json {
        return print_json(&run.row);
    }
    print!("{}", report::table(std::slice::from_ref(&run.row)));
    let d = &run.row.design;
    println!(
        "design: {} — {}; discrete spectral radius {:.4}",
        d.method, d.note, d.spectral_radius
    );
    Ok(())
}
