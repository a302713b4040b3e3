//! Continuous-time transfer-function identification from sampled input/output data, the way
//! the paper used MATLAB's `tfest`: an instrumental-variable initial estimate refined by
//! output-error minimisation.
//!
//! 1. **IV initial estimate**: a discrete ARX model of order `n` by least squares, then
//!    instrumental-variable iterations whose instruments are the noise-free simulated output
//!    of the previous model (so measurement noise does not bias the estimate); its poles map
//!    to continuous time by `s = ln(z)/Ts`, its DC gain fixes the numerator.
//! 2. **Output-error refinement**: Levenberg–Marquardt on the continuous coefficients,
//!    simulating each candidate by exact ZOH discretisation (the input is piecewise constant,
//!    as the drive command is), minimising `Σ(y − ŷ)²`.
//!
//! Reported with MATLAB's definitions: `fit_pct = 100(1 − ‖y − ŷ‖/‖y − ȳ‖)`, `mse = Σe²/N`,
//! `fpe = mse·(1 + d/N)/(1 − d/N)` with `d` estimated parameters.

use nalgebra::{Complex, DMatrix, DVector};
use serde::Serialize;

use crate::error::ControlError;
use crate::lti::TransferFunction;
use crate::poly;

/// Uniformly sampled input/output record (at rest at the first sample unless the options
/// say [`InitialState::Estimate`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    pub ts: f64,
    pub u: Vec<f64>,
    pub y: Vec<f64>,
}

/// How the output samples relate to the modelled signal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum OutputSampling {
    /// `y[k]` is the signal at `t_k`.
    #[default]
    Instant,
    /// `y[k]` is the signal averaged over the period before `t_k`: a velocity computed as a
    /// difference of encoder positions, as the encoder node reports it. The model is then
    /// simulated the same way (position model, differenced over one period): fitting an
    /// instantaneous model to averaged data biases the fast dynamics (13–21 % on the paper's
    /// ascension model, measured).
    PeriodAverage,
}

/// What the system was doing at the first sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum InitialState {
    /// At rest: an experiment that starts from standstill, as the paper's did.
    #[default]
    Rest,
    /// Unknown, e.g. a recording of normal operation that starts mid-motion: each candidate
    /// model is simulated from the initial state that fits the data best (its free responses
    /// by least squares), as `tfest`'s `InitialCondition = 'estimate'` does. From rest, a
    /// lightly damped model's own start-up transient would be fitted as if it were data.
    Estimate,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdOptions {
    pub poles: usize,
    pub zeros: usize,
    pub max_iterations: usize,
    pub sampling: OutputSampling,
    pub initial: InitialState,
}

