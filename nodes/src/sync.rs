//! SYNC producer: the cycle tick of the whole bus.
//!
//! * Real time: one SYNC every period from a monotonic timer (the mount; `torus sim`).
//! * Stepped: the next SYNC as soon as every listed driver has reported its status for the
//!   current cycle (or `wait` has passed). Cycles then follow each other as fast as the
//!   nodes compute, and since every node's notion of time is the cycle number, a stepped run
//!   gives the same trajectory as a real-time one. Only for simulated hardware.

use std::collections::HashMap;
use std::time::Duration;

use torus_protocol::Message;
use torus_protocol::can::{NodeRole, NodeState};

use crate::bus::{BusError, CanBus};
use crate::node::{BusCounters, Timing};
use crate::runtime::{self, Effects, NoHardware, NodeCore, NodeTime, RuntimeStats};
use crate::timing::TimingReport;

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
    ///
    /// `pace`: never faster than one SYNC per `pace`, on its grid (a late cycle sends the
    /// next SYNC at once, then the grid again, skipping the ticks it missed): the simulator in
    /// real time, where a slow host slows the simulated world rather than faulting it.
    Stepped {
        drivers: Vec<u8>,
        encoders: Vec<u8>,
        liveness: Duration,
        max_wait: Duration,
        pace: Option<Duration>,
    },
}

/// Stepped SYNC: a drive that is alive and commanded is waited for up to `STEP_MAX_WAIT`; one
/// whose commander (or itself) has been silent for `STEP_LIVENESS` is stepped past. Generous,
/// so that a loaded machine or a VM under TCG never breaks the lock-step (3 s was exceeded once
/// in 6 000 cycles with eight node processes under TCG).
const STEP_LIVENESS: Duration = Duration::from_secs(10);
const STEP_MAX_WAIT: Duration = Duration::from_secs(60);

impl SyncMode {
    /// Stepped SYNC over both axes' drives and encoders, as fast as they answer.
    pub fn stepped(ids: &torus_protocol::nodes::NodeIds) -> Self {
        SyncMode::Stepped {
            drivers: vec![ids.ascension.driver, ids.declination.driver],
            encoders: vec![ids.ascension.encoder, ids.declination.encoder],
            liveness: STEP_LIVENESS,
            max_wait: STEP_MAX_WAIT,
            pace: None,
        }
    }

    /// Stepped SYNC at the pace of real time: one SYNC every `period`, each once both axes'
    /// drives and encoders have answered the last (`torus sim`).
    pub fn paced(ids: &torus_protocol::nodes::NodeIds, period: Duration) -> Self {
        match Self::stepped(ids) {
            SyncMode::Stepped {
                drivers,
                encoders,
                liveness,
                max_wait,
                ..
            } => SyncMode::Stepped {
                drivers,
                encoders,
                liveness,
                max_wait,
                pace: Some(period),
            },
            real_time => real_time,
        }
    }

    /// Stepped or paced, with a node stepped past only after `silence` without an answer or a
    /// command (instead of `STEP_LIVENESS`). A run in which no node is meant to die (a
    /// trajectory compared with another, on a host that may stall a process for seconds) sets
    /// it long; a drive's supervision then counts only cycles that happen.
    pub fn stepping_past_after(self, silence: Duration) -> Self {
        match self {
            SyncMode::Stepped {
                drivers,
                encoders,
                max_wait,
                pace,
                ..
            } => SyncMode::Stepped {
                drivers,
                encoders,
                liveness: silence,
                max_wait: max_wait.max(silence),
                pace,
            },
            real_time => real_time,
        }
    }

