//! Closed-loop behaviour on the simulated axis: anti-windup under real saturation, the observer,
//! and the scenario bookkeeping.

use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::build::{self, LoopBuild, LoopLaws, PidLaw, SfLaw};
use torus_control::controller::{Controller, ControllerKind, LoopController};
use torus_control::design::{self, Discretisation};
use torus_control::mpc::MpcTuning;
use torus_control::paper;
use torus_control::pid::{AntiWindup, DerivativeOn, PidOptions};
use torus_control::plant::{AxisPlant, MeasurementConfig};
use torus_control::scenario::{self, LoadStep, ScenarioSpec, TestKind};

fn position_step(axis: Axis, aw: AntiWindup) -> scenario::ScenarioMetrics {
    let model = AxisModel::paper(axis);
    let opts = PidOptions {
        derivative_on: DerivativeOn::Error,
        anti_windup: aw,
        u_limit: paper::U_LIMIT_HZ,
        setpoint_weight: 1.0,
    };
    let (mut c, _) = design::pid_controller(
        &model.position_tf(),
        paper::pid_gains(axis, LoopKind::Position),
        opts,
        paper::TS,
        Discretisation::PoleMatched,
    )
    .expect("design");
    let spec = ScenarioSpec {
        loop_kind: LoopKind::Position,
        test: TestKind::Tracking,
        reference: paper::requirement(axis, LoopKind::Position).reference,
        duration_s: 180.0,
        load: None,
        u_limit: paper::U_LIMIT_HZ,
        measurement: MeasurementConfig::default(),
        ts: paper::TS,
        substeps: 10,
        settle_s: 0.0,
        friction: Default::default(),
    };
    let tr = scenario::simulate(&spec, &model, &mut c).expect("simulate");
    scenario::evaluate(&spec, &tr)
}

/// The 180° declination step saturates the drive for seconds: without protection the
/// integrator winds up and the overshoot grows; both protections reduce it.
#[test]
fn anti_windup_reduces_overshoot_after_saturation() {
    let none = position_step(Axis::Declination, AntiWindup::None);
    let bc = position_step(
        Axis::Declination,
        AntiWindup::BackCalculation { tt: Some(1.0) },
    );
    let ci = position_step(Axis::Declination, AntiWindup::Conditional);
    assert!(
        none.saturated_s > 1.0,
        "the step must saturate: {}",
        none.saturated_s
    );
    assert!(
        none.overshoot_pct > 10.0,
        "wind-up overshoot {}",
        none.overshoot_pct
    );
    assert!(
        bc.overshoot_pct < 0.5 * none.overshoot_pct,
        "{} vs {}",
        bc.overshoot_pct,
        none.overshoot_pct
    );
    assert!(
        ci.overshoot_pct < 0.5 * none.overshoot_pct,
        "{} vs {}",
        ci.overshoot_pct,
        none.overshoot_pct
    );
}

/// The current estimator recovers the unmeasured states (ÿ/K, ẏ/K) from position alone.
#[test]
fn observer_tracks_the_true_state() {
    let model = AxisModel::paper(Axis::Ascension);
    let (k1, k2) = paper::sf_gains(Axis::Ascension, LoopKind::Position);
    let (mut c, _) = design::sf_controller(
        &model.position_tf(),
        &k1,
        k2,
        paper::U_LIMIT_HZ,
        paper::TS,
        Discretisation::PoleMatched,
        4.0,
    )
    .expect("design");
    let mut plant = AxisPlant::new(&model, paper::TS, paper::U_LIMIT_HZ).expect("plant");
    for _ in 0..500 {
        let u = c.update(90.0, plant.position());
        plant.step(u, 0.0);
    }
    // One more update corrects the prediction with the current measurement.
    let _ = c.update(90.0, plant.position());
    // tf2ss order: x̂ = [ÿ/K, ẏ/K, y/K].
    let k = model.gain;
    let Controller::StateFeedback(sf) = &c else {
        panic!("state feedback")
    };
    let x_now = sf.estimate();
    assert!(
        (x_now[2] * k - plant.position()).abs() < 1e-6,
        "position {} vs {}",
        x_now[2] * k,
        plant.position()
    );
    assert!(
        (x_now[1] * k - plant.velocity()).abs() < 1e-3 * plant.velocity().abs().max(1.0),
        "velocity {} vs {}",
        x_now[1] * k,
        plant.velocity()
    );
    assert!(
        (x_now[0] * k - plant.acceleration()).abs() < 1e-2 * plant.acceleration().abs().max(1.0),
        "acceleration {} vs {}",
        x_now[0] * k,
        plant.acceleration()
    );
}

