//! Step-response and tracking metrics with MATLAB's definitions (`stepinfo`).
//!
//! * settling time: the last time `|y − yfinal|` is outside 2 % of `|yfinal − yinit|`
//!   (SettlingTimeThreshold 0.02), linearly interpolated between samples;
//! * rise time: first 10 % crossing to first 90 % crossing of `yfinal − yinit`, interpolated;
//! * overshoot: `100·(max excursion beyond yfinal)/|yfinal − yinit|`, ≥ 0;
//! * peak: largest `|y|`, and the time it occurs.

use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepInfo {
    pub rise_s: f64,
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub undershoot_pct: f64,
    pub peak: f64,
    pub peak_s: f64,
    #[serde(rename = "final")]
    pub final_value: f64,
}

/// Time at which the segment `(t0,y0)–(t1,y1)` reaches `level` (assumes it does).
fn cross(t0: f64, y0: f64, t1: f64, y1: f64, level: f64) -> f64 {
    if y1 == y0 {
        t1
    } else {
        t0 + (level - y0) / (y1 - y0) * (t1 - t0)
    }
}

/// MATLAB `stepinfo(y, t, yfinal, yinit)` for sampled data. `t` and `y` have equal length ≥ 2.
pub fn step_info(t: &[f64], y: &[f64], yinit: f64, yfinal: f64) -> StepInfo {
    step_info_with(t, y, yinit, yfinal, 0.02, (0.1, 0.9))
}

pub fn step_info_with(
    t: &[f64],
    y: &[f64],
    yinit: f64,
    yfinal: f64,
    settling_threshold: f64,
    rise_limits: (f64, f64),
) -> StepInfo {
    let n = t.len().min(y.len());
    let nan = StepInfo {
        rise_s: f64::NAN,
        tss_s: f64::NAN,
        overshoot_pct: f64::NAN,
        undershoot_pct: f64::NAN,
        peak: f64::NAN,
        peak_s: f64::NAN,
        final_value: yfinal,
    };
    if n < 2 {
        return nan;
    }
    let (t, y) = (&t[..n], &y[..n]);
    let delta = yfinal - yinit;
    let (peak_idx, peak) = y
        .iter()
        .enumerate()
        .map(|(i, v)| (i, v.abs()))
        .fold((0, f64::MIN), |acc, x| if x.1 > acc.1 { x } else { acc });
    if delta == 0.0 || !delta.is_finite() {
        return StepInfo {
            peak,
            peak_s: t[peak_idx],
            ..nan
        };
    }
    // Normalised response: 0 at yinit, 1 at yfinal.
    let z = |v: f64| (v - yinit) / delta;

    let band = settling_threshold;
    let last_out = (0..n).rev().find(|&i| (z(y[i]) - 1.0).abs() > band);
    let tss_s = match last_out {
        None => t[0],
        Some(i) if i + 1 >= n => f64::NAN, // never settled within the record
        Some(i) => {
            let lvl = if z(y[i]) > 1.0 {
                1.0 + band
            } else {
                1.0 - band
            };
            cross(t[i], z(y[i]), t[i + 1], z(y[i + 1]), lvl)
        }
    };

    let first_cross = |level: f64| {
        (1..n).find(|&i| z(y[i]) >= level).map(|i| {
            if z(y[i - 1]) >= level {
                t[i - 1]
            } else {
                cross(t[i - 1], z(y[i - 1]), t[i], z(y[i]), level)
            }
        })
    };
    let rise_s = match (first_cross(rise_limits.0), first_cross(rise_limits.1)) {
        (Some(a), Some(b)) => b - a,
        _ => f64::NAN,
    };

    let zmax = y.iter().map(|v| z(*v)).fold(f64::MIN, f64::max);
    let zmin = y.iter().map(|v| z(*v)).fold(f64::MAX, f64::min);
    StepInfo {
        rise_s,
        tss_s,
        overshoot_pct: 100.0 * (zmax - 1.0).max(0.0),
        undershoot_pct: 100.0 * (-zmin).max(0.0),
        peak,
        peak_s: t[peak_idx],
        final_value: yfinal,
    }
}

/// Largest `|u|`.
pub fn max_abs(u: &[f64]) -> f64 {
    u.iter().map(|x| x.abs()).fold(0.0, f64::max)
}

