//! The one loop every node runs. A node is a [`NodeCore`]: its state and its reactions to
//! events, with no bus, no clock and no hardware of its own, so it is tested by calling it.
//! [`run`] is the thin shell around it: it owns the [`Port`], the heartbeat timer, the core's
//! deadline, the hardware backend and the stop signal; it hands each event to the core with the
//! node's time and carries out the [`Effect`]s the core asks for, in order.
//!
//! Hardware follows ros2_control: the core asks for a read, a write or an enable change
//! ([`HwRequest`]) and is told the outcome ([`NodeCore::on_hardware`]), so what depends on the
//! outcome (a sample after a read, a status after a write) is decided by the core, never
//! assumed by the shell.

use std::collections::VecDeque;
use std::future::Future;
use std::time::{Duration, SystemTime};

use torus_protocol::Message;
use torus_protocol::can::{NodeRole, NodeState};

use torus_protocol::can::TimingMetric;

use crate::bus::{BusError, CanBus};
use crate::clock::NodeClock;
use crate::hardware::{DriveHardware, EncoderHardware, EncoderReading, HwError};
use crate::node::{BusCounters, Heartbeat, Port, Timing};
use crate::timer::Deadline;
use crate::timing::{NodeTiming, TimingReport};

/// The time a core sees: monotonic since the node started (under tokio's paused clock in
/// tests, so deterministic), and the system clock for nodes that need UTC (the mount).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeTime {
    pub since_start: Duration,
    pub wall: SystemTime,
}

impl NodeTime {
    /// A time for tests: `s` seconds after start, the wall clock at the Unix epoch plus `s`.
    pub fn at(s: f64) -> Self {
        let d = Duration::from_secs_f64(s);
        Self {
            since_start: d,
            wall: SystemTime::UNIX_EPOCH + d,
        }
    }
}

/// What a core asks of its hardware.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HwRequest {
    /// Sample the encoder for SYNC cycle `cycle`.
    Read { cycle: u32 },
    /// Output `hz` (signed) from cycle `cycle` on.
    Write { cycle: u32, hz: f64 },
    /// Power stage on or off.
    Enable(bool),
}

/// A hardware request's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HwDone {
    Read(EncoderReading),
    Written,
    Enabled(bool),
}

/// One thing for the shell to do.
#[derive(Debug, Clone, PartialEq)]
pub enum Effect {
    Send(Message),
    /// A heartbeat with this state and these error bits (the shell numbers heartbeats).
    Heartbeat {
        state: NodeState,
        errors: u32,
    },
    Hardware(HwRequest),
    /// This node's part of the cycle is done: record the time since the cycle's SYNC arrived
    /// (the controller's drive command sent, the driver's command applied).
    CycleDone,
    /// The node woke this late for its cycle (the SYNC producer: its timer's due time → now).
    Woke(Duration),
}

/// The effects of one reaction, in order.
#[derive(Debug, Default)]
pub struct Effects(Vec<Effect>);

impl Effects {
    pub fn send(&mut self, m: Message) {
        self.0.push(Effect::Send(m));
    }
    pub fn heartbeat(&mut self, state: NodeState, errors: u32) {
        self.0.push(Effect::Heartbeat { state, errors });
    }
    pub fn hardware(&mut self, r: HwRequest) {
        self.0.push(Effect::Hardware(r));
    }
    pub fn cycle_done(&mut self) {
        self.0.push(Effect::CycleDone);
    }
    pub fn woke(&mut self, late: Duration) {
        self.0.push(Effect::Woke(late));
    }
    /// What was asked (for tests of a core).
    pub fn take(&mut self) -> Vec<Effect> {
        std::mem::take(&mut self.0)
    }
    /// Only the messages, in order (for tests of a core).
    pub fn messages(&mut self) -> Vec<Message> {
        self.take()
            .into_iter()
            .filter_map(|e| match e {
                Effect::Send(m) => Some(m),
                _ => None,
            })
            .collect()
    }
}

/// What the shell measured, for the core's report.
#[derive(Debug, Clone, Copy, Default)]
pub struct RuntimeStats {
    pub bus: BusCounters,
    pub timing: TimingReport,
}

