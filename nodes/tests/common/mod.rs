//! Builds the paper's stack for tests, straight from the control core.
#![allow(dead_code)]

use std::time::Duration;

use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::build::{self, LoopBuild, LoopLaws, PidLaw, SfLaw};
use torus_control::controller::{Controller, ControllerKind};
use torus_control::design::{self, Discretisation};
use torus_control::mpc::MpcTuning;
use torus_control::paper;
use torus_control::pid::{AntiWindup, DerivativeOn, PidOptions};
use torus_control::plant::MeasurementConfig;
use torus_nodes::controller::AxisLimits;
use torus_nodes::node::Timing;
use torus_nodes::plan::{AxisPlan, NodePlan, SyncPlan, SyncProducerRole};
use torus_nodes::plant::PlantSim;
use torus_nodes::plant::SharedPlant;
use torus_nodes::sync::SyncMode;
use torus_nodes::system::RunningSystem;
use torus_protocol::nodes::NodeIds;

pub const TS: f64 = 0.01;

pub fn timing(wall_clock: bool) -> Timing {
    Timing {
        period_s: TS,
        heartbeat_period_ms: 100,
        watchdog_periods: 3,
        encoder_timeout_periods: 3,
        driver_timeout_periods: 3,
        heartbeat_timeout_ms: 350,
        sync_loss_ms: 200,
        telemetry_every: 1,
        startup_limit_ms: 60_000,
        wall_clock,
        clock: torus_nodes::clock::NodeClock::Monotonic,
        timers: torus_nodes::timer::Timers::Tokio,
        cycle_budget: std::time::Duration::from_millis(1),
    }
}

pub fn pid(axis: Axis, lp: LoopKind) -> Controller {
    let aw = match lp {
        LoopKind::Velocity => AntiWindup::BackCalculation { tt: None },
        LoopKind::Position => AntiWindup::Conditional,
    };
    let opts = PidOptions {
        derivative_on: DerivativeOn::Error,
        anti_windup: aw,
        u_limit: paper::U_LIMIT_HZ,
        setpoint_weight: 1.0,
    };
    design::pid_controller(
        &AxisModel::paper(axis).loop_tf(lp),
        paper::pid_gains(axis, lp),
        opts,
        TS,
        Discretisation::PoleMatched,
    )
    .expect("pid design")
    .0
}

/// A table of the shipped configuration (`config/torus.toml`) at `path`, typed: what the
/// shipped system runs, read from the file itself (this crate cannot build a `TorusConfig`).
pub fn shipped<T: serde::de::DeserializeOwned>(path: &[&str]) -> T {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/torus.toml");
    let text = std::fs::read_to_string(file).expect("config/torus.toml");
    let mut v: toml::Value = text.parse::<toml::Table>().expect("TOML").into();
    for key in path {
        v = v
            .get(key)
            .unwrap_or_else(|| panic!("{path:?} in config/torus.toml"))
            .clone();
    }
    v.try_into()
        .unwrap_or_else(|e| panic!("{path:?} in config/torus.toml: {e}"))
}

/// The shipped velocity MPC (config/torus.toml's tuning) as a node runs it: on encoder counts
/// with edge times (no solve deadline: the paused clock's tests are the same on any machine).
pub fn mpc_velocity(axis: Axis) -> Controller {
    mpc(axis, LoopKind::Velocity)
}

/// The shipped MPC of either loop (config/torus.toml's tuning), as [`mpc_velocity`].
pub fn mpc(axis: Axis, lp: LoopKind) -> Controller {
    let b = LoopBuild {
        axis,
        lp,
        kind: ControllerKind::Mpc,
        period_s: TS,
        discretisation: Discretisation::PoleMatched,
        u_limit: paper::U_LIMIT_HZ,
        measurement: MeasurementConfig {
            quantise: true,
            ..Default::default()
        },
        realtime: false,
    };
    let laws = LoopLaws {
        model: AxisModel::paper(axis),
        pid: PidLaw {
            gains: paper::pid_gains(axis, lp),
            derivative_on: DerivativeOn::Error,
            anti_windup: AntiWindup::BackCalculation { tt: None },
            setpoint_weight: 1.0,
        },
        sf: SfLaw {
            k1: Vec::new(),
            k2: 0.0,
            observer_speed: 4.0,
        },
        mpc: shipped::<MpcTuning>(&["axis", axis.name(), lp.name(), "mpc"]),
    };
    build::controller(&b, &laws).expect("mpc design").0
}