    /// Paced, for node processes that keep wall-clock supervision (`torus node sync --paced`):
    /// a node that has not answered within `max_wait` is stepped past, so that SYNC never
    /// stops long enough for the drives' SYNC-loss backstop (`max_wait` below it).
    pub fn paced_within(
        ids: &torus_protocol::nodes::NodeIds,
        period: Duration,
        max_wait: Duration,
    ) -> Self {
        match Self::paced(ids, period) {
            SyncMode::Stepped {
                drivers,
                encoders,
                pace,
                ..
            } => SyncMode::Stepped {
                drivers,
                encoders,
                liveness: max_wait,
                max_wait,
                pace,
            },
            real_time => real_time,
        }
    }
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
    pub timing: TimingReport,
}

impl SyncNode {
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<SyncReport, BusError> {
        let timing = self.timing;
        runtime::run(SyncProducer::new(self), bus, NoHardware, &timing, stop).await
    }
}

/// Stepped mode: the cycle being waited on.
#[derive(Debug, Default)]
struct Step {
    /// Drivers and encoders whose report for this cycle has not come yet.
    pending: Vec<u8>,
    sampling: Vec<u8>,
    /// Give up on the cycle at this time.
    give_up: Duration,
    /// Next liveness check (and SYNC resend, if it did not go out).
    check: Duration,
    sync_sent: bool,
    /// Paced: the cycle is complete and the next SYNC waits for its tick.
    held: bool,
    /// When each node was last heard (answering SYNC), and each driver last commanded.
    heard: HashMap<u8, Duration>,
    commanded: HashMap<u8, Duration>,
}

/// The SYNC producer's state and reactions.
pub struct SyncProducer {
    id: u8,
    period: Duration,
    mode: SyncMode,
    max_cycles: Option<u32>,
    cycle: u32,
    /// Real time: when the next SYNC is due.
    next_tick: Duration,
    step: Step,
    r: SyncReport,
}

impl SyncProducer {
    pub fn new(n: SyncNode) -> Self {
        Self {
            id: n.id,
            period: n.timing.period(),
            mode: n.mode,
            max_cycles: n.max_cycles,
            cycle: 0,
            next_tick: Duration::ZERO,
            step: Step::default(),
            r: SyncReport::default(),
        }
    }

    fn done(&self) -> bool {
        self.max_cycles.is_some_and(|m| self.cycle >= m)
    }

    /// Stepped: close the cycle (a heartbeat every 10) and open the next one, now or, paced,
    /// at its tick.
    fn next_step(&mut self, now: Duration, out: &mut Effects) {
        let SyncMode::Stepped { pace, .. } = self.mode else {
            return;
        };
        self.step.pending.clear();
        self.step.sampling.clear();
        if self.cycle > 0 && self.cycle.is_multiple_of(10) && !self.step.held {
            out.heartbeat(NodeState::Operational, 0);
        }
        if self.done() {
            return;
        }
        if pace.is_some() && now < self.next_tick {
            self.step.held = true;
            return;
        }
        self.step.held = false;
        if let Some(pace) = pace {
            // On the grid; a late cycle is sent late, and the ticks it missed are skipped.
            out.woke(now.saturating_sub(self.next_tick));
            self.next_tick = next_on_grid(self.next_tick, pace, now);
        }
        self.open_cycle(now, out);
    }

    fn open_cycle(&mut self, now: Duration, out: &mut Effects) {
        let SyncMode::Stepped {
            drivers,
            encoders,
            liveness,
            max_wait,
            ..
        } = &self.mode
        else {
            return;
        };
        self.cycle = self.cycle.wrapping_add(1);
        out.send(Message::Sync { cycle: self.cycle });
        let s = &mut self.step;
        s.sync_sent = true;
        s.pending.clone_from(drivers);
        s.sampling.clone_from(encoders);
        s.give_up = now + *max_wait;
        s.check = now + *liveness / 4;
    }

    fn waiting(&self) -> bool {
        !self.step.pending.is_empty() || !self.step.sampling.is_empty()
    }
}

/// The tick after `tick` on a grid of `period`, skipping those already past at `now` (a late
/// cycle must not be followed by a burst of catch-up cycles).
fn next_on_grid(tick: Duration, period: Duration, now: Duration) -> Duration {
    let mut next = tick + period;
    if next <= now {
        let behind = (now - next).as_nanos() / period.as_nanos().max(1);
        next += period * (behind as u32 + 1);
    }
    next
}

