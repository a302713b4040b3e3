//! Mount coordinator node: turns telescope commands (GOTO an ICRS place, track, park, stop,
//! sync) into axis setpoints, one pair per SYNC.
//!
//! [`MountCoordinator`] (in `coordinator.rs`) is the whole behaviour with an explicit clock and
//! no I/O; [`MountCore`] translates the bus to it and keeps the node's clock, and
//! [`MountNode`] runs that on the node runtime, with the one piece of I/O the mount has: the
//! pointing-model file.

mod coordinator;
mod power_up;

pub use power_up::PowerUp;

pub use coordinator::{
    AxisSetpoint, AxisSetpoints, GUIDE_RATE_DEFAULT, MAX_GUIDE_MS, MOVE_RATE_MIN_DEG_S, MountClock,
    MountCoordinator, MountReport, MountSetup, Pointing, TelescopeCommand,
};

use torus_control::astro::Utc;
use torus_control::mount::PierSide;
use torus_control::pointing::Term;
use torus_protocol::Message;
use torus_protocol::can::{
    ModelTerm, NodeRole, NodeState, PierSideCode, SetpointMode, SettingKey, TelescopeRequest,
};

fn side_code(side: Option<PierSide>) -> PierSideCode {
    match side {
        Some(PierSide::East) => PierSideCode::East,
        Some(PierSide::West) => PierSideCode::West,
        None => PierSideCode::Unknown,
    }
}
use torus_protocol::nodes::NodeIds;

use crate::bus::{BusError, CanBus};
use crate::node::Timing;
use crate::runtime::{self, Effects, NoHardware, NodeCore, NodeTime, RuntimeStats};

/// Cycles between status frames (10 Hz) and between target frames (1 Hz).
const STATUS_EVERY: u64 = 10;
/// Least node time between two rounds of pointing frames (a little under the 10 Hz status
/// period, so real time sends them with every periodic status).
const POINTING_EVERY: std::time::Duration = std::time::Duration::from_millis(90);
/// Most mount time (SYNC cycles) between two rounds: a simulation stepped faster than real
/// time, where node time hardly moves, still hears where the tube points once a second.
const POINTING_AT_LEAST_EVERY_S: f64 = 1.0;
const TARGET_EVERY: u64 = 100;

pub struct MountNode {
    pub id: u8,
    pub ids: NodeIds,
    pub timing: Timing,
    pub setup: MountSetup,
    /// Where the pointing model is written on every change (`None`: kept in memory only).
    pub pointing_file: Option<std::path::PathBuf>,
    /// Where the settings (site, clock offset, guide rates, park) are written on every change.
    pub settings_file: Option<std::path::PathBuf>,
    /// Enable each axis's drive once its nodes are up (`mount.enable_at_power_up`).
    pub enable_at_power_up: bool,
}

impl MountNode {
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<MountReport, BusError> {
        let timing = self.timing;
        let (pointing_file, settings_file) =
            (self.pointing_file.clone(), self.settings_file.clone());
        let mut core = MountCore::new(self);
        // The core publishes each change; these tasks write the files, so the core does no I/O.
        let pointing = pointing_file.map(|path| {
            let (tx, rx) = tokio::sync::watch::channel(core.c.pointing().to_json());
            core.persist = Some(tx);
            spawn_writer(path, rx, "pointing model")
        });
        let settings = settings_file.map(|path| {
            let (tx, rx) = tokio::sync::watch::channel(core.c.settings().to_json());
            core.persist_settings = Some(tx);
            spawn_writer(path, rx, "mount settings")
        });
        let r = runtime::run(core, bus, NoHardware, &timing, stop).await;
        // The core (and its senders) are gone: each writer saves the last text and ends.
        for w in [pointing, settings].into_iter().flatten() {
            let _ = w.await;
        }
        r
    }
}

/// A task that writes every new text to `path` until its sender is gone.
fn spawn_writer(
    path: std::path::PathBuf,
    mut rx: tokio::sync::watch::Receiver<String>,
    what: &'static str,
) -> tokio::task::JoinHandle<()> {
    rx.mark_unchanged();
    tokio::spawn(async move {
        while rx.changed().await.is_ok() {
            let text = rx.borrow_and_update().clone();
            if let Err(e) = write_atomically(&path, text).await {
                tracing::error!(path = %path.display(), "{what} not saved: {e}");
            }
        }
    })
}

/// Write atomically: a crash mid-write leaves the previous file.
async fn write_atomically(path: &std::path::Path, text: String) -> std::io::Result<()> {
    let path = path.to_path_buf();
    tokio::task::spawn_blocking(move || {
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &path)
    })
    .await
    .map_err(std::io::Error::other)?
}

