//! The mount's behaviour with an explicit clock (seconds since the node's reference instant)
//! and no I/O: telescope commands in, one pair of axis setpoints per cycle out.
//!
//! * Slews follow a synchronised trapezoid (both axes arrive together) within the configured
//!   velocity and acceleration, as velocity setpoints with position feedback on the profile;
//!   every pose on the way is checked against the working area before the slew starts.
//! * Tracking sends position setpoints every cycle: the target's observed hour angle and
//!   declination (SOFA, refreshed every second, interpolated between) turned into axis angles
//!   through the pointing model.
//! * Pier side West flips to East when the target passes `flip_limit_deg` beyond the meridian;
//!   a target that leaves the working area (sets, or would need the counterweight up) stops
//!   tracking with `TargetLost`.
//! * Every refused command leaves its code and reason in `refusal` / `reason`.
//!
//! Its parts, each in its own file: the target and its rates (`target.rs`, [`SkyTarget`]),
//! where the axes are (`reckoning.rs`), guide pulses (`guiding.rs`), manual motion
//! (`manual.rs`), slews, park and home (`motion.rs`), the cycle's setpoints (`planner.rs`),
//! the settings (`settings.rs`, [`RunSettings`]: checked as the persisted file is) and what it
//! says on the bus (`frames.rs`); the commands and the pointing model here. `tests.rs` drives
//! the whole coordinator on an explicit time with axes that follow it exactly.

use torus_control::astro::{self, Site, Star, Utc};
use torus_control::mount::{
    AxisAngles, MountFrame, MountSettings, PierSide, Refusal, Slew, WorkingArea, separation_arcsec,
};
use torus_control::pointing::{Observation, PointingModel};
use torus_protocol::Message;
use torus_protocol::can::{
    AxisState, DriveState, GuideDirection, PierSideCode, RefusalCode, SettingKey, TelescopeState,
    TrackMode,
};
pub use torus_protocol::telescope::TelescopeCommand;
use torus_protocol::telescope::rate;

use crate::node::BusCounters;

mod frames;
mod guiding;
mod manual;
mod motion;
mod planner;
mod reckoning;
mod settings;
mod target;
use guiding::Guiding;
use manual::ManualMotion;
use reckoning::AxisReckoning;
use settings::RunSettings;
use target::{SkyTarget, Target};
#[cfg(test)]
mod tests;

/// Where the tube points, as the mount reckons it ([`MountCoordinator::pointing_at`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pointing {
    /// ICRS right ascension (h, 0 ≤ ra < 24) and declination (deg).
    pub ra_h: f64,
    pub dec_deg: f64,
    /// Observed altitude (refraction included) and azimuth (north through east), deg.
    pub alt_deg: f64,
    pub az_deg: f64,
    pub utc: Utc,
}

/// Where UTC comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MountClock {
    /// The system clock (the mount; NTP/PTP-disciplined).
    System,
    /// `epoch` at SYNC cycle 0, one period per cycle: simulations and tests.
    Simulated { epoch: Utc },
}

#[derive(Debug, Clone)]
pub struct MountSetup {
    pub area: WorkingArea,
    pub frame: MountFrame,
    pub site: Site,
    pub clock: MountClock,
    pub period_s: f64,
    pub slew_velocity_deg_s: f64,
    pub slew_acceleration_deg_s2: f64,
    /// Power up parked (the mount: the encoders count from park), or in Manual, for runs
    /// that drive the axes with direct setpoints from the start (`torus sim --setpoint`).
    pub starts_parked: bool,
    /// The pointing model in force at start (its file, read by the caller).
    pub pointing: PointingModel,
    /// Guide rates, ″/s: RA (″ of right ascension per second) and Dec.
    pub guide_rate_arcsec_s: [f64; 2],
    /// Seconds added to the clock (a client's correction, persisted with the settings).
    pub utc_offset_s: f64,
}

