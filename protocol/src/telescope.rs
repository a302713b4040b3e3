//! The telescope's vocabulary, one for every layer: what a client asks the mount
//! ([`TelescopeCommand`]), where on the sky ([`Equatorial`], [`Horizontal`]), how it tracks
//! ([`TrackMode`] and its rate), and the one mapping between a command and its CAN frame.
//!
//! A gateway turns its client's words (ASCOM, INDI, LX200, a dashboard form) into a
//! [`TelescopeCommand`]; Zenoh carries that value as it is (postcard encodes the enum as its
//! variant number, then its data); the bridge puts it on the bus with
//! [`TelescopeCommand::to_can`] and the mount node reads it back with
//! [`TelescopeCommand::from_can`]. Ranges are checked here once, by [`TelescopeCommand::check`].

use serde::{Deserialize, Serialize};

use crate::can::{GuideDirection, Message, SettingKey, TelescopeAxis, TelescopeCommandKind};
pub use crate::can::{TelescopeRequest, TrackMode};

/// An ICRS place: right ascension, h (0 ≤ ra < 24), and declination, deg (−90..=90).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Equatorial {
    pub ra_h: f64,
    pub dec_deg: f64,
}

impl Equatorial {
    /// The place, or why it is not one.
    pub fn new(ra_h: f64, dec_deg: f64) -> Result<Self, String> {
        let p = Self { ra_h, dec_deg };
        p.check().map(|()| p)
    }

    pub fn check(&self) -> Result<(), String> {
        check_ra_h(self.ra_h)?;
        check_dec_deg(self.dec_deg)
    }
}

/// A right ascension, 0 ≤ ra < 24 h, or why it is not one (every gateway's check).
pub fn check_ra_h(ra_h: f64) -> Result<(), String> {
    if ra_h.is_finite() && (0.0..24.0).contains(&ra_h) {
        Ok(())
    } else {
        Err(format!("right ascension {ra_h} h is outside 0 ≤ ra < 24 h"))
    }
}

/// A declination, −90..=90°, or why it is not one.
pub fn check_dec_deg(dec_deg: f64) -> Result<(), String> {
    if dec_deg.is_finite() && (-90.0..=90.0).contains(&dec_deg) {
        Ok(())
    } else {
        Err(format!("declination {dec_deg}° is outside −90..=90°"))
    }
}

/// An observed place above the horizon: altitude 0..=90°, azimuth 0 ≤ az < 360° (north
/// through east).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Horizontal {
    pub alt_deg: f64,
    pub az_deg: f64,
}

impl Horizontal {
    pub fn new(alt_deg: f64, az_deg: f64) -> Result<Self, String> {
        let p = Self { alt_deg, az_deg };
        p.check().map(|()| p)
    }

    pub fn check(&self) -> Result<(), String> {
        let alt_ok = self.alt_deg.is_finite() && (0.0..=90.0).contains(&self.alt_deg);
        let az_ok = self.az_deg.is_finite() && (0.0..360.0).contains(&self.az_deg);
        if alt_ok && az_ok {
            Ok(())
        } else {
            Err(format!(
                "alt {}°, az {}°: altitude is 0..=90°, azimuth 0 ≤ az < 360°",
                self.alt_deg, self.az_deg
            ))
        }
    }
}

/// The longest guide pulse a mount takes, ms.
pub const MAX_GUIDE_MS: u32 = 60_000;

/// Tracking rates, ″/s (right ascension in ″ of RA per second of time); the same as the
/// astronomy's own (`torus_control::astro::rates`, which the mount node's tests compare).
pub mod rate {
    /// One turn per sidereal day: stars.
    pub const SIDEREAL: f64 = 15.041_067;
    pub const LUNAR: f64 = 14.685;
    /// The paper's Earth rate, 0.004166 °/s.
    pub const SOLAR: f64 = 15.0;
    /// Sidereal corrected for refraction, which keeps a star centred longer at moderate
    /// altitudes.
    pub const KING: f64 = 15.0369;
    /// The largest custom rates a command may ask: |RA| and |Dec|, ″/s.
    pub const MAX_RA: f64 = 100.0;
    pub const MAX_DEC: f64 = 300.0;
}

