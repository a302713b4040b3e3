//! The paper's designs against values computed independently (NumPy/SciPy: `numpy.roots` of
//! the closed-loop characteristic polynomial, `scipy.signal.tf2ss`, `scipy.signal.cont2discrete`),
//! not against this crate's own output.

use torus_control::Complex;
use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::design::{self, Discretisation};
use torus_control::paper;

fn assert_poles(got: &[Complex<f64>], want: &[(f64, f64)], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?}");
    for w in want {
        let w = Complex::new(w.0, w.1);
        let best = got
            .iter()
            .map(|g| (g - w).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < tol * w.norm().max(1.0),
            "{what}: no pole near {w} in {got:?}"
        );
    }
}

/// (axis, loop, expected poles as (re, im)).
type PoleCase = (Axis, LoopKind, &'static [(f64, f64)]);

const PID_POLES: [PoleCase; 4] = [
    (
        Axis::Ascension,
        LoopKind::Velocity,
        &[(-199.9864, 0.0), (-20.0006, 20.4018), (-20.0006, -20.4018)],
    ),
    (
        Axis::Ascension,
        LoopKind::Position,
        &[
            (-25.865, 29.7242),
            (-25.865, -29.7242),
            (-0.2278, 0.0),
            (-0.0421, 0.0),
        ],
    ),
    (
        Axis::Declination,
        LoopKind::Velocity,
        &[(-79.805, 0.0), (-7.9795, 10.926), (-7.9795, -10.926)],
    ),
    (
        Axis::Declination,
        LoopKind::Position,
        &[
            (-17.2172, 41.373),
            (-17.2172, -41.373),
            (-0.2465, 0.0),
            (-0.0391, 0.0),
        ],
    ),
];

const SF_POLES: [PoleCase; 4] = [
    (
        Axis::Ascension,
        LoopKind::Velocity,
        &[(-199.9797, 0.0), (-20.0001, 20.4008), (-20.0001, -20.4008)],
    ),
    (
        Axis::Ascension,
        LoopKind::Position,
        &[
            (-5.1182, 0.0),
            (-0.7226, 3.9175),
            (-0.7226, -3.9175),
            (-0.0966, 0.0),
        ],
    ),
    (
        Axis::Declination,
        LoopKind::Velocity,
        &[(-79.8182, 0.0), (-7.9759, 10.9272), (-7.9759, -10.9272)],
    ),
    (
        Axis::Declination,
        LoopKind::Position,
        &[
            (-5.204, 0.0),
            (-0.6864, 3.9002),
            (-0.6864, -3.9002),
            (-0.0931, 0.0),
        ],
    ),
];

#[test]
fn pid_closed_loop_poles_match_independent_computation() {
    for (axis, lp, want) in PID_POLES {
        let g = AxisModel::paper(axis).loop_tf(lp);
        let got = design::pid_continuous_poles(&g, &paper::pid_gains(axis, lp));
        assert_poles(&got, want, 1e-4, &format!("{axis} {lp} PID"));
    }
}

/// Table 5 only makes sense in MATLAB's tf2ss order: there it reproduces the PID's poles.
#[test]
fn sf_closed_loop_poles_match_independent_computation() {
    for (axis, lp, want) in SF_POLES {
        let g = AxisModel::paper(axis).loop_tf(lp);
        let (k1, k2) = paper::sf_gains(axis, lp);
        let got = design::sf_continuous_poles(&g, &k1, k2).expect("dimensions");
        assert_poles(&got, want, 1e-4, &format!("{axis} {lp} SF"));
    }
}

/// Velocity SF gains are the PID gains in disguise: a = K·Kd, b = K·Kp, k2 ≈ Ki.
#[test]
fn velocity_sf_gains_are_the_pid_design_in_state_coordinates() {
    for axis in Axis::ALL {
        let m = AxisModel::paper(axis);
        let pid = paper::pid_gains(axis, LoopKind::Velocity);
        let (k1, k2) = paper::sf_gains(axis, LoopKind::Velocity);
        assert!(
            (k1[0] - m.gain * pid.kd).abs() < 0.01 * k1[0].abs(),
            "{axis}"
        );
        assert!(
            (k1[1] - m.gain * pid.kp).abs() < 0.01 * k1[1].abs(),
            "{axis}"
        );
        assert!((k2 - pid.ki).abs() < 1e-3 * k2, "{axis}");
    }
}

/// Spectral radius of the 10 ms loops with the continuous gains used unchanged (SciPy ZOH
/// plant, backward-Euler PID / forward-Euler SF integrator).
#[test]
fn direct_discretisation_spectral_radius_matches_independent_computation() {
    let cases = [
        (Axis::Ascension, LoopKind::Velocity, 0.9906, 0.8988),
        (Axis::Ascension, LoopKind::Position, 0.9996, 0.9990),
        (Axis::Declination, LoopKind::Velocity, 0.9273, 0.9349),
        (Axis::Declination, LoopKind::Position, 0.9996, 0.9991),
    ];
    for (axis, lp, rho_pid, rho_sf) in cases {
        let g = AxisModel::paper(axis).loop_tf(lp);
        let d =
            design::discretise_pid(&g, paper::pid_gains(axis, lp), 0.01, Discretisation::Direct)
                .expect("pid");
        let rho = design::spectral_radius(&d.discrete_poles);
        assert!((rho - rho_pid).abs() < 1e-4, "{axis} {lp} PID ρ = {rho}");
        let (k1, k2) = paper::sf_gains(axis, lp);
        let d = design::discretise_sf(&g, &k1, k2, 0.01, Discretisation::Direct, 4.0).expect("sf");
        let rho = design::spectral_radius(&d.discrete_poles);
        assert!((rho - rho_sf).abs() < 1e-4, "{axis} {lp} SF ρ = {rho}");
    }
}

/// The derivative filter makes the direct ascension-velocity PID unstable at 10 ms
/// (SciPy: ρ = 1.0202 at Tf = 5 ms).
#[test]
fn direct_ascension_velocity_pid_with_filter_is_unstable() {
    let g = AxisModel::paper(Axis::Ascension).velocity_tf();
    let mut gains = paper::pid_gains(Axis::Ascension, LoopKind::Velocity);
    gains.tf = 0.005;
    let d = design::discretise_pid(&g, gains, 0.01, Discretisation::Direct).expect("pid");
    let rho = design::spectral_radius(&d.discrete_poles);
    assert!((rho - 1.0202).abs() < 1e-4, "ρ = {rho}");
}

/// Pole-matched PID gains from an independent linear solve (NumPy), Tf = 0.
#[test]
fn pole_matched_pid_gains_match_independent_solution() {
    let cases = [
        (Axis::Ascension, 4305.0, 277592.4, 167.71),
        (Axis::Declination, -8742.2, 69864.2, 161.22),
    ];
    for (axis, kp, ki, kd) in cases {
        let g = AxisModel::paper(axis).velocity_tf();
        let d = design::discretise_pid(
            &g,
            paper::pid_gains(axis, LoopKind::Velocity),
            0.01,
            Discretisation::PoleMatched,
        )
        .expect("feasible");
        assert_eq!(d.method, Discretisation::PoleMatched);
        let got = d.gains;
        assert!(
            (got.kp - kp).abs() < 0.1 && (got.ki - ki).abs() < 0.5 && (got.kd - kd).abs() < 0.01,
            "{axis}: {got:?}"
        );
        // Every designed pole is present at e^{s·Ts}.
        for p in &d.continuous_poles {
            let z = (p * 0.01).exp();
            let best = d
                .discrete_poles
                .iter()
                .map(|q| (q - z).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 1e-6,
                "{axis}: e^(sTs) = {z} missing from {:?}",
                d.discrete_poles
            );
        }
    }
}

#[test]
fn pole_matched_pid_rejects_a_filter_that_would_destabilise() {
    let g = AxisModel::paper(Axis::Ascension).velocity_tf();
    let mut gains = paper::pid_gains(Axis::Ascension, LoopKind::Velocity);
    gains.tf = 0.005; // NumPy: z4 = 1.2234
    let err = design::discretise_pid(&g, gains, 0.01, Discretisation::PoleMatched)
        .expect_err("infeasible");
    assert!(err.to_string().contains("1.2234"), "{err}");
}

#[test]
fn pole_matched_sf_places_every_designed_pole() {
    for axis in Axis::ALL {
        for lp in LoopKind::ALL {
            let g = AxisModel::paper(axis).loop_tf(lp);
            let (k1, k2) = paper::sf_gains(axis, lp);
            let d = design::discretise_sf(&g, &k1, k2, 0.01, Discretisation::PoleMatched, 4.0)
                .expect("sf");
            for p in &d.continuous_poles {
                let z = (p * 0.01).exp();
                let best = d
                    .discrete_poles
                    .iter()
                    .map(|q| (q - z).norm())
                    .fold(f64::INFINITY, f64::min);
                assert!(
                    best < 1e-6,
                    "{axis} {lp}: {z} missing from {:?}",
                    d.discrete_poles
                );
            }
            assert!(design::spectral_radius(&d.observer_poles) < 1.0);
        }
    }
}
