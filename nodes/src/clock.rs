//! The time a node's supervision runs on.
//!
//! On the mount every node reads the monotonic clock: a node that stops hearing its peers for
//! its timeout faults, whatever the reason. In the simulator the plant, the nodes and their
//! supervision are one world, and a stall of the host process (a loaded machine, a VM without
//! acceleration, a debugger, Ctrl-Z) must pause that world, not fault it: they read a
//! [`WorldClock`], which stands still while the process does not run.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, PoisonError};
use std::time::Duration;

use tokio::time::Instant;

/// Which clock a node's shell reads.
#[derive(Debug, Clone, Copy, Default)]
pub enum NodeClock {
    /// The monotonic clock (tokio's, so tests may pause it): deployed nodes.
    #[default]
    Monotonic,
    /// The simulated world's clock, shared by every node of the process.
    World(&'static WorldClock),
}

impl PartialEq for NodeClock {
    fn eq(&self, other: &Self) -> bool {
        match (self, other) {
            (NodeClock::Monotonic, NodeClock::Monotonic) => true,
            (NodeClock::World(a), NodeClock::World(b)) => std::ptr::eq(*a, *b),
            _ => false,
        }
    }
}

impl NodeClock {
    pub fn now(self) -> Instant {
        match self {
            NodeClock::Monotonic => Instant::now(),
            NodeClock::World(w) => w.now(),
        }
    }

    /// The monotonic instant at which this clock reads `at`, as far as is known now (a stall
    /// before then moves it later; a timer that fires early finds it not yet due).
    pub fn real_instant(self, at: Instant) -> Instant {
        match self {
            NodeClock::Monotonic => at,
            NodeClock::World(w) => {
                let ahead = at.saturating_duration_since(w.now());
                Instant::now() + ahead
            }
        }
    }
}

/// The simulated world's time: the monotonic clock, except that a gap between two readings
/// longer than `max_step` counts as `max_step` (the rest is a stall, counted). Every node
/// reads it at least once a SYNC period, so in a running process no gap comes near `max_step`;
/// one that does means nothing of the process ran, and for the world nothing happened either.
///
/// Only the nodes' threads (real-time) take its lock; [`WorldClock::stalls`] reads a copy kept
/// in atomics, so a status line of normal priority never holds the lock they wait on.
#[derive(Debug)]
pub struct WorldClock {
    max_step: Duration,
    state: Mutex<WorldState>,
    seen: StallCounters,
}

#[derive(Debug)]
struct WorldState {
    epoch: Instant,
    last_real: Instant,
    world: Duration,
}

/// [`Stalls`] in atomics (nanoseconds).
#[derive(Debug, Default)]
struct StallCounters {
    count: AtomicU64,
    total: AtomicU64,
    longest: AtomicU64,
    last_at: AtomicU64,
    last_gap: AtomicU64,
}

fn nanos(d: Duration) -> u64 {
    d.as_nanos().min(u128::from(u64::MAX)) as u64
}

/// The stalls a world clock absorbed (durations serialised as seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Stalls {
    pub count: u64,
    /// Real time the world did not see, in all.
    #[serde(serialize_with = "seconds")]
    pub total: Duration,
    /// The longest gap between two readings.
    #[serde(serialize_with = "seconds")]
    pub longest: Duration,
    /// The latest stall: how long after the clock's start it ended (real time), and how long
    /// it was.
    #[serde(serialize_with = "seconds_pair")]
    pub last: Option<(Duration, Duration)>,
}

fn seconds<S: serde::Serializer>(d: &Duration, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_f64(d.as_secs_f64())
}

fn seconds_pair<S: serde::Serializer>(
    d: &Option<(Duration, Duration)>,
    s: S,
) -> Result<S::Ok, S::Error> {
    use serde::Serialize;
    d.map(|(a, b)| (a.as_secs_f64(), b.as_secs_f64()))
        .serialize(s)
}

impl WorldClock {
    pub fn new(max_step: Duration) -> Self {
        let now = Instant::now();
        Self {
            max_step,
            state: Mutex::new(WorldState {
                epoch: now,
                last_real: now,
                world: Duration::ZERO,
            }),
            seen: StallCounters::default(),
        }
    }

    /// A world clock for the rest of the process (the nodes' timing configuration is `Copy`
    /// and outlives any one task).
    pub fn leaked(max_step: Duration) -> &'static WorldClock {
        Box::leak(Box::new(Self::new(max_step)))
    }

    fn state(&self) -> std::sync::MutexGuard<'_, WorldState> {
        // Held for a few arithmetic operations; a panic elsewhere cannot leave it torn.
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    pub fn now(&self) -> Instant {
        let real = Instant::now();
        let mut s = self.state();
        let gap = real.saturating_duration_since(s.last_real);
        if gap > self.max_step {
            let at = real.saturating_duration_since(s.epoch);
            let c = &self.seen;
            c.count.fetch_add(1, Ordering::Relaxed);
            c.total
                .fetch_add(nanos(gap - self.max_step), Ordering::Relaxed);
            c.longest.fetch_max(nanos(gap), Ordering::Relaxed);
            c.last_at.store(nanos(at), Ordering::Relaxed);
            c.last_gap.store(nanos(gap), Ordering::Relaxed);
            s.world += self.max_step;
        } else {
            s.world += gap;
        }
        s.last_real = real;
        s.epoch + s.world
    }

    /// The stalls so far (lock-free: any thread may ask).
    pub fn stalls(&self) -> Stalls {
        let c = &self.seen;
        let count = c.count.load(Ordering::Relaxed);
        let ns = |a: &AtomicU64| Duration::from_nanos(a.load(Ordering::Relaxed));
        Stalls {
            count,
            total: ns(&c.total),
            longest: ns(&c.longest),
            last: (count > 0).then(|| (ns(&c.last_at), ns(&c.last_gap))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn a_stall_counts_as_one_step_and_is_reported() {
        let w = WorldClock::new(Duration::from_millis(50));
        let t0 = w.now();
        for _ in 0..100 {
            tokio::time::advance(Duration::from_millis(10)).await;
            w.now();
        }
        assert_eq!(
            w.now() - t0,
            Duration::from_secs(1),
            "ordinary readings keep real time"
        );
        assert_eq!(w.stalls().count, 0);
        // Nothing read the clock for 300 ms: the world moved 50 ms.
        tokio::time::advance(Duration::from_millis(300)).await;
        assert_eq!(w.now() - t0, Duration::from_millis(1050));
        let s = w.stalls();
        assert_eq!(s.count, 1);
        assert_eq!(s.total, Duration::from_millis(250));
        assert_eq!(s.longest, Duration::from_millis(300));
        assert_eq!(
            s.last,
            Some((Duration::from_millis(1300), Duration::from_millis(300)))
        );
    }

    #[tokio::test(start_paused = true)]
    async fn a_timer_set_in_world_time_lands_after_a_stall() {
        let w: &'static WorldClock = WorldClock::leaked(Duration::from_millis(50));
        let clock = NodeClock::World(w);
        let due = clock.now() + Duration::from_millis(100);
        tokio::time::advance(Duration::from_millis(500)).await;
        // The world is 50 ms on; its 100 ms mark is 50 ms of real time away.
        assert_eq!(
            clock.real_instant(due) - Instant::now(),
            Duration::from_millis(50)
        );
        assert_eq!(
            NodeClock::Monotonic.real_instant(due),
            due,
            "the monotonic clock is its own real time"
        );
    }
}
