//! The Zenoh bridge end to end: `torus sim` (the stack with its bridge) in one process, clients
//! in others (`torus client …`) and a raw Zenoh session here, over loopback TCP.

mod common;

use std::process::Command;
use std::time::Duration;

use common::{KillOnDrop, campus_router, sim_command, sim_through_router, spawn_until};

use serde_json::Value;
use torus_bridge::zenoh;
use torus_protocol::can::{SetpointMode, TelescopeState};
use torus_protocol::remote::{MountStatusMsg, Payload, TelescopeStatusMsg};

/// The stack in real time with its bridge on `port`, once the bridge says it listens.
fn sim(port: u16, dir: &std::path::Path) -> KillOnDrop {
    let cmd = sim_command(
        dir,
        &[
            "--duration",
            "120",
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--setpoint",
            "ascension:velocity:2",
            "--setpoint",
            "declination:velocity:-1",
        ],
    );
    spawn_until(cmd, "Zenoh bridge listening")
}

fn client(port: u16, args: &[&str]) -> (bool, String, String) {
    client_as(port, None, args)
}

/// `torus client ARGS --connect … --json`, logged in as `user` (name, password) if given.
fn client_as(port: u16, user: Option<(&str, &str)>, args: &[&str]) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torus"));
    c.arg("client")
        .args(args)
        .args(["--connect", &format!("tcp/127.0.0.1:{port}"), "--json"])
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    if let Some((u, p)) = user {
        c.args(["--user", u]).env("TORUS_PASSWORD", p);
    }
    let out = c.output().expect("torus client");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The first mount status within 10 s for which `pred` holds.
async fn status_where(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    what: &str,
    pred: impl Fn(&MountStatusMsg) -> bool,
) -> MountStatusMsg {
    tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let sample = sub.recv_async().await.expect("status");
            if let Ok(m) = MountStatusMsg::decode(&sample.payload().to_bytes())
                && pred(&m)
            {
                return m;
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("no mount status {what} within 10 s"))
}

/// `python3 -m torus_client ARGS`: the Python package (clients/python) from the source tree,
/// as `pip install clients/python` installs it.
fn python_client(args: &[&str]) -> std::process::Output {
    let python = std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into());
    Command::new(python)
        .args(["-m", "torus_client"])
        .args(args)
        .env(
            "PYTHONPATH",
            concat!(env!("CARGO_MANIFEST_DIR"), "/clients/python"),
        )
        .output()
        .expect("python3")
}

fn json(s: &str) -> Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("bad JSON ({e}): {s}"))
}

async fn session(port: u16) -> zenoh::Session {
    let c = torus_bridge::zenoh_config("client", &[], &[format!("tcp/127.0.0.1:{port}")], None)
        .expect("config");
    torus_bridge::open(c).await.expect("session")
}

