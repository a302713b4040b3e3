//! Discrete PID in parallel form `Kp + Ki/s + Kd·s/(Tf·s + 1)` (MATLAB's parallel PID).
//!
//! Discretisation: backward Euler for the integral and for the derivative filter, which is
//! stable for every `Tf ≥ 0` (forward Euler would need `Tf > Ts/2`):
//! `I[k] = I[k−1] + Ki·Ts·e[k]`,
//! `D[k] = Tf/(Tf+Ts)·D[k−1] + Kd/(Tf+Ts)·(v[k] − v[k−1])` with `v = e` or `v = −y`.
//! The output is clamped at the actuator limit; the integrator is protected by back-calculation
//! (`I += Ts/Tt·(u_sat − u)`) or conditional integration.

use serde::{Deserialize, Serialize};

use crate::error::{ControlError, finite};

/// What the derivative term differentiates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DerivativeOn {
    /// `e = r − y`: the paper's parallel form; a reference step gives a derivative kick.
    #[default]
    Error,
    /// `−y`: no kick on reference steps, same closed-loop poles.
    Measurement,
}

/// Integrator protection when the actuator saturates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AntiWindup {
    /// No protection (for comparison only).
    None,
    /// Back-calculation with tracking time `Tt` (s); `tt = None` picks `√(Ti·Td)`, or `Ti`
    /// when `Kd = 0`, as ros2_control's `control_toolbox` does.
    BackCalculation { tt: Option<f64> },
    /// Integrate only while unsaturated, or when the error drives the output out of saturation.
    #[default]
    Conditional,
}

/// Continuous-form PID gains, units Hz per unit of error (error in deg/s or deg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PidGains {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    /// Derivative filter time constant (s); 0 = unfiltered backward difference.
    pub tf: f64,
}

impl PidGains {
    pub fn validate(&self) -> Result<(), ControlError> {
        finite("kp", self.kp)?;
        finite("ki", self.ki)?;
        finite("kd", self.kd)?;
        finite("tf", self.tf)?;
        if self.tf < 0.0 {
            return Err(ControlError::OutOfRange {
                what: "tf",
                reason: "must be ≥ 0".into(),
            });
        }
        Ok(())
    }
}

/// PID configuration besides the gains.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PidOptions {
    pub derivative_on: DerivativeOn,
    pub anti_windup: AntiWindup,
    /// Output clamp, Hz (symmetric).
    pub u_limit: f64,
    /// Set-point weight `b` of the proportional term, `Kp·(b·r − y)` (2-DOF PID): 1 is the
    /// paper's parallel form; `b < 1` softens the response to reference steps without moving
    /// the closed-loop poles or the load response. The integral always acts on `r − y`.
    pub setpoint_weight: f64,
}

/// A running discrete PID.
#[derive(Debug, Clone)]
pub struct Pid {
    gains: PidGains,
    options: PidOptions,
    ts: f64,
    integral: f64,
    derivative: f64,
    prev_v: f64,
    last_u: f64,
}

impl Pid {
    pub fn new(gains: PidGains, options: PidOptions, ts: f64) -> Result<Self, ControlError> {
        gains.validate()?;
        finite("ts", ts)?;
        // u_limit may be +∞ (simulations without saturation), never NaN or ≤ 0.
        if ts <= 0.0 || options.u_limit.is_nan() || options.u_limit <= 0.0 {
            return Err(ControlError::OutOfRange {
                what: "ts/u_limit",
                reason: "sample time and output limit must be positive".into(),
            });
        }
        finite("setpoint_weight", options.setpoint_weight)?;
        if !(0.0..=1.0).contains(&options.setpoint_weight) {
            return Err(ControlError::OutOfRange {
                what: "setpoint_weight",
                reason: format!("must be within 0..=1, got {}", options.setpoint_weight),
            });
        }
        if let AntiWindup::BackCalculation { tt: Some(tt) } = options.anti_windup {
            finite("tt", tt)?;
            if tt <= 0.0 {
                return Err(ControlError::OutOfRange {
                    what: "tt",
                    reason: "must be > 0".into(),
                });
            }
        }
        Ok(Self {
            gains,
            options,
            ts,
            integral: 0.0,
            derivative: 0.0,
            prev_v: 0.0,
            last_u: 0.0,
        })
    }

    pub fn gains(&self) -> PidGains {
        self.gains
    }

