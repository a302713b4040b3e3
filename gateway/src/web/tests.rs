//! The dashboard's HTTP shell over loopback, on an in-memory mount.

use std::sync::Arc;
use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use torus_protocol::can::TelescopeState;
use torus_protocol::telescope::TelescopeCommand;

use super::auth::{self, Accounts};
use super::commands::{Commander, Outgoing, Verdict};
use super::{LOGIN_FAILURE_DELAY, WebConfig, WebServer};
use crate::testing::{FakeMount, status};

async fn server() -> (
    std::net::SocketAddr,
    Arc<WebServer<Arc<FakeMount>>>,
    Arc<FakeMount>,
) {
    let mount = Arc::new(FakeMount::new(status(TelescopeState::Tracking, 0)));
    let web = Arc::new(WebServer::new(Arc::clone(&mount), WebConfig::default()));
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(Arc::clone(&web).serve(listener, std::future::pending()));
    (addr, web, mount)
}

/// One request; the whole answer (the server closes after it, `Connection: close`).
async fn ask(addr: std::net::SocketAddr, request: &str) -> String {
    let mut s = TcpStream::connect(addr).await.expect("connect");
    s.write_all(request.as_bytes()).await.expect("write");
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), s.read_to_end(&mut out))
        .await
        .expect("answered in time")
        .expect("read");
    String::from_utf8_lossy(&out).into_owned()
}

