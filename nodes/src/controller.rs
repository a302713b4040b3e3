//! Axis-controller node: one per axis. Runs the velocity or position loop once per cycle, on
//! the encoder sample of that cycle, and supervises its encoder and driver.
//!
//! * A silent encoder (no sample for `encoder_timeout_periods` SYNCs) or driver (no status for
//!   `driver_timeout_periods`, or a driver fault) faults the axis: it then commands zero every
//!   cycle until the fault is cleared. Supervision arms once each peer has been heard.
//! * Two different samples for one cycle (an impostor answering SYNC with the encoder's id)
//!   fault the axis `Impostor` and zero the cycle already commanded on the first (which was
//!   the impostor's cannot be told); nothing is used from then on. A babbling encoder or
//!   driver (more than `FLOOD_FRAMES_PER_CYCLE` frames of one id in a cycle) faults it
//!   `BusFlood`; a supervision timeout while some other id floods the bus is reported as
//!   `BusFlood` too, naming the id that starved it.
//! * E-stop latches `EStopped` until a clear; setpoints are refused meanwhile (and logged).
//! * Setpoints are validated against the configured limits before they are used.
//! * A moving position setpoint (`PositionRamp`, what the mount sends while tracking) is
//!   followed from one frame to the next at its rate, which is fed forward; for at most
//!   `RAMP_AHEAD_S` past its frame, then the reference stops there (a silent mount must not
//!   drive the axis on).
//! * Changing mode or starting from idle is bumpless: the loop not in control follows the
//!   axis every cycle under the command being applied, and takes over from it.

use std::time::Duration;

use serde::Deserialize;
use torus_control::controller::{Controller, LoopController};
use torus_control::encoder::EncoderTracker;
use torus_control::friction::{FrictionCompensation, TakeUp};
use torus_protocol::Message;
use torus_protocol::can::CountUnwrapper;
use torus_protocol::can::{
    AxisState, DRIVE_LIMIT_HZ, DriveState, FaultCode, MountCommandKind, NodeRole, NodeState,
    SetpointMode, TelescopeState, edge_age_from_wire,
};

use crate::bus::{BusError, CanBus};
use crate::node::{BusCounters, Timing, cycle_after};
use crate::runtime::{self, Effects, NoHardware, NodeCore, NodeTime, RuntimeStats};
use crate::timing::TimingReport;

/// What setpoints an axis accepts (`[limits.<axis>]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct AxisLimits {
    pub max_velocity_deg_s: f64,
    pub min_position_deg: f64,
    pub max_position_deg: f64,
}

impl AxisLimits {
    /// Why a setpoint is refused, if it is.
    pub fn check(&self, mode: SetpointMode, value: f64) -> Result<(), String> {
        if !value.is_finite() {
            return Err(format!("setpoint {value} is not finite"));
        }
        match mode {
            SetpointMode::Stop => Ok(()),
            SetpointMode::Velocity if value.abs() > self.max_velocity_deg_s => Err(format!(
                "velocity {value} deg/s exceeds the limit ±{} deg/s",
                self.max_velocity_deg_s
            )),
            SetpointMode::Position
                if value < self.min_position_deg || value > self.max_position_deg =>
            {
                Err(format!(
                    "position {value} deg is outside [{}, {}] deg",
                    self.min_position_deg, self.max_position_deg
                ))
            }
            _ => Ok(()),
        }
    }
}

pub struct AxisControllerNode {
    pub id: u8,
    /// 0 = ascension, 1 = declination.
    pub axis: u8,
    pub encoder: u8,
    pub driver: u8,
    /// The mount node: while its `TelescopeStatus` says parked, direct setpoints are refused
    /// (the one authority over the axes is the mount's; see `mount.rs`).
    pub mount: u8,
    pub timing: Timing,
    pub counts_per_rev: f64,
    pub limits: AxisLimits,
    pub velocity: Controller,
    pub position: Controller,
    /// The command that holds the axis at 1 deg/s, Hz per deg/s (the model's DC gain
    /// inverted): what a ramp's rate is fed forward as.
    pub hz_per_deg_s: f64,
    /// Added to the position loop's command while it holds or follows a ramp.
    pub friction: FrictionCompensation,
}

