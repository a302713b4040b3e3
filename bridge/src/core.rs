//! The bridge's behaviour without Zenoh: what it makes of each frame, each remote request and
//! each tick, as [`Out`]s for the shell in [`crate::Bridge::run`] to publish, send or declare.
//! The views of the axes and the telescope, the liveliness bookkeeping, request validation and
//! the telescope commands waiting for the mount's verdict all live here, and are tested by
//! calling them.

use std::collections::{BTreeMap, VecDeque};
use std::time::Duration;

use torus_nodes::node::Heartbeat;
use torus_protocol::Message;
use torus_protocol::can::{
    AxisMask, AxisState, ModelTerm, NodeRole, NodeState, PierSideCode, RefusalCode, SetpointMode,
    TelescopeRequest, TelescopeState,
};
use torus_protocol::remote::{
    AxisStateMsg, MountCommandMsg, MountStatusMsg, NodeTimingMsg, Payload, RemoteCommand,
    SetpointMsg, TelescopeCommandMsg, TelescopeReplyMsg, TelescopeSettingsMsg, TelescopeStatusMsg,
    VERSION, refusal_text,
};
use torus_protocol::telescope::Equatorial;

use crate::timing::NodeTimings;
use crate::{AXES, BridgeConfig, BridgeReport};
use torus_protocol::documents::{NodeHeard, PointingDocument, PointingTerm, StatusDocument};

/// How long the mount node has to answer a forwarded command.
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(2);
/// Refusals publish the mount status at most this often (a verdict still reaches its client
/// within a few cycles).
pub const STATUS_HOLDOFF: Duration = Duration::from_millis(50);

/// What the shell does for the core.
#[derive(Debug, Clone, PartialEq)]
pub enum Out {
    /// Put this frame on the bus.
    Send(Message),
    /// Publish on `axis/<axis>/state`.
    AxisState(usize, AxisStateMsg),
    /// Publish on `mount/status`.
    MountStatus(MountStatusMsg),
    /// Publish on `mount/telescope/status`.
    TelescopeStatus(TelescopeStatusMsg),
    /// Publish on `mount/telescope/settings`.
    TelescopeSettings(TelescopeSettingsMsg),
    /// Answer the `mount/telescope/request` query with this id (and forget it).
    Answer(u64, TelescopeReplyMsg),
    /// A node is heard (first time, or again after silence): declare its liveliness token.
    NodeUp(u8),
    /// A node went silent: undeclare its token.
    NodeDown(u8),
    /// Publish on `node/<name>/timing`.
    NodeTiming(NodeTimingMsg),
}

/// A telescope command forwarded to the mount node, waiting for its `TelescopeReply`.
struct Pending {
    key: String,
    request: TelescopeRequest,
    since: Duration,
    /// The `mount/telescope/request` query to answer, if it came as one.
    query: Option<u64>,
}

#[derive(Default, Clone, Copy)]
struct AxisView {
    cycle: u32,
    /// `None` until the controller's status is heard.
    mode: Option<SetpointMode>,
    state: Option<AxisState>,
    setpoint: f32,
    faults: u16,
    drive_faults: u8,
    position: f32,
    velocity: f32,
    applied_hz: f32,
    reports: u32,
}

/// Why a request was refused.
struct Refusal {
    malformed: bool,
    reason: String,
}

impl Refusal {
    fn new(reason: impl Into<String>) -> Self {
        Self {
            malformed: false,
            reason: reason.into(),
        }
    }

    fn malformed(reason: impl Into<String>) -> Self {
        Self {
            malformed: true,
            reason: reason.into(),
        }
    }
}

/// The bridge's state. Time is the shell's monotonic time since start.
/// How long the mount's last position frames stand for where it points.
const POINTING_FRESH: Duration = Duration::from_secs(1);

