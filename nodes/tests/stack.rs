//! The whole stack over the in-memory bus with tokio's paused clock: deterministic, and a
//! minute of motion takes milliseconds. The same node code runs one per process on vcan in
//! `tests/vcan/` of the workspace root.

mod common;

use std::time::Duration;

use common::*;
use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::metrics;
use torus_control::paper;
use torus_control::plant::MeasurementConfig;
use torus_control::scenario::{self, ScenarioSpec};
use torus_nodes::plant::{RunFigures, lock, run_figures};
use torus_nodes::sync::SyncMode;
use torus_nodes::system::RunningSystem;
use torus_protocol::can::{
    AxisMask, AxisState, DriveState, FaultCode, MountCommandKind, SetpointMode,
};
use torus_protocol::nodes::NodeIds;
use torus_protocol::{Message, RawFrame};

const LONG: Duration = Duration::from_secs(600);

async fn enable(tool: &mut torus_nodes::system::Tool<torus_nodes::bus::MemoryBus>) {
    tool.send(Message::MountCommand {
        command: MountCommandKind::Enable,
        axes: AxisMask::BOTH,
    })
    .await;
}

/// Figures of an axis' true response from the plant's history, from `from_cycle` on.
fn response(
    sys: &RunningSystem,
    axis: usize,
    lp: LoopKind,
    from_cycle: u32,
    reference: f64,
) -> RunFigures {
    let p = lock(&sys.plant);
    let h: Vec<_> = p
        .history(axis)
        .iter()
        .filter(|s| s.cycle >= from_cycle)
        .copied()
        .collect();
    run_figures(&h, lp, TS, reference, paper::U_LIMIT_HZ)
}

/// The in-process reference: the control core's scenario with the same measurement model,
/// sampled once per period like the bus run.
fn reference_run(axis: Axis, lp: LoopKind, duration: f64) -> (metrics::StepInfo, f64) {
    let reference = paper::requirement(axis, lp).reference;
    let meas = MeasurementConfig {
        quantise: true,
        ..Default::default()
    };
    let spec = ScenarioSpec::tracking(lp, reference, duration, TS, meas);
    let mut c = pid(axis, lp);
    let tr = scenario::simulate(&spec, &AxisModel::paper(axis), &mut c).expect("simulate");
    let (t, y) = tr.per_period(spec.substeps);
    (
        metrics::step_info(&t, &y, 0.0, reference),
        metrics::max_abs(&tr.u),
    )
}

/// Steps on both axes over the bus reach the in-process metrics. Tolerance: settling time
/// within 2 periods, overshoot within 0.5 percentage points, u_max within 1 kHz (the bus
/// carries whole Hz and the setpoint lands one cycle after the controller's first sample).
async fn step_matches_in_process(lp: LoopKind, duration: f64, sync: SyncMode) {
    let sys = spawn(setup(sync, false));
    let ids = NodeIds::default();
    let mut tool = sys.tool(ids.tool).expect("tool");
    // Let every node come up and be heard.
    tool.wait_syncs(5, LONG).await;
    enable(&mut tool).await;
    tool.wait_syncs(2, LONG).await;
    let mode = if lp == LoopKind::Velocity {
        SetpointMode::Velocity
    } else {
        SetpointMode::Position
    };
    let mut start = [0u32; 2];
    for (i, (axis, node)) in [
        (Axis::Ascension, ids.ascension.controller),
        (Axis::Declination, ids.declination.controller),
    ]
    .into_iter()
    .enumerate()
    {
        let value = paper::requirement(axis, lp).reference as f32;
        tool.send(Message::Setpoint {
            node,
            mode,
            seq: 1,
            value,
        })
        .await;
        start[i] = lock(&sys.plant).cycle(i).unwrap_or(0) + 1;
    }
    let cycles = (duration / TS) as u32 + 5;
    tool.wait_syncs(cycles, LONG).await;
    for (i, axis) in [Axis::Ascension, Axis::Declination].into_iter().enumerate() {
        let reference = paper::requirement(axis, lp).reference;
        let RunFigures {
            info: bus,
            ess,
            u_max_hz: umax,
            ..
        } = response(&sys, i, lp, start[i], reference);
        let (local, local_umax) = reference_run(axis, lp, duration);
        assert!(
            (bus.tss_s - local.tss_s).abs() <= 2.0 * TS + 1e-9,
            "{axis} {lp}: tss bus {} vs in-process {}",
            bus.tss_s,
            local.tss_s
        );
        assert!(
            (bus.overshoot_pct - local.overshoot_pct).abs() <= 0.5,
            "{axis} {lp}: %OS bus {} vs {}",
            bus.overshoot_pct,
            local.overshoot_pct
        );
        assert!(
            (umax - local_umax).abs() <= 1000.0,
            "{axis} {lp}: u_max bus {umax} vs {local_umax}"
        );
        assert!(ess.abs() < 0.02 * reference.abs(), "{axis} {lp}: ess {ess}");
    }
    let rep = sys.shutdown().await;
    for d in rep.drivers.iter().flatten() {
        assert_eq!(d.stale_commands, 0, "{d:?}");
        assert_eq!(d.state, Some(DriveState::Enabled as u8));
    }
}

