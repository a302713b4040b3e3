//! The Zenoh side of the CLI: the bridge node's configuration, the observatory router, and the
//! remote clients (`torus client …`).

use std::collections::BTreeMap;
use std::time::Duration;

use anyhow::{Context, bail};
use serde_json::json;
use torus_bridge::zenoh;
use torus_bridge::{Bridge, BridgeConfig};
use torus_control::axis::{Axis, LoopKind};
use torus_control::rate::{DISPLAY_WINDOW_S, MOUNT_COUNT_DEG, WindowedRate};
use torus_nodes::bus::CanBus;
use torus_protocol::can::SetpointMode;
use torus_protocol::remote::{AxisStateMsg, MountStatusMsg, Payload, RemoteCommand};

use torus_config::TorusConfig;

/// Cell size of the unreachable sky in the configuration document, deg.
const UNREACHABLE_STEP_DEG: f64 = 5.0;

/// The bridge's settings from the config file.
pub fn bridge_config(cfg: &TorusConfig) -> anyhow::Result<BridgeConfig> {
    let t = &cfg.bus.timing;
    let mut documents = BTreeMap::new();
    documents.insert(
        "models".into(),
        json!({
            "ascension": cfg.axis(Axis::Ascension).model,
            "declination": cfg.axis(Axis::Declination).model,
        }),
    );
    let mut gains = serde_json::Map::new();
    for axis in Axis::ALL {
        for lp in LoopKind::ALL {
            let l = cfg.axis(axis).loop_config(lp);
            let (c, d) = cfg.controller(&cfg.loop_build(axis, lp, l.controller))?;
            gains.insert(
                format!("{axis}.{lp}"),
                json!({"controller": torus_control::controller::LoopController::kind(&c), "design": d}),
            );
        }
    }
    documents.insert("gains".into(), serde_json::Value::Object(gains));
    documents.insert(
        "config".into(),
        json!({
            "period_s": cfg.control.period_s,
            "u_limit_hz": cfg.control.u_limit_hz,
            "counts_per_rev": cfg.encoder.counts_per_rev,
            "limits": {
                "ascension": limits_json(cfg, Axis::Ascension),
                "declination": limits_json(cfg, Axis::Declination),
            },
            "bridge": &cfg.bridge,
            // What gateways tell their clients (ASCOM's AxisRates, INDI's slew rates).
            "telescope": {
                "slew_velocity_deg_s": cfg.mount.slew_velocity_deg_s,
                "move_rate_min_deg_s": torus_nodes::mount::MOVE_RATE_MIN_DEG_S,
                "horizon_deg": cfg.mount.horizon_deg,
                // The dashboard shades these on its sky chart.
                "unreachable_sky": {
                    "step_deg": UNREACHABLE_STEP_DEG,
                    "cells": crate::telescope::unreachable_sky(&cfg.mount.working_area(), UNREACHABLE_STEP_DEG),
                },
            },
            "protocol": {"can": torus_protocol::can::VERSION, "remote": torus_protocol::remote::VERSION},
        }),
    );
    Ok(BridgeConfig {
        id: cfg.bus.nodes.bridge,
        ids: cfg.bus.nodes,
        prefix: cfg.bridge.prefix.clone(),
        period_s: cfg.control.period_s,
        telemetry_every: cfg.bridge.telemetry_every,
        limits: [
            cfg.axis_limits(Axis::Ascension),
            cfg.axis_limits(Axis::Declination),
        ],
        heartbeat_timeout: Duration::from_millis(
            t.heartbeat_timeout_ms.max(3 * t.heartbeat_period_ms),
        ),
        heartbeat_period: Duration::from_millis(t.heartbeat_period_ms),
        min_setpoint_interval: Duration::from_millis(cfg.bridge.min_setpoint_interval_ms),
        documents,
        telescope: Some(torus_bridge::TelescopeView {
            frame: cfg.frame()?,
            area: cfg.mount.working_area(),
            site: cfg.site,
        }),
    })
}

