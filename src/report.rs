//! Running the paper's scenarios and reporting them beside the paper's Tables 1, 6, 7 and 8.

use std::io::Write as _;
use std::path::Path;

use anyhow::Context;
use serde::Serialize;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::design::Discretisation;
use torus_control::paper::{self, Reported};
use torus_control::scenario::{
    self, DisturbanceMetrics, ScenarioSpec, SiderealMetrics, TestKind, Trace,
};

use torus_control::build::{DesignReport, LoopBuild};

use crate::plot::{self, Panel, Series};
use torus_config::TorusConfig;

/// `ess` counts as zero within this fraction of the reference (Table 1 asks for ess = 0; a
/// finite run can only approach it).
pub const ESS_TOLERANCE: f64 = 1e-3;

#[derive(Debug, Clone, Copy, Serialize)]
pub struct Meets {
    pub tss: bool,
    pub overshoot: bool,
    pub ess: bool,
}

#[derive(Debug, Clone, Copy, Serialize)]
pub struct RequirementRow {
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub ess: f64,
}

/// One scenario, in the JSON layout scripts rely on.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioRow {
    pub axis: Axis,
    #[serde(rename = "loop")]
    pub lp: LoopKind,
    pub test: TestKind,
    pub controller: ControllerKind,
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub ess: f64,
    pub u_max_hz: f64,
    pub meets: Option<Meets>,
    pub paper: Option<Reported>,
    pub requirement: Option<RequirementRow>,
    pub reference: f64,
    pub rise_s: f64,
    pub saturated_s: f64,
    pub period_s: f64,
    pub discretisation: Discretisation,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<DisturbanceMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sidereal: Option<SiderealMetrics>,
    /// What rode on the law's command (`[axis.*.friction_compensation]`), when anything did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub friction_compensation: Option<torus_control::friction::FrictionCompensation>,
    pub design: DesignReport,
}

/// Command-line changes to a configured scenario.
#[derive(Debug, Clone, Copy, Default)]
pub struct Overrides {
    pub reference: Option<f64>,
    pub duration_s: Option<f64>,
    pub no_saturation: bool,
    pub quantise: bool,
    /// The paper's plant or the twin (`[simulation.mechanics]`).
    pub plant: torus_config::Plant,
    /// Leave out `[axis.*.friction_compensation]` (the paper's laws as published).
    pub no_friction_compensation: bool,
}

pub struct Run {
    pub row: ScenarioRow,
    pub spec: ScenarioSpec,
    pub trace: Trace,
}

pub fn run(
    cfg: &TorusConfig,
    build: &LoopBuild,
    test: TestKind,
    ov: Overrides,
) -> anyhow::Result<Run> {
    let mut build = *build;
    if ov.no_saturation {
        build.u_limit = f64::INFINITY;
    }
    let mut spec = cfg.scenario(&build, test);
    if let Some(r) = ov.reference {
        spec.reference = r;
    }
    if let Some(d) = ov.duration_s {
        // A disturbance run keeps its shape: load at half the run.
        if let Some(load) = spec.load.as_mut() {
            load.at_s = d / 2.0;
        }
        spec.duration_s = d;
    }
    if ov.quantise {
        spec.measurement.quantise = true;
    }
    if ov.no_friction_compensation {
        spec.friction = Default::default();
    }
    build.measurement = spec.measurement;
    let (mut controller, design) = cfg.controller(&build)?;
    let model = cfg.axis(build.axis).model;
    let mechanics = cfg.mechanics(ov.plant, build.axis);
    let seed = cfg.simulation.seed;
    let trace = scenario::simulate_on(&spec, &model, &mechanics, seed, &mut controller)
        .with_context(|| {
            format!(
                "simulating {} {} {} {}",
                build.axis,
                build.lp,
                build.kind,
                test.name()
            )
        })?;
    let m = scenario::evaluate(&spec, &trace);
    let row = row(&build, test, &spec, &m, design);
    Ok(Run { row, spec, trace })
}

