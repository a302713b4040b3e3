//! `torus experiment`: excite one axis and log its response.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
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
    torus experiment --axis ascension --loop position --sim --levels 10,30,-20 --hold 30 --out pos.csv\n\n\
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
        return print_json(&out);
    }
    println!("{} samples written to {}", out.samples, out.out);
    Ok(())
}

fn check(cfg: &TorusConfig, a: &ExperimentCliArgs, levels: &[f64]) -> anyhow::Result<()> {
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
            let sys =
                RunningSystem::spawn(plan, cfg.plant_sim(torus_config::Plant::Paper)?.shared());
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
    let source = a
        .can
        .as_deref()
        .map_or("simulated plant (in-memory bus)".to_string(), |i| {
            format!("bus {i}")
        });
    let comments = [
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
    torus::data::write(&a.out, &comments, rows)?;
    Ok(Written {
        out: a.out.display().to_string(),
        samples: rows.len(),
        interrupted,
    })
}
