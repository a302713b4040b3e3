//! The CAN frame catalogue, protocol version [`VERSION`].
//!
//! Classic CAN, 11-bit identifiers laid out as ODrive's CANSimple: `id = node << 5 | command`
//! (node 0–63, command 0–31). Node 0 is the broadcast address, so its frames — e-stop (0x000),
//! SYNC (0x001), mount command (0x002) — win arbitration against everything else. Frames to a
//! node (drive command, setpoint) carry the *addressee's* node id; frames from a node
//! (heartbeat, samples, status) carry the sender's.
//!
//! Every payload has a fixed length (checked exactly on decode) and a fixed little-endian
//! layout; units are in the field names. [`layout`] describes each layout once; the typed
//! encoder/decoder and the DBC (`torus.dbc`) are both checked against it.

use thiserror::Error;

/// Protocol version; bump on any incompatible change of an id or a layout.
pub const VERSION: u8 = 2;
/// What a heartbeat of another version is told (a test keeps it equal to [`VERSION`]).
const VERSION_EXPECTED: &str = "this protocol version (2)";
/// `EncoderSample::edge_age_us` when no edge time is known.
pub const EDGE_AGE_UNKNOWN: u16 = u16::MAX;

/// An edge age (s) as the wire carries it: whole microseconds, [`EDGE_AGE_UNKNOWN`] when none
/// is known or it does not fit (an edge 65.535 ms or more old says little about the velocity).
pub fn edge_age_to_wire(age_s: Option<f64>) -> u16 {
    match age_s {
        Some(a) if a.is_finite() && a >= 0.0 && a * 1e6 < f64::from(EDGE_AGE_UNKNOWN) - 0.5 => {
            (a * 1e6).round() as u16
        }
        _ => EDGE_AGE_UNKNOWN,
    }
}

/// The edge age (s) a wire value stands for.
pub fn edge_age_from_wire(us: u16) -> Option<f64> {
    (us != EDGE_AGE_UNKNOWN).then(|| f64::from(us) * 1e-6)
}
/// `EncoderSample::counts` travel modulo 2³²; this recovers the running count from them. Each
/// difference between consecutive samples is taken modulo 2³² (an encoder cannot turn 2³¹
/// counts, 21 000 revolutions, in one period), so the count never jumps at the wrap.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CountUnwrapper {
    last: Option<(i32, i64)>,
}

impl CountUnwrapper {
    /// The running count for the next sample's wire counts.
    pub fn unwrap(&mut self, counts: i32) -> i64 {
        let total = match self.last {
            Some((raw, total)) => total + i64::from(counts.wrapping_sub(raw)),
            None => i64::from(counts),
        };
        self.last = Some((counts, total));
        total
    }

    /// The running count of the last sample, if there was one.
    pub fn last(&self) -> Option<i64> {
        self.last.map(|(_, t)| t)
    }
}

/// The broadcast address.
pub const BROADCAST: u8 = 0;
/// Highest node id that fits the 6-bit field.
pub const MAX_NODE: u8 = 63;
/// Drive command limit of the SSt-1500-R input (Hz).
pub const DRIVE_LIMIT_HZ: i32 = 350_000;
/// [`DRIVE_LIMIT_HZ`] as error texts say it (a test keeps the two equal).
const DRIVE_RANGE: &str = "-350000..=350000 Hz";
/// Largest |setpoint| accepted on the wire (deg or deg/s); nodes apply their configured limits.
pub const SETPOINT_WIRE_LIMIT: f32 = 100_000.0;

/// Command numbers (the low 5 bits of the id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
#[repr(u8)]
pub enum Command {
    EStop = 0x00,
    Sync = 0x01,
    MountCommand = 0x02,
    Heartbeat = 0x03,
    Fault = 0x04,
    EncoderSample = 0x05,
    DriveCommand = 0x06,
    DriveStatus = 0x07,
    Setpoint = 0x08,
    AxisStatus = 0x09,
    AxisTelemetry = 0x0A,
    TelescopeGoto = 0x0B,
    TelescopeTrack = 0x0C,
    TelescopeCommand = 0x0D,
    TelescopeStatus = 0x0E,
    TelescopeTarget = 0x0F,
    TelescopeReply = 0x10,
}

impl Command {
    pub const ALL: [Command; 17] = [
        Command::EStop,
        Command::Sync,
        Command::MountCommand,
        Command::Heartbeat,
        Command::Fault,
        Command::EncoderSample,
        Command::DriveCommand,
        Command::DriveStatus,
        Command::Setpoint,
        Command::AxisStatus,
        Command::AxisTelemetry,
        Command::TelescopeGoto,
        Command::TelescopeTrack,
        Command::TelescopeCommand,
        Command::TelescopeStatus,
        Command::TelescopeTarget,
        Command::TelescopeReply,
    ];

    pub fn from_u8(v: u8) -> Option<Command> {
        Command::ALL.into_iter().find(|c| *c as u8 == v)
    }

    /// Broadcast commands exist only at node 0; all others only at nodes 1–63.
    pub fn is_broadcast(self) -> bool {
        matches!(self, Command::EStop | Command::Sync | Command::MountCommand)
    }

    pub fn name(self) -> &'static str {
        match self {
            Command::EStop => "EStop",
            Command::Sync => "Sync",
            Command::MountCommand => "MountCommand",
            Command::Heartbeat => "Heartbeat",
            Command::Fault => "Fault",
            Command::EncoderSample => "EncoderSample",
            Command::DriveCommand => "DriveCommand",
            Command::DriveStatus => "DriveStatus",
            Command::Setpoint => "Setpoint",
            Command::AxisStatus => "AxisStatus",
            Command::AxisTelemetry => "AxisTelemetry",
            Command::TelescopeGoto => "TelescopeGoto",
            Command::TelescopeTrack => "TelescopeTrack",
            Command::TelescopeCommand => "TelescopeCommand",
            Command::TelescopeStatus => "TelescopeStatus",
            Command::TelescopeTarget => "TelescopeTarget",
            Command::TelescopeReply => "TelescopeReply",
        }
    }

    /// Exact payload length.
    pub fn dlc(self) -> usize {
        layout(self).iter().map(|f| f.bytes()).sum()
    }
}

/// `node << 5 | command`.
pub const fn frame_id(node: u8, command: Command) -> u16 {
    ((node as u16) << 5) | command as u16
}