/// A node's state and reactions. Every method is synchronous and does no I/O.
pub trait NodeCore {
    type Report;
    const ROLE: NodeRole;

    fn id(&self) -> u8;
    /// Effects at start-up (the driver drops its enable line).
    fn on_start(&mut self, _out: &mut Effects) {}
    /// A message of our protocol from the bus.
    fn on_message(&mut self, now: NodeTime, msg: Message, out: &mut Effects);
    /// The heartbeat timer fired: wall-clock supervision goes here, and the heartbeat (a node
    /// that paces its heartbeats otherwise, such as stepped SYNC, sends none here).
    fn on_heartbeat(&mut self, now: NodeTime, out: &mut Effects);
    /// When the core next wants [`NodeCore::on_deadline`] (time since start), if at all.
    fn deadline(&self) -> Option<Duration> {
        None
    }
    fn on_deadline(&mut self, _now: NodeTime, _out: &mut Effects) {}
    /// The outcome of a [`HwRequest`]. Requests are answered in the order they were asked
    /// for, and effects pushed here run after those already asked for.
    fn on_hardware(
        &mut self,
        _now: NodeTime,
        _request: HwRequest,
        _result: Result<HwDone, HwError>,
        _out: &mut Effects,
    ) {
    }
    /// CAN id `id` started flooding the bus (see [`crate::node::FloodWatch`]): a babbling
    /// node. Its frames have been counted and, where malformed, dropped; what the flood means
    /// for this node (its peer babbling, or its supervision starved) is the core's call.
    fn on_bus_flood(&mut self, _now: NodeTime, _id: u16, _out: &mut Effects) {}
    /// A message the core asked to send did not go out (the bus is down); the shell has
    /// counted and logged it.
    fn on_send_failed(&mut self, _msg: &Message) {}
    /// Effects when the node is told to stop (the driver stops its motor).
    fn on_stop(&mut self, _out: &mut Effects) {}
    /// The node has done its job (a SYNC producer after its cycles) and the loop ends.
    fn finished(&self) -> bool {
        false
    }
    fn report(&self, stats: &RuntimeStats) -> Self::Report;
}

/// The hardware a node runs on, as the shell sees it.
pub trait Backend: Send {
    fn perform(
        &mut self,
        request: HwRequest,
    ) -> impl Future<Output = Result<HwDone, HwError>> + Send;
}

/// No hardware (controllers, SYNC, the mount coordinator).
pub struct NoHardware;

impl Backend for NoHardware {
    async fn perform(&mut self, request: HwRequest) -> Result<HwDone, HwError> {
        Err(HwError::Protocol(format!(
            "this node has no hardware for {request:?}"
        )))
    }
}

/// An encoder backend.
pub struct EncoderBackend<H>(pub H);

impl<H: EncoderHardware> Backend for EncoderBackend<H> {
    async fn perform(&mut self, request: HwRequest) -> Result<HwDone, HwError> {
        match request {
            HwRequest::Read { cycle } => self.0.read(cycle).await.map(HwDone::Read),
            other => Err(HwError::Protocol(format!("an encoder cannot {other:?}"))),
        }
    }
}

/// A drive backend.
pub struct DriveBackend<H>(pub H);

impl<H: DriveHardware> Backend for DriveBackend<H> {
    async fn perform(&mut self, request: HwRequest) -> Result<HwDone, HwError> {
        match request {
            HwRequest::Write { cycle, hz } => {
                self.0.write(cycle, hz).await.map(|()| HwDone::Written)
            }
            HwRequest::Enable(on) => self.0.set_enabled(on).await.map(|()| HwDone::Enabled(on)),
            other => Err(HwError::Protocol(format!("a drive cannot {other:?}"))),
        }
    }
}

