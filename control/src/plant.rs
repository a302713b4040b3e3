//! The simulated Torus axis: the paper's identified dynamics, driven by a saturating drive,
//! observed by a quantising encoder.
//!
//! Physical state `[θ (deg), ω (deg/s), ω̇ (deg/s²)]` with `ω̈ + a1 ω̇ + a0 ω = K (u + d)`,
//! `θ̇ = ω`: the position model `K/(s³ + a1 s² + a0 s)` in coordinates a person can read.
//! The drive clamps `u` to ±`u_limit`; `d` is a load disturbance expressed as the drive
//! frequency that would produce the same torque (Hz). Integration is the exact ZOH solution
//! over each sub-step, so the only approximation is that `u` and `d` are piecewise constant —
//! which is exactly what a 10 ms digital controller and a step load produce.

use nalgebra::{Matrix3, Matrix4, Vector3};
use serde::{Deserialize, Serialize};

use crate::axis::AxisModel;
use crate::error::{ControlError, finite};
use crate::noise::Gaussian;

/// Counts per revolution of the Gurley 9x20 (25400 lines, ×4 quadrature).
pub const GURLEY_COUNTS_PER_REV: f64 = 101_600.0;

#[derive(Debug, Clone)]
pub struct AxisPlant {
    phi: Matrix3<f64>,
    gamma: Vector3<f64>,
    x: Vector3<f64>,
    dt: f64,
    u_limit: f64,
}

impl AxisPlant {
    /// `u_limit = ∞` disables saturation.
    pub fn new(model: &AxisModel, dt: f64, u_limit: f64) -> Result<Self, ControlError> {
        model.validate()?;
        finite("plant step", dt)?;
        if dt <= 0.0 || u_limit.is_nan() || u_limit <= 0.0 {
            return Err(ControlError::OutOfRange {
                what: "plant step/u_limit",
                reason: "step and drive limit must be positive".into(),
            });
        }
        let a = Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -model.a0, -model.a1);
        let b = Vector3::new(0.0, 0.0, model.gain);
        let mut m = Matrix4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * dt));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(b * dt));
        let e = m.exp();
        Ok(Self {
            phi: e.fixed_view::<3, 3>(0, 0).into_owned(),
            gamma: e.fixed_view::<3, 1>(0, 3).into_owned(),
            x: Vector3::zeros(),
            dt,
            u_limit,
        })
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn u_limit(&self) -> f64 {
        self.u_limit
    }

    /// Advance one sub-step with drive command `u` (clamped here, as the drive does) and load
    /// `d`; returns the command the motor actually received.
    pub fn step(&mut self, u: f64, d: f64) -> f64 {
        let applied = if u.is_finite() {
            u.clamp(-self.u_limit, self.u_limit)
        } else {
            0.0
        };
        self.x = self.phi * self.x + self.gamma * (applied + d);
        applied
    }

    pub fn position(&self) -> f64 {
        self.x[0]
    }

    pub fn velocity(&self) -> f64 {
        self.x[1]
    }

    pub fn acceleration(&self) -> f64 {
        self.x[2]
    }

    /// Place the axis at rest at `position`, or moving steadily at `velocity`.
    pub fn set_state(&mut self, position: f64, velocity: f64) {
        self.x = Vector3::new(position, velocity, 0.0);
    }
}

/// What the encoder (and the velocity derived from it) reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeasurementConfig {
    /// Report whole encoder counts (nearest count: an unbiased reading of the angle).
    pub quantise: bool,
    pub counts_per_rev: f64,
    /// Standard deviation of additive position noise (deg).
    pub position_noise_deg: f64,
    /// Standard deviation of additive velocity noise (deg/s), used when not quantising.
    pub velocity_noise_deg_s: f64,
    pub seed: u64,
    /// The encoder interface times count edges (a counter-timer capture), so a node can
    /// measure an M/T velocity; `false`: counts only.
    #[serde(default = "edge_timing_default")]
    pub edge_timing: bool,
}

fn edge_timing_default() -> bool {
    true
}

impl Default for MeasurementConfig {
    fn default() -> Self {
        Self {
            quantise: false,
            counts_per_rev: GURLEY_COUNTS_PER_REV,
            position_noise_deg: 0.0,
            velocity_noise_deg_s: 0.0,
            seed: 1,
            edge_timing: true,
        }
    }
}

