//! Where the axes are, as the mount reckons them from its controllers' telemetry: the raw
//! loop positions, and for reporting the position reference plus the encoders' smoothed
//! residual against it. The raw reading is quantised (12.76″ counts) and dithers by a count or
//! two as the loop tracks; the residual's mean is what the tube does, so a real following
//! error still shows (within a second) while the quantisation noise averages out.

/// Time constant of the residual's smoothing, s.
pub(super) const RESIDUAL_TAU_S: f64 = 1.0;

#[derive(Debug, Clone, Default)]
pub(super) struct AxisReckoning {
    /// Loop positions from the controllers' telemetry, deg.
    measured: [Option<f64>; 2],
    /// The position reference of the last update (loop positions), if there was one.
    reference: Option<[f64; 2]>,
    residual: [f64; 2],
    last_t: f64,
}

impl AxisReckoning {
    /// A controller's telemetry: axis `k` is at `deg` (loop position).
    pub(super) fn on_position(&mut self, k: usize, deg: f64) {
        if let Some(m) = self.measured.get_mut(k) {
            *m = Some(deg);
        }
    }

    /// Each axis' last reading, deg.
    pub(super) fn measured(&self) -> [Option<f64>; 2] {
        self.measured
    }

    /// Both axes' last readings, once both have reported.
    pub(super) fn both(&self) -> Option<[f64; 2]> {
        Some([self.measured[0]?, self.measured[1]?])
    }

    /// The cycle at `t`: the position reference the axes follow, or `None` where they follow
    /// none (slews, manual moves), which restarts the smoothing.
    pub(super) fn update(&mut self, t: f64, reference: Option<[f64; 2]>) {
        let dt = (t - self.last_t).clamp(0.0, 1.0);
        self.last_t = t;
        match (reference, self.both()) {
            (Some(r), Some(m)) => {
                // A new reference takes the residual as it is; then it is smoothed.
                let k = if self.reference.is_some() {
                    1.0 - (-dt / RESIDUAL_TAU_S).exp()
                } else {
                    1.0
                };
                for i in 0..2 {
                    self.residual[i] += k * ((m[i] - r[i]) - self.residual[i]);
                }
                self.reference = Some(r);
            }
            _ => self.reference = None,
        }
    }

    /// Where the axes are, for reporting: reference plus smoothed residual, or the raw
    /// readings without a reference.
    pub(super) fn estimate(&self) -> Option<[f64; 2]> {
        let raw = self.both()?;
        Some(match self.reference {
            Some(r) => [r[0] + self.residual[0], r[1] + self.residual[1]],
            None => raw,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const COUNT_DEG: f64 = 360.0 / 101_600.0;

    #[test]
    fn nothing_is_reckoned_before_both_axes_report() {
        let mut r = AxisReckoning::default();
        r.on_position(0, 10.0);
        r.update(0.0, Some([10.0, 20.0]));
        assert_eq!(r.estimate(), None);
        r.on_position(1, 20.0);
        assert_eq!(r.estimate(), Some([10.0, 20.0]));
        r.on_position(7, 1.0); // not an axis: ignored
        assert_eq!(r.both(), Some([10.0, 20.0]));
    }

    #[test]
    fn a_reading_dithering_by_a_count_reports_the_mean_and_a_real_offset_shows_in_a_second() {
        let mut r = AxisReckoning::default();
        let reference = [10.0, 20.0];
        // The encoder dithers between two counts around the reference, at 100 Hz for 5 s.
        for n in 0..500 {
            let t = n as f64 * 0.01;
            let dither = if n % 2 == 0 { 0.5 } else { -0.5 } * COUNT_DEG;
            r.on_position(0, reference[0] + dither);
            r.on_position(1, reference[1] - dither);
            r.update(t, Some(reference));
        }
        let e = r.estimate().expect("reckoned");
        assert!(
            (e[0] - reference[0]).abs() < 0.05 * COUNT_DEG,
            "{}",
            e[0] - reference[0]
        );
        // The tube lags by 10″: after 3 τ the report shows 95 % of it.
        let lag = 10.0 / 3600.0;
        for n in 500..800 {
            r.on_position(0, reference[0] - lag);
            r.update(n as f64 * 0.01, Some(reference));
        }
        let e = r.estimate().expect("reckoned");
        let shown = (reference[0] - e[0]) / lag;
        assert!((0.94..=0.96).contains(&shown), "{shown}");
    }

    #[test]
    fn without_a_reference_it_reports_the_raw_reading_and_starts_afresh_after() {
        let mut r = AxisReckoning::default();
        r.on_position(0, 1.0);
        r.on_position(1, 2.0);
        r.update(0.0, Some([0.0, 0.0]));
        r.update(0.01, None);
        assert_eq!(r.estimate(), Some([1.0, 2.0]));
        // A new reference takes the residual whole, not smoothed from the old one.
        r.update(0.02, Some([0.5, 2.0]));
        assert_eq!(r.estimate(), Some([1.0, 2.0]));
    }
}
