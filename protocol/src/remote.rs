//! Payloads between the Zenoh bridge and remote observatory clients, version [`VERSION`].
//!
//! Key space (prefix configurable, default `torus`):
//!
//! | key | direction | payload |
//! |---|---|---|
//! | `{prefix}/axis/{ascension\|declination}/state` | bridge → clients | [`AxisStateMsg`] |
//! | `{prefix}/axis/{axis}/setpoint` | operator → bridge | [`SetpointMsg`] |
//! | `{prefix}/mount/command` | operator → bridge | [`MountCommandMsg`] |
//! | `{prefix}/mount/status` | bridge → clients | [`MountStatusMsg`] |
//! | `{prefix}/mount/telescope/command` | operator → bridge | [`TelescopeCommandMsg`] |
//! | `{prefix}/mount/telescope/status` | bridge → clients | [`TelescopeStatusMsg`] |
//! | `{prefix}/mount/telescope/settings` | bridge → clients | [`TelescopeSettingsMsg`] |
//! | `{prefix}/mount/telescope/request` | queryable: [`TelescopeCommandMsg`] in, [`TelescopeReplyMsg`] out | the telescope service |
//! | `{prefix}/node/{name}` | liveliness token per node heard on the bus | — |
//! | `{prefix}/node/{name}/timing` | bridge → clients, ≤ 1 Hz per node | [`NodeTimingMsg`] |
//! | `{prefix}/config/{config\|models\|gains\|status\|pointing}` | queryable | JSON |
//! | `{prefix}/sim/solve` | queryable, simulation only | [`PlateSolveMsg`] |
//!
//! Encoding: [postcard](https://postcard.jamesmunns.com/wire-format) 1.x; every payload is a
//! struct whose fields follow in declaration order with no framing:
//!
//! * `u8` — one byte; enums are carried as their CAN-catalogue `u8` value (see [`crate::can`]);
//! * `u16`, `u32` — unsigned LEB128 varint (7 bits per byte, low first, high bit = more);
//! * `f32`, `f64` — IEEE 754 little-endian, 4 / 8 bytes;
//! * `String` — varint byte length, then UTF-8.
//!
//! The first field is always `version: u8` = [`VERSION`]; a payload with another version, a
//! wrong length or an out-of-range field is refused as a whole. The Zenoh encoding is
//! `application/octet-stream` with schema `torus/<VERSION>/<TypeName>` (e.g. `torus/5/AxisStateMsg`).
//! `clients/python/torus_client/wire.py` decodes them without a postcard library.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::can::{
    AxisState, FaultCode, MountCommandKind, PierSideCode, RefusalCode, SetpointMode, SettingKey,
    TelescopeRequest, TelescopeState, TrackMode,
};
use crate::telescope::{Equatorial, TelescopeCommand};

pub const VERSION: u8 = 6;

/// Default key prefix.
pub const PREFIX: &str = "torus";

