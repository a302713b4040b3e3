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

use torus_control::astro::{self, Site, Star, Utc};
use torus_control::mount::{
    AxisAngles, MAX_UTC_OFFSET_S, MountFrame, MountSettings, PierSide, Refusal, Slew, WorkingArea,
    separation_arcsec,
};
use torus_control::pointing::{Observation, PointingModel};
use torus_protocol::Message;
use torus_protocol::can::{
    AxisState, DriveState, GuideDirection, PierSideCode, RefusalCode, SetpointMode, SettingKey,
    TelescopeState, TrackMode,
};
pub use torus_protocol::telescope::TelescopeCommand;
use torus_protocol::telescope::rate;

use crate::node::BusCounters;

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
/// The longest guide pulse accepted, ms.
pub const MAX_GUIDE_MS: u32 = 60_000;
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
/// Time constant of the encoder residual that what the mount reports is smoothed by, s.
const RESIDUAL_TAU_S: f64 = 1.0;
/// A sync farther than this from where the mount points is a wrong plate solve (or a wrong
/// time or site), not a pointing error.
const MAX_SYNC_DEG: f64 = 5.0;
/// Cycles the error must stay inside the band: an axis still coasting through it leaves it.
const SETTLE_CYCLES: u32 = 100;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    /// A catalogue place, drifting at (rate − sidereal) for non-sidereal rates.
    Place { star: Star, since: f64 },
    /// Wherever the mount pointed when tracking started (HA, Dec at `since`).
    Here { ha: f64, dec: f64, since: f64 },
    /// A fixed hour angle and declination (an alt/az slew): not tracked.
    Fixed { ha: f64, dec: f64 },
}

/// A guide pulse on one axis: the target moves at `rate` ″/s (RA: ″ of RA) from `start` to
/// `end`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pulse {
    rate: f64,
    start: f64,
    end: f64,
}

impl Pulse {
    /// How far the pulse has moved the target by `t`, ″.
    fn moved_by(&self, t: f64) -> f64 {
        self.rate * (t.min(self.end) - self.start).max(0.0)
    }
}

/// Manual motion of one axis: the rate asked for, the rate reached (ramped at the slew
/// acceleration), and the angle moved so far, on top of the target or the hold position.
/// Once at rest, the axis stays on the velocity loop until it has settled on the new place,
/// as after a slew (`settled` cycles within one count, `rest` cycles since it stopped).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct AxisMove {
    want: f64,
    rate: f64,
    offset: f64,
    settled: u32,
    rest: u32,
}

impl AxisMove {
    fn active(&self) -> bool {
        self.want != 0.0 || self.rate != 0.0 || (self.offset != 0.0 && self.settled < SETTLE_CYCLES)
    }
}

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

/// What to send this cycle: one setpoint per axis (loop coordinates).
pub type AxisSetpoints = [(SetpointMode, f64); 2];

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
    target: Option<Target>,
    track: TrackMode,
    ra_rate: f64,
    dec_rate: f64,
    /// Track custom's own rates (″/s), and the rate offsets on top of any tracking rate.
    custom: (f64, f64),
    offsets: [f64; 2],
    /// Seconds a client added to the clock.
    utc_offset_s: f64,
    settings_changed: bool,
    side: Option<PierSide>,
    /// A destination query's answer, for the reply.
    answer_side: Option<PierSide>,
    pub refusal: RefusalCode,
    pub reason: String,
    /// Observed (HA, Dec) of the target at whole seconds, for interpolation.
    cache: [Option<(i64, (f64, f64))>; 2],
    /// Loop positions from the controllers' telemetry.
    pub measured: [Option<f64>; 2],
    pub axis_state: [Option<AxisState>; 2],
    pub drive_state: [Option<DriveState>; 2],
    pub following_error_arcsec: f64,
    time_to_target_s: f64,
    last_hold_sent: f64,
    settled_cycles: u32,
    /// Tracking was switched on where the mount cannot track: the next GOTO tracks.
    track_armed: bool,
    /// The position reference of the last cycle (loop positions), the encoders' smoothed
    /// residual against it, and when it was taken ([`Self::estimate`]).
    axis_reference: Option<[f64; 2]>,
    residual: [f64; 2],
    estimate_t: f64,
    park_hold: bool,
    /// Set when the pointing model changed (the shell persists it).
    pointing_changed: bool,
    /// Guide pulses in progress per axis, and the offset finished pulses added to the target
    /// (″: RA, Dec) until the next GOTO.
    pulses: [Option<Pulse>; 2],
    guided: [f64; 2],
    moves: [AxisMove; 2],
    /// The park position in force (settable); home is `setup.frame.park`.
    park: AxisAngles,
    last_t: Option<f64>,
    pub report: MountReport,
}

/// A place tracked at `ra_rate` (″/s of RA; sidereal = no drift) and `dec_rate` (″/s) moves
/// against the stars; where it is `dt` seconds on.
fn drift(star: &Star, ra_rate: f64, dec_rate: f64, dt: f64) -> Star {
    Star {
        ra_h: (star.ra_h + (rate::SIDEREAL - ra_rate) * dt / 15.0 / 3600.0).rem_euclid(24.0),
        dec_deg: (star.dec_deg + dec_rate * dt / 3600.0).clamp(-90.0, 90.0),
        ..*star
    }
}

