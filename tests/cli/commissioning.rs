//! Commissioning from the command line: `torus experiment` → `torus identify` → `torus
//! design`, for the linear model and for friction and play.

use crate::common::{json, torus};

/// experiment → identify → design, as a person on the mount would run it (simulated plant).
#[test]
fn experiment_identify_design_pipeline() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = dir.path().join("dec.csv");
    let slow = dir.path().join("slow.csv");
    let p = |x: &std::path::Path| x.to_str().expect("utf8").to_string();
    let (ok, _, err) = torus(&[
        "experiment",
        "--axis",
        "declination",
        "--sim",
        "--levels",
        "100k,250k,325k",
        "--out",
        &p(&csv),
    ]);
    assert!(ok, "{err}");
    let (ok, _, err) = torus(&[
        "experiment",
        "--axis",
        "declination",
        "--sim",
        "--levels",
        "20k",
        "--out",
        &p(&slow),
    ]);
    assert!(ok, "{err}");
    let text = std::fs::read_to_string(&csv).expect("csv");
    assert!(
        text.contains("# velocity: count-difference")
            && text.contains("t_s,u_hz,position_deg,velocity_deg_s")
    );
    let v = json(&[
        "identify",
        &p(&csv),
        &p(&slow),
        "--min-input",
        "50000",
        "--json",
    ]);
    let (k, a1, a0) = (
        v["num"][0].as_f64().expect("K"),
        v["den"][1].as_f64().expect("a1"),
        v["den"][2].as_f64().expect("a0"),
    );
    for (got, want) in [(k, 0.1267), (a1, 34.72), (a0, 2018.0)] {
        assert!((got - want).abs() / want < 0.01, "identified {k} {a1} {a0}");
    }
    assert_eq!(
        v["skipped"].as_array().map(Vec::len),
        Some(1),
        "the 20 kHz set is below --min-input"
    );
    let model = dir.path().join("model.json");
    std::fs::write(&model, v.to_string()).expect("model");
    let d = json(&[
        "design",
        "--axis",
        "declination",
        "--loop",
        "velocity",
        "--controller",
        "sf",
        "--model",
        &p(&model),
        "--json",
    ]);
    let k2 = d["k2"].as_f64().expect("k2");
    assert!((k2 - 115_297.94).abs() / 115_297.94 < 0.02, "k2 {k2}");
    assert!(d["simulation"]["meets"]["ess"].as_bool().expect("meets"));
}

#[test]
fn identify_names_the_bad_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let f = dir.path().join("bad.csv");
    std::fs::write(
        &f,
        "# x: y\nt_s,u_hz,position_deg,velocity_deg_s\n0,1,0,0\n0.01,2,0,0\n0.01,3,0,0\n",
    )
    .expect("write");
    let (ok, _, err) = torus(&["identify", f.to_str().expect("utf8")]);
    assert!(
        !ok && err.contains("line 5") && err.contains("time"),
        "{err}"
    );
    std::fs::write(&f, "t_s,u_hz,position_deg,velocity_deg_s\n0,1,0,nan\n").expect("write");
    let (ok, _, err) = torus(&["identify", f.to_str().expect("utf8")]);
    assert!(!ok && err.contains("line 2"), "{err}");
}

/// A recording of normal operation (closed loop, starting mid-motion, taken by `torus record`
/// over vcan) identifies the declination model: the file's `initial_state: operating` makes
/// the fit estimate the initial state. A bad `initial_state` line is refused by name.
#[test]
fn identify_a_recording_of_operation() {
    let file = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/data/recorded-declination-step.csv"
    );
    let (ok, out, err) = torus(&["identify", "--json", file]);
    assert!(ok, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    assert_eq!(v["initial_state"], "estimate");
    let (k, a1, a0) = (
        v["num"][0].as_f64().expect("K"),
        v["den"][1].as_f64().expect("a1"),
        v["den"][2].as_f64().expect("a0"),
    );
    for (got, want) in [(k / a0, 0.1267 / 2018.0), (a1, 34.72), (a0, 2018.0)] {
        assert!((got - want).abs() / want < 0.02, "K {k} a1 {a1} a0 {a0}");
    }
    assert!(v["fit_pct"].as_f64().expect("fit") > 95.0, "{v}");
    let dir = tempfile::tempdir().expect("tempdir");
    let bad = dir.path().join("bad.csv");
    let text = std::fs::read_to_string(file).expect("read");
    std::fs::write(
        &bad,
        text.replace("# initial_state: operating", "# initial_state: moving"),
    )
    .expect("write");
    let (ok, _, err) = torus(&["identify", bad.to_str().expect("utf8")]);
    assert!(!ok && err.contains("initial_state: moving"), "{err}");
}

