//! MCAP recordings from Zenoh: `torus record --mcap` of a running `torus sim`, read back by
//! Python's `mcap` package (the reference reader, PyPI): the channels, their JSON schemas, zstd
//! chunks, the counts and the values; a refused setpoint in `/refusals`; and a recording
//! stopped with Ctrl-C (SIGINT) is a finished file, summary and all.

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
