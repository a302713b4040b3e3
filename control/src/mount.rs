//! The German equatorial mount as a pointing machine: mechanical axis angles, pier side and the
//! meridian-flip rule, the working area every target must lie in, and slew profiles.
//!
//! Mechanical convention (what the axis controllers' position loops hold, after the park
//! offset of [`MountFrame`]):
//! * RA axis angle `ra_deg`: 0 with the counterweight straight down, positive in the sense
//!   the sky turns (increasing hour angle), so sidereal tracking is a positive velocity.
//! * Dec axis angle `dec_deg`: equal to the declination pointed at on pier side East, and to
//!   180° − declination on pier side West (wrapped into (−180°, 180°]).
//! * Pier side (ASCOM's names): East = the tube on the east side of the pier, looking west
//!   (hour angle ≥ 0 normally); West = on the west side, looking east.
//!   East: HA = ra + 90°, δ = dec.   West: HA = ra − 90°, δ = 180° − dec.
//! * Park, the paper's position: RA 0°, Dec −90° — counterweight down, tube along the polar
//!   axis at the south celestial pole.
//! * The paper's joints: θ1 = −90° − ra, θ2 = 90° − dec (tests tie this to SOFA's hd2ae).

use serde::{Deserialize, Serialize};

use crate::kinematics::{self, JointAngles, MountGeometry, wrap180};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PierSide {
    East,
    West,
}

impl PierSide {
    pub fn name(self) -> &'static str {
        match self {
            PierSide::East => "east",
            PierSide::West => "west",
        }
    }
}

/// Mechanical axis angles, deg.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisAngles {
    pub ra_deg: f64,
    pub dec_deg: f64,
}

impl AxisAngles {
    pub fn from_hadec(ha_deg: f64, dec_deg: f64, side: PierSide) -> Self {
        match side {
            PierSide::East => Self {
                ra_deg: wrap180(ha_deg - 90.0),
                dec_deg,
            },
            PierSide::West => Self {
                ra_deg: wrap180(ha_deg + 90.0),
                dec_deg: wrap180(180.0 - dec_deg),
            },
        }
    }

    /// (hour angle deg in (−180, 180], declination deg, pier side).
    pub fn to_hadec(self) -> (f64, f64, PierSide) {
        if self.dec_deg.abs() <= 90.0 {
            (wrap180(self.ra_deg + 90.0), self.dec_deg, PierSide::East)
        } else {
            (
                wrap180(self.ra_deg - 90.0),
                wrap180(180.0 - self.dec_deg),
                PierSide::West,
            )
        }
    }

    pub fn joints(self) -> JointAngles {
        JointAngles {
            theta1_deg: wrap180(-90.0 - self.ra_deg),
            theta2_deg: wrap180(90.0 - self.dec_deg),
        }
    }

    pub fn from_joints(q: JointAngles) -> Self {
        Self {
            ra_deg: wrap180(-90.0 - q.theta1_deg),
            dec_deg: wrap180(90.0 - q.theta2_deg),
        }
    }
}

/// Great-circle separation of two (HA, Dec) directions, arcsec.
pub fn separation_arcsec(a: (f64, f64), b: (f64, f64)) -> f64 {
    let (h1, d1) = (a.0.to_radians(), a.1.to_radians());
    let (h2, d2) = (b.0.to_radians(), b.1.to_radians());
    // Haversine: well conditioned for the sub-arcsecond errors tracking cares about.
    let s = ((d2 - d1) / 2.0).sin().powi(2) + d1.cos() * d2.cos() * ((h2 - h1) / 2.0).sin().powi(2);
    (2.0 * s.sqrt().min(1.0).asin()).to_degrees() * 3600.0
}

/// A forbidden box in axis-angle space (config `[[mount.zones]]`), for what the geometric
/// model does not cover (cables, a dome strut).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisZone {
    pub name: String,
    pub ra_deg: [f64; 2],
    pub dec_deg: [f64; 2],
}

