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

use crate::bus::{BusError, CanBus};
use crate::hardware::{DriveHardware, EncoderHardware, EncoderReading, HwError};
use crate::node::{BusCounters, Heartbeat, LatencyHistogram, LatencySummary, Port};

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
    /// Record the time from the frame that started this reaction to here (the node's
    /// frame-in → frame-out latency, e.g. encoder sample → drive command).
    MarkLatency,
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
    pub fn mark_latency(&mut self) {
        self.0.push(Effect::MarkLatency);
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
    pub latency: LatencySummary,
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
    latency: LatencyHistogram,
    start: tokio::time::Instant,
    queue: VecDeque<Effect>,
}

impl<B: CanBus, H: Backend> Shell<B, H> {
    fn now(&self) -> NodeTime {
        NodeTime {
            since_start: self.start.elapsed(),
            wall: SystemTime::now(),
        }
    }

    /// Carry out `out`, and what the hardware outcomes lead to after it, in order.
    async fn carry_out<C: NodeCore>(
        &mut self,
        core: &mut C,
        out: &mut Effects,
        received: Option<std::time::Instant>,
    ) {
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
                Effect::MarkLatency => {
                    if let Some(t) = received {
                        self.latency.record(t.elapsed());
                    }
                }
                Effect::Hardware(request) => {
                    let result = self.hw.perform(request).await;
                    let now = self.now();
                    core.on_hardware(now, request, result, out);
                    self.queue.extend(out.0.drain(..));
                }
            }
        }
    }

    fn stats(&self) -> RuntimeStats {
        RuntimeStats {
            bus: self.port.counters,
            latency: self.latency.summary(),
        }
    }
}

/// Run `core` on `bus` with hardware `hw` until `stop` resolves, the core is finished, or the
/// bus closes; then return the core's report.
pub async fn run<C, B, H>(
    mut core: C,
    bus: B,
    hw: H,
    heartbeat_period: Duration,
    stop: impl Future<Output = ()> + Send,
) -> Result<C::Report, BusError>
where
    C: NodeCore,
    B: CanBus,
    H: Backend,
{
    tokio::pin!(stop);
    let mut shell = Shell {
        port: Port::new(bus, core.id()),
        hw,
        heartbeat: Heartbeat::new(C::ROLE),
        latency: LatencyHistogram::default(),
        start: tokio::time::Instant::now(),
        queue: VecDeque::new(),
    };
    let mut beat = tokio::time::interval(heartbeat_period);
    beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut out = Effects::default();
    core.on_start(&mut out);
    shell.carry_out(&mut core, &mut out, None).await;
    loop {
        if core.finished() {
            return Ok(core.report(&shell.stats()));
        }
        let deadline = core.deadline().map(|d| shell.start + d);
        tokio::select! {
            _ = &mut stop => {
                core.on_stop(&mut out);
                shell.carry_out(&mut core, &mut out, None).await;
                return Ok(core.report(&shell.stats()));
            }
            m = shell.port.recv() => {
                if let Some(id) = shell.port.take_flood() {
                    let now = shell.now();
                    core.on_bus_flood(now, id, &mut out);
                    shell.carry_out(&mut core, &mut out, None).await;
                }
                let m = match m {
                    Ok(Some(m)) => m,
                    Ok(None) => continue,
                    Err(e) if e.is_fatal() => return Err(e),
                    Err(_) => continue,
                };
                let received = std::time::Instant::now();
                let now = shell.now();
                core.on_message(now, m, &mut out);
                shell.carry_out(&mut core, &mut out, Some(received)).await;
            }
            _ = sleep_until(deadline) => {
                let now = shell.now();
                core.on_deadline(now, &mut out);
                shell.carry_out(&mut core, &mut out, None).await;
            }
            _ = beat.tick() => {
                let now = shell.now();
                core.on_heartbeat(now, &mut out);
                shell.carry_out(&mut core, &mut out, None).await;
            }
        }
    }
}

/// Sleep until `at`, or for ever when there is nothing to wait for.
pub(crate) async fn sleep_until(at: Option<tokio::time::Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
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
