//! Fuzzing on stable Rust: every decoder that takes outside input, fed mutated valid inputs
//! (bit flips, bytes set, inserted, deleted, duplicated, spliced from another seed, boundary
//! values) and random ones, with a deterministic generator so a run can be repeated. A panic
//! is caught, counted and its input kept; every other outcome (a value or an error) is a
//! pass. Where a decoder's messages have structure, a quarter of the inputs are generated from
//! it instead: well-formed messages with arbitrary field values (NaN, infinities, extremes,
//! long lists), so the checks behind the parser are reached as often as the parser.
//! `torus fuzz` runs it; `scripts/test` runs a short sweep through the unit test, which also
//! bounds what a decoder may allocate for its input.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Instant;

use torus_protocol::remote::{
    AxisStateMsg, MountCommandMsg, MountStatusMsg, NodeTimingMsg, Payload, PlateSolveMsg,
    RemoteCommand, SetpointMsg, TelescopeCommandMsg, TelescopeReplyMsg, TelescopeSettingsMsg,
    TelescopeStatusMsg, TimingFiguresMsg, VERSION,
};
use torus_protocol::telescope::TelescopeCommand;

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
    /// Structure-aware inputs: a well-formed message with arbitrary fields.
    pub generate: Option<fn(&mut Rng) -> Vec<u8>>,
}

/// A float anywhere on the line: ordinary, huge, tiny, signed zero, infinite, NaN.
fn any_f64(rng: &mut Rng) -> f64 {
    match rng.below(8) {
        0 => f64::from_bits(rng.next_u64()),
        1 => [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -0.0,
            f64::MAX,
            f64::MIN_POSITIVE,
        ][rng.below(6)],
        _ => (rng.next_u64() as i64 as f64) / 1e15,
    }
}

fn any_text(rng: &mut Rng) -> String {
    let n = [0, 1, 16, 200, 1000][rng.below(5)];
    (0..n)
        .map(|_| char::from_u32(rng.next_u64() as u32 % 0x11_0000).unwrap_or('?'))
        .collect()
}

/// Every remote payload type with arbitrary fields.
fn generate_remote(rng: &mut Rng) -> Vec<u8> {
    use torus_protocol::can::{AxisState, MountCommandKind, SetpointMode, TrackMode};
    let mode = [
        SetpointMode::Position,
        SetpointMode::Velocity,
        SetpointMode::Stop,
    ][rng.below(3)];
    match rng.below(6) {
        0 => AxisStateMsg {
            version: if rng.below(8) == 0 {
                rng.next_u64() as u8
            } else {
                VERSION
            },
            axis: rng.next_u64() as u8,
            time_s: any_f64(rng),
            mode: SetpointMode::ALL[rng.below(SetpointMode::ALL.len())],
            state: AxisState::ALL[rng.below(AxisState::ALL.len())],
            setpoint: any_f64(rng) as f32,
            position_deg: any_f64(rng) as f32,
            velocity_deg_s: any_f64(rng) as f32,
            command_hz: any_f64(rng) as f32,
            faults: rng.next_u64() as u32,
        }
        .encode(),
        1 => SetpointMsg::new(mode, any_f64(rng)).encode(),
        2 => MountCommandMsg::new(
            RemoteCommand::Mount(MountCommandKind::ClearFaults),
            rng.next_u64() as u8,
        )
        .encode(),
        3 => TelescopeCommandMsg::new(TelescopeCommand::goto(any_f64(rng), any_f64(rng))).encode(),
        4 => TelescopeCommandMsg::new(TelescopeCommand::track(
            TrackMode::Custom,
            any_f64(rng),
            any_f64(rng),
        ))
        .encode(),
        _ => MountStatusMsg {
            version: VERSION,
            time_s: any_f64(rng),
            axis_state: [0, 1].map(|_| AxisState::ALL.get(rng.below(8)).copied()),
            nodes_alive: (0..rng.below(300)).map(|_| rng.next_u64() as u8).collect(),
            accepted: rng.next_u64() as u32,
            rejected: rng.next_u64() as u32,
            malformed: rng.next_u64() as u32,
            last_rejection: any_text(rng),
        }
        .encode(),
    }
}