#[derive(Debug, Error, Clone, PartialEq)]
pub enum RemoteError {
    #[error("not a valid {what} payload: {reason}")]
    Malformed { what: &'static str, reason: String },
    #[error("{what} payload version {got}, this program speaks version {VERSION}")]
    Version { what: &'static str, got: u8 },
    #[error("{what}: {reason}")]
    Invalid { what: &'static str, reason: String },
}

/// A payload type with its schema name.
pub trait Payload: Serialize + for<'de> Deserialize<'de> {
    const NAME: &'static str;
    /// Field checks beyond the encoding (enum ranges, finiteness).
    fn check(&self) -> Result<(), String>;

    fn schema() -> String {
        format!("torus/{VERSION}/{}", Self::NAME)
    }

    fn encode(&self) -> Vec<u8> {
        // Serialising plain structs of numbers and strings cannot fail.
        postcard::to_stdvec(self).unwrap_or_default()
    }

    fn decode(bytes: &[u8]) -> Result<Self, RemoteError> {
        let what = Self::NAME;
        if bytes.first().is_some_and(|v| *v != VERSION) {
            return Err(RemoteError::Version {
                what,
                got: bytes[0],
            });
        }
        let (msg, rest): (Self, &[u8]) =
            postcard::take_from_bytes(bytes).map_err(|e| RemoteError::Malformed {
                what,
                reason: e.to_string(),
            })?;
        if !rest.is_empty() {
            return Err(RemoteError::Malformed {
                what,
                reason: format!("{} trailing bytes", rest.len()),
            });
        }
        msg.check()
            .map_err(|reason| RemoteError::Invalid { what, reason })?;
        Ok(msg)
    }
}

/// A simulated plate solve (`{prefix}/sim/solve`, served where a plant is simulated, never
/// by a real mount): where the tube truly points, as a camera and a plate solver would report
/// it, with the simulator's mechanical errors and the solver's noise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlateSolveMsg {
    pub version: u8,
    /// The instant of the "exposure", Unix seconds (UTC).
    pub utc_unix_s: f64,
    /// ICRS right ascension, h (0 ≤ ra < 24), and declination, deg.
    pub ra_h: f64,
    pub dec_deg: f64,
    /// The noise added to the true place (σ per axis on the sky), arcsec.
    pub sigma_arcsec: f64,
}

impl Payload for PlateSolveMsg {
    const NAME: &'static str = "PlateSolveMsg";
    fn check(&self) -> Result<(), String> {
        for (n, v) in [
            ("utc_unix_s", self.utc_unix_s),
            ("ra_h", self.ra_h),
            ("dec_deg", self.dec_deg),
            ("sigma_arcsec", self.sigma_arcsec),
        ] {
            finite(n, v)?;
        }
        crate::telescope::Equatorial::new(self.ra_h, self.dec_deg).map(drop)
    }
}

/// `v` is a number, or `name` is said not to be.
pub(crate) fn finite(name: &str, v: f64) -> Result<(), String> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(format!("{name} is not finite ({v})"))
    }
}

/// One axis as its controller reports it, published every `telemetry_every` cycles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AxisStateMsg {
    pub version: u8,
    /// 0 = ascension, 1 = declination.
    pub axis: u8,
    /// SYNC cycle × period, s (the stack's own clock).
    pub time_s: f64,
    pub mode: SetpointMode,
    pub state: AxisState,
    /// Setpoint in force (deg/s or deg by `mode`).
    pub setpoint: f32,
    pub position_deg: f32,
    pub velocity_deg_s: f32,
    /// What reached the drive, Hz (signed).
    pub command_hz: f32,
    /// Controller fault bits (bit n = fault code n + 1) | driver fault bits << 16 (version 4;
    /// before, << 8, which left no room for the controller's `BusFlood`).
    pub faults: u32,
}

impl Payload for AxisStateMsg {
    const NAME: &'static str = "AxisStateMsg";
    fn check(&self) -> Result<(), String> {
        if self.axis > 1 {
            return Err(format!("axis {} is not 0 or 1", self.axis));
        }
        finite("time_s", self.time_s)?;
        for (n, v) in [
            ("setpoint", self.setpoint),
            ("position_deg", self.position_deg),
            ("velocity_deg_s", self.velocity_deg_s),
            ("command_hz", self.command_hz),
        ] {
            finite(n, f64::from(v))?;
        }
        Ok(())
    }
}

impl AxisStateMsg {
    /// The fault bits in words, controller's then drive's: "" when none, else e.g.
    /// `controller EncoderTimeout; drive CommandTimeout`.
    pub fn fault_words(&self) -> String {
        let mut parts = Vec::new();
        for (who, bits) in [
            ("controller", self.faults & 0xffff),
            ("drive", self.faults >> 16),
        ] {
            if bits == 0 {
                continue;
            }
            let (codes, unknown) = FaultCode::of_bits(bits);
            let mut words: Vec<String> = codes.iter().map(|c| c.name().to_string()).collect();
            if unknown != 0 {
                words.push(format!("bits {unknown:#04x}"));
            }
            parts.push(format!("{who} {}", words.join(", ")));
        }
        parts.join("; ")
    }
}