/// A scenario's figures against Table 1 and the paper, in the layout scripts rely on.
pub fn row(
    build: &LoopBuild,
    test: TestKind,
    spec: &ScenarioSpec,
    m: &scenario::ScenarioMetrics,
    design: DesignReport,
) -> ScenarioRow {
    let (paper, requirement, meets) = match test {
        TestKind::Sidereal => (None, None, None),
        _ => {
            let req = paper::requirement(build.axis, build.lp);
            let meets = Meets {
                tss: m.tss_s <= req.tss_s,
                overshoot: m.overshoot_pct <= req.overshoot_pct,
                ess: m.ess.abs() <= ESS_TOLERANCE * spec.reference.abs(),
            };
            let reported = paper::reported(
                build.axis,
                build.lp,
                build.kind,
                test == TestKind::Disturbance,
            );
            let req_row = RequirementRow {
                tss_s: req.tss_s,
                overshoot_pct: req.overshoot_pct,
                ess: req.ess,
            };
            (reported, Some(req_row), Some(meets))
        }
    };
    ScenarioRow {
        axis: build.axis,
        lp: build.lp,
        test,
        controller: build.kind,
        tss_s: m.tss_s,
        overshoot_pct: m.overshoot_pct,
        ess: m.ess,
        u_max_hz: m.u_max_hz,
        meets,
        paper,
        requirement,
        reference: spec.reference,
        rise_s: m.rise_s,
        saturated_s: m.saturated_s,
        period_s: build.period_s,
        discretisation: build.discretisation,
        disturbance: m.disturbance,
        sidereal: m.sidereal.clone(),
        friction_compensation: (!spec.friction.is_off()).then_some(spec.friction),
        design,
    }
}

/// Figure like the paper's: reference and response, control signal with the limit.
pub fn figure(run: &Run) -> String {
    let r = &run.row;
    let u_khz: Vec<f64> = run.trace.u.iter().map(|u| u / 1000.0).collect();
    let unit = r.lp.unit();
    let title = format!(
        "{} {} — {} — {} (Ts = {} ms, {:?})",
        r.axis,
        r.lp,
        r.controller.name().to_uppercase(),
        r.test.name(),
        r.period_s * 1000.0,
        r.discretisation
    );
    let mut out_label = format!("{} ({unit})", r.lp);
    // Sidereal: a degree-scale ramp hides arcseconds; the true error is what a person reads.
    let error_arcsec: Vec<f64> = if r.test == TestKind::Sidereal {
        out_label = "true error, reference − axis (″)".to_string();
        run.trace
            .r
            .iter()
            .zip(&run.trace.y)
            .map(|(r, y)| (r - y) * 3600.0)
            .collect()
    } else {
        Vec::new()
    };
    let lim = run.spec.u_limit / 1000.0;
    let limits = if lim.is_finite() {
        vec![(lim, "+350 kHz limit"), (-lim, "−350 kHz limit")]
    } else {
        vec![]
    };
    let mut top_series = vec![
        Series {
            label: "reference",
            colour: "#888",
            dashed: true,
            x: &run.trace.t,
            y: &run.trace.r,
        },
        Series {
            label: "response",
            colour: "#0a58ca",
            dashed: false,
            x: &run.trace.t,
            y: &run.trace.y,
        },
    ];
    if r.test == TestKind::Sidereal {
        top_series = vec![Series {
            label: "true error",
            colour: "#0a58ca",
            dashed: false,
            x: &run.trace.t,
            y: &error_arcsec,
        }];
    }
    plot::render(
        &title,
        "time (s)",
        &[
            Panel {
                y_label: &out_label,
                series: top_series,
                limits: vec![],
            },
            Panel {
                y_label: "drive command (kHz)",
                series: vec![Series {
                    label: "u",
                    colour: "#d9480f",
                    dashed: false,
                    x: &run.trace.t,
                    y: &u_khz,
                }],
                limits,
            },
        ],
    )
}

