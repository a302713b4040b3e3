//! Abuse on the campus link, survived: while `torus sim` runs the paper's steps in real time, a
//! client floods the bridge with 10 000 bad setpoints and garbage payloads a second, and 200
//! other client sessions watch the mount's status. The loop's figures are those of a run with
//! no network at all, a watcher keeps receiving every axis's telemetry without gaps, every
//! session keeps receiving status, the bridge's memory stays bounded and its counters say what
//! it refused.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use common::STEPS;
use serde_json::Value;
use torus_bridge::zenoh;

const PORT: u16 = 47_976;
/// Seconds of flooding once the crowd is connected: `TORUS_FLOOD_S`, 60 by default
/// (`scripts/test` runs 20; docs/testing.md names the long run).
fn flood_s() -> u64 {
    std::env::var("TORUS_FLOOD_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .filter(|&s| s > 0)
        .unwrap_or(60)
}
const FLOOD_PER_S: u64 = 10_000;
const SESSIONS: usize = 200;

fn rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap_or_default()
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .unwrap_or(0)
}

async fn session(ep: &str) -> zenoh::Session {
    let c = torus_bridge::zenoh_config("client", &[], &[ep.to_string()], None).expect("config");
    torus_bridge::open(c).await.expect("session")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_of_bad_setpoints_and_garbage_and_200_sessions_leave_the_loop_and_telemetry_alone()
{
    let dir = tempfile::tempdir().expect("tempdir");
    let flood_s = flood_s();
    // The sim outlasts the crowd's connecting and the flood.
    let duration = (flood_s + 15).to_string();
    let duration = duration.as_str();
    let base = common::sim_without_network(duration);

    let ep = format!("tcp/127.0.0.1:{PORT}");
    let mut args = vec!["--json", "--duration", duration, "--zenoh-listen", &ep];
    args.extend(["--no-alpaca", "--no-lx200", "--no-indi", "--no-web"]);
    args.extend(common::SAME_PLANT);
    args.extend(STEPS);
    let mut sim = common::sim_command(dir.path(), &args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sim");
    let mut lines = BufReader::new(sim.stderr.take().expect("stderr")).lines();
    loop {
        match lines.next() {
            Some(Ok(l)) if l.contains("Zenoh bridge") => break,
            Some(Ok(_)) => {}
            other => panic!("sim ended before its bridge came up: {other:?}"),
        }
    }
    let errors = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>());

    // A watcher for the whole run (into a file, so it never blocks on a pipe).
    let watch_log = dir.path().join("watch.jsonl");
    let mut watch = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "client",
            "watch",
            "--json",
            "--count",
            "100000",
            "--connect",
            &ep,
        ])
        .stdout(std::fs::File::create(&watch_log).expect("watch log"))
        .stderr(Stdio::null())
        .spawn()
        .expect("watch");

    // The crowd: 200 sessions, each watching the mount's status (10 a second).
    let mut crowd = Vec::new();
    let heard: Vec<Arc<AtomicU64>> = (0..SESSIONS).map(|_| Arc::default()).collect();
    for h in &heard {
        let s = session(&ep).await;
        let h = h.clone();
        let sub = s
            .declare_subscriber("torus/mount/status")
            .callback(move |_| {
                h.fetch_add(1, Ordering::Relaxed);
            })
            .await
            .expect("subscriber");
        crowd.push((s, sub));
    }

    // The flood: setpoints the bridge must refuse (far beyond the limits), and garbage on
    // every key it listens to, 10 000 a second.
    let flooder = session(&ep).await;
    let rss_before = rss_kib(sim.id());
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    let keys = [
        "torus/axis/ascension/setpoint",
        "torus/axis/declination/setpoint",
        "torus/mount/command",
        "torus/mount/telescope/command",
    ];
    let bad_setpoint =
        torus_bridge::setpoint_payload(torus_protocol::can::SetpointMode::Velocity, 1e6);
    let mut sent = 0u64;
    let mut garbage = 0x9E37_79B9_u64;
    for _ in 0..flood_s * 1000 {
        tick.tick().await;
        for k in 0..FLOOD_PER_S / 1000 {
            let key = keys[(sent % keys.len() as u64) as usize];
            let payload = if k % 2 == 0 && key.ends_with("setpoint") {
                bad_setpoint.clone()
            } else {
                garbage ^= garbage << 13;
                garbage ^= garbage >> 7;
                garbage ^= garbage << 17;
                garbage.to_le_bytes()[..1 + (garbage % 8) as usize].to_vec()
            };
            if flooder.put(key, payload).await.is_ok() {
                sent += 1;
            }
        }
    }
    let rss_after = rss_kib(sim.id());
    // What the bridge says it refused, while it runs.
    let (ok, out, err) = common::torus(&["client", "status", "--json", "--connect", &ep]);
    assert!(ok, "status: {err}");
    let status: Value = serde_json::from_str(&out).expect("status json");
    let bridge = &status["torus/config/status"]["bridge"];

    let out = sim.wait_with_output().expect("sim output");
    let log = errors.join().unwrap_or_default();
    assert!(out.status.success(), "sim failed: {}", log.join("\n"));
    let run: Value = serde_json::from_slice(&out.stdout).expect("sim json");
    let _ = watch.kill();
    let _ = watch.wait();

    eprintln!(
        "flood: {sent} messages in {flood_s} s; bridge: {bridge}; sim RSS {rss_before} → {rss_after} KiB"
    );
    assert!(
        sent >= flood_s * FLOOD_PER_S * 9 / 10,
        "the flood was {sent}"
    );
    // Counted, not acted on: refused setpoints and malformed payloads.
    let refused =
        bridge["rejected"].as_u64().unwrap_or(0) + bridge["malformed"].as_u64().unwrap_or(0);
    assert!(
        refused > sent / 4,
        "the bridge counted {refused} of {sent}: {bridge}"
    );
    assert_eq!(
        bridge["accepted"].as_u64(),
        Some(0),
        "a flooded setpoint applied: {bridge}"
    );
    // Refusals coalesce into a status every 50 ms: nothing the bridge publishes was dropped.
    assert_eq!(bridge["publish_dropped"].as_u64(), Some(0), "{bridge}");
    // Bounded memory: the flood queues nothing without end.
    assert!(
        rss_after < rss_before + 64 * 1024,
        "the sim grew from {rss_before} to {rss_after} KiB under the flood"
    );
    common::assert_loop_undisturbed(&run, &base);
    // Telemetry went on through it: no gap in either axis's states.
    let mut times: [Vec<f64>; 2] = Default::default();
    for v in std::fs::read_to_string(&watch_log)
        .expect("watch log")
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
    {
        let axis = match v["axis"].as_str() {
            Some("ascension") => 0,
            Some("declination") => 1,
            _ => continue,
        };
        if let Some(t) = v["time_s"].as_f64() {
            times[axis].push(t);
        }
    }
    for (axis, t) in times.iter().enumerate() {
        let gap = t.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);
        assert!(t.len() > 1000, "axis {axis}: {} states", t.len());
        assert!(gap < 0.25, "axis {axis}: telemetry stopped for {gap:.3} s");
    }
    // And every one of the crowd heard the status all along.
    let least = heard
        .iter()
        .map(|h| h.load(Ordering::Relaxed))
        .min()
        .unwrap_or(0);
    assert!(
        least >= flood_s * 10 * 8 / 10,
        "a session heard only {least} statuses"
    );
    drop(crowd);
}
