//! What every gateway asks of the telescope service, in one place: a status fresh enough to
//! report, commands with the mount's refusals as errors, settings, the mount's clock, the
//! client's epoch. The protocol modules (LX200, Stellarium, INDI) only translate.

use std::time::Duration;

use torus_control::astro::{Utc, icrs_of_jnow, jnow_of_icrs};
use torus_protocol::can::{RefusalCode, SettingKey, TelescopeState};
use torus_protocol::remote::{
    TelescopeCommandMsg, TelescopeReplyMsg, TelescopeSettingsMsg, TelescopeStatusMsg, refusal_text,
};
use torus_protocol::telescope::TelescopeCommand;

use crate::service::{FRESH, TelescopeService};

/// Why a gateway could not do what a client asked, in words a client can show.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("this server is read-only (started with --read-only): it refuses every command")]
    ReadOnly,
    #[error("the mount has not been heard yet through the bridge")]
    NotHeard,
    #[error("the mount has not been heard for more than 3 s (bridge or network down?)")]
    Stale,
    #[error("the mount's settings have not been heard yet (they come every second)")]
    NoSettings,
    #[error("the bridge did not answer: {0}")]
    Link(String),
    #[error("{reason}")]
    Mount { code: RefusalCode, reason: String },
    #[error("{0}")]
    Invalid(String),
}

/// Which coordinates a client speaks: the mount works in ICRS (J2000 to 20 mas).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Epoch {
    /// Apparent place of date (INDI's EOD coordinates, LX200 hand controllers, SkySafari's
    /// default).
    JNow,
    /// ICRS / J2000 (Stellarium's telescope protocol, and LX200 clients set to J2000).
    J2000,
}

/// Whether the mount is moving on its own (a slew, park, flip or manual motion).
pub fn is_slewing(s: &TelescopeStatusMsg) -> bool {
    matches!(
        s.state,
        TelescopeState::Slewing
            | TelescopeState::Parking
            | TelescopeState::Flipping
            | TelescopeState::Moving
    ) || s.moving != 0
}

/// A gateway's handle on the mount.
pub struct MountClient<S> {
    service: S,
    read_only: bool,
}

impl<S: TelescopeService> MountClient<S> {
    pub fn new(service: S, read_only: bool) -> Self {
        Self { service, read_only }
    }

    pub fn service(&self) -> &S {
        &self.service
    }

    pub fn read_only(&self) -> bool {
        self.read_only
    }

    /// The status, if fresh enough to report as the telescope's.
    pub fn status(&self) -> Result<TelescopeStatusMsg, Refusal> {
        let v = self.service.view();
        match v.status {
            Some(s) if v.is_fresh(FRESH) => Ok(s),
            Some(_) => Err(Refusal::Stale),
            None => Err(Refusal::NotHeard),
        }
    }

    pub fn settings(&self) -> Result<TelescopeSettingsMsg, Refusal> {
        self.service.view().settings.ok_or(Refusal::NoSettings)
    }

    /// The settings, waiting up to `within` for the first report (they come every second: a
    /// client that asks for the site right after connecting gets the mount's, not a guess).
    pub async fn settings_within(&self, within: Duration) -> Result<TelescopeSettingsMsg, Refusal> {
        if let Ok(s) = self.settings() {
            return Ok(s);
        }
        let mut rx = self.service.changes();
        match tokio::time::timeout(within, rx.wait_for(|v| v.settings.is_some())).await {
            Ok(Ok(v)) => v.settings.clone().ok_or(Refusal::NoSettings),
            _ => Err(Refusal::NoSettings),
        }
    }

    /// Wait up to `within` for the mount's first status (a client that connects as the
    /// gateway starts gets the position, not zeros). At once when heard.
    pub async fn heard_within(&self, within: Duration) {
        if self.service.view().status.is_some() {
            return;
        }
        let mut rx = self.service.changes();
        let _ = tokio::time::timeout(within, rx.wait_for(|v| v.status.is_some())).await;
    }

