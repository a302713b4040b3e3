//! Faults over the bus: a killed process, a silent or impostor encoder, e-stop, garbage and
//! babbling frames, stale frames after a link outage.

use super::*;

/// SIGKILL of the controller process: its driver zeroes and latches within 3 periods.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn killing_the_controller_process_stops_its_drive() {
    let (mut stack, mut tool) = moving_stack(47_813).await;
    stack.kill9("ascension-controller");
    let syncs = syncs_after_last(&mut tool, |m| matches!(m, Message::DriveCommand { node, .. } if *node == driver_of(0)), |m| {
        matches!(m, Message::Fault { node, code: FaultCode::CommandTimeout, .. } if *node == driver_of(0))
    })
    .await;
    assert!(
        syncs <= 4,
        "fault {syncs} SYNCs after the last command: 3 missed periods, detected on the next"
    );
    let st = tool
        .wait_for(
            HANG_GUARD,
            |m| matches!(m, Message::DriveStatus { node, .. } if *node == driver_of(0)),
        )
        .await;
    assert!(
        matches!(
            st,
            Some(Message::DriveStatus {
                state: DriveState::Fault,
                applied_hz: 0,
                ..
            })
        ),
        "{st:?}"
    );
    let d = stack.stop("ascension-driver");
    assert_eq!(d["fault"], FaultCode::CommandTimeout as u8);
    assert_eq!(d["last_applied_hz"], 0);
}

/// SIGKILL of an encoder process: the axis faults and commands zero.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn a_silent_encoder_faults_the_axis() {
    let (mut stack, mut tool) = moving_stack(47_814).await;
    stack.kill9("declination-encoder");
    let encoder = NodeIds::default().declination.encoder;
    let syncs = syncs_after_last(&mut tool, |m| matches!(m, Message::EncoderSample { node, .. } if *node == encoder), |m| {
        matches!(m, Message::Fault { node, code: FaultCode::EncoderTimeout, .. } if *node == controller_of(1))
    })
    .await;
    // The controller faults on the 4th SYNC after the last sample (3 missed periods). The
    // driver, uncommanded since then, faults on the same SYNC, and its Fault status releases
    // the next SYNC, which can reach the bus before the controller's Fault frame: an observer
    // may count one more. (The in-memory stack test pins the count exactly.)
    assert!(
        syncs <= 5,
        "fault {syncs} SYNCs after the last sample: 3 missed periods, detected on the next"
    );
    next_command_is_zero(&mut tool, 1).await;
}

/// E-stop stops both axes and keeps them stopped until cleared and re-enabled.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn estop_stops_both_axes_until_cleared() {
    let (mut stack, mut tool) = moving_stack(47_815).await;
    tool.send(Message::EStop {
        source: NodeIds::default().tool,
    })
    .await;
    for axis in 0..2 {
        let st = tool.wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Fault, .. } if *node == driver_of(axis))).await;
        assert!(st.is_some(), "axis {axis} drive latched");
    }
    // Asking again changes nothing.
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    let mut moving = false;
    let mut n = 0;
    tool.wait_for(HANG_GUARD, |m| {
        if let Message::DriveStatus { applied_hz, .. } = m {
            moving |= *applied_hz != 0;
            n += 1;
        }
        n >= 40
    })
    .await;
    assert!(!moving, "no drive may move while e-stopped");
    tool.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, HANG_GUARD).await.expect("SYNC");
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    for axis in 0..2 {
        let st = tool
            .wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, applied_hz, .. } if *node == driver_of(axis) && *applied_hz != 0))
            .await;
        assert!(st.is_some(), "axis {axis} moves again after clear + enable");
    }
    let _ = stack.stop("ascension-driver");
}

/// Garbage on the bus — wrong lengths, unknown ids, NaN, extended and remote frames — is
/// dropped and counted by the nodes, which keep running.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn malformed_and_unknown_frames_are_dropped_and_counted() {
    let (mut stack, mut tool) = moving_stack(47_816).await;
    let garbage = [
        RawFrame::new(0x046, &[1, 2]).expect("frame"),
        RawFrame::new(0x7FF, &[0xFF; 8]).expect("frame"),
        RawFrame::new(0x068, &[1, 0, 0, 0, 0, 0, 0xC0, 0x7F]).expect("frame"),
        RawFrame::new(0x002, &[7, 3]).expect("frame"),
    ];
    for _ in 0..25 {
        for g in garbage {
            tool.send_raw(g).await.expect("send");
        }
    }
    let extended = Command::new("cansend")
        .args([stack.iface.as_str(), "12345678#00"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    let remote = Command::new("cansend")
        .args([stack.iface.as_str(), "046#R"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    tool.wait_syncs(20, HANG_GUARD)
        .await
        .expect("still running");
    let st = tool.wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, .. } if *node == driver_of(0))).await;
    assert!(st.is_some(), "driver still enabled");
    let d = stack.stop("ascension-driver");
    let c = stack.stop("ascension-controller");
    for r in [&d, &c] {
        assert!(r["bus"]["malformed"].as_u64().unwrap_or(0) >= 75, "{r}");
        if extended && remote {
            assert!(r["bus"]["foreign"].as_u64().unwrap_or(0) >= 2, "{r}");
        }
    }
}

