//! Timing measured in every node, always on: how late a node woke for its SYNC, how long its
//! handlers ran, and how long the cycle's path took (SYNC → drive command). Each is a
//! [`TimingHistogram`] in fixed memory with tail quantiles, in the node's report, on the bus
//! ([`torus_protocol::Message::NodeTiming`]) and, through the bridge, on the campus network.

use std::time::Duration;

use torus_protocol::can::TimingMetric;

/// Values below this many nanoseconds have a bucket each.
const LINEAR: u64 = 64;
/// Buckets per octave above [`LINEAR`]: each is at most 1/32 (3.1 %) of its value wide.
const PER_OCTAVE: u64 = 32;
/// Octaves kept above [`LINEAR`]: up to 2⁴⁰ ns (18 minutes); longer lands in the last bucket.
const OCTAVES: u64 = 34;
const BUCKETS: usize = (LINEAR + PER_OCTAVE * OCTAVES) as usize;

/// A histogram of durations with 3 % resolution from 64 ns to 18 minutes (exact below 64 ns):
/// about 9 kB allocated once, O(1) to record, nothing allocated afterwards. The maximum is
/// kept exactly; so is the count of samples over the budget.
#[derive(Clone)]
pub struct TimingHistogram {
    buckets: Box<[u64]>,
    count: u64,
    max_ns: u64,
    budget_ns: u64,
    over_budget: u64,
}

impl std::fmt::Debug for TimingHistogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TimingHistogram")
            .field("summary", &self.summary())
            .finish()
    }
}

fn bucket_of(ns: u64) -> usize {
    if ns < LINEAR {
        return ns as usize;
    }
    // The octave [2^e, 2^(e+1)) with e ≥ 6, and where in it, in 32 steps.
    let e = u64::from(63 - ns.leading_zeros());
    if e - 6 >= OCTAVES {
        return BUCKETS - 1;
    }
    let step = (ns >> (e - 5)) - PER_OCTAVE;
    (LINEAR + (e - 6) * PER_OCTAVE + step) as usize
}

/// The largest value bucket `i` holds (what a quantile landing in it reports: never less
/// than the truth).
fn upper_edge(i: usize) -> u64 {
    let i = i as u64;
    if i < LINEAR {
        return i;
    }
    let (octave, step) = ((i - LINEAR) / PER_OCTAVE, (i - LINEAR) % PER_OCTAVE);
    let e = octave + 6;
    ((PER_OCTAVE + step + 1) << (e - 5)) - 1
}

impl TimingHistogram {
    /// An empty histogram counting samples over `budget` (none when zero).
    pub fn new(budget: Duration) -> Self {
        Self {
            buckets: vec![0; BUCKETS].into_boxed_slice(),
            count: 0,
            max_ns: 0,
            budget_ns: budget.as_nanos().min(u128::from(u64::MAX)) as u64,
            over_budget: 0,
        }
    }

    /// Record one sample; returns whether it was over the budget.
    pub fn record(&mut self, d: Duration) -> bool {
        let ns = d.as_nanos().min(u128::from(u64::MAX)) as u64;
        if let Some(b) = self.buckets.get_mut(bucket_of(ns)) {
            *b = b.saturating_add(1);
        }
        self.count += 1;
        self.max_ns = self.max_ns.max(ns);
        let over = self.budget_ns > 0 && ns > self.budget_ns;
        if over {
            self.over_budget += 1;
        }
        over
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn over_budget(&self) -> u64 {
        self.over_budget
    }

    /// The value at quantile `q` (0..=1): the upper edge of its bucket, at most the maximum.
    pub fn quantile(&self, q: f64) -> Option<Duration> {
        if self.count == 0 {
            return None;
        }
        let target = ((self.count as f64) * q.clamp(0.0, 1.0)).ceil().max(1.0) as u64;
        let mut seen = 0u64;
        for (i, n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= target {
                return Some(Duration::from_nanos(upper_edge(i).min(self.max_ns)));
            }
        }
        Some(Duration::from_nanos(self.max_ns))
    }

    pub fn max(&self) -> Option<Duration> {
        (self.count > 0).then(|| Duration::from_nanos(self.max_ns))
    }

    pub fn summary(&self) -> TimingSummary {
        let us = |d: Option<Duration>| d.map(|d| d.as_secs_f64() * 1e6);
        TimingSummary {
            n: self.count,
            p50_us: us(self.quantile(0.5)),
            p99_us: us(self.quantile(0.99)),
            p999_us: us(self.quantile(0.999)),
            p9999_us: us(self.quantile(0.9999)),
            max_us: us(self.max()),
            over_budget: self.over_budget,
        }
    }
}

/// A histogram's figures, µs (`None` before the first sample).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TimingSummary {
    pub n: u64,
    pub p50_us: Option<f64>,
    pub p99_us: Option<f64>,
    pub p999_us: Option<f64>,
    pub p9999_us: Option<f64>,
    pub max_us: Option<f64>,
    /// Samples over the node's cycle budget (`[realtime] cycle_budget_us`).
    pub over_budget: u64,
}