    /// The mount's UTC now (Unix seconds): its last status's clock plus the status's age.
    pub fn utc_now(&self) -> Result<f64, Refusal> {
        let s = self.status()?;
        if s.utc_unix_s <= 0.0 {
            return Err(Refusal::NotHeard);
        }
        let age = self
            .service
            .view()
            .heard
            .map_or(0.0, |t| t.elapsed().as_secs_f64());
        Ok(s.utc_unix_s + age)
    }

    /// One command; the mount's refusal becomes [`Refusal::Mount`] with its reason.
    pub async fn ask(&self, cmd: TelescopeCommandMsg) -> Result<TelescopeReplyMsg, Refusal> {
        if self.read_only {
            return Err(Refusal::ReadOnly);
        }
        let r = self
            .service
            .request(cmd)
            .await
            .map_err(|e| Refusal::Link(e.to_string()))?;
        let code = r.refusal;
        if code != RefusalCode::None {
            let reason = if r.reason.is_empty() {
                refusal_text(code).to_string()
            } else {
                r.reason.clone()
            };
            return Err(Refusal::Mount { code, reason });
        }
        Ok(r)
    }

    /// Change a setting; the view has it at once.
    pub async fn set(&self, key: SettingKey, value: f64) -> Result<(), Refusal> {
        self.ask(TelescopeCommandMsg::new(TelescopeCommand::set(key, value)))
            .await?;
        self.service.note_setting(key, value);
        Ok(())
    }

    /// Set the mount's clock to `unix` (a client that knows better time): through the clock
    /// offset, the only way the mount's time changes.
    pub async fn set_utc(&self, unix: f64) -> Result<(), Refusal> {
        let offset = self.settings()?.utc_offset_s + (unix - self.utc_now()?);
        if offset.abs() > 86_400.0 {
            return Err(Refusal::Invalid(format!(
                "that time is {:.0} s from the mount's: more than a day",
                unix - self.utc_now()?
            )));
        }
        self.set(SettingKey::UtcOffset, offset).await
    }

    /// Wait until the mount stops slewing, at most `within`.
    pub async fn wait_slew(&self, within: Duration) -> bool {
        let mut rx = self.service.changes();
        tokio::time::timeout(
            within,
            rx.wait_for(|v| v.status.as_ref().is_some_and(|s| !is_slewing(s))),
        )
        .await
        .is_ok_and(|r| r.is_ok())
    }

    /// A client's place (in its epoch) as ICRS, at the mount's time.
    pub fn to_icrs(&self, epoch: Epoch, ra_h: f64, dec_deg: f64) -> Result<(f64, f64), Refusal> {
        match epoch {
            Epoch::J2000 => Ok((ra_h, dec_deg)),
            Epoch::JNow => {
                let utc = self.utc()?;
                icrs_of_jnow(utc, ra_h, dec_deg).map_err(|e| Refusal::Invalid(e.to_string()))
            }
        }
    }

    /// An ICRS place in the client's epoch, at the mount's time.
    pub fn from_icrs(&self, epoch: Epoch, ra_h: f64, dec_deg: f64) -> Result<(f64, f64), Refusal> {
        match epoch {
            Epoch::J2000 => Ok((ra_h, dec_deg)),
            Epoch::JNow => {
                let utc = self.utc()?;
                jnow_of_icrs(utc, ra_h, dec_deg).map_err(|e| Refusal::Invalid(e.to_string()))
            }
        }
    }

    /// Where the tube points, in the client's epoch (`None` until the mount has said).
    pub fn position(&self, epoch: Epoch) -> Result<Option<(f64, f64)>, Refusal> {
        match self.status()?.position() {
            Some((ra, dec)) => self.from_icrs(epoch, ra, dec).map(Some),
            None => Ok(None),
        }
    }

    fn utc(&self) -> Result<Utc, Refusal> {
        let unix = self.utc_now()?;
        Utc::from_unix(unix).map_err(|e| Refusal::Invalid(e.to_string()))
    }
}
