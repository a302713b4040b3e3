//! Linear time-invariant SISO systems: transfer functions, state space, exact discretisation.
//!
//! State order convention (MATLAB `tf2ss`, controllable canonical form, highest derivative
//! first): for `K/(s² + a1 s + a0)` the realisation is
//! `A = [[-a1, -a0], [1, 0]]`, `B = [1; 0]`, `C = [0, K]`, so `x2 = y/K` and `x1 = ẏ/K`.
//! This is the only realisation in which the paper's Table 5 state-feedback gains give the
//! closed-loop poles its PID designs have (see `paper` and the tests there).

use nalgebra::{Complex, DMatrix, DVector, RowDVector};
use serde::Serialize;

use crate::error::{ControlError, finite};
use crate::poly;

/// `num(s)/den(s)`, coefficients highest power first, denominator monic after construction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TransferFunction {
    pub num: Vec<f64>,
    pub den: Vec<f64>,
}

impl TransferFunction {
    /// Validate and normalise: finite coefficients, non-zero leading denominator coefficient,
    /// proper (numerator degree ≤ denominator degree); the result has a monic denominator.
    pub fn new(num: &[f64], den: &[f64]) -> Result<Self, ControlError> {
        if num.iter().chain(den).any(|c| !c.is_finite()) {
            return Err(ControlError::InvalidTransferFunction(
                "coefficients must be finite numbers".into(),
            ));
        }
        let den = poly::trim(den);
        let num = poly::trim(num);
        if den.is_empty() || den[0] == 0.0 {
            return Err(ControlError::InvalidTransferFunction(
                "denominator must have a non-zero coefficient".into(),
            ));
        }
        if num.len() > den.len() {
            return Err(ControlError::InvalidTransferFunction(format!(
                "improper: numerator degree {} exceeds denominator degree {}",
                num.len() - 1,
                den.len() - 1
            )));
        }
        if num.iter().all(|c| *c == 0.0) {
            return Err(ControlError::InvalidTransferFunction(
                "numerator is zero".into(),
            ));
        }
        let lead = den[0];
        Ok(Self {
            num: poly::scale(&num, 1.0 / lead),
            den: poly::scale(&den, 1.0 / lead),
        })
    }

    pub fn order(&self) -> usize {
        self.den.len() - 1
    }

    pub fn poles(&self) -> Vec<Complex<f64>> {
        poly::roots(&self.den)
    }

    /// Steady-state gain `G(0)`; `None` when the system has a pole at the origin.
    pub fn dc_gain(&self) -> Option<f64> {
        let d0 = poly::eval(&self.den, 0.0);
        (d0 != 0.0).then(|| poly::eval(&self.num, 0.0) / d0)
    }

    /// Asymptotically stable (all poles strictly in the left half plane).
    pub fn is_stable(&self) -> bool {
        self.poles().iter().all(|p| p.re < 0.0)
    }

    /// Controllable canonical realisation in MATLAB `tf2ss` state order.
    pub fn to_state_space(&self) -> StateSpace {
        let n = self.order();
        let num = poly::pad(&self.num, n + 1);
        let d = num[0];
        let mut a = DMatrix::zeros(n, n);
        let mut b = DVector::zeros(n);
        let mut c = RowDVector::zeros(n);
        if n > 0 {
            for j in 0..n {
                a[(0, j)] = -self.den[j + 1];
                c[j] = num[j + 1] - d * self.den[j + 1];
            }
            for i in 1..n {
                a[(i, i - 1)] = 1.0;
            }
            b[0] = 1.0;
        }
        StateSpace { a, b, c, d }
    }
}

/// Continuous SISO state space `ẋ = A x + B u`, `y = C x + D u`.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    pub c: RowDVector<f64>,
    pub d: f64,
}

impl StateSpace {
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    /// Exact zero-order-hold discretisation: `Φ = e^{A Ts}`, `Γ = ∫₀^Ts e^{A τ} dτ B`, both read
    /// off one matrix exponential of the augmented matrix `[[A, B], [0, 0]]·Ts`.
    pub fn discretise_zoh(&self, ts: f64) -> Result<DiscreteStateSpace, ControlError> {
        finite("sample time", ts)?;
        if ts <= 0.0 {
            return Err(ControlError::OutOfRange {
                what: "sample time",
                reason: format!("must be positive, got {ts}"),
            });
        }
        let n = self.order();
        let mut m = DMatrix::zeros(n + 1, n + 1);
        m.view_mut((0, 0), (n, n)).copy_from(&(&self.a * ts));
        m.view_mut((0, n), (n, 1)).copy_from(&(&self.b * ts));
        let e = m.exp();
        Ok(DiscreteStateSpace {
            a: e.view((0, 0), (n, n)).into_owned(),
            b: e.view((0, n), (n, 1)).column(0).into_owned(),
            c: self.c.clone(),
            d: self.d,
            ts,
        })
    }
}

/// Discrete SISO state space `x[k+1] = A x[k] + B u[k]`, `y[k] = C x[k] + D u[k]`.
#[derive(Debug, Clone, PartialEq)]
pub struct DiscreteStateSpace {
    pub a: DMatrix<f64>,
    pub b: DVector<f64>,
    pub c: RowDVector<f64>,
    pub d: f64,
    pub ts: f64,
}