/// A classic CAN data frame as the bus carries it: an 11-bit id and 0–8 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RawFrame {
    pub id: u16,
    len: u8,
    data: [u8; 8],
}

impl RawFrame {
    pub fn new(id: u16, payload: &[u8]) -> Result<Self, DecodeError> {
        if id > 0x7FF {
            return Err(DecodeError::IdOutOfRange(u32::from(id)));
        }
        if payload.len() > 8 {
            return Err(DecodeError::TooLong(payload.len()));
        }
        let mut data = [0u8; 8];
        data[..payload.len()].copy_from_slice(payload);
        Ok(Self {
            id,
            len: payload.len() as u8,
            data,
        })
    }

    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    pub fn node(&self) -> u8 {
        (self.id >> 5) as u8
    }

    pub fn command_bits(&self) -> u8 {
        (self.id & 0x1F) as u8
    }
}

impl std::fmt::Display for RawFrame {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:03X} [{}]", self.id, self.len)?;
        for b in self.data() {
            write!(f, " {b:02X}")?;
        }
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum DecodeError {
    #[error("CAN id 0x{0:X} does not fit 11 bits")]
    IdOutOfRange(u32),
    #[error("payload of {0} bytes does not fit a classic CAN frame")]
    TooLong(usize),
    #[error("no message has id 0x{id:03X} (node {node}, command {command})")]
    UnknownId { id: u16, node: u8, command: u8 },
    #[error("{message} must carry {expected} bytes, got {got}")]
    WrongLength {
        message: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("{message}.{field} = {value} is out of range ({range})")]
    OutOfRange {
        message: &'static str,
        field: &'static str,
        value: String,
        range: &'static str,
    },
}

pub type EncodeError = DecodeError;

macro_rules! wire_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $variant:ident = $v:expr),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
        #[repr(u8)]
        pub enum $name { $($(#[$vm])* $variant = $v),+ }
        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            pub fn from_u8(v: u8) -> Option<Self> { match v { $($v => Some($name::$variant),)+ _ => None } }
            pub fn name(self) -> &'static str { match self { $($name::$variant => stringify!($variant)),+ } }
        }
    };
}

wire_enum!(
    /// What a node is.
    NodeRole { Encoder = 1, Driver = 2, AxisController = 3, SyncProducer = 4, Bridge = 5, Tool = 6, Mount = 7 }
);
wire_enum!(
    /// Node state in a heartbeat (CANopen NMT states).
    NodeState { Initializing = 0, PreOperational = 1, Operational = 2, Stopped = 3, Fault = 4 }
);
wire_enum!(
    /// Drive state machine: Disabled → (enable) Ready → (first valid command) Enabled; any fault
    /// latches Fault until a clear, which returns to Disabled.
    DriveState { Disabled = 0, Ready = 1, Enabled = 2, Fault = 3 }
);
wire_enum!(
    /// Axis-controller state.
    AxisState { Idle = 0, Running = 1, Fault = 2, EStopped = 3 }
);
wire_enum!(
    /// What the setpoint value means.
    SetpointMode {
        /// Command zero; value ignored.
        Stop = 0,
        /// value in deg/s.
        Velocity = 1,
        /// value in deg.
        Position = 2,
    }
);
wire_enum!(
    MountCommandKind { Stop = 0, ClearFaults = 1, Enable = 2, Disable = 3 }
);
wire_enum!(
    /// How the mount node tracks (`TelescopeTrack.mode`).
    TrackMode {
        /// Hold the axes where they are.
        Off = 0,
        /// 15.041067″/s: stars.
        Sidereal = 1,
        /// 14.685″/s.
        Lunar = 2,
        /// 15.0″/s: the paper's Earth rate 0.004166 °/s.
        Solar = 3,
        /// `ra_rate` ″/s (15.041067 = sidereal) and `dec_rate` ″/s.
        Custom = 4,
    }
);
wire_enum!(
    TelescopeCommandKind { Stop = 0, Park = 1, Unpark = 2 }
);
wire_enum!(
    /// Which command a `TelescopeReply` answers.
    TelescopeRequest { Goto = 0, Track = 1, Stop = 2, Park = 3, Unpark = 4 }
);
wire_enum!(
    /// Mount-node state (`TelescopeStatus.state`).
    TelescopeState { Parked = 0, Stopped = 1, Slewing = 2, Tracking = 3, Parking = 4, Flipping = 5 }
);
wire_enum!(
    PierSideCode { East = 0, West = 1, Unknown = 2 }
);
wire_enum!(
    /// Why the mount node refused the last command (`TelescopeStatus.refusal`; 0 = accepted).
    RefusalCode {
        None = 0,
        BelowHorizon = 1,
        /// The tube would hit the pier or a configured zone (at the target or on the way).
        Collision = 2,
        AxisRange = 3,
        InvalidTarget = 4,
        /// Parked: unpark first.
        Parked = 5,
        /// An axis is faulted, e-stopped or its drive is not enabled.
        NotReady = 6,
        /// Tracking stopped because the target left the working area.
        TargetLost = 7,
    }
);
wire_enum!(
    /// Why a node faulted (also the bit number + 1 of the heartbeat error bits).
    FaultCode {
        /// Driver: no valid drive command for the configured number of periods.
        CommandTimeout = 1,
        /// Controller: no encoder sample / heartbeat in time.
        EncoderTimeout = 2,
        /// Controller: the driver went silent or faulted.
        DriverLost = 3,
        /// An e-stop was received.
        EStop = 4,
        /// The hardware backend reported an error.
        Hardware = 5,
        /// Encoder: counter jumped more than physically possible in one period.
        EncoderJump = 6,
        /// SYNC stopped arriving.
        SyncLost = 7,
    }
);

impl FaultCode {
    pub fn bit(self) -> u32 {
        1 << (self as u8 - 1)
    }
}

/// Which axes a mount command addresses (bit 0 ascension, bit 1 declination).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AxisMask(u8);

impl AxisMask {
    pub const ASCENSION: AxisMask = AxisMask(0b01);
    pub const DECLINATION: AxisMask = AxisMask(0b10);
    pub const BOTH: AxisMask = AxisMask(0b11);

    /// The mask of axis `index` alone (0 ascension, 1 declination).
    pub fn only(index: u8) -> Option<Self> {
        (index < 2).then(|| AxisMask(1 << index))
    }

