//! Direct and inverse kinematics of the German equatorial mount, as in the paper (section VI),
//! with the quadrant handling the paper's `arctan` leaves out.
//!
//! Frames. The world frame has X east, Y north, Z up, origin where the right-ascension (polar)
//! axis meets the declination axis. The paper's joint angles are θ1 about the polar axis and θ2
//! about the declination axis, measured from the polar axis; α is the polar axis' angle from
//! the vertical (its colatitude: 90° − latitude for a polar-aligned mount). L1 is the offset
//! from the polar axis along the declination axis to the tube's axis, L2 the distance along the
//! tube to the point whose position (X, Y, Z) the equations give (the aperture).
//!
//! In the polar frame (z' along the polar axis, x' = X) the effector is
//! `p' = L1·(cos θ1, sin θ1, 0) + L2·(sin θ2 sin θ1, −sin θ2 cos θ1, cos θ2)`, and the paper's
//! equations are `p' ` rotated by α about X — checked term by term in the tests.

use serde::Serialize;
use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum KinematicsError {
    #[error("mount geometry: {0}")]
    Geometry(String),
    #[error("{0} must be finite")]
    NotFinite(&'static str),
    #[error(
        "point ({x:.4}, {y:.4}, {z:.4}) m is out of reach: its distance along the polar axis, {along:.4} m, exceeds the tube length L2 = {l2} m"
    )]
    OutOfReach {
        x: f64,
        y: f64,
        z: f64,
        along: f64,
        l2: f64,
    },
    #[error(
        "point ({x:.4}, {y:.4}, {z:.4}) m is not on the surface the tube's end sweeps ({off:.2e} m from it): no joint angles reach it"
    )]
    NotReachable { x: f64, y: f64, z: f64, off: f64 },
}

/// The mount's links (config `[mount.geometry]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MountGeometry {
    /// Polar axis from the vertical, deg (90 − latitude when polar-aligned).
    pub alpha_deg: f64,
    /// Polar axis to tube axis along the declination axis, m.
    pub l1_m: f64,
    /// Declination axis to the tube's front end, m.
    pub l2_m: f64,
    /// Declination axis to the tube's back end (mirror cell), m: used for collision checks.
    pub rear_m: f64,
    /// Outer radius of the tube, m: used for collision checks.
    pub tube_radius_m: f64,
}

impl MountGeometry {
    pub fn validate(&self) -> Result<(), KinematicsError> {
        let bad = |s: String| Err(KinematicsError::Geometry(s));
        if !(self.alpha_deg.is_finite() && (0.0..=90.0).contains(&self.alpha_deg)) {
            return bad(format!("alpha_deg = {} must be in [0, 90]", self.alpha_deg));
        }
        // L1 > 0 keeps θ1 defined at the poles (with L1 = 0 every θ1 reaches the pole).
        for (what, v) in [("l1_m", self.l1_m), ("l2_m", self.l2_m)] {
            if !(v.is_finite() && v > 0.0 && v < 100.0) {
                return bad(format!("{what} = {v} must be in (0, 100) m"));
            }
        }
        for (what, v) in [
            ("rear_m", self.rear_m),
            ("tube_radius_m", self.tube_radius_m),
        ] {
            if !(v.is_finite() && (0.0..100.0).contains(&v)) {
                return bad(format!("{what} = {v} must be in [0, 100) m"));
            }
        }
        Ok(())
    }
}

/// The paper's joint angles, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct JointAngles {
    pub theta1_deg: f64,
    pub theta2_deg: f64,
}

/// Which of the two inverse solutions: the paper's root (sin θ2 ≥ 0, θ2 in [0°, 180°]) or the
/// other one (θ2 in [−180°, 0°]), reached with the declination axis turned the other way.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Branch {
    Positive,
    Negative,
}

fn rot_alpha(alpha: f64, p: [f64; 3]) -> [f64; 3] {
    let (s, c) = alpha.sin_cos();
    [p[0], s * p[2] + c * p[1], c * p[2] - s * p[1]]
}

fn unrot_alpha(alpha: f64, p: [f64; 3]) -> [f64; 3] {
    let (s, c) = alpha.sin_cos();
    [p[0], c * p[1] - s * p[2], s * p[1] + c * p[2]]
}

/// Direct kinematics: the tube's front end (X, Y, Z) in metres, the paper's equations.
pub fn forward(g: &MountGeometry, q: JointAngles) -> [f64; 3] {
    let a = g.alpha_deg.to_radians();
    let (s1, c1) = q.theta1_deg.to_radians().sin_cos();
    let (s2, c2) = q.theta2_deg.to_radians().sin_cos();
    let inner = g.l1_m * s1 - g.l2_m * s2 * c1;
    [
        g.l1_m * c1 + g.l2_m * s2 * s1,
        a.sin() * g.l2_m * c2 + inner * a.cos(),
        a.cos() * g.l2_m * c2 - inner * a.sin(),
    ]
}

