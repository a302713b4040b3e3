//! State feedback with integral action, `u = −K1·x̂ + K2·ξ`, `ξ[k+1] = ξ[k] + Ts·(r − y)`
//! (paper Fig. "State Feedback Configuration with an integral gain k2").
//!
//! The states of the MATLAB `tf2ss` realisation are `ẏ/K` and `y/K` (and `ÿ/K` for position):
//! the encoder gives only `y`, so `x̂` comes from a current estimator (Franklin & Powell's
//! "current observer") on the ZOH model:
//! `x̄[k] = A x̂[k−1] + B u[k−1]` (u as actually applied, i.e. clamped),
//! `x̂[k] = x̄[k] + L (y[k] − C x̄[k])`,
//! whose error obeys `e[k+1] = (A − L C A) e[k]`; `L` places those poles (see `design`).

use nalgebra::{DVector, RowDVector};

use crate::error::{ControlError, finite};
use crate::lti::DiscreteStateSpace;

/// Discrete state-feedback law and the observer that feeds it.
#[derive(Debug, Clone, PartialEq)]
pub struct StateFeedbackLaw {
    /// ZOH model of the loop (`y = C x`).
    pub model: DiscreteStateSpace,
    /// State gain actually used in the discrete loop.
    pub k1: RowDVector<f64>,
    /// Integral gain actually used in the discrete loop.
    pub k2: f64,
    /// Current-estimator gain.
    pub l: DVector<f64>,
}

#[derive(Debug, Clone)]
pub struct StateFeedback {
    law: StateFeedbackLaw,
    u_limit: f64,
    x_bar: DVector<f64>,
    x_hat: DVector<f64>,
    scratch: DVector<f64>,
    xi: f64,
    last_u: f64,
}

impl StateFeedback {
    pub fn new(law: StateFeedbackLaw, u_limit: f64) -> Result<Self, ControlError> {
        let n = law.model.order();
        if law.k1.len() != n || law.l.len() != n {
            return Err(ControlError::Dimension(format!(
                "k1 has {} entries and L {} for a model of order {n}",
                law.k1.len(),
                law.l.len()
            )));
        }
        if law.k1.iter().chain(law.l.iter()).any(|x| !x.is_finite()) {
            return Err(ControlError::NotFinite {
                what: "k1/L",
                value: f64::NAN,
            });
        }
        finite("k2", law.k2)?;
        if u_limit.is_nan() || u_limit <= 0.0 {
            return Err(ControlError::OutOfRange {
                what: "u_limit",
                reason: "must be > 0".into(),
            });
        }
        Ok(Self {
            law,
            u_limit,
            x_bar: DVector::zeros(n),
            x_hat: DVector::zeros(n),
            scratch: DVector::zeros(n),
            xi: 0.0,
            last_u: 0.0,
        })
    }

    pub fn law(&self) -> &StateFeedbackLaw {
        &self.law
    }

    pub fn estimate(&self) -> &DVector<f64> {
        &self.x_hat
    }

    pub fn reset(&mut self) {
        self.x_bar.fill(0.0);
        self.x_hat.fill(0.0);
        self.xi = 0.0;
        self.last_u = 0.0;
    }

    pub fn update(&mut self, reference: f64, measurement: f64) -> f64 {
        self.update_with_feedforward(reference, measurement, 0.0)
    }

    /// One period with `u_ff` added before the clamp (the command a moving reference needs
    /// in steady state); the integral's conditional stop sees the total.
    pub fn update_with_feedforward(&mut self, reference: f64, measurement: f64, u_ff: f64) -> f64 {
        let m = &self.law.model;
        // Correct the prediction with the new measurement.
        let innovation = measurement - (m.c.dot(&self.x_bar.transpose()));
        self.x_hat.copy_from(&self.x_bar);
        self.x_hat.axpy(innovation, &self.law.l, 1.0);

        let e = reference - measurement;
        let u_unsat = -self.law.k1.dot(&self.x_hat.transpose()) + self.law.k2 * self.xi + u_ff;
        let u = u_unsat.clamp(-self.u_limit, self.u_limit);
        // Conditional integration: hold ξ while saturated in the direction the error pushes.
        let winds_further = self.law.k2 * e * u_unsat > 0.0;
        if u == u_unsat || !winds_further {
            self.xi += m.ts * e;
        }
        // Predict the next state with the command the drive will actually apply.
        self.scratch.gemv(1.0, &m.a, &self.x_hat, 0.0);
        self.scratch.axpy(u, &m.b, 1.0);
        std::mem::swap(&mut self.x_bar, &mut self.scratch);
        self.last_u = u;
        u
    }

    /// Bumpless take-over at `u_applied`: seed the observer at the measured output (other states
    /// zero) and the integral so that the first output equals `u_applied`.
    pub fn track(&mut self, u_applied: f64, measurement: f64) {
        let m = &self.law.model;
        self.x_bar.fill(0.0);
        // Put the measurement into the state that the output reads.
        if let Some((j, cj)) = m.c.iter().enumerate().rev().find(|(_, c)| **c != 0.0) {
            self.x_bar[j] = measurement / cj;
        }
        self.x_hat.copy_from(&self.x_bar);
        let u = u_applied.clamp(-self.u_limit, self.u_limit);
        self.xi = if self.law.k2 != 0.0 {
            (u + self.law.k1.dot(&self.x_hat.transpose())) / self.law.k2
        } else {
            0.0
        };
        self.last_u = u;
    }
}