    pub fn new(bits: u8) -> Option<Self> {
        (bits != 0 && bits & !0b11 == 0).then_some(AxisMask(bits))
    }

    pub fn bits(self) -> u8 {
        self.0
    }

    /// `index` 0 = ascension, 1 = declination.
    pub fn contains(self, index: u8) -> bool {
        index < 2 && self.0 & (1 << index) != 0
    }
}

/// Every message of the catalogue, decoded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    /// Broadcast emergency stop: every driver zeroes and latches, every controller latches.
    EStop { source: u8 },
    /// The cycle tick: every encoder samples, every controller runs once per SYNC.
    Sync { cycle: u32 },
    MountCommand {
        command: MountCommandKind,
        axes: AxisMask,
    },
    Heartbeat {
        node: u8,
        role: NodeRole,
        state: NodeState,
        errors: u32,
        counter: u8,
    },
    /// Emergency report (CANopen EMCY): sent once when a node faults.
    Fault {
        node: u8,
        code: FaultCode,
        detail: u32,
    },
    /// `seq` = low 16 bits of the SYNC cycle sampled; `edge_age_us` = time from the last
    /// count edge to the sample, µs, or [`EDGE_AGE_UNKNOWN`] when the interface does not time
    /// edges or the last edge is 65.535 ms or more old. Consumers derive an M/T velocity from
    /// it (counts between edges ÷ the time between them).
    EncoderSample {
        node: u8,
        counts: i32,
        seq: u16,
        edge_age_us: u16,
    },
    /// To driver `node`: PWM frequency, signed, for cycle `seq`.
    DriveCommand { node: u8, hz: i32, seq: u16 },
    /// From driver `node`, once per cycle after applying: what reached the drive.
    DriveStatus {
        node: u8,
        state: DriveState,
        faults: u8,
        seq: u16,
        applied_hz: i32,
    },
    /// To controller `node`. `seq` is the sender's running count of the setpoints it has sent
    /// (wrapping, from 1), so a bus log tells them apart; receivers do not act on it.
    Setpoint {
        node: u8,
        mode: SetpointMode,
        seq: u16,
        value: f32,
    },
    AxisStatus {
        node: u8,
        mode: SetpointMode,
        state: AxisState,
        faults: u16,
        setpoint: f32,
    },
    /// Controller `node`'s view of its axis (deg, deg/s).
    AxisTelemetry {
        node: u8,
        position_deg: f32,
        velocity_deg_s: f32,
    },
    /// To mount node `node`: slew to this ICRS place, then track it.
    TelescopeGoto { node: u8, ra_h: f32, dec_deg: f32 },
    /// To mount node `node`: tracking rate (`ra_rate` ″/s of RA, `dec_rate` ″/s; used by Custom).
    TelescopeTrack {
        node: u8,
        mode: TrackMode,
        ra_rate_arcsec_s: f32,
        dec_rate_arcsec_s: f32,
    },
    /// To mount node `node`.
    TelescopeCommand {
        node: u8,
        command: TelescopeCommandKind,
    },
    /// From mount node `node`, 10 Hz and on every change: what the telescope is doing.
    TelescopeStatus {
        node: u8,
        state: TelescopeState,
        pier_side: PierSideCode,
        track: TrackMode,
        refusal: RefusalCode,
        /// Slew time left, s (0.1 s resolution, ≤ 6553.5).
        time_to_target_s: f32,
        /// Sky distance between target and the measured pointing, arcsec (0.1″, ≤ 6553.5).
        following_error_arcsec: f32,
    },
    /// From mount node `node`, 1 Hz and on a new target: the target's ICRS place.
    TelescopeTarget { node: u8, ra_h: f32, dec_deg: f32 },
    /// From mount node `node`: the verdict on each telescope command, in the order received.
    TelescopeReply {
        node: u8,
        request: TelescopeRequest,
        refusal: RefusalCode,
    },
}

/// One field of a payload.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Field {
    pub name: &'static str,
    pub kind: FieldKind,
    pub unit: &'static str,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldKind {
    U8,
    U16,
    U32,
    I16,
    I32,
    F32,
}

impl Field {
    pub fn bytes(&self) -> usize {
        match self.kind {
            FieldKind::U8 => 1,
            FieldKind::U16 | FieldKind::I16 => 2,
            FieldKind::U32 | FieldKind::I32 | FieldKind::F32 => 4,
        }
    }
}

const fn f(name: &'static str, kind: FieldKind, unit: &'static str) -> Field {
    Field { name, kind, unit }
}

use FieldKind::{F32, I16, I32, U8, U16, U32};
const LAYOUT_E_STOP: &[Field] = &[f("source", U8, "")];
const LAYOUT_SYNC: &[Field] = &[f("cycle", U32, "")];
const LAYOUT_MOUNT_COMMAND: &[Field] = &[f("command", U8, ""), f("axes", U8, "")];
const LAYOUT_HEARTBEAT: &[Field] = &[
    f("role", U8, ""),
    f("state", U8, ""),
    f("errors", U32, ""),
    f("counter", U8, ""),
    f("version", U8, ""),
];
const LAYOUT_FAULT: &[Field] = &[f("code", U16, ""), f("detail", U32, "")];
const LAYOUT_ENCODER_SAMPLE: &[Field] = &[
    f("counts", I32, "counts"),
    f("seq", U16, ""),
    f("edge_age_us", U16, "us"),
];
const LAYOUT_DRIVE_COMMAND: &[Field] = &[f("hz", I32, "Hz"), f("seq", U16, "")];
const LAYOUT_DRIVE_STATUS: &[Field] = &[
    f("state", U8, ""),
    f("faults", U8, ""),
    f("seq", U16, ""),
    f("applied_hz", I32, "Hz"),
];
const LAYOUT_SETPOINT: &[Field] = &[
    f("mode", U8, ""),
    f("reserved", U8, ""),
    f("seq", U16, ""),
    f("value", F32, "deg|deg/s"),
];
const LAYOUT_AXIS_STATUS: &[Field] = &[
    f("mode", U8, ""),
    f("state", U8, ""),
    f("faults", U16, ""),
    f("setpoint", F32, "deg|deg/s"),
];
const LAYOUT_AXIS_TELEMETRY: &[Field] = &[f("position", F32, "deg"), f("velocity", F32, "deg/s")];
const LAYOUT_TELESCOPE_GOTO: &[Field] = &[f("ra", F32, "h"), f("dec", F32, "deg")];
const LAYOUT_TELESCOPE_TRACK: &[Field] = &[
    f("mode", U8, ""),
    f("reserved", U8, ""),
    f("dec_rate", I16, "0.01 arcsec/s"),
    f("ra_rate", F32, "arcsec/s"),
];
const LAYOUT_TELESCOPE_COMMAND: &[Field] = &[f("command", U8, "")];
const LAYOUT_TELESCOPE_STATUS: &[Field] = &[
    f("state", U8, ""),
    f("pier_side", U8, ""),
    f("track", U8, ""),
    f("refusal", U8, ""),
    f("time_to_target", U16, "0.1 s"),
    f("following_error", U16, "0.1 arcsec"),
];
const LAYOUT_TELESCOPE_TARGET: &[Field] = &[f("ra", F32, "h"), f("dec", F32, "deg")];
const LAYOUT_TELESCOPE_REPLY: &[Field] = &[f("request", U8, ""), f("refusal", U8, "")];

