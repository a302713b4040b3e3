//! One LX200 client's conversation: its precision, its target, its move rate; each command
//! answered from the mount's last status or carried to the telescope service.

use std::sync::Mutex;

use torus_control::astro::Utc;
use torus_protocol::can::{
    GuideDirection, PierSideCode, RefusalCode, SettingKey, TelescopeAxis, TelescopeState, TrackMode,
};
use torus_protocol::remote::TelescopeCommandMsg;
use torus_protocol::telescope::TelescopeCommand;

use super::command::{Command, Direction, SlewRate, format_angle, format_clock, format_ra};
use crate::mount_client::{Epoch, MountClient, Refusal, is_slewing};
use crate::service::TelescopeService;

/// How long a site question waits for the mount's first settings report (every second).
const SETTINGS_WAIT: std::time::Duration = std::time::Duration::from_secs(3);

/// Sidereal rate, ″/s.
const SIDEREAL_ARCSEC_S: f64 = torus_protocol::telescope::rate::SIDEREAL;

/// What the server knows beyond one session.
#[derive(Debug, Clone, Copy)]
pub struct Lx200Options {
    /// The epoch clients speak (LX200 hand controllers: JNow).
    pub epoch: Epoch,
    /// Manual motion rates the mount accepts, deg/s.
    pub move_min_deg_s: f64,
    pub move_max_deg_s: f64,
}

/// The clock conventions clients set (shared by every session): LX200's UTC offset, hours to
/// add to local time for UTC, and the local time a `:SL#` gave until its `:SC#` date.
#[derive(Debug, Default)]
pub struct SharedClock {
    inner: Mutex<ClockState>,
}

#[derive(Debug, Default, Clone, Copy)]
struct ClockState {
    /// `None`: from the site's longitude (Bogotá: +5).
    utc_offset_h: Option<f64>,
    local_time_s: Option<u32>,
}

impl SharedClock {
    fn get(&self) -> ClockState {
        *self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn update(&self, f: impl FnOnce(&mut ClockState)) {
        f(&mut self.inner.lock().unwrap_or_else(|p| p.into_inner()));
    }
}

/// One connection's state.
#[derive(Debug)]
pub struct Lx200Session {
    high_precision: bool,
    /// The client's target, in its epoch.
    target_ra_h: Option<f64>,
    target_dec_deg: Option<f64>,
    rate: SlewRate,
}

impl Default for Lx200Session {
    fn default() -> Self {
        Self {
            high_precision: true,
            target_ra_h: None,
            target_dec_deg: None,
            rate: SlewRate::Centering,
        }
    }
}

/// LX200's `:MS#` error digits (Meade 1–2, OnStepX 3–9) and their words.
fn slew_error(r: &Refusal) -> (char, &'static str) {
    match r {
        Refusal::Mount { code, .. } => match code {
            RefusalCode::BelowHorizon => ('1', "Object below the horizon"),
            RefusalCode::Parked => ('4', "Parked: unpark first"),
            RefusalCode::Busy => ('5', "Slew in progress"),
            RefusalCode::Collision | RefusalCode::AxisRange => ('6', "Outside the mount's limits"),
            RefusalCode::NotReady => ('7', "Axis fault or drive disabled"),
            _ => ('9', "Refused by the mount"),
        },
        Refusal::NotHeard | Refusal::Stale | Refusal::Link(_) => ('7', "Mount not heard"),
        Refusal::ReadOnly => ('9', "Read-only server"),
        _ => ('9', "Refused"),
    }
}

/// Text for a reply that ends in `#`: no `#` inside, at most 32 bytes.
fn words(s: &str) -> String {
    s.chars()
        .filter(|c| *c != '#' && c.is_ascii())
        .take(32)
        .collect()
}

fn reply(s: impl Into<String>) -> Option<Vec<u8>> {
    Some(s.into().into_bytes())
}

impl Lx200Session {
    /// The answer to one command (`None`: the command has no reply).
    pub async fn answer<S: TelescopeService>(
        &mut self,
        cmd: Command,
        mount: &MountClient<S>,
        opts: &Lx200Options,
        clock: &SharedClock,
    ) -> Option<Vec<u8>> {
        let cmd = match self.pointing(cmd, mount, opts).await {
            Ok(answer) => return answer,
            Err(cmd) => cmd,
        };
        let cmd = match self.motion(cmd, mount, opts).await {
            Ok(answer) => return answer,
            Err(cmd) => cmd,
        };
        let cmd = match self.site_and_time(cmd, mount, clock).await {
            Ok(answer) => return answer,
            Err(cmd) => cmd,
        };
        let cmd = match self.tracking_and_park(cmd, mount).await {
            Ok(answer) => return answer,
            Err(cmd) => cmd,
        };
        self.identity(cmd)
    }

