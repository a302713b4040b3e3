//! Constrained linear MPC for one axis loop, solved every period by Clarabel (interior-point QP).
//!
//! Model: the physical axis of [`crate::plant`], ZOH at `Ts`, states `[ω, ω̇]` (velocity loop)
//! or `[θ, ω, ω̇]` (position loop), driven by `u + d`, where `d` is a constant load expressed
//! in Hz at the drive input — the same load the paper's disturbance test applies.
//!
//! * **Offset-free.** A current-estimator Kalman filter estimates the state and `d` from the
//!   encoder; the plan is made for the estimated `d` and the steady input `u_ss(r, d)`, so a
//!   constant load leaves no steady error (Muske & Badgwell; Pannocchia & Rawlings).
//! * **Measurement.** `Instant` (the simulated velocity at the sample) or `PeriodAverage`
//!   (encoder counts). On counts the filter measures the encoder angle, given by the node
//!   ([`Mpc::set_encoder_angle`]) or summed back from count differences: its quantisation
//!   error is white (±½ count), where the differences' error is not, so the filter stays
//!   optimal. The measurement noise is the sensor's (`MpcSetup::measurement_std`): ½-count
//!   quantisation for the encoder, or the simulation's noise. When the encoder timed an edge
//!   since the last sample, the filter measures the edge's angle, exact, at its time
//!   (θ − aω + ½a²ω̇ for an edge `a` before the sample) to `MpcSetup::timed_std`: this is
//!   what lets the velocity loop see a load step in time.
//! * **Slow rates.** The filter runs its covariance every period, so an exact edge after many
//!   coarse samples gets the gain its real uncertainty calls for; on a count it was on before,
//!   a sample says only that the angle is still inside it (see `observe`). With one steady
//!   gain for exact edges the loop ran away below a count per period.
//! * **Cost** over `N` steps, input normalised by the drive limit `U` (`v = u/U`):
//!   `Σ q (z − r)² + (x_N − x_ss)ᵀ P (x_N − x_ss) + Σ ρ (v − v_ss)² + Σ σ (v_j − v_{j−1})²`,
//!   `P` the LQR Riccati solution (the unconstrained tail beyond `N`). Inputs are blocked:
//!   `moves` free values, held over blocks that grow geometrically, so a long horizon costs
//!   few decision variables.
//! * **Constraints:** `|u| ≤ U` and optionally `|Δu| ≤ rate·Ts` per step.
//! * **Preview:** when the future reference is known it enters the cost step by step.
//!
//! If the solver fails (status other than solved, non-finite solution, iteration or time
//! limit: on a slow box the QP may not finish within its budget), the controller applies, for
//! that cycle, the law the terminal cost stands for: the unconstrained LQR optimum for the
//! estimated state, clamped to `±U` — a few multiply-adds, so the drive gets its command in
//! time whatever the machine. With nothing trustworthy to act on (a non-finite measurement or
//! reference) it applies the next input of the last feasible plan instead, shifted by the
//! steps since it was computed, and zero once that plan is used up. Every such cycle is
//! counted in [`MpcStats::fallbacks`]. The output is always finite and within `±U`.

use clarabel::solver::{DefaultSolver, IPSolver, SolverStatus};
use nalgebra::{DMatrix, DVector, Matrix4, Vector4};
use serde::{Deserialize, Serialize};

use crate::axis::{AxisModel, LoopKind};
use crate::encoder::EncoderAngle;
use crate::error::{ControlError, finite};
use crate::identify::OutputSampling;

mod design;
#[cfg(test)]
use design::{blocks, dare};

/// How far past the border of the count it is still on the filter's predicted angle may go
/// before the border pulls it back, counts. Measuring the border whenever the prediction
/// touches it reads the filter's own uncertainty as a load, and a slow axis then pulses
/// (stick-slip); a prediction a count past a border the axis has not crossed has gone wrong.
const BORDER_SLACK_COUNTS: f64 = 1.0;

