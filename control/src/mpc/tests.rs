use super::*;
use crate::axis::Axis;

fn tuning() -> MpcTuning {
    MpcTuning {
        horizon: 40,
        moves: 8,
        output_weight: 1.0,
        input_weight: 1e-3,
        rate_weight: 1e-3,
        rate_limit_hz_s: None,
        load_drift_hz: 1000.0,
        max_iter: 50,
        time_limit_s: 0.005,
        input_delay_s: 0.0,
    }
}

fn setup(lp: LoopKind) -> MpcSetup {
    MpcSetup {
        model: AxisModel::paper(Axis::Ascension),
        loop_kind: lp,
        ts: 0.01,
        u_limit: 350_000.0,
        measurement: OutputSampling::Instant,
        measurement_std: 0.01,
        timed_std: None,
        realtime: false,
    }
}

#[test]
fn blocks_cover_the_horizon_and_grow() {
    let s = blocks(100, 10);
    assert_eq!(s.len(), 10);
    assert_eq!(s[0], 0);
    assert!(s.windows(2).all(|w| w[1] > w[0]), "{s:?}");
    assert!(*s.last().unwrap_or(&0) < 100);
    let len: Vec<usize> = s.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(len.first() <= len.last(), "{len:?}");
    assert_eq!(blocks(5, 5), vec![0, 1, 2, 3, 4]);
}

#[test]
fn riccati_matches_the_scalar_closed_form() {
    // x⁺ = a x + b u, q, r: p = q + a²p − a²b²p²/(r + b²p).
    let (a, b, q, r) = (1.2, 0.5, 2.0, 0.3);
    let p = dare(
        &DMatrix::from_element(1, 1, a),
        &DVector::from_element(1, b),
        &DMatrix::from_element(1, 1, q),
        r,
    )
    .expect("converges")[(0, 0)];
    let resid = q + a * a * p - a * a * b * b * p * p / (r + b * b * p) - p;
    assert!(resid.abs() < 1e-9, "residual {resid}");
    // Quadratic b²p² + (r − a²r − q b²)p − q r = 0, positive root.
    let (qa, qb, qc) = (b * b, r - a * a * r - q * b * b, -q * r);
    let root = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
    assert!((p - root).abs() < 1e-9, "{p} vs {root}");
}

#[test]
fn output_is_always_finite_and_within_the_limit() {
    let mut c = Mpc::new(setup(LoopKind::Velocity), tuning()).expect("design");
    for (r, y) in [
        (1e9, 0.0),
        (-1e9, 0.0),
        (10.0, f64::NAN),
        (f64::INFINITY, 1.0),
        (0.0, 0.0),
    ] {
        let u = c.update(r, y);
        assert!(u.is_finite() && u.abs() <= 350_000.0, "r={r} y={y}: u={u}");
    }
}

#[test]
fn a_failed_solve_falls_back_to_the_lqr_law_and_a_bad_measurement_to_the_plan() {
    let mut t = tuning();
    let mut good = Mpc::new(setup(LoopKind::Velocity), t).expect("design");
    let u0 = good.update(10.0, 0.0);
    assert!(u0 > 0.0);
    assert_eq!(good.stats().fallbacks, 0);
    // One iteration cannot converge: every solve fails, and the LQR law drives instead,
    // towards the reference and within the limit, cycle after cycle.
    t.max_iter = 1;
    let mut bad = Mpc::new(setup(LoopKind::Velocity), t).expect("design");
    let s = setup(LoopKind::Velocity);
    let mut plant = crate::plant::AxisPlant::new(&s.model, 0.001, 350_000.0).expect("plant");
    let mut y = 0.0;
    for k in 0..200 {
        let u = bad.update(10.0, y);
        assert!(u.is_finite() && u.abs() <= 350_000.0);
        if k == 0 {
            assert!(u > 0.0, "the first cycle already drives: {u}");
        }
        for _ in 0..10 {
            plant.step(u, 0.0);
        }
        y = plant.velocity();
    }
    assert!(
        (y - 10.0).abs() < 0.5,
        "the fallback law alone reaches 10 deg/s: {y}"
    );
    assert_eq!(bad.stats().fallbacks, 200);
    assert!(!bad.stats().last_status_ok);
    // A bad measurement after a good plan: the plan's next input, then the one after.
    let _ = good.update(10.0, 0.5);
    let plan: Vec<f64> = good.plan.clone();
    let u1 = good.update(10.0, f64::NAN);
    assert!(
        (u1 - plan[1] * 350_000.0).abs() < 1e-6,
        "{u1} vs {}",
        plan[1]
    );
    let u2 = good.update(10.0, f64::NAN);
    assert!((u2 - plan[2] * 350_000.0).abs() < 1e-6);
    assert_eq!(good.stats().fallbacks, 2);
}