/// A setpoint request from an operator.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetpointMsg {
    pub version: u8,
    pub mode: SetpointMode,
    /// deg/s (velocity) or deg (position); ignored for stop.
    pub value: f64,
}

impl SetpointMsg {
    pub fn new(mode: SetpointMode, value: f64) -> Self {
        Self {
            version: VERSION,
            mode,
            value,
        }
    }
}

impl Payload for SetpointMsg {
    const NAME: &'static str = "SetpointMsg";
    fn check(&self) -> Result<(), String> {
        finite("value", self.value)
    }
}

/// Remote mount commands: the CAN ones plus the e-stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RemoteCommand {
    Mount(MountCommandKind),
    EStop,
}

/// `command`: 0 stop, 1 clear, 2 enable, 3 disable (the CAN values), 255 e-stop.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MountCommandMsg {
    pub version: u8,
    pub command: u8,
    /// Axis mask: bit 0 ascension, bit 1 declination.
    pub axes: u8,
}

pub const ESTOP_COMMAND: u8 = 255;

impl MountCommandMsg {
    pub fn new(command: RemoteCommand, axes: u8) -> Self {
        Self {
            version: VERSION,
            command: match command {
                RemoteCommand::Mount(k) => k as u8,
                RemoteCommand::EStop => ESTOP_COMMAND,
            },
            axes,
        }
    }

    pub fn command(&self) -> Option<RemoteCommand> {
        if self.command == ESTOP_COMMAND {
            return Some(RemoteCommand::EStop);
        }
        MountCommandKind::from_u8(self.command).map(RemoteCommand::Mount)
    }
}

impl Payload for MountCommandMsg {
    const NAME: &'static str = "MountCommandMsg";
    fn check(&self) -> Result<(), String> {
        self.command()
            .ok_or(format!("command {} is not 0..=3 or 255", self.command))?;
        if self.axes == 0 || self.axes & !0b11 != 0 {
            return Err(format!("axes mask {:#04b} must be 1, 2 or 3", self.axes));
        }
        Ok(())
    }
}

/// The bridge's view of the mount, published once a second and at once after every
/// rejected request (with the reason).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MountStatusMsg {
    pub version: u8,
    pub time_s: f64,
    /// Each axis controller's state; `None` until heard.
    pub axis_state: [Option<AxisState>; 2],
    /// Node ids heard heartbeating within the timeout.
    pub nodes_alive: Vec<u8>,
    pub accepted: u32,
    pub rejected: u32,
    /// Payloads that did not decode (counted and dropped).
    pub malformed: u32,
    /// Empty, or why the latest request was refused, naming its key.
    pub last_rejection: String,
}

impl Payload for MountStatusMsg {
    const NAME: &'static str = "MountStatusMsg";
    fn check(&self) -> Result<(), String> {
        finite("time_s", self.time_s)
    }
}

/// One of a node's timing histograms as its `NodeTiming` frames report it, µs (65535: that
/// or more); `measured` false for what the node does not measure (an encoder has no cycle).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimingFiguresMsg {
    pub measured: bool,
    pub p50_us: u16,
    pub p99_us: u16,
    pub p999_us: u16,
    pub p9999_us: u16,
    pub max_us: u16,
    /// Samples over the node's cycle budget since it started (saturating).
    pub over_budget: u16,
}

impl TimingFiguresMsg {
    /// The figures as the status document shows them; `None` where not measured.
    pub fn figures(&self) -> Option<crate::documents::TimingFigures> {
        self.measured.then_some(crate::documents::TimingFigures {
            p50_us: self.p50_us,
            p99_us: self.p99_us,
            p999_us: self.p999_us,
            p9999_us: self.p9999_us,
            max_us: self.max_us,
            over_budget: self.over_budget,
        })
    }
}

