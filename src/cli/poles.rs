//! `torus poles`: continuous designs against the 10 ms discrete loop.

use clap::Args;
use serde_json::json;
use torus::config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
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

pub(crate) fn poles(cfg: &TorusConfig, a: &PolesArgs) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for axis in Axis::ALL {
        for lp in LoopKind::ALL {
            for kind in ControllerKind::PAPER {
                let mut entry = json!({"axis": axis, "loop": lp, "controller": kind});
                for method in [Discretisation::Direct, Discretisation::PoleMatched] {
                    let mut b = cfg.loop_build(axis, lp, kind);
                    b.discretisation = method;
                    if let Some(p) = a.period {
                        b.period_s = p;
                    }
                    let (_, d) = cfg.controller(&b)?;
                    let ideal: Vec<[f64; 2]> = d
                        .continuous_poles
                        .iter()
                        .map(|p| {
                            let z = (torus_control::Complex::new(p[0], p[1]) * b.period_s).exp();
                            [z.re, z.im]
                        })
                        .collect();
                    entry["continuous_poles"] = json!(d.continuous_poles);
                    entry["ideal_z"] = json!(ideal);
                    let key = match method {
                        Discretisation::Direct => "direct",
                        Discretisation::PoleMatched => "pole_matched",
                    };
                    entry[key] = json!(d);
                }
                rows.push(entry);
            }
        }
    }
    if a.json {
        return print_json(&json!({ "loops": rows }));
    }
    println!(
        "{:<12} {:<9} {:<4} │ {:>28} │ {:>10} │ {:>12}",
        "axis", "loop", "ctrl", "fastest continuous pole", "ρ direct", "ρ matched"
    );
    for r in &rows {
        let fastest = r["continuous_poles"]
            .as_array()
            .map(|v| {
                v.iter()
                    .filter_map(|p| Some((p[0].as_f64()?, p[1].as_f64()?)))
                    .fold((0.0, 0.0), |acc: (f64, f64), p| {
                        if p.0.hypot(p.1) > acc.0.hypot(acc.1) {
                            p
                        } else {
                            acc
                        }
                    })
            })
            .unwrap_or((0.0, 0.0));
        println!(
            "{:<12} {:<9} {:<4} │ {:>28} │ {:>10.4} │ {:>12.4}   {}",
            r["axis"].as_str().unwrap_or_default(),
            r["loop"].as_str().unwrap_or_default(),
            r["controller"].as_str().unwrap_or_default(),
            format!("{:.2}{:+.2}j rad/s", fastest.0, fastest.1),
            r["direct"]["spectral_radius"].as_f64().unwrap_or(f64::NAN),
            r["pole_matched"]["spectral_radius"]
                .as_f64()
                .unwrap_or(f64::NAN),
            r["pole_matched"]["note"].as_str().unwrap_or_default(),
        );
    }
    println!(
        "\nρ = largest |z| of the discrete closed loop (< 1 stable; closer to 1 = slower, lighter damping)."
    );
    Ok(())
}