/// The mount node on the bus: telescope frames in, axis setpoints and status out, around the
/// [`MountCoordinator`]; it also keeps the node's clock (SYNC count or system clock → UTC).
pub struct MountCore {
    id: u8,
    ids: NodeIds,
    clock: MountClock,
    period: f64,
    c: MountCoordinator,
    /// Seconds since the reference instant.
    t: f64,
    cycles: u64,
    last_cycle: Option<u32>,
    wall_ref: Option<std::time::SystemTime>,
    /// Setpoints sent (their `seq`).
    setpoints: u16,
    /// Where a changed pointing model and changed settings go (to be saved), as JSON.
    persist: Option<tokio::sync::watch::Sender<String>>,
    persist_settings: Option<tokio::sync::watch::Sender<String>>,
    /// The setting sent with the next status (each in turn).
    next_setting: usize,
    /// When the pointing frames last went out (node time, mount time): at most ten a second
    /// of node time, so a simulation stepped faster than real time does not spend the node on
    /// SOFA, and at least once a second of mount time.
    last_pointing: Option<(std::time::Duration, f64)>,
    power_up: PowerUp,
}

impl MountCore {
    pub fn new(n: MountNode) -> Self {
        Self {
            id: n.id,
            ids: n.ids,
            power_up: PowerUp::new(n.ids, n.enable_at_power_up),
            clock: n.setup.clock,
            period: n.setup.period_s,
            c: MountCoordinator::new(n.setup),
            t: 0.0,
            cycles: 0,
            last_cycle: None,
            wall_ref: None,
            setpoints: 0,
            persist: None,
            persist_settings: None,
            next_setting: 0,
            last_pointing: None,
        }
    }

    fn axis_of(&self, n: u8) -> Option<usize> {
        self.ids.axis_of_controller(n).map(usize::from)
    }

    fn on_sync(&mut self, now: NodeTime, cycle: u32, out: &mut Effects) -> bool {
        // Time: simulated from the SYNC count, or the system clock.
        match (self.clock, self.last_cycle) {
            (MountClock::Simulated { epoch }, None) => self.c.set_reference(epoch),
            (MountClock::System, None) => {
                self.wall_ref = Some(now.wall);
                let secs = now
                    .wall
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs_f64())
                    .unwrap_or(0.0);
                match Utc::from_unix(secs) {
                    Ok(u) => self.c.set_reference(u),
                    Err(e) => tracing::error!("system clock: {e}"),
                }
            }
            _ => {}
        }
        self.t = match self.clock {
            MountClock::Simulated { .. } => f64::from(cycle) * self.period,
            MountClock::System => self
                .wall_ref
                .and_then(|r| now.wall.duration_since(r).ok())
                .map_or(self.t, |d| d.as_secs_f64()),
        };
        self.last_cycle = Some(cycle);
        self.cycles += 1;
        if let Some(sp) = self.c.step(self.t) {
            for (k, sp) in sp.into_iter().enumerate() {
                let node = self.ids.axis(k as u8).controller;
                let (mode, value) = match sp {
                    AxisSetpoint::Ramp { position, rate } => {
                        out.send(Message::PositionRamp {
                            node,
                            position_deg: position as f32,
                            rate_deg_s: rate as f32,
                        });
                        continue;
                    }
                    AxisSetpoint::Position(p) => (SetpointMode::Position, p),
                    AxisSetpoint::Velocity(v) => (SetpointMode::Velocity, v),
                };
                self.setpoints = self.setpoints.wrapping_add(1);
                out.send(Message::Setpoint {
                    node,
                    mode,
                    seq: self.setpoints,
                    value: value as f32,
                });
            }
        }
        if self.cycles.is_multiple_of(TARGET_EVERY) {
            self.send_target(out);
        }
        self.cycles.is_multiple_of(STATUS_EVERY)
    }

    fn send_target(&self, out: &mut Effects) {
        if let Some((ra_h, dec_deg)) = self.c.target_place(self.t) {
            out.send(Message::TelescopeTarget {
                ra_h: ra_h as f32,
                dec_deg: dec_deg as f32,
            });
        }
    }

    /// Carry out a telescope command and answer it (the verdict, in the order received).
    fn command(&mut self, cmd: TelescopeCommand, out: &mut Effects) {
        let request = cmd.request();
        let _ = self.c.command(self.t, cmd);
        if let Some(m) = self.c.take_changed_pointing()
            && let Some(tx) = &self.persist
        {
            tx.send_replace(m.to_json());
        }
        let changed = self.c.take_changed_settings();
        if let (Some(m), Some(tx)) = (changed, &self.persist_settings) {
            tx.send_replace(m.to_json());
        }
        out.send(Message::TelescopeReply {
            request,
            refusal: self.c.refusal().0,
            pier_side: side_code(self.c.answer_side()),
        });
        if matches!(
            request,
            TelescopeRequest::Sync | TelescopeRequest::ClearModel
        ) {
            for term in ModelTerm::ALL {
                out.send(self.model_frame(*term));
            }
        }
        // Every listener learns a change at once (rate offsets are not persisted, so a Set is
        // answered with all the values either way).
        if matches!(request, TelescopeRequest::Set | TelescopeRequest::SetPark) {
            for key in SettingKey::ALL {
                out.send(self.setting_frame(*key));
            }
        }
    }

    /// One term of the pointing model in force.
    fn model_frame(&self, term: ModelTerm) -> Message {
        let m = self.c.pointing();
        let observations = m.observations.len().min(255) as u8;
        let (value, sigma) = match (term, &m.fit) {
            (ModelTerm::Rms, Some(f)) => (f.rms_after_arcsec, f.rms_before_arcsec),
            (ModelTerm::Rms, None) => (0.0, 0.0),
            (t, fit) => {
                let Some(t) = Term::parse(t.name()) else {
                    return Message::TelescopeModelTerm {
                        term,
                        observations,
                        value_arcsec: 0.0,
                        sigma_arcsec: f32::NAN,
                    };
                };
                let sigma = fit
                    .as_ref()
                    .and_then(|f| f.terms.iter().find(|x| x.term == t))
                    .map_or(f64::NAN, |x| x.sigma);
                (m.terms.get(t), sigma)
            }
        };
        Message::TelescopeModelTerm {
            term,
            observations,
            value_arcsec: value as f32,
            sigma_arcsec: sigma as f32,
        }
    }

    fn setting_frame(&self, key: SettingKey) -> Message {
        Message::TelescopeSetting {
            key,
            value: self.c.setting(key) as f32,
        }
    }
}

