//! Building an MPC from its setup and tuning, once: the prediction model, the load observer
//! (a Kalman filter), the cost condensed over blocked inputs with its terminal weight, and the
//! constrained QP. Nothing here runs in the control period.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettings, DefaultSolver, NonnegativeConeT, SupportedConeT};
use nalgebra::{DMatrix, DVector, Matrix3, Matrix4, Vector3};

use super::{MpcSetup, MpcTuning};
use crate::axis::{AxisModel, LoopKind};
use crate::error::{ControlError, finite};
use crate::identify::OutputSampling;

/// What the setup must be, beyond each number being finite.
pub(super) fn check(setup: &MpcSetup) -> Result<(), ControlError> {
    setup.model.validate()?;
    finite("ts", setup.ts)?;
    finite("u_limit", setup.u_limit)?;
    finite("measurement_std", setup.measurement_std)?;
    if setup.ts <= 0.0 || setup.u_limit <= 0.0 || setup.measurement_std <= 0.0 {
        return Err(ControlError::OutOfRange {
            what: "ts/u_limit",
            reason: "sample time and a finite drive limit must be positive".into(),
        });
    }
    if setup.loop_kind == LoopKind::Position && setup.measurement == OutputSampling::PeriodAverage {
        return Err(ControlError::OutOfRange {
            what: "measurement",
            reason: "a position loop measures position at the sample (instant)".into(),
        });
    }
    Ok(())
}

/// A drive delay under one period: the input must act after it, and within the period.
pub(super) fn check_delay(setup: &MpcSetup, tuning: &MpcTuning) -> Result<(), ControlError> {
    if tuning.input_delay_s >= setup.ts {
        return Err(ControlError::OutOfRange {
            what: "input_delay_s",
            reason: format!(
                "{} s is not under one period ({} s): a longer delay is not modelled",
                tuning.input_delay_s, setup.ts
            ),
        });
    }
    Ok(())
}

/// The input columns of a period with a drive delay `tau`: (this period's input, acting
/// from `tau` to the period's end; the last period's, acting from its start to `tau`). They
/// add up to the undelayed column. `None` without a delay.
pub(super) fn delayed(
    model: &AxisModel,
    ts: f64,
    tau: f64,
) -> Option<(Vector3<f64>, Vector3<f64>)> {
    if tau <= 0.0 {
        return None;
    }
    let (phi_rest, now) = zoh3(model, ts - tau);
    let (_, early) = zoh3(model, tau);
    Some((now, phi_rest * early))
}

/// The physical prediction model, input normalised (v = u/U), and its controlled output.
/// With a drive delay the input that is still to act is one more state, last.
pub(super) struct Prediction {
    pub phi: DMatrix<f64>,
    pub gamma: DVector<f64>,
    /// ω (velocity loop) or θ (position loop), the first physical state.
    pub cz: DVector<f64>,
    /// How a constant load enters: at the drive input, not delayed (`gamma` without a delay).
    pub load: DVector<f64>,
}

pub(super) fn prediction(
    setup: &MpcSetup,
    phi3: &Matrix3<f64>,
    gam3: &Vector3<f64>,
    delay: Option<&(Vector3<f64>, Vector3<f64>)>,
) -> Prediction {
    let u = setup.u_limit;
    let first = match setup.loop_kind {
        LoopKind::Velocity => 1,
        LoopKind::Position => 0,
    };
    let ns = 3 - first;
    let col = |g: &Vector3<f64>| DVector::from_fn(ns, |i, _| g[first + i] * u);
    let phys = DMatrix::from_fn(ns, ns, |i, j| phi3[(first + i, first + j)]);
    let (phi, gamma, load) = match delay {
        None => (phys, col(gam3), col(gam3)),
        Some((now, early)) => {
            // [x; v_{k−1}]⁺ = [Φ Γ₁; 0 0]·[x; v_{k−1}] + [Γ₀; 1]·v_k.
            let mut phi = DMatrix::zeros(ns + 1, ns + 1);
            phi.view_mut((0, 0), (ns, ns)).copy_from(&phys);
            phi.view_mut((0, ns), (ns, 1)).copy_from(&col(early));
            let mut gamma = DVector::zeros(ns + 1);
            gamma.rows_mut(0, ns).copy_from(&col(now));
            gamma[ns] = 1.0;
            let mut load = DVector::zeros(ns + 1);
            load.rows_mut(0, ns).copy_from(&col(gam3));
            (phi, gamma, load)
        }
    };
    let mut cz = DVector::zeros(phi.nrows());
    cz[0] = 1.0;
    Prediction {
        phi,
        gamma,
        cz,
        load,
    }
}

