//! The run-time settings (site, clock offset, guide rates, park): what a client may change
//! and the shell persists ([`RunSettings`]), and the commands that change them. The rate
//! offsets are the target's (`target.rs`): set here, not persisted.

use super::*;

/// Rate offsets a client may set, ″/s (of RA, and of Dec).
const RATE_OFFSET_MAX: f64 = 100.0;

/// The settings in force, checked as the persisted file is ([`MountSettings::validate`]): one
/// range per setting, whether it comes from a client or from the file.
#[derive(Debug, Clone)]
pub(super) struct RunSettings {
    /// The site (its weather for refraction too); latitude, longitude and height settable.
    site: Site,
    utc_offset_s: f64,
    guide_rate_arcsec_s: [f64; 2],
    park: AxisAngles,
    /// Changed since the shell last persisted them.
    changed: bool,
}

impl RunSettings {
    pub(super) fn new(setup: &MountSetup) -> Self {
        RunSettings {
            site: setup.site,
            utc_offset_s: setup.utc_offset_s,
            guide_rate_arcsec_s: setup.guide_rate_arcsec_s,
            park: AxisAngles {
                ra_deg: setup.frame.park[0],
                dec_deg: setup.frame.park[1],
            },
            changed: false,
        }
    }

    pub(super) fn site(&self) -> &Site {
        &self.site
    }

    /// Seconds a client added to the clock.
    pub(super) fn utc_offset_s(&self) -> f64 {
        self.utc_offset_s
    }

    /// ″/s: RA (″ of RA) and Dec.
    pub(super) fn guide_rates(&self) -> [f64; 2] {
        self.guide_rate_arcsec_s
    }

    /// The park position in force (settable; home is the frame's park).
    pub(super) fn park(&self) -> AxisAngles {
        self.park
    }

    /// What is persisted.
    pub(super) fn persisted(&self) -> MountSettings {
        MountSettings {
            latitude_deg: self.site.latitude_deg,
            longitude_deg: self.site.longitude_deg,
            elevation_m: self.site.height_m,
            utc_offset_s: self.utc_offset_s,
            guide_rate_arcsec_s: self.guide_rate_arcsec_s,
            park_deg: [self.park.ra_deg, self.park.dec_deg],
        }
    }

    /// The settings, once, if they changed since the last call.
    pub(super) fn take_changed(&mut self) -> Option<MountSettings> {
        std::mem::take(&mut self.changed).then(|| self.persisted())
    }

    /// Take `next` if it is valid.
    fn adopt(&mut self, next: MountSettings) -> Result<(), String> {
        next.validate()?;
        self.site.latitude_deg = next.latitude_deg;
        self.site.longitude_deg = next.longitude_deg;
        self.site.height_m = next.elevation_m;
        self.utc_offset_s = next.utc_offset_s;
        self.guide_rate_arcsec_s = next.guide_rate_arcsec_s;
        self.park = AxisAngles {
            ra_deg: next.park_deg[0],
            dec_deg: next.park_deg[1],
        };
        self.changed = true;
        Ok(())
    }

    /// Change one persisted setting (not the park, not a rate offset), or say why not.
    pub(super) fn set(&mut self, key: SettingKey, v: f64) -> Result<(), String> {
        let mut next = self.persisted();
        match key {
            SettingKey::Latitude => next.latitude_deg = v,
            SettingKey::Longitude => next.longitude_deg = v,
            SettingKey::Elevation => next.elevation_m = v,
            SettingKey::UtcOffset => next.utc_offset_s = v,
            SettingKey::GuideRateRa => next.guide_rate_arcsec_s[0] = v,
            SettingKey::GuideRateDec => next.guide_rate_arcsec_s[1] = v,
            SettingKey::ParkRa | SettingKey::ParkDec => {
                return Err("the park position is set with set-park (the current pose)".into());
            }
            SettingKey::RaRateOffset | SettingKey::DecRateOffset => {
                return Err(format!("{} is the target's, not a setting", key.name()));
            }
        }
        self.adopt(next).map_err(|e| format!("{}: {e}", key.name()))
    }

    pub(super) fn set_park(&mut self, here: AxisAngles) -> Result<(), String> {
        let mut next = self.persisted();
        next.park_deg = [here.ra_deg, here.dec_deg];
        self.adopt(next)
    }
}