impl TrackMode {
    /// The RA rate this mode tracks at, ″/s: `None` for [`TrackMode::Custom`], whose rates
    /// the command carries. A new tracking rate is one variant here and its rate.
    pub fn ra_rate_arcsec_s(self) -> Option<f64> {
        match self {
            TrackMode::Off => Some(0.0),
            TrackMode::Sidereal => Some(rate::SIDEREAL),
            TrackMode::Lunar => Some(rate::LUNAR),
            TrackMode::Solar => Some(rate::SOLAR),
            TrackMode::King => Some(rate::KING),
            TrackMode::Custom => None,
        }
    }

    /// The modes a person picks from (every mode but `Off`), in menu order.
    pub fn rates() -> impl Iterator<Item = TrackMode> {
        TrackMode::ALL
            .iter()
            .copied()
            .filter(|m| *m != TrackMode::Off)
    }

    /// For people: "sidereal", "king", …
    pub fn label(self) -> &'static str {
        match self {
            TrackMode::Off => "off",
            TrackMode::Sidereal => "sidereal",
            TrackMode::Lunar => "lunar",
            TrackMode::Solar => "solar",
            TrackMode::Custom => "custom",
            TrackMode::King => "king",
        }
    }

    pub fn from_label(label: &str) -> Option<TrackMode> {
        TrackMode::ALL
            .iter()
            .copied()
            .find(|m| m.label().eq_ignore_ascii_case(label))
    }
}

/// What a client asks the telescope. The variants are numbered as [`TelescopeRequest`]
/// numbers them (postcard's variant number on Zenoh is the request's CAN value).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum TelescopeCommand {
    /// Slew to this place, then track it.
    Goto(Equatorial),
    /// Track at `mode`'s rate; for [`TrackMode::Custom`], at these rates (″/s, RA in ″ of RA).
    Track {
        mode: TrackMode,
        ra_rate_arcsec_s: f64,
        dec_rate_arcsec_s: f64,
    },
    /// Stop every motion.
    Stop,
    Park,
    Unpark,
    /// The tube points at this place now (a plate solve): a pointing observation.
    Sync(Equatorial),
    /// Forget the pointing model and its observations.
    ClearModel,
    /// A guide pulse of `duration_ms` (1..=60000) at the guide rate, while tracking.
    Guide {
        direction: GuideDirection,
        duration_ms: u32,
    },
    /// Move an axis at `rate_deg_s` (|·| ≤ 100; positive = RA or Dec increasing) on top of
    /// tracking; 0 stops it.
    Move {
        axis: TelescopeAxis,
        rate_deg_s: f64,
    },
    /// Slew to an altitude and azimuth and stay there.
    GotoAltAz(Horizontal),
    /// The current pose becomes the park position.
    SetPark,
    /// Slew to the home pose (where the encoders counted from at power-up) and stop.
    Home,
    /// Change a run-time setting (units and ranges as [`SettingKey`] says; |value| ≤ 100000
    /// here, the mount checks the key's own range).
    Set {
        key: SettingKey,
        value: f64,
    },
    /// Which pier side a GOTO to this place would use; nothing moves.
    Destination(Equatorial),
}

impl TelescopeCommand {
    /// Track at a mode's own rate (for [`TrackMode::Custom`], sidereal until rates are
    /// given with [`TelescopeCommand::track`]).
    pub fn track_at(mode: TrackMode) -> Self {
        let ra = mode.ra_rate_arcsec_s().unwrap_or(rate::SIDEREAL);
        Self::track(mode, ra, 0.0)
    }

    /// Track in `mode`; the rates (″/s, RA in ″ of RA) count for [`TrackMode::Custom`].
    pub fn track(mode: TrackMode, ra_rate_arcsec_s: f64, dec_rate_arcsec_s: f64) -> Self {
        TelescopeCommand::Track {
            mode,
            ra_rate_arcsec_s,
            dec_rate_arcsec_s,
        }
    }

    // Shorthands; the values are checked by `check` (a payload's decode calls it).
    pub fn goto(ra_h: f64, dec_deg: f64) -> Self {
        TelescopeCommand::Goto(Equatorial { ra_h, dec_deg })
    }

    pub fn sync(ra_h: f64, dec_deg: f64) -> Self {
        TelescopeCommand::Sync(Equatorial { ra_h, dec_deg })
    }

    pub fn destination(ra_h: f64, dec_deg: f64) -> Self {
        TelescopeCommand::Destination(Equatorial { ra_h, dec_deg })
    }

    pub fn goto_altaz(alt_deg: f64, az_deg: f64) -> Self {
        TelescopeCommand::GotoAltAz(Horizontal { alt_deg, az_deg })
    }

