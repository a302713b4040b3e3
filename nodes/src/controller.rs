//! Axis-controller node: one per axis. Runs the velocity or position loop once per cycle, on
//! the encoder sample of that cycle, and supervises its encoder and driver.
//!
//! * A silent encoder (no sample for `encoder_timeout_periods` SYNCs) or driver (no status for
//!   `driver_timeout_periods`, or a driver fault) faults the axis: it then commands zero every
//!   cycle until the fault is cleared. Supervision arms once each peer has been heard.
//! * E-stop latches `EStopped` until a clear; setpoints are refused meanwhile (and logged).
//! * Setpoints are validated against the configured limits before they are used.
//! * Changing mode or starting from idle is bumpless: the new loop takes over from the command
//!   being applied.

use serde::Deserialize;
use torus_control::controller::{Controller, LoopController};
use torus_control::encoder::EncoderTracker;
use torus_protocol::Message;
use torus_protocol::can::{
    AxisState, DriveState, FaultCode, MountCommandKind, NodeRole, NodeState, SetpointMode,
    edge_age_from_wire,
};

use crate::bus::{BusError, CanBus};
use crate::node::{
    BusCounters, Heartbeat, LatencyHistogram, LatencySummary, Port, Timing, cycle_after,
};

/// What setpoints an axis accepts (`[limits.<axis>]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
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
    pub timing: Timing,
    pub counts_per_rev: f64,
    pub limits: AxisLimits,
    pub velocity: Controller,
    pub position: Controller,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct ControllerReport {
    pub cycles: u64,
    pub state: Option<u8>,
    pub fault: Option<u8>,
    pub rejected_setpoints: u64,
    pub stale_samples: u64,
    /// Encoder frame received → drive command sent, measured inside this node (wall clock).
    pub cycle_latency: LatencySummary,
    pub bus: BusCounters,
}

struct Axis {
    state: AxisState,
    fault: Option<FaultCode>,
    mode: SetpointMode,
    setpoint: f64,
    counts: Option<(i32, i64)>,
    /// Angle and velocity from the samples (M/T where the encoder times its edges).
    tracker: EncoderTracker,
    position_deg: f64,
    velocity_deg_s: f64,
    last_seq: Option<u16>,
    since_sample: Option<u32>,
    since_status: Option<u32>,
    driver_state: DriveState,
    last_u: f64,
    /// Applied command low-passed over ~50 periods: what a takeover starts from. At low speed
    /// the velocity loop dithers between counts (±8 kHz at sidereal rate); starting a slow
    /// position loop's integral from one dither peak would push the axis off for minutes.
    mean_u: f64,
    hb_encoder: Option<tokio::time::Instant>,
    hb_driver: Option<tokio::time::Instant>,
}

impl AxisControllerNode {
    fn loop_for(&mut self, mode: SetpointMode) -> Option<&mut Controller> {
        match mode {
            SetpointMode::Velocity => Some(&mut self.velocity),
            SetpointMode::Position => Some(&mut self.position),
            SetpointMode::Stop => None,
        }
    }

