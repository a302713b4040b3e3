//! `torus experiment`: excite one axis and log its response.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::friction_id::{FrictionPlan, FrictionTest};
use torus_nodes::bus::CanBus;
use torus_nodes::exciter::{Exciter, Schedule};
use torus_nodes::node::Port;
use torus_nodes::runtime::shutdown_signal;
use torus_nodes::system::{RunningSystem, Tool};
use torus_protocol::Message;
use torus_protocol::can::{AxisMask, MountCommandKind, SetpointMode};

use super::{open_bus, print_json, runtime};

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus experiment --axis ascension --loop velocity --sim --levels 50k,100k,250k,350k --out asc.csv\n  \
    torus experiment --axis declination --loop velocity --sim --input prbs --levels 200k --hold 20 --out prbs.csv\n  \
    torus experiment --axis ascension --loop position --sim --levels 10,30,-20 --hold 30 --out pos.csv\n  \
    torus experiment --axis declination --friction --sim --out dec-friction.csv\n\n\
    --friction plays the friction and play test (breakaway ramps both ways, steady slides, \
    + + − − reversal pulses; about 5 minutes, within --max-travel of where the axis stands): \
    `torus identify --friction FILE` reads it. On the mount, do it on a calm night or with the \
    dome closed: gusts move the breakaway and the pulses.\n\n\
    On the mount (--can can0) stop that axis' controller node first for velocity experiments: \
    this tool then commands the drive itself. Ctrl-C stops the axis and keeps what was recorded.")]
pub(crate) struct ExperimentCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum, default_value = "velocity")]
    lp: LoopKind,
    /// The simulated plant in this process (the default).
    #[arg(long)]
    sim: bool,
    /// Run the stack's nodes on this SocketCAN interface.
    #[arg(long, value_name = "IFACE", conflicts_with = "sim")]
    can: Option<String>,
    /// The simulated plant [default: the twin for --friction (the paper's plant has no
    /// friction to find), the paper's otherwise].
    #[arg(long, value_enum, conflicts_with = "can")]
    plant: Option<torus_config::Plant>,
    /// The friction and play test instead of --input/--levels (velocity loop: open loop).
    #[arg(long)]
    friction: bool,
    /// Friction test: stop if the axis goes further than this from where it began, deg.
    #[arg(long, default_value_t = 20.0, value_name = "DEG")]
    max_travel: f64,
    #[arg(long, value_enum, default_value = "steps")]
    input: InputArg,
    /// Step levels: Hz (velocity; `k` suffix = ×1000) or deg (position); PRBS uses the first.
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        default_value = "50k,100k,150k,200k,250k,300k,350k"
    )]
    levels: Vec<String>,
    /// Seconds each level is held (PRBS: per level given).
    #[arg(long, default_value_t = 2.0)]
    hold: f64,
    /// Seconds at rest between levels.
    #[arg(long, default_value_t = 1.0)]
    rest: f64,
    #[arg(long, value_name = "FILE.csv")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum InputArg {
    Steps,
    Prbs,
}

impl ExperimentCliArgs {
    fn sim_plant(&self) -> torus_config::Plant {
        self.plant.unwrap_or(if self.friction {
            torus_config::Plant::Twin
        } else {
            torus_config::Plant::Paper
        })
    }
}

pub(crate) fn parse_level(s: &str) -> anyhow::Result<f64> {
    let t = s.trim();
    let (body, scale) = match t.strip_suffix('k') {
        Some(b) => (b, 1000.0),
        None => (t, 1.0),
    };
    let v: f64 = body
        .parse()
        .map_err(|_| anyhow::anyhow!("level {s:?} is not a number (e.g. 250k or 250000)"))?;
    if !v.is_finite() {
        bail!("level {s:?} is not finite");
    }
    Ok(v * scale)
}

/// What `torus experiment --json` prints.
#[derive(serde::Serialize)]
struct Written {
    out: String,
    samples: usize,
    interrupted: bool,
    /// Why the friction test stopped early.
    #[serde(skip_serializing_if = "Option::is_none")]
    failure: Option<String>,
}

