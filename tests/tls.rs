//! The campus link over TLS on loopback: the shipped router configuration with its TLS door
//! and mutual TLS, certificates from `torus certs`, the bridge of `torus sim` connecting over
//! TLS as `bridge`. A client whose certificate the observatory's CA signed, unexpired, with a
//! role matching its user, gets a session and its rights; one with no certificate, an expired
//! one, one from another CA, or one checking the router against another CA gets no session;
//! a certificate and a user that disagree get no rights. The plain TCP door is loopback only.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{bridge_tls_file, campus_pki, campus_router_tls, sim_connecting, spawn_until};

const TLS_PORT: u16 = 47_971;
const TCP_PORT: u16 = 47_972;
const ALPACA_PORT: u16 = 47_973;

/// `torus client ARGS` against `endpoint` as `user`, the password from the environment and the
/// TLS files from `tls` as (ca, cert) names in that directory; (ok, stdout, stderr).
fn client(
    endpoint: &str,
    user: (&str, &str),
    files: Option<(&Path, &str)>,
    args: &[&str],
) -> (bool, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_torus"));
    c.arg("client")
        .args(args)
        .args(["--connect", endpoint, "--user", user.0])
        .env("TORUS_PASSWORD", user.1)
        .env_remove("TORUS_ZENOH_CA")
        .env_remove("TORUS_ZENOH_CERT")
        .env_remove("TORUS_ZENOH_KEY");
    if let Some((ca, name)) = files {
        c.args(["--zenoh-ca", ca.to_str().expect("utf8")]);
        if !name.is_empty() {
            let dir = ca.parent().expect("dir");
            c.args([
                "--zenoh-cert",
                dir.join(format!("{name}.pem")).to_str().expect("utf8"),
            ])
            .args([
                "--zenoh-key",
                dir.join(format!("{name}.key")).to_str().expect("utf8"),
            ]);
        }
    }
    let out = c.output().expect("torus client");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// One HTTP/1.1 exchange with the Alpaca server: the whole response.
fn http(port: u16, method: &str, path: &str, body: &str) -> String {
    let Ok(mut s) = TcpStream::connect(("127.0.0.1", port)) else {
        return String::new();
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Type: application/x-www-form-urlencoded\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out
}

#[test]
fn the_campus_link_over_mutual_tls_admits_only_certificates_of_its_ca() {
    let dir = tempfile::tempdir().expect("tempdir");
    let tls = campus_pki(dir.path(), &["127.0.0.1"]);
    let ca = tls.join("ca.pem");
    // Certificates the router must refuse: from another CA, and from ours but expired.
    let other = dir.path().join("other");
    let expired = dir.path().join("expired");
    std::fs::create_dir_all(&expired).expect("mkdir");
    for f in ["ca.pem", "ca.key"] {
        std::fs::copy(tls.join(f), expired.join(f)).expect("copy");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = if f.ends_with(".key") { 0o600 } else { 0o644 };
            std::fs::set_permissions(expired.join(f), std::fs::Permissions::from_mode(mode))
                .expect("chmod");
        }
    }
    let (o, e) = (
        other.to_str().expect("utf8"),
        expired.to_str().expect("utf8"),
    );
    for args in [
        vec!["certs", "ca", "--dir", o],
        vec!["certs", "issue", "operator", "--dir", o],
        vec![
            "certs",
            "issue",
            "operator",
            "--dir",
            e,
            "--start",
            "2020-01-01",
            "--days",
            "30",
        ],
    ] {
        let (ok, _, err) = common::torus(&args);
        assert!(ok, "torus {args:?}: {err}");
    }

    let tls_ep = format!("tls/127.0.0.1:{TLS_PORT}");
    let tcp_ep = format!("tcp/127.0.0.1:{TCP_PORT}");
    let _router = campus_router_tls(dir.path(), &tls, &tls_ep, TCP_PORT);
    let bridge_file = bridge_tls_file(dir.path(), &tls);
    let _mount = spawn_until(
        sim_connecting(dir.path(), &tls_ep, &bridge_file, &["--duration", "120"]),
        "Zenoh bridge",
    );

    let operator = ("operator", "o-secret");
    let observer = ("observer", "w-secret");
    // An operator's certificate and user: telemetry, the bridge's documents, and commands.
    let (ok, out, err) = client(
        &tls_ep,
        operator,
        Some((&ca, "operator")),
        &["watch", "--count", "5", "--json"],
    );
    assert!(ok, "operator over TLS: {err}");
    assert_eq!(out.lines().count(), 5, "{out}");
    let (ok, out, err) = client(
        &tls_ep,
        operator,
        Some((&ca, "operator")),
        &["unpark", "--json"],
    );
    assert!(
        ok && out.contains("\"accepted\""),
        "operator unpark over TLS: {out} {err}"
    );
    // An observer reads and may not command.
    let (ok, _, err) = client(
        &tls_ep,
        observer,
        Some((&ca, "observer")),
        &["watch", "--count", "3"],
    );
    assert!(ok, "observer over TLS: {err}");
    let (_, out, _) = client(
        &tls_ep,
        observer,
        Some((&ca, "observer")),
        &["park", "--json"],
    );
    assert!(
        !out.contains("\"accepted\""),
        "an observer parked the mount: {out}"
    );

    // No session without a certificate our CA signed, unexpired, and a router our CA signed.
    // Each case is a directory of (ca.pem, operator.pem, operator.key) as a client holds them.
    let holding = |name: &str, ca_from: &Path, cert_from: &Path| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).expect("mkdir");
        std::fs::copy(ca_from.join("ca.pem"), d.join("ca.pem")).expect("copy");
        for f in ["operator.pem", "operator.key"] {
            std::fs::copy(cert_from.join(f), d.join(f)).expect("copy");
        }
        d
    };
    let foreign = holding("foreign", &tls, &other);
    let mixed = holding("mixed", &other, &tls);
    let expired_ca = expired.join("ca.pem");
    let (foreign_ca, mixed_ca) = (foreign.join("ca.pem"), mixed.join("ca.pem"));
    let refused: [(&str, Option<(&Path, &str)>); 5] = [
        ("no client certificate", Some((&ca, ""))),
        (
            "a certificate another CA signed",
            Some((&foreign_ca, "operator")),
        ),
        (
            "an expired certificate of our CA",
            Some((&expired_ca, "operator")),
        ),
        (
            "the router checked against another CA",
            Some((&mixed_ca, "operator")),
        ),
        ("the router checked against the public roots", None),
    ];
    for (what, files) in refused {
        let (ok, _, err) = client(&tls_ep, operator, files, &["watch", "--count", "1"]);
        assert!(!ok, "{what}: got a session");
        assert!(err.contains("connecting"), "{what}: {err}");
    }

    // A certificate and a user that disagree get no rights at all.
    let (ok, _, err) = client(&tls_ep, operator, Some((&ca, "observer")), &["status"]);
    assert!(
        !ok && err.contains("no reply"),
        "operator's password with an observer's certificate: {err}"
    );

    // The loopback door: plain TCP, the password decides.
    let (ok, out, err) = client(&tcp_ep, operator, None, &["status", "--json"]);
    assert!(ok && out.contains("torus/config"), "loopback door: {err}");

    // Mistakes are refused before any connection: TLS files for a plain endpoint, a key
    // others can read, a certificate without its key.
    let (ok, _, err) = client(&tcp_ep, operator, Some((&ca, "operator")), &["status"]);
    assert!(!ok && err.contains("not tls/"), "{err}");
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let key = mixed.join("operator.key");
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
        let (ok, _, err) = client(
            &tls_ep,
            operator,
            Some((&mixed_ca, "operator")),
            &["status"],
        );
        assert!(!ok && err.contains("chmod 600"), "{err}");
    }

    // The Python client over TLS, every secret from the environment.
    let py = |cert: &str| {
        Command::new(std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into()))
            .args([
                "-m",
                "torus_client",
                "watch",
                "--count",
                "3",
                "--connect",
                &tls_ep,
            ])
            .env(
                "PYTHONPATH",
                concat!(env!("CARGO_MANIFEST_DIR"), "/clients/python"),
            )
            .env("TORUS_USER", "observer")
            .env("TORUS_PASSWORD", "w-secret")
            .env("TORUS_ZENOH_CA", &ca)
            .env("TORUS_ZENOH_CERT", tls.join(format!("{cert}.pem")))
            .env("TORUS_ZENOH_KEY", tls.join(format!("{cert}.key")))
            .output()
            .expect("python3")
    };
    let out = py("observer");
    assert!(
        out.status.success(),
        "python over TLS: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 3);

    // A gateway over TLS: the Alpaca server, an operator's certificate from the environment.
    let mut alpaca = Command::new(env!("CARGO_BIN_EXE_torus"));
    alpaca
        .args([
            "alpaca",
            "--connect",
            &tls_ep,
            "--user",
            "operator",
            "--no-discovery",
        ])
        .args(["--listen", &format!("127.0.0.1:{ALPACA_PORT}")])
        .env("TORUS_PASSWORD", "o-secret")
        .env("TORUS_ZENOH_CA", &ca)
        .env("TORUS_ZENOH_CERT", tls.join("operator.pem"))
        .env("TORUS_ZENOH_KEY", tls.join("operator.key"));
    let _alpaca = spawn_until(alpaca, "Alpaca server listening");
    // Connected once the gateway has heard the mount (its first status publications), then
    // the mount's state as Alpaca reports it.
    let deadline = Instant::now() + Duration::from_secs(20);
    let connect = "Connected=True&ClientID=1&ClientTransactionID=1";
    while !http(ALPACA_PORT, "PUT", "/api/v1/telescope/0/connected", connect)
        .contains("\"ErrorNumber\":0")
    {
        assert!(
            Instant::now() < deadline,
            "the Alpaca gateway never heard the mount over TLS"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let answer = http(
        ALPACA_PORT,
        "GET",
        "/api/v1/telescope/0/atpark?ClientID=1&ClientTransactionID=2",
        "",
    );
    assert!(
        answer.contains("\"ErrorNumber\":0") && answer.contains("\"Value\":false"),
        "Alpaca over TLS (unparked above): {answer}"
    );
}
