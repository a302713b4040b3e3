//! `torus bench`: throughput and latency figures.

use std::time::{Duration, Instant};

use anyhow::{Context, bail};

use clap::Args;
use serde_json::json;
use torus::report::{self, Overrides};
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::{ControllerKind, LoopController};
use torus_control::scenario::{self, TestKind};

use torus_nodes::bus::{CanBus, SocketCanBus};
use torus_nodes::plan::Attach;
use torus_nodes::system::RunningSystem;
use torus_protocol::Message;
use torus_protocol::can::{AxisMask, MountCommandKind, SetpointMode};

use super::{network_runtime, open_bus, print_json, runtime};

#[derive(Args)]
pub(crate) struct BenchArgs {
    #[arg(long)]
    json: bool,
    /// Controller updates per measurement.
    #[arg(long, default_value_t = 5_000_000)]
    iterations: u64,
    /// Stack cycles for the bus benchmark (both axes, stepped SYNC).
    #[arg(long, default_value_t = 5_000)]
    cycles: u32,
    /// Also run the bus benchmark on this SocketCAN interface.
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// Only the Zenoh bridge: CAN frame → subscriber latency with 1 and 50 subscribers, and
    /// CPU use at 100 Hz for two axes, over loopback TCP and over TLS with mutual TLS (ports
    /// 47950–47951, 47956–47957), each --runs times: the median and the spread of the runs
    /// (a machine's load moves these figures many times over: compare runs on a quiet one).
    #[arg(long)]
    bridge: bool,
    /// With --bridge: runs of each case (5 s each).
    #[arg(long, default_value_t = 5, requires = "bridge")]
    runs: usize,
    /// Only the Alpaca server: request latency of a state property (answered from the last
    /// status) and of a command (a telescope-service round trip to the mount node), over one
    /// keep-alive connection to a `torus sim` child (loopback ports 47960–47961).
    #[arg(long)]
    alpaca: bool,
    /// Only the web dashboard: CAN frame → browser latency (the sample's arrival in an
    /// event-stream reader, through bridge, Zenoh and the dashboard gateway) with 1 and 10
    /// readers (loopback ports 47952–47955). Frames go out at 10/s: the frame period dominates.
    #[arg(long)]
    web: bool,
    /// The subscribers' process of `--bridge` (started by it): this many subscribers.
    #[arg(long, hide = true)]
    subscribe: Option<usize>,
    #[arg(long, hide = true)]
    subscribe_connect: Vec<String>,
    #[arg(long, hide = true)]
    subscribe_prefix: Option<String>,
    #[arg(long, hide = true)]
    subscribe_period: Option<f64>,
    #[arg(long, hide = true)]
    subscribe_tls: Option<std::path::PathBuf>,
}

/// A loop controller whose every update is timed (for `torus bench`).
pub(crate) struct TimedUpdates<C> {
    inner: C,
    wall_s: Vec<f64>,
}

