//! The device's properties, named and laid out as INDI's own telescope drivers do, by group.

use torus_protocol::can::{ModelTerm, TrackMode};

use super::device::{DEVICE, DRIVER_INTERFACE, SIDEREAL, track_switches};
use super::property::{Kind, Perm, Rule, State, Vector};

pub(super) const MAIN: &str = "Main Control";
pub(super) const MOTION: &str = "Motion Control";
pub(super) const SITE: &str = "Site Management";
pub(super) const OPTIONS: &str = "Options";
pub(super) const GUIDE: &str = "Guide";
pub(super) const TORUS: &str = "Torus";
/// Sexagesimal, as KStars shows coordinates.
const HMS: &str = "%010.6m";

/// Every property, in the order a client sees them defined.
pub(super) fn all() -> Vec<Vector> {
    [main(), park_and_tracking(), motion(), site(), torus()].concat()
}

/// Connection, the driver, where the tube points and what a coordinate set does.
fn main() -> Vec<Vector> {
    use Kind::*;
    use Perm::*;
    let hms = HMS;
    vec![
        v("CONNECTION", "Connection", MAIN, Switch, Rw)
            .switch("CONNECT", "Connect", false)
            .switch("DISCONNECT", "Disconnect", true),
        v("DRIVER_INFO", "Driver Info", OPTIONS, Text, Ro)
            .text("DRIVER_NAME", "Name", DEVICE)
            .text("DRIVER_EXEC", "Exec", "torus indi")
            .text("DRIVER_VERSION", "Version", env!("CARGO_PKG_VERSION"))
            .text(
                "DRIVER_INTERFACE",
                "Interface",
                &DRIVER_INTERFACE.to_string(),
            ),
        v("EQUATORIAL_EOD_COORD", "Eq. Coordinates", MAIN, Number, Rw)
            .number("RA", "RA (hh:mm:ss)", hms, (0.0, 24.0, 0.0), 0.0)
            .number("DEC", "DEC (dd:mm:ss)", hms, (-90.0, 90.0, 0.0), 0.0),
        v("TARGET_EOD_COORD", "Slew Target", MOTION, Number, Ro)
            .number("RA", "RA (hh:mm:ss)", hms, (0.0, 24.0, 0.0), 0.0)
            .number("DEC", "DEC (dd:mm:ss)", hms, (-90.0, 90.0, 0.0), 0.0),
        v(
            "HORIZONTAL_COORD",
            "Horizontal Coordinates",
            MAIN,
            Number,
            Ro,
        )
        .number("AZ", "AZ D:M:S", hms, (0.0, 360.0, 0.0), 0.0)
        .number("ALT", "Alt D:M:S", hms, (-90.0, 90.0, 0.0), 0.0),
        v("ON_COORD_SET", "On Set", MAIN, Switch, Rw)
            .switch("TRACK", "Track", true)
            .switch("SLEW", "Slew", false)
            .switch("SYNC", "Sync", false),
        v("TELESCOPE_ABORT_MOTION", "Abort Motion", MAIN, Switch, Rw)
            .rule(Rule::AtMostOne)
            .switch("ABORT", "Abort", false),
    ]
}

