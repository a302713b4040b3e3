//! Fuzzing on stable Rust: every decoder that takes outside input, fed mutated valid inputs
//! (bit flips, bytes set, inserted, deleted, duplicated, spliced from another seed, boundary
//! values) and random ones, with a deterministic generator so a run can be repeated. A panic
//! is caught, counted and its input kept; every other outcome (a value or an error) is a
//! pass. `torus fuzz` runs it; `scripts/test` runs a short sweep through the unit test.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Instant;

use torus_protocol::remote::{
    AxisStateMsg, MountCommandMsg, MountStatusMsg, Payload, PlateSolveMsg, RemoteCommand,
    SetpointMsg, TelescopeCommandMsg, TelescopeReplyMsg, TelescopeSettingsMsg, TelescopeStatusMsg,
    VERSION,
};

/// xorshift64*: fast, deterministic, good enough to pick mutations.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        // Never the all-zero state.
        Self(seed ^ 0x9E37_79B9_7F4A_7C15 | 1)
    }
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.0;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.0 = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform in 0..n (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

const INTERESTING: [u8; 8] = [0x00, 0x01, 0x7F, 0x80, 0xFF, b'<', b'#', b':'];
/// The longest input generated: decoders see the lengths they are built for, and beyond.
const MAX_LEN: usize = 4096;

/// A mutated copy of one of `seeds` (or, one time in sixteen, random bytes).
pub fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if seeds.is_empty() || rng.below(16) == 0 {
        let n = rng.below(64);
        return (0..n).map(|_| rng.next_u64() as u8).collect();
    }
    let mut v = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(8) {
        let len = v.len();
        match rng.below(8) {
            0 if len > 0 => {
                let i = rng.below(len);
                v[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                v[i] = rng.next_u64() as u8;
            }
            2 if len > 0 => {
                let i = rng.below(len);
                v[i] = INTERESTING[rng.below(INTERESTING.len())];
            }
            3 => {
                let at = rng.below(len + 1);
                let n = 1 + rng.below(16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                v.splice(at..at, bytes);
            }
            4 if len > 0 => {
                let at = rng.below(len);
                let end = (at + 1 + rng.below(32)).min(len);
                v.drain(at..end);
            }
            5 if len > 0 => {
                let at = rng.below(len);
                let end = (at + 1 + rng.below(64)).min(len);
                let copy = v[at..end].to_vec();
                let to = rng.below(len + 1);
                v.splice(to..to, copy);
            }
            6 => {
                let other = &seeds[rng.below(seeds.len())];
                if !other.is_empty() {
                    let from = rng.below(other.len());
                    let to = rng.below(v.len() + 1);
                    v.truncate(to);
                    v.extend_from_slice(&other[from..]);
                }
            }
            _ if len > 0 => v.truncate(rng.below(len)),
            _ => v.push(rng.next_u64() as u8),
        }
    }
    v.truncate(MAX_LEN);
    v
}

/// One decoder under fuzz: its valid inputs and a call that must not panic.
pub struct Target {
    pub name: &'static str,
    pub seeds: Vec<Vec<u8>>,
    pub run: fn(&[u8]),
}

/// What a run of one target found.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TargetReport {
    pub target: &'static str,
    pub inputs: u64,
    pub panics: u64,
    /// The first input that panicked, hex.
    pub first_panic: Option<String>,
    pub seconds: f64,
    pub inputs_per_s: f64,
}

fn axis_state() -> AxisStateMsg {
    AxisStateMsg {
        version: VERSION,
        axis: 1,
        time_s: 12.34,
        mode: 2,
        state: 1,
        setpoint: 45.0,
        position_deg: 44.9,
        velocity_deg_s: 0.1,
        command_hz: -1200.0,
        faults: 0x0102,
    }
}

fn remote_seeds() -> Vec<Vec<u8>> {
    use torus_protocol::can::{MountCommandKind, SetpointMode, TrackMode};
    vec![
        axis_state().encode(),
        SetpointMsg::new(SetpointMode::Position, 12.5).encode(),
        MountCommandMsg::new(RemoteCommand::Mount(MountCommandKind::ClearFaults), 3).encode(),
        MountCommandMsg::new(RemoteCommand::EStop, 1).encode(),
        TelescopeCommandMsg::goto(5.5, -20.0).encode(),
        TelescopeCommandMsg::track(TrackMode::Custom, 15.0, 1.0).encode(),
        MountStatusMsg {
            version: VERSION,
            time_s: 3.0,
            axis_state: [1, 255],
            nodes_alive: vec![1, 2, 3],
            accepted: 4,
            rejected: 1,
            malformed: 0,
            last_rejection: "velocity 1000 deg/s exceeds ±20".into(),
        }
        .encode(),
    ]
}

/// Every payload type the bridge and its clients decode, on the same bytes.
fn decode_remote(b: &[u8]) {
    let _ = AxisStateMsg::decode(b);
    let _ = SetpointMsg::decode(b);
    let _ = MountCommandMsg::decode(b);
    let _ = MountStatusMsg::decode(b);
    let _ = TelescopeCommandMsg::decode(b);
    let _ = TelescopeReplyMsg::decode(b);
    let _ = TelescopeStatusMsg::decode(b);
    let _ = TelescopeSettingsMsg::decode(b);
    let _ = PlateSolveMsg::decode(b);
}

/// The first two bytes are the id (11 bits), the rest the payload (a frame is at most 8).
fn decode_can(b: &[u8]) {
    let id = u16::from_le_bytes([
        b.first().copied().unwrap_or(0),
        b.get(1).copied().unwrap_or(0),
    ]);
    let payload = b.get(2..).unwrap_or(&[]);
    if let Ok(f) = torus_protocol::RawFrame::new(id & 0x7FF, &payload[..payload.len().min(8)]) {
        let _ = torus_protocol::Message::decode(&f);
    }
}

fn can_seeds() -> Vec<Vec<u8>> {
    use torus_protocol::Message;
    let messages = [Message::Sync { cycle: 7 }, Message::EStop { source: 1 }];
    messages
        .iter()
        .filter_map(|m| m.encode().ok())
        .map(|f| {
            let mut v = f.id.to_le_bytes().to_vec();
            v.extend_from_slice(f.data());
            v
        })
        .collect()
}

fn text(b: &[u8]) -> std::borrow::Cow<'_, str> {
    String::from_utf8_lossy(b)
}