/// How long a ramp is followed past its frame: some cycles of frames lost or late, never a
/// mount gone silent.
pub const RAMP_AHEAD_S: f64 = 1.0;

/// A moving position setpoint: its rate, and the samples run on it since its frame.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Ramp {
    rate_deg_s: f64,
    samples: u32,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ControllerReport {
    pub cycles: u64,
    pub state: Option<u8>,
    pub fault: Option<u8>,
    pub rejected_setpoints: u64,
    /// Samples not for the SYNC cycle just seen, and repeats of one already used.
    pub stale_samples: u64,
    /// Samples for a cycle already sampled, with other values: an impostor's or the real
    /// encoder's, not knowable which, so neither was used.
    pub conflicting_samples: u64,
    /// The drive's Fault statuses from before it read a clear of faults, not taken as new ones.
    pub stale_drive_faults: u64,
    pub bus: BusCounters,
    /// Cycles in which a law could not compute its command in time (the MPC's QP failed or
    /// ran out of its budget) and applied its bounded-time fallback; the drive still got a
    /// command in that cycle.
    pub law_fallbacks: u64,
    /// Wake-up, handler run and SYNC → drive command sent (`cycle`), measured in this node.
    pub timing: TimingReport,
}

impl AxisControllerNode {
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<ControllerReport, BusError> {
        let timing = self.timing;
        runtime::run(AxisController::new(self), bus, NoHardware, &timing, stop).await
    }
}

/// The axis controller's state and reactions: its loops, its setpoint, the supervision of its
/// encoder and driver.
pub struct AxisController {
    node: AxisControllerNode,
    state: AxisState,
    fault: Option<FaultCode>,
    mode: SetpointMode,
    setpoint: f64,
    /// The position setpoint moves (`PositionRamp`).
    ramp: Option<Ramp>,
    counts: CountUnwrapper,
    /// Angle and velocity from the samples (M/T where the encoder times its edges).
    tracker: EncoderTracker,
    position_deg: f64,
    velocity_deg_s: f64,
    /// The last sample used: its cycle, counts and edge age (a second one for the same cycle
    /// must agree).
    last_sample: Option<(u16, i32, u16)>,
    /// The last id seen flooding the bus, and the cycle and time it was seen.
    flood: Option<(u16, Option<u32>, Duration)>,
    /// A fault report that did not get onto the bus, to send again.
    unsent_fault: Option<Message>,
    since_sample: Option<u32>,
    since_status: Option<u32>,
    driver_state: DriveState,
    /// The SYNC cycle (as the drive's status numbers it) in which faults were last cleared: a
    /// Fault status of that cycle or before it is the drive's from before it read the clear (a
    /// drive SYNC has stepped past runs cycles behind), not a new fault.
    cleared_in: Option<u16>,
    /// Applied command low-passed over ~50 periods: what a velocity loop (or an MPC) takes
    /// over from. At low speed the velocity loop dithers between counts (±8 kHz at sidereal
    /// rate), so not a single period's command; a PID or state-feedback position loop starts
    /// its own part at zero instead (`take_over_position`).
    mean_u: f64,
    hb_encoder: Option<Duration>,
    hb_driver: Option<Duration>,
    last_cycle: Option<u32>,
    telemetry_countdown: u32,
    /// The mount's last status said parked.
    mount_parked: bool,
    /// Since when it waits to hear its peers (its first heartbeat, or the last clear).
    waiting_since: Option<Duration>,
    /// The backlash take-up's way and play still to cross (`friction_compensation`).
    take_up: TakeUp,
    r: ControllerReport,
}

