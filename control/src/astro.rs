//! Celestial pointing: a catalogue place (ICRS, J2000) at a UTC instant to the apparent place,
//! the hour angle and declination a perfect equatorial sees, and altitude/azimuth.
//!
//! The astronomy is IAU SOFA through the `sofars` port (precession-nutation IAU 2006/2000A,
//! aberration, light deflection, Earth rotation, optional refraction): no hand-written series.
//! This module only converts units, validates inputs and names things.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::kinematics::wrap180;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum AstroError {
    #[error("{what} = {value} is out of range ({range})")]
    OutOfRange {
        what: &'static str,
        value: f64,
        range: &'static str,
    },
    #[error("time {0:?} is not RFC 3339 (e.g. 2026-12-12T03:00:00Z or 2026-12-11T22:00:00-05:00)")]
    BadTime(String),
    #[error("SOFA refused the date (status {0}): outside the supported range")]
    BadDate(i32),
}

fn check(
    what: &'static str,
    value: f64,
    lo: f64,
    hi: f64,
    range: &'static str,
) -> Result<f64, AstroError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(value)
    } else {
        Err(AstroError::OutOfRange { what, value, range })
    }
}

/// Where the telescope stands (config `[site]`; WGS84, longitude east-positive).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Site {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub height_m: f64,
    /// UT1 − UTC from the IERS Bulletin A, s (|·| < 0.9 s; 0 costs at most 13.5″ in hour angle).
    #[serde(default)]
    pub dut1_s: f64,
    /// Air at the telescope, for refraction; `pressure_hpa = 0` switches refraction off.
    #[serde(default)]
    pub pressure_hpa: f64,
    #[serde(default = "default_temperature")]
    pub temperature_c: f64,
    #[serde(default = "default_humidity")]
    pub relative_humidity: f64,
    #[serde(default = "default_wavelength")]
    pub wavelength_um: f64,
}

fn default_temperature() -> f64 {
    10.0
}
fn default_humidity() -> f64 {
    0.5
}
fn default_wavelength() -> f64 {
    0.55
}

impl Site {
    /// The observatory of Universidad Sergio Arboleda, Bogotá.
    pub fn bogota() -> Self {
        Self {
            latitude_deg: 4.6015,
            longitude_deg: -74.0661,
            height_m: 2640.0,
            dut1_s: 0.0,
            pressure_hpa: 0.0,
            temperature_c: 14.0,
            relative_humidity: 0.7,
            wavelength_um: 0.55,
        }
    }

    pub fn validate(&self) -> Result<(), AstroError> {
        check(
            "site.latitude_deg",
            self.latitude_deg,
            -90.0,
            90.0,
            "-90..=90",
        )?;
        check(
            "site.longitude_deg",
            self.longitude_deg,
            -180.0,
            180.0,
            "-180..=180, east positive",
        )?;
        check(
            "site.height_m",
            self.height_m,
            -500.0,
            10_000.0,
            "-500..=10000 m",
        )?;
        check("site.dut1_s", self.dut1_s, -0.9, 0.9, "|UT1-UTC| < 0.9 s")?;
        check(
            "site.pressure_hpa",
            self.pressure_hpa,
            0.0,
            1200.0,
            "0 (no refraction) ..=1200 hPa",
        )?;
        check(
            "site.temperature_c",
            self.temperature_c,
            -60.0,
            60.0,
            "-60..=60 °C",
        )?;
        check(
            "site.relative_humidity",
            self.relative_humidity,
            0.0,
            1.0,
            "0..=1",
        )?;
        check(
            "site.wavelength_um",
            self.wavelength_um,
            0.3,
            30_000.0,
            "0.3..=30000 µm",
        )?;
        Ok(())
    }
}

/// A two-part Julian Date.
type Jd = (f64, f64);

/// A UTC instant as SOFA's two-part quasi Julian Date (leap-second days handled by `dtf2d`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Utc {
    pub jd1: f64,
    pub jd2: f64,
}

impl Utc {
    pub fn from_calendar(
        y: i32,
        mo: i32,
        d: i32,
        h: i32,
        mi: i32,
        s: f64,
    ) -> Result<Self, AstroError> {
        let (jd1, jd2) =
            sofars::ts::dtf2d("UTC", y, mo, d, h, mi, s).map_err(AstroError::BadDate)?;
        Ok(Self { jd1, jd2 })
    }

