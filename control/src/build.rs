//! Building a loop controller: from a loop's gains or tuning, the discretisation choice and
//! what the loop measures, to a [`Controller`] ready to run and the report of how it was
//! obtained. This is where the MPC's measurement-noise model lives: it follows from what the
//! encoder delivers (whole counts, edge-timed or not, or a noisy simulated signal).

use serde::Serialize;

use crate::Complex;
use crate::axis::{Axis, AxisModel, LoopKind};
use crate::controller::{Controller, ControllerKind};
use crate::design::{self, Discretisation};
use crate::error::ControlError;
use crate::identify::OutputSampling;
use crate::mpc::{Mpc, MpcSetup, MpcTuning};
use crate::pid::{AntiWindup, DerivativeOn, PidGains, PidOptions};
use crate::plant::MeasurementConfig;

/// How one loop is to be built, besides its gains.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopBuild {
    /// Which axis (reports say it; the model comes with [`LoopLaws`]).
    pub axis: Axis,
    pub lp: LoopKind,
    pub kind: ControllerKind,
    pub period_s: f64,
    pub discretisation: Discretisation,
    /// Drive limit, Hz (+∞: an ideal drive, for simulations without saturation).
    pub u_limit: f64,
    /// What the loop measures: quantised = encoder counts, velocity as a count difference
    /// (what the encoder node reports); otherwise the simulated signal plus its noise. The
    /// MPC's observer models it.
    pub measurement: MeasurementConfig,
    /// Built for a real-time node (MPC solves get a deadline) rather than a simulation.
    pub realtime: bool,
}

/// The PID of a loop as configured: gains in the paper's continuous form and the options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PidLaw {
    pub gains: PidGains,
    pub derivative_on: DerivativeOn,
    pub anti_windup: AntiWindup,
    /// Set-point weight of the proportional term (1 = the paper's form).
    pub setpoint_weight: f64,
}

/// The state feedback of a loop as configured (the paper's Table 5 form).
#[derive(Debug, Clone, PartialEq)]
pub struct SfLaw {
    pub k1: Vec<f64>,
    pub k2: f64,
    /// Observer poles this many times faster than the fastest pole of plant or loop.
    pub observer_speed: f64,
}

/// Every law a loop may run; [`LoopBuild::kind`] picks one.
#[derive(Debug, Clone, PartialEq)]
pub struct LoopLaws {
    pub model: AxisModel,
    pub pid: PidLaw,
    pub sf: SfLaw,
    pub mpc: MpcTuning,
}

/// The discrete gains actually run.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Gains {
    Pid { kp: f64, ki: f64, kd: f64, tf: f64 },
    StateFeedback { k1: Vec<f64>, k2: f64 },
    Mpc(MpcTuning),
}

/// What was built for a loop and how (for reports and `--json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DesignReport {
    /// How the discrete law was obtained: the discretisation of the paper's gains, or "mpc".
    pub method: String,
    pub note: String,
    pub gains: Gains,
    pub continuous_poles: Vec<[f64; 2]>,
    pub discrete_poles: Vec<[f64; 2]>,
    pub spectral_radius: f64,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub observer_poles: Vec<[f64; 2]>,
}

pub fn discretisation_name(d: Discretisation) -> &'static str {
    match d {
        Discretisation::Direct => "direct",
        Discretisation::PoleMatched => "pole-matched",
    }
}

/// `[re, im]` pairs, as reports carry poles.
pub fn complex_pairs(p: &[Complex<f64>]) -> Vec<[f64; 2]> {
    p.iter().map(|z| [z.re, z.im]).collect()
}

/// The discrete controller for one loop, with the report of how its gains were obtained.
pub fn controller(
    b: &LoopBuild,
    laws: &LoopLaws,
) -> Result<(Controller, DesignReport), ControlError> {
    let plant = laws.model.loop_tf(b.lp);
    match b.kind {
        ControllerKind::Pid => {
            let p = laws.pid;
            let opts = PidOptions {
                derivative_on: p.derivative_on,
                anti_windup: p.anti_windup,
                u_limit: b.u_limit,
                setpoint_weight: p.setpoint_weight,
            };
            let (c, d) =
                design::pid_controller(&plant, p.gains, opts, b.period_s, b.discretisation)?;
            let g = d.gains;
            let report = DesignReport {
                method: discretisation_name(d.method).into(),
                note: d.note,
                gains: Gains::Pid {
                    kp: g.kp,
                    ki: g.ki,
                    kd: g.kd,
                    tf: g.tf,
                },
                continuous_poles: complex_pairs(&d.continuous_poles),
                spectral_radius: design::spectral_radius(&d.discrete_poles),
                discrete_poles: complex_pairs(&d.discrete_poles),
                observer_poles: Vec::new(),
            };
            Ok((c, report))
        }
        ControllerKind::StateFeedback => {
            let s = &laws.sf;
            let (c, d) = design::sf_controller(
                &plant,
                &s.k1,
                s.k2,
                b.u_limit,
                b.period_s,
                b.discretisation,
                s.observer_speed,
            )?;
            let report = DesignReport {
                method: discretisation_name(d.method).into(),
                note: d.note,
                gains: Gains::StateFeedback {
                    k1: d.law.k1.iter().copied().collect(),
                    k2: d.law.k2,
                },
                continuous_poles: complex_pairs(&d.continuous_poles),
                spectral_radius: design::spectral_radius(&d.discrete_poles),
                discrete_poles: complex_pairs(&d.discrete_poles),
                observer_poles: complex_pairs(&d.observer_poles),
            };
            Ok((c, report))
        }
        ControllerKind::Mpc => mpc(b, laws),
    }
}

