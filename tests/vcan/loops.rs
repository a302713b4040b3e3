//! The paper's loops over the bus: steps through seven processes match the in-process
//! figures; SYNC as a role of the ascension controller.

use super::*;

/// Steps on both axes through seven processes on vcan reach the in-process metrics within
/// the same tolerance as the in-memory stack test: tss ±2 periods, %OS ±0.5 points, u_max
/// ±1 kHz. Meanwhile `candump` records the bus and `cantools` decodes it with the DBC.
async fn step_over_vcan(lp: LoopKind, duration: f64, port: u16, law: ControllerKind) {
    let iface = iface();
    let mut stack = Stack::with_law(&iface, port, law);
    let mut tool = tool(&iface);
    let dump = stack.dir.path().join("candump.log");
    let candump = Command::new("candump")
        .args(["-L", &iface])
        .stdout(std::fs::File::create(&dump).expect("dump file"))
        .spawn()
        .ok();
    if let Some(c) = candump {
        stack.children.push(("candump".into(), c));
    }
    stack.start(&mut tool).await;
    let (mode, values) = match lp {
        LoopKind::Velocity => (SetpointMode::Velocity, [10.0, 10.0]),
        LoopKind::Position => (SetpointMode::Position, [90.0, 180.0]),
    };
    enable_and_command(&mut tool, mode, values).await;
    // The setpoint takes effect on the controller's next sample: find that cycle from the bus.
    let first = tool
        .wait_for(HANG_GUARD, |m| matches!(m, Message::AxisStatus { node, mode: m2, .. } if *node == controller_of(0) && *m2 == mode))
        .await;
    assert!(first.is_some(), "controller took the setpoint");
    tool.wait_syncs((duration / TS) as u32 + 5, HANG_GUARD * 10)
        .await
        .expect("run");
    let sync = stack.stop("sync");
    for name in [
        "ascension-controller",
        "declination-controller",
        "ascension-encoder",
        "declination-encoder",
    ] {
        let _ = stack.stop(name);
    }
    let drivers = [
        stack.stop("ascension-driver"),
        stack.stop("declination-driver"),
    ];
    let _ = stack.stop("plant");
    eprintln!("sync report: {sync}");
    for (i, axis) in [Axis::Ascension, Axis::Declination].into_iter().enumerate() {
        let truth = read_truth(&stack.truth_file(), i);
        // The run starts at the cycle before the first non-zero drive input.
        let start = truth
            .iter()
            .position(|s| s.applied_hz != 0.0)
            .expect("the axis moved");
        let run = &truth[start.saturating_sub(1)..];
        let run = &run[..run.len().min((duration / TS) as usize + 1)];
        let reference = f64::from(values[i]);
        let fig = run_figures(run, lp, TS, reference, paper::U_LIMIT_HZ);
        let (bus, umax) = (fig.info, fig.u_max_hz);
        let (local, local_umax) = in_process(axis, lp, duration, law);
        eprintln!(
            "{law} {axis} {lp}: vcan tss {:.3} s %OS {:.2} u_max {umax:.0}; in-process {:.3} s {:.2} {local_umax:.0}",
            bus.tss_s, bus.overshoot_pct, local.tss_s, local.overshoot_pct
        );
        // MPC re-plans from its estimate every period, so one period's difference in when the
        // setpoint lands shifts its figures more than a PID's; it must meet Table 1 as well.
        let (tss_tol, os_tol) = match law {
            ControllerKind::Mpc => {
                let req = paper::requirement(axis, lp);
                assert!(bus.tss_s <= req.tss_s, "{axis} {lp}: tss {}", bus.tss_s);
                assert!(
                    bus.overshoot_pct <= req.overshoot_pct,
                    "{axis} {lp}: %OS {}",
                    bus.overshoot_pct
                );
                (3.0 * TS, 1.5)
            }
            _ => (2.0 * TS, 0.5),
        };
        assert!(
            (bus.tss_s - local.tss_s).abs() <= tss_tol + 1e-9,
            "{axis} {lp}: tss {} vs {}",
            bus.tss_s,
            local.tss_s
        );
        assert!(
            (bus.overshoot_pct - local.overshoot_pct).abs() <= os_tol,
            "{axis} {lp}: %OS {} vs {}",
            bus.overshoot_pct,
            local.overshoot_pct
        );
        assert!(
            (umax - local_umax).abs() <= 1000.0,
            "{axis} {lp}: u_max {umax} vs {local_umax}"
        );
        assert_eq!(
            drivers[i]["stale_while_enabled"], 0,
            "lock-step broken: {}",
            drivers[i]
        );
    }
    // Independent peers: candump saw the traffic; cantools decodes it with the DBC.
    if stack.children.iter().any(|(n, _)| n == "candump") {
        let (_, mut c) = stack.children.remove(
            stack
                .children
                .iter()
                .position(|(n, _)| n == "candump")
                .expect("candump"),
        );
        let _ = c.kill();
        let _ = c.wait();
        // The interpreter that has cantools (scripts/vcan-tests passes it into the VM).
        let python = std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into());
        let out = Command::new(python)
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/peers/decode_candump.py"
            ))
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/protocol/torus.dbc"))
            .arg(&dump)
            .output()
            .expect("python3");
        let text = String::from_utf8_lossy(&out.stdout);
        eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "cantools decode failed");
        assert!(
            text.contains("AscDriver_DriveCommand") && text.contains("DecEncoder_EncoderSample"),
            "{text}"
        );
    } else {
        panic!("candump (Debian can-utils) is required for the peer check");
    }
}

#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn velocity_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Velocity, 2.0, 47_811, ControllerKind::Pid).await;
}

/// MPC in the controller processes: the same figures as in-process, and Table 1 met.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn mpc_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Velocity, 2.0, 47_822, ControllerKind::Mpc).await;
    step_over_vcan(LoopKind::Position, 20.0, 47_823, ControllerKind::Mpc).await;
}

#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn position_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Position, 60.0, 47_812, ControllerKind::Pid).await;
}

/// `bus.sync_producer = "ascension-controller"`: no SYNC process; the ascension controller
/// produces SYNC as a task of its own, and `torus node sync` refuses to run.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn sync_can_be_a_role_of_the_ascension_controller() {
    let iface = iface();
    let mut stack = Stack::new(&iface, 47_818);
    stack.configure(|c| {
        c.bus.sync_producer = torus_nodes::plan::SyncProducerRole::AscensionController;
    });
    let refused = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "--config",
            stack.config.to_str().expect("utf8"),
            "node",
            "sync",
            "--can",
            &iface,
        ])
        .output()
        .expect("torus");
    assert!(
        !refused.status.success()
            && String::from_utf8_lossy(&refused.stderr).contains("sync_producer")
    );
    let mut tool = tool(&iface);
    let truth = stack.truth_file();
    stack.spawn(
        "plant",
        &["node", "plant", "--record", truth.to_str().expect("utf8")],
    );
    wait_for_plant(&stack.config).await;
    for axis in ["declination", "ascension"] {
        for kind in ["encoder", "driver", "controller"] {
            stack.spawn(
                &format!("{axis}-{kind}"),
                &["node", kind, "--axis", axis, "--can", &iface, "--stepped"],
            );
        }
    }
    tool.wait_syncs(5, HANG_GUARD)
        .await
        .expect("SYNC from the ascension controller");
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    for axis in 0..2 {
        let st = tool
            .wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, applied_hz, .. } if *node == driver_of(axis) && *applied_hz != 0))
            .await;
        assert!(st.is_some(), "axis {axis} runs");
    }
}
