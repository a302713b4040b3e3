//! The Zenoh side of the CLI: the bridge's session, the observatory router, `torus client
//! watch` and the bridge benchmarks. The clients' requests are `torus_bridge::client`'s; the
//! bridge's settings are built by the configuration (`TorusConfig::bridge_config`).

use anyhow::Context;
use serde_json::json;
use torus_bridge::Bridge;
use torus_bridge::zenoh;
use torus_control::rate::{DISPLAY_WINDOW_S, MOUNT_COUNT_DEG, WindowedRate};
use torus_nodes::bus::CanBus;
use torus_protocol::remote::{AxisStateMsg, Payload};

use torus_config::TorusConfig;

/// The bridge's Zenoh session as configured (`listen` overrides the config's endpoints).
pub async fn bridge_session(
    cfg: &TorusConfig,
    listen: Option<&[String]>,
) -> anyhow::Result<zenoh::Session> {
    let b = &cfg.bridge;
    let listen = listen.unwrap_or(&b.listen);
    let mut zc =
        torus_bridge::zenoh_config(&b.mode, listen, &b.connect, b.zenoh_config.as_deref())?;
    // The mount must come up whether or not the observatory network is there: do not wait
    // for the router, keep retrying in the background (1 s, backing off to 4 s).
    for (k, v) in [
        ("connect/timeout_ms", "0"),
        ("connect/exit_on_failure", "false"),
    ] {
        zc.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("{k}: {e}"))?;
    }
    torus_bridge::open(zc)
        .await
        .with_context(|| format!("opening the bridge's Zenoh session (listen {listen:?})"))
}

/// Run the bridge on `bus` until `stop`.
pub async fn run_bridge<B: CanBus>(
    cfg: &TorusConfig,
    bus: B,
    session: zenoh::Session,
    stop: impl std::future::Future<Output = ()> + Send,
) -> anyhow::Result<torus_bridge::BridgeReport> {
    let bridge = Bridge {
        cfg: cfg.bridge_config()?,
        session,
    };
    Ok(bridge.run(bus, stop).await?)
}

/// `torus router`: a Zenoh router (the zenoh library in router mode) for the observatory
/// server. `file` carries authentication and access control.
pub async fn run_router(listen: &[String], file: Option<&std::path::Path>) -> anyhow::Result<()> {
    let zc = torus_bridge::zenoh_config("router", listen, &[], file)?;
    let listen: Vec<String> = zc
        .get_json("listen/endpoints")
        .ok()
        .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
        .map(|v| endpoint_list(&v))
        .unwrap_or_default();
    for e in listen.iter().filter(|e| plain_off_loopback(e)) {
        tracing::warn!(endpoint = %e, "plain TCP off loopback: telemetry, setpoints and commands travel in the clear");
        eprintln!(
            "warning: {e} is plain TCP off loopback: anyone on the path reads and injects traffic (use tls/…, see the README's security section)"
        );
    }
    let session = torus_bridge::open(zc)
        .await
        .context("starting the router")?;
    tracing::info!(?listen, zid = %session.zid(), "router running");
    eprintln!("Zenoh router listening on {listen:?}; Ctrl-C stops it.");
    torus_nodes::runtime::shutdown_signal().await;
    session.close().await.map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(())
}

/// The endpoints of a `listen/endpoints` value: a list, or a map of lists per mode.
fn endpoint_list(v: &serde_json::Value) -> Vec<String> {
    match v {
        serde_json::Value::String(s) => vec![s.clone()],
        serde_json::Value::Array(a) => a.iter().flat_map(endpoint_list).collect(),
        serde_json::Value::Object(m) => m.get("router").map(endpoint_list).unwrap_or_default(),
        _ => vec![],
    }
}

/// A TCP endpoint reachable from other machines (anything but 127.0.0.0/8, ::1, localhost).
pub fn plain_off_loopback(endpoint: &str) -> bool {
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return false;
    };
    let host = addr.split('#').next().unwrap_or(addr);
    let host = match host.rsplit_once(':') {
        Some((h, _)) => h.trim_start_matches('[').trim_end_matches(']'),
        None => host,
    };
    match host.parse::<std::net::IpAddr>() {
        Ok(ip) => !ip.is_loopback(),
        Err(_) => host != "localhost",
    }
}