/// The pier: a vertical cylinder under the mount head (axis through the origin).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pier {
    pub radius_m: f64,
    /// Height of the pier's top relative to the axes' intersection (negative: below it), m.
    pub top_m: f64,
}

/// Everything a target must satisfy (config `[mount]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkingArea {
    pub geometry: MountGeometry,
    pub ra_range_deg: [f64; 2],
    pub dec_range_deg: [f64; 2],
    /// Lowest altitude the tube may point at, deg.
    pub horizon_deg: f64,
    /// How far past the meridian (hour angle, deg) pier side West may track before flipping.
    pub flip_limit_deg: f64,
    pub pier: Pier,
    #[serde(default)]
    pub zones: Vec<AxisZone>,
}

/// Why a pose or target is refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    BelowHorizon,
    Collision,
    AxisRange,
    InvalidTarget,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Refused {
    pub code: Refusal,
    pub reason: String,
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)
    }
}

fn refuse<T>(code: Refusal, reason: String) -> Result<T, Refused> {
    Err(Refused { code, reason })
}

impl WorkingArea {
    /// The cells of sky above the horizon limit that the mount cannot reach (on the pier side it
    /// would choose): centres `[alt, az]` (deg) of alt/az cells `step_deg` on a side, for the
    /// dashboard to shade on its chart.
    pub fn unreachable_sky(&self, step_deg: f64) -> Vec<[f64; 2]> {
        let lat = 90.0 - self.geometry.alpha_deg;
        let mut cells = Vec::new();
        let mut alt = self.horizon_deg + step_deg / 2.0;
        while alt < 90.0 {
            let mut az = step_deg / 2.0;
            while az < 360.0 {
                let (ha, dec) = crate::astro::altaz_to_hadec(alt, az, lat);
                if self.pose_for(ha, dec, None).is_err() {
                    cells.push([alt, az]);
                }
                az += step_deg;
            }
            alt += step_deg;
        }
        cells
    }

    pub fn validate(&self) -> Result<(), String> {
        self.geometry.validate().map_err(|e| e.to_string())?;
        let range = |what: &str, r: [f64; 2], lo: f64, hi: f64| {
            if r.iter().all(|v| v.is_finite()) && lo <= r[0] && r[0] < r[1] && r[1] <= hi {
                Ok(())
            } else {
                Err(format!(
                    "mount.{what} = {r:?} must be increasing within [{lo}, {hi}]"
                ))
            }
        };
        range("ra_range_deg", self.ra_range_deg, -180.0, 180.0)?;
        range("dec_range_deg", self.dec_range_deg, -180.0, 180.0)?;
        if !(self.horizon_deg.is_finite() && (-10.0..=60.0).contains(&self.horizon_deg)) {
            return Err(format!(
                "mount.horizon_deg = {} must be in [-10, 60]",
                self.horizon_deg
            ));
        }
        if !(self.flip_limit_deg.is_finite() && (0.0..=30.0).contains(&self.flip_limit_deg)) {
            return Err(format!(
                "mount.flip_limit_deg = {} must be in [0, 30]",
                self.flip_limit_deg
            ));
        }
        if !(self.pier.radius_m.is_finite()
            && self.pier.radius_m >= 0.0
            && self.pier.top_m.is_finite())
        {
            return Err(format!(
                "mount.pier = {:?} must be finite, radius ≥ 0",
                self.pier
            ));
        }
        for z in &self.zones {
            range(
                &format!("zones[{}].ra_deg", z.name),
                z.ra_deg,
                -180.0,
                180.0,
            )?;
            range(
                &format!("zones[{}].dec_deg", z.name),
                z.dec_deg,
                -180.0,
                180.0,
            )?;
        }
        Ok(())
    }

