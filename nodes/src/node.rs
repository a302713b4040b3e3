//! What every node shares: decoding with counting, sending, heartbeats, timing configuration.

use serde::Deserialize;
use torus_protocol::can::{FLOOD_FRAMES_PER_CYCLE, NodeRole, NodeState};
use torus_protocol::{Message, RawFrame};

use crate::bus::{BusError, CanBus};
use crate::clock::NodeClock;
use crate::timer::Timers;

/// Timing and supervision parameters (`[bus]` in `config/torus.toml`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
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
    /// Real time: how long (ms) a controller waits, pre-operational, to hear SYNC, its encoder
    /// and its driver after it starts (or is cleared) before it faults naming the one that
    /// never answered. Nodes may start in any order and at any speed within it.
    pub startup_limit_ms: u64,
    /// Also supervise in wall-clock time (real-time mode). Off when SYNC is stepped.
    #[serde(skip)]
    pub wall_clock: bool,
    /// The clock that wall-clock supervision reads: monotonic on the mount, the simulated
    /// world's in `torus sim` (a stall of the process pauses it).
    #[serde(skip)]
    pub clock: NodeClock,
    /// The timers deadlines (SYNC's tick above all) sleep on: the kernel's high-resolution
    /// ones in real time, tokio's (which follow a paused clock) in tests.
    #[serde(skip)]
    pub timers: Timers,
    /// The cycle budget (`[realtime] cycle_budget_us`): a wake-up, a handler or a cycle's
    /// path longer than this is counted and logged.
    #[serde(skip, default = "default_budget")]
    pub cycle_budget: std::time::Duration,
}

