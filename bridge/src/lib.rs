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

use torus_nodes::bus::{BusError, CanBus};
use torus_nodes::controller::AxisLimits;
use torus_nodes::node::Port;
use torus_protocol::can::{MountCommandKind, SetpointMode};
use torus_protocol::nodes::NodeIds;
use torus_protocol::remote::{
    AxisStateMsg, MountCommandMsg, MountStatusMsg, NodeTimingMsg, Payload, RemoteCommand,
    SetpointMsg, TelescopeReplyMsg, TelescopeSettingsMsg, TelescopeStatusMsg, VERSION,
};
use zenoh::bytes::Encoding;

pub mod access;
pub mod client;
mod core;
pub mod link;
pub mod sessions;
mod timing;
pub use access::{AccessError, RouterAccess};
pub use core::{BridgeCore, Out, REPLY_TIMEOUT};
pub use link::{
    ClientTls, CommandLink, LinkError, LinkOptions, MountLink, MountView, client_config,
};

pub use sessions::Session;
/// For the tests that act as foreign Zenoh clients (raw payloads, other users); the stack's
/// own crates go through this crate's types.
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
    /// The site as configured (its UT1−UTC and weather); latitude, longitude and elevation
    /// follow the mount's settings as it reports them. For the sidereal time in the status.
    pub site: torus_control::astro::Site,
}

pub use torus_protocol::documents::BridgeReport;

pub struct Bridge {
    pub cfg: BridgeConfig,
    pub session: zenoh::Session,
}

impl Bridge {
    /// Serve until `stop` resolves: the Zenoh side of [`BridgeCore`], which decides.
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<BridgeReport, BridgeError> {
        let Bridge { cfg, session } = self;
        tokio::pin!(stop);
        let mut core = BridgeCore::new(cfg);
        let p = core.prefix().to_string();
        let cfg = core.config().clone();
        let mut port = Port::new(bus, cfg.id);
        let Declared {
            publishers,
            setpoints,
            commands,
            telescope_commands,
            telescope_requests,
            config,
        } = Declared::on(&session, &p, cfg.ids).await?;
        let mut pending = Pending::default();
        let mut beat = tokio::time::interval(cfg.heartbeat_period);
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut status_tick = tokio::time::interval(Duration::from_secs(1));
        status_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let start = tokio::time::Instant::now();
        let mut out: Vec<Out> = Vec::new();

        // Zenoh's side runs in a task of its own: a slow network holds up publications (and
        // then drops them, counted), never the bus reader.
        let (outbox, publisher) = Outbox::start(publishers);

        loop {
            core.report.bus = port.counters;
            outbox.count(&mut core.report);
            let now = start.elapsed();
            tokio::select! {
                _ = &mut stop => break,
                _ = beat.tick() => core.on_heartbeat_tick(now, &mut out),
                _ = status_tick.tick() => core.on_status_tick(now, &mut out),
                m = port.recv() => {
                    let Some(m) = m? else { continue };
                    core.on_frame(now, m, &mut out);
                }
                s = setpoints.recv_async() => {
                    let Ok(sample) = s else { return Err(z("setpoint subscriber closed")) };
                    let key = sample.key_expr().as_str();
                    core.on_setpoint(now, key, &sample.payload().to_bytes(), &mut out);
                }
                c = commands.recv_async() => {
                    let Ok(sample) = c else { return Err(z("command subscriber closed")) };
                    let key = sample.key_expr().as_str();
                    core.on_mount_command(key, &sample.payload().to_bytes(), &mut out);
                }
                c = telescope_commands.recv_async() => {
                    let Ok(sample) = c else { return Err(z("telescope command subscriber closed")) };
                    let key = sample.key_expr().as_str();
                    core.on_telescope_command(now, key, &sample.payload().to_bytes(), &mut out);
                }
                q = telescope_requests.recv_async() => {
                    let Ok(query) = q else { return Err(z("telescope request queryable closed")) };
                    let payload = query.payload().map(|b| b.to_bytes().to_vec()).unwrap_or_default();
                    let key = query.key_expr().as_str().to_string();
                    pending.next_query += 1;
                    let id = pending.next_query;
                    pending.waiting.insert(id, query);
                    core.on_telescope_request(now, &key, id, &payload, &mut out);
                }
                q = config.recv_async() => {
                    let Ok(query) = q else { return Err(z("queryable closed")) };
                    core.report.queries += 1;
                    answer_config(&query, &core, &p, start.elapsed()).await;
                }
            }
            core.flush_status(start.elapsed(), &mut out);
            for o in out.drain(..) {
                deliver(o, &mut core, &mut port, &outbox, &mut pending, &session).await;
            }
        }
        let Outbox { tx, counts } = outbox;
        drop(tx);
        // Everything posted goes out before the session does.
        let _ = publisher.await;
        core.report.bus = port.counters;
        Outbox::count_into(&counts, &mut core.report);
        Ok(core.report)
    }
}

