//! One loop at a time: `torus step` against MATLAB's figures, `torus model`, `torus simulate`.

use crate::common::{json, torus};

/// MATLAB's documented `stepinfo` example. MATLAB evaluates the response on its own grid
/// (here 0.08753 s: the sample nearest the true peak is at 8.0530 s); on that grid our
/// definitions give MATLAB's five figures to 1e-4.
#[test]
fn step_matches_matlab_documented_example_on_matlabs_grid() {
    let v = json(&[
        "step",
        "--num",
        "1,5,5",
        "--den",
        "1,1.65,5,6.5,2",
        "--dt",
        "0.08753260869565219",
        "--json",
    ]);
    let close = |k: &str, want: f64, tol: f64| {
        let got = v[k].as_f64().unwrap_or(f64::NAN);
        assert!((got - want).abs() < tol, "{k}: {got} vs MATLAB {want}");
    };
    close("rise_s", 3.8456, 1e-4);
    close("tss_s", 27.9762, 1e-4);
    close("overshoot_pct", 7.4915, 1e-3);
    close("peak", 2.6873, 1e-4);
    close("peak_s", 8.0530, 1e-4);
    close("final", 2.5, 1e-12);
}

/// On the default dense grid the figures are the continuous-time ones: within a small margin
/// of MATLAB's, which are limited by its 0.0875 s grid.
#[test]
fn step_default_grid_gives_continuous_time_values() {
    let v = json(&[
        "step",
        "--num",
        "1,5,5",
        "--den",
        "1,1.65,5,6.5,2",
        "--json",
    ]);
    let close = |k: &str, want: f64, tol: f64| {
        let got = v[k].as_f64().unwrap_or(f64::NAN);
        assert!((got - want).abs() < tol, "{k}: {got} vs {want}");
    };
    close("rise_s", 3.8456, 5e-3);
    close("tss_s", 27.9762, 5e-3);
    close("peak", 2.6873, 1e-3);
    close("peak_s", 8.0530, 0.04);
}

#[test]
fn step_refuses_unstable_and_malformed_systems() {
    let (ok, _, err) = torus(&["step", "--num", "1", "--den", "1,-1"]);
    assert!(!ok && err.contains("not asymptotically stable"), "{err}");
    let (ok, _, err) = torus(&["step", "--num", "1,2,3", "--den", "1,1"]);
    assert!(!ok && err.contains("improper"), "{err}");
}

#[test]
fn model_json_gives_tf_state_space_and_zoh() {
    let v = json(&[
        "model",
        "--axis",
        "ascension",
        "--loop",
        "velocity",
        "--discrete",
        "--json",
    ]);
    assert_eq!(v["den"], serde_json::json!([1.0, 52.0, 1566.5]));
    assert_eq!(v["a"], serde_json::json!([[-52.0, -1566.5], [1.0, 0.0]]));
    assert_eq!(v["c"], serde_json::json!([0.0, 0.09809]));
    let d = &v["discrete"];
    assert_eq!(d["ts"], 0.01);
    // ZOH poles are e^{s·Ts} of the continuous poles −26 ± 29.72j.
    let p = d["poles"][0].as_array().expect("pole");
    let z = (p[0].as_f64().expect("re")).hypot(p[1].as_f64().expect("im"));
    assert!((z - (-0.26f64).exp()).abs() < 1e-9, "|z| = {z}");
}

#[test]
fn simulate_json_has_scenario_keys_and_writes_csv_and_plot() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("run.csv");
    let svg = dir.path().join("run.svg");
    let v = json(&[
        "simulate",
        "--axis",
        "declination",
        "--loop",
        "velocity",
        "--controller",
        "sf",
        "--json",
        "--csv",
        csv.to_str().expect("utf8"),
        "--plot",
        svg.to_str().expect("utf8"),
    ]);
    for k in [
        "tss_s",
        "overshoot_pct",
        "ess",
        "u_max_hz",
        "meets",
        "paper",
    ] {
        assert!(v.get(k).is_some(), "missing {k}");
    }
    let text = std::fs::read_to_string(&csv).expect("csv");
    let mut lines = text.lines();
    assert!(lines.next().expect("comment").starts_with('#'));
    assert_eq!(lines.next(), Some("t_s,reference,output,u_hz"));
    assert_eq!(lines.count(), 2001, "2 s at 1 ms sub-steps, both ends");
    assert!(
        std::fs::read_to_string(&svg)
            .expect("svg")
            .contains("</svg>")
    );
}

#[test]
fn sidereal_tracking_reports_arcsecond_errors_with_quantisation() {
    let v = json(&[
        "simulate",
        "--axis",
        "ascension",
        "--loop",
        "position",
        "--controller",
        "pid",
        "--test",
        "sidereal",
        "--json",
    ]);
    let s = &v["sidereal"];
    let rms = s["rms_error_arcsec"].as_f64().expect("rms");
    let max = s["max_error_arcsec"].as_f64().expect("max");
    // One Gurley count is 12.76″: a quantised loop cannot hold the axis much better than that.
    assert!(
        rms > 0.0 && rms < 2.0 * 12.76 && max >= rms,
        "rms {rms}, max {max}"
    );
}

#[test]
fn no_saturation_lets_the_command_exceed_the_drive_limit() {
    let v = json(&[
        "simulate",
        "--axis",
        "ascension",
        "--loop",
        "position",
        "--no-saturation",
        "--duration",
        "20",
        "--json",
    ]);
    assert!(
        v["u_max_hz"].as_f64().expect("u") > 350_000.0,
        "{}",
        v["u_max_hz"]
    );
}