/// The MPC's measurement model, from what the loop measures: the sampling of its output and
/// the standard deviation of one measurement.
fn mpc_measurement(b: &LoopBuild) -> (OutputSampling, f64) {
    let m = b.measurement;
    let count = 360.0 / m.counts_per_rev;
    let (sampling, std) = match (b.lp, m.quantise) {
        // Counts: the filter measures the angle, ½-count uniform error.
        (_, true) => (
            OutputSampling::PeriodAverage,
            (count * count / 12.0 + m.position_noise_deg.powi(2)).sqrt(),
        ),
        (LoopKind::Position, false) => (OutputSampling::Instant, m.position_noise_deg),
        (LoopKind::Velocity, false) => (OutputSampling::Instant, m.velocity_noise_deg_s),
    };
    // A noiseless simulation still needs R > 0: a hundredth of a count (per period).
    let floor = match b.lp {
        LoopKind::Position => 0.01 * count,
        LoopKind::Velocity if m.quantise => 0.01 * count,
        LoopKind::Velocity => 0.01 * count / b.period_s,
    };
    let sampling = match b.lp {
        LoopKind::Velocity => sampling,
        LoopKind::Position => OutputSampling::Instant,
    };
    (sampling, std.max(floor))
}

fn mpc(b: &LoopBuild, laws: &LoopLaws) -> Result<(Controller, DesignReport), ControlError> {
    if !b.u_limit.is_finite() {
        return Err(ControlError::OutOfRange {
            what: "u_limit",
            reason:
                "MPC is designed for the drive limit and needs a finite one (no --no-saturation)"
                    .into(),
        });
    }
    let (measurement, measurement_std) = mpc_measurement(b);
    let count = 360.0 / b.measurement.counts_per_rev;
    let setup = MpcSetup {
        model: laws.model,
        loop_kind: b.lp,
        ts: b.period_s,
        u_limit: b.u_limit,
        measurement,
        measurement_std,
        // Edge-timed samples: the angle at the edge is known to the timer's 1 µs (0.003 count
        // at 10 deg/s); a hundredth of a count leaves room for the model's second-order
        // back-extrapolation over the edge's age.
        timed_std: (b.lp == LoopKind::Velocity && b.measurement.quantise).then_some(0.01 * count),
        realtime: b.realtime,
    };
    let t = laws.mpc;
    let mpc = Mpc::new(setup, t)?;
    let report = DesignReport {
        method: "mpc".into(),
        note: format!(
            "constrained MPC (Clarabel QP) on the exact ZOH model, Kalman load observer; horizon {} periods in {} blocked moves; {} velocity measurement",
            t.horizon,
            mpc.block_starts().len(),
            match setup.measurement {
                OutputSampling::Instant => "instantaneous",
                OutputSampling::PeriodAverage => "count-difference",
            }
        ),
        gains: Gains::Mpc(t),
        continuous_poles: Vec::new(),
        spectral_radius: f64::NAN,
        discrete_poles: Vec::new(),
        observer_poles: Vec::new(),
    };
    Ok((Controller::Mpc(Box::new(mpc)), report))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build(lp: LoopKind, kind: ControllerKind, quantise: bool) -> LoopBuild {
        LoopBuild {
            axis: Axis::Ascension,
            lp,
            kind,
            period_s: 0.01,
            discretisation: Discretisation::PoleMatched,
            u_limit: 350_000.0,
            measurement: MeasurementConfig {
                quantise,
                counts_per_rev: 101_600.0,
                position_noise_deg: 0.0,
                velocity_noise_deg_s: 0.0,
                seed: 1,
                edge_timing: true,
            },
            realtime: false,
        }
    }

    #[test]
    fn mpc_measurement_follows_the_encoder() {
        let count = 360.0 / 101_600.0;
        let (s, std) = mpc_measurement(&build(LoopKind::Velocity, ControllerKind::Mpc, true));
        assert_eq!(s, OutputSampling::PeriodAverage);
        assert!(
            (std - count / 12f64.sqrt()).abs() < 1e-12,
            "½-count uniform error"
        );
        let (s, std) = mpc_measurement(&build(LoopKind::Position, ControllerKind::Mpc, false));
        assert_eq!(s, OutputSampling::Instant);
        assert!(
            (std - 0.01 * count).abs() < 1e-15,
            "the floor of a noiseless simulation"
        );
        let (_, std) = mpc_measurement(&build(LoopKind::Velocity, ControllerKind::Mpc, false));
        assert!(
            (std - count).abs() < 1e-12,
            "a hundredth of a count per 10 ms period"
        );
    }

    #[test]
    fn mpc_needs_a_finite_drive_limit() {
        let laws = LoopLaws {
            model: AxisModel::paper(Axis::Ascension),
            pid: PidLaw {
                gains: PidGains {
                    kp: 1.0,
                    ki: 0.0,
                    kd: 0.0,
                    tf: 0.0,
                },
                derivative_on: DerivativeOn::Error,
                anti_windup: AntiWindup::None,
                setpoint_weight: 1.0,
            },
            sf: SfLaw {
                k1: vec![],
                k2: 0.0,
                observer_speed: 4.0,
            },
            mpc: MpcTuning {
                horizon: 30,
                moves: 6,
                output_weight: 1.0,
                input_weight: 0.01,
                rate_weight: 0.1,
                rate_limit_hz_s: None,
                load_drift_hz: 100.0,
                max_iter: 50,
                time_limit_s: 0.005,
                input_delay_s: 0.0,
            },
        };
        let mut b = build(LoopKind::Velocity, ControllerKind::Mpc, true);
        b.u_limit = f64::INFINITY;
        let e = controller(&b, &laws).expect_err("infinite limit");
        assert!(e.to_string().contains("finite"), "{e}");
    }
}
