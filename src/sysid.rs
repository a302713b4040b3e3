//! `torus identify` and `torus design`: the paper's method as a repeatable pipeline.

use std::path::PathBuf;

use anyhow::{Context, bail};
use serde::Serialize;
use torus_control::Complex;
use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::design::{self, PoleRule};
use torus_control::identify::{self, IdOptions, Identified, InitialState, OutputSampling};
use torus_control::scenario::TestKind;

use torus_control::build::complex_pairs;
use torus_control::design::Discretisation;

use crate::report::{self, Meets, Overrides};
use torus_config::TorusConfig;

/// `torus identify`: the model kept, how every file ranked, and its validation.
#[derive(Debug, Serialize)]
pub struct Identification {
    /// The kept model, highest power first, denominator monic.
    pub num: Vec<f64>,
    pub den: Vec<f64>,
    pub fit_pct: f64,
    pub fpe: f64,
    pub mse: f64,
    pub n_samples: usize,
    /// The file it came from.
    pub kept: String,
    pub output_sampling: OutputSampling,
    pub initial_state: InitialState,
    /// Every file identified, best first (fit, then FPE, then MSE, as the paper's Table 2).
    pub ranking: Vec<Ranked>,
    pub skipped: Vec<Skipped>,
    /// The model as `[axis.<axis>.model]` lines (second order without zeros only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub config_block: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub validation: Option<Validation>,
}

#[derive(Debug, Serialize)]
pub struct Ranked {
    pub file: String,
    pub fit_pct: f64,
    pub fpe: f64,
    pub mse: f64,
    pub num: Vec<f64>,
    pub den: Vec<f64>,
    pub initial_state: InitialState,
}

#[derive(Debug, Serialize)]
pub struct Skipped {
    pub file: String,
    pub reason: String,
}

/// The kept model simulated on a file it was not fitted to.
#[derive(Debug, Serialize)]
pub struct Validation {
    pub file: String,
    pub fit_pct: f64,
    pub mse: f64,
    pub fpe: f64,
}

/// `torus design`: the gains, where they put the poles, and the design simulated.
#[derive(Debug, Serialize)]
pub struct Design {
    #[serde(flatten)]
    pub gains: DesignedGains,
    /// Closed-loop poles placed, `[re, im]`.
    pub poles: Vec<[f64; 2]>,
    pub rule: RuleUsed,
    pub simulation: DesignCheck,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum DesignedGains {
    Pid { kp: f64, ki: f64, kd: f64 },
    StateFeedback { k1: Vec<f64>, k2: f64 },
}

impl std::fmt::Display for DesignedGains {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DesignedGains::Pid { kp, ki, kd } => write!(f, "kp = {kp}, ki = {ki}, kd = {kd}"),
            DesignedGains::StateFeedback { k1, k2 } => write!(f, "k1 = {k1:?}, k2 = {k2}"),
        }
    }
}

/// The pole rule as applied.
#[derive(Debug, Serialize)]
pub struct RuleUsed {
    pub sigma: f64,
    pub wn: Option<f64>,
    pub zeta: f64,
    pub far_factor: f64,
    pub explicit_poles: bool,
}

