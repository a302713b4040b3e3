//! What an axis controller derives from its encoder samples: the angle, a velocity, and the
//! angle measurement a filter can use.
//!
//! Each sample is whole counts, and optionally the time from the last count edge to the sample
//! (an interface with a counter-timer latches it). With edge times the velocity is the M/T
//! measurement: the angle between two edges ÷ the time between them. That is exact up to the
//! timer's resolution. A count difference over one period is off by up to a count: 0.35 deg/s
//! with the Gurley encoder at 10 ms, 3.5 % of the paper's 10 deg/s step. Below a count per
//! period, and without edge times, the velocity is the count difference.

/// The angle a filter measures: the count's centre, or, when an edge was crossed since the
/// previous sample, the edge itself at a known time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderAngle {
    /// Counts × degrees per count (the centre of the count: encoders report nearest counts).
    pub angle_deg: f64,
    pub edge: Option<EdgeCrossing>,
}

/// The angle was `angle_deg + offset_deg` exactly, `age_s` before the sample: the edge lies half
/// a count below a count the axis rose onto, half a count above one it fell onto.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeCrossing {
    pub age_s: f64,
    pub offset_deg: f64,
}

/// One processed sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderEstimate {
    pub angle: EncoderAngle,
    pub velocity_deg_s: f64,
    /// The velocity came from two edge times (M/T), not a count difference.
    pub velocity_timed: bool,
}

/// Turns samples into angle and velocity. Time is counted in samples (`ts` each).
#[derive(Debug, Clone, PartialEq)]
pub struct EncoderTracker {
    deg_per_count: f64,
    ts: f64,
    now_s: f64,
    prev_total: Option<i64>,
    /// The edge crossed in the previous sample interval: when (s, on this tracker's clock),
    /// and where (deg).
    prev_edge: Option<(f64, f64)>,
}

impl EncoderTracker {
    pub fn new(deg_per_count: f64, ts: f64) -> Self {
        Self {
            deg_per_count,
            ts,
            now_s: 0.0,
            prev_total: None,
            prev_edge: None,
        }
    }

    /// A sample `steps` periods after the previous one (1 normally, more after a lost one):
    /// `total` counts since power-up, and the edge age if the interface timed one.
    pub fn update(&mut self, total: i64, steps: u32, edge_age_s: Option<f64>) -> EncoderEstimate {
        let q = self.deg_per_count;
        let span = f64::from(steps.max(1)) * self.ts;
        self.now_s += span;
        let angle_deg = total as f64 * q;
        let dc = self.prev_total.map(|p| total - p);
        // An edge crossed since the previous sample (its age is shorter than the interval)
        // onto a new count: its side is known from the direction.
        let edge = match (edge_age_s, dc) {
            (Some(a), Some(dc)) if a.is_finite() && (0.0..span).contains(&a) && dc != 0 => {
                Some(EdgeCrossing {
                    age_s: a,
                    offset_deg: -0.5 * q * dc.signum() as f64,
                })
            }
            _ => None,
        };
        let this_edge = edge.map(|e| (self.now_s - e.age_s, angle_deg + e.offset_deg));
        // M/T needs an edge in each of the last two intervals: the two edges then bound about
        // one period, and successive windows tile the time, so the velocity integrates to the
        // motion as a count difference does. Slower than a count per period, count differences
        // it is (their average is right; a velocity held between rare edges would lag).
        let timed = match (self.prev_edge, this_edge) {
            (Some((t0, p0)), Some((t1, p1))) if t1 > t0 => Some((p1 - p0) / (t1 - t0)),
            _ => None,
        };
        self.prev_edge = this_edge;
        self.prev_total = Some(total);
        let velocity_deg_s = match (timed, dc) {
            (Some(v), _) => v,
            (None, Some(d)) => d as f64 * q / span,
            (None, None) => 0.0,
        };
        EncoderEstimate {
            angle: EncoderAngle { angle_deg, edge },
            velocity_deg_s,
            velocity_timed: timed.is_some(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const Q: f64 = 360.0 / 101_600.0;
    const TS: f64 = 0.01;

    /// Samples of a steady motion at `v` deg/s from angle 0, with edge ages, as the interface
    /// reports them (nearest counts: edges at ±½ count).
    fn sample(v: f64, k: u32) -> (i64, Option<f64>) {
        let t = f64::from(k) * TS;
        let p = v * t;
        let c = (p / Q).round();
        if c == 0.0 {
            return (0, None);
        }
        let edge = (c - 0.5 * v.signum()) * Q;
        (c as i64, Some(t - edge / v))
    }

    #[test]
    fn steady_motion_above_a_count_per_period_is_measured_exactly() {
        for v in [10.0, 1.0, -3.0, 0.4] {
            let mut e = EncoderTracker::new(Q, TS);
            let mut worst: f64 = 0.0;
            for k in 0..300 {
                let (c, age) = sample(v, k);
                let est = e.update(c, 1, age);
                if k > 100 {
                    assert!(est.velocity_timed, "{v}: timed at {k}");
                    let side = est.angle.edge.expect("an edge every period").offset_deg;
                    assert_eq!(side, -0.5 * Q * v.signum());
                    worst = worst.max((est.velocity_deg_s - v).abs());
                }
            }
            assert!(worst < 1e-9 * v.abs(), "{v}: {worst}");
        }
    }

    #[test]
    fn slower_motion_falls_back_to_count_differences_that_average_right() {
        let v = 0.02;
        let mut e = EncoderTracker::new(Q, TS);
        let mut sum = 0.0;
        for k in 0..3001 {
            let (c, age) = sample(v, k);
            let est = e.update(c, 1, age);
            assert!(!est.velocity_timed);
            sum += est.velocity_deg_s * TS;
        }
        // The velocities integrate to the counted motion: within a count of v·t.
        assert!((sum - v * 30.0).abs() <= Q, "{sum}");
    }

    #[test]
    fn count_differences_without_edge_times() {
        let mut e = EncoderTracker::new(Q, TS);
        let mut spread: f64 = 0.0;
        for k in 0..200 {
            let (c, _) = sample(10.0, k);
            let est = e.update(c, 1, None);
            assert!(!est.velocity_timed && est.angle.edge.is_none());
            if k > 0 {
                spread = spread.max((est.velocity_deg_s - 10.0).abs());
            }
        }
        // Off by up to a count per period: 0.35 deg/s.
        assert!(spread > 0.2 && spread < Q / TS + 1e-9, "{spread}");
    }

    /// Dither across one edge: up onto count 1, back down onto 0, up again. Both crossings
    /// are the same place, so the axis has not moved between them.
    #[test]
    fn crossing_one_edge_back_and_forth_is_no_motion() {
        let mut e = EncoderTracker::new(Q, TS);
        e.update(0, 1, None);
        let up = e.update(1, 1, Some(0.004));
        assert_eq!(up.angle.edge.map(|x| x.offset_deg), Some(-0.5 * Q));
        let down = e.update(0, 1, Some(0.002));
        assert_eq!(down.angle.edge.map(|x| x.offset_deg), Some(0.5 * Q));
        assert!(down.velocity_timed);
        assert!(down.velocity_deg_s.abs() < 1e-12, "{}", down.velocity_deg_s);
        // No edge this period: the count difference (0).
        let still = e.update(0, 1, Some(0.012));
        assert!(!still.velocity_timed && still.angle.edge.is_none());
        assert_eq!(still.velocity_deg_s, 0.0);
    }
}
