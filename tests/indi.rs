//! The INDI server end to end: `torus sim` with its INDI gateway (a Zenoh client of the bridge)
//! in real time, driven by INDI's reference tools (`indi_getprop`, `indi_setprop`,
//! `indi_eval` from Debian's `indi-bin`) and by raw XML clients: the properties KStars and PHD2
//! look for, unpark, a slew waited on with `indi_eval` until its state is Ok, a sync, timed
//! guide pulses, park; two clients both seeing every update; malformed and hostile input.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::{KillOnDrop, sim_command, spawn_logged};

const DEV: &str = "Torus Mount";
/// Gross errors only: the real-time simulation lags with the machine's load.
const GROSS_ARCSEC: f64 = 150.0;

fn sim(dir: &std::path::Path, zenoh: u16, indi: u16) -> KillOnDrop {
    let mut cmd = sim_command(
        dir,
        &[
            "--duration",
            "900",
            "--setpoint",
            "ascension:stop:0",
            "--setpoint",
            "declination:stop:0",
            "--no-alpaca",
            "--no-lx200",
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{zenoh}"),
            "--indi-listen",
            &format!("127.0.0.1:{indi}"),
        ],
    );
    cmd.env(
        "RUST_LOG",
        "warn,torus_nodes::mount=info,torus_gateway=info",
    );
    spawn_logged(cmd, "INDI server listening", &dir.join("sim.log"))
}

struct Tools {
    port: String,
}