fn limits_json(cfg: &TorusConfig, axis: Axis) -> serde_json::Value {
    let l = cfg.axis_limits(axis);
    json!({"max_velocity_deg_s": l.max_velocity_deg_s, "min_position_deg": l.min_position_deg, "max_position_deg": l.max_position_deg})
}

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
        cfg: bridge_config(cfg)?,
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

/// How a client reaches the mount: the bridge's link options (endpoints, prefix, user, TLS).
pub use torus_bridge::LinkOptions as ClientOptions;

/// Check that a secret file (a password, a private key) exists and only its owner may read it.
pub fn private_file(path: &std::path::Path, what: &str) -> anyhow::Result<()> {
    let meta = std::fs::metadata(path).with_context(|| format!("{what} {}", path.display()))?;
    if !meta.is_file() {
        bail!("{what} {}: not a file", path.display());
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode();
        if mode & 0o077 != 0 {
            bail!(
                "{what} {}: mode {:o}: others can read it; chmod 600 it",
                path.display(),
                mode & 0o777
            );
        }
    }
    Ok(())
}

/// A password from a file only its owner may read (a command line is visible to every local
/// user): the file's first line, trimmed.
pub fn password_file(path: &std::path::Path) -> anyhow::Result<String> {
    private_file(path, "--password-file")?;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--password-file {}", path.display()))?;
    let password = text.lines().next().unwrap_or("").trim().to_string();
    if password.is_empty() {
        bail!("--password-file {}: empty", path.display());
    }
    Ok(password)
}

/// The password to use: `--password-file`, else `--password`/`TORUS_PASSWORD`.
pub fn password(
    file: Option<&std::path::Path>,
    given: Option<String>,
) -> anyhow::Result<Option<String>> {
    match file {
        Some(f) => password_file(f).map(Some),
        None => Ok(given),
    }
}

pub async fn client_session(o: &ClientOptions) -> anyhow::Result<zenoh::Session> {
    let zc = torus_bridge::client_config(o)?;
    torus_bridge::open(zc).await.with_context(|| {
        let tls = o.connect.iter().any(|e| e.starts_with("tls/"));
        format!(
            "connecting to {:?}{}",
            o.connect,
            if tls {
                " (over TLS the router takes only certificates its CA signed and that have not expired: --zenoh-ca, --zenoh-cert, --zenoh-key; its log says which check failed)"
            } else {
                ""
            }
        )
    })
}

/// `torus client setpoint`: one setpoint, then the bridge's verdict from `mount/status`.
pub async fn client_setpoint(
    o: &ClientOptions,
    axis: Axis,
    mode: SetpointMode,
    value: f64,
) -> anyhow::Result<serde_json::Value> {
    let key = format!("{}/axis/{}/setpoint", o.prefix, axis.name());
    request(
        o,
        key,
        "SetpointMsg",
        torus_bridge::setpoint_payload(mode, value),
    )
    .await
}

/// `torus client command`.
pub async fn client_command(
    o: &ClientOptions,
    command: RemoteCommand,
    axes: u8,
) -> anyhow::Result<serde_json::Value> {
    let key = format!("{}/mount/command", o.prefix);
    request(
        o,
        key,
        "MountCommandMsg",
        torus_bridge::command_payload(command, axes),
    )
    .await
}