/// A node's timing since it started, on `{prefix}/node/{name}/timing`, at most once a second
/// per node (protocol 5): how late it woke for SYNC, how long its handlers ran, and SYNC →
/// its part of the cycle done (the controller's drive command sent, the driver's applied).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeTimingMsg {
    pub version: u8,
    /// The node's CAN id, and its name as in the key (e.g. `ascension/controller`).
    pub node: u8,
    pub name: String,
    pub wake: TimingFiguresMsg,
    pub run: TimingFiguresMsg,
    pub cycle: TimingFiguresMsg,
}

impl Payload for NodeTimingMsg {
    const NAME: &'static str = "NodeTimingMsg";
    fn check(&self) -> Result<(), String> {
        if !(1..=crate::can::MAX_NODE).contains(&self.node) {
            return Err(format!("node {} is not a node id (1..=47)", self.node));
        }
        let plain = |c: char| c.is_ascii_alphanumeric() || matches!(c, '/' | '_' | '-');
        if self.name.is_empty() || self.name.len() > 64 || !self.name.chars().all(plain) {
            return Err(format!("name {:?} is not a node's key name", self.name));
        }
        Ok(())
    }
}

/// A telescope command from an operator, on `{prefix}/mount/telescope/command` and in the
/// telescope service's queries: the [`TelescopeCommand`] as it is (postcard: its variant
/// number, the [`TelescopeRequest`] value, then the variant's fields).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TelescopeCommandMsg {
    pub version: u8,
    pub command: TelescopeCommand,
}

impl TelescopeCommandMsg {
    pub fn new(command: TelescopeCommand) -> Self {
        Self {
            version: VERSION,
            command,
        }
    }

    pub fn request(&self) -> TelescopeRequest {
        self.command.request()
    }
}

impl From<TelescopeCommand> for TelescopeCommandMsg {
    fn from(command: TelescopeCommand) -> Self {
        Self::new(command)
    }
}

impl Payload for TelescopeCommandMsg {
    const NAME: &'static str = "TelescopeCommandMsg";
    fn check(&self) -> Result<(), String> {
        self.command.check()
    }
}

/// What the telescope is doing, published on every status of the mount node (10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TelescopeStatusMsg {
    pub version: u8,
    pub time_s: f64,
    pub state: TelescopeState,
    pub pier_side: PierSideCode,
    pub track: TrackMode,
    /// Of the last command ([`RefusalCode::None`] = accepted).
    pub refusal: RefusalCode,
    /// Empty, or why the last command was refused / tracking stopped.
    pub reason: String,
    /// The catalogue target, when one is set.
    pub target: Option<Equatorial>,
    pub time_to_target_s: f32,
    pub following_error_arcsec: f32,
    /// Mechanical axis angles (from the axes' telemetry).
    pub axis_ra_deg: f64,
    pub axis_dec_deg: f64,
    /// Where the tube points: the mount's observed altitude and azimuth (through its pointing
    /// model; from the mechanical axes until the mount reports them).
    pub alt_deg: f64,
    pub az_deg: f64,
    /// Guide pulses in progress: bits 0–3 = north, south, east, west.
    pub guiding: u8,
    /// Manual motion in progress: bit 0 = ascension, bit 1 = declination.
    pub moving: u8,
    /// Following the sky, or slewing to a target it will track.
    pub tracking: bool,
    pub at_home: bool,
    /// Where the tube points, once the mount has said: its ICRS place through the pointing
    /// model — what a client reports as the telescope's position.
    pub position: Option<Equatorial>,
    /// The mount's UTC (Unix seconds; 0 until heard) and the local apparent sidereal time
    /// there, h.
    pub utc_unix_s: f64,
    pub lst_h: f64,
}