/// A recording of a few axis states, for the MCAP reader.
fn mcap_seed() -> Vec<u8> {
    let mut r = match crate::recording::McapRecorder::new(std::io::Cursor::new(Vec::new())) {
        Ok(r) => r,
        Err(_) => return Vec::new(),
    };
    let v = serde_json::to_value(axis_state()).unwrap_or_default();
    let frame = serde_json::json!({"id": 0x80, "node": 4, "node_name": "x", "data": [1, 2, 3],
        "message": "Sync", "error": ""});
    for k in 0..3u64 {
        let _ = r.record("/axis/declination/state", "torus.AxisState", &v, k);
        let _ = r.record("/can/frames", "torus.CanFrame", &frame, k);
    }
    r.finish().map(|(c, _)| c.into_inner()).unwrap_or_default()
}

/// Every decoder that takes outside input, with its seeds.
pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "can",
            seeds: can_seeds(),
            run: decode_can,
        },
        Target {
            name: "zenoh",
            seeds: remote_seeds(),
            run: decode_remote,
        },
        Target {
            name: "config",
            seeds: vec![include_bytes!("../config/torus.toml").to_vec()],
            run: |b| {
                let _ = crate::config::TorusConfig::parse(&text(b), "fuzz");
            },
        },
        Target {
            name: "csv",
            seeds: vec![
                b"# axis: ascension\n# period_s: 0.01\nt,u,y\n0,0,0\n0.01,1000,0.5\n0.02,1000,1.0\n"
                    .to_vec(),
            ],
            run: |b| {
                let _ = crate::data::parse(&text(b));
            },
        },
        Target {
            name: "mcap",
            seeds: vec![mcap_seed()],
            // What `torus plot` and `torus replay` read.
            run: |b| {
                let _ = crate::recording::read_axes(b);
                let _ = crate::recording::load_replay(b);
            },
        },
        Target {
            name: "dashboard-command",
            seeds: vec![
                br#"{"command":"goto","ra_h":5.5,"dec_deg":-20}"#.to_vec(),
                br#"{"command":"track","mode":"sidereal"}"#.to_vec(),
                br#"{"command":"estop"}"#.to_vec(),
            ],
            run: |b| {
                let _ = torus_gateway::web::commands::PageCommand::parse(b);
            },
        },
        Target {
            name: "indi-xml",
            seeds: vec![
                br#"<getProperties version="1.7"/><newNumberVector device="Torus Mount" name="EQUATORIAL_EOD_COORD"><oneNumber name="RA">5.5</oneNumber><oneNumber name="DEC">-20</oneNumber></newNumberVector>"#.to_vec(),
                br#"<newSwitchVector device="Torus Mount" name="TELESCOPE_PARK"><oneSwitch name="UNPARK">On</oneSwitch></newSwitchVector>"#.to_vec(),
            ],
            run: |b| {
                let mut s = torus_gateway::indi::xml::XmlStream::default();
                let mut out = Vec::new();
                let _ = s.push(b, &mut out);
            },
        },
        Target {
            name: "lx200",
            seeds: vec![
                b":Sr05:35:17#".to_vec(),
                b":Sd-05*23:28#".to_vec(),
                b":MS#".to_vec(),
                b":GR#".to_vec(),
            ],
            run: |b| {
                let _ = torus_gateway::lx200::command::parse(b);
            },
        },
        Target {
            name: "stellarium",
            seeds: vec![{
                let mut v = vec![20u8, 0, 0, 0];
                v.extend_from_slice(&[0u8; 8]);
                v.extend_from_slice(&0x4000_0000u32.to_le_bytes());
                v.extend_from_slice(&0x1000_0000i32.to_le_bytes());
                v
            }],
            run: |b| {
                let mut buf = b.to_vec();
                let mut out = Vec::new();
                let _ = torus_gateway::stellarium::decode(&mut buf, &mut out);
            },
        },
        Target {
            name: "alpaca",
            seeds: vec![
                b"PUT\n/api/v1/telescope/0/slewtocoordinatesasync\n\nRightAscension=5.5&Declination=-20&ClientID=1&ClientTransactionID=2".to_vec(),
                b"GET\n/api/v1/telescope/0/rightascension\nClientID=1\n".to_vec(),
            ],
            // Method, path, query and body on four lines.
            run: |b| {
                let t = text(b);
                let mut parts = t.splitn(4, '\n');
                let (m, p, q, body) = (
                    parts.next().unwrap_or(""),
                    parts.next().unwrap_or(""),
                    parts.next().filter(|q| !q.is_empty()),
                    parts.next().unwrap_or(""),
                );
                let _ = torus_gateway::alpaca::request::parse(m, p, q, body.as_bytes());
            },
        },
    ]
}