    /// Where it points and where it is to go: positions, targets, GOTO, sync, the pier side.
    /// `Err`: not of this family, the command given back.
    async fn pointing<S: TelescopeService>(
        &mut self,
        cmd: Command,
        mount: &MountClient<S>,
        opts: &Lx200Options,
    ) -> Result<Option<Vec<u8>>, Command> {
        let hp = self.high_precision;
        Ok(match cmd {
            Command::GetRa | Command::GetDec => {
                mount.heard_within(SETTINGS_WAIT).await;
                let place = mount.position(opts.epoch).ok().flatten();
                let (ra, dec) = place.unwrap_or((0.0, 0.0));
                if cmd == Command::GetRa {
                    reply(format!("{}#", format_ra(ra, hp)))
                } else {
                    reply(format!("{}#", format_angle(dec, hp, 2, true)))
                }
            }
            Command::GetAlt | Command::GetAz => {
                let (alt, az) = mount
                    .status()
                    .map(|s| (s.alt_deg, s.az_deg))
                    .unwrap_or((0.0, 0.0));
                if cmd == Command::GetAlt {
                    reply(format!("{}#", format_angle(alt, hp, 2, true)))
                } else {
                    reply(format!(
                        "{}#",
                        format_angle(az.rem_euclid(360.0), hp, 3, false)
                    ))
                }
            }
            Command::GetTargetRa => reply(format!(
                "{}#",
                format_ra(self.target_ra_h.unwrap_or(0.0), hp)
            )),
            Command::GetTargetDec => reply(format!(
                "{}#",
                format_angle(self.target_dec_deg.unwrap_or(0.0), hp, 2, true)
            )),
            Command::GetSidereal => {
                let lst = mount.status().map(|s| s.lst_h).unwrap_or(0.0);
                reply(format!("{}#", format_ra(lst, true)))
            }
            Command::TogglePrecision => {
                self.high_precision = !hp;
                None
            }
            Command::PrecisionWords => {
                self.high_precision = !hp;
                reply(if self.high_precision {
                    "HIGH PRECISION"
                } else {
                    "LOW PRECISION"
                })
            }
            Command::SetTargetRa(h) => {
                self.target_ra_h = Some(h);
                reply("1")
            }
            Command::SetTargetDec(d) => {
                self.target_dec_deg = Some(d);
                reply("1")
            }
            Command::Slew => match self.with_target(mount, opts, TelescopeCommand::goto).await {
                Ok(()) => reply("0"),
                Err(r) => {
                    let (digit, text) = slew_error(&r);
                    tracing::info!("LX200 slew refused: {r}");
                    reply(format!("{digit}{text}#"))
                }
            },
            Command::Sync => match self.with_target(mount, opts, TelescopeCommand::sync).await {
                Ok(()) => reply("Coordinates     matched.        #"),
                Err(r) => {
                    tracing::info!("LX200 sync refused: {r}");
                    reply(format!("E {}#", words(&r.to_string())))
                }
            },
            Command::Distance => {
                let moving = mount.status().map(|s| is_slewing(&s)).unwrap_or(false);
                reply(if moving { "\u{7f}#" } else { "#" })
            }
            Command::PierSide => {
                let side = mount.status().ok().map(|s| s.pier_side);
                reply(match side {
                    Some(PierSideCode::East) => "E#",
                    Some(PierSideCode::West) => "W#",
                    _ => "N#",
                })
            }
            other => return Err(other),
        })
    }

