use super::*;
use crate::runtime::Effect;
use torus_control::pid::{AntiWindup, DerivativeOn, Pid, PidGains, PidOptions};
use torus_protocol::can::AxisMask;

fn pid(kp: f64) -> Controller {
    let gains = PidGains {
        kp,
        ki: 0.0,
        kd: 0.0,
        tf: 0.0,
    };
    let options = PidOptions {
        derivative_on: DerivativeOn::Error,
        anti_windup: AntiWindup::None,
        u_limit: 350_000.0,
        setpoint_weight: 1.0,
    };
    Controller::Pid(Pid::new(gains, options, 0.01).expect("valid gains"))
}

fn core() -> AxisController {
    AxisController::new(AxisControllerNode {
        id: 3,
        axis: 0,
        encoder: 1,
        driver: 2,
        mount: 10,
        timing: Timing::for_tests(true),
        counts_per_rev: 101_600.0,
        limits: AxisLimits {
            max_velocity_deg_s: 10.0,
            min_position_deg: -180.0,
            max_position_deg: 180.0,
        },
        velocity: pid(10_000.0),
        position: pid(1_000.0),
        hz_per_deg_s: 16_000.0,
        friction: Default::default(),
    })
}

fn on(c: &mut AxisController, t: f64, m: Message) -> Vec<Message> {
    let mut out = Effects::default();
    c.on_message(NodeTime::at(t), m, &mut out);
    out.messages()
}

fn cycle(c: &mut AxisController, k: u32, counts: i32) -> Vec<Message> {
    let mut sent = on(c, 0.0, Message::Sync { cycle: k });
    let status = Message::DriveStatus {
        node: 2,
        state: DriveState::Enabled,
        faults: 0,
        seq: k as u16,
        applied_hz: 0,
    };
    sent.extend(on(c, 0.0, status));
    let sample = Message::EncoderSample {
        node: 1,
        counts,
        seq: k as u16,
        edge_age_us: torus_protocol::can::EDGE_AGE_UNKNOWN,
    };
    sent.extend(on(c, 0.0, sample));
    sent
}

fn drive_hz(sent: &[Message]) -> Option<i32> {
    sent.iter().find_map(|m| match m {
        Message::DriveCommand { hz, .. } => Some(*hz),
        _ => None,
    })
}

fn setpoint(mode: SetpointMode, value: f32) -> Message {
    Message::Setpoint {
        node: 3,
        mode,
        seq: 1,
        value,
    }
}

#[test]
fn idle_commands_zero_then_a_setpoint_drives_the_loop() {
    let mut c = core();
    assert_eq!(drive_hz(&cycle(&mut c, 1, 0)), Some(0));
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    assert_eq!(c.state, AxisState::Running);
    let hz = drive_hz(&cycle(&mut c, 2, 0)).expect("a drive command every sample");
    assert!(hz > 0, "5 °/s asked from rest: {hz}");
    let sent = cycle(&mut c, 3, 0);
    assert!(
        sent.iter()
            .any(|m| matches!(m, Message::AxisTelemetry { node: 3, .. })),
        "telemetry every cycle with telemetry_every = 1"
    );
}

fn beat(c: &mut AxisController, t: f64) -> Vec<Effect> {
    let mut out = Effects::default();
    c.on_heartbeat(NodeTime::at(t), &mut out);
    out.take()
}

fn heartbeat_state(effects: &[Effect]) -> Option<NodeState> {
    effects.iter().find_map(|e| match e {
        Effect::Heartbeat { state, .. } => Some(*state),
        _ => None,
    })
}