impl AxisController {
    pub fn new(node: AxisControllerNode) -> Self {
        let tracker = EncoderTracker::new(360.0 / node.counts_per_rev, node.timing.period_s);
        Self {
            node,
            state: AxisState::Idle,
            fault: None,
            mode: SetpointMode::Stop,
            setpoint: 0.0,
            ramp: None,
            counts: CountUnwrapper::default(),
            tracker,
            position_deg: 0.0,
            velocity_deg_s: 0.0,
            last_sample: None,
            flood: None,
            unsent_fault: None,
            since_sample: None,
            since_status: None,
            driver_state: DriveState::Disabled,
            cleared_in: None,
            mean_u: 0.0,
            hb_encoder: None,
            hb_driver: None,
            last_cycle: None,
            telemetry_countdown: 0,
            mount_parked: false,
            waiting_since: None,
            take_up: TakeUp::default(),
            r: ControllerReport::default(),
        }
    }

    fn faulted(&self) -> bool {
        matches!(self.state, AxisState::Fault | AxisState::EStopped)
    }

    fn loop_for(&mut self, mode: SetpointMode) -> Option<&mut Controller> {
        match mode {
            SetpointMode::Velocity => Some(&mut self.node.velocity),
            SetpointMode::Position => Some(&mut self.node.position),
            SetpointMode::Stop => None,
        }
    }

    fn measured(&self, mode: SetpointMode) -> f64 {
        if mode == SetpointMode::Velocity {
            self.velocity_deg_s
        } else {
            self.position_deg
        }
    }

    fn drive(&self, hz: i32, seq: u16) -> Message {
        Message::DriveCommand {
            node: self.node.driver,
            hz,
            seq,
        }
    }

    /// Latch a fault (once: the latch holds it afterwards), command zero, say so.
    fn fault_now(&mut self, code: FaultCode, detail: u32, out: &mut Effects) {
        if code != FaultCode::EStop {
            self.state = AxisState::Fault;
            self.fault = Some(code);
        }
        self.mode = SetpointMode::Stop;
        self.mean_u = 0.0;
        let id = self.node.id;
        tracing::warn!(
            node = id,
            ?code,
            detail,
            "axis faulted: commanding zero until cleared"
        );
        out.send(Message::Fault {
            node: id,
            code,
            detail,
        });
        if let Some(c) = self.last_cycle {
            out.send(self.drive(0, c as u16));
        }
    }

    fn on_sync(&mut self, cycle: u32, out: &mut Effects) {
        if self.last_cycle.is_some_and(|c| !cycle_after(cycle, c)) {
            return;
        }
        self.last_cycle = Some(cycle);
        // Report a supervision fault once; the latch holds it afterwards.
        let faulted = self.faulted();
        let mut new_fault = None;
        for (counter, limit, code) in [
            (
                &mut self.since_sample,
                self.node.timing.encoder_timeout_periods,
                FaultCode::EncoderTimeout,
            ),
            (
                &mut self.since_status,
                self.node.timing.driver_timeout_periods,
                FaultCode::DriverLost,
            ),
        ] {
            if let Some(n) = counter {
                *n += 1;
                if *n > limit && new_fault.is_none() && !faulted {
                    new_fault = Some((code, *n - 1));
                }
            }
        }
        // A faulted axis without samples still holds its drive at zero.
        if faulted && self.since_sample.is_some_and(|n| n > 0) {
            out.send(self.drive(0, cycle as u16));
        }
        if let Some((code, detail)) = new_fault {
            let (code, detail) = self.starved_by_flood(cycle).unwrap_or((code, detail));
            self.fault_now(code, detail, out);
        }
    }

    /// A supervision timeout at `cycle` while an id floods the bus: the flood is the cause
    /// (on a real bus a babbler with a lower id wins every arbitration and starves the rest).
    fn starved_by_flood(&self, cycle: u32) -> Option<(FaultCode, u32)> {
        let (id, seen, _) = self.flood?;
        let t = &self.node.timing;
        let window = t.encoder_timeout_periods.max(t.driver_timeout_periods) + 1;
        seen.is_some_and(|c| cycle.wrapping_sub(c) <= window)
            .then_some((FaultCode::BusFlood, u32::from(id)))
    }