pub struct BridgeCore {
    cfg: BridgeConfig,
    prefix: String,
    heartbeat: Heartbeat,
    axes: [AxisView; 2],
    /// Nodes heard, and when last.
    alive: BTreeMap<u8, Duration>,
    last_setpoint: [Option<Duration>; 2],
    /// Setpoints sent (their `seq`).
    setpoints: u16,
    pending: VecDeque<Pending>,
    target: Option<(f32, f32)>,
    /// The mount's state from its last status (`None`: no mount heard).
    mount_state: Option<TelescopeState>,
    /// The mount's last TelescopeMotion: guiding bits, moving bits, flags.
    motion: (u8, u8, u8),
    /// Where the tube points (ICRS RA h, Dec deg; alt, az deg) from the frames the mount
    /// sends before each status, used by that status only.
    position: Option<((f64, f64), Duration)>,
    horizontal: Option<((f64, f64), Duration)>,
    /// The mount's UTC, Unix seconds, as last reported.
    clock: Option<f64>,
    /// Queries the mount has answered, waiting for the status it sends right after its
    /// reply (so the answer carries the state the command led to).
    answered: Vec<(u64, TelescopeRequest, RefusalCode, String)>,
    last_telescope: Option<TelescopeStatusMsg>,
    /// The pier side in the mount's last reply.
    reply_side: PierSideCode,
    /// The pointing model as the mount's TelescopeModelTerm frames report it.
    model: [Option<(f32, f32)>; 9],
    model_observations: u8,
    /// The mount's settings as its TelescopeSetting frames report them (`None` until each
    /// has been heard once).
    settings: [Option<f64>; 10],
    telescope_reason: String,
    last_rejection: String,
    /// What happened; the shell adds what it publishes and the bus counters.
    pub report: BridgeReport,
    /// A refusal changed the status since it was last published.
    status_due: bool,
    /// When the status was last published (for [`STATUS_HOLDOFF`]).
    last_status: Option<Duration>,
    /// Each node's timing, from its timing frames.
    timings: NodeTimings,
}

impl BridgeCore {
    pub fn new(cfg: BridgeConfig) -> Self {
        let prefix = cfg.prefix.trim_end_matches('/').to_string();
        Self {
            cfg,
            prefix,
            heartbeat: Heartbeat::new(NodeRole::Bridge),
            axes: [AxisView::default(); 2],
            alive: BTreeMap::new(),
            last_setpoint: [None; 2],
            setpoints: 0,
            pending: VecDeque::new(),
            target: None,
            mount_state: None,
            motion: (0, 0, 0),
            position: None,
            horizontal: None,
            clock: None,
            answered: Vec::new(),
            last_telescope: None,
            reply_side: PierSideCode::Unknown,
            model: [None; 9],
            model_observations: 0,
            settings: [None; 10],
            telescope_reason: String::new(),
            last_rejection: String::new(),
            report: BridgeReport::default(),
            status_due: false,
            last_status: None,
            timings: NodeTimings::default(),
        }
    }