type Samples =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;
type Queries = zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>;

/// What the bridge declares on its session: the publishers (handed to the outbox's task), and
/// the subscribers and queryables it serves.
struct Declared {
    publishers: Publishers,
    setpoints: Samples,
    commands: Samples,
    telescope_commands: Samples,
    telescope_requests: Queries,
    config: Queries,
}

impl Declared {
    async fn on(session: &zenoh::Session, p: &str, ids: NodeIds) -> Result<Self, BridgeError> {
        let mut states = Vec::new();
        for axis in AXES {
            states.push(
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
        let publisher = |key: String, name: &'static str| {
            session
                .declare_publisher(key)
                .encoding(enc(name))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
        };
        let subscriber = |key: String| session.declare_subscriber(key);
        Ok(Self {
            publishers: Publishers {
                states,
                status: publisher(format!("{p}/mount/status"), MountStatusMsg::NAME)
                    .await
                    .map_err(z)?,
                telescope: publisher(
                    format!("{p}/mount/telescope/status"),
                    TelescopeStatusMsg::NAME,
                )
                .await
                .map_err(z)?,
                settings: publisher(
                    format!("{p}/mount/telescope/settings"),
                    TelescopeSettingsMsg::NAME,
                )
                .await
                .map_err(z)?,
                timing: BTreeMap::new(),
                session: session.clone(),
                prefix: p.to_string(),
                ids,
            },
            setpoints: subscriber(format!("{p}/axis/*/setpoint"))
                .await
                .map_err(z)?,
            commands: subscriber(format!("{p}/mount/command")).await.map_err(z)?,
            telescope_commands: subscriber(format!("{p}/mount/telescope/command"))
                .await
                .map_err(z)?,
            telescope_requests: session
                .declare_queryable(format!("{p}/mount/telescope/request"))
                .await
                .map_err(z)?,
            config: session
                .declare_queryable(format!("{p}/config/**"))
                .await
                .map_err(z)?,
        })
    }
}

/// What the Zenoh side holds across cycles: queries waiting for the mount's verdict (by the
/// id the core knows them by), and a liveliness token per node heard.
#[derive(Default)]
struct Pending {
    waiting: BTreeMap<u64, zenoh::query::Query>,
    next_query: u64,
    tokens: BTreeMap<u8, zenoh::liveliness::LivelinessToken>,
}

/// `config/**`: the configuration's documents, the pointing model and the bridge's status,
/// each that the query's key matches.
async fn answer_config(query: &zenoh::query::Query, core: &BridgeCore, p: &str, uptime: Duration) {
    let asked = query.key_expr().clone();
    let key = |name: &str| zenoh::key_expr::KeyExpr::try_from(format!("{p}/config/{name}")).ok();
    for (name, doc) in &core.config().documents {
        if let Some(k) = key(name)
            && asked.intersects(&k)
        {
            reply_json(query, k, doc).await;
        }
    }
    // The live documents are built only when a query asks for them.
    if let Some(k) = key("pointing")
        && asked.intersects(&k)
    {
        reply_json(query, k, &core.pointing_document()).await;
    }
    if let Some(k) = key("status")
        && asked.intersects(&k)
    {
        reply_json(query, k, &core.status_document(uptime)).await;
    }
}

/// One thing the core decided: onto the bus, into the outbox, a verdict to its query, a node's
/// liveliness token declared or dropped.
async fn deliver<B: CanBus>(
    o: Out,
    core: &mut BridgeCore,
    port: &mut Port<B>,
    outbox: &Outbox,
    pending: &mut Pending,
    session: &zenoh::Session,
) {
    let report = &mut core.report;
    match o {
        Out::Send(m) => {
            port.send(m).await;
        }
        Out::AxisState(i, msg) => outbox.post(Topic::AxisState(i), msg.encode(), report),
        Out::MountStatus(msg) => outbox.post(Topic::MountStatus, msg.encode(), report),
        Out::TelescopeStatus(msg) => outbox.post(Topic::TelescopeStatus, msg.encode(), report),
        Out::TelescopeSettings(msg) => outbox.post(Topic::TelescopeSettings, msg.encode(), report),
        Out::Answer(id, msg) => {
            if let Some(query) = pending.waiting.remove(&id) {
                let key = query.key_expr().clone();
                if let Err(e) = query
                    .reply(key, msg.encode())
                    .encoding(enc(TelescopeReplyMsg::NAME))
                    .await
                {
                    tracing::warn!("telescope request reply: {e}");
                }
            }
        }
        Out::NodeUp(node) => {
            let key = format!(
                "{}/node/{}",
                core.prefix(),
                core.config().ids.key_name(node)
            );
            match session.liveliness().declare_token(key).await {
                Ok(t) => {
                    pending.tokens.insert(node, t);
                }
                Err(e) => {
                    tracing::warn!(node, "liveliness token: {e}");
                    core.token_failed(node);
                }
            }
        }
        // Dropping the token undeclares it: clients see the node leave.
        Out::NodeDown(node) => {
            pending.tokens.remove(&node);
        }
        Out::NodeTiming(msg) => outbox.post(Topic::NodeTiming(msg.node), msg.encode(), report),
    }
}

/// The Zenoh encoding of payload type `name` (its schema carries the protocol version).
fn enc(name: &str) -> Encoding {
    Encoding::APPLICATION_OCTET_STREAM.with_schema(format!("torus/{VERSION}/{name}"))
}

/// How many publications may wait for Zenoh: a few cycles' worth of everything the bridge
/// publishes.
const OUTBOX: usize = 64;

/// Which publisher a payload goes to.
#[derive(Debug, Clone, Copy)]
enum Topic {
    AxisState(usize),
    MountStatus,
    TelescopeStatus,
    TelescopeSettings,
    /// A node's timing, by node id.
    NodeTiming(u8),
}

struct Publishers {
    states: Vec<zenoh::pubsub::Publisher<'static>>,
    status: zenoh::pubsub::Publisher<'static>,
    telescope: zenoh::pubsub::Publisher<'static>,
    settings: zenoh::pubsub::Publisher<'static>,
    /// `node/<name>/timing`, declared for each node as it is first heard.
    timing: BTreeMap<u8, zenoh::pubsub::Publisher<'static>>,
    session: zenoh::Session,
    prefix: String,
    ids: torus_protocol::nodes::NodeIds,
}

impl Publishers {
    async fn timing(&mut self, node: u8) -> Option<&zenoh::pubsub::Publisher<'static>> {
        if !self.timing.contains_key(&node) {
            let key = format!("{}/node/{}/timing", self.prefix, self.ids.key_name(node));
            match self
                .session
                .declare_publisher(key)
                .encoding(enc(NodeTimingMsg::NAME))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .await
            {
                Ok(p) => {
                    self.timing.insert(node, p);
                }
                Err(e) => {
                    tracing::warn!(node, "timing publisher: {e}");
                    return None;
                }
            }
        }
        self.timing.get(&node)
    }
}

