//! The LX200 and Stellarium servers end to end: `torus sim` (the stack, its bridge and the
//! gateway, a Zenoh client of the bridge) in real time, driven over raw sockets through every
//! command of the subset, bad input and misbehaving clients, and by a third-party client:
//! INDI's own `indi_lx200generic` driver under its own `indiserver` (`apt install indi-bin`),
//! connected by TCP to our LX200 port. Positions are checked for gross errors only (the
//! real-time simulation lags with the machine's load); the figures are printed.

mod common;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use common::{KillOnDrop, sim_command, spawn_logged};

/// A real-time position this far off is a gross error (a wrong epoch is 80″ of RA, a wrong
/// sign degrees); the real-time sim's own lag is 10–60″ under load.
const GROSS_ARCSEC: f64 = 150.0;

/// `torus sim` with its bridge on `zenoh`, LX200 on `lx200` and Stellarium's protocol on
/// `stellarium` (all loopback), no Alpaca, parked at power-up.
fn sim(dir: &std::path::Path, zenoh: u16, lx200: u16, stellarium: u16) -> KillOnDrop {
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
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{zenoh}"),
            "--lx200-listen",
            &format!("127.0.0.1:{lx200}"),
            "--stellarium-listen",
            &format!("127.0.0.1:{stellarium}"),
        ],
    );
    cmd.env(
        "RUST_LOG",
        "warn,torus_nodes::mount=info,torus_gateway=info",
    );
    spawn_logged(cmd, "LX200 server listening", &dir.join("sim.log"))
}

/// One LX200 connection.
struct Lx200 {
    s: TcpStream,
}

impl Lx200 {
    fn connect(port: u16) -> Self {
        let s = TcpStream::connect(("127.0.0.1", port)).expect("connect");
        s.set_read_timeout(Some(Duration::from_secs(10)))
            .expect("timeout");
        Self { s }
    }

    fn send(&mut self, bytes: &[u8]) {
        self.s.write_all(bytes).expect("write");
    }

    /// Send a command and read its reply up to its `#`.
    fn ask(&mut self, cmd: &str) -> String {
        self.send(cmd.as_bytes());
        self.until_hash()
    }

    fn until_hash(&mut self) -> String {
        let mut out = Vec::new();
        let mut b = [0u8; 1];
        while !out.ends_with(b"#") {
            match self.s.read(&mut b) {
                Ok(1) => out.push(b[0]),
                other => panic!("reply cut short after {out:?}: {other:?}"),
            }
        }
        String::from_utf8_lossy(&out).into_owned()
    }

    /// Send a command whose reply is one byte.
    fn ask1(&mut self, cmd: &[u8]) -> u8 {
        self.send(cmd);
        let mut b = [0u8; 1];
        self.s.read_exact(&mut b).expect("one-byte reply");
        b[0]
    }

    fn ra_dec(&mut self) -> (f64, f64) {
        let ra = self.ask(":GR#");
        let dec = self.ask(":GD#");
        (
            sexagesimal(ra.trim_end_matches('#')),
            sexagesimal(dec.trim_end_matches('#')),
        )
    }

    /// Poll `:D#` until the mount stops moving (at most `within`).
    fn wait_still(&mut self, within: Duration) {
        let deadline = Instant::now() + within;
        while self.ask(":D#") != "#" {
            assert!(Instant::now() < deadline, "still slewing after {within:?}");
            std::thread::sleep(Duration::from_millis(250));
        }
    }
}

/// `HH:MM:SS`, `sDD*MM:SS`, `sDD*MM` → hours or degrees.
fn sexagesimal(s: &str) -> f64 {
    let sign = if s.starts_with('-') { -1.0 } else { 1.0 };
    let parts: Vec<f64> = s
        .trim_start_matches(['+', '-'])
        .split([':', '*', '.'])
        .map(|p| p.parse::<f64>().unwrap_or_else(|_| panic!("{s:?}")))
        .collect();
    let v = parts[0] + parts.get(1).unwrap_or(&0.0) / 60.0 + parts.get(2).unwrap_or(&0.0) / 3600.0;
    sign * v
}

fn separation_arcsec(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (ra1, d1) = ((a.0 * 15.0).to_radians(), a.1.to_radians());
    let (ra2, d2) = ((b.0 * 15.0).to_radians(), b.1.to_radians());
    let c = d1.sin() * d2.sin() + d1.cos() * d2.cos() * (ra1 - ra2).cos();
    c.clamp(-1.0, 1.0).acos().to_degrees() * 3600.0
}