/// Tuning of one MPC loop (all weights on normalised quantities: error in the loop's unit,
/// input as a fraction of the drive limit).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MpcTuning {
    /// Prediction horizon, periods.
    pub horizon: usize,
    /// Free input values over the horizon (blocked moves).
    pub moves: usize,
    /// Weight `q` on the squared tracking error.
    pub output_weight: f64,
    /// Weight `ρ` on `(v − v_ss)²`.
    pub input_weight: f64,
    /// Weight `σ` on `(Δv)²`.
    pub rate_weight: f64,
    /// Optional drive slew limit, Hz/s (`None` = only the amplitude limit).
    #[serde(default)]
    pub rate_limit_hz_s: Option<f64>,
    /// How fast the load may change: standard deviation of its change per period, Hz. The
    /// Kalman filter's only process noise: larger = a load step is recognised sooner, and more
    /// encoder quantisation reaches the drive.
    pub load_drift_hz: f64,
    /// Interior-point iteration limit per solve.
    pub max_iter: u32,
    /// Wall-clock budget per solve in a real-time node, s (simulations have no deadline).
    pub time_limit_s: f64,
    /// The drive's delay from a command to its action, s, under one period (0: none). The
    /// model then carries it: each period's input acts from `input_delay_s` after the sample,
    /// the previous one before that (a state of the prediction).
    #[serde(default)]
    pub input_delay_s: f64,
}

impl MpcTuning {
    pub fn validate(&self) -> Result<(), ControlError> {
        let bad = |what: &'static str, reason: &str| {
            Err(ControlError::OutOfRange {
                what,
                reason: reason.into(),
            })
        };
        if !(2..=2000).contains(&self.horizon) {
            return bad("horizon", "must be 2..=2000 periods");
        }
        if self.moves == 0 || self.moves > self.horizon || self.moves > 100 {
            return bad("moves", "must be 1..=min(horizon, 100)");
        }
        for (what, v) in [
            ("output_weight", self.output_weight),
            ("input_weight", self.input_weight),
            ("rate_weight", self.rate_weight),
            ("load_drift_hz", self.load_drift_hz),
        ] {
            finite(what, v)?;
            if v < 0.0 {
                return bad(what, "must be ≥ 0");
            }
        }
        if self.output_weight <= 0.0 || self.input_weight <= 0.0 {
            return bad(
                "output_weight/input_weight",
                "must be > 0 (the Riccati tail needs both)",
            );
        }
        if self.load_drift_hz <= 0.0 {
            return bad(
                "load_drift_hz",
                "must be > 0, or the load is never estimated and ess ≠ 0",
            );
        }
        if let Some(r) = self.rate_limit_hz_s {
            finite("rate_limit_hz_s", r)?;
            if r <= 0.0 {
                return bad("rate_limit_hz_s", "must be > 0");
            }
        }
        if self.max_iter == 0 {
            return bad("max_iter", "must be ≥ 1");
        }
        finite("time_limit_s", self.time_limit_s)?;
        if self.time_limit_s <= 0.0 {
            return bad("time_limit_s", "must be > 0");
        }
        finite("input_delay_s", self.input_delay_s)?;
        if self.input_delay_s < 0.0 {
            return bad("input_delay_s", "must be ≥ 0");
        }
        Ok(())
    }
}

/// Everything the controller needs besides its tuning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MpcSetup {
    pub model: AxisModel,
    pub loop_kind: LoopKind,
    pub ts: f64,
    /// Drive limit `U`, Hz (finite: the constraint is the point of MPC).
    pub u_limit: f64,
    pub measurement: OutputSampling,
    /// Standard deviation of what the filter measures (deg for an angle, deg/s for an
    /// instantaneous velocity): `(360°/cpr)/√12` for an encoder's counts. Must be > 0.
    pub measurement_std: f64,
    /// Velocity loop on encoder counts whose edges may be timed: the standard deviation of
    /// an edge's angle measured at the edge's time, deg. The filter then has a second, faster
    /// gain for the samples whose encoder angle ([`Mpc::set_encoder_angle`]) carries an edge;
    /// the others keep the ½-count gain. `None`: one gain.
    pub timed_std: Option<f64>,
    /// A real-time node: solves are held to `time_limit_s`. In a simulation (offline or
    /// stepped SYNC) the plant waits for the controller, so no deadline applies and results
    /// never depend on how busy the machine is.
    pub realtime: bool,
}