/// `torus client watch`: live axis state in the terminal (or JSON lines).
pub async fn client_watch(
    o: &ClientOptions,
    json_lines: bool,
    count: Option<u64>,
) -> anyhow::Result<()> {
    let s = torus_bridge::client::session(o).await?;
    let p = &o.prefix;
    let sub = s
        .declare_subscriber(format!("{p}/axis/*/state"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let nodes = s
        .liveliness()
        .declare_subscriber(format!("{p}/node/*"))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut latest: [Option<AxisStateMsg>; 2] = [None, None];
    // The per-period velocity reads 0 most periods while tracking: people see a windowed rate.
    let mut rates = [(); 2].map(|_| WindowedRate::new(MOUNT_COUNT_DEG, DISPLAY_WINDOW_S));
    let mut live = crate::live::LiveLine::stderr();
    let mut alive = std::collections::BTreeSet::new();
    let mut seen = 0u64;
    let stop = torus_nodes::runtime::shutdown_signal();
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => break,
            n = nodes.recv_async() => {
                let Ok(n) = n else { break };
                let name = n.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                match n.kind() {
                    zenoh::sample::SampleKind::Put => { alive.insert(name); }
                    zenoh::sample::SampleKind::Delete => { alive.remove(&name); }
                }
            }
            m = sub.recv_async() => {
                let Ok(m) = m else { break };
                let Ok(msg) = AxisStateMsg::decode(&m.payload().to_bytes()) else { continue };
                seen += 1;
                let i = usize::from(msg.axis.min(1));
                rates[i].push(msg.time_s, f64::from(msg.position_deg));
                if json_lines {
                    println!("{}", json!({
                        "axis": if msg.axis == 0 { "ascension" } else { "declination" },
                        "time_s": msg.time_s, "mode": msg.mode, "state": msg.state,
                        "setpoint": msg.setpoint, "position_deg": msg.position_deg,
                        "velocity_deg_s": msg.velocity_deg_s, "rate_deg_s": rates[i].rate(),
                        "command_hz": msg.command_hz, "faults": msg.faults,
                        "fault_words": msg.fault_words(),
                    }));
                } else {
                    latest[i] = Some(msg);
                    if live.due() {
                        live.show(&watch_line(&latest, &rates, alive.len()));
                    }
                }
                if count.is_some_and(|c| seen >= c) {
                    break;
                }
            }
        }
    }
    if !json_lines {
        live.finish(&watch_line(&latest, &rates, alive.len()));
    }
    Ok(())
}

/// `torus client watch`'s line: per axis its state, position, windowed rate, drive command
/// and faults in words.
fn watch_line(
    latest: &[Option<AxisStateMsg>; 2],
    rates: &[WindowedRate; 2],
    nodes: usize,
) -> String {
    let axes: Vec<String> = latest
        .iter()
        .zip(rates)
        .zip(["RA", "Dec"])
        .map(|((a, r), n)| match a {
            Some(a) => {
                let rate = r.rate().map_or("—".to_string(), |v| format!("{:.5}", v));
                let faults = a.fault_words();
                format!(
                    "{n} {:>8} {:>10.4}° {rate:>9}°/s {:>8.0} Hz{}",
                    a.state.name(),
                    a.position_deg,
                    a.command_hz,
                    if faults.is_empty() {
                        String::new()
                    } else {
                        format!(" [{faults}]")
                    }
                )
            }
            None => format!("{n} —"),
        })
        .collect();
    format!("{}  nodes {nodes}", axes.join(" │ "))
}

/// How a client reaches the mount: the bridge's link options (endpoints, prefix, user, TLS).
pub use torus_bridge::LinkOptions as ClientOptions;

mod bench;
pub use bench::{BenchReaders, bench_bridge, bench_client, bench_subscribers};
