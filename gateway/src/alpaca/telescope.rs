//! ASCOM ITelescopeV4 on the telescope service: every member answers, from the mount's
//! status as last heard (state properties, no network round trip) or with one telescope
//! command (actions). The mount decides; this maps ASCOM's names, units and rules onto it.
//!
//! * Coordinates are **J2000** (`EquatorialSystem` = 2, equJ2000): the mount's own frame is
//!   ICRS (within 0.02″ of J2000's FK5), so what a client sends is what the mount slews to and
//!   what it reports is where the mount says it points (its axes through the pointing model).
//! * ASCOM's rules are enforced here, before the mount is asked: parked → `Parked` (0x408);
//!   RA/Dec slews and syncs need tracking on, alt/az slews need it off (`InvalidOperation`);
//!   rate offsets only at the sidereal rate; values out of range → `InvalidValue`.
//! * Connection is per client (`ClientID`): NINA and PHD2 connect and disconnect on their own.

use std::collections::BTreeSet;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use torus_protocol::can::{GuideDirection, SettingKey, TelescopeAxis, TelescopeState, TrackMode};
use torus_protocol::remote::{TelescopeCommandMsg, TelescopeReplyMsg, TelescopeStatusMsg};
use torus_protocol::telescope::{
    Equatorial, Horizontal, TelescopeCommand, check_dec_deg, check_ra_h,
};

pub use super::ascom::{Answer, error};
use super::ascom::{MEMBERS, ascom_error, ascom_pier_side, drive_rate_code, drive_rate_of, err};
use super::request::{BadRequest, Method, Params, Request};
use crate::civil_time::iso8601;
use crate::mount_client::{MountClient, is_slewing};
use crate::service::{FRESH, TelescopeService};

mod members;

/// Seconds of time in a sidereal second: ASCOM's RightAscensionRate is in seconds of RA per
/// sidereal second, the mount's offset in ″ per SI second.
const SI_PER_SIDEREAL_S: f64 = 0.997_269_566_3;
/// How long a synchronous slew may take before the call gives up (the slew goes on).
const SLEW_WAIT: Duration = Duration::from_secs(600);

/// What is fixed about this device.
#[derive(Debug, Clone)]
pub struct DeviceInfo {
    /// Refuse every command (reads and connecting still work).
    pub read_only: bool,
    /// MoveAxis rates, deg/s: slowest and fastest either way.
    pub move_rates: (f64, f64),
}

/// Gateway-side state: the ASCOM properties a client sets that the mount does not keep.
#[derive(Debug, Default)]
struct Shared {
    connected: BTreeSet<u32>,
    target_ra_h: Option<f64>,
    target_dec_deg: Option<f64>,
    /// The DriveRate chosen while tracking was off (the mount's mode reads Off then).
    drive_rate: Option<TrackMode>,
    settle_s: f64,
    /// When the mount was last seen slewing (for SlewSettleTime).
    last_slewing: Option<Instant>,
}

/// ITelescopeV4 over a [`TelescopeService`].
pub struct AlpacaTelescope<S> {
    mount: MountClient<S>,
    info: DeviceInfo,
    shared: Mutex<Shared>,
}

/// A member asked with the wrong method or wrong parameters is an HTTP 400.
pub enum Outcome {
    Answer(Answer),
    Bad(BadRequest),
}

impl From<Answer> for Outcome {
    fn from(a: Answer) -> Self {
        Outcome::Answer(a)
    }
}

impl From<BadRequest> for Outcome {
    fn from(b: BadRequest) -> Self {
        Outcome::Bad(b)
    }
}

fn wrong_method(member: &str, method: Method) -> BadRequest {
    BadRequest {
        status: 400,
        reason: format!(
            "{member} is not {} (properties are read with GET and written with PUT; methods are PUT)",
            match method {
                Method::Get => "readable",
                Method::Put => "writable",
            }
        ),
    }
}

impl<S: TelescopeService> AlpacaTelescope<S> {
    pub fn new(service: S, info: DeviceInfo) -> Self {
        Self {
            mount: MountClient::new(service, info.read_only),
            info,
            shared: Mutex::new(Shared::default()),
        }
    }

    pub fn service(&self) -> &S {
        self.mount.service()
    }

    fn shared(&self) -> std::sync::MutexGuard<'_, Shared> {
        // A panic elsewhere while holding it leaves plain data: keep serving.
        self.shared.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The status, if fresh enough to report as the telescope's.
    fn status(&self) -> Result<TelescopeStatusMsg, Answer> {
        let s = self.mount.status().map_err(ascom_error)?;
        if is_slewing(&s) {
            self.shared().last_slewing = Some(Instant::now());
        }
        Ok(s)
    }

    fn settings(&self) -> Result<torus_protocol::remote::TelescopeSettingsMsg, Answer> {
        self.mount.settings().map_err(ascom_error)
    }

    /// One telescope command; the mount's refusal becomes the ASCOM error it means.
    async fn ask(&self, cmd: TelescopeCommandMsg) -> Result<TelescopeReplyMsg, Answer> {
        self.mount.ask(cmd).await.map_err(ascom_error)
    }

    async fn act(&self, cmd: TelescopeCommandMsg) -> Answer {
        match self.ask(cmd).await {
            Ok(_) => Answer::Done,
            Err(a) => a,
        }
    }