/// Counters a node reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MpcStats {
    pub solves: u64,
    /// Cycles where the solver's answer was not used (see the module documentation).
    pub fallbacks: u64,
    /// Of those, solves the time limit stopped (the QP did not finish within its budget).
    pub time_limited: u64,
    /// Solver time of the last solve, s (Clarabel's own measurement).
    pub last_solve_s: f64,
    pub last_iterations: u32,
    pub last_status_ok: bool,
}

/// Model predictive controller of one loop.
pub struct Mpc {
    setup: MpcSetup,
    tuning: MpcTuning,
    /// Physical prediction model (normalised input).
    phi: DMatrix<f64>,
    /// Observer model: `[(θ); ω; ω̇; d̃]` (θ whenever the filter measures the angle); its
    /// state matrix is `kf_a`. `bo` is last period's input's column, `bo1` (with a drive
    /// delay) the one before's, which acted over the delay at the start of the period.
    bo: DVector<f64>,
    bo1: Option<DVector<f64>>,
    /// The filter's model, noise and covariance (after the last correction), padded to 4×4.
    kf_a: Matrix4<f64>,
    kf_q: Matrix4<f64>,
    kf_p: Matrix4<f64>,
    /// The steady covariance every run starts from (after a correction), and before one:
    /// the most the filter is ever unsure of (a slow axis between edges learns nothing new,
    /// but its load cannot have wandered off without limit either).
    kf_p0: Matrix4<f64>,
    kf_prior: Matrix4<f64>,
    /// One encoder count, deg: learnt from the first timed edge (it lies half a count from
    /// the count's centre).
    count_deg: Option<f64>,
    r_coarse: f64,
    /// Variance of an edge-timed angle; `None`: edges are not measured.
    r_timed: Option<f64>,
    /// The encoder angle of this sample, where the node gave it.
    encoder: Option<EncoderAngle>,
    /// Where the measured angle's zero is (keeps the numbers small).
    angle_origin: Option<f64>,
    /// Index of the prediction state `x_p` inside the observer state.
    xp_at: usize,
    /// Velocity loop on count differences: the angle rebuilt from them.
    angle: f64,
    /// Condensed-cost pieces (see `new`).
    wz: DMatrix<f64>,
    gx: DMatrix<f64>,
    g1: DVector<f64>,
    wt: DMatrix<f64>,
    phi_n: DMatrix<f64>,
    s1: DVector<f64>,
    block_len: DVector<f64>,
    block_start: Vec<usize>,
    dc_gain_norm: f64,
    /// The LQR gain of the terminal cost (`v = v_ss − K·(x − x_ss)`): the bounded-time law a
    /// failed solve falls back to.
    lqr_gain: DVector<f64>,
    /// The steady input of the last period's target.
    v_ss: f64,
    solver: DefaultSolver<f64>,
    rate_step: Option<f64>,
    // State.
    x_hat: DVector<f64>,
    v_prev: f64,
    /// The input of the period before last (what still acts over a drive delay).
    v_prev2: f64,
    /// The prediction's state now: the physical states of `x_hat`, and with a drive delay
    /// the input still to act (scratch, filled every period).
    xp: DVector<f64>,
    initialised: bool,
    plan: Vec<f64>,
    plan_age: usize,
    stats: MpcStats,
    // Scratch (no allocation per cycle besides the solver's own).
    zfree: DVector<f64>,
    xfree: DVector<f64>,
    target: DVector<f64>,
    f: DVector<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    refs: Vec<f64>,
}

