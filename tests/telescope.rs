//! The telescope layer's tools through the CLI: kinematics, pointing, working area.

mod common;

use common::{json, torus};

#[test]
fn kinematics_forward_and_inverse_round_trip_through_the_cli() {
    for (t1, t2) in [("-60", "60"), ("150", "-120"), ("-90", "180"), ("10", "5")] {
        let p = json(&[
            "kinematics",
            "forward",
            "--theta1",
            t1,
            "--theta2",
            t2,
            "--json",
        ]);
        let (x, y, z) = (p["x"].to_string(), p["y"].to_string(), p["z"].to_string());
        let branch = if t2.starts_with('-') {
            "negative"
        } else {
            "positive"
        };
        let q = json(&[
            "kinematics",
            "inverse",
            "--x",
            &x,
            "--y",
            &y,
            "--z",
            &z,
            "--branch",
            branch,
            "--json",
        ]);
        let t1: f64 = t1.parse().expect("t1");
        let t2: f64 = t2.parse().expect("t2");
        let d1 = (q["theta1_deg"].as_f64().expect("theta1") - t1 + 540.0).rem_euclid(360.0) - 180.0;
        assert!(d1.abs() < 1e-5, "{t1}: {q}");
        assert!(
            (q["theta2_deg"].as_f64().expect("theta2") - t2).abs() < 1e-5,
            "{t2}: {q}"
        );
    }
    let (ok, _, err) = torus(&[
        "kinematics",
        "inverse",
        "--x",
        "0.35",
        "--y",
        "0.1",
        "--z",
        "1.0",
    ]);
    assert!(!ok && err.contains("not on the surface"), "{err}");
}

#[test]
fn pointing_reports_the_documented_keys_and_refuses_what_is_below_the_horizon() {
    // Sirius from Bogotá: near the meridian at 05:00 UTC, below the horizon at 20:00 UTC.
    let up = json(&[
        "pointing",
        "--ra",
        "6.7525",
        "--dec",
        "-16.7161",
        "--time",
        "2026-12-12T05:00:00Z",
        "--json",
    ]);
    for k in [
        "lst_h",
        "ha_h",
        "ra_app_h",
        "dec_app_deg",
        "alt_deg",
        "az_deg",
        "pier_side",
        "axis_ra_deg",
        "axis_dec_deg",
        "reachable",
        "reason",
    ] {
        assert!(up.get(k).is_some(), "{k} missing: {up}");
    }
    assert_eq!(up["reachable"], true);
    assert!(up["alt_deg"].as_f64().expect("alt") > 50.0);
    // East of the meridian → pier side west, and the Dec axis reads 180° − δ (wrapped).
    assert!(up["ha_h"].as_f64().expect("ha") < 0.0);
    assert_eq!(up["pier_side"], "west");
    let dec = up["dec_app_deg"].as_f64().expect("dec");
    let axis_dec = up["axis_dec_deg"].as_f64().expect("axis dec");
    let wrapped = (axis_dec - (180.0 - dec)).rem_euclid(360.0);
    assert!(!(0.1..=359.9).contains(&wrapped), "{up}");
    let down = json(&[
        "pointing",
        "--ra",
        "6.7525",
        "--dec",
        "-16.7161",
        "--time",
        "2026-12-12T20:00:00Z",
        "--json",
    ]);
    assert_eq!(down["reachable"], false);
    assert!(
        down["reason"]
            .as_str()
            .expect("reason")
            .contains("below the 10° horizon"),
        "{down}"
    );
    let (ok, _, err) = torus(&[
        "pointing",
        "--ra",
        "25",
        "--dec",
        "0",
        "--time",
        "2026-12-12T05:00:00Z",
    ]);
    assert!(!ok && err.contains("ra_h"), "{err}");
    let (ok, _, err) = torus(&["pointing", "--ra", "1", "--dec", "0", "--time", "yesterday"]);
    assert!(!ok && err.contains("RFC 3339"), "{err}");
}

#[test]
fn workspace_reports_the_area_and_draws_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let svg = dir.path().join("ws.svg");
    let w = json(&[
        "workspace",
        "--step",
        "4",
        "--plot",
        svg.to_str().expect("utf8"),
        "--json",
    ]);
    assert!(w["reachable"].as_u64().expect("reachable") > 0);
    assert!(w["refused"]["below_horizon"].as_u64().expect("horizon") > 0);
    // With the shipped limits every direction above the horizon limit is accepted.
    assert!(
        w["sky_coverage_above_horizon"].as_f64().expect("coverage") > 0.99,
        "{w}"
    );
    let text = std::fs::read_to_string(&svg).expect("svg");
    assert!(text.starts_with("<svg") && text.contains("working area"));
}
