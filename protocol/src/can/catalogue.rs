//! The catalogue: every message declared once. The `catalogue!` macro turns the declarations
//! at the end of this file into [`Command`], [`Message`], their encoding and decoding,
//! [`layout`] and what the DBC needs.

use super::codec::*;
use super::*;

/// Which nodes a message exists at: the node ids its frame ids carry (for the DBC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Carriers {
    /// Node 0 only.
    Broadcast,
    /// Every node on the bus.
    Every,
    /// The encoder, driver and controller of both axes.
    AxisNodes,
    Encoders,
    Drivers,
    Controllers,
    /// A telescope frame: one id, the mount node's (it sends them, or they are for it).
    Telescope,
}

/// Who transmits a message, given the node id in its frame id (for the DBC).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sender {
    /// Any node (e-stop, mount commands from tools, the bridge, a panel).
    Anyone,
    /// The SYNC producer.
    SyncNode,
    /// The node whose id the frame carries.
    Itself,
    /// The controller of the addressed driver's axis.
    AxisController,
    /// The Zenoh bridge (on behalf of remote clients; tools and the mount node send them too).
    Bridge,
}

macro_rules! count {
    ($($x:tt)*) => { 0 $(+ { let _ = stringify!($x); 1 })* };
}

/// A binding in a pattern, typed by its field (the type only selects visible fields).
macro_rules! bind {
    ($f:ident, $t:ty) => {
        $f
    };
}

macro_rules! put_field {
    ($w:ident, $at:expr, $f:ident : $t:ty, $codec:ty) => {
        <$codec as Codec>::put($f, &mut $w, $at)?
    };
    ($w:ident, $at:expr, $f:ident, $codec:ty) => {
        <$codec as Codec>::put((), &mut $w, $at)?
    };
}

macro_rules! get_field {
    ($r:ident, $at:expr, $f:ident : $t:ty, $codec:ty) => {
        let $f: $t = <$codec as Codec>::get(&mut $r, $at)?;
    };
    ($r:ident, $at:expr, $f:ident, $codec:ty) => {
        <$codec as Codec>::get(&mut $r, $at)?;
    };
}