impl Tools {
    fn get(&self, what: &str) -> String {
        let out = Command::new("indi_getprop")
            .args(["-p", &self.port, "-t", "3", what])
            .output()
            .expect("indi_getprop (apt install indi-bin)");
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    fn value(&self, what: &str) -> Option<String> {
        self.get(what)
            .lines()
            .find_map(|l| l.split_once('=').map(|(_, v)| v.trim().to_string()))
    }

    fn number(&self, what: &str) -> f64 {
        let v = self.value(what);
        v.as_deref()
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{what}: {v:?}"))
    }

    fn set(&self, what: &str) {
        let out = Command::new("indi_setprop")
            .args(["-p", &self.port, what])
            .output()
            .expect("indi_setprop");
        assert!(out.status.success(), "indi_setprop {what}: {out:?}");
    }

    /// `indi_eval -w COND`: true once it holds, within `secs`.
    fn wait(&self, cond: &str, secs: u32) -> bool {
        Command::new("indi_eval")
            .args(["-p", &self.port, "-t", &secs.to_string(), "-w", cond])
            .output()
            .expect("indi_eval")
            .status
            .success()
    }

    fn state(&self, prop: &str) -> String {
        self.value(&format!("{DEV}.{prop}._STATE"))
            .unwrap_or_default()
    }
}

/// A raw INDI client that keeps everything it is sent.
struct Listener {
    seen: Arc<Mutex<String>>,
    stream: TcpStream,
}

impl Listener {
    fn connect(port: u16) -> Self {
        let mut stream = TcpStream::connect(("127.0.0.1", port)).expect("connect");
        stream
            .write_all(b"<getProperties version='1.7'/>\n")
            .expect("getProperties");
        let seen = Arc::new(Mutex::new(String::new()));
        let (mut rd, s) = (stream.try_clone().expect("clone"), Arc::clone(&seen));
        std::thread::spawn(move || {
            let mut buf = [0u8; 65536];
            while let Ok(n) = rd.read(&mut buf) {
                if n == 0 {
                    break;
                }
                s.lock()
                    .expect("lock")
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Self { seen, stream }
    }

    fn text(&self) -> String {
        self.seen.lock().expect("lock").clone()
    }

    /// Wait (bounded) until what it was sent contains `needle`.
    fn saw(&self, needle: &str, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if self.text().contains(needle) {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }
}

fn separation_arcsec(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (ra1, d1) = ((a.0 * 15.0).to_radians(), a.1.to_radians());
    let (ra2, d2) = ((b.0 * 15.0).to_radians(), b.1.to_radians());
    let c = d1.sin() * d2.sin() + d1.cos() * d2.cos() * (ra1 - ra2).cos();
    c.clamp(-1.0, 1.0).acos().to_degrees() * 3600.0
}

#[test]
fn indi_tools_drive_a_session_and_every_client_sees_every_update() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port) = (47_911, 47_912);
    let _sim = sim(dir.path(), zenoh, port);
    let t = Tools {
        port: port.to_string(),
    };
    // The properties KStars, Ekos and PHD2 look for, named as INDI's drivers name them.
    let all = t.get(&format!("{DEV}.*.*"));
    for p in [
        "CONNECTION",
        "DRIVER_INFO",
        "EQUATORIAL_EOD_COORD",
        "TARGET_EOD_COORD",
        "ON_COORD_SET",
        "TELESCOPE_ABORT_MOTION",
        "TELESCOPE_PARK",
        "TELESCOPE_PARK_POSITION",
        "TELESCOPE_PARK_OPTION",
        "TELESCOPE_TRACK_STATE",
        "TELESCOPE_TRACK_MODE",
        "TELESCOPE_TRACK_RATE",
        "TELESCOPE_PIER_SIDE",
        "TELESCOPE_SLEW_RATE",
        "TELESCOPE_MOTION_NS",
        "TELESCOPE_MOTION_WE",
        "TELESCOPE_TIMED_GUIDE_NS",
        "TELESCOPE_TIMED_GUIDE_WE",
        "GUIDE_RATE",
        "GEOGRAPHIC_COORD",
        "TIME_UTC",
        "TELESCOPE_INFO",
        "HORIZONTAL_COORD",
        "TORUS_STATE",
        "TORUS_AXIS_STATE",
        "TORUS_POINTING",
    ] {
        assert!(all.contains(&format!("{DEV}.{p}.")), "{p} missing:\n{all}");
    }
    // Telescope (1) and guider (4): how KStars classifies the device.
    assert_eq!(
        t.value(&format!("{DEV}.DRIVER_INFO.DRIVER_INTERFACE"))
            .as_deref(),
        Some("5")
    );
    // Bogotá, INDI's east-positive 0..360 longitude.
    let long = t.number(&format!("{DEV}.GEOGRAPHIC_COORD.LONG"));
    assert!((long - 285.934).abs() < 0.01, "{long}");

    t.set(&format!("{DEV}.CONNECTION.CONNECT=On"));
    assert!(
        t.wait(&format!("\"{DEV}.CONNECTION._STATE\"==1"), 30),
        "not connected: {}\n{}\n{}",
        t.get(&format!("{DEV}.CONNECTION.*")),
        t.get(&format!("{DEV}.TORUS_LINK.*")),
        std::fs::read_to_string(dir.path().join("sim.log")).unwrap_or_default()
    );

    // Two raw clients at once, both listening from here on.
    let (a, b) = (Listener::connect(port), Listener::connect(port));
    assert!(a.saw("defNumberVector", Duration::from_secs(10)));
    assert!(b.saw("defNumberVector", Duration::from_secs(10)));

    // Parked: a slew is refused, Alert with the reason.
    t.set(&format!("{DEV}.EQUATORIAL_EOD_COORD.RA;DEC=1;10"));
    assert!(t.wait(&format!("\"{DEV}.EQUATORIAL_EOD_COORD._STATE\"==3"), 10));
    assert!(
        a.saw("unpark first", Duration::from_secs(10)),
        "{}",
        a.text()
    );

    // Behind INDI's own indiserver, as a remote device (how Ekos hosts chain servers): the
    // properties come through it, and so does a request (the unpark).
    let chained_port = 47_915;
    let _indiserver = {
        let mut cmd = Command::new("indiserver");
        cmd.args([
            "-p",
            &chained_port.to_string(),
            &format!("{DEV}@127.0.0.1:{port}"),
        ]);
        spawn_logged(cmd, "startup", &dir.path().join("indiserver.log"))
    };
    let chained = Tools {
        port: chained_port.to_string(),
    };
    let deadline = Instant::now() + Duration::from_secs(30);
    while !chained
        .get(&format!("{DEV}.*.*"))
        .contains("TORUS_POINTING")
    {
        assert!(
            Instant::now() < deadline,
            "nothing through indiserver: {}",
            std::fs::read_to_string(dir.path().join("indiserver.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    chained.set(&format!("{DEV}.TELESCOPE_PARK.UNPARK=On"));
    assert!(t.wait(&format!("\"{DEV}.TELESCOPE_PARK.UNPARK\"==1"), 30));
    assert!(chained.wait(&format!("\"{DEV}.TELESCOPE_PARK.UNPARK\"==1"), 30));
    t.set(&format!("{DEV}.TELESCOPE_TRACK_STATE.TRACK_ON=On"));
    assert!(t.wait(&format!("\"{DEV}.TELESCOPE_TRACK_STATE.TRACK_ON\"==1"), 30));

    // A slew (JNow), one hour west of the meridian at +10°; Busy until it ends, then Ok.
    let utc = t.value(&format!("{DEV}.TIME_UTC.UTC")).expect("UTC");
    assert!(utc.len() == 19 && utc.as_bytes()[10] == b'T', "{utc}");
    let lst = t.number(&format!("{DEV}.TIME_LST.LST"));
    let target = ((lst - 1.0).rem_euclid(24.0), 10.0);
    t.set(&format!("{DEV}.ON_COORD_SET.SLEW=On"));
    let t0 = Instant::now();
    t.set(&format!(
        "{DEV}.EQUATORIAL_EOD_COORD.RA;DEC={};{}",
        target.0, target.1
    ));
    assert!(
        a.saw(
            "name=\"EQUATORIAL_EOD_COORD\" state=\"Busy\"",
            Duration::from_secs(20)
        ),
        "no Busy: {}\n{}\n{}",
        t.get(&format!("{DEV}.TORUS_STATE.*")),
        a.text()
            .lines()
            .filter(|l| l.contains("message="))
            .collect::<Vec<_>>()
            .join("\n"),
        std::fs::read_to_string(dir.path().join("sim.log")).unwrap_or_default()
    );
    assert!(
        t.wait(&format!("\"{DEV}.EQUATORIAL_EOD_COORD._STATE\"==1"), 240),
        "the slew never ended: {}",
        t.get(&format!("{DEV}.TORUS_STATE.*"))
    );
    let slew_s = t0.elapsed().as_secs_f64();
    let at = (
        t.number(&format!("{DEV}.EQUATORIAL_EOD_COORD.RA")),
        t.number(&format!("{DEV}.EQUATORIAL_EOD_COORD.DEC")),
    );
    let miss = separation_arcsec(at, target);
    eprintln!("INDI slew: {slew_s:.1} s, reported {miss:.1}″ from the target");
    assert!(miss < GROSS_ARCSEC, "{at:?} vs {target:?}");
    // Both clients saw the slew's Busy and its Ok.
    for (who, c) in [("a", &a), ("b", &b)] {
        let text = c.text();
        let busy = text.find("name=\"EQUATORIAL_EOD_COORD\" state=\"Busy\"");
        let ok = text.rfind("name=\"EQUATORIAL_EOD_COORD\" state=\"Ok\"");
        assert!(
            busy.is_some() && ok > busy,
            "client {who} did not see Busy then Ok"
        );
    }
    assert!(matches!(
        t.value(&format!("{DEV}.TELESCOPE_PIER_SIDE.PIER_EAST"))
            .as_deref(),
        Some("On" | "Off")
    ));

    // Sync 30′ north: the position follows, nothing moves.
    t.set(&format!("{DEV}.ON_COORD_SET.SYNC=On"));
    t.set(&format!(
        "{DEV}.EQUATORIAL_EOD_COORD.RA;DEC={};{}",
        target.0,
        target.1 + 0.5
    ));
    assert!(t.wait(&format!("\"{DEV}.EQUATORIAL_EOD_COORD._STATE\"==1"), 30));
    let deadline = Instant::now() + Duration::from_secs(10);
    let synced = loop {
        let at = (
            t.number(&format!("{DEV}.EQUATORIAL_EOD_COORD.RA")),
            t.number(&format!("{DEV}.EQUATORIAL_EOD_COORD.DEC")),
        );
        let off = separation_arcsec(at, (target.0, target.1 + 0.5));
        if off < GROSS_ARCSEC || Instant::now() > deadline {
            break off;
        }
    };
    eprintln!("INDI sync 30′: reported {synced:.1}″ from the synced place");
    assert!(synced < GROSS_ARCSEC, "{synced}");
    assert_eq!(t.state("TELESCOPE_TRACK_STATE"), "Busy", "still tracking");
    // The sync is the model's first observation: an offset of about 30′ in declination.
    assert!(
        t.wait(&format!("\"{DEV}.TORUS_POINTING.OBSERVATIONS\">=1"), 30),
        "{}",
        t.get(&format!("{DEV}.TORUS_POINTING.*"))
    );
    let id = t.number(&format!("{DEV}.TORUS_POINTING.ID"));
    eprintln!("INDI pointing model after the sync: ID {id:.1}″");
    assert!((id.abs() - 1800.0).abs() < GROSS_ARCSEC, "ID {id}");
    assert_eq!(t.state("TORUS_AXIS_STATE"), "Ok");
    assert_eq!(
        t.value(&format!("{DEV}.TORUS_AXIS_STATE.RA_STATE"))
            .as_deref(),
        Some("Running")
    );

    // Timed guide pulses: Busy while guiding, then Ok.
    t.set(&format!(
        "{DEV}.TELESCOPE_TIMED_GUIDE_NS.TIMED_GUIDE_N;TIMED_GUIDE_S=1000;0"
    ));
    assert!(a.saw(
        "name=\"TELESCOPE_TIMED_GUIDE_NS\" state=\"Busy\"",
        Duration::from_secs(10)
    ));
    assert!(t.wait(&format!("\"{DEV}.TELESCOPE_TIMED_GUIDE_NS._STATE\"==1"), 30));
    t.set(&format!(
        "{DEV}.TELESCOPE_TIMED_GUIDE_WE.TIMED_GUIDE_W;TIMED_GUIDE_E=0;800"
    ));
    assert!(t.wait(&format!("\"{DEV}.TELESCOPE_TIMED_GUIDE_WE._STATE\"==1"), 30));

    // Park: Busy while parking, then PARK with Ok.
    t.set(&format!("{DEV}.TELESCOPE_PARK.PARK=On"));
    assert!(t.wait(&format!("\"{DEV}.TELESCOPE_PARK.PARK\"==1"), 10));
    let deadline = Instant::now() + Duration::from_secs(240);
    while t.value(&format!("{DEV}.TORUS_STATE.STATE")).as_deref() != Some("Parked") {
        assert!(
            Instant::now() < deadline,
            "never parked: {}",
            t.get(&format!("{DEV}.TORUS_STATE.*"))
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    drop((a.stream, b.stream));
}

#[test]
fn malformed_and_hostile_clients_get_refusals_and_affect_no_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port) = (47_913, 47_914);
    let _sim = sim(dir.path(), zenoh, port);
    let t = Tools {
        port: port.to_string(),
    };
    let watcher = Listener::connect(port);
    assert!(watcher.saw("defNumberVector", Duration::from_secs(30)));

    let exchange = |bytes: &[u8]| -> (String, bool) {
        let mut s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
        s.set_read_timeout(Some(Duration::from_millis(500)))
            .expect("timeout");
        // The server may close while this is still being written (garbage, too long).
        let _ = s.write_all(bytes);
        // Whatever comes within 3 s (updates keep coming to a client that asked for the
        // properties), and whether the server closed the connection.
        let mut out = Vec::new();
        let mut buf = [0u8; 65536];
        let deadline = Instant::now() + Duration::from_secs(3);
        let closed = loop {
            if Instant::now() > deadline {
                break false;
            }
            match s.read(&mut buf) {
                Ok(0) => break true,
                Ok(n) => out.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionReset => break true,
                Err(_) => break false,
            }
        };
        (String::from_utf8_lossy(&out).into_owned(), closed)
    };
    // Unknown property, wrong kind, read-only, out of range, not a number: each a clear
    // refusal, nothing changes.
    let (r, _) = exchange(
        br#"<getProperties version='1.7'/>
<newSwitchVector device='Torus Mount' name='BOGUS'><oneSwitch name='X'>On</oneSwitch></newSwitchVector>
<newNumberVector device='Torus Mount' name='TELESCOPE_PARK'><oneNumber name='PARK'>1</oneNumber></newNumberVector>
<newNumberVector device='Torus Mount' name='HORIZONTAL_COORD'><oneNumber name='ALT'>45</oneNumber></newNumberVector>
<newNumberVector device='Torus Mount' name='GEOGRAPHIC_COORD'><oneNumber name='LAT'>95</oneNumber></newNumberVector>
<newNumberVector device='Torus Mount' name='EQUATORIAL_EOD_COORD'><oneNumber name='RA'>abc</oneNumber><oneNumber name='DEC'>1</oneNumber></newNumberVector>
<newNumberVector device='Torus Mount' name='TELESCOPE_TIMED_GUIDE_NS'><oneNumber name='TIMED_GUIDE_N'>100000</oneNumber></newNumberVector>
"#,
    );
    for reason in [
        "no property BOGUS",
        "is not how TELESCOPE_PARK is set",
        "HORIZONTAL_COORD is read-only",
        "LAT 95 is outside",
        "is not a number",
    ] {
        assert!(r.contains(reason), "{reason:?} not in\n{r}");
    }
    let lat = t.number(&format!("{DEV}.GEOGRAPHIC_COORD.LAT"));
    assert!((lat - 4.6015).abs() < 1e-3, "{lat}");
    // Malformed XML: a message saying so, then that client alone is closed.
    let (r, closed) = exchange(
        b"<getProperties version='1.7'/><newSwitchVector device='x' name='y'></newTextVector>",
    );
    assert!(r.contains("malformed XML") && closed, "{r}");
    // Binary garbage, and an element far too long.
    let mut garbage = b"garbage".to_vec();
    garbage.extend((0..4096u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 11) as u8));
    let (_, closed) = exchange(&garbage);
    assert!(closed, "garbage must end the connection");
    let mut long =
        b"<newTextVector device='Torus Mount' name='TIME_UTC'><oneText name='UTC'>".to_vec();
    long.extend(std::iter::repeat_n(b'x', 100_000));
    let (r, closed) = exchange(&long);
    assert!(closed && r.contains("longer than"), "{r}");
    // A client that connects and never reads: dropped in time; the watcher is unaffected.
    let mut idle = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    idle.write_all(&b"<getProperties version='1.7'/>".repeat(2000))
        .expect("write");
    let before = watcher.text().len();
    assert!(
        watcher.saw_more(before, Duration::from_secs(20)),
        "the watcher stopped hearing updates"
    );
    // Nothing moved: still parked.
    assert_eq!(
        t.value(&format!("{DEV}.TELESCOPE_PARK.PARK")).as_deref(),
        Some("On")
    );
}

impl Listener {
    /// Wait until more arrived than `len` bytes.
    fn saw_more(&self, len: usize, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            if self.text().len() > len {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }
}