    pub fn guide(direction: GuideDirection, duration_ms: u32) -> Self {
        TelescopeCommand::Guide {
            direction,
            duration_ms,
        }
    }

    pub fn move_axis(axis: TelescopeAxis, rate_deg_s: f64) -> Self {
        TelescopeCommand::Move { axis, rate_deg_s }
    }

    pub fn set(key: SettingKey, value: f64) -> Self {
        TelescopeCommand::Set { key, value }
    }

    /// Which request this is, as a `TelescopeReply` names it.
    pub fn request(&self) -> TelescopeRequest {
        match self {
            TelescopeCommand::Goto(_) => TelescopeRequest::Goto,
            TelescopeCommand::Track { .. } => TelescopeRequest::Track,
            TelescopeCommand::Stop => TelescopeRequest::Stop,
            TelescopeCommand::Park => TelescopeRequest::Park,
            TelescopeCommand::Unpark => TelescopeRequest::Unpark,
            TelescopeCommand::Sync(_) => TelescopeRequest::Sync,
            TelescopeCommand::ClearModel => TelescopeRequest::ClearModel,
            TelescopeCommand::Guide { .. } => TelescopeRequest::Guide,
            TelescopeCommand::Move { .. } => TelescopeRequest::Move,
            TelescopeCommand::GotoAltAz(_) => TelescopeRequest::GotoAltAz,
            TelescopeCommand::SetPark => TelescopeRequest::SetPark,
            TelescopeCommand::Home => TelescopeRequest::Home,
            TelescopeCommand::Set { .. } => TelescopeRequest::Set,
            TelescopeCommand::Destination(_) => TelescopeRequest::Destination,
        }
    }

    /// Every range of the command, checked once for every layer.
    pub fn check(&self) -> Result<(), String> {
        match *self {
            TelescopeCommand::Goto(p) | TelescopeCommand::Sync(p) => p.check(),
            TelescopeCommand::Destination(p) => p.check(),
            TelescopeCommand::GotoAltAz(h) => h.check(),
            TelescopeCommand::Track {
                ra_rate_arcsec_s: ra,
                dec_rate_arcsec_s: dec,
                ..
            } => {
                let ok = ra.is_finite() && dec.is_finite();
                if ok && ra.abs() <= rate::MAX_RA && dec.abs() <= rate::MAX_DEC {
                    Ok(())
                } else {
                    Err(format!(
                        "rates {ra}″/s, {dec}″/s exceed |RA| ≤ {}, |Dec| ≤ {}",
                        rate::MAX_RA,
                        rate::MAX_DEC
                    ))
                }
            }
            TelescopeCommand::Guide { duration_ms, .. } => {
                if (1..=MAX_GUIDE_MS).contains(&duration_ms) {
                    Ok(())
                } else {
                    Err(format!(
                        "guide duration {duration_ms} ms is outside 1..={MAX_GUIDE_MS}"
                    ))
                }
            }
            TelescopeCommand::Move { rate_deg_s, .. } => {
                if rate_deg_s.is_finite() && rate_deg_s.abs() <= 100.0 {
                    Ok(())
                } else {
                    Err(format!("move rate {rate_deg_s} deg/s exceeds 100 deg/s"))
                }
            }
            TelescopeCommand::Set { value, .. } => {
                if value.is_finite() && value.abs() <= 100_000.0 {
                    Ok(())
                } else {
                    Err(format!("setting value {value} exceeds |x| ≤ 100000"))
                }
            }
            TelescopeCommand::Stop
            | TelescopeCommand::Park
            | TelescopeCommand::Unpark
            | TelescopeCommand::ClearModel
            | TelescopeCommand::SetPark
            | TelescopeCommand::Home => Ok(()),
        }
    }