/// A constant load is rejected to zero residual by the integral action.
#[test]
fn load_step_is_rejected_without_residual() {
    let model = AxisModel::paper(Axis::Ascension);
    let opts = PidOptions {
        derivative_on: DerivativeOn::Error,
        anti_windup: AntiWindup::BackCalculation { tt: None },
        u_limit: paper::U_LIMIT_HZ,
        setpoint_weight: 1.0,
    };
    let (mut c, _) = design::pid_controller(
        &model.velocity_tf(),
        paper::pid_gains(Axis::Ascension, LoopKind::Velocity),
        opts,
        paper::TS,
        Discretisation::PoleMatched,
    )
    .expect("design");
    let spec = ScenarioSpec {
        loop_kind: LoopKind::Velocity,
        test: TestKind::Disturbance,
        reference: 10.0,
        duration_s: 4.0,
        load: Some(LoadStep {
            at_s: 2.0,
            hz: -35_000.0,
        }),
        u_limit: paper::U_LIMIT_HZ,
        measurement: MeasurementConfig::default(),
        ts: paper::TS,
        substeps: 10,
        settle_s: 0.0,
        friction: Default::default(),
    };
    let tr = scenario::simulate(&spec, &model, &mut c).expect("simulate");
    let m = scenario::evaluate(&spec, &tr);
    let d = m.disturbance.expect("disturbance metrics");
    // Open loop, the load alone would slow the axis by 35 kHz·K/a0 = 2.19 °/s for good.
    assert!(d.peak_deviation > 0.1 && d.peak_deviation < 2.19, "{d:?}");
    assert!(
        d.residual < 1e-6 && d.recovery_s > 0.0 && d.recovery_s < 0.5,
        "{d:?}"
    );
}

/// No command the controller emits ever leaves the drive's range, or is non-finite, even when
/// fed garbage measurements.
#[test]
fn commands_stay_finite_and_in_range_on_bad_measurements() {
    let model = AxisModel::paper(Axis::Declination);
    let opts = PidOptions {
        derivative_on: DerivativeOn::Measurement,
        anti_windup: AntiWindup::Conditional,
        u_limit: paper::U_LIMIT_HZ,
        setpoint_weight: 1.0,
    };
    let (mut pid, _) = design::pid_controller(
        &model.velocity_tf(),
        paper::pid_gains(Axis::Declination, LoopKind::Velocity),
        opts,
        paper::TS,
        Discretisation::PoleMatched,
    )
    .expect("pid");
    for y in [1e300, -1e300, 0.0, 5.0, -1e12] {
        let u = pid.update(10.0, y);
        assert!(u.is_finite() && u.abs() <= paper::U_LIMIT_HZ, "{u}");
    }
}

