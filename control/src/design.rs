//! From the paper's continuous-time gains to a 10 ms discrete loop.
//!
//! Running continuous gains unchanged at `Ts = 10 ms` ("direct") is not neutral: the ascension
//! velocity design has a closed-loop pole at −200 rad/s (τ = 5 ms < Ts). "Pole-matched"
//! redesigns the discrete gains so that the closed loop has the designed poles mapped by
//! `z = e^{s·Ts}`:
//! * state feedback: Ackermann on the ZOH model augmented with the forward-Euler integrator;
//! * PID on a second-order plant: with `Tf` fixed, the closed-loop characteristic polynomial is
//!   affine in `(Kp, Ki, Kd, z4)`, so the three designed poles are placed exactly by one 4×4
//!   linear solve and the fourth (derivative-filter) pole `z4` is reported; infeasible if
//!   `|z4| ≥ 1`;
//! * PI on the third-order position plant has two gains for four poles: the direct form is kept
//!   (its poles are within 0.03 % of `e^{s·Ts}` there, see the tests) and the report says so.

use nalgebra::{Complex, DMatrix, DVector, RowDVector};
use serde::{Deserialize, Serialize};

use crate::error::ControlError;
use crate::lti::{DiscreteStateSpace, TransferFunction};
use crate::pid::PidGains;
use crate::place::{eigenvalues, place, place_observer};
use crate::poly;
use crate::state_feedback::StateFeedbackLaw;

/// How continuous gains become discrete ones.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Discretisation {
    /// Use the continuous gains as they are in the discrete algorithm.
    Direct,
    /// Place the discrete closed-loop poles at `e^{s·Ts}` of the continuous design.
    #[default]
    PoleMatched,
}

/// A PID ready for the discrete loop, with what was done to get there.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscretePidDesign {
    pub gains: PidGains,
    pub method: Discretisation,
    pub note: String,
    /// Continuous closed-loop poles of the design (filter ignored, as in the paper).
    pub continuous_poles: Vec<Complex<f64>>,
    /// Poles of the discrete loop actually run (plant ZOH + discrete controller).
    pub discrete_poles: Vec<Complex<f64>>,
}

/// A state-feedback law ready for the discrete loop.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteSfDesign {
    pub law: StateFeedbackLaw,
    pub method: Discretisation,
    pub note: String,
    pub continuous_poles: Vec<Complex<f64>>,
    /// Controller poles of the discrete loop with the true state (observer poles excluded).
    pub discrete_poles: Vec<Complex<f64>>,
    pub observer_poles: Vec<Complex<f64>>,
}

/// Largest pole modulus: < 1 means the discrete loop is stable.
pub fn spectral_radius(poles: &[Complex<f64>]) -> f64 {
    poles.iter().map(|p| p.norm()).fold(0.0, f64::max)
}

/// Closed-loop poles of the continuous PID design `s·den + num·(Kd s² + Kp s + Ki)`.
pub fn pid_continuous_poles(plant: &TransferFunction, g: &PidGains) -> Vec<Complex<f64>> {
    let lhs = poly::mul(&[1.0, 0.0], &plant.den);
    let rhs = poly::mul(&plant.num, &[g.kd, g.kp, g.ki]);
    poly::roots(&poly::add(&lhs, &rhs))
}

/// Numerator and denominator of the discrete PID `C(z)` (backward Euler, see `pid`).
fn pid_pulse_tf(g: &PidGains, ts: f64) -> (Vec<f64>, Vec<f64>) {
    let dz = [g.tf + ts, -g.tf];
    let zm1 = [1.0, -1.0];
    let den = poly::mul(&zm1, &dz);
    let p = poly::scale(&den, g.kp);
    let i = poly::scale(&poly::mul(&[1.0, 0.0], &dz), g.ki * ts);
    let d = poly::scale(&poly::mul(&zm1, &zm1), g.kd);
    (poly::add(&poly::add(&p, &i), &d), den)
}

/// Poles of the discrete PID loop around a ZOH plant.
pub fn pid_discrete_poles(plant_z: &TransferFunction, g: &PidGains, ts: f64) -> Vec<Complex<f64>> {
    let (nc, dc) = pid_pulse_tf(g, ts);
    let ch = poly::add(&poly::mul(&dc, &plant_z.den), &poly::mul(&nc, &plant_z.num));
    poly::roots(&ch)
}