    pub async fn run<B: CanBus>(
        mut self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<ControllerReport, BusError> {
        tokio::pin!(stop);
        let mut port = Port::new(bus, self.id);
        let mut hb = Heartbeat::new(NodeRole::AxisController);
        let mut beat = tokio::time::interval(self.timing.heartbeat_period());
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let hb_timeout = std::time::Duration::from_millis(self.timing.heartbeat_timeout_ms);
        let deg_per_count = 360.0 / self.counts_per_rev;
        let ts = self.timing.period_s;
        let id = self.id;
        let mut a = Axis {
            state: AxisState::Idle,
            fault: None,
            mode: SetpointMode::Stop,
            setpoint: 0.0,
            counts: None,
            tracker: EncoderTracker::new(deg_per_count, ts),
            position_deg: 0.0,
            velocity_deg_s: 0.0,
            last_seq: None,
            since_sample: None,
            since_status: None,
            driver_state: DriveState::Disabled,
            last_u: 0.0,
            mean_u: 0.0,
            hb_encoder: None,
            hb_driver: None,
        };
        let mut r = ControllerReport::default();
        let mut last_cycle: Option<u32> = None;
        let mut telemetry_countdown = 0u32;
        let mut latency = LatencyHistogram::default();
        loop {
            r.bus = port.counters;
            r.cycle_latency = latency.summary();
            r.state = Some(a.state as u8);
            r.fault = a.fault.map(|f| f as u8);
            let mut new_fault: Option<(FaultCode, u32)> = None;
            tokio::select! {
                _ = &mut stop => return Ok(r),
                m = port.recv() => {
                    let Some(m) = m? else { continue };
                    match m {
                        Message::Sync { cycle } => {
                            if last_cycle.is_some_and(|c| !cycle_after(cycle, c)) {
                                continue;
                            }
                            last_cycle = Some(cycle);
                            // Report a supervision fault once; the latch holds it afterwards.
                            let faulted = matches!(a.state, AxisState::Fault | AxisState::EStopped);
                            for (counter, limit, code) in [
                                (&mut a.since_sample, self.timing.encoder_timeout_periods, FaultCode::EncoderTimeout),
                                (&mut a.since_status, self.timing.driver_timeout_periods, FaultCode::DriverLost),
                            ] {
                                if let Some(n) = counter {
                                    *n += 1;
                                    if *n > limit && new_fault.is_none() && !faulted {
                                        new_fault = Some((code, *n - 1));
                                    }
                                }
                            }
                            // A faulted axis without samples still holds its drive at zero.
                            if matches!(a.state, AxisState::Fault | AxisState::EStopped) && a.since_sample.is_some_and(|n| n > 0) {
                                port.send(Message::DriveCommand { node: self.driver, hz: 0, seq: cycle as u16 }).await;
                            }
                        }
                        Message::EncoderSample { node, counts, seq, edge_age_us } if node == self.encoder => {
                            let received = std::time::Instant::now();
                            let steps = match a.last_seq {
                                Some(prev) if seq == prev => { r.stale_samples += 1; continue; }
                                Some(prev) => u32::from(seq.wrapping_sub(prev)).max(1),
                                None => 1,
                            };
                            a.last_seq = Some(seq);
                            a.since_sample = Some(0);
                            let total = match a.counts {
                                Some((raw, total)) => total + i64::from(counts.wrapping_sub(raw)),
                                None => i64::from(counts),
                            };
                            a.counts = Some((counts, total));
                            let age = edge_age_from_wire(edge_age_us);
                            let est = a.tracker.update(total, steps, age);
                            a.velocity_deg_s = est.velocity_deg_s;
                            a.position_deg = est.angle.angle_deg;
                            self.velocity.set_encoder_angle(est.angle);
                            let y = |mode: SetpointMode, a: &Axis| if mode == SetpointMode::Velocity { a.velocity_deg_s } else { a.position_deg };
                            let drive_ready = matches!(a.driver_state, DriveState::Ready | DriveState::Enabled);
                            let u = if a.state == AxisState::Running && drive_ready {
                                let (mode, sp) = (a.mode, a.setpoint);
                                let ym = y(mode, &a);
                                self.loop_for(mode).map_or(0.0, |c| c.update(sp, ym))
                            } else {
                                // Not driving: keep every loop ready for a bumpless start from 0.
                                let (yv, yp) = (a.velocity_deg_s, a.position_deg);
                                self.velocity.track(0.0, yv, yv);
                                self.position.track(0.0, yp, yp);
                                0.0
                            };
                            a.last_u = u;
                            a.mean_u += 0.02 * (u - a.mean_u);
                            let hz = if u.is_finite() { u.round().clamp(-350_000.0, 350_000.0) as i32 } else { 0 };
                            port.send(Message::DriveCommand { node: self.driver, hz, seq }).await;
                            latency.record(received.elapsed());
                            r.cycles += 1;
                            if telemetry_countdown == 0 {
                                telemetry_countdown = self.timing.telemetry_every;
                                let clamp = |v: f64| v.clamp(-99_999.0, 99_999.0) as f32;
                                port.send(Message::AxisTelemetry { node: id, position_deg: clamp(a.position_deg), velocity_deg_s: clamp(a.velocity_deg_s) }).await;
                                port.send(Message::AxisStatus { node: id, mode: a.mode, state: a.state, faults: a.fault.map_or(0, |f| f.bit() as u16), setpoint: clamp(a.setpoint) }).await;
                            }
                            telemetry_countdown -= 1;
                        }
                        Message::DriveStatus { node, state, faults, .. } if node == self.driver => {
                            a.since_status = Some(0);
                            a.driver_state = state;
                            if state == DriveState::Fault && a.state == AxisState::Running {
                                new_fault = Some((FaultCode::DriverLost, u32::from(faults)));
                            }
                        }
                        Message::Heartbeat { node, .. } if node == self.encoder => a.hb_encoder = Some(tokio::time::Instant::now()),
                        Message::Heartbeat { node, .. } if node == self.driver => a.hb_driver = Some(tokio::time::Instant::now()),
                        Message::Setpoint { node, mode, value, .. } if node == id => {
                            let value = f64::from(value);
                            let refusal = match a.state {
                                AxisState::Fault | AxisState::EStopped => Some(format!("axis is {:?}: clear faults first", a.state)),
                                _ => self.limits.check(mode, value).err(),
                            };
                            if let Some(why) = refusal {
                                r.rejected_setpoints += 1;
                                tracing::warn!(node = id, ?mode, value, "setpoint refused: {why}");
                                continue;
                            }
                            if mode == SetpointMode::Stop {
                                a.state = AxisState::Idle;
                                a.mode = SetpointMode::Stop;
                                continue;
                            }
                            if mode != a.mode || a.state != AxisState::Running {
                                // Take over at the present state with zero error; the new
                                // setpoint then acts as a step, as it would on a running loop.
                                let (u, ym) = (a.mean_u, if mode == SetpointMode::Velocity { a.velocity_deg_s } else { a.position_deg });
                                if let Some(c) = self.loop_for(mode) {
                                    c.track(u, ym, ym);
                                }
                            }
                            a.mode = mode;
                            a.setpoint = value;
                            a.state = AxisState::Running;
                        }
                        Message::EStop { source } if a.state != AxisState::EStopped => {
                            a.state = AxisState::EStopped;
                            a.fault = Some(FaultCode::EStop);
                            new_fault = Some((FaultCode::EStop, u32::from(source)));
                        }
                        Message::MountCommand { command, axes } if axes.contains(self.axis) => match command {
                            MountCommandKind::Stop if a.state == AxisState::Running => {
                                a.state = AxisState::Idle;
                                a.mode = SetpointMode::Stop;
                            }
                            MountCommandKind::ClearFaults if matches!(a.state, AxisState::Fault | AxisState::EStopped) => {
                                a.state = AxisState::Idle;
                                a.mode = SetpointMode::Stop;
                                a.fault = None;
                                // Re-arm supervision from scratch.
                                a.since_sample = a.since_sample.map(|_| 0);
                                a.since_status = a.since_status.map(|_| 0);
                            }
                            _ => {}
                        },
                        _ => {}
                    }
                }
                _ = beat.tick() => {
                    if self.timing.wall_clock && self.timing.heartbeat_timeout_ms > 0 && !matches!(a.state, AxisState::Fault | AxisState::EStopped) {
                        let now = tokio::time::Instant::now();
                        for (seen, code) in [(a.hb_encoder, FaultCode::EncoderTimeout), (a.hb_driver, FaultCode::DriverLost)] {
                            if let Some(t) = seen
                                && now.duration_since(t) > hb_timeout && new_fault.is_none() {
                                new_fault = Some((code, now.duration_since(t).as_millis().min(u32::MAX.into()) as u32));
                            }
                        }
                    }
                    let (state, errors) = match a.fault {
                        Some(f) => (NodeState::Fault, f.bit()),
                        None => (NodeState::Operational, 0),
                    };
                    let m = hb.message(id, state, errors);
                    port.send(m).await;
                }
            }
            if let Some((code, detail)) = new_fault {
                if code != FaultCode::EStop {
                    a.state = AxisState::Fault;
                    a.fault = Some(code);
                }
                a.mode = SetpointMode::Stop;
                a.last_u = 0.0;
                a.mean_u = 0.0;
                tracing::warn!(
                    node = id,
                    ?code,
                    detail,
                    "axis faulted: commanding zero until cleared"
                );
                port.send(Message::Fault {
                    node: id,
                    code,
                    detail,
                })
                .await;
                if let Some(c) = last_cycle {
                    port.send(Message::DriveCommand {
                        node: self.driver,
                        hz: 0,
                        seq: c as u16,
                    })
                    .await;
                }
            }
        }
    }
}