/// The slowest manual motion, deg/s: half sidereal (the slowest hand-paddle rate; the
/// fastest is the slew velocity).
pub const MOVE_RATE_MIN_DEG_S: f64 = rate::SIDEREAL / 2.0 / 3600.0;
/// The default guide rate on both axes: half sidereal (PHD2's and most mounts' default).
pub const GUIDE_RATE_DEFAULT: f64 = 0.5 * rate::SIDEREAL;
pub use torus_protocol::telescope::MAX_GUIDE_MS;
/// Manual motion looks this far ahead of the axis (beyond its stopping distance) for the edge
/// of the working area, s.
const MOVE_LOOKAHEAD_S: f64 = 0.5;

/// Gain of the position feedback on the slew profile, 1/s.
const SLEW_KP: f64 = 2.0;
/// After the profile, keep closing the position error through the fast velocity loop until it
/// is below one encoder count (0.0035°) before the slow position loop takes over, or give up
/// waiting after `SETTLE_MAX_S`.
const SETTLE_TOL_DEG: f64 = 0.003;
const SETTLE_MAX_S: f64 = 8.0;
/// A sync farther than this from where the mount points is a wrong plate solve (or a wrong
/// time or site), not a pointing error.
const MAX_SYNC_DEG: f64 = 5.0;
/// Cycles the error must stay inside the band: an axis still coasting through it leaves it.
const SETTLE_CYCLES: u32 = 100;
/// A slew is over for clients when the position the mount reports (the reckoning's,
/// `reckoning.rs`) has been within `ARRIVE_ARCSEC` of the goal on the sky for `ARRIVE_CYCLES`:
/// ConformU's 10″ with a margin. A declination at rest sits on a whole encoder count, within
/// half a count (6.4″) of any goal, so it can be met; `ARRIVE_MAX_S` bounds the wait.
const ARRIVE_ARCSEC: f64 = 8.0;
const ARRIVE_CYCLES: u32 = 50;
const ARRIVE_MAX_S: f64 = 10.0;

/// The end of a slew as clients see it (see `ARRIVE_ARCSEC`).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Arrival {
    since: f64,
    within: u32,
}

impl Arrival {
    fn since(t: f64) -> Self {
        Arrival {
            since: t,
            within: 0,
        }
    }

    /// One more cycle `off` arcsec from the goal at `t`: still arriving, or arrived (`None`).
    fn cycle(self, t: f64, off: f64) -> Option<Self> {
        let within = if off <= ARRIVE_ARCSEC {
            self.within + 1
        } else {
            0
        };
        if within >= ARRIVE_CYCLES {
            return None;
        }
        if t - self.since > ARRIVE_MAX_S {
            tracing::warn!(
                off_arcsec = off,
                "the reported position is still {off:.1}″ from the goal {ARRIVE_MAX_S} s after the slew: reporting it over"
            );
            return None;
        }
        Some(Arrival { within, ..self })
    }
}
/// Tracking from below the horizon limit may take the tube this much lower than where it
/// started (numerics, guide pulses) and no more, deg.
const TRACK_FLOOR_MARGIN_DEG: f64 = 1.0 / 60.0;

#[derive(Debug, Clone, Copy, PartialEq)]
enum After {
    Track,
    Park,
    /// Stay at the end of the slew, not tracking (alt/az slews, home).
    Stop,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Activity {
    Parked,
    Stopped {
        hold: [f64; 2],
    },
    Slewing {
        slew: Slew,
        start: f64,
        then: After,
        flip: bool,
    },
    Tracking,
    /// A direct axis setpoint took the axes over: nothing is commanded until the next
    /// telescope command takes them back.
    Manual,
}

/// One axis' setpoint for a cycle (loop coordinates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisSetpoint {
    /// Go to this position and hold it, deg.
    Position(f64),
    /// Move at this rate, deg/s.
    Velocity(f64),
    /// Be at `position` deg now and go on at `rate` deg/s: tracking, the rate fed forward
    /// (`PositionRamp`).
    Ramp { position: f64, rate: f64 },
}