#[test]
fn waits_pre_operational_for_its_peers_then_names_the_one_that_never_answered() {
    let mut c = core();
    let limit = c.node.timing.startup_limit_ms as f64 / 1e3;
    assert_eq!(
        heartbeat_state(&beat(&mut c, 0.0)),
        Some(NodeState::PreOperational)
    );
    // SYNC and the encoder come up, in that order, seconds apart; the driver never does.
    on(&mut c, 5.0, Message::Sync { cycle: 1 });
    let sample = Message::EncoderSample {
        node: 1,
        counts: 0,
        seq: 1,
        edge_age_us: torus_protocol::can::EDGE_AGE_UNKNOWN,
    };
    on(&mut c, 9.0, sample);
    let waiting = beat(&mut c, limit - 0.1);
    assert_eq!(heartbeat_state(&waiting), Some(NodeState::PreOperational));
    assert!(!c.faulted(), "waiting is not a fault");
    let mut out = Effects::default();
    c.on_heartbeat(NodeTime::at(limit + 0.1), &mut out);
    let sent = out.messages();
    assert!(
        sent.iter().any(|m| matches!(
            m,
            Message::Fault {
                code: FaultCode::DriverLost,
                detail: NEVER_HEARD,
                ..
            }
        )),
        "{sent:?}"
    );
    // Cleared, it waits again (a new start-up), and once everyone is heard it operates.
    on(
        &mut c,
        61.0,
        Message::MountCommand {
            command: MountCommandKind::ClearFaults,
            axes: AxisMask::BOTH,
        },
    );
    assert!(!c.faulted());
    cycle(&mut c, 2, 0);
    assert_eq!(
        heartbeat_state(&beat(&mut c, 62.0)),
        Some(NodeState::Operational)
    );
}

#[test]
fn setpoints_outside_the_limits_are_refused() {
    let mut c = core();
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 50.0));
    on(&mut c, 0.0, setpoint(SetpointMode::Position, 200.0));
    assert_eq!(c.state, AxisState::Idle);
    assert_eq!(c.r.rejected_setpoints, 2);
}

fn mount_status(state: TelescopeState) -> Message {
    Message::TelescopeStatus {
        state,
        pier_side: torus_protocol::can::PierSideCode::Unknown,
        track: torus_protocol::can::TrackMode::Sidereal,
        refusal: torus_protocol::can::RefusalCode::None,
        time_to_target_s: 0.0,
        following_error_arcsec: 0.0,
    }
}

#[test]
fn a_parked_mount_has_the_axes_direct_setpoints_are_refused() {
    let mut c = core();
    on(&mut c, 0.0, mount_status(TelescopeState::Parked));
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    on(&mut c, 0.0, setpoint(SetpointMode::Position, 10.0));
    assert_eq!((c.state, c.r.rejected_setpoints), (AxisState::Idle, 2));
    assert_eq!(drive_hz(&cycle(&mut c, 1, 0)), Some(0), "nothing moves");
    // Stop is always taken.
    on(&mut c, 0.0, setpoint(SetpointMode::Stop, 0.0));
    assert_eq!(c.r.rejected_setpoints, 2);
    // Unparked (any other state): setpoints are taken again.
    on(&mut c, 0.0, mount_status(TelescopeState::Stopped));
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    assert_eq!(c.state, AxisState::Running);
}

#[test]
fn a_silent_encoder_faults_the_axis_until_cleared() {
    let mut c = core();
    cycle(&mut c, 1, 0);
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 1.0));
    let mut sent = vec![];
    for k in 2..=6 {
        sent.extend(on(&mut c, 0.0, Message::Sync { cycle: k }));
    }
    assert!(
        sent.iter().any(|m| matches!(
            m,
            Message::Fault {
                code: FaultCode::EncoderTimeout,
                ..
            }
        )),
        "{sent:?}"
    );
    assert_eq!(c.state, AxisState::Fault);
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 1.0));
    assert_eq!(c.state, AxisState::Fault, "refused while faulted");
    let clear = Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::ASCENSION,
    };
    on(&mut c, 0.0, clear);
    assert_eq!((c.state, c.fault), (AxisState::Idle, None));
}

fn clear() -> Message {
    Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::ASCENSION,
    }
}

fn sample(counts: i32, seq: u16) -> Message {
    Message::EncoderSample {
        node: 1,
        counts,
        seq,
        edge_age_us: torus_protocol::can::EDGE_AGE_UNKNOWN,
    }
}

fn faults(sent: &[Message]) -> Vec<(FaultCode, u32)> {
    sent.iter()
        .filter_map(|m| match m {
            Message::Fault { code, detail, .. } => Some((*code, *detail)),
            _ => None,
        })
        .collect()
}

