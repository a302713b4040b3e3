//! The web dashboard in a real browser: `torus sim` with its dashboard, Debian's headless
//! Chromium driven through chromedriver (WebDriver over loopback HTTP): the page loads, its
//! live values change, the plots draw, the nodes and the sky chart fill; a screenshot is kept
//! as the test's artifact (`target/tmp/web-dashboard.png`). Then the campus deployment: a
//! router with the shipped ACL, the dashboard reading through it as an observer, an operator
//! who logs in on the page and slews the mount with its GOTO, and an observer whose page has no
//! controls and whose forged command is refused.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use base64::Engine;
use common::{KillOnDrop, campus_router, sim_command, sim_through_router, spawn_logged};
use serde_json::{Value, json};

/// A WebDriver session on chromedriver, spoken over plain HTTP (one request a connection;
/// chromedriver answers with a Content-Length and closes).
struct Browser {
    port: u16,
    session: String,
}

fn http(port: u16, method: &str, path: &str, body: Option<&Value>) -> Value {
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let mut s = TcpStream::connect(("127.0.0.1", port)).expect("chromedriver");
    s.set_read_timeout(Some(Duration::from_secs(60)))
        .expect("timeout");
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    )
    .expect("request");
    // chromedriver says it closes but keeps the connection open: read by Content-Length.
    let mut out = Vec::new();
    let mut buf = [0u8; 65536];
    let (head_len, body_len) = loop {
        let n = s.read(&mut buf).expect("response");
        assert!(
            n > 0,
            "{method} {path}: closed: {:?}",
            String::from_utf8_lossy(&out)
        );
        out.extend_from_slice(&buf[..n]);
        let text = String::from_utf8_lossy(&out);
        if let Some(end) = text.find("\r\n\r\n") {
            let len = text[..end]
                .lines()
                .find_map(|l| {
                    let (k, v) = l.split_once(':')?;
                    k.eq_ignore_ascii_case("content-length")
                        .then(|| v.trim().parse::<usize>().ok())?
                })
                .unwrap_or_else(|| panic!("{method} {path}: no Content-Length: {text:.300}"));
            break (end + 4, len);
        }
    };
    while out.len() < head_len + body_len {
        let n = s.read(&mut buf).expect("response body");
        assert!(n > 0, "{method} {path}: body cut short");
        out.extend_from_slice(&buf[..n]);
    }
    let body = &out[head_len..head_len + body_len];
    serde_json::from_slice(body).unwrap_or_else(|e| {
        panic!(
            "{method} {path}: {e}: {:.500}",
            String::from_utf8_lossy(body)
        )
    })
}

