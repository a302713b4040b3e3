//! What the mount follows on the sky: the target, the rates it moves at against the stars
//! (the tracking mode, custom rates, rate offsets) and its observed place at any instant.
//! No clock of its own: each call gives the instant and how to turn it into UTC.

use torus_control::astro::{self, Site, Star, Utc};
use torus_control::kinematics::wrap180;
use torus_protocol::can::TrackMode;
use torus_protocol::telescope::rate;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Target {
    /// A catalogue place, drifting at (rate − sidereal) for non-sidereal rates.
    Place { star: Star, since: f64 },
    /// Wherever the mount pointed when tracking started (HA, Dec at `since`).
    Here { ha: f64, dec: f64, since: f64 },
    /// A fixed hour angle and declination (an alt/az slew): not tracked.
    Fixed { ha: f64, dec: f64 },
}

/// The target and its rates.
#[derive(Debug, Clone)]
pub(super) struct SkyTarget {
    target: Option<Target>,
    mode: TrackMode,
    /// Track custom's own rates (″/s), and the rate offsets on top of any tracking rate.
    custom: (f64, f64),
    offsets: [f64; 2],
    /// What follows from the three: ″/s of RA (sidereal = no drift against the stars) and of
    /// Dec.
    ra_rate: f64,
    dec_rate: f64,
    /// Observed (HA, Dec) of a catalogue target at whole seconds, for interpolation.
    cache: [Option<(i64, (f64, f64))>; 2],
}

/// A place tracked at `ra_rate` (″/s of RA; sidereal = no drift) and `dec_rate` (″/s) moves
/// against the stars; where it is `dt` seconds on.
fn drift(star: &Star, ra_rate: f64, dec_rate: f64, dt: f64) -> Star {
    Star {
        ra_h: (star.ra_h + (rate::SIDEREAL - ra_rate) * dt / 15.0 / 3600.0).rem_euclid(24.0),
        dec_deg: (star.dec_deg + dec_rate * dt / 3600.0).clamp(-90.0, 90.0),
        ..*star
    }
}

impl Default for SkyTarget {
    /// No target; sidereal tracking selected.
    fn default() -> Self {
        Self {
            target: None,
            mode: TrackMode::Sidereal,
            custom: (rate::SIDEREAL, 0.0),
            offsets: [0.0; 2],
            ra_rate: rate::SIDEREAL,
            dec_rate: 0.0,
            cache: [None; 2],
        }
    }
}

impl SkyTarget {
    pub(super) fn get(&self) -> Option<Target> {
        self.target
    }

    pub(super) fn set(&mut self, target: Option<Target>) {
        self.target = target;
        self.cache = [None; 2];
    }

    pub(super) fn mode(&self) -> TrackMode {
        self.mode
    }

    /// The rate offset of axis `i` (0: RA, 1: Dec), ″/s.
    pub(super) fn offset(&self, i: usize) -> f64 {
        self.offsets[i]
    }

    /// ″/s of RA the target moves at (sidereal: fixed on the sky).
    pub(super) fn ra_rate(&self) -> f64 {
        self.ra_rate
    }

    /// Select a tracking mode (with custom's rates, ″/s), from `t` on: the target goes on
    /// from where it is at `t`.
    pub(super) fn set_mode(&mut self, t: f64, mode: TrackMode, custom: (f64, f64)) {
        self.reanchor_place(t);
        self.mode = mode;
        self.custom = custom;
        self.apply_rates();
    }

    /// Set the rate offset of axis `i` from `t` on.
    pub(super) fn set_offset(&mut self, t: f64, i: usize, v: f64) {
        self.reanchor_place(t);
        self.offsets[i] = v;
        self.apply_rates();
    }

    /// The observed places computed so far no longer hold (the site or the clock changed).
    pub(super) fn forget_places(&mut self) {
        self.cache = [None; 2];
    }