impl std::fmt::Debug for Mpc {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mpc")
            .field("setup", &self.setup)
            .field("tuning", &self.tuning)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Clone for Mpc {
    /// A fresh controller with the same design (the solver workspace is rebuilt).
    fn clone(&self) -> Self {
        match Mpc::new(self.setup, self.tuning) {
            Ok(m) => m,
            // `new` succeeded once with these very inputs; it is deterministic.
            Err(e) => unreachable!("rebuilding an MPC that was built before: {e}"),
        }
    }
}

impl Mpc {
    pub fn new(setup: MpcSetup, tuning: MpcTuning) -> Result<Self, ControlError> {
        tuning.validate()?;
        design::check(&setup)?;
        design::check_delay(&setup, &tuning)?;
        let (phi3, gam3) = design::zoh3(&setup.model, setup.ts);
        let split = design::delayed(&setup.model, setup.ts, tuning.input_delay_s);
        let model = design::prediction(&setup, &phi3, &gam3, split.as_ref());
        let observer = design::observer(&setup, &tuning, &phi3, &gam3, split.as_ref())?;
        let cost = design::condensed(&model, &tuning)?;
        let qp = design::qp(&cost, &setup, &tuning)?;
        let (n, np, nb) = (tuning.horizon, model.phi.nrows(), cost.block_start.len());
        Ok(Self {
            setup,
            tuning,
            phi: model.phi,
            lqr_gain: cost.lqr_gain,
            v_ss: 0.0,

            x_hat: DVector::zeros(observer.states),
            bo: observer.bo,
            bo1: observer.bo1,
            kf_a: observer.kf_a,
            kf_q: observer.kf_q,
            kf_p: observer.kf_p0,
            kf_p0: observer.kf_p0,
            kf_prior: observer.kf_prior,
            count_deg: None,
            r_coarse: observer.r_coarse,
            r_timed: observer.r_timed,
            encoder: None,
            angle_origin: None,
            xp_at: observer.xp_at,
            angle: 0.0,
            wz: cost.wz,
            gx: cost.gx,
            g1: cost.g1,
            wt: cost.wt,
            phi_n: cost.phi_n,
            s1: cost.s1,
            block_len: cost.block_len,
            block_start: cost.block_start,
            dc_gain_norm: setup.model.dc_gain() * setup.u_limit,
            solver: qp.solver,
            rate_step: qp.rate_step,
            v_prev: 0.0,
            v_prev2: 0.0,
            xp: DVector::zeros(np),
            initialised: false,
            plan: Vec::with_capacity(n),
            plan_age: 0,
            stats: MpcStats::default(),
            zfree: DVector::zeros(n),
            xfree: DVector::zeros(np),
            target: DVector::zeros(np),
            f: DVector::zeros(nb),
            q: vec![0.0; nb],
            b: qp.b,
            refs: vec![0.0; n + 1],
        })
    }

    pub fn tuning(&self) -> MpcTuning {
        self.tuning
    }

    pub fn setup(&self) -> MpcSetup {
        self.setup
    }

    pub fn stats(&self) -> MpcStats {
        self.stats
    }

    /// Estimated load, Hz at the drive input.
    pub fn load_estimate_hz(&self) -> f64 {
        self.x_hat[self.x_hat.len() - 1] * self.setup.u_limit
    }

    /// Whether the filter measures the angle (position loops; velocity on count differences).
    pub fn measures_angle(&self) -> bool {
        self.setup.loop_kind == LoopKind::Position || self.xp_at == 1
    }

    /// The encoder angle behind the next measurement (a velocity loop on a node): the filter
    /// measures it instead of rebuilding the angle from velocities, and, when an edge was
    /// timed, measures the edge's angle at its time with the timed gain (`timed_std`).
    /// Ignored by a loop that does not measure the angle.
    pub fn set_encoder_angle(&mut self, angle: EncoderAngle) {
        let ok = angle.angle_deg.is_finite()
            && angle
                .edge
                .is_none_or(|e| e.age_s.is_finite() && e.age_s >= 0.0 && e.offset_deg.is_finite());
        self.encoder = ok.then_some(angle);
    }

    /// Block starts of the input plan.
    pub fn block_starts(&self) -> &[usize] {
        &self.block_start
    }

    fn np(&self) -> usize {
        self.phi.nrows()
    }