/// Parking and tracking.
fn park_and_tracking() -> Vec<Vector> {
    use Kind::*;
    use Perm::*;
    vec![
        v("TELESCOPE_PARK", "Parking", MAIN, Switch, Rw)
            .switch("PARK", "Park(ed)", false)
            .switch("UNPARK", "UnPark(ed)", false),
        v("TELESCOPE_PARK_POSITION", "Park Position", SITE, Number, Ro)
            .number(
                "PARK_HA",
                "HA axis (deg)",
                "%.4f",
                (-180.0, 360.0, 0.0),
                0.0,
            )
            .number(
                "PARK_DEC",
                "Dec axis (deg)",
                "%.4f",
                (-180.0, 360.0, 0.0),
                0.0,
            ),
        v("TELESCOPE_PARK_OPTION", "Park Options", SITE, Switch, Rw)
            .rule(Rule::AtMostOne)
            .switch("PARK_CURRENT", "Current", false)
            .switch("PARK_DEFAULT", "Default", false)
            .switch("PARK_WRITE_DATA", "Write Data", false)
            .switch("PARK_PURGE_DATA", "Purge Data", false),
        v("TELESCOPE_TRACK_STATE", "Tracking", MAIN, Switch, Rw)
            .switch("TRACK_ON", "On", false)
            .switch("TRACK_OFF", "Off", true),
        track_switches().iter().fold(
            v("TELESCOPE_TRACK_MODE", "Track Mode", MAIN, Switch, Rw),
            |p, (m, name, label)| p.switch(name, label, *m == TrackMode::Sidereal),
        ),
        v("TELESCOPE_TRACK_RATE", "Track Rates", MAIN, Number, Rw)
            .number(
                "TRACK_RATE_RA",
                "RA (arcsecs/s)",
                "%.6f",
                (-100.0, 115.0, 0.0),
                SIDEREAL,
            )
            .number(
                "TRACK_RATE_DE",
                "DE (arcsecs/s)",
                "%.6f",
                (-300.0, 300.0, 0.0),
                0.0,
            ),
    ]
}

/// Pier side, manual motion, guide pulses and rates.
fn motion() -> Vec<Vector> {
    use Kind::*;
    use Perm::*;
    vec![
        v("TELESCOPE_PIER_SIDE", "Pier Side", MAIN, Switch, Ro)
            .switch("PIER_WEST", "West (pointing east)", false)
            .switch("PIER_EAST", "East (pointing west)", false),
        v("TELESCOPE_SLEW_RATE", "Slew Rate", MOTION, Switch, Rw)
            .switch("SLEW_GUIDE", "Guide", false)
            .switch("SLEW_CENTERING", "Centering", true)
            .switch("SLEW_FIND", "Find", false)
            .switch("SLEW_MAX", "Max", false),
        v("TELESCOPE_MOTION_NS", "Motion N/S", MOTION, Switch, Rw)
            .rule(Rule::AtMostOne)
            .switch("MOTION_NORTH", "North", false)
            .switch("MOTION_SOUTH", "South", false),
        v("TELESCOPE_MOTION_WE", "Motion W/E", MOTION, Switch, Rw)
            .rule(Rule::AtMostOne)
            .switch("MOTION_WEST", "West", false)
            .switch("MOTION_EAST", "East", false),
        v("TELESCOPE_TIMED_GUIDE_NS", "Guide N/S", GUIDE, Number, Rw)
            .number(
                "TIMED_GUIDE_N",
                "North (ms)",
                "%.0f",
                (0.0, 60_000.0, 1.0),
                0.0,
            )
            .number(
                "TIMED_GUIDE_S",
                "South (ms)",
                "%.0f",
                (0.0, 60_000.0, 1.0),
                0.0,
            ),
        v("TELESCOPE_TIMED_GUIDE_WE", "Guide E/W", GUIDE, Number, Rw)
            .number(
                "TIMED_GUIDE_W",
                "West (ms)",
                "%.0f",
                (0.0, 60_000.0, 1.0),
                0.0,
            )
            .number(
                "TIMED_GUIDE_E",
                "East (ms)",
                "%.0f",
                (0.0, 60_000.0, 1.0),
                0.0,
            ),
        v("GUIDE_RATE", "Guiding Rate", MOTION, Number, Rw)
            .number("GUIDE_RATE_WE", "W/E Rate", "%.2f", (0.0, 4.0, 0.1), 0.5)
            .number("GUIDE_RATE_NS", "N/S Rate", "%.2f", (0.0, 4.0, 0.1), 0.5),
    ]
}