#[derive(Default)]
struct PublishCounts {
    published: std::sync::atomic::AtomicU64,
    errors: std::sync::atomic::AtomicU64,
}

/// The bridge loop's end of the publishing task: posting never waits.
struct Outbox {
    tx: tokio::sync::mpsc::Sender<(Topic, Vec<u8>)>,
    counts: std::sync::Arc<PublishCounts>,
}

impl Outbox {
    /// The outbox and the end its publishing task reads.
    fn new() -> (Self, tokio::sync::mpsc::Receiver<(Topic, Vec<u8>)>) {
        let (tx, rx) = tokio::sync::mpsc::channel::<(Topic, Vec<u8>)>(OUTBOX);
        let counts = std::sync::Arc::new(PublishCounts::default());
        (Self { tx, counts }, rx)
    }

    fn start(mut p: Publishers) -> (Self, tokio::task::JoinHandle<()>) {
        let (outbox, mut rx) = Self::new();
        let c = outbox.counts.clone();
        let task = tokio::spawn(async move {
            while let Some((topic, bytes)) = rx.recv().await {
                let publisher = match topic {
                    Topic::AxisState(i) => match p.states.get(i) {
                        Some(p) => p,
                        None => continue,
                    },
                    Topic::MountStatus => &p.status,
                    Topic::TelescopeStatus => &p.telescope,
                    Topic::TelescopeSettings => &p.settings,
                    Topic::NodeTiming(node) => match p.timing(node).await {
                        Some(p) => p,
                        None => continue,
                    },
                };
                publish(publisher, bytes, &c).await;
            }
        });
        (outbox, task)
    }