    /// Observer: predict with the input applied last period, correct with `y`.
    fn observe(&mut self, y: f64) {
        let rebuilds_angle = self.setup.loop_kind == LoopKind::Velocity && self.xp_at == 1;
        let encoder = self.encoder.take().filter(|_| rebuilds_angle);
        let mut edge = None;
        let mut same_count = false;
        let y = match encoder {
            // The node's encoder angle, relative to an origin kept near it (f64 resolution).
            Some(e) => {
                let origin = *self.angle_origin.get_or_insert(e.angle_deg);
                let mut rel = e.angle_deg - origin;
                if rel.abs() > 3600.0 {
                    self.angle_origin = Some(origin + rel);
                    self.x_hat[0] -= rel;
                    rel = 0.0;
                }
                // A later sample without the angle goes on from here.
                same_count = rel == self.angle;
                self.angle = rel;
                edge = e.edge.filter(|_| self.r_timed.is_some());
                if let Some(c) = edge {
                    self.count_deg = Some(2.0 * c.offset_deg.abs());
                }
                rel + edge.map_or(0.0, |c| c.offset_deg)
            }
            None if rebuilds_angle => {
                // Count difference → angle. Keep it small (f64 resolution), shifting the
                // estimate with it: the loop does not care where the axis is.
                self.angle += y * self.setup.ts;
                if self.angle.abs() > 3600.0 {
                    let shift = self.angle;
                    self.angle -= shift;
                    self.x_hat[0] -= shift;
                }
                self.angle
            }
            None => y,
        };
        if !self.initialised {
            // Start at rest at the measurement: no transient from a zero initial guess.
            self.x_hat.fill(0.0);
            self.x_hat[0] = y;
            if self.xp_at == 1 {
                self.x_hat[1] = 0.0;
            }
            self.kf_p = self.kf_p0;
            self.initialised = true;
            return;
        }
        // Predict with the input applied last period.
        let n = self.x_hat.len();
        let mut x = Vector4::zeros();
        let mut b = Vector4::zeros();
        for i in 0..n {
            x[i] = self.x_hat[i];
            b[i] = self.bo[i];
        }
        let mut pred = self.kf_a * x + b * self.v_prev;
        if let Some(bo1) = &self.bo1 {
            for i in 0..n {
                pred[i] += bo1[i] * self.v_prev2;
            }
        }
        let p = self.kf_a * self.kf_p * self.kf_a.transpose() + self.kf_q;
        // What this sample says. With edge times: the edge (crossed `a` before the sample,
        // under a period: θ − aω + ½a²ω̇ then), exact; or, on the same count as before, that
        // the angle is still inside it, which is news only if the prediction left it (then
        // the axis is near the count's border, ±½ count). Otherwise the count's centre, ±½
        // count.
        let centre = (
            Vector4::x(),
            y - edge.map_or(0.0, |c| c.offset_deg),
            self.r_coarse,
        );
        let (c, z, r) = match (self.r_timed, edge, self.count_deg) {
            (Some(r_t), Some(e), _) => {
                let a = e.age_s;
                (Vector4::new(1.0, -a, 0.5 * a * a, 0.0), y, r_t)
            }
            (Some(_), None, Some(q)) if same_count => {
                let (low, high) = (y - 0.5 * q, y + 0.5 * q);
                let slack = BORDER_SLACK_COUNTS * q;
                if (low - slack..=high + slack).contains(&pred[0]) {
                    // Nothing learnt: the prediction stands, its uncertainty bounded.
                    let grown = (0..n).any(|i| p[(i, i)] > self.kf_prior[(i, i)]);
                    self.kf_p = if grown { self.kf_prior } else { p };
                    for i in 0..n {
                        self.x_hat[i] = pred[i];
                    }
                    return;
                }
                (Vector4::x(), pred[0].clamp(low, high), self.r_coarse)
            }
            _ => centre,
        };
        let s = c.dot(&(p * c)) + r;
        let k = p * c / s;
        let innov = z - c.dot(&pred);
        let x = pred + k * innov;
        // Joseph form: stays symmetric and positive however small r is.
        let ikc = Matrix4::identity() - k * c.transpose();
        let next = ikc * p * ikc.transpose() + k * k.transpose() * r;
        // Back at the steady covariance (every period without an edge, once it has settled):
        // take it exactly, so that a loop at rest is in the same state whichever period a
        // setpoint arrives in (rounding would otherwise drift it, and runs would differ).
        let scale = self.kf_p0.abs().max();
        self.kf_p = if (next - self.kf_p0).abs().max() <= 1e-9 * scale {
            self.kf_p0
        } else {
            next
        };
        for i in 0..n {
            self.x_hat[i] = x[i];
        }
    }

