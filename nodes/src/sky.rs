//! The simulated sky: where the simulated tube truly points, and a plate solve of it. The
//! simulator stands in for the camera and its plate solver, so the observing workflow — GOTO,
//! solve, sync, GOTO again — runs against the simulated telescope as against a real one.
//!
//! The plant's shafts stand where the controllers drove them; the mount's mechanical truth
//! (its pointing errors, the TPOINT terms) says where the tube then points. A real mount has no
//! such thing to ask: this is served only where a plant is simulated.

use std::time::SystemTime;

use torus_control::astro::{self, Site, Utc};
use torus_control::mount::MountFrame;
use torus_control::noise::Gaussian;
use torus_control::pointing::PointingTerms;
use torus_protocol::remote::{PlateSolveMsg, VERSION};

use crate::mount::MountClock;
use crate::plant::{SharedPlant, lock};

pub struct PlateSolver {
    pub plant: SharedPlant,
    pub frame: MountFrame,
    /// The simulated mount's pointing errors.
    pub truth: PointingTerms,
    pub site: Site,
    /// The mount node's clock, so that the solve's instant is the mount's.
    pub clock: MountClock,
    pub period_s: f64,
    /// σ per axis on the sky, arcsec.
    pub sigma_arcsec: f64,
    /// The solver's noise (seeded from the configuration: repeatable).
    pub noise: Gaussian,
}

impl PlateSolver {
    /// Where the tube points now (`wall`: the system clock, for a real-time mount clock).
    pub fn solve(&mut self, wall: SystemTime) -> Result<PlateSolveMsg, String> {
        let (shafts, cycle) = {
            let p = lock(&self.plant);
            let ra = p.truth(0).ok_or("no ascension axis in the plant")?;
            let dec = p.truth(1).ok_or("no declination axis in the plant")?;
            (self.frame.axes([ra.0, dec.0]), p.cycle(0).unwrap_or(0))
        };
        let utc = match self.clock {
            MountClock::Simulated { epoch } => epoch.plus_seconds(f64::from(cycle) * self.period_s),
            MountClock::System => {
                let s = wall
                    .duration_since(SystemTime::UNIX_EPOCH)
                    .map_err(|e| e.to_string())?
                    .as_secs_f64();
                Utc::from_unix(s).map_err(|e| e.to_string())?
            }
        };
        let (ha, dec, _) = self
            .truth
            .to_ideal(shafts, self.site.latitude_deg)
            .to_hadec();
        let (ra_h, dec_deg) =
            astro::icrs_of_observed(&self.site, utc, ha, dec).map_err(|e| e.to_string())?;
        let (ex, ey) = (self.noise.sample(), self.noise.sample());
        let s = self.sigma_arcsec / 3600.0;
        let cd = dec_deg.to_radians().cos().max(1e-6);
        Ok(PlateSolveMsg {
            version: VERSION,
            utc_unix_s: utc.unix_seconds(),
            ra_h: (ra_h + ex * s / cd / 15.0).rem_euclid(24.0),
            dec_deg: (dec_deg + ey * s).clamp(-90.0, 90.0),
            sigma_arcsec: self.sigma_arcsec,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use torus_control::axis::{Axis, AxisModel};
    use torus_control::mount::{AxisAngles, PierSide};
    use torus_control::plant::MeasurementConfig;

    fn solver(truth: PointingTerms, sigma: f64) -> PlateSolver {
        let plant = crate::plant::PlantSim::new(
            [
                AxisModel::paper(Axis::Ascension),
                AxisModel::paper(Axis::Declination),
            ],
            0.01,
            1,
            350_000.0,
            MeasurementConfig::default(),
        )
        .expect("plant")
        .shared();
        PlateSolver {
            plant,
            frame: MountFrame { park: [0.0, 0.0] },
            truth,
            site: Site::bogota(),
            clock: MountClock::Simulated {
                epoch: Utc::parse_rfc3339("2026-12-12T03:00:00Z").expect("epoch"),
            },
            period_s: 0.01,
            sigma_arcsec: sigma,
            noise: Gaussian::new(1),
        }
    }

    #[test]
    fn a_perfect_mount_is_solved_where_its_axes_point_and_errors_move_the_solve() {
        let wall = SystemTime::UNIX_EPOCH;
        // Park frame zero: the axes at (0, 0) point at HA 90°, Dec 0 (pier side east).
        let mut s = solver(PointingTerms::default(), 0.0);
        let m = s.solve(wall).expect("solve");
        let utc = Utc::parse_rfc3339("2026-12-12T03:00:00Z").expect("epoch");
        let (ha, dec) =
            astro::observed_hadec(&Site::bogota(), utc, &astro::Star::at(m.ra_h, m.dec_deg))
                .expect("observe");
        let (h0, d0, side) = AxisAngles {
            ra_deg: 0.0,
            dec_deg: 0.0,
        }
        .to_hadec();
        assert_eq!(side, PierSide::East);
        assert!((ha - h0).abs() * 3600.0 < 0.1 && (dec - d0).abs() * 3600.0 < 0.1);
        // An index error of 10′ in Dec moves the solve by 10′.
        let mut e = solver(
            PointingTerms {
                id: 600.0,
                ..Default::default()
            },
            0.0,
        );
        let m2 = e.solve(wall).expect("solve");
        assert!(
            ((m2.dec_deg - m.dec_deg).abs() * 3600.0 - 600.0).abs() < 1.0,
            "{m2:?}"
        );
        // Noise: about σ, and repeatable from the seed.
        let mut n = solver(PointingTerms::default(), 1.0);
        let d: Vec<f64> = (0..400)
            .map(|_| (n.solve(wall).expect("solve").dec_deg - m.dec_deg) * 3600.0)
            .collect();
        let rms = (d.iter().map(|x| x * x).sum::<f64>() / d.len() as f64).sqrt();
        assert!((0.8..1.2).contains(&rms), "σ {rms}");
    }
}
