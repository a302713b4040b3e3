//! `torus design`: PID or state-feedback gains by pole placement.

use std::path::PathBuf;

use clap::Args;
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::ControllerKind;

use super::print_json;

#[derive(Args)]
#[command(
    after_help = "Pole rule: dominant pair with σ = 4/tss and ζ from %OS, further real poles at 10σ \
(velocity: 3 poles; position SF: 4; position PID is the paper's PI, which places the dominant pair).\n\n\
Examples:\n  \
    torus design --axis declination --loop velocity --controller pid --tss 0.5 --overshoot 10\n  \
    torus design --axis ascension --loop velocity --controller sf --tss 0.2 --overshoot 5 --zeta 0.7\n  \
    torus design --axis declination --loop velocity --controller pid --zeta 0.59 --wn 13.532   # the paper's own parameters\n  \
    torus design --axis ascension --loop velocity --controller pid --poles=-200,-20+20.4j,-20-20.4j"
)]
pub(crate) struct DesignCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum)]
    lp: LoopKind,
    #[arg(long, value_enum, default_value = "pid")]
    controller: ControllerKind,
    /// 2 % settling time, s [default: Table 1].
    #[arg(long, value_name = "S")]
    tss: Option<f64>,
    /// Overshoot, % [default: Table 1].
    #[arg(long, value_name = "PCT")]
    overshoot: Option<f64>,
    /// Damping to use instead of the one implied by --overshoot.
    #[arg(long)]
    zeta: Option<f64>,
    /// Natural frequency of the dominant pair (rad/s) instead of σ = 4/tss.
    #[arg(long)]
    wn: Option<f64>,
    /// Explicit closed-loop poles (rad/s), e.g. -200,-20+20.4j,-20-20.4j.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    poles: Vec<String>,
    /// Model: JSON from `torus identify --json`, or gain/a1/a0 TOML [default: config].
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub(crate) fn parse_pole(s: &str) -> anyhow::Result<torus_control::Complex<f64>> {
    let t = s.trim().replace(' ', "");
    let bad = || anyhow::anyhow!("{s:?} is not a pole (write -20 or -20+20.4j)");
    if let Some(body) = t.strip_suffix('j') {
        // Split at the last sign that is not the leading one.
        let cut = body
            .char_indices()
            .skip(1)
            .filter(|(_, c)| *c == '+' || *c == '-')
            .map(|(i, _)| i)
            .last()
            .ok_or_else(bad)?;
        let re: f64 = body[..cut].parse().map_err(|_| bad())?;
        let im: f64 = body[cut..].parse().map_err(|_| bad())?;
        Ok(torus_control::Complex::new(re, im))
    } else {
        Ok(torus_control::Complex::new(
            t.parse().map_err(|_| bad())?,
            0.0,
        ))
    }
}

pub(crate) fn design(cfg: &TorusConfig, a: &DesignCliArgs) -> anyhow::Result<()> {
    let axis: Axis = a.axis;
    let lp: LoopKind = a.lp;
    let req = torus_control::paper::requirement(axis, lp);
    let poles = a
        .poles
        .iter()
        .map(|p| parse_pole(p))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let args = torus::sysid::DesignArgs {
        axis,
        lp,
        kind: a.controller,
        tss_s: a.tss.unwrap_or(req.tss_s),
        overshoot_pct: a.overshoot.unwrap_or(req.overshoot_pct),
        zeta: a.zeta,
        wn: a.wn,
        poles,
        model: a.model.clone(),
    };
    let out = torus::sysid::design(cfg, &args)?;
    if a.json {
        return print_json(&out);
    }
    println!("{axis} {lp} {}: {}", a.controller, out.gains);
    let poles: Vec<String> = out
        .poles
        .iter()
        .map(|[re, im]| format!("{re:.4}{im:+.4}i"))
        .collect();
    println!("poles: {}", poles.join(", "));
    let s = &out.simulation;
    let met = match s.meets {
        Some(m) if m.tss && m.overshoot && m.ess => "yes".to_string(),
        Some(m) => format!("no (tss {}, %OS {}, ess {})", m.tss, m.overshoot, m.ess),
        None => "no requirement".to_string(),
    };
    println!(
        "simulated at Ts = {} s ({}): tss {:.3} s, %OS {:.2}, ess {:.4}, u_max {:.1} kHz; Table 1 met: {met}",
        s.period_s,
        torus_control::build::discretisation_name(s.discretisation),
        s.tss_s,
        s.overshoot_pct,
        s.ess,
        s.u_max_hz / 1000.0,
    );
    Ok(())
}
