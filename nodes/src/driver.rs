//! Driver node: the only node that moves a motor, so the one that must stop it.
//!
//! State machine (CiA 402 in spirit): `Disabled` → enable → `Ready` (power stage on, 0 Hz) →
//! first valid command → `Enabled`. Any fault — command watchdog, e-stop, hardware error —
//! zeroes the output, drops the enable line and latches `Fault`; only a clear leaves it, and
//! only to `Disabled`, so motion always needs a fresh explicit enable.
//!
//! The watchdog is fed by valid `DriveCommand` frames for the current SYNC cycle and by
//! nothing else (not heartbeats, polls or status traffic): a monitor that keeps talking to the
//! drive cannot keep a motor alive. Commands for another cycle — for example frames that sat
//! in a transmit queue while the bus was down and arrive in a burst when it comes back — are
//! counted as stale and never applied.

use std::time::Duration;

use torus_protocol::Message;
use torus_protocol::can::{DriveState, FaultCode, MountCommandKind, NodeRole, NodeState};

use crate::bus::{BusError, CanBus};
use crate::hardware::DriveHardware;
use crate::node::{BusCounters, Heartbeat, Port, Timing, cycle_after};

pub struct DriverNode<H> {
    pub id: u8,
    /// 0 = ascension, 1 = declination (bit in mount-command masks).
    pub axis: u8,
    pub hw: H,
    pub timing: Timing,
    /// Output clamp (Hz), at most the drive's 350 kHz.
    pub limit_hz: i32,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct DriverReport {
    pub state: Option<u8>,
    pub fault: Option<u8>,
    pub applied_commands: u64,
    pub stale_commands: u64,
    /// Stale commands that arrived while Enabled. In lock-step (stepped SYNC) this stays 0;
    /// stale commands just after an enable are expected (SYNC ran ahead while disabled).
    pub stale_while_enabled: u64,
    pub ignored_commands: u64,
    pub clamped_commands: u64,
    pub stale_syncs: u64,
    pub last_applied_hz: i32,
    pub bus: BusCounters,
}

struct Drive<H> {
    hw: H,
    state: DriveState,
    fault: Option<FaultCode>,
    applied_hz: i32,
    cycle: Option<u32>,
    /// SYNCs seen since the last valid command (while Ready/Enabled).
    missed: u32,
    last_command: tokio::time::Instant,
    status_sent_for: Option<u32>,
}

impl<H: DriveHardware> Drive<H> {
    async fn output(&mut self, hz: i32) {
        let cycle = self.cycle.unwrap_or(0);
        if let Err(e) = self.hw.write(cycle, f64::from(hz)).await {
            tracing::error!("drive write failed: {e}");
            self.fault_now(FaultCode::Hardware).await;
            return;
        }
        self.applied_hz = hz;
    }

