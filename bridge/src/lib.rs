//! The Zenoh bridge: a node on the CAN bus like any other, and a Zenoh session towards the
//! observatory's clients. It republishes what it hears (telemetry, status, which nodes are
//! alive) and turns validated remote requests into bus messages. The control loop never waits
//! on it: if the campus network or the router goes away, the bridge keeps reading the bus and
//! the nodes keep controlling; telemetry resumes when Zenoh reconnects.
//!
//! Payload layouts are in `torus_protocol::remote`; this crate is the only one that links
//! zenoh.

use std::collections::BTreeMap;
use std::time::Duration;

use tokio::time::Instant;
use torus_nodes::bus::{BusError, CanBus};
use torus_nodes::controller::AxisLimits;
use torus_nodes::node::{BusCounters, Heartbeat, Port};
use torus_protocol::Message;
use torus_protocol::can::{AxisState, MountCommandKind, NodeRole, NodeState, SetpointMode};
use torus_protocol::can::{RefusalCode, TelescopeCommandKind, TelescopeRequest, TrackMode};
use torus_protocol::nodes::NodeIds;
use torus_protocol::remote::{
    AxisStateMsg, MountCommandMsg, MountStatusMsg, Payload, RemoteCommand, SetpointMsg,
    TelescopeCommandMsg, TelescopeStatusMsg, VERSION, refusal_text,
};
use zenoh::bytes::Encoding;

pub use zenoh;

const AXES: [&str; 2] = ["ascension", "declination"];

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Bus(#[from] BusError),
}

fn z(e: impl std::fmt::Display) -> BridgeError {
    BridgeError::Zenoh(e.to_string())
}

/// Everything the bridge needs besides its bus and session.
#[derive(Debug, Clone)]
pub struct BridgeConfig {
    pub id: u8,
    pub ids: NodeIds,
    /// Key prefix, e.g. `torus`.
    pub prefix: String,
    pub period_s: f64,
    /// Publish axis state every this many controller reports (1 = every cycle).
    pub telemetry_every: u32,
    pub limits: [AxisLimits; 2],
    /// A node is alive while heartbeats arrive at least this often.
    pub heartbeat_timeout: Duration,
    pub heartbeat_period: Duration,
    /// Fewest time between two accepted setpoints for one axis (a client loop gone wild must
    /// not flood the bus).
    pub min_setpoint_interval: Duration,
    /// Answers of the `config/**` queryable: key suffix → JSON.
    pub documents: BTreeMap<String, serde_json::Value>,
    /// The telescope layer: axis angles from loop positions, and the working area every
    /// position setpoint must stay in.
    pub telescope: Option<TelescopeView>,
}

#[derive(Debug, Clone)]
pub struct TelescopeView {
    pub frame: torus_control::mount::MountFrame,
    pub area: torus_control::mount::WorkingArea,
}

/// A telescope command forwarded to the mount node, waiting for its `TelescopeReply`.
struct Pending {
    key: String,
    request: TelescopeRequest,
    since: Instant,
}

/// How long the mount node has to answer a forwarded command.
const REPLY_TIMEOUT: Duration = Duration::from_secs(2);

#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct BridgeReport {
    pub published: u64,
    pub publish_errors: u64,
    pub accepted: u32,
    pub rejected: u32,
    pub malformed: u32,
    pub queries: u64,
    pub bus: BusCounters,
}

#[derive(Default, Clone, Copy)]
struct AxisView {
    cycle: u32,
    mode: u8,
    state: Option<u8>,
    setpoint: f32,
    faults: u16,
    drive_faults: u8,
    position: f32,
    velocity: f32,
    applied_hz: f32,
    reports: u32,
}

pub struct Bridge {
    pub cfg: BridgeConfig,
    pub session: zenoh::Session,
}