/// Telemetry of both axes reaches a client; a valid setpoint is applied (the axis' setpoint
/// in its state changes); an out-of-limit one and a malformed payload are refused with a reason
/// on mount/status and never applied; every node has a liveliness token; the queryables answer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bridge_publishes_telemetry_and_applies_only_valid_setpoints() {
    let port = 47_851;
    let dir = tempfile::tempdir().expect("tempdir");
    let _sim = sim(port, dir.path());

    let (ok, out, err) = client(port, &["watch", "--count", "40"]);
    assert!(ok, "watch failed: {err}");
    let states: Vec<Value> = out.lines().map(json).collect();
    assert_eq!(states.len(), 40);
    for axis in ["ascension", "declination"] {
        assert!(states.iter().any(|s| s["axis"] == axis), "no {axis} state");
    }
    // Without --json and with stderr not a terminal: plain lines, no carriage returns.
    let plain = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(["client", "watch", "--count", "150"])
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .output()
        .expect("torus client watch");
    let lines = String::from_utf8_lossy(&plain.stderr).into_owned();
    assert!(plain.status.success(), "{lines}");
    assert!(!lines.contains('\r'), "{lines:?}");
    assert!(
        lines
            .lines()
            .any(|l| l.starts_with("RA") && l.contains("°/s")),
        "{lines}"
    );
    // The windowed rate of an axis running at 2 °/s (the setpoint), with no faults. The sim
    // applies --setpoint once the nodes are up, which a loaded host delays past the reads
    // above: read on until the axis runs (a bounded number of reads).
    let mut last = Value::Null;
    for _ in 0..30 {
        let (ok, out, err) = client(port, &["watch", "--count", "40"]);
        assert!(ok, "watch failed: {err}");
        let states: Vec<Value> = out.lines().map(json).collect();
        last = states
            .iter()
            .rev()
            .find(|s| s["axis"] == "ascension" && s["rate_deg_s"].is_f64())
            .expect("a rate")
            .clone();
        if last["mode"] == "Velocity" && last["time_s"].as_f64().unwrap_or(0.0) > 1.0 {
            break;
        }
    }
    let rate = last["rate_deg_s"].as_f64().unwrap_or(f64::NAN);
    assert!((rate - 2.0).abs() < 0.1, "{last}");
    assert_eq!(last["fault_words"], "");

    let (ok, out, err) = client(
        port,
        &[
            "setpoint",
            "--axis",
            "declination",
            "--mode",
            "position",
            "--value",
            "30",
        ],
    );
    assert!(ok, "setpoint failed: {err} {out}");
    assert_eq!(json(&out)["verdict"], "accepted", "{out}");

    let (ok, out, _) = client(
        port,
        &[
            "setpoint",
            "--axis",
            "ascension",
            "--mode",
            "velocity",
            "--value",
            "1000",
        ],
    );
    assert!(!ok, "an out-of-limit setpoint must fail the command");
    let v = json(&out);
    assert_eq!(v["verdict"], "refused", "{out}");
    assert!(
        v["reason"].as_str().unwrap_or("").contains("exceeds"),
        "{out}"
    );

    // Malformed bytes straight from a Zenoh session: counted, refused with a reason.
    let s = session(port).await;
    let status = s
        .declare_subscriber("torus/mount/status")
        .await
        .expect("subscriber");
    s.put(
        "torus/axis/ascension/setpoint",
        vec![torus_protocol::remote::VERSION, 9, 9],
    )
    .await
    .expect("put");
    let refused = status_where(&status, "reporting the malformed payload", |m| {
        m.malformed >= 1
    })
    .await;
    assert!(
        refused
            .last_rejection
            .contains("torus/axis/ascension/setpoint"),
        "{refused:?}"
    );

    // The declination axis took the valid position setpoint; ascension kept its velocity.
    let mut latest = [None, None];
    let state = s
        .declare_subscriber("torus/axis/*/state")
        .await
        .expect("subscriber");
    tokio::time::timeout(Duration::from_secs(10), async {
        while latest.iter().any(Option::is_none) {
            let sample = state.recv_async().await.expect("state");
            if let Ok(m) =
                torus_protocol::remote::AxisStateMsg::decode(&sample.payload().to_bytes())
            {
                let i = usize::from(m.axis);
                latest[i] = Some(m);
            }
        }
    })
    .await
    .expect("states");
    // An undrained subscriber's queue fills at 200 states/s and then holds up the session.
    drop(state);
    let (asc, dec) = (
        latest[0].clone().expect("asc"),
        latest[1].clone().expect("dec"),
    );
    assert_eq!(
        dec.mode,
        SetpointMode::Position,
        "declination in position mode: {dec:?}"
    );
    assert_eq!(dec.setpoint, 30.0);
    assert_eq!(asc.mode, SetpointMode::Velocity, "{asc:?}");
    assert_eq!(
        asc.setpoint, 2.0,
        "the refused setpoints never reached the bus"
    );

    // One liveliness token per node heard on the bus.
    let replies = s
        .liveliness()
        .get("torus/node/*")
        .await
        .expect("liveliness");
    let mut names = Vec::new();
    while let Ok(Ok(r)) = tokio::time::timeout(Duration::from_secs(5), replies.recv_async()).await {
        if let Ok(sample) = r.result() {
            names.push(sample.key_expr().as_str().to_string());
        }
    }
    for n in [
        "ascension-encoder",
        "ascension-driver",
        "ascension-controller",
        "declination-controller",
        "sync",
    ] {
        assert!(
            names.iter().any(|k| k.ends_with(n)),
            "no token for {n}: {names:?}"
        );
    }

    // The Python client (eclipse-zenoh from PyPI; `.ci/run` installs it) decodes telemetry
    // and gets a setpoint accepted.
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = python_client(&["watch", "--connect", &ep, "--count", "5"]);
    assert!(
        out.status.success(),
        "python client watch failed (pip install eclipse-zenoh==1.10.2): {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(json)
        .collect();
    assert_eq!(lines.len(), 5);
    assert!(
        lines
            .iter()
            .all(|l| l["position_deg"].is_number() && l["state"].is_string())
    );
    let out = python_client(&[
        "setpoint",
        "--connect",
        &ep,
        "--axis",
        "declination",
        "--mode",
        "position",
        "--value",
        "20",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("accepted"),
        "{text} {}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (ok, out, err) = client(port, &["status"]);
    assert!(ok, "status failed: {err}");
    let v = json(&out);
    for k in [
        "torus/config/models",
        "torus/config/gains",
        "torus/config/config",
        "torus/config/status",
    ] {
        assert!(v.get(k).is_some(), "no {k} in {out}");
    }
    assert!(v["torus/config/models"]["ascension"]["gain"].is_number());

    // Mount commands: a malformed one is refused with its reason; an e-stop through Zenoh
    // latches both axes.
    s.put(
        "torus/mount/command",
        vec![torus_protocol::remote::VERSION, 7, 3],
    )
    .await
    .expect("put");
    let refused = status_where(&status, "refusing the malformed command", |m| {
        m.last_rejection.contains("torus/mount/command")
    })
    .await;
    assert!(refused.last_rejection.contains("command 7"), "{refused:?}");
    let (ok, out, err) = client(port, &["command", "estop"]);
    assert!(ok, "estop: {err} {out}");
    assert_eq!(json(&out)["verdict"], "accepted", "{out}");
    let (ok, out, err) = client(port, &["watch", "--count", "20"]);
    assert!(ok, "{err}");
    let last: Vec<Value> = out.lines().map(json).collect();
    for axis in ["ascension", "declination"] {
        let st = last
            .iter()
            .rev()
            .find(|s| s["axis"] == axis)
            .unwrap_or_else(|| panic!("no {axis} state"));
        assert_eq!(st["state"], "EStopped", "{axis} not e-stopped: {st}");
    }
}

/// The campus deployment on loopback: a real router (`torus router`) with user/password
/// authentication and the shipped ACL (`config/zenoh/router.json5`), the bridge connecting to
/// it as `bridge`. Observers read telemetry; their setpoints are dropped by the router and
/// never applied; a client without credentials cannot connect; operators' setpoints apply.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_authenticated_operators_can_command_through_the_router() {
    let port = 47_861;
    let dir = tempfile::tempdir().expect("tempdir");
    let router = campus_router(dir.path(), port);

    // The mount: the stack with its bridge as a client of the router, logged in as `bridge`.
    let cmd = sim_through_router(
        dir.path(),
        port,
        &[
            "--duration",
            "120",
            "--setpoint",
            "ascension:velocity:2",
            "--setpoint",
            "declination:velocity:1",
        ],
    );
    let mount = spawn_until(cmd, "Zenoh bridge");

    let as_user = |user: Option<(&str, &str)>, args: &[&str]| client_as(port, user, args);
    let observer = Some(("observer", "w-secret"));
    let operator = Some(("operator", "o-secret"));

    // Observers read telemetry through the router.
    let (ok, out, err) = as_user(observer, &["watch", "--count", "10"]);
    assert!(ok, "observer watch: {err}");
    assert_eq!(out.lines().count(), 10);

    // Passwords off the command line: from a file only its owner reads (a readable one is
    // refused), or the environment; for the Python client too.
    use std::os::unix::fs::PermissionsExt;
    let secret = dir.path().join("observer.password");
    std::fs::write(&secret, "w-secret\n").expect("password file");
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let with_file = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_torus"))
            .args(["client", "watch", "--count", "3", "--connect", &endpoint])
            .args([
                "--user",
                "observer",
                "--password-file",
                secret.to_str().expect("utf8"),
            ])
            .args(extra)
            .env_remove("TORUS_PASSWORD")
            .output()
            .expect("torus client")
    };
    let out = with_file(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let python = |args: &[&str], password_env: Option<&str>| {
        let mut c =
            Command::new(std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into()));
        c.args([
            "-m",
            "torus_client",
            "watch",
            "--count",
            "3",
            "--connect",
            &endpoint,
        ])
        .args(["--user", "observer"])
        .args(args)
        .env(
            "PYTHONPATH",
            concat!(env!("CARGO_MANIFEST_DIR"), "/clients/python"),
        )
        .env_remove("TORUS_PASSWORD");
        if let Some(p) = password_env {
            c.env("TORUS_PASSWORD", p);
        }
        c.output().expect("python3")
    };
    let out = python(&[], Some("w-secret"));
    assert!(
        out.status.success(),
        "python, TORUS_PASSWORD: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = python(&["--password-file", secret.to_str().expect("utf8")], None);
    assert!(
        out.status.success(),
        "python, --password-file: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::set_permissions(&secret, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let out = with_file(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("chmod 600"), "{err}");
    let out = python(&["--password-file", secret.to_str().expect("utf8")], None);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("chmod 600"), "{err}");

    // No credentials: no session at all.
    let (ok, _, err) = as_user(None, &["watch", "--count", "1"]);
    assert!(!ok, "an unauthenticated client connected");
    assert!(err.contains("connecting"), "{err}");
    let (ok, _, _) = as_user(Some(("operator", "wrong")), &["watch", "--count", "1"]);
    assert!(!ok, "a wrong password connected");

    // An observer's setpoint is dropped by the router: the bridge never counts it.
    let (_, out, _) = as_user(
        observer,
        &[
            "setpoint",
            "--axis",
            "ascension",
            "--mode",
            "velocity",
            "--value",
            "7",
        ],
    );
    assert_eq!(json(&out)["verdict"], "unknown", "{out}");

    // An operator's is applied.
    let (ok, out, err) = as_user(
        operator,
        &[
            "setpoint",
            "--axis",
            "declination",
            "--mode",
            "velocity",
            "--value",
            "3",
        ],
    );
    assert!(ok, "operator setpoint: {err} {out}");
    assert_eq!(json(&out)["verdict"], "accepted", "{out}");

    let (ok, out, err) = as_user(observer, &["watch", "--count", "40"]);
    assert!(ok, "{err}");
    let states: Vec<Value> = out.lines().map(json).collect();
    let last = |axis: &str| {
        states
            .iter()
            .rev()
            .find(|s| s["axis"] == axis)
            .cloned()
            .unwrap_or_else(|| panic!("no {axis} state"))
    };
    assert_eq!(
        last("ascension")["setpoint"],
        2.0,
        "observer's setpoint was applied"
    );
    assert_eq!(
        last("declination")["setpoint"],
        3.0,
        "operator's setpoint was not applied"
    );

    // Recordings through the router: an observer records, an operator replays it under
    // torus/replay (the shipped ACL's publish-replays rule), and an observer watches it there.
    let file = dir.path().join("campus.mcap");
    let recorded = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "record",
            "--mcap",
            file.to_str().expect("utf8"),
            "--duration",
            "3",
        ])
        .args(["--zenoh", &endpoint, "--user", "observer"])
        .env("TORUS_PASSWORD", "w-secret")
        .output()
        .expect("torus record");
    assert!(
        recorded.status.success(),
        "{}",
        String::from_utf8_lossy(&recorded.stderr)
    );
    let watcher = std::thread::spawn(move || {
        client_as(
            port,
            observer,
            &["watch", "--prefix", "torus/replay", "--count", "20"],
        )
    });
    let replayed = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(["replay", file.to_str().expect("utf8"), "--zenoh", &endpoint])
        .args(["--user", "operator"])
        .env("TORUS_PASSWORD", "o-secret")
        .output()
        .expect("torus replay");
    assert!(
        replayed.status.success(),
        "{}",
        String::from_utf8_lossy(&replayed.stderr)
    );
    let (ok, out, err) = watcher.join().expect("watcher");
    assert!(ok, "{err}");
    assert_eq!(out.lines().count(), 20, "{out}");
    drop(mount);
    drop(router);
}