#[tokio::test(start_paused = true)]
async fn velocity_steps_over_the_bus_match_the_in_process_simulation() {
    step_matches_in_process(LoopKind::Velocity, 2.0, SyncMode::RealTime).await;
}

#[tokio::test(start_paused = true)]
async fn position_steps_over_the_bus_match_the_in_process_simulation() {
    step_matches_in_process(LoopKind::Position, 120.0, SyncMode::RealTime).await;
}

#[tokio::test(start_paused = true)]
async fn stepped_sync_gives_the_same_trajectory_as_real_time() {
    step_matches_in_process(LoopKind::Velocity, 2.0, stepped()).await;
}

async fn running_velocity_system(
    wall_clock: bool,
) -> (
    RunningSystem,
    torus_nodes::system::Tool<torus_nodes::bus::MemoryBus>,
) {
    let sys = spawn(setup(SyncMode::RealTime, wall_clock));
    let ids = NodeIds::default();
    let mut tool = sys.tool(ids.tool).expect("tool");
    tool.wait_syncs(5, LONG).await;
    enable(&mut tool).await;
    tool.wait_syncs(2, LONG).await;
    for node in [ids.ascension.controller, ids.declination.controller] {
        tool.send(Message::Setpoint {
            node,
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 5.0,
        })
        .await;
    }
    tool.wait_syncs(50, LONG).await;
    (sys, tool)
}

/// Killing the controller: the driver zeroes its output and latches a fault within 3 periods,
/// and stays there when commands come back.
#[tokio::test(start_paused = true)]
async fn dead_controller_makes_the_driver_stop_within_three_periods() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    assert!(
        lock(&sys.plant).truth(0).expect("axis").2.abs() > 1000.0,
        "moving before the kill"
    );
    sys.axes[0].controller.abort();
    let syncs = tool
        .syncs_until(10, LONG, |m| matches!(m, Message::Fault { node, code: FaultCode::CommandTimeout, .. } if *node == ids.ascension.driver))
        .await
        .expect("driver faulted");
    assert!(
        syncs <= 4,
        "fault after {syncs} SYNCs (3 missed periods + the detecting one)"
    );
    assert_eq!(
        lock(&sys.plant).truth(0).expect("axis").2,
        0.0,
        "drive output zeroed"
    );
    // A command for the current cycle does not revive a latched drive.
    let st = tool
        .wait_for(
            LONG,
            |m| matches!(m, Message::DriveStatus { node, .. } if *node == ids.ascension.driver),
        )
        .await;
    assert!(
        matches!(
            st,
            Some(Message::DriveStatus {
                state: DriveState::Fault,
                ..
            })
        ),
        "{st:?}"
    );
    let rep = sys.shutdown().await;
    assert_eq!(
        rep.drivers[0].expect("report").fault,
        Some(FaultCode::CommandTimeout as u8)
    );
    assert_eq!(
        rep.drivers[1].expect("report").state,
        Some(DriveState::Enabled as u8),
        "the other axis is unaffected"
    );
}