fn hms(h: f64) -> String {
    let s = (h.rem_euclid(24.0) * 3600.0).round() as u32 % 86_400;
    format!("{:02}:{:02}:{:02}", s / 3600, s % 3600 / 60, s % 60)
}

fn dms(d: f64) -> String {
    let sign = if d < 0.0 { '-' } else { '+' };
    let s = (d.abs() * 3600.0).round() as u32;
    format!("{sign}{:02}*{:02}:{:02}", s / 3600, s % 3600 / 60, s % 60)
}

/// Wait until the mount has been heard through the bridge (the position is not 0/0).
fn when_heard(c: &mut Lx200) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while c.ask(":GR#") == "00:00:00#" {
        assert!(Instant::now() < deadline, "the mount was never heard");
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// A place one hour west of the meridian at +10°: high in Bogotá's sky, on either side's
/// reach.
fn target(c: &mut Lx200) -> (f64, f64) {
    let lst = sexagesimal(c.ask(":GS#").trim_end_matches('#'));
    ((lst - 1.0).rem_euclid(24.0), 10.0)
}

#[test]
fn every_lx200_command_over_a_socket_and_bad_clients_affect_no_one() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port, stel) = (47_891, 47_892, 47_893);
    let _sim = sim(dir.path(), zenoh, port, stel);
    let mut a = Lx200::connect(port);
    when_heard(&mut a);

    // Identity, site and time, with LX200's signs (Bogotá: 74.07° W → +074, UTC−5 → +05).
    assert_eq!(a.ask1(b"\x06"), b'P');
    assert_eq!(a.ask(":GVP#"), "Torus Mount#");
    assert!(a.ask(":GVN#").ends_with('#'));
    assert_eq!(a.ask(":Gt#"), "+04*36#");
    assert_eq!(a.ask(":Gg#"), "+074*04#");
    assert_eq!(a.ask(":GG#"), "+05#");
    assert_eq!(a.ask(":Gc#"), "24#");
    let (local, date) = (a.ask(":GL#"), a.ask(":GC#"));
    assert!(local.len() == 9 && local.as_bytes()[2] == b':', "{local}");
    assert!(date.len() == 9 && date.as_bytes()[2] == b'/', "{date}");
    // SkySafari's site commands are accepted (the mount keeps them).
    assert_eq!(a.ask1(b":St+04*36#"), b'1');
    assert_eq!(a.ask1(b":Sg074*04#"), b'1');
    assert_eq!(a.ask1(b":SG+05#"), b'1');

    // Precision: high by default, :U# toggles (and only for this client).
    let ra = a.ask(":GR#");
    assert!(ra.len() == 9 && ra.as_bytes()[5] == b':', "{ra}");
    a.send(b":U#");
    let (ra_low, dec_low) = (a.ask(":GR#"), a.ask(":GD#"));
    assert!(
        ra_low.len() == 8 && ra_low.as_bytes()[5] == b'.',
        "{ra_low}"
    );
    assert!(dec_low.len() == 7, "{dec_low}");
    let mut b = Lx200::connect(port);
    assert_eq!(
        b.ask(":GR#").len(),
        9,
        "another client keeps high precision"
    );
    a.send(b":U#");

    // Parked: a slew is refused with Meade's digit and words.
    let (ra, dec) = target(&mut a);
    assert_eq!(a.ask1(format!(":Sr{}#", hms(ra)).as_bytes()), b'1');
    assert_eq!(a.ask1(format!(":Sd{}#", dms(dec)).as_bytes()), b'1');
    let refused = a.ask(":MS#");
    assert!(refused.starts_with('4'), "{refused}");

    // Unpark, track, slew (Stellarium's space and 0xDF degree sign), wait on :D#.
    assert_eq!(a.ask1(b":hR#"), b'1');
    assert_eq!(a.ask1(b":Te#"), b'1');
    let (ra, dec) = target(&mut a);
    let mut sd = b"#:Sd ".to_vec();
    sd.extend(
        dms(dec)
            .replace('*', "\u{00DF}")
            .chars()
            .map(|c| c as u32 as u8),
    );
    sd.push(b'#');
    assert_eq!(a.ask1(format!("#:Sr {}#", hms(ra)).as_bytes()), b'1');
    assert_eq!(a.ask1(&sd), b'1');
    let t0 = Instant::now();
    assert_eq!(a.ask1(b":MS#"), b'0');
    assert_eq!(a.ask(":D#"), "\u{7f}#", "slewing right after :MS#");
    // The other client sees it too, and keeps its own answers.
    assert_eq!(b.ask(":D#"), "\u{7f}#");
    a.wait_still(Duration::from_secs(180));
    let slew_s = t0.elapsed().as_secs_f64();
    let landed = a.ra_dec();
    let miss = separation_arcsec(landed, (ra, dec));
    eprintln!("LX200 slew: {slew_s:.1} s, reported {miss:.1}″ from the target");
    assert!(
        miss < GROSS_ARCSEC,
        "landed at {landed:?}, target ({ra}, {dec})"
    );
    assert!(matches!(a.ask(":Gm#").as_str(), "E#" | "W#"));
    assert_eq!(a.ask(":GT#"), "60.2#", "tracking sidereal");

    // Sync 30′ north: the position follows at once, nothing moves; then back.
    assert_eq!(a.ask1(format!(":Sd{}#", dms(dec + 0.5)).as_bytes()), b'1');
    assert_eq!(a.ask(":CM#"), "Coordinates     matched.        #");
    let synced = separation_arcsec(a.ra_dec(), (ra, dec + 0.5));
    eprintln!("LX200 sync 30′: reported {synced:.1}″ from the synced place");
    assert!(synced < GROSS_ARCSEC, "{synced}");
    assert_eq!(a.ask1(format!(":Sd{}#", dms(dec)).as_bytes()), b'1');
    assert_eq!(a.ask(":CM#"), "Coordinates     matched.        #");

    // Below the horizon (twelve hours from the meridian at the equator): refused, digit 1.
    let lst = sexagesimal(a.ask(":GS#").trim_end_matches('#'));
    assert_eq!(a.ask1(format!(":Sr{}#", hms(lst + 12.0)).as_bytes()), b'1');
    assert_eq!(a.ask1(b":Sd+00*00:00#"), b'1');
    let below = a.ask(":MS#");
    assert!(below.starts_with('1'), "{below}");
    assert_eq!(a.ask(":D#"), "#", "a refused slew moves nothing");

    // Guiding and manual motion: no replies; the motion shows on :D#, and stops.
    a.send(b":Mgn0500#:Mgw0500#");
    a.send(b":RC#:Mn#");
    assert_eq!(a.ask(":D#"), "\u{7f}#", "moving north");
    a.send(b":Qn#");
    a.wait_still(Duration::from_secs(30));
    a.send(b":RS#:Me#");
    a.send(b":Q#");
    a.wait_still(Duration::from_secs(60));

    // Bad values: `0`, and nothing changes.
    for bad in [
        ":Sr25:00:00#",
        ":Sd+91*00:00#",
        ":Srjunk#",
        ":Sd#",
        ":SC13/45/26#",
    ] {
        assert_eq!(a.ask1(bad.as_bytes()), b'0', "{bad}");
    }
    // Unknown commands are ignored as a Meade mount ignores them; the stream goes on.
    a.send(b":Xyzzy#:GW#");
    assert_eq!(a.ask(":GVP#"), "Torus Mount#");
    // Binary garbage outside commands (no ':' in it) is skipped.
    let garbage: Vec<u8> = (0..4096u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .filter(|b| *b != b':' && *b != 0x06)
        .collect();
    a.send(&garbage);
    assert_eq!(a.ask("#:GVP#"), "Torus Mount#");
    // A command far too long is dropped whole, answered `0`.
    let mut long = b":".to_vec();
    long.extend(std::iter::repeat_n(b'9', 10_000));
    long.push(b'#');
    assert_eq!(a.ask1(&long), b'0');
    // A partial command is forgotten after a second of silence.
    a.send(b":Sr06:4");
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(a.ask(":GVP#"), "Torus Mount#");

    // A client that floods commands and never reads is dropped; the others carry on.
    let mut flood = TcpStream::connect(("127.0.0.1", port)).expect("connect");
    flood
        .set_write_timeout(Some(Duration::from_secs(20)))
        .expect("timeout");
    let burst = ":GR#".repeat(4096);
    let mut sent = 0usize;
    while flood.write_all(burst.as_bytes()).is_ok() {
        sent += burst.len();
        if sent > 64 << 20 {
            panic!("64 MB sent to a client that never reads, and it was not dropped");
        }
    }
    let t = Instant::now();
    assert_eq!(b.ask(":GVP#"), "Torus Mount#");
    eprintln!(
        "a client that never read was dropped after {} kB; another answered in {:.1} ms",
        sent / 1024,
        t.elapsed().as_secs_f64() * 1e3
    );

    // Park: no reply (Meade); the mount parks.
    a.send(b":hP#");
    a.wait_still(Duration::from_secs(180));
    let log = std::fs::read_to_string(dir.path().join("sim.log")).unwrap_or_default();
    assert!(!log.contains("panicked"), "{log}");
}