    /// Seconds since the Unix epoch (the system clock), leap seconds not counted.
    pub fn from_unix(secs: f64) -> Result<Self, AstroError> {
        check("unix time", secs, -1e10, 1e11, "seconds since 1970")?;
        let days = (secs / 86_400.0).floor();
        Ok(Self {
            jd1: 2_440_587.5 + days,
            jd2: (secs - days * 86_400.0) / 86_400.0,
        })
    }

    /// RFC 3339 with `Z` or a ±HH:MM offset; fractional seconds allowed.
    pub fn parse_rfc3339(text: &str) -> Result<Self, AstroError> {
        let bad = || AstroError::BadTime(text.to_string());
        let t = text.trim();
        let (date, rest) = t.split_once(['T', 't', ' ']).ok_or_else(bad)?;
        let mut dp = date.split('-');
        let (y, mo, d) = (dp.next(), dp.next(), dp.next());
        if dp.next().is_some() {
            return Err(bad());
        }
        let num = |s: Option<&str>, n: usize| -> Result<i32, AstroError> {
            let s = s.ok_or_else(bad)?;
            if s.len() != n || !s.bytes().all(|b| b.is_ascii_digit()) {
                return Err(bad());
            }
            s.parse().map_err(|_| bad())
        };
        let (y, mo, d) = (num(y, 4)?, num(mo, 2)?, num(d, 2)?);
        let (clock, offset_min) = if let Some(c) = rest.strip_suffix(['Z', 'z']) {
            (c, 0)
        } else {
            let at = rest.rfind(['+', '-']).ok_or_else(bad)?;
            let (c, off) = rest.split_at(at);
            let sign = if off.starts_with('-') { -1 } else { 1 };
            let (oh, om) = off[1..].split_once(':').ok_or_else(bad)?;
            let (oh, om) = (num(Some(oh), 2)?, num(Some(om), 2)?);
            if oh > 23 || om > 59 {
                return Err(bad());
            }
            (c, sign * (oh * 60 + om))
        };
        let mut cp = clock.split(':');
        let (h, mi, s) = (
            num(cp.next(), 2)?,
            num(cp.next(), 2)?,
            cp.next().ok_or_else(bad)?,
        );
        if cp.next().is_some() || s.len() < 2 || !s[..2].bytes().all(|b| b.is_ascii_digit()) {
            return Err(bad());
        }
        let sec: f64 = s.parse().map_err(|_| bad())?;
        if !(0.0..61.0).contains(&sec) || !(1..=12).contains(&mo) || !(1..=31).contains(&d) {
            return Err(bad());
        }
        let (jd1, jd2) = sofars::ts::dtf2d("UTC", y, mo, d, h, mi, sec).map_err(|_| bad())?;
        Ok(Self {
            jd1,
            jd2: jd2 - f64::from(offset_min) / 1440.0,
        })
    }

    /// Seconds since the Unix epoch (leap seconds not counted): the inverse of
    /// [`Self::from_unix`].
    pub fn unix_seconds(self) -> f64 {
        ((self.jd1 - 2_440_587.5) + self.jd2) * 86_400.0
    }

    pub fn plus_seconds(self, s: f64) -> Self {
        Self {
            jd1: self.jd1,
            jd2: self.jd2 + s / 86_400.0,
        }
    }

    /// Terrestrial Time and UT1 (two-part JDs).
    fn tt_ut1(self, dut1_s: f64) -> Result<(Jd, Jd), AstroError> {
        let tai = sofars::ts::utctai(self.jd1, self.jd2).map_err(AstroError::BadDate)?;
        let tt = sofars::ts::taitt(tai.0, tai.1).map_err(AstroError::BadDate)?;
        let ut1 = sofars::ts::utcut1(self.jd1, self.jd2, dut1_s).map_err(AstroError::BadDate)?;
        Ok((tt, ut1))
    }
}

/// A catalogue place, ICRS at epoch J2000.0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Star {
    pub ra_h: f64,
    pub dec_deg: f64,
    /// Proper motion in RA as catalogues give it (μα·cos δ), mas/yr.
    #[serde(default)]
    pub pm_ra_cosdec_mas_yr: f64,
    #[serde(default)]
    pub pm_dec_mas_yr: f64,
    #[serde(default)]
    pub parallax_mas: f64,
    #[serde(default)]
    pub radial_velocity_km_s: f64,
}

