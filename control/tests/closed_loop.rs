//! Closed-loop behaviour on the simulated axis: anti-windup under real saturation, the observer,
//! and the scenario bookkeeping.

use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::controller::{Controller, LoopController};
use torus_control::design::{self, Discretisation};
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
