//! The node processes in real time: beside a CPU hog, started one by one, in a slow VM.

use super::*;

/// Every node its own process, in real time as on the mount (SYNC every 10 ms, wall-clock
/// supervision, each node on its SCHED_FIFO thread, memory locked), both axes moving, beside a
/// CPU hog on every core of a VM without acceleration: no node faults. (No timing is
/// asserted: the VM is far slower than the mount. The PID on every loop: there, the shipped
/// MPC's QP alone takes longer than a period, and its bounded-time fallback is measured by
/// `torus bench` in the VM instead — docs/realtime.md. What is asserted is that a load of
/// normal priority cannot take the loop's time.)
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn node_processes_in_real_time_beside_a_cpu_hog_never_fault() {
    let iface = iface();
    let mut stack = Stack::with_law(&iface, 47_828, ControllerKind::Pid);
    if slow_host() {
        // Under TCG a period can stretch past the 3-period supervision (a clean CI run saw
        // DriverLost on both axes): in the VM what is tested is that the nodes run on beside
        // the hogs, not the mount's timing, so supervision is relaxed there as in the
        // start-up test.
        stack.configure(|c| torus_testing::widen_supervision(c, 20, 3000));
    }
    let mut tool = tool(&iface);
    stack.start_in_real_time(&mut tool).await;
    let hogs = torus_testing::cpu_hogs();
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, -5.0]).await;
    let mut faults = Vec::new();
    let mut moving = [false; 2];
    let mut syncs = 0;
    while syncs < 1000 {
        match tool.wait_for(HANG_GUARD, |_| true).await {
            Some(Message::Sync { .. }) => syncs += 1,
            Some(Message::Fault { node, code, detail }) => faults.push((node, code, detail)),
            Some(Message::DriveStatus {
                node,
                state: DriveState::Enabled,
                applied_hz,
                ..
            }) if applied_hz != 0 => {
                for (axis, moving) in moving.iter_mut().enumerate() {
                    *moving |= node == driver_of(axis);
                }
            }
            Some(_) => {}
            None => panic!("the bus went quiet"),
        }
    }
    drop(hogs);
    assert!(faults.is_empty(), "{faults:?}");
    assert_eq!(moving, [true, true], "both axes driven");
    disable_both(&mut tool).await;
    for name in ["ascension-controller", "declination-controller"] {
        let r = stack.stop(name);
        assert!(r["fault"].is_null(), "{name}: {r}");
        eprintln!("{name} timing (TCG, loaded): {}", r["timing"]["cycle"]);
    }
}

/// Start-up in any order, at any speed: the node processes started one by one, seconds
/// apart, each before the peers it listens to (SYNC first, the encoders last), in real time
/// (wall-clock supervision) in a VM without acceleration, ten and more times slower than the
/// mount. Each waits pre-operational until its peers answer, the mount node enables both
/// drives at power-up, and no fault is ever latched. What is tested is the order, not the
/// timing: in the VM a process start (a 50 MB binary over 9p) can stall every other process
/// for longer than the mount's wall-clock backstops (SYNC loss 200 ms, heartbeat 350 ms; a
/// CI run saw 203 ms), so there they are relaxed to 3 s; the period watchdogs stay as shipped.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn node_processes_started_one_by_one_in_any_order_come_up_enabled() {
    let iface = iface();
    let mut stack = Stack::with_law(&iface, 47_830, ControllerKind::Pid);
    if slow_host() {
        stack.configure(|c| {
            c.bus.timing.sync_loss_ms = 3000;
            c.bus.timing.heartbeat_timeout_ms = 3000;
        });
    }
    let mut tool = tool(&iface);
    let truth = stack.truth_file();
    stack.spawn(
        "plant",
        &["node", "plant", "--record", truth.to_str().expect("utf8")],
    );
    wait_for_plant(&stack.config).await;
    let mut faults = Vec::new();
    let node = |kind: &str, axis: &str| {
        let mut args = vec!["node".to_string(), kind.to_string()];
        if !axis.is_empty() {
            args.extend(["--axis".to_string(), axis.to_string()]);
        }
        args.extend(["--can".to_string(), iface.clone()]);
        args
    };
    let order = [
        ("sync", {
            let mut args = node("sync", "");
            if slow_host() {
                args.push("--paced".into());
            }
            args
        }),
        ("mount", node("mount", "")),
        ("declination-controller", node("controller", "declination")),
        ("ascension-driver", node("driver", "ascension")),
        ("ascension-controller", node("controller", "ascension")),
        ("declination-driver", node("driver", "declination")),
        ("declination-encoder", node("encoder", "declination")),
        ("ascension-encoder", node("encoder", "ascension")),
    ];
    for (name, args) in order {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        stack.spawn(name, &args);
        // Three seconds before the next one, watching the bus for faults meanwhile.
        let until = tokio::time::Instant::now() + Duration::from_secs(3);
        loop {
            let left = until.saturating_duration_since(tokio::time::Instant::now());
            if left.is_zero() {
                break;
            }
            if let Some(Message::Fault { node, code, detail }) = tool
                .wait_for(left, |m| matches!(m, Message::Fault { .. }))
                .await
            {
                faults.push((node, code, detail));
            }
        }
    }
    let mut enabled = [false; 2];
    let up = tool
        .wait_for(HANG_GUARD, |m| {
            match *m {
                Message::DriveStatus { node, state, .. } => {
                    for (axis, enabled) in enabled.iter_mut().enumerate() {
                        if node == driver_of(axis) {
                            *enabled = state == DriveState::Enabled;
                        }
                    }
                }
                Message::Fault { node, code, detail } => faults.push((node, code, detail)),
                _ => {}
            }
            enabled == [true, true]
        })
        .await;
    assert!(
        up.is_some(),
        "both drives enabled at power-up: {enabled:?}, faults {faults:?}"
    );
    // And they stay so for a hundred cycles.
    let mut syncs = 0;
    while syncs < 100 {
        match tool.wait_for(HANG_GUARD, |_| true).await {
            Some(Message::Sync { .. }) => syncs += 1,
            Some(Message::Fault { node, code, detail }) => faults.push((node, code, detail)),
            Some(_) => {}
            None => panic!("the bus went quiet"),
        }
    }
    assert!(faults.is_empty(), "{faults:?}");
    disable_both(&mut tool).await;
    for name in ["ascension-controller", "declination-controller"] {
        let r = stack.stop(name);
        assert!(r["fault"].is_null(), "{name}: {r}");
    }
}