    /// Altitude and azimuth the tube points at (from the kinematics, so with the mount's own α).
    pub fn altaz(&self, a: AxisAngles) -> (f64, f64) {
        let d = kinematics::tube_direction(&self.geometry, a.joints());
        let alt = d[2].clamp(-1.0, 1.0).asin().to_degrees();
        let az = d[0].atan2(d[1]).to_degrees().rem_euclid(360.0);
        (alt, az)
    }

    /// Hour angle and declination (deg) of an altitude and azimuth (north = 0°, east = 90°),
    /// for the polar axis this mount has (latitude = 90° − α): the inverse of [`Self::altaz`].
    pub fn hadec_of_altaz(&self, alt_deg: f64, az_deg: f64) -> (f64, f64) {
        let lat = (90.0 - self.geometry.alpha_deg).to_radians();
        let (a, z) = (alt_deg.to_radians(), az_deg.to_radians());
        let dec = (lat.sin() * a.sin() + lat.cos() * a.cos() * z.cos())
            .clamp(-1.0, 1.0)
            .asin();
        let ha = (-a.cos() * z.sin()).atan2(lat.cos() * a.sin() - lat.sin() * a.cos() * z.cos());
        (wrap180(ha.to_degrees()), dec.to_degrees())
    }

    /// Pose checks without the horizon: axis ranges, configured zones, tube against the pier.
    pub fn check_pose(&self, a: AxisAngles) -> Result<(), Refused> {
        if !(a.ra_deg.is_finite() && a.dec_deg.is_finite()) {
            return refuse(
                Refusal::InvalidTarget,
                format!("axis angles {a:?} are not finite"),
            );
        }
        let [rl, rh] = self.ra_range_deg;
        if a.ra_deg < rl || a.ra_deg > rh {
            return refuse(
                Refusal::AxisRange,
                format!(
                    "RA axis {:.2}° is outside its range [{rl}, {rh}]°",
                    a.ra_deg
                ),
            );
        }
        let [dl, dh] = self.dec_range_deg;
        if a.dec_deg < dl || a.dec_deg > dh {
            return refuse(
                Refusal::AxisRange,
                format!(
                    "Dec axis {:.2}° is outside its range [{dl}, {dh}]°",
                    a.dec_deg
                ),
            );
        }
        for z in &self.zones {
            if (z.ra_deg[0]..=z.ra_deg[1]).contains(&a.ra_deg)
                && (z.dec_deg[0]..=z.dec_deg[1]).contains(&a.dec_deg)
            {
                return refuse(
                    Refusal::Collision,
                    format!(
                        "axes ({:.2}°, {:.2}°) are in the collision zone {:?}",
                        a.ra_deg, a.dec_deg, z.name
                    ),
                );
            }
        }
        // The tube, from its back end to its front end, must stay out of the pier.
        let q = a.joints();
        let (o, d) = (
            kinematics::tube_pivot(&self.geometry, q),
            kinematics::tube_direction(&self.geometry, q),
        );
        let (rear, front) = (-self.geometry.rear_m, self.geometry.l2_m);
        for i in 0..=32 {
            let t = rear + (front - rear) * f64::from(i) / 32.0;
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let r = self.geometry.tube_radius_m;
            if p[2] <= self.pier.top_m + r && p[0].hypot(p[1]) <= self.pier.radius_m + r {
                return refuse(
                    Refusal::Collision,
                    format!(
                        "the tube would hit the pier at axes ({:.2}°, {:.2}°): its {} end reaches ({:.2}, {:.2}, {:.2}) m",
                        a.ra_deg,
                        a.dec_deg,
                        if t < 0.0 { "back" } else { "front" },
                        p[0],
                        p[1],
                        p[2]
                    ),
                );
            }
        }
        Ok(())
    }

