//! `torus paper`: the paper's tables recomputed.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use serde_json::json;
use torus::report::{self, Overrides};
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::scenario::{self, TestKind, Trace};
use torus_nodes::system::{RunningSystem, StepRequest};
use torus_protocol::can::SetpointMode;

use super::{LoopTiming, apply_timing, print_json, runtime, write_file};

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum ControllerChoice {
    Pid,
    Sf,
    /// Constrained MPC (the paper's proposed remedy for saturation).
    Mpc,
    /// The paper's two laws only.
    Paper,
    All,
    /// The law the configuration runs on each loop (`[axis.*.*] controller`).
    Configured,
}

#[derive(Args)]
pub(crate) struct PaperArgs {
    #[arg(long, value_enum, default_value = "all")]
    controller: ControllerChoice,
    /// Print JSON: {"scenarios":[…]}.
    #[arg(long)]
    json: bool,
    /// Write one SVG per scenario into DIR (created if missing).
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Run every scenario through the distributed stack instead: encoder, driver and
    /// axis-controller nodes on the in-memory CAN bus with stepped SYNC, the encoder
    /// quantising to whole counts and timing its count edges (`[simulation] edge_timing`),
    /// figures from the plant's true trajectory.
    #[arg(long, conflicts_with_all = ["plots", "period", "discretisation"])]
    bus: bool,
    /// The simulated axes: the paper's linear plant (what Table 1 was designed on), or the
    /// twin (the paper's plant with `[simulation.mechanics]`: friction, backlash, periodic
    /// error, cable drag, wind, the drive's resolution and delay).
    #[arg(long, value_enum, default_value = "paper")]
    plant: torus_config::Plant,
    #[command(flatten)]
    timing: LoopTiming,
}

pub(crate) fn paper(cfg: &TorusConfig, a: &PaperArgs) -> anyhow::Result<()> {
    // `None`: each loop's configured law.
    let kinds: Vec<Option<ControllerKind>> = match a.controller {
        ControllerChoice::Pid => vec![Some(ControllerKind::Pid)],
        ControllerChoice::Sf => vec![Some(ControllerKind::StateFeedback)],
        ControllerChoice::Mpc => vec![Some(ControllerKind::Mpc)],
        ControllerChoice::Paper => ControllerKind::PAPER.map(Some).to_vec(),
        ControllerChoice::All => ControllerKind::ALL.map(Some).to_vec(),
        ControllerChoice::Configured => vec![None],
    };
    let law = |kind: Option<ControllerKind>, axis: Axis, lp: LoopKind| {
        kind.unwrap_or_else(|| cfg.axis(axis).loop_config(lp).controller)
    };
    let name = |kind: Option<ControllerKind>| kind.map_or("as configured", |k| k.name());
    if let Some(dir) = &a.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut rows = Vec::new();
    if a.bus {
        let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
        for &kind in &kinds {
            for lp in LoopKind::ALL {
                for test in [TestKind::Tracking, TestKind::Disturbance] {
                    if progress {
                        eprint!(
                            "\rover the bus: {} {lp} {}        ",
                            name(kind),
                            test.name()
                        );
                    }
                    rows.extend(
                        runtime()?.block_on(scenario_over_bus(cfg, a.plant, lp, kind, test))?,
                    );
                }
            }
        }
        if progress {
            eprintln!();
        }
        rows.sort_by_key(|r| (r.controller, r.axis, r.lp, r.test));
    }
    for &kind in kinds.iter().filter(|_| !a.bus) {
        for axis in Axis::ALL {
            for lp in LoopKind::ALL {
                for test in [TestKind::Tracking, TestKind::Disturbance] {
                    let by_name = kind.is_some();
                    let kind = law(kind, axis, lp);
                    let mut b = cfg.loop_build(axis, lp, kind);
                    apply_timing(&mut b, a.timing)?;
                    // A law by name is the paper's (or the MPC) alone; "configured" is what the
                    // stack runs, friction compensation included.
                    let ov = Overrides {
                        plant: a.plant,
                        no_friction_compensation: by_name,
                        ..Overrides::default()
                    };
                    let run = report::run(cfg, &b, test, ov)?;
                    if let Some(dir) = &a.plots {
                        let name = format!("{axis}-{lp}-{}-{}.svg", kind.name(), test.name());
                        write_file(&dir.join(name), &report::figure(&run))?;
                    }
                    rows.push(run.row);
                }
            }
        }
    }
    if a.json {
        return print_json(&json!({ "plant": a.plant.name(), "scenarios": rows }));
    }
    let b = {
        let mut b = cfg.loop_build(Axis::Ascension, LoopKind::Velocity, ControllerKind::Pid);
        apply_timing(&mut b, a.timing)?;
        b
    };
    println!(
        "Paper Tables 6 (tracking), 7 (disturbance) and 8 (u_max), recomputed at Ts = {} ms, {:?} discretisation{}.\n\
         Our value, ✓/✗ against Table 1, (the paper's value).\n",
        b.period_s * 1000.0,
        b.discretisation,
        if a.bus {
            ", through the node stack on the in-memory bus (quantising encoder)"
        } else {
            ""
        },
    );
    if a.plant == torus_config::Plant::Twin {
        println!(
            "On the twin: the paper's plant with [simulation.mechanics] (friction, backlash, periodic error, cable, wind, drive).\n"
        );
    }
    print!("{}", report::table(&rows));
    for &kind in &kinds {
        let mine: Vec<_> = rows
            .iter()
            .filter(|r| kind.is_none_or(|k| r.controller == k))
            .collect();
        let met = mine
            .iter()
            .filter(|r| r.meets.is_some_and(|m| m.tss && m.overshoot && m.ess))
            .count();
        println!(
            "{}: meets Table 1 in {met} of {} scenarios",
            name(kind),
            mine.len()
        );
    }
    println!("\n{}", report::requirements_footer());
    println!(
        "Disturbance rows: tss = recovery time after a {} Hz load step, %OS = peak deviation as % of the reference, ess = residual.",
        cfg.scenario.load_hz
    );
    if let Some(dir) = &a.plots {
        println!("Figures written to {}", dir.display());
    }
    Ok(())
}

