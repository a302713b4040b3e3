//! The run-time settings (site, clock offset, guide rates, rate offsets, park): read, checked,
//! changed, and marked for the shell to persist.

use super::*;

impl MountCoordinator {
    /// A setting's value now.
    pub fn setting(&self, key: SettingKey) -> f64 {
        let site = &self.setup.site;
        match key {
            SettingKey::Latitude => site.latitude_deg,
            SettingKey::Longitude => site.longitude_deg,
            SettingKey::Elevation => site.height_m,
            SettingKey::UtcOffset => self.utc_offset_s,
            SettingKey::GuideRateRa => self.setup.guide_rate_arcsec_s[0],
            SettingKey::GuideRateDec => self.setup.guide_rate_arcsec_s[1],
            SettingKey::RaRateOffset => self.sky.offset(0),
            SettingKey::DecRateOffset => self.sky.offset(1),
            SettingKey::ParkRa => self.park.ra_deg,
            SettingKey::ParkDec => self.park.dec_deg,
        }
    }

    /// What is persisted: site, clock offset, guide rates, park.
    pub fn settings(&self) -> MountSettings {
        MountSettings {
            latitude_deg: self.setup.site.latitude_deg,
            longitude_deg: self.setup.site.longitude_deg,
            elevation_m: self.setup.site.height_m,
            utc_offset_s: self.utc_offset_s,
            guide_rate_arcsec_s: self.setup.guide_rate_arcsec_s,
            park_deg: [self.park.ra_deg, self.park.dec_deg],
        }
    }

    /// The settings, once, if they changed since the last call.
    pub fn take_changed_settings(&mut self) -> Option<MountSettings> {
        std::mem::take(&mut self.settings_changed).then(|| self.settings())
    }

    pub(super) fn set(&mut self, t: f64, key: SettingKey, v: f64) -> Result<(), String> {
        let (lo, hi) = match key {
            SettingKey::Latitude => (-90.0, 90.0),
            SettingKey::Longitude => (-180.0, 180.0),
            SettingKey::Elevation => (-500.0, 9000.0),
            SettingKey::UtcOffset => (-MAX_UTC_OFFSET_S, MAX_UTC_OFFSET_S),
            SettingKey::GuideRateRa | SettingKey::GuideRateDec => {
                (f64::MIN_POSITIVE, 4.0 * rate::SIDEREAL)
            }
            SettingKey::RaRateOffset | SettingKey::DecRateOffset => (-100.0, 100.0),
            SettingKey::ParkRa | SettingKey::ParkDec => {
                return self.refuse(
                    RefusalCode::BadRequest,
                    "the park position is set with set-park (the current pose)".into(),
                );
            }
        };
        if !(v.is_finite() && (lo..=hi).contains(&v)) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("{} = {v} is outside {lo}..={hi}", key.name()),
            );
        }
        let moves_the_sky = matches!(
            key,
            SettingKey::Latitude
                | SettingKey::Longitude
                | SettingKey::Elevation
                | SettingKey::UtcOffset
        );
        if moves_the_sky && matches!(self.activity, Activity::Slewing { .. }) {
            return self.refuse(
                RefusalCode::Busy,
                "the mount is slewing: change the site or time once it has arrived".into(),
            );
        }
        match key {
            SettingKey::Latitude => self.setup.site.latitude_deg = v,
            SettingKey::Longitude => self.setup.site.longitude_deg = v,
            SettingKey::Elevation => self.setup.site.height_m = v,
            SettingKey::UtcOffset => self.utc_offset_s = v,
            SettingKey::GuideRateRa => self.setup.guide_rate_arcsec_s[0] = v,
            SettingKey::GuideRateDec => self.setup.guide_rate_arcsec_s[1] = v,
            SettingKey::RaRateOffset | SettingKey::DecRateOffset => {
                self.reanchor_here(t);
                self.sky
                    .set_offset(t, usize::from(key == SettingKey::DecRateOffset), v);
                return Ok(());
            }
            SettingKey::ParkRa | SettingKey::ParkDec => {}
        }
        tracing::info!(setting = key.name(), value = v, "mount setting changed");
        self.sky.forget_places();
        self.settings_changed = true;
        Ok(())
    }

    pub(super) fn set_park(&mut self) -> Result<(), String> {
        match self.activity {
            Activity::Parked => return Ok(()),
            Activity::Slewing { .. } => {
                return self.refuse(
                    RefusalCode::Busy,
                    "the mount is slewing: set the park position once it stands still".into(),
                );
            }
            _ if self.moves.active() => {
                return self.refuse(
                    RefusalCode::Busy,
                    "an axis is moving: set the park position once it stands still".into(),
                );
            }
            _ => {}
        }
        let Some(here) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        if let Err(e) = self.setup.area.check_pose(here) {
            return self.refuse(Self::code_of(e.code), e.reason);
        }
        tracing::info!(ra = here.ra_deg, dec = here.dec_deg, "park position set");
        self.park = here;
        self.settings_changed = true;
        Ok(())
    }
}