/// Payload layout of each command, in byte order (little-endian fields, no padding).
pub fn layout(c: Command) -> &'static [Field] {
    match c {
        Command::EStop => LAYOUT_E_STOP,
        Command::Sync => LAYOUT_SYNC,
        Command::MountCommand => LAYOUT_MOUNT_COMMAND,
        Command::Heartbeat => LAYOUT_HEARTBEAT,
        Command::Fault => LAYOUT_FAULT,
        Command::EncoderSample => LAYOUT_ENCODER_SAMPLE,
        Command::DriveCommand => LAYOUT_DRIVE_COMMAND,
        Command::DriveStatus => LAYOUT_DRIVE_STATUS,
        Command::Setpoint => LAYOUT_SETPOINT,
        Command::AxisStatus => LAYOUT_AXIS_STATUS,
        Command::AxisTelemetry => LAYOUT_AXIS_TELEMETRY,
        Command::TelescopeGoto => LAYOUT_TELESCOPE_GOTO,
        Command::TelescopeTrack => LAYOUT_TELESCOPE_TRACK,
        Command::TelescopeCommand => LAYOUT_TELESCOPE_COMMAND,
        Command::TelescopeStatus => LAYOUT_TELESCOPE_STATUS,
        Command::TelescopeTarget => LAYOUT_TELESCOPE_TARGET,
        Command::TelescopeReply => LAYOUT_TELESCOPE_REPLY,
    }
}

struct Writer {
    buf: [u8; 8],
    at: usize,
}

impl Writer {
    fn new() -> Self {
        Self { buf: [0; 8], at: 0 }
    }
    fn put(&mut self, bytes: &[u8]) -> &mut Self {
        self.buf[self.at..self.at + bytes.len()].copy_from_slice(bytes);
        self.at += bytes.len();
        self
    }
    fn u8(&mut self, v: u8) -> &mut Self {
        self.put(&[v])
    }
    fn u16(&mut self, v: u16) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    fn u32(&mut self, v: u32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    fn i32(&mut self, v: i32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    fn i16(&mut self, v: i16) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
    fn f32(&mut self, v: f32) -> &mut Self {
        self.put(&v.to_le_bytes())
    }
}

struct Reader<'a> {
    data: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.data[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn i32(&mut self) -> i32 {
        i32::from_le_bytes(self.take())
    }
    fn i16(&mut self) -> i16 {
        i16::from_le_bytes(self.take())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take())
    }
}

fn range(
    message: &'static str,
    field: &'static str,
    value: impl ToString,
    range: &'static str,
) -> DecodeError {
    DecodeError::OutOfRange {
        message,
        field,
        value: value.to_string(),
        range,
    }
}

fn check_node(message: &'static str, node: u8) -> Result<(), DecodeError> {
    if node == BROADCAST || node > MAX_NODE {
        return Err(range(message, "node", node, "1..=63"));
    }
    Ok(())
}

fn check_hz(message: &'static str, field: &'static str, hz: i32) -> Result<(), DecodeError> {
    if hz.unsigned_abs() > DRIVE_LIMIT_HZ as u32 {
        return Err(range(message, field, hz, DRIVE_RANGE));
    }
    Ok(())
}

fn check_f32(message: &'static str, field: &'static str, v: f32) -> Result<(), DecodeError> {
    if !v.is_finite() || v.abs() > SETPOINT_WIRE_LIMIT {
        return Err(range(message, field, v, "finite, |x| ≤ 100000"));
    }
    Ok(())
}

/// An ICRS place: RA in [0, 24) h, Dec in [−90, 90]°.
fn check_place(message: &'static str, ra_h: f32, dec_deg: f32) -> Result<(), DecodeError> {
    if !(ra_h.is_finite() && (0.0..24.0).contains(&ra_h)) {
        return Err(range(message, "ra", ra_h, "0 ≤ ra < 24 h"));
    }
    if !(dec_deg.is_finite() && (-90.0..=90.0).contains(&dec_deg)) {
        return Err(range(message, "dec", dec_deg, "-90..=90 deg"));
    }
    Ok(())
}

/// Tracking rates: |RA| ≤ 100″/s, |Dec| ≤ 300″/s (the i16 field in 0.01″/s); returns the Dec
/// field.
fn check_rates(message: &'static str, ra: f32, dec: f32) -> Result<i16, DecodeError> {
    if !(ra.is_finite() && ra.abs() <= 100.0) {
        return Err(range(message, "ra_rate", ra, "|x| ≤ 100 arcsec/s"));
    }
    if !(dec.is_finite() && dec.abs() <= 300.0) {
        return Err(range(message, "dec_rate", dec, "|x| ≤ 300 arcsec/s"));
    }
    Ok((dec * 100.0).round() as i16)
}

/// A non-negative quantity in tenths, saturating at the u16 range (NaN → the maximum).
fn tenths(v: f32) -> u16 {
    if v.is_nan() {
        u16::MAX
    } else {
        (v * 10.0).round().clamp(0.0, f32::from(u16::MAX)) as u16
    }
}

fn enum_field<T>(
    message: &'static str,
    field: &'static str,
    v: u8,
    parse: fn(u8) -> Option<T>,
) -> Result<T, DecodeError> {
    parse(v).ok_or_else(|| range(message, field, v, "a defined value"))
}

impl Message {
    pub fn command(&self) -> Command {
        match self {
            Message::EStop { .. } => Command::EStop,
            Message::Sync { .. } => Command::Sync,
            Message::MountCommand { .. } => Command::MountCommand,
            Message::Heartbeat { .. } => Command::Heartbeat,
            Message::Fault { .. } => Command::Fault,
            Message::EncoderSample { .. } => Command::EncoderSample,
            Message::DriveCommand { .. } => Command::DriveCommand,
            Message::DriveStatus { .. } => Command::DriveStatus,
            Message::Setpoint { .. } => Command::Setpoint,
            Message::AxisStatus { .. } => Command::AxisStatus,
            Message::AxisTelemetry { .. } => Command::AxisTelemetry,
            Message::TelescopeGoto { .. } => Command::TelescopeGoto,
            Message::TelescopeTrack { .. } => Command::TelescopeTrack,
            Message::TelescopeCommand { .. } => Command::TelescopeCommand,
            Message::TelescopeStatus { .. } => Command::TelescopeStatus,
            Message::TelescopeTarget { .. } => Command::TelescopeTarget,
            Message::TelescopeReply { .. } => Command::TelescopeReply,
        }
    }