    fn not_parked(&self, s: &TelescopeStatusMsg, what: &str) -> Result<(), Answer> {
        if s.state == TelescopeState::Parked {
            return Err(err(
                error::PARKED,
                format!("{what} while parked: unpark first"),
            ));
        }
        Ok(())
    }

    /// The DriveRate in force: the mount's mode while it tracks, else the one chosen here.
    fn drive_rate(&self, s: &TelescopeStatusMsg) -> TrackMode {
        Some(s.track)
            .filter(|m| drive_rate_code(*m).is_some())
            .or(self.shared().drive_rate)
            .unwrap_or(TrackMode::Sidereal)
    }

    fn slewing(&self, s: &TelescopeStatusMsg) -> bool {
        if is_slewing(s) {
            return true;
        }
        let sh = self.shared();
        sh.settle_s > 0.0
            && sh
                .last_slewing
                .is_some_and(|t| t.elapsed().as_secs_f64() < sh.settle_s)
    }

    /// Wait until the mount stops slewing (synchronous slews, deprecated but answered).
    async fn wait_slew(&self) -> Answer {
        match self.mount.wait_slew(SLEW_WAIT).await {
            true => Answer::Done,
            false => err(
                error::DRIVER,
                "the slew did not end within 10 minutes (it goes on; AbortSlew stops it)",
            ),
        }
    }

    fn ra_dec(p: &Params) -> Result<Result<(f64, f64), Answer>, BadRequest> {
        let (ra, dec) = (p.f64("RightAscension")?, p.f64("Declination")?);
        match Equatorial::new(ra, dec) {
            Ok(_) => Ok(Ok((ra, dec))),
            Err(e) => Ok(Err(err(error::INVALID_VALUE, e))),
        }
    }

    fn axis(p: &Params) -> Result<Result<Option<TelescopeAxis>, Answer>, BadRequest> {
        Ok(match p.i64("Axis")? {
            0 => Ok(Some(TelescopeAxis::Ascension)),
            1 => Ok(Some(TelescopeAxis::Declination)),
            2 => Ok(None),
            n => Err(err(
                error::INVALID_VALUE,
                format!("Axis {n}: 0 primary (RA), 1 secondary (Dec), 2 tertiary"),
            )),
        })
    }

    /// Answer one request to the device.
    pub async fn handle(&self, member: &str, req: &Request) -> Outcome {
        let Some(&(_, needs_connection)) = MEMBERS.iter().find(|(m, _)| *m == member) else {
            return Outcome::Bad(BadRequest {
                status: 400,
                reason: format!("{member}: not a member of ITelescopeV4"),
            });
        };
        if needs_connection && !self.shared().connected.contains(&req.client_id) {
            return err(
                error::NOT_CONNECTED,
                format!(
                    "not connected: set Connected (or call Connect) first, with this ClientID ({})",
                    req.client_id
                ),
            )
            .into();
        }
        match self.member(member, req).await {
            Ok(a) => a.into(),
            Err(b) => b.into(),
        }
    }

    fn connect(&self, client: u32) -> Answer {
        let v = self.mount.service().view();
        if !v.is_fresh(FRESH) || v.settings.is_none() {
            return err(
                error::NOT_CONNECTED,
                "the mount is not heard through the bridge (is `torus sim` or the mount running, and --connect right?)",
            );
        }
        self.shared().connected.insert(client);
        Answer::Done
    }

    fn target(&self) -> Result<(f64, f64), Answer> {
        let sh = self.shared();
        match (sh.target_ra_h, sh.target_dec_deg) {
            (Some(ra), Some(dec)) => Ok((ra, dec)),
            _ => Err(err(
                error::INVALID_OPERATION,
                "no target: set TargetRightAscension and TargetDeclination first",
            )),
        }
    }

    async fn set(&self, key: SettingKey, value: f64) -> Answer {
        match self.mount.set(key, value).await {
            Ok(()) => Answer::Done,
            Err(r) => ascom_error(r),
        }
    }

    /// What an RA/Dec slew or sync asks first (ITelescopeV4): unparked, and tracking.
    fn on_the_sky(&self, what: &str) -> Result<(), Answer> {
        let s = self.status()?;
        self.not_parked(&s, what)?;
        if !s.tracking {
            return Err(err(
                error::INVALID_OPERATION,
                format!("{what} on RA/Dec needs Tracking on (set Tracking true first)"),
            ));
        }
        Ok(())
    }

    async fn slew_radec(&self, ra: f64, dec: f64) -> Answer {
        if let Err(a) = self.on_the_sky("slewing") {
            return a;
        }
        {
            let mut sh = self.shared();
            sh.target_ra_h = Some(ra);
            sh.target_dec_deg = Some(dec);
        }
        let a = self
            .act(TelescopeCommandMsg::new(TelescopeCommand::goto(ra, dec)))
            .await;
        if a == Answer::Done {
            self.shared().last_slewing = Some(Instant::now());
        }
        a
    }

    async fn sync(&self, ra: f64, dec: f64) -> Answer {
        if let Err(a) = self.on_the_sky("syncing") {
            return a;
        }
        let a = self
            .act(TelescopeCommandMsg::new(TelescopeCommand::sync(ra, dec)))
            .await;
        if a == Answer::Done {
            let mut sh = self.shared();
            sh.target_ra_h = Some(ra);
            sh.target_dec_deg = Some(dec);
        }
        a
    }
}