/// A goto through Stellarium's binary protocol lands; the 24-byte reports follow.
#[test]
fn stellarium_protocol_goto_and_position_reports() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port, stel) = (47_894, 47_895, 47_896);
    let _sim = sim(dir.path(), zenoh, port, stel);
    let mut a = Lx200::connect(port);
    when_heard(&mut a);
    assert_eq!(a.ask1(b":hR#"), b'1');
    assert_eq!(a.ask1(b":Te#"), b'1');
    let (ra, dec) = target(&mut a);

    let mut s = TcpStream::connect(("127.0.0.1", stel)).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    let mut report = || {
        let mut m = [0u8; 24];
        s.read_exact(&mut m).expect("a 24-byte position report");
        assert_eq!(&m[0..4], &[24, 0, 0, 0]);
        let ra =
            f64::from(u32::from_le_bytes([m[12], m[13], m[14], m[15]])) * 24.0 / 4_294_967_296.0;
        let dec =
            f64::from(i32::from_le_bytes([m[16], m[17], m[18], m[19]])) * 90.0 / 1_073_741_824.0;
        assert_eq!(&m[20..24], &[0, 0, 0, 0], "status OK");
        (ra, dec)
    };
    let _ = report();
    // Goto (J2000): 20 bytes, little-endian.
    let mut goto = vec![20u8, 0, 0, 0];
    goto.extend(0i64.to_le_bytes());
    goto.extend(((ra / 24.0 * 4_294_967_296.0).round() as u32).to_le_bytes());
    goto.extend(((dec / 90.0 * 1_073_741_824.0).round() as i32).to_le_bytes());
    let mut w = TcpStream::connect(("127.0.0.1", stel)).expect("connect");
    w.write_all(&goto).expect("goto");
    // The protocol has no answer: the slew shows on :D#.
    let deadline = Instant::now() + Duration::from_secs(20);
    while a.ask(":D#") != "\u{7f}#" {
        assert!(
            Instant::now() < deadline,
            "the Stellarium goto never started a slew"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    a.wait_still(Duration::from_secs(180));
    // Reports come every half second: take fresh ones (after a second), until one is on the
    // target. On a loaded host the real-time axes may still be settling when the slew is
    // reported over (CI once saw 177″ one second on): up to 10 s.
    let t = Instant::now();
    let mut at = report();
    let mut miss = f64::INFINITY;
    while t.elapsed() < Duration::from_secs(10) {
        at = report();
        miss = separation_arcsec(at, (ra, dec));
        if t.elapsed() >= Duration::from_secs(1) && miss < GROSS_ARCSEC {
            break;
        }
    }
    eprintln!(
        "Stellarium goto: reported {miss:.1}″ from the target (J2000), {:.1} s after the slew ended",
        t.elapsed().as_secs_f64()
    );
    assert!(miss < GROSS_ARCSEC, "{at:?} vs ({ra}, {dec})");
    // Garbage ends that client's connection, nobody else's.
    w.write_all(&[0xff, 0xff, 0, 0, 1, 2, 3]).expect("garbage");
    let mut buf = [0u8; 64];
    w.set_read_timeout(Some(Duration::from_secs(10)))
        .expect("timeout");
    loop {
        match w.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(_) => continue, // position reports sent before the garbage was read
        }
    }
    let _ = report();
}