impl Star {
    pub fn at(ra_h: f64, dec_deg: f64) -> Self {
        Self {
            ra_h,
            dec_deg,
            pm_ra_cosdec_mas_yr: 0.0,
            pm_dec_mas_yr: 0.0,
            parallax_mas: 0.0,
            radial_velocity_km_s: 0.0,
        }
    }

    pub fn validate(&self) -> Result<(), AstroError> {
        check("ra_h", self.ra_h, 0.0, 24.0, "0..=24 h")?;
        check("dec_deg", self.dec_deg, -90.0, 90.0, "-90..=90 deg")?;
        check(
            "pm_ra_cosdec_mas_yr",
            self.pm_ra_cosdec_mas_yr,
            -20_000.0,
            20_000.0,
            "|μ| ≤ 20″/yr",
        )?;
        check(
            "pm_dec_mas_yr",
            self.pm_dec_mas_yr,
            -20_000.0,
            20_000.0,
            "|μ| ≤ 20″/yr",
        )?;
        check(
            "parallax_mas",
            self.parallax_mas,
            0.0,
            1000.0,
            "0..=1000 mas",
        )?;
        check(
            "radial_velocity_km_s",
            self.radial_velocity_km_s,
            -1e4,
            1e4,
            "|v| ≤ 10⁴ km/s",
        )?;
        Ok(())
    }

    /// SOFA's arguments: rad, rad, dRA/dt rad/yr, dDec/dt rad/yr, arcsec, km/s.
    fn sofa(&self) -> (f64, f64, f64, f64, f64, f64) {
        let mas = (1e-3_f64 / 3600.0).to_radians();
        let dec = self.dec_deg.to_radians();
        let cosd = dec.cos().max(1e-9);
        (
            (self.ra_h * 15.0).to_radians(),
            dec,
            self.pm_ra_cosdec_mas_yr * mas / cosd,
            self.pm_dec_mas_yr * mas,
            self.parallax_mas * 1e-3,
            self.radial_velocity_km_s,
        )
    }
}

/// Where a star is, seen from the site at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Observed {
    /// Local apparent sidereal time, h.
    pub lst_h: f64,
    /// Geocentric apparent place (true equator and equinox of date), h and deg.
    pub ra_app_h: f64,
    pub dec_app_deg: f64,
    /// Topocentric observed hour angle (−12..12 h) and declination: what a perfect equatorial
    /// points at (diurnal aberration and, if on, refraction included).
    pub ha_h: f64,
    pub dec_obs_deg: f64,
    /// Observed altitude and azimuth (north = 0°, east = 90°).
    pub alt_deg: f64,
    pub az_deg: f64,
}

fn hours(rad: f64) -> f64 {
    rad.to_degrees().rem_euclid(360.0) / 15.0
}

/// Geocentric apparent RA/Dec (equinox based) at a TT instant.
pub fn apparent_place_tt(tt: (f64, f64), star: &Star) -> (f64, f64) {
    let (rc, dc, pr, pd, px, rv) = star.sofa();
    let (ri, di, eo) = sofars::astro::atci13(rc, dc, pr, pd, px, rv, tt.0, tt.1);
    // CIRS RA minus the equation of the origins is RA from the true equinox.
    (hours(ri - eo), di.to_degrees())
}

/// The geocentric apparent place ("JNow": true equator and equinox of date, what INDI's
/// EOD coordinates and LX200 clients mean) of an ICRS place at `utc`, h and deg.
pub fn jnow_of_icrs(utc: Utc, ra_h: f64, dec_deg: f64) -> Result<(f64, f64), AstroError> {
    let (tt, _) = utc.tt_ut1(0.0)?;
    Ok(apparent_place_tt(tt, &Star::at(ra_h, dec_deg)))
}