/// The position loop of every law, at rest, then asked to follow a ramp at `rate` deg/s (a
/// rate offset or a guide pulse on top of tracking) for 10 s: how far the axis moved, deg.
/// `fed_forward` runs the ramp as a ramp (`update_ramp`); otherwise as a reference that
/// moves one period at a time, as a position setpoint per cycle would.
fn ramp_moved(axis: Axis, kind: ControllerKind, rate: f64, fed_forward: bool) -> f64 {
    let model = AxisModel::paper(axis);
    let b = LoopBuild {
        axis,
        lp: LoopKind::Position,
        kind,
        period_s: paper::TS,
        discretisation: Discretisation::PoleMatched,
        u_limit: paper::U_LIMIT_HZ,
        measurement: MeasurementConfig::default(),
        realtime: false,
    };
    let (k1, k2) = paper::sf_gains(axis, LoopKind::Position);
    let laws = LoopLaws {
        model,
        pid: PidLaw {
            gains: paper::pid_gains(axis, LoopKind::Position),
            derivative_on: DerivativeOn::Error,
            anti_windup: AntiWindup::Conditional,
            setpoint_weight: 1.0,
        },
        sf: SfLaw {
            k1,
            k2,
            observer_speed: 4.0,
        },
        // config/torus.toml's position tuning.
        mpc: MpcTuning {
            horizon: 100,
            moves: 10,
            output_weight: 1.0,
            input_weight: 0.01,
            rate_weight: 0.001,
            rate_limit_hz_s: None,
            load_drift_hz: 100.0,
            max_iter: 50,
            time_limit_s: 0.005,
            input_delay_s: 0.0,
        },
    };
    let (mut c, _) = build::controller(&b, &laws).expect("design");
    let mut plant = AxisPlant::new(&model, paper::TS / 10.0, paper::U_LIMIT_HZ).expect("plant");
    // Settled at rest first (the MPC's filter starts from its first measurement).
    for _ in 0..200 {
        let u = c.update(0.0, plant.position());
        for _ in 0..10 {
            plant.step(u, 0.0);
        }
    }
    let start = plant.position();
    let u_rate = rate / model.dc_gain();
    for k in 0..1000 {
        let r = rate * paper::TS * f64::from(k);
        let y = plant.position();
        let u = if fed_forward {
            c.update_ramp(r, rate, u_rate, y)
        } else {
            c.update(r, y)
        };
        for _ in 0..10 {
            plant.step(u, 0.0);
        }
    }
    plant.position() - start
}

/// ConformU's rate-offset check (±40″/s and ±0.05″/s for 10 s, within 5 %): with the rate
/// fed forward the PID and the MPC move what the ramp says within 1 %; the paper's position
/// PID (Ti = 28 s) without it falls far behind. The state feedback's integral acts on the
/// output alone (the reference enters only through it), so a ramp leaves it a lag that the
/// feed-forward shrinks but does not remove.
#[test]
fn a_ramp_fed_forward_is_followed_without_lag_by_the_pid_and_the_mpc() {
    for axis in Axis::ALL {
        for rate_arcsec in [40.0, -40.0, 0.05, -0.05] {
            let rate = rate_arcsec / 3600.0;
            let want = rate * 10.0;
            let short = |moved: f64| (want - moved) / want;
            for kind in [ControllerKind::Pid, ControllerKind::Mpc] {
                let moved = ramp_moved(axis, kind, rate, true);
                assert!(
                    short(moved).abs() < 0.01,
                    "{axis} {kind} {rate_arcsec}″/s: moved {:.3}″ of {:.3}″",
                    moved * 3600.0,
                    want * 3600.0
                );
            }
            let lagging = short(ramp_moved(axis, ControllerKind::Pid, rate, false));
            assert!(
                lagging > 0.05,
                "{axis} {rate_arcsec}″/s without feed-forward: {lagging}"
            );
            let sf = short(ramp_moved(axis, ControllerKind::StateFeedback, rate, true));
            let sf_plain = short(ramp_moved(axis, ControllerKind::StateFeedback, rate, false));
            eprintln!(
                "{axis} {rate_arcsec}″/s short by: pid {lagging:.3} without; sf {sf:.3} with, {sf_plain:.3} without"
            );
            assert!(sf.abs() < sf_plain.abs(), "{axis} sf: {sf} vs {sf_plain}");
        }
    }
}
