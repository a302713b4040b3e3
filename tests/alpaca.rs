//! The ASCOM Alpaca server end to end: `torus sim` (the stack, its bridge and the Alpaca
//! gateway, a Zenoh client of the bridge) in real time, driven by alpyca (the ASCOM
//! Initiative's client library) through a NINA-like session, and by raw HTTP for the protocol
//! rules and bad input; `torus alpaca` as its own process with HTTPS, basic authentication and
//! read-only. Discovery is probed by unicast on loopback only.

mod common;

use std::io::{Read, Write};
use std::net::{TcpStream, UdpSocket};
use std::process::Command;
use std::time::{Duration, Instant};

use common::{KillOnDrop, sim_command, spawn_logged, spawn_until};
use serde_json::Value;

/// `torus sim` with its bridge on `zenoh` and the Alpaca server on `http`, discovery on UDP
/// `discovery` (loopback), parked at power-up.
fn sim(dir: &std::path::Path, zenoh: u16, http: u16, discovery: u16) -> KillOnDrop {
    let mut cmd = sim_command(
        dir,
        &[
            "--duration",
            "900",
            "--setpoint",
            "ascension:stop:0",
            "--setpoint",
            "declination:stop:0",
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{zenoh}"),
            "--alpaca-listen",
            &format!("127.0.0.1:{http}"),
            "--alpaca-discovery",
            &format!("127.0.0.1:{discovery}"),
        ],
    );
    cmd
        // The mount's reasons, for a failure to show (the bus carries only refusal codes).
        .env("RUST_LOG", "warn,torus_nodes::mount=info");
    spawn_logged(cmd, "Alpaca server listening", &dir.join("sim.log"))
}

/// The mount's log lines about refusals and syncs, for a failure message.
fn mount_log(dir: &std::path::Path) -> String {
    std::fs::read_to_string(dir.join("sim.log"))
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("refus") || l.contains("sync") || l.contains("WARN"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// One HTTP/1.1 exchange: (status, body).
fn http(port: u16, method: &str, path: &str, headers: &str, body: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n{headers}Content-Length: {}\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).expect("write");
    s.write_all(body).expect("write body");
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out);
    let text = String::from_utf8_lossy(&out).into_owned();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

fn get(port: u16, member: &str, query: &str) -> Value {
    let (code, body) = http(
        port,
        "GET",
        &format!("/api/v1/telescope/0/{member}?{query}"),
        "",
        b"",
    );
    assert_eq!(code, 200, "GET {member}: {body}");
    serde_json::from_str(&body).unwrap_or_else(|e| panic!("{member}: {e}: {body}"))
}

fn put(port: u16, member: &str, form: &str) -> Value {
    let (code, body) = http(
        port,
        "PUT",
        &format!("/api/v1/telescope/0/{member}"),
        "Content-Type: application/x-www-form-urlencoded\r\n",
        form.as_bytes(),
    );
    assert_eq!(code, 200, "PUT {member}: {body}");
    serde_json::from_str(&body).unwrap_or_else(|e| panic!("{member}: {e}: {body}"))
}

/// Connect `client` once the mount has been heard through the bridge.
fn connect_when_heard(port: u16, client: u32) {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let v = put(
            port,
            "connected",
            &format!("Connected=True&ClientID={client}"),
        );
        if v["ErrorNumber"] == 0 {
            return;
        }
        assert!(Instant::now() < deadline, "never connected: {v}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn python() -> String {
    std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into())
}

#[test]
fn alpyca_drives_a_nina_like_session() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port, discovery) = (47_881, 47_882, 47_883);
    let _sim = sim(dir.path(), zenoh, port, discovery);
    connect_when_heard(port, 1);
    let out = Command::new(python())
        .arg(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/peers/alpaca_session.py"
        ))
        .arg(format!("127.0.0.1:{port}"))
        .output()
        .expect("python3");
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(
        out.status.success(),
        "alpyca session (pip install alpyca): {stdout}{stderr}\nthe mount said:\n{}",
        mount_log(dir.path())
    );
    eprintln!("alpyca session figures: {stdout}");
    let figures: Value = serde_json::from_str(stdout.trim()).expect("figures");
    assert!(figures["slew_reported_miss_arcsec"].as_f64().is_some());
}