/// Disable both drives before a test stops its nodes: a controller stopped under an enabled
/// drive faults it, rightly.
async fn disable_both(tool: &mut Tool<SocketCanBus>) {
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(3, HANG_GUARD).await.expect("SYNC");
}

/// `torus sim --can` in a VM without acceleration (SYNC cannot keep 100 Hz there): it comes
/// up with no fault — parked, drives enabled by the mount at power-up — and an independent
/// client's raw frames (`cansend`: unpark, then a velocity step on both axes) drive both axes,
/// with no fault. The simulated world runs as slowly as the VM lets it.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn sim_over_can_in_a_slow_vm_comes_up_and_follows_raw_frames() {
    let iface = iface();
    let mut tool = tool(&iface);
    let mut sim = common::KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_torus"))
            .args([
                "sim",
                "--can",
                &iface,
                "--no-bridge",
                "--duration",
                "40",
                "--json",
            ])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::piped())
            .spawn()
            .expect("torus sim --can"),
    );
    // Up: both drives enabled (by the mount node's power-up) and the mount parked.
    let mut enabled = [false; 2];
    let mut parked = false;
    let mut faults = Vec::new();
    let up = tool
        .wait_for(HANG_GUARD, |m| {
            match *m {
                Message::DriveStatus { node, state, .. } => {
                    for (axis, enabled) in enabled.iter_mut().enumerate() {
                        if node == driver_of(axis) {
                            *enabled = matches!(state, DriveState::Ready | DriveState::Enabled);
                        }
                    }
                }
                Message::TelescopeStatus { state, .. } => {
                    parked = state == torus_protocol::can::TelescopeState::Parked;
                }
                Message::Fault { node, code, .. } => faults.push((node, code)),
                _ => {}
            }
            enabled == [true, true] && parked
        })
        .await;
    assert!(
        up.is_some(),
        "came up enabled and parked: {enabled:?} {parked}"
    );
    let cansend = |m: Message| {
        let f = m.encode().expect("frame");
        let hex: String = f.data().iter().map(|b| format!("{b:02X}")).collect();
        let ok = Command::new("cansend")
            .args([iface.as_str(), &format!("{:03X}#{hex}", f.id)])
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(ok, "cansend {m:?}");
    };
    cansend(Message::TelescopeCommand {
        command: torus_protocol::can::TelescopeCommandKind::Unpark,
    });
    tool.wait_syncs(20, HANG_GUARD).await.expect("SYNC");
    for axis in 0..2 {
        cansend(Message::Setpoint {
            node: controller_of(axis),
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 2.0,
        });
    }
    let mut moving = [0u32; 2];
    let driven = tool
        .wait_for(HANG_GUARD, |m| {
            match *m {
                Message::DriveStatus {
                    node,
                    state: DriveState::Enabled,
                    applied_hz,
                    ..
                } if applied_hz != 0 => {
                    for (axis, moving) in moving.iter_mut().enumerate() {
                        if node == driver_of(axis) {
                            *moving += 1;
                        }
                    }
                }
                Message::Fault { node, code, .. } => faults.push((node, code)),
                _ => {}
            }
            moving.iter().all(|n| *n > 200)
        })
        .await;
    assert!(
        driven.is_some(),
        "both axes driven for 200 cycles: {moving:?}"
    );
    assert!(faults.is_empty(), "{faults:?}");
    // Done: Ctrl-C rather than waiting out its 40 s of simulated time (minutes in the VM),
    // and its report.
    let ok = Command::new("kill")
        .args(["-INT", &sim.0.id().to_string()])
        .status()
        .is_ok_and(|s| s.success());
    assert!(ok, "SIGINT to torus sim");
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut sim.0.stdout.take().expect("stdout"), &mut out)
        .expect("read the report");
    let _ = sim.0.wait();
    let report: serde_json::Value = serde_json::from_slice(&out).expect("json report");
    assert_eq!(report["interrupted"], true, "{report}");
    for kind in ["drivers", "controllers"] {
        for n in report["nodes"][kind].as_array().into_iter().flatten() {
            assert!(n["fault"].is_null(), "{kind}: {n}");
        }
    }
    eprintln!("torus sim --can in the VM: stalls {}", report["stalls"]);
}