#[test]
fn a_second_different_sample_for_a_cycle_faults_impostor_and_is_not_used() {
    let mut c = core();
    cycle(&mut c, 1, 0);
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    let driving = cycle(&mut c, 2, 10);
    assert!(drive_hz(&driving).is_some_and(|hz| hz != 0));
    // The same sample again (a retransmission) is only counted.
    assert!(on(&mut c, 0.0, sample(10, 2)).is_empty());
    assert_eq!(c.r.stale_samples, 1);
    // Another encoder answering the same SYNC with its own counts.
    let sent = on(&mut c, 0.0, sample(5_000, 2));
    assert_eq!(faults(&sent), [(FaultCode::Impostor, 1)]);
    assert_eq!(
        drive_hz(&sent),
        Some(0),
        "the cycle already commanded is zeroed"
    );
    assert_eq!((c.state, c.r.conflicting_samples), (AxisState::Fault, 1));
    // Further conflicts are counted, not re-reported; the drive is held at zero.
    let next = cycle(&mut c, 3, 11);
    assert_eq!(drive_hz(&next), Some(0));
    assert!(faults(&on(&mut c, 0.0, sample(-7, 3))).is_empty());
    assert_eq!(c.r.conflicting_samples, 2);
    // Once the impostor is gone, clear and a setpoint drive the axis again.
    on(&mut c, 0.0, clear());
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    assert!(drive_hz(&cycle(&mut c, 4, 12)).is_some_and(|hz| hz != 0));
    assert_eq!(c.fault, None);
}

#[test]
fn a_babbling_peer_faults_at_once_and_a_flood_elsewhere_names_a_timeout() {
    let mut c = core();
    cycle(&mut c, 1, 0);
    // Some other id floods: nothing to do while this axis' traffic gets through.
    let mut out = Effects::default();
    c.on_bus_flood(NodeTime::at(0.01), 0x7F0, &mut out);
    assert!(out.messages().is_empty());
    assert_eq!(c.fault, None);
    // ... until it starves the encoder: the timeout is reported as the flood.
    let mut sent = vec![];
    for k in 2..=5 {
        sent.extend(on(&mut c, 0.0, Message::Sync { cycle: k }));
    }
    assert_eq!(faults(&sent), [(FaultCode::BusFlood, 0x7F0)]);
    // After a clear, an old flood explains nothing.
    on(&mut c, 0.0, clear());
    let mut sent = vec![];
    for k in 6..=9 {
        sent.extend(on(&mut c, 0.0, Message::Sync { cycle: k }));
    }
    assert_eq!(faults(&sent), [(FaultCode::EncoderTimeout, 3)]);
    // The encoder itself babbling (its node id in the frame id) faults at once.
    let mut c = core();
    cycle(&mut c, 1, 0);
    let mut out = Effects::default();
    let encoder_sample =
        torus_protocol::can::frame_id(1, torus_protocol::can::Command::EncoderSample);
    c.on_bus_flood(NodeTime::at(0.01), encoder_sample, &mut out);
    assert_eq!(
        faults(&out.messages()),
        [(FaultCode::BusFlood, u32::from(encoder_sample))]
    );
}

#[test]
fn silent_heartbeats_fault_in_real_time() {
    let mut c = core();
    on(
        &mut c,
        0.0,
        Message::Heartbeat {
            node: 1,
            role: NodeRole::Encoder,
            state: NodeState::Operational,
            errors: 0,
            counter: 1,
        },
    );
    let mut out = Effects::default();
    c.on_heartbeat(NodeTime::at(0.4), &mut out);
    assert!(c.fault.is_none(), "400 ms is inside the 500 ms window");
    c.on_heartbeat(NodeTime::at(0.6), &mut out);
    assert_eq!(c.fault, Some(FaultCode::EncoderTimeout));
}

#[test]
fn e_stop_latches() {
    let mut c = core();
    let sent = on(&mut c, 0.0, Message::EStop { source: 9 });
    assert!(matches!(
        sent[0],
        Message::Fault {
            code: FaultCode::EStop,
            detail: 9,
            ..
        }
    ));
    assert_eq!(c.state, AxisState::EStopped);
    assert!(on(&mut c, 0.0, Message::EStop { source: 9 }).is_empty());
}

fn ramp(position_deg: f32, rate_deg_s: f32) -> Message {
    Message::PositionRamp {
        node: 3,
        position_deg,
        rate_deg_s,
    }
}