    /// The CAN frame that carries the command to the mount node. A checked command fits its
    /// frame (f32 fields, a u16 guide duration).
    pub fn to_can(&self) -> Message {
        let kind = |command| Message::TelescopeCommand { command };
        let (f, g) = (
            |x: f64| x as f32,
            |p: Equatorial| (p.ra_h as f32, p.dec_deg as f32),
        );
        match *self {
            TelescopeCommand::Goto(p) => {
                let (ra_h, dec_deg) = g(p);
                Message::TelescopeGoto { ra_h, dec_deg }
            }
            TelescopeCommand::Sync(p) => {
                let (ra_h, dec_deg) = g(p);
                Message::TelescopeSync { ra_h, dec_deg }
            }
            TelescopeCommand::Destination(p) => {
                let (ra_h, dec_deg) = g(p);
                Message::TelescopeDestination { ra_h, dec_deg }
            }
            TelescopeCommand::Track {
                mode,
                ra_rate_arcsec_s,
                dec_rate_arcsec_s,
            } => Message::TelescopeTrack {
                mode,
                ra_rate_arcsec_s: f(ra_rate_arcsec_s),
                dec_rate_arcsec_s: f(dec_rate_arcsec_s),
            },
            TelescopeCommand::Guide {
                direction,
                duration_ms,
            } => Message::TelescopeGuide {
                direction,
                duration_ms: u16::try_from(duration_ms).unwrap_or(u16::MAX),
            },
            TelescopeCommand::Move { axis, rate_deg_s } => Message::TelescopeMove {
                axis,
                rate_deg_s: f(rate_deg_s),
            },
            TelescopeCommand::GotoAltAz(h) => Message::TelescopeGotoAltAz {
                alt_deg: f(h.alt_deg),
                az_deg: f(h.az_deg),
            },
            TelescopeCommand::Set { key, value } => Message::TelescopeSet {
                key,
                value: f(value),
            },
            TelescopeCommand::Stop => kind(TelescopeCommandKind::Stop),
            TelescopeCommand::Park => kind(TelescopeCommandKind::Park),
            TelescopeCommand::Unpark => kind(TelescopeCommandKind::Unpark),
            TelescopeCommand::ClearModel => kind(TelescopeCommandKind::ClearModel),
            TelescopeCommand::SetPark => kind(TelescopeCommandKind::SetPark),
            TelescopeCommand::Home => kind(TelescopeCommandKind::Home),
        }
    }