pub(crate) fn experiment(cfg: &TorusConfig, a: ExperimentCliArgs) -> anyhow::Result<()> {
    let levels = a
        .levels
        .iter()
        .map(|l| parse_level(l))
        .collect::<anyhow::Result<Vec<_>>>()?;
    check(cfg, &a, &levels)?;
    let ts = cfg.control.period_s;
    let hold = (a.hold / ts).round().max(1.0) as u32;
    let schedule = match a.input {
        _ if a.friction => {
            let plan = FrictionPlan {
                max_travel_deg: a.max_travel,
                max_hz: cfg.control.u_limit_hz,
                ..FrictionPlan::default()
            };
            let test = FrictionTest::new(plan, ts, 360.0 / cfg.encoder.counts_per_rev)
                .context("the friction test")?;
            Schedule::Friction(Box::new(test))
        }
        InputArg::Prbs => Schedule::Prbs {
            amplitude: levels[0],
            cycles: hold * levels.len() as u32,
        },
        InputArg::Steps => Schedule::Steps {
            levels: levels.clone(),
            hold,
            rest: (a.rest / ts).round() as u32,
        },
    };
    let out = runtime()?.block_on(run_experiment(cfg, &a, &levels, schedule))?;
    if a.json {
        print_json(&out)?;
    } else {
        println!("{} samples written to {}", out.samples, out.out);
        if a.friction && out.failure.is_none() {
            println!("identify it: torus identify --friction {}", out.out);
        }
    }
    match out.failure {
        Some(why) => bail!(
            "the friction test stopped early: {why} (what was recorded is in {})",
            out.out
        ),
        None => Ok(()),
    }
}

fn check(cfg: &TorusConfig, a: &ExperimentCliArgs, levels: &[f64]) -> anyhow::Result<()> {
    if a.friction {
        if a.lp != LoopKind::Velocity {
            bail!("--friction is an open-loop test: use it with --loop velocity (the default)");
        }
        if !(a.max_travel.is_finite() && a.max_travel > 0.0) {
            bail!("--max-travel must be a positive number of degrees");
        }
        // The test sets its own levels from the breakaway it finds.
        return Ok(());
    }
    let limit = cfg.control.u_limit_hz;
    let lim = cfg.axis_limits(a.axis);
    if levels.is_empty() {
        bail!("--levels needs at least one value");
    }
    for l in levels {
        match a.lp {
            LoopKind::Velocity if !(l.is_finite() && l.abs() <= limit) => {
                bail!("level {l} Hz is outside ±{limit} Hz (control.u_limit_hz)")
            }
            LoopKind::Position => lim
                .check(SetpointMode::Position, *l)
                .map_err(anyhow::Error::msg)?,
            _ => {}
        }
    }
    if !(a.hold > 0.0 && a.rest >= 0.0 && a.hold.is_finite() && a.rest.is_finite()) {
        bail!("--hold must be > 0 s and --rest ≥ 0 s");
    }

    Ok(())
}

/// Drive one axis through its driver (velocity: open loop, the exciter is the controller) or
/// its controller (position: closed loop, setpoint steps) and log what the encoder reports.
async fn run_experiment(
    cfg: &TorusConfig,
    a: &ExperimentCliArgs,
    levels: &[f64],
    schedule: Schedule,
) -> anyhow::Result<Written> {
    let ids = cfg.bus.nodes;
    let exciter = Exciter::new(
        ids.axis(a.axis.index()),
        a.lp,
        schedule,
        cfg.control.period_s,
        cfg.encoder.counts_per_rev,
    );
    match &a.can {
        // On a bus: a tool among the running nodes, nothing spawned.
        Some(iface) => {
            let mut tool = Tool {
                port: Port::new(open_bus(iface)?, ids.tool),
            };
            if a.lp == LoopKind::Velocity {
                let ctrl = ids.axis(a.axis.index()).controller;
                let heard = tool
                    .wait_for(Duration::from_millis(500), |m| matches!(m, Message::AxisStatus { node, .. } | Message::Heartbeat { node, .. } if *node == ctrl))
                    .await;
                if heard.is_some() {
                    bail!(
                        "the {} axis controller (node {ctrl}) is running: stop it first, this open-loop experiment commands the drive itself",
                        a.axis
                    );
                }
            }
            excite(cfg, &mut tool, exciter, a, levels).await
        }
        // Simulated: the whole stack in this process, this axis' controller not run (velocity).
        None => {
            let mut plan = cfg.node_plan(true, None)?;
            plan.axes[a.axis.index() as usize].run_controller = a.lp == LoopKind::Position;
            let sys = RunningSystem::spawn(plan, cfg.plant_sim(a.sim_plant())?.shared());
            let mut tool = sys.tool(ids.tool)?;
            let out = excite(cfg, &mut tool, exciter, a, levels).await;
            let _ = sys.shutdown().await;
            out
        }
    }
}

