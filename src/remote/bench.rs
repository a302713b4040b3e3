//! `torus bench --bridge` and `--web`: what the campus link costs, measured.

use std::time::Duration;

use anyhow::Context;
use serde_json::json;
use torus_protocol::can::SetpointMode;
use torus_protocol::remote::{AxisStateMsg, Payload};

use super::{ClientOptions, bridge_session, run_bridge};
use torus_bridge::Session;
use torus_bridge::client::KeySpace;
use torus_config::TorusConfig;

/// `torus bench --bridge`: latency from a CAN frame on the in-memory bus to a Zenoh
/// subscriber's callback (loopback TCP), with `subscribers` sessions listening in a process
/// of their own (as clients are: in one process they would share Zenoh's runtime threads
/// with the bridge, and their CPU would count as its), and each process's CPU use while both
/// axes report at 100 Hz.
///
/// Who reads the telemetry in [`bench_bridge`]: Zenoh subscribers, or browsers of the web
/// dashboard (server-sent events from a `torus web` gateway on `port`, itself a Zenoh client).
#[derive(Debug, Clone, Copy)]
pub enum BenchReaders {
    Zenoh(usize),
    Web { clients: usize, port: u16 },
}

pub async fn bench_bridge(
    cfg: &TorusConfig,
    readers: BenchReaders,
    seconds: f64,
    port: u16,
    tls: Option<&std::path::Path>,
) -> anyhow::Result<serde_json::Value> {
    use torus_nodes::bus::MemoryHub;
    let hub = MemoryHub::new(4096);
    let scheme = if tls.is_some() { "tls" } else { "tcp" };
    let ep = format!("{scheme}/127.0.0.1:{port}");
    let session = bench_session(cfg, &ep, tls).await?;
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let bcfg = cfg.clone();
    let bus = hub.attach();
    let bridge = tokio::spawn(async move {
        let mut rx = stop_rx;
        run_bridge(&bcfg, bus, session, async move {
            let _ = rx.wait_for(|s| *s).await;
        })
        .await
    });
    let o = bench_client(vec![ep], cfg.bridge.prefix.clone(), tls);
    // Send instants by cycle, shared with the subscribers' callbacks.
    let sent: std::sync::Arc<std::sync::Mutex<std::collections::HashMap<u32, std::time::Instant>>> =
        Default::default();
    let lat: std::sync::Arc<std::sync::Mutex<Vec<f64>>> = Default::default();
    let mut browsers = Vec::new();
    let period = cfg.control.period_s;
    let subscribers = match readers {
        BenchReaders::Zenoh(n) => n.max(1),
        BenchReaders::Web { .. } => 0,
    };
    if let BenchReaders::Web { clients, port } = readers {
        browsers = bench_web_readers(&o, clients.max(1), port, period, &sent, &lat).await?;
    }
    let mut crowd = match subscribers {
        0 => None,
        n => Some(SubscriberProcess::spawn(&o, n, period, tls).await?),
    };
    // Let the subscriptions reach the bridge before measuring.
    let mut port_tool = torus_nodes::node::Port::new(hub.attach(), cfg.bus.nodes.tool);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let cpu0 = process_cpu_s();
    let wall0 = std::time::Instant::now();
    let cycles = (seconds / period).round() as u32;
    let ids = cfg.bus.nodes;
    // When each axis's telemetry frame went onto the bus: the frame its state answers.
    let mut telemetry_sent: Vec<[Option<std::time::SystemTime>; 2]> =
        vec![[None; 2]; cycles as usize + 1];
    if let Some(c) = &mut crowd {
        c.go().await?;
    }
    publish_cycles(
        &mut port_tool,
        ids,
        cycles,
        period,
        &sent,
        &mut telemetry_sent,
    )
    .await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let wall = wall0.elapsed().as_secs_f64();
    let cpu = process_cpu_s() - cpu0;
    let _ = stop_tx.send(true);
    let report = bridge.await.context("bridge task")??;
    for b in browsers {
        b.abort();
    }
    let readers_n = match readers {
        BenchReaders::Zenoh(n) => n.max(1),
        BenchReaders::Web { clients, .. } => clients.max(1),
    };
    let mut crowd_cpu_pct = None;
    if let Some(c) = crowd {
        let (arrivals, cpu_pct) = c.finish().await?;
        crowd_cpu_pct = Some(cpu_pct);
        if let Ok(mut l) = lat.lock() {
            l.extend(arrivals.iter().filter_map(|&(axis, cycle, t)| {
                let sent = telemetry_sent
                    .get(cycle as usize)?
                    .get(usize::from(axis))?
                    .as_ref()?;
                Some(t.duration_since(*sent).ok()?.as_secs_f64() * 1e6)
            }));
        }
    }
    let mut l = lat.lock().map(|l| l.clone()).unwrap_or_default();
    l.sort_by(f64::total_cmp);
    let at = |p: f64| {
        l.get(((l.len().max(1) - 1) as f64 * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    Ok(json!({
        "readers": format!("{readers:?}"),
        "subscribers": readers_n,
        "messages_per_s": 2.0 / period,
        "deliveries": l.len(),
        "expected_deliveries": 2 * cycles as usize * readers_n,
        "latency_us": {"p50": at(0.5), "p99": at(0.99), "max": at(1.0)},
        "process_cpu_pct": 100.0 * cpu / wall,
        "subscribers_cpu_pct": crowd_cpu_pct,
        "published": report.published,
        "publish_dropped": report.publish_dropped,
        "tls": tls.is_some(),
    }))
}

/// The bridge's session for a benchmark: listening on `ep`, plain TCP, or with mutual TLS
/// from the certificates in `tls` as the router does on the campus.
async fn bench_session(
    cfg: &TorusConfig,
    ep: &str,
    tls: Option<&std::path::Path>,
) -> anyhow::Result<Session> {
    match tls {
        None => bridge_session(cfg, Some(&[ep.to_string()])).await,
        Some(dir) => torus_bridge::sessions::listening_with_mtls(ep, dir)
            .await
            .context("the bridge's TLS session"),
    }
}

/// `cycles` of the two controllers' frames onto the bus at the control period, as the nodes
/// send them; when each cycle and each axis's telemetry went out.
async fn publish_cycles<B: torus_nodes::bus::CanBus>(
    port_tool: &mut torus_nodes::node::Port<B>,
    ids: torus_protocol::nodes::NodeIds,
    cycles: u32,
    period: f64,
    sent: &std::sync::Mutex<std::collections::HashMap<u32, std::time::Instant>>,
    telemetry_sent: &mut [[Option<std::time::SystemTime>; 2]],
) {
    use torus_protocol::Message;
    use torus_protocol::can::AxisState as Ax;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(period));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    for cycle in 1..=cycles {
        tick.tick().await;
        port_tool.send(Message::Sync { cycle }).await;
        if let Ok(mut s) = sent.lock() {
            s.insert(cycle, std::time::Instant::now());
        }
        for i in 0..2u8 {
            let node = ids.axis(i).controller;
            port_tool
                .send(Message::AxisStatus {
                    node,
                    mode: SetpointMode::Velocity,
                    state: Ax::Running,
                    faults: 0,
                    setpoint: 1.0,
                })
                .await;
            // The system clock: the subscribers' process reads the same one.
            let at = std::time::SystemTime::now();
            port_tool
                .send(Message::AxisTelemetry {
                    node,
                    position_deg: cycle as f32 * 0.01,
                    velocity_deg_s: 1.0,
                })
                .await;
            if let Some(slot) = telemetry_sent.get_mut(cycle as usize) {
                slot[usize::from(i)] = Some(at);
            }
        }
    }
}

/// The web dashboard over the bridge at `o`, served on loopback `port`, and `clients`
/// event-stream readers: each sample of each frame is one delivery, its latency from the
/// instant its cycle's frames went onto the bus.
async fn bench_web_readers(
    o: &ClientOptions,
    clients: usize,
    port: u16,
    period: f64,
    sent: &std::sync::Arc<std::sync::Mutex<std::collections::HashMap<u32, std::time::Instant>>>,
    lat: &std::sync::Arc<std::sync::Mutex<Vec<f64>>>,
) -> anyhow::Result<Vec<tokio::task::JoinHandle<()>>> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let link = torus_bridge::MountLink::connect(&torus_bridge::LinkOptions {
        user: None,
        password: None,
        ..o.clone()
    })
    .await?;
    let web = std::sync::Arc::new(torus_gateway::web::WebServer::new(
        link,
        torus_gateway::web::WebConfig::default(),
    ));
    let listener =
        torus_gateway::tcp::bind(std::net::SocketAddr::from(([127, 0, 0, 1], port))).await?;
    let mut tasks = vec![tokio::spawn(async move {
        let _ = web.serve(listener, std::future::pending()).await;
    })];
    for _ in 0..clients {
        let mut stream = tokio::net::TcpStream::connect(("127.0.0.1", port)).await?;
        stream
            .write_all(b"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
            .await?;
        let (sent, lat) = (sent.clone(), lat.clone());
        tasks.push(tokio::spawn(async move {
            let mut buf = Vec::new();
            let mut chunk = [0u8; 65536];
            while let Ok(n) = stream.read(&mut chunk).await {
                if n == 0 {
                    return;
                }
                let now = std::time::Instant::now();
                buf.extend_from_slice(&chunk[..n]);
                // Events end with a blank line; their data is one JSON frame.
                while let Some(end) = buf.windows(2).position(|w| w == b"\n\n") {
                    let event: Vec<u8> = buf.drain(..end + 2).collect();
                    let Some(start) = event.windows(6).position(|w| w == b"data: ") else {
                        continue;
                    };
                    let Ok(frame) =
                        serde_json::from_slice::<serde_json::Value>(&event[start + 6..])
                    else {
                        continue;
                    };
                    let Some(axes) = frame["axes"].as_array() else {
                        continue;
                    };
                    for a in axes {
                        for t in a["samples"]["t"].as_array().into_iter().flatten() {
                            let cycle = (t.as_f64().unwrap_or(-1.0) / period).round() as u32;
                            if let Some(t0) = sent.lock().ok().and_then(|s| s.get(&cycle).copied())
                                && let Ok(mut l) = lat.lock()
                            {
                                l.push(now.duration_since(t0).as_secs_f64() * 1e6);
                            }
                        }
                    }
                }
            }
        }));
    }
    Ok(tasks)
}

/// CPU time (user + system) of this process so far, s (Linux `/proc/self/stat`).
fn process_cpu_s() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th.
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// How the bench's readers connect: to `connect` under `prefix`, over mutual TLS as the
/// observer when `tls` names the bench's certificates (its directory of `ca.pem`,
/// `observer.pem`, `observer.key`). The subscribers' process connects with the same.
pub fn bench_client(
    connect: Vec<String>,
    prefix: String,
    tls: Option<&std::path::Path>,
) -> ClientOptions {
    ClientOptions {
        connect,
        prefix,
        tls: tls.map(|dir| torus_bridge::ClientTls {
            root_ca: dir.join("ca.pem"),
            certificate: Some(dir.join("observer.pem")),
            private_key: Some(dir.join("observer.key")),
        }),
        ..Default::default()
    }
}

/// The subscribers of [`bench_bridge`], in a `torus bench` child of their own.
struct SubscriberProcess {
    child: tokio::process::Child,
    stdin: Option<tokio::process::ChildStdin>,
    lines: tokio::io::Lines<tokio::io::BufReader<tokio::process::ChildStdout>>,
}

impl SubscriberProcess {
    /// Start `n` subscribers to `o`'s axis states and wait until they are subscribed.
    async fn spawn(
        o: &ClientOptions,
        n: usize,
        period: f64,
        tls: Option<&std::path::Path>,
    ) -> anyhow::Result<Self> {
        use tokio::io::AsyncBufReadExt;
        let exe = std::env::current_exe().context("the torus executable")?;
        let mut cmd = tokio::process::Command::new(exe);
        cmd.args(["bench", "--subscribe", &n.to_string(), "--subscribe-period"])
            .arg(period.to_string())
            .arg("--subscribe-prefix")
            .arg(&o.prefix);
        for ep in &o.connect {
            cmd.args(["--subscribe-connect", ep]);
        }
        if let Some(dir) = tls {
            cmd.arg("--subscribe-tls").arg(dir);
        }
        let mut child = cmd
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .context("starting the subscribers' process")?;
        let stdin = child.stdin.take();
        let stdout = child.stdout.take().context("the subscribers' output")?;
        let mut lines = tokio::io::BufReader::new(stdout).lines();
        match tokio::time::timeout(Duration::from_secs(60), lines.next_line()).await {
            Ok(Ok(Some(l))) if l == "ready" => {}
            other => anyhow::bail!("the subscribers' process did not get ready: {other:?}"),
        }
        Ok(Self {
            child,
            stdin,
            lines,
        })
    }

    /// The measurement starts: the process notes its CPU time from here.
    async fn go(&mut self) -> anyhow::Result<()> {
        use tokio::io::AsyncWriteExt;
        if let Some(i) = &mut self.stdin {
            i.write_all(b"go\n")
                .await
                .context("telling the subscribers to start")?;
            i.flush().await?;
        }
        Ok(())
    }

    /// End the measurement: every arrival (axis, cycle, system time) and the process's CPU
    /// use over the measurement, % of one core.
    async fn finish(mut self) -> anyhow::Result<(Vec<(u8, u32, std::time::SystemTime)>, f64)> {
        drop(self.stdin.take());
        let mut arrivals = Vec::new();
        let mut cpu_pct = f64::NAN;
        while let Some(l) = self.lines.next_line().await? {
            let f: Vec<&str> = l.split_whitespace().collect();
            match f[..] {
                ["cpu_pct", v] => cpu_pct = v.parse().unwrap_or(f64::NAN),
                [a, c, ns] => {
                    if let (Ok(a), Ok(c), Ok(ns)) = (a.parse(), c.parse(), ns.parse::<u64>()) {
                        let t = std::time::UNIX_EPOCH + Duration::from_nanos(ns);
                        arrivals.push((a, c, t));
                    }
                }
                _ => {}
            }
        }
        let status = self.child.wait().await?;
        anyhow::ensure!(
            status.success(),
            "the subscribers' process failed: {status}"
        );
        Ok((arrivals, cpu_pct))
    }
}

/// `torus bench --subscribe N` (the child [`bench_bridge`] starts): `n` sessions to `o`, each
/// subscribed to the axis states. Says `ready` once subscribed; from `go` on stdin notes each
/// arrival (axis, cycle, system time in ns) in a list of its own, uncontended; at the end of
/// stdin prints them and its CPU use.
pub async fn bench_subscribers(o: &ClientOptions, n: usize, period: f64) -> anyhow::Result<()> {
    use std::io::{BufRead, Write};
    type Seen = std::sync::Arc<std::sync::Mutex<Vec<(u8, u32, std::time::SystemTime)>>>;
    let mut sessions = Vec::new();
    let mut lists: Vec<Seen> = Vec::new();
    for _ in 0..n.max(1) {
        let s = KeySpace::open(o).await?;
        let seen: Seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::with_capacity(4096)));
        let mine = seen.clone();
        let sub = s
            .on_each(&format!("{}/axis/*/state", o.prefix), move |payload| {
                let now = std::time::SystemTime::now();
                if let Ok(m) = AxisStateMsg::decode(payload)
                    && let Ok(mut v) = mine.lock()
                {
                    v.push((m.axis, (m.time_s / period).round() as u32, now));
                }
            })
            .await?;
        lists.push(seen);
        sessions.push((s, sub));
    }
    // Let the subscriptions reach the bridge.
    tokio::time::sleep(Duration::from_millis(500)).await;
    println!("ready");
    std::io::stdout().flush()?;
    let measured = tokio::task::spawn_blocking(|| {
        let mut stdin = std::io::stdin().lock().lines();
        let _go = stdin.next();
        let (cpu0, t0) = (process_cpu_s(), std::time::Instant::now());
        for _ in stdin.by_ref() {}
        100.0 * (process_cpu_s() - cpu0) / t0.elapsed().as_secs_f64()
    })
    .await?;
    drop(sessions);
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for seen in &lists {
        let Ok(seen) = seen.lock() else { continue };
        for &(axis, cycle, t) in seen.iter() {
            let ns = t
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_nanos());
            writeln!(out, "{axis} {cycle} {ns}")?;
        }
    }
    writeln!(out, "cpu_pct {measured}")?;
    out.flush()?;
    Ok(())
}