/// The catalogue: each message declared once — its command number, addressing, DBC comment,
/// carriers and sender, and its fields in wire order, each `name: Type => Codec, "wire name",
/// "unit"` (`name => Codec, …` for bytes only the wire has: reserved, version). From this come
/// [`Command`], [`Message`], their encoding and decoding, [`layout`] and the DBC.
macro_rules! catalogue {
    ($(
        $(#[$doc:meta])*
        $name:ident = $cmd:literal, broadcast: $broadcast:literal, $carriers:ident, $sender:ident,
            $comment:literal {
            $( $field:ident $(: $ty:ty)? => $codec:ty, $wire:literal, $unit:literal; )*
        }
    )*) => {
        /// Command numbers: the low 5 bits of a node frame's id, or a telescope frame's whole
        /// id (`TELESCOPE_BASE + n`).
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[repr(u16)]
        pub enum Command {
            $($name = $cmd,)*
        }

        impl Command {
            pub const ALL: [Command; count!($($name)*)] = [$(Command::$name,)*];

            /// The command of a node frame's command bits, or of a telescope frame's id.
            pub fn from_number(v: u16) -> Option<Command> {
                match v {
                    $($cmd => Some(Command::$name),)*
                    _ => None,
                }
            }

            /// A message of the telescope block.
            pub fn is_telescope(self) -> bool {
                self as u16 >= TELESCOPE_BASE
            }

            /// Broadcast commands exist only at node 0; all others only at nodes 1–63.
            pub fn is_broadcast(self) -> bool {
                match self {
                    $(Command::$name => $broadcast,)*
                }
            }

            pub fn name(self) -> &'static str {
                match self {
                    $(Command::$name => stringify!($name),)*
                }
            }

            /// Exact payload length.
            pub fn dlc(self) -> usize {
                match self {
                    $(Command::$name => 0 $(+ <$codec as Codec>::BYTES)*,)*
                }
            }

            /// What the message is for, as the DBC says it.
            pub fn comment(self) -> &'static str {
                match self {
                    $(Command::$name => $comment,)*
                }
            }

            pub fn carriers(self) -> Carriers {
                match self {
                    $(Command::$name => Carriers::$carriers,)*
                }
            }

            pub fn sender(self) -> Sender {
                match self {
                    $(Command::$name => Sender::$sender,)*
                }
            }

            /// The DBC value table of a field that holds an enumeration.
            pub fn value_table(self, field: &str) -> Option<Vec<(u8, &'static str)>> {
                match self {
                    $(Command::$name => {
                        $(if field == $wire {
                            return <$codec as Codec>::values();
                        })*
                        None
                    })*
                }
            }
        }

        /// Payload layout of each command, in byte order (little-endian fields, no padding).
        pub fn layout(c: Command) -> Vec<Field> {
            match c {
                $(Command::$name => [$(
                    <$codec as Codec>::KIND.map(|kind| Field { name: $wire, kind, unit: $unit }),
                )*]
                .into_iter()
                .flatten()
                .collect(),)*
            }
        }

        /// Every message of the catalogue, decoded.
        #[derive(Debug, Clone, Copy, PartialEq)]
        pub enum Message {
            $(
                $(#[$doc])*
                $name { $($( $field: $ty, )?)* },
            )*
        }

        impl Message {
            pub fn command(&self) -> Command {
                match self {
                    $(Message::$name { .. } => Command::$name,)*
                }
            }

            /// Node id in the frame id (0 for broadcasts).
            pub fn node(&self) -> u8 {
                match *self {
                    $(Message::$name { $($( $field: bind!($field, $ty), )?)* } => {
                        let ids: [Option<u8>; 0 $($(+ { let _ = stringify!($ty); 1 })?)*] =
                            [$($( <$codec as Codec>::node_id(std::convert::identity::<$ty>($field)), )?)*];
                        ids.into_iter().flatten().next().unwrap_or(BROADCAST)
                    })*
                }
            }

            /// Validate and lay out the frame.
            pub fn encode(&self) -> Result<RawFrame, EncodeError> {
                let command = self.command();
                let message = command.name();
                let node = self.node();
                if !command.is_broadcast() && !command.is_telescope() {
                    check_node(message, node)?;
                }
                let mut w = Writer::new();
                match *self {
                    $(Message::$name { $($( $field: bind!($field, $ty), )?)* } => {
                        $(put_field!(w, At { message, field: $wire, node }, $field $(: $ty)?, $codec);)*
                    })*
                }
                RawFrame::new(frame_id(node, command), &w.buf[..w.at])
            }

            /// Identify, length-check and validate a frame.
            pub fn decode(frame: &RawFrame) -> Result<Message, DecodeError> {
                let node = frame.node();
                let unknown = DecodeError::UnknownId {
                    id: frame.id,
                    node,
                    command: frame.command_bits(),
                };
                let command = if frame.is_telescope() {
                    Command::from_number(frame.id)
                } else {
                    Command::from_number(u16::from(frame.command_bits()))
                        .filter(|c| c.is_broadcast() == (node == BROADCAST))
                }
                .ok_or(unknown)?;
                let message = command.name();
                let data = frame.data();
                if data.len() != command.dlc() {
                    return Err(DecodeError::WrongLength {
                        message,
                        expected: command.dlc(),
                        got: data.len(),
                    });
                }
                let mut r = Reader { data, at: 0 };
                Ok(match command {
                    $(Command::$name => {
                        $(get_field!(r, At { message, field: $wire, node }, $field $(: $ty)?, $codec);)*
                        Message::$name { $($( $field: std::convert::identity::<$ty>($field), )?)* }
                    })*
                })
            }
        }
    };
}