/// `torus client goto|track|park|unpark|stop`: the mount node's verdict (through the bridge),
/// then the telescope's status.
pub async fn client_telescope(
    o: &ClientOptions,
    m: torus_protocol::remote::TelescopeCommandMsg,
) -> anyhow::Result<serde_json::Value> {
    use torus_protocol::can::RefusalCode;
    use torus_protocol::remote::TelescopeReplyMsg;
    // The telescope service: the command as a query, the mount's verdict as the reply.
    let s = client_session(o).await?;
    let key = format!("{}/mount/telescope/request", o.prefix);
    let encoding = zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(format!(
        "torus/{}/TelescopeCommandMsg",
        torus_protocol::remote::VERSION
    ));
    let replies = s
        .get(&key)
        .payload(m.encode())
        .encoding(encoding)
        .timeout(Duration::from_secs(5))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let Ok(reply) = replies.recv_async().await else {
        bail!("no answer on {key} within 5 s: is the bridge running, and may you ask it?");
    };
    let sample = reply
        .result()
        .map_err(|e| anyhow::anyhow!("{key}: {:?}", e.payload().to_bytes()))?;
    let r = TelescopeReplyMsg::decode(&sample.payload().to_bytes())?;
    let refusal = r.refusal;
    let side = r.pier_side.name();
    let mut out = if refusal == RefusalCode::None {
        json!({"verdict": "accepted", "pier_side": side})
    } else {
        json!({"verdict": "refused", "refusal": refusal.name(), "reason": r.reason})
    };
    if let Some(t) = &r.status {
        out["telescope"] = telescope_json(t);
    }
    Ok(out)
}

pub fn telescope_json(t: &torus_protocol::remote::TelescopeStatusMsg) -> serde_json::Value {
    json!({
        "state": t.state.name(),
        "pier_side": t.pier_side.name(),
        "track": t.track.name(),
        "refusal": t.refusal.name(),
        "reason": t.reason,
        "target": t.target.map(|p| json!({"ra_h": p.ra_h, "dec_deg": p.dec_deg})),
        "time_to_target_s": t.time_to_target_s,
        "following_error_arcsec": t.following_error_arcsec,
        "axis_ra_deg": t.axis_ra_deg, "axis_dec_deg": t.axis_dec_deg,
        "alt_deg": t.alt_deg, "az_deg": t.az_deg,
        "guiding": {
            "north": t.guiding & 1 != 0, "south": t.guiding & 2 != 0,
            "east": t.guiding & 4 != 0, "west": t.guiding & 8 != 0,
        },
        "moving": {"ascension": t.moving & 1 != 0, "declination": t.moving & 2 != 0},
        "tracking": t.tracking,
        "at_home": t.at_home,
        "position": t.position().map(|(ra, dec)| json!({"ra_h": ra, "dec_deg": dec})),
        "utc_unix_s": t.utc_unix_s,
        "lst_h": t.lst_h,
    })
}

/// Put one request and read the bridge's verdict from `mount/status`.
async fn request(
    o: &ClientOptions,
    key: String,
    schema: &str,
    payload: Vec<u8>,
) -> anyhow::Result<serde_json::Value> {
    let s = client_session(o).await?;
    let status = s
        .declare_subscriber(format!("{}/mount/status", o.prefix))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let before = latest_status(&status, Duration::from_millis(1500)).await;
    let encoding = zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(format!(
        "torus/{}/{schema}",
        torus_protocol::remote::VERSION
    ));
    s.put(key, payload)
        .encoding(encoding)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    verdict(&status, before).await
}

async fn latest_status(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    within: Duration,
) -> Option<MountStatusMsg> {
    let deadline = tokio::time::Instant::now() + within;
    let mut last = None;
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        if let Ok(m) = MountStatusMsg::decode(&s.payload().to_bytes()) {
            last = Some(m);
            break;
        }
    }
    last
}

/// The request counts as accepted when the bridge's `accepted` counter moves, refused when
/// `rejected` does (with its reason). Without a status from the bridge, say so.
async fn verdict(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    before: Option<MountStatusMsg>,
) -> anyhow::Result<serde_json::Value> {
    let Some(before) = before else {
        return Ok(
            json!({"sent": true, "verdict": "unknown", "reason": "no mount status from the bridge (not reachable, or not allowed to read it)"}),
        );
    };
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        let Ok(m) = MountStatusMsg::decode(&s.payload().to_bytes()) else {
            continue;
        };
        if m.rejected > before.rejected {
            return Ok(json!({"sent": true, "verdict": "refused", "reason": m.last_rejection}));
        }
        if m.accepted > before.accepted {
            return Ok(json!({"sent": true, "verdict": "accepted"}));
        }
    }
    Ok(
        json!({"sent": true, "verdict": "unknown", "reason": "the bridge did not count it within 3 s (denied by access control?)"}),
    )
}