fn mode_rate(mode: TrackMode, custom: f64) -> f64 {
    mode.ra_rate_arcsec_s().unwrap_or(custom)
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
        let park = AxisAngles {
            ra_deg: setup.frame.park[0],
            dec_deg: setup.frame.park[1],
        };
        let utc_offset_s = setup.utc_offset_s;
        Self {
            setup,
            reference: None,
            activity,
            target: None,
            track: TrackMode::Sidereal,
            ra_rate: rate::SIDEREAL,
            dec_rate: 0.0,
            custom: (rate::SIDEREAL, 0.0),
            offsets: [0.0; 2],
            utc_offset_s,
            settings_changed: false,
            answer_side: None,
            side: None,
            refusal: RefusalCode::None,
            reason: String::new(),
            cache: [None; 2],
            measured: [None; 2],
            axis_state: [None; 2],
            drive_state: [None; 2],
            following_error_arcsec: 0.0,
            time_to_target_s: 0.0,
            last_hold_sent: f64::NEG_INFINITY,
            settled_cycles: 0,
            track_armed: false,
            axis_reference: None,
            residual: [0.0; 2],
            estimate_t: 0.0,
            park_hold: false,
            pointing_changed: false,
            pulses: [None; 2],
            guided: [0.0; 2],
            moves: [AxisMove::default(); 2],
            park,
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
            .map(|r| r.plus_seconds(t + self.utc_offset_s))
    }

    pub fn state(&self) -> TelescopeState {
        match self.activity {
            Activity::Parked => TelescopeState::Parked,
            Activity::Stopped { .. } => TelescopeState::Stopped,
            Activity::Slewing {
                then: After::Park, ..
            } => TelescopeState::Parking,
            Activity::Slewing { flip: true, .. } => TelescopeState::Flipping,
            Activity::Slewing { .. } => TelescopeState::Slewing,
            _ if self.moves.iter().any(AxisMove::active) => TelescopeState::Moving,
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
        self.clear_motion();
        self.time_to_target_s = 0.0;
        self.following_error_arcsec = 0.0;
        self.report.takeovers += 1;
        true
    }

    pub fn pier_side(&self) -> Option<PierSide> {
        self.side
    }

    fn measured_axes(&self) -> Option<AxisAngles> {
        Some(
            self.setup
                .frame
                .axes([self.measured[0]?, self.measured[1]?]),
        )
    }

    /// Where the axes must go for the tube to point where the ideal pose `ideal` would.
    fn through_model(&self, ideal: AxisAngles) -> AxisAngles {
        self.setup
            .pointing
            .terms
            .to_mount(ideal, self.setup.site.latitude_deg)
    }

    /// The ideal pose (and so the sky place) the tube points at with the axes at `mount`.
    fn sky_of(&self, mount: AxisAngles) -> AxisAngles {
        self.setup
            .pointing
            .terms
            .to_ideal(mount, self.setup.site.latitude_deg)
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
        let (ha, dec) = match astro::observed_hadec(&self.setup.site, utc, &star) {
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
        let lat = self.setup.site.latitude_deg;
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
                self.cache = [None; 2];
                // A sync moves nothing (ASCOM, INDI and LX200 all mean that): the tube points
                // at the synced place now, so tracking goes on from it rather than re-aiming at
                // the old target through the new model. A client re-slews to centre a target.
                let moving = self.moves.iter().any(|m| m.active() || m.offset != 0.0);
                if self.activity == Activity::Tracking && !moving {
                    self.target = Some(Target::Place { star, since: t });
                    self.guiding_is_in_the_target(t);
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
            if self.measured[i].is_none() {
                return Err(format!("no telemetry from the {name} controller yet"));
            }
        }
        Ok(())
    }

    /// Observed (HA deg, Dec deg) of a catalogue place at `t`, interpolated between whole
    /// seconds (HA moves 15″/s; the curvature over a second is far below a milliarcsecond).
    fn place_hadec(&mut self, star: &Star, since: f64, t: f64) -> Result<(f64, f64), String> {
        let k = t.floor() as i64;
        let mut at = |slot: usize, sec: i64| -> Result<(f64, f64), String> {
            if let Some((s, v)) = self.cache[slot]
                && s == sec
            {
                return Ok(v);
            }
            let utc = self.utc_at(sec as f64).ok_or("no time reference yet")?;
            // Non-sidereal rates: the place drifts against the stars.
            let drifted = drift(star, self.ra_rate, self.dec_rate, sec as f64 - since);
            let v = astro::observed_hadec(&self.setup.site, utc, &drifted)
                .map_err(|e| e.to_string())?;
            self.cache[slot] = Some((sec, v));
            Ok(v)
        };
        // Slots alternate by parity so consecutive seconds reuse each other's value.
        let a = at((k.rem_euclid(2)) as usize, k)?;
        let b = at(((k + 1).rem_euclid(2)) as usize, k + 1)?;
        let f = t - k as f64;
        let dha = torus_control::kinematics::wrap180(b.0 - a.0);
        Ok((
            torus_control::kinematics::wrap180(a.0 + f * dha),
            a.1 + f * (b.1 - a.1),
        ))
    }

    /// The target's observed (HA, Dec) at `t`, moved by guiding.
    fn target_hadec(&mut self, t: f64) -> Result<(f64, f64), String> {
        let (ha, dec) = match self.target {
            Some(Target::Place { star, since }) => self.place_hadec(&star, since, t)?,
            Some(Target::Here { ha, dec, since }) => {
                let dt = t - since;
                (
                    torus_control::kinematics::wrap180(ha + self.ra_rate * dt / 3600.0),
                    (dec + self.dec_rate * dt / 3600.0).clamp(-90.0, 90.0),
                )
            }
            Some(Target::Fixed { ha, dec }) => (ha, dec),
            None => return Err("no target".into()),
        };
        // Guiding east moves the pointing to larger RA, i.e. smaller hour angle.
        let g = self.guide_offset(t);
        Ok((
            torus_control::kinematics::wrap180(ha - g[0] / 3600.0),
            (dec + g[1] / 3600.0).clamp(-90.0, 90.0),
        ))
    }

    /// What guiding has added to the target by `t`, ″ (RA, Dec).
    fn guide_offset(&self, t: f64) -> [f64; 2] {
        let mut g = self.guided;
        for (k, p) in self.pulses.iter().enumerate() {
            if let Some(p) = p {
                g[k] += p.moved_by(t);
            }
        }
        g
    }

    /// Bits 0–3: a pulse north, south, east, west in progress.
    pub fn guiding_bits(&self) -> u8 {
        let bit = |k: usize, pos: u8, neg: u8| match self.pulses[k] {
            Some(p) if p.rate >= 0.0 => pos,
            Some(_) => neg,
            None => 0,
        };
        bit(1, 1, 2) | bit(0, 4, 8)
    }

    /// Bit 0: the RA axis moves manually, bit 1: the Dec axis.
    pub fn moving_bits(&self) -> u8 {
        u8::from(self.moves[0].active()) | u8::from(self.moves[1].active()) << 1
    }

    /// Time left of each axis' pulse at `t`, s.
    pub fn guide_left(&self, t: f64) -> [f64; 2] {
        self.pulses.map(|p| p.map_or(0.0, |p| (p.end - t).max(0.0)))
    }

    /// The rates manual motion accepts, deg/s (|rate|; 0 stops): the guide rate to the slew
    /// velocity.
    pub fn move_rates(&self) -> (f64, f64) {
        (MOVE_RATE_MIN_DEG_S, self.setup.slew_velocity_deg_s)
    }

    /// A new anchor taken at `t` already includes the guiding so far: pulses in progress go
    /// on from there.
    fn guiding_is_in_the_target(&mut self, t: f64) {
        self.guided = [0.0; 2];
        for p in self.pulses.iter_mut().flatten() {
            p.start = t.min(p.end);
        }
    }

    /// Forget guiding and manual motion (a new target, a stop, a takeover).
    fn clear_motion(&mut self) {
        self.pulses = [None; 2];
        self.guided = [0.0; 2];
        self.moves = [AxisMove::default(); 2];
    }

    /// Finish pulses that are over and ramp manual rates towards what was asked, up to `t`.
    fn advance(&mut self, t: f64) {
        let dt = self.last_t.map_or(0.0, |l| (t - l).max(0.0));
        self.last_t = Some(t);
        for k in 0..2 {
            if let Some(p) = self.pulses[k]
                && t >= p.end
            {
                self.guided[k] += p.moved_by(t);
                self.pulses[k] = None;
            }
            let m = &mut self.moves[k];
            if m.active() {
                let dv = self.setup.slew_acceleration_deg_s2 * dt;
                let before = m.rate;
                m.rate += (m.want - m.rate).clamp(-dv, dv);
                m.offset += 0.5 * (before + m.rate) * dt;
            }
        }
    }

    /// `base` moved by manual motion; an axis about to leave the working area is stopped (it
    /// decelerates) with the reason.
    fn moved(&mut self, base: AxisAngles) -> AxisAngles {
        // Sky directions to axis directions: RA grows as the RA axis angle falls (it follows
        // the hour angle); on pier side West the Dec axis angle is 180° − Dec.
        let sign = self.move_signs();
        let pose = |o: [f64; 2]| AxisAngles {
            ra_deg: base.ra_deg + sign[0] * o[0],
            dec_deg: base.dec_deg + sign[1] * o[1],
        };
        let offsets = [self.moves[0].offset, self.moves[1].offset];
        for k in 0..2 {
            let m = self.moves[k];
            if m.want == 0.0 {
                continue;
            }
            let a = self.setup.slew_acceleration_deg_s2;
            let ahead = m.rate * m.rate.abs() / (2.0 * a) + m.want * MOVE_LOOKAHEAD_S;
            let mut probe = offsets;
            probe[k] += ahead;
            if let Err(e) = self.setup.area.check_target(pose(probe)) {
                let axis = ["ascension", "declination"][k];
                let reason = format!(
                    "manual motion of the {axis} axis stopped at the edge of the working area: {}",
                    e.reason
                );
                tracing::warn!("{reason}");
                self.refusal = Self::code_of(e.code);
                self.reason = reason;
                self.moves[k].want = 0.0;
            }
        }
        pose(offsets)
    }

    /// Axis angle per unit of manual motion (positive = RA or Dec increasing).
    fn move_signs(&self) -> [f64; 2] {
        let dec = match self.side {
            Some(PierSide::West) => -1.0,
            _ => 1.0,
        };
        [-1.0, dec]
    }

    /// Setpoints for `axes` (where the axes should be now) with `vff` the feed-forward
    /// velocity of the unmoved target, deg/s: velocity setpoints with position feedback on an
    /// axis in manual motion, position setpoints on the others.
    fn setpoints_for(&mut self, axes: AxisAngles, vff: [f64; 2]) -> AxisSetpoints {
        let p = self.setup.frame.loop_positions(axes);
        let lim = 1.25 * self.setup.slew_velocity_deg_s;
        let max_rest = (SETTLE_MAX_S / self.setup.period_s) as u32;
        let mut out = [
            (SetpointMode::Position, p[0]),
            (SetpointMode::Position, p[1]),
        ];
        let signs = self.move_signs();
        for k in 0..2 {
            if self.moves[k].active() {
                let m = self.measured[k].unwrap_or(p[k]);
                let mv = &mut self.moves[k];
                if mv.want == 0.0 && mv.rate == 0.0 {
                    mv.rest += 1;
                    if (p[k] - m).abs() <= SETTLE_TOL_DEG {
                        mv.settled += 1;
                    } else {
                        mv.settled = 0;
                    }
                    if mv.rest > max_rest {
                        mv.settled = SETTLE_CYCLES;
                    }
                }
                let rate = signs[k] * self.moves[k].rate;
                out[k] = (
                    SetpointMode::Velocity,
                    (vff[k] + rate + SLEW_KP * (p[k] - m)).clamp(-lim, lim),
                );
            }
        }
        out
    }

    /// Manual motion has come to rest with the axes moved: what they point at now becomes the
    /// target (tracked from here) or the hold position.
    fn settle_moves(&mut self, t: f64, axes: AxisAngles) {
        if self.moves.iter().any(AxisMove::active) || self.moves.iter().all(|m| m.offset == 0.0) {
            return;
        }
        self.moves = [AxisMove::default(); 2];
        match self.activity {
            Activity::Tracking => {
                let (ha, dec, side) = self.sky_of(axes).to_hadec();
                self.guiding_is_in_the_target(t);
                self.target = Some(Target::Here { ha, dec, since: t });
                self.cache = [None; 2];
                self.side = Some(side);
            }
            Activity::Stopped { .. } => {
                self.activity = Activity::Stopped {
                    hold: self.setup.frame.loop_positions(axes),
                };
                self.last_hold_sent = f64::NEG_INFINITY;
            }
            _ => {}
        }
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

    /// Plan a slew from where the axes are to the target as it will be on arrival.
    fn plan_to_target(
        &mut self,
        t: f64,
        keep_side: Option<PierSide>,
    ) -> Result<(Slew, PierSide), (RefusalCode, String)> {
        let from = self
            .measured_axes()
            .ok_or((RefusalCode::NotReady, "no telemetry".to_string()))?;
        let (v, a) = (
            self.setup.slew_velocity_deg_s,
            self.setup.slew_acceleration_deg_s2,
        );
        let mut arrive = t;
        let mut plan = None;
        // The target moves during the slew: aim at where it will be (two refinements suffice).
        for _ in 0..3 {
            let (ha, dec) = self
                .target_hadec(arrive)
                .map_err(|e| (RefusalCode::InvalidTarget, e))?;
            let (to, side) = match keep_side {
                Some(s) => {
                    let to = AxisAngles::from_hadec(ha, dec, s);
                    self.setup
                        .area
                        .check_target(to)
                        .map_err(|e| (Self::code_of(e.code), e.reason))?;
                    (to, s)
                }
                None => self
                    .setup
                    .area
                    .pose_for(ha, dec, None)
                    .map_err(|e| (Self::code_of(e.code), e.reason))?,
            };
            // Where the axes must go for the tube to see it (the pointing model).
            let to = self.through_model(to);
            let slew = Slew::new(from, to, v, a);
            arrive = t + slew.duration();
            plan = Some((slew, side));
        }
        let (slew, side) = plan.ok_or((RefusalCode::InvalidTarget, "no plan".to_string()))?;
        let (to, _) = slew.at(slew.duration());
        self.setup.area.check_path(from, to).map_err(|e| {
            (
                Self::code_of(e.code),
                format!("the slew path is blocked: {}", e.reason),
            )
        })?;
        // Still reachable once there (it may set during a long slew).
        self.setup
            .area
            .check_target(to)
            .map_err(|e| (Self::code_of(e.code), e.reason))?;
        Ok((slew, side))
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
                self.slew_to_pose(t, self.park, "to park", After::Park)?;
            }
            TelescopeCommand::Home => {
                if self.activity == Activity::Parked {
                    return self.refuse_parked();
                }
                self.slew_to_pose(t, self.park_axes(), "home", After::Stop)?;
                self.target = None;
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
                let previous = (self.target, self.pulses, self.guided, self.moves);
                self.clear_motion();
                self.target = Some(Target::Place { star, since: t });
                self.cache = [None; 2];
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
                        (self.target, self.pulses, self.guided, self.moves) = previous;
                        self.cache = [None; 2];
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
                self.reanchor(t);
                self.track = mode;
                self.custom = (ra_rate, dec_rate);
                self.apply_rates();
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
                        if let Err(e) = self
                            .setup
                            .area
                            .check_target(AxisAngles::from_hadec(ha, dec, side))
                        {
                            // Where it points cannot be tracked (the park pose, below the
                            // horizon limit): nothing moves, and the next GOTO tracks on
                            // arrival. Clients that switch tracking on before slewing (NINA,
                            // Ekos) see tracking on.
                            tracing::info!(
                                reason = e.reason,
                                "tracking armed: the mount points where it cannot track; the next GOTO tracks"
                            );
                            self.track_armed = true;
                        } else {
                            self.clear_motion();
                            self.target = Some(Target::Here { ha, dec, since: t });
                            self.side = Some(side);
                            self.activity = Activity::Tracking;
                        }
                    }
                    _ => {}
                }
            }
        }
        self.report.accepted += 1;
        Ok(())
    }

    fn set_park(&mut self) -> Result<(), String> {
        match self.activity {
            Activity::Parked => return Ok(()),
            Activity::Slewing { .. } => {
                return self.refuse(
                    RefusalCode::Busy,
                    "the mount is slewing: set the park position once it stands still".into(),
                );
            }
            _ if self.moves.iter().any(AxisMove::active) => {
                return self.refuse(
                    RefusalCode::Busy,
                    "an axis is moving: set the park position once it stands still".into(),
                );
            }
            _ => {}
        }
        let Some(here) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        if let Err(e) = self.setup.area.check_pose(here) {
            return self.refuse(Self::code_of(e.code), e.reason);
        }
        tracing::info!(ra = here.ra_deg, dec = here.dec_deg, "park position set");
        self.park = here;
        self.settings_changed = true;
        Ok(())
    }

    fn guide(&mut self, t: f64, direction: GuideDirection, ms: u32) -> Result<(), String> {
        if !(1..=MAX_GUIDE_MS).contains(&ms) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("a guide pulse lasts 1..={MAX_GUIDE_MS} ms, not {ms}"),
            );
        }
        match self.activity {
            Activity::Parked => {
                return self.refuse_parked();
            }
            Activity::Slewing { .. } => {
                return self.refuse(
                    RefusalCode::Busy,
                    "the mount is slewing: guide once it tracks".into(),
                );
            }
            Activity::Tracking => {}
            _ => {
                return self.refuse(
                    RefusalCode::NotTracking,
                    "guiding needs the mount tracking: start tracking first".into(),
                );
            }
        }
        let (k, sign) = match direction {
            GuideDirection::North => (1, 1.0),
            GuideDirection::South => (1, -1.0),
            GuideDirection::East => (0, 1.0),
            GuideDirection::West => (0, -1.0),
        };
        // A new pulse on an axis replaces the one in progress, which counts up to now.
        if let Some(p) = self.pulses[k] {
            self.guided[k] += p.moved_by(t);
        }
        self.pulses[k] = Some(Pulse {
            rate: sign * self.setup.guide_rate_arcsec_s[k],
            start: t,
            end: t + f64::from(ms) / 1000.0,
        });
        Ok(())
    }

    fn move_axis(&mut self, axis: usize, rate: f64) -> Result<(), String> {
        let (lo, hi) = self.move_rates();
        if axis > 1 {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("axis {axis}: the mount has axes 0 (ascension) and 1 (declination)"),
            );
        }
        if !(rate == 0.0 || (rate.is_finite() && (lo..=hi).contains(&rate.abs()))) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("a manual rate is 0 (stop) or {lo:.5}..={hi} deg/s either way, not {rate}"),
            );
        }
        if rate == 0.0 {
            self.moves[axis].want = 0.0;
            return Ok(());
        }
        match self.activity {
            Activity::Parked => {
                return self.refuse_parked();
            }
            Activity::Slewing { .. } => {
                return self.refuse(
                    RefusalCode::Busy,
                    "the mount is slewing: stop it first, or wait".into(),
                );
            }
            // A telescope command takes the axes back from direct setpoints.
            Activity::Manual => self.stop_here(),
            _ => {}
        }
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        let Some(mut probe) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        let step = self.move_signs()[axis] * rate * MOVE_LOOKAHEAD_S;
        if axis == 0 {
            probe.ra_deg += step;
        } else {
            probe.dec_deg += step;
        }
        if let Err(e) = self.setup.area.check_target(probe) {
            let name = ["ascension", "declination"][axis];
            return self.refuse(
                Self::code_of(e.code),
                format!("the {name} axis cannot move that way: {}", e.reason),
            );
        }
        self.moves[axis].want = rate;
        Ok(())
    }

    fn goto_altaz(&mut self, t: f64, alt: f64, az: f64) -> Result<(), String> {
        if !((0.0..=90.0).contains(&alt) && (0.0..360.0).contains(&az)) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("alt {alt}°, az {az}°: altitude is 0..=90°, azimuth 0 ≤ az < 360°"),
            );
        }
        if self.activity == Activity::Parked {
            return self.refuse_parked();
        }
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        let (ha, dec) = self.setup.area.hadec_of_altaz(alt, az);
        let previous = (self.target, self.pulses, self.guided, self.moves);
        self.clear_motion();
        self.target = Some(Target::Fixed { ha, dec });
        match self.plan_to_target(t, None) {
            Ok((slew, side)) => {
                self.side = Some(side);
                tracing::info!(alt, az, seconds = slew.duration(), "slewing to alt/az");
                self.start_slew(slew, t, After::Stop, false);
                Ok(())
            }
            Err((code, reason)) => {
                (self.target, self.pulses, self.guided, self.moves) = previous;
                self.refuse(code, reason)
            }
        }
    }

    /// Re-anchor a moving target at `t` before its rates change, so it goes on from where it
    /// is now.
    fn reanchor(&mut self, t: f64) {
        if let Some(Target::Place { star, since }) = self.target {
            let drifted = drift(&star, self.ra_rate, self.dec_rate, t - since);
            self.target = Some(Target::Place {
                star: drifted,
                since: t,
            });
        }
        if let (Some(Target::Here { .. }), Ok(hd)) = (self.target, self.target_hadec(t)) {
            self.target = Some(Target::Here {
                ha: hd.0,
                dec: hd.1,
                since: t,
            });
            self.guiding_is_in_the_target(t);
        }
        self.cache = [None; 2];
    }

    /// The rates the target moves at: the tracking mode's (or the custom ones) with the rate
    /// offsets on top (a positive RA offset moves the target to larger RA).
    fn apply_rates(&mut self) {
        let on = self.track != TrackMode::Off;
        let custom_dec = if self.track == TrackMode::Custom {
            self.custom.1
        } else {
            0.0
        };
        let (ra_off, dec_off) = if on {
            (self.offsets[0], self.offsets[1])
        } else {
            (0.0, 0.0)
        };
        self.ra_rate = mode_rate(self.track, self.custom.0) - ra_off;
        self.dec_rate = custom_dec + dec_off;
        self.cache = [None; 2];
    }

    /// A setting's value now.
    pub fn setting(&self, key: SettingKey) -> f64 {
        let site = &self.setup.site;
        match key {
            SettingKey::Latitude => site.latitude_deg,
            SettingKey::Longitude => site.longitude_deg,
            SettingKey::Elevation => site.height_m,
            SettingKey::UtcOffset => self.utc_offset_s,
            SettingKey::GuideRateRa => self.setup.guide_rate_arcsec_s[0],
            SettingKey::GuideRateDec => self.setup.guide_rate_arcsec_s[1],
            SettingKey::RaRateOffset => self.offsets[0],
            SettingKey::DecRateOffset => self.offsets[1],
            SettingKey::ParkRa => self.park.ra_deg,
            SettingKey::ParkDec => self.park.dec_deg,
        }
    }

    /// What is persisted: site, clock offset, guide rates, park.
    pub fn settings(&self) -> MountSettings {
        MountSettings {
            latitude_deg: self.setup.site.latitude_deg,
            longitude_deg: self.setup.site.longitude_deg,
            elevation_m: self.setup.site.height_m,
            utc_offset_s: self.utc_offset_s,
            guide_rate_arcsec_s: self.setup.guide_rate_arcsec_s,
            park_deg: [self.park.ra_deg, self.park.dec_deg],
        }
    }

    /// The settings, once, if they changed since the last call.
    pub fn take_changed_settings(&mut self) -> Option<MountSettings> {
        std::mem::take(&mut self.settings_changed).then(|| self.settings())
    }

    fn set(&mut self, t: f64, key: SettingKey, v: f64) -> Result<(), String> {
        let (lo, hi) = match key {
            SettingKey::Latitude => (-90.0, 90.0),
            SettingKey::Longitude => (-180.0, 180.0),
            SettingKey::Elevation => (-500.0, 9000.0),
            SettingKey::UtcOffset => (-MAX_UTC_OFFSET_S, MAX_UTC_OFFSET_S),
            SettingKey::GuideRateRa | SettingKey::GuideRateDec => {
                (f64::MIN_POSITIVE, 4.0 * rate::SIDEREAL)
            }
            SettingKey::RaRateOffset | SettingKey::DecRateOffset => (-100.0, 100.0),
            SettingKey::ParkRa | SettingKey::ParkDec => {
                return self.refuse(
                    RefusalCode::BadRequest,
                    "the park position is set with set-park (the current pose)".into(),
                );
            }
        };
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("{} = {v} is outside {lo}..={hi}", key.name()),
            );
        }
        let moves_the_sky = matches!(
            key,
            SettingKey::Latitude
                | SettingKey::Longitude
                | SettingKey::Elevation
                | SettingKey::UtcOffset
        );
        if moves_the_sky && matches!(self.activity, Activity::Slewing { .. }) {
            return self.refuse(
                RefusalCode::Busy,
                "the mount is slewing: change the site or time once it has arrived".into(),
            );
        }
        match key {
            SettingKey::Latitude => self.setup.site.latitude_deg = v,
            SettingKey::Longitude => self.setup.site.longitude_deg = v,
            SettingKey::Elevation => self.setup.site.height_m = v,
            SettingKey::UtcOffset => self.utc_offset_s = v,
            SettingKey::GuideRateRa => self.setup.guide_rate_arcsec_s[0] = v,
            SettingKey::GuideRateDec => self.setup.guide_rate_arcsec_s[1] = v,
            SettingKey::RaRateOffset | SettingKey::DecRateOffset => {
                self.reanchor(t);
                self.offsets[usize::from(key == SettingKey::DecRateOffset)] = v;
                self.apply_rates();
                return Ok(());
            }
            SettingKey::ParkRa | SettingKey::ParkDec => {}
        }
        tracing::info!(setting = key.name(), value = v, "mount setting changed");
        self.cache = [None; 2];
        self.settings_changed = true;
        Ok(())
    }

    /// The pier side the last command leads to: a destination query's answer, else the side
    /// the mount is (or is slewing) on.
    pub fn answer_side(&self) -> Option<PierSide> {
        self.answer_side.or(self.side)
    }

    /// The pier side a GOTO to `star` starting at `t` would use, or why it cannot go there.
    fn destination(&mut self, t: f64, star: &Star) -> Result<PierSide, String> {
        if let Err(e) = star.validate() {
            self.refuse(RefusalCode::InvalidTarget, e.to_string())?;
        }
        let Some(utc) = self.utc_at(t) else {
            self.refuse(RefusalCode::NotReady, "no time reference yet".into())?;
            return Err(String::new());
        };
        let (ha, dec) = match astro::observed_hadec(&self.setup.site, utc, star) {
            Ok(v) => v,
            Err(e) => {
                self.refuse(RefusalCode::InvalidTarget, e.to_string())?;
                return Err(String::new());
            }
        };
        match self.setup.area.pose_for(ha, dec, None) {
            Ok((_, side)) => Ok(side),
            Err(e) => {
                let code = Self::code_of(e.code);
                self.refuse(code, e.reason)?;
                Err(String::new())
            }
        }
    }

    /// Park and home: a slew to a fixed pose (`path` names it in the refusal), when the axes
    /// are ready and the way there is clear.
    fn slew_to_pose(
        &mut self,
        t: f64,
        pose: AxisAngles,
        path: &str,
        then: After,
    ) -> Result<(), String> {
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        let Some(from) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        if let Err(e) = self.setup.area.check_path(from, pose) {
            return self.refuse(
                Self::code_of(e.code),
                format!("the path {path} is blocked: {}", e.reason),
            );
        }
        let slew = Slew::new(
            from,
            pose,
            self.setup.slew_velocity_deg_s,
            self.setup.slew_acceleration_deg_s2,
        );
        self.clear_motion();
        self.start_slew(slew, t, then, false);
        Ok(())
    }

    /// Every slew starts here: the settle count starts afresh with it.
    fn start_slew(&mut self, slew: Slew, t: f64, then: After, flip: bool) {
        self.settled_cycles = 0;
        self.track_armed = false;
        self.activity = Activity::Slewing {
            slew,
            start: t,
            then,
            flip,
        };
        self.time_to_target_s = slew.duration();
    }

    fn park_axes(&self) -> AxisAngles {
        AxisAngles {
            ra_deg: self.setup.frame.park[0],
            dec_deg: self.setup.frame.park[1],
        }
    }

    /// Abort whatever moves and hold the axes where they are.
    pub fn stop_here(&mut self) {
        self.track_armed = false;
        let hold = match (self.measured[0], self.measured[1]) {
            (Some(a), Some(b)) => [a, b],
            _ => [0.0, 0.0],
        };
        self.activity = Activity::Stopped { hold };
        self.clear_motion();
        self.last_hold_sent = f64::NEG_INFINITY;
        self.time_to_target_s = 0.0;
    }

    fn hold(&mut self, t: f64, hold: [f64; 2]) -> Option<AxisSetpoints> {
        // Refresh once a second; the controllers keep their last setpoint meanwhile.
        if t - self.last_hold_sent >= 1.0 {
            self.last_hold_sent = t;
            Some([
                (SetpointMode::Position, hold[0]),
                (SetpointMode::Position, hold[1]),
            ])
        } else {
            None
        }
    }

    /// One cycle at time `t`: the setpoints to send, if any.
    /// One cycle at time `t`: the setpoints to send, if any; and the estimate of where the
    /// axes are for what the mount reports (see [`Self::pointing_at`]).
    pub fn step(&mut self, t: f64) -> Option<AxisSetpoints> {
        let sp = self.plan_cycle(t);
        self.estimate(t, sp);
        sp
    }

    /// Where the axes are, for reporting: the position reference plus the smoothed residual
    /// of the encoders against it. The raw reading is quantised (12.76″ counts) and dithers
    /// by a count or two as the loop tracks; the residual's mean is what the tube does, so
    /// a real following error still shows (within a second) while the quantisation noise
    /// averages out. Without a position reference (slews, manual moves), the raw reading.
    fn estimate(&mut self, t: f64, sp: Option<AxisSetpoints>) {
        let reference = match (self.activity, sp) {
            (
                Activity::Tracking,
                Some([(SetpointMode::Position, a), (SetpointMode::Position, b)]),
            ) => Some([a, b]),
            (Activity::Stopped { hold }, _)
                if !self.moves.iter().any(|m| m.active() || m.offset != 0.0) =>
            {
                Some(hold)
            }
            _ => None,
        };
        let dt = (t - self.estimate_t).clamp(0.0, 1.0);
        self.estimate_t = t;
        match (reference, self.measured) {
            (Some(r), [Some(a), Some(b)]) => {
                let k = if self.axis_reference.is_some() {
                    1.0 - (-dt / RESIDUAL_TAU_S).exp()
                } else {
                    1.0
                };
                for (i, m) in [a, b].into_iter().enumerate() {
                    self.residual[i] += k * ((m - r[i]) - self.residual[i]);
                }
                self.axis_reference = Some(r);
            }
            _ => self.axis_reference = None,
        }
    }

    fn plan_cycle(&mut self, t: f64) -> Option<AxisSetpoints> {
        self.advance(t);
        // A faulted axis refuses setpoints; stop planning motion it cannot follow.
        let moving = matches!(self.activity, Activity::Slewing { .. } | Activity::Tracking)
            || self.moves.iter().any(AxisMove::active);
        if moving && let Err(e) = self.ready() {
            self.refusal = RefusalCode::NotReady;
            self.reason = e;
            self.stop_here();
            return None;
        }
        match self.activity {
            Activity::Parked => {
                // After a park slew: one position setpoint to the park pose, which the
                // controllers then hold (they take no other setpoint while the mount is
                // parked). At power-up the axes stand at park already.
                let hold = self.setup.frame.loop_positions(self.park_axes());
                if self.park_hold && self.ready().is_ok() {
                    self.park_hold = false;
                    Some([
                        (SetpointMode::Position, hold[0]),
                        (SetpointMode::Position, hold[1]),
                    ])
                } else {
                    None
                }
            }
            Activity::Manual => None,
            Activity::Stopped { hold } => {
                self.following_error_arcsec = 0.0;
                if self.moves.iter().any(|m| m.active() || m.offset != 0.0) {
                    let axes = self.moved(self.setup.frame.axes(hold));
                    let sp = self.setpoints_for(axes, [0.0; 2]);
                    self.settle_moves(t, axes);
                    return Some(sp);
                }
                if self.ready().is_ok() {
                    self.hold(t, hold)
                } else {
                    None
                }
            }
            Activity::Slewing {
                slew, start, then, ..
            } => {
                let tau = t - start;
                self.time_to_target_s = (slew.duration() - tau).max(0.0);
                if tau >= slew.duration() && tau < slew.duration() + SETTLE_MAX_S {
                    // Settle on the goal (the target as it moves now, or park).
                    let goal = match then {
                        After::Park => Some((self.park, [0.0, 0.0])),
                        After::Stop => Some((slew.at(slew.duration()).0, [0.0, 0.0])),
                        After::Track => {
                            let side = self.side.unwrap_or(PierSide::East);
                            self.target_hadec(t).ok().map(|(ha, dec)| {
                                (
                                    self.through_model(AxisAngles::from_hadec(ha, dec, side)),
                                    [self.ra_rate / 3600.0, 0.0],
                                )
                            })
                        }
                    };
                    if let (Some((goal, vff)), Some(m)) = (goal, self.measured_axes()) {
                        let g = self.setup.frame.loop_positions(goal);
                        let mm = self.setup.frame.loop_positions(m);
                        let err = [g[0] - mm[0], g[1] - mm[1]];
                        if err[0].abs() > SETTLE_TOL_DEG || err[1].abs() > SETTLE_TOL_DEG {
                            self.settled_cycles = 0;
                        } else {
                            self.settled_cycles += 1;
                        }
                        if self.settled_cycles < SETTLE_CYCLES {
                            let lim = self.setup.slew_velocity_deg_s;
                            return Some([
                                (
                                    SetpointMode::Velocity,
                                    (vff[0] + SLEW_KP * err[0]).clamp(-lim, lim),
                                ),
                                (
                                    SetpointMode::Velocity,
                                    (vff[1] + SLEW_KP * err[1]).clamp(-lim, lim),
                                ),
                            ]);
                        }
                    }
                }
                if tau >= slew.duration() {
                    match then {
                        After::Park => {
                            self.activity = Activity::Parked;
                            self.park_hold = true;
                            self.side = None;
                            self.last_hold_sent = f64::NEG_INFINITY;
                            return self.plan_cycle(t);
                        }
                        After::Stop => {
                            let (end, _) = slew.at(slew.duration());
                            let hold = self.setup.frame.loop_positions(end);
                            self.activity = Activity::Stopped { hold };
                            self.last_hold_sent = f64::NEG_INFINITY;
                            return self.plan_cycle(t);
                        }
                        After::Track if self.track == TrackMode::Off => {
                            let (end, _) = slew.at(slew.duration());
                            let hold = self.setup.frame.loop_positions(end);
                            self.activity = Activity::Stopped { hold };
                            self.last_hold_sent = f64::NEG_INFINITY;
                            return self.plan_cycle(t);
                        }
                        After::Track => {
                            self.activity = Activity::Tracking;
                            return self.plan_cycle(t);
                        }
                    }
                }
                let (p, v) = slew.at(tau);
                let p = self.setup.frame.loop_positions(p);
                let lim = 1.25 * self.setup.slew_velocity_deg_s;
                let mut out = [(SetpointMode::Velocity, 0.0); 2];
                for k in 0..2 {
                    let m = self.measured[k].unwrap_or(p[k]);
                    out[k].1 = (v[k] + SLEW_KP * (p[k] - m)).clamp(-lim, lim);
                }
                Some(out)
            }
            Activity::Tracking => {
                let (ha, dec) = match self.target_hadec(t) {
                    Ok(v) => v,
                    Err(e) => {
                        self.refusal = RefusalCode::TargetLost;
                        self.reason = e;
                        self.stop_here();
                        return None;
                    }
                };
                let side = self.side.unwrap_or(PierSide::East);
                let manual = self.moves.iter().any(|m| m.active() || m.offset != 0.0);
                if side == PierSide::West
                    && !manual
                    && self.setup.area.pier_side_for(ha, Some(side)) == PierSide::East
                {
                    // Past the flip limit: slew over to pier side East and carry on.
                    match self.plan_to_target(t, Some(PierSide::East)) {
                        Ok((slew, s)) => {
                            tracing::info!(ha, seconds = slew.duration(), "meridian flip");
                            self.side = Some(s);
                            self.report.flips += 1;
                            self.start_slew(slew, t, After::Track, true);
                            return self.plan_cycle(t);
                        }
                        Err((_, reason)) => {
                            self.target_lost(format!("meridian flip impossible: {reason}"));
                            return None;
                        }
                    }
                }
                let unmoved = self.through_model(AxisAngles::from_hadec(ha, dec, side));
                let axes = if manual { self.moved(unmoved) } else { unmoved };
                if let Err(e) = self.setup.area.check_target(axes) {
                    self.target_lost(e.reason);
                    return None;
                }
                if let Some(m) = self.measured_axes() {
                    let (mh, md, _) = self.sky_of(m).to_hadec();
                    let (th, td, _) = self.sky_of(axes).to_hadec();
                    self.following_error_arcsec = separation_arcsec((th, td), (mh, md));
                }
                self.time_to_target_s = 0.0;
                if !manual {
                    let p = self.setup.frame.loop_positions(axes);
                    return Some([
                        (SetpointMode::Position, p[0]),
                        (SetpointMode::Position, p[1]),
                    ]);
                }
                // Feed-forward: how the target alone moves the axes.
                const DT: f64 = 0.1;
                let vff = match self.target_hadec(t + DT) {
                    Ok((h, d)) => {
                        let later = self.through_model(AxisAngles::from_hadec(h, d, side));
                        [
                            torus_control::kinematics::wrap180(later.ra_deg - unmoved.ra_deg) / DT,
                            torus_control::kinematics::wrap180(later.dec_deg - unmoved.dec_deg)
                                / DT,
                        ]
                    }
                    Err(_) => [0.0; 2],
                };
                let sp = self.setpoints_for(axes, vff);
                self.settle_moves(t, axes);
                Some(sp)
            }
        }
    }

    fn target_lost(&mut self, reason: String) {
        tracing::warn!("tracking stopped: {reason}");
        self.refusal = RefusalCode::TargetLost;
        self.reason = reason;
        self.report.targets_lost += 1;
        self.stop_here();
    }

    pub fn status(&self) -> Message {
        Message::TelescopeStatus {
            state: self.state(),
            pier_side: match self.side {
                Some(PierSide::East) => PierSideCode::East,
                Some(PierSide::West) => PierSideCode::West,
                None => PierSideCode::Unknown,
            },
            track: self.track,
            refusal: self.refusal,
            time_to_target_s: self.time_to_target_s as f32,
            following_error_arcsec: self.following_error_arcsec as f32,
        }
    }

    /// Guiding and manual motion, for the status that goes with every `status`.
    pub fn motion(&self, t: f64) -> Message {
        let left = self
            .guide_left(t)
            .map(|s| (s * 1000.0).round().min(65535.0) as u16);
        Message::TelescopeMotion {
            guiding: self.guiding_bits(),
            moving: self.moving_bits(),
            guide_left_ra_ms: left[0],
            guide_left_dec_ms: left[1],
            flags: u8::from(self.is_tracking()) | (u8::from(self.at_home()) << 1),
        }
    }

    /// Following the sky: tracking (a manual move or guide pulse on top included), flipping,
    /// or slewing to a target it will track on arrival. What ASCOM's `Tracking` and INDI's
    /// TELESCOPE_TRACK_STATE report.
    pub fn is_tracking(&self) -> bool {
        match self.activity {
            Activity::Tracking => true,
            Activity::Stopped { .. } => self.track_armed && self.track != TrackMode::Off,
            Activity::Slewing { flip: true, .. } => true,
            Activity::Slewing {
                then: After::Track, ..
            } => self.track != TrackMode::Off,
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
        let raw = self.measured_axes()?;
        let mount = match self.axis_reference {
            Some(r) => self
                .setup
                .frame
                .axes([r[0] + self.residual[0], r[1] + self.residual[1]]),
            None => raw,
        };
        let utc = self.utc_at(t)?;
        let (ha, dec, _) = self.sky_of(mount).to_hadec();
        let (ra_h, dec_deg) = astro::icrs_of_observed(&self.setup.site, utc, ha, dec).ok()?;
        let (alt_deg, az_deg) = astro::hadec_to_altaz(ha, dec, self.setup.site.latitude_deg);
        Some(Pointing {
            ra_h: ra_h.rem_euclid(24.0),
            dec_deg: dec_deg.clamp(-90.0, 90.0),
            alt_deg,
            az_deg: az_deg.rem_euclid(360.0),
            utc,
        })
    }

    /// The frames that say where the tube points and the mount's time, sent before every
    /// status (none for what the mount does not know yet).
    pub fn pointing_frames(&self, t: f64) -> Vec<Message> {
        let mut out = Vec::with_capacity(3);
        if let Some(utc) = self.utc_at(t) {
            let unix = utc.unix_seconds();
            if (0.0..f64::from(u32::MAX)).contains(&unix) {
                let s = unix.floor();
                out.push(Message::TelescopeClock {
                    utc_s: s as u32,
                    utc_us: (((unix - s) * 1e6) as u32).min(999_999),
                });
            }
        }
        if let Some(p) = self.pointing_at(t) {
            // f32 rounding must not carry a place onto the open end of its range.
            let wrap = |v: f64, top: f32| {
                let v = v as f32;
                if v >= top { 0.0 } else { v }
            };
            out.push(Message::TelescopePosition {
                ra_h: wrap(p.ra_h, 24.0),
                dec_deg: p.dec_deg as f32,
            });
            out.push(Message::TelescopeHorizontal {
                alt_deg: p.alt_deg as f32,
                az_deg: wrap(p.az_deg, 360.0),
            });
        }
        out
    }

    /// The target's ICRS place now (for the target frame), if it is a catalogue place.
    pub fn target_place(&self, t: f64) -> Option<(f64, f64)> {
        match self.target {
            Some(Target::Place { star, since }) => {
                let d = drift(&star, self.ra_rate, self.dec_rate, t - since);
                Some((d.ra_h, d.dec_deg))
            }
            _ => None,
        }
    }
}
