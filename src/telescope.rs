//! `torus kinematics`, `torus workspace`, `torus pointing`: the telescope layer's tools.

use std::fmt::Write as _;

use anyhow::Context;
use serde_json::json;
use torus_control::astro::{self, Star};
use torus_control::kinematics::{self, Branch, JointAngles};
use torus_control::mount::{AxisAngles, PierSide, Refusal, WorkingArea};

use crate::clock::utc_at;
use torus_config::TorusConfig;

/// The UTC instant of `--time`, or now.
pub fn forward(cfg: &TorusConfig, theta1: f64, theta2: f64, json_out: bool) -> anyhow::Result<()> {
    anyhow::ensure!(
        theta1.is_finite() && theta2.is_finite(),
        "--theta1 and --theta2 must be finite"
    );
    let g = cfg.mount.geometry;
    let q = JointAngles {
        theta1_deg: theta1,
        theta2_deg: theta2,
    };
    let p = kinematics::forward(&g, q);
    let axes = AxisAngles::from_joints(q);
    let area = cfg.mount.working_area();
    let (alt, az) = area.altaz(axes);
    if json_out {
        println!(
            "{}",
            json!({"x": p[0], "y": p[1], "z": p[2], "axis_ra_deg": axes.ra_deg,
                   "axis_dec_deg": axes.dec_deg, "alt_deg": alt, "az_deg": az})
        );
    } else {
        println!(
            "tube front end at X {:.4} m (east), Y {:.4} m (north), Z {:.4} m (up)",
            p[0], p[1], p[2]
        );
        println!(
            "axis angles RA {:.3}°, Dec {:.3}°; pointing at altitude {alt:.3}°, azimuth {az:.3}°",
            axes.ra_deg, axes.dec_deg
        );
    }
    Ok(())
}

pub fn inverse(
    cfg: &TorusConfig,
    p: [f64; 3],
    branch: Branch,
    json_out: bool,
) -> anyhow::Result<()> {
    let g = cfg.mount.geometry;
    let q = kinematics::inverse(&g, p, branch)?;
    let other = kinematics::inverse(
        &g,
        p,
        if branch == Branch::Positive {
            Branch::Negative
        } else {
            Branch::Positive
        },
    )?;
    if json_out {
        println!(
            "{}",
            json!({"theta1_deg": q.theta1_deg, "theta2_deg": q.theta2_deg, "branch": branch,
                   "other_branch": {"theta1_deg": other.theta1_deg, "theta2_deg": other.theta2_deg}})
        );
    } else {
        println!(
            "θ1 = {:.6}°, θ2 = {:.6}° ({branch:?} branch)",
            q.theta1_deg, q.theta2_deg
        );
        println!(
            "the other branch reaches the same point at θ1 = {:.6}°, θ2 = {:.6}°",
            other.theta1_deg, other.theta2_deg
        );
    }
    Ok(())
}

pub struct PointingArgs<'a> {
    pub star: Star,
    pub time: Option<&'a str>,
    pub json: bool,
}

