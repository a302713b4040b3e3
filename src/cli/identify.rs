//! `torus identify`: a transfer function from experiment files.

use std::path::PathBuf;

use clap::Args;

use torus_config::TorusConfig;

use super::print_json;

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus identify run-250k.csv run-325k.csv --min-input 50000\n  \
    torus identify steps.csv --validate prbs.csv --json > model.json\n  \
    torus identify --friction dec-friction.csv\n\n\
    Files are CSV with a header (t_s,u_hz,position_deg,velocity_deg_s) and `#` comments, as \
    `torus experiment` writes them. A `# velocity: count-difference` comment (written by the \
    stack) makes the fit model the velocity as the encoder node measures it: a position \
    difference over one period.")]
pub(crate) struct IdentifyCliArgs {
    #[arg(required_unless_present = "friction", value_name = "FILE.csv")]
    files: Vec<PathBuf>,
    /// Friction, load and play from a `torus experiment --friction` file (with the axis'
    /// configured model), instead of a transfer function.
    #[arg(long, value_name = "FILE.csv", conflicts_with = "files")]
    friction: Option<PathBuf>,
    #[arg(long, default_value = "u_hz")]
    input: String,
    #[arg(long, default_value = "velocity_deg_s")]
    output: String,
    #[arg(long, default_value_t = 2)]
    poles: usize,
    #[arg(long, default_value_t = 0)]
    zeros: usize,
    /// Check the kept model on this file (fit, MSE, FPE).
    #[arg(long, value_name = "FILE.csv")]
    validate: Option<PathBuf>,
    /// Skip data sets whose peak input is below this (Hz); the paper used 50 kHz.
    #[arg(long, default_value_t = 0.0)]
    min_input: f64,
    /// Treat the output as a one-period average (a count-difference velocity) regardless of
    /// the file header, or `--average false` to force instantaneous samples.
    #[arg(long)]
    average: Option<bool>,
    /// The system's state at the first sample: `rest` (an experiment from standstill) or
    /// `estimate` (a recording that starts mid-motion) [default: as the file's
    /// `# initial_state:` line says; `torus record` writes `operating`, i.e. estimate].
    #[arg(long, value_enum)]
    initial: Option<torus_control::identify::InitialState>,
    #[arg(long)]
    json: bool,
}

pub(crate) fn identify(
    a: &IdentifyCliArgs,
    cfg: impl FnOnce() -> anyhow::Result<TorusConfig>,
) -> anyhow::Result<()> {
    if let Some(file) = &a.friction {
        return friction(file, &cfg()?, a.json);
    }
    let args = torus::sysid::IdentifyArgs {
        files: a.files.clone(),
        input: a.input.clone(),
        output: a.output.clone(),
        poles: a.poles,
        zeros: a.zeros,
        validate: a.validate.clone(),
        min_input_hz: a.min_input,
        average: a.average,
        initial: a.initial,
    };
    let out = torus::sysid::identify_files(&args)?;
    if a.json {
        return print_json(&out);
    }
    println!("kept {}: G(s) = {:?} / {:?}", out.kept, out.num, out.den);
    println!(
        "fit {:.2} %, FPE {:.4}, MSE {:.4}, {} samples, {}",
        out.fit_pct,
        out.fpe,
        out.mse,
        out.n_samples,
        match out.initial_state {
            torus_control::identify::InitialState::Estimate => {
                "initial state estimated (the file starts mid-motion)"
            }
            torus_control::identify::InitialState::Rest => "from rest",
        }
    );
    println!("\nranking (fit, FPE, MSE):");
    for r in &out.ranking {
        println!(
            "  {:<40} {:>7.2} % {:>10.4} {:>10.4}",
            r.file, r.fit_pct, r.fpe, r.mse
        );
    }
    for s in &out.skipped {
        println!("  skipped {}: {}", s.file, s.reason);
    }
    if let Some(v) = &out.validation {
        println!("validation on {}: fit {:.2} %", v.file, v.fit_pct);
    }
    if let Some(b) = &out.config_block {
        println!("\nfor config/torus.toml ([axis.<axis>.model]):\n{b}");
    }
    Ok(())
}

fn friction(file: &std::path::Path, cfg: &TorusConfig, json: bool) -> anyhow::Result<()> {
    let r = torus::friction::identify_file(file, cfg)?;
    if json {
        return print_json(&r);
    }
    let f = &r.identified;
    println!("{} axis, from {}:", r.axis, r.file);
    let rows = [
        ("breakaway", f.breakaway_hz, "Hz"),
        ("Coulomb (sliding)", f.coulomb_hz, "Hz"),
        ("viscous", f.viscous_hz_per_deg_s, "Hz per deg/s"),
        ("constant load", f.load_hz, "Hz"),
        ("backlash", f.backlash_arcsec, "arcsec"),
    ];
    for (what, e, unit) in rows {
        println!("  {what:<18} {:>10.1} ± {:<8.1} {unit}", e.value, e.sigma);
    }
    println!(
        "  {:<18} below {:.4} deg/s (not resolved: sliding is unstable there)",
        "Stribeck speed", f.stribeck_below_deg_s
    );
    println!(
        "  from {} ramps, {} slides (line residual {:.0} Hz RMS), {} reversals",
        f.ramps, f.slides, f.residual_hz, f.reversals
    );
    println!(
        "\nfor the configuration (the twin of this mount):\n{}",
        r.config_block
    );
    Ok(())
}
