//! The Zenoh side of the CLI: the bridge's session, the observatory router, `torus client
//! watch` and the bridge benchmarks. The clients' requests are `torus_bridge::client`'s; the
//! bridge's settings are built by the configuration (`TorusConfig::bridge_config`).

use anyhow::Context;
use serde_json::json;
use torus_bridge::Bridge;
use torus_bridge::client::WatchEvent;
use torus_bridge::sessions::{BridgeSession, Router, Session, plain_off_loopback};
use torus_control::rate::{DISPLAY_WINDOW_S, MOUNT_COUNT_DEG, WindowedRate};
use torus_nodes::bus::CanBus;
use torus_protocol::remote::AxisStateMsg;

use torus_config::TorusConfig;

/// The bridge's Zenoh session as configured (`listen` overrides the config's endpoints).
pub async fn bridge_session(
    cfg: &TorusConfig,
    listen: Option<&[String]>,
) -> anyhow::Result<Session> {
    let b = &cfg.bridge;
    let listen = listen.unwrap_or(&b.listen);
    let settings = BridgeSession {
        mode: &b.mode,
        listen,
        connect: &b.connect,
        file: b.zenoh_config.as_deref(),
    };
    settings
        .open()
        .await
        .with_context(|| format!("opening the bridge's Zenoh session (listen {listen:?})"))
}

/// Run the bridge on `bus` until `stop`.
pub async fn run_bridge<B: CanBus>(
    cfg: &TorusConfig,
    bus: B,
    session: Session,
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
    let router = Router::start(listen, file)
        .await
        .context("starting the router")?;
    let listen = &router.listening;
    for e in listen.iter().filter(|e| plain_off_loopback(e)) {
        tracing::warn!(endpoint = %e, "plain TCP off loopback: telemetry, setpoints and commands travel in the clear");
        eprintln!(
            "warning: {e} is plain TCP off loopback: anyone on the path reads and injects traffic (use tls/…, see the README's security section)"
        );
    }
    tracing::info!(?listen, zid = %router.id(), "router running");
    eprintln!("Zenoh router listening on {listen:?}; Ctrl-C stops it.");
    torus_nodes::runtime::shutdown_signal().await;
    router.close().await?;
    Ok(())
}

/// `torus client watch`: live axis state in the terminal (or JSON lines).
pub async fn client_watch(
    o: &ClientOptions,
    json_lines: bool,
    count: Option<u64>,
) -> anyhow::Result<()> {
    let mut watch = torus_bridge::client::watch(o).await?;
    let mut latest: [Option<AxisStateMsg>; 2] = [None, None];
    // The per-period velocity reads 0 most periods while tracking: people see a windowed rate.
    let mut rates = [(); 2].map(|_| WindowedRate::new(MOUNT_COUNT_DEG, DISPLAY_WINDOW_S));
    let mut live = crate::live::LiveLine::stderr();
    let mut alive = std::collections::BTreeSet::new();
    let mut seen = 0u64;
    let stop = torus_nodes::runtime::shutdown_signal();
    tokio::pin!(stop);
    loop {
        let event = tokio::select! {
            _ = &mut stop => break,
            e = watch.next() => e,
        };
        match event {
            None => break,
            Some(WatchEvent::NodeUp(name)) => {
                alive.insert(name);
            }
            Some(WatchEvent::NodeDown(name)) => {
                alive.remove(&name);
            }
            Some(WatchEvent::Axis(msg)) => {
                seen += 1;
                let i = usize::from(msg.axis.min(1));
                rates[i].push(msg.time_s, f64::from(msg.position_deg));
                if json_lines {
                    println!(
                        "{}",
                        json!({
                            "axis": if msg.axis == 0 { "ascension" } else { "declination" },
                            "time_s": msg.time_s, "mode": msg.mode, "state": msg.state,
                            "setpoint": msg.setpoint, "position_deg": msg.position_deg,
                            "velocity_deg_s": msg.velocity_deg_s, "rate_deg_s": rates[i].rate(),
                            "command_hz": msg.command_hz, "faults": msg.faults,
                            "fault_words": msg.fault_words(),
                        })
                    );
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
    if watch.undecodable > 0 {
        eprintln!(
            "warning: {} axis states did not decode (a bridge of another protocol version?)",
            watch.undecodable
        );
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
