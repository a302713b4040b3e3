//! Scaffolding shared by the tests that run `torus` processes on a network.
#![allow(dead_code)] // each test binary uses its own part of this

use std::process::Command;

#[allow(unused_imports)] // as the rest: each test binary uses its own part
pub use torus_testing::{KillOnDrop, TorusConfig, spawn_logged, spawn_until, tolerant};

/// `torus --config DIR/torus.toml sim ARGS` from the package root, on the
/// [`tolerant`] configuration (written into `dir`), not yet started.
pub fn sim_command(dir: &std::path::Path, args: &[&str]) -> Command {
    let cfg = torus_testing::write_config(dir, &tolerant());
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
    cmd.args(["--config", cfg.to_str().expect("utf8"), "sim"])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    cmd
}

/// Run `torus ARGS` from the package root: (success, stdout, stderr).
pub fn torus(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run torus");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `torus ARGS` that must succeed and print one JSON document.
pub fn json(args: &[&str]) -> serde_json::Value {
    let (ok, out, err) = torus(args);
    assert!(ok, "torus {args:?} failed: {err}");
    serde_json::from_str(&out).unwrap_or_else(|e| panic!("torus {args:?}: bad JSON ({e}): {out}"))
}

/// The campus deployment on loopback: `torus router` on plain TCP `port` (its loopback door
/// only) with the shipped configuration (`config/zenoh/router.json5`: user/password
/// authentication and its ACL) and a
/// dictionary of `bridge`, `operator` (o-secret) and `observer` (w-secret); the router's
/// configuration file is `dir/router.json5`.
pub fn campus_router(dir: &std::path::Path, port: u16) -> KillOnDrop {
    let users = dictionary(dir);
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/zenoh/router.json5"
    ))
    .expect("router config");
    let router_cfg = shipped.replace("/etc/torus/zenoh-users", users.to_str().expect("utf8"));
    assert_ne!(router_cfg, shipped);
    let router_file = dir.join("router.json5");
    std::fs::write(&router_file, router_cfg).expect("write");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
    cmd.args([
        "router",
        "--zenoh-config",
        router_file.to_str().expect("utf8"),
    ])
    .args(["--listen", &format!("tcp/127.0.0.1:{port}")]);
    spawn_until(cmd, "router listening")
}

/// The campus's certificates in `dir/tls`, made by `torus certs` as a deployment would: the CA,
/// the router's (for `hosts`), and one each for the bridge, an operator and an observer.
pub fn campus_pki(dir: &std::path::Path, hosts: &[&str]) -> std::path::PathBuf {
    let tls = dir.join("tls");
    let d = tls.to_str().expect("utf8");
    let mut router = vec!["certs", "issue", "router", "--dir", d];
    for h in hosts {
        router.extend(["--host", h]);
    }
    for args in [
        vec!["certs", "ca", "--dir", d],
        router,
        vec!["certs", "issue", "bridge", "--dir", d],
        vec!["certs", "issue", "operator", "--dir", d],
        vec!["certs", "issue", "observer", "--dir", d],
    ] {
        let (ok, _, err) = torus(&args);
        assert!(ok, "torus {args:?}: {err}");
    }
    tls
}

/// The shipped router configuration (`config/zenoh/router.json5`) as deployed on loopback: its
/// certificates from `tls` ([`campus_pki`]), the dictionary of [`campus_router`], its TLS door
/// on `tls_port` and its plain loopback door on `tcp_port`. Listens where the file says.
pub fn campus_router_tls(
    dir: &std::path::Path,
    tls: &std::path::Path,
    tls_listen: &str,
    tcp_port: u16,
) -> KillOnDrop {
    let router_file = campus_router_file(dir, tls, tls_listen, tcp_port);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
    cmd.args([
        "router",
        "--zenoh-config",
        router_file.to_str().expect("utf8"),
    ]);
    spawn_until(cmd, "router listening")
}

