//! A rate people can read from a quantised position.
//!
//! At sidereal rate (0.00418 °/s) the 101 600-count encoder moves one count (0.00354°) every
//! 0.85 s, so a per-period difference reads 0 most periods and 0.354 °/s on the others. The rate
//! shown to a person is instead the least-squares slope of the position over a window long
//! enough to hold several counts of motion: short while slewing (it follows a slew's ramps),
//! up to `max_window_s` while tracking.

use std::collections::VecDeque;

/// The shortest window, s: a fast slew crosses 20 counts in a few periods, too few readings
/// for a slope (at 4 °/s, 0.25 s hold 280 counts).
pub const MIN_WINDOW_S: f64 = 0.25;

/// The longest window a rate shown to people is taken over: 12 counts at sidereal rate.
pub const DISPLAY_WINDOW_S: f64 = 10.0;
/// One count of the mount's encoders (Gurley 9x20, 101 600 counts/rev), for clients that size
/// a window without the configuration (it only sizes the window).
pub const MOUNT_COUNT_DEG: f64 = 360.0 / 101_600.0;

#[derive(Debug, Clone)]
pub struct WindowedRate {
    samples: VecDeque<(f64, f64)>,
    max_window_s: f64,
    /// Motion, deg, that makes a window long enough.
    enough_deg: f64,
}

impl WindowedRate {
    /// `count_deg`: one encoder count; the window holds at least 20 of them and
    /// [`MIN_WINDOW_S`], or is `max_window_s` long.
    pub fn new(count_deg: f64, max_window_s: f64) -> Self {
        Self {
            samples: VecDeque::new(),
            max_window_s: max_window_s.max(0.0),
            enough_deg: 20.0 * count_deg.abs(),
        }
    }

    /// One position reading at time `t_s`. Readings out of time order, or not finite, restart
    /// the window (a restarted stack's clock).
    pub fn push(&mut self, t_s: f64, position_deg: f64) {
        if !(t_s.is_finite() && position_deg.is_finite()) {
            self.samples.clear();
            return;
        }
        if self.samples.back().is_some_and(|(t, _)| t_s <= *t) {
            self.samples.clear();
        }
        self.samples.push_back((t_s, position_deg));
        while self
            .samples
            .front()
            .is_some_and(|(t, _)| t_s - t > self.max_window_s)
        {
            self.samples.pop_front();
        }
    }

    /// deg/s over the shortest recent window holding enough motion (all samples otherwise);
    /// `None` before two readings.
    pub fn rate(&self) -> Option<f64> {
        let (t_end, p_end) = *self.samples.back()?;
        // The newest sample far enough back in position starts the window.
        let start = self
            .samples
            .iter()
            .rposition(|(t, p)| (p_end - p).abs() >= self.enough_deg && t_end - t >= MIN_WINDOW_S)
            .unwrap_or(0);
        let window = self.samples.range(start..).copied();
        crate::metrics::least_squares_line(window).map(|(slope, ..)| slope)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const COUNT: f64 = 360.0 / 101_600.0;
    const SIDEREAL_DEG_S: f64 = 15.041_067 / 3600.0;

    fn quantised(p: f64) -> f64 {
        (p / COUNT).round() * COUNT
    }

    #[test]
    fn sidereal_tracking_reads_sidereal_from_a_quantised_encoder() {
        let mut r = WindowedRate::new(COUNT, 10.0);
        let mut worst_raw: f64 = 0.0;
        let mut prev = quantised(0.0);
        for k in 1..=3000 {
            let t = f64::from(k) * 0.01;
            let p = quantised(30.0 + SIDEREAL_DEG_S * t);
            worst_raw = worst_raw.max(((p - prev) / 0.01 - SIDEREAL_DEG_S).abs());
            prev = p;
            r.push(t, p);
        }
        let rate = r.rate().expect("rate");
        assert!(
            (rate / SIDEREAL_DEG_S - 1.0).abs() < 0.02,
            "{rate} vs {SIDEREAL_DEG_S}"
        );
        // What a per-period difference shows instead: off by the whole rate and more.
        assert!(worst_raw > 50.0 * SIDEREAL_DEG_S);
    }

    #[test]
    fn a_slew_is_followed_within_a_short_window() {
        let mut r = WindowedRate::new(COUNT, 10.0);
        // Tracking for 10 s, then 4 °/s.
        for k in 0..1000 {
            let t = f64::from(k) * 0.01;
            r.push(t, quantised(SIDEREAL_DEG_S * t));
        }
        let p0 = SIDEREAL_DEG_S * 10.0;
        for k in 0..50 {
            let t = 10.0 + f64::from(k) * 0.01;
            r.push(t, quantised(p0 + 4.0 * (t - 10.0)));
        }
        let rate = r.rate().expect("rate");
        assert!((rate - 4.0).abs() < 0.05, "{rate}");
    }

    #[test]
    fn too_few_or_bad_readings_give_none_or_restart() {
        let mut r = WindowedRate::new(COUNT, 10.0);
        assert_eq!(r.rate(), None);
        r.push(1.0, 5.0);
        assert_eq!(r.rate(), None);
        r.push(2.0, 6.0);
        assert_eq!(r.rate(), Some(1.0));
        r.push(f64::NAN, 1.0);
        assert_eq!(r.rate(), None);
        r.push(3.0, 0.0);
        r.push(1.0, 0.0);
        assert_eq!(r.rate(), None, "time went back: restarted");
        r.push(1.5, 1.0);
        assert_eq!(r.rate(), Some(2.0));
        // At rest: zero, not nothing.
        let mut still = WindowedRate::new(COUNT, 1.0);
        for k in 0..300 {
            still.push(f64::from(k) * 0.01, 12.0);
        }
        assert_eq!(still.rate(), Some(0.0));
    }
}