/// The design's tracking run, with saturation, against Table 1.
#[derive(Debug, Serialize)]
pub struct DesignCheck {
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub ess: f64,
    pub u_max_hz: f64,
    pub meets: Option<Meets>,
    pub period_s: f64,
    pub discretisation: Discretisation,
}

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
pub fn identify_files(a: &IdentifyArgs) -> anyhow::Result<Identification> {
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
            skipped.push(Skipped {
                file: f.display().to_string(),
                reason: format!(
                    "peak input {peak:.0} Hz below --min-input {}",
                    a.min_input_hz
                ),
            });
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
    let ranking = results
        .iter()
        .map(|(file, r, _, i)| Ranked {
            file: file.clone(),
            fit_pct: r.fit_pct,
            fpe: r.fpe,
            mse: r.mse,
            num: r.num.clone(),
            den: r.den.clone(),
            initial_state: *i,
        })
        .collect();
    let config_block = (a.poles == 2 && a.zeros == 0).then(|| {
        format!(
            "gain = {:.6}\na1 = {:.4}\na0 = {:.3}",
            best.num[0], best.den[1], best.den[2]
        )
    });
    let validation = match &a.validate {
        None => None,
        Some(v) => {
            let rec = crate::data::read(v)?;
            let (data, _) = rec
                .dataset(&a.input, &a.output)
                .with_context(|| format!("in {}", v.display()))?;
            let v_initial = initial_state(a, &rec, v)?;
            let tf = best.tf()?;
            let yhat =
                identify::simulate_fitted(&tf, data.ts, &data.u, &data.y, sampling, v_initial)?;
            let (fit_pct, mse, fpe) =
                identify::fit_metrics(&data.y, &yhat, best.num.len() + best.den.len() - 1);
            Some(Validation {
                file: v.display().to_string(),
                fit_pct,
                mse,
                fpe,
            })
        }
    };
    let out = Identification {
        num: best.num,
        den: best.den,
        fit_pct: best.fit_pct,
        fpe: best.fpe,
        mse: best.mse,
        n_samples: best.n_samples,
        kept: best_file,
        output_sampling: sampling,
        initial_state: initial,
        ranking,
        skipped,
        config_block,
        validation,
    };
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
pub fn design(cfg: &TorusConfig, a: &DesignArgs) -> anyhow::Result<Design> {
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
    let (gains, placed) = match (a.lp, a.kind) {
        (LoopKind::Velocity, ControllerKind::Pid | ControllerKind::Mpc) => {
            let g = design::velocity_pid(&model, &poles)?;
            (lc.pid.kp, lc.pid.ki, lc.pid.kd) = (g.kp, g.ki, g.kd);
            let gains = DesignedGains::Pid {
                kp: g.kp,
                ki: g.ki,
                kd: g.kd,
            };
            (gains, poles.clone())
        }
        (LoopKind::Velocity, ControllerKind::StateFeedback) => {
            let (k1, k2) = design::velocity_sf(&model, &poles)?;
            (lc.sf.k1, lc.sf.k2) = (k1.clone(), k2);
            (DesignedGains::StateFeedback { k1, k2 }, poles.clone())
        }
        (LoopKind::Position, ControllerKind::StateFeedback) => {
            let (k1, k2) = design::position_sf(&model, &poles)?;
            (lc.sf.k1, lc.sf.k2) = (k1.clone(), k2);
            (DesignedGains::StateFeedback { k1, k2 }, poles.clone())
        }
        (LoopKind::Position, _) => {
            let (g, all) = design::position_pi(&model, &poles)?;
            (lc.pid.kp, lc.pid.ki, lc.pid.kd) = (g.kp, g.ki, 0.0);
            let gains = DesignedGains::Pid {
                kp: g.kp,
                ki: g.ki,
                kd: 0.0,
            };
            (gains, all)
        }
    };
    if placed.iter().any(|p| p.re >= 0.0) {
        bail!("the design is unstable: closed-loop poles {:?}", placed);
    }
    let rule = RuleUsed {
        sigma: a.wn.map_or(4.0 / a.tss_s, |w| rule.damping() * w),
        wn: a.wn,
        zeta: rule.damping(),
        far_factor: 10.0,
        explicit_poles: !a.poles.is_empty(),
    };
    let b = cfg.loop_build(a.axis, a.lp, a.kind);
    let run = report::run(&cfg, &b, TestKind::Tracking, Overrides::default())?;
    let r = &run.row;
    Ok(Design {
        gains,
        poles: complex_pairs(&placed),
        rule,
        simulation: DesignCheck {
            tss_s: r.tss_s,
            overshoot_pct: r.overshoot_pct,
            ess: r.ess,
            u_max_hz: r.u_max_hz,
            meets: r.meets,
            period_s: r.period_s,
            discretisation: r.discretisation,
        },
    })
}

/// A model from `torus identify --json` output or a `[axis.X.model]`-style TOML block.
fn model_from_file(p: &std::path::Path) -> anyhow::Result<AxisModel> {
    let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
    // `torus identify --json` output: its `num` and `den`.
    #[derive(serde::Deserialize)]
    struct Fitted {
        num: Vec<f64>,
        den: Vec<f64>,
    }
    if let Ok(m) = serde_json::from_str::<Fitted>(&text) {
        let ([gain], [_, a1, a0]) = (m.num.as_slice(), m.den.as_slice()) else {
            bail!("{}: the model must be K/(s² + a1 s + a0)", p.display());
        };
        return Ok(AxisModel {
            gain: *gain,
            a1: *a1,
            a0: *a0,
        });
    }
    toml::from_str::<AxisModel>(&text).with_context(|| {
        format!(
            "{}: expected JSON from `torus identify --json` or gain/a1/a0 TOML",
            p.display()
        )
    })
}