impl Bridge {
    /// Serve until `stop` resolves.
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<BridgeReport, BridgeError> {
        let Bridge { cfg, session } = self;
        tokio::pin!(stop);
        let p = cfg.prefix.trim_end_matches('/').to_string();
        let mut port = Port::new(bus, cfg.id);
        let mut hb = Heartbeat::new(NodeRole::Bridge);
        let mut report = BridgeReport::default();

        let enc = |name: &str| {
            Encoding::APPLICATION_OCTET_STREAM.with_schema(format!("torus/{VERSION}/{name}"))
        };
        let mut state_pubs = Vec::new();
        for axis in AXES {
            state_pubs.push(
                session
                    .declare_publisher(format!("{p}/axis/{axis}/state"))
                    .encoding(enc(AxisStateMsg::NAME))
                    // Sent at once rather than batched: telemetry is small and latency matters.
                    .express(true)
                    // A slow or cut-off client loses states; it never holds up the bridge.
                    .congestion_control(zenoh::qos::CongestionControl::Drop)
                    .await
                    .map_err(z)?,
            );
        }
        let status_pub = session
            .declare_publisher(format!("{p}/mount/status"))
            .encoding(enc(MountStatusMsg::NAME))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(z)?;
        let setpoints = session
            .declare_subscriber(format!("{p}/axis/*/setpoint"))
            .await
            .map_err(z)?;
        let commands = session
            .declare_subscriber(format!("{p}/mount/command"))
            .await
            .map_err(z)?;
        let telescope_commands = session
            .declare_subscriber(format!("{p}/mount/telescope/command"))
            .await
            .map_err(z)?;
        let telescope_pub = session
            .declare_publisher(format!("{p}/mount/telescope/status"))
            .encoding(enc(TelescopeStatusMsg::NAME))
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(z)?;
        let mut pending: std::collections::VecDeque<Pending> = Default::default();
        let mut target: Option<(f32, f32)> = None;
        let mut telescope_reason = String::new();
        let queryable = session
            .declare_queryable(format!("{p}/config/**"))
            .await
            .map_err(z)?;

        let mut axes = [AxisView::default(); 2];
        let mut alive: BTreeMap<u8, (Instant, zenoh::liveliness::LivelinessToken)> =
            BTreeMap::new();
        let mut last_setpoint: [Option<Instant>; 2] = [None; 2];
        let mut setpoint_seq: u16 = 0;
        let mut last_rejection = String::new();
        let mut beat = tokio::time::interval(cfg.heartbeat_period);
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut status_tick = tokio::time::interval(Duration::from_secs(1));
        status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);

        let status = |axes: &[AxisView; 2],
                      alive: &BTreeMap<u8, (Instant, zenoh::liveliness::LivelinessToken)>,
                      report: &BridgeReport,
                      last: &str| MountStatusMsg {
            version: VERSION,
            time_s: f64::from(axes[0].cycle.max(axes[1].cycle)) * cfg.period_s,
            axis_state: [axes[0].state.unwrap_or(255), axes[1].state.unwrap_or(255)],
            nodes_alive: alive.keys().copied().collect(),
            accepted: report.accepted,
            rejected: report.rejected,
            malformed: report.malformed,
            last_rejection: last.to_string(),
        };