/// The ICRS place of a geocentric apparent ("JNow") place at `utc`: the inverse of
/// [`jnow_of_icrs`] (to well under a milliarcsecond).
pub fn icrs_of_jnow(utc: Utc, ra_h: f64, dec_deg: f64) -> Result<(f64, f64), AstroError> {
    let (tt, _) = utc.tt_ut1(0.0)?;
    // Apparent RA is from the true equinox; CIRS RA from the CIO: add the equation of the
    // origins.
    let eo = sofars::pnp::eo06a(tt.0, tt.1);
    let ri = (ra_h * 15.0).to_radians() + eo;
    let (rc, dc, _) = sofars::astro::atic13(ri, dec_deg.to_radians(), tt.0, tt.1);
    Ok((hours(rc), dc.to_degrees()))
}

/// Greenwich mean and apparent sidereal time (h) and the local apparent sidereal time.
pub fn sidereal_time(site: &Site, utc: Utc) -> Result<(f64, f64, f64), AstroError> {
    let (tt, ut1) = utc.tt_ut1(site.dut1_s)?;
    let gmst = sofars::erst::gmst06(ut1.0, ut1.1, tt.0, tt.1);
    let gast = sofars::erst::gst06a(ut1.0, ut1.1, tt.0, tt.1);
    let last = gast + site.longitude_deg.to_radians();
    Ok((hours(gmst), hours(gast), hours(last)))
}

/// SOFA's ICRS → observed step: (azimuth, zenith distance, hour angle, declination), rad.
fn observed(site: &Site, utc: Utc, star: &Star) -> Result<[f64; 4], AstroError> {
    site.validate()?;
    star.validate()?;
    let (rc, dc, pr, pd, px, rv) = star.sofa();
    let (aob, zob, hob, dob, _rob, _eo) = sofars::astro::atco13(
        rc,
        dc,
        pr,
        pd,
        px,
        rv,
        utc.jd1,
        utc.jd2,
        site.dut1_s,
        site.longitude_deg.to_radians(),
        site.latitude_deg.to_radians(),
        site.height_m,
        0.0,
        0.0,
        site.pressure_hpa,
        site.temperature_c,
        site.relative_humidity,
        site.wavelength_um,
    )
    .map_err(AstroError::BadDate)?;
    Ok([aob, zob, hob, dob])
}

/// Observed hour angle (deg, −180..180) and declination (deg) only: what the mount node
/// needs every second, without the apparent place and sidereal time `observe` adds.
pub fn observed_hadec(site: &Site, utc: Utc, star: &Star) -> Result<(f64, f64), AstroError> {
    let [_, _, hob, dob] = observed(site, utc, star)?;
    Ok((wrap180(hob.to_degrees()), dob.to_degrees()))
}

/// The whole chain for one star and instant.
pub fn observe(site: &Site, utc: Utc, star: &Star) -> Result<Observed, AstroError> {
    let [aob, zob, hob, dob] = observed(site, utc, star)?;
    let (tt, _) = utc.tt_ut1(site.dut1_s)?;
    let (ra_app_h, dec_app_deg) = apparent_place_tt(tt, star);
    let (_, _, lst_h) = sidereal_time(site, utc)?;
    Ok(Observed {
        lst_h,
        ra_app_h,
        dec_app_deg,
        ha_h: wrap180(hob.to_degrees()) / 15.0,
        dec_obs_deg: dob.to_degrees(),
        alt_deg: 90.0 - zob.to_degrees(),
        az_deg: aob.to_degrees().rem_euclid(360.0),
    })
}

/// The ICRS place (RA h, Dec deg) seen at observed hour angle `ha_deg` and declination
/// `dec_deg` from the site at `utc`: the inverse of [`observed_hadec`], what a plate solve of
/// the sky the tube sees reports. SOFA's atoc13 inverts the refraction only approximately
/// (at 750 hPa 14″ off in Dec and 4′ in RA 3° above the horizon near the pole), so a mount
/// that slews to `observed_hadec(star)` would report a place that far from the star;
/// corrections through the forward chain make it an exact inverse down to the horizon.
pub fn icrs_of_observed(
    site: &Site,
    utc: Utc,
    ha_deg: f64,
    dec_deg: f64,
) -> Result<(f64, f64), AstroError> {
    let (mut ra_h, mut dec) = icrs_of_observed_sofa(site, utc, ha_deg, dec_deg)?;
    for _ in 0..4 {
        let star = Star::at(ra_h.rem_euclid(24.0), dec.clamp(-90.0, 90.0));
        let (h, d) = observed_hadec(site, utc, &star)?;
        let (dh, dd) = (wrap180(ha_deg - h), dec_deg - d);
        if dh.abs().max(dd.abs()) * 3600.0 < 1e-4 {
            break;
        }
        // A place further east (larger RA) is seen at a smaller hour angle.
        ra_h -= dh / 15.0;
        dec += dd;
    }
    Ok((ra_h.rem_euclid(24.0), dec.clamp(-90.0, 90.0)))
}