/// Encoder model: counts from the true angle, and velocity by differencing counts over one
/// control period (what an encoder node reports), or the true velocity when not quantising.
#[derive(Debug, Clone)]
pub struct EncoderModel {
    cfg: MeasurementConfig,
    deg_per_count: f64,
    rng: Gaussian,
    prev_position: Option<f64>,
}

impl EncoderModel {
    pub fn new(cfg: MeasurementConfig) -> Result<Self, ControlError> {
        finite("counts_per_rev", cfg.counts_per_rev)?;
        finite("position_noise_deg", cfg.position_noise_deg)?;
        finite("velocity_noise_deg_s", cfg.velocity_noise_deg_s)?;
        if cfg.counts_per_rev <= 0.0
            || cfg.position_noise_deg < 0.0
            || cfg.velocity_noise_deg_s < 0.0
        {
            return Err(ControlError::OutOfRange {
                what: "measurement",
                reason: "counts_per_rev must be > 0 and noise levels ≥ 0".into(),
            });
        }
        Ok(Self {
            deg_per_count: 360.0 / cfg.counts_per_rev,
            rng: Gaussian::new(cfg.seed),
            cfg,
            prev_position: None,
        })
    }

    pub fn deg_per_count(&self) -> f64 {
        self.deg_per_count
    }

    /// Encoder counts for a true angle (noise included). Counts are centred on their angle
    /// (nearest count), so the reading error is uniform in ±½ count with zero mean; `floor`
    /// would bias every reading by −½ count (6.4″), which a position loop then tracks.
    pub fn counts(&mut self, true_position: f64) -> i64 {
        let noisy = true_position + self.cfg.position_noise_deg * self.rng.sample();
        (noisy / self.deg_per_count).round() as i64
    }

    /// Measured position (deg) and velocity (deg/s) for one control period of length `ts`.
    pub fn measure(&mut self, true_position: f64, true_velocity: f64, ts: f64) -> (f64, f64) {
        if self.cfg.quantise {
            let p = self.counts(true_position) as f64 * self.deg_per_count;
            let v = self.prev_position.map_or(0.0, |prev| (p - prev) / ts);
            self.prev_position = Some(p);
            (p, v)
        } else {
            let p = true_position + self.cfg.position_noise_deg * self.rng.sample();
            let v = true_velocity + self.cfg.velocity_noise_deg_s * self.rng.sample();
            (p, v)
        }
    }
}

/// The time of the last count edge, as an encoder interface with a counter-timer latches it
/// (the M/T method: velocity = counts between two edges ÷ the time between them, free of the
/// ±1-count error of a count difference). Edges are found on the true trajectory of each
/// integration step by cubic Hermite interpolation of position and velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeTimer {
    deg_per_count: f64,
    last_edge_s: Option<f64>,
}

impl EdgeTimer {
    pub fn new(deg_per_count: f64) -> Self {
        Self {
            deg_per_count,
            last_edge_s: None,
        }
    }

