//! The CAN frame catalogue, protocol version [`VERSION`].
//!
//! Classic CAN, 11-bit identifiers in two blocks:
//!
//! * **node frames**, laid out as ODrive's CANSimple: `id = node << 5 | command` (node 0–47,
//!   command 0–31). Node 0 is the broadcast address, so its frames — e-stop (0x000), SYNC
//!   (0x001), mount command (0x002) — win arbitration against everything else. Frames to a node
//!   (drive command, setpoint) carry the *addressee's* node id; frames from a node (heartbeat,
//!   samples, status) carry the sender's.
//! * **telescope frames** (protocol 8), the telescope's vocabulary between the mount node and
//!   its clients: `id = 0x600 + n` (n = 0–511), the block the node field's values 48–63 would
//!   address, so no node id can collide with them. One mount per bus, so the id needs no node;
//!   and the block sits below every node frame in priority, so a burst of telescope status can
//!   never delay a control frame. 18 are used (0x600–0x611): room for 494 more.
//!
//! Every payload has a fixed length (checked exactly on decode) and a fixed little-endian
//! layout; units are in the field names. Each message is declared once, in the `catalogue!`
//! at the end of `catalogue.rs`: its number, addressing, DBC description and fields in wire
//! order, each with a codec that knows its wire type and its checks. [`Command`],
//! [`Message`], the encoder and decoder, [`layout`] and the DBC (`torus.dbc`) all come from
//! that one declaration, so adding a message is one edit.

use thiserror::Error;

mod catalogue;
mod codec;

pub use catalogue::{Carriers, Command, Message, Sender, layout};
use codec::WireEnum;

/// Protocol version; bump on any incompatible change of an id or a layout.
pub const VERSION: u8 = 9;
/// What a heartbeat of another version is told (a test keeps it equal to [`VERSION`]).
const VERSION_EXPECTED: &str = "this protocol version (9)";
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
/// Highest node id: the node field's values above it address the telescope block.
pub const MAX_NODE: u8 = 47;
/// The first id of the telescope block (`0x600 + n`).
pub const TELESCOPE_BASE: u16 = 0x600;
/// Frames of one id within one SYNC cycle above which that id is flooding the bus. The busiest
/// id sends 3 a cycle (a controller's command, status and telemetry go under three ids; a
/// mount's burst of status frames is under distinct ids), and a 10 ms cycle at 1 Mbit/s carries
/// at most 74 frames of 8 bytes: 32 is a third of the bus for one id, far above any node and
/// far below a babbling one.
pub const FLOOD_FRAMES_PER_CYCLE: u32 = 32;
/// Drive command limit of the SSt-1500-R input (Hz).
pub const DRIVE_LIMIT_HZ: i32 = 350_000;
/// [`DRIVE_LIMIT_HZ`] as error texts say it (a test keeps the two equal).
const DRIVE_RANGE: &str = "-350000..=350000 Hz";
/// Largest |setpoint| accepted on the wire (deg or deg/s); nodes apply their configured limits.
pub const SETPOINT_WIRE_LIMIT: f32 = 100_000.0;