/// The declination controller's next fault is `code` with `detail`, and it then commands zero.
async fn declination_faults(tool: &mut Tool<SocketCanBus>, code: FaultCode, detail: u32) {
    let fault = tool
        .wait_for(
            HANG_GUARD,
            |m| matches!(m, Message::Fault { node, .. } if *node == controller_of(1)),
        )
        .await;
    assert!(
        matches!(fault, Some(Message::Fault { code: c, detail: d, .. }) if (c, d) == (code, detail)),
        "{fault:?}, expected {code:?} {detail}"
    );
    next_command_is_zero(tool, 1).await;
}

/// Once the abuser is gone and the bus quiet, clear + enable runs the declination again, and
/// the ascension never faulted.
async fn declination_recovers(stack: &mut Stack, tool: &mut Tool<SocketCanBus>) {
    // Right after a flood the kernel's queues may still drop a frame (the clear or the
    // enable): as an operator would, clear and enable again until the axis answers.
    let mut moving = None;
    for _attempt in 0..3 {
        tool.wait_syncs(5, HANG_GUARD).await.expect("SYNC");
        tool.send(Message::MountCommand {
            command: MountCommandKind::ClearFaults,
            axes: AxisMask::BOTH,
        })
        .await;
        tool.wait_syncs(2, HANG_GUARD).await.expect("SYNC");
        enable_and_command(tool, SetpointMode::Velocity, [5.0, 5.0]).await;
        moving = tool
            .wait_for(HANG_GUARD / 3, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, applied_hz, .. } if *node == driver_of(1) && *applied_hz != 0))
            .await;
        if moving.is_some() {
            break;
        }
    }
    assert!(
        moving.is_some(),
        "the declination moves again after clear + enable"
    );
    let asc = stack.stop("ascension-controller");
    assert!(asc["fault"].is_null(), "the ascension never faulted: {asc}");
}

/// A second encoder process answering the declination's SYNC with its own counts: the
/// controller uses neither sample, faults `Impostor` naming the encoder, and commands zero.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn an_impostor_encoder_faults_its_axis_until_cleared() {
    let (mut stack, mut tool) = moving_stack(47_826).await;
    let encoder = NodeIds::default().declination.encoder;
    let (stop, impostor) = answer_every_sync(bus(&stack.iface), 1, move |cycle| {
        Message::EncoderSample {
            node: encoder,
            counts: 123_456,
            seq: cycle as u16,
            edge_age_us: torus_protocol::can::EDGE_AGE_UNKNOWN,
        }
        .encode()
        .expect("frame")
    });
    declination_faults(&mut tool, FaultCode::Impostor, u32::from(encoder)).await;
    let _ = stop.send(true);
    assert!(impostor.await.expect("impostor") > 0);
    declination_recovers(&mut stack, &mut tool).await;
}

/// A device babbling the declination encoder's id (valid-looking samples, 200 a cycle, so
/// that a burst cannot spread under the threshold over the stepped SYNC's cycles): the
/// controller faults `BusFlood` naming the id, never drives on them, and clear + enable
/// recovers once it is quiet.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn a_babbling_encoder_id_faults_its_axis_with_the_id_named() {
    let (mut stack, mut tool) = moving_stack(47_827).await;
    let encoder = NodeIds::default().declination.encoder;
    let id = torus_protocol::can::frame_id(encoder, torus_protocol::can::Command::EncoderSample);
    let (stop, babbler) = answer_every_sync(bus(&stack.iface), 200, move |_| {
        RawFrame::new(id, &[0xFF; 8]).expect("frame")
    });
    declination_faults(&mut tool, FaultCode::BusFlood, u32::from(id)).await;
    let _ = stop.send(true);
    // One burst can be enough: the controller may fault on the first SYNC's answers.
    let sent = babbler.await.expect("babbler");
    assert!(
        sent > u64::from(torus_protocol::can::FLOOD_FRAMES_PER_CYCLE),
        "the babbler got {sent} frames onto the bus"
    );
    declination_recovers(&mut stack, &mut tool).await;
    let dec = stack.stop("declination-controller");
    assert!(dec["bus"]["floods"].as_u64().unwrap_or(0) > 0, "{dec}");
}

/// Frames that sat in a queue while the link was down and arrive in a burst when it comes
/// back are for past cycles: never applied.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn commands_queued_while_the_link_was_down_are_not_applied() {
    let (mut stack, mut tool) = moving_stack(47_817).await;
    let mut queued = Vec::new();
    while queued.len() < 20 {
        if let Some(Message::DriveCommand { node, seq, .. }) = tool
            .wait_for(
                HANG_GUARD,
                |m| matches!(m, Message::DriveCommand { node, .. } if *node == driver_of(0)),
            )
            .await
        {
            // What a queue would hold: commands for those cycles, here at full speed.
            queued.push(Message::DriveCommand {
                node,
                hz: 350_000,
                seq,
            });
        }
    }
    let ip = |state: &str| {
        Command::new("ip")
            .args(["link", "set", stack.iface.as_str(), state])
            .status()
            .map(|s| s.success())
            .unwrap_or(false)
    };
    assert!(ip("down"), "ip link set down");
    let blocked = tool.port.bus.send(queued[0].encode().expect("frame")).await;
    assert!(blocked.is_err(), "a down link refuses frames");
    assert!(ip("up"), "ip link set up");
    for m in &queued {
        tool.send(*m).await;
    }
    tool.wait_syncs(10, HANG_GUARD)
        .await
        .expect("the stack resumes");
    let d = stack.stop("ascension-driver");
    assert!(d["stale_commands"].as_u64().unwrap_or(0) >= 20, "{d}");
    assert_ne!(d["last_applied_hz"], 350_000, "{d}");
    let _ = std::io::stderr().flush();
}