    /// The id seen flooding within `window` before `now`, if one was.
    fn flood_within(&self, now: Duration, window: Duration) -> Option<u16> {
        self.flood
            .filter(|&(_, _, at)| now.saturating_sub(at) <= window)
            .map(|(id, ..)| id)
    }

    /// The longest a drive takes to fault after it stops hearing commands: its wall-clock
    /// backstop, or its period watchdog, with the time its status takes to arrive.
    fn driver_silence(&self) -> Duration {
        let t = &self.node.timing;
        let periods = t.period() * (t.driver_timeout_periods + 2);
        Duration::from_millis(t.sync_loss_ms + t.heartbeat_period_ms).max(periods)
    }

    fn flood_seen(&mut self, now: NodeTime, id: u16, out: &mut Effects) {
        self.flood = Some((id, self.last_cycle, now.since_start));
        let node = (id >> 5) as u8;
        let peer = node == self.node.encoder || node == self.node.driver;
        if peer && !self.faulted() {
            // Our encoder or driver babbling: what it says cannot be relied on.
            self.fault_now(FaultCode::BusFlood, u32::from(id), out);
        }
    }

    fn on_sample(&mut self, counts: i32, seq: u16, edge_age_us: u16, out: &mut Effects) {
        // A second sample for the cycle last used, with other values: two encoders answered
        // that SYNC — even if this one comes a cycle late, after the next SYNC (an impostor
        // slower than the real encoder). Which is the impostor cannot be told from the frames
        // (CAN carries no sender), so neither value is used.
        if let Some((prev, c, e)) = self.last_sample
            && seq == prev
        {
            if (c, e) == (counts, edge_age_us) {
                self.r.stale_samples += 1;
            } else {
                self.r.conflicting_samples += 1;
                if !self.faulted() {
                    self.fault_now(FaultCode::Impostor, u32::from(self.node.encoder), out);
                }
            }
            return;
        }
        // A sample answers the SYNC just seen (it cannot overtake it on the bus): one for
        // another cycle sat in a queue, or is not our encoder's. Counted, never used.
        if self.last_cycle.is_some_and(|c| c as u16 != seq) {
            self.r.stale_samples += 1;
            return;
        }
        let steps = match self.last_sample {
            Some((prev, ..)) => u32::from(seq.wrapping_sub(prev)).max(1),
            None => 1,
        };
        self.last_sample = Some((seq, counts, edge_age_us));
        self.since_sample = Some(0);
        let total = self.counts.unwrap(counts);
        let est = self
            .tracker
            .update(total, steps, edge_age_from_wire(edge_age_us));
        self.velocity_deg_s = est.velocity_deg_s;
        self.position_deg = est.angle.angle_deg;
        self.node.velocity.set_encoder_angle(est.angle);
        let drive_ready = matches!(self.driver_state, DriveState::Ready | DriveState::Enabled);
        let u = if self.state == AxisState::Running && drive_ready {
            let (mode, sp) = (self.mode, self.setpoint);
            let ym = self.measured(mode);
            let u = match (mode, self.ramp) {
                (SetpointMode::Position, Some(ramp)) => {
                    let (r, rate) = self.follow(ramp);
                    let u_rate = rate * self.node.hz_per_deg_s;
                    let u = self.node.position.update_ramp(r, rate, u_rate, ym);
                    self.compensate_friction(u, rate)
                }
                (SetpointMode::Position, None) => {
                    let u = self.node.position.update(sp, ym);
                    self.compensate_friction(u, 0.0)
                }
                (SetpointMode::Velocity, _) => {
                    self.take_up.follow(sp);
                    self.node.velocity.update(sp, ym)
                }
                (SetpointMode::Stop, _) => 0.0,
            };
            // The loop not in control follows the axis under this command, so that it takes
            // over from the present state (an MPC's filter left behind at the last hand-over
            // would plan a GOTO's final approach against a load that is not there).
            let (yv, yp) = (self.velocity_deg_s, self.position_deg);
            match mode {
                SetpointMode::Velocity => self.node.position.track(u, yp, yp),
                SetpointMode::Position => self.node.velocity.track(u, yv, yv),
                SetpointMode::Stop => {}
            }
            u
        } else {
            // Not driving: keep every loop ready for a bumpless start from 0.
            let (yv, yp) = (self.velocity_deg_s, self.position_deg);
            self.node.velocity.track(0.0, yv, yv);
            self.node.position.track(0.0, yp, yp);
            0.0
        };
        self.mean_u += 0.02 * (u - self.mean_u);
        out.send(self.drive(drive_hz(u), seq));
        out.cycle_done();
        self.r.cycles += 1;
        if self.telemetry_countdown == 0 {
            self.telemetry_countdown = self.node.timing.telemetry_every;
            let clamp = |v: f64| v.clamp(-99_999.0, 99_999.0) as f32;
            let id = self.node.id;
            out.send(Message::AxisTelemetry {
                node: id,
                position_deg: clamp(self.position_deg),
                velocity_deg_s: clamp(self.velocity_deg_s),
            });
            out.send(Message::AxisStatus {
                node: id,
                mode: self.mode,
                state: self.state,
                faults: self.fault.map_or(0, |f| f.bit() as u16),
                setpoint: clamp(self.setpoint),
            });
        }
        self.telemetry_countdown -= 1;
    }