        loop {
            report.bus = port.counters;
            tokio::select! {
                _ = &mut stop => break,
                _ = beat.tick() => {
                    let m = hb.message(cfg.id, NodeState::Operational, 0);
                    port.send(m).await;
                    // Nodes gone silent lose their token (clients see them leave).
                    let now = Instant::now();
                    alive.retain(|node, (seen, _)| {
                        let keep = now.duration_since(*seen) <= cfg.heartbeat_timeout;
                        if !keep {
                            tracing::info!(node, "node went silent");
                        }
                        keep
                    });
                }
                _ = status_tick.tick() => {
                    // A command the mount node never answered (not running?) is refused.
                    while pending.front().is_some_and(|q| q.since.elapsed() > REPLY_TIMEOUT) {
                        if let Some(q) = pending.pop_front() {
                            let r = Refusal { malformed: false, reason: format!("{:?}: no answer from the mount node within {} s (is `torus node mount` running?)", q.request, REPLY_TIMEOUT.as_secs()) };
                            last_rejection = r.count(&q.key, &mut report);
                        }
                    }
                    let s = status(&axes, &alive, &report, &last_rejection);
                    publish(&status_pub, s.encode(), &mut report).await;
                }
                m = port.recv() => {
                    let Some(m) = m? else { continue };
                    match m {
                        Message::Heartbeat { node, .. } if node != cfg.id => {
                            let now = Instant::now();
                            if let Some(e) = alive.get_mut(&node) {
                                e.0 = now;
                            } else {
                                let key = format!("{p}/node/{}", cfg.ids.key_name(node));
                                match session.liveliness().declare_token(key).await {
                                    Ok(t) => { alive.insert(node, (now, t)); }
                                    Err(e) => tracing::warn!(node, "liveliness token: {e}"),
                                }
                            }
                        }
                        Message::Sync { cycle } => {
                            for a in &mut axes { a.cycle = cycle; }
                        }
                        Message::TelescopeReply { node, request, refusal } if node == cfg.ids.mount => {
                            // Replies come in the order the commands were sent.
                            let key = match pending.pop_front() {
                                Some(q) if q.request == request => q.key,
                                Some(q) => { tracing::warn!(?request, expected = ?q.request, "telescope reply out of order"); q.key }
                                None => format!("{p}/mount/telescope/command"),
                            };
                            if refusal == RefusalCode::None {
                                report.accepted += 1;
                                telescope_reason.clear();
                                tracing::info!(%key, ?request, "telescope command accepted");
                            } else {
                                let reason = format!("{:?} refused by the mount: {}", request, refusal_text(refusal));
                                telescope_reason = reason.clone();
                                last_rejection = Refusal { malformed: false, reason }.count(&key, &mut report);
                            }
                            let s = status(&axes, &alive, &report, &last_rejection);
                            publish(&status_pub, s.encode(), &mut report).await;
                        }
                        Message::TelescopeTarget { node, ra_h, dec_deg } if node == cfg.ids.mount => {
                            target = Some((ra_h, dec_deg));
                        }
                        Message::TelescopeStatus { node, state, pier_side, track, refusal, time_to_target_s, following_error_arcsec } if node == cfg.ids.mount => {
                            let (mut ra, mut dec, mut alt, mut az) = (0.0, 0.0, 0.0, 0.0);
                            if let Some(t) = &cfg.telescope {
                                let a = t.frame.axes([f64::from(axes[0].position), f64::from(axes[1].position)]);
                                (ra, dec) = (a.ra_deg, a.dec_deg);
                                (alt, az) = t.area.altaz(a);
                            }
                            if refusal == RefusalCode::TargetLost && telescope_reason.is_empty() {
                                telescope_reason = refusal_text(refusal).to_string();
                            }
                            let msg = TelescopeStatusMsg {
                                version: VERSION,
                                time_s: f64::from(axes[0].cycle) * cfg.period_s,
                                state: state as u8,
                                pier_side: pier_side as u8,
                                track: track as u8,
                                refusal: refusal as u8,
                                reason: if refusal == RefusalCode::None { String::new() } else { telescope_reason.clone() },
                                has_target: u8::from(target.is_some()),
                                target_ra_h: target.map_or(0.0, |t| f64::from(t.0)),
                                target_dec_deg: target.map_or(0.0, |t| f64::from(t.1)),
                                time_to_target_s,
                                following_error_arcsec,
                                axis_ra_deg: ra,
                                axis_dec_deg: dec,
                                alt_deg: alt,
                                az_deg: az,
                            };
                            publish(&telescope_pub, msg.encode(), &mut report).await;
                        }
                        Message::DriveStatus { node, faults, applied_hz, .. } => {
                            if let Some(i) = (0..2).find(|i| cfg.ids.axis(*i).driver == node) {
                                axes[i as usize].applied_hz = applied_hz as f32;
                                axes[i as usize].drive_faults = faults;
                            }
                        }
                        Message::AxisStatus { node, mode, state, faults, setpoint } => {
                            if let Some(i) = (0..2).find(|i| cfg.ids.axis(*i).controller == node) {
                                let a = &mut axes[i as usize];
                                a.mode = mode as u8;
                                a.state = Some(state as u8);
                                a.faults = faults;
                                a.setpoint = setpoint;
                            }
                        }
                        Message::AxisTelemetry { node, position_deg, velocity_deg_s } => {
                            if let Some(i) = (0..2).find(|i| cfg.ids.axis(*i).controller == node) {
                                let a = &mut axes[i as usize];
                                a.position = position_deg;
                                a.velocity = velocity_deg_s;
                                a.reports = a.reports.wrapping_add(1);
                                if a.reports % cfg.telemetry_every.max(1) == 0 {
                                    let msg = AxisStateMsg {
                                        version: VERSION,
                                        axis: i,
                                        time_s: f64::from(a.cycle) * cfg.period_s,
                                        mode: a.mode,
                                        state: a.state.unwrap_or(AxisState::Idle as u8),
                                        setpoint: a.setpoint,
                                        position_deg: a.position,
                                        velocity_deg_s: a.velocity,
                                        command_hz: a.applied_hz,
                                        faults: a.faults | (u16::from(a.drive_faults) << 8),
                                    };
                                    publish(&state_pubs[i as usize], msg.encode(), &mut report).await;
                                }
                            }
                        }
                        _ => {}
                    }
                }
                s = setpoints.recv_async() => {
                    let Ok(sample) = s else { return Err(z("setpoint subscriber closed")) };
                    let key = sample.key_expr().as_str().to_string();
                    let known = [axes[0].reports > 0, axes[1].reports > 0];
                    let positions = [f64::from(axes[0].position), f64::from(axes[1].position)];
                    let verdict = setpoint_request(&cfg, &p, &key, &sample.payload().to_bytes(), &mut last_setpoint)
                        .and_then(|(axis, mode, value)| {
                            working_area_check(&cfg, axis, mode, value, positions, known)?;
                            Ok((axis, mode, value))
                        });
                    match verdict {
                        Ok((axis, mode, value)) => {
                            setpoint_seq = setpoint_seq.wrapping_add(1);
                            port.send(Message::Setpoint {
                                node: cfg.ids.axis(axis).controller,
                                mode,
                                seq: setpoint_seq,
                                value: value as f32,
                            }).await;
                            report.accepted += 1;
                            tracing::info!(%key, ?mode, value, "setpoint accepted");
                        }
                        Err(r) => {
                            last_rejection = r.count(&key, &mut report);
                            let s = status(&axes, &alive, &report, &last_rejection);
                            publish(&status_pub, s.encode(), &mut report).await;
                        }
                    }
                }
                c = commands.recv_async() => {
                    let Ok(sample) = c else { return Err(z("command subscriber closed")) };
                    let key = sample.key_expr().as_str().to_string();
                    match MountCommandMsg::decode(&sample.payload().to_bytes()) {
                        Ok(m) => {
                            let axes_mask = torus_protocol::can::AxisMask::new(m.axes)
                                .unwrap_or(torus_protocol::can::AxisMask::BOTH);
                            let msg = match m.command() {
                                Some(RemoteCommand::EStop) | None => Message::EStop { source: cfg.id },
                                Some(RemoteCommand::Mount(command)) => Message::MountCommand { command, axes: axes_mask },
                            };
                            port.send(msg).await;
                            report.accepted += 1;
                            tracing::info!(%key, command = m.command, axes = m.axes, "command accepted");
                        }
                        Err(e) => {
                            let r = Refusal { malformed: true, reason: e.to_string() };
                            last_rejection = r.count(&key, &mut report);
                            let s = status(&axes, &alive, &report, &last_rejection);
                            publish(&status_pub, s.encode(), &mut report).await;
                        }
                    }
                }
                c = telescope_commands.recv_async() => {
                    let Ok(sample) = c else { return Err(z("telescope command subscriber closed")) };
                    let key = sample.key_expr().as_str().to_string();
                    match TelescopeCommandMsg::decode(&sample.payload().to_bytes()) {
                        Ok(m) => {
                            let node = cfg.ids.mount;
                            let request = m.request().unwrap_or(TelescopeRequest::Stop);
                            let msg = match request {
                                TelescopeRequest::Goto => Message::TelescopeGoto { node, ra_h: m.ra_h as f32, dec_deg: m.dec_deg as f32 },
                                TelescopeRequest::Track => Message::TelescopeTrack {
                                    node,
                                    mode: m.track_mode().unwrap_or(TrackMode::Off),
                                    ra_rate_arcsec_s: m.ra_rate_arcsec_s as f32,
                                    dec_rate_arcsec_s: m.dec_rate_arcsec_s as f32,
                                },
                                TelescopeRequest::Stop => Message::TelescopeCommand { node, command: TelescopeCommandKind::Stop },
                                TelescopeRequest::Park => Message::TelescopeCommand { node, command: TelescopeCommandKind::Park },
                                TelescopeRequest::Unpark => Message::TelescopeCommand { node, command: TelescopeCommandKind::Unpark },
                            };
                            // f32 on the wire: an RA just below 24 h may round up to 24.
                            if msg.encode().is_err() {
                                let r = Refusal { malformed: false, reason: format!("{msg:?} does not fit the CAN frame") };
                                last_rejection = r.count(&key, &mut report);
                            } else {
                                port.send(msg).await;
                                pending.push_back(Pending { key: key.clone(), request, since: Instant::now() });
                                tracing::info!(%key, ?request, "telescope command forwarded");
                                continue;
                            }
                        }
                        Err(e) => {
                            let r = Refusal { malformed: true, reason: e.to_string() };
                            last_rejection = r.count(&key, &mut report);
                        }
                    }
                    let s = status(&axes, &alive, &report, &last_rejection);
                    publish(&status_pub, s.encode(), &mut report).await;
                }
                q = queryable.recv_async() => {
                    let Ok(query) = q else { return Err(z("queryable closed")) };
                    report.queries += 1;
                    let asked = query.key_expr().clone();
                    for (name, doc) in &cfg.documents {
                        let key = format!("{p}/config/{name}");
                        let Ok(k) = zenoh::key_expr::KeyExpr::try_from(key.as_str()) else { continue };
                        if asked.intersects(&k) {
                            let body = serde_json::to_vec(doc).unwrap_or_default();
                            if let Err(e) = query.reply(k, body).encoding(Encoding::APPLICATION_JSON).await {
                                tracing::warn!("query reply: {e}");
                            }
                        }
                    }
                    if asked.intersects(&zenoh::key_expr::KeyExpr::try_from(format!("{p}/config/status")).map_err(z)?) {
                        let s = serde_json::json!({
                            "axis_state": axes.iter().map(|a| a.state).collect::<Vec<_>>(),
                            "nodes_alive": alive.keys().map(|n| cfg.ids.key_name(*n)).collect::<Vec<_>>(),
                            "bridge": &report,
                        });
                        let _ = query
                            .reply(format!("{p}/config/status"), serde_json::to_vec(&s).unwrap_or_default())
                            .encoding(Encoding::APPLICATION_JSON)
                            .await;
                    }
                }
            }
        }
        Ok(report)
    }
}