/// SOFA's approximate inverse of [`observed_hadec`] (atoc13).
fn icrs_of_observed_sofa(
    site: &Site,
    utc: Utc,
    ha_deg: f64,
    dec_deg: f64,
) -> Result<(f64, f64), AstroError> {
    site.validate()?;
    let (rc, dc) = sofars::astro::atoc13(
        "H",
        ha_deg.to_radians(),
        dec_deg.to_radians(),
        utc.jd1,
        utc.jd2,
        site.dut1_s,
        site.longitude_deg.to_radians(),
        site.latitude_deg.to_radians(),
        site.height_m,
        0.0,
        0.0,
        site.pressure_hpa,
        site.temperature_c,
        site.relative_humidity,
        site.wavelength_um,
    )
    .map_err(AstroError::BadDate)?;
    Ok((hours(rc), dc.to_degrees()))
}

/// Hour angle/declination to altitude/azimuth (north = 0°, east = 90°), degrees.
pub fn hadec_to_altaz(ha_deg: f64, dec_deg: f64, latitude_deg: f64) -> (f64, f64) {
    let [az, el] = sofars::coords::hd2ae(
        ha_deg.to_radians(),
        dec_deg.to_radians(),
        latitude_deg.to_radians(),
    );
    (el.to_degrees(), az.to_degrees().rem_euclid(360.0))
}

/// Altitude/azimuth (north = 0°, east = 90°) to hour angle/declination, degrees.
pub fn altaz_to_hadec(alt_deg: f64, az_deg: f64, latitude_deg: f64) -> (f64, f64) {
    let [ha, dec] = sofars::coords::ae2hd(
        az_deg.to_radians(),
        alt_deg.to_radians(),
        latitude_deg.to_radians(),
    );
    (wrap180(ha.to_degrees()), dec.to_degrees())
}

/// Tracking rates, arcsec of RA per second of time (INDI's convention).
pub mod rates {
    /// One sidereal day per turn: 15.041067″/s (0.0041781 °/s).
    pub const SIDEREAL: f64 = 15.041_067;
    /// The Sun's mean rate: one turn per solar day, 15″/s — the paper's 0.004166 °/s.
    pub const SOLAR: f64 = 15.0;
    /// The Moon's mean rate.
    pub const LUNAR: f64 = 14.685;
    /// King's rate: sidereal corrected for mean refraction near the celestial equator
    /// (15.0369″/s), which keeps a star centred longer at moderate altitudes.
    pub const KING: f64 = 15.0369;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hms(h: f64, m: f64, s: f64) -> f64 {
        h + m / 60.0 + s / 3600.0
    }

    fn dms(d: f64, m: f64, s: f64) -> f64 {
        d.signum() * (d.abs() + m / 60.0 + s / 3600.0)
    }

    /// JNow and back returns the ICRS place; at the vernal equinox's place the difference is
    /// general precession, 3.075 s of RA a year (Meeus ch. 21), give or take nutation and
    /// aberration (under 40″).
    #[test]
    fn jnow_is_precessed_and_inverts() {
        let utc = Utc::parse_rfc3339("2026-12-17T00:00:00Z").expect("utc");
        for (ra, dec) in [
            (0.0, 0.0),
            (5.9195, 7.407),
            (18.6156, 38.78),
            (2.5302, 89.264),
        ] {
            let (a, d) = jnow_of_icrs(utc, ra, dec).expect("jnow");
            let (ra2, dec2) = icrs_of_jnow(utc, a, d).expect("icrs");
            let back = ((ra2 - ra + 12.0).rem_euclid(24.0) - 12.0) * 15.0 * dec.to_radians().cos();
            assert!(
                back.abs() * 3.6e6 < 1.0 && (dec2 - dec).abs() * 3.6e6 < 1.0,
                "{ra} {dec}"
            );
        }
        let (a, _) = jnow_of_icrs(utc, 0.0, 0.0).expect("jnow");
        let years = 26.96;
        let seconds_of_ra = a * 3600.0;
        assert!(
            (seconds_of_ra - 3.075 * years).abs() < 40.0 / 15.0,
            "{seconds_of_ra}"
        );
    }