fn get(path: &str) -> String {
    format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_its_files_and_frames_are_served_and_nothing_else() {
    let (addr, web, _mount) = server().await;
    let page = ask(addr, &get("/")).await;
    assert!(page.starts_with("HTTP/1.1 200"), "{page}");
    assert!(page.contains("text/html") && page.contains("/app.js"));
    for path in [
        "/app.js",
        "/style.css",
        "/vendor/uPlot.iife.min.js",
        "/vendor/uPlot.LICENSE",
    ] {
        let r = ask(addr, &get(path)).await;
        assert!(r.starts_with("HTTP/1.1 200"), "{path}: {r:.200}");
    }
    // The frame loop runs: a frame with the telescope's state.
    let mut frame = String::new();
    for _ in 0..50 {
        frame = ask(addr, &get("/api/frame")).await;
        if frame.contains("\"telescope\":{") {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(frame.contains("\"state\":\"Tracking\""), "{frame}");
    let missing = ask(addr, &get("/../etc/passwd")).await;
    assert!(missing.starts_with("HTTP/1.1 404"), "{missing}");
    let post = ask(
        addr,
        "POST /api/frame HTTP/1.1\r\nHost: x\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{}",
    )
    .await;
    assert!(post.starts_with("HTTP/1.1 405"), "{post}");
    assert!(post.contains("use GET"), "{post}");
    let garbage = ask(addr, "\x16\x03\x01 not http\r\n\r\n").await;
    assert!(
        garbage.is_empty() || garbage.starts_with("HTTP/1.1 400"),
        "{garbage}"
    );
    assert!(web.report().requests >= 8);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_stream_frames_to_every_browser() {
    let (addr, web, _mount) = server().await;
    let mut streams = Vec::new();
    for _ in 0..3 {
        let mut s = TcpStream::connect(addr).await.expect("connect");
        s.write_all(get("/api/events").as_bytes())
            .await
            .expect("write");
        streams.push(s);
    }
    for s in &mut streams {
        let mut seen = String::new();
        let mut buf = [0u8; 8192];
        while seen.matches("data: {").count() < 3 {
            let n = tokio::time::timeout(Duration::from_secs(5), s.read(&mut buf))
                .await
                .expect("frames keep coming")
                .expect("read");
            assert!(n > 0, "stream ended: {seen}");
            seen.push_str(&String::from_utf8_lossy(&buf[..n]));
        }
        assert!(seen.contains("text/event-stream"), "{seen:.300}");
    }
    assert_eq!(web.report().streams, 3);
    drop(streams);
}

/// Operators' links in memory: each is the user's name; what they send is kept.
#[derive(Default)]
struct FakeCommander {
    opened: std::sync::Mutex<Vec<String>>,
    sent: std::sync::Mutex<Vec<(String, Outgoing)>>,
}

impl Commander for Arc<FakeCommander> {
    type Link = String;
    async fn open(&self, user: &str, _: &str) -> Result<String, String> {
        self.opened.lock().expect("lock").push(user.to_string());
        Ok(user.to_string())
    }
    async fn send(&self, link: &String, out: Outgoing) -> Verdict {
        self.sent.lock().expect("lock").push((link.clone(), out));
        Verdict {
            verdict: "accepted",
            reason: String::new(),
        }
    }
}

async fn server_with_logins() -> (
    std::net::SocketAddr,
    Arc<WebServer<Arc<FakeMount>, Arc<FakeCommander>>>,
    Arc<FakeCommander>,
) {
    let mount = Arc::new(FakeMount::new(status(TelescopeState::Parked, 0)));
    let users =
        crate::serving::Users::parse("operator:o-secret\nobserver:w-secret\n").expect("users");
    let accounts = Accounts::new(users, |u| u == "operator");
    let commander = Arc::new(FakeCommander::default());
    let web = Arc::new(WebServer::with_commands(
        mount,
        WebConfig::default(),
        Some(accounts),
        Arc::clone(&commander),
    ));
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(Arc::clone(&web).serve(listener, std::future::pending()));
    (addr, web, commander)
}

fn post(path: &str, headers: &[(&str, &str)], body: &str) -> String {
    let mut r = format!(
        "POST {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        r.push_str(&format!("{k}: {v}\r\n"));
    }
    r.push_str("\r\n");
    r.push_str(body);
    r
}

fn body_json(answer: &str) -> serde_json::Value {
    let body = answer.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {answer}"))
}

async fn command(addr: std::net::SocketAddr, headers: &[(&str, &str)], body: &str) -> String {
    ask(addr, &post("/api/command", headers, body)).await
}

/// Log in; the cookie (`name=value`) and the CSRF token.
async fn login(addr: std::net::SocketAddr, user: &str, password: &str) -> (String, String) {
    let r = ask(
        addr,
        &post(
            "/api/login",
            &[],
            &format!(r#"{{"user":"{user}","password":"{password}"}}"#),
        ),
    )
    .await;
    assert!(r.starts_with("HTTP/1.1 200"), "{r}");
    let cookie = r
        .lines()
        .find_map(|l| l.strip_prefix("set-cookie: "))
        .expect("a cookie");
    for part in ["HttpOnly", "SameSite=Strict"] {
        assert!(cookie.contains(part), "{cookie}");
    }
    let cookie = cookie.split(';').next().expect("name=value").to_string();
    let csrf = body_json(&r)["csrf"].as_str().expect("csrf").to_string();
    (cookie, csrf)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn operators_command_observers_and_forgers_are_refused() {
    let (addr, web, commander) = server_with_logins().await;
    let goto = r#"{"command":"goto","ra_h":5.5,"dec_deg":20}"#;
    // Nobody logged in: no commands.
    let me = body_json(&ask(addr, &get("/api/me")).await);
    assert_eq!(me["user"], serde_json::Value::Null);
    assert_eq!(me["logins"], true);
    let r = command(addr, &[], goto).await;
    assert!(r.starts_with("HTTP/1.1 401"), "{r}");
    // A wrong password waits, and gives nothing.
    let t = std::time::Instant::now();
    let r = ask(
        addr,
        &post(
            "/api/login",
            &[],
            r#"{"user":"operator","password":"guess"}"#,
        ),
    )
    .await;
    assert!(
        r.starts_with("HTTP/1.1 401") && !r.contains("set-cookie"),
        "{r}"
    );
    assert!(t.elapsed() >= LOGIN_FAILURE_DELAY);
    for bad in [
        r#"{"user":"operator"}"#,
        "not json",
        r#"{"user":"a","password":"b","x":1}"#,
    ] {
        let r = ask(addr, &post("/api/login", &[], bad)).await;
        assert!(r.starts_with("HTTP/1.1 400"), "{bad}: {r}");
    }

    // The operator commands, with the session's token.
    let (cookie, csrf) = login(addr, "operator", "o-secret").await;
    assert_eq!(*commander.opened.lock().expect("lock"), ["operator"]);
    let me = body_json(
        &ask(
            addr,
            &format!(
                "GET /api/me HTTP/1.1\r\nHost: x\r\nCookie: {cookie}\r\nConnection: close\r\n\r\n"
            ),
        )
        .await,
    );
    assert_eq!(
        (me["user"].as_str(), me["role"].as_str()),
        (Some("operator"), Some("operator"))
    );
    let r = command(
        addr,
        &[("Cookie", &cookie), (auth::CSRF_HEADER, &csrf)],
        goto,
    )
    .await;
    assert!(r.starts_with("HTTP/1.1 200"), "{r}");
    assert_eq!(body_json(&r)["verdict"], "accepted");
    assert_eq!(
        commander.sent.lock().expect("lock").as_slice(),
        [(
            "operator".to_string(),
            Outgoing::Telescope(torus_protocol::remote::TelescopeCommandMsg::new(
                TelescopeCommand::goto(5.5, 20.0)
            ))
        )]
    );
    // Forged: without the token, with another, from another site's page; a bad command.
    for (headers, status) in [
        (vec![("Cookie", cookie.as_str())], "403"),
        (
            vec![
                ("Cookie", cookie.as_str()),
                (auth::CSRF_HEADER, "0".repeat(64).as_str()),
            ],
            "403",
        ),
        (
            vec![
                ("Cookie", cookie.as_str()),
                (auth::CSRF_HEADER, csrf.as_str()),
                ("Origin", "http://evil.example"),
            ],
            "403",
        ),
    ] {
        let r = command(addr, &headers, goto).await;
        assert!(
            r.starts_with(&format!("HTTP/1.1 {status}")),
            "{headers:?}: {r}"
        );
    }
    let same_site = [
        ("Cookie", cookie.as_str()),
        (auth::CSRF_HEADER, csrf.as_str()),
        ("Origin", "http://x"),
    ];
    let r = command(
        addr,
        &same_site,
        r#"{"command":"goto","ra_h":25,"dec_deg":0}"#,
    )
    .await;
    assert!(
        r.starts_with("HTTP/1.1 400") && r.contains("right ascension 25 h"),
        "{r}"
    );
    let huge = format!(r#"{{"command":"stop","pad":"{}"}}"#, "x".repeat(10_000));
    let r = command(addr, &same_site, &huge).await;
    assert!(r.starts_with("HTTP/1.1 413"), "{r:.300}");
    let r = command(addr, &same_site, r#"{"command":"estop"}"#).await;
    assert!(r.starts_with("HTTP/1.1 200"), "{r}");
    assert_eq!(commander.sent.lock().expect("lock").len(), 2);

    // An observer logs in, sees no controls (the page's business) and cannot command.
    let (ocookie, ocsrf) = login(addr, "observer", "w-secret").await;
    assert_eq!(
        commander.opened.lock().expect("lock").len(),
        1,
        "no link for an observer"
    );
    let r = command(
        addr,
        &[("Cookie", &ocookie), (auth::CSRF_HEADER, &ocsrf)],
        r#"{"command":"park"}"#,
    )
    .await;
    assert!(
        r.starts_with("HTTP/1.1 403") && r.contains("observer"),
        "{r}"
    );
    // Nor with the operator's token.
    let r = command(
        addr,
        &[("Cookie", &ocookie), (auth::CSRF_HEADER, &csrf)],
        r#"{"command":"park"}"#,
    )
    .await;
    assert!(r.starts_with("HTTP/1.1 403"), "{r}");
    assert_eq!(commander.sent.lock().expect("lock").len(), 2);

    // Logged out: the cookie is worthless.
    let r = ask(addr, &post("/api/logout", &[("Cookie", &cookie)], "")).await;
    assert!(
        r.starts_with("HTTP/1.1 200") && r.contains("Max-Age=0"),
        "{r}"
    );
    let r = command(
        addr,
        &[("Cookie", &cookie), (auth::CSRF_HEADER, &csrf)],
        goto,
    )
    .await;
    assert!(r.starts_with("HTTP/1.1 401"), "{r}");
    let r = ask(addr, &get("/api/login")).await;
    assert!(r.starts_with("HTTP/1.1 405") && r.contains("POST"), "{r}");
    let report = web.report();
    assert_eq!((report.logins, report.commands), (2, 2));
    assert!(
        report.commands_refused >= 8 && report.logins_refused >= 4,
        "{report:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dashboard_without_accounts_takes_no_logins() {
    let (addr, _web, _mount) = server().await;
    let me = body_json(&ask(addr, &get("/api/me")).await);
    assert_eq!(me["logins"], false);
    let r = ask(
        addr,
        &post("/api/login", &[], r#"{"user":"a","password":"b"}"#),
    )
    .await;
    assert!(
        r.starts_with("HTTP/1.1 403") && r.contains("no logins"),
        "{r}"
    );
}

#[test]
fn passwords_travel_only_over_https_or_loopback() {
    let at = |a: &str| Some(a.parse().expect("addr"));
    assert!(super::password_may_travel(false, at("127.0.0.1:5000")));
    assert!(super::password_may_travel(false, at("[::1]:5000")));
    assert!(!super::password_may_travel(false, at("10.0.0.7:5000")));
    assert!(!super::password_may_travel(false, None));
    assert!(super::password_may_travel(true, at("10.0.0.7:5000")));
}