impl TelescopeStatusMsg {
    /// A status of which only the state is known: at time 0, pier side unknown, sidereal
    /// tracking selected, no target, no position (a fake mount's, a test's start).
    pub fn new(state: TelescopeState) -> Self {
        Self {
            version: VERSION,
            time_s: 0.0,
            state,
            pier_side: PierSideCode::Unknown,
            track: TrackMode::Sidereal,
            refusal: RefusalCode::None,
            reason: String::new(),
            target: None,
            time_to_target_s: 0.0,
            following_error_arcsec: 0.0,
            axis_ra_deg: 0.0,
            axis_dec_deg: 0.0,
            alt_deg: 0.0,
            az_deg: 0.0,
            guiding: 0,
            moving: 0,
            tracking: false,
            at_home: false,
            position: None,
            utc_unix_s: 0.0,
            lst_h: 0.0,
        }
    }

    /// The ICRS place the tube points at, once the mount has said.
    pub fn position(&self) -> Option<(f64, f64)> {
        self.position.map(|p| (p.ra_h, p.dec_deg))
    }
}

impl Payload for TelescopeStatusMsg {
    const NAME: &'static str = "TelescopeStatusMsg";
    fn check(&self) -> Result<(), String> {
        for (n, v) in [
            ("time_s", self.time_s),
            ("axis_ra_deg", self.axis_ra_deg),
            ("axis_dec_deg", self.axis_dec_deg),
            ("alt_deg", self.alt_deg),
            ("az_deg", self.az_deg),
            ("utc_unix_s", self.utc_unix_s),
            ("lst_h", self.lst_h),
        ] {
            finite(n, v)?;
        }
        for p in [self.target, self.position].into_iter().flatten() {
            p.check()?;
        }
        Ok(())
    }
}

/// The answer to a `{prefix}/mount/telescope/request` query (the telescope service): the
/// mount's verdict on the [`TelescopeCommandMsg`] in the query, why it was refused, and the
/// telescope's status right after (so `Slewing` shows at once after an accepted GOTO).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TelescopeReplyMsg {
    pub version: u8,
    pub request: TelescopeRequest,
    /// [`RefusalCode::None`] = accepted.
    pub refusal: RefusalCode,
    /// The pier side the request leads to: a GOTO's, or a destination query's answer.
    pub pier_side: PierSideCode,
    /// Empty when accepted.
    pub reason: String,
    /// The status after the verdict; `None` (one byte, 0) before the mount was ever heard.
    pub status: Option<TelescopeStatusMsg>,
}

impl Payload for TelescopeReplyMsg {
    const NAME: &'static str = "TelescopeReplyMsg";
    fn check(&self) -> Result<(), String> {
        if let Some(s) = &self.status {
            s.check()?;
        }
        Ok(())
    }
}

/// The mount's settings as it last reported them (published when one changes, and every
/// second): site, clock offset, guide rates, rate offsets, park. See [`SettingKey`] for units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TelescopeSettingsMsg {
    pub version: u8,
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub elevation_m: f64,
    pub utc_offset_s: f64,
    pub guide_rate_ra_arcsec_s: f64,
    pub guide_rate_dec_arcsec_s: f64,
    pub ra_rate_offset_arcsec_s: f64,
    pub dec_rate_offset_arcsec_s: f64,
    pub park_ra_deg: f64,
    pub park_dec_deg: f64,
}

impl TelescopeSettingsMsg {
    /// In [`SettingKey`] order.
    pub fn values(&self) -> [f64; 10] {
        [
            self.latitude_deg,
            self.longitude_deg,
            self.elevation_m,
            self.utc_offset_s,
            self.guide_rate_ra_arcsec_s,
            self.guide_rate_dec_arcsec_s,
            self.ra_rate_offset_arcsec_s,
            self.dec_rate_offset_arcsec_s,
            self.park_ra_deg,
            self.park_dec_deg,
        ]
    }

    pub fn from_values(v: [f64; 10]) -> Self {
        Self {
            version: VERSION,
            latitude_deg: v[0],
            longitude_deg: v[1],
            elevation_m: v[2],
            utc_offset_s: v[3],
            guide_rate_ra_arcsec_s: v[4],
            guide_rate_dec_arcsec_s: v[5],
            ra_rate_offset_arcsec_s: v[6],
            dec_rate_offset_arcsec_s: v[7],
            park_ra_deg: v[8],
            park_dec_deg: v[9],
        }
    }
}