impl Browser {
    fn open(port: u16, profile: &std::path::Path) -> Self {
        // Loopback only: no background networking, no component updates, no pings.
        let args = [
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--disable-background-networking",
            "--disable-component-update",
            "--no-pings",
            "--no-first-run",
            "--disable-sync",
            "--disable-quic",
            "--window-size=1400,1100",
            &format!("--user-data-dir={}", profile.display()),
        ];
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": "/usr/bin/chromium", "args": args},
        }}});
        let r = http(port, "POST", "/session", Some(&caps));
        let session = r["value"]["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session: {r}"))
            .to_string();
        Self { port, session }
    }

    fn go(&self, url: &str) {
        let r = http(
            self.port,
            "POST",
            &format!("/session/{}/url", self.session),
            Some(&json!({ "url": url })),
        );
        assert!(r["value"].is_null(), "{r}");
    }

    /// Run `script` in the page; its return value.
    fn eval(&self, script: &str) -> Value {
        let r = http(
            self.port,
            "POST",
            &format!("/session/{}/execute/sync", self.session),
            Some(&json!({"script": script, "args": []})),
        );
        r["value"].clone()
    }

    /// Poll `script` until `done` holds of its value, within `secs`.
    fn until(&self, script: &str, secs: u64, done: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + Duration::from_secs(secs);
        loop {
            let v = self.eval(script);
            if done(&v) {
                return v;
            }
            assert!(Instant::now() < deadline, "{script}: still {v}");
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn screenshot(&self) -> Vec<u8> {
        let r = http(
            self.port,
            "GET",
            &format!("/session/{}/screenshot", self.session),
            None,
        );
        base64::engine::general_purpose::STANDARD
            .decode(r["value"].as_str().expect("base64"))
            .expect("PNG")
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        http(
            self.port,
            "DELETE",
            &format!("/session/{}", self.session),
            None,
        );
    }
}

fn chromedriver(port: u16, dir: &std::path::Path) -> KillOnDrop {
    let log = std::fs::File::create(dir.join("chromedriver.log")).expect("log");
    let child = Command::new("chromedriver")
        .args([&format!("--port={port}"), "--allowed-ips=127.0.0.1"])
        .stdout(log.try_clone().expect("log"))
        .stderr(log)
        .spawn()
        .map(KillOnDrop)
        .expect("chromedriver (apt install chromium chromium-driver)");
    // Ready once /status says so.
    let deadline = Instant::now() + Duration::from_secs(30);
    loop {
        if TcpStream::connect(("127.0.0.1", port)).is_ok()
            && http(port, "GET", "/status", None)["value"]["ready"] == true
        {
            return child;
        }
        assert!(Instant::now() < deadline, "chromedriver never ready");
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[test]
fn the_dashboard_shows_the_mount_live_in_a_real_browser() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Below Linux's ephemeral range (32768–60999): no outgoing connection is handed these.
    let (zenoh, web, driver) = (31_921, 31_922, 31_923);
    let cmd = sim_command(
        dir.path(),
        &[
            "--duration",
            "600",
            "--setpoint",
            "ascension:velocity:1",
            "--setpoint",
            "declination:velocity:-0.5",
            "--no-alpaca",
            "--no-lx200",
            "--no-indi",
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{zenoh}"),
            "--web-listen",
            &format!("127.0.0.1:{web}"),
        ],
    );
    // A cable wrap the mount must keep out of: sky it cannot reach, for the chart to shade.
    torus_testing::edit_config(&dir.path().join("torus.toml"), |c| {
        c.mount.zones.push(torus_control::mount::AxisZone {
            name: "cable wrap".into(),
            ra_deg: [60.0, 100.0],
            dec_deg: [-180.0, 180.0],
        })
    });
    let _sim = spawn_logged(cmd, "Web dashboard listening", &dir.path().join("sim.log"));
    let _driver = chromedriver(driver, dir.path());
    let browser = Browser::open(driver, &dir.path().join("profile"));
    browser.go(&format!("http://127.0.0.1:{web}/"));

    // Frames arrive and carry the 100 Hz telemetry.
    browser.until(
        "return window.dashboard && window.dashboard.frames",
        30,
        |v| v.as_u64() >= Some(10),
    );
    let before = browser.eval("return document.getElementById('ra-pos').textContent");
    let changed = browser.until(
        "return document.getElementById('ra-pos').textContent",
        20,
        |v| *v != before && v.as_str().is_some_and(|s| s.parse::<f64>().is_ok()),
    );
    eprintln!("RA position on the page: {before} → {changed}");
    let samples = browser.eval("return window.dashboard.samples");
    assert!(samples[0].as_u64() > Some(50), "{samples}");
    // Eight plots drawn, the mount heard, the nodes listed, the tube on the sky chart.
    assert_eq!(
        browser.eval("return document.querySelectorAll('.uplot canvas').length"),
        json!(8)
    );
    browser.until(
        "return document.getElementById('link').textContent",
        10,
        |v| v == "mount heard",
    );
    browser.until(
        "return document.getElementById('nodes').textContent",
        10,
        |v| {
            v.as_str()
                .is_some_and(|s| s.contains("mount") && s.contains("ms ago"))
        },
    );
    browser.until(
        "return document.getElementById('tube-mark').getAttribute('visibility') + ' ' + document.getElementById('state').textContent",
        10,
        |v| v.as_str().is_some_and(|s| !s.contains('—')),
    );
    // The sky the mount cannot reach, shaded on the chart.
    let shaded = browser.until(
        "return document.querySelectorAll('#working-area polygon').length",
        10,
        |v| v.as_u64() > Some(0),
    );
    eprintln!("unreachable sky: {shaded} cells shaded");
    let rate = browser.eval("return document.getElementById('ra-rate').textContent");
    let rate: f64 = rate.as_str().and_then(|s| s.parse().ok()).expect("rate");
    assert!((rate - 1.0).abs() < 0.05, "{rate}");

    let png = browser.screenshot();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let artifact = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("web-dashboard.png");
    std::fs::write(&artifact, &png).expect("screenshot");
    eprintln!("screenshot: {} ({} bytes)", artifact.display(), png.len());
}

/// JavaScript that fills the login form and sends it.
fn log_in(user: &str, password: &str) -> String {
    format!(
        "document.getElementById('login-user').value = '{user}'; \
         document.getElementById('login-password').value = '{password}'; \
         document.getElementById('login').requestSubmit(); return true"
    )
}

const CONTROLS: &str =
    "return document.querySelectorAll('#controls button, #controls input').length";
const LAST_VERDICT: &str =
    "const v = window.dashboard.verdicts; return v.length ? v[v.length - 1] : null";

#[test]
fn an_operator_slews_the_mount_from_the_page_and_an_observer_cannot() {
    let dir = tempfile::tempdir().expect("tempdir");
    // Below the ephemeral range, as above.
    let (router_port, web, driver) = (31_924, 31_925, 31_926);
    let _router = campus_router(dir.path(), router_port);
    let cmd = sim_through_router(
        dir.path(),
        router_port,
        &[
            "--duration",
            "600",
            "--setpoint",
            "ascension:stop:0",
            "--setpoint",
            "declination:stop:0",
            "--no-alpaca",
            "--no-lx200",
            "--no-indi",
            "--no-web",
        ],
    );
    let _mount = spawn_logged(cmd, "Zenoh bridge", &dir.path().join("sim.log"));
    // The dashboard reads as an observer; logins are the router's users with its rights.
    let password = dir.path().join("observer.password");
    std::fs::write(&password, "w-secret\n").expect("password");
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&password, std::fs::Permissions::from_mode(0o600)).expect("chmod");
    }
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
    cmd.args(["web", "--connect", &format!("tcp/127.0.0.1:{router_port}")])
        .args(["--user", "observer", "--password-file"])
        .arg(&password)
        .arg("--router-config")
        .arg(dir.path().join("router.json5"))
        .args(["--listen", &format!("127.0.0.1:{web}")])
        .env_remove("TORUS_PASSWORD");
    let _web = spawn_logged(cmd, "logins: operators", &dir.path().join("web.log"));
    let _driver = chromedriver(driver, dir.path());
    let browser = Browser::open(driver, &dir.path().join("profile"));
    browser.go(&format!("http://127.0.0.1:{web}/"));
    browser.until(
        "return document.getElementById('link').textContent",
        30,
        |v| v == "mount heard",
    );
    // Nobody logged in: a login form, no controls.
    browser.until("return document.getElementById('login').hidden", 10, |v| {
        v == false
    });
    assert_eq!(browser.eval(CONTROLS), json!(0));

    // The operator logs in and gets the controls.
    browser.eval(&log_in("operator", "o-secret"));
    browser.until("return window.dashboard.role", 10, |v| v == "operator");
    assert!(browser.eval(CONTROLS).as_u64() >= Some(6));
    browser.eval("document.querySelector('#controls [data-command=unpark]').click(); return true");
    let v = browser.until(LAST_VERDICT, 15, |v| !v.is_null());
    assert_eq!(v["verdict"], "accepted", "unpark: {v}");
    browser.until("return window.dashboard.last.telescope.state", 10, |v| {
        v != "Parked"
    });
    // GOTO an hour east of the meridian at +10°: well up from Bogotá at any time.
    let lst = browser.eval("return window.dashboard.last.telescope.lst_h");
    let ra = (lst.as_f64().expect("LST") + 1.0).rem_euclid(24.0);
    let ra_before = browser.eval("return window.dashboard.last.axes[0].position_deg");
    browser.eval(&format!(
        "document.getElementById('goto-ra').value = '{ra:.4}'; \
         document.getElementById('goto-dec').value = '+10 00 00'; \
         document.getElementById('goto-form').requestSubmit(); return true"
    ));
    let v = browser.until(LAST_VERDICT, 15, |v| v["what"] == "goto");
    assert_eq!(v["verdict"], "accepted", "goto: {v}");
    // The mount slews there and tracks it.
    let arrived = browser.until(
        "const f = window.dashboard.last, t = f.telescope; return [t.state, t.ra_h, t.dec_deg, f.axes[0].position_deg]",
        120,
        |v| {
            v[0] == "Tracking"
                && v[2].as_f64().is_some_and(|d| (d - 10.0).abs() < 0.01)
                && v[1].as_f64().is_some_and(|r| ((r - ra + 12.0).rem_euclid(24.0) - 12.0).abs() < 0.001)
        },
    );
    eprintln!(
        "GOTO from the page: RA axis {ra_before} → {}; at {arrived}",
        arrived[3]
    );
    assert_ne!(arrived[3], ra_before, "the RA axis moved");
    let png = browser.screenshot();
    let artifact = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("web-operator.png");
    std::fs::write(&artifact, &png).expect("screenshot");
    eprintln!("screenshot: {}", artifact.display());

    // The emergency stop e-stops both axes; clearing the faults frees them.
    browser.eval("document.querySelector('#controls .estop').click(); return true");
    let v = browser.until(LAST_VERDICT, 15, |v| v["what"] == "estop");
    assert_eq!(v["verdict"], "sent", "estop: {v}");
    browser.until(
        "return window.dashboard.last.axes.map((a) => a.state).join(' ')",
        15,
        |v| v == "EStopped EStopped",
    );
    browser.eval("document.querySelector('#controls [data-command=clear]').click(); return true");
    let after = browser.until(
        "return window.dashboard.last.axes.map((a) => a.state).join(' ')",
        15,
        |v| v.as_str().is_some_and(|s| !s.contains("EStopped")),
    );
    eprintln!("after the e-stop and clear: axes {after}");

    // An observer: no controls, and a command forged with the session's own token is refused.
    browser.eval("document.getElementById('logout').click(); return true");
    browser.until("return window.dashboard.role", 10, |v| v.is_null());
    browser.eval(&log_in("observer", "w-secret"));
    browser.until("return window.dashboard.role", 10, |v| v == "observer");
    assert_eq!(browser.eval(CONTROLS), json!(0));
    assert_eq!(
        browser.eval("return document.getElementById('who-role').textContent"),
        json!("observer: no commands")
    );
    let forged = browser.eval(
        "const me = new XMLHttpRequest(); me.open('GET', '/api/me', false); me.send(); \
         const csrf = JSON.parse(me.responseText).csrf; \
         const x = new XMLHttpRequest(); x.open('POST', '/api/command', false); \
         x.setRequestHeader('content-type', 'application/json'); \
         x.setRequestHeader('x-torus-csrf', csrf); \
         x.send('{\"command\":\"park\"}'); return [x.status, x.responseText]",
    );
    assert_eq!(forged[0], json!(403), "{forged}");
    assert!(
        forged[1].as_str().is_some_and(|s| s.contains("observer")),
        "{forged}"
    );
    // Nothing reached the mount: it does not park. Two more frames to be sure.
    let state = browser.eval("return window.dashboard.last.telescope.state");
    let frames = browser
        .eval("return window.dashboard.frames")
        .as_u64()
        .expect("frames");
    browser.until("return window.dashboard.frames", 10, |v| {
        v.as_u64() > Some(frames + 2)
    });
    let now = browser.eval("return window.dashboard.last.telescope.state");
    assert_eq!(now, state);
    assert!(now != "Parking" && now != "Parked", "{now}");
    let log = std::fs::read_to_string(dir.path().join("web.log")).expect("log");
    assert!(log.contains("observer's command refused"), "{log}");
}