impl<C: LoopController> LoopController for TimedUpdates<C> {
    fn update(&mut self, reference: f64, measurement: f64) -> f64 {
        self.update_previewed(&[reference], measurement)
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
    fn track(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        self.inner.track(u_applied, reference, measurement)
    }
    fn take_over(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        self.inner.take_over(u_applied, reference, measurement)
    }
    fn kind(&self) -> ControllerKind {
        self.inner.kind()
    }
    fn preview_horizon(&self) -> usize {
        self.inner.preview_horizon()
    }
    fn set_encoder_angle(&mut self, angle: torus_control::encoder::EncoderAngle) {
        self.inner.set_encoder_angle(angle)
    }
    fn update_previewed(&mut self, future: &[f64], measurement: f64) -> f64 {
        let t = Instant::now();
        let u = self.inner.update_previewed(future, measurement);
        self.wall_s.push(t.elapsed().as_secs_f64());
        u
    }
}

/// Certificates for the TLS runs, in a directory removed afterwards.
struct BenchPki {
    dir: std::path::PathBuf,
}

impl BenchPki {
    fn make() -> anyhow::Result<Self> {
        use torus::certs::{Validity, issue, make_ca};
        let dir = std::env::temp_dir().join(format!("torus-bench-tls-{}", std::process::id()));
        let day = Validity {
            start: None,
            days: 1,
        };
        make_ca(&dir, day, true)?;
        issue(&dir, "bridge", &["127.0.0.1".into()], day, true)?;
        issue(&dir, "observer", &[], day, true)?;
        Ok(Self { dir })
    }
}

impl Drop for BenchPki {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Several runs of one case: each figure's median and range, and the deliveries summed.
fn summarise_runs(runs: &[serde_json::Value]) -> serde_json::Value {
    let figure = |f: &dyn Fn(&serde_json::Value) -> Option<f64>| {
        let mut v: Vec<f64> = runs.iter().filter_map(f).collect();
        v.sort_by(f64::total_cmp);
        let median = v.get(v.len() / 2).copied().unwrap_or(f64::NAN);
        json!({"median": median, "min": v.first(), "max": v.last()})
    };
    let sum = |k: &str| runs.iter().filter_map(|r| r[k].as_u64()).sum::<u64>();
    json!({
        "runs": runs.len(),
        "subscribers": runs.first().map(|r| r["subscribers"].clone()),
        "latency_p50_us": figure(&|r| r["latency_us"]["p50"].as_f64()),
        "latency_p99_us": figure(&|r| r["latency_us"]["p99"].as_f64()),
        "latency_max_us": figure(&|r| r["latency_us"]["max"].as_f64()),
        "process_cpu_pct": figure(&|r| r["process_cpu_pct"].as_f64()),
        "subscribers_cpu_pct": figure(&|r| r["subscribers_cpu_pct"].as_f64()),
        "deliveries": sum("deliveries"),
        "expected_deliveries": sum("expected_deliveries"),
        "publish_dropped": sum("publish_dropped"),
    })
}

/// What `torus bench` measured, by name.
type Figures = serde_json::Map<String, serde_json::Value>;

pub(crate) fn bench(cfg: &TorusConfig, a: &BenchArgs) -> anyhow::Result<()> {
    if a.subscribe.is_some() || a.bridge || a.web || a.alpaca {
        return bench_remote(cfg, a);
    }
    let n = a.iterations.max(1);
    let mut figures = Figures::new();
    bench_laws(cfg, n, &mut figures)?;
    bench_mpc(cfg, &mut figures)?;
    bench_telescope(cfg, n, &mut figures)?;
    bench_paper(cfg, &mut figures)?;
    bench_identification(cfg, &mut figures)?;
    let rt = runtime()?;
    // Stepped: the processing chain as fast as it goes (latency, cycles/s). Real time: 3 s at
    // the 10 ms period, for the frames per cycle and bus load the mount will see.
    let stack = rt.block_on(bench_stack(cfg, None, a.cycles, false))?;
    figures.insert("stack_memory_stepped".into(), stack);
    let stack = rt.block_on(bench_stack(cfg, None, 300, true))?;
    figures.insert("stack_memory_real_time".into(), stack);
    if let Some(iface) = &a.can {
        let stack = rt.block_on(bench_stack(cfg, Some(iface), a.cycles, false))?;
        figures.insert(format!("stack_{iface}_stepped"), stack);
        let stack = rt.block_on(bench_stack(cfg, Some(iface), 300, true))?;
        figures.insert(format!("stack_{iface}_real_time"), stack);
    }
    if a.json {
        return print_json(&figures);
    }
    for (k, v) in &figures {
        match v.as_f64() {
            Some(x) => println!("{k:<36} {x:>14.1}"),
            None if v.is_object() => println!("{k:<36} {}", serde_json::to_string_pretty(v)?),
            None => println!("{k:<36} {v:>14}"),
        }
    }
    Ok(())
}

/// `torus bench --subscribe N | --bridge | --web | --alpaca`: the benchmarks across a network.
fn bench_remote(cfg: &TorusConfig, a: &BenchArgs) -> anyhow::Result<()> {
    if let Some(n) = a.subscribe {
        let prefix = a
            .subscribe_prefix
            .clone()
            .unwrap_or_else(|| cfg.bridge.prefix.clone());
        let o = torus::remote::bench_client(
            a.subscribe_connect.clone(),
            prefix,
            a.subscribe_tls.as_deref(),
        );
        let period = a.subscribe_period.unwrap_or(cfg.control.period_s);
        return network_runtime()?.block_on(torus::remote::bench_subscribers(&o, n, period));
    }
    if a.bridge {
        let rt = network_runtime()?;
        use torus::remote::BenchReaders;
        let pki = BenchPki::make()?;
        let mut out = serde_json::Map::new();
        for (name, subscribers, port, tls) in [
            ("tcp_1_subscriber", 1, 47_950, None),
            ("tcp_50_subscribers", 50, 47_951, None),
            ("tls_1_subscriber", 1, 47_956, Some(pki.dir.as_path())),
            ("tls_50_subscribers", 50, 47_957, Some(pki.dir.as_path())),
        ] {
            let mut runs = Vec::new();
            for k in 0..a.runs.max(1) {
                eprint!("\r{name}: run {} of {}", k + 1, a.runs.max(1));
                runs.push(rt.block_on(torus::remote::bench_bridge(
                    cfg,
                    BenchReaders::Zenoh(subscribers),
                    5.0,
                    port,
                    tls,
                ))?);
            }
            eprintln!();
            out.insert(name.into(), summarise_runs(&runs));
        }
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    if a.web {
        let rt = network_runtime()?;
        use torus::remote::BenchReaders;
        let one = rt.block_on(torus::remote::bench_bridge(
            cfg,
            BenchReaders::Web {
                clients: 1,
                port: 47_953,
            },
            10.0,
            47_952,
            None,
        ))?;
        let ten = rt.block_on(torus::remote::bench_bridge(
            cfg,
            BenchReaders::Web {
                clients: 10,
                port: 47_955,
            },
            10.0,
            47_954,
            None,
        ))?;
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({"web_1_reader": one, "web_10_readers": ten}))?
        );
        return Ok(());
    }
    if a.alpaca {
        let out = bench_alpaca(2000, 300)?;
        if a.json {
            print_json(&out)?;
        } else {
            println!("{}", serde_json::to_string_pretty(&out)?);
        }
        return Ok(());
    }
    Ok(())
}

/// Every law's update, and 60 s of the position loop simulated with each.
fn bench_laws(cfg: &TorusConfig, n: u64, figures: &mut Figures) -> anyhow::Result<()> {
    use std::hint::black_box;
    for kind in ControllerKind::PAPER {
        let b = cfg.loop_build(Axis::Ascension, LoopKind::Position, kind);
        let (mut c, _) = cfg.controller(&b)?;
        let start = Instant::now();
        let mut y = 0.0;
        for k in 0..n {
            let u = c.update(black_box(90.0), black_box(y));
            y = black_box(u * 1e-9 + (k % 7) as f64 * 1e-3);
        }
        let secs = start.elapsed().as_secs_f64();
        figures.insert(
            format!("{}_updates_per_s", kind.name()),
            json!(n as f64 / secs),
        );
        figures.insert(
            format!("{}_ns_per_update", kind.name()),
            json!(secs * 1e9 / n as f64),
        );
    }
    for kind in ControllerKind::ALL {
        let b = cfg.loop_build(Axis::Ascension, LoopKind::Position, kind);
        let (mut c, _) = cfg.controller(&b)?;
        let mut spec = cfg.scenario(&b, TestKind::Tracking);
        spec.duration_s = 60.0;
        let model = cfg.axis(Axis::Ascension).model;
        let start = Instant::now();
        let tr = scenario::simulate(&spec, &model, &mut c)?;
        let secs = start.elapsed().as_secs_f64();
        black_box(&tr);
        figures.insert(
            format!("position_60s_{}_wall_ms", kind.name()),
            json!(secs * 1e3),
        );
        figures.insert(
            format!("position_60s_{}_realtime_factor", kind.name()),
            json!(60.0 / secs),
        );
    }
    Ok(())
}

/// MPC: wall time of every update (observer + QP solve) over long runs of both loops with
/// a load step, which is when the constraints are active; measured as on a node (whole
/// counts, edge-timed).
fn bench_mpc(cfg: &TorusConfig, figures: &mut Figures) -> anyhow::Result<()> {
    for lp in LoopKind::ALL {
        let mut b = cfg.loop_build(Axis::Ascension, lp, ControllerKind::Mpc);
        b.measurement.quantise = true;
        let (c, _) = cfg.controller(&b)?;
        let mut spec = cfg.scenario(&b, TestKind::Disturbance);
        spec.measurement.quantise = true;
        if lp == LoopKind::Velocity {
            // 100 repetitions' worth of updates.
            spec.duration_s *= 100.0;
            spec.load = spec.load.map(|l| torus_control::scenario::LoadStep {
                at_s: spec.duration_s / 2.0,
                ..l
            });
        }
        let mut timed = TimedUpdates {
            inner: c,
            wall_s: Vec::new(),
        };
        scenario::simulate(&spec, &cfg.axis(Axis::Ascension).model, &mut timed)?;
        let mut w = std::mem::take(&mut timed.wall_s);
        w.sort_by(f64::total_cmp);
        let at = |p: f64| w[((w.len() - 1) as f64 * p).round() as usize] * 1e6;
        figures.insert(
            format!("mpc_{lp}_update_us"),
            json!({"n": w.len(), "p50": at(0.5), "p99": at(0.99), "max": at(1.0), "fallbacks": timed.inner.fallbacks()}),
        );
    }
    Ok(())
}

/// The telescope layer: one full SOFA pointing (ICRS → observed; the mount node does one
/// per second), one inverse kinematics, one working-area check of a target.
fn bench_telescope(cfg: &TorusConfig, n: u64, figures: &mut Figures) -> anyhow::Result<()> {
    use std::hint::black_box;
    {
        use torus_control::astro::{Star, Utc, observe};
        let utc = Utc::parse_rfc3339("2026-12-12T03:00:00Z")?;
        let star = Star::at(5.919_529, 7.407_064);
        let reps = (n / 1000).clamp(100, 10_000);
        let start = Instant::now();
        for k in 0..reps {
            black_box(observe(
                &cfg.site,
                utc.plus_seconds(k as f64),
                black_box(&star),
            )?);
        }
        figures.insert(
            "pointing_observe_us".into(),
            json!(start.elapsed().as_secs_f64() * 1e6 / reps as f64),
        );
        let g = cfg.mount.geometry;
        let q = torus_control::kinematics::JointAngles {
            theta1_deg: -60.0,
            theta2_deg: 60.0,
        };
        let p = torus_control::kinematics::forward(&g, q);
        let start = Instant::now();
        for _ in 0..n {
            black_box(torus_control::kinematics::inverse(
                &g,
                black_box(p),
                torus_control::kinematics::Branch::Positive,
            )?);
        }
        figures.insert(
            "kinematics_inverse_ns".into(),
            json!(start.elapsed().as_secs_f64() * 1e9 / n as f64),
        );
        let area = cfg.mount.working_area();
        let start = Instant::now();
        for k in 0..reps {
            let _ = black_box(area.pose_for(black_box(-30.0 + (k % 60) as f64), 10.0, None));
        }
        figures.insert(
            "working_area_target_check_us".into(),
            json!(start.elapsed().as_secs_f64() * 1e6 / reps as f64),
        );
    }
    Ok(())
}

/// The paper's sixteen scenarios, and which build measured them.
fn bench_paper(cfg: &TorusConfig, figures: &mut Figures) -> anyhow::Result<()> {
    use std::hint::black_box;
    let start = Instant::now();
    for kind in ControllerKind::PAPER {
        for axis in Axis::ALL {
            for lp in LoopKind::ALL {
                for test in [TestKind::Tracking, TestKind::Disturbance] {
                    black_box(report::run(
                        cfg,
                        &cfg.loop_build(axis, lp, kind),
                        test,
                        Overrides::default(),
                    )?);
                }
            }
        }
    }
    figures.insert(
        "paper_16_scenarios_wall_ms".into(),
        json!(start.elapsed().as_secs_f64() * 1e3),
    );
    figures.insert(
        "build_profile".into(),
        json!(if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        }),
    );
    Ok(())
}