impl AxisSetpoint {
    /// Where the axis is to be now, if the setpoint says.
    pub fn position(self) -> Option<f64> {
        match self {
            AxisSetpoint::Position(p) | AxisSetpoint::Ramp { position: p, .. } => Some(p),
            AxisSetpoint::Velocity(_) => None,
        }
    }
}

/// What to send this cycle: one setpoint per axis.
pub type AxisSetpoints = [AxisSetpoint; 2];

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct MountReport {
    pub accepted: u64,
    pub refused: u64,
    pub flips: u64,
    pub targets_lost: u64,
    /// Direct axis setpoints that took the axes over (the mount went to Manual).
    pub takeovers: u64,
    pub state: Option<u8>,
    pub bus: BusCounters,
    pub timing: crate::timing::TimingReport,
}

pub struct MountCoordinator {
    setup: MountSetup,
    reference: Option<Utc>,
    activity: Activity,
    /// The target and the rates it moves at.
    sky: SkyTarget,
    /// Site, clock offset, guide rates and park: what clients set and the shell persists.
    settings: RunSettings,
    side: Option<PierSide>,
    /// A destination query's answer, for the reply.
    answer_side: Option<PierSide>,
    refusal: RefusalCode,
    reason: String,
    /// Where the axes are, from the controllers' telemetry.
    axes: AxisReckoning,
    axis_state: [Option<AxisState>; 2],
    drive_state: [Option<DriveState>; 2],
    following_error_arcsec: f64,
    time_to_target_s: f64,
    last_hold_sent: f64,
    settled_cycles: u32,
    /// The goal a slew is settling on (loop positions), this cycle: what the axis reckoning
    /// smooths the residual against, so that the position reported when the slew ends is
    /// already the settled one.
    settle_goal: Option<[f64; 2]>,
    /// A slew has ended and the reported position is not yet on the goal: still Slewing.
    arriving: Option<Arrival>,
    /// Tracking was switched on where the mount cannot track: the next GOTO tracks.
    track_armed: bool,
    /// Tracking from below the horizon limit where tracking does not lower the tube (the
    /// home pose, at the pole): the lowest altitude it may go on at, deg.
    track_floor_alt: Option<f64>,
    park_hold: bool,
    /// Set when the pointing model changed (the shell persists it).
    pointing_changed: bool,
    /// Guide pulses and what they added to the target until the next GOTO.
    guiding: Guiding,
    moves: ManualMotion,
    last_t: Option<f64>,
    report: MountReport,
}

impl MountCoordinator {
    /// Powered up parked (the incremental encoders count from the park position), or in
    /// manual where the setup says so (runs that drive the axes directly).
    pub fn new(setup: MountSetup) -> Self {
        let activity = if setup.starts_parked {
            Activity::Parked
        } else {
            Activity::Manual
        };
        Self {
            settings: RunSettings::new(&setup),
            setup,
            reference: None,
            activity,
            sky: SkyTarget::default(),
            answer_side: None,
            side: None,
            refusal: RefusalCode::None,
            reason: String::new(),
            axes: AxisReckoning::default(),
            axis_state: [None; 2],
            drive_state: [None; 2],
            following_error_arcsec: 0.0,
            time_to_target_s: 0.0,
            last_hold_sent: f64::NEG_INFINITY,
            settled_cycles: 0,
            settle_goal: None,
            arriving: None,
            track_armed: false,
            track_floor_alt: None,
            park_hold: false,
            pointing_changed: false,
            guiding: Guiding::default(),
            moves: ManualMotion::default(),
            last_t: None,
            report: MountReport::default(),
        }
    }

    /// Fix the reference instant (seconds count from here).
    pub fn set_reference(&mut self, utc: Utc) {
        self.reference = Some(utc);
    }

    /// UTC at `t`, with the clock offset a client set.
    pub fn utc_at(&self, t: f64) -> Option<Utc> {
        self.reference
            .map(|r| r.plus_seconds(t + self.settings.utc_offset_s()))
    }