/// Heartbeats, status polls and stale commands do not feed the watchdog.
#[tokio::test(start_paused = true)]
async fn only_valid_drive_commands_feed_the_watchdog() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    sys.axes[0].controller.abort();
    // A chatty monitor keeps talking to the driver, with everything but a valid command.
    let mut faulted = false;
    for _ in 0..10 {
        tool.send(Message::Heartbeat {
            node: ids.ascension.controller,
            role: torus_protocol::can::NodeRole::AxisController,
            state: torus_protocol::can::NodeState::Operational,
            errors: 0,
            counter: 1,
        })
        .await;
        tool.send(Message::DriveCommand {
            node: ids.ascension.driver,
            hz: 1000,
            seq: 0,
        })
        .await; // stale seq
        if tool
            .syncs_until(
                1,
                LONG,
                |m| matches!(m, Message::Fault { node, .. } if *node == ids.ascension.driver),
            )
            .await
            .is_some()
        {
            faulted = true;
            break;
        }
    }
    assert!(faulted, "driver must fault despite the traffic");
    let rep = sys.shutdown().await;
    assert!(rep.drivers[0].expect("report").stale_commands >= 1);
}

/// A silent encoder faults the axis, which then commands zero.
#[tokio::test(start_paused = true)]
async fn silent_encoder_faults_the_axis() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    sys.axes[1].encoder.abort();
    let syncs = tool
        .syncs_until(10, LONG, |m| matches!(m, Message::Fault { node, code: FaultCode::EncoderTimeout, .. } if *node == ids.declination.controller))
        .await
        .expect("axis faulted");
    assert!(syncs <= 4, "after {syncs} SYNCs");
    let zero = tool
        .wait_for(
            LONG,
            |m| matches!(m, Message::DriveCommand { node, .. } if *node == ids.declination.driver),
        )
        .await;
    assert!(
        matches!(zero, Some(Message::DriveCommand { hz: 0, .. })),
        "{zero:?}"
    );
    // Setpoints are refused until cleared.
    tool.send(Message::Setpoint {
        node: ids.declination.controller,
        mode: SetpointMode::Velocity,
        seq: 2,
        value: 3.0,
    })
    .await;
    tool.wait_syncs(5, LONG).await;
    let rep = sys.shutdown().await;
    let c = rep.controllers[1].expect("report");
    assert_eq!(c.fault, Some(FaultCode::EncoderTimeout as u8));
    assert!(c.rejected_setpoints >= 1);
}