struct Shell<B, H> {
    port: Port<B>,
    hw: H,
    heartbeat: Heartbeat,
    clock: NodeClock,
    start: tokio::time::Instant,
    timing: NodeTiming,
    /// When the current cycle's SYNC arrived.
    sync_arrived: Option<std::time::Instant>,
    /// Log a sample over the budget (real time); a stepped run only counts it: there the
    /// cycle's wall time says nothing about the node.
    log_over_budget: bool,
    /// Which timing frame goes out with the next heartbeat tick.
    timing_turn: usize,
    deadline: Deadline,
    queue: VecDeque<Effect>,
}

/// The timing frames, one per heartbeat tick in turn: each metric's quantiles, then its tail.
const TIMING_FRAMES: [(TimingMetric, bool); 6] = [
    (TimingMetric::Wake, false),
    (TimingMetric::Run, false),
    (TimingMetric::Cycle, false),
    (TimingMetric::Wake, true),
    (TimingMetric::Run, true),
    (TimingMetric::Cycle, true),
];

/// How long after a flood was last seen timing frames stay off the bus.
const TIMING_QUIET: Duration = Duration::from_secs(1);

/// Whole microseconds for a timing frame (65 535: that or more).
fn wire_us(d: Option<Duration>) -> u16 {
    d.map_or(0, |d| d.as_micros().min(u128::from(u16::MAX)) as u16)
}

impl<B: CanBus, H: Backend> Shell<B, H> {
    fn now(&self) -> NodeTime {
        NodeTime {
            since_start: self.clock.now().saturating_duration_since(self.start),
            wall: SystemTime::now(),
        }
    }

    /// The monotonic instant at which the node's time reads `since_start`.
    fn instant_at(&self, since_start: Duration) -> tokio::time::Instant {
        self.clock.real_instant(self.start + since_start)
    }

    /// Record a sample of `metric`; one over the budget is counted and logged (at the 1st,
    /// 2nd, 4th, … time: a log that floods helps no one).
    fn record(&mut self, node: u8, metric: TimingMetric, d: Duration) {
        let budget = self.timing.budget;
        let h = self.timing.metric_mut(metric);
        if h.record(d) && self.log_over_budget && h.over_budget().is_power_of_two() {
            tracing::warn!(
                node,
                metric = metric.name(),
                us = d.as_micros() as u64,
                budget_us = budget.as_micros() as u64,
                times = h.over_budget(),
                "over the cycle budget"
            );
        }
    }

    /// Carry out `out`, and what the hardware outcomes lead to after it, in order.
    async fn carry_out<C: NodeCore>(&mut self, core: &mut C, out: &mut Effects) {
        self.queue.extend(out.0.drain(..));
        while let Some(effect) = self.queue.pop_front() {
            match effect {
                Effect::Send(m) => {
                    if !self.port.send(m).await {
                        core.on_send_failed(&m);
                    }
                }
                Effect::Heartbeat { state, errors } => {
                    let m = self.heartbeat.message(core.id(), state, errors);
                    self.port.send(m).await;
                }
                Effect::CycleDone => {
                    if let Some(t) = self.sync_arrived {
                        self.record(core.id(), TimingMetric::Cycle, t.elapsed());
                    }
                }
                Effect::Woke(late) => self.record(core.id(), TimingMetric::Wake, late),
                Effect::Hardware(request) => {
                    let result = self.hw.perform(request).await;
                    let now = self.now();
                    core.on_hardware(now, request, result, out);
                    self.queue.extend(out.0.drain(..));
                }
            }
        }
    }

    /// React to one event: `react` runs the core, then its effects are carried out; the
    /// whole is the handler's run time.
    async fn handle<C: NodeCore>(
        &mut self,
        core: &mut C,
        out: &mut Effects,
        react: impl FnOnce(&mut C, NodeTime, &mut Effects),
    ) {
        let began = std::time::Instant::now();
        let now = self.now();
        react(core, now, out);
        self.carry_out(core, out).await;
        self.record(core.id(), TimingMetric::Run, began.elapsed());
    }