    /// Manual motion and guiding: stops, moves, their rate, pulses.
    /// `Err`: not of this family, the command given back.
    async fn motion<S: TelescopeService>(
        &mut self,
        cmd: Command,
        mount: &MountClient<S>,
        opts: &Lx200Options,
    ) -> Result<Option<Vec<u8>>, Command> {
        Ok(match cmd {
            Command::StopAll => {
                let _ = mount
                    .ask(TelescopeCommandMsg::new(TelescopeCommand::Stop))
                    .await
                    .map_err(|r| tracing::info!("LX200 stop: {r}"));
                None
            }
            Command::Stop(d) => {
                let _ = mount
                    .ask(TelescopeCommandMsg::new(TelescopeCommand::move_axis(
                        axis_of(d),
                        0.0,
                    )))
                    .await
                    .map_err(|r| tracing::info!("LX200 stop {d:?}: {r}"));
                None
            }
            Command::Move(d) => {
                let rate = self.move_rate(mount, opts);
                let sign = if matches!(d, Direction::North | Direction::East) {
                    1.0
                } else {
                    -1.0
                };
                let _ = mount
                    .ask(TelescopeCommandMsg::new(TelescopeCommand::move_axis(
                        axis_of(d),
                        sign * rate,
                    )))
                    .await
                    .map_err(|r| tracing::info!("LX200 move {d:?}: {r}"));
                None
            }
            Command::Rate(r) => {
                self.rate = r;
                None
            }
            Command::Guide(d, ms) => {
                let dir = match d {
                    Direction::North => GuideDirection::North,
                    Direction::South => GuideDirection::South,
                    Direction::East => GuideDirection::East,
                    Direction::West => GuideDirection::West,
                };
                let _ = mount
                    .ask(TelescopeCommandMsg::new(TelescopeCommand::guide(dir, ms)))
                    .await
                    .map_err(|r| tracing::info!("LX200 guide {d:?}: {r}"));
                None
            }
            other => return Err(other),
        })
    }

    /// The site and the clock.
    /// `Err`: not of this family, the command given back.
    async fn site_and_time<S: TelescopeService>(
        &mut self,
        cmd: Command,
        mount: &MountClient<S>,
        clock: &SharedClock,
    ) -> Result<Option<Vec<u8>>, Command> {
        Ok(match cmd {
            Command::GetLatitude => {
                let lat = mount
                    .settings_within(SETTINGS_WAIT)
                    .await
                    .map(|s| s.latitude_deg)
                    .unwrap_or(0.0);
                reply(format!("{}#", format_angle(lat, false, 2, true)))
            }
            Command::GetLongitude => {
                let east = mount
                    .settings_within(SETTINGS_WAIT)
                    .await
                    .map(|s| s.longitude_deg)
                    .unwrap_or(0.0);
                reply(format!("{}#", format_angle(-east, false, 3, true)))
            }
            Command::GetUtcOffset => {
                let _ = mount.settings_within(SETTINGS_WAIT).await;
                let h = self.utc_offset(mount, clock);
                reply(if h.fract() == 0.0 {
                    format!("{:+03}#", h as i32)
                } else {
                    format!("{h:+05.1}#")
                })
            }
            Command::GetLocalTime | Command::GetLocalTime12 | Command::GetDate => {
                let Ok(unix) = mount.utc_now() else {
                    return Ok(reply(if cmd == Command::GetDate {
                        "01/01/00#"
                    } else {
                        "00:00:00#"
                    }));
                };
                let local = unix - self.utc_offset(mount, clock) * 3600.0;
                let day_s = local.rem_euclid(86_400.0) as u32;
                match cmd {
                    Command::GetLocalTime => reply(format!("{}#", format_clock(day_s))),
                    Command::GetLocalTime12 => {
                        let h = (day_s / 3600) % 12;
                        let h = if h == 0 { 12 } else { h };
                        reply(format!("{h:02}{}#", &format_clock(day_s)[2..]))
                    }
                    _ => {
                        let iso = crate::civil_time::iso8601(local);
                        // YYYY-MM-DD… → MM/DD/YY
                        reply(format!("{}/{}/{}#", &iso[5..7], &iso[8..10], &iso[2..4]))
                    }
                }
            }
            Command::GetClockFormat => reply("24#"),
            Command::GetSiteName => reply("Torus#"),
            Command::SetLatitude(lat) => ok01(mount.set(SettingKey::Latitude, lat).await),
            Command::SetLongitude(lon) => ok01(mount.set(SettingKey::Longitude, lon).await),
            Command::SetUtcOffset(h) => {
                clock.update(|c| c.utc_offset_h = Some(h));
                reply("1")
            }
            Command::SetLocalTime(s) => {
                clock.update(|c| c.local_time_s = Some(s));
                reply("1")
            }
            Command::SetDate(m, d, y) => {
                match self.set_date(mount, clock, (m, d, y)).await {
                    // Meade's answer: `1`, then two lines of text.
                    Ok(()) => reply("1Updating Planetary Data#                              #"),
                    Err(r) => {
                        tracing::info!("LX200 date: {r}");
                        reply("0")
                    }
                }
            }
            other => return Err(other),
        })
    }