fn default_budget() -> std::time::Duration {
    std::time::Duration::from_millis(1)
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
        if self.startup_limit_ms < 1_000 || self.startup_limit_ms > 3_600_000 {
            return Err(format!(
                "startup_limit_ms must be 1000..=3600000, got {}",
                self.startup_limit_ms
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
            startup_limit_ms: 60_000,
            wall_clock,
            clock: NodeClock::Monotonic,
            timers: Timers::Tokio,
            cycle_budget: default_budget(),
        }
    }
}

pub use torus_protocol::documents::BusCounters;

/// Tells a babbling node: counts the frames of each id within a window — one SYNC cycle, or
/// [`FloodWatch::MAX_WINDOW`] when SYNC is itself drowned — and names an id the first time
/// in a window it passes [`FLOOD_FRAMES_PER_CYCLE`]. Any frame counts, valid or not: a node
/// stuck transmitting garbage floods the bus as surely as one repeating a good frame.
pub struct FloodWatch {
    counts: Vec<u16>,
    /// Ids counted this window, to reset only those.
    touched: Vec<u16>,
    window_start: Option<tokio::time::Instant>,
}

impl Default for FloodWatch {
    fn default() -> Self {
        Self {
            counts: vec![0; 1 << 11],
            touched: Vec::new(),
            window_start: None,
        }
    }
}

impl FloodWatch {
    /// The longest window: a cycle longer than this (SYNC lost, or a babbler outranking it)
    /// is cut, so that the heartbeats of a quiet bus never add up to a flood.
    pub const MAX_WINDOW: std::time::Duration = std::time::Duration::from_millis(100);

    /// Count a frame of `id` received at `now`; `sync` when it was a valid SYNC, which starts
    /// a new window after it. Returns the id if it has just started flooding this window.
    pub fn frame(&mut self, id: u16, sync: bool, now: tokio::time::Instant) -> Option<u16> {
        let start = *self.window_start.get_or_insert(now);
        if now.saturating_duration_since(start) > Self::MAX_WINDOW {
            self.new_window(now);
        }
        let flooding = match self.counts.get_mut(usize::from(id)) {
            Some(n) => {
                if *n == 0 {
                    self.touched.push(id);
                }
                *n = n.saturating_add(1);
                u32::from(*n) == FLOOD_FRAMES_PER_CYCLE + 1
            }
            None => false,
        };
        if sync {
            self.new_window(now);
        }
        flooding.then_some(id)
    }

    fn new_window(&mut self, now: tokio::time::Instant) {
        for id in self.touched.drain(..) {
            if let Some(n) = self.counts.get_mut(usize::from(id)) {
                *n = 0;
            }
        }
        self.window_start = Some(now);
    }
}

/// A node's connection: the bus plus its counters.
pub struct Port<B> {
    pub bus: B,
    pub counters: BusCounters,
    pub node: u8,
    consecutive_errors: u32,
    flood: FloodWatch,
    /// An id that started flooding, not yet taken by [`Port::take_flood`].
    flooding: Option<u16>,
    /// When a flood was last seen.
    flooded_at: Option<tokio::time::Instant>,
}

impl<B: CanBus> Port<B> {
    pub fn new(bus: B, node: u8) -> Self {
        Self {
            bus,
            counters: BusCounters::default(),
            node,
            consecutive_errors: 0,
            flood: FloodWatch::default(),
            flooding: None,
            flooded_at: None,
        }
    }

    /// Whether an id flooded the bus within `window` (the bus is saturated: housekeeping
    /// traffic waits).
    pub fn flooded_within(&self, window: std::time::Duration) -> bool {
        self.flooded_at.is_some_and(|t| t.elapsed() <= window)
    }

    /// The id that started flooding the bus since the last call, if one did.
    pub fn take_flood(&mut self) -> Option<u16> {
        self.flooding.take()
    }

    /// Next message of our protocol; `Ok(None)` when a frame was dropped (and counted).
    pub async fn recv(&mut self) -> Result<Option<Message>, BusError> {
        Ok(self.recv_timed().await?.map(|(m, _)| m))
    }

    /// As [`Port::recv`], with the instant the frame arrived on this host.
    pub async fn recv_timed(&mut self) -> Result<Option<(Message, std::time::Instant)>, BusError> {
        let got = self.bus.recv_arrival().await;
        if !matches!(got, Err(BusError::Io(_))) {
            self.consecutive_errors = 0;
        }
        match got {
            Ok((frame, arrived)) => {
                self.counters.received += 1;
                let m = self.decode(&frame);
                let sync = matches!(m, Some(Message::Sync { .. }));
                if let Some(id) = self
                    .flood
                    .frame(frame.id, sync, tokio::time::Instant::now())
                {
                    self.counters.floods += 1;
                    // A long flood is named at 1, 2, 4, … cycles: a log that floods helps no one.
                    if self.counters.floods.is_power_of_two() {
                        tracing::warn!(
                            node = self.node,
                            cycles = self.counters.floods,
                            "id {id:#05X} is flooding the bus (over {FLOOD_FRAMES_PER_CYCLE} frames in a cycle)"
                        );
                    }
                    self.flooding = Some(id);
                    self.flooded_at = Some(tokio::time::Instant::now());
                }
                Ok(m.map(|m| (m, arrived)))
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
                    if matches!(msg, Message::Sync { .. }) {
                        // The SYNC producer never hears its own SYNC (a CAN socket does not
                        // receive what it sent): the cycle it starts is its window, or a
                        // stepped run, many cycles within `MAX_WINDOW`, reads as a flood.
                        self.flood.new_window(tokio::time::Instant::now());
                    }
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

/// SYNC cycles compare modulo 2³²: `a` is after `b` if it is less than half the range ahead.
pub fn cycle_after(a: u32, b: u32) -> bool {
    a != b && a.wrapping_sub(b) < u32::MAX / 2
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flood_watch_names_an_id_once_per_window_and_resets_on_sync() {
        let t0 = tokio::time::Instant::now();
        let mut w = FloodWatch::default();
        let limit = FLOOD_FRAMES_PER_CYCLE;
        // A node's normal traffic, many ids a few times a cycle, never floods.
        for cycle in 0..100 {
            for id in 0x20..0x60u16 {
                for _ in 0..3 {
                    assert_eq!(w.frame(id, false, t0), None);
                }
            }
            assert_eq!(w.frame(0x001, true, t0), None, "cycle {cycle}");
        }
        let named: Vec<_> = (0..3 * limit)
            .filter_map(|_| w.frame(0x07F, false, t0))
            .collect();
        assert_eq!(named, [0x07F], "named once, at frame {}", limit + 1);
        w.frame(0x001, true, t0);
        let again = (0..=limit)
            .filter_map(|_| w.frame(0x07F, false, t0))
            .count();
        assert_eq!(again, 1, "and again in the next cycle it floods");
        // Without SYNC the window is cut at MAX_WINDOW: ten heartbeats a second never add up.
        let mut quiet = FloodWatch::default();
        for k in 0..1000u32 {
            let at = t0 + std::time::Duration::from_millis(u64::from(k) * 100);
            assert_eq!(quiet.frame(0x023, false, at), None);
        }
        // Out-of-range ids (a bus handing more than 11 bits) are not counted, not a panic.
        assert_eq!(w.frame(u16::MAX, false, t0), None);
    }

    #[test]
    fn cycles_compare_across_wrap() {
        assert!(cycle_after(1, u32::MAX));
        assert!(!cycle_after(u32::MAX, 1));
        assert!(!cycle_after(5, 5));
    }
}