pub fn discretise_pid(
    plant: &TransferFunction,
    gains: PidGains,
    ts: f64,
    method: Discretisation,
) -> Result<DiscretePidDesign, ControlError> {
    gains.validate()?;
    let plant_z = plant
        .to_state_space()
        .discretise_zoh(ts)?
        .transfer_function()?;
    let continuous_poles = pid_continuous_poles(plant, &gains);
    let (gains, method, note) = match method {
        Discretisation::Direct => (gains, method, "continuous gains used unchanged".to_string()),
        Discretisation::PoleMatched if gains.kd == 0.0 || plant.order() != 2 => (
            gains,
            Discretisation::Direct,
            format!(
                "pole matching needs a PID on a 2nd-order plant (here Kd = {}, plant order {}): \
                 continuous gains kept",
                gains.kd,
                plant.order()
            ),
        ),
        Discretisation::PoleMatched => {
            let (g, z4) = pole_matched_pid(&plant_z, &continuous_poles, gains.tf, ts)?;
            (
                g,
                method,
                format!("3 designed poles placed at e^(s·Ts); derivative-filter pole z4 = {z4:.4}"),
            )
        }
    };
    let discrete_poles = pid_discrete_poles(&plant_z, &gains, ts);
    Ok(DiscretePidDesign {
        gains,
        method,
        note,
        continuous_poles,
        discrete_poles,
    })
}

/// Solve `kp·P1 + ki·P2 + kd·P3 + z4·(Tf+Ts)·T = (Tf+Ts)·z·T − Dc·Dd` for the coefficients
/// below the (cancelling) leading one; `T` = ∏(z − e^{pᵢTs}).
fn pole_matched_pid(
    plant_z: &TransferFunction,
    continuous_poles: &[Complex<f64>],
    tf: f64,
    ts: f64,
) -> Result<(PidGains, f64), ControlError> {
    let mapped: Vec<Complex<f64>> = continuous_poles.iter().map(|p| (p * ts).exp()).collect();
    let (t, _) = poly::from_roots(&mapped);
    let dz = [tf + ts, -tf];
    let zm1 = [1.0, -1.0];
    let nd = &plant_z.num;
    let dc = poly::mul(&zm1, &dz);
    let len = 5;
    let cols = [
        poly::pad(&poly::mul(&poly::mul(&zm1, &dz), nd), len),
        poly::pad(
            &poly::scale(&poly::mul(&poly::mul(&[1.0, 0.0], &dz), nd), ts),
            len,
        ),
        poly::pad(&poly::mul(&poly::mul(&zm1, &zm1), nd), len),
        poly::pad(&poly::scale(&t, tf + ts), len),
    ];
    let rhs = poly::add(
        &poly::scale(&poly::mul(&[1.0, 0.0], &t), tf + ts),
        &poly::scale(&poly::mul(&dc, &plant_z.den), -1.0),
    );
    let rhs = poly::pad(&rhs, len);
    if cols.iter().any(|c| c.len() != len) || rhs.len() != len || mapped.len() != 3 {
        return Err(ControlError::Dimension(
            "pole matching expects a 2nd-order plant".into(),
        ));
    }
    let m = DMatrix::from_fn(4, 4, |i, j| cols[j][i + 1]);
    let b = DVector::from_fn(4, |i, _| rhs[i + 1]);
    let x = m
        .lu()
        .solve(&b)
        .ok_or_else(|| ControlError::Singular("pole-matching equations are singular".into()))?;
    let (kp, ki, kd, z4) = (x[0], x[1], x[2], x[3]);
    if ![kp, ki, kd, z4].iter().all(|v| v.is_finite()) {
        return Err(ControlError::Singular(
            "pole matching produced non-finite gains".into(),
        ));
    }
    if z4.abs() >= 1.0 {
        return Err(ControlError::Infeasible(format!(
            "with Tf = {tf} s the derivative-filter pole lands at z = {z4:.4} (unstable); \
             reduce tf"
        )));
    }
    Ok((PidGains { kp, ki, kd, tf }, z4))
}