impl NodeCore for SyncProducer {
    type Report = SyncReport;
    const ROLE: NodeRole = NodeRole::SyncProducer;

    fn id(&self) -> u8 {
        self.id
    }

    fn on_start(&mut self, out: &mut Effects) {
        if !self.done() {
            self.next_step(Duration::ZERO, out);
        }
    }

    fn on_message(&mut self, now: NodeTime, msg: Message, out: &mut Effects) {
        if !matches!(self.mode, SyncMode::Stepped { .. }) {
            return;
        }
        let (now, seq, s) = (now.since_start, self.cycle as u16, &mut self.step);
        // Liveness is answering SYNC (a status, a sample), not merely heartbeating: a faulted
        // encoder or a lost SYNC must not be waited for until max_wait on every cycle.
        match msg {
            Message::DriveCommand { node, .. } => {
                s.commanded.insert(node, now);
            }
            Message::DriveStatus { node, seq: got, .. } => {
                s.heard.insert(node, now);
                if got == seq {
                    s.pending.retain(|d| *d != node);
                }
            }
            Message::EncoderSample { node, seq: got, .. } => {
                s.heard.insert(node, now);
                if got == seq {
                    s.sampling.retain(|e| *e != node);
                }
            }
            _ => return,
        }
        if !self.waiting() {
            self.next_step(now, out);
        }
    }

    fn on_send_failed(&mut self, msg: &Message) {
        if matches!(msg, Message::Sync { cycle } if *cycle == self.cycle) {
            self.step.sync_sent = false;
        }
    }

    fn deadline(&self) -> Option<Duration> {
        match self.mode {
            SyncMode::Stepped { .. } if self.waiting() => {
                Some(self.step.give_up.min(self.step.check))
            }
            _ if self.done() => None,
            SyncMode::RealTime => Some(self.next_tick),
            SyncMode::Stepped { .. } if self.step.held => Some(self.next_tick),
            // Nothing to wait for (no drivers or encoders listed): the next cycle at once.
            SyncMode::Stepped { .. } => Some(Duration::ZERO),
        }
    }

    fn on_deadline(&mut self, now: NodeTime, out: &mut Effects) {
        let now = now.since_start;
        let SyncMode::Stepped { liveness, .. } = self.mode else {
            // Keep the phase: a late tick is sent late, the next one on schedule, and a whole
            // missed period is skipped rather than sent as a burst of catch-up SYNCs (shifting
            // every later tick by each lateness would stretch the 10 ms cycle by the timer's
            // granularity).
            let late = now.saturating_sub(self.next_tick);
            self.r.max_late_us = self.r.max_late_us.max(late.as_micros() as u64);
            out.woke(late);
            self.cycle = self.cycle.wrapping_add(1);
            out.send(Message::Sync { cycle: self.cycle });
            self.next_tick = next_on_grid(self.next_tick, self.period, now);
            return;
        };
        if !self.waiting() {
            return self.next_step(now, out);
        }
        if now >= self.step.give_up {
            self.r.timeouts += 1;
            return self.next_step(now, out);
        }
        if now >= self.step.check {
            let s = &mut self.step;
            s.check += liveness / 4;
            if !s.sync_sent {
                s.sync_sent = true;
                out.send(Message::Sync { cycle: self.cycle });
            }
            let live = |t: Option<&Duration>| t.is_some_and(|t| now.saturating_sub(*t) < liveness);
            let before = s.pending.len() + s.sampling.len();
            let (heard, commanded) = (&s.heard, &s.commanded);
            s.pending
                .retain(|d| live(heard.get(d)) && live(commanded.get(d)));
            s.sampling.retain(|e| live(heard.get(e)));
            self.r.timeouts += (before - s.pending.len() - s.sampling.len()) as u32;
            if !self.waiting() {
                self.next_step(now, out);
            }
        }
    }