impl Default for IdOptions {
    fn default() -> Self {
        Self {
            poles: 2,
            zeros: 0,
            max_iterations: 200,
            sampling: OutputSampling::Instant,
            initial: InitialState::Rest,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Identified {
    /// Highest power first, denominator monic.
    pub num: Vec<f64>,
    pub den: Vec<f64>,
    pub fit_pct: f64,
    pub fpe: f64,
    pub mse: f64,
    pub n_samples: usize,
    pub iterations: usize,
}

impl Identified {
    pub fn tf(&self) -> Result<TransferFunction, ControlError> {
        TransferFunction::new(&self.num, &self.den)
    }
}

/// `(fit_pct, mse, fpe)` of a simulated output against data, `d` estimated parameters.
pub fn fit_metrics(y: &[f64], yhat: &[f64], d: usize) -> (f64, f64, f64) {
    let n = y.len().min(yhat.len());
    if n == 0 {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let mean = y[..n].iter().sum::<f64>() / n as f64;
    let err2: f64 = y[..n]
        .iter()
        .zip(yhat)
        .map(|(a, b)| (a - b) * (a - b))
        .sum();
    let dev2: f64 = y[..n].iter().map(|a| (a - mean) * (a - mean)).sum();
    let fit = 100.0 * (1.0 - (err2 / dev2).sqrt());
    let mse = err2 / n as f64;
    let (nf, df) = (n as f64, d as f64);
    let fpe = if df < nf {
        mse * (1.0 + df / nf) / (1.0 - df / nf)
    } else {
        f64::INFINITY
    };
    (fit, mse, fpe)
}

/// Model output as the data samples it (see [`OutputSampling`]), from rest.
pub fn simulate_sampled(
    tf: &TransferFunction,
    ts: f64,
    u: &[f64],
    sampling: OutputSampling,
) -> Result<Vec<f64>, ControlError> {
    let d = sampled_model(tf, ts, sampling)?;
    let x0 = vec![0.0; d.order()];
    Ok(as_sampled(simulate_discrete(&d, u, &x0), ts, sampling))
}

/// Model output as the data samples it, from rest or (with [`InitialState::Estimate`]) from
/// the initial state whose free response best explains what the forced response leaves of
/// `y`.
pub fn simulate_fitted(
    tf: &TransferFunction,
    ts: f64,
    u: &[f64],
    y: &[f64],
    sampling: OutputSampling,
    initial: InitialState,
) -> Result<Vec<f64>, ControlError> {
    let d = sampled_model(tf, ts, sampling)?;
    let forced = as_sampled(
        simulate_discrete(&d, u, &vec![0.0; d.order()]),
        ts,
        sampling,
    );
    if initial == InitialState::Rest || forced.len() != y.len() {
        return Ok(forced);
    }
    let free = free_responses(&d, y.len(), ts, sampling);
    let rest: Vec<f64> = y.iter().zip(&forced).map(|(a, b)| a - b).collect();
    let skip = unknown_first(sampling).min(y.len());
    let Some((coef, _)) = fit_columns(&free, &rest, skip, 0) else {
        return Ok(forced);
    };
    let mut out = forced.clone();
    for (col, c) in free.iter().zip(&coef) {
        for (o, v) in out.iter_mut().zip(col) {
            *o += c * v;
        }
    }
    out[..skip].copy_from_slice(&y[..skip]);
    if out.iter().all(|v| v.is_finite()) {
        Ok(out)
    } else {
        Ok(forced)
    }
}

/// The zero-input response of `d` from each unit initial state, as the data samples it.
fn free_responses(
    d: &crate::lti::DiscreteStateSpace,
    len: usize,
    ts: f64,
    sampling: OutputSampling,
) -> Vec<Vec<f64>> {
    let zeros = vec![0.0; len];
    (0..d.order())
        .map(|i| {
            let mut x0 = vec![0.0; d.order()];
            x0[i] = 1.0;
            as_sampled(simulate_discrete(d, &zeros, &x0), ts, sampling)
        })
        .collect()
}

/// Least squares of `y` on the columns `cols`, over the samples from `skip` on: the
/// coefficients and `Σ(y − ŷ)²`. Normal equations on normalised columns, by dot products (no
/// N×k matrix: a long record's SVD would cost more than the fit's simulations); the small
/// Gram matrix's SVD drops directions the data cannot tell apart. A column without energy
/// (a state the sampling cannot see, such as a differenced model's position) gets 0, except
/// that the first `required` must have some. `None` if a column diverged.
fn fit_columns(
    cols: &[Vec<f64>],
    y: &[f64],
    skip: usize,
    required: usize,
) -> Option<(Vec<f64>, f64)> {
    if cols.iter().any(|c| c.len() != y.len()) {
        return None; // diverged
    }
    let dot = |a: &[f64], b: &[f64]| -> f64 {
        a[skip..].iter().zip(&b[skip..]).map(|(x, y)| x * y).sum()
    };
    let norms: Vec<f64> = cols.iter().map(|c| dot(c, c).sqrt()).collect();
    if norms.iter().any(|v| !v.is_finite()) || norms[..required].iter().any(|v| *v <= 1e-300) {
        return None;
    }
    let k = cols.len();
    let mut gram = DMatrix::<f64>::zeros(k, k);
    let mut rhs = DVector::<f64>::zeros(k);
    for i in (0..k).filter(|i| norms[*i] > 1e-300) {
        rhs[i] = dot(&cols[i], y) / norms[i];
        for j in (0..=i).filter(|j| norms[*j] > 1e-300) {
            let g = dot(&cols[i], &cols[j]) / (norms[i] * norms[j]);
            gram[(i, j)] = g;
            gram[(j, i)] = g;
        }
    }
    let coef = gram.svd(true, true).solve(&rhs, 1e-12).ok()?;
    // At the least-squares solution ‖y − ŷ‖² = yᵀy − bᵀc.
    let cost = (dot(y, y) - rhs.dot(&coef)).max(0.0);
    let coef: Vec<f64> = (0..k)
        .map(|j| {
            if norms[j] > 1e-300 {
                coef[j] / norms[j]
            } else {
                0.0
            }
        })
        .collect();
    (cost.is_finite() && coef.iter().all(|v| v.is_finite())).then_some((coef, cost))
}

/// Leading samples a mid-motion record cannot be fitted on: a one-period average's first value
/// needs the position before the record began.
fn unknown_first(sampling: OutputSampling) -> usize {
    match sampling {
        OutputSampling::Instant => 0,
        OutputSampling::PeriodAverage => 1,
    }
}

/// The discrete model whose output the data samples: `tf` itself, or for a one-period
/// average its integral (differenced afterwards by [`as_sampled`]).
fn sampled_model(
    tf: &TransferFunction,
    ts: f64,
    sampling: OutputSampling,
) -> Result<crate::lti::DiscreteStateSpace, ControlError> {
    let m = match sampling {
        OutputSampling::Instant => tf.clone(),
        OutputSampling::PeriodAverage => TransferFunction {
            num: tf.num.clone(),
            den: poly::mul(&tf.den, &[1.0, 0.0]),
        },
    };
    m.to_state_space().discretise_zoh(ts)
}

fn as_sampled(out: Vec<f64>, ts: f64, sampling: OutputSampling) -> Vec<f64> {
    match sampling {
        OutputSampling::Instant => out,
        OutputSampling::PeriodAverage => {
            let mut v = Vec::with_capacity(out.len());
            if !out.is_empty() {
                v.push(0.0);
            }
            v.extend(out.windows(2).map(|w| (w[1] - w[0]) / ts));
            v
        }
    }
}

/// Output of `tf` driven by `u` (piecewise constant over `ts`) from rest.
pub fn simulate_tf(tf: &TransferFunction, ts: f64, u: &[f64]) -> Result<Vec<f64>, ControlError> {
    let d = tf.to_state_space().discretise_zoh(ts)?;
    let x0 = vec![0.0; d.order()];
    Ok(simulate_discrete(&d, u, &x0))
}

/// Output of a discrete model driven by `u` from state `x0`; stops at the first non-finite
/// output.
fn simulate_discrete(d: &crate::lti::DiscreteStateSpace, u: &[f64], x0: &[f64]) -> Vec<f64> {
    let n = d.order();
    let phi: Vec<f64> = d.a.iter().copied().collect(); // column-major
    let gamma: Vec<f64> = d.b.iter().copied().collect();
    let c: Vec<f64> = d.c.iter().copied().collect();
    let mut x = x0.to_vec();
    x.resize(n, 0.0);
    let mut next = vec![0.0; n];
    let mut out = Vec::with_capacity(u.len());
    for &uk in u {
        let mut y = d.d * uk;
        for i in 0..n {
            y += c[i] * x[i];
        }
        out.push(y);
        for (i, ni) in next.iter_mut().enumerate() {
            let mut v = gamma[i] * uk;
            for j in 0..n {
                v += phi[j * n + i] * x[j];
            }
            *ni = v;
        }
        std::mem::swap(&mut x, &mut next);
        if !y.is_finite() {
            break;
        }
    }
    out
}

fn check(data: &Dataset, o: &IdOptions) -> Result<(), ControlError> {
    let bad = |reason: String| ControlError::OutOfRange {
        what: "data",
        reason,
    };
    if o.poles == 0 || o.poles > 6 || o.zeros >= o.poles {
        return Err(bad(format!(
            "need 1 ≤ poles ≤ 6 and zeros < poles, got {} poles, {} zeros",
            o.poles, o.zeros
        )));
    }
    if !(data.ts.is_finite() && data.ts > 0.0) {
        return Err(bad(format!("sample time {} must be positive", data.ts)));
    }
    let need = 20 * (o.poles + o.zeros + 1).max(5);
    if data.u.len() != data.y.len() || data.u.len() < need {
        return Err(bad(format!(
            "{} samples: at least {need} are needed for this model",
            data.u.len()
        )));
    }
    if let Some(i) = data.u.iter().chain(&data.y).position(|v| !v.is_finite()) {
        return Err(bad(format!("sample {} is not finite", i % data.u.len())));
    }
    let (lo, hi) = data
        .u
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    if hi - lo <= 0.0 {
        return Err(bad("the input is constant: it excites nothing".into()));
    }
    Ok(())
}

/// Discrete ARX/IV estimate `A(q)y = B(q)u` of order `n` (nb = n, delay 1), as (a, b) with
/// `a = [1, α1, …, αn]`, `b = [β1, …, βn]`.
fn arx_iv(data: &Dataset, n: usize, iv_iterations: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let big_n = data.u.len();
    let rows = big_n - n;
    let regressor = |src: &[f64], k: usize| -> Vec<f64> {
        let mut r = Vec::with_capacity(2 * n);
        for i in 1..=n {
            r.push(-src[k - i]);
        }
        for i in 1..=n {
            r.push(data.u[k - i]);
        }
        r
    };
    let solve = |inst: &[f64]| -> Option<DVector<f64>> {
        let p = 2 * n;
        let mut zphi = DMatrix::<f64>::zeros(p, p);
        let mut zy = DVector::<f64>::zeros(p);
        for k in n..big_n {
            let phi = regressor(&data.y, k);
            let zeta = regressor(inst, k);
            for i in 0..p {
                zy[i] += zeta[i] * data.y[k];
                for j in 0..p {
                    zphi[(i, j)] += zeta[i] * phi[j];
                }
            }
        }
        let _ = rows;
        zphi.lu().solve(&zy)
    };
    // Least squares first (instruments = the data itself), then IV with simulated outputs.
    let mut theta = solve(&data.y)?;
    for _ in 0..iv_iterations {
        let a: Vec<f64> = std::iter::once(1.0)
            .chain(theta.iter().take(n).copied())
            .collect();
        let b: Vec<f64> = theta.iter().skip(n).copied().collect();
        let sim = simulate_arx(&a, &b, &data.u);
        if sim.iter().any(|v| !v.is_finite()) {
            break;
        }
        match solve(&sim) {
            Some(t) => theta = t,
            None => break,
        }
    }
    let a = std::iter::once(1.0)
        .chain(theta.iter().take(n).copied())
        .collect();
    let b = theta.iter().skip(n).copied().collect();
    Some((a, b))
}

fn simulate_arx(a: &[f64], b: &[f64], u: &[f64]) -> Vec<f64> {
    let n = a.len() - 1;
    let mut y = vec![0.0; u.len()];
    for k in 0..u.len() {
        let mut v = 0.0;
        for i in 1..=n.min(k) {
            v += -a[i] * y[k - i] + b[i - 1] * u[k - i];
        }
        y[k] = if v.is_finite() { v } else { f64::NAN };
    }
    y
}

/// Continuous model from the discrete one: poles by `s = ln(z)/Ts`, numerator `K` (times a
/// flat polynomial of degree `zeros`) matching the DC gain.
fn d2c(a: &[f64], b: &[f64], ts: f64, zeros: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let zpoles = poly::roots(a);
    let mut spoles = Vec::new();
    for z in &zpoles {
        // A pole on the negative real axis has no real continuous counterpart: use its modulus.
        let zz = if z.im.abs() < 1e-12 && z.re <= 0.0 {
            Complex::new(z.norm().max(1e-6), 0.0)
        } else {
            *z
        };
        let s = zz.ln() / ts;
        // Keep the initial guess stable.
        spoles.push(Complex::new(s.re.min(-1e-3), s.im));
    }
    let (den, _) = poly::from_roots(&spoles);
    let gd = b.iter().sum::<f64>() / a.iter().sum::<f64>();
    let k = gd * poly::eval(&den, 0.0);
    if !k.is_finite() {
        return None;
    }
    let mut num = vec![0.0; zeros + 1];
    num[zeros] = k;
    Some((num, den))
}

/// Candidate denominators of degree `n` spread over the frequencies a `ts` record can show:
/// a dominant real pole (n = 1) or pair (ω by octaves from 3× Nyquist down to about
/// 1/(300 ts), damping 0.15 to 1.5), further poles at 10ω.
fn grid_denominators(n: usize, ts: f64) -> Vec<Vec<f64>> {
    let nyquist = std::f64::consts::PI / ts;
    let omegas: Vec<f64> = (0..12).map(|i| nyquist * 3.0 * 2f64.powi(-i)).collect();
    let mut out = Vec::new();
    for &w in &omegas {
        if n == 1 {
            out.push(vec![1.0, w]);
            continue;
        }
        for zeta in [0.15, 0.4, 0.7, 1.0, 1.5] {
            let mut den = vec![1.0, 2.0 * zeta * w, w * w];
            for _ in 2..n {
                den = poly::mul(&den, &[1.0, 10.0 * w]);
            }
            out.push(den);
        }
    }
    out
}

/// For a fixed denominator the sampled output is linear in the numerator's coefficients (and
/// in the initial state): the least-squares numerator and its cost `Σ(y − ŷ)²`.
fn linear_fit(den: &[f64], data: &Dataset, o: &IdOptions) -> Option<(f64, Vec<f64>)> {
    let len = data.y.len();
    let mut cols: Vec<Vec<f64>> = Vec::new();
    for j in (0..=o.zeros).rev() {
        // s^j / den, highest power first as the numerator is stored.
        let mut num = vec![0.0; j + 1];
        num[0] = 1.0;
        let tf = TransferFunction {
            num,
            den: den.to_vec(),
        };
        cols.push(simulate_sampled(&tf, data.ts, &data.u, o.sampling).ok()?);
    }
    let forced = cols.len();
    let mut skip = 0;
    if o.initial == InitialState::Estimate {
        let tf = TransferFunction {
            num: vec![1.0],
            den: den.to_vec(),
        };
        let d = sampled_model(&tf, data.ts, o.sampling).ok()?;
        cols.extend(free_responses(&d, len, data.ts, o.sampling));
        skip = unknown_first(o.sampling).min(len);
    }
    // A forced column without energy: the input does not reach the output, no numerator.
    let (coef, cost) = fit_columns(&cols, &data.y, skip, forced)?;
    Some((cost, coef[..forced].to_vec()))
}

/// θ = [den[1..], num] ↔ transfer function.
fn unpack(theta: &[f64], n: usize) -> (Vec<f64>, Vec<f64>) {
    let den: Vec<f64> = std::iter::once(1.0)
        .chain(theta[..n].iter().copied())
        .collect();
    (theta[n..].to_vec(), den)
}

fn cost(
    theta: &[f64],
    n: usize,
    data: &Dataset,
    sampling: OutputSampling,
    initial: InitialState,
) -> Option<(f64, Vec<f64>)> {
    let (num, den) = unpack(theta, n);
    let tf = TransferFunction { num, den };
    if !tf.is_stable() {
        return None;
    }
    let yhat = simulate_fitted(&tf, data.ts, &data.u, &data.y, sampling, initial).ok()?;
    if yhat.len() != data.y.len() {
        return None; // diverged
    }
    let r: Vec<f64> = data.y.iter().zip(&yhat).map(|(a, b)| a - b).collect();
    let c = r.iter().map(|v| v * v).sum::<f64>();
    c.is_finite().then_some((c, r))
}

/// Levenberg–Marquardt from `theta`: `(θ, cost, iterations)`, `None` if `theta` is unusable.
fn refine(
    mut theta: Vec<f64>,
    n: usize,
    data: &Dataset,
    o: IdOptions,
) -> Option<(Vec<f64>, f64, usize)> {
    let p = theta.len();
    let (mut c, mut r) = cost(&theta, n, data, o.sampling, o.initial)?;
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..o.max_iterations {
        iterations += 1;
        // Jacobian of the residual by forward differences (p + 1 simulations).
        let mut jac = DMatrix::<f64>::zeros(r.len(), p);
        for j in 0..p {
            let h = 1e-6 * theta[j].abs().max(1e-6);
            let mut t = theta.clone();
            t[j] += h;
            let Some((_, rj)) = cost(&t, n, data, o.sampling, o.initial) else {
                continue;
            };
            for (i, (a, b)) in rj.iter().zip(&r).enumerate() {
                jac[(i, j)] = (a - b) / h;
            }
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * DVector::from_column_slice(&r);
        let mut improved = false;
        for _ in 0..20 {
            let mut m = jtj.clone();
            for i in 0..p {
                m[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
            }
            let Some(step) = m.lu().solve(&(-&jtr)) else {
                break;
            };
            let cand: Vec<f64> = theta.iter().zip(step.iter()).map(|(t, s)| t + s).collect();
            match cost(&cand, n, data, o.sampling, o.initial) {
                Some((cc, rr)) if cc < c => {
                    let rel = (c - cc) / c.max(1e-300);
                    theta = cand;
                    c = cc;
                    r = rr;
                    lambda = (lambda / 3.0).max(1e-12);
                    improved = rel > 1e-12;
                    break;
                }
                _ => lambda *= 4.0,
            }
        }
        if !improved {
            break;
        }
    }
    Some((theta, c, iterations))
}

/// Identify `G(s)` with `poles` poles and `zeros` zeros from `data`.
pub fn identify(data: &Dataset, o: IdOptions) -> Result<Identified, ControlError> {
    check(data, &o)?;
    let n = o.poles;
    let fail = |why: &str| ControlError::Infeasible(format!("identification failed: {why}"));
    let (a, b) = arx_iv(data, n, 4)
        .ok_or_else(|| fail("the IV equations are singular (input not exciting enough?)"))?;
    let (num0, den0) =
        d2c(&a, &b, data.ts, o.zeros).ok_or_else(|| fail("no usable initial model"))?;
    // Output-error costs have local minima: refine from the IV estimate and from it with every
    // pole scaled by ½ and 2 (same DC gain), and from the best few of a grid of denominators
    // (closed-loop data, as a recording of operation is, can lead IV to a wrong basin); keep
    // the lowest cost.
    let mut starts = Vec::new();
    for scale in [1.0, 0.5, 2.0] {
        let poles: Vec<Complex<f64>> = poly::roots(&den0).iter().map(|p| p * scale).collect();
        let (den, _) = poly::from_roots(&poles);
        let k = poly::eval(&den, 0.0) / poly::eval(&den0, 0.0);
        let num: Vec<f64> = num0.iter().map(|c| c * k).collect();
        starts.push(den[1..].iter().chain(&num).copied().collect::<Vec<f64>>());
    }
    let mut grid: Vec<(f64, Vec<f64>)> = grid_denominators(n, data.ts)
        .into_iter()
        .filter_map(|den| {
            let (c, num) = linear_fit(&den, data, &o)?;
            Some((c, den[1..].iter().chain(&num).copied().collect()))
        })
        .collect();
    grid.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Only grid points that start better than every IV start are worth refining (open-loop
    // steps from rest: none are, and the fit costs what it did without the grid).
    let iv_best = starts
        .iter()
        .filter_map(|t| cost(t, n, data, o.sampling, o.initial).map(|(c, _)| c))
        .fold(f64::INFINITY, f64::min);
    starts.extend(
        grid.into_iter()
            .take(3)
            .filter(|(c, _)| *c < iv_best)
            .map(|(_, theta)| theta),
    );
    let mut best: Option<(f64, Vec<f64>, usize)> = None;
    for theta0 in starts {
        let Some((theta, c, it)) = refine(theta0, n, data, o) else {
            continue;
        };
        if best.as_ref().is_none_or(|(bc, _, _)| c < *bc) {
            best = Some((c, theta, it));
        }
    }
    let (_, theta, iterations) = best.ok_or_else(|| fail("every initial model is unstable"))?;
    let p = theta.len();
    let (num, den) = unpack(&theta, n);
    let tf = TransferFunction::new(&num, &den)?;
    let yhat = simulate_fitted(&tf, data.ts, &data.u, &data.y, o.sampling, o.initial)?;
    // The initial state's n values are estimated parameters too.
    let d = p + if o.initial == InitialState::Estimate {
        n
    } else {
        0
    };
    let (fit_pct, mse, fpe) = fit_metrics(&data.y, &yhat, d);
    Ok(Identified {
        num: tf.num,
        den: tf.den,
        fit_pct,
        fpe,
        mse,
        n_samples: data.u.len(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::{Axis, AxisModel};
    use crate::noise::Gaussian;

    fn steps(levels: &[f64], hold: usize, rest: usize) -> Vec<f64> {
        let mut u = Vec::new();
        for l in levels {
            u.extend(std::iter::repeat_n(*l, hold));
            u.extend(std::iter::repeat_n(0.0, rest));
        }
        u
    }

    #[test]
    fn fit_metrics_match_definitions() {
        let y = [1.0, 2.0, 3.0, 4.0];
        let yhat = [1.0, 2.0, 3.0, 5.0];
        let (fit, mse, fpe) = fit_metrics(&y, &yhat, 1);
        // ‖e‖ = 1, ‖y − ȳ‖ = √5
        assert!((fit - 100.0 * (1.0 - 1.0 / 5f64.sqrt())).abs() < 1e-12);
        assert!((mse - 0.25).abs() < 1e-12);
        assert!((fpe - 0.25 * (1.25 / 0.75)).abs() < 1e-12);
    }

    #[test]
    fn recovers_a_noise_free_second_order_model_exactly() {
        let m = AxisModel::paper(Axis::Ascension);
        let u = steps(&[100e3, 250e3, 50e3], 200, 100);
        let y = simulate_tf(&m.velocity_tf(), 0.01, &u).expect("sim");
        let id = identify(&Dataset { ts: 0.01, u, y }, IdOptions::default()).expect("identify");
        assert!(
            (id.den[1] - 52.0).abs() < 1e-3 && (id.den[2] - 1566.5).abs() < 1e-1,
            "{id:?}"
        );
        assert!((id.num[0] - 0.09809).abs() < 1e-5, "{id:?}");
        assert!(id.fit_pct > 99.99);
    }

    #[test]
    fn estimates_the_initial_state_of_a_record_that_starts_mid_motion() {
        // The declination model (lightly damped), cut 3 samples after a step: from rest, its
        // own start-up would be fitted as if it were data.
        let m = AxisModel::paper(Axis::Declination);
        let u = steps(&[80e3, 240e3, 120e3, 300e3], 150, 0);
        let y = simulate_tf(&m.velocity_tf(), 0.01, &u).expect("sim");
        let cut = 153;
        let data = Dataset {
            ts: 0.01,
            u: u[cut..].to_vec(),
            y: y[cut..].to_vec(),
        };
        let estimate = IdOptions {
            initial: InitialState::Estimate,
            ..IdOptions::default()
        };
        let id = identify(&data, estimate).expect("identify");
        assert!(
            (id.den[1] - 34.72).abs() < 1e-2 && (id.den[2] - 2018.0).abs() < 1.0,
            "{id:?}"
        );
        assert!((id.num[0] - 0.1267).abs() < 1e-4, "{id:?}");
        assert!(id.fit_pct > 99.9, "{id:?}");
        let from_rest = identify(&data, IdOptions::default()).expect("identify");
        assert!(from_rest.fit_pct < id.fit_pct - 1.0, "{from_rest:?}");
    }

    #[test]
    fn a_fixed_denominator_gets_its_least_squares_numerator() {
        let m = AxisModel::paper(Axis::Declination);
        let u = steps(&[80e3, 240e3, 120e3], 100, 20);
        for (sampling, initial) in [
            (OutputSampling::Instant, InitialState::Rest),
            (OutputSampling::PeriodAverage, InitialState::Rest),
            (OutputSampling::PeriodAverage, InitialState::Estimate),
        ] {
            let y = simulate_sampled(&m.velocity_tf(), 0.01, &u, sampling).expect("sim");
            let data = Dataset {
                ts: 0.01,
                u: u.clone(),
                y,
            };
            let o = IdOptions {
                sampling,
                initial,
                ..IdOptions::default()
            };
            let (c, num) = linear_fit(&[1.0, 34.72, 2018.0], &data, &o).expect("fit");
            assert!((num[0] - 0.1267).abs() < 1e-9, "{sampling:?} {num:?}");
            assert!(c < 1e-6, "{sampling:?} {c}"); // Σy² ≈ 5·10⁴
            // A wrong denominator fits worse.
            let (wrong, _) = linear_fit(&[1.0, 10.0, 2018.0], &data, &o).expect("fit");
            assert!(wrong > 1.0, "{wrong}");
        }
    }

    #[test]
    fn rejects_unusable_data() {
        let ok = Dataset {
            ts: 0.01,
            u: vec![1.0; 500],
            y: vec![0.0; 500],
        };
        assert!(
            identify(&ok, IdOptions::default())
                .expect_err("constant")
                .to_string()
                .contains("constant")
        );
        let short = Dataset {
            ts: 0.01,
            u: vec![0.0, 1.0],
            y: vec![0.0, 0.0],
        };
        assert!(identify(&short, IdOptions::default()).is_err());
        let mut nan = Dataset {
            ts: 0.01,
            u: steps(&[1.0], 300, 300),
            y: vec![0.0; 600],
        };
        nan.y[17] = f64::NAN;
        assert!(
            identify(&nan, IdOptions::default())
                .expect_err("nan")
                .to_string()
                .contains("17")
        );
        let _ = Gaussian::new(1);
    }
}