/// Every timing a node keeps.
#[derive(Debug, Clone)]
pub struct NodeTiming {
    /// SYNC received (the bus's time of arrival) → the node's handler running; for the SYNC
    /// producer, its timer's due time → the SYNC going out.
    pub wake: TimingHistogram,
    /// A handler's run, from the event to its last effect carried out.
    pub run: TimingHistogram,
    /// SYNC received → this node's part of the cycle done: the controller's drive command
    /// sent, the driver's command applied (the whole path SYNC → sample → controller → drive).
    pub cycle: TimingHistogram,
    pub budget: Duration,
}

impl NodeTiming {
    pub fn new(budget: Duration) -> Self {
        Self {
            wake: TimingHistogram::new(budget),
            run: TimingHistogram::new(budget),
            cycle: TimingHistogram::new(budget),
            budget,
        }
    }

    pub fn metric(&self, m: TimingMetric) -> &TimingHistogram {
        match m {
            TimingMetric::Wake => &self.wake,
            TimingMetric::Run => &self.run,
            TimingMetric::Cycle => &self.cycle,
        }
    }

    pub fn metric_mut(&mut self, m: TimingMetric) -> &mut TimingHistogram {
        match m {
            TimingMetric::Wake => &mut self.wake,
            TimingMetric::Run => &mut self.run,
            TimingMetric::Cycle => &mut self.cycle,
        }
    }

    pub fn report(&self) -> TimingReport {
        TimingReport {
            budget_us: self.budget.as_secs_f64() * 1e6,
            wake: self.wake.summary(),
            run: self.run.summary(),
            cycle: self.cycle.summary(),
        }
    }
}

/// A node's timings as its report (and `torus rt check`) shows them.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TimingReport {
    pub budget_us: f64,
    pub wake: TimingSummary,
    pub run: TimingSummary,
    pub cycle: TimingSummary,
}

impl TimingReport {
    pub fn metric(&self, m: TimingMetric) -> &TimingSummary {
        match m {
            TimingMetric::Wake => &self.wake,
            TimingMetric::Run => &self.run,
            TimingMetric::Cycle => &self.cycle,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_cover_every_value_in_order_and_edges_bound_them() {
        let mut last = 0;
        for ns in (0..200_000u64).chain([1 << 20, 1 << 30, 1 << 39, (1 << 40) - 1]) {
            let b = bucket_of(ns);
            assert!(b >= last, "{ns} ns went back to bucket {b} from {last}");
            assert!(b < BUCKETS);
            assert!(upper_edge(b) >= ns, "{ns} ns above its bucket's edge");
            // At most 1/32 of the value wide above the linear range.
            if ns >= LINEAR {
                let width = upper_edge(b) - ns;
                assert!(
                    width * 32 <= ns,
                    "{ns} ns: bucket {b} reaches {}",
                    upper_edge(b)
                );
            }
            last = b;
        }
        // Beyond the range: the last bucket, never out of bounds.
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
        assert_eq!(bucket_of(1 << 50), BUCKETS - 1);
    }

    #[test]
    fn quantiles_of_a_known_distribution() {
        let mut h = TimingHistogram::new(Duration::from_micros(500));
        // 1..=10 000 µs: p50 5 000, p99 9 900, p99.9 9 990, p99.99 9 999, max 10 000.
        for us in 1..=10_000u64 {
            h.record(Duration::from_micros(us));
        }
        let s = h.summary();
        let near = |got: Option<f64>, want: f64| {
            let got = got.expect("a value");
            assert!(
                got >= want && got <= want * 1.032,
                "{got} µs for {want} µs (3.2 % resolution, never below)"
            );
        };
        near(s.p50_us, 5_000.0);
        near(s.p99_us, 9_900.0);
        near(s.p999_us, 9_990.0);
        near(s.p9999_us, 9_999.0);
        assert_eq!(s.max_us, Some(10_000.0));
        assert_eq!(s.n, 10_000);
        assert_eq!(s.over_budget, 9_500, "501..=10 000 µs are over 500 µs");
    }

    #[test]
    fn small_values_are_exact_and_the_tail_is_the_maximum() {
        let mut h = TimingHistogram::new(Duration::ZERO);
        for _ in 0..9_999 {
            h.record(Duration::from_nanos(40));
        }
        // One stall in ten thousand: p99.99 still 40 ns, the maximum tells the stall.
        assert!(
            !h.record(Duration::from_millis(310)),
            "no budget, never over"
        );
        let s = h.summary();
        assert_eq!(s.p50_us, Some(0.04));
        assert_eq!(s.p9999_us, Some(0.04));
        assert_eq!(s.max_us, Some(310_000.0));
        assert_eq!(s.over_budget, 0);
        assert_eq!(TimingHistogram::new(Duration::ZERO).summary().p50_us, None);
    }

    #[test]
    fn memory_is_fixed() {
        let mut h = TimingHistogram::new(Duration::from_millis(1));
        let before = h.buckets.len();
        for k in 0..64 {
            h.record(Duration::from_nanos(1u64 << k.min(63)));
        }
        h.record(Duration::MAX);
        assert_eq!(h.buckets.len(), before);
        assert_eq!(before, BUCKETS);
        assert!(std::mem::size_of_val(&*h.buckets) < 10_000);
    }
}
