//! The campus deployment across three network namespaces joined by veth pairs:
//!
//! ```text
//!   mount (stack + bridge) ── 10.77.1.0/24 ── server (router) ── 10.77.2.0/24 ── campus (client)
//! ```
//!
//! The link is the shipped one: the router's TLS door with mutual TLS, certificates from
//! `torus certs`, the bridge and the campus client each with their own certificate and user.
//! Telemetry reaches the campus client through the router; cutting the campus link leaves the
//! control loop's figures exactly as in a run without any network; when the link returns,
//! telemetry resumes to the same client without restarting anything. Needs root (`ip netns`):
//! `#[ignore]`d, so that elsewhere it shows as ignored; `scripts/test` runs it where it can.

mod common;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{STEPS, bridge_tls_file, campus_pki, campus_router_file, spawn_until, tolerant};

use serde_json::Value;

struct Namespaces(Vec<String>);

impl Drop for Namespaces {
    fn drop(&mut self) {
        for n in &self.0 {
            let _ = Command::new("ip")
                .args(["netns", "pids", n])
                .output()
                .map(|o| {
                    for pid in String::from_utf8_lossy(&o.stdout).split_whitespace() {
                        let _ = Command::new("kill").args(["-9", pid]).status();
                    }
                });
            let _ = Command::new("ip").args(["netns", "del", n]).status();
        }
    }
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip");
    assert!(
        out.status.success(),
        "ip {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn in_ns(ns: &str, args: &[&str]) -> Command {
    let mut c = Command::new("ip");
    c.args(["netns", "exec", ns, env!("CARGO_BIN_EXE_torus")])
        .args(args);
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

#[test]
#[ignore = "needs root and network namespaces (ip netns): scripts/test runs it"]
fn campus_link_loss_does_not_disturb_the_loop_and_telemetry_resumes() {
    let tag = std::process::id() % 10_000;
    let (mount, server, campus) = (
        format!("tmount{tag}"),
        format!("tserver{tag}"),
        format!("tcampus{tag}"),
    );
    let probe = Command::new("ip")
        .args(["netns", "add", &mount])
        .output()
        .expect("ip");
    assert!(
        probe.status.success(),
        "cannot create network namespaces (root needed): {}",
        String::from_utf8_lossy(&probe.stderr)
    );
    let _guard = Namespaces(vec![mount.clone(), server.clone(), campus.clone()]);
    ip(&["netns", "add", &server]);
    ip(&["netns", "add", &campus]);
    let (ms_m, ms_s, sc_s, sc_c) = (
        format!("vm{tag}"),
        format!("vs{tag}"),
        format!("vc{tag}"),
        format!("vk{tag}"),
    );
    ip(&["link", "add", &ms_m, "type", "veth", "peer", "name", &ms_s]);
    ip(&["link", "add", &sc_s, "type", "veth", "peer", "name", &sc_c]);
    ip(&["link", "set", &ms_m, "netns", &mount]);
    ip(&["link", "set", &ms_s, "netns", &server]);
    ip(&["link", "set", &sc_s, "netns", &server]);
    ip(&["link", "set", &sc_c, "netns", &campus]);
    for (ns, dev, addr) in [
        (&mount, &ms_m, "10.77.1.1/24"),
        (&server, &ms_s, "10.77.1.2/24"),
        (&server, &sc_s, "10.77.2.2/24"),
        (&campus, &sc_c, "10.77.2.1/24"),
    ] {
        ip(&["-n", ns, "addr", "add", addr, "dev", dev]);
        ip(&["-n", ns, "link", "set", dev, "up"]);
        ip(&["-n", ns, "link", "set", "lo", "up"]);
    }

    let duration = "25";
    let base = common::sim_without_network(duration);

    // Server: the router, as shipped (TLS on 7448 for both its subnets, plain TCP on its own
    // loopback only). Mount: the stack in real time, its bridge a client of the router over
    // TLS. Campus clients need the router up (the bridge does not: it retries).
    let dir = tempfile::tempdir().expect("tempdir");
    let tls = campus_pki(dir.path(), &["10.77.1.2", "10.77.2.2"]);
    let router_file = campus_router_file(dir.path(), &tls, "tls/0.0.0.0:7448", 7447);
    let router = spawn_until(
        in_ns(
            &server,
            &[
                "router",
                "--zenoh-config",
                router_file.to_str().expect("utf8"),
            ],
        ),
        "router listening",
    );
    let bridge_file = bridge_tls_file(dir.path(), &tls);
    // A peer that connects to the router: it comes up without the router and keeps
    // retrying (a Zenoh client would refuse to start without one). Supervision is widened
    // beyond this host's scheduler stalls: the test is about the network.
    let mut cfg = tolerant();
    cfg.bridge.listen.clear();
    cfg.bridge.connect = vec!["tls/10.77.1.2:7448".into()];
    cfg.bridge.zenoh_config = Some(bridge_file.clone());
    let cfg_file = torus_testing::write_config(dir.path(), &cfg);
    let sim = in_ns(
        &mount,
        &[
            "--config",
            cfg_file.to_str().expect("utf8"),
            "sim",
            "--json",
            "--duration",
            duration,
            STEPS[0],
            STEPS[1],
            STEPS[2],
            STEPS[3],
            common::SAME_PLANT[0],
            common::SAME_PLANT[1],
        ],
    )
    .stdout(Stdio::piped())
    .stderr(std::fs::File::create(dir.path().join("sim.err")).expect("sim log"))
    .spawn()
    .expect("sim");

    // Campus: one watcher for the whole run, across the cut (into a file: a pipe nobody reads
    // would fill and stall it).
    let watch_log = dir.path().join("watch.jsonl");
    let watch = in_ns(
        &campus,
        &[
            "client",
            "watch",
            "--json",
            "--count",
            "4400",
            "--connect",
            "tls/10.77.2.2:7448",
            "--user",
            "observer",
        ],
    )
    .env("TORUS_PASSWORD", "w-secret")
    .env("TORUS_ZENOH_CA", tls.join("ca.pem"))
    .env("TORUS_ZENOH_CERT", tls.join("observer.pem"))
    .env("TORUS_ZENOH_KEY", tls.join("observer.key"))
    .stdout(std::fs::File::create(&watch_log).expect("watch log"))
    .stderr(Stdio::null())
    .spawn()
    .expect("watch");

    // Cut the campus link 8 s in, for 4 s.
    let t0 = Instant::now();
    std::thread::sleep(Duration::from_secs(8));
    ip(&["-n", &server, "link", "set", &sc_s, "down"]);
    std::thread::sleep(Duration::from_secs(4));
    ip(&["-n", &server, "link", "set", &sc_s, "up"]);
    let cut_end = t0.elapsed().as_secs_f64();

    let sim = sim.wait_with_output().expect("sim output");
    assert!(
        sim.status.success(),
        "sim failed: {}",
        std::fs::read_to_string(dir.path().join("sim.err")).unwrap_or_default()
    );
    let run: Value = serde_json::from_slice(&sim.stdout).expect("sim json");
    drop(router);
    // The watcher stops at its count or when the sessions go away; give it a moment.
    let mut watch = watch;
    let deadline = Instant::now() + Duration::from_secs(10);
    while watch.try_wait().ok().flatten().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let _ = watch.kill();
    let _ = watch.wait();
    let times: Vec<f64> = std::fs::read_to_string(&watch_log)
        .expect("watch log")
        .lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter_map(|v| v["time_s"].as_f64())
        .collect();

    common::assert_loop_undisturbed(&run, &base);
    for d in run["nodes"]["drivers"].as_array().expect("drivers") {
        // A scheduler stall makes a few commands late (refused as stale, counted); the
        // network never should make many.
        let late = d["stale_while_enabled"].as_u64().unwrap_or(u64::MAX);
        assert!(late <= 25, "cycles went uncommanded: {d}");
    }
    // Telemetry reached the campus before the cut and again after it, on the same session.
    let first = times.first().copied().unwrap_or(f64::NAN);
    let last = times.iter().copied().fold(f64::NAN, f64::max);
    eprintln!(
        "{} states at the campus, stack time {first:.2}…{last:.2} s; link back at {cut_end:.1} s wall",
        times.len()
    );
    assert!(times.len() > 500, "too little telemetry: {}", times.len());
    assert!(
        times.iter().any(|t| *t > 16.0),
        "no telemetry after the link came back (last {last})"
    );
}