#[test]
fn a_constant_load_is_estimated_and_rejected() {
    let s = setup(LoopKind::Velocity);
    let mut c = Mpc::new(s, tuning()).expect("design");
    let mut plant = crate::plant::AxisPlant::new(&s.model, 0.001, 350_000.0).expect("plant");
    let load = -35_000.0;
    let mut y = 0.0;
    for _ in 0..300 {
        let u = c.update(10.0, y);
        for _ in 0..10 {
            plant.step(u, load);
        }
        y = plant.velocity();
    }
    assert!((y - 10.0).abs() < 1e-6, "steady error {}", 10.0 - y);
    assert!(
        (c.load_estimate_hz() - load).abs() < 1.0,
        "estimate {}",
        c.load_estimate_hz()
    );
}

const GURLEY_COUNT_DEG: f64 = 360.0 / crate::plant::GURLEY_COUNTS_PER_REV;

/// The velocity loop as a node runs it: measuring the encoder's angle, whole counts
/// (½-count uniform error), edges timed to a hundredth of a count.
fn counts_setup() -> MpcSetup {
    let q = GURLEY_COUNT_DEG;
    MpcSetup {
        measurement: OutputSampling::PeriodAverage,
        measurement_std: q / 12f64.sqrt(),
        timed_std: Some(0.01 * q),
        ..setup(LoopKind::Velocity)
    }
}

/// The velocity loop on whole counts from an encoder that does or does not time its
/// edges, `periods` of 10 ms at reference `r`, a load `load(k)` Hz in period `k`. `each`
/// sees every period's command and the controller, then every 1 ms plant state after it.
fn on_counts(
    r: f64,
    periods: u32,
    edge_timing: bool,
    load: impl Fn(u32) -> f64,
    mut each: impl FnMut(u32, f64, &Mpc, &mut dyn Iterator<Item = (f64, f64)>),
) {
    use crate::encoder::EncoderTracker;
    use crate::plant::{AxisPlant, EdgeTimer};
    let (q, s) = (GURLEY_COUNT_DEG, counts_setup());
    let t = MpcTuning {
        input_weight: 0.01,
        rate_weight: 0.1,
        load_drift_hz: 1500.0,
        ..tuning()
    };
    let mut c = Mpc::new(s, t).expect("design");
    let dt = 0.001;
    let mut plant = AxisPlant::new(&s.model, dt, 350_000.0).expect("plant");
    let (mut edges, mut tracker) = (EdgeTimer::new(q), EncoderTracker::new(q, 0.01));
    for k in 0..periods {
        let tk = f64::from(k) * 0.01;
        let counts = (plant.position() / q).round() as i64;
        let est = tracker.update(counts, 1, edges.age(tk).filter(|_| edge_timing));
        c.set_encoder_angle(est.angle);
        let u = c.update(r, est.velocity_deg_s);
        let d = load(k);
        let mut after = Vec::with_capacity(10);
        for j in 0..10 {
            let before = (plant.position(), plant.velocity());
            plant.step(u, d);
            let now = (plant.position(), plant.velocity());
            edges.advance(tk + f64::from(j) * dt, dt, before, now);
            after.push(now);
        }
        each(k, u, &c, &mut after.into_iter());
    }
}

/// Peak velocity deviation (deg/s) after a −35 kHz load at 10 deg/s.
fn load_peak_on_counts(edge_timing: bool) -> f64 {
    let mut peak: f64 = 0.0;
    let load = |k| if k >= 150 { -35_000.0 } else { 0.0 };
    on_counts(10.0, 300, edge_timing, load, |k, _, _, states| {
        if k >= 150 {
            peak = states.fold(peak, |p, (_, v)| p.max((v - 10.0).abs()));
        }
    });
    peak
}