pub fn write_csv(path: &Path, run: &Run) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    let r = &run.row;
    writeln!(
        w,
        "# torus simulate: axis={} loop={} controller={} test={} ts={}",
        r.axis,
        r.lp,
        r.controller,
        r.test.name(),
        r.period_s
    )?;
    writeln!(w, "t_s,reference,output,u_hz")?;
    let t = &run.trace;
    for i in 0..t.t.len() {
        writeln!(w, "{:.6},{},{},{}", t.t[i], t.r[i], t.y[i], t.u[i])?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

fn num(v: f64, decimals: usize) -> String {
    if v.is_finite() {
        format!("{v:.decimals$}")
    } else {
        "—".into()
    }
}

fn mark(ok: Option<bool>) -> &'static str {
    match ok {
        Some(true) => "✓",
        Some(false) => "✗",
        None => " ",
    }
}

/// The human table for `torus paper` and `torus simulate`.
pub fn table(rows: &[ScenarioRow]) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "{:<12} {:<9} {:<12} {:<4} │ {:>16} │ {:>16} │ {:>9} {:>6} │ {:>14}\n",
        "axis",
        "loop",
        "test",
        "ctrl",
        "tss s  (paper)",
        "%OS   (paper)",
        "ess",
        "",
        "u_max kHz (p.)"
    ));
    for r in rows {
        let p = r.paper;
        let meets = r.meets;
        s.push_str(&format!(
            "{:<12} {:<9} {:<12} {:<4} │ {:>7}{} {:>7} │ {:>7}{} {:>7} │ {:>9}{} {:>5} │ {:>6} {:>7}\n",
            r.axis.name(),
            r.lp.name(),
            r.test.name(),
            r.controller.name(),
            num(r.tss_s, 3),
            mark(meets.map(|m| m.tss)),
            p.map_or(String::new(), |p| format!("({})", num(p.tss_s, 2))),
            num(r.overshoot_pct, 2),
            mark(meets.map(|m| m.overshoot)),
            p.map_or(String::new(), |p| format!("({})", num(p.overshoot_pct, 2))),
            num(r.ess, 4),
            mark(meets.map(|m| m.ess)),
            "",
            num(r.u_max_hz / 1000.0, 1),
            p.map_or(String::new(), |p| format!("({})", num(p.u_max_hz / 1000.0, 0))),
        ));
        if let Some(sd) = &r.sidereal {
            let lines: Vec<String> = sd
                .lines
                .iter()
                .map(|l| format!("{:.1}\" at {:.2} s", l.amplitude, l.period_s))
                .collect();
            s.push_str(&format!(
                "{:>40} true tracking error from {:.0} s to {:.0} s: RMS {:.2}\", max {:.2}\", peak to peak {:.2}\"\n\
                 {:>40} main lines: {}; stuck or back in {} of {} windows of {} periods\n",
                "",
                sd.from_s,
                sd.to_s,
                sd.rms_error_arcsec,
                sd.max_error_arcsec,
                sd.peak_to_peak_arcsec,
                "",
                if lines.is_empty() { "none".to_string() } else { lines.join(", ") },
                sd.stops,
                sd.windows,
                torus_control::scenario::STOP_WINDOW_PERIODS,
            ));
        }
        if let Some(d) = r.disturbance {
            s.push_str(&format!(
                "{:>40} load step: peak deviation {:.4} {}, recovery {} s, residual {:.2e}\n",
                "",
                d.peak_deviation,
                r.lp.unit(),
                num(d.recovery_s, 3),
                d.residual
            ));
        }
    }
    s
}

/// Table 1 as a footer.
pub fn requirements_footer() -> String {
    let mut s = String::from("Table 1 requirements (✓/✗ above):");
    for axis in Axis::ALL {
        for lp in LoopKind::ALL {
            let q = paper::requirement(axis, lp);
            s.push_str(&format!(
                "\n  {axis} {lp}: step {} {}, tss ≤ {} s, %OS ≤ {} %, ess = 0 (|ess| ≤ {} × reference)",
                q.reference,
                lp.unit(),
                q.tss_s,
                q.overshoot_pct,
                ESS_TOLERANCE
            ));
        }
    }
    s
}