    /// SYNC, the encoder and the driver have each been heard since the start (or the clear).
    fn heard_everyone(&self) -> bool {
        self.last_cycle.is_some() && self.since_sample.is_some() && self.since_status.is_some()
    }

    /// Start-up in any order: until every peer has been heard the axis waits (pre-operational),
    /// for at most `startup_limit_ms`; then it faults naming the one that never answered.
    fn check_startup(&mut self, now: Duration, out: &mut Effects) {
        let since = *self.waiting_since.get_or_insert(now);
        let limit = Duration::from_millis(self.node.timing.startup_limit_ms);
        if self.heard_everyone() || now.saturating_sub(since) < limit {
            return;
        }
        let (code, peer, what) = if self.last_cycle.is_none() {
            (FaultCode::SyncLost, None, "SYNC")
        } else if self.since_sample.is_none() {
            (
                FaultCode::EncoderTimeout,
                Some(self.node.encoder),
                "encoder",
            )
        } else {
            (FaultCode::DriverLost, Some(self.node.driver), "driver")
        };
        let peer = peer.map_or(String::new(), |p| format!(" (node {p})"));
        tracing::error!(
            node = self.node.id,
            "the {what}{peer} never answered within {} s of the start: the axis faults",
            limit.as_secs()
        );
        self.fault_now(code, NEVER_HEARD, out);
    }

    /// The position law's command `u` with the friction compensation for a reference moving
    /// at `rate`: the dither and the backlash take-up (the drive's limit applies after, in
    /// `drive_hz`).
    fn compensate_friction(&mut self, u: f64, rate: f64) -> f64 {
        let n = &self.node;
        let take_up = self
            .take_up
            .command(&n.friction, rate, n.timing.period_s, n.hz_per_deg_s);
        u + n.friction.command(self.r.cycles, rate) + take_up
    }

    /// This sample's reference on `ramp` and the rate to feed forward, and one more sample
    /// on it. Past `RAMP_AHEAD_S` the reference stops where it got to; it never leaves the
    /// position limits.
    fn follow(&mut self, ramp: Ramp) -> (f64, f64) {
        let ahead = f64::from(ramp.samples) * self.node.timing.period_s;
        let (ahead, rate) = if ahead <= RAMP_AHEAD_S {
            (ahead, ramp.rate_deg_s)
        } else {
            (RAMP_AHEAD_S, 0.0)
        };
        let l = self.node.limits;
        let r = self.setpoint + ramp.rate_deg_s * ahead;
        let clamped = r.clamp(l.min_position_deg, l.max_position_deg);
        self.ramp = Some(Ramp {
            samples: ramp.samples.saturating_add(1),
            ..ramp
        });
        (clamped, if clamped == r { rate } else { 0.0 })
    }