/// Holding `v` deg/s for 5 s, from the first second on: velocity error RMS (deg/s), peak
/// |u| and peak |estimated load| (Hz).
fn hold_on_counts(v: f64, edge_timing: bool) -> (f64, f64, f64) {
    let (mut se, mut n, mut umax, mut dmax) = (0.0, 0.0, 0.0f64, 0.0f64);
    on_counts(
        v,
        500,
        edge_timing,
        |_| 0.0,
        |k, u, c, states| {
            if k > 100 {
                umax = umax.max(u.abs());
                dmax = dmax.max(c.load_estimate_hz().abs());
                for (_, w) in states {
                    se += (w - v).powi(2);
                    n += 1.0;
                }
            }
        },
    );
    ((se / n).sqrt(), umax, dmax)
}

/// A loop at rest is in the same state whichever period its step comes in: the same
/// commands follow, to the last bit (the bus tests' runs are compared whole).
#[test]
fn the_response_does_not_depend_on_how_long_the_loop_was_idle() {
    let s = counts_setup();
    let run = |idle: usize| {
        let mut c = Mpc::new(s, tuning()).expect("design");
        for _ in 0..idle {
            c.set_encoder_angle(EncoderAngle {
                angle_deg: 0.0,
                edge: None,
            });
            c.track(0.0, 0.0);
        }
        let mut out = Vec::new();
        for k in 0..50 {
            c.set_encoder_angle(EncoderAngle {
                angle_deg: 0.0,
                edge: None,
            });
            out.push(c.update(if k > 0 { 10.0 } else { 0.0 }, 0.0));
        }
        out
    };
    assert_eq!(run(5), run(500));
}

/// A real-time loop solves under its deadline for as long as it runs. (Clarabel 0.11
/// kept its set-up and every earlier solve's post-processing on the clock its time limit
/// reads: after a few thousand periods every solve ended "MaxTime", and the loop fell
/// back to commanding zero in the middle of a GOTO.)
#[test]
fn a_real_time_loop_keeps_solving_after_many_periods() {
    let s = MpcSetup {
        realtime: true,
        ..setup(LoopKind::Velocity)
    };
    let t = MpcTuning {
        time_limit_s: 0.005,
        ..tuning()
    };
    let mut c = Mpc::new(s, t).expect("design");
    let mut plant = crate::plant::AxisPlant::new(&s.model, 0.001, 350_000.0).expect("plant");
    let periods = 30_000;
    for k in 0..periods {
        let r = if (k / 500) % 2 == 0 { 1.0 } else { -1.0 };
        let u = c.update(r, plant.velocity());
        for _ in 0..10 {
            plant.step(u, 0.0);
        }
    }
    let st = c.stats();
    eprintln!(
        "{} solves, {} fallbacks; the last: {} iterations, {:.6} s on the solver's clock",
        st.solves, st.fallbacks, st.last_iterations, st.last_solve_s
    );
    // A preempted solve on a loaded machine may miss its 5 ms; thousands in a row is the bug.
    assert!(st.fallbacks < periods / 100, "{st:?}");
    // A solve of a few iterations takes tens of µs: the clock holds this solve alone.
    assert!(st.last_solve_s < 0.002, "{st:?}");
}

/// A GOTO's final approach and a meridian hand-over ask the velocity loop for rates far
/// below a count per period. With edge times the filter holds them: exactly from a count
/// every third period up, and without running away below (where an edge comes every
/// few seconds, the axis pulses about the rate). It once ran away there, ±350 kHz: the
/// steady gain of exact edges every period applied to an edge after many coarse samples.
#[test]
fn slow_rates_are_held_on_edge_timed_counts() {
    for v in [0.004, 0.01, 0.05, -0.05, 0.1, 0.2, 0.36, -0.36, 1.0, 10.0] {
        let (rms, umax, dmax) = hold_on_counts(v, true);
        eprintln!("{v} deg/s: rms {rms:.4} deg/s, |u| ≤ {umax:.0} Hz, |load| ≤ {dmax:.0} Hz");
        if v.abs() >= 0.1 {
            assert!(rms < 1e-3 * v.abs().max(1.0), "{v}: rms {rms}");
        } else {
            assert!(rms < 0.12 && umax < 150_000.0, "{v}: rms {rms}, |u| {umax}");
        }
    }
    // Counts alone: noisier, never unstable.
    for v in [0.01, 0.1, 1.0] {
        let (rms, umax, _) = hold_on_counts(v, false);
        assert!(
            rms < 0.1 && umax < 100_000.0,
            "counts only {v}: rms {rms}, |u| {umax}"
        );
    }
}