/// Poles of `[[A − B K1, B K2], [−C, 0]]`, the continuous design with integral action.
pub fn sf_continuous_poles(
    plant: &TransferFunction,
    k1: &[f64],
    k2: f64,
) -> Result<Vec<Complex<f64>>, ControlError> {
    let ss = plant.to_state_space();
    let n = ss.order();
    check_k1(k1, n)?;
    let k1 = RowDVector::from_row_slice(k1);
    let mut a = DMatrix::zeros(n + 1, n + 1);
    a.view_mut((0, 0), (n, n)).copy_from(&(&ss.a - &ss.b * &k1));
    a.view_mut((0, n), (n, 1)).copy_from(&(&ss.b * k2));
    a.view_mut((n, 0), (1, n)).copy_from(&(-&ss.c));
    Ok(eigenvalues(&a))
}

fn check_k1(k1: &[f64], n: usize) -> Result<(), ControlError> {
    if k1.len() != n {
        return Err(ControlError::Dimension(format!(
            "k1 has {} entries but the loop model has {n} states",
            k1.len()
        )));
    }
    if let Some(v) = k1.iter().find(|v| !v.is_finite()) {
        return Err(ControlError::NotFinite {
            what: "k1",
            value: *v,
        });
    }
    Ok(())
}

/// Discrete augmented system `[[A, 0], [−Ts·C, 1]]`, `[B; 0]` (forward-Euler integrator).
fn augmented(m: &DiscreteStateSpace) -> (DMatrix<f64>, DVector<f64>) {
    let n = m.order();
    let mut a = DMatrix::zeros(n + 1, n + 1);
    a.view_mut((0, 0), (n, n)).copy_from(&m.a);
    a.view_mut((n, 0), (1, n)).copy_from(&(&m.c * -m.ts));
    a[(n, n)] = 1.0;
    let mut b = DVector::zeros(n + 1);
    b.rows_mut(0, n).copy_from(&m.b);
    (a, b)
}

pub fn discretise_sf(
    plant: &TransferFunction,
    k1: &[f64],
    k2: f64,
    ts: f64,
    method: Discretisation,
    observer_speed: f64,
) -> Result<DiscreteSfDesign, ControlError> {
    if !(observer_speed.is_finite() && observer_speed > 0.0) {
        return Err(ControlError::OutOfRange {
            what: "observer_speed",
            reason: format!("must be a positive number, got {observer_speed}"),
        });
    }
    let continuous_poles = sf_continuous_poles(plant, k1, k2)?;
    let model = plant.to_state_space().discretise_zoh(ts)?;
    let n = model.order();
    let (aa, ba) = augmented(&model);
    let (k1d, k2d, note) = match method {
        Discretisation::Direct => (
            RowDVector::from_row_slice(k1),
            k2,
            "continuous gains used unchanged".to_string(),
        ),
        Discretisation::PoleMatched => {
            let mapped: Vec<Complex<f64>> =
                continuous_poles.iter().map(|p| (p * ts).exp()).collect();
            let k = place(&aa, &ba, &mapped)?;
            let k1d = k.columns(0, n).into_owned();
            (
                k1d,
                -k[n],
                "all designed poles placed at e^(s·Ts) (Ackermann)".to_string(),
            )
        }
    };
    // Closed loop with the true state: u = −[K1, −K2]·[x; ξ].
    let mut kaug = RowDVector::zeros(n + 1);
    kaug.columns_mut(0, n).copy_from(&k1d);
    kaug[n] = -k2d;
    let discrete_poles = eigenvalues(&(&aa - &ba * &kaug));

    // Observer: real poles a little apart (Ackermann needs no distinctness, but spreading them
    // keeps L well conditioned), `observer_speed` times faster than anything in the loop.
    let fastest_open = plant.poles().iter().map(|p| p.norm()).fold(0.0, f64::max);
    let fastest_closed = continuous_poles
        .iter()
        .map(|p| p.norm())
        .fold(0.0, f64::max);
    let wo = observer_speed * fastest_open.max(fastest_closed);
    let observer_poles: Vec<Complex<f64>> = (0..n)
        .map(|i| Complex::new((-wo * (1.0 + 0.1 * i as f64) * ts).exp(), 0.0))
        .collect();
    // Current estimator: error dynamics A − L·C·A.
    let ca = &model.c * &model.a;
    let l = place_observer(&model.a, &ca, &observer_poles)?;
    Ok(DiscreteSfDesign {
        law: StateFeedbackLaw {
            model,
            k1: k1d,
            k2: k2d,
            l,
        },
        method,
        note,
        continuous_poles,
        discrete_poles,
        observer_poles,
    })
}