pub fn limits() -> AxisLimits {
    AxisLimits {
        max_velocity_deg_s: 20.0,
        min_position_deg: -270.0,
        max_position_deg: 270.0,
    }
}

/// The paper's stack and its simulated plant.
pub type Setup = (NodePlan, SharedPlant);

pub fn setup(sync_mode: SyncMode, wall_clock: bool) -> Setup {
    let meas = MeasurementConfig {
        quantise: true,
        ..Default::default()
    };
    setup_measured(sync_mode, wall_clock, meas)
}

/// [`setup`] with the simulated encoder's measurement model given.
pub fn setup_measured(sync_mode: SyncMode, wall_clock: bool, meas: MeasurementConfig) -> Setup {
    setup_laws(sync_mode, wall_clock, meas, |a| pid(a, LoopKind::Velocity))
}

/// [`setup_measured`] with the velocity loops' law given (the position loops run the PID).
pub fn setup_laws(
    sync_mode: SyncMode,
    wall_clock: bool,
    meas: MeasurementConfig,
    velocity: impl Fn(Axis) -> Controller,
) -> Setup {
    setup_on(
        sync_mode,
        wall_clock,
        meas,
        velocity,
        Default::default(),
        |a| pid(a, LoopKind::Position),
    )
}

/// [`setup_laws`] on a twin (the paper's plant with `mechanics` per axis, seed 1), with the
/// position loops' law given too.
pub fn setup_on(
    sync_mode: SyncMode,
    wall_clock: bool,
    meas: MeasurementConfig,
    velocity: impl Fn(Axis) -> Controller,
    mechanics: [torus_control::mechanics::Mechanics; 2],
    position: impl Fn(Axis) -> Controller,
) -> Setup {
    let ids = NodeIds::default();
    let plant = PlantSim::new(
        [
            AxisModel::paper(Axis::Ascension),
            AxisModel::paper(Axis::Declination),
        ],
        TS,
        10,
        paper::U_LIMIT_HZ,
        meas,
    )
    .and_then(|p| p.with_mechanics(mechanics, 1))
    .expect("plant")
    .shared();
    let axis = |a: Axis, ids| AxisPlan {
        ids,
        run_controller: true,
        velocity: velocity(a),
        position: position(a),
        limits: limits(),
        hz_per_deg_s: 1.0 / AxisModel::paper(a).dc_gain(),
        friction: Default::default(),
    };
    let plan = NodePlan {
        timing: timing(wall_clock),
        counts_per_rev: 101_600.0,
        limit_hz: 350_000,
        max_step_counts: 5_000,
        axes: [
            axis(Axis::Ascension, ids.ascension),
            axis(Axis::Declination, ids.declination),
        ],
        sync: SyncPlan {
            id: ids.sync,
            mode: sync_mode,
            producer: SyncProducerRole::Node,
            max_cycles: None,
        },
        mount_id: ids.mount,
    };
    (plan, plant)
}

/// Every node of `setup` a task on a fresh in-memory hub.
pub fn spawn((plan, plant): Setup) -> RunningSystem {
    RunningSystem::spawn(plan, plant)
}

pub fn stepped() -> SyncMode {
    let ids = NodeIds::default();
    SyncMode::Stepped {
        drivers: vec![ids.ascension.driver, ids.declination.driver],
        encoders: vec![ids.ascension.encoder, ids.declination.encoder],
        liveness: Duration::from_secs(1),
        max_wait: Duration::from_secs(60),
        pace: None,
    }
}

/// The mount coordinator's setup at the observatory of the paper, its clock simulated from
/// `epoch` (SYNC cycle 0), the shipped slew limits.
pub fn mount_setup(epoch: torus_control::astro::Utc) -> torus_nodes::mount::MountSetup {
    torus_nodes::mount::MountSetup {
        area: paper::working_area(),
        frame: torus_control::mount::MountFrame {
            park: paper::PARK_DEG,
        },
        site: paper::site(),
        clock: torus_nodes::mount::MountClock::Simulated { epoch },
        guide_rate_arcsec_s: [torus_nodes::mount::GUIDE_RATE_DEFAULT; 2],
        utc_offset_s: 0.0,
        period_s: TS,
        slew_velocity_deg_s: 4.0,
        slew_acceleration_deg_s2: 2.0,
        starts_parked: true,
        pointing: Default::default(),
    }
}