/// The load observer: a Kalman filter on `[(θ); ω; ω̇; d̃]`, in fixed-size copies padded to
/// 4×4 (nothing on the heap in the hot path; a three-state filter leaves the fourth row and
/// column zero).
pub(super) struct Observer {
    /// Observer states (3 or 4).
    pub states: usize,
    pub bo: DVector<f64>,
    /// With a drive delay: the column of the input before last (`bo` is then last period's
    /// share after the delay).
    pub bo1: Option<DVector<f64>>,
    pub kf_a: Matrix4<f64>,
    pub kf_q: Matrix4<f64>,
    pub kf_p0: Matrix4<f64>,
    pub kf_prior: Matrix4<f64>,
    pub r_coarse: f64,
    pub r_timed: Option<f64>,
    /// Index of the prediction state `x_p` inside the observer state.
    pub xp_at: usize,
}

pub(super) fn observer(
    setup: &MpcSetup,
    tuning: &MpcTuning,
    phi3: &Matrix3<f64>,
    gam3: &Vector3<f64>,
    delay: Option<&(Vector3<f64>, Vector3<f64>)>,
) -> Result<Observer, ControlError> {
    let u = setup.u_limit;
    // Observer [(θ); ω; ω̇; d̃]: the angle is measured in a position loop and, rebuilt
    // from count differences, in a velocity loop on the encoder node's velocity.
    let measures_angle =
        setup.loop_kind == LoopKind::Position || setup.measurement == OutputSampling::PeriodAverage;
    let (ns, xp_at) = match (setup.loop_kind, measures_angle) {
        (LoopKind::Velocity, false) => (2, 0),
        (LoopKind::Velocity, true) => (3, 1),
        (LoopKind::Position, _) => (3, 0),
    };
    let no = ns + 1;
    let id = ns;
    let first = 3 - ns;
    let mut ao = DMatrix::zeros(no, no);
    let mut bo = DVector::zeros(no);
    for i in 0..ns {
        for j in 0..ns {
            ao[(i, j)] = phi3[(first + i, first + j)];
        }
        ao[(i, id)] = gam3[first + i] * u;
        bo[i] = delay.map_or(gam3, |d| &d.0)[first + i] * u;
    }
    let bo1 = delay.map(|(_, early)| {
        DVector::from_fn(no, |i, _| if i < ns { early[first + i] * u } else { 0.0 })
    });
    ao[(id, id)] = 1.0;
    let mut co = DVector::zeros(no);
    co[0] = 1.0;
    // The Kalman filter: process noise on the load only (and a trace on the states so the
    // Riccati iteration is well posed); the measurement noise is the sensor's. Its steady
    // gain is that of every period without an edge time; the filter runs the covariance
    // itself (see `observe`) so that an edge-timed sample among them gets the gain its
    // actual uncertainty calls for.
    let r_coarse = setup.measurement_std * setup.measurement_std;
    let mut qn = DMatrix::identity(no, no) * (1e-9 * r_coarse);
    let drift = tuning.load_drift_hz / u;
    qn[(id, id)] = drift * drift;
    let prior = dare(&ao.transpose(), &co, &qn, r_coarse)?;
    let pc = &prior * &co;
    let lo = &pc / (r_coarse + co.dot(&pc));
    let r_timed = match setup.timed_std {
        Some(std) if measures_angle && setup.loop_kind == LoopKind::Velocity => {
            finite("timed_std", std)?;
            if std <= 0.0 {
                return Err(ControlError::OutOfRange {
                    what: "timed_std",
                    reason: "must be > 0".into(),
                });
            }
            Some(std * std)
        }
        _ => None,
    };
    // Fixed-size copies for the per-period filter (at most four states: nothing on the
    // heap in the hot path). A three-state filter leaves the fourth row and column zero.
    let pad =
        |m: &DMatrix<f64>| Matrix4::from_fn(|i, j| if i < no && j < no { m[(i, j)] } else { 0.0 });
    let kf_a = pad(&ao);
    let kf_q = pad(&qn);
    let steady = pad(&(DMatrix::identity(no, no) - &lo * co.transpose())) * pad(&prior);
    let kf_p0 = (steady + steady.transpose()) * 0.5;
    Ok(Observer {
        states: no,
        bo,
        bo1,
        kf_a,
        kf_q,
        kf_p0,
        kf_prior: pad(&prior),
        r_coarse,
        r_timed,
        xp_at,
    })
}

/// The cost condensed over blocked inputs: the free response's pieces, the terminal weight
/// (the LQR cost-to-go of the unconstrained tail) and its gain, and the QP's Hessian.
pub(super) struct Condensed {
    pub block_start: Vec<usize>,
    pub block_len: DVector<f64>,
    pub gx: DMatrix<f64>,
    pub g1: DVector<f64>,
    pub s1: DVector<f64>,
    pub wz: DMatrix<f64>,
    pub wt: DMatrix<f64>,
    pub phi_n: DMatrix<f64>,
    pub hess: DMatrix<f64>,
    pub lqr_gain: DVector<f64>,
}