    /// Meeus, Astronomical Algorithms (2nd ed.), examples 12.a and 12.b: sidereal time at
    /// Greenwich, 1987 April 10.
    #[test]
    fn sidereal_time_matches_meeus_examples_12a_and_12b() {
        let greenwich = Site {
            longitude_deg: 0.0,
            ..Site::bogota()
        };
        let midnight = Utc::from_calendar(1987, 4, 10, 0, 0, 0.0).expect("date");
        let (gmst, gast, _) = sidereal_time(&greenwich, midnight).expect("sidereal");
        // 13h10m46.3668s mean, 13h10m46.1351s apparent.
        assert!(
            (gmst - hms(13.0, 10.0, 46.3668)).abs() * 3600.0 < 0.005,
            "{gmst}"
        );
        assert!(
            (gast - hms(13.0, 10.0, 46.1351)).abs() * 3600.0 < 0.01,
            "{gast}"
        );
        let evening = Utc::from_calendar(1987, 4, 10, 19, 21, 0.0).expect("date");
        let (gmst, _, _) = sidereal_time(&greenwich, evening).expect("sidereal");
        // 8h34m57.0896s.
        assert!(
            (gmst - hms(8.0, 34.0, 57.0896)).abs() * 3600.0 < 0.005,
            "{gmst}"
        );
    }

    /// Meeus example 13.b: Venus from the US Naval Observatory, H = 64.352133°,
    /// δ = −6°43′11.61″, φ = +38°55′17″ → A = 68.0337° (from the south), h = 15.1249°.
    #[test]
    fn altitude_azimuth_matches_meeus_example_13b() {
        let (alt, az) = hadec_to_altaz(64.352_133, dms(-6.0, 43.0, 11.61), dms(38.0, 55.0, 17.0));
        assert!((alt - 15.1249).abs() < 1e-4, "{alt}");
        // Meeus counts azimuth from the south; ours from the north.
        assert!((az - (68.0337 + 180.0)).abs() < 1e-4, "{az}");
        let (ha, dec) = altaz_to_hadec(alt, az, dms(38.0, 55.0, 17.0));
        assert!((ha - 64.352_133).abs() < 1e-9 && (dec - dms(-6.0, 43.0, 11.61)).abs() < 1e-9);
    }

    /// Meeus example 23.a: the apparent place of θ Persei on 2028 November 13.19 TD (JDE
    /// 2462088.69): α0 = 2h44m11.986s, δ0 = +49°13′42.48″, μα = +0.03425 s/yr, μδ = −0.0895″/yr
    /// → α = 2h46m14.390s, δ = +49°21′07.45″. Meeus' series are truncated and FK5-based, so
    /// agreement to a fraction of an arcsecond is what the comparison can show.
    #[test]
    fn apparent_place_matches_meeus_example_23a() {
        let dec0 = dms(49.0, 13.0, 42.48);
        let star = Star {
            pm_ra_cosdec_mas_yr: 0.034_25 * 15.0 * 1000.0 * dec0.to_radians().cos(),
            pm_dec_mas_yr: -89.5,
            ..Star::at(hms(2.0, 44.0, 11.986), dec0)
        };
        let (ra, dec) = apparent_place_tt((2_462_088.69, 0.0), &star);
        let dra = (ra - hms(2.0, 46.0, 14.390)) * 15.0 * 3600.0 * dec.to_radians().cos();
        let ddec = (dec - dms(49.0, 21.0, 7.45)) * 3600.0;
        assert!(
            dra.abs() < 0.5 && ddec.abs() < 0.5,
            "Δα cosδ = {dra:.3}″, Δδ = {ddec:.3}″"
        );
    }