    /// Zero, disable, latch. Returns true if this is a new fault.
    async fn fault_now(&mut self, code: FaultCode) -> bool {
        let new = self.state != DriveState::Fault;
        self.state = DriveState::Fault;
        self.fault.get_or_insert(code);
        self.applied_hz = 0;
        let cycle = self.cycle.unwrap_or(0);
        // Best effort: even if these fail the enable line is what stops the motor.
        let _ = self.hw.write(cycle, 0.0).await;
        let _ = self.hw.set_enabled(false).await;
        new
    }
}

impl<H: DriveHardware> DriverNode<H> {
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<DriverReport, BusError> {
        tokio::pin!(stop);
        let mut port = Port::new(bus, self.id);
        let mut hb = Heartbeat::new(NodeRole::Driver);
        let mut beat = tokio::time::interval(self.timing.heartbeat_period());
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        // Wall-clock backstop (SYNC loss): `sync_loss_ms`, and never less than the period
        // watchdog plus half a period of slack.
        let periods = Duration::from_secs_f64(
            self.timing.period_s * (f64::from(self.timing.watchdog_periods) + 0.5),
        );
        let wall_timeout = periods.max(Duration::from_millis(self.timing.sync_loss_ms));
        let mut watchdog = tokio::time::interval(self.timing.period());
        watchdog.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut d = Drive {
            hw: self.hw,
            state: DriveState::Disabled,
            fault: None,
            applied_hz: 0,
            cycle: None,
            missed: 0,
            last_command: tokio::time::Instant::now(),
            status_sent_for: None,
        };
        // Power-up: enable line low, output zero.
        let _ = d.hw.set_enabled(false).await;
        let mut r = DriverReport::default();
        let id = self.id;
        let limit = self.limit_hz.clamp(0, torus_protocol::can::DRIVE_LIMIT_HZ);
        loop {
            r.bus = port.counters;
            r.state = Some(d.state as u8);
            r.fault = d.fault.map(|f| f as u8);
            r.last_applied_hz = d.applied_hz;
            let mut new_fault = None;
            tokio::select! {
                _ = &mut stop => {
                    let _ = d.fault_now(FaultCode::Hardware).await; // process exit: stop the motor
                    return Ok(r);
                }
                m = port.recv() => {
                    let Some(m) = m? else { continue };
                    match m {
                        Message::Sync { cycle } => {
                            if d.cycle.is_some_and(|c| !cycle_after(cycle, c)) {
                                r.stale_syncs += 1;
                                continue;
                            }
                            d.cycle = Some(cycle);
                            if matches!(d.state, DriveState::Ready | DriveState::Enabled) {
                                d.missed += 1;
                                if d.missed > self.timing.watchdog_periods && d.fault_now(FaultCode::CommandTimeout).await {
                                    new_fault = Some((FaultCode::CommandTimeout, d.missed - 1));
                                }
                            }
                            // Nothing to wait for in these states: report the cycle now.
                            if matches!(d.state, DriveState::Disabled | DriveState::Fault) {
                                d.status_sent_for = Some(cycle);
                                port.send(Message::DriveStatus { node: id, state: d.state, faults: d.fault.map_or(0, |f| f as u8), seq: cycle as u16, applied_hz: 0 }).await;
                            }
                        }
                        Message::DriveCommand { node, hz, seq } if node == id => {
                            match (d.state, d.cycle) {
                                (DriveState::Ready | DriveState::Enabled, Some(c)) if seq == c as u16 => {
                                    let clamped = hz.clamp(-limit, limit);
                                    if clamped != hz {
                                        r.clamped_commands += 1;
                                    }
                                    d.output(clamped).await;
                                    if d.state == DriveState::Fault {
                                        new_fault = Some((FaultCode::Hardware, 0));
                                    } else {
                                        d.state = DriveState::Enabled;
                                        d.missed = 0;
                                        d.last_command = tokio::time::Instant::now();
                                        r.applied_commands += 1;
                                        d.status_sent_for = Some(c);
                                        port.send(Message::DriveStatus { node: id, state: d.state, faults: 0, seq, applied_hz: d.applied_hz }).await;
                                    }
                                }
                                (state @ (DriveState::Ready | DriveState::Enabled), _) => {
                                    r.stale_commands += 1;
                                    if state == DriveState::Enabled {
                                        r.stale_while_enabled += 1;
                                    }
                                    tracing::debug!(node = id, seq, cycle = ?d.cycle, "stale drive command not applied");
                                }
                                _ => r.ignored_commands += 1,
                            }
                        }
                        Message::MountCommand { command, axes } if axes.contains(self.axis) => match command {
                            MountCommandKind::Enable if d.state == DriveState::Disabled => {
                                match d.hw.set_enabled(true).await {
                                    Ok(()) => {
                                        d.state = DriveState::Ready;
                                        d.missed = 0;
                                        d.last_command = tokio::time::Instant::now();
                                        d.output(0).await;
                                    }
                                    Err(e) => {
                                        tracing::error!(node = id, "enable failed: {e}");
                                        if d.fault_now(FaultCode::Hardware).await {
                                            new_fault = Some((FaultCode::Hardware, 0));
                                        }
                                    }
                                }
                            }
                            MountCommandKind::Disable if d.state != DriveState::Fault => {
                                d.output(0).await;
                                let _ = d.hw.set_enabled(false).await;
                                d.state = DriveState::Disabled;
                            }
                            MountCommandKind::ClearFaults if d.state == DriveState::Fault => {
                                d.state = DriveState::Disabled;
                                d.fault = None;
                            }
                            _ => {}
                        },
                        Message::EStop { .. } => {
                            let first = d.fault_now(FaultCode::EStop).await;
                            new_fault = first.then_some((FaultCode::EStop, 0));
                        }
                        _ => {}
                    }
                }
                _ = watchdog.tick(), if self.timing.wall_clock => {
                    if matches!(d.state, DriveState::Ready | DriveState::Enabled) {
                        let silent = d.last_command.elapsed();
                        if silent > wall_timeout && d.fault_now(FaultCode::CommandTimeout).await {
                            new_fault = Some((FaultCode::CommandTimeout, silent.as_millis().min(u32::MAX.into()) as u32));
                        }
                    }
                }
                _ = beat.tick() => {
                    let state = match d.state {
                        DriveState::Disabled => NodeState::PreOperational,
                        DriveState::Ready | DriveState::Enabled => NodeState::Operational,
                        DriveState::Fault => NodeState::Fault,
                    };
                    let m = hb.message(id, state, d.fault.map_or(0, |f| f.bit()));
                    port.send(m).await;
                }
            }
            if let Some((code, detail)) = new_fault {
                tracing::warn!(
                    node = id,
                    ?code,
                    detail,
                    "drive faulted: output zero, enable low, latched"
                );
                port.send(Message::Fault {
                    node: id,
                    code,
                    detail,
                })
                .await;
                if let Some(c) = d.cycle {
                    port.send(Message::DriveStatus {
                        node: id,
                        state: d.state,
                        faults: code as u8,
                        seq: c as u16,
                        applied_hz: 0,
                    })
                    .await;
                }
            }
        }
    }
}