/// E-stop stops both axes until an explicit clear and a fresh enable.
#[tokio::test(start_paused = true)]
async fn estop_stops_both_axes_until_cleared() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    tool.send(Message::EStop { source: ids.tool }).await;
    tool.wait_syncs(3, LONG).await;
    for axis in 0..2 {
        assert_eq!(
            lock(&sys.plant).truth(axis).expect("axis").2,
            0.0,
            "axis {axis} drive zeroed"
        );
    }
    // Still stopped 100 cycles later, whatever is asked.
    for node in [ids.ascension.controller, ids.declination.controller] {
        tool.send(Message::Setpoint {
            node,
            mode: SetpointMode::Velocity,
            seq: 3,
            value: 5.0,
        })
        .await;
    }
    tool.send(Message::MountCommand {
        command: MountCommandKind::Enable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(100, LONG).await;
    for axis in 0..2 {
        let (_, v, u) = lock(&sys.plant).truth(axis).expect("axis");
        assert_eq!(u, 0.0);
        assert!(v.abs() < 0.01, "axis {axis} at rest: {v}");
    }
    // Clear, enable, setpoint: it moves again.
    tool.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(1, LONG).await;
    enable(&mut tool).await;
    tool.wait_syncs(1, LONG).await;
    for node in [ids.ascension.controller, ids.declination.controller] {
        tool.send(Message::Setpoint {
            node,
            mode: SetpointMode::Velocity,
            seq: 4,
            value: 5.0,
        })
        .await;
    }
    tool.wait_syncs(100, LONG).await;
    for axis in 0..2 {
        let (_, v, _) = lock(&sys.plant).truth(axis).expect("axis");
        assert!((v - 5.0).abs() < 0.2, "axis {axis} back at 5 deg/s: {v}");
    }
    let st = tool
        .wait_for(
            LONG,
            |m| matches!(m, Message::AxisStatus { node, .. } if *node == ids.ascension.controller),
        )
        .await;
    assert!(
        matches!(
            st,
            Some(Message::AxisStatus {
                state: AxisState::Running,
                ..
            })
        ),
        "{st:?}"
    );
    sys.shutdown().await;
}

/// Malformed and unknown frames are dropped and counted; nothing stops.
#[tokio::test(start_paused = true)]
async fn malformed_and_unknown_frames_are_dropped_and_counted() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    let garbage = [
        RawFrame::new(0x046, &[1, 2]).expect("frame"), // short DriveCommand to driver 2
        RawFrame::new(0x7FF, &[0xFF; 8]).expect("frame"), // unknown id
        RawFrame::new(0x068, &[1, 0, 0, 0, 0, 0, 0xC0, 0x7F]).expect("frame"), // Setpoint with NaN
        RawFrame::new(0x002, &[7, 3]).expect("frame"), // undefined mount command
    ];
    for _ in 0..25 {
        for g in garbage {
            tool.send_raw(g).await.expect("send");
        }
    }
    tool.wait_syncs(20, LONG).await;
    let (_, v, _) = lock(&sys.plant).truth(0).expect("axis");
    assert!((v - 5.0).abs() < 0.2, "still tracking: {v}");
    let rep = sys.shutdown().await;
    let d = rep.drivers[0].expect("report");
    assert!(d.bus.malformed >= 75, "driver counted {}", d.bus.malformed);
    assert_eq!(d.state, Some(DriveState::Enabled as u8));
    let c = rep.controllers[0].expect("report");
    assert!(
        c.bus.malformed >= 75,
        "controller counted {}",
        c.bus.malformed
    );
    assert_eq!(c.state, Some(AxisState::Running as u8));
    let _ = ids;
}

/// Commands for past cycles (queued while the bus was down, then flushed) are never applied.
#[tokio::test(start_paused = true)]
async fn commands_from_past_cycles_are_not_applied() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    // Capture a burst of this axis' real commands, then replay them late, as a queue flush.
    let mut captured = Vec::new();
    while captured.len() < 20 {
        if let Some(m) = tool.wait_for(LONG, |m| matches!(m, Message::DriveCommand { node, .. } if *node == ids.ascension.driver)).await {
            captured.push(m);
        }
    }
    tool.wait_syncs(5, LONG).await;
    let mut bogus = Vec::new();
    for m in &captured {
        if let Message::DriveCommand { node, seq, .. } = *m {
            bogus.push(Message::DriveCommand {
                node,
                hz: 350_000,
                seq,
            });
        }
    }
    for m in bogus {
        tool.send(m).await;
    }
    tool.wait_syncs(3, LONG).await;
    let rep = sys.shutdown().await;
    let d = rep.drivers[0].expect("report");
    assert!(d.stale_commands >= 20, "{d:?}");
    assert!(d.last_applied_hz < 350_000, "{d:?}");
}