/// The friction test on a twin whose mechanics the identifier is not shown (another mount
/// than the shipped one, on a calm night: no gusts), then `torus identify --friction` with the
/// shipped configuration: breakaway, sliding friction and viscous within 10 %, the play within
/// 2″, the load found, and a configuration block that reads back.
#[test]
fn friction_test_then_identify_recovers_a_hidden_mount() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut hidden = torus_testing::shipped();
    let dec = &mut hidden.simulation.mechanics.declination;
    dec.friction.breakaway_hz = 16_500.0;
    dec.friction.coulomb_hz = 12_000.0;
    dec.friction.viscous_hz_per_deg_s = 650.0;
    dec.backlash_arcsec = 22.0;
    dec.wind.mean_hz = -3_000.0;
    dec.wind.gust_rms_hz = 0.0;
    let sliding = dec.friction.coulomb_hz + dec.cable.hysteresis_hz;
    let hidden_cfg = torus_testing::write_config(dir.path(), &hidden);
    let csv = dir.path().join("dec-friction.csv");
    let p = |x: &std::path::Path| x.to_str().expect("utf8").to_string();
    let written = json(&[
        "--config",
        &p(&hidden_cfg),
        "experiment",
        "--axis",
        "declination",
        "--friction",
        "--sim",
        "--out",
        &p(&csv),
        "--json",
    ]);
    assert!(written["failure"].is_null(), "{written}");
    let text = std::fs::read_to_string(&csv).expect("csv");
    assert!(
        text.contains("source: simulated plant (twin"),
        "the twin by default"
    );
    assert!(text.contains("t_s,u_hz,position_deg,velocity_deg_s,segment"));

    let v = json(&["identify", "--friction", &p(&csv), "--json"]);
    let near = |key: &str, want: f64, tol: f64| {
        let got = v[key]["value"].as_f64().unwrap_or(f64::NAN);
        assert!(
            (got - want).abs() <= tol,
            "{key}: {got} against {want}: {v}"
        );
        assert!(
            v[key]["sigma"].as_f64().is_some_and(|s| s >= 0.0),
            "{key}: {v}"
        );
    };
    near("breakaway_hz", 16_500.0, 1_650.0);
    near("coulomb_hz", sliding, 0.1 * sliding);
    near("viscous_hz_per_deg_s", 650.0, 65.0);
    near("backlash_arcsec", 22.0, 2.0);
    near("load_hz", -3_000.0, 300.0);
    assert_eq!(v["axis"], "declination");

    // The block is configuration: pasted into a configuration, it loads.
    let block = v["config_block"].as_str().expect("block");
    let base = std::fs::read_to_string(&hidden_cfg).expect("config");
    let start = base
        .find("[simulation.mechanics.declination]")
        .expect("section");
    let end = base[start..]
        .find("\n[scenario]")
        .map_or(base.len(), |e| start + e);
    let pasted = dir.path().join("pasted.toml");
    std::fs::write(
        &pasted,
        format!("{}{block}{}", &base[..start], &base[end..]),
    )
    .expect("write");
    let (ok, _, err) = torus(&[
        "--config",
        &p(&pasted),
        "model",
        "--axis",
        "declination",
        "--loop",
        "velocity",
        "--json",
    ]);
    assert!(ok, "the identified block loads: {err}\n{block}");
}

/// What cannot be a friction test is refused with the reason: a position loop, a file
/// without its segment column, a bad segment code named by its line.
#[test]
fn friction_test_and_identification_refuse_what_they_cannot_use() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("x.csv");
    let out_s = out.to_str().expect("utf8");
    let (ok, _, err) = torus(&[
        "experiment",
        "--axis",
        "ascension",
        "--loop",
        "position",
        "--friction",
        "--sim",
        "--out",
        out_s,
    ]);
    assert!(!ok && err.contains("open-loop"), "{err}");
    // `torus identify --friction` on a file with this text: its error.
    let refused = |text: &str| {
        std::fs::write(&out, text).expect("write");
        let (ok, _, err) = torus(&["identify", "--friction", out_s]);
        assert!(!ok, "{text} was identified");
        err
    };
    let err = refused("# axis: ascension\nt_s,u_hz,position_deg,velocity_deg_s\n0,0,0,0\n");
    assert!(err.contains("segment"), "{err}");
    let err = refused(
        "# axis: ascension\nt_s,u_hz,position_deg,velocity_deg_s,segment\n0,0,0,0,100000\n0.01,0,0,0,7\n",
    );
    assert!(err.contains("line 4"), "{err}");
    let err = refused("t_s,u_hz,position_deg,velocity_deg_s,segment\n0,0,0,0,100000\n");
    assert!(err.contains("# axis:"), "{err}");
}