pub(super) fn condensed(model: &Prediction, tuning: &MpcTuning) -> Result<Condensed, ControlError> {
    // Owned copies: the code below reads like the algebra (built once, never in the period).
    let (phi, gamma, cz) = (model.phi.clone(), model.gamma.clone(), model.cz.clone());
    let np = phi.nrows();
    // Condensed prediction with blocked inputs.
    let n = tuning.horizon;
    let block_start = blocks(n, tuning.moves);
    let nb = block_start.len();
    let mut mmap = DMatrix::zeros(n, nb);
    for j in 0..n {
        let b = block_start.partition_point(|s| *s <= j) - 1;
        mmap[(j, b)] = 1.0;
    }
    let block_len = DVector::from_fn(nb, |b, _| mmap.column(b).sum());
    // Markov parameters h_i = cz·Φ^{i}Γ; gx rows = cz·Φ^{i+1}; and the state at N.
    let mut powers = Vec::with_capacity(n + 1);
    powers.push(DMatrix::<f64>::identity(np, np));
    for i in 0..n {
        let next = &phi * &powers[i];
        powers.push(next);
    }
    let h: Vec<f64> = (0..n).map(|i| cz.dot(&(&powers[i] * &gamma))).collect();
    let mut gu = DMatrix::zeros(n, n);
    for i in 0..n {
        for j in 0..=i {
            gu[(i, j)] = h[i - j];
        }
    }
    let gx = DMatrix::from_fn(n, np, |i, k| (cz.transpose() * &powers[i + 1])[k]);
    let mut sun = DMatrix::zeros(np, n);
    for j in 0..n {
        sun.column_mut(j).copy_from(&(&powers[n - 1 - j] * &gamma));
    }
    // The response to a constant load, as that to a constant input but through the load's
    // own column (at the drive input, the drive's delay does not hold it back).
    let hd: Vec<f64> = (0..n)
        .map(|i| cz.dot(&(&powers[i] * &model.load)))
        .collect();
    let g1 = DVector::from_fn(n, |i, _| (0..=i).map(|j| hd[i - j]).sum::<f64>());
    let mut s1 = DVector::zeros(np);
    for j in 0..n {
        s1 += &powers[n - 1 - j] * &model.load;
    }
    let gum = &gu * &mmap;
    let sunm = &sun * &mmap;
    // Terminal weight: the LQR cost-to-go of the unconstrained tail.
    let qx = &cz * cz.transpose() * tuning.output_weight
        + DMatrix::<f64>::identity(np, np) * (1e-9 * tuning.output_weight);
    let pt = dare(&phi, &gamma, &qx, tuning.input_weight)?;
    let pg = &pt * &gamma;
    let lqr_gain = phi.transpose() * &pg / (tuning.input_weight + gamma.dot(&pg));
    let mut diff = DMatrix::zeros(nb, nb);
    for b in 0..nb {
        diff[(b, b)] = 1.0;
        if b > 0 {
            diff[(b, b - 1)] = -1.0;
        }
    }
    let hess = (gum.transpose() * &gum * tuning.output_weight
        + sunm.transpose() * &pt * &sunm
        + DMatrix::from_diagonal(&block_len) * tuning.input_weight
        + diff.transpose() * &diff * tuning.rate_weight)
        * 2.0;
    let hess = (&hess + hess.transpose()) * 0.5;
    let wz = gum.transpose() * (2.0 * tuning.output_weight);
    let wt = sunm.transpose() * &pt * 2.0;
    let phi_n = powers[n].clone();
    Ok(Condensed {
        block_start,
        block_len,
        gx,
        g1,
        s1,
        wz,
        wt,
        phi_n,
        hess,
        lqr_gain,
    })
}

/// The QP's solver, its constraints' right-hand side and the rate limit per period
/// (normalised): amplitude on every block, rate across block boundaries.
pub(super) struct Qp {
    pub solver: DefaultSolver<f64>,
    pub b: Vec<f64>,
    pub rate_step: Option<f64>,
}