/// The file [`campus_router_tls`] runs the router on: `dir/router.json5`.
pub fn campus_router_file(
    dir: &std::path::Path,
    tls: &std::path::Path,
    tls_listen: &str,
    tcp_port: u16,
) -> std::path::PathBuf {
    let users = dictionary(dir);
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/zenoh/router.json5"
    ))
    .expect("router config");
    let router_cfg = shipped
        .replace("/etc/torus/zenoh-users", users.to_str().expect("utf8"))
        .replace("/etc/torus/tls", tls.to_str().expect("utf8"))
        .replace("tls/0.0.0.0:7448", tls_listen)
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{tcp_port}"));
    assert!(router_cfg.contains(tls_listen) && !router_cfg.contains("\"/etc/torus"));
    let router_file = dir.join("router.json5");
    std::fs::write(&router_file, router_cfg).expect("write");
    router_file
}

/// The bridge's Zenoh file for a TLS router: the shipped example
/// (`config/zenoh/bridge.example.json5`) with the certificates from `tls` and the password of
/// [`campus_router`]'s dictionary.
pub fn bridge_tls_file(dir: &std::path::Path, tls: &std::path::Path) -> std::path::PathBuf {
    let shipped = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/zenoh/bridge.example.json5"
    ))
    .expect("bridge example");
    let text = shipped
        .replace("/etc/torus/tls", tls.to_str().expect("utf8"))
        .replace("change-me-bridge", "b-secret");
    assert!(!text.contains("\"/etc/torus") && text.contains("b-secret"));
    let f = dir.join("bridge.json5");
    std::fs::write(&f, text).expect("write");
    f
}

/// `dir/users`: `bridge` (b-secret), `operator` (o-secret), `observer` (w-secret), mode 0600.
fn dictionary(dir: &std::path::Path) -> std::path::PathBuf {
    let users = dir.join("users");
    std::fs::write(
        &users,
        "bridge:b-secret\noperator:o-secret\nobserver:w-secret\n",
    )
    .expect("users");
    // As a dictionary must be: the dashboard refuses one others may read.
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    }
    users
}

/// `torus sim ARGS` whose bridge is a client of the [`campus_router`] on `port`, logged in as
/// `bridge`, with no endpoint of its own; not yet started.
pub fn sim_through_router(dir: &std::path::Path, port: u16, args: &[&str]) -> Command {
    let bridge_auth = dir.join("bridge.json5");
    std::fs::write(
        &bridge_auth,
        r#"{ transport: { auth: { usrpwd: { user: "bridge", password: "b-secret" } } } }"#,
    )
    .expect("write");
    sim_connecting(dir, &format!("tcp/127.0.0.1:{port}"), &bridge_auth, args)
}

/// `torus sim ARGS` whose bridge is a Zenoh client of the router at `endpoint` with its
/// Zenoh settings (credentials, TLS) from `bridge_file`; not yet started.
pub fn sim_connecting(
    dir: &std::path::Path,
    endpoint: &str,
    bridge_file: &std::path::Path,
    args: &[&str],
) -> Command {
    let mut cfg = tolerant();
    cfg.bridge.mode = "client".into();
    cfg.bridge.listen.clear();
    cfg.bridge.connect = vec![endpoint.to_string()];
    cfg.bridge.zenoh_config = Some(bridge_file.to_path_buf());
    let cfg_file = torus_testing::write_config(dir, &cfg);
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
    cmd.args(["--config", cfg_file.to_str().expect("utf8"), "sim"])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    cmd
}

