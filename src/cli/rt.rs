//! `torus rt check`: commissioning a box's timing — the node loop run on this machine at the
//! configured period and `[realtime]` policy, optionally beside a CPU hog on every core, with
//! the host's own floor measured beside it the way cyclictest does, and a verdict.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use serde::Serialize;
use torus_config::TorusConfig;
use torus_nodes::realtime::{ControlKind, ControlThread, Granted, cpu_hogs, timer_latency};
use torus_nodes::system::{RunningSystem, SystemReport};
use torus_nodes::timer::Timers;
use torus_nodes::timing::{TimingReport, TimingSummary};
use torus_protocol::Message;
use torus_protocol::can::{AxisMask, MountCommandKind, SetpointMode};

use super::{network_runtime, print_json};

#[derive(Args)]
pub(crate) struct RtArgs {
    #[command(subcommand)]
    command: RtCommand,
}

#[derive(Subcommand)]
enum RtCommand {
    /// Run the node loop here for a while and judge its timing against `[realtime]`.
    Check(RtCheckArgs),
}

#[derive(Args)]
#[command(
    after_help = "Every node of both axes (encoders, drivers, controllers, SYNC) runs on \
    the simulated telescope in this process, on a thread with the configured policy, as on \
    the mount: real-time SYNC every period, wall-clock supervision. Both axes are enabled and \
    tracking. Beside it a thread at SYNC's priority sleeps to each period and records how late \
    it wakes: the host's own floor (what cyclictest measures), with nothing of ours in the way. \
    The verdict: PASS when nothing faulted, SYNC → drive command stayed within \
    realtime.cycle_budget_us at p99.99 and no command missed its cycle; otherwise what \
    failed, and what to grant or tune (docs/realtime.md).\n\n\
    Examples:\n  \
    torus rt check                       # a minute, quiet\n  \
    torus rt check --load --duration 600 # ten minutes beside a CPU hog on every core\n  \
    torus rt check --duration 10 --json"
)]
struct RtCheckArgs {
    /// How long to run, s.
    #[arg(long, default_value_t = 60.0)]
    duration: f64,
    /// Also load every core with a CPU hog of normal priority (spinning over 8 MiB).
    #[arg(long)]
    load: bool,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(cfg: &TorusConfig, a: RtArgs) -> anyhow::Result<()> {
    match a.command {
        RtCommand::Check(c) => {
            if !(c.duration.is_finite() && (1.0..=86_400.0).contains(&c.duration)) {
                bail!("--duration must be 1..=86400 s, got {}", c.duration);
            }
            let report = network_runtime()?.block_on(check(cfg, &c))?;
            if c.json {
                print_json(&report)?;
            } else {
                print!("{}", report.text());
            }
            if report.verdict == Verdict::Fail {
                bail!(
                    "the node loop does not hold its timing here: {}",
                    report.reasons.join("; ")
                );
            }
            Ok(())
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
enum Verdict {
    Pass,
    Fail,
}

/// One node's figures.
#[derive(Serialize)]
struct NodeFigures {
    node: String,
    timing: TimingReport,
}

#[derive(Serialize)]
struct CheckReport {
    duration_s: f64,
    loaded: bool,
    cores: usize,
    period_us: f64,
    budget_us: f64,
    realtime: Granted,
    cycles: u32,
    faults: Vec<String>,
    /// Cycles in which a law ran out of its budget and applied its bounded-time fallback.
    law_fallbacks: u64,
    /// The host's floor: a timer thread at SYNC's priority, how late it woke.
    timer: TimingSummary,
    /// SYNC → drive command applied, the worst of the two drives.
    path: TimingSummary,
    nodes: Vec<NodeFigures>,
    verdict: Verdict,
    reasons: Vec<String>,
}

async fn check(cfg: &TorusConfig, a: &RtCheckArgs) -> anyhow::Result<CheckReport> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let stop = Arc::new(AtomicBool::new(false));
    let hogs = if a.load {
        cpu_hogs(cores, stop.clone())
    } else {
        Vec::new()
    };
    let period = Duration::from_secs_f64(cfg.control.period_s);
    let timer = timer_latency(&cfg.realtime, ControlKind::Sync, period, stop.clone())
        .context("starting the timer thread")?;
    let control = ControlThread::start("torus-nodes", &cfg.realtime, ControlKind::AllNodes)
        .context("starting the nodes' thread")?;
    let mut plan = cfg.node_plan(false, None)?;
    plan.timing.timers = Timers::HighResolution;
    let sys = RunningSystem::spawn_in(
        control.handle(),
        plan,
        cfg.plant_sim(torus_config::Plant::Paper)?.shared(),
    );
    let ids = cfg.bus.nodes;
    let mut tool = sys.tool_outside(ids.tool)?;
    let long = Duration::from_secs(30);
    tool.wait_syncs(5, long)
        .await
        .context("no SYNC from the nodes")?;
    tool.enable(AxisMask::BOTH, long)
        .await
        .context("SYNC stopped")?;
    // Both axes working, as when tracking: RA at the sidereal rate, Dec holding a slow drift.
    for (axis, rate) in [(0, cfg.scenario.sidereal_rate_deg_s), (1, 0.01)] {
        tool.send(Message::Setpoint {
            node: ids.axis(axis).controller,
            mode: SetpointMode::Velocity,
            seq: 1,
            value: rate as f32,
        })
        .await;
    }
    let mut faults = Vec::new();
    let mut cycles = 0u32;
    let mut first_sync: Option<u32> = None;
    let mut live = (!a.json).then(torus::live::LiveLine::stderr);
    let until = tokio::time::Instant::now() + Duration::from_secs_f64(a.duration);
    let started = tokio::time::Instant::now();
    while tokio::time::Instant::now() < until {
        let Ok(Ok(Some(m))) = tokio::time::timeout_at(until, tool.port.recv()).await else {
            continue;
        };
        match m {
            // From SYNC's cycle number: this reader at normal priority may miss a frame.
            Message::Sync { cycle } => {
                let first = *first_sync.get_or_insert(cycle);
                cycles = cycle.wrapping_sub(first).wrapping_add(1);
            }
            Message::Fault { node, code, detail } => {
                faults.push(format!("{} {code:?} (detail {detail})", ids.key_name(node)));
            }
            _ => {}
        }
        if let Some(l) = &mut live
            && l.due()
        {
            l.show(&format!(
                "rt check: {:.0} of {:.0} s, {cycles} cycles, {} faults{}",
                started.elapsed().as_secs_f64(),
                a.duration,
                faults.len(),
                if a.load { ", every core loaded" } else { "" }
            ));
        }
    }
    if let Some(l) = &mut live {
        l.finish(&format!(
            "rt check: {cycles} cycles, {} faults",
            faults.len()
        ));
    }
    // Disable before stopping, or the watchdogs fault (rightly) on the way out.
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, long).await;
    let report = sys.shutdown().await;
    stop.store(true, Ordering::Relaxed);
    let timer = timer
        .join()
        .map_err(|_| anyhow::anyhow!("the timer thread panicked"))?
        .summary();
    for h in hogs {
        let _ = h.join();
    }
    let nodes = node_figures(&report);
    let law_fallbacks = report
        .controllers
        .iter()
        .flatten()
        .map(|c| c.law_fallbacks)
        .sum();
    let budget_us = cfg.realtime.cycle_budget().as_secs_f64() * 1e6;
    let path = worst_path(&report);
    let period_us = period.as_secs_f64() * 1e6;
    let mut reasons = Vec::new();
    if !faults.is_empty() {
        reasons.push(format!("{} faults: {}", faults.len(), faults.join(", ")));
    }
    if path.p9999_us.is_some_and(|p| p > budget_us) {
        reasons.push(format!(
            "SYNC → drive command p99.99 {:.0} µs is over the {budget_us:.0} µs budget",
            path.p9999_us.unwrap_or(0.0)
        ));
    }
    if path.max_us.is_some_and(|m| m >= period_us) {
        reasons.push(format!(
            "a drive command came {:.1} ms after its SYNC: past the next cycle",
            path.max_us.unwrap_or(0.0) / 1e3
        ));
    }
    if path.n == 0 {
        reasons.push("no drive command was applied".into());
    }
    let g = control.granted().clone();
    Ok(CheckReport {
        duration_s: a.duration,
        loaded: a.load,
        cores,
        period_us,
        budget_us,
        realtime: g,
        cycles,
        faults,
        law_fallbacks,
        timer,
        path,
        nodes,
        verdict: if reasons.is_empty() {
            Verdict::Pass
        } else {
            Verdict::Fail
        },
        reasons,
    })
}

fn node_figures(r: &SystemReport) -> Vec<NodeFigures> {
    let mut out = Vec::new();
    let axes = ["ascension", "declination"];
    for (i, axis) in axes.iter().enumerate() {
        let mut push = |kind: &str, t: Option<TimingReport>| {
            if let Some(timing) = t {
                out.push(NodeFigures {
                    node: format!("{axis} {kind}"),
                    timing,
                });
            }
        };
        push(
            "encoder",
            r.encoders.get(i).and_then(|e| e.map(|e| e.timing)),
        );
        push(
            "controller",
            r.controllers.get(i).and_then(|c| c.map(|c| c.timing)),
        );
        push("driver", r.drivers.get(i).and_then(|d| d.map(|d| d.timing)));
    }
    if let Some(s) = &r.sync {
        out.push(NodeFigures {
            node: "sync".into(),
            timing: s.timing,
        });
    }
    out
}

/// SYNC → command applied at the drive, the worse of the two by p99.99 (then by maximum).
fn worst_path(r: &SystemReport) -> TimingSummary {
    r.drivers
        .iter()
        .flatten()
        .map(|d| d.timing.cycle)
        .max_by(|a, b| {
            let key = |s: &TimingSummary| (s.p9999_us.unwrap_or(0.0), s.max_us.unwrap_or(0.0));
            key(a)
                .partial_cmp(&key(b))
                .unwrap_or(std::cmp::Ordering::Equal)
        })
        .unwrap_or_default()
}

fn us(v: Option<f64>) -> String {
    match v {
        None => "—".into(),
        Some(v) if v >= 1000.0 => format!("{:.2} ms", v / 1e3),
        Some(v) => format!("{v:.0} µs"),
    }
}

fn row(what: &str, s: &TimingSummary) -> String {
    format!(
        "  {what:<30} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}\n",
        us(s.p50_us),
        us(s.p99_us),
        us(s.p999_us),
        us(s.p9999_us),
        us(s.max_us),
        s.over_budget
    )
}

impl CheckReport {
    fn text(&self) -> String {
        let g = &self.realtime;
        let mut t = format!(
            "torus rt check: {:.0} s, period {:.0} µs, budget {:.0} µs, {} core(s){}\n\
             control thread: {}{}{}\n",
            self.duration_s,
            self.period_us,
            self.budget_us,
            self.cores,
            if self.loaded {
                ", every core loaded"
            } else {
                ", quiet"
            },
            g.scheduling,
            if g.memory_locked {
                ", memory locked"
            } else {
                ""
            },
            g.cpus
                .as_ref()
                .map_or(String::new(), |c| format!(", CPUs {c:?}")),
        );
        for r in &g.refused {
            t.push_str(&format!("  not granted: {r}\n"));
        }
        t.push_str(&format!(
            "\n  {:<30} {:>9} {:>9} {:>9} {:>9} {:>9} {:>7}\n",
            "", "p50", "p99", "p99.9", "p99.99", "max", "over"
        ));
        t.push_str(&row("host timer (floor)", &self.timer));
        t.push_str(&row("SYNC → drive command", &self.path));
        for n in &self.nodes {
            t.push_str(&row(&format!("{} wake", n.node), &n.timing.wake));
            if n.timing.cycle.n > 0 {
                t.push_str(&row(&format!("{} cycle", n.node), &n.timing.cycle));
            }
        }
        t.push_str(&format!(
            "\n{} cycles, {} faults, {} law fallbacks\nverdict: {}\n",
            self.cycles,
            self.faults.len(),
            self.law_fallbacks,
            match self.verdict {
                Verdict::Pass => "PASS".to_string(),
                Verdict::Fail => format!("FAIL — {}", self.reasons.join("; ")),
            }
        ));
        t
    }
}
