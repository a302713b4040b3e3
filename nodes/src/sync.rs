//! SYNC producer: the cycle tick of the whole bus.
//!
//! * Real time: one SYNC every period from a monotonic timer (the mount; `torus sim`).
//! * Stepped: the next SYNC as soon as every listed driver has reported its status for the
//!   current cycle (or `wait` has passed). Cycles then follow each other as fast as the
//!   nodes compute, and since every node's notion of time is the cycle number, a stepped run
//!   gives the same trajectory as a real-time one. Only for simulated hardware.

use std::time::Duration;

use torus_protocol::Message;
use torus_protocol::can::{NodeRole, NodeState};

use crate::bus::{BusError, CanBus};
use crate::node::{BusCounters, Heartbeat, Port, Timing};

#[derive(Debug, Clone, PartialEq)]
pub enum SyncMode {
    RealTime,
    /// Next SYNC once every listed driver has reported the cycle. While a driver is alive and
    /// somebody is commanding it (a frame from it and a `DriveCommand` to it within
    /// `liveness`), it is waited for, up to `max_wait`: a slow machine never breaks the
    /// lock-step. When its commander or the driver goes silent — a killed controller, a silent
    /// encoder — it is no longer waited for after `liveness`, so supervision keeps counting.
    ///
    /// Encoders are waited for too (their sample for the cycle), while they are heard: with the
    /// drives disabled nothing else would pace SYNC, and encoders left behind would look silent
    /// to their controllers.
    Stepped {
        drivers: Vec<u8>,
        encoders: Vec<u8>,
        liveness: Duration,
        max_wait: Duration,
    },
}

pub struct SyncNode {
    pub id: u8,
    pub timing: Timing,
    pub mode: SyncMode,
    /// Stop after this many cycles (scripted runs); `None` runs until stopped.
    pub max_cycles: Option<u32>,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct SyncReport {
    pub cycles: u32,
    /// Stepped mode: drivers stepped past without their report (silent or uncommanded), plus
    /// cycles that hit `max_wait`.
    pub timeouts: u32,
    /// Real time: the latest a SYNC went out after its scheduled instant (µs).
    pub max_late_us: u64,
    pub bus: BusCounters,
}

impl SyncNode {
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<SyncReport, BusError> {
        tokio::pin!(stop);
        let mut port = Port::new(bus, self.id);
        let mut hb = Heartbeat::new(NodeRole::SyncProducer);
        let mut r = SyncReport::default();
        let mut tick = tokio::time::interval(self.timing.period());
        // Keep the phase: a late tick is sent late, the next one on schedule, and a whole
        // missed period is skipped rather than sent as a burst of catch-up SYNCs. (`Delay`
        // would shift every later tick by each lateness: 1 ms timer granularity alone then
        // stretches the 10 ms cycle to ~11.9 ms.)
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut beat = tokio::time::interval(self.timing.heartbeat_period());
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut cycle: u32 = 0;
        // Stepped mode: when each node was last heard, and each driver last commanded.
        let mut heard: std::collections::HashMap<u8, tokio::time::Instant> = Default::default();
        let mut commanded: std::collections::HashMap<u8, tokio::time::Instant> = Default::default();
        loop {
            r.bus = port.counters;
            r.cycles = cycle;
            if self.max_cycles.is_some_and(|m| cycle >= m) {
                return Ok(r);
            }
            match &self.mode {
                SyncMode::RealTime => {
                    tokio::select! {
                        _ = &mut stop => return Ok(r),
                        scheduled = tick.tick() => {
                            let late = scheduled.elapsed().as_micros().min(u128::from(u64::MAX)) as u64;
                            r.max_late_us = r.max_late_us.max(late);
                            cycle = cycle.wrapping_add(1);
                            port.send(Message::Sync { cycle }).await;
                        }
                        _ = beat.tick() => {
                            let m = hb.message(self.id, NodeState::Operational, 0);
                            port.send(m).await;
                        }
                    }
                }
                SyncMode::Stepped {
                    drivers,
                    encoders,
                    liveness,
                    max_wait,
                } => {
                    cycle = cycle.wrapping_add(1);
                    // A SYNC that could not be sent (link down) is retried at every check.
                    let errors = port.counters.send_errors;
                    port.send(Message::Sync { cycle }).await;
                    let mut sync_sent = port.counters.send_errors == errors;
                    let mut pending: Vec<u8> = drivers.clone();
                    let mut sampling: Vec<u8> = encoders.clone();
                    let deadline = tokio::time::Instant::now() + *max_wait;
                    // First check one period from now (an interval's first tick is immediate).
                    let every = *liveness / 4;
                    let mut check =
                        tokio::time::interval_at(tokio::time::Instant::now() + every, every);
                    while !pending.is_empty() || !sampling.is_empty() {
                        tokio::select! {
                            _ = &mut stop => return Ok(r),
                            _ = tokio::time::sleep_until(deadline) => { r.timeouts += 1; break; }
                            _ = check.tick() => {
                                if !sync_sent {
                                    let errors = port.counters.send_errors;
                                    port.send(Message::Sync { cycle }).await;
                                    sync_sent = port.counters.send_errors == errors;
                                }
                                let now = tokio::time::Instant::now();
                                let live = |t: Option<&tokio::time::Instant>| t.is_some_and(|t| now.duration_since(*t) < *liveness);
                                let before = pending.len() + sampling.len();
                                pending.retain(|d| live(heard.get(d)) && live(commanded.get(d)));
                                sampling.retain(|e| live(heard.get(e)));
                                r.timeouts += (before - pending.len() - sampling.len()) as u32;
                            }
                            m = port.recv() => {
                                let Some(m) = m? else { continue };
                                let now = tokio::time::Instant::now();
                                // Liveness is answering SYNC (a status, a sample), not merely
                                // heartbeating: a faulted encoder or a lost SYNC must not be
                                // waited for until max_wait on every cycle.
                                match m {
                                    Message::DriveCommand { node, .. } => { commanded.insert(node, now); }
                                    Message::DriveStatus { node, seq, .. } => {
                                        heard.insert(node, now);
                                        if seq == cycle as u16 {
                                            pending.retain(|d| *d != node);
                                        }
                                    }
                                    Message::EncoderSample { node, seq, .. } => {
                                        heard.insert(node, now);
                                        if seq == cycle as u16 {
                                            sampling.retain(|e| *e != node);
                                        }
                                    }
                                    _ => {}
                                }
                            }
                        }
                    }
                    if cycle.is_multiple_of(10) {
                        let m = hb.message(self.id, NodeState::Operational, 0);
                        port.send(m).await;
                    }
                }
            }
        }
    }
}