/// Read `file` with Python's mcap: per topic its encodings and count, the chunk compressions,
/// whether the summary is there, and the last message of each topic.
pub fn mcap_read_back(file: &std::path::Path) -> serde_json::Value {
    let script = r#"
import json, sys
from mcap.reader import make_reader
with open(sys.argv[1], "rb") as f:
    r = make_reader(f)
    s = r.get_summary()
    out = {"summary": s is not None, "topics": {}, "compression": [], "last": {}}
    if s is not None:
        out["compression"] = sorted({c.compression for c in s.chunk_indexes})
        for c in s.channels.values():
            out["topics"][c.topic] = {
                "message_encoding": c.message_encoding,
                "schema_encoding": s.schemas[c.schema_id].encoding,
                "schema": json.loads(s.schemas[c.schema_id].data),
                "count": s.statistics.channel_message_counts.get(c.id, 0),
            }
    for schema, channel, message in r.iter_messages():
        out["last"][channel.topic] = json.loads(message.data)
    print(json.dumps(out))
"#;
    // The VM's tests are handed the interpreter that has the packages.
    let python = std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into());
    let out = Command::new(python)
        .args(["-c", script, file.to_str().expect("utf8")])
        .output()
        .expect("python3");
    assert!(
        out.status.success(),
        "python mcap (pip install mcap==1.6.0): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON")
}

/// `torus sim`'s scripted steps (it starts parked without them): both axes 10 °/s from rest.
pub const STEPS: [&str; 4] = [
    "--setpoint",
    "ascension:velocity:10",
    "--setpoint",
    "declination:velocity:10",
];

/// The reference for tests about the network: [`STEPS`] for `duration` s with no network at
/// all (stepped SYNC gives the same trajectory as real time, so it takes a moment); its JSON.
/// The plant of every run compared with [`sim_without_network`]'s: the paper's, because the
/// twin's wind and periodic error run on the plant's clock, so a step that starts a few cycles
/// later (real time against stepped) meets other gusts.
pub const SAME_PLANT: [&str; 2] = ["--plant", "paper"];

pub fn sim_without_network(duration: &str) -> serde_json::Value {
    let base = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "sim",
            "--fast",
            "--no-bridge",
            "--json",
            "--duration",
            duration,
        ])
        .args(SAME_PLANT)
        .args(STEPS)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("baseline sim");
    assert!(base.status.success());
    serde_json::from_slice(&base.stdout).expect("baseline json")
}

/// The loop did not notice the network: no controller or driver faulted, and the step figures
/// of `run` are those of `base` ([`sim_without_network`]), within what separates any two runs
/// of `torus sim` (the cycle the setpoint lands on relative to the encoder's counts: ±1 point
/// of %OS, a few periods).
pub fn assert_loop_undisturbed(run: &serde_json::Value, base: &serde_json::Value) {
    for c in run["nodes"]["controllers"].as_array().expect("controllers") {
        assert!(c["fault"].is_null(), "a controller faulted: {c}");
    }
    for d in run["nodes"]["drivers"].as_array().expect("drivers") {
        assert!(d["fault"].is_null(), "a driver faulted: {d}");
    }
    let figures = |v: &serde_json::Value| -> Vec<(String, f64, f64, f64)> {
        v["axes"]
            .as_array()
            .expect("axes")
            .iter()
            .map(|a| {
                (
                    a["axis"].as_str().unwrap_or("").to_string(),
                    a["tss_s"].as_f64().unwrap_or(f64::NAN),
                    a["overshoot_pct"].as_f64().unwrap_or(f64::NAN),
                    a["u_max_hz"].as_f64().unwrap_or(f64::NAN),
                )
            })
            .collect()
    };
    for ((axis, tss, os, umax), (_, tss0, os0, umax0)) in
        figures(run).into_iter().zip(figures(base))
    {
        assert!((os - os0).abs() <= 1.5, "{axis}: %OS {os} vs {os0}");
        assert!(
            (umax - umax0).abs() <= 5000.0,
            "{axis}: u_max {umax} vs {umax0}"
        );
        if tss.is_finite() && tss0.is_finite() {
            assert!(
                (tss - tss0).abs() <= 0.05 + 1e-9,
                "{axis}: tss {tss} vs {tss0}"
            );
        }
    }
}