/// The position loop is P-only (1 000 Hz/deg) and the axis stands at 0: each command is
/// 1 000 × the reference plus the fed-forward 16 000 Hz per deg/s.
#[test]
fn a_ramp_is_followed_between_frames_with_its_rate_fed_forward_then_stops_after_a_second() {
    let mut c = core();
    on(&mut c, 0.0, ramp(1.0, 2.0));
    assert_eq!(c.state, AxisState::Running);
    assert_eq!(c.mode, SetpointMode::Position);
    // The frame's own sample, then one period on at 2 °/s: 1.02°.
    assert_eq!(drive_hz(&cycle(&mut c, 1, 0)), Some(1_000 + 32_000));
    assert_eq!(drive_hz(&cycle(&mut c, 2, 0)), Some(1_020 + 32_000));
    // A new frame restarts the ramp from its own position.
    on(&mut c, 0.0, ramp(-1.0, -0.5));
    assert_eq!(drive_hz(&cycle(&mut c, 3, 0)), Some(-1_000 - 8_000));
    // No frame for more than a second (a silent mount): the reference stops 1 s on, at
    // −1.5°, and nothing more is fed forward.
    for k in 4..=102 {
        cycle(&mut c, k, 0);
    }
    assert_eq!(drive_hz(&cycle(&mut c, 103, 0)), Some(-1_500 - 8_000));
    assert_eq!(drive_hz(&cycle(&mut c, 104, 0)), Some(-1_500));
    // A plain position setpoint holds still: no ramp any more.
    on(&mut c, 0.0, setpoint(SetpointMode::Position, 0.5));
    assert_eq!(drive_hz(&cycle(&mut c, 105, 0)), Some(500));
    assert_eq!(drive_hz(&cycle(&mut c, 106, 0)), Some(500));
}

#[test]
fn a_ramp_is_checked_against_the_limits_and_never_leaves_them() {
    let mut c = core();
    on(&mut c, 0.0, ramp(0.0, 11.0));
    on(&mut c, 0.0, ramp(181.0, 0.0));
    assert_eq!(c.r.rejected_setpoints, 2, "over 10 °/s, outside ±180°");
    assert_eq!(c.state, AxisState::Idle);
    // At 179.99° going up at 5 °/s: the reference stops at the limit, nothing fed forward.
    on(&mut c, 0.0, ramp(179.99, 5.0));
    cycle(&mut c, 1, 0);
    let hz = drive_hz(&cycle(&mut c, 2, 0)).expect("a command");
    assert_eq!(hz, 180_000, "1 000 × 180°, no feed-forward at the limit");
}

/// The dither rides on the position loop's command while it holds, and never on the
/// velocity loop's.
#[test]
fn position_hold_carries_the_dither_and_velocity_does_not() {
    let mut c = core();
    c.node.friction = FrictionCompensation {
        dither_hz: 20_000.0,
        dither_period_cycles: 4,
        dither_below_deg_s: 0.05,
        ..FrictionCompensation::default()
    };
    cycle(&mut c, 1, 0);
    on(&mut c, 0.0, setpoint(SetpointMode::Position, 0.0));
    // At the setpoint the PID asks nothing: what the drive gets is the dither alone, a
    // square wave of two cycles up, two down.
    let hz: Vec<i32> = (2..10)
        .map(|k| drive_hz(&cycle(&mut c, k, 0)).expect("a drive command"))
        .collect();
    assert!(hz.iter().all(|h| h.abs() == 20_000), "{hz:?}");
    assert_eq!(hz.iter().sum::<i32>(), 0, "zero mean: {hz:?}");
    assert!(
        hz.windows(2).any(|w| w[0] == w[1]),
        "a 4-cycle period: {hz:?}"
    );
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 0.0));
    // The velocity loop takes over from the mean command (the dither's is zero): no dither.
    for k in 10..14 {
        let hz = drive_hz(&cycle(&mut c, k, 0)).expect("a drive command");
        assert!(hz.abs() < 100, "{hz}");
    }
}