    /// A sky target: the pose checks and the horizon.
    pub fn check_target(&self, a: AxisAngles) -> Result<(), Refused> {
        self.check_pose(a)?;
        let (alt, az) = self.altaz(a);
        if alt < self.horizon_deg {
            return refuse(
                Refusal::BelowHorizon,
                format!(
                    "target at altitude {alt:.2}° (azimuth {az:.1}°) is below the {}° horizon limit",
                    self.horizon_deg
                ),
            );
        }
        Ok(())
    }

    /// A manual move from `from` on to `to` may go on: `to` is a target pose (clear of the
    /// pier, the zones and the ranges, above the horizon limit) — or `from` is below the limit
    /// (at park or home) and `to` no lower: a move that raises the tube is the way out from
    /// below the horizon, one that lowers it is not.
    pub fn check_move(&self, from: AxisAngles, to: AxisAngles) -> Result<(), Refused> {
        match self.check_target(to) {
            Err(e) if e.code == Refusal::BelowHorizon => {
                let (from_alt, _) = self.altaz(from);
                let (to_alt, _) = self.altaz(to);
                if from_alt < self.horizon_deg && to_alt >= from_alt {
                    Ok(())
                } else {
                    Err(e)
                }
            }
            other => other,
        }
    }

    /// Every pose along the straight axis-space path from `a` to `b` (sampled every 0.5°)
    /// clears the pier, zones and ranges.
    pub fn check_path(&self, a: AxisAngles, b: AxisAngles) -> Result<(), Refused> {
        let span = (b.ra_deg - a.ra_deg)
            .abs()
            .max((b.dec_deg - a.dec_deg).abs());
        let n = (span / 0.5).ceil().max(1.0) as u32;
        for i in 0..=n {
            let s = f64::from(i) / f64::from(n);
            self.check_pose(AxisAngles {
                ra_deg: a.ra_deg + s * (b.ra_deg - a.ra_deg),
                dec_deg: a.dec_deg + s * (b.dec_deg - a.dec_deg),
            })?;
        }
        Ok(())
    }

    /// The pier side for a target at hour angle `ha_deg`: West (looking east) before the
    /// meridian, East after it; a mount already on West keeps it until `flip_limit_deg` past.
    pub fn pier_side_for(&self, ha_deg: f64, current: Option<PierSide>) -> PierSide {
        let ha = wrap180(ha_deg);
        match current {
            Some(PierSide::West) if (0.0..=self.flip_limit_deg).contains(&ha) => PierSide::West,
            _ if ha < 0.0 => PierSide::West,
            _ => PierSide::East,
        }
    }

    /// Axis angles for a target at (HA, Dec) and the pier side they use, or why not.
    pub fn pose_for(
        &self,
        ha_deg: f64,
        dec_deg: f64,
        current: Option<PierSide>,
    ) -> Result<(AxisAngles, PierSide), Refused> {
        if !(ha_deg.is_finite() && dec_deg.is_finite() && (-90.0..=90.0).contains(&dec_deg)) {
            return refuse(
                Refusal::InvalidTarget,
                format!("target HA {ha_deg}°, Dec {dec_deg}° is invalid"),
            );
        }
        let side = self.pier_side_for(ha_deg, current);
        let a = AxisAngles::from_hadec(ha_deg, dec_deg, side);
        match self.check_target(a) {
            Ok(()) => Ok((a, side)),
            // Near the meridian the other side may be fine where this one is not.
            Err(e) if wrap180(ha_deg).abs() <= self.flip_limit_deg => {
                let other = if side == PierSide::East {
                    PierSide::West
                } else {
                    PierSide::East
                };
                let b = AxisAngles::from_hadec(ha_deg, dec_deg, other);
                self.check_target(b).map(|_| (b, other)).map_err(|_| e)
            }
            Err(e) => Err(e),
        }
    }
}

/// Encoder positions (what the axis loops see, zero at power-up in park) ↔ axis angles.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountFrame {
    /// Axis angles at power-up (the park position: incremental encoders count from here).
    pub park: [f64; 2],
}