/// A ready-to-run PID for the loop `plant`, with the design report.
pub fn pid_controller(
    plant: &TransferFunction,
    gains: PidGains,
    options: crate::pid::PidOptions,
    ts: f64,
    method: Discretisation,
) -> Result<(crate::controller::Controller, DiscretePidDesign), ControlError> {
    let design = discretise_pid(plant, gains, ts, method)?;
    let pid = crate::pid::Pid::new(design.gains, options, ts)?;
    Ok((crate::controller::Controller::Pid(pid), design))
}

/// A ready-to-run observer-based state feedback for the loop `plant`, with the design report.
pub fn sf_controller(
    plant: &TransferFunction,
    k1: &[f64],
    k2: f64,
    u_limit: f64,
    ts: f64,
    method: Discretisation,
    observer_speed: f64,
) -> Result<(crate::controller::Controller, DiscreteSfDesign), ControlError> {
    let design = discretise_sf(plant, k1, k2, ts, method, observer_speed)?;
    let sf = crate::state_feedback::StateFeedback::new(design.law.clone(), u_limit)?;
    Ok((crate::controller::Controller::StateFeedback(sf), design))
}

/// Specification-to-poles rule (the paper's, reverse-engineered from Tables 4 and 5): a
/// dominant pair with `σ = 4/tss` (2 % settling) and `ζ` from the overshoot,
/// `ζ = −ln(OS)/√(π² + ln²(OS))`, plus real poles at `far_factor·σ`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PoleRule {
    pub tss_s: f64,
    pub overshoot_pct: f64,
    /// Use this damping instead of the one implied by the overshoot.
    pub zeta: Option<f64>,
    /// Use this natural frequency (rad/s) for the dominant pair instead of `σ = 4/tss`
    /// (then `σ = ζ·ωn`).
    pub wn: Option<f64>,
    pub far_factor: f64,
}

impl PoleRule {
    pub fn damping(&self) -> f64 {
        self.zeta.unwrap_or_else(|| {
            let l = (self.overshoot_pct / 100.0).ln();
            -l / (std::f64::consts::PI.powi(2) + l * l).sqrt()
        })
    }

    /// `count` poles: the dominant pair first, then real poles at `far_factor·σ`.
    pub fn poles(&self, count: usize) -> Result<Vec<Complex<f64>>, ControlError> {
        if !(self.tss_s.is_finite() && self.tss_s > 0.0) {
            return Err(ControlError::OutOfRange {
                what: "tss",
                reason: format!("must be positive, got {}", self.tss_s),
            });
        }
        let zeta = self.damping();
        if !(zeta.is_finite() && zeta > 0.0 && zeta < 1.0) {
            return Err(ControlError::OutOfRange {
                what: "overshoot",
                reason: format!("needs 0 < %OS < 100 (or 0 < ζ < 1), got ζ = {zeta}"),
            });
        }
        let (sigma, wd) = match self.wn {
            Some(wn) if wn.is_finite() && wn > 0.0 => (zeta * wn, wn * (1.0 - zeta * zeta).sqrt()),
            Some(wn) => {
                return Err(ControlError::OutOfRange {
                    what: "wn",
                    reason: format!("must be positive, got {wn}"),
                });
            }
            None => {
                let sigma = 4.0 / self.tss_s;
                (sigma, sigma * (1.0 - zeta * zeta).sqrt() / zeta)
            }
        };
        let mut p = vec![Complex::new(-sigma, wd), Complex::new(-sigma, -wd)];
        while p.len() < count {
            p.push(Complex::new(-self.far_factor * sigma, 0.0));
        }
        p.truncate(count);
        Ok(p)
    }
}