    pub fn state(&self) -> TelescopeState {
        match self.activity {
            Activity::Parked => TelescopeState::Parked,
            Activity::Slewing {
                then: After::Park, ..
            } => TelescopeState::Parking,
            Activity::Slewing { flip: true, .. } => TelescopeState::Flipping,
            Activity::Slewing { .. } => TelescopeState::Slewing,
            // A manual move from a standstill moves too (ASCOM's Slewing is true meanwhile).
            _ if self.moves.active() => TelescopeState::Moving,
            Activity::Stopped { .. } | Activity::Tracking if self.arriving.is_some() => {
                TelescopeState::Slewing
            }
            Activity::Stopped { .. } => TelescopeState::Stopped,
            Activity::Tracking => TelescopeState::Tracking,
            Activity::Manual => TelescopeState::Manual,
        }
    }

    /// Someone else sent an axis a setpoint. The one rule: while parked the axis controllers
    /// refuse it (the mount keeps the axes); otherwise it takes the axes over, and the mount
    /// stops commanding them (Manual) until the next telescope command. True if the state
    /// changed.
    pub fn direct_setpoint(&mut self) -> bool {
        if matches!(self.activity, Activity::Parked | Activity::Manual) {
            return false;
        }
        tracing::warn!(
            from = ?self.state(),
            "a direct axis setpoint took the axes over: the mount commands nothing until the next telescope command"
        );
        self.activity = Activity::Manual;
        self.arriving = None;
        self.clear_motion();
        self.time_to_target_s = 0.0;
        self.following_error_arcsec = 0.0;
        self.report.takeovers += 1;
        true
    }

    pub fn pier_side(&self) -> Option<PierSide> {
        self.side
    }

    /// A controller's telemetry: axis `k` (0 RA, 1 Dec) is at loop position `deg`.
    pub fn on_axis_position(&mut self, k: usize, deg: f64) {
        self.axes.on_position(k, deg);
    }

    /// Axis `k`'s controller reported its state.
    pub fn on_axis_state(&mut self, k: usize, state: AxisState) {
        if let Some(s) = self.axis_state.get_mut(k) {
            *s = Some(state);
        }
    }

    /// Axis `k`'s drive reported its state.
    pub fn on_drive_state(&mut self, k: usize, state: DriveState) {
        if let Some(s) = self.drive_state.get_mut(k) {
            *s = Some(state);
        }
    }

    /// Why the last command was refused (`None`: it was not), and in words.
    pub fn refusal(&self) -> (RefusalCode, &str) {
        (self.refusal, &self.reason)
    }

    /// What it has done so far (commands, flips, targets lost, takeovers).
    pub fn report(&self) -> &MountReport {
        &self.report
    }

    fn measured_axes(&self) -> Option<AxisAngles> {
        Some(self.setup.frame.axes(self.axes.both()?))
    }

    /// Where the axes must go for the tube to point where the ideal pose `ideal` would.
    fn through_model(&self, ideal: AxisAngles) -> AxisAngles {
        self.setup
            .pointing
            .terms
            .to_mount(ideal, self.settings.site().latitude_deg)
    }

    /// The ideal pose (and so the sky place) the tube points at with the axes at `mount`.
    fn sky_of(&self, mount: AxisAngles) -> AxisAngles {
        self.setup
            .pointing
            .terms
            .to_ideal(mount, self.settings.site().latitude_deg)
    }

    pub fn pointing(&self) -> &PointingModel {
        &self.setup.pointing
    }

    /// The model, once, if it changed since the last call.
    pub fn take_changed_pointing(&mut self) -> Option<&PointingModel> {
        std::mem::take(&mut self.pointing_changed).then_some(&self.setup.pointing)
    }

    /// What a GOTO and a sync ask first: a valid place, unparked, both axes ready.
    fn may_point_at(&mut self, star: &Star) -> Result<(), String> {
        if let Err(e) = star.validate() {
            return self.refuse(RefusalCode::InvalidTarget, e.to_string());
        }
        if self.activity == Activity::Parked {
            return self.refuse_parked();
        }
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        Ok(())
    }

