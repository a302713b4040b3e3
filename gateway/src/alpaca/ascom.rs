//! ASCOM's own vocabulary, mapped by hand (it is fixed outside this project): error numbers,
//! DriveRates, PierSide, what a refusal of the mount is to a client, and the members
//! ITelescopeV4 has.

use serde_json::Value;
use torus_protocol::can::{PierSideCode, RefusalCode, TrackMode};

use crate::mount_client::Refusal;

/// ASCOM error numbers.
pub mod error {
    pub const NOT_IMPLEMENTED: u32 = 0x400;
    pub const INVALID_VALUE: u32 = 0x401;
    pub const VALUE_NOT_SET: u32 = 0x402;
    pub const NOT_CONNECTED: u32 = 0x407;
    pub const PARKED: u32 = 0x408;
    pub const INVALID_OPERATION: u32 = 0x40B;
    pub const ACTION_NOT_IMPLEMENTED: u32 = 0x40C;
    /// Driver-specific: the mount did not answer, or is not heard.
    pub const DRIVER: u32 = 0x500;
}

/// The members of ITelescopeV4 this server answers, each with whether it needs a connection.
/// The `Can*` flags, names and versions answer before connecting, as clients expect.
pub(super) const MEMBERS: &[(&str, bool)] = &[
    ("abortslew", true),
    ("action", true),
    ("alignmentmode", false),
    ("altitude", true),
    ("aperturearea", true),
    ("aperturediameter", true),
    ("athome", true),
    ("atpark", true),
    ("axisrates", false),
    ("azimuth", true),
    ("canfindhome", false),
    ("canmoveaxis", false),
    ("canpark", false),
    ("canpulseguide", false),
    ("cansetdeclinationrate", false),
    ("cansetguiderates", false),
    ("cansetpark", false),
    ("cansetpierside", false),
    ("cansetrightascensionrate", false),
    ("cansettracking", false),
    ("canslew", false),
    ("canslewaltaz", false),
    ("canslewaltazasync", false),
    ("canslewasync", false),
    ("cansync", false),
    ("cansyncaltaz", false),
    ("canunpark", false),
    ("commandblind", true),
    ("commandbool", true),
    ("commandstring", true),
    ("connect", false),
    ("connected", false),
    ("connecting", false),
    ("declination", true),
    ("declinationrate", true),
    ("description", false),
    ("destinationsideofpier", true),
    ("devicestate", true),
    ("disconnect", false),
    ("doesrefraction", true),
    ("driverinfo", false),
    ("driverversion", false),
    ("equatorialsystem", false),
    ("findhome", true),
    ("focallength", true),
    ("guideratedeclination", true),
    ("guideraterightascension", true),
    ("interfaceversion", false),
    ("ispulseguiding", true),
    ("moveaxis", true),
    ("name", false),
    ("park", true),
    ("pulseguide", true),
    ("rightascension", true),
    ("rightascensionrate", true),
    ("setpark", true),
    ("sideofpier", true),
    ("siderealtime", true),
    ("siteelevation", true),
    ("sitelatitude", true),
    ("sitelongitude", true),
    ("slewing", true),
    ("slewsettletime", true),
    ("slewtoaltaz", true),
    ("slewtoaltazasync", true),
    ("slewtocoordinates", true),
    ("slewtocoordinatesasync", true),
    ("slewtotarget", true),
    ("slewtotargetasync", true),
    ("supportedactions", false),
    ("synctoaltaz", true),
    ("synctocoordinates", true),
    ("synctotarget", true),
    ("targetdeclination", true),
    ("targetrightascension", true),
    ("tracking", true),
    ("trackingrate", true),
    ("trackingrates", false),
    ("unpark", true),
    ("utcdate", true),
];

/// One member's outcome: a value (or nothing, for methods), or an ASCOM error.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    Value(Value),
    Done,
    Error(u32, String),
}

pub(super) fn err(n: u32, m: impl Into<String>) -> Answer {
    Answer::Error(n, m.into())
}

pub(super) fn drive_rate_code(m: TrackMode) -> Option<u8> {
    match m {
        TrackMode::Sidereal => Some(0),
        TrackMode::Lunar => Some(1),
        TrackMode::Solar => Some(2),
        TrackMode::King => Some(3),
        TrackMode::Off | TrackMode::Custom => None,
    }
}

pub(super) fn drive_rate_of(code: i64) -> Option<TrackMode> {
    match code {
        0 => Some(TrackMode::Sidereal),
        1 => Some(TrackMode::Lunar),
        2 => Some(TrackMode::Solar),
        3 => Some(TrackMode::King),
        _ => None,
    }
}

/// ASCOM's number for a refusal of the mount.
pub(super) fn refusal_error(code: RefusalCode) -> u32 {
    match code {
        RefusalCode::Parked => error::PARKED,
        RefusalCode::BelowHorizon
        | RefusalCode::Collision
        | RefusalCode::AxisRange
        | RefusalCode::InvalidTarget
        | RefusalCode::BadRequest => error::INVALID_VALUE,
        RefusalCode::NotTracking | RefusalCode::Busy | RefusalCode::BadSync => {
            error::INVALID_OPERATION
        }
        RefusalCode::NotReady | RefusalCode::TargetLost | RefusalCode::None => error::DRIVER,
    }
}

/// A gateway refusal as the ASCOM error a client shows: the mount's refusals by their code,
/// a read-only server's as an invalid operation, the rest as a driver error.
pub(super) fn ascom_error(r: Refusal) -> Answer {
    let number = match &r {
        Refusal::Mount { code, .. } => refusal_error(*code),
        Refusal::ReadOnly => error::INVALID_OPERATION,
        Refusal::Invalid(_) => error::INVALID_VALUE,
        Refusal::NotHeard | Refusal::Stale | Refusal::NoSettings | Refusal::Link(_) => {
            error::DRIVER
        }
    };
    err(number, r.to_string())
}

/// ASCOM's PierSide for the mount's code: pierEast 0, pierWest 1, pierUnknown −1.
pub(super) fn ascom_pier_side(side: PierSideCode) -> i32 {
    match side {
        PierSideCode::East => 0,
        PierSideCode::West => 1,
        PierSideCode::Unknown => -1,
    }
}