fn monic_from(poles: &[Complex<f64>], order: usize) -> Result<Vec<f64>, ControlError> {
    if poles.len() != order {
        return Err(ControlError::Dimension(format!(
            "{} poles given, this design places {order}",
            poles.len()
        )));
    }
    crate::place::poly_from_poles(poles)
}

/// Velocity-loop PID on `K/(s² + a1 s + a0)`: `s(s² + a1 s + a0) + K(Kd s² + Kp s + Ki)` equals
/// the polynomial of the 3 poles.
pub fn velocity_pid(
    m: &crate::axis::AxisModel,
    poles: &[Complex<f64>],
) -> Result<PidGains, ControlError> {
    let c = monic_from(poles, 3)?;
    Ok(PidGains {
        kd: (c[1] - m.a1) / m.gain,
        kp: (c[2] - m.a0) / m.gain,
        ki: c[3] / m.gain,
        tf: 0.0,
    })
}

/// Velocity-loop state feedback in tf2ss order: `s³ + (a1 + k11)s² + (a0 + k12)s + K k2`.
pub fn velocity_sf(
    m: &crate::axis::AxisModel,
    poles: &[Complex<f64>],
) -> Result<(Vec<f64>, f64), ControlError> {
    let c = monic_from(poles, 3)?;
    Ok((vec![c[1] - m.a1, c[2] - m.a0], c[3] / m.gain))
}

/// Position-loop state feedback in tf2ss order:
/// `s⁴ + (a1 + k11)s³ + (a0 + k12)s² + k13 s + K k2`.
pub fn position_sf(
    m: &crate::axis::AxisModel,
    poles: &[Complex<f64>],
) -> Result<(Vec<f64>, f64), ControlError> {
    let c = monic_from(poles, 4)?;
    Ok((vec![c[1] - m.a1, c[2] - m.a0, c[3]], c[4] / m.gain))
}

/// Position-loop PI (the paper's structure): `s⁴ + a1 s³ + a0 s² + K Kp s + K Ki` has two free
/// coefficients, so it places the dominant pair `s² + 2σs + ω²` and the other two poles follow:
/// `(s² + 2σs + ω²)(s² + c1 s + c0)` with `c1 = a1 − 2σ`, `c0 = a0 − ω² − 2σ c1`.
/// Returns the gains and all four resulting poles.
pub fn position_pi(
    m: &crate::axis::AxisModel,
    pair: &[Complex<f64>],
) -> Result<(PidGains, Vec<Complex<f64>>), ControlError> {
    let c = monic_from(pair, 2)?;
    let (two_sigma, w2) = (c[1], c[2]);
    let c1 = m.a1 - two_sigma;
    let c0 = m.a0 - w2 - two_sigma * c1;
    let kp = (two_sigma * c0 + w2 * c1) / m.gain;
    let ki = w2 * c0 / m.gain;
    let all = poly::roots(&poly::mul(&[1.0, two_sigma, w2], &[1.0, c1, c0]));
    Ok((
        PidGains {
            kp,
            ki,
            kd: 0.0,
            tf: 0.0,
        },
        all,
    ))
}

#[cfg(test)]
mod design_tests {
    use super::*;
    use crate::axis::{Axis, AxisModel, LoopKind};

    fn rel(a: f64, b: f64) -> f64 {
        (a - b).abs() / b.abs()
    }