impl MountFrame {
    pub fn axes(&self, loop_pos: [f64; 2]) -> AxisAngles {
        AxisAngles {
            ra_deg: self.park[0] + loop_pos[0],
            dec_deg: self.park[1] + loop_pos[1],
        }
    }

    pub fn loop_positions(&self, a: AxisAngles) -> [f64; 2] {
        [a.ra_deg - self.park[0], a.dec_deg - self.park[1]]
    }
}

/// A trapezoidal (or triangular) velocity profile from rest to rest, one axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trapezoid {
    pub from: f64,
    pub to: f64,
    pub v: f64,
    pub a: f64,
    t_acc: f64,
    t_flat: f64,
}

impl Trapezoid {
    /// Fastest profile within `v_max`, `a_max`.
    pub fn new(from: f64, to: f64, v_max: f64, a_max: f64) -> Self {
        let d = (to - from).abs();
        let (v, t_acc, t_flat) = if d * a_max >= v_max * v_max {
            (v_max, v_max / a_max, d / v_max - v_max / a_max)
        } else {
            let v = (d * a_max).sqrt();
            (v, v / a_max, 0.0)
        };
        Self {
            from,
            to,
            v,
            a: a_max,
            t_acc,
            t_flat,
        }
    }

    pub fn duration(&self) -> f64 {
        2.0 * self.t_acc + self.t_flat
    }

    /// The same distance stretched to last `t` (≥ the fastest duration): same acceleration,
    /// lower cruise speed, so both axes of a slew arrive together.
    pub fn stretched(self, t: f64) -> Self {
        let d = (self.to - self.from).abs();
        if d == 0.0 || t <= self.duration() {
            return self;
        }
        // d = v·(t − v/a)  →  v² − a t v + a d = 0, the smaller root.
        let a = self.a;
        let disc = (a * a * t * t - 4.0 * a * d).max(0.0);
        let v = (a * t - disc.sqrt()) / 2.0;
        Self {
            v,
            t_acc: v / a,
            t_flat: t - 2.0 * v / a,
            ..self
        }
    }

    /// (position, velocity) at time `t` from the start.
    pub fn at(&self, t: f64) -> (f64, f64) {
        let sgn = if self.to >= self.from { 1.0 } else { -1.0 };
        let t = t.clamp(0.0, self.duration());
        let (s, v) = if t < self.t_acc {
            (0.5 * self.a * t * t, self.a * t)
        } else if t < self.t_acc + self.t_flat {
            (
                0.5 * self.a * self.t_acc * self.t_acc + self.v * (t - self.t_acc),
                self.v,
            )
        } else {
            let r = self.duration() - t;
            (
                (self.to - self.from).abs() - 0.5 * self.a * r * r,
                self.a * r,
            )
        };
        (self.from + sgn * s, sgn * v)
    }
}

/// A two-axis slew: both axes start and stop together.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slew {
    pub ra: Trapezoid,
    pub dec: Trapezoid,
}

impl Slew {
    pub fn new(from: AxisAngles, to: AxisAngles, v_max: f64, a_max: f64) -> Self {
        let ra = Trapezoid::new(from.ra_deg, to.ra_deg, v_max, a_max);
        let dec = Trapezoid::new(from.dec_deg, to.dec_deg, v_max, a_max);
        let t = ra.duration().max(dec.duration());
        Self {
            ra: ra.stretched(t),
            dec: dec.stretched(t),
        }
    }

    pub fn duration(&self) -> f64 {
        self.ra.duration().max(self.dec.duration())
    }

    /// (angles, velocities) at `t`.
    pub fn at(&self, t: f64) -> (AxisAngles, [f64; 2]) {
        let (r, vr) = self.ra.at(t);
        let (d, vd) = self.dec.at(t);
        (
            AxisAngles {
                ra_deg: r,
                dec_deg: d,
            },
            [vr, vd],
        )
    }
}