    fn on_heartbeat(&mut self, _now: NodeTime, out: &mut Effects) {
        // Stepped SYNC paces its heartbeats by cycles (see `next_step`).
        if self.mode == SyncMode::RealTime {
            out.heartbeat(NodeState::Operational, 0);
        }
    }

    /// The last cycle is waited for like every other before the producer stops.
    fn finished(&self) -> bool {
        self.done() && !self.waiting()
    }

    fn report(&self, stats: &RuntimeStats) -> SyncReport {
        SyncReport {
            cycles: self.cycle,
            bus: stats.bus,
            timing: stats.timing,
            ..self.r
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::Effect;
    use torus_protocol::can::DriveState;

    fn producer(mode: SyncMode, max_cycles: Option<u32>) -> SyncProducer {
        SyncProducer::new(SyncNode {
            id: 7,
            timing: Timing::for_tests(false),
            mode,
            max_cycles,
        })
    }

    fn stepped() -> SyncMode {
        SyncMode::Stepped {
            drivers: vec![2],
            encoders: vec![1],
            liveness: Duration::from_secs(4),
            max_wait: Duration::from_secs(60),
            pace: None,
        }
    }

    fn status(seq: u16) -> Message {
        Message::DriveStatus {
            node: 2,
            state: DriveState::Enabled,
            faults: 0,
            seq,
            applied_hz: 0,
        }
    }

    fn sample(seq: u16) -> Message {
        Message::EncoderSample {
            node: 1,
            counts: 0,
            seq,
            edge_age_us: 0,
        }
    }

    #[test]
    fn paced_waits_for_the_cycle_and_for_its_tick_and_never_bursts() {
        let SyncMode::Stepped {
            drivers,
            encoders,
            liveness,
            max_wait,
            ..
        } = stepped()
        else {
            unreachable!()
        };
        let mode = SyncMode::Stepped {
            drivers,
            encoders,
            liveness,
            max_wait,
            pace: Some(Duration::from_millis(10)),
        };
        let mut p = producer(mode, None);
        let mut out = Effects::default();
        p.on_start(&mut out);
        assert_eq!(syncs(&mut out), [1]);
        // Answered in 2 ms: held until its tick at 10 ms.
        p.on_message(NodeTime::at(0.002), status(1), &mut out);
        p.on_message(NodeTime::at(0.002), sample(1), &mut out);
        assert!(syncs(&mut out).is_empty());
        assert_eq!(p.deadline(), Some(Duration::from_millis(10)));
        p.on_deadline(NodeTime::at(0.010), &mut out);
        assert_eq!(syncs(&mut out), [2]);
        // A slow cycle, answered at 47 ms: SYNC 3 goes at once, the ticks at 20, 30 and 40 ms
        // are skipped, the next is at 50 ms.
        p.on_message(NodeTime::at(0.047), status(2), &mut out);
        p.on_message(NodeTime::at(0.047), sample(2), &mut out);
        let sent = out.take();
        assert!(sent.contains(&Effect::Send(Message::Sync { cycle: 3 })));
        assert!(
            sent.contains(&Effect::Woke(Duration::from_millis(27))),
            "27 ms late for its 20 ms tick: {sent:?}"
        );
        p.on_message(NodeTime::at(0.048), status(3), &mut out);
        p.on_message(NodeTime::at(0.048), sample(3), &mut out);
        assert!(syncs(&mut out).is_empty(), "no catch-up burst");
        assert_eq!(p.deadline(), Some(Duration::from_millis(50)));
    }

    fn syncs(out: &mut Effects) -> Vec<u32> {
        out.messages()
            .into_iter()
            .filter_map(|m| match m {
                Message::Sync { cycle } => Some(cycle),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn real_time_keeps_its_phase_and_skips_missed_periods() {
        let mut p = producer(SyncMode::RealTime, None);
        let mut out = Effects::default();
        assert_eq!(p.deadline(), Some(Duration::ZERO));
        p.on_deadline(NodeTime::at(0.0), &mut out);
        assert_eq!(p.deadline(), Some(Duration::from_millis(10)));
        // 3 ms late: sent late, the next one still on the 10 ms grid.
        p.on_deadline(NodeTime::at(0.013), &mut out);
        assert_eq!(p.deadline(), Some(Duration::from_millis(20)));
        // 25 ms late: the missed periods are skipped, not sent as a burst.
        p.on_deadline(NodeTime::at(0.045), &mut out);
        assert_eq!(p.deadline(), Some(Duration::from_millis(50)));
        assert_eq!(syncs(&mut out), [1, 2, 3]);
        assert_eq!(p.r.max_late_us, 25_000);
    }

    #[test]
    fn stepped_waits_for_every_driver_and_encoder() {
        let mut p = producer(stepped(), Some(2));
        let mut out = Effects::default();
        p.on_start(&mut out);
        assert_eq!(syncs(&mut out), [1]);
        let t = NodeTime::at(0.001);
        p.on_message(t, status(1), &mut out);
        assert!(syncs(&mut out).is_empty(), "the encoder has not sampled");
        p.on_message(t, sample(0), &mut out);
        assert!(syncs(&mut out).is_empty(), "an old sample does not count");
        p.on_message(t, sample(1), &mut out);
        assert_eq!(syncs(&mut out), [2]);
        assert!(!p.finished(), "the last cycle is waited for too");
        p.on_message(t, sample(2), &mut out);
        p.on_message(t, status(2), &mut out);
        assert!(syncs(&mut out).is_empty());
        assert!(p.finished());
        assert_eq!(p.report(&RuntimeStats::default()).cycles, 2);
    }

    #[test]
    fn stepped_steps_past_silent_nodes_and_resends_a_lost_sync() {
        let mut p = producer(stepped(), None);
        let mut out = Effects::default();
        p.on_start(&mut out);
        let first = out.take();
        let Some(Effect::Send(sync1)) = first.first().cloned() else {
            panic!("{first:?}")
        };
        p.on_send_failed(&sync1);
        // The first check, a quarter of the liveness window on: resend; nobody was ever
        // heard, so nobody is waited for.
        assert_eq!(p.deadline(), Some(Duration::from_secs(1)));
        p.on_deadline(NodeTime::at(1.0), &mut out);
        assert_eq!(syncs(&mut out), [1, 2]);
        assert_eq!(p.r.timeouts, 2);
    }

    #[test]
    fn a_long_step_past_window_waits_out_a_stalled_but_live_drive() {
        let mode = stepped().stepping_past_after(Duration::from_secs(60));
        let mut p = producer(mode, None);
        let mut out = Effects::default();
        p.on_start(&mut out);
        let command = Message::DriveCommand {
            node: 2,
            hz: 0,
            seq: 1,
        };
        let t = NodeTime::at(0.001);
        p.on_message(t, command, &mut out);
        p.on_message(t, sample(1), &mut out);
        p.on_message(t, status(1), &mut out);
        assert_eq!(syncs(&mut out), [1, 2]);
        // The drive's process stalls for 20 s (a host that starves it): with the shipped 4 s
        // window of `stepped()` it would be stepped past; with 60 s it is waited for.
        p.on_message(NodeTime::at(0.002), sample(2), &mut out);
        for s in 1..=4 {
            let now = NodeTime::at(f64::from(s) * 5.0);
            if p.deadline().is_some_and(|d| d <= now.since_start) {
                p.on_deadline(now, &mut out);
            }
        }
        assert!(syncs(&mut out).is_empty(), "stepped past a live drive");
        p.on_message(NodeTime::at(20.0), status(2), &mut out);
        assert_eq!(syncs(&mut out), [3]);
        assert_eq!(p.r.timeouts, 0);
    }
}