async fn publish(p: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>, report: &mut BridgeReport) {
    match p.put(bytes).await {
        Ok(()) => report.published += 1,
        Err(e) => {
            report.publish_errors += 1;
            if report.publish_errors.is_power_of_two() {
                tracing::warn!("publish failed: {e}");
            }
        }
    }
}

struct Refusal {
    malformed: bool,
    reason: String,
}

impl Refusal {
    /// Count it and log it; the text for `mount/status` names the key.
    fn count(self, key: &str, report: &mut BridgeReport) -> String {
        if self.malformed {
            report.malformed += 1;
        }
        report.rejected += 1;
        let text = format!("{key}: {}", self.reason);
        tracing::warn!("refused {text}");
        text
    }
}

/// Validate a setpoint sample completely before anything goes on the bus.
fn setpoint_request(
    cfg: &BridgeConfig,
    prefix: &str,
    key: &str,
    payload: &[u8],
    last: &mut [Option<Instant>; 2],
) -> Result<(u8, SetpointMode, f64), Refusal> {
    let refuse = |malformed, reason: String| Refusal { malformed, reason };
    let axis_name = key
        .strip_prefix(prefix)
        .and_then(|k| k.strip_prefix("/axis/"))
        .and_then(|k| k.strip_suffix("/setpoint"))
        .unwrap_or("");
    let Some(axis) = AXES.iter().position(|a| *a == axis_name) else {
        return Err(refuse(
            false,
            format!("unknown axis {axis_name:?} (ascension or declination)"),
        ));
    };
    let m = SetpointMsg::decode(payload).map_err(|e| refuse(true, e.to_string()))?;
    let mode = m.mode();
    cfg.limits[axis]
        .check(mode, m.value)
        .map_err(|r| refuse(false, r))?;
    let now = Instant::now();
    if let Some(prev) = last[axis]
        && now.duration_since(prev) < cfg.min_setpoint_interval
    {
        return Err(refuse(
            false,
            format!(
                "more than one setpoint per {} ms for {axis_name}",
                cfg.min_setpoint_interval.as_millis()
            ),
        ));
    }
    last[axis] = Some(now);
    Ok((axis as u8, mode, m.value))
}