/// INDI's own LX200 driver, under its own indiserver, reads our position and slews the mount.
#[test]
fn indi_lx200generic_reads_the_position_and_slews_through_our_port() {
    if Command::new("indiserver").arg("--help").output().is_err() {
        panic!("indiserver not found: apt install indi-bin (.ci/run installs it)");
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let (zenoh, port, stel, indi) = (47_897, 47_898, 47_899, 47_900);
    let _sim = sim(dir.path(), zenoh, port, stel);
    let mut a = Lx200::connect(port);
    when_heard(&mut a);
    assert_eq!(a.ask1(b":hR#"), b'1');
    assert_eq!(a.ask1(b":Te#"), b'1');

    let sock = dir.path().join("indiserver.sock");
    let mut server = Command::new("indiserver");
    server
        .args(["-u", sock.to_str().expect("utf8"), "-p", &indi.to_string()])
        .arg("indi_lx200generic");
    let _indi = spawn_logged(server, "startup", &dir.path().join("indiserver.log"));
    let dev = "Standard LX200";
    let p = indi.to_string();
    let getprop = |what: &str| -> String {
        let out = Command::new("indi_getprop")
            .args(["-p", &p, "-t", "5", what])
            .output()
            .expect("indi_getprop");
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let setprop = |what: &str| {
        let out = Command::new("indi_setprop")
            .args(["-p", &p, what])
            .output()
            .expect("indi_setprop");
        assert!(out.status.success(), "{what}: {out:?}");
    };
    let eval = |cond: &str, secs: u32| -> bool {
        Command::new("indi_eval")
            .args(["-p", &p, "-t", &secs.to_string(), "-w", cond])
            .status()
            .expect("indi_eval")
            .success()
    };
    // Wait for the driver to define its properties (indiserver starts it).
    let deadline = Instant::now() + Duration::from_secs(30);
    while !getprop(&format!("{dev}.CONNECTION_MODE.*")).contains("CONNECTION_TCP") {
        assert!(
            Instant::now() < deadline,
            "the driver never defined CONNECTION_MODE"
        );
    }
    setprop(&format!("{dev}.CONNECTION_MODE.CONNECTION_TCP=On"));
    // Choosing TCP defines the TCP connection's properties (a fresh machine starts the driver
    // on serial; one whose ~/.indi remembers TCP has them at once).
    let deadline = Instant::now() + Duration::from_secs(30);
    while !getprop(&format!("{dev}.DEVICE_ADDRESS.*")).contains("ADDRESS") {
        assert!(
            Instant::now() < deadline,
            "no DEVICE_ADDRESS after choosing TCP"
        );
    }
    // Its network search stays off: it must never scan the network.
    let deadline = Instant::now() + Duration::from_secs(30);
    let search = loop {
        let search = getprop(&format!("{dev}.DEVICE_LAN_SEARCH.*"));
        if search.contains("INDI_DISABLED") || Instant::now() >= deadline {
            break search;
        }
    };
    if !search.contains("INDI_DISABLED=On") {
        setprop(&format!("{dev}.DEVICE_LAN_SEARCH.INDI_DISABLED=On"));
    }
    let search = getprop(&format!("{dev}.DEVICE_LAN_SEARCH.*"));
    assert!(search.contains("INDI_DISABLED=On"), "{search}");
    setprop(&format!(
        "{dev}.DEVICE_ADDRESS.ADDRESS;PORT=127.0.0.1;{port}"
    ));
    setprop(&format!("{dev}.CONNECTION.CONNECT=On"));
    assert!(
        eval(&format!("\"{dev}.CONNECTION._STATE\"==1"), 30),
        "lx200generic did not connect: {}",
        getprop(&format!("{dev}.CONNECTION.*"))
    );
    // Its position is ours (both JNow).
    let deadline = Instant::now() + Duration::from_secs(30);
    let ours = a.ra_dec();
    let theirs = loop {
        let text = getprop(&format!("{dev}.EQUATORIAL_EOD_COORD.*"));
        let value = |name: &str| {
            text.lines()
                .find_map(|l| {
                    l.split_once(&format!(".{name}="))
                        .map(|(_, v)| v.trim().to_string())
                })
                .and_then(|v| v.parse::<f64>().ok())
        };
        if let (Some(r), Some(d)) = (value("RA"), value("DEC"))
            && (r, d) != (0.0, 0.0)
        {
            break (r, d);
        }
        assert!(
            Instant::now() < deadline,
            "no position from the driver: {text}"
        );
    };
    let apart = separation_arcsec(ours, theirs);
    assert!(apart < GROSS_ARCSEC, "driver {theirs:?}, ours {ours:?}");

    // Slew with ON_COORD_SET=SLEW; the driver's state goes Busy, then Ok.
    let (ra, dec) = target(&mut a);
    setprop(&format!("{dev}.ON_COORD_SET.SLEW=On"));
    let t0 = Instant::now();
    setprop(&format!("{dev}.EQUATORIAL_EOD_COORD.RA;DEC={ra};{dec}"));
    assert!(
        eval(&format!("\"{dev}.EQUATORIAL_EOD_COORD._STATE\"==1"), 240),
        "the slew never ended in the driver's eyes"
    );
    a.wait_still(Duration::from_secs(60));
    let landed = a.ra_dec();
    let miss = separation_arcsec(landed, (ra, dec));
    eprintln!(
        "indi_lx200generic slew: {:.1} s, reported {miss:.1}″ from the target",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        miss < GROSS_ARCSEC,
        "landed at {landed:?}, target ({ra}, {dec})"
    );
}