    /// A setpoint, or with `rate` a moving position setpoint.
    fn on_setpoint(&mut self, mode: SetpointMode, value: f64, rate: Option<f64>) {
        let limits = self.node.limits;
        let refusal = if self.faulted() {
            Some(format!("axis is {:?}: clear faults first", self.state))
        } else if self.mount_parked && mode != SetpointMode::Stop {
            Some("the mount is parked: unpark it first (the mount has the axes)".to_string())
        } else {
            limits
                .check(mode, value)
                .and_then(|()| rate.map_or(Ok(()), |r| limits.check(SetpointMode::Velocity, r)))
                .err()
        };
        if let Some(why) = refusal {
            self.r.rejected_setpoints += 1;
            tracing::warn!(
                node = self.node.id,
                ?mode,
                value,
                ?rate,
                "setpoint refused: {why}"
            );
            return;
        }
        self.ramp = rate.map(|rate_deg_s| Ramp {
            rate_deg_s,
            samples: 0,
        });
        if mode == SetpointMode::Stop {
            self.state = AxisState::Idle;
            self.mode = SetpointMode::Stop;
            return;
        }
        if mode != self.mode || self.state != AxisState::Running {
            // Take over at the present state with zero error; the new setpoint then acts as a
            // step, as it would on a running loop.
            let (u, ym) = (self.mean_u, self.measured(mode));
            match (mode, self.loop_for(mode)) {
                (SetpointMode::Position, Some(c)) => c.take_over_position(u, ym, ym),
                (_, Some(c)) => c.take_over(u, ym, ym),
                (_, None) => {}
            }
        }
        self.mode = mode;
        self.setpoint = value;
        self.state = AxisState::Running;
    }

    fn on_mount_command(&mut self, command: MountCommandKind) {
        match command {
            MountCommandKind::Stop if self.state == AxisState::Running => {
                self.state = AxisState::Idle;
                self.mode = SetpointMode::Stop;
            }
            MountCommandKind::ClearFaults if self.faulted() => {
                self.state = AxisState::Idle;
                self.mode = SetpointMode::Stop;
                self.fault = None;
                // A flood before the clear explains no later timeout, and a report still
                // waiting for the bus is of a fault that is gone.
                self.flood = None;
                self.unsent_fault = None;
                // Re-arm supervision from scratch; a peer never heard gets a new start-up.
                self.since_sample = self.since_sample.map(|_| 0);
                self.since_status = self.since_status.map(|_| 0);
                self.waiting_since = None;
                self.cleared_in = self.last_cycle.map(|c| c as u16);
            }
            _ => {}
        }
    }
}

/// A start-up fault's detail: the peer was never heard (a timeout's detail is the silence).
pub const NEVER_HEARD: u32 = u32::MAX;

/// The drive command for a loop output: rounded, clamped to the drive, zero if not finite.
fn drive_hz(u: f64) -> i32 {
    let limit = f64::from(DRIVE_LIMIT_HZ);
    if u.is_finite() {
        u.round().clamp(-limit, limit) as i32
    } else {
        0
    }
}

impl NodeCore for AxisController {
    type Report = ControllerReport;
    const ROLE: NodeRole = NodeRole::AxisController;

    fn id(&self) -> u8 {
        self.node.id
    }