    /// Node id in the frame id (0 for broadcasts).
    pub fn node(&self) -> u8 {
        match *self {
            Message::EStop { .. } | Message::Sync { .. } | Message::MountCommand { .. } => {
                BROADCAST
            }
            Message::Heartbeat { node, .. }
            | Message::Fault { node, .. }
            | Message::EncoderSample { node, .. }
            | Message::DriveCommand { node, .. }
            | Message::DriveStatus { node, .. }
            | Message::Setpoint { node, .. }
            | Message::AxisStatus { node, .. }
            | Message::AxisTelemetry { node, .. }
            | Message::TelescopeGoto { node, .. }
            | Message::TelescopeTrack { node, .. }
            | Message::TelescopeCommand { node, .. }
            | Message::TelescopeStatus { node, .. }
            | Message::TelescopeTarget { node, .. }
            | Message::TelescopeReply { node, .. } => node,
        }
    }

    /// Validate and lay out the frame.
    pub fn encode(&self) -> Result<RawFrame, EncodeError> {
        let name = self.command().name();
        if !self.command().is_broadcast() {
            check_node(name, self.node())?;
        }
        let mut w = Writer::new();
        match *self {
            Message::EStop { source } => {
                w.u8(source);
            }
            Message::Sync { cycle } => {
                w.u32(cycle);
            }
            Message::MountCommand { command, axes } => {
                w.u8(command as u8).u8(axes.bits());
            }
            Message::Heartbeat {
                role,
                state,
                errors,
                counter,
                ..
            } => {
                w.u8(role as u8)
                    .u8(state as u8)
                    .u32(errors)
                    .u8(counter)
                    .u8(VERSION);
            }
            Message::Fault { code, detail, .. } => {
                w.u16(code as u16).u32(detail);
            }
            Message::EncoderSample {
                counts,
                seq,
                edge_age_us,
                ..
            } => {
                w.i32(counts).u16(seq).u16(edge_age_us);
            }
            Message::DriveCommand { hz, seq, .. } => {
                check_hz(name, "hz", hz)?;
                w.i32(hz).u16(seq);
            }
            Message::DriveStatus {
                state,
                faults,
                seq,
                applied_hz,
                ..
            } => {
                check_hz(name, "applied_hz", applied_hz)?;
                w.u8(state as u8).u8(faults).u16(seq).i32(applied_hz);
            }
            Message::Setpoint {
                mode, seq, value, ..
            } => {
                check_f32(name, "value", value)?;
                w.u8(mode as u8).u8(0).u16(seq).f32(value);
            }
            Message::AxisStatus {
                mode,
                state,
                faults,
                setpoint,
                ..
            } => {
                check_f32(name, "setpoint", setpoint)?;
                w.u8(mode as u8).u8(state as u8).u16(faults).f32(setpoint);
            }
            Message::AxisTelemetry {
                position_deg,
                velocity_deg_s,
                ..
            } => {
                check_f32(name, "position", position_deg)?;
                check_f32(name, "velocity", velocity_deg_s)?;
                w.f32(position_deg).f32(velocity_deg_s);
            }
            Message::TelescopeGoto { ra_h, dec_deg, .. }
            | Message::TelescopeTarget { ra_h, dec_deg, .. } => {
                check_place(name, ra_h, dec_deg)?;
                w.f32(ra_h).f32(dec_deg);
            }
            Message::TelescopeTrack {
                mode,
                ra_rate_arcsec_s,
                dec_rate_arcsec_s,
                ..
            } => {
                let dec = check_rates(name, ra_rate_arcsec_s, dec_rate_arcsec_s)?;
                w.u8(mode as u8).u8(0).i16(dec).f32(ra_rate_arcsec_s);
            }
            Message::TelescopeCommand { command, .. } => {
                w.u8(command as u8);
            }
            Message::TelescopeReply {
                request, refusal, ..
            } => {
                w.u8(request as u8).u8(refusal as u8);
            }
            Message::TelescopeStatus {
                state,
                pier_side,
                track,
                refusal,
                time_to_target_s,
                following_error_arcsec,
                ..
            } => {
                w.u8(state as u8)
                    .u8(pier_side as u8)
                    .u8(track as u8)
                    .u8(refusal as u8)
                    .u16(tenths(time_to_target_s))
                    .u16(tenths(following_error_arcsec));
            }
        }
        RawFrame::new(frame_id(self.node(), self.command()), &w.buf[..w.at])
    }