/// The wall-clock watchdog also stops the drive if SYNC itself dies (no cycles to count).
#[tokio::test(start_paused = true)]
async fn drive_stops_when_sync_dies() {
    let (sys, mut tool) = running_velocity_system(true).await;
    let ids = NodeIds::default();
    sys.sync.abort();
    let f = tool.wait_for(Duration::from_secs(1), |m| matches!(m, Message::Fault { node, code: FaultCode::CommandTimeout, .. } if *node == ids.ascension.driver)).await;
    assert!(f.is_some(), "driver faulted on wall-clock silence");
    assert_eq!(lock(&sys.plant).truth(0).expect("axis").2, 0.0);
    sys.shutdown().await;
}

/// Setpoints outside the configured limits are refused; the axis keeps its last one.
#[tokio::test(start_paused = true)]
async fn out_of_limit_setpoints_are_refused() {
    let (sys, mut tool) = running_velocity_system(false).await;
    let ids = NodeIds::default();
    tool.send(Message::Setpoint {
        node: ids.ascension.controller,
        mode: SetpointMode::Velocity,
        seq: 9,
        value: 25.0,
    })
    .await;
    tool.send(Message::Setpoint {
        node: ids.ascension.controller,
        mode: SetpointMode::Position,
        seq: 9,
        value: 400.0,
    })
    .await;
    tool.wait_syncs(50, LONG).await;
    let (_, v, _) = lock(&sys.plant).truth(0).expect("axis");
    assert!((v - 5.0).abs() < 0.2, "kept 5 deg/s: {v}");
    let rep = sys.shutdown().await;
    assert_eq!(rep.controllers[0].expect("report").rejected_setpoints, 2);
}

/// Telemetry velocities of the ascension controller at a steady 10 deg/s, and how far they
/// stray from the plant's true velocity over the same cycles.
async fn steady_velocity_error(edge_timing: bool) -> f64 {
    let s = setup_measured(
        stepped(),
        false,
        MeasurementConfig {
            quantise: true,
            edge_timing,
            ..Default::default()
        },
    );
    let sys = spawn(s);
    let ids = NodeIds::default();
    let mut tool = sys.tool(ids.tool).expect("tool");
    tool.wait_syncs(5, LONG).await;
    enable(&mut tool).await;
    tool.wait_syncs(2, LONG).await;
    tool.send(Message::Setpoint {
        node: ids.ascension.controller,
        mode: SetpointMode::Velocity,
        seq: 1,
        value: 10.0,
    })
    .await;
    tool.wait_syncs(150, LONG).await; // 1.5 s: long settled
    let mut measured = Vec::new();
    while measured.len() < 100 {
        let m = tool
            .wait_for(LONG, |m| {
                matches!(m, Message::AxisTelemetry { node, .. } if *node == ids.ascension.controller)
            })
            .await;
        if let Some(Message::AxisTelemetry { velocity_deg_s, .. }) = m {
            measured.push(f64::from(velocity_deg_s));
        }
    }
    let truth: Vec<f64> = {
        let p = lock(&sys.plant);
        let h = p.history(0);
        h[h.len() - 100..]
            .iter()
            .map(|s| s.velocity_deg_s)
            .collect()
    };
    let _ = sys.shutdown().await;
    let (lo, hi) = truth
        .iter()
        .fold((f64::MAX, f64::MIN), |(l, h), v| (l.min(*v), h.max(*v)));
    measured
        .iter()
        .map(|v| (v - hi).max(lo - v).max(0.0))
        .fold(0.0, f64::max)
}

/// The encoder node times its count edges and the controller measures an M/T velocity:
/// within 0.01 deg/s (0.1 %) of the true velocity at 10 deg/s, where a count difference is off
/// by up to a count per period (0.35 deg/s).
#[tokio::test(start_paused = true)]
async fn edge_timed_velocity_is_accurate_where_count_differences_are_not() {
    let timed = steady_velocity_error(true).await;
    let counts = steady_velocity_error(false).await;
    assert!(
        timed < 0.01,
        "M/T velocity strays {timed} deg/s from the truth"
    );
    assert!(counts > 0.1, "count differences stray {counts} deg/s");
}