/// A frame of every command the catalogue knows, from any node, with its length or another.
fn generate_can(rng: &mut Rng) -> Vec<u8> {
    use torus_protocol::Command;
    let c = Command::ALL[rng.below(Command::ALL.len())];
    let id = torus_protocol::can::frame_id(rng.next_u64() as u8 & 0x7F, c);
    let len = if rng.below(4) == 0 {
        rng.below(9)
    } else {
        c.dlc()
    };
    let mut v = id.to_le_bytes().to_vec();
    v.extend((0..len).map(|_| rng.next_u64() as u8));
    v
}

/// Plant-link requests and replies with arbitrary fields.
fn generate_plant(rng: &mut Rng) -> Vec<u8> {
    use torus_protocol::plant_link::{PlantReply, PlantRequest, encode};
    let (axis, cycle, id) = (
        rng.next_u64() as u8,
        rng.next_u64() as u32,
        rng.next_u64() as u32,
    );
    let r = match rng.below(6) {
        0 => encode(id, &PlantRequest::ReadEncoder { axis, cycle }),
        1 => encode(
            id,
            &PlantRequest::SetDrive {
                axis,
                cycle,
                hz: any_f64(rng),
            },
        ),
        2 => encode(
            id,
            &PlantRequest::SetLoad {
                axis,
                hz: any_f64(rng),
            },
        ),
        3 => encode(
            id,
            &PlantReply::Encoder {
                axis,
                cycle,
                counts: rng.next_u64() as i64,
                edge_age_s: (rng.below(2) == 0).then(|| any_f64(rng)),
            },
        ),
        4 => encode(
            id,
            &PlantReply::Truth {
                axis,
                time_s: any_f64(rng),
                position_deg: any_f64(rng),
                velocity_deg_s: any_f64(rng),
                applied_hz: any_f64(rng),
            },
        ),
        _ => encode(id, &PlantReply::Error(any_text(rng))),
    };
    r.unwrap_or_default()
}

/// What the simulated hardware and the plant process decode from each other's datagrams.
fn decode_plant(b: &[u8]) {
    use torus_protocol::plant_link::{PlantReply, PlantRequest, decode};
    if let Ok((_, r)) = decode::<PlantRequest>(b) {
        let _ = r.validate();
    }
    let _ = decode::<PlantReply>(b);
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
        mode: torus_protocol::can::SetpointMode::Position,
        state: torus_protocol::can::AxisState::Running,
        setpoint: 45.0,
        position_deg: 44.9,
        velocity_deg_s: 0.1,
        command_hz: -1200.0,
        faults: 0x0102,
    }
}