    /// The rates the target moves at: the tracking mode's (or the custom ones) with the rate
    /// offsets on top (a positive RA offset moves the target to larger RA).
    fn apply_rates(&mut self) {
        let on = self.mode != TrackMode::Off;
        let custom_dec = if self.mode == TrackMode::Custom {
            self.custom.1
        } else {
            0.0
        };
        let (ra_off, dec_off) = if on {
            (self.offsets[0], self.offsets[1])
        } else {
            (0.0, 0.0)
        };
        self.ra_rate = self.mode.ra_rate_arcsec_s().unwrap_or(self.custom.0) - ra_off;
        self.dec_rate = custom_dec + dec_off;
        self.cache = [None; 2];
    }

    /// A drifting catalogue place re-anchored at `t` (before its rates change).
    fn reanchor_place(&mut self, t: f64) {
        if let Some(Target::Place { star, since }) = self.target {
            self.target = Some(Target::Place {
                star: drift(&star, self.ra_rate, self.dec_rate, t - since),
                since: t,
            });
        }
        self.cache = [None; 2];
    }

    /// The target's ICRS place at `t`, if it is a catalogue place.
    pub(super) fn place(&self, t: f64) -> Option<(f64, f64)> {
        match self.target {
            Some(Target::Place { star, since }) => {
                let d = drift(&star, self.ra_rate, self.dec_rate, t - since);
                Some((d.ra_h, d.dec_deg))
            }
            _ => None,
        }
    }

    /// The target's observed (HA deg, Dec deg) at `t` from `site`, `utc_at` giving the UTC of
    /// an instant.
    pub(super) fn hadec(
        &mut self,
        t: f64,
        site: &Site,
        utc_at: impl Fn(f64) -> Option<Utc>,
    ) -> Result<(f64, f64), String> {
        match self.target {
            Some(Target::Place { star, since }) => self.place_hadec(&star, since, t, site, utc_at),
            Some(Target::Here { ha, dec, since }) => {
                let dt = t - since;
                Ok((
                    wrap180(ha + self.ra_rate * dt / 3600.0),
                    (dec + self.dec_rate * dt / 3600.0).clamp(-90.0, 90.0),
                ))
            }
            Some(Target::Fixed { ha, dec }) => Ok((ha, dec)),
            None => Err("no target".into()),
        }
    }