/// Total time with `|u|` at the limit, for samples of spacing `dt`.
pub fn time_saturated(u: &[f64], limit: f64, dt: f64) -> f64 {
    if !limit.is_finite() {
        return 0.0;
    }
    u.iter().filter(|x| x.abs() >= limit * (1.0 - 1e-9)).count() as f64 * dt
}

/// Root mean square.
pub fn rms(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
}

/// One line of a spectrum: a sinusoid's period and amplitude (half its peak to peak).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct SpectralLine {
    pub period_s: f64,
    pub amplitude: f64,
}

/// The `count` strongest lines of `x` sampled every `dt`: its mean and trend removed, a Hann
/// window, the amplitude spectrum on a grid 4× finer than 1/T (so a line between bins is not
/// lost), and its local maxima, largest first, one per main lobe. Periods longer than half the record are left
/// out (the trend removal eats them).
pub fn spectral_lines(x: &[f64], dt: f64, count: usize) -> Vec<SpectralLine> {
    let n = x.len();
    if n < 8 || dt <= 0.0 || !dt.is_finite() {
        return Vec::new();
    }
    let d = detrend(x);
    let w: Vec<f64> = (0..n)
        .map(|i| {
            let c = (std::f64::consts::TAU * i as f64 / (n - 1) as f64).cos();
            0.5 * (1.0 - c)
        })
        .collect();
    let gain: f64 = w.iter().sum::<f64>() / 2.0; // a sinusoid of amplitude A peaks at A·gain
    let span = n as f64 * dt;
    let df = 1.0 / (4.0 * span);
    let f_min = 2.0 / span;
    let f_max = 0.5 / dt;
    let bins = ((f_max - f_min) / df).floor() as usize;
    let spectrum: Vec<(f64, f64)> = (0..=bins)
        .map(|k| {
            let f = f_min + k as f64 * df;
            let step = std::f64::consts::TAU * f * dt;
            // The phasor by recurrence: one complex multiply per sample.
            let (sr, si) = (step.cos(), step.sin());
            let (mut cr, mut ci, mut re, mut im) = (1.0, 0.0, 0.0, 0.0);
            for (v, wi) in d.iter().zip(&w) {
                re += v * wi * cr;
                im -= v * wi * ci;
                (cr, ci) = (cr * sr - ci * si, cr * si + ci * sr);
            }
            (f, (re * re + im * im).sqrt() / gain)
        })
        .collect();
    let mut peaks: Vec<SpectralLine> = spectrum
        .windows(3)
        .filter(|w| w[1].1 > w[0].1 && w[1].1 >= w[2].1)
        .map(|w| SpectralLine {
            period_s: 1.0 / w[1].0,
            amplitude: w[1].1,
        })
        .collect();
    peaks.sort_by(|a, b| b.amplitude.total_cmp(&a.amplitude));
    // One line per Hann main lobe (±2/T): the side maxima of a noisy spectrum are the same
    // line again.
    let mut lines: Vec<SpectralLine> = Vec::with_capacity(count);
    for p in peaks {
        if lines.len() == count {
            break;
        }
        if lines
            .iter()
            .all(|l| (1.0 / l.period_s - 1.0 / p.period_s).abs() > 2.0 / span)
        {
            lines.push(p);
        }
    }
    lines
}

/// The least-squares slope of `y` over `x` through `points` (x, y), and the means of x and y;
/// `None` with fewer than two distinct x. Sums are taken about the first point, so that large
/// times or angles lose no precision.
pub fn least_squares_line<I>(points: I) -> Option<(f64, f64, f64)>
where
    I: Iterator<Item = (f64, f64)> + Clone,
{
    let (x0, y0) = points.clone().next()?;
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (x, y) in points.clone() {
        n += 1.0;
        sx += x - x0;
        sy += y - y0;
    }
    let (mx, my) = (sx / n, sy / n);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (x, y) in points {
        let (dx, dy) = (x - x0 - mx, y - y0 - my);
        sxx += dx * dx;
        sxy += dx * dy;
    }
    (sxx > 0.0).then(|| (sxy / sxx, x0 + mx, y0 + my))
}

/// `x` less its least-squares straight line (over the sample index).
pub fn detrend(x: &[f64]) -> Vec<f64> {
    let indexed = x.iter().enumerate().map(|(i, v)| (i as f64, *v));
    let Some((slope, mi, mx)) = least_squares_line(indexed) else {
        return x.iter().map(|_| 0.0).collect();
    };
    x.iter()
        .enumerate()
        .map(|(i, v)| v - mx - slope * (i as f64 - mi))
        .collect()
}