    fn sync(&mut self, t: f64, star: Star) -> Result<(), String> {
        self.may_point_at(&star)?;
        if matches!(self.activity, Activity::Slewing { .. }) {
            return self.refuse(
                RefusalCode::BadSync,
                "the mount is slewing: sync once it points where the image was taken".into(),
            );
        }
        let Some(mount) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        let Some(utc) = self.utc_at(t) else {
            return self.refuse(RefusalCode::NotReady, "no time reference yet".into());
        };
        let (ha, dec) = match astro::observed_hadec(self.settings.site(), utc, &star) {
            Ok(v) => v,
            Err(e) => return self.refuse(RefusalCode::InvalidTarget, e.to_string()),
        };
        // The place on the side of the pier the tube is on.
        let (_, _, side) = self.sky_of(mount).to_hadec();
        let sky = AxisAngles::from_hadec(ha, dec, side);
        let want = self.through_model(sky);
        let off =
            separation_arcsec((want.ra_deg, want.dec_deg), (mount.ra_deg, mount.dec_deg)) / 3600.0;
        if off > MAX_SYNC_DEG {
            return self.refuse(
                RefusalCode::BadSync,
                format!(
                    "the sync place is {off:.2}° from where the mount points (more than {MAX_SYNC_DEG}°): a wrong plate solve or a wrong time/site?"
                ),
            );
        }
        let lat = self.settings.site().latitude_deg;
        match self.setup.pointing.add(Observation { mount, sky }, lat) {
            Ok(f) => {
                tracing::info!(
                    observations = f.observations,
                    terms = f.terms.len(),
                    rms_before = f.rms_before_arcsec,
                    rms_after = f.rms_after_arcsec,
                    "synced: pointing model refitted"
                );
                self.pointing_changed = true;
                self.sky.forget_places();
                // A sync moves nothing (ASCOM, INDI and LX200 all mean that): the tube points
                // at the synced place now, so tracking goes on from it rather than re-aiming at
                // the old target through the new model. A client re-slews to centre a target.
                let moving = self.moves.engaged();
                if self.activity == Activity::Tracking && !moving {
                    self.sky.set(Some(Target::Place { star, since: t }));
                    self.guiding.anchored(t);
                }
                Ok(())
            }
            Err(e) => self.refuse(RefusalCode::BadSync, e.to_string()),
        }
    }

    fn ready(&self) -> Result<(), String> {
        for (i, name) in ["ascension", "declination"].into_iter().enumerate() {
            match self.axis_state[i] {
                Some(AxisState::Fault | AxisState::EStopped) => {
                    return Err(format!("the {name} axis is faulted: clear faults first"));
                }
                None => return Err(format!("no status from the {name} controller yet")),
                _ => {}
            }
            if !matches!(
                self.drive_state[i],
                Some(DriveState::Ready | DriveState::Enabled)
            ) {
                return Err(format!(
                    "the {name} drive is not enabled: enable the axes first"
                ));
            }
            if self.axes.measured()[i].is_none() {
                return Err(format!("no telemetry from the {name} controller yet"));
            }
        }
        Ok(())
    }

    /// The target's observed (HA, Dec) at `t`, moved by guiding.
    fn target_hadec(&mut self, t: f64) -> Result<(f64, f64), String> {
        let (reference, offset_s) = (self.reference, self.settings.utc_offset_s());
        let utc_at = move |s: f64| reference.map(|r| r.plus_seconds(s + offset_s));
        let (ha, dec) = self.sky.hadec(t, self.settings.site(), utc_at)?;
        // Guiding east moves the pointing to larger RA, i.e. smaller hour angle.
        let g = self.guiding.offset(t);
        Ok((
            torus_control::kinematics::wrap180(ha - g[0] / 3600.0),
            (dec + g[1] / 3600.0).clamp(-90.0, 90.0),
        ))
    }

