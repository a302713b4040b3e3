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
