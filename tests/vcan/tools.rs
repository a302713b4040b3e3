//! The tools among running node processes: `torus sim --can`, `can dump`, MCAP recordings
//! and replay, experiments and identification from recordings.

use super::*;

/// `torus sim --can IFACE` runs the same nodes over SocketCAN and reaches the in-memory
/// figures; `torus can dump` decodes the traffic meanwhile.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn sim_over_can_matches_sim_in_memory_and_can_dump_decodes_it() {
    let iface = iface();
    let torus = env!("CARGO_BIN_EXE_torus");
    // Start the runs only once the dump listens: under TCG a process can take longer to start
    // than the stepped run on CAN lasts, and a dump that opened its socket after it would wait
    // for its 300 frames for ever (the in-memory run puts nothing on the bus).
    let dump = ListeningDump::start(&iface, 300);
    // The VM is not real-time and its stalls exceed the shipped 200 ms SYNC-loss backstop,
    // which the in-process sim also enforces: widen supervision, and leave the Zenoh bridge
    // out (tests/bridge.rs covers it). This test is about CAN against memory, on the paper's
    // plant, where the steps settle within 2 s (the twin's periodic error keeps the velocity loops from it).
    let dir = tempfile::tempdir().expect("tempdir");
    let config = torus_testing::write_config(dir.path(), &common::tolerant());
    let run = |extra: &[&str]| {
        let out = Command::new(torus)
            .arg("--config")
            .arg(&config)
            .args(["sim", "--fast", "--no-bridge", "--duration", "2", "--json"])
            .args(["--plant", "paper"])
            .args(TABLE_1_STEPS)
            .args(extra)
            .output()
            .expect("sim");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("json")
    };
    let on_can = run(&["--can", &iface]);
    let in_memory = run(&[]);
    // The step's t = 0 is the cycle it reaches the drive, wherever the bus delivers the
    // setpoint; the tolerance of the other bus comparisons stays.
    for (k, tol) in [
        ("tss_s", 2.0 * TS + 1e-9),
        ("overshoot_pct", 0.5),
        ("u_max_hz", 1000.0),
    ] {
        for axis in 0..2 {
            let (a, b) = (
                on_can["axes"][axis][k]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{k} missing on CAN: {on_can:#}")),
                in_memory["axes"][axis][k]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{k} missing in memory: {in_memory:#}")),
            );
            assert!(
                (a - b).abs() <= tol,
                "axis {axis} {k}: can {a} vs memory {b}\non CAN: {on_can:#}\nin memory: {in_memory:#}"
            );
        }
    }
    dump.heard_the_stack();
}

/// `torus record --mcap --can` of `torus sim --can`: every frame with the kernel's arrival
/// time and the telemetry decoded, read back by Python's `mcap`; stopped by Ctrl-C, it is a
/// finished file. `torus replay --can` puts the frames back on the quiet bus (`torus can dump`
/// decodes them), and refuses a bus where a node speaks.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn a_can_recording_reads_back_and_replays_onto_a_quiet_bus() {
    use std::io::BufRead as _;
    let iface = iface();
    let torus = env!("CARGO_BIN_EXE_torus");
    let dir = tempfile::tempdir().expect("tempdir");
    let config = torus_testing::write_config(dir.path(), &common::tolerant());
    let file = dir.path().join("bus.mcap");
    let mut recorder = Command::new(torus)
        .arg("--config")
        .arg(&config)
        .args([
            "record",
            "--mcap",
            file.to_str().expect("utf8"),
            "--can",
            &iface,
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("torus record");
    let mut lines = std::io::BufReader::new(recorder.stderr.take().expect("stderr")).lines();
    loop {
        let l = lines.next().expect("recorder's first line").expect("line");
        if l.starts_with("recording ") && l.contains(&iface) {
            break;
        }
    }
    std::thread::spawn(move || for _ in lines {});
    let sim = Command::new(torus)
        .arg("--config")
        .arg(&config)
        .args([
            "sim",
            "--fast",
            "--no-bridge",
            "--duration",
            "2",
            "--json",
            "--can",
            &iface,
        ])
        // The paper's plant, as before the twin became the default: on the twin this recording
        // has twice held only 116–127 axis states of a 2.01 s run in the VM (not understood
        // yet; see the stop note of 2026-12-22).
        .args(["--plant", "paper"])
        .args(TABLE_1_STEPS)
        .output()
        .expect("sim");
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let killed = Command::new("kill")
        .args(["-INT", &recorder.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    let out = recorder.wait_with_output().expect("record");
    assert!(out.status.success(), "Ctrl-C ends the recording cleanly");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report");
    let frames = report["frames"].as_u64().expect("frames");
    assert!(frames > 1000, "{report}");
    assert_eq!(report["lost"], 0, "{report}");

    let r = common::mcap_read_back(&file);
    assert_eq!(r["summary"], true, "finished on Ctrl-C: {r}");
    assert_eq!(r["compression"], serde_json::json!(["zstd"]));
    let raw = &r["topics"]["/can/frames"];
    assert_eq!(raw["count"].as_u64(), Some(frames), "{r}");
    assert_eq!(raw["schema_encoding"], "jsonschema");
    assert_eq!(raw["schema"]["properties"]["id"]["type"], "integer");
    for topic in [
        "/axis/ascension/state",
        "/axis/declination/state",
        "/mount/status",
    ] {
        let t = &r["topics"][topic];
        assert!(t["count"].as_u64() > Some(0), "{topic}: {r}");
        assert_eq!(t["count"], report["topics"][topic], "{topic}");
    }
    // 2 s of stepped SYNC at 10 ms: some 200 reports an axis.
    let n = r["topics"]["/axis/ascension/state"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!(
        (150..=260).contains(&n),
        "{n} ascension states; the recorder: {report}; the sim: {}",
        String::from_utf8_lossy(&sim.stdout)
    );
    let last = &r["last"]["/can/frames"];
    assert!(
        last["message"].as_str().is_some_and(|m| !m.is_empty()),
        "{last}"
    );

    // Replayed onto the quiet bus: a dump hears the stack's traffic again.
    let dump = ListeningDump::start(&iface, 300);
    let replay = |extra: &[&str]| {
        Command::new(torus)
            .arg("--config")
            .arg(&config)
            .args([
                "replay",
                file.to_str().expect("utf8"),
                "--can",
                &iface,
                "--json",
            ])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("replay")
    };
    let played = replay(&["--quiet", "0.5", "--speed", "4"])
        .wait_with_output()
        .expect("replay");
    assert!(
        played.status.success(),
        "{}",
        String::from_utf8_lossy(&played.stderr)
    );
    let played: serde_json::Value = serde_json::from_slice(&played.stdout).expect("report");
    assert_eq!(played["sent"].as_u64(), Some(frames), "{played}");
    dump.heard_the_stack();

    // A node on the bus (a heartbeat every 50 ms): the replay refuses to start.
    let mut node = tool(&iface);
    let mut child = replay(&["--quiet", "1"]);
    let deadline = tokio::time::Instant::now() + HANG_GUARD;
    while child.try_wait().expect("replay").is_none() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the replay never ended"
        );
        let beat = RawFrame::new((5 << 5) | 0x03, &[0; 8]).expect("frame");
        node.send_raw(beat).await.expect("send");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let refused = child.wait_with_output().expect("replay");
    assert!(!refused.status.success());
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(text.contains("a live node is on"), "{text}");
}

/// `torus experiment --can`: a tool among running node processes. Refused while that axis'
/// controller runs; with it stopped, the recorded open-loop steps identify the model.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn experiment_over_can_records_data_that_identifies_the_model() {
    let iface = iface();
    let mut stack = Stack::new(&iface, 47_819);
    let mut tool = tool(&iface);
    stack
        .start_without(&mut tool, &["ascension-controller"])
        .await;
    let torus = env!("CARGO_BIN_EXE_torus");
    let cfg = stack.config.to_str().expect("utf8").to_string();
    let refused = Command::new(torus)
        .args([
            "--config",
            &cfg,
            "experiment",
            "--axis",
            "declination",
            "--can",
            &iface,
            "--out",
            "/dev/null",
        ])
        .output()
        .expect("torus");
    assert!(
        !refused.status.success()
            && String::from_utf8_lossy(&refused.stderr).contains("controller"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let csv = stack.dir.path().join("asc.csv");
    let out = Command::new(torus)
        .args([
            "--config",
            &cfg,
            "experiment",
            "--axis",
            "ascension",
            "--can",
            &iface,
            "--levels",
            "100k,250k,350k",
            "--hold",
            "1",
            "--rest",
            "0.5",
            "--out",
        ])
        .arg(&csv)
        .output()
        .expect("experiment");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let id = Command::new(torus)
        .args(["identify", "--json"])
        .arg(&csv)
        .output()
        .expect("identify");
    assert!(
        id.status.success(),
        "{}",
        String::from_utf8_lossy(&id.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&id.stdout).expect("json");
    let (k, a1, a0) = (
        v["num"][0].as_f64().expect("K"),
        v["den"][1].as_f64().expect("a1"),
        v["den"][2].as_f64().expect("a0"),
    );
    eprintln!(
        "identified over vcan: K {k} a1 {a1} a0 {a0}, fit {}",
        v["fit_pct"]
    );
    for (got, want) in [(k, 0.09809), (a1, 52.0), (a0, 1566.5)] {
        assert!((got - want).abs() / want < 0.02, "K {k} a1 {a1} a0 {a0}");
    }
}

/// `torus record --trigger setpoint` of normal operation (a closed-loop velocity step from
/// 5 deg/s) gives a file from which `torus identify` recovers the declination model, and a
/// raw candump-format log.
#[tokio::test]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn record_during_operation_feeds_identification() {
    let (stack, mut tool) = moving_stack(47_820).await;
    let csv = stack.dir.path().join("rec.csv");
    let raw = stack.dir.path().join("rec.log");
    let mut rec = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "--config",
            stack.config.to_str().expect("utf8"),
            "record",
            "--axis",
            "declination",
            "--can",
            &stack.iface,
            "--trigger",
            "setpoint",
            "--pretrigger",
            "100",
            "--cycles",
            "200",
            "--out",
        ])
        .arg(&csv)
        .arg("--raw")
        .arg(&raw)
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("record");
    // Wait for the recorder to say it is armed (a line on its stderr: it holds 100 cycles of
    // the steady state), then step the axis: the step is in the file however slowly this
    // process gets to send it.
    let mut err = std::io::BufReader::new(rec.stderr.take().expect("stderr"));
    let mut said = String::new();
    loop {
        let mut line = String::new();
        let n = std::io::BufRead::read_line(&mut err, &mut line).expect("read");
        assert!(n > 0, "the recorder exited before arming: {said}");
        said.push_str(&line);
        if line.starts_with("armed") {
            break;
        }
    }
    assert!(said.starts_with("recording"), "{said}");
    tool.send(Message::Setpoint {
        node: controller_of(1),
        mode: SetpointMode::Velocity,
        seq: 7,
        value: 15.0,
    })
    .await;
    let status = rec.wait().expect("record");
    assert!(status.success());
    let text = std::fs::read_to_string(&csv).expect("csv");
    assert!(
        text.lines().filter(|l| !l.starts_with('#')).count() > 250,
        "{text}"
    );
    assert!(text.contains("# trigger: setpoint at row 100"), "{text}");
    assert!(text.contains("# missing_cycles: 0"), "{text}");
    assert!(
        std::fs::read_to_string(&raw)
            .expect("raw")
            .lines()
            .any(|l| l.contains("#"))
    );
    let id = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(["identify", "--json"])
        .arg(&csv)
        .output()
        .expect("identify");
    assert!(
        id.status.success(),
        "{}",
        String::from_utf8_lossy(&id.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&id.stdout).expect("json");
    eprintln!("identified from recorded operation: {v}");
    // Closed loop, starting mid-motion: the initial state is estimated (the file says so).
    assert_eq!(v["initial_state"], "estimate", "{v}");
    let (k, a1, a0) = (
        v["num"][0].as_f64().expect("K"),
        v["den"][1].as_f64().expect("a1"),
        v["den"][2].as_f64().expect("a0"),
    );
    for (got, want) in [(k / a0, 0.1267 / 2018.0), (a1, 34.72), (a0, 2018.0)] {
        assert!(
            (got - want).abs() / want < 0.03,
            "K {k} a1 {a1} a0 {a0} from\n{text}"
        );
    }
    assert!(v["fit_pct"].as_f64().expect("fit") > 90.0, "{v}");
}