    /// Bits 0–3: a pulse north, south, east, west in progress.
    pub fn guiding_bits(&self) -> u8 {
        self.guiding.bits()
    }

    /// Bit 0: the RA axis moves manually, bit 1: the Dec axis.
    pub fn moving_bits(&self) -> u8 {
        self.moves.bits()
    }

    /// Time left of each axis' pulse at `t`, s.
    pub fn guide_left(&self, t: f64) -> [f64; 2] {
        self.guiding.left(t)
    }

    /// The rates manual motion accepts, deg/s (|rate|; 0 stops): the guide rate to the slew
    /// velocity.
    pub fn move_rates(&self) -> (f64, f64) {
        (MOVE_RATE_MIN_DEG_S, self.setup.slew_velocity_deg_s)
    }

    /// Forget guiding and manual motion (a new target, a stop, a takeover).
    fn clear_motion(&mut self) {
        self.guiding = Guiding::default();
        self.moves = ManualMotion::default();
    }

    /// Finish pulses that are over and ramp manual rates towards what was asked, up to `t`.
    fn advance(&mut self, t: f64) {
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        self.guiding.advance(t);
        self.moves.advance(dt, self.setup.slew_acceleration_deg_s2);
    }

    fn refuse(&mut self, code: RefusalCode, reason: String) -> Result<(), String> {
        tracing::warn!(?code, "telescope command refused: {reason}");
        self.refusal = code;
        self.reason = reason.clone();
        self.report.refused += 1;
        Err(reason)
    }

    fn refuse_parked(&mut self) -> Result<(), String> {
        self.refuse(
            RefusalCode::Parked,
            "the telescope is parked: unpark first".into(),
        )
    }

    fn code_of(r: Refusal) -> RefusalCode {
        match r {
            Refusal::BelowHorizon => RefusalCode::BelowHorizon,
            Refusal::Collision => RefusalCode::Collision,
            Refusal::AxisRange => RefusalCode::AxisRange,
            Refusal::InvalidTarget => RefusalCode::InvalidTarget,
        }
    }