    /// One period with the reference known over the horizon: `future[i]` is the reference
    /// `i` periods from now (missing entries repeat the last one).
    pub fn update_previewed(&mut self, future: &[f64], measurement: f64) -> f64 {
        if !measurement.is_finite() || future.is_empty() || !future.iter().all(|r| r.is_finite()) {
            // Nothing trustworthy to act on: follow the old plan (or stop).
            return self.follow_plan(self.setup.u_limit);
        }
        let last = future[future.len() - 1];
        for i in 0..=self.tuning.horizon {
            self.refs[i] = future.get(i).copied().unwrap_or(last);
        }
        self.plan_over_refs(measurement)
    }

    /// One period with a reference that moves on at `rate` per second from `reference` now
    /// (a tracking position loop): planned along the ramp over the whole horizon, so the
    /// steady input that holds the rate comes from the model, with no lag to build up.
    pub fn update_ramp(&mut self, reference: f64, rate: f64, measurement: f64) -> f64 {
        if !(measurement.is_finite() && reference.is_finite() && rate.is_finite()) {
            return self.follow_plan(self.setup.u_limit);
        }
        let step = rate * self.setup.ts;
        for i in 0..=self.tuning.horizon {
            self.refs[i] = reference + step * i as f64;
        }
        self.plan_over_refs(measurement)
    }

    /// The plan from `self.refs` (the reference over the horizon) and the new measurement.
    fn plan_over_refs(&mut self, measurement: f64) -> f64 {
        let lim = self.setup.u_limit;
        self.observe(measurement);
        let n = self.tuning.horizon;
        let np = self.np();
        // The prediction states (scratch: nothing allocated on the hot path): the physical
        // ones, and with a drive delay the input applied last period, still to act.
        let physical = self.x_hat.len() - 1 - self.xp_at;
        for i in 0..physical {
            self.xp[i] = self.x_hat[self.xp_at + i];
        }
        if np > physical {
            self.xp[physical] = self.v_prev;
        }
        let xp = &self.xp;
        let d = self.x_hat[self.x_hat.len() - 1];
        // Steady target at the end of the horizon.
        let r_n = self.refs[n];
        let rate = (self.refs[n] - self.refs[n - 1]) / self.setup.ts;
        self.target.fill(0.0);
        let v_ss = match self.setup.loop_kind {
            LoopKind::Velocity => {
                self.target[0] = r_n;
                r_n / self.dc_gain_norm - d
            }
            LoopKind::Position => {
                self.target[0] = r_n;
                self.target[1] = rate;
                rate / self.dc_gain_norm - d
            }
        };
        if np > physical {
            // The input still to act, at the end: the steady one.
            self.target[physical] = v_ss;
        }
        // Free response of the output and of the terminal state, load included.
        self.zfree.gemv(1.0, &self.gx, xp, 0.0);
        self.zfree.axpy(d, &self.g1, 1.0);
        for i in 0..n {
            self.zfree[i] -= self.refs[i + 1];
        }
        self.xfree.gemv(1.0, &self.phi_n, xp, 0.0);
        self.xfree.axpy(d, &self.s1, 1.0);
        self.xfree -= &self.target;
        self.f.gemv(1.0, &self.wz, &self.zfree, 0.0);
        self.f.gemv(1.0, &self.wt, &self.xfree, 1.0);
        self.f
            .axpy(-2.0 * self.tuning.input_weight * v_ss, &self.block_len, 1.0);
        self.f[0] -= 2.0 * self.tuning.rate_weight * self.v_prev;
        let nb = self.block_start.len();
        let rate_step = self.rate_step;
        if let Some(step) = rate_step {
            // First move relative to the input applied last period.
            self.b[2 * nb] = step + self.v_prev;
            self.b[3 * nb] = step - self.v_prev;
        }
        // Reused buffer: Clarabel takes a sized vector, and the hot path allocates nothing.
        self.q.copy_from_slice(self.f.as_slice());
        self.v_ss = v_ss;
        let ok = self.solver.update_q(&self.q).is_ok() && self.solver.update_b(&self.b).is_ok();
        if !ok {
            return self.fallback(lim);
        }
        // Clarabel's time limit reads a clock that keeps its set-up and every earlier solve's
        // post-processing (clarabel 0.11): after some thousand periods each solve would stop
        // at its first iteration, "MaxTime". Only this solve is to count.
        if let Some(timers) = self.solver.timers.as_mut() {
            timers.reset_timer("setup");
            timers.reset_timer("post-process");
        }
        self.solver.solve();
        let sol = &self.solver.solution;
        self.stats.solves += 1;
        self.stats.last_solve_s = sol.solve_time;
        self.stats.last_iterations = sol.iterations;
        let solved = matches!(
            sol.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) && sol.x.iter().all(|v| v.is_finite() && v.abs() <= 1.0 + 1e-6);
        self.stats.last_status_ok = solved;
        if sol.status == SolverStatus::MaxTime {
            self.stats.time_limited += 1;
        }
        if !solved {
            return self.fallback(lim);
        }
        self.plan.clear();
        for j in 0..n {
            let b = self.block_start.partition_point(|s| *s <= j) - 1;
            self.plan.push(sol.x[b].clamp(-1.0, 1.0));
        }
        self.plan_age = 0;
        let v = self.plan[0];
        self.applied(v);
        v * lim
    }