    /// Tracking and park.
    /// `Err`: not of this family, the command given back.
    async fn tracking_and_park<S: TelescopeService>(
        &mut self,
        cmd: Command,
        mount: &MountClient<S>,
    ) -> Result<Option<Vec<u8>>, Command> {
        Ok(match cmd {
            Command::GetTrackingRate => {
                let mode = mount.status().ok().filter(|s| s.tracking).map(|s| s.track);
                // Meade's units: 60.0 = solar, sidereal 60.2.
                reply(match mode {
                    Some(TrackMode::Lunar) => "57.9#",
                    Some(TrackMode::Solar) => "60.0#",
                    Some(_) => "60.2#",
                    None => "00.0#",
                })
            }
            Command::SetMaxRate => reply("1"),
            Command::Park => {
                let _ = self
                    .command(mount, TelescopeCommand::Park)
                    .await
                    .map_err(|r| tracing::info!("LX200 park: {r}"));
                None
            }
            Command::Unpark => ok01(self.command(mount, TelescopeCommand::Unpark).await),
            Command::TrackSidereal | Command::TrackLunar | Command::TrackSolar => {
                let mode = match cmd {
                    Command::TrackLunar => TrackMode::Lunar,
                    Command::TrackSolar => TrackMode::Solar,
                    _ => TrackMode::Sidereal,
                };
                let _ = self
                    .track(mount, mode)
                    .await
                    .map_err(|r| tracing::info!("LX200 tracking rate: {r}"));
                None
            }
            Command::TrackOn => ok01(self.track(mount, TrackMode::Sidereal).await),
            Command::TrackOff => ok01(self.track(mount, TrackMode::Off).await),
            other => return Err(other),
        })
    }

    /// Who answers, and what is not in the subset.
    fn identity(&self, cmd: Command) -> Option<Vec<u8>> {
        match cmd {
            // Polar ('P': an equatorial mount), which every LX200 client knows; Autostar II's
            // 'G' for German is not in INDI's lx200generic.
            Command::Ack => reply("P"),
            Command::Product => reply("Torus Mount#"),
            Command::FirmwareVersion => reply(format!("{}#", env!("CARGO_PKG_VERSION"))),
            Command::FirmwareDate => reply("Dec 17 2026#"),
            Command::FirmwareTime => reply("00:00:00#"),
            Command::BadValue(text) => {
                tracing::debug!("LX200 bad value: {text:?}");
                reply("0")
            }
            Command::Unknown(text) => {
                tracing::debug!("LX200 command not in the subset: {text:?}");
                None
            }

            other => {
                tracing::debug!("LX200 command answered by no family: {other:?}");
                None
            }
        }
    }

    fn target(&self) -> Result<(f64, f64), Refusal> {
        match (self.target_ra_h, self.target_dec_deg) {
            (Some(ra), Some(dec)) => Ok((ra, dec)),
            _ => Err(Refusal::Invalid(
                "no target: send :Sr and :Sd first".to_string(),
            )),
        }
    }