    /// Apply a command at time `t`. Err carries the reason (also kept in `reason`).
    pub fn command(&mut self, t: f64, cmd: TelescopeCommand) -> Result<(), String> {
        self.refusal = RefusalCode::None;
        self.reason.clear();
        self.answer_side = None;
        match cmd {
            TelescopeCommand::Sync(p) => self.sync(t, Star::at(p.ra_h, p.dec_deg))?,
            TelescopeCommand::ClearModel => {
                self.setup.pointing = PointingModel::default();
                self.pointing_changed = true;
                tracing::info!("pointing model cleared");
            }
            TelescopeCommand::Unpark => {
                if self.activity == Activity::Parked {
                    let hold = self.setup.frame.loop_positions(self.park_axes());
                    self.activity = Activity::Stopped { hold };
                    self.last_hold_sent = f64::NEG_INFINITY;
                }
            }
            TelescopeCommand::Stop => {
                if !matches!(self.activity, Activity::Parked) {
                    self.stop_here();
                }
            }
            TelescopeCommand::Park => {
                if self.activity == Activity::Parked {
                    return Ok(());
                }
                self.slew_to_pose(t, self.settings.park(), "to park", After::Park)?;
            }
            TelescopeCommand::Home => {
                if self.activity == Activity::Parked {
                    return self.refuse_parked();
                }
                self.slew_to_pose(t, self.park_axes(), "home", After::Stop)?;
                self.sky.set(None);
            }
            TelescopeCommand::SetPark => self.set_park()?,
            TelescopeCommand::Set { key, value } => self.set(t, key, value)?,
            TelescopeCommand::Destination(p) => {
                let side = self.destination(t, &Star::at(p.ra_h, p.dec_deg))?;
                self.answer_side = Some(side);
            }
            TelescopeCommand::Guide {
                direction,
                duration_ms,
            } => self.guide(t, direction, duration_ms)?,
            TelescopeCommand::Move { axis, rate_deg_s } => {
                self.move_axis(axis as usize, rate_deg_s)?
            }
            TelescopeCommand::GotoAltAz(h) => self.goto_altaz(t, h.alt_deg, h.az_deg)?,
            TelescopeCommand::Goto(p) => {
                let star = Star::at(p.ra_h, p.dec_deg);
                self.may_point_at(&star)?;
                let previous = (self.sky.get(), self.guiding, self.moves);
                self.clear_motion();
                self.sky.set(Some(Target::Place { star, since: t }));
                match self.plan_to_target(t, None) {
                    Ok((slew, side)) => {
                        self.side = Some(side);
                        self.start_slew(slew, t, After::Track, false);
                        tracing::info!(
                            ra_h = star.ra_h,
                            dec = star.dec_deg,
                            side = side.name(),
                            seconds = slew.duration(),
                            "slewing"
                        );
                    }
                    Err((code, reason)) => {
                        let target;
                        (target, self.guiding, self.moves) = previous;
                        self.sky.set(target);
                        return self.refuse(code, reason);
                    }
                }
            }
            TelescopeCommand::Track {
                mode,
                ra_rate_arcsec_s: ra_rate,
                dec_rate_arcsec_s: dec_rate,
            } => {
                if !(ra_rate.is_finite() && dec_rate.is_finite()) {
                    return self.refuse(
                        RefusalCode::InvalidTarget,
                        "tracking rates must be finite".into(),
                    );
                }
                self.reanchor_here(t);
                self.sky.set_mode(t, mode, (ra_rate, dec_rate));
                match (mode, self.activity) {
                    (_, Activity::Parked) => {}
                    (TrackMode::Off, Activity::Tracking) => self.stop_here(),
                    (TrackMode::Off, _) => {}
                    (_, Activity::Stopped { .. } | Activity::Manual) => {
                        if let Err(e) = self.ready() {
                            return self.refuse(RefusalCode::NotReady, e);
                        }
                        // Track from here: the current pointing becomes the target.
                        let Some((ha, dec, side)) =
                            self.measured_axes().map(|m| self.sky_of(m).to_hadec())
                        else {
                            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
                        };
                        let floor = match self
                            .setup
                            .area
                            .check_target(AxisAngles::from_hadec(ha, dec, side))
                        {
                            Ok(()) => Ok(None),
                            Err(e) => self.tracking_floor(ha, dec, side).map(Some).ok_or(e),
                        };
                        match floor {
                            Ok(floor) => {
                                self.clear_motion();
                                self.sky.set(Some(Target::Here { ha, dec, since: t }));
                                self.side = Some(side);
                                self.track_floor_alt = floor;
                                self.activity = Activity::Tracking;
                            }
                            Err(e) => {
                                // Where it points cannot be tracked (tracking would take the
                                // tube lower below the horizon limit): nothing moves, the
                                // mount says it is not tracking, and the next GOTO tracks on
                                // arrival (NINA and Ekos switch tracking on before slewing).
                                tracing::info!(
                                    reason = e.reason,
                                    "tracking armed, not tracking: the mount points where it cannot track; the next GOTO tracks"
                                );
                                self.track_armed = true;
                            }
                        }
                    }
                    _ => {}
                }
            }
        }
        self.report.accepted += 1;
        Ok(())
    }

    /// Re-anchor a target tracked from where the mount pointed at `t` (guiding included)
    /// before its rates change, so it goes on from where it is now; the sky target re-anchors
    /// a catalogue place itself.
    fn reanchor_here(&mut self, t: f64) {
        if let (Some(Target::Here { .. }), Ok((ha, dec))) = (self.sky.get(), self.target_hadec(t)) {
            self.sky.set(Some(Target::Here { ha, dec, since: t }));
            self.guiding.anchored(t);
        }
    }