    /// Table 1 specifications through the rule: declination within 1.3 % (Kp, SF b; Ki 0.3 %, Kd
    /// 0.4 %) — its design took ωn from the exact ζ = 0.5912 but the poles with ζ = 0.59;
    /// ascension with ζ = 0.7 within 0.1 % — its design used ζ = 0.7 (4.6 %) for the 5 %
    /// specification. Reverse-engineered by NumPy; no single rounding rule fits both.
    #[test]
    fn velocity_designs_reproduce_the_paper() {
        let cases = [
            (
                Axis::Declination,
                PoleRule {
                    tss_s: 0.5,
                    overshoot_pct: 10.0,
                    zeta: None,
                    wn: None,
                    far_factor: 10.0,
                },
                0.013,
            ),
            (
                Axis::Ascension,
                PoleRule {
                    tss_s: 0.2,
                    overshoot_pct: 5.0,
                    zeta: Some(0.7),
                    wn: None,
                    far_factor: 10.0,
                },
                0.001,
            ),
        ];
        for (axis, rule, tol) in cases {
            let m = AxisModel::paper(axis);
            let poles = rule.poles(3).expect("poles");
            let g = velocity_pid(&m, &poles).expect("pid");
            let p = crate::paper::pid_gains(axis, LoopKind::Velocity);
            for (got, want) in [(g.kp, p.kp), (g.ki, p.ki), (g.kd, p.kd)] {
                assert!(rel(got, want) < tol, "{axis}: {g:?} vs {p:?}");
            }
            let (k1, k2) = velocity_sf(&m, &poles).expect("sf");
            let (pk1, pk2) = crate::paper::sf_gains(axis, LoopKind::Velocity);
            assert!(
                rel(k1[0], pk1[0]) < tol && rel(k1[1], pk1[1]) < tol && rel(k2, pk2) < tol,
                "{axis}: {k1:?} {k2}"
            );
        }
    }

    /// The paper's declination design parameters, ζ = 0.59 with ωn = 4/(0.5912·0.5) = 13.53,
    /// reproduce Tables 4 and 5 to 0.3 %.
    #[test]
    fn declination_with_the_papers_parameters_is_within_half_a_percent() {
        let m = AxisModel::paper(Axis::Declination);
        let rule = PoleRule {
            tss_s: 0.5,
            overshoot_pct: 10.0,
            zeta: Some(0.59),
            wn: Some(13.532),
            far_factor: 10.0,
        };
        let poles = rule.poles(3).expect("poles");
        let g = velocity_pid(&m, &poles).expect("pid");
        let p = crate::paper::pid_gains(Axis::Declination, LoopKind::Velocity);
        for (got, want) in [(g.kp, p.kp), (g.ki, p.ki), (g.kd, p.kd)] {
            assert!(rel(got, want) < 0.005, "{g:?} vs {p:?}");
        }
        let (k1, k2) = velocity_sf(&m, &poles).expect("sf");
        let (pk1, pk2) = crate::paper::sf_gains(Axis::Declination, LoopKind::Velocity);
        assert!(
            rel(k1[0], pk1[0]) < 0.005 && rel(k1[1], pk1[1]) < 0.005 && rel(k2, pk2) < 0.005,
            "{k1:?} {k2}"
        );
    }

    /// With the exact ζ(5 %) = 0.690 the ascension Kp and Kd stay within 0.4 %, Ki is 2.9 % high.
    #[test]
    fn exact_damping_for_ascension_moves_only_ki() {
        let m = AxisModel::paper(Axis::Ascension);
        let rule = PoleRule {
            tss_s: 0.2,
            overshoot_pct: 5.0,
            zeta: None,
            wn: None,
            far_factor: 10.0,
        };
        let g = velocity_pid(&m, &rule.poles(3).expect("poles")).expect("pid");
        let p = crate::paper::pid_gains(Axis::Ascension, LoopKind::Velocity);
        assert!(rel(g.kp, p.kp) < 0.004 && rel(g.kd, p.kd) < 0.001);
        assert!(
            (rel(g.ki, p.ki) - 0.029).abs() < 0.002,
            "{}",
            rel(g.ki, p.ki)
        );
    }

    /// The paper's position PI places a real pair at −0.042 and −0.228 rad/s (the
    /// other two poles stay near the open-loop −26 ± 30j): placing that pair gives its gains.
    #[test]
    fn position_pi_explains_the_paper_gains() {
        let m = AxisModel::paper(Axis::Ascension);
        let pair = [Complex::new(-0.04210, 0.0), Complex::new(-0.22780, 0.0)];
        let (g, _) = position_pi(&m, &pair).expect("pi");
        let p = crate::paper::pid_gains(Axis::Ascension, LoopKind::Position);
        assert!(
            rel(g.kp, p.kp) < 0.01 && rel(g.ki, p.ki) < 0.01,
            "{g:?} vs {p:?}"
        );
    }
}