async fn excite<B: CanBus>(
    cfg: &TorusConfig,
    tool: &mut Tool<B>,
    mut exciter: Exciter,
    a: &ExperimentCliArgs,
    levels: &[f64],
) -> anyhow::Result<Written> {
    let ts = cfg.control.period_s;
    let long = Duration::from_secs(30);
    let mask = AxisMask::only(a.axis.index()).context("no such axis")?;
    tool.wait_syncs(5, long)
        .await
        .context("no SYNC on the bus")?;
    tool.enable(mask, long).await.context("SYNC stopped")?;
    let progress = std::io::stderr().is_terminal();
    let mut shown = 0.0;
    let mut out = Vec::new();
    let interrupted = tokio::select! {
        _ = async {
            loop {
                let Ok(Some(m)) = tool.port.recv().await else { continue };
                let done = exciter.observe(&m, &mut out);
                for m in out.drain(..) {
                    tool.send(m).await;
                }
                if done {
                    return;
                }
                if progress && exciter.recorded_s() >= shown + 1.0 {
                    shown = exciter.recorded_s();
                    eprint!("\rexperiment: {shown:>8.2} s recorded");
                }
            }
        } => false,
        _ = shutdown_signal() => true,
    };
    if progress {
        eprintln!();
    }
    // Stop the axis whatever happened.
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: mask,
    })
    .await;
    let _ = tool.wait_syncs(2, long).await;
    let source = a.can.as_deref().map_or(
        format!("simulated plant ({}, in-memory bus)", a.sim_plant().name()),
        |i| format!("bus {i}"),
    );
    let mut comments = vec![
        (
            "torus experiment",
            format!(
                "axis {} loop {} {}",
                a.axis,
                a.lp,
                if a.lp == LoopKind::Velocity {
                    "open loop"
                } else {
                    "closed loop"
                }
            ),
        ),
        ("axis", a.axis.to_string()),
        ("sample_time_s", ts.to_string()),
        ("source", source),
        (
            "input",
            match a.input {
                _ if a.friction => "friction test: breakaway ramps, slides, reversal pulses".into(),
                InputArg::Prbs => format!("prbs amplitude {}", levels[0]),
                InputArg::Steps => {
                    format!("steps {levels:?} hold {} s rest {} s", a.hold, a.rest)
                }
            },
        ),
        ("velocity", "count-difference".to_string()),
        ("interrupted", interrupted.to_string()),
    ];
    let rows = exciter.rows();
    if a.friction {
        comments.push(("segment", torus::data::SEGMENT_CODES.to_string()));
        if let Some((b, l)) = exciter.friction_found() {
            comments.push(("ramps", format!("breakaway {b:.0} Hz, load {l:.0} Hz")));
        }
        torus::data::write_with_segments(&a.out, &comments, rows, exciter.segments())?;
    } else {
        torus::data::write(&a.out, &comments, rows)?;
    }
    Ok(Written {
        out: a.out.display().to_string(),
        samples: rows.len(),
        interrupted,
        failure: exciter.failure().map(ToString::to_string),
    })
}