    /// Account for one integration step of length `h` from time `t0`: position/velocity
    /// `(p0, v0)` before and `(p1, v1)` after. Counts are nearest-count (edges at ±½ count).
    pub fn advance(&mut self, t0: f64, h: f64, (p0, v0): (f64, f64), (p1, v1): (f64, f64)) {
        let q = self.deg_per_count;
        let (c0, c1) = ((p0 / q).round(), (p1 / q).round());
        if c0 == c1 || h.is_nan() || h <= 0.0 {
            return;
        }
        // The boundary crossed last: just below the new count when rising, above when falling.
        let edge = if c1 > c0 { c1 - 0.5 } else { c1 + 0.5 } * q;
        let at = |s: f64| {
            let (s2, s3) = (s * s, s * s * s);
            (2.0 * s3 - 3.0 * s2 + 1.0) * p0
                + (s3 - 2.0 * s2 + s) * h * v0
                + (-2.0 * s3 + 3.0 * s2) * p1
                + (s3 - s2) * h * v1
                - edge
        };
        // f(0) and f(1) lie on either side of the edge: bisect to well below a microsecond.
        let (mut lo, mut hi) = (0.0, 1.0);
        let rising_at_end = at(1.0) >= 0.0;
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if (at(mid) >= 0.0) == rising_at_end {
                hi = mid;
            } else {
                lo = mid;
            }
        }
        self.last_edge_s = Some(t0 + 0.5 * (lo + hi) * h);
    }

    /// Time from the last edge to `now`, s (`None` before the first edge).
    pub fn age(&self, now: f64) -> Option<f64> {
        self.last_edge_s.map(|t| (now - t).max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_timer_finds_the_crossing_time() {
        let q = 360.0 / GURLEY_COUNTS_PER_REV;
        let mut e = EdgeTimer::new(q);
        assert_eq!(e.age(1.0), None);
        // Steady 1 deg/s from just below the 0.5-count edge: crossed at (0.5q − p0)/v.
        let (v, p0, h) = (1.0, 0.4 * q, 0.001);
        e.advance(2.0, h, (p0, v), (p0 + v * h, v));
        let crossed = 2.0 + (0.5 * q - p0) / v;
        let age = e.age(2.0 + h).expect("an edge was crossed");
        assert!((age - (2.0 + h - crossed)).abs() < 1e-9, "{age}");
        // Falling through several edges in one step: the last one (nearest the end) counts.
        let (v, mut e) = (10.0, EdgeTimer::new(q));
        e.advance(0.0, h, (3.0 * q, -v), (3.0 * q - v * h, -v));
        let last_edge = (3.0 * q - v * h) / q;
        let edge = (last_edge.round() + 0.5) * q;
        let crossed = (3.0 * q - edge) / v;
        let age = e.age(h).expect("edges crossed");
        assert!((age - (h - crossed)).abs() < 1e-9, "{age}");
        // No new count: the old edge stays, and ages.
        e.advance(h, h, (edge - 0.1 * q, 0.0), (edge - 0.2 * q, 0.0));
        assert!((e.age(2.0 * h).expect("kept") - (2.0 * h - crossed)).abs() < 1e-9);
    }

    #[test]
    fn constant_drive_reaches_dc_velocity() {
        let m = AxisModel::paper(crate::axis::Axis::Ascension);
        let mut p = AxisPlant::new(&m, 0.001, 350_000.0).expect("valid");
        for _ in 0..2000 {
            p.step(100_000.0, 0.0);
        }
        let expect = 100_000.0 * m.gain / m.a0;
        assert!(
            (p.velocity() - expect).abs() < 1e-9 * expect,
            "{} vs {expect}",
            p.velocity()
        );
    }

    /// Against the analytic unit-step response of K/(s²+a1 s+a0) (underdamped form).
    #[test]
    fn step_response_matches_analytic_solution() {
        let m = AxisModel {
            gain: 4.0,
            a1: 2.0,
            a0: 5.0,
        }; // poles −1 ± 2j
        let dt = 0.01;
        let mut p = AxisPlant::new(&m, dt, f64::INFINITY).expect("valid");
        for k in 1..=300 {
            p.step(1.0, 0.0);
            let t = k as f64 * dt;
            // y = K/a0 (1 − e^{−t}(cos 2t + ½ sin 2t))
            let y = 4.0 / 5.0 * (1.0 - (-t).exp() * ((2.0 * t).cos() + 0.5 * (2.0 * t).sin()));
            assert!(
                (p.velocity() - y).abs() < 1e-12,
                "t={t}: {} vs {y}",
                p.velocity()
            );
        }
    }

    #[test]
    fn drive_saturates_and_load_adds() {
        let m = AxisModel::paper(crate::axis::Axis::Declination);
        let mut p = AxisPlant::new(&m, 0.001, 350_000.0).expect("valid");
        assert_eq!(p.step(1e9, 0.0), 350_000.0);
        assert_eq!(
            p.step(f64::NAN, 0.0),
            0.0,
            "a non-finite command never reaches the motor"
        );
    }

    #[test]
    fn quantised_encoder_reports_whole_counts() {
        let mut e = EncoderModel::new(MeasurementConfig {
            quantise: true,
            ..Default::default()
        })
        .expect("valid");
        let dpc = 360.0 / 101_600.0;
        assert_eq!(e.counts(2.4 * dpc), 2);
        assert_eq!(e.counts(2.6 * dpc), 3);
        assert_eq!(e.counts(-0.4 * dpc), 0);
        assert_eq!(e.counts(-0.6 * dpc), -1);
        let (p, _) = e.measure(10.0 * dpc + 1e-9, 0.0, 0.01);
        assert!((p - 10.0 * dpc).abs() < 1e-12);
    }
}