    /// `v` is this period's input: the last one becomes the one before.
    fn applied(&mut self, v: f64) {
        self.v_prev2 = self.v_prev;
        self.v_prev = v;
    }

    /// The solve failed (or did not finish in time): the terminal cost's LQR law on the
    /// estimated state, for this cycle — bounded time, closed loop, within ±U.
    fn fallback(&mut self, lim: f64) -> f64 {
        self.stats.fallbacks += 1;
        let mut dv = 0.0;
        for i in 0..self.np() {
            dv += self.lqr_gain[i] * (self.xp[i] - self.target[i]);
        }
        let v = self.v_ss - dv;
        let v = if v.is_finite() {
            v.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        // The old plan no longer describes what is applied.
        self.plan.clear();
        self.applied(v);
        v * lim
    }

    /// Nothing to act on: the next input of the last plan, zero once it is used up.
    fn follow_plan(&mut self, lim: f64) -> f64 {
        self.stats.fallbacks += 1;
        self.plan_age += 1;
        let v = self.plan.get(self.plan_age).copied().unwrap_or(0.0);
        let v = if v.is_finite() {
            v.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        self.applied(v);
        v * lim
    }

    /// One period with a constant reference over the horizon.
    pub fn update(&mut self, reference: f64, measurement: f64) -> f64 {
        self.update_previewed(&[reference], measurement)
    }

    pub fn reset(&mut self) {
        self.x_hat.fill(0.0);
        self.angle = 0.0;
        self.angle_origin = None;
        self.encoder = None;
        self.v_prev = 0.0;
        self.v_prev2 = 0.0;
        self.xp.fill(0.0);
        self.initialised = false;
        self.kf_p = self.kf_p0;
        self.count_deg = None;
        self.plan.clear();
        self.plan_age = 0;
    }

    /// Take control from another source. The estimator is current when [`Mpc::track`] ran
    /// every period before (the input it last saw is the one applied, which the next
    /// prediction needs): only the old plan goes. A filter that never ran starts at the
    /// measurement with `u_applied`.
    pub fn take_over(&mut self, u_applied: f64, measurement: f64) {
        if self.initialised {
            self.plan.clear();
            self.plan_age = 0;
        } else {
            self.track(u_applied, measurement);
        }
    }

    /// Another source applied `u_applied` this period: run the estimator on it, so the
    /// first own plan starts from the true state and load. Call it every period the loop is
    /// not in control; a filter that misses periods falls behind the axis.
    pub fn track(&mut self, u_applied: f64, measurement: f64) {
        if measurement.is_finite() {
            self.observe(measurement);
        }
        let lim = self.setup.u_limit;
        let v = if u_applied.is_finite() {
            u_applied.clamp(-lim, lim) / lim
        } else {
            0.0
        };
        self.applied(v);
        self.plan.clear();
    }
}

#[cfg(test)]
mod tests;