    fn on_message(&mut self, now: NodeTime, msg: Message, out: &mut Effects) {
        let (id, encoder, driver) = (self.node.id, self.node.encoder, self.node.driver);
        match msg {
            Message::Sync { cycle } => self.on_sync(cycle, out),
            Message::EncoderSample {
                node,
                counts,
                seq,
                edge_age_us,
            } if node == encoder => self.on_sample(counts, seq, edge_age_us, out),
            Message::DriveStatus {
                node,
                state,
                faults,
                seq,
                ..
            } if node == driver => {
                self.since_status = Some(0);
                self.driver_state = state;
                let before_the_clear = self
                    .cleared_in
                    .is_some_and(|c| (seq.wrapping_sub(c) as i16) <= 0);
                if before_the_clear {
                    self.r.stale_drive_faults += u64::from(state == DriveState::Fault);
                } else {
                    self.cleared_in = None;
                }
                if state == DriveState::Fault
                    && self.state == AxisState::Running
                    && !before_the_clear
                {
                    // A drive whose watchdog tripped in a flood was starved of commands.
                    let (code, detail) = self
                        .flood_within(now.since_start, self.driver_silence())
                        .map_or((FaultCode::DriverLost, u32::from(faults)), |id| {
                            (FaultCode::BusFlood, u32::from(id))
                        });
                    self.fault_now(code, detail, out);
                }
            }
            Message::Heartbeat { node, .. } if node == encoder => {
                self.hb_encoder = Some(now.since_start)
            }
            Message::Heartbeat { node, .. } if node == driver => {
                self.hb_driver = Some(now.since_start)
            }
            Message::Setpoint {
                node, mode, value, ..
            } if node == id => self.on_setpoint(mode, f64::from(value), None),
            Message::PositionRamp {
                node,
                position_deg,
                rate_deg_s,
            } if node == id => self.on_setpoint(
                SetpointMode::Position,
                f64::from(position_deg),
                Some(f64::from(rate_deg_s)),
            ),
            Message::EStop { source } if self.state != AxisState::EStopped => {
                self.state = AxisState::EStopped;
                self.fault = Some(FaultCode::EStop);
                self.fault_now(FaultCode::EStop, u32::from(source), out);
            }
            Message::MountCommand { command, axes } if axes.contains(self.node.axis) => {
                self.on_mount_command(command)
            }
            Message::TelescopeStatus { state, .. } => {
                self.mount_parked = state == TelescopeState::Parked;
            }
            _ => {}
        }
    }

    fn on_send_failed(&mut self, msg: &Message) {
        if matches!(msg, Message::Fault { .. }) {
            self.unsent_fault = Some(*msg);
        }
    }

    fn on_bus_flood(&mut self, now: NodeTime, id: u16, out: &mut Effects) {
        self.flood_seen(now, id, out);
    }

    fn on_heartbeat(&mut self, now: NodeTime, out: &mut Effects) {
        // A fault report the bus refused (a saturated bus) goes again until it gets out.
        if let Some(m) = self.unsent_fault.take() {
            out.send(m);
        }
        let t = &self.node.timing;
        if t.wall_clock && t.heartbeat_timeout_ms > 0 && !self.faulted() {
            let timeout = Duration::from_millis(t.heartbeat_timeout_ms);
            let silent = [
                (self.hb_encoder, FaultCode::EncoderTimeout),
                (self.hb_driver, FaultCode::DriverLost),
            ]
            .into_iter()
            .find_map(|(seen, code)| {
                let quiet = now.since_start.saturating_sub(seen?);
                (quiet > timeout).then_some((code, quiet))
            });
            if let Some((code, quiet)) = silent {
                let ms = quiet.as_millis().min(u32::MAX.into()) as u32;
                // A flood within the silence (even one that drowned SYNC) is its cause.
                match self.flood_within(now.since_start, quiet) {
                    Some(id) => self.fault_now(FaultCode::BusFlood, u32::from(id), out),
                    None => self.fault_now(code, ms, out),
                }
            }
        }
        if self.node.timing.wall_clock && !self.faulted() {
            self.check_startup(now.since_start, out);
        }
        match self.fault {
            Some(f) => out.heartbeat(NodeState::Fault, f.bit()),
            // CANopen's pre-operational: alive, waiting to hear its peers.
            None if !self.heard_everyone() => out.heartbeat(NodeState::PreOperational, 0),
            None => out.heartbeat(NodeState::Operational, 0),
        }
    }

    fn report(&self, stats: &RuntimeStats) -> ControllerReport {
        ControllerReport {
            state: Some(self.state as u8),
            fault: self.fault.map(|f| f as u8),
            bus: stats.bus,
            law_fallbacks: self.node.velocity.fallbacks() + self.node.position.fallbacks(),
            timing: stats.timing,
            ..self.r
        }
    }
}

#[cfg(test)]
mod tests;