    /// The command a CAN frame carries; `None` for frames that are not telescope commands.
    pub fn from_can(msg: &Message) -> Option<TelescopeCommand> {
        let f = f64::from;
        let place = |ra_h: f32, dec_deg: f32| Equatorial {
            ra_h: f(ra_h),
            dec_deg: f(dec_deg),
        };
        Some(match *msg {
            Message::TelescopeGoto { ra_h, dec_deg } => {
                TelescopeCommand::Goto(place(ra_h, dec_deg))
            }
            Message::TelescopeSync { ra_h, dec_deg } => {
                TelescopeCommand::Sync(place(ra_h, dec_deg))
            }
            Message::TelescopeDestination { ra_h, dec_deg } => {
                TelescopeCommand::Destination(place(ra_h, dec_deg))
            }
            Message::TelescopeTrack {
                mode,
                ra_rate_arcsec_s,
                dec_rate_arcsec_s,
            } => TelescopeCommand::track(mode, f(ra_rate_arcsec_s), f(dec_rate_arcsec_s)),
            Message::TelescopeGuide {
                direction,
                duration_ms,
            } => TelescopeCommand::guide(direction, u32::from(duration_ms)),
            Message::TelescopeMove { axis, rate_deg_s } => {
                TelescopeCommand::move_axis(axis, f(rate_deg_s))
            }
            Message::TelescopeGotoAltAz { alt_deg, az_deg } => {
                TelescopeCommand::goto_altaz(f(alt_deg), f(az_deg))
            }
            Message::TelescopeSet { key, value } => TelescopeCommand::set(key, f(value)),
            Message::TelescopeCommand { command } => match command {
                TelescopeCommandKind::Stop => TelescopeCommand::Stop,
                TelescopeCommandKind::Park => TelescopeCommand::Park,
                TelescopeCommandKind::Unpark => TelescopeCommand::Unpark,
                TelescopeCommandKind::ClearModel => TelescopeCommand::ClearModel,
                TelescopeCommandKind::SetPark => TelescopeCommand::SetPark,
                TelescopeCommandKind::Home => TelescopeCommand::Home,
            },
            _ => return None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn every_command() -> Vec<TelescopeCommand> {
        let p = Equatorial::new(5.9195, 7.407).expect("Betelgeuse");
        vec![
            TelescopeCommand::Goto(p),
            TelescopeCommand::Track {
                mode: TrackMode::Custom,
                ra_rate_arcsec_s: 14.5,
                dec_rate_arcsec_s: -3.25,
            },
            TelescopeCommand::Stop,
            TelescopeCommand::Park,
            TelescopeCommand::Unpark,
            TelescopeCommand::Sync(p),
            TelescopeCommand::ClearModel,
            TelescopeCommand::Guide {
                direction: GuideDirection::West,
                duration_ms: 1500,
            },
            TelescopeCommand::Move {
                axis: TelescopeAxis::Declination,
                rate_deg_s: -0.5,
            },
            TelescopeCommand::GotoAltAz(Horizontal::new(45.0, 270.0).expect("place")),
            TelescopeCommand::SetPark,
            TelescopeCommand::Home,
            TelescopeCommand::Set {
                key: SettingKey::Latitude,
                value: 4.5,
            },
            TelescopeCommand::Destination(p),
        ]
    }

    #[test]
    fn every_command_survives_its_can_frame() {
        let all = every_command();
        assert_eq!(
            all.len(),
            TelescopeRequest::ALL.len(),
            "one of each request"
        );
        for c in all {
            assert_eq!(c.check(), Ok(()), "{c:?}");
            let frame = c.to_can().encode().expect("encodes");
            assert!(frame.is_telescope(), "{c:?}");
            let back = Message::decode(&frame).expect("decodes");
            let got = TelescopeCommand::from_can(&back).expect("a command");
            // f32 on the bus: equal to the f32 of every field.
            assert_eq!(got.to_can(), c.to_can(), "{c:?}");
            assert_eq!(got.request(), c.request());
        }
        assert_eq!(
            TelescopeCommand::from_can(&Message::Sync { cycle: 1 }),
            None
        );
    }

    #[test]
    fn variants_are_numbered_as_the_requests_are() {
        // postcard writes the variant number first: it is the request's CAN value.
        for c in every_command() {
            let bytes = postcard::to_stdvec(&c).expect("encode");
            assert_eq!(bytes[0], c.request() as u8, "{c:?}");
            let back: TelescopeCommand = postcard::from_bytes(&bytes).expect("decode");
            assert_eq!(back, c);
        }
    }

    #[test]
    fn out_of_range_commands_say_what_is_wrong() {
        let bad = [
            (
                TelescopeCommand::Goto(Equatorial {
                    ra_h: 24.0,
                    dec_deg: 0.0,
                }),
                "right ascension",
            ),
            (
                TelescopeCommand::Sync(Equatorial {
                    ra_h: 1.0,
                    dec_deg: -91.0,
                }),
                "declination",
            ),
            (
                TelescopeCommand::Destination(Equatorial {
                    ra_h: f64::NAN,
                    dec_deg: 0.0,
                }),
                "right ascension",
            ),
            (
                TelescopeCommand::Track {
                    mode: TrackMode::Custom,
                    ra_rate_arcsec_s: 150.0,
                    dec_rate_arcsec_s: 0.0,
                },
                "exceed",
            ),
            (
                TelescopeCommand::Guide {
                    direction: GuideDirection::North,
                    duration_ms: 0,
                },
                "1..=60000",
            ),
            (
                TelescopeCommand::Guide {
                    direction: GuideDirection::North,
                    duration_ms: 60_001,
                },
                "1..=60000",
            ),
            (
                TelescopeCommand::Move {
                    axis: TelescopeAxis::Ascension,
                    rate_deg_s: f64::INFINITY,
                },
                "100 deg/s",
            ),
            (
                TelescopeCommand::GotoAltAz(Horizontal {
                    alt_deg: 91.0,
                    az_deg: 0.0,
                }),
                "altitude",
            ),
            (
                TelescopeCommand::GotoAltAz(Horizontal {
                    alt_deg: 45.0,
                    az_deg: 360.0,
                }),
                "azimuth",
            ),
            (
                TelescopeCommand::Set {
                    key: SettingKey::Latitude,
                    value: 1e6,
                },
                "100000",
            ),
        ];
        for (c, words) in bad {
            let e = c.check().expect_err("refused");
            assert!(e.contains(words), "{c:?}: {e}");
        }
    }

    #[test]
    fn every_mode_but_custom_has_its_rate() {
        for m in TrackMode::ALL {
            assert_eq!(
                m.ra_rate_arcsec_s().is_none(),
                *m == TrackMode::Custom,
                "{m:?}"
            );
            assert_eq!(TrackMode::from_label(m.label()), Some(*m));
        }
        assert!(!TrackMode::rates().any(|m| m == TrackMode::Off));
        assert_eq!(
            TelescopeCommand::track_at(TrackMode::King),
            TelescopeCommand::Track {
                mode: TrackMode::King,
                ra_rate_arcsec_s: rate::KING,
                dec_rate_arcsec_s: 0.0
            }
        );
    }
}