impl Payload for TelescopeSettingsMsg {
    const NAME: &'static str = "TelescopeSettingsMsg";
    fn check(&self) -> Result<(), String> {
        for (k, v) in SettingKey::ALL.iter().zip(self.values()) {
            finite(k.name(), v)?;
        }
        Ok(())
    }
}

/// A sentence for each refusal code (the node's detailed reason is in its log).
pub fn refusal_text(code: RefusalCode) -> &'static str {
    match code {
        RefusalCode::None => "",
        RefusalCode::BelowHorizon => "the target is below the horizon limit (now, or on arrival)",
        RefusalCode::Collision => {
            "the tube would hit the pier or a configured zone, at the target or on the way"
        }
        RefusalCode::AxisRange => "the target needs an axis outside its range",
        RefusalCode::InvalidTarget => "the target is invalid",
        RefusalCode::Parked => "the telescope is parked: unpark first",
        RefusalCode::NotReady => {
            "an axis is faulted or its drive is not enabled (clear faults, then enable)"
        }
        RefusalCode::TargetLost => "tracking stopped: the target left the working area",
        RefusalCode::BadSync => {
            "sync refused: the mount is slewing, or the place is too far from where the mount points, or its model fit was refused"
        }
        RefusalCode::BadRequest => "a value is out of range (guide duration, move rate, alt/az)",
        RefusalCode::NotTracking => "guiding needs the mount tracking",
        RefusalCode::Busy => "the mount is slewing: stop it first, or wait",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fault_bits_read_as_words() {
        let mut a = AxisStateMsg {
            version: VERSION,
            axis: 0,
            time_s: 0.0,
            mode: SetpointMode::Stop,
            state: AxisState::Fault,
            setpoint: 0.0,
            position_deg: 0.0,
            velocity_deg_s: 0.0,
            command_hz: 0.0,
            faults: 0,
        };
        assert_eq!(a.fault_words(), "");
        a.faults = FaultCode::EStop.bit() | FaultCode::SyncLost.bit();
        assert_eq!(a.fault_words(), "controller EStop, SyncLost");
        a.faults = FaultCode::BusFlood.bit() | FaultCode::Impostor.bit();
        assert_eq!(a.fault_words(), "controller Impostor, BusFlood");
        a.faults = FaultCode::CommandTimeout.bit() << 16 | 0x8000;
        assert_eq!(
            a.fault_words(),
            "controller bits 0x8000; drive CommandTimeout"
        );
    }

    #[test]
    fn setpoint_layout_is_documented_bytes() {
        let m = SetpointMsg::new(SetpointMode::Velocity, 1.5);
        let b = m.encode();
        let mut expect = vec![VERSION, 1];
        expect.extend_from_slice(&1.5f64.to_le_bytes());
        assert_eq!(b, expect);
        assert_eq!(SetpointMsg::decode(&b), Ok(m));
    }

    #[test]
    fn varints_and_strings_as_documented() {
        let m = MountStatusMsg {
            version: VERSION,
            time_s: 0.0,
            axis_state: [Some(AxisState::Running), None],
            nodes_alive: vec![1, 2],
            accepted: 300,
            rejected: 0,
            malformed: 1,
            last_rejection: "no".into(),
        };
        let b = m.encode();
        let mut expect = vec![VERSION];
        expect.extend_from_slice(&0.0f64.to_le_bytes());
        expect.extend_from_slice(&[1, 1, 0, 2, 1, 2, 0xAC, 0x02, 0, 1, 2, b'n', b'o']);
        assert_eq!(b, expect);
    }

    #[test]
    fn telescope_commands_are_validated() {
        let g = TelescopeCommandMsg::new(TelescopeCommand::Goto(Equatorial {
            ra_h: 5.9195,
            dec_deg: 7.407,
        }));
        let b = g.encode();
        // version, the variant (Goto = request 0), RA and Dec as f64.
        let mut expect = vec![VERSION, 0];
        expect.extend_from_slice(&5.9195f64.to_le_bytes());
        expect.extend_from_slice(&7.407f64.to_le_bytes());
        assert_eq!(b, expect);
        // As docs/remote.md shows it.
        let hex: Vec<String> = b.iter().map(|x| format!("{x:02x}")).collect();
        assert_eq!(
            hex.join(" "),
            "06 00 21 b0 72 68 91 ad 17 40 54 e3 a5 9b c4 a0 1d 40"
        );
        assert_eq!(TelescopeCommandMsg::decode(&b), Ok(g));
        let bad = TelescopeCommandMsg::new(TelescopeCommand::Goto(Equatorial {
            ra_h: 24.0,
            dec_deg: 0.0,
        }));
        assert!(matches!(
            TelescopeCommandMsg::decode(&bad.encode()),
            Err(RemoteError::Invalid { .. })
        ));
        // An unknown request (variant 14), an unknown direction in a guide pulse.
        assert!(matches!(
            TelescopeCommandMsg::decode(&[VERSION, 14]),
            Err(RemoteError::Malformed { .. })
        ));
        assert!(matches!(
            TelescopeCommandMsg::decode(&[VERSION, 7, 4, 100]),
            Err(RemoteError::Malformed { .. })
        ));
    }

    /// Postcard writes an enum as its variant number: for the enums these payloads carry,
    /// that is their CAN-catalogue value (each numbers its variants 0, 1, 2, … in order), so
    /// a status byte reads the same on the bus and on Zenoh.
    #[test]
    fn payload_enums_are_their_catalogue_values() {
        fn same<T: Serialize + Copy + std::fmt::Debug>(all: &[T], value: fn(T) -> u8) {
            for (i, v) in all.iter().enumerate() {
                let bytes = postcard::to_stdvec(v).expect("encode");
                assert_eq!(bytes, [value(*v)], "{v:?}");
                assert_eq!(usize::from(value(*v)), i, "{v:?}");
            }
        }
        same(TelescopeState::ALL, |v| v as u8);
        same(PierSideCode::ALL, |v| v as u8);
        same(TrackMode::ALL, |v| v as u8);
        same(RefusalCode::ALL, |v| v as u8);
        same(TelescopeRequest::ALL, |v| v as u8);
        same(crate::can::GuideDirection::ALL, |v| v as u8);
        same(crate::can::TelescopeAxis::ALL, |v| v as u8);
        same(SettingKey::ALL, |v| v as u8);
        same(SetpointMode::ALL, |v| v as u8);
        same(AxisState::ALL, |v| v as u8);
    }

    #[test]
    fn bad_payloads_are_refused_with_a_reason() {
        assert!(matches!(
            SetpointMsg::decode(&[1, 1, 0, 0, 0, 0, 0, 0, 0, 0]),
            Err(RemoteError::Version { got: 1, .. })
        ));
        assert!(matches!(
            SetpointMsg::decode(&[VERSION, 1, 0]),
            Err(RemoteError::Malformed { .. })
        ));
        let mut nan = vec![VERSION, 1];
        nan.extend_from_slice(&f64::NAN.to_le_bytes());
        assert!(matches!(
            SetpointMsg::decode(&nan),
            Err(RemoteError::Invalid { .. })
        ));
        let mut extra = SetpointMsg::new(SetpointMode::Position, 3.0).encode();
        extra.push(0);
        assert!(SetpointMsg::decode(&extra).is_err());
        assert!(MountCommandMsg::decode(&[VERSION, 7, 3]).is_err());
        assert!(MountCommandMsg::decode(&[VERSION, 2, 4]).is_err());
        assert!(SetpointMsg::decode(&[]).is_err());
        let ok = MountCommandMsg::new(RemoteCommand::EStop, 3).encode();
        assert_eq!(
            MountCommandMsg::decode(&ok).map(|m| m.command()),
            Ok(Some(RemoteCommand::EStop))
        );
    }
}
