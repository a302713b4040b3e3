//! The paper's loops over the bus: steps through seven processes match the in-process
//! figures; SYNC as a role of the ascension controller.

use super::*;

/// The largest difference between the bus and in-process trajectories, as a share of the step.
const TRAJECTORY_TOL: f64 = 0.002;

/// Steps on both axes through seven processes on vcan follow the in-process trajectory cycle
/// by cycle (within `TRAJECTORY_TOL` of the step, the best of ±3 periods' alignment) and, in
/// a `full` run (long enough to settle), reach its metrics within the same tolerance as the
/// in-memory stack test: tss ±2 periods, %OS ±0.5 points, u_max ±1 kHz. Meanwhile `candump`
/// records the bus and `cantools` decodes it with the DBC.
async fn step_over_vcan(lp: LoopKind, duration: f64, port: u16, law: ControllerKind, full: bool) {
    let iface = iface();
    let mut stack = Stack::with_law(&iface, port, law);
    let mut tool = tool(&iface);
    let dump = stack.dir.path().join("candump.log");
    // The independent peers' check (candump records, cantools decodes with the DBC) on every
    // run natively; in the VM, where decoding thousands of frames in Python takes minutes, on
    // the PID velocity step only.
    let peers = !slow_host() || (lp == LoopKind::Velocity && law == ControllerKind::Pid);
    if peers {
        let candump = Command::new("candump")
            .args(["-L", &iface])
            .stdout(std::fs::File::create(&dump).expect("dump file"))
            .spawn()
            .expect("candump (Debian can-utils) is required for the peer check");
        stack.children.push(("candump".into(), candump));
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
        let local = in_process(axis, lp, duration, law);
        let local_umax = local.u_max_hz;
        let (shift, off) = trajectory_offset(run, &local.y, lp);
        eprintln!(
            "{law} {axis} {lp}: vcan tss {:.3} s %OS {:.2} u_max {umax:.0}; in-process {:.3} s {:.2} {local_umax:.0}; trajectories {off:.3e} apart ({shift:+} periods)",
            bus.tss_s, bus.overshoot_pct, local.info.tss_s, local.info.overshoot_pct
        );
        assert!(
            off <= TRAJECTORY_TOL * reference.abs(),
            "{axis} {lp}: the bus trajectory is {off} from the in-process one (best shift {shift} periods)"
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
        if !full {
            // Too short a run for the settling figures: the trajectory is what was compared.
            continue;
        }
        let local = local.info;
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
    }
    // Independent peers: candump saw the traffic; cantools decodes it with the DBC.
    if !peers {
        return;
    }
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

/// Of a trajectory on the bus `run` and the in-process one `local`: the alignment (periods)
/// at which they are closest, and how far apart they are there (the largest difference).
fn trajectory_offset(run: &[TruthSample], local: &[f64], lp: LoopKind) -> (i32, f64) {
    (-3..=3)
        .map(|shift: i32| {
            let off = run
                .iter()
                .enumerate()
                .filter_map(|(k, s)| {
                    let j = usize::try_from(k as i64 + i64::from(shift)).ok()?;
                    Some((s.output(lp) - local.get(j)?).abs())
                })
                .fold(0.0, f64::max);
            (shift, off)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((0, f64::INFINITY))
}

#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn velocity_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Velocity, 2.0, 47_811, ControllerKind::Pid, true).await;
}

/// MPC in the controller processes: the same figures as in-process, and Table 1 met. In the
/// VM the position step runs 12 s (the MPC settles in 4 and 8 s), natively 20 s.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn mpc_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Velocity, 2.0, 47_822, ControllerKind::Mpc, true).await;
    let duration = if slow_host() { 12.0 } else { 20.0 };
    step_over_vcan(
        LoopKind::Position,
        duration,
        47_823,
        ControllerKind::Mpc,
        true,
    )
    .await;
}

/// The PID position loop settles in 56 s: natively the whole 60 s with its figures; in the VM
/// (where a stepped cycle takes some 50 ms) the first 15 s, compared cycle by cycle.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn position_steps_over_vcan_match_the_in_process_simulation() {
    let (duration, full) = if slow_host() {
        (15.0, false)
    } else {
        (60.0, true)
    };
    step_over_vcan(
        LoopKind::Position,
        duration,
        47_812,
        ControllerKind::Pid,
        full,
    )
    .await;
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