catalogue! {
    /// Broadcast emergency stop: every driver zeroes and latches, every controller latches.
    EStop = 0x00, broadcast: true, Broadcast, Anyone,
        "Emergency stop: every driver zeroes its output and latches a fault until cleared" {
        source: u8 => Plain<u8>, "source", "";
    }
    /// The cycle tick: every encoder samples, every controller runs once per SYNC.
    Sync = 0x01, broadcast: true, Broadcast, SyncNode,
        "Control-cycle tick (10 ms): encoders sample, controllers run once" {
        cycle: u32 => Plain<u32>, "cycle", "";
    }
    MountCommand = 0x02, broadcast: true, Broadcast, Anyone,
        "Stop, clear faults, enable or disable the axes in the mask (bit0 ascension, bit1 declination)" {
        command: MountCommandKind => Enum<MountCommandKind>, "command", "";
        axes: AxisMask => Axes, "axes", "";
    }
    Heartbeat = 0x03, broadcast: false, Every, Itself,
        "Node alive, every 100 ms: role, NMT-like state, fault bits" {
        node: u8 => NodeId, "node", "";
        role: NodeRole => Enum<NodeRole>, "role", "";
        state: NodeState => Enum<NodeState>, "state", "";
        errors: u32 => Plain<u32>, "errors", "";
        counter: u8 => Plain<u8>, "counter", "";
        version => Version, "version", "";
    }
    /// Emergency report (CANopen EMCY): sent once when a node faults.
    Fault = 0x04, broadcast: false, AxisNodes, Itself,
        "Emergency report, sent once when the node faults" {
        node: u8 => NodeId, "node", "";
        code: FaultCode => FaultCode16, "code", "";
        detail: u32 => Plain<u32>, "detail", "";
    }
    /// `seq` = low 16 bits of the SYNC cycle sampled; `edge_age_us` = time from the last
    /// count edge to the sample, µs, or [`EDGE_AGE_UNKNOWN`] when the interface does not time
    /// edges or the last edge is 65.535 ms or more old. Consumers derive an M/T velocity from
    /// it (counts between edges ÷ the time between them).
    EncoderSample = 0x05, broadcast: false, Encoders, Itself,
        "Encoder counts sampled on SYNC seq (101600 counts/rev)" {
        node: u8 => NodeId, "node", "";
        counts: i32 => Plain<i32>, "counts", "counts";
        seq: u16 => Plain<u16>, "seq", "";
        edge_age_us: u16 => Plain<u16>, "edge_age_us", "us";
    }
    /// To driver `node`: PWM frequency, signed, for cycle `seq`.
    DriveCommand = 0x06, broadcast: false, Drivers, AxisController,
        "PWM frequency for the addressed drive, valid for SYNC cycle seq only" {
        node: u8 => NodeId, "node", "";
        hz: i32 => DriveHz, "hz", "Hz";
        seq: u16 => Plain<u16>, "seq", "";
    }
    /// From driver `node`, once per cycle after applying: what reached the drive.
    DriveStatus = 0x07, broadcast: false, Drivers, Itself,
        "Drive state, fault bits and the command that reached the drive in cycle seq" {
        node: u8 => NodeId, "node", "";
        state: DriveState => Enum<DriveState>, "state", "";
        faults: u8 => Plain<u8>, "faults", "";
        seq: u16 => Plain<u16>, "seq", "";
        applied_hz: i32 => DriveHz, "applied_hz", "Hz";
    }
    /// To controller `node`. `seq` is the sender's running count of the setpoints it has sent
    /// (wrapping, from 1), so a bus log tells them apart; receivers do not act on it.
    Setpoint = 0x08, broadcast: false, Controllers, Bridge,
        "Setpoint for the addressed axis controller" {
        node: u8 => NodeId, "node", "";
        mode: SetpointMode => Enum<SetpointMode>, "mode", "";
        reserved => Reserved, "reserved", "";
        seq: u16 => Plain<u16>, "seq", "";
        value: f32 => Real<Bounded>, "value", "deg|deg/s";
    }
    AxisStatus = 0x09, broadcast: false, Controllers, Itself,
        "Axis-controller mode, state, fault bits and setpoint" {
        node: u8 => NodeId, "node", "";
        mode: SetpointMode => Enum<SetpointMode>, "mode", "";
        state: AxisState => Enum<AxisState>, "state", "";
        faults: u16 => Plain<u16>, "faults", "";
        setpoint: f32 => Real<Bounded>, "setpoint", "deg|deg/s";
    }
    /// Controller `node`'s view of its axis (deg, deg/s).
    AxisTelemetry = 0x0A, broadcast: false, Controllers, Itself,
        "Axis position and velocity as the controller measures them" {
        node: u8 => NodeId, "node", "";
        position_deg: f32 => Real<Bounded>, "position", "deg";
        velocity_deg_s: f32 => Real<Bounded>, "velocity", "deg/s";
    }
    /// To controller `node` (protocol 9): a position setpoint that moves — be at
    /// `position_deg` now and go on at `rate_deg_s`. The controller follows the ramp from one
    /// frame to the next (for at most a second past the last) and feeds the rate forward, so
    /// that an axis tracking a moving target does not lag behind it.
    PositionRamp = 0x0B, broadcast: false, Controllers, Bridge,
        "Position setpoint moving at a rate: follow position + rate*t, the rate fed forward" {
        node: u8 => NodeId, "node", "";
        position_deg: f32 => Real<Bounded>, "position", "deg";
        rate_deg_s: f32 => Real<Bounded>, "rate", "deg/s";
    }
    /// To mount node `node`: slew to this ICRS place, then track it.
    TelescopeGoto = 0x600, broadcast: false, Telescope, Bridge,
        "Slew to this ICRS place (RA h, Dec deg), then track it" {
        ra_h: f32 => Real<RaHours>, "ra", "h";
        dec_deg: f32 => Real<DecDeg>, "dec", "deg";
    }
    /// To mount node `node`: tracking rate (`ra_rate` ″/s of RA, `dec_rate` ″/s; used by Custom).
    TelescopeTrack = 0x601, broadcast: false, Telescope, Bridge,
        "Tracking rate: off, sidereal, lunar, solar or custom (RA, Dec arcsec/s)" {
        mode: TrackMode => Enum<TrackMode>, "mode", "";
        reserved => Reserved, "reserved", "";
        dec_rate_arcsec_s: f32 => DecRate, "dec_rate", "0.01 arcsec/s";
        ra_rate_arcsec_s: f32 => Real<RaRate>, "ra_rate", "arcsec/s";
    }
    /// To mount node `node`.
    TelescopeCommand = 0x602, broadcast: false, Telescope, Bridge,
        "Stop, park or unpark the telescope" {
        command: TelescopeCommandKind => Enum<TelescopeCommandKind>, "command", "";
    }
    /// From mount node `node`, 10 Hz and on every change: what the telescope is doing.
    /// `time_to_target_s`: slew time left, s (0.1 s resolution, ≤ 6553.5);
    /// `following_error_arcsec`: sky distance between target and the measured pointing,
    /// arcsec (0.1″, ≤ 6553.5).
    TelescopeStatus = 0x603, broadcast: false, Telescope, Itself,
        "Telescope state, pier side, tracking, last refusal, slew time left, following error" {
        state: TelescopeState => Enum<TelescopeState>, "state", "";
        pier_side: PierSideCode => Enum<PierSideCode>, "pier_side", "";
        track: TrackMode => Enum<TrackMode>, "track", "";
        refusal: RefusalCode => Enum<RefusalCode>, "refusal", "";
        time_to_target_s: f32 => Tenths, "time_to_target", "0.1 s";
        following_error_arcsec: f32 => Tenths, "following_error", "0.1 arcsec";
    }
    /// From mount node `node`, 1 Hz and on a new target: the target's ICRS place.
    TelescopeTarget = 0x604, broadcast: false, Telescope, Itself,
        "The mount node's current target (ICRS RA h, Dec deg)" {
        ra_h: f32 => Real<RaHours>, "ra", "h";
        dec_deg: f32 => Real<DecDeg>, "dec", "deg";
    }
    /// From mount node `node`: the verdict on each telescope command, in the order received,
    /// and the pier side it leads to (a GOTO's or a `TelescopeDestination`'s; protocol 4).
    TelescopeReply = 0x605, broadcast: false, Telescope, Itself,
        "Verdict on each telescope command, in the order received, and the pier side it leads to" {
        request: TelescopeRequest => Enum<TelescopeRequest>, "request", "";
        refusal: RefusalCode => Enum<RefusalCode>, "refusal", "";
        pier_side: PierSideCode => Enum<PierSideCode>, "pier_side", "";
    }
    /// To mount node `node`: the telescope points at this ICRS place now (a plate solve, or a
    /// centred star): a pointing observation for the model (protocol 3).
    TelescopeSync = 0x606, broadcast: false, Telescope, Bridge,
        "Sync: the tube points at this ICRS place (RA h, Dec deg) now" {
        ra_h: f32 => Real<RaHours>, "ra", "h";
        dec_deg: f32 => Real<DecDeg>, "dec", "deg";
    }
    /// To mount node `node`: a guide pulse, `duration_ms` at the guide rate in `direction`
    /// (north = +Dec, east = +RA), while tracking. A pulse on an axis that is already guiding
    /// replaces it; the two axes guide independently (protocol 4).
    TelescopeGuide = 0x607, broadcast: false, Telescope, Bridge,
        "Guide pulse: direction (N, S, E, W) for duration_ms at the guide rate, while tracking" {
        direction: GuideDirection => Enum<GuideDirection>, "direction", "";
        duration_ms: u16 => Plain<u16>, "duration", "ms";
    }
    /// To mount node `node`: move `axis` at `rate_deg_s` (positive: RA or Dec increasing) on
    /// top of tracking, until a rate of 0 stops it (hand paddle, ASCOM MoveAxis; protocol 4).
    TelescopeMove = 0x608, broadcast: false, Telescope, Bridge,
        "Manual motion: move an axis at rate deg/s on top of tracking (0 stops it)" {
        axis: TelescopeAxis => Enum<TelescopeAxis>, "axis", "";
        reserved => Reserved, "reserved", "";
        rate_deg_s: f32 => Real<Bounded>, "rate", "deg/s";
    }
    /// From mount node `node`, with every status: guiding and manual motion. `guiding` bits
    /// 0–3 = a pulse north, south, east, west in progress; `moving` bit 0 = ascension, bit 1 =
    /// declination; the time left of each axis' pulse, ms (protocol 4). `flags` (protocol 5):
    /// bit 0 = tracking (following the sky, or slewing to a target it will track), bit 1 = at
    /// home (stopped at the home pose).
    TelescopeMotion = 0x609, broadcast: false, Telescope, Itself,
        "Guide pulses (bits N S E W) and manual moves (bits RA Dec) in progress, pulse time left, flags (tracking, at home)" {
        guiding: u8 => Plain<u8>, "guiding", "";
        moving: u8 => Plain<u8>, "moving", "";
        guide_left_ra_ms: u16 => Plain<u16>, "guide_left_ra", "ms";
        guide_left_dec_ms: u16 => Plain<u16>, "guide_left_dec", "ms";
        flags: u8 => Plain<u8>, "flags", "";
    }
    /// To mount node `node`: slew to this altitude and azimuth (north = 0°, east = 90°) and
    /// stay there, not tracking (protocol 4).
    TelescopeGotoAltAz = 0x60A, broadcast: false, Telescope, Bridge,
        "Slew to this altitude, azimuth (deg, azimuth from north through east) and stop there" {
        alt_deg: f32 => Real<AltDeg>, "alt", "deg";
        az_deg: f32 => Real<AzDeg>, "az", "deg";
    }
    /// To mount node `node`: change a run-time setting (protocol 4).
    TelescopeSet = 0x60B, broadcast: false, Telescope, Bridge,
        "Change a mount setting (site, time offset, guide rates, rate offsets)" {
        key: SettingKey => Enum<SettingKey>, "key", "";
        reserved => Reserved, "reserved", "";
        reserved2 => Reserved, "reserved2", "";
        reserved3 => Reserved, "reserved3", "";
        value: f32 => Real<Bounded>, "value", "";
    }
    /// From mount node `node`: one setting's value, on every change and one per status in
    /// turn, so every listener learns them all within a second or two (protocol 4).
    TelescopeSetting = 0x60C, broadcast: false, Telescope, Itself,
        "A mount setting's value (sent on change and in turn with the status)" {
        key: SettingKey => Enum<SettingKey>, "key", "";
        reserved => Reserved, "reserved", "";
        reserved2 => Reserved, "reserved2", "";
        reserved3 => Reserved, "reserved3", "";
        value: f32 => Real<Bounded>, "value", "";
    }
    /// To mount node `node`: on which side of the pier would a GOTO to this ICRS place now
    /// put the tube? Answered by a `TelescopeReply` with the side (or why it cannot go);
    /// nothing moves (ASCOM's DestinationSideOfPier; protocol 4).
    TelescopeDestination = 0x60D, broadcast: false, Telescope, Bridge,
        "Which pier side a GOTO to this ICRS place (RA h, Dec deg) would use; nothing moves" {
        ra_h: f32 => Real<RaHours>, "ra", "h";
        dec_deg: f32 => Real<DecDeg>, "dec", "deg";
    }
    /// From mount node `node`: one term of the pointing model in force (arcsec) with its
    /// uncertainty (0.1″; 6553.5 = not fitted), and the observations it rests on; term `Rms`
    /// carries the fit's sky RMS after (value) and before (sigma). Sent after every sync or
    /// clear, and in turn with the status (protocol 4).
    TelescopeModelTerm = 0x60E, broadcast: false, Telescope, Itself,
        "A pointing-model term (arcsec) with its uncertainty, and the observation count" {
        term: ModelTerm => Enum<ModelTerm>, "term", "";
        observations: u8 => Plain<u8>, "observations", "";
        value_arcsec: f32 => Real<Bounded>, "value", "arcsec";
        sigma_arcsec: f32 => Tenths, "sigma", "0.1 arcsec";
    }
    /// From mount node `node`, before every status: the ICRS place the tube points at as the
    /// mount reckons it (the measured axes through the pointing model, then from observed to
    /// ICRS at the mount's time and site). What a client reports as the telescope's position;
    /// not sent before the mount has telemetry and time (protocol 5).
    TelescopePosition = 0x60F, broadcast: false, Telescope, Itself,
        "Where the tube points: ICRS RA (h), Dec (deg), through the pointing model" {
        ra_h: f32 => Real<RaHours>, "ra", "h";
        dec_deg: f32 => Real<DecDeg>, "dec", "deg";
    }
    /// From mount node `node`, before every status: where the tube points in the observer's
    /// sky (observed altitude, refraction included, and azimuth north through east), through
    /// the pointing model (protocol 5).
    TelescopeHorizontal = 0x610, broadcast: false, Telescope, Itself,
        "Where the tube points: observed altitude and azimuth (deg, azimuth from north through east)" {
        alt_deg: f32 => Real<SignedAltDeg>, "alt", "deg";
        az_deg: f32 => Real<AzDeg>, "az", "deg";
    }
    /// From mount node `node`, before every status: the mount's clock (UTC, its clock offset
    /// included) as Unix seconds and microseconds, so every client shows the time the mount
    /// points by, simulated or not (protocol 5).
    TelescopeClock = 0x611, broadcast: false, Telescope, Itself,
        "The mount's UTC: Unix seconds and microseconds" {
        utc_s: u32 => Plain<u32>, "utc_s", "s";
        utc_us: u32 => Micros, "utc_us", "us";
    }
    /// From node `node`, one frame per heartbeat in turn: the quantiles of one of its timing
    /// histograms since it started, µs (65535 = 65.535 ms or more; protocol 7).
    NodeTiming = 0x1D, broadcast: false, Every, Itself,
        "Timing of the node's control path since start: p50, p99, p99.9 of one histogram (us)" {
        node: u8 => NodeId, "node", "";
        metric: TimingMetric => Enum<TimingMetric>, "metric", "";
        p50_us: u16 => Plain<u16>, "p50", "us";
        p99_us: u16 => Plain<u16>, "p99", "us";
        p999_us: u16 => Plain<u16>, "p99_9", "us";
        reserved => Reserved, "reserved", "";
    }
    /// From node `node`, in turn with `NodeTiming`: the tail of the same histogram, µs
    /// (65535 = 65.535 ms or more), and how many samples were over the node's cycle budget
    /// (saturating; protocol 7).
    NodeTimingTail = 0x1E, broadcast: false, Every, Itself,
        "Timing tail since start: p99.99 and max (us) of one histogram, samples over budget" {
        node: u8 => NodeId, "node", "";
        metric: TimingMetric => Enum<TimingMetric>, "metric", "";
        p9999_us: u16 => Plain<u16>, "p99_99", "us";
        max_us: u16 => Plain<u16>, "max", "us";
        over_budget: u16 => Plain<u16>, "over_budget", "";
        reserved => Reserved, "reserved", "";
    }
}