/// A ramp that reverses gets the backlash take-up on top of the position loop's command
/// for as long as crossing the play at the take-up rate takes; one that goes on its way, none.
#[test]
fn a_reversing_ramp_gets_the_backlash_take_up_and_a_steady_one_none() {
    let mut c = core();
    c.node.friction = FrictionCompensation {
        backlash_arcsec: 36.0,      // 0.01°
        backlash_rate_deg_s: 0.005, // 2 s, 200 periods
        backlash_kick_hz: 5_000.0,
        ..FrictionCompensation::default()
    };
    // P-only 1 000 Hz/deg at the reference, 16 000 Hz per deg/s fed forward: at 0° going up
    // at 0.001 °/s, 16 Hz (and the reference's 1 Hz a period on).
    on(&mut c, 0.0, ramp(0.0, 0.001));
    assert_eq!(drive_hz(&cycle(&mut c, 1, 0)), Some(16));
    on(&mut c, 0.0, ramp(0.0, 0.001));
    assert_eq!(drive_hz(&cycle(&mut c, 2, 0)), Some(16));
    // Reversed: −16 Hz, and the take-up −(5 000 + 0.005 × 16 000) = −5 080 Hz for 200 periods.
    let take_up: Vec<i32> = (3..206)
        .map(|k| {
            on(&mut c, 0.0, ramp(0.0, -0.001));
            drive_hz(&cycle(&mut c, k, 0)).expect("a drive command")
        })
        .collect();
    assert!(
        take_up[..200].iter().all(|h| *h == -16 - 5_080),
        "{:?}",
        &take_up[..3]
    );
    assert!(
        take_up[200..].iter().all(|h| *h == -16),
        "{:?}",
        &take_up[198..]
    );
}

/// A drive SYNC has stepped past runs cycles behind: its Fault statuses from before it read a
/// clear of faults reach the controller after the clear, maybe after a new setpoint. They are
/// not a new fault (counted, not latched); a Fault status of a later cycle still is.
#[test]
fn a_drive_s_fault_status_from_before_the_clear_is_not_a_new_fault() {
    let mut c = core();
    cycle(&mut c, 1, 0);
    on(&mut c, 0.0, Message::EStop { source: 9 });
    assert!(c.faulted());
    cycle(&mut c, 2, 0);
    on(
        &mut c,
        0.0,
        Message::MountCommand {
            command: MountCommandKind::ClearFaults,
            axes: AxisMask::BOTH,
        },
    );
    assert!(!c.faulted());
    on(&mut c, 0.0, Message::Sync { cycle: 3 });
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    assert_eq!(c.state, AxisState::Running);
    let fault_of = |seq: u16| Message::DriveStatus {
        node: 2,
        state: DriveState::Fault,
        faults: FaultCode::EStop.bit() as u8,
        seq,
        applied_hz: 0,
    };
    // The drive's statuses of cycles 1 and 2, late: the drive had not yet read the clear.
    for seq in [1, 2] {
        let sent = on(&mut c, 0.0, fault_of(seq));
        assert!(sent.is_empty() && !c.faulted(), "seq {seq}: {sent:?}");
    }
    assert_eq!(c.r.stale_drive_faults, 2);
    // A fault of a cycle after the clear is the drive's own, new: latched and reported.
    let sent = on(&mut c, 0.0, fault_of(3));
    assert!(c.faulted(), "{sent:?}");
    assert!(sent.iter().any(|m| matches!(
        m,
        Message::Fault {
            code: FaultCode::DriverLost,
            ..
        }
    )));
}

/// An impostor slower than the real encoder: its sample for a cycle arrives after the next
/// SYNC. Still two different answers to one SYNC: the axis faults Impostor.
#[test]
fn a_late_different_sample_for_the_last_cycle_still_faults_impostor() {
    let mut c = core();
    cycle(&mut c, 1, 0);
    on(&mut c, 0.0, setpoint(SetpointMode::Velocity, 5.0));
    cycle(&mut c, 2, 10);
    on(&mut c, 0.0, Message::Sync { cycle: 3 });
    let sent = on(&mut c, 0.0, sample(123_456, 2));
    assert_eq!(faults(&sent), [(FaultCode::Impostor, 1)]);
    assert_eq!(c.r.conflicting_samples, 1);
    // An older cycle's sample is only stale: nothing to compare it with.
    let mut d = core();
    cycle(&mut d, 1, 0);
    cycle(&mut d, 2, 10);
    on(&mut d, 0.0, Message::Sync { cycle: 3 });
    assert!(faults(&on(&mut d, 0.0, sample(99, 1))).is_empty());
    assert_eq!(d.r.stale_samples, 1);
}