    fn post(&self, topic: Topic, bytes: Vec<u8>, report: &mut BridgeReport) {
        if self.tx.try_send((topic, bytes)).is_err() {
            report.publish_dropped += 1;
            if report.publish_dropped.is_power_of_two() {
                tracing::warn!(
                    dropped = report.publish_dropped,
                    "Zenoh is not keeping up: publications dropped"
                );
            }
        }
    }

    fn count(&self, report: &mut BridgeReport) {
        Self::count_into(&self.counts, report);
    }

    fn count_into(counts: &PublishCounts, report: &mut BridgeReport) {
        use std::sync::atomic::Ordering::Relaxed;
        report.published = counts.published.load(Relaxed);
        report.publish_errors = counts.errors.load(Relaxed);
    }
}

async fn reply_json(
    query: &zenoh::query::Query,
    key: zenoh::key_expr::KeyExpr<'_>,
    doc: &impl serde::Serialize,
) {
    let body = match serde_json::to_vec(doc) {
        Ok(b) => b,
        Err(e) => {
            tracing::warn!("{key}: not answered, the document does not serialise: {e}");
            return;
        }
    };
    if let Err(e) = query
        .reply(key, body)
        .encoding(Encoding::APPLICATION_JSON)
        .await
    {
        tracing::warn!("query reply: {e}");
    }
}

async fn publish(p: &zenoh::pubsub::Publisher<'_>, bytes: Vec<u8>, counts: &PublishCounts) {
    use std::sync::atomic::Ordering::Relaxed;
    match p.put(bytes).await {
        Ok(()) => {
            counts.published.fetch_add(1, Relaxed);
        }
        Err(e) => {
            let n = counts.errors.fetch_add(1, Relaxed) + 1;
            if n.is_power_of_two() {
                tracing::warn!("publish failed: {e}");
            }
        }
    }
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
    // Room for a few milliseconds of telemetry per peer (Zenoh's default is two batches,
    // dropped after 1 ms of waiting: a scheduler stall of the sending thread lost states to
    // subscribers that were keeping up). Batches are allocated only when used.
    c.insert_json5("transport/link/tx/queue/size/data", "16")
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

/// Serve simulated plate solves on `{prefix}/sim/solve` until `stop`: each query is answered
/// with `solve()` (a [`PlateSolveMsg`](torus_protocol::remote::PlateSolveMsg)), or an error
/// reply with the reason. Only where a plant is simulated; the router lets operators ask.
pub async fn serve_plate_solves(
    session: &zenoh::Session,
    prefix: &str,
    mut solve: impl FnMut() -> Result<torus_protocol::remote::PlateSolveMsg, String>,
    stop: impl std::future::Future<Output = ()>,
) -> Result<(), String> {
    use torus_protocol::remote::{Payload, PlateSolveMsg};
    let key = format!("{}/sim/solve", prefix.trim_end_matches('/'));
    let queryable = session
        .declare_queryable(&key)
        .await
        .map_err(|e| format!("declaring {key}: {e}"))?;
    tokio::pin!(stop);
    loop {
        tokio::select! {
            _ = &mut stop => return Ok(()),
            q = queryable.recv_async() => {
                let Ok(query) = q else { return Err(format!("{key}: queryable closed")) };
                let sent = match solve() {
                    Ok(m) => query
                        .reply(&key, m.encode())
                        .encoding(Encoding::APPLICATION_OCTET_STREAM.with_schema(PlateSolveMsg::schema()))
                        .await,
                    Err(e) => query.reply_err(e).await,
                };
                if let Err(e) = sent {
                    tracing::warn!("plate solve reply: {e}");
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_outbox_drops_and_counts_instead_of_waiting() {
        let (outbox, mut rx) = Outbox::new();
        let mut report = BridgeReport::default();
        // Nobody publishing: the bus reader's posts fill the outbox, then are dropped, each
        // counted, and not one waits.
        for _ in 0..OUTBOX + 5 {
            outbox.post(Topic::AxisState(0), vec![1, 2, 3], &mut report);
        }
        assert_eq!(report.publish_dropped, 5);
        // What was kept goes out in order once Zenoh takes it again.
        let mut kept = 0;
        while rx.try_recv().is_ok() {
            kept += 1;
        }
        assert_eq!(kept, OUTBOX);
        outbox.post(Topic::MountStatus, vec![4], &mut report);
        assert_eq!(report.publish_dropped, 5);
    }
}