pub fn pointing(cfg: &TorusConfig, a: PointingArgs) -> anyhow::Result<()> {
    let utc = utc_at(a.time)?;
    let o = astro::observe(&cfg.site, utc, &a.star)?;
    let area = cfg.mount.working_area();
    let (pose, side, verdict) = match area.pose_for(o.ha_h * 15.0, o.dec_obs_deg, None) {
        Ok((p, s)) => (p, s, Ok(())),
        Err(e) => {
            let side = area.pier_side_for(o.ha_h * 15.0, None);
            (
                AxisAngles::from_hadec(o.ha_h * 15.0, o.dec_obs_deg, side),
                side,
                Err(e),
            )
        }
    };
    if a.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "lst_h": o.lst_h, "ha_h": o.ha_h, "ra_app_h": o.ra_app_h, "dec_app_deg": o.dec_app_deg,
                "dec_obs_deg": o.dec_obs_deg, "alt_deg": o.alt_deg, "az_deg": o.az_deg,
                "pier_side": side.name(), "axis_ra_deg": pose.ra_deg, "axis_dec_deg": pose.dec_deg,
                "reachable": verdict.is_ok(),
                "reason": verdict.as_ref().err().map(|e| e.reason.clone()),
                "refraction": cfg.site.pressure_hpa > 0.0,
            }))?
        );
    } else {
        let hms = |h: f64| {
            let s = (h.rem_euclid(24.0) * 3600.0).round() as i64;
            format!("{:02}h{:02}m{:02}s", s / 3600, (s / 60) % 60, s % 60)
        };
        println!("local sidereal time {}", hms(o.lst_h));
        println!(
            "apparent RA {}, Dec {:+.4}°",
            hms(o.ra_app_h),
            o.dec_app_deg
        );
        println!(
            "hour angle {:+.4} h, observed Dec {:+.4}°",
            o.ha_h, o.dec_obs_deg
        );
        println!("altitude {:.3}°, azimuth {:.3}°", o.alt_deg, o.az_deg);
        println!(
            "pier side {}: RA axis {:.3}°, Dec axis {:.3}°",
            side.name(),
            pose.ra_deg,
            pose.dec_deg
        );
        match verdict {
            Ok(()) => println!("reachable"),
            Err(e) => println!("NOT reachable: {e}"),
        }
    }
    Ok(())
}

/// One sampled pose of the working area.
struct Sample {
    alt: f64,
    az: f64,
    tip: [f64; 3],
    verdict: Result<PierSide, Refusal>,
}

fn sample(area: &WorkingArea, step: f64) -> Vec<Sample> {
    let n = (360.0 / step).round() as i32;
    let mut out = Vec::new();
    for i in 0..n {
        for j in 0..n {
            let axes = AxisAngles {
                ra_deg: -180.0 + step * (f64::from(i) + 0.5),
                dec_deg: -180.0 + step * (f64::from(j) + 0.5),
            };
            let (alt, az) = area.altaz(axes);
            let tip = kinematics::forward(&area.geometry, axes.joints());
            let verdict = area
                .check_target(axes)
                .map(|()| axes.to_hadec().2)
                .map_err(|e| e.code);
            out.push(Sample {
                alt,
                az,
                tip,
                verdict,
            });
        }
    }
    out
}