    pub fn options(&self) -> PidOptions {
        self.options
    }

    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Tracking time actually used by back-calculation.
    pub fn tracking_time(&self) -> f64 {
        let g = self.gains;
        match self.options.anti_windup {
            AntiWindup::BackCalculation { tt: Some(tt) } => tt,
            _ => {
                // |Ti|, |Td| because the paper's declination velocity design has Kp < 0.
                let ti = if g.ki != 0.0 {
                    (g.kp / g.ki).abs()
                } else {
                    f64::INFINITY
                };
                let td = if g.kp != 0.0 {
                    (g.kd / g.kp).abs()
                } else {
                    0.0
                };
                let tt = if g.kd == 0.0 || td == 0.0 {
                    ti
                } else {
                    (ti * td).sqrt()
                };
                // Never faster than one sample: a smaller Tt over-corrects in discrete time.
                if tt.is_finite() {
                    tt.max(self.ts)
                } else {
                    self.ts
                }
            }
        }
    }

    /// Back to rest: zero integral, derivative state and memory.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.derivative = 0.0;
        self.prev_v = 0.0;
        self.last_u = 0.0;
    }

    /// One control period: reference and measurement in, clamped command (Hz) out.
    pub fn update(&mut self, reference: f64, measurement: f64) -> f64 {
        self.update_with_feedforward(reference, measurement, 0.0)
    }

    /// One period with `u_ff` added to the law's output before the clamp (the command a
    /// moving reference needs in steady state): the anti-windup sees the total, so the
    /// integral does not wind against a feed-forward that saturates.
    pub fn update_with_feedforward(&mut self, reference: f64, measurement: f64, u_ff: f64) -> f64 {
        let g = self.gains;
        let ts = self.ts;
        let e = reference - measurement;
        let v = match self.options.derivative_on {
            DerivativeOn::Error => e,
            DerivativeOn::Measurement => -measurement,
        };
        let denom = g.tf + ts;
        self.derivative = g.tf / denom * self.derivative + g.kd / denom * (v - self.prev_v);
        self.prev_v = v;

        let p = g.kp * (self.options.setpoint_weight * reference - measurement);
        let candidate_i = self.integral + g.ki * ts * e;
        let u_unsat = p + candidate_i + self.derivative + u_ff;
        let lim = self.options.u_limit;
        let u = u_unsat.clamp(-lim, lim);
        self.integral = match self.options.anti_windup {
            AntiWindup::None => candidate_i,
            AntiWindup::BackCalculation { .. } => {
                candidate_i + ts / self.tracking_time() * (u - u_unsat)
            }
            AntiWindup::Conditional => {
                let saturated = u != u_unsat;
                // Integrating is allowed when it moves the output back toward the linear range.
                let winds_further = (g.ki * e) * u_unsat > 0.0;
                if saturated && winds_further {
                    self.integral
                } else {
                    candidate_i
                }
            }
        };
        self.last_u = u;
        u
    }

    /// Bumpless gain change: keep the last output by re-seeding the integral as
    /// `u_applied − P_new − D_new` (the derivative state is rescaled to the new Kd).
    pub fn set_gains(
        &mut self,
        gains: PidGains,
        reference: f64,
        measurement: f64,
    ) -> Result<(), ControlError> {
        gains.validate()?;
        let old = self.gains;
        self.derivative = if old.kd != 0.0 {
            self.derivative * gains.kd / old.kd
        } else {
            0.0
        };
        self.gains = gains;
        let ep = self.options.setpoint_weight * reference - measurement;
        self.integral = self.last_u - gains.kp * ep - self.derivative;
        Ok(())
    }

    /// Bumpless take-over from another source (manual command, another controller): start from
    /// `u_applied` with no derivative kick.
    pub fn track(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        let e = reference - measurement;
        self.prev_v = match self.options.derivative_on {
            DerivativeOn::Error => e,
            DerivativeOn::Measurement => -measurement,
        };
        self.derivative = 0.0;
        let lim = self.options.u_limit;
        self.last_u = u_applied.clamp(-lim, lim);
        let ep = self.options.setpoint_weight * reference - measurement;
        self.integral = self.last_u - self.gains.kp * ep;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn opts(aw: AntiWindup) -> PidOptions {
        PidOptions {
            derivative_on: DerivativeOn::Error,
            anti_windup: aw,
            u_limit: 100.0,
            setpoint_weight: 1.0,
        }
    }

    #[test]
    fn proportional_integral_sequence_matches_hand_computation() {
        let g = PidGains {
            kp: 2.0,
            ki: 10.0,
            kd: 0.0,
            tf: 0.0,
        };
        let mut pid = Pid::new(g, opts(AntiWindup::None), 0.1).expect("valid");
        // e = 1 each step: u[k] = 2 + 10·0.1·(k+1)
        for k in 0..5 {
            let u = pid.update(1.0, 0.0);
            assert!((u - (2.0 + (k + 1) as f64)).abs() < 1e-12);
        }
    }

    #[test]
    fn filtered_derivative_of_a_step_decays_geometrically() {
        let g = PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 1.0,
            tf: 0.1,
        };
        let mut pid = Pid::new(g, opts(AntiWindup::None), 0.1).expect("valid");
        // Step in e at k=0 from rest: D0 = Kd/(Tf+Ts) = 5, then ×Tf/(Tf+Ts) = 0.5 each step.
        let mut expect = 5.0;
        for _ in 0..4 {
            let u = pid.update(1.0, 0.0);
            assert!((u - expect).abs() < 1e-12, "{u} vs {expect}");
            expect *= 0.5;
        }
    }

    #[test]
    fn derivative_on_measurement_has_no_setpoint_kick() {
        let g = PidGains {
            kp: 0.0,
            ki: 0.0,
            kd: 1.0,
            tf: 0.0,
        };
        let mut pid = Pid::new(
            g,
            PidOptions {
                derivative_on: DerivativeOn::Measurement,
                ..opts(AntiWindup::None)
            },
            0.01,
        )
        .expect("valid");
        assert_eq!(pid.update(10.0, 0.0), 0.0);
    }

    /// 2-DOF: the weight scales only the reference in the proportional term; a change of the
    /// measurement (a load) gets the full Kp, and weights outside 0..=1 are refused.
    #[test]
    fn setpoint_weight_scales_only_the_reference() {
        let g = PidGains {
            kp: 2.0,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        };
        let with = |b: f64| {
            Pid::new(
                g,
                PidOptions {
                    setpoint_weight: b,
                    ..opts(AntiWindup::None)
                },
                0.01,
            )
        };
        let mut half = with(0.5).expect("valid");
        assert_eq!(half.update(10.0, 0.0), 10.0);
        assert_eq!(half.update(0.0, 3.0), -6.0);
        assert!(with(1.5).is_err() && with(f64::NAN).is_err());
    }

    /// Under sustained saturation an unprotected integrator winds up without bound; both
    /// protections keep it bounded and recover far sooner when the error reverses.
    #[test]
    fn anti_windup_bounds_the_integrator() {
        let g = PidGains {
            kp: 1.0,
            ki: 50.0,
            kd: 0.0,
            tf: 0.0,
        };
        let run = |aw| {
            let mut pid = Pid::new(g, opts(aw), 0.01).expect("valid");
            for _ in 0..1000 {
                pid.update(1000.0, 0.0); // demands far beyond the ±100 clamp
            }
            let wound = pid.integral();
            // Error reverses: count samples until the output leaves +saturation.
            let mut n = 0;
            while pid.update(-1.0, 0.0) >= 100.0 && n < 100_000 {
                n += 1;
            }
            (wound, n)
        };
        let (i_none, n_none) = run(AntiWindup::None);
        let (i_bc, n_bc) = run(AntiWindup::BackCalculation { tt: None });
        let (i_ci, n_ci) = run(AntiWindup::Conditional);
        assert!(i_none > 400_000.0, "plain integrator winds up: {i_none}");
        assert!(i_bc < 200.0 && i_ci < 200.0, "protected: {i_bc} {i_ci}");
        assert!(
            n_none > 100 * (n_bc + 1) && n_none > 100 * (n_ci + 1),
            "{n_none} {n_bc} {n_ci}"
        );
    }

    #[test]
    fn output_is_clamped() {
        let g = PidGains {
            kp: 1e9,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        };
        let mut pid = Pid::new(g, opts(AntiWindup::Conditional), 0.01).expect("valid");
        assert_eq!(pid.update(1.0, 0.0), 100.0);
        assert_eq!(pid.update(-1.0, 0.0), -100.0);
    }

    #[test]
    fn gain_change_is_bumpless() {
        let g = PidGains {
            kp: 2.0,
            ki: 5.0,
            kd: 0.1,
            tf: 0.02,
        };
        let mut pid = Pid::new(g, opts(AntiWindup::Conditional), 0.01).expect("valid");
        let mut u = 0.0;
        for _ in 0..50 {
            u = pid.update(3.0, 1.0);
        }
        pid.set_gains(
            PidGains {
                kp: 8.0,
                ki: 1.0,
                kd: 0.0,
                tf: 0.0,
            },
            3.0,
            1.0,
        )
        .expect("valid");
        let u_next = pid.update(3.0, 1.0);
        // Only one integration step of the new Ki separates the two outputs.
        assert!(
            (u_next - u).abs() <= 1.0 * 0.01 * 2.0 + 1e-9,
            "{u} → {u_next}"
        );
    }

    #[test]
    fn rejects_non_finite_gains() {
        let g = PidGains {
            kp: f64::NAN,
            ki: 0.0,
            kd: 0.0,
            tf: 0.0,
        };
        let err = Pid::new(g, opts(AntiWindup::None), 0.01).expect_err("NaN gain");
        assert!(err.to_string().contains("kp"));
    }
}
