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
    /// Driver backstop in real time: wall-clock silence (ms) without a valid command, for when
    /// SYNC itself is lost (the period-counted watchdog cannot count without SYNC). Longer than
    /// the scheduling hiccups of a non-real-time host; never shorter than the period watchdog.
    pub sync_loss_ms: u64,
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
        if self.sync_loss_ms == 0 || self.sync_loss_ms > 10_000 {
            return Err(format!(
                "sync_loss_ms must be 1..=10000, got {}",
                self.sync_loss_ms
            ));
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

    /// 10 ms timing with short supervision windows, for the cores' unit tests.
    #[cfg(test)]
    pub(crate) fn for_tests(wall_clock: bool) -> Self {
        Self {
            period_s: 0.01,
            heartbeat_period_ms: 100,
            watchdog_periods: 3,
            encoder_timeout_periods: 3,
            driver_timeout_periods: 3,
            heartbeat_timeout_ms: 500,
            sync_loss_ms: 200,
            telemetry_every: 1,
            wall_clock,
        }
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
    /// Receive errors (e.g. the interface went down); the node backs off and carries on.
    pub recv_errors: u64,
}

/// A node's connection: the bus plus its counters.
pub struct Port<B> {
    pub bus: B,
    pub counters: BusCounters,
    pub node: u8,
    consecutive_errors: u32,
}

impl<B: CanBus> Port<B> {
    pub fn new(bus: B, node: u8) -> Self {
        Self {
            bus,
            counters: BusCounters::default(),
            node,
            consecutive_errors: 0,
        }
    }

    /// Next message of our protocol; `Ok(None)` when a frame was dropped (and counted).
    pub async fn recv(&mut self) -> Result<Option<Message>, BusError> {
        let got = self.bus.recv().await;
        if !matches!(got, Err(BusError::Io(_))) {
            self.consecutive_errors = 0;
        }
        match got {
            Ok(frame) => {
                self.counters.received += 1;
                Ok(self.decode(&frame))
            }
            Err(BusError::Io(e)) => {
                // The interface may be down for a while (cable, bus-off, `ip link set down`):
                // count, back off a little so a persistent error cannot spin, and carry on.
                // Supervision (watchdogs, timeouts) keeps running in the meantime.
                self.counters.recv_errors += 1;
                self.consecutive_errors += 1;
                if self.consecutive_errors.is_power_of_two() {
                    tracing::warn!(
                        node = self.node,
                        errors = self.counters.recv_errors,
                        "bus receive failed: {e}"
                    );
                }
                if self.consecutive_errors > 1 {
                    tokio::time::sleep(std::time::Duration::from_millis(5)).await;
                }
                Ok(None)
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
    /// Returns whether the frame went out.
    pub async fn send(&mut self, msg: Message) -> bool {
        match msg.encode() {
            Ok(frame) => match self.bus.send(frame).await {
                Ok(()) => {
                    self.counters.sent += 1;
                    true
                }
                Err(e) => {
                    self.counters.send_errors += 1;
                    if self.counters.send_errors.is_power_of_two() {
                        tracing::warn!(
                            node = self.node,
                            errors = self.counters.send_errors,
                            "send failed: {e}"
                        );
                    }
                    false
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
                false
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

/// Latency histogram with 1 µs buckets up to 20 ms (bounded memory, fit for a node that runs
/// for months); longer samples land in the last bucket.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    buckets: Vec<u32>,
    count: u64,
    max_us: u32,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self {
            buckets: vec![0; 20_000],
            count: 0,
            max_us: 0,
        }
    }
}

impl LatencyHistogram {
    pub fn record(&mut self, d: std::time::Duration) {
        let us = d.as_micros().min(u128::from(u32::MAX)) as u32;
        let i = (us as usize).min(self.buckets.len() - 1);
        self.buckets[i] = self.buckets[i].saturating_add(1);
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    /// Upper edge (µs) of the bucket holding quantile `q`.
    pub fn quantile_us(&self, q: f64) -> Option<u32> {
        if self.count == 0 {
            return None;
        }
        let target = ((self.count as f64) * q).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, n) in self.buckets.iter().enumerate() {
            seen += u64::from(*n);
            if seen >= target {
                return Some(i as u32 + 1);
            }
        }
        Some(self.max_us)
    }

    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            n: self.count,
            p50_us: self.quantile_us(0.5),
            p99_us: self.quantile_us(0.99),
            max_us: (self.count > 0).then_some(self.max_us),
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LatencySummary {
    pub n: u64,
    pub p50_us: Option<u32>,
    pub p99_us: Option<u32>,
    pub max_us: Option<u32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles() {
        let mut h = LatencyHistogram::default();
        for us in 1..=100u64 {
            h.record(std::time::Duration::from_micros(us));
        }
        let s = h.summary();
        assert_eq!(
            (s.n, s.p50_us, s.p99_us, s.max_us),
            (100, Some(51), Some(100), Some(100))
        );
        assert_eq!(LatencyHistogram::default().summary().p50_us, None);
    }

    #[test]
    fn cycles_compare_across_wrap() {
        assert!(cycle_after(1, u32::MAX));
        assert!(!cycle_after(u32::MAX, 1));
        assert!(!cycle_after(5, 5));
    }
}