impl MountCoordinator {
    /// A setting's value now.
    pub fn setting(&self, key: SettingKey) -> f64 {
        let s = self.settings.persisted();
        match key {
            SettingKey::Latitude => s.latitude_deg,
            SettingKey::Longitude => s.longitude_deg,
            SettingKey::Elevation => s.elevation_m,
            SettingKey::UtcOffset => s.utc_offset_s,
            SettingKey::GuideRateRa => s.guide_rate_arcsec_s[0],
            SettingKey::GuideRateDec => s.guide_rate_arcsec_s[1],
            SettingKey::RaRateOffset => self.sky.offset(0),
            SettingKey::DecRateOffset => self.sky.offset(1),
            SettingKey::ParkRa => s.park_deg[0],
            SettingKey::ParkDec => s.park_deg[1],
        }
    }

    /// What is persisted: site, clock offset, guide rates, park.
    pub fn settings(&self) -> MountSettings {
        self.settings.persisted()
    }

    /// The settings, once, if they changed since the last call.
    pub fn take_changed_settings(&mut self) -> Option<MountSettings> {
        self.settings.take_changed()
    }

    pub(super) fn set(&mut self, t: f64, key: SettingKey, v: f64) -> Result<(), String> {
        if matches!(key, SettingKey::RaRateOffset | SettingKey::DecRateOffset) {
            if !(v.is_finite() && v.abs() <= RATE_OFFSET_MAX) {
                return self.refuse(
                    RefusalCode::BadRequest,
                    format!(
                        "{} = {v} is outside -{RATE_OFFSET_MAX}..={RATE_OFFSET_MAX}",
                        key.name()
                    ),
                );
            }
            self.reanchor_here(t);
            self.sky
                .set_offset(t, usize::from(key == SettingKey::DecRateOffset), v);
            return Ok(());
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
        if let Err(e) = self.settings.set(key, v) {
            return self.refuse(RefusalCode::BadRequest, e);
        }
        tracing::info!(setting = key.name(), value = v, "mount setting changed");
        self.sky.forget_places();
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
        if let Err(e) = self.settings.set_park(here) {
            return self.refuse(RefusalCode::AxisRange, e);
        }
        tracing::info!(ra = here.ra_deg, dec = here.dec_deg, "park position set");
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> RunSettings {
        RunSettings::new(&super::super::tests::setup())
    }

    #[test]
    fn a_change_is_checked_as_the_file_is_and_reported_once() {
        let mut s = settings();
        assert_eq!(s.take_changed(), None);
        let e = s.set(SettingKey::Latitude, 95.0).expect_err("out of range");
        assert!(e.contains("latitude") && e.contains("-90..=90"), "{e}");
        let e = s.set(SettingKey::GuideRateRa, 0.0).expect_err("zero rate");
        assert!(e.contains("guide rate"), "{e}");
        assert!(s.set(SettingKey::Elevation, f64::NAN).is_err());
        assert_eq!(s.take_changed(), None, "refused changes change nothing");
        s.set(SettingKey::UtcOffset, 2.5).expect("in range");
        s.set(SettingKey::GuideRateDec, 3.0).expect("in range");
        let changed = s.take_changed().expect("changed");
        assert_eq!(changed.utc_offset_s, 2.5);
        assert_eq!(changed.guide_rate_arcsec_s[1], 3.0);
        assert!(changed.validate().is_ok());
        assert_eq!(s.take_changed(), None, "once");
    }

    #[test]
    fn the_park_and_the_rate_offsets_are_not_set_as_values() {
        let mut s = settings();
        for key in [
            SettingKey::ParkRa,
            SettingKey::ParkDec,
            SettingKey::RaRateOffset,
            SettingKey::DecRateOffset,
        ] {
            assert!(s.set(key, 1.0).is_err(), "{key:?}");
        }
        s.set_park(AxisAngles {
            ra_deg: 10.0,
            dec_deg: 20.0,
        })
        .expect("park");
        assert_eq!(s.park().dec_deg, 20.0);
        assert_eq!(s.take_changed().map(|c| c.park_deg), Some([10.0, 20.0]));
    }
}