impl NodeCore for MountCore {
    type Report = MountReport;
    const ROLE: NodeRole = NodeRole::Mount;

    fn id(&self) -> u8 {
        self.id
    }

    fn on_message(&mut self, now: NodeTime, msg: Message, out: &mut Effects) {
        if let Some(axes) = self.power_up.heard(&msg) {
            out.send(Message::MountCommand {
                command: torus_protocol::can::MountCommandKind::Enable,
                axes,
            });
        }
        let periodic = matches!(msg, Message::Sync { .. });
        let answer = match msg {
            Message::Sync { cycle } => self.on_sync(now, cycle, out),
            Message::AxisTelemetry {
                node, position_deg, ..
            } => {
                if let Some(k) = self.axis_of(node) {
                    self.c.on_axis_position(k, f64::from(position_deg));
                }
                false
            }
            Message::AxisStatus { node, state, .. } => {
                if let Some(k) = self.axis_of(node) {
                    self.c.on_axis_state(k, state);
                }
                false
            }
            Message::DriveStatus { node, state, .. } => {
                if let Some(k) = self.ids.axis_of_driver(node) {
                    self.c.on_drive_state(usize::from(k), state);
                }
                false
            }
            // A node never hears its own frames: a setpoint on the bus is someone else's.
            Message::Setpoint { node, .. } | Message::PositionRamp { node, .. }
                if self.axis_of(node).is_some() =>
            {
                self.c.direct_setpoint()
            }
            _ if let Some(cmd) = TelescopeCommand::from_can(&msg) => {
                self.command(cmd, out);
                if matches!(cmd, TelescopeCommand::Goto(_)) {
                    self.send_target(out);
                }
                true
            }
            Message::EStop { .. } => {
                self.c.stop_here();
                true
            }
            _ => false,
        };
        if answer {
            // Motion, place and time first: a listener that builds its view on the status
            // frame has them fresh.
            out.send(self.c.motion(self.t));
            // The answer to a command always carries the place (a client reads the position
            // right after a sync); periodic statuses carry it at most every POINTING_EVERY.
            let due = !periodic
                || self.last_pointing.is_none_or(|(node, mount)| {
                    now.since_start.saturating_sub(node) >= POINTING_EVERY
                        || self.t - mount >= POINTING_AT_LEAST_EVERY_S
                });
            if due {
                self.last_pointing = Some((now.since_start, self.t));
                for m in self.c.pointing_frames(self.t) {
                    out.send(m);
                }
            }
            out.send(self.c.status());
            // One setting or model term in turn with each status: all within two seconds.
            let (keys, terms) = (SettingKey::ALL, ModelTerm::ALL);
            self.next_setting = (self.next_setting + 1) % (keys.len() + terms.len());
            out.send(match keys.get(self.next_setting) {
                Some(k) => self.setting_frame(*k),
                None => self.model_frame(terms[self.next_setting - keys.len()]),
            });
        }
    }

    fn on_heartbeat(&mut self, _now: NodeTime, out: &mut Effects) {
        out.heartbeat(NodeState::Operational, 0);
    }

    fn report(&self, stats: &RuntimeStats) -> MountReport {
        MountReport {
            bus: stats.bus,
            timing: stats.timing,
            state: Some(self.c.state() as u8),
            ..*self.c.report()
        }
    }
}

#[cfg(test)]
mod tests {
    use torus_control::astro::rates;
    use torus_protocol::telescope::{TrackMode, rate};

    /// The vocabulary's tracking rates are the astronomy's.
    #[test]
    fn track_mode_rates_are_the_astronomy_rates() {
        let of = |m: TrackMode| m.ra_rate_arcsec_s();
        assert_eq!(of(TrackMode::Sidereal), Some(rates::SIDEREAL));
        assert_eq!(of(TrackMode::Lunar), Some(rates::LUNAR));
        assert_eq!(of(TrackMode::Solar), Some(rates::SOLAR));
        assert_eq!(of(TrackMode::King), Some(rates::KING));
        assert_eq!(rate::SIDEREAL, rates::SIDEREAL);
    }
}