/// The paper's scenario for one loop and law through the node stack: every node a task on the
/// in-memory bus, stepped SYNC, the encoder quantising as the real one does (and timing edges
/// where `[simulation] edge_timing` says so). Both axes run at once; the figures come from the
/// plant's true trajectory, one sample per cycle.
async fn scenario_over_bus(
    cfg: &TorusConfig,
    plant: torus_config::Plant,
    lp: LoopKind,
    kind: Option<ControllerKind>,
    test: TestKind,
) -> anyhow::Result<Vec<report::ScenarioRow>> {
    if test == TestKind::Sidereal {
        bail!("the sidereal test is not one of the paper's scenarios");
    }
    let mut cfg = cfg.clone();
    if let Some(kind) = kind {
        for axis in [&mut cfg.axis.ascension, &mut cfg.axis.declination] {
            match lp {
                LoopKind::Velocity => axis.velocity.controller = kind,
                LoopKind::Position => axis.position.controller = kind,
            }
            axis.friction_compensation = Default::default();
        }
    }
    let ts = cfg.control.period_s;
    let specs = Axis::ALL.map(|axis| {
        let kind = cfg.axis(axis).loop_config(lp).controller;
        let b = cfg.loop_build(axis, lp, kind);
        let mut spec = cfg.scenario(&b, test);
        spec.substeps = 1;
        spec.measurement.quantise = true;
        (b, spec)
    });
    let mode = match lp {
        LoopKind::Velocity => SetpointMode::Velocity,
        LoopKind::Position => SetpointMode::Position,
    };
    let steps = specs.each_ref().map(|(_, spec)| StepRequest {
        mode,
        reference: spec.reference,
        load: spec.load.map(|l| ((l.at_s / ts).round() as u32, l.hz)),
        periods: (spec.duration_s / ts).round() as u32,
    });
    let sys = RunningSystem::spawn(cfg.node_plan(true, None)?, cfg.plant_sim(plant)?.shared());
    let ids = cfg.bus.nodes;
    let run = sys
        .step_both(ids.tool, &ids, steps, Duration::from_secs(600))
        .await;
    let _ = sys.shutdown().await;
    let mut rows = Vec::new();
    for ((b, spec), samples) in specs.into_iter().zip(run?) {
        let mut tr = Trace::default();
        let t0 = samples.first().map_or(0, |s| s.cycle);
        for s in &samples {
            tr.t.push(f64::from(s.cycle - t0) * ts);
            tr.r.push(spec.reference);
            tr.y.push(s.output(lp));
            tr.u.push(s.applied_hz);
        }
        let m = scenario::evaluate(&spec, &tr);
        let (_, design) = cfg.controller(&b)?;
        rows.push(report::row(&b, test, &spec, &m, design));
    }
    Ok(rows)
}