/// A position setpoint moves one axis with the other where it is: every pose on the way and at
/// the end must clear the axis ranges, the pier and the configured zones. (The horizon limit
/// guards sky targets, `mount/telescope/command`; park itself is below the horizon at low
/// latitudes.)
fn working_area_check(
    cfg: &BridgeConfig,
    axis: u8,
    mode: SetpointMode,
    value: f64,
    positions: [f64; 2],
    known: [bool; 2],
) -> Result<(), Refusal> {
    let Some(t) = &cfg.telescope else {
        return Ok(());
    };
    if mode != SetpointMode::Position {
        return Ok(());
    }
    if !(known[0] && known[1]) {
        return Err(Refusal {
            malformed: false,
            reason: "no telemetry from both axes yet: the working area cannot be checked".into(),
        });
    }
    let from = t.frame.axes(positions);
    let mut to_loop = positions;
    to_loop[axis as usize] = value;
    let to = t.frame.axes(to_loop);
    t.area.check_path(from, to).map_err(|e| Refusal {
        malformed: false,
        reason: format!("outside the working area: {}", e.reason),
    })
}

/// A Zenoh configuration with pinned endpoints and no multicast scouting (unreliable across
/// subnets and on multi-homed hosts). `mode`: "peer", "client" or "router".
pub fn zenoh_config(
    mode: &str,
    listen: &[String],
    connect: &[String],
    file: Option<&std::path::Path>,
) -> Result<zenoh::Config, BridgeError> {
    let mut c = match file {
        Some(f) => zenoh::Config::from_file(f).map_err(|e| z(format!("{}: {e}", f.display())))?,
        None => zenoh::Config::default(),
    };
    c.insert_json5("mode", &format!("{mode:?}")).map_err(z)?;
    if !listen.is_empty() {
        c.insert_json5(
            "listen/endpoints",
            &serde_json::to_string(listen).map_err(z)?,
        )
        .map_err(z)?;
    }
    if !connect.is_empty() {
        c.insert_json5(
            "connect/endpoints",
            &serde_json::to_string(connect).map_err(z)?,
        )
        .map_err(z)?;
    }
    c.insert_json5("scouting/multicast/enabled", "false")
        .map_err(z)?;
    Ok(c)
}

pub async fn open(config: zenoh::Config) -> Result<zenoh::Session, BridgeError> {
    zenoh::open(config).await.map_err(z)
}

/// Remote commands as a client sends them.
pub fn command_payload(command: RemoteCommand, axes: u8) -> Vec<u8> {
    MountCommandMsg::new(command, axes).encode()
}

pub fn setpoint_payload(mode: SetpointMode, value: f64) -> Vec<u8> {
    SetpointMsg::new(mode, value).encode()
}

pub fn parse_command(name: &str) -> Option<RemoteCommand> {
    Some(match name {
        "stop" => RemoteCommand::Mount(MountCommandKind::Stop),
        "clear" => RemoteCommand::Mount(MountCommandKind::ClearFaults),
        "enable" => RemoteCommand::Mount(MountCommandKind::Enable),
        "disable" => RemoteCommand::Mount(MountCommandKind::Disable),
        "estop" => RemoteCommand::EStop,
        _ => return None,
    })
}
