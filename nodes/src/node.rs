//! What every node shares: decoding with counting, sending, heartbeats, timing configuration.

use serde::Deserialize;
use torus_protocol::can::{FaultCode, NodeRole, NodeState};
use torus_protocol::{Message, RawFrame};

use crate::bus::{BusError, CanBus};

/// Timing and supervision parameters (`[bus]` in `config/torus.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// Control period (s), the SYNC interval in real-time mode.
    #[serde(skip)]
    pub period_s: f64,
    pub heartbeat_period_ms: u64,
    /// Driver: periods without a valid drive command before it faults.
    pub watchdog_periods: u32,
    /// Controller: periods without an encoder sample before the axis faults.
    pub encoder_timeout_periods: u32,
    /// Controller: periods without a drive status before the axis faults.
    pub driver_timeout_periods: u32,
    /// Heartbeat silence (ms) that faults a consumer in real-time mode; 0 disables.
    pub heartbeat_timeout_ms: u64,
    /// Controller: publish telemetry every N cycles.
    pub telemetry_every: u32,
    /// Also supervise in wall-clock time (real-time mode). Off when SYNC is stepped.
    #[serde(skip)]
    pub wall_clock: bool,
}

impl Timing {
    pub fn validate(&self) -> Result<(), String> {
        if !(self.period_s.is_finite() && self.period_s > 0.0) {
            return Err("period must be positive".into());
        }
        for (k, v) in [
            ("watchdog_periods", self.watchdog_periods),
            ("encoder_timeout_periods", self.encoder_timeout_periods),
            ("driver_timeout_periods", self.driver_timeout_periods),
            ("telemetry_every", self.telemetry_every),
        ] {
            if v == 0 || v > 1000 {
                return Err(format!("{k} must be 1..=1000, got {v}"));
            }
        }
        if self.heartbeat_period_ms == 0 || self.heartbeat_period_ms > 10_000 {
            return Err(format!(
                "heartbeat_period_ms must be 1..=10000, got {}",
                self.heartbeat_period_ms
            ));
        }
        Ok(())
    }

    pub fn heartbeat_period(&self) -> std::time::Duration {
        std::time::Duration::from_millis(self.heartbeat_period_ms)
    }

    pub fn period(&self) -> std::time::Duration {
        std::time::Duration::from_secs_f64(self.period_s)
    }
}

/// Counters every node keeps; a dropped frame is counted, never silently ignored.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct BusCounters {
    pub received: u64,
    pub sent: u64,
    /// Frames of our protocol that failed validation.
    pub malformed: u64,
    /// Frames this stack does not use (extended, remote, error frames).
    pub foreign: u64,
    /// Frames lost because the node read too slowly.
    pub lost: u64,
    pub send_errors: u64,
}

/// A node's connection: the bus plus its counters.
pub struct Port<B> {
    pub bus: B,
    pub counters: BusCounters,
    pub node: u8,
}

impl<B: CanBus> Port<B> {
    pub fn new(bus: B, node: u8) -> Self {
        Self {
            bus,
            counters: BusCounters::default(),
            node,
        }
    }

    /// Next message of our protocol; `Ok(None)` when a frame was dropped (and counted).
    pub async fn recv(&mut self) -> Result<Option<Message>, BusError> {
        match self.bus.recv().await {
            Ok(frame) => {
                self.counters.received += 1;
                Ok(self.decode(&frame))
            }
            Err(BusError::Lagged(n)) => {
                self.counters.lost += n;
                tracing::warn!(node = self.node, lost = n, "reader fell behind the bus");
                Ok(None)
            }
            Err(BusError::Foreign(what)) => {
                self.counters.foreign += 1;
                tracing::debug!(node = self.node, "{what}");
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    fn decode(&mut self, frame: &RawFrame) -> Option<Message> {
        match Message::decode(frame) {
            Ok(m) => Some(m),
            Err(e) => {
                self.counters.malformed += 1;
                tracing::debug!(node = self.node, %frame, "dropping frame: {e}");
                None
            }
        }
    }

    /// Send; a failure is counted and logged, not fatal (the bus may be down for a while).
    pub async fn send(&mut self, msg: Message) {
        match msg.encode() {
            Ok(frame) => match self.bus.send(frame).await {
                Ok(()) => self.counters.sent += 1,
                Err(e) => {
                    self.counters.send_errors += 1;
                    if self.counters.send_errors.is_power_of_two() {
                        tracing::warn!(
                            node = self.node,
                            errors = self.counters.send_errors,
                            "send failed: {e}"
                        );
                    }
                }
            },
            Err(e) => {
                // Our own message failed validation: a bug, never put it on the bus.
                self.counters.send_errors += 1;
                tracing::error!(
                    node = self.node,
                    ?msg,
                    "refusing to send invalid message: {e}"
                );
            }
        }
    }
}

/// Heartbeat bookkeeping.
pub struct Heartbeat {
    pub role: NodeRole,
    counter: u8,
}

impl Heartbeat {
    pub fn new(role: NodeRole) -> Self {
        Self { role, counter: 0 }
    }

    pub fn message(&mut self, node: u8, state: NodeState, errors: u32) -> Message {
        self.counter = self.counter.wrapping_add(1);
        Message::Heartbeat {
            node,
            role: self.role,
            state,
            errors,
            counter: self.counter,
        }
    }
}

pub fn fault_bits(codes: &[FaultCode]) -> u32 {
    codes.iter().fold(0, |b, c| b | c.bit())
}

/// SYNC cycles compare modulo 2³²: `a` is after `b` if it is less than half the range ahead.
pub fn cycle_after(a: u32, b: u32) -> bool {
    a != b && a.wrapping_sub(b) < u32::MAX / 2
}