    /// The pier side the last command leads to: a destination query's answer, else the side
    /// the mount is (or is slewing) on.
    pub fn answer_side(&self) -> Option<PierSide> {
        self.answer_side.or(self.side)
    }

    fn park_axes(&self) -> AxisAngles {
        AxisAngles {
            ra_deg: self.setup.frame.park[0],
            dec_deg: self.setup.frame.park[1],
        }
    }

    /// Tracking from (`ha`, `dec`) below the horizon limit, at a pose otherwise allowed: the
    /// altitude it may not go under, if tracking for the next ten minutes keeps the tube
    /// where it is (within a minute of arc: at the pole, where the home pose points, the RA
    /// axis turns the tube in place); `None` if tracking would lower it.
    fn tracking_floor(&self, ha: f64, dec: f64, side: PierSide) -> Option<f64> {
        let area = &self.setup.area;
        let alt_at = |dt: f64| {
            let ha = torus_control::kinematics::wrap180(ha + self.sky.ra_rate() * dt / 3600.0);
            let pose = AxisAngles::from_hadec(ha, dec, side);
            area.check_pose(pose).ok().map(|()| area.altaz(pose).0)
        };
        let floor = alt_at(0.0)? - TRACK_FLOOR_MARGIN_DEG;
        [60.0, 300.0, 600.0]
            .into_iter()
            .all(|dt| alt_at(dt).is_some_and(|alt| alt >= floor))
            .then_some(floor)
    }

    /// Abort whatever moves and hold the axes where they are.
    pub fn stop_here(&mut self) {
        self.track_armed = false;
        self.track_floor_alt = None;
        self.arriving = None;
        let hold = self.axes.both().unwrap_or([0.0, 0.0]);
        self.activity = Activity::Stopped { hold };
        self.clear_motion();
        self.last_hold_sent = f64::NEG_INFINITY;
        self.time_to_target_s = 0.0;
    }

    /// Following the sky: tracking (a manual move or guide pulse on top included), flipping,
    /// or slewing to a target it will track on arrival. What ASCOM's `Tracking` and INDI's
    /// TELESCOPE_TRACK_STATE report.
    pub fn is_tracking(&self) -> bool {
        match self.activity {
            Activity::Tracking => true,
            Activity::Slewing { flip: true, .. } => true,
            Activity::Slewing {
                then: After::Track, ..
            } => self.sky.mode() != TrackMode::Off,
            _ => false,
        }
    }

    /// Stopped at the home pose (after `Home`, or unparked at it and not moved since).
    pub fn at_home(&self) -> bool {
        let Activity::Stopped { hold } = self.activity else {
            return false;
        };
        let home = self.setup.frame.loop_positions(self.park_axes());
        hold.iter().zip(home).all(|(h, p)| (h - p).abs() < 1e-3)
    }

    /// Where the tube points at `t`, as the mount reckons it: the measured axes through the
    /// pointing model, as an ICRS place and as observed altitude/azimuth. `None` before the
    /// mount has telemetry of both axes and a time reference.
    pub fn pointing_at(&self, t: f64) -> Option<Pointing> {
        let mount = self.setup.frame.axes(self.axes.estimate()?);
        let utc = self.utc_at(t)?;
        let (ha, dec, _) = self.sky_of(mount).to_hadec();
        let (ra_h, dec_deg) = astro::icrs_of_observed(self.settings.site(), utc, ha, dec).ok()?;
        let (alt_deg, az_deg) = astro::hadec_to_altaz(ha, dec, self.settings.site().latitude_deg);
        Some(Pointing {
            ra_h: ra_h.rem_euclid(24.0),
            dec_deg: dec_deg.clamp(-90.0, 90.0),
            alt_deg,
            az_deg: az_deg.rem_euclid(360.0),
            utc,
        })
    }

    /// The target's ICRS place now (for the target frame), if it is a catalogue place.
    pub fn target_place(&self, t: f64) -> Option<(f64, f64)> {
        self.sky.place(t)
    }
}