/// `torus client status`: the queryable's status document and the latest mount status.
pub async fn client_status(o: &ClientOptions) -> anyhow::Result<serde_json::Value> {
    let s = client_session(o).await?;
    let p = &o.prefix;
    let replies = s
        .get(format!("{p}/config/**"))
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut docs = serde_json::Map::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            let key = sample.key_expr().as_str().to_string();
            let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())
                .unwrap_or_else(|e| json!({"error": format!("not JSON: {e}")}));
            docs.insert(key, v);
        }
    }
    if docs.is_empty() {
        bail!("no reply from a bridge under {p}/config/** (is it running, and may you query it?)");
    }
    Ok(serde_json::Value::Object(docs))
}

/// `torus client settings`: the mount's settings as the bridge last heard them (it publishes
/// them every second).
pub async fn client_settings(o: &ClientOptions) -> anyhow::Result<serde_json::Value> {
    use torus_protocol::remote::{Payload, TelescopeSettingsMsg};
    let s = client_session(o).await?;
    let key = format!("{}/mount/telescope/settings", o.prefix);
    let sub = s
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
        .await
        .map_err(|_| {
            anyhow::anyhow!(
                "no settings on {key} within 5 s: is the bridge running, and the mount node?"
            )
        })?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let m = TelescopeSettingsMsg::decode(&sample.payload().to_bytes())?;
    Ok(settings_json(&m))
}

pub fn settings_json(m: &torus_protocol::remote::TelescopeSettingsMsg) -> serde_json::Value {
    use torus_protocol::can::SettingKey;
    let mut out = serde_json::Map::new();
    for (k, v) in SettingKey::ALL.iter().zip(m.values()) {
        // UtcOffset → utc_offset, as `torus client set` spells it (with dashes).
        let mut name = String::new();
        for (i, c) in k.name().chars().enumerate() {
            if c.is_uppercase() && i > 0 {
                name.push('_');
            }
            name.push(c.to_ascii_lowercase());
        }
        out.insert(name, json!(v));
    }
    serde_json::Value::Object(out)
}

/// `torus client solve`: a simulated plate solve of where the tube points now (only where a
/// plant is simulated: a real mount serves no such key).
pub async fn client_solve(
    o: &ClientOptions,
) -> anyhow::Result<torus_protocol::remote::PlateSolveMsg> {
    use torus_protocol::remote::{Payload, PlateSolveMsg};
    let s = client_session(o).await?;
    let key = format!("{}/sim/solve", o.prefix);
    let replies = s
        .get(&key)
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // The first reply is the answer (one simulator serves the key).
    let Ok(r) = replies.recv_async().await else {
        bail!(
            "no plate solve from {key}: only a simulated telescope answers it (`torus sim`), and the router lets operators ask"
        )
    };
    match r.result() {
        Ok(sample) => Ok(PlateSolveMsg::decode(&sample.payload().to_bytes())?),
        Err(e) => bail!(
            "the plate solve failed: {}",
            String::from_utf8_lossy(&e.payload().to_bytes())
        ),
    }
}

/// `torus client watch`: live axis state in the terminal (or JSON lines).
pub async fn client_watch(
    o: &ClientOptions,
    json_lines: bool,
    count: Option<u64>,
) -> anyhow::Result<()> {
    let s = client_session(o).await?;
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

/// Parse `--connect` lists given as repeated flags or comma lists.
pub fn endpoints(v: &[String]) -> Vec<String> {
    v.iter()
        .flat_map(|s| s.split(','))
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

mod bench;
pub use bench::{BenchReaders, bench_bridge, bench_client, bench_subscribers};