pub(super) fn qp(
    cost: &Condensed,
    setup: &MpcSetup,
    tuning: &MpcTuning,
) -> Result<Qp, ControlError> {
    let nb = cost.block_start.len();
    let u = setup.u_limit;
    // Constraints A v ≤ b: amplitude on every block, rate across block boundaries.
    let rate_step = tuning.rate_limit_hz_s.map(|r| r * setup.ts / u);
    let rows = 2 * nb + if rate_step.is_some() { 2 * nb } else { 0 };
    let mut a = DMatrix::zeros(rows, nb);
    let mut b = vec![1.0; rows];
    for k in 0..nb {
        a[(k, k)] = 1.0;
        a[(nb + k, k)] = -1.0;
    }
    if let Some(step) = rate_step {
        for k in 0..nb {
            a[(2 * nb + k, k)] = 1.0;
            a[(3 * nb + k, k)] = -1.0;
            if k > 0 {
                a[(2 * nb + k, k - 1)] = -1.0;
                a[(3 * nb + k, k - 1)] = 1.0;
            }
            b[2 * nb + k] = step;
            b[3 * nb + k] = step;
        }
    }
    let settings = DefaultSettings {
        verbose: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        max_iter: tuning.max_iter,
        time_limit: if setup.realtime {
            tuning.time_limit_s
        } else {
            f64::INFINITY
        },
        ..DefaultSettings::default()
    };
    let cones: [SupportedConeT<f64>; 1] = [NonnegativeConeT(rows)];
    let q0 = vec![0.0; nb];
    let solver = DefaultSolver::new(
        &csc_upper(&cost.hess),
        &q0,
        &csc_dense(&a),
        &b,
        &cones,
        settings,
    )
    .map_err(|e| ControlError::Infeasible(format!("setting up the QP solver: {e}")))?;
    Ok(Qp {
        solver,
        b,
        rate_step,
    })
}

/// Exact ZOH of the physical axis `[θ, ω, ω̇]` over `ts`, input in Hz.
pub(super) fn zoh3(model: &AxisModel, ts: f64) -> (Matrix3<f64>, Vector3<f64>) {
    let a = Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -model.a0, -model.a1);
    let b = Vector3::new(0.0, 0.0, model.gain);
    let mut m = Matrix4::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * ts));
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(b * ts));
    let e = m.exp();
    (
        e.fixed_view::<3, 3>(0, 0).into_owned(),
        e.fixed_view::<3, 1>(0, 3).into_owned(),
    )
}

/// Steady-state solution of `P = AᵀPA − AᵀPB(R + BᵀPB)⁻¹BᵀPA + Q` (control form) by
/// iteration; the estimator form is the same with `A → Aᵀ, B → Cᵀ`.
pub(super) fn dare(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    q: &DMatrix<f64>,
    r: f64,
) -> Result<DMatrix<f64>, ControlError> {
    let mut p = q.clone();
    for _ in 0..200_000 {
        let pb = &p * b;
        let s = r + b.dot(&pb);
        let apb = a.transpose() * &pb;
        let next = a.transpose() * &p * a - &apb * apb.transpose() / s + q;
        let diff = (&next - &p).abs().max();
        let scale = next.abs().max().max(1e-300);
        p = (&next + next.transpose()) * 0.5;
        if !p.iter().all(|x| x.is_finite()) {
            break;
        }
        if diff <= 1e-12 * scale {
            return Ok(p);
        }
    }
    Err(ControlError::Infeasible(
        "the Riccati iteration did not converge (model not stabilisable/detectable?)".into(),
    ))
}

/// Dense symmetric matrix → upper-triangular CSC, every entry kept (so data updates match).
fn csc_upper(m: &DMatrix<f64>) -> CscMatrix<f64> {
    let n = m.ncols();
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for j in 0..n {
        for i in 0..=j {
            rowval.push(i);
            nzval.push(m[(i, j)]);
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(n, n, colptr, rowval, nzval)
}

fn csc_dense(m: &DMatrix<f64>) -> CscMatrix<f64> {
    let (rows, cols) = m.shape();
    let (mut colptr, mut rowval, mut nzval) = (vec![0], Vec::new(), Vec::new());
    for j in 0..cols {
        for i in 0..rows {
            if m[(i, j)] != 0.0 {
                rowval.push(i);
                nzval.push(m[(i, j)]);
            }
        }
        colptr.push(rowval.len());
    }
    CscMatrix::new(rows, cols, colptr, rowval, nzval)
}

/// Block starts for `moves` blocks over `horizon` steps, lengths growing geometrically (short
/// blocks first, where the plan matters; long ones for the tail).
pub(super) fn blocks(horizon: usize, moves: usize) -> Vec<usize> {
    if moves >= horizon {
        return (0..horizon).collect();
    }
    // Lengths ∝ g^b with Σ = horizon; find g by bisection, then round keeping every block ≥ 1.
    let total = |g: f64| (0..moves).map(|b| g.powi(b as i32)).sum::<f64>();
    let (mut lo, mut hi) = (1.0, 4.0);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if total(mid) < horizon as f64 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let mut starts = Vec::with_capacity(moves);
    let mut acc: f64 = 0.0;
    for b in 0..moves {
        let s = (acc.round() as usize).max(starts.last().map_or(0, |l| l + 1));
        starts.push(s.min(horizon - (moves - b)));
        acc += lo.powi(b as i32);
    }
    starts
}