/// The telescope layer through Zenoh: `torus client unpark|goto|park` reach the mount node in
/// `torus sim`, which answers through the bridge; a target below the horizon is refused with
/// the reason, and a position setpoint outside the working area never reaches the bus.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telescope_commands_go_through_the_bridge_to_the_mount_node() {
    use torus_control::astro::{Site, Utc, sidereal_time};
    let port = 47_871;
    let dir = tempfile::tempdir().expect("tempdir");
    let cmd = sim_command(
        dir.path(),
        &[
            "--duration",
            "300",
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--setpoint",
            "ascension:stop:0",
            "--setpoint",
            "declination:stop:0",
        ],
    );
    let _sim = spawn_until(cmd, "Zenoh bridge listening");
    // Let the bridge hear both axes.
    let (ok, _, err) = client(port, &["watch", "--count", "20"]);
    assert!(ok, "{err}");

    // Parked at power-up: a GOTO is refused by the mount node, with the reason.
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_secs_f64();
    let (_, _, lst) =
        sidereal_time(&Site::bogota(), Utc::from_unix(now).expect("utc")).expect("lst");
    // An hour east of the meridian, near the equator: well up from Bogotá at any time.
    let ra = format!("{}", (lst + 1.0).rem_euclid(24.0));
    let (ok, out, _) = client(port, &["goto", "--ra", &ra, "--dec", "10"]);
    assert!(!ok, "{out}");
    assert_eq!(json(&out)["verdict"], "refused", "{out}");
    assert!(
        json(&out)["reason"]
            .as_str()
            .expect("reason")
            .contains("parked"),
        "{out}"
    );

    let (ok, out, err) = client(port, &["unpark"]);
    assert!(ok, "unpark: {err} {out}");
    let (ok, out, err) = client(port, &["goto", "--ra", &ra, "--dec", "10"]);
    assert!(ok, "goto: {err} {out}");
    let v = json(&out);
    assert_eq!(v["verdict"], "accepted", "{out}");
    assert_eq!(v["telescope"]["pier_side"], "West", "{out}");
    assert!(
        ["Slewing", "Tracking"].contains(&v["telescope"]["state"].as_str().unwrap_or("")),
        "{out}"
    );
    // Twelve hours away, far south: below the horizon.
    let below = format!("{}", (lst + 12.0).rem_euclid(24.0));
    let (ok, out, _) = client(port, &["goto", "--ra", &below, "--dec", "-60"]);
    assert!(!ok, "{out}");
    assert!(
        json(&out)["reason"]
            .as_str()
            .expect("reason")
            .contains("horizon"),
        "{out}"
    );
    // Malformed at the bridge: never reaches the bus.
    let (ok, out, _) = client(port, &["goto", "--ra", "25", "--dec", "0"]);
    assert!(
        !ok && json(&out)["reason"]
            .as_str()
            .expect("reason")
            .contains("right ascension 25 h"),
        "{out}"
    );
    // An axis position setpoint that would turn the counterweight up is refused by the bridge.
    let (ok, out, _) = client(
        port,
        &[
            "setpoint",
            "--axis",
            "ascension",
            "--mode",
            "position",
            "--value",
            "170",
        ],
    );
    assert!(!ok, "{out}");
    assert!(
        json(&out)["reason"]
            .as_str()
            .expect("reason")
            .contains("working area"),
        "{out}"
    );
    // The simulated camera: a plate solve of where the tube points, then a sync on it. While
    // the mount slews the sync is refused with the reason; once it tracks, it is accepted.
    let (ok, out, err) = client(port, &["solve"]);
    assert!(ok, "solve: {err} {out}");
    let solved = &json(&out)["solve"];
    assert!(
        (0.0..24.0).contains(&solved["ra_h"].as_f64().expect("ra"))
            && solved["sigma_arcsec"] == 1.0,
        "{out}"
    );
    // (The slew from park turns the declination axis 260°: over a minute.)
    let (ok, out, _) = client(port, &["solve", "--sync"]);
    let v = json(&out);
    assert!(
        !ok && v["sync"]["reason"]
            .as_str()
            .unwrap_or("")
            .contains("the mount is slewing"),
        "a sync during the slew: {out}"
    );
    let s = session(port).await;
    let telescope = s
        .declare_subscriber("torus/mount/telescope/status")
        .await
        .expect("subscriber");
    tokio::time::timeout(Duration::from_secs(300), async {
        loop {
            let sample = telescope.recv_async().await.expect("status");
            if let Ok(m) = TelescopeStatusMsg::decode(&sample.payload().to_bytes())
                && m.state == TelescopeState::Tracking
            {
                return;
            }
        }
    })
    .await
    .expect("tracking within 300 s of the GOTO");
    let (ok, out, err) = client(port, &["solve", "--sync"]);
    assert!(ok, "a sync once tracking: {out} {err}");
    let v = json(&out);
    assert_eq!(v["sync"]["verdict"], "accepted", "{v}");
    // The model is inspectable over Zenoh: the mount's TelescopeModelTerm frames, as the
    // bridge's config/pointing.
    let (ok, out, err) = client(port, &["status"]);
    assert!(ok, "status: {err}");
    let pointing = &json(&out)["torus/config/pointing"];
    assert_eq!(pointing["observations"], 1, "{pointing}");
    assert!(
        pointing["terms_arcsec"]["IH"]["value"].is_number(),
        "{pointing}"
    );
    // Where a GOTO would go, asked without moving.
    let (ok, out, err) = client(port, &["destination", "--ra", &ra, "--dec", "10"]);
    assert!(ok, "destination: {err} {out}");
    assert_eq!(json(&out)["pier_side"], "West", "{out}");
    // The Python package's telescope service: a guide pulse while tracking is accepted and
    // the status in the answer already shows it; a refused one says why.
    let ep = format!("tcp/127.0.0.1:{port}");
    let out = python_client(&[
        "guide",
        "--connect",
        &ep,
        "--direction",
        "north",
        "--ms",
        "800",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "python guide: {text} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v = json(text.trim());
    assert_eq!(v["verdict"], "accepted", "{v}");
    assert_eq!(v["telescope"]["guiding"]["north"], true, "{v}");
    let out = python_client(&[
        "guide",
        "--connect",
        &ep,
        "--direction",
        "east",
        "--ms",
        "0",
    ]);
    let v = json(String::from_utf8_lossy(&out.stdout).trim());
    assert!(!out.status.success() && v["refusal"] == "BadRequest", "{v}");
    // Settings: a clock offset from a client, heard back by `torus client settings` and the
    // Python package alike.
    let (ok, out, err) = client(port, &["set", "utc-offset", "1.5"]);
    assert!(ok, "set: {err} {out}");
    let (ok, out, err) = client(port, &["settings"]);
    assert!(ok, "settings: {err} {out}");
    assert_eq!(json(&out)["utc_offset"], 1.5, "{out}");
    let out = python_client(&["settings", "--connect", &ep]);
    let v = json(String::from_utf8_lossy(&out.stdout).trim());
    assert_eq!(v["utc_offset_s"], 1.5, "{v}");
    assert!(
        (v["latitude_deg"].as_f64().expect("lat") - 4.6015).abs() < 1e-4,
        "{v}"
    );
    let (ok, out, err) = client(port, &["park"]);
    assert!(ok, "park: {err} {out}");
    assert_eq!(json(&out)["telescope"]["state"], "Parking", "{out}");
}