/// Identification of 10⁵ samples (steps 50–350 kHz on the ascension model, exact data).
fn bench_identification(cfg: &TorusConfig, figures: &mut Figures) -> anyhow::Result<()> {
    {
        use torus_control::identify::{Dataset, IdOptions, identify, simulate_tf};
        let m = cfg.axis(Axis::Ascension).model;
        let mut u = Vec::with_capacity(100_000);
        while u.len() < 100_000 {
            for level in [50e3, 150e3, 250e3, 350e3, 100e3] {
                u.extend(std::iter::repeat_n(level, 200));
                u.extend(std::iter::repeat_n(0.0, 100));
            }
        }
        u.truncate(100_000);
        let y = simulate_tf(&m.velocity_tf(), cfg.control.period_s, &u)?;
        let data = Dataset {
            ts: cfg.control.period_s,
            u,
            y,
        };
        let start = Instant::now();
        let id = identify(&data, IdOptions::default())?;
        figures.insert(
            "identify_1e5_samples_ms".into(),
            json!(start.elapsed().as_secs_f64() * 1e3),
        );
        figures.insert("identify_1e5_iterations".into(), json!(id.iterations));
    }
    Ok(())
}

/// Bits on the wire of a classic 11-bit data frame with `n` data bytes: 47 fixed bits
/// (SOF, id, control, CRC, ACK, EOF, intermission) + 8n, plus worst-case stuffing of the
/// 34 + 8n stuffable bits (one stuff bit per 4 after the first).
fn frame_bits(n: usize, worst_case: bool) -> f64 {
    let data = 8 * n;
    let stuff = if worst_case { (34 + data - 1) / 4 } else { 0 };
    (47 + data + stuff) as f64
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Latency from an axis' encoder sample to its drive command (as a bus observer sees them),
/// and frames/bus load per cycle, over `cycles` stepped cycles of both axes moving.
///
/// `real_time`: SYNC from the period timer (heartbeats then arrive at their true rate relative
/// to cycles, so frames per cycle and bus load are the mount's); otherwise stepped.
async fn bench_stack(
    cfg: &TorusConfig,
    iface: Option<&str>,
    cycles: u32,
    real_time: bool,
) -> anyhow::Result<serde_json::Value> {
    let plant = cfg.plant_sim(torus_config::Plant::Paper)?.shared();
    let mut plan = cfg.node_plan(!real_time, None)?;
    if real_time {
        plan.timing.timers = torus_nodes::timer::Timers::HighResolution;
    }
    match iface {
        None => {
            bench_on(
                cfg,
                RunningSystem::spawn(plan, plant),
                cycles,
                "memory",
                real_time,
            )
            .await
        }
        Some(i) => {
            let name = i.to_string();
            open_bus(i)?;
            let attach: Attach<SocketCanBus> =
                std::sync::Arc::new(move || SocketCanBus::open(&name));
            bench_on(
                cfg,
                RunningSystem::spawn_on(plan, plant, attach)?,
                cycles,
                i,
                real_time,
            )
            .await
        }
    }
}

async fn bench_on<B: CanBus + 'static>(
    cfg: &TorusConfig,
    sys: RunningSystem<B>,
    cycles: u32,
    bus: &str,
    real_time: bool,
) -> anyhow::Result<serde_json::Value> {
    let sync_label = if real_time { "real-time" } else { "stepped" };
    let ids = cfg.bus.nodes;
    let mut tool = sys.tool(ids.tool)?;
    let long = Duration::from_secs(30);
    tool.wait_syncs(5, long).await.context("no SYNC")?;
    tool.enable(AxisMask::BOTH, long)
        .await
        .context("SYNC stopped")?;
    for node in [ids.ascension.controller, ids.declination.controller] {
        tool.send(Message::Setpoint {
            node,
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 5.0,
        })
        .await;
    }
    tool.wait_syncs(10, long).await.context("SYNC stopped")?;
    let enc = [ids.ascension.encoder, ids.declination.encoder];
    let drv = [ids.ascension.driver, ids.declination.driver];
    let mut sample_at: [Option<(u16, tokio::time::Instant)>; 2] = [None, None];
    let mut latencies = Vec::with_capacity(2 * cycles as usize);
    let mut frames = 0u64;
    let mut bits_nominal = 0.0;
    let mut bits_worst = 0.0;
    let mut seen = 0u32;
    let started = tokio::time::Instant::now();
    while seen < cycles {
        let frame = match tokio::time::timeout(long, tool.port.bus.recv()).await {
            Ok(Ok(f)) => f,
            Ok(Err(e)) if e.is_fatal() => return Err(e.into()),
            Ok(Err(_)) => continue,
            Err(_) => bail!("bus went quiet"),
        };
        let now = tokio::time::Instant::now();
        frames += 1;
        bits_nominal += frame_bits(frame.data().len(), false);
        bits_worst += frame_bits(frame.data().len(), true);
        match Message::decode(&frame) {
            Ok(Message::Sync { .. }) => seen += 1,
            Ok(Message::EncoderSample { node, seq, .. }) => {
                if let Some(i) = enc.iter().position(|e| *e == node) {
                    sample_at[i] = Some((seq, now));
                }
            }
            Ok(Message::DriveCommand { node, seq, .. }) => {
                if let Some(i) = drv.iter().position(|d| *d == node)
                    && let Some((s, t)) = sample_at[i]
                    && s == seq
                {
                    latencies.push(now.duration_since(t).as_secs_f64() * 1e6);
                }
            }
            _ => {}
        }
    }
    let wall = started.elapsed().as_secs_f64();
    // Disable before stopping the nodes, or the drives' watchdogs fault (rightly) on the way out.
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, long).await;
    let report = sys.shutdown().await;
    // SYNC → drive command inside each controller, and SYNC → command applied at each drive.
    let inside: Vec<_> = report
        .controllers
        .iter()
        .flatten()
        .map(|c| c.timing.cycle)
        .collect();
    let at_drive: Vec<_> = report
        .drivers
        .iter()
        .flatten()
        .map(|d| d.timing.cycle)
        .collect();
    latencies.sort_by(f64::total_cmp);
    // The observer does not hear its own frames; every node's frames reach it.
    let per_cycle = frames as f64 / f64::from(cycles);
    let period = cfg.control.period_s;
    let load = |bitrate: f64, bits: f64| 100.0 * bits / f64::from(cycles) / (bitrate * period);
    Ok(json!({
        "bus": bus,
        "sync": sync_label,
        "cycles": cycles,
        "wall_s": wall,
        "cycles_per_s": f64::from(cycles) / wall,
        "controller_sync_to_command_us": inside,
        "drive_sync_to_applied_us": at_drive,
        "observer_latency_us": {"p50": percentile(&latencies, 0.5), "p99": percentile(&latencies, 0.99), "max": latencies.last(), "n": latencies.len()},
        "frames_per_cycle": per_cycle,
        "bits_per_cycle": {"nominal": bits_nominal / f64::from(cycles), "worst_case_stuffing": bits_worst / f64::from(cycles)},
        "bus_load_pct": {
            "1000kbit": {"nominal": load(1e6, bits_nominal), "worst": load(1e6, bits_worst)},
            "500kbit": {"nominal": load(5e5, bits_nominal), "worst": load(5e5, bits_worst)},
        },
    }))
}