    /// Send the target (in the client's epoch) to the mount as ICRS, through `make` (a goto
    /// or a sync).
    async fn with_target<S: TelescopeService>(
        &self,
        mount: &MountClient<S>,
        opts: &Lx200Options,
        make: fn(f64, f64) -> TelescopeCommand,
    ) -> Result<(), Refusal> {
        let (ra, dec) = self.target()?;
        let (ra, dec) = mount.to_icrs(opts.epoch, ra, dec)?;
        mount.ask(make(ra, dec).into()).await.map(|_| ())
    }

    /// A command that carries no values (park, unpark).
    async fn command<S: TelescopeService>(
        &self,
        mount: &MountClient<S>,
        command: TelescopeCommand,
    ) -> Result<(), Refusal> {
        mount
            .ask(TelescopeCommandMsg::new(command))
            .await
            .map(|_| ())
    }

    /// Tracking on at `mode` (or off); a parked mount unparks first only by `:hR#`.
    async fn track<S: TelescopeService>(
        &self,
        mount: &MountClient<S>,
        mode: TrackMode,
    ) -> Result<(), Refusal> {
        let s = mount.status()?;
        if s.state == TelescopeState::Parked {
            return Err(Refusal::Mount {
                code: RefusalCode::Parked,
                reason: "parked: unpark first".into(),
            });
        }
        mount
            .ask(TelescopeCommandMsg::new(TelescopeCommand::track(
                mode, 0.0, 0.0,
            )))
            .await
            .map(|_| ())
    }

    /// deg/s for `:M<d>#` at the chosen rate, within what the mount accepts.
    fn move_rate<S: TelescopeService>(&self, mount: &MountClient<S>, opts: &Lx200Options) -> f64 {
        let guide = mount
            .settings()
            .map(|s| s.guide_rate_ra_arcsec_s)
            .unwrap_or(SIDEREAL_ARCSEC_S / 2.0)
            / 3600.0;
        let rate = match self.rate {
            SlewRate::Guide => guide,
            SlewRate::Centering => 16.0 * SIDEREAL_ARCSEC_S / 3600.0,
            SlewRate::Find => opts.move_max_deg_s / 4.0,
            SlewRate::Max => opts.move_max_deg_s,
        };
        rate.clamp(
            opts.move_min_deg_s,
            opts.move_max_deg_s.max(opts.move_min_deg_s),
        )
    }

    fn utc_offset<S: TelescopeService>(&self, mount: &MountClient<S>, clock: &SharedClock) -> f64 {
        clock.get().utc_offset_h.unwrap_or_else(|| {
            // The site's zone from its longitude, as a hand controller guesses it.
            let east = mount.settings().map(|s| s.longitude_deg).unwrap_or(0.0);
            -(east / 15.0).round()
        })
    }

    async fn set_date<S: TelescopeService>(
        &self,
        mount: &MountClient<S>,
        clock: &SharedClock,
        (m, d, y): (u32, u32, i32),
    ) -> Result<(), Refusal> {
        let local_s = clock
            .get()
            .local_time_s
            .ok_or_else(|| Refusal::Invalid("no local time: send :SL before :SC".to_string()))?;
        let (h, min, s) = (local_s / 3600, local_s % 3600 / 60, local_s % 60);
        let local = Utc::from_calendar(y, m as i32, d as i32, h as i32, min as i32, f64::from(s))
            .map_err(|e| Refusal::Invalid(e.to_string()))?;
        let unix = local.unix_seconds() + self.utc_offset(mount, clock) * 3600.0;
        mount.set_utc(unix).await
    }
}

fn axis_of(d: Direction) -> TelescopeAxis {
    match d {
        Direction::North | Direction::South => TelescopeAxis::Declination,
        Direction::East | Direction::West => TelescopeAxis::Ascension,
    }
}

fn ok01(r: Result<(), Refusal>) -> Option<Vec<u8>> {
    match r {
        Ok(()) => reply("1"),
        Err(e) => {
            tracing::info!("LX200: {e}");
            reply("0")
        }
    }
}