/// Unit vector along the tube (towards the sky end) in the world frame.
pub fn tube_direction(g: &MountGeometry, q: JointAngles) -> [f64; 3] {
    let (s1, c1) = q.theta1_deg.to_radians().sin_cos();
    let (s2, c2) = q.theta2_deg.to_radians().sin_cos();
    rot_alpha(g.alpha_deg.to_radians(), [s2 * s1, -s2 * c1, c2])
}

/// Where the tube's axis crosses the declination axis (the tube's pivot), world frame.
pub fn tube_pivot(g: &MountGeometry, q: JointAngles) -> [f64; 3] {
    let (s1, c1) = q.theta1_deg.to_radians().sin_cos();
    rot_alpha(g.alpha_deg.to_radians(), [g.l1_m * c1, g.l1_m * s1, 0.0])
}

/// Inverse kinematics on the chosen branch. θ1 in (−180°, 180°], θ2 in [0°, 180°] (positive)
/// or [−180°, 0°] (negative).
///
/// The paper's θ1 = arctan(p'y / X) + arctan(√(L2² − p'z²) / L1) is right only where X > 0; here
/// both terms are two-argument arctangents, so every quadrant comes out right.
pub fn inverse(
    g: &MountGeometry,
    p: [f64; 3],
    branch: Branch,
) -> Result<JointAngles, KinematicsError> {
    for (what, v) in [("x", p[0]), ("y", p[1]), ("z", p[2])] {
        if !v.is_finite() {
            return Err(KinematicsError::NotFinite(what));
        }
    }
    g.validate()?;
    let q = unrot_alpha(g.alpha_deg.to_radians(), p);
    let scale = g.l1_m + g.l2_m;
    let tol = 1e-9 * scale;
    let along = q[2];
    if along.abs() > g.l2_m + tol {
        return Err(KinematicsError::OutOfReach {
            x: p[0],
            y: p[1],
            z: p[2],
            along,
            l2: g.l2_m,
        });
    }
    let c2 = (along / g.l2_m).clamp(-1.0, 1.0);
    let s2_abs = (1.0 - c2 * c2).max(0.0).sqrt();
    let s2 = match branch {
        Branch::Positive => s2_abs,
        Branch::Negative => -s2_abs,
    };
    // The radial distance from the polar axis must match √(L1² + (L2 sin θ2)²).
    let radial = q[0].hypot(q[1]);
    let expect = g.l1_m.hypot(g.l2_m * s2_abs);
    let off = (radial - expect).abs();
    if off > 1e-7 * scale {
        return Err(KinematicsError::NotReachable {
            x: p[0],
            y: p[1],
            z: p[2],
            off,
        });
    }
    let theta1 = q[1].atan2(q[0]) - (-g.l2_m * s2).atan2(g.l1_m);
    let theta2 = s2.atan2(c2);
    Ok(JointAngles {
        theta1_deg: wrap180(theta1.to_degrees()),
        theta2_deg: theta2.to_degrees(),
    })
}

/// The paper's θ1 formula exactly as printed (one-argument arctangents), for comparison.
pub fn paper_theta1_deg(g: &MountGeometry, p: [f64; 3]) -> f64 {
    let a = g.alpha_deg.to_radians();
    let w = a.sin() * p[1] + a.cos() * p[2];
    let first = ((p[1] - g.l2_m * a.sin() * (w / g.l2_m)) / (p[0] * a.cos())).atan();
    let second = ((g.l2_m * g.l2_m - w * w).max(0.0).sqrt() / g.l1_m).atan();
    (first + second).to_degrees()
}

