//! MCAP recordings from Zenoh: `torus record --mcap` of a running `torus sim`, read back by
//! Python's `mcap` package (the reference reader, PyPI): the channels, their JSON schemas, zstd
//! chunks, the counts and the values; a refused setpoint in `/refusals`; and a recording
//! stopped with Ctrl-C (SIGINT) is a finished file, summary and all. From the bus
//! (`from_the_bus`, the in-memory stack on tokio's paused clock): every frame and the
//! telemetry decoded, a replay onto a quiet bus reproduces it, a replay among live nodes is
//! refused.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

use common::{sim_command, spawn_until, torus};

#[test]
fn a_zenoh_recording_reads_back_in_the_reference_reader() {
    let port = 47_931;
    let dir = tempfile::tempdir().expect("tempdir");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let cmd = sim_command(
        dir.path(),
        &[
            "--duration",
            "300",
            "--zenoh-listen",
            &endpoint,
            "--setpoint",
            "ascension:velocity:2",
            "--setpoint",
            "declination:velocity:-1",
            "--no-alpaca",
            "--no-lx200",
            "--no-indi",
            "--no-web",
        ],
    );
    let _sim = spawn_until(cmd, "Zenoh bridge listening");

    // Ctrl-C: a recording without --duration, stopped by SIGINT once it has recorded.
    let interrupted = dir.path().join("interrupted.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(["record", "--mcap", interrupted.to_str().expect("utf8")])
        .args(["--zenoh", &endpoint])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("torus record");
    let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
    // Not a terminal: a plain progress line a second; wait for one with messages in it.
    loop {
        let l = lines.next().expect("record's progress").expect("line");
        if l.starts_with("recording: ") && !l.starts_with("recording: 0 ") {
            break;
        }
    }
    let killed = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    std::thread::spawn(move || for _ in lines {});
    assert!(
        child.wait().expect("record").success(),
        "Ctrl-C ends it cleanly"
    );
    let r = common::mcap_read_back(&interrupted);
    assert_eq!(r["summary"], true, "finished on Ctrl-C: {r}");
    assert!(r["topics"]["/axis/ascension/state"]["count"].as_u64() > Some(0));

    // A timed recording, with a refused setpoint in it.
    let file = dir.path().join("sim.mcap");
    let recorder = std::thread::spawn({
        let file = file.clone();
        let endpoint = endpoint.clone();
        move || {
            common::json(&[
                "record",
                "--mcap",
                file.to_str().expect("utf8"),
                "--zenoh",
                &endpoint,
                "--duration",
                "4",
                "--json",
            ])
        }
    });
    let (ok, out, _) = torus(&[
        "client",
        "setpoint",
        "--axis",
        "ascension",
        "--mode",
        "velocity",
        "--value",
        "1000",
        "--connect",
        &endpoint,
        "--json",
    ]);
    assert!(!ok, "refused: {out}");
    let report = recorder.join().expect("recorder");
    eprintln!("recorded: {report}");
    let r = common::mcap_read_back(&file);
    assert_eq!(r["summary"], true);
    assert_eq!(r["compression"], serde_json::json!(["zstd"]));
    for topic in [
        "/axis/ascension/state",
        "/axis/declination/state",
        "/mount/status",
        "/telescope/status",
        "/telescope/settings",
        "/refusals",
    ] {
        let t = &r["topics"][topic];
        assert_eq!(t["message_encoding"], "json", "{topic}: {r}");
        assert_eq!(t["schema_encoding"], "jsonschema", "{topic}");
        assert_eq!(t["count"], report["topics"][topic], "{topic}");
    }
    // 4 s of 100 Hz telemetry per axis, give or take the start.
    let axis_count = r["topics"]["/axis/ascension/state"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!((250..=450).contains(&axis_count), "{axis_count}");
    let schema = &r["topics"]["/axis/ascension/state"]["schema"];
    assert_eq!(schema["properties"]["position_deg"]["type"], "number");
    let last = &r["last"]["/axis/ascension/state"];
    assert!(
        (last["velocity_deg_s"].as_f64().unwrap_or(0.0) - 2.0).abs() < 0.1,
        "{last}"
    );
    let refusal = &r["last"]["/refusals"];
    assert_eq!(refusal["by"], "bridge");
    assert!(
        refusal["reason"]
            .as_str()
            .is_some_and(|s| s.contains("1000")),
        "{refusal}"
    );
    // `torus plot` draws both axes from it.
    let figures = common::json(&[
        "plot",
        file.to_str().expect("utf8"),
        "--out",
        dir.path().join("figures").to_str().expect("utf8"),
        "--json",
    ]);
    assert_eq!(figures.as_array().map(Vec::len), Some(2), "{figures}");
    for f in figures.as_array().into_iter().flatten() {
        assert_eq!(
            f["samples"],
            r["topics"][format!("/axis/{}/state", f["axis"].as_str().unwrap_or(""))]["count"],
            "{f}"
        );
        let svg = std::fs::read_to_string(f["path"].as_str().expect("path")).expect("svg");
        assert!(
            svg.starts_with("<svg") && svg.contains("following error"),
            "{svg:.200}"
        );
        assert!(
            svg.matches("<path d=\"M").count() >= 3,
            "position, rate and command drawn"
        );
    }
    eprintln!(
        "MCAP: {} bytes for 4 s ({:.0} MB/h)",
        report["bytes"],
        report["bytes"].as_f64().unwrap_or(0.0) * 900.0 / 1e6
    );

    // Replayed into Zenoh under the replay prefix: a subscriber there gets the recorded
    // states, and the bridge's own keys carry none of them.
    let watcher = std::thread::spawn({
        let endpoint = endpoint.clone();
        move || {
            torus(&[
                "client",
                "watch",
                "--prefix",
                "torus/replay",
                "--count",
                "60",
                "--json",
                "--connect",
                &endpoint,
            ])
        }
    });
    let (ok, played, err) = torus(&[
        "replay",
        file.to_str().expect("utf8"),
        "--zenoh",
        &endpoint,
        "--json",
    ]);
    assert!(ok, "{err}");
    let played: serde_json::Value = serde_json::from_str(&played).expect("report");
    assert!(played["sent"].as_u64() > Some(600), "{played}");
    let (ok, watched, err) = watcher.join().expect("watcher");
    assert!(ok, "{err}");
    let states: Vec<serde_json::Value> = watched
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    assert_eq!(states.len(), 60, "{watched}");
    let recorded = r["last"]["/axis/ascension/state"]["time_s"]
        .as_f64()
        .unwrap_or(0.0);
    assert!(
        states
            .iter()
            .all(|s| s["time_s"].as_f64().is_some_and(|t| t <= recorded + 1e-9)),
        "every state is a recorded one (none later than the recording's last)"
    );
    let (ok, _, err) = torus(&[
        "replay",
        file.to_str().expect("utf8"),
        "--zenoh",
        &endpoint,
        "--prefix",
        "torus",
    ]);
    assert!(!ok && err.contains("the bridge's own"), "{err}");
}

/// Recordings of the bus (`torus record --mcap FILE --can IFACE`) and their replays, on the
/// in-memory stack.
mod from_the_bus {
    use std::time::Duration;

    use torus_config::{BUILTIN, TorusConfig};
    use torus_nodes::bus::CanBus;
    use torus_nodes::bus::MemoryHub;
    use torus_nodes::system::RunningSystem;
    use torus_protocol::can::{AxisMask, SetpointMode};
    use torus_protocol::{Message, RawFrame};
    use torus_recording::{
        CanRecordingReport, FRAMES_TOPIC, ReplayError, ReplayReport, Silent, load_replay,
        read_axes, read_messages, record_can, replay_can,
    };

    fn config() -> TorusConfig {
        TorusConfig::parse(BUILTIN, "shipped").expect("shipped config")
    }

    /// `frames` onto `bus` with the shipped node names, never interrupted.
    async fn replay<B: CanBus>(
        bus: &mut B,
        frames: &[(u64, RawFrame)],
        speed: f64,
        quiet: Duration,
    ) -> Result<ReplayReport, ReplayError> {
        let names = config().bus.nodes;
        replay_can(
            bus,
            &names,
            frames,
            speed,
            quiet,
            std::future::pending(),
            &mut Silent,
        )
        .await
    }

    /// The stack on the in-memory hub, real-time SYNC on tokio's paused clock, both axes
    /// moving; recorded from the bus for `seconds`.
    async fn record_moving_stack(path: &std::path::Path, seconds: u64) -> CanRecordingReport {
        let cfg = config();
        let sys = RunningSystem::spawn(
            cfg.node_plan(false, None).expect("plan"),
            cfg.plant_sim(torus_config::Plant::Paper)
                .expect("plant")
                .shared(),
        );
        let ids = cfg.bus.nodes;
        let mut tool = sys.tool(ids.tool).expect("tool");
        let mut bus = sys.attach().expect("bus");
        tool.enable(AxisMask::BOTH, Duration::from_secs(5))
            .await
            .expect("enabled");
        for (axis, value) in [(0, 2.0), (1, -1.0)] {
            tool.send(Message::Setpoint {
                node: ids.axis(axis).controller,
                mode: SetpointMode::Velocity,
                seq: 1,
                value,
            })
            .await;
        }
        let bridge = cfg.bridge_config().expect("bridge config");
        let report = record_can(
            &mut bus,
            bridge,
            path,
            Some(Duration::from_secs(seconds)),
            std::future::pending(),
            &mut Silent,
        )
        .await
        .expect("recorded");
        let _ = sys.shutdown().await;
        report
    }

    #[tokio::test(start_paused = true)]
    async fn a_bus_recording_holds_every_frame_and_the_telemetry_decoded() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bus.mcap");
        let report = record_moving_stack(&path, 3).await;
        assert_eq!(report.lost, 0, "{report:?}");
        let topics = &report.recording.topics;
        assert_eq!(topics[FRAMES_TOPIC], report.frames);
        // 100 Hz SYNC over 3 s: some 300 reports an axis (the bridge's telemetry_every).
        for axis in ["ascension", "declination"] {
            let n = topics[&format!("/axis/{axis}/state")];
            assert!((250..=310).contains(&n), "{axis}: {n} states");
        }
        assert!(topics["/mount/status"] >= 2, "{topics:?}");
        let bytes = std::fs::read(&path).expect("file");
        // The frames: every one a valid frame, times from the bus's clock (3 s of them).
        let content = load_replay(&bytes).expect("replayable");
        assert_eq!(content.frames.len() as u64, report.frames);
        let span = content.frames.last().expect("last").0 - content.frames[0].0;
        assert!((2.9e9..=3.0e9).contains(&(span as f64)), "{span} ns");
        let mut sync_text = 0;
        read_messages(&bytes, &mut |m| {
            if m.topic == FRAMES_TOPIC && m.data.windows(6).any(|w| w == b"\"Sync ") {
                sync_text += 1;
            }
        })
        .expect("read");
        assert!(
            sync_text >= 290,
            "decoded frames name their message: {sync_text}"
        );
        // The telemetry: both axes moving as commanded.
        let axes = read_axes(&bytes).expect("axes");
        let last = |i: usize| axes.axes[i].states.last().expect("states").clone();
        assert!((last(0).velocity_deg_s - 2.0).abs() < 0.2, "{:?}", last(0));
        assert!((last(1).velocity_deg_s + 1.0).abs() < 0.2, "{:?}", last(1));
    }

    #[tokio::test(start_paused = true)]
    async fn a_replay_onto_a_quiet_bus_reproduces_the_recorded_telemetry() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bus.mcap");
        record_moving_stack(&path, 2).await;
        let bytes = std::fs::read(&path).expect("file");
        let content = load_replay(&bytes).expect("replayable");
        let recorded = read_axes(&bytes).expect("axes");

        // Onto a fresh hub, with a recorder listening: the same telemetry comes out.
        let cfg = config();
        let hub = MemoryHub::new(8192);
        let mut player = hub.attach();
        let mut listener = hub.attach();
        let again = dir.path().join("again.mcap");
        let bridge = cfg.bridge_config().expect("bridge config");
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let recorder = tokio::spawn({
            let again = again.clone();
            async move {
                let stop = async {
                    let _ = stop_rx.await;
                };
                record_can(&mut listener, bridge, &again, None, stop, &mut Silent).await
            }
        });
        let played = replay(&mut player, &content.frames, 1.0, Duration::from_secs(1))
            .await
            .expect("replayed");
        assert_eq!(played.sent, content.frames.len() as u64);
        assert!(!played.interrupted);
        // The paused clock moves on only once every task is idle: after this, the recorder has
        // read everything that was sent.
        tokio::time::sleep(Duration::from_millis(10)).await;
        let _ = stop_tx.send(());
        let rerecorded = recorder.await.expect("task").expect("recorded");
        assert_eq!(rerecorded.frames, played.sent);
        let replayed = read_axes(&std::fs::read(&again).expect("file")).expect("axes");
        for i in 0..2 {
            assert_eq!(replayed.axes[i], recorded.axes[i], "axis {i}");
        }
        // Paced as recorded: 2 s of frames took 2 s (of tokio's clock) after the quiet second.
        assert!((played.span_s - 2.0).abs() < 0.02, "{played:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_replay_among_live_nodes_is_refused_and_stops_when_one_appears() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bus.mcap");
        record_moving_stack(&path, 1).await;
        let content = load_replay(&std::fs::read(&path).expect("file")).expect("replayable");
        let cfg = config();

        // A running stack on the bus: refused before a frame is sent.
        let sys = RunningSystem::spawn(
            cfg.node_plan(false, None).expect("plan"),
            cfg.plant_sim(torus_config::Plant::Paper)
                .expect("plant")
                .shared(),
        );
        let mut player = sys.attach().expect("bus");
        let e = replay(&mut player, &content.frames, 1.0, Duration::from_secs(2))
            .await
            .expect_err("live nodes");
        let text = e.to_string();
        assert!(text.contains("a live node is on memory"), "{text}");
        let _ = sys.shutdown().await;

        // A quiet bus where a node speaks up mid-replay: the replay stops there.
        let hub = MemoryHub::new(8192);
        let mut player = hub.attach();
        let mut node = hub.attach();
        let intruder = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(1500)).await;
            // Any frame of node 5's (its heartbeat's id).
            let f = RawFrame::new(5 << 5 | 0x03, &[0; 8]).expect("frame");
            node.send(f).await.expect("send");
            node
        });
        let e = replay(&mut player, &content.frames, 1.0, Duration::from_secs(1))
            .await
            .expect_err("a node appeared");
        assert!(e.to_string().contains("from node 5"), "{e}");
        let _ = intruder.await;

        // Nothing to put on a bus in a Zenoh recording; a nonsense speed.
        let e = replay(&mut player, &[], 1.0, Duration::ZERO)
            .await
            .expect_err("no frames");
        assert!(e.to_string().contains("--zenoh"), "{e}");
        let e = replay(&mut player, &content.frames, 0.0, Duration::ZERO)
            .await
            .expect_err("speed");
        assert!(e.to_string().contains("--speed"), "{e}");
    }
}