/// What a mount keeps across restarts beside its pointing model, as clients set it at run
/// time: the site, a clock offset, the guide rates and the park position (the pose the mount
/// powers up in, so the incremental encoders count from it). JSON, every field checked.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountSettings {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub elevation_m: f64,
    /// Seconds added to the mount's clock.
    pub utc_offset_s: f64,
    /// ″/s, RA (″ of RA) and Dec.
    pub guide_rate_arcsec_s: [f64; 2],
    /// Axis angles, deg.
    pub park_deg: [f64; 2],
}

/// The largest clock offset a client may set, s.
pub const MAX_UTC_OFFSET_S: f64 = 86_400.0;

impl MountSettings {
    pub fn validate(&self) -> Result<(), String> {
        let within = |name: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v} is outside {lo}..={hi}"))
            }
        };
        within("latitude_deg", self.latitude_deg, -90.0, 90.0)?;
        within("longitude_deg", self.longitude_deg, -180.0, 180.0)?;
        within("elevation_m", self.elevation_m, -500.0, 9000.0)?;
        within(
            "utc_offset_s",
            self.utc_offset_s,
            -MAX_UTC_OFFSET_S,
            MAX_UTC_OFFSET_S,
        )?;
        for r in self.guide_rate_arcsec_s {
            if !(r.is_finite() && r > 0.0 && r <= 4.0 * crate::astro::rates::SIDEREAL) {
                return Err(format!(
                    "guide rate {r}″/s is outside 0 < rate ≤ 4 × sidereal"
                ));
            }
        }
        within("park_deg[0]", self.park_deg[0], -180.0, 180.0)?;
        within("park_deg[1]", self.park_deg[1], -180.0, 180.0)?;
        Ok(())
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let s: MountSettings =
            serde_json::from_str(text).map_err(|e| format!("not mount settings: {e}"))?;
        s.validate()?;
        Ok(s)
    }

    pub fn to_json(&self) -> String {
        // A struct of numbers always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::astro::hadec_to_altaz;

    /// The shipped working area (the paper's links and the observatory's limits).
    pub(crate) fn area() -> WorkingArea {
        crate::paper::working_area()
    }

    #[test]
    fn axis_convention_points_where_sofa_says() {
        // Through the paper's kinematics and our joint mapping, every (HA, Dec) on both pier
        // sides points at the altitude/azimuth SOFA's hd2ae gives for that HA/Dec.
        let w = area();
        let lat = 90.0 - w.geometry.alpha_deg;
        for ha in (-170..=170).step_by(17) {
            for dec in (-85..=85).step_by(17) {
                for side in [PierSide::East, PierSide::West] {
                    let (ha, dec) = (f64::from(ha), f64::from(dec));
                    let a = AxisAngles::from_hadec(ha, dec, side);
                    let (alt, az) = w.altaz(a);
                    let (alt2, az2) = hadec_to_altaz(ha, dec, lat);
                    assert!(
                        (alt - alt2).abs() < 1e-9,
                        "{ha} {dec} {side:?}: {alt} vs {alt2}"
                    );
                    assert!(
                        wrap180(az - az2).abs() * alt.to_radians().cos() < 1e-9,
                        "{az} vs {az2}"
                    );
                    let (h, d, s) = a.to_hadec();
                    assert!(wrap180(h - ha).abs() < 1e-9 && (d - dec).abs() < 1e-9 && s == side);
                    let back = AxisAngles::from_joints(a.joints());
                    assert!(
                        wrap180(back.ra_deg - a.ra_deg).abs() < 1e-9
                            && wrap180(back.dec_deg - a.dec_deg).abs() < 1e-9
                    );
                }
            }
        }
    }

    #[test]
    fn park_is_counterweight_down_at_the_south_pole() {
        let w = area();
        let park = AxisAngles {
            ra_deg: 0.0,
            dec_deg: -90.0,
        };
        let (_, dec, _) = park.to_hadec();
        assert!((dec + 90.0).abs() < 1e-9);
        let (alt, az) = w.altaz(park);
        assert!(
            (alt + 4.6015).abs() < 1e-6 && (az - 180.0).abs() < 1e-6,
            "{alt} {az}"
        );
        // A mechanical pose, not a sky target: the pose checks pass, the horizon does not.
        assert!(w.check_pose(park).is_ok());
        assert_eq!(
            w.check_target(park).expect_err("refused").code,
            Refusal::BelowHorizon
        );
    }

    /// Below the horizon limit (on the meridian at Dec −80°: 5.4° high, the limit 10°) a manual
    /// move that raises the tube goes on, one that lowers it does not; above the limit, a move
    /// below it is refused as before.
    #[test]
    fn from_below_the_horizon_only_a_move_that_raises_the_tube_goes_on() {
        let w = area();
        let low = |dec| AxisAngles::from_hadec(0.0, dec, PierSide::East);
        let (here, up, down) = (low(-80.0), low(-79.0), low(-81.0));
        let (alt0, _) = w.altaz(here);
        assert!(
            alt0 < 10.0 && w.altaz(up).0 > alt0 && w.altaz(down).0 < alt0,
            "{alt0}"
        );
        assert!(w.check_move(here, up).is_ok(), "raising the tube");
        assert_eq!(
            w.check_move(here, down).expect_err("lowering").code,
            Refusal::BelowHorizon
        );
        // Above the limit: a move that would take the tube below it is refused.
        let high = AxisAngles::from_hadec(0.0, 4.6, PierSide::East);
        let low = AxisAngles::from_hadec(0.0, -84.0, PierSide::East);
        assert!(w.altaz(high).0 > 10.0 && w.altaz(low).0 < 10.0);
        assert!(w.check_move(high, low).is_err());
        assert!(w.check_move(high, high).is_ok());
    }

    #[test]
    fn pier_sides_and_the_flip_rule() {
        let w = area();
        assert_eq!(w.pier_side_for(-30.0, None), PierSide::West);
        assert_eq!(w.pier_side_for(30.0, None), PierSide::East);
        assert_eq!(w.pier_side_for(3.0, Some(PierSide::West)), PierSide::West);
        assert_eq!(w.pier_side_for(5.5, Some(PierSide::West)), PierSide::East);
        assert_eq!(w.pier_side_for(3.0, None), PierSide::East);
        // Tracking on West past the meridian turns the RA axis past 90° (counterweight up).
        let a = AxisAngles::from_hadec(5.0, 0.0, PierSide::West);
        assert!((a.ra_deg - 95.0).abs() < 1e-9);
    }

    #[test]
    fn targets_below_the_horizon_or_into_the_pier_are_refused() {
        let w = area();
        // Dec −60° never rises above 25.4° here; at HA 5 h it is below the horizon.
        let e = w.pose_for(75.0, -60.0, None).expect_err("refused");
        assert_eq!(e.code, Refusal::BelowHorizon, "{e}");
        assert!(e.reason.contains("below the 10° horizon"), "{e}");
        // Zenith is fine on either side.
        let zenith = w.pose_for(0.0, 4.6, None);
        assert!(zenith.is_ok(), "{zenith:?}");
        // Counterweight up: the tube lies under the mount head, on the pier's top.
        let into = AxisAngles {
            ra_deg: 180.0,
            dec_deg: 0.0,
        };
        let wide = WorkingArea {
            ra_range_deg: [-180.0, 180.0],
            ..area()
        };
        let e = wide.check_pose(into).expect_err("refused");
        assert_eq!(e.code, Refusal::Collision, "{e}");
        assert!(e.reason.contains("pier"), "{e}");
        let zoned = WorkingArea {
            zones: vec![AxisZone {
                name: "cable wrap".into(),
                ra_deg: [10.0, 20.0],
                dec_deg: [0.0, 30.0],
            }],
            ..area()
        };
        let e = zoned
            .check_pose(AxisAngles {
                ra_deg: 15.0,
                dec_deg: 10.0,
            })
            .expect_err("refused");
        assert!(e.reason.contains("cable wrap"), "{e}");
        assert!(
            zoned
                .check_path(
                    AxisAngles {
                        ra_deg: 0.0,
                        dec_deg: 10.0
                    },
                    AxisAngles {
                        ra_deg: 40.0,
                        dec_deg: 10.0
                    }
                )
                .is_err()
        );
        let e = w
            .check_pose(AxisAngles {
                ra_deg: 120.0,
                dec_deg: 0.0,
            })
            .expect_err("refused");
        assert_eq!(e.code, Refusal::AxisRange, "{e}");
    }

    #[test]
    fn slews_respect_limits_and_arrive_together() {
        let from = AxisAngles {
            ra_deg: 0.0,
            dec_deg: -90.0,
        };
        let to = AxisAngles {
            ra_deg: -60.0,
            dec_deg: 20.0,
        };
        let s = Slew::new(from, to, 4.0, 2.0);
        let t = s.duration();
        // Dec: 110° at 4°/s with 2 s ramps: 110/4 + 2 = 29.5 s.
        assert!((t - 29.5).abs() < 1e-9, "{t}");
        let (end, v) = s.at(t);
        assert!((end.ra_deg - to.ra_deg).abs() < 1e-9 && (end.dec_deg - to.dec_deg).abs() < 1e-9);
        assert!(v[0].abs() < 1e-9 && v[1].abs() < 1e-9);
        let mut prev = s.at(0.0);
        for i in 1..=2950 {
            let now = s.at(f64::from(i) * 0.01);
            for k in 0..2 {
                assert!(now.1[k].abs() <= 4.0 + 1e-9);
                assert!(
                    (now.1[k] - prev.1[k]).abs() <= 2.0 * 0.01 + 1e-9,
                    "acceleration at {i}"
                );
            }
            prev = now;
        }
        // Short moves are triangles.
        let short = Trapezoid::new(0.0, 1.0, 4.0, 2.0);
        assert!((short.duration() - 2.0 * (0.5f64).sqrt()).abs() < 1e-9);
        assert!(separation_arcsec((10.0, 20.0), (10.0, 20.0 + 1.0 / 3600.0)) - 1.0 < 1e-6);
    }

    #[test]
    fn alt_az_goes_back_to_the_hour_angle_and_declination_it_came_from() {
        let area = crate::paper::working_area();
        for &(ha, dec) in &[
            (-60.0, 20.0),
            (30.0, -35.0),
            (0.0, 60.0),
            (100.0, 10.0),
            (-5.0, -70.0),
        ] {
            for side in [PierSide::East, PierSide::West] {
                let (alt, az) = area.altaz(AxisAngles::from_hadec(ha, dec, side));
                let (h, d) = area.hadec_of_altaz(alt, az);
                assert!(
                    separation_arcsec((h, d), (ha, dec)) < 0.01,
                    "{ha} {dec} {side:?}: alt {alt} az {az} → {h} {d}"
                );
            }
        }
    }

    #[test]
    fn mount_settings_round_trip_and_bad_files_are_refused() {
        let m = MountSettings {
            latitude_deg: 4.6015,
            longitude_deg: -74.0661,
            elevation_m: 2640.0,
            utc_offset_s: 1.5,
            guide_rate_arcsec_s: [7.52, 7.52],
            park_deg: [0.0, -90.0],
        };
        assert_eq!(MountSettings::parse(&m.to_json()), Ok(m));
        for bad in [
            m.to_json().replace("4.6015", "91.0"),
            m.to_json().replace("1.5", "1e9"),
            m.to_json().replace("2640.0", "NaN"),
            "{}".to_string(),
            "not json".to_string(),
        ] {
            assert!(MountSettings::parse(&bad).is_err(), "{bad}");
        }
    }
}