/// The measurement is the limit: with edge times the load step stays inside Table 1's 5 %;
/// on counts alone it cannot (docs/controllers.md, "Edge-timed encoder").
#[test]
fn edge_timed_counts_let_the_velocity_loop_meet_the_load_step() {
    let timed = load_peak_on_counts(true);
    let counts = load_peak_on_counts(false);
    eprintln!("load step peak: edge-timed {timed:.3} deg/s, counts only {counts:.3} deg/s");
    assert!(timed < 0.5, "edge-timed: peak {timed} deg/s");
    assert!(counts > 0.518, "counts only: peak {counts} deg/s");
}

#[test]
fn rate_limit_is_respected() {
    let mut t = tuning();
    t.rate_limit_hz_s = Some(5e6); // 50 kHz per period
    let mut c = Mpc::new(setup(LoopKind::Velocity), t).expect("design");
    let mut prev = 0.0;
    let mut plant =
        crate::plant::AxisPlant::new(&AxisModel::paper(Axis::Ascension), 0.01, 350_000.0)
            .expect("plant");
    for _ in 0..100 {
        let u = c.update(10.0, plant.velocity());
        assert!((u - prev).abs() <= 50_000.0 * (1.0 + 1e-6), "{prev} → {u}");
        prev = u;
        plant.step(u, 0.0);
    }
}

/// A velocity step on the paper's plant behind a drive that acts `delay_ms` after each
/// command (1 ms sub-steps): the peak overshoot, %, and the error at the end, deg/s.
fn step_behind_a_delayed_drive(delay_ms: usize, modelled_s: f64) -> (f64, f64) {
    let s = setup(LoopKind::Velocity);
    let t = MpcTuning {
        input_weight: 0.01,
        rate_weight: 0.1,
        input_delay_s: modelled_s,
        ..tuning()
    };
    let mut c = Mpc::new(s, t).expect("design");
    let mut plant = crate::plant::AxisPlant::new(&s.model, 0.001, 350_000.0).expect("plant");
    let mut queue = std::collections::VecDeque::from(vec![0.0; delay_ms]);
    let mut peak = 0.0f64;
    for _ in 0..50 {
        let u = c.update(1.0, plant.velocity());
        for _ in 0..10 {
            queue.push_back(u);
            let applied = queue.pop_front().unwrap_or(0.0);
            plant.step(applied, 0.0);
            peak = peak.max(plant.velocity());
        }
    }
    (100.0 * (peak - 1.0), (plant.velocity() - 1.0).abs())
}

/// The drive's delay in the model: behind a 3 ms drive, the MPC that knows it overshoots
/// less than the one that does not, and both settle; with no delay in the drive, modelling
/// none is exactly today's controller (the other tests).
#[test]
fn a_modelled_drive_delay_takes_out_the_overshoot_it_causes() {
    let (unaware, end_unaware) = step_behind_a_delayed_drive(3, 0.0);
    let (aware, end_aware) = step_behind_a_delayed_drive(3, 0.003);
    let (none, _) = step_behind_a_delayed_drive(0, 0.0);
    eprintln!(
        "velocity step behind a 3 ms drive: {unaware:.2} % overshoot unaware, {aware:.2} % with the delay modelled ({none:.2} % with no delay)"
    );
    assert!(aware < unaware, "{aware} % against {unaware} %");
    assert!(
        end_aware < 1e-3 && end_unaware < 1e-2,
        "{end_aware}, {end_unaware}"
    );
}

#[test]
fn a_delay_of_a_period_or_more_or_below_zero_is_refused_by_name() {
    for d in [0.01, 0.02, -0.001, f64::NAN] {
        let t = MpcTuning {
            input_delay_s: d,
            ..tuning()
        };
        let e = Mpc::new(setup(LoopKind::Velocity), t)
            .expect_err("refused")
            .to_string();
        assert!(e.contains("input_delay_s"), "{d}: {e}");
    }
}