#[test]
fn the_http_protocol_rules_hold_and_bad_input_is_refused() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port, discovery) = (47_884, 47_885, 47_886);
    let _sim = sim(dir.path(), zenoh, port, discovery);

    // Discovery, by unicast on loopback only.
    let udp = UdpSocket::bind("127.0.0.1:0").expect("udp");
    udp.set_read_timeout(Some(Duration::from_secs(5)))
        .expect("timeout");
    udp.send_to(b"alpacadiscovery1", ("127.0.0.1", discovery))
        .expect("probe");
    let mut buf = [0u8; 256];
    let (n, _) = udp.recv_from(&mut buf).expect("discovery reply");
    let v: Value = serde_json::from_slice(&buf[..n]).expect("json");
    assert_eq!(v["AlpacaPort"], port);

    // Management API.
    let (code, body) = http(port, "GET", "/management/apiversions", "", b"");
    assert_eq!(code, 200);
    assert_eq!(
        serde_json::from_str::<Value>(&body).expect("json")["Value"],
        serde_json::json!([1])
    );
    let (_, body) = http(port, "GET", "/management/v1/configureddevices", "", b"");
    let v: Value = serde_json::from_str(&body).expect("json");
    let id = v["Value"][0]["UniqueID"]
        .as_str()
        .expect("UniqueID")
        .to_string();
    assert_eq!(id.len(), 36, "{id}");
    let (_, body) = http(port, "GET", "/management/v1/description", "", b"");
    assert!(body.contains("ServerName"), "{body}");

    // Bad paths and parameters: 4xx with a plain-text reason.
    for path in [
        "/api/V1/telescope/0/name",
        "/api/v2/telescope/0/name",
        "/api/v1/Telescope/0/name",
        "/api/v1/telescope/-1/name",
        "/api/v1/telescope/99999/name",
        "/api/v1/telescope/A/name",
        "/api/v1/telescope/0/notamember",
        "/api/v1/telescope/0/name?ClientTransactionID=-5",
        "/api/v1/telescope/0/name?ClientTransactionID=4294967296",
    ] {
        let (code, body) = http(port, "GET", path, "", b"");
        assert!(
            (400..500).contains(&code) && !body.is_empty(),
            "{path}: {code} {body}"
        );
    }
    // ClientTransactionID echoed, ServerTransactionID counting, extra parameters ignored.
    let a = get(port, "name", "ClientTransactionID=4294967295&Extra=1");
    let b = get(port, "name", "clienttransactionid=8");
    assert_eq!(a["ClientTransactionID"], 4_294_967_295u64);
    assert_eq!(b["ClientTransactionID"], 8);
    assert!(b["ServerTransactionID"].as_u64() > a["ServerTransactionID"].as_u64());
    for key in [
        "Value",
        "ErrorNumber",
        "ErrorMessage",
        "ServerTransactionID",
    ] {
        assert!(a.get(key).is_some(), "{key} in {a}");
    }
    connect_when_heard(port, 42);
    // PUT names are case-sensitive: a wrongly cased parameter is missing (400); wrongly cased
    // ids are ignored (200).
    let (code, _) = http(
        port,
        "PUT",
        "/api/v1/telescope/0/sitelatitude",
        "",
        b"sitelatitude=4.6&ClientID=42",
    );
    assert_eq!(code, 400);
    let v = put(
        port,
        "tracking",
        "Tracking=False&clientid=42&ClientTransactionID=3",
    );
    assert_eq!(
        v["ErrorNumber"], 0x407,
        "a wrongly cased ClientID is no id: {v}"
    );
    let v = put(
        port,
        "tracking",
        "Tracking=False&ClientID=42&clienttransactionid=3",
    );
    assert_eq!(
        (v["ErrorNumber"].as_u64(), v["ClientTransactionID"].as_u64()),
        (Some(0), Some(0)),
        "{v}"
    );
    // Malformed forms, non-UTF-8, a huge body: refused, nothing moves.
    for body in [
        &b"ClientID=42&RightAscension=%ZZ&Declination"[..],
        &[0xff, 0xfe, 0x00][..],
    ] {
        let (code, _) = http(
            port,
            "PUT",
            "/api/v1/telescope/0/slewtocoordinatesasync",
            "",
            body,
        );
        assert_eq!(code, 400);
    }
    let huge = vec![b'a'; 1 << 20];
    let (code, _) = http(port, "PUT", "/api/v1/telescope/0/park", "", &huge);
    assert_eq!(code, 413);
    assert_eq!(get(port, "atpark", "ClientID=42")["Value"], true);

    // NINA and PHD2 at once: two clients reading and commanding concurrently, every answer
    // well formed; state reads answer from the last status (no round trip).
    connect_when_heard(port, 7);
    put(port, "unpark", "ClientID=42");
    let readers: Vec<_> = [7u32, 42]
        .into_iter()
        .map(|client| {
            std::thread::spawn(move || {
                let mut lat = Vec::new();
                for _ in 0..150 {
                    let t = Instant::now();
                    let v = get(port, "rightascension", &format!("ClientID={client}"));
                    lat.push(t.elapsed().as_secs_f64() * 1000.0);
                    assert_eq!(v["ErrorNumber"], 0, "{v}");
                    let v = put(
                        port,
                        "slewsettletime",
                        &format!("SlewSettleTime=0&ClientID={client}"),
                    );
                    assert_eq!(v["ErrorNumber"], 0, "{v}");
                }
                lat
            })
        })
        .collect();
    let mut lat: Vec<f64> = readers
        .into_iter()
        .flat_map(|h| h.join().expect("reader"))
        .collect();
    lat.sort_by(f64::total_cmp);
    let p = |q: f64| lat[((lat.len() as f64 * q) as usize).min(lat.len() - 1)];
    eprintln!(
        "GET rightascension under two concurrent clients (a fresh TCP connection each): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
        p(0.5),
        p(0.99),
        lat[lat.len() - 1]
    );
    // A command through the telescope service: the mount's verdict, not a guess.
    let v = put(port, "findhome", "ClientID=7");
    assert_eq!(v["ErrorNumber"], 0, "{v}");
    let v = put(
        port,
        "slewtocoordinatesasync",
        "RightAscension=1&Declination=10&ClientID=7",
    );
    assert_eq!(v["ErrorNumber"], 0x40B, "not tracking (homing): {v}");
}