impl DiscreteStateSpace {
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    /// Pulse transfer function `N(z)/D(z)`. Uses `C adj(zI−A) B = det(zI−A+BC) − det(zI−A)`
    /// (matrix determinant lemma), exact for SISO systems.
    pub fn transfer_function(&self) -> Result<TransferFunction, ControlError> {
        let den = poly::char_poly(&self.a);
        let bc = &self.b * &self.c;
        let shifted = poly::char_poly(&(&self.a - bc));
        let mut num = poly::add(&shifted, &poly::scale(&den, -1.0));
        if self.d != 0.0 {
            num = poly::add(&num, &poly::scale(&den, self.d));
        }
        // Cancellation leaves round-off in the leading coefficient: zero it explicitly.
        let tol = 1e-12 * num.iter().map(|c| c.abs()).fold(0.0, f64::max);
        for c in num.iter_mut() {
            if c.abs() <= tol {
                *c = 0.0;
            }
        }
        TransferFunction::new(&num, &den)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tf2ss_matches_matlab_order() {
        let g = TransferFunction::new(&[0.09809], &[1.0, 52.0, 1566.5]).expect("valid");
        let ss = g.to_state_space();
        assert_eq!(
            ss.a,
            DMatrix::from_row_slice(2, 2, &[-52.0, -1566.5, 1.0, 0.0])
        );
        assert_eq!(ss.b, DVector::from_column_slice(&[1.0, 0.0]));
        assert_eq!(ss.c, RowDVector::from_row_slice(&[0.0, 0.09809]));
        assert_eq!(ss.d, 0.0);
    }

    #[test]
    fn normalises_to_monic_and_rejects_bad_input() {
        let g = TransferFunction::new(&[2.0], &[2.0, 4.0]).expect("valid");
        assert_eq!(g.den, vec![1.0, 2.0]);
        assert_eq!(g.num, vec![1.0]);
        assert!(TransferFunction::new(&[1.0, 0.0, 0.0], &[1.0, 1.0]).is_err());
        assert!(TransferFunction::new(&[f64::NAN], &[1.0, 1.0]).is_err());
        assert!(TransferFunction::new(&[1.0], &[0.0, 0.0]).is_err());
    }

    #[test]
    fn zoh_of_first_order_matches_analytic() {
        // G = b/(s+a): Φ = e^{-aT}, Γ = b(1-e^{-aT})/a (with C = 1 realisation scaling).
        let (a, b, ts) = (3.0, 2.0, 0.01);
        let g = TransferFunction::new(&[b], &[1.0, a]).expect("valid");
        let d = g.to_state_space().discretise_zoh(ts).expect("zoh");
        assert!((d.a[(0, 0)] - (-a * ts).exp()).abs() < 1e-14);
        // tf2ss puts the gain in C: B = 1, C = b.
        assert!((d.b[0] - (1.0 - (-a * ts).exp()) / a).abs() < 1e-14);
    }

    #[test]
    fn zoh_of_double_integrator_matches_analytic() {
        // 1/s²: Φ = [[1,0],[T,1]], Γ = [T, T²/2] in tf2ss order (x1 = ẏ, x2 = y).
        let ts = 0.01;
        let g = TransferFunction::new(&[1.0], &[1.0, 0.0, 0.0]).expect("valid");
        let d = g.to_state_space().discretise_zoh(ts).expect("zoh");
        let phi = DMatrix::from_row_slice(2, 2, &[1.0, 0.0, ts, 1.0]);
        assert!((d.a - phi).abs().max() < 1e-15);
        assert!((d.b[0] - ts).abs() < 1e-15 && (d.b[1] - ts * ts / 2.0).abs() < 1e-15);
    }

    #[test]
    fn zoh_of_second_order_matches_analytic_pulse_transfer_function() {
        // (s+1)(s+2) denominator, unit numerator: G(z) from the partial fractions
        // 1/((s+1)(s+2)) = 1/(s+1) - 1/(s+2) → ZOH: (1-e^{-T})/(z-e^{-T}) - (1-e^{-2T})/(2(z-e^{-2T})).
        let ts = 0.1;
        let g = TransferFunction::new(&[1.0], &[1.0, 3.0, 2.0]).expect("valid");
        let gz = g
            .to_state_space()
            .discretise_zoh(ts)
            .expect("zoh")
            .transfer_function()
            .expect("tf");
        let (p1, p2) = ((-ts).exp(), (-2.0 * ts).exp());
        let (r1, r2) = (1.0 - p1, (1.0 - p2) / 2.0);
        // num = r1 (z - p2) - r2 (z - p1); den = (z-p1)(z-p2)
        let num = [r1 - r2, -r1 * p2 + r2 * p1];
        let den = [1.0, -(p1 + p2), p1 * p2];
        assert_eq!(gz.num.len(), 2);
        for (x, y) in gz.num.iter().zip(num) {
            assert!((x - y).abs() < 1e-13, "num {:?}", gz.num);
        }
        for (x, y) in gz.den.iter().zip(den) {
            assert!((x - y).abs() < 1e-13, "den {:?}", gz.den);
        }
    }
}