    /// The next timing frame of the rotation that has something to say.
    fn timing_frame(&mut self, node: u8) -> Option<Message> {
        for _ in 0..TIMING_FRAMES.len() {
            let (metric, tail) = TIMING_FRAMES[self.timing_turn];
            self.timing_turn = (self.timing_turn + 1) % TIMING_FRAMES.len();
            let h = self.timing.metric(metric);
            if h.count() == 0 {
                continue;
            }
            return Some(if tail {
                Message::NodeTimingTail {
                    node,
                    metric,
                    p9999_us: wire_us(h.quantile(0.9999)),
                    max_us: wire_us(h.max()),
                    over_budget: h.over_budget().min(u64::from(u16::MAX)) as u16,
                }
            } else {
                Message::NodeTiming {
                    node,
                    metric,
                    p50_us: wire_us(h.quantile(0.5)),
                    p99_us: wire_us(h.quantile(0.99)),
                    p999_us: wire_us(h.quantile(0.999)),
                }
            });
        }
        None
    }

    fn stats(&self) -> RuntimeStats {
        RuntimeStats {
            bus: self.port.counters,
            timing: self.timing.report(),
        }
    }
}

/// Run `core` on `bus` with hardware `hw` until `stop` resolves, the core is finished, or the
/// bus closes; then return the core's report. `timing` gives the heartbeat period, the clock
/// supervision reads and the cycle budget.
pub async fn run<C, B, H>(
    mut core: C,
    bus: B,
    hw: H,
    timing: &Timing,
    stop: impl Future<Output = ()> + Send,
) -> Result<C::Report, BusError>
where
    C: NodeCore,
    B: CanBus,
    H: Backend,
{
    tokio::pin!(stop);
    let id = core.id();
    let mut shell = Shell {
        port: Port::new(bus, id),
        hw,
        heartbeat: Heartbeat::new(C::ROLE),
        clock: timing.clock,
        start: timing.clock.now(),
        timing: NodeTiming::new(timing.cycle_budget),
        sync_arrived: None,
        log_over_budget: timing.wall_clock,
        timing_turn: 0,
        deadline: Deadline::new(timing.timers),
        queue: VecDeque::new(),
    };
    let mut beat = tokio::time::interval(timing.heartbeat_period());
    beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut out = Effects::default();
    core.on_start(&mut out);
    shell.carry_out(&mut core, &mut out).await;
    loop {
        if core.finished() {
            return Ok(core.report(&shell.stats()));
        }
        let deadline = core.deadline().map(|d| shell.instant_at(d));
        tokio::select! {
            _ = &mut stop => {
                core.on_stop(&mut out);
                shell.carry_out(&mut core, &mut out).await;
                return Ok(core.report(&shell.stats()));
            }
            m = shell.port.recv_timed() => {
                if let Some(flood) = shell.port.take_flood() {
                    shell.handle(&mut core, &mut out, |c, now, out| c.on_bus_flood(now, flood, out)).await;
                }
                let (m, arrived) = match m {
                    Ok(Some(m)) => m,
                    Ok(None) => continue,
                    Err(e) if e.is_fatal() => return Err(e),
                    Err(_) => continue,
                };
                if matches!(m, Message::Sync { .. }) {
                    shell.sync_arrived = Some(arrived);
                    shell.record(id, TimingMetric::Wake, arrived.elapsed());
                }
                shell.handle(&mut core, &mut out, |c, now, out| c.on_message(now, m, out)).await;
            }
            _ = shell.deadline.until(deadline) => {
                shell.handle(&mut core, &mut out, |c, now, out| c.on_deadline(now, out)).await;
            }
            _ = beat.tick() => {
                shell.handle(&mut core, &mut out, |c, now, out| c.on_heartbeat(now, out)).await;
                // Timing is the least urgent traffic there is: none while the bus is flooded,
                // where it would only fill the transmit queue a SYNC or a status needs.
                if !shell.port.flooded_within(TIMING_QUIET)
                    && let Some(m) = shell.timing_frame(id)
                {
                    shell.port.send(m).await;
                }
            }
        }
    }
}

/// Resolves on SIGINT or SIGTERM: a node then stops its motor, prints its report and exits 0.
pub async fn shutdown_signal() {
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!("cannot watch SIGTERM: {e}");
                std::future::pending::<()>().await;
            }
        }
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term => {}
    }
}