fn remote_seeds() -> Vec<Vec<u8>> {
    use torus_protocol::can::{AxisState, MountCommandKind, SetpointMode, TrackMode};
    vec![
        axis_state().encode(),
        SetpointMsg::new(SetpointMode::Position, 12.5).encode(),
        MountCommandMsg::new(RemoteCommand::Mount(MountCommandKind::ClearFaults), 3).encode(),
        MountCommandMsg::new(RemoteCommand::EStop, 1).encode(),
        TelescopeCommandMsg::new(TelescopeCommand::goto(5.5, -20.0)).encode(),
        TelescopeCommandMsg::new(TelescopeCommand::track(TrackMode::Custom, 15.0, 1.0)).encode(),
        MountStatusMsg {
            version: VERSION,
            time_s: 3.0,
            axis_state: [Some(AxisState::Running), None],
            nodes_alive: vec![1, 2, 3],
            accepted: 4,
            rejected: 1,
            malformed: 0,
            last_rejection: "velocity 1000 deg/s exceeds ±20".into(),
        }
        .encode(),
        NodeTimingMsg {
            version: VERSION,
            node: 3,
            name: "ascension-controller".into(),
            wake: TimingFiguresMsg {
                measured: true,
                p50_us: 20,
                p99_us: 90,
                p999_us: 300,
                p9999_us: 400,
                max_us: 2_900,
                over_budget: 1,
            },
            run: TimingFiguresMsg::default(),
            cycle: TimingFiguresMsg::default(),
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
    let _ = NodeTimingMsg::decode(b);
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
    let mut r = match torus_recording::McapRecorder::new(std::io::Cursor::new(Vec::new())) {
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

fn plant_seeds() -> Vec<Vec<u8>> {
    use torus_protocol::plant_link::{PlantReply, PlantRequest, encode};
    [
        encode(7, &PlantRequest::ReadEncoder { axis: 0, cycle: 12 }),
        encode(
            8,
            &PlantRequest::SetDrive {
                axis: 1,
                cycle: 12,
                hz: -1500.0,
            },
        ),
        encode(
            9,
            &PlantReply::Encoder {
                axis: 0,
                cycle: 12,
                counts: -4242,
                edge_age_s: Some(0.003),
            },
        ),
        encode(10, &PlantReply::Ack),
    ]
    .into_iter()
    .filter_map(Result::ok)
    .collect()
}

/// Every decoder that takes outside input, with its seeds.
pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "plant-link",
            seeds: plant_seeds(),
            run: decode_plant,
            generate: Some(generate_plant),
        },
        Target {
            name: "http-headers",
            seeds: vec![
                format!("torus_session={}; theme=dark", "ab".repeat(32)).into_bytes(),
                b"Basic b3BlcmF0b3I6czNjcmV0".to_vec(),
                b"operator:s3cret\n# a comment\nobserver:x\n".to_vec(),
            ],
            // The headers and files the gateways read themselves (hyper parses the rest): the
            // dashboard's session cookie, Alpaca's basic authentication and its users file.
            run: |b| {
                let t = text(b);
                let _ = torus_gateway::web::auth::cookie_token(Some(&t));
                if let Ok(users) = torus_gateway::serving::Users::parse("operator:s3cret") {
                    let _ = users.admits(Some(&t));
                }
                let _ = torus_gateway::serving::Users::parse(&t);
            },
            generate: None,
        },
        Target {
            name: "can",
            seeds: can_seeds(),
            run: decode_can,
            generate: Some(generate_can),
        },
        Target {
            name: "zenoh",
            seeds: remote_seeds(),
            run: decode_remote,
            generate: Some(generate_remote),
        },
        Target {
            name: "config",
            seeds: vec![include_bytes!("../config/torus.toml").to_vec()],
            run: |b| {
                let _ = torus_config::TorusConfig::parse(&text(b), "fuzz");
            },
            generate: None,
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
            generate: None,
        },
        Target {
            name: "mcap",
            seeds: vec![mcap_seed()],
            // What `torus plot` and `torus replay` read.
            run: |b| {
                let _ = torus_recording::read_axes(b);
                let _ = torus_recording::load_replay(b);
            },
            generate: None,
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
            generate: None,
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
            generate: None,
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
            generate: None,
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
            generate: None,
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
            generate: None,
        },
    ]
}

/// Feed `target` `inputs` inputs from `seed`; `progress` is told the count now and then.
pub fn run(target: &Target, inputs: u64, seed: u64, mut progress: impl FnMut(u64)) -> TargetReport {
    let mut rng = Rng::new(seed ^ target.name.len() as u64);
    let started = Instant::now();
    let (mut panics, mut first_panic) = (0u64, None);
    for k in 0..inputs {
        let input = match target.generate {
            Some(g) if rng.below(4) == 0 => g(&mut rng),
            _ => mutate(&mut rng, &target.seeds),
        };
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

/// The lib's test binary counts every allocation of its thread while a decoder runs, so the
/// sweep can bound what an input makes a decoder hold.
#[cfg(test)]
mod counting {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        static LIVE: Cell<isize> = const { Cell::new(0) };
        static PEAK: Cell<isize> = const { Cell::new(0) };
    }

    fn note(delta: isize) {
        let _ = LIVE.try_with(|l| {
            let v = l.get() + delta;
            l.set(v);
            let _ = PEAK.try_with(|p| p.set(p.get().max(v)));
        });
    }

    pub struct Counting;

    // SAFETY: every call is System's own; the bookkeeping allocates nothing.
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            note(l.size() as isize);
            // SAFETY: as the caller's contract for `alloc`.
            unsafe { System.alloc(l) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            note(-(l.size() as isize));
            // SAFETY: `p` came from `System` with `l`.
            unsafe { System.dealloc(p, l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
            note(new as isize - l.size() as isize);
            // SAFETY: as the caller's contract for `realloc`.
            unsafe { System.realloc(p, l, new) }
        }
    }

    #[global_allocator]
    static A: Counting = Counting;

    /// The most this thread held at once while `f` ran, beyond what it held before, bytes.
    pub fn peak_during(f: impl FnOnce()) -> usize {
        let base = LIVE.with(Cell::get);
        PEAK.with(|p| p.set(base));
        f();
        (PEAK.with(Cell::get) - base).max(0) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// What a decoder may hold for an input of `len` bytes: its fixed working set and a
    /// multiple of the input (text decoders build trees of what they read).
    fn allowance(target: &str, len: usize) -> usize {
        let (fixed, per_byte) = match target {
            "config" => (256 << 10, 32),
            // zstd's window (128 kB) and what a chunk really decompresses to.
            "mcap" => (512 << 10, 64),
            "indi-xml" | "alpaca" | "dashboard-command" | "csv" => (64 << 10, 16),
            _ => (16 << 10, 8),
        };
        fixed + per_byte * len
    }

    #[test]
    fn no_input_makes_a_decoder_hold_more_than_its_size_allows() {
        let prev = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let (mut worst, mut failed) = (Vec::new(), Vec::new());
        for t in targets() {
            let mut rng = Rng::new(3);
            let n = if t.name == "config" { 200 } else { 3_000 };
            let (mut peak_max, mut at_len, mut over) = (0usize, 0usize, None);
            for _ in 0..n {
                let input = match t.generate {
                    Some(g) if rng.below(4) == 0 => g(&mut rng),
                    _ => mutate(&mut rng, &t.seeds),
                };
                let peak = counting::peak_during(|| {
                    let _ = catch_unwind(AssertUnwindSafe(|| (t.run)(&input)));
                });
                if peak > peak_max {
                    (peak_max, at_len) = (peak, input.len());
                }
                if peak > allowance(t.name, input.len()) && over.is_none() {
                    over = Some((peak, input.len()));
                }
            }
            worst.push(format!("{}: peak {peak_max} B for {at_len} B", t.name));
            if let Some((peak, len)) = over {
                failed.push(format!("{}: held {peak} B for an input of {len} B", t.name));
            }
        }
        std::panic::set_hook(prev);
        eprintln!("decoders' largest working sets: {}", worst.join("; "));
        assert!(failed.is_empty(), "{failed:?}");
    }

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
        assert_eq!(targets.len(), 12);
        for t in &targets {
            assert!(
                !t.seeds.is_empty() && t.seeds.iter().all(|s| !s.is_empty()),
                "{}",
                t.name
            );
        }
        // The seeds decode (they are what the mutations start from).
        assert!(AxisStateMsg::decode(&remote_seeds()[0]).is_ok());
        assert!(torus_recording::read_axes(&mcap_seed()).is_ok());
        assert!(
            torus_config::TorusConfig::parse(include_str!("../config/torus.toml"), "x").is_ok()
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