pub fn workspace(
    cfg: &TorusConfig,
    step: f64,
    plot: Option<&std::path::Path>,
    json_out: bool,
) -> anyhow::Result<()> {
    anyhow::ensure!(
        step.is_finite() && (0.1..=30.0).contains(&step),
        "--step must be in [0.1, 30] deg"
    );
    let area = cfg.mount.working_area();
    let samples = sample(&area, step);
    let count = |f: &dyn Fn(&Sample) -> bool| samples.iter().filter(|s| f(s)).count();
    let ok = count(&|s| s.verdict.is_ok());
    let by = |r: Refusal| count(&|s| s.verdict == Err(r));
    // Sky coverage: the fraction of the sky above the horizon limit (by solid angle) whose
    // targets the mount accepts, on the pier side it would choose. Cells of equal solid
    // angle: uniform in sin(alt) and in azimuth.
    let lat = 90.0 - area.geometry.alpha_deg;
    let (cells, mut reached) = (120usize, 0usize);
    let mut refused_sky: std::collections::BTreeMap<String, usize> = Default::default();
    let lo = area.horizon_deg.to_radians().sin();
    for a in 0..cells {
        for b in 0..cells {
            let u = lo + (1.0 - lo) * (a as f64 + 0.5) / cells as f64;
            let alt = u.clamp(-1.0, 1.0).asin().to_degrees();
            let az = 360.0 * (b as f64 + 0.5) / cells as f64;
            let (ha, dec) = astro::altaz_to_hadec(alt, az, lat);
            match area.pose_for(ha, dec, None) {
                Ok(_) => reached += 1,
                Err(e) => *refused_sky.entry(format!("{:?}", e.code)).or_default() += 1,
            }
        }
    }
    let coverage = reached as f64 / (cells * cells) as f64;
    let tips = samples.iter().filter(|s| s.verdict.is_ok()).map(|s| s.tip);
    let (mut zmin, mut zmax) = (f64::MAX, f64::MIN);
    for t in tips {
        zmin = zmin.min(t[2]);
        zmax = zmax.max(t[2]);
    }
    if let Some(path) = plot {
        std::fs::write(path, workspace_svg(&area, &samples))
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if json_out {
        println!(
            "{}",
            serde_json::to_string_pretty(&json!({
                "step_deg": step, "poses": samples.len(), "reachable": ok,
                "refused": {"below_horizon": by(Refusal::BelowHorizon), "collision": by(Refusal::Collision),
                            "axis_range": by(Refusal::AxisRange)},
                "sky_coverage_above_horizon": coverage, "sky_refused_cells": refused_sky,
                "front_end_z_m": [zmin, zmax],
                "limits": {"ra_range_deg": area.ra_range_deg, "dec_range_deg": area.dec_range_deg,
                           "horizon_deg": area.horizon_deg, "flip_limit_deg": area.flip_limit_deg,
                           "pier": area.pier, "zones": area.zones},
            }))?
        );
    } else {
        println!("{} poses on a {step}° grid of axis angles:", samples.len());
        println!("  reachable       {ok}");
        println!("  below horizon   {}", by(Refusal::BelowHorizon));
        println!("  pier/zone       {}", by(Refusal::Collision));
        println!("  axis range      {}", by(Refusal::AxisRange));
        println!(
            "sky above the {}° horizon the mount accepts targets in: {:.1} %",
            area.horizon_deg,
            100.0 * coverage
        );
        for (why, n) in &refused_sky {
            println!(
                "  refused there: {why} in {:.1} %",
                100.0 * *n as f64 / (cells * cells) as f64
            );
        }
    }
    Ok(())
}

/// Two panels: the sky (zenith at the centre, horizon at the rim) with the reachable
/// directions by pier side, and the paper's view — the tube's front end (Y–Z, looking from
/// the east) coloured by verdict.
fn workspace_svg(area: &WorkingArea, samples: &[Sample]) -> String {
    let mut s = String::new();
    let (w, h) = (1000.0, 520.0);
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/>"#
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" font-size="15" text-anchor="middle">Effective working area of the Torus mount</text>"#,
        w / 2.0
    );
    let colour = |v: &Result<PierSide, Refusal>| match v {
        Ok(PierSide::East) => "#1f77b4",
        Ok(PierSide::West) => "#2ca02c",
        Err(Refusal::BelowHorizon) => "#cccccc",
        Err(Refusal::Collision) => "#d62728",
        Err(_) => "#eeeeee",
    };
    // Sky panel: radius ∝ zenith distance, north up, east left (as seen from below).
    let (cx, cy, r) = (250.0, 280.0, 210.0);
    let _ = writeln!(
        s,
        r##"<circle cx="{cx}" cy="{cy}" r="{r}" fill="none" stroke="#444"/>"##
    );
    let rh = r * (90.0 - area.horizon_deg) / 90.0;
    let _ = writeln!(
        s,
        r##"<circle cx="{cx}" cy="{cy}" r="{rh:.1}" fill="none" stroke="#c00" stroke-dasharray="6,4"/>"##
    );
    for (label, dx, dy) in [
        ("N", 0.0, -1.0),
        ("S", 0.0, 1.0),
        ("E", -1.0, 0.0),
        ("W", 1.0, 0.0),
    ] {
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{label}</text>"#,
            cx + dx * (r + 12.0),
            cy + dy * (r + 12.0) + 4.0
        );
    }
    for p in samples.iter().filter(|p| p.alt >= 0.0) {
        let rr = r * (90.0 - p.alt) / 90.0;
        let az = p.az.to_radians();
        let _ = write!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="1.6" fill="{}" fill-opacity="0.6"/>"#,
            cx - rr * az.sin(),
            cy - rr * az.cos(),
            colour(&p.verdict)
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{cx}" y="52" text-anchor="middle">sky (zenith at centre, dashed: horizon limit)</text>"#
    );
    // Front-end panel: Y (north) across, Z (up) upwards, equal scales.
    let (ox, oy, size) = (560.0, 70.0, 420.0);
    let reach = area.geometry.l1_m + area.geometry.l2_m;
    let sx = |y: f64| ox + (y + reach) / (2.0 * reach) * size;
    let sy = |z: f64| oy + size - (z + reach) / (2.0 * reach) * size;
    let _ = writeln!(
        s,
        r##"<rect x="{ox}" y="{oy}" width="{size}" height="{size}" fill="none" stroke="#444"/>"##
    );
    for p in samples {
        let _ = write!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="1.4" fill="{}" fill-opacity="0.5"/>"#,
            sx(p.tip[1]),
            sy(p.tip[2]),
            colour(&p.verdict)
        );
    }
    let pier = &area.pier;
    let _ = writeln!(
        s,
        r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="#8c564b" fill-opacity="0.5"/>"##,
        sx(-pier.radius_m),
        sy(pier.top_m),
        sx(pier.radius_m) - sx(-pier.radius_m),
        (oy + size - sy(pier.top_m)).max(0.0)
    );
    let _ = writeln!(
        s,
        r#"<text x="{}" y="52" text-anchor="middle">tube front end, Y (north) vs Z (up), ±{reach:.2} m; pier in brown</text>"#,
        ox + size / 2.0
    );
    for (k, (label, c)) in [
        ("reachable, pier east", "#1f77b4"),
        ("reachable, pier west", "#2ca02c"),
        ("below horizon", "#cccccc"),
        ("tube hits pier/zone", "#d62728"),
        ("outside axis range", "#eeeeee"),
    ]
    .iter()
    .enumerate()
    {
        let y = 505.0;
        let x = 60.0 + 185.0 * k as f64;
        let _ = writeln!(
            s,
            r##"<circle cx="{x}" cy="{}" r="5" fill="{c}" stroke="#888"/><text x="{}" y="{y}">{label}</text>"##,
            y - 4.0,
            x + 9.0
        );
    }
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unreachable_sky_is_above_the_horizon_and_spares_the_zenith() {
        let cfg = TorusConfig::builtin().expect("config");
        // The shipped mount reaches the whole sky above its horizon limit.
        assert!(cfg.mount.working_area().unreachable_sky(5.0).is_empty());
        // With a cable wrap that keeps the RA axis out of 60°..100°, it does not.
        let mut area = cfg.mount.working_area();
        area.zones.push(torus_control::mount::AxisZone {
            name: "cable wrap".into(),
            ra_deg: [60.0, 100.0],
            dec_deg: [-180.0, 180.0],
        });
        let cells = area.unreachable_sky(5.0);
        let total = 16 * 72;
        eprintln!("unreachable: {} of {total} cells", cells.len());
        assert!(
            !cells.is_empty() && cells.len() < total / 2,
            "{}",
            cells.len()
        );
        assert!(
            cells.iter().all(|[alt, az]| *alt > area.horizon_deg
                && *alt < 90.0
                && (0.0..360.0).contains(az))
        );
        assert!(
            cells.iter().all(|[alt, _]| *alt < 85.0),
            "the zenith is reachable"
        );
        // Each one refused, as a GOTO there would be.
        let lat = 90.0 - area.geometry.alpha_deg;
        for [alt, az] in &cells {
            let (ha, dec) = astro::altaz_to_hadec(*alt, *az, lat);
            assert!(area.pose_for(ha, dec, None).is_err());
        }
    }

    #[test]
    fn workspace_svg_is_well_formed_and_marks_every_verdict() {
        let cfg = TorusConfig::builtin().expect("config");
        let area = cfg.mount.working_area();
        let samples = sample(&area, 6.0);
        assert!(samples.iter().any(|s| s.verdict.is_ok()));
        assert!(
            samples
                .iter()
                .any(|s| s.verdict == Err(Refusal::BelowHorizon))
        );
        let svg = workspace_svg(&area, &samples);
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("#1f77b4") && svg.contains("#2ca02c"));
    }
}