    /// Observed (HA, Dec) of a catalogue place at `t`, interpolated between whole seconds (HA
    /// moves 15″/s; the curvature over a second is far below a milliarcsecond).
    fn place_hadec(
        &mut self,
        star: &Star,
        since: f64,
        t: f64,
        site: &Site,
        utc_at: impl Fn(f64) -> Option<Utc>,
    ) -> Result<(f64, f64), String> {
        let k = t.floor() as i64;
        let (ra_rate, dec_rate) = (self.ra_rate, self.dec_rate);
        let mut at = |slot: usize, sec: i64| -> Result<(f64, f64), String> {
            if let Some((s, v)) = self.cache[slot]
                && s == sec
            {
                return Ok(v);
            }
            let utc = utc_at(sec as f64).ok_or("no time reference yet")?;
            // Non-sidereal rates: the place drifts against the stars.
            let drifted = drift(star, ra_rate, dec_rate, sec as f64 - since);
            let v = astro::observed_hadec(site, utc, &drifted).map_err(|e| e.to_string())?;
            self.cache[slot] = Some((sec, v));
            Ok(v)
        };
        // Slots alternate by parity so consecutive seconds reuse each other's value.
        let a = at((k.rem_euclid(2)) as usize, k)?;
        let b = at(((k + 1).rem_euclid(2)) as usize, k + 1)?;
        let f = t - k as f64;
        let dha = wrap180(b.0 - a.0);
        Ok((wrap180(a.0 + f * dha), a.1 + f * (b.1 - a.1)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn site() -> Site {
        torus_control::paper::site()
    }

    fn clock(t: f64) -> Option<Utc> {
        Utc::from_unix(1_797_523_200.0)
            .ok()
            .map(|u| u.plus_seconds(t))
    }

    fn vega() -> Star {
        Star::at(18.6156, 38.7837)
    }

    #[test]
    fn a_star_at_sidereal_rate_is_where_sofa_puts_it_between_the_seconds() {
        let mut s = SkyTarget::default();
        s.set(Some(Target::Place {
            star: vega(),
            since: 0.0,
        }));
        for t in [0.0, 0.25, 17.5, 3599.9] {
            let (ha, dec) = s.hadec(t, &site(), clock).expect("place");
            let want =
                astro::observed_hadec(&site(), clock(t).expect("utc"), &vega()).expect("sofa");
            assert!((wrap180(ha - want.0)).abs() * 3600.0 < 0.001, "HA at {t}");
            assert!((dec - want.1).abs() * 3600.0 < 0.001, "Dec at {t}");
        }
    }

    #[test]
    fn a_rate_offset_moves_the_target_by_its_rate_and_a_change_goes_on_from_where_it_is() {
        let mut s = SkyTarget::default();
        s.set(Some(Target::Here {
            ha: 10.0,
            dec: 20.0,
            since: 0.0,
        }));
        // Sidereal: the hour angle grows 15.04″/s, the declination stays.
        let (ha, dec) = s.hadec(100.0, &site(), clock).expect("here");
        assert!((ha - (10.0 + rate::SIDEREAL * 100.0 / 3600.0)).abs() < 1e-12);
        assert_eq!(dec, 20.0);
        // +40″/s in Dec from t = 100 on (a Here target moves at the rates from `since`: the
        // coordinator re-anchors it, with guiding, before a change).
        s.set(Some(Target::Here {
            ha,
            dec,
            since: 100.0,
        }));
        s.set_offset(100.0, 1, 40.0);
        let (_, dec) = s.hadec(110.0, &site(), clock).expect("here");
        assert!((dec - (20.0 + 400.0 / 3600.0)).abs() < 1e-12, "{dec}");
    }

    #[test]
    fn a_catalogue_place_at_lunar_rate_drifts_and_keeps_its_place_when_the_rate_changes() {
        let mut s = SkyTarget::default();
        s.set(Some(Target::Place {
            star: vega(),
            since: 0.0,
        }));
        s.set_mode(0.0, TrackMode::Lunar, (0.0, 0.0));
        let lunar = TrackMode::Lunar.ra_rate_arcsec_s().expect("a rate");
        let (ra_h, _) = s.place(3600.0).expect("place");
        let moved_s = (ra_h - vega().ra_h) * 3600.0;
        let want_s = (rate::SIDEREAL - lunar) * 3600.0 / 15.0;
        assert!(
            (moved_s - want_s).abs() < 1e-6,
            "{moved_s} s of RA, want {want_s}"
        );
        // Back to sidereal at t = 3600: the place stays where it had drifted to.
        let before = s.place(3600.0);
        s.set_mode(3600.0, TrackMode::Sidereal, (0.0, 0.0));
        assert_eq!(s.place(3600.0), before);
        assert_eq!(s.place(7200.0), before, "sidereal: fixed on the sky");
    }

    #[test]
    fn tracking_off_drops_the_offsets_and_custom_takes_its_own_rates() {
        let mut s = SkyTarget::default();
        s.set_offset(0.0, 0, 2.0);
        assert_eq!(s.ra_rate(), rate::SIDEREAL - 2.0);
        s.set_mode(0.0, TrackMode::Off, (0.0, 0.0));
        assert_eq!(s.ra_rate(), 0.0);
        s.set_mode(0.0, TrackMode::Custom, (10.0, 3.0));
        assert_eq!((s.ra_rate, s.dec_rate), (10.0 - 2.0, 3.0));
        assert!(s.hadec(0.0, &site(), clock).is_err(), "no target");
    }
}
