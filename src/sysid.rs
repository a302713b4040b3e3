//! `torus identify` and `torus design`: the paper's method as a repeatable pipeline.

use std::path::PathBuf;

use anyhow::{Context, bail};
use serde_json::json;
use torus_control::Complex;
use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::design::{self, PoleRule};
use torus_control::identify::{self, IdOptions, Identified, InitialState, OutputSampling};
use torus_control::scenario::TestKind;

use torus_control::build::complex_pairs;

use crate::config::TorusConfig;
use crate::report::{self, Overrides};

pub struct IdentifyArgs {
    pub files: Vec<PathBuf>,
    pub input: String,
    pub output: String,
    pub poles: usize,
    pub zeros: usize,
    pub validate: Option<PathBuf>,
    pub min_input_hz: f64,
    pub average: Option<bool>,
    /// `None`: as the file says (`# initial_state:`).
    pub initial: Option<InitialState>,
}

/// Identify every file, rank them as the paper's Table 2 (fit, then FPE, then MSE), keep the
/// best; optionally check it on a validation file.
pub fn identify_files(a: &IdentifyArgs) -> anyhow::Result<serde_json::Value> {
    if a.files.is_empty() {
        bail!("give at least one experiment file");
    }
    let mut results: Vec<(String, Identified, OutputSampling, InitialState)> = Vec::new();
    let mut skipped = Vec::new();
    for f in &a.files {
        let rec = crate::data::read(f)?;
        let (data, detected) = rec
            .dataset(&a.input, &a.output)
            .with_context(|| format!("in {}", f.display()))?;
        let peak = data.u.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        if peak < a.min_input_hz {
            skipped.push(json!({"file": f.display().to_string(), "reason": format!("peak input {peak:.0} Hz below --min-input {}", a.min_input_hz)}));
            continue;
        }
        let sampling = match a.average {
            Some(true) => OutputSampling::PeriodAverage,
            Some(false) => OutputSampling::Instant,
            None => detected,
        };
        let initial = initial_state(a, &rec, f)?;
        let opts = IdOptions {
            poles: a.poles,
            zeros: a.zeros,
            max_iterations: 200,
            sampling,
            initial,
        };
        let id = identify::identify(&data, opts)
            .with_context(|| format!("identifying {}", f.display()))?;
        results.push((f.display().to_string(), id, sampling, initial));
    }
    if results.is_empty() {
        bail!("no data set left to identify ({} skipped)", skipped.len());
    }
    results.sort_by(|x, y| {
        y.1.fit_pct
            .total_cmp(&x.1.fit_pct)
            .then(x.1.fpe.total_cmp(&y.1.fpe))
            .then(x.1.mse.total_cmp(&y.1.mse))
    });
    let (best_file, best, sampling, initial) = results[0].clone();
    let mut out = json!({
        "num": best.num, "den": best.den, "fit_pct": best.fit_pct, "fpe": best.fpe, "mse": best.mse,
        "n_samples": best.n_samples, "kept": best_file, "output_sampling": sampling,
        "initial_state": initial,
        "ranking": results.iter().map(|(f, r, _, i)| json!({"file": f, "fit_pct": r.fit_pct, "fpe": r.fpe, "mse": r.mse, "num": r.num, "den": r.den, "initial_state": i})).collect::<Vec<_>>(),
        "skipped": skipped,
    });
    if a.poles == 2 && a.zeros == 0 {
        out["config_block"] = json!(format!(
            "gain = {:.6}\na1 = {:.4}\na0 = {:.3}",
            best.num[0], best.den[1], best.den[2]
        ));
    }
    if let Some(v) = &a.validate {
        let rec = crate::data::read(v)?;
        let (data, _) = rec
            .dataset(&a.input, &a.output)
            .with_context(|| format!("in {}", v.display()))?;
        let v_initial = initial_state(a, &rec, v)?;
        let tf = best.tf()?;
        let yhat = identify::simulate_fitted(&tf, data.ts, &data.u, &data.y, sampling, v_initial)?;
        let (fit, mse, fpe) =
            identify::fit_metrics(&data.y, &yhat, best.num.len() + best.den.len() - 1);
        out["validation"] =
            json!({"file": v.display().to_string(), "fit_pct": fit, "mse": mse, "fpe": fpe});
    }
    Ok(out)
}

/// `--initial` if given, else what the file's `# initial_state:` line says.
fn initial_state(
    a: &IdentifyArgs,
    rec: &crate::data::Record,
    file: &std::path::Path,
) -> anyhow::Result<InitialState> {
    match a.initial {
        Some(i) => Ok(i),
        None => rec
            .initial_state()
            .with_context(|| format!("in {}", file.display())),
    }
}

pub struct DesignArgs {
    pub axis: Axis,
    pub lp: LoopKind,
    pub kind: ControllerKind,
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub zeta: Option<f64>,
    pub wn: Option<f64>,
    pub poles: Vec<Complex<f64>>,
    pub model: Option<PathBuf>,
}