    /// Identify, length-check and validate a frame.
    pub fn decode(frame: &RawFrame) -> Result<Message, DecodeError> {
        let node = frame.node();
        let unknown = DecodeError::UnknownId {
            id: frame.id,
            node,
            command: frame.command_bits(),
        };
        let command = Command::from_u8(frame.command_bits()).ok_or(unknown.clone())?;
        if command.is_broadcast() != (node == BROADCAST) {
            return Err(unknown);
        }
        let name = command.name();
        let data = frame.data();
        if data.len() != command.dlc() {
            return Err(DecodeError::WrongLength {
                message: name,
                expected: command.dlc(),
                got: data.len(),
            });
        }
        let mut r = Reader { data, at: 0 };
        let msg = match command {
            Command::EStop => Message::EStop { source: r.u8() },
            Command::Sync => Message::Sync { cycle: r.u32() },
            Command::MountCommand => {
                let command = enum_field(name, "command", r.u8(), MountCommandKind::from_u8)?;
                let bits = r.u8();
                let axes = AxisMask::new(bits).ok_or_else(|| range(name, "axes", bits, "1..=3"))?;
                Message::MountCommand { command, axes }
            }
            Command::Heartbeat => {
                let role = enum_field(name, "role", r.u8(), NodeRole::from_u8)?;
                let state = enum_field(name, "state", r.u8(), NodeState::from_u8)?;
                let errors = r.u32();
                let counter = r.u8();
                let version = r.u8();
                if version != VERSION {
                    return Err(range(name, "version", version, VERSION_EXPECTED));
                }
                Message::Heartbeat {
                    node,
                    role,
                    state,
                    errors,
                    counter,
                }
            }
            Command::Fault => {
                let code = r.u16();
                let code = u8::try_from(code)
                    .ok()
                    .and_then(FaultCode::from_u8)
                    .ok_or_else(|| range(name, "code", code, "a defined fault code"))?;
                Message::Fault {
                    node,
                    code,
                    detail: r.u32(),
                }
            }
            Command::EncoderSample => Message::EncoderSample {
                node,
                counts: r.i32(),
                seq: r.u16(),
                edge_age_us: r.u16(),
            },
            Command::DriveCommand => {
                let hz = r.i32();
                check_hz(name, "hz", hz)?;
                Message::DriveCommand {
                    node,
                    hz,
                    seq: r.u16(),
                }
            }
            Command::DriveStatus => {
                let state = enum_field(name, "state", r.u8(), DriveState::from_u8)?;
                let faults = r.u8();
                let seq = r.u16();
                let applied_hz = r.i32();
                check_hz(name, "applied_hz", applied_hz)?;
                Message::DriveStatus {
                    node,
                    state,
                    faults,
                    seq,
                    applied_hz,
                }
            }
            Command::Setpoint => {
                let mode = enum_field(name, "mode", r.u8(), SetpointMode::from_u8)?;
                let _reserved = r.u8();
                let seq = r.u16();
                let value = r.f32();
                check_f32(name, "value", value)?;
                Message::Setpoint {
                    node,
                    mode,
                    seq,
                    value,
                }
            }
            Command::AxisStatus => {
                let mode = enum_field(name, "mode", r.u8(), SetpointMode::from_u8)?;
                let state = enum_field(name, "state", r.u8(), AxisState::from_u8)?;
                let faults = r.u16();
                let setpoint = r.f32();
                check_f32(name, "setpoint", setpoint)?;
                Message::AxisStatus {
                    node,
                    mode,
                    state,
                    faults,
                    setpoint,
                }
            }
            Command::TelescopeGoto | Command::TelescopeTarget => {
                let (ra_h, dec_deg) = (r.f32(), r.f32());
                check_place(name, ra_h, dec_deg)?;
                if command == Command::TelescopeGoto {
                    Message::TelescopeGoto {
                        node,
                        ra_h,
                        dec_deg,
                    }
                } else {
                    Message::TelescopeTarget {
                        node,
                        ra_h,
                        dec_deg,
                    }
                }
            }
            Command::TelescopeTrack => {
                let mode = enum_field(name, "mode", r.u8(), TrackMode::from_u8)?;
                let _reserved = r.u8();
                let dec = r.i16();
                let ra_rate_arcsec_s = r.f32();
                let dec_rate_arcsec_s = f32::from(dec) / 100.0;
                check_rates(name, ra_rate_arcsec_s, dec_rate_arcsec_s)?;
                Message::TelescopeTrack {
                    node,
                    mode,
                    ra_rate_arcsec_s,
                    dec_rate_arcsec_s,
                }
            }
            Command::TelescopeReply => Message::TelescopeReply {
                node,
                request: enum_field(name, "request", r.u8(), TelescopeRequest::from_u8)?,
                refusal: enum_field(name, "refusal", r.u8(), RefusalCode::from_u8)?,
            },
            Command::TelescopeCommand => Message::TelescopeCommand {
                node,
                command: enum_field(name, "command", r.u8(), TelescopeCommandKind::from_u8)?,
            },
            Command::TelescopeStatus => Message::TelescopeStatus {
                node,
                state: enum_field(name, "state", r.u8(), TelescopeState::from_u8)?,
                pier_side: enum_field(name, "pier_side", r.u8(), PierSideCode::from_u8)?,
                track: enum_field(name, "track", r.u8(), TrackMode::from_u8)?,
                refusal: enum_field(name, "refusal", r.u8(), RefusalCode::from_u8)?,
                time_to_target_s: f32::from(r.u16()) / 10.0,
                following_error_arcsec: f32::from(r.u16()) / 10.0,
            },
            Command::AxisTelemetry => {
                let position_deg = r.f32();
                let velocity_deg_s = r.f32();
                check_f32(name, "position", position_deg)?;
                check_f32(name, "velocity", velocity_deg_s)?;
                Message::AxisTelemetry {
                    node,
                    position_deg,
                    velocity_deg_s,
                }
            }
        };
        Ok(msg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_masks() {
        assert_eq!(AxisMask::only(0), Some(AxisMask::ASCENSION));
        assert_eq!(AxisMask::only(1), Some(AxisMask::DECLINATION));
        assert_eq!(AxisMask::only(2), None);
        assert!(AxisMask::BOTH.contains(1) && !AxisMask::ASCENSION.contains(1));
    }

    #[test]
    fn texts_name_the_constants() {
        assert!(VERSION_EXPECTED.ends_with(&format!("({VERSION})")));
        assert_eq!(
            DRIVE_RANGE,
            format!("-{DRIVE_LIMIT_HZ}..={DRIVE_LIMIT_HZ} Hz")
        );
    }

    #[test]
    fn counts_unwrap_across_the_32_bit_wrap() {
        let mut u = CountUnwrapper::default();
        assert_eq!(u.last(), None);
        assert_eq!(u.unwrap(i32::MAX - 1), i64::from(i32::MAX) - 1);
        assert_eq!(u.unwrap(i32::MIN + 1), i64::from(i32::MAX) + 2);
        assert_eq!(u.unwrap(i32::MAX), i64::from(i32::MAX));
        assert_eq!(u.last(), Some(i64::from(i32::MAX)));
        let mut d = CountUnwrapper::default();
        assert_eq!(d.unwrap(-5), -5);
        assert_eq!(d.unwrap(7), 7);
    }

    #[test]
    fn edge_age_on_the_wire() {
        assert_eq!(edge_age_to_wire(Some(0.000_123_4)), 123);
        assert_eq!(edge_age_to_wire(Some(0.0)), 0);
        assert_eq!(edge_age_to_wire(Some(0.065_534)), 65_534);
        assert_eq!(edge_age_to_wire(Some(0.065_535)), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_to_wire(Some(3.0)), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_to_wire(None), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_to_wire(Some(f64::NAN)), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_to_wire(Some(-1e-6)), EDGE_AGE_UNKNOWN);
        let back = edge_age_from_wire(123).expect("known");
        assert!((back - 123e-6).abs() < 1e-15, "{back}");
        assert_eq!(edge_age_from_wire(EDGE_AGE_UNKNOWN), None);
    }

    pub(crate) fn samples() -> Vec<Message> {
        vec![
            Message::EStop { source: 9 },
            Message::Sync { cycle: 0xDEAD_BEEF },
            Message::MountCommand {
                command: MountCommandKind::Enable,
                axes: AxisMask::BOTH,
            },
            Message::Heartbeat {
                node: 2,
                role: NodeRole::Driver,
                state: NodeState::Operational,
                errors: FaultCode::CommandTimeout.bit(),
                counter: 7,
            },
            Message::Fault {
                node: 2,
                code: FaultCode::CommandTimeout,
                detail: 3,
            },
            Message::EncoderSample {
                node: 1,
                counts: -123_456,
                seq: 65_535,
                edge_age_us: 120,
            },
            Message::DriveCommand {
                node: 2,
                hz: -350_000,
                seq: 42,
            },
            Message::DriveStatus {
                node: 2,
                state: DriveState::Enabled,
                faults: 0,
                seq: 42,
                applied_hz: 160_000,
            },
            Message::Setpoint {
                node: 3,
                mode: SetpointMode::Position,
                seq: 5,
                value: -90.5,
            },
            Message::AxisStatus {
                node: 3,
                mode: SetpointMode::Velocity,
                state: AxisState::Running,
                faults: 0,
                setpoint: 10.0,
            },
            Message::AxisTelemetry {
                node: 3,
                position_deg: 12.25,
                velocity_deg_s: -0.004166,
            },
            Message::TelescopeGoto {
                node: 10,
                ra_h: 6.7525,
                dec_deg: -16.75,
            },
            Message::TelescopeTrack {
                node: 10,
                mode: TrackMode::Custom,
                ra_rate_arcsec_s: 15.5,
                dec_rate_arcsec_s: -1.25,
            },
            Message::TelescopeCommand {
                node: 10,
                command: TelescopeCommandKind::Park,
            },
            Message::TelescopeStatus {
                node: 10,
                state: TelescopeState::Tracking,
                pier_side: PierSideCode::West,
                track: TrackMode::Sidereal,
                refusal: RefusalCode::BelowHorizon,
                time_to_target_s: 12.5,
                following_error_arcsec: 1.5,
            },
            Message::TelescopeTarget {
                node: 10,
                ra_h: 0.0,
                dec_deg: 90.0,
            },
            Message::TelescopeReply {
                node: 10,
                request: TelescopeRequest::Goto,
                refusal: RefusalCode::Collision,
            },
        ]
    }

    #[test]
    fn telescope_frames_refuse_bad_places_and_rates() {
        for (ra, dec) in [(24.0, 0.0), (-0.1, 0.0), (1.0, 90.5), (f32::NAN, 0.0)] {
            let m = Message::TelescopeGoto {
                node: 10,
                ra_h: ra,
                dec_deg: dec,
            };
            assert!(m.encode().is_err(), "{m:?}");
            let mut data = [0u8; 8];
            data[..4].copy_from_slice(&ra.to_le_bytes());
            data[4..].copy_from_slice(&dec.to_le_bytes());
            let f = RawFrame::new(frame_id(10, Command::TelescopeGoto), &data).expect("frame");
            assert!(matches!(
                Message::decode(&f),
                Err(DecodeError::OutOfRange { .. })
            ));
        }
        let fast = Message::TelescopeTrack {
            node: 10,
            mode: TrackMode::Custom,
            ra_rate_arcsec_s: 150.0,
            dec_rate_arcsec_s: 0.0,
        };
        assert!(fast.encode().is_err());
        // Saturating, non-negative status fields.
        let st = Message::TelescopeStatus {
            node: 10,
            state: TelescopeState::Slewing,
            pier_side: PierSideCode::East,
            track: TrackMode::Off,
            refusal: RefusalCode::None,
            time_to_target_s: 1e9,
            following_error_arcsec: f32::NAN,
        };
        let back = Message::decode(&st.encode().expect("encode")).expect("decode");
        assert!(
            matches!(back, Message::TelescopeStatus { time_to_target_s, following_error_arcsec, .. }
            if time_to_target_s == 6553.5 && following_error_arcsec == 6553.5)
        );
    }

    #[test]
    fn every_message_round_trips() {
        for m in samples() {
            let f = m.encode().expect("encode");
            assert_eq!(f.data().len(), m.command().dlc(), "{m:?}");
            assert_eq!(Message::decode(&f).expect("decode"), m);
        }
    }

    #[test]
    fn ids_follow_the_node_command_layout_with_broadcasts_first() {
        assert_eq!(frame_id(0, Command::EStop), 0x000);
        assert_eq!(frame_id(0, Command::Sync), 0x001);
        assert_eq!(frame_id(2, Command::DriveCommand), 0x046);
        let lowest_node_frame = Command::ALL
            .iter()
            .filter(|c| !c.is_broadcast())
            .map(|c| frame_id(1, *c))
            .min();
        assert!(lowest_node_frame > Some(frame_id(0, Command::MountCommand)));
    }

    #[test]
    fn wrong_length_is_rejected_with_names() {
        let f = RawFrame::new(frame_id(2, Command::DriveCommand), &[0, 0, 0]).expect("frame");
        let e = Message::decode(&f).expect_err("short");
        assert_eq!(
            e,
            DecodeError::WrongLength {
                message: "DriveCommand",
                expected: 6,
                got: 3
            }
        );
    }

    #[test]
    fn out_of_range_and_non_finite_values_are_rejected() {
        let mut p = [0u8; 6];
        p[..4].copy_from_slice(&400_000i32.to_le_bytes());
        let f = RawFrame::new(frame_id(2, Command::DriveCommand), &p).expect("frame");
        assert!(matches!(
            Message::decode(&f),
            Err(DecodeError::OutOfRange { field: "hz", .. })
        ));
        let mut p = [1u8, 0, 0, 0, 0, 0, 0, 0];
        p[4..].copy_from_slice(&f32::NAN.to_le_bytes());
        let f = RawFrame::new(frame_id(3, Command::Setpoint), &p).expect("frame");
        assert!(matches!(
            Message::decode(&f),
            Err(DecodeError::OutOfRange { field: "value", .. })
        ));
        assert!(
            Message::Setpoint {
                node: 3,
                mode: SetpointMode::Velocity,
                seq: 0,
                value: f32::INFINITY
            }
            .encode()
            .is_err()
        );
        assert!(
            Message::DriveCommand {
                node: 0,
                hz: 0,
                seq: 0
            }
            .encode()
            .is_err(),
            "node 0 is broadcast only"
        );
    }

    #[test]
    fn unknown_ids_and_enum_values_are_rejected() {
        let f = RawFrame::new(frame_id(5, Command::EStop) | 0x1F, &[]).expect("frame");
        assert!(matches!(
            Message::decode(&f),
            Err(DecodeError::UnknownId { .. })
        ));
        let f = RawFrame::new(frame_id(5, Command::Sync), &[0; 4]).expect("frame");
        assert!(
            matches!(Message::decode(&f), Err(DecodeError::UnknownId { .. })),
            "SYNC only at node 0"
        );
        let f = RawFrame::new(frame_id(0, Command::MountCommand), &[9, 1]).expect("frame");
        assert!(matches!(
            Message::decode(&f),
            Err(DecodeError::OutOfRange {
                field: "command",
                ..
            })
        ));
        let f = RawFrame::new(frame_id(0, Command::MountCommand), &[0, 4]).expect("frame");
        assert!(matches!(
            Message::decode(&f),
            Err(DecodeError::OutOfRange { field: "axes", .. })
        ));
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        // Deterministic sweep of ids and payload patterns.
        let mut x: u32 = 1;
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            let id = (x & 0x7FF) as u16;
            let len = (x >> 11) as usize % 9;
            let bytes = x.to_le_bytes();
            let payload: Vec<u8> = (0..len)
                .map(|i| bytes[i % 4].wrapping_mul(i as u8 + 1))
                .collect();
            let f = RawFrame::new(id, &payload).expect("frame");
            let _ = Message::decode(&f);
        }
    }

    /// The typed codec and the layout table agree byte for byte (the DBC is generated from the
    /// table, so this ties the DBC to the codec).
    #[test]
    fn layout_table_describes_the_encoded_bytes() {
        for m in samples() {
            let frame = m.encode().expect("encode");
            let fields = layout(m.command());
            let mut at = 0;
            let mut values = Vec::new();
            for fl in fields {
                let b = &frame.data()[at..at + fl.bytes()];
                values.push(match fl.kind {
                    FieldKind::U8 => f64::from(b[0]),
                    FieldKind::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
                    FieldKind::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
                    FieldKind::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    FieldKind::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                    FieldKind::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                });
                at += fl.bytes();
            }
            assert_eq!(at, frame.data().len());
            let expect: Vec<f64> = match m {
                Message::EStop { source } => vec![source.into()],
                Message::Sync { cycle } => vec![cycle.into()],
                Message::MountCommand { command, axes } => {
                    vec![(command as u8).into(), axes.bits().into()]
                }
                Message::Heartbeat {
                    role,
                    state,
                    errors,
                    counter,
                    ..
                } => vec![
                    (role as u8).into(),
                    (state as u8).into(),
                    errors.into(),
                    counter.into(),
                    VERSION.into(),
                ],
                Message::Fault { code, detail, .. } => vec![(code as u8).into(), detail.into()],
                Message::EncoderSample {
                    counts,
                    seq,
                    edge_age_us,
                    ..
                } => vec![counts.into(), seq.into(), edge_age_us.into()],
                Message::DriveCommand { hz, seq, .. } => vec![hz.into(), seq.into()],
                Message::DriveStatus {
                    state,
                    faults,
                    seq,
                    applied_hz,
                    ..
                } => vec![
                    (state as u8).into(),
                    faults.into(),
                    seq.into(),
                    applied_hz.into(),
                ],
                Message::Setpoint {
                    mode, seq, value, ..
                } => vec![(mode as u8).into(), 0.0, seq.into(), value.into()],
                Message::AxisStatus {
                    mode,
                    state,
                    faults,
                    setpoint,
                    ..
                } => vec![
                    (mode as u8).into(),
                    (state as u8).into(),
                    faults.into(),
                    setpoint.into(),
                ],
                Message::AxisTelemetry {
                    position_deg,
                    velocity_deg_s,
                    ..
                } => vec![position_deg.into(), velocity_deg_s.into()],
                Message::TelescopeGoto { ra_h, dec_deg, .. }
                | Message::TelescopeTarget { ra_h, dec_deg, .. } => {
                    vec![ra_h.into(), dec_deg.into()]
                }
                Message::TelescopeTrack {
                    mode,
                    ra_rate_arcsec_s,
                    dec_rate_arcsec_s,
                    ..
                } => vec![
                    (mode as u8).into(),
                    0.0,
                    (f64::from(dec_rate_arcsec_s) * 100.0).round(),
                    ra_rate_arcsec_s.into(),
                ],
                Message::TelescopeCommand { command, .. } => vec![(command as u8).into()],
                Message::TelescopeReply {
                    request, refusal, ..
                } => vec![(request as u8).into(), (refusal as u8).into()],
                Message::TelescopeStatus {
                    state,
                    pier_side,
                    track,
                    refusal,
                    time_to_target_s,
                    following_error_arcsec,
                    ..
                } => vec![
                    (state as u8).into(),
                    (pier_side as u8).into(),
                    (track as u8).into(),
                    (refusal as u8).into(),
                    (f64::from(time_to_target_s) * 10.0).round(),
                    (f64::from(following_error_arcsec) * 10.0).round(),
                ],
            };
            assert_eq!(values, expect, "{m:?}");
        }
    }
}