/// Angle wrapped into (−180°, 180°].
pub fn wrap180(deg: f64) -> f64 {
    let w = deg.rem_euclid(360.0);
    if w > 180.0 { w - 360.0 } else { w }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geom() -> MountGeometry {
        MountGeometry {
            alpha_deg: 85.4,
            l1_m: 0.35,
            l2_m: 1.1,
            rear_m: 0.4,
            tube_radius_m: 0.2,
        }
    }

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn forward_is_the_rotated_polar_frame_point() {
        // The paper's X, Y, Z written out against p' rotated by α: the same numbers.
        let g = geom();
        for (t1, t2) in [(0.0, 0.0), (30.0, 60.0), (-120.0, 170.0), (179.0, -45.0)] {
            let (s1, c1) = f64::to_radians(t1).sin_cos();
            let (s2, c2) = f64::to_radians(t2).sin_cos();
            let pp = [
                g.l1_m * c1 + g.l2_m * s2 * s1,
                g.l1_m * s1 - g.l2_m * s2 * c1,
                g.l2_m * c2,
            ];
            let r = rot_alpha(g.alpha_deg.to_radians(), pp);
            let f = forward(
                &g,
                JointAngles {
                    theta1_deg: t1,
                    theta2_deg: t2,
                },
            );
            for k in 0..3 {
                assert!(close(r[k], f[k], 1e-12), "{t1} {t2}: {r:?} vs {f:?}");
            }
            // And the tube direction is the front end minus the pivot, over L2.
            let q = JointAngles {
                theta1_deg: t1,
                theta2_deg: t2,
            };
            let (d, o) = (tube_direction(&g, q), tube_pivot(&g, q));
            for k in 0..3 {
                assert!(close(o[k] + g.l2_m * d[k], f[k], 1e-12));
            }
        }
    }

    #[test]
    fn inverse_of_forward_is_identity_over_the_whole_range() {
        let g = geom();
        let mut n = 0;
        for i in -179..=180 {
            for j in -180i32..=180 {
                let q = JointAngles {
                    theta1_deg: f64::from(i),
                    theta2_deg: f64::from(j),
                };
                let branch = if j >= 0 {
                    Branch::Positive
                } else {
                    Branch::Negative
                };
                let back = inverse(&g, forward(&g, q), branch).expect("reachable");
                // θ2 = ±180° is the same pose on both branches. Next to the poles θ2 comes
                // from √(1 − cos²θ2), good to √ε: 1e-5° there is still 0.04″.
                let theta2_ok = close(back.theta2_deg, q.theta2_deg, 1e-5)
                    || (j.abs() == 180 && close(back.theta2_deg.abs(), 180.0, 1e-5));
                assert!(
                    close(wrap180(back.theta1_deg - q.theta1_deg), 0.0, 1e-5) && theta2_ok,
                    "{q:?} -> {back:?}"
                );
                n += 1;
            }
        }
        assert_eq!(n, 360 * 361);
    }

    #[test]
    fn forward_of_inverse_is_identity_on_reachable_points() {
        let g = geom();
        for i in 0..200 {
            let q = JointAngles {
                theta1_deg: -180.0 + 1.8 * f64::from(i) + 0.37,
                theta2_deg: -175.0 + 1.75 * f64::from(i),
            };
            let p = forward(&g, q);
            for branch in [Branch::Positive, Branch::Negative] {
                // Both branches reach every point of the surface.
                let s = inverse(&g, p, branch).expect("on the surface");
                let p2 = forward(&g, s);
                for k in 0..3 {
                    assert!(close(p[k], p2[k], 1e-9), "{p:?} vs {p2:?} via {s:?}");
                }
            }
        }
    }

    #[test]
    fn the_papers_theta1_is_right_only_where_x_is_positive() {
        let g = geom();
        let mut wrong = 0;
        for i in -179..=180 {
            let q = JointAngles {
                theta1_deg: f64::from(i),
                theta2_deg: 70.0,
            };
            let p = forward(&g, q);
            let paper = paper_theta1_deg(&g, p);
            let ours = inverse(&g, p, Branch::Positive)
                .expect("reachable")
                .theta1_deg;
            if p[0] > 1e-9 {
                assert!(close(wrap180(paper - ours), 0.0, 1e-6), "x > 0 at θ1 = {i}");
            } else if !close(wrap180(paper - ours), 0.0, 1e-6) {
                wrong += 1;
            }
        }
        // Half the circle (X < 0) comes out 180° off with the one-argument arctangent.
        assert!(wrong > 150, "{wrong}");
    }

    #[test]
    fn unreachable_points_are_refused_with_the_reason() {
        let g = geom();
        let a = g.alpha_deg.to_radians();
        let far = inverse(&g, [0.0, 5.0 * a.sin(), 5.0 * a.cos()], Branch::Positive)
            .expect_err("refused");
        assert!(matches!(far, KinematicsError::OutOfReach { .. }), "{far}");
        let off = inverse(&g, [0.01, 0.0, 0.0], Branch::Positive).expect_err("refused");
        assert!(matches!(off, KinematicsError::NotReachable { .. }), "{off}");
        assert!(inverse(&g, [f64::NAN, 0.0, 0.0], Branch::Positive).is_err());
        let mut bad = g;
        bad.l1_m = 0.0;
        assert!(bad.validate().is_err());
    }
}