/// Pole placement from the specification (or explicit poles), then a simulation of the design
/// with saturation against Table 1.
pub fn design(cfg: &TorusConfig, a: &DesignArgs) -> anyhow::Result<serde_json::Value> {
    let model = match &a.model {
        None => cfg.axis(a.axis).model,
        Some(p) => model_from_file(p)?,
    };
    model.validate().context("model")?;
    if a.kind == ControllerKind::Mpc {
        bail!(
            "MPC is not designed by pole placement: tune horizon and weights in [axis.{}.{}.mpc] and check them with `torus simulate --controller mpc`",
            a.axis,
            a.lp
        );
    }
    let rule = PoleRule {
        tss_s: a.tss_s,
        overshoot_pct: a.overshoot_pct,
        zeta: a.zeta,
        wn: a.wn,
        far_factor: 10.0,
    };
    let count = match (a.lp, a.kind) {
        (LoopKind::Velocity, _) => 3,
        (LoopKind::Position, ControllerKind::StateFeedback) => 4,
        (LoopKind::Position, _) => 2,
    };
    let poles = if a.poles.is_empty() {
        rule.poles(count)?
    } else {
        a.poles.clone()
    };
    let mut cfg = cfg.clone();
    let ax = match a.axis {
        Axis::Ascension => &mut cfg.axis.ascension,
        Axis::Declination => &mut cfg.axis.declination,
    };
    ax.model = model;
    let lc = match a.lp {
        LoopKind::Velocity => &mut ax.velocity,
        LoopKind::Position => &mut ax.position,
    };
    let (mut out, placed) = match (a.lp, a.kind) {
        (LoopKind::Velocity, ControllerKind::Pid | ControllerKind::Mpc) => {
            let g = design::velocity_pid(&model, &poles)?;
            (lc.pid.kp, lc.pid.ki, lc.pid.kd) = (g.kp, g.ki, g.kd);
            (json!({"kp": g.kp, "ki": g.ki, "kd": g.kd}), poles.clone())
        }
        (LoopKind::Velocity, ControllerKind::StateFeedback) => {
            let (k1, k2) = design::velocity_sf(&model, &poles)?;
            (lc.sf.k1, lc.sf.k2) = (k1.clone(), k2);
            (json!({"k1": k1, "k2": k2}), poles.clone())
        }
        (LoopKind::Position, ControllerKind::StateFeedback) => {
            let (k1, k2) = design::position_sf(&model, &poles)?;
            (lc.sf.k1, lc.sf.k2) = (k1.clone(), k2);
            (json!({"k1": k1, "k2": k2}), poles.clone())
        }
        (LoopKind::Position, _) => {
            let (g, all) = design::position_pi(&model, &poles)?;
            (lc.pid.kp, lc.pid.ki, lc.pid.kd) = (g.kp, g.ki, 0.0);
            (json!({"kp": g.kp, "ki": g.ki, "kd": 0.0}), all)
        }
    };
    if placed.iter().any(|p| p.re >= 0.0) {
        bail!("the design is unstable: closed-loop poles {:?}", placed);
    }
    out["poles"] = json!(complex_pairs(&placed));
    out["rule"] = json!({"sigma": a.wn.map_or(4.0 / a.tss_s, |w| rule.damping() * w), "wn": a.wn, "zeta": rule.damping(), "far_factor": 10.0, "explicit_poles": !a.poles.is_empty()});
    let b = cfg.loop_build(a.axis, a.lp, a.kind);
    let run = report::run(&cfg, &b, TestKind::Tracking, Overrides::default())?;
    out["simulation"] = json!({
        "tss_s": run.row.tss_s, "overshoot_pct": run.row.overshoot_pct, "ess": run.row.ess,
        "u_max_hz": run.row.u_max_hz, "meets": run.row.meets, "period_s": run.row.period_s,
        "discretisation": run.row.discretisation,
    });
    Ok(out)
}

/// A model from `torus identify --json` output or a `[axis.X.model]`-style TOML block.
fn model_from_file(p: &std::path::Path) -> anyhow::Result<AxisModel> {
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
        let num = v["num"].as_array().context("`num` array")?;
        let den = v["den"].as_array().context("`den` array")?;
        let f = |x: &serde_json::Value| x.as_f64().context("a number");
        if num.len() != 1 || den.len() != 3 {
            bail!("{}: the model must be K/(s² + a1 s + a0)", p.display());
        }
        return Ok(AxisModel {
            gain: f(&num[0])?,
            a1: f(&den[1])?,
            a0: f(&den[2])?,
        });
    }
    toml::from_str::<AxisModel>(&text).with_context(|| {
        format!(
            "{}: expected JSON from `torus identify --json` or gain/a1/a0 TOML",
            p.display()
        )
    })
}