    #[test]
    fn observed_place_is_consistent_and_refraction_lifts_stars() {
        let site = Site::bogota();
        let utc = Utc::parse_rfc3339("2026-12-12T03:00:00Z").expect("time");
        // Sirius (Hipparcos): 6h45m08.917s, −16°42′58.02″.
        let sirius = Star::at(hms(6.0, 45.0, 8.917), dms(-16.0, 42.0, 58.02));
        let o = observe(&site, utc, &sirius).expect("observe");
        // Hour angle ≈ LST − RA (diurnal aberration and parallax are below 1″ here).
        let ha = wrap180((o.lst_h - o.ra_app_h) * 15.0);
        assert!(
            (ha - o.ha_h * 15.0).abs() * 3600.0 < 1.0,
            "{ha} vs {}",
            o.ha_h * 15.0
        );
        let (alt, az) = hadec_to_altaz(o.ha_h * 15.0, o.dec_obs_deg, site.latitude_deg);
        assert!((alt - o.alt_deg).abs() < 1e-6 && (az - o.az_deg).abs() < 1e-6);
        // With air: refraction of ≈ 58″·tan z at 1010 hPa, 10 °C (Allen), here at z = 90° − alt.
        let air = Site {
            pressure_hpa: 1010.0,
            temperature_c: 10.0,
            relative_humidity: 0.0,
            ..site
        };
        let r = observe(&air, utc, &sirius).expect("observe");
        let lift = (r.alt_deg - o.alt_deg) * 3600.0;
        let expect = 58.3 * (90.0 - o.alt_deg).to_radians().tan();
        assert!(
            o.alt_deg > 20.0 && (lift - expect).abs() < 0.05 * expect,
            "{lift} vs {expect}"
        );
    }

    #[test]
    fn times_parse_and_bad_input_is_refused() {
        let z = Utc::parse_rfc3339("2026-12-12T03:00:00Z").expect("utc");
        let off = Utc::parse_rfc3339("2026-12-11T22:00:00-05:00").expect("offset");
        assert!(((z.jd1 + z.jd2) - (off.jd1 + off.jd2)).abs() < 1e-9);
        let frac = Utc::parse_rfc3339("2026-12-12T03:00:00.5Z").expect("fraction");
        assert!(((frac.jd2 - z.jd2) * 86_400.0 - 0.5).abs() < 1e-6);
        for bad in [
            "2026-12-12",
            "2026-13-01T00:00:00Z",
            "2026-12-12T25:00:00Z",
            "noon",
            "2026-12-12T03:00:00+5",
        ] {
            assert!(Utc::parse_rfc3339(bad).is_err(), "{bad}");
        }
        assert!(Star::at(25.0, 0.0).validate().is_err());
        assert!(Star::at(1.0, 91.0).validate().is_err());
        assert!(
            Site {
                latitude_deg: f64::NAN,
                ..Site::bogota()
            }
            .validate()
            .is_err()
        );
    }

    #[test]
    fn observed_back_to_icrs_round_trips() {
        // With refraction (the observatory's 750 hPa), where SOFA's own inverse is approximate.
        let site = Site {
            pressure_hpa: 750.0,
            ..Site::bogota()
        };
        let utc = Utc::parse_rfc3339("2026-12-12T03:00:00Z").expect("utc");
        // Down to the horizon: 3° high near the pole, 0.4° on the equator.
        let (_, _, lst) = sidereal_time(&site, utc).expect("LST");
        for (ra, dec) in [
            (5.919_529, 7.407_064),
            (18.0, -40.0),
            (2.5, 60.0),
            ((lst + 9.0).rem_euclid(24.0), 87.5),
            ((lst - 6.0).rem_euclid(24.0), 1.0),
        ] {
            let star = Star::at(ra, dec);
            let (ha, d) = observed_hadec(&site, utc, &star).expect("observe");
            let (r2, d2) = icrs_of_observed(&site, utc, ha, d).expect("inverse");
            let (r1, d1) = icrs_of_observed_sofa(&site, utc, ha, d).expect("SOFA's inverse");
            let off =
                |r: f64, dd: f64| crate::mount::separation_arcsec((r * 15.0, dd), (ra * 15.0, dec));
            let alt = observe(&site, utc, &star).expect("observe").alt_deg;
            eprintln!(
                "{ra:.3} h {dec}° at {alt:.1}°: round trip {:.5}″ (SOFA's atoc13 alone {:.2}″)",
                off(r2, d2),
                off(r1, d1)
            );
            assert!(off(r2, d2) < 0.001, "{ra} {dec} at {alt}° → {r2} {d2}");
        }
    }
}
