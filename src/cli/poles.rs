//! `torus poles`: continuous designs against the 10 ms discrete loop.

use clap::Args;
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::build::DesignReport;
use torus_control::controller::ControllerKind;
use torus_control::design::Discretisation;

use super::print_json;

#[derive(Args)]
pub(crate) struct PolesArgs {
    #[arg(long)]
    json: bool,
    /// Control period in s [default: control.period_s].
    #[arg(long, value_name = "S")]
    period: Option<f64>,
}

/// One loop and law, discretised both ways.
#[derive(serde::Serialize)]
struct PoleRow {
    axis: Axis,
    #[serde(rename = "loop")]
    lp: LoopKind,
    controller: ControllerKind,
    /// The continuous design's closed-loop poles, `[re, im]` rad/s.
    continuous_poles: Vec<[f64; 2]>,
    /// Where they would map at the period: z = exp(s·Ts).
    ideal_z: Vec<[f64; 2]>,
    direct: DesignReport,
    pole_matched: DesignReport,
}

#[derive(serde::Serialize)]
struct PolesReport {
    loops: Vec<PoleRow>,
}

pub(crate) fn poles(cfg: &TorusConfig, a: &PolesArgs) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for axis in Axis::ALL {
        for lp in LoopKind::ALL {
            for kind in ControllerKind::PAPER {
                let mut designs = Vec::new();
                for method in [Discretisation::Direct, Discretisation::PoleMatched] {
                    let mut b = cfg.loop_build(axis, lp, kind);
                    b.discretisation = method;
                    if let Some(p) = a.period {
                        b.period_s = p;
                    }
                    let (_, d) = cfg.controller(&b)?;
                    designs.push((b.period_s, d));
                }
                let [(ts, direct), (_, pole_matched)]: [_; 2] = designs
                    .try_into()
                    .map_err(|_| anyhow::anyhow!("two discretisations"))?;
                let ideal_z = direct
                    .continuous_poles
                    .iter()
                    .map(|p| {
                        let z = (torus_control::Complex::new(p[0], p[1]) * ts).exp();
                        [z.re, z.im]
                    })
                    .collect();
                rows.push(PoleRow {
                    axis,
                    lp,
                    controller: kind,
                    continuous_poles: direct.continuous_poles.clone(),
                    ideal_z,
                    direct,
                    pole_matched,
                });
            }
        }
    }
    if a.json {
        return print_json(&PolesReport { loops: rows });
    }
    println!(
        "{:<12} {:<9} {:<4} │ {:>28} │ {:>10} │ {:>12}",
        "axis", "loop", "ctrl", "fastest continuous pole", "ρ direct", "ρ matched"
    );
    for r in &rows {
        let fastest = r
            .continuous_poles
            .iter()
            .fold([0.0, 0.0], |acc: [f64; 2], p| {
                if p[0].hypot(p[1]) > acc[0].hypot(acc[1]) {
                    *p
                } else {
                    acc
                }
            });
        println!(
            "{:<12} {:<9} {:<4} │ {:>28} │ {:>10.4} │ {:>12.4}   {}",
            r.axis.to_string(),
            r.lp.to_string(),
            r.controller.to_string(),
            format!("{:.2}{:+.2}j rad/s", fastest[0], fastest[1]),
            r.direct.spectral_radius,
            r.pole_matched.spectral_radius,
            r.pole_matched.note,
        );
    }
    println!(
        "\nρ = largest |z| of the discrete closed loop (< 1 stable; closer to 1 = slower, lighter damping)."
    );
    Ok(())
}