/// `node << 5 | command` for a node frame; the telescope frame's own id for a telescope
/// message (the node is not part of it).
pub const fn frame_id(node: u8, command: Command) -> u16 {
    let number = command as u16;
    if number >= TELESCOPE_BASE {
        number
    } else {
        ((node as u16) << 5) | number
    }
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

    /// The node field of a node frame (48–63 for a telescope frame: see [`Self::is_telescope`]).
    pub fn node(&self) -> u8 {
        (self.id >> 5) as u8
    }

    /// A frame of the telescope block (`0x600..=0x7FF`).
    pub fn is_telescope(&self) -> bool {
        self.id >= TELESCOPE_BASE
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
        #[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
        #[repr(u8)]
        pub enum $name { $($(#[$vm])* $variant = $v),+ }
        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            pub fn from_u8(v: u8) -> Option<Self> { match v { $($v => Some($name::$variant),)+ _ => None } }
            pub fn name(self) -> &'static str { match self { $($name::$variant => stringify!($variant)),+ } }
        }
        impl WireEnum for $name {
            const ALL: &'static [Self] = $name::ALL;
            fn from_u8(v: u8) -> Option<Self> { $name::from_u8(v) }
            fn to_u8(self) -> u8 { self as u8 }
            fn name(self) -> &'static str { $name::name(self) }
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
    MountCommandKind {
        Stop = 0,
        #[cfg_attr(feature = "clap", value(name = "clear"))]
        ClearFaults = 1,
        Enable = 2,
        Disable = 3,
    }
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
        /// 15.0369″/s: sidereal corrected for refraction (protocol 4).
        King = 5,
    }
);
wire_enum!(
    TelescopeCommandKind {
        Stop = 0,
        Park = 1,
        Unpark = 2,
        /// Forget the pointing model and its observations (protocol 3).
        ClearModel = 3,
        /// The current pose becomes the park position (protocol 4).
        SetPark = 4,
        /// Slew to the home pose and stop there: the pose the incremental encoders count from
        /// at power-up (the configured park), unlike a park position set since.
        Home = 5,
    }
);
wire_enum!(
    /// Which command a `TelescopeReply` answers.
    TelescopeRequest {
        Goto = 0,
        Track = 1,
        Stop = 2,
        Park = 3,
        Unpark = 4,
        Sync = 5,
        ClearModel = 6,
        Guide = 7,
        Move = 8,
        GotoAltAz = 9,
        SetPark = 10,
        Home = 11,
        Set = 12,
        Destination = 13,
    }
);
wire_enum!(
    /// Mount-node state (`TelescopeStatus.state`).
    TelescopeState {
        /// Axis controllers refuse direct setpoints (`Setpoint`) while the mount says so.
        Parked = 0,
        Stopped = 1,
        Slewing = 2,
        Tracking = 3,
        Parking = 4,
        Flipping = 5,
        /// A direct axis setpoint took the axes over: the mount node commands nothing until
        /// the next telescope command (protocol 3).
        Manual = 6,
        /// Manual motion (hand paddle, MoveAxis) on at least one axis (protocol 4).
        Moving = 7,
    }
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
        /// A sync during a slew, too far from where the mount points (a wrong plate solve), or
        /// one whose model fit is refused; the model in force stays (protocol 3).
        BadSync = 8,
        /// A value out of range (guide duration, move rate, alt/az), protocol 4.
        BadRequest = 9,
        /// Guiding needs the mount tracking.
        NotTracking = 10,
        /// A slew is in progress: stop it first, or wait.
        Busy = 11,
    }
);
wire_enum!(
    /// The mount's run-time settings (`TelescopeSet`, `TelescopeSetting`; protocol 4).
    /// Site and time are persisted with the park position; the rate offsets last until the
    /// next GOTO or tracking change.
    SettingKey {
        /// Site latitude, deg (−90..=90).
        Latitude = 0,
        /// Site longitude, deg east (−180..=180).
        Longitude = 1,
        /// Site elevation above sea level, m (−500..=9000).
        Elevation = 2,
        /// Seconds added to the mount's clock (|x| ≤ 86400): a client that knows better time.
        UtcOffset = 3,
        /// Guide rates, ″/s (RA in ″ of RA), 0 < x ≤ 4 × sidereal.
        GuideRateRa = 4,
        GuideRateDec = 5,
        /// Offsets on top of the tracking rate, ″/s (RA in ″ of RA per second; |x| ≤ 100):
        /// ASCOM's RightAscensionRate (converted from its seconds of RA per sidereal second)
        /// and DeclinationRate, INDI's TELESCOPE_TRACK_RATE.
        RaRateOffset = 6,
        DecRateOffset = 7,
        /// The park position, axis angles, deg (read-only: `SetPark` sets it).
        ParkRa = 8,
        ParkDec = 9,
    }
);
wire_enum!(
    /// The pointing model's terms on the bus (TPOINT names), and the fit's RMS.
    ModelTerm { IH = 0, ID = 1, CH = 2, NP = 3, MA = 4, ME = 5, TF = 6, DAF = 7, Rms = 8 }
);
wire_enum!(
    /// Pulse-guide directions as ASCOM numbers them: north = +Dec, east = +RA.
    GuideDirection { North = 0, South = 1, East = 2, West = 3 }
);
wire_enum!(
    /// The mount's axes for manual motion (ASCOM's primary and secondary axis).
    TelescopeAxis { Ascension = 0, Declination = 1 }
);
wire_enum!(
    /// Which of a node's timings a `NodeTiming` frame carries (protocol 7).
    TimingMetric {
        /// SYNC received → the node's handler running (the SYNC producer: its timer's due
        /// time → SYNC sent).
        Wake = 0,
        /// A handler's run time.
        Run = 1,
        /// SYNC received → the node's part of the cycle done (controller: drive command
        /// sent; driver: command applied).
        Cycle = 2,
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
        /// Two frames with one node's id disagree about one cycle (two encoder samples, two
        /// drive commands): an impostor answering for that node, or two nodes configured with
        /// one id. Nothing acts on either; `detail` is the node id (protocol 6).
        Impostor = 8,
        /// One CAN id is flooding the bus (more than [`FLOOD_FRAMES_PER_CYCLE`] frames in a
        /// cycle): a babbling node. Raised when the flood is of a peer the node listens to, or
        /// when the node's supervision trips while a flood starves the bus; `detail` is the
        /// flooding id (protocol 6).
        BusFlood = 9,
    }
);

impl FaultCode {
    pub fn bit(self) -> u32 {
        1 << (self as u8 - 1)
    }

    /// The codes whose bits are set in `bits` (bit n = code n + 1), and the bits no code
    /// names (a newer node's, reported rather than hidden).
    pub fn of_bits(bits: u32) -> (Vec<FaultCode>, u32) {
        let known: Vec<FaultCode> = Self::ALL
            .iter()
            .copied()
            .filter(|c| bits & c.bit() != 0)
            .collect();
        let named = known.iter().fold(0, |acc, c| acc | c.bit());
        (known, bits & !named)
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

pub(crate) fn range(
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

pub(crate) fn check_node(message: &'static str, node: u8) -> Result<(), DecodeError> {
    if node == BROADCAST || node > MAX_NODE {
        return Err(range(message, "node", node, "1..=47"));
    }
    Ok(())
}

#[cfg(test)]
mod tests;