/// `torus alpaca` as its own process against a stack's bridge: HTTPS with a certificate the
/// test makes, basic authentication from a 0600 file, and a read-only instance.
#[test]
fn https_basic_authentication_and_read_only() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, sim_http) = (47_887, 47_888);
    let _sim = sim(dir.path(), zenoh, sim_http, 47_889);
    let d = dir.path();
    let (cert, key) = (d.join("alpaca.pem"), d.join("alpaca.key"));
    let ok = Command::new("openssl")
        .args([
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:P-256",
            "-nodes",
            "-days",
            "2",
            "-subj",
            "/CN=localhost",
            "-addext",
            "subjectAltName=IP:127.0.0.1,DNS:localhost",
            "-keyout",
        ])
        .arg(&key)
        .arg("-out")
        .arg(&cert)
        .output()
        .expect("openssl");
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let users = d.join("users");
    std::fs::write(&users, "operator:s3cret\n").expect("users");
    let cfg = d.join("torus.toml");
    let gateway = |args: &[&str]| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
        cmd.args([
            "--config",
            cfg.to_str().expect("utf8"),
            "alpaca",
            "--connect",
        ])
        .arg(format!("tcp/127.0.0.1:{zenoh}"))
        .args(["--no-discovery"])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"));
        cmd
    };
    // A users file others can read is refused, with the reason.
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let out = gateway(&[
        "--listen",
        "127.0.0.1:47890",
        "--users",
        users.to_str().expect("utf8"),
    ])
    .output()
    .expect("torus alpaca");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("chmod 600"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::set_permissions(&users, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    let _tls = spawn_until(
        gateway(&[
            "--listen",
            "127.0.0.1:47890",
            "--tls-cert",
            cert.to_str().expect("utf8"),
            "--tls-key",
            key.to_str().expect("utf8"),
            "--users",
            users.to_str().expect("utf8"),
        ]),
        "Alpaca server listening on https://",
    );
    let curl = |extra: &[&str], url: &str| {
        let out = Command::new("curl")
            .args(["-s", "-o", "/dev/null", "-w", "%{http_code}", "--cacert"])
            .arg(&cert)
            .args(extra)
            .arg(url)
            .output()
            .expect("curl");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let url = "https://127.0.0.1:47890/api/v1/telescope/0/name";
    assert_eq!(curl(&[], url), "401", "no credentials");
    assert_eq!(
        curl(&["-u", "operator:wrong"], url),
        "401",
        "wrong password"
    );
    assert_eq!(curl(&["-u", "operator:s3cret"], url), "200");
    // Plain HTTP to the TLS port gets no answer.
    assert_ne!(
        curl(&[], "http://127.0.0.1:47890/api/v1/telescope/0/name"),
        "200"
    );
    // alpyca over HTTPS with the credentials, as a NINA on the campus would connect.
    let script = format!(
        "import requests, alpaca.telescope as t\n\
         s = t.Telescope('127.0.0.1:47890', 0, protocol='https')\n\
         s.rqs = requests.Session(); s.rqs.verify = {cert:?}; s.rqs.auth = ('operator', 's3cret')\n\
         print(s.Name, s.InterfaceVersion)\n"
    );
    // (requests lets REQUESTS_CA_BUNDLE override a session's own CA file.)
    let out = Command::new(python())
        .args(["-c", &script])
        .env_remove("REQUESTS_CA_BUNDLE")
        .env_remove("CURL_CA_BUNDLE")
        .output()
        .expect("python");
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("Torus Mount 4"),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );

    // Read-only: reads work, every command is refused and nothing reaches the mount. (Its
    // port is one no other test uses: test binaries run at once.)
    let _ro = spawn_until(
        gateway(&["--listen", "127.0.0.1:47960", "--read-only"]),
        "Alpaca server listening",
    );
    connect_when_heard(47_960, 3);
    assert_eq!(get(47_960, "atpark", "ClientID=3")["Value"], true);
    let v = put(47_960, "unpark", "ClientID=3");
    assert_eq!(v["ErrorNumber"], 0x40B, "{v}");
    assert!(
        v["ErrorMessage"]
            .as_str()
            .unwrap_or("")
            .contains("read-only"),
        "{v}"
    );
    assert_eq!(get(47_960, "atpark", "ClientID=3")["Value"], true);
    // A second server on a port in use says so.
    let out = gateway(&["--listen", "127.0.0.1:47960"])
        .output()
        .expect("torus alpaca");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("in use"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