/// How many windows of `window` samples of a position record advance by nothing or go back:
/// an axis tracking one way that sticks or reverses (stick-slip) shows there.
pub fn stops(position: &[f64], window: usize, direction: f64) -> usize {
    if window < 2 {
        return 0;
    }
    position
        .chunks_exact(window)
        .filter(|w| (w[window - 1] - w[0]) * direction.signum() <= 0.0)
        .count()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_order_step_matches_analytic_times() {
        // y = 1 − e^{−t/τ}: rise = τ ln 9, 2 % settling = τ ln 50, no overshoot.
        let tau = 0.5;
        let t: Vec<f64> = (0..=200_000).map(|k| k as f64 * 1e-4).collect();
        let y: Vec<f64> = t.iter().map(|t| 1.0 - (-t / tau).exp()).collect();
        let s = step_info(&t, &y, 0.0, 1.0);
        assert!((s.rise_s - tau * 9f64.ln()).abs() < 1e-6, "{}", s.rise_s);
        assert!((s.tss_s - tau * 50f64.ln()).abs() < 1e-6, "{}", s.tss_s);
        assert_eq!(s.overshoot_pct, 0.0);
    }

    #[test]
    fn second_order_overshoot_matches_analytic() {
        // Underdamped ζ: %OS = 100·exp(−ζπ/√(1−ζ²)), peak time π/ωd.
        let (zeta, wn): (f64, f64) = (0.5, 10.0);
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let t: Vec<f64> = (0..=100_000).map(|k| k as f64 * 2e-5).collect();
        let y: Vec<f64> = t
            .iter()
            .map(|t| {
                1.0 - (-zeta * wn * t).exp()
                    * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin())
            })
            .collect();
        let s = step_info(&t, &y, 0.0, 1.0);
        let os = 100.0 * (-zeta * std::f64::consts::PI / (1.0 - zeta * zeta).sqrt()).exp();
        assert!(
            (s.overshoot_pct - os).abs() < 1e-4,
            "{} vs {os}",
            s.overshoot_pct
        );
        assert!((s.peak_s - std::f64::consts::PI / wd).abs() < 5e-5);
    }

    #[test]
    fn unsettled_record_reports_nan_settling_time() {
        let t = [0.0, 1.0, 2.0];
        let y = [0.0, 0.5, 0.7];
        assert!(step_info(&t, &y, 0.0, 1.0).tss_s.is_nan());
    }
    #[test]
    fn spectral_lines_find_two_sinusoids_with_their_amplitudes() {
        // 600 s at 0.1 s: 3″ at 122 s and 0.5″ at 9.56 s, on a ramp and an offset.
        let dt = 0.1;
        let x: Vec<f64> = (0..6000)
            .map(|i| {
                let t = i as f64 * dt;
                7.0 + 0.01 * t
                    + 3.0 * (std::f64::consts::TAU * t / 122.0).sin()
                    + 0.5 * (std::f64::consts::TAU * t / 9.56 + 1.0).sin()
            })
            .collect();
        let lines = spectral_lines(&x, dt, 2);
        assert_eq!(lines.len(), 2, "{lines:?}");
        assert!((lines[0].period_s - 122.0).abs() < 3.0, "{lines:?}");
        assert!((lines[0].amplitude - 3.0).abs() < 0.3, "{lines:?}");
        assert!((lines[1].period_s - 9.56).abs() < 0.05, "{lines:?}");
        assert!((lines[1].amplitude - 0.5).abs() < 0.05, "{lines:?}");
    }

    #[test]
    fn detrend_leaves_nothing_of_a_line() {
        let x: Vec<f64> = (0..50).map(|i| 3.0 - 0.2 * i as f64).collect();
        assert!(detrend(&x).iter().all(|v| v.abs() < 1e-12));
        assert!(spectral_lines(&x[..4], 0.1, 3).is_empty());
    }

    #[test]
    fn stops_count_windows_that_do_not_advance() {
        // Moving up, then stuck for two windows, then back down for one.
        let mut x: Vec<f64> = (0..40).map(|i| i as f64).collect();
        x.extend([40.0; 20]);
        x.extend((0..10).map(|i| 40.0 - i as f64));
        assert_eq!(stops(&x, 10, 1.0), 3);
        assert_eq!(stops(&x, 10, -1.0), 6);
        assert_eq!(stops(&x, 1, 1.0), 0);
    }
}