/// Percentiles of request latencies, ms.
fn latency_figures(mut ms: Vec<f64>) -> serde_json::Value {
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() as f64 * q) as usize).min(ms.len() - 1)];
    json!({"requests": ms.len(), "p50_ms": at(0.5), "p99_ms": at(0.99), "max_ms": at(1.0)})
}

/// One request on a keep-alive connection; the response's body.
fn alpaca_request(
    s: &mut std::io::BufReader<std::net::TcpStream>,
    method: &str,
    path: &str,
    body: &str,
) -> anyhow::Result<String> {
    use std::io::{BufRead, Read, Write};
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/x-www-form-urlencoded\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.get_mut().write_all(head.as_bytes())?;
    let mut len = 0usize;
    loop {
        let mut line = String::new();
        if s.read_line(&mut line)? == 0 {
            bail!("the server closed the connection");
        }
        let l = line.trim_end();
        if l.is_empty() {
            break;
        }
        if let Some((k, v)) = l.split_once(':')
            && k.eq_ignore_ascii_case("content-length")
        {
            len = v.trim().parse()?;
        }
    }
    let mut out = vec![0u8; len];
    s.read_exact(&mut out)?;
    Ok(String::from_utf8(out)?)
}

/// `torus bench --alpaca`: a `torus sim` child with its Alpaca server; `gets` state reads and
/// `puts` commands (Unpark: a round trip to the mount node and back) on one connection.
fn bench_alpaca(gets: usize, puts: usize) -> anyhow::Result<serde_json::Value> {
    use std::io::BufRead;
    let exe = std::env::current_exe().context("this executable")?;
    let mut child = std::process::Command::new(exe)
        .args([
            "sim",
            "--duration",
            "600",
            "--setpoint",
            "ascension:stop:0",
            "--setpoint",
            "declination:stop:0",
            "--zenoh-listen",
            "tcp/127.0.0.1:47960",
            "--alpaca-listen",
            "127.0.0.1:47961",
            "--alpaca-discovery",
            "off",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .context("starting torus sim")?;
    let result = (|| {
        let stderr = child.stderr.take().context("stderr")?;
        let mut lines = std::io::BufReader::new(stderr).lines();
        loop {
            match lines.next() {
                Some(Ok(l)) if l.contains("Alpaca server listening") => break,
                Some(Ok(_)) => {}
                _ => bail!("torus sim ended before its Alpaca server listened"),
            }
        }
        std::thread::spawn(move || for _ in lines {});
        let tcp = std::net::TcpStream::connect("127.0.0.1:47961")?;
        tcp.set_nodelay(true)?;
        let mut s = std::io::BufReader::new(tcp);
        let base = "/api/v1/telescope/0";
        let deadline = Instant::now() + Duration::from_secs(60);
        while !alpaca_request(
            &mut s,
            "PUT",
            &format!("{base}/connected"),
            "Connected=True&ClientID=1",
        )?
        .contains("\"ErrorNumber\":0")
        {
            if Instant::now() > deadline {
                bail!("the Alpaca server never heard the mount");
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        let mut time =
            |n: usize, method: &str, path: &str, body: &str| -> anyhow::Result<Vec<f64>> {
                let mut ms = Vec::with_capacity(n);
                for _ in 0..n {
                    let t = Instant::now();
                    let r = alpaca_request(&mut s, method, path, body)?;
                    ms.push(t.elapsed().as_secs_f64() * 1e3);
                    if !r.contains("\"ErrorNumber\":0") {
                        bail!("{path}: {r}");
                    }
                }
                Ok(ms)
            };
        let get = time(
            gets,
            "GET",
            &format!("{base}/rightascension?ClientID=1"),
            "",
        )?;
        let put = time(puts, "PUT", &format!("{base}/unpark"), "ClientID=1")?;
        Ok(json!({
            "alpaca_get_rightascension": latency_figures(get),
            "alpaca_put_unpark_round_trip": latency_figures(put),
            "note": "loopback, one keep-alive connection; the PUT goes gateway → Zenoh → bridge → bus → mount node and back",
        }))
    })();
    let _ = child.kill();
    let _ = child.wait();
    result
}