    /// The key prefix, without a trailing `/`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    pub fn config(&self) -> &BridgeConfig {
        &self.cfg
    }

    /// The summary published on `mount/status`.
    pub fn mount_status(&self) -> MountStatusMsg {
        let a = &self.axes;
        MountStatusMsg {
            version: VERSION,
            time_s: f64::from(a[0].cycle.max(a[1].cycle)) * self.cfg.period_s,
            axis_state: [a[0].state, a[1].state],
            nodes_alive: self.alive.keys().copied().collect(),
            accepted: self.report.accepted,
            rejected: self.report.rejected,
            malformed: self.report.malformed,
            last_rejection: self.last_rejection.clone(),
        }
    }

    /// The answer to a `config/status` query.
    pub fn status_document(&self, now: Duration) -> StatusDocument {
        StatusDocument {
            axis_state: [self.axes[0].state, self.axes[1].state],
            nodes_alive: self
                .alive
                .keys()
                .map(|n| self.cfg.ids.key_name(*n))
                .collect(),
            nodes_heard: self
                .alive
                .iter()
                .map(|(n, seen)| NodeHeard {
                    name: self.cfg.ids.key_name(*n),
                    heard_ms_ago: now.saturating_sub(*seen).as_millis() as u64,
                    timing: self.timings.document(*n),
                })
                .collect(),
            bridge: self.report.clone(),
        }
    }

    /// `config/pointing`: the pointing model in force, as the mount node reports it (terms in
    /// arcsec with their σ, `None` where not fitted; the fit's RMS before and after).
    pub fn pointing_document(&self) -> PointingDocument {
        let terms_arcsec = ModelTerm::ALL
            .iter()
            .filter(|t| **t != ModelTerm::Rms)
            .filter_map(|t| {
                let (value, s) = self.model[*t as usize]?;
                let sigma = (s < 6553.0).then_some(s);
                Some((t.name().to_string(), PointingTerm { value, sigma }))
            })
            .collect();
        let rms = self.model[ModelTerm::Rms as usize];
        PointingDocument {
            observations: self.model_observations,
            terms_arcsec,
            rms_after_arcsec: rms.map(|r| r.0),
            rms_before_arcsec: rms.map(|r| r.1),
        }
    }

    /// Count and log a refusal; `mount/status` then carries it.
    fn refuse(&mut self, key: &str, r: Refusal) {
        if r.malformed {
            self.report.malformed += 1;
        }
        self.report.rejected += 1;
        let text = format!("{key}: {}", r.reason);
        // A flood of refusals must not become a flood of log lines: the first few, then at
        // powers of two (the counters have the rest).
        let n = self.report.rejected;
        if n <= 10 || n.is_power_of_two() {
            tracing::warn!(refused = n, "refused {text}");
        }
        self.last_rejection = text;
        // The verdict goes out in the next status ([`Self::flush_status`]), at most every
        // STATUS_HOLDOFF: a client flooding refusals must not flood every other client.
        self.status_due = true;
    }

    /// Publish the mount status if a refusal changed it and the last went out at least
    /// [`STATUS_HOLDOFF`] ago. The bridge calls this after everything it handles.
    pub fn flush_status(&mut self, now: Duration, out: &mut Vec<Out>) {
        let held = self
            .last_status
            .is_some_and(|t| now.saturating_sub(t) < STATUS_HOLDOFF);
        if self.status_due && !held {
            self.push_status(now, out);
        }
    }

    fn push_status(&mut self, now: Duration, out: &mut Vec<Out>) {
        self.status_due = false;
        self.last_status = Some(now);
        out.push(Out::MountStatus(self.mount_status()));
    }

    /// The heartbeat timer: our heartbeat, and nodes gone silent lose their token.
    pub fn on_heartbeat_tick(&mut self, now: Duration, out: &mut Vec<Out>) {
        let id = self.cfg.id;
        out.push(Out::Send(self.heartbeat.message(
            id,
            NodeState::Operational,
            0,
        )));
        let timeout = self.cfg.heartbeat_timeout;
        let gone: Vec<u8> = self
            .alive
            .iter()
            .filter(|(_, seen)| now.saturating_sub(**seen) > timeout)
            .map(|(node, _)| *node)
            .collect();
        for node in gone {
            tracing::info!(node, "node went silent");
            self.alive.remove(&node);
            out.push(Out::NodeDown(node));
        }
    }

    /// The shell could not declare a node's token: forget the node, so that its next
    /// heartbeat tries again.
    pub fn token_failed(&mut self, node: u8) {
        self.alive.remove(&node);
    }

    /// Once a second: commands the mount never answered are refused, and the summary goes out.
    pub fn on_status_tick(&mut self, now: Duration, out: &mut Vec<Out>) {
        let ids = self.cfg.ids;
        let due = self.timings.due(now, |n| ids.key_name(n));
        out.extend(due.into_iter().map(Out::NodeTiming));
        while self
            .pending
            .front()
            .is_some_and(|q| now.saturating_sub(q.since) > REPLY_TIMEOUT)
        {
            if let Some(q) = self.pending.pop_front() {
                let reason = format!(
                    "{:?}: no answer from the mount node within {} s (is `torus node mount` running?)",
                    q.request,
                    REPLY_TIMEOUT.as_secs()
                );
                if let Some(id) = q.query {
                    out.push(Out::Answer(
                        id,
                        self.reply_msg(q.request, RefusalCode::NotReady, reason.clone()),
                    ));
                }
                self.refuse(&q.key, Refusal::new(reason));
            }
        }
        self.push_status(now, out);
        // Every second too, for a client that subscribed after the last change.
        if let Some(msg) = self.settings_msg() {
            out.push(Out::TelescopeSettings(msg));
        }
    }

    /// The local apparent sidereal time (h) at `utc` (Unix seconds) at the site as the mount
    /// reports it.
    fn sidereal_time(&self, utc: f64) -> Option<f64> {
        let t = self.cfg.telescope.as_ref()?;
        let mut site = t.site;
        let [lat, lon, elev, ..] = self.settings;
        site.latitude_deg = lat.unwrap_or(site.latitude_deg);
        site.longitude_deg = lon.unwrap_or(site.longitude_deg);
        site.height_m = elev.unwrap_or(site.height_m);
        let utc = torus_control::astro::Utc::from_unix(utc).ok()?;
        let (_, _, last) = torus_control::astro::sidereal_time(&site, utc).ok()?;
        Some(last.rem_euclid(24.0))
    }

    /// A frame from the bus.
    pub fn on_frame(&mut self, now: Duration, m: Message, out: &mut Vec<Out>) {
        let ids = self.cfg.ids;
        self.timings.on_frame(&m);
        match m {
            Message::Heartbeat { node, .. } if node != self.cfg.id => self.heard(node, now, out),
            Message::Sync { cycle } => {
                for a in &mut self.axes {
                    a.cycle = cycle;
                }
            }
            Message::TelescopeReply {
                request,
                refusal,
                pier_side,
            } => {
                self.reply_side = pier_side;
                self.on_reply(request, refusal, out);
            }
            Message::TelescopeModelTerm {
                term,
                observations,
                value_arcsec,
                sigma_arcsec,
            } => {
                self.model[term as usize] = Some((value_arcsec, sigma_arcsec));
                self.model_observations = observations;
            }
            Message::TelescopeTarget { ra_h, dec_deg } => self.target = Some((ra_h, dec_deg)),
            Message::TelescopeMotion {
                guiding,
                moving,
                flags,
                ..
            } => self.motion = (guiding, moving, flags),
            Message::TelescopePosition { ra_h, dec_deg } => {
                self.position = Some(((ra_h.into(), dec_deg.into()), now));
            }
            Message::TelescopeHorizontal { alt_deg, az_deg } => {
                self.horizontal = Some(((alt_deg.into(), az_deg.into()), now));
            }
            Message::TelescopeClock { utc_s, utc_us } => {
                self.clock = Some(f64::from(utc_s) + f64::from(utc_us) * 1e-6);
            }
            Message::TelescopeSetting { key, value } => {
                let (k, v) = (key as usize, f64::from(value));
                let changed = self.settings[k] != Some(v);
                self.settings[k] = Some(v);
                if changed && let Some(msg) = self.settings_msg() {
                    out.push(Out::TelescopeSettings(msg));
                }
            }
            m @ Message::TelescopeStatus { .. } => self.on_telescope_status(now, m, out),
            Message::DriveStatus {
                node,
                faults,
                applied_hz,
                ..
            } => {
                if let Some(i) = ids.axis_of_driver(node) {
                    let a = &mut self.axes[usize::from(i)];
                    a.applied_hz = applied_hz as f32;
                    a.drive_faults = faults;
                }
            }
            Message::AxisStatus {
                node,
                mode,
                state,
                faults,
                setpoint,
            } => {
                if let Some(i) = ids.axis_of_controller(node) {
                    let a = &mut self.axes[usize::from(i)];
                    a.mode = Some(mode);
                    a.state = Some(state);
                    a.faults = faults;
                    a.setpoint = setpoint;
                }
            }
            Message::AxisTelemetry {
                node,
                position_deg,
                velocity_deg_s,
            } => {
                if let Some(i) = ids.axis_of_controller(node) {
                    self.on_telemetry(usize::from(i), position_deg, velocity_deg_s, out);
                }
            }
            _ => {}
        }
    }

    /// The mount's status: completed with where the axes point, as the bridge publishes it;
    /// the verdicts it was waiting for go out with it.
    fn on_telescope_status(&mut self, now: Duration, m: Message, out: &mut Vec<Out>) {
        let Message::TelescopeStatus {
            state,
            pier_side,
            track,
            refusal,
            time_to_target_s,
            following_error_arcsec,
        } = m
        else {
            return;
        };
        self.mount_state = Some(state);
        let (mut ra, mut dec, mut alt, mut az) = (0.0, 0.0, 0.0, 0.0);
        if let Some(t) = &self.cfg.telescope {
            let p = [self.axes[0].position, self.axes[1].position];
            let a = t.frame.axes(p.map(f64::from));
            (ra, dec) = (a.ra_deg, a.dec_deg);
            (alt, az) = t.area.altaz(a);
        }
        // The mount sends where it points at most ten times a second (fewer statuses
        // carry it when a simulation runs faster than real time): the last one holds
        // for a second, then the mount is taken not to know.
        let fresh = |v: Option<((f64, f64), Duration)>| {
            v.filter(|(_, at)| now.saturating_sub(*at) <= POINTING_FRESH)
                .map(|(p, _)| p)
        };
        if let Some(h) = fresh(self.horizontal) {
            (alt, az) = h;
        }
        let position = fresh(self.position);
        let utc = self.clock.unwrap_or(0.0);
        let lst = self
            .clock
            .and_then(|u| self.sidereal_time(u))
            .unwrap_or(0.0);
        if refusal == RefusalCode::TargetLost && self.telescope_reason.is_empty() {
            self.telescope_reason = refusal_text(refusal).to_string();
        }
        let target = self.target;
        let msg = TelescopeStatusMsg {
            version: VERSION,
            time_s: f64::from(self.axes[0].cycle) * self.cfg.period_s,
            state,
            pier_side,
            track,
            refusal,
            reason: if refusal == RefusalCode::None {
                String::new()
            } else {
                self.telescope_reason.clone()
            },
            target: target.map(|(ra, dec)| Equatorial {
                ra_h: f64::from(ra),
                dec_deg: f64::from(dec),
            }),
            time_to_target_s,
            following_error_arcsec,
            axis_ra_deg: ra,
            axis_dec_deg: dec,
            alt_deg: alt,
            az_deg: az,
            guiding: self.motion.0,
            moving: self.motion.1,
            // TelescopeMotion.flags: bit 0 tracking, bit 1 at home.
            tracking: self.motion.2 & 1 != 0,
            at_home: self.motion.2 & 2 != 0,
            position: position.map(|(ra_h, dec_deg)| Equatorial { ra_h, dec_deg }),
            utc_unix_s: utc,
            lst_h: lst,
        };
        self.last_telescope = Some(msg.clone());
        out.push(Out::TelescopeStatus(msg));
        for (id, request, refusal, reason) in std::mem::take(&mut self.answered) {
            out.push(Out::Answer(id, self.reply_msg(request, refusal, reason)));
        }
    }

    /// A node's heartbeat: a node heard for the first time gets its token.
    fn heard(&mut self, node: u8, now: Duration, out: &mut Vec<Out>) {
        if self.alive.insert(node, now).is_none() {
            out.push(Out::NodeUp(node));
        }
    }

    fn on_telemetry(&mut self, i: usize, position: f32, velocity: f32, out: &mut Vec<Out>) {
        let a = &mut self.axes[i];
        a.position = position;
        a.velocity = velocity;
        a.reports = a.reports.wrapping_add(1);
        if !a.reports.is_multiple_of(self.cfg.telemetry_every.max(1)) {
            return;
        }
        out.push(Out::AxisState(
            i,
            AxisStateMsg {
                version: VERSION,
                axis: i as u8,
                time_s: f64::from(a.cycle) * self.cfg.period_s,
                mode: a.mode.unwrap_or(SetpointMode::Stop),
                state: a.state.unwrap_or(AxisState::Idle),
                setpoint: a.setpoint,
                position_deg: a.position,
                velocity_deg_s: a.velocity,
                command_hz: a.applied_hz,
                faults: u32::from(a.faults) | (u32::from(a.drive_faults) << 16),
            },
        ));
    }

    /// A reply to a `mount/telescope/request` query, with the telescope's latest status.
    fn reply_msg(
        &self,
        request: TelescopeRequest,
        refusal: RefusalCode,
        reason: String,
    ) -> TelescopeReplyMsg {
        TelescopeReplyMsg {
            version: VERSION,
            request,
            refusal,
            pier_side: self.reply_side,
            reason,
            status: self.last_telescope.clone(),
        }
    }

    /// The settings, once every one has been heard.
    pub fn settings_msg(&self) -> Option<TelescopeSettingsMsg> {
        let mut v = [0.0; 10];
        for (slot, s) in v.iter_mut().zip(self.settings) {
            *slot = s?;
        }
        Some(TelescopeSettingsMsg::from_values(v))
    }

    fn on_reply(&mut self, request: TelescopeRequest, refusal: RefusalCode, out: &mut Vec<Out>) {
        // Replies come in the order the commands were sent.
        let (key, query) = match self.pending.pop_front() {
            Some(q) if q.request == request => (q.key, q.query),
            Some(q) => {
                tracing::warn!(?request, expected = ?q.request, "telescope reply out of order");
                (q.key, q.query)
            }
            None => (format!("{}/mount/telescope/command", self.prefix), None),
        };
        if let Some(id) = query {
            let reason = if refusal == RefusalCode::None {
                String::new()
            } else {
                refusal_text(refusal).to_string()
            };
            self.answered.push((id, request, refusal, reason));
        }
        if refusal == RefusalCode::None {
            self.report.accepted += 1;
            self.telescope_reason.clear();
            tracing::info!(%key, ?request, "telescope command accepted");
            out.push(Out::MountStatus(self.mount_status()));
        } else {
            let reason = format!(
                "{:?} refused by the mount: {}",
                request,
                refusal_text(refusal)
            );
            self.telescope_reason.clone_from(&reason);
            self.refuse(&key, Refusal::new(reason));
        }
    }

    /// A setpoint sample from a client: validated completely before anything goes on the bus.
    pub fn on_setpoint(&mut self, now: Duration, key: &str, payload: &[u8], out: &mut Vec<Out>) {
        match self.setpoint_request(now, key, payload) {
            Ok((axis, mode, value)) => {
                self.setpoints = self.setpoints.wrapping_add(1);
                out.push(Out::Send(Message::Setpoint {
                    node: self.cfg.ids.axis(axis).controller,
                    mode,
                    seq: self.setpoints,
                    value: value as f32,
                }));
                self.report.accepted += 1;
                tracing::info!(%key, ?mode, value, "setpoint accepted");
            }
            Err(r) => self.refuse(key, r),
        }
    }

    fn setpoint_request(
        &mut self,
        now: Duration,
        key: &str,
        payload: &[u8],
    ) -> Result<(u8, SetpointMode, f64), Refusal> {
        let axis_name = key
            .strip_prefix(&self.prefix)
            .and_then(|k| k.strip_prefix("/axis/"))
            .and_then(|k| k.strip_suffix("/setpoint"))
            .unwrap_or("");
        let Some(axis) = AXES.iter().position(|a| *a == axis_name) else {
            return Err(Refusal::new(format!(
                "unknown axis {axis_name:?} (ascension or declination)"
            )));
        };
        let m = SetpointMsg::decode(payload).map_err(|e| Refusal::malformed(e.to_string()))?;
        let mode = m.mode;
        // The one authority over the axes (as the controllers enforce it on the bus): a
        // parked mount keeps them; otherwise a direct setpoint takes them over (Manual).
        if self.mount_state == Some(TelescopeState::Parked) && mode != SetpointMode::Stop {
            return Err(Refusal::new(
                "the mount is parked: unpark it first (mount/telescope/command unpark); while parked the mount has the axes",
            ));
        }
        self.cfg.limits[axis]
            .check(mode, m.value)
            .map_err(Refusal::new)?;
        if let Some(prev) = self.last_setpoint[axis]
            && now.saturating_sub(prev) < self.cfg.min_setpoint_interval
        {
            return Err(Refusal::new(format!(
                "more than one setpoint per {} ms for {axis_name}",
                self.cfg.min_setpoint_interval.as_millis()
            )));
        }
        // A setpoint refused by the working area still counts against the rate.
        self.last_setpoint[axis] = Some(now);
        self.working_area_check(axis, mode, m.value)?;
        Ok((axis as u8, mode, m.value))
    }

    /// A position setpoint moves one axis with the other where it is: every pose on the way and
    /// at the end must clear the axis ranges, the pier and the configured zones. (The horizon
    /// limit guards sky targets, `mount/telescope/command`; park itself is below the horizon at
    /// low latitudes.)
    fn working_area_check(
        &self,
        axis: usize,
        mode: SetpointMode,
        value: f64,
    ) -> Result<(), Refusal> {
        let Some(t) = &self.cfg.telescope else {
            return Ok(());
        };
        if mode != SetpointMode::Position {
            return Ok(());
        }
        if self.axes.iter().any(|a| a.reports == 0) {
            return Err(Refusal::new(
                "no telemetry from both axes yet: the working area cannot be checked",
            ));
        }
        let positions = [self.axes[0].position, self.axes[1].position].map(f64::from);
        let from = t.frame.axes(positions);
        let mut to_loop = positions;
        to_loop[axis] = value;
        let to = t.frame.axes(to_loop);
        t.area
            .check_path(from, to)
            .map_err(|e| Refusal::new(format!("outside the working area: {}", e.reason)))
    }

    /// A mount command (stop, clear, enable, disable, e-stop) from a client.
    pub fn on_mount_command(&mut self, key: &str, payload: &[u8], out: &mut Vec<Out>) {
        match MountCommandMsg::decode(payload) {
            Ok(m) => {
                let axes = AxisMask::new(m.axes).unwrap_or(AxisMask::BOTH);
                let msg = match m.command() {
                    Some(RemoteCommand::EStop) | None => Message::EStop {
                        source: self.cfg.id,
                    },
                    Some(RemoteCommand::Mount(command)) => Message::MountCommand { command, axes },
                };
                out.push(Out::Send(msg));
                self.report.accepted += 1;
                tracing::info!(%key, command = m.command, axes = m.axes, "command accepted");
            }
            Err(e) => self.refuse(key, Refusal::malformed(e.to_string())),
        }
    }

    /// A telescope command from a client: forwarded to the mount node, whose reply is the
    /// verdict.
    pub fn on_telescope_command(
        &mut self,
        now: Duration,
        key: &str,
        payload: &[u8],
        out: &mut Vec<Out>,
    ) {
        self.forward_telescope(now, key, payload, None, out);
    }

    /// A `mount/telescope/request` query (the telescope service): forwarded like a command;
    /// answered with the mount's verdict and the status it led to, or with why not.
    pub fn on_telescope_request(
        &mut self,
        now: Duration,
        key: &str,
        id: u64,
        payload: &[u8],
        out: &mut Vec<Out>,
    ) {
        self.forward_telescope(now, key, payload, Some(id), out);
    }

    fn forward_telescope(
        &mut self,
        now: Duration,
        key: &str,
        payload: &[u8],
        query: Option<u64>,
        out: &mut Vec<Out>,
    ) {
        let m = match TelescopeCommandMsg::decode(payload) {
            Ok(m) => m,
            Err(e) => {
                if let Some(id) = query {
                    let reply = self.reply_msg(
                        TelescopeRequest::Stop,
                        RefusalCode::BadRequest,
                        e.to_string(),
                    );
                    out.push(Out::Answer(id, reply));
                }
                return self.refuse(key, Refusal::malformed(e.to_string()));
            }
        };
        let request = m.request();
        let msg = m.command.to_can();
        // f32 on the wire: an RA just below 24 h may round up to 24.
        if msg.encode().is_err() {
            let reason = format!("{msg:?} does not fit the CAN frame");
            if let Some(id) = query {
                let reply = self.reply_msg(request, RefusalCode::BadRequest, reason.clone());
                out.push(Out::Answer(id, reply));
            }
            return self.refuse(key, Refusal::new(reason));
        }
        out.push(Out::Send(msg));
        self.pending.push_back(Pending {
            key: key.to_string(),
            request,
            since: now,
            query,
        });
        tracing::info!(%key, ?request, "telescope command forwarded");
    }
}

#[cfg(test)]
mod tests;