/// Feed `target` `inputs` inputs from `seed`; `progress` is told the count now and then.
pub fn run(target: &Target, inputs: u64, seed: u64, mut progress: impl FnMut(u64)) -> TargetReport {
    let mut rng = Rng::new(seed ^ target.name.len() as u64);
    let started = Instant::now();
    let (mut panics, mut first_panic) = (0u64, None);
    for k in 0..inputs {
        let input = mutate(&mut rng, &target.seeds);
        if catch_unwind(AssertUnwindSafe(|| (target.run)(&input))).is_err() {
            panics += 1;
            first_panic.get_or_insert_with(|| input.iter().map(|b| format!("{b:02x}")).collect());
        }
        if k % 100_000 == 0 {
            progress(k);
        }
    }
    let seconds = started.elapsed().as_secs_f64();
    TargetReport {
        target: target.name,
        inputs,
        panics,
        first_panic,
        seconds,
        inputs_per_s: inputs as f64 / seconds.max(1e-9),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutations_are_deterministic_and_bounded() {
        let seeds = vec![b"hello world".to_vec()];
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        for _ in 0..1000 {
            let (x, y) = (mutate(&mut a, &seeds), mutate(&mut b, &seeds));
            assert_eq!(x, y);
            assert!(x.len() <= MAX_LEN);
        }
    }

    #[test]
    fn every_seed_is_valid_input_and_no_decoder_panics_on_a_short_sweep() {
        let targets = targets();
        assert_eq!(targets.len(), 10);
        for t in &targets {
            assert!(
                !t.seeds.is_empty() && t.seeds.iter().all(|s| !s.is_empty()),
                "{}",
                t.name
            );
        }
        // The seeds decode (they are what the mutations start from).
        assert!(AxisStateMsg::decode(&remote_seeds()[0]).is_ok());
        assert!(crate::recording::read_axes(&mcap_seed()).is_ok());
        assert!(
            crate::config::TorusConfig::parse(include_str!("../config/torus.toml"), "x").is_ok()
        );
        // Panics are caught and counted by `run`; here there must be none.
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let reports: Vec<_> = targets
            .iter()
            .map(|t| run(t, if t.name == "config" { 300 } else { 5_000 }, 1, |_| {}))
            .collect();
        std::panic::set_hook(prev);
        for r in &reports {
            assert_eq!(r.panics, 0, "{r:?}");
        }
    }
}