/// The site, the time and the optics.
fn site() -> Vec<Vector> {
    use Kind::*;
    use Perm::*;
    let hms = HMS;
    vec![
        v("GEOGRAPHIC_COORD", "Scope Location", SITE, Number, Rw)
            .number("LAT", "Lat (dd:mm:ss)", hms, (-90.0, 90.0, 0.0), 0.0)
            .number("LONG", "Lon (dd:mm:ss)", hms, (0.0, 360.0, 0.0), 0.0)
            .number("ELEV", "Elevation (m)", "%g", (-300.0, 10_000.0, 0.0), 0.0),
        v("TIME_UTC", "UTC", SITE, Text, Rw)
            .text("UTC", "UTC Time", "")
            .text("OFFSET", "UTC Offset", "0.00"),
        v("TIME_LST", "Local sidereal time", SITE, Number, Ro).number(
            "LST",
            "LST (hh:mm:ss)",
            hms,
            (0.0, 24.0, 0.0),
            0.0,
        ),
        v("TELESCOPE_INFO", "Scope Properties", OPTIONS, Number, Rw)
            .number(
                "TELESCOPE_APERTURE",
                "Aperture (mm)",
                "%g",
                (0.0, 5000.0, 0.0),
                0.0,
            )
            .number(
                "TELESCOPE_FOCAL_LENGTH",
                "Focal Length (mm)",
                "%g",
                (0.0, 10_000.0, 0.0),
                0.0,
            )
            .number(
                "GUIDER_APERTURE",
                "Guider Aperture (mm)",
                "%g",
                (0.0, 5000.0, 0.0),
                0.0,
            )
            .number(
                "GUIDER_FOCAL_LENGTH",
                "Guider Focal Length (mm)",
                "%g",
                (0.0, 10_000.0, 0.0),
                0.0,
            ),
    ]
}

/// The Torus group: the mount's own state, axes, pointing model and link.
fn torus() -> Vec<Vector> {
    use Kind::*;
    use Perm::*;
    vec![
        v("TORUS_STATE", "Mount state", TORUS, Text, Ro)
            .text("STATE", "State", "")
            .text("REASON", "Last refusal", ""),
        v("TORUS_AXES", "Axes", TORUS, Number, Ro)
            .number(
                "AXIS_HA",
                "HA axis (deg)",
                "%.4f",
                (-360.0, 360.0, 0.0),
                0.0,
            )
            .number(
                "AXIS_DEC",
                "Dec axis (deg)",
                "%.4f",
                (-360.0, 360.0, 0.0),
                0.0,
            )
            .number(
                "FOLLOWING_ERROR",
                "Following error (arcsec)",
                "%.1f",
                (0.0, 1e6, 0.0),
                0.0,
            ),
        v("TORUS_AXIS_STATE", "Axis states", TORUS, Text, Ro)
            .text("RA_STATE", "RA axis", "")
            .text("RA_FAULTS", "RA faults", "")
            .text("DEC_STATE", "Dec axis", "")
            .text("DEC_FAULTS", "Dec faults", ""),
        pointing_vector(),
        v("TORUS_LINK", "Mount heard", TORUS, Light, Ro).light(
            "HEARD",
            "Through the bridge",
            State::Idle,
        ),
    ]
}

pub(super) fn v(
    name: &'static str,
    label: &'static str,
    group: &'static str,
    kind: Kind,
    perm: Perm,
) -> Vector {
    Vector::new(name, label, group, kind, perm)
}

/// TORUS_POINTING: the model's size, its fit, and each TPOINT term in arcsec.
fn pointing_vector() -> Vector {
    let mut p = v(
        "TORUS_POINTING",
        "Pointing model",
        TORUS,
        Kind::Number,
        Perm::Ro,
    )
    .number("OBSERVATIONS", "Observations", "%.0f", (0.0, 1e6, 0.0), 0.0)
    .number(
        "RMS_BEFORE",
        "RMS before fit (arcsec)",
        "%.1f",
        (0.0, 1e7, 0.0),
        0.0,
    )
    .number(
        "RMS_AFTER",
        "RMS after fit (arcsec)",
        "%.1f",
        (0.0, 1e7, 0.0),
        0.0,
    );
    for t in ModelTerm::ALL.iter().filter(|t| **t != ModelTerm::Rms) {
        p = p.number(t.name(), t.name(), "%.1f", (-1e7, 1e7, 0.0), 0.0);
    }
    p
}
