//! `torus paper`: the paper's eight scenarios and Table 1, on the paper's plant and the twin,
//! in process and through the node stack.

use crate::common::{json, torus};
use serde_json::Value;

#[test]
fn paper_json_has_all_16_scenarios_with_documented_keys() {
    let v = json(&["paper", "--controller", "paper", "--json"]);
    let rows = v["scenarios"].as_array().expect("scenarios array");
    assert_eq!(rows.len(), 16);
    let mut seen = std::collections::BTreeSet::new();
    for r in rows {
        for k in [
            "axis",
            "loop",
            "test",
            "controller",
            "tss_s",
            "overshoot_pct",
            "ess",
            "u_max_hz",
            "meets",
            "paper",
        ] {
            assert!(r.get(k).is_some(), "missing {k} in {r}");
        }
        for k in ["tss", "overshoot", "ess"] {
            assert!(r["meets"][k].is_boolean(), "meets.{k} in {r}");
        }
        for k in ["tss_s", "overshoot_pct", "ess", "u_max_hz"] {
            assert!(r["paper"][k].is_number(), "paper.{k} in {r}");
        }
        assert!(r["u_max_hz"].as_f64().expect("number") <= 350_000.0);
        seen.insert((
            r["axis"].to_string(),
            r["loop"].to_string(),
            r["test"].to_string(),
            r["controller"].to_string(),
        ));
    }
    assert_eq!(seen.len(), 16, "every combination once");
}

/// `--plant twin` runs the same scenarios on the twin (the shipped mechanics): other figures,
/// said in the JSON; the paper's plant is the default.
#[test]
fn paper_on_the_twin_runs_the_same_scenarios_on_other_figures() {
    let paper = json(&["paper", "--controller", "pid", "--json"]);
    let twin = json(&["paper", "--controller", "pid", "--plant", "twin", "--json"]);
    assert_eq!(
        (paper["plant"].as_str(), twin["plant"].as_str()),
        (Some("paper"), Some("twin"))
    );
    let (p, t) = (
        paper["scenarios"].as_array().expect("scenarios"),
        twin["scenarios"].as_array().expect("scenarios"),
    );
    assert_eq!(p.len(), 8);
    assert_eq!(t.len(), 8);
    for (a, b) in p.iter().zip(t) {
        for k in ["axis", "loop", "test", "controller"] {
            assert_eq!(a[k], b[k]);
        }
    }
    assert!(
        p.iter().zip(t).all(|(a, b)| a["ess"] != b["ess"]),
        "friction and wind leave their mark on every scenario"
    );
}

/// The dither of `[axis.*.friction_compensation]` takes the stick-slip out of the position
/// MPC's sidereal tracking on the twin (true axis error, in process), says what it added, and
/// `--no-friction-compensation` leaves it out.
#[test]
fn dither_takes_the_stick_slip_out_of_sidereal_tracking_on_the_twin() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut shipped = torus_testing::shipped();
    for a in [&mut shipped.axis.ascension, &mut shipped.axis.declination] {
        a.friction_compensation.dither_hz = 20_000.0;
    }
    let cfg = torus_testing::write_config(dir.path(), &shipped);
    let run = |extra: &[&str]| {
        let mut args = vec![
            "--config",
            cfg.to_str().expect("utf-8"),
            "simulate",
            "--axis",
            "ascension",
            "--loop",
            "position",
            "--controller",
            "mpc",
            "--test",
            "sidereal",
            "--plant",
            "twin",
            "--duration",
            "120",
            "--json",
        ];
        args.extend_from_slice(extra);
        json(&args)
    };
    let (with, without) = (run(&[]), run(&["--no-friction-compensation"]));
    let rms = |v: &Value| v["sidereal"]["rms_error_arcsec"].as_f64().expect("rms");
    assert_eq!(with["friction_compensation"]["dither_hz"], 20000.0);
    assert!(without.get("friction_compensation").is_none(), "{without}");
    assert!(
        rms(&with) < 0.5 * rms(&without),
        "with the dither {:.1}″, without {:.1}″",
        rms(&with),
        rms(&without)
    );
    // The stick-slip limit cycle shows as the error's strongest line (a few seconds'
    // period) and as windows in which the axis does not advance; the dither shrinks both.
    let line = |v: &Value| {
        v["sidereal"]["lines"][0]["amplitude"]
            .as_f64()
            .expect("line")
    };
    let stops = |v: &Value| v["sidereal"]["stops"].as_u64().expect("stops");
    assert!(line(&with) < 0.5 * line(&without), "{with} {without}");
    assert!(stops(&with) < stops(&without), "{with} {without}");
    assert_eq!(with["sidereal"]["windows"], 500);
}

/// MPC meets every Table 1 requirement (tss, %OS, ess) in all 8 scenarios of the paper's
/// in-process simulation, within the 350 kHz drive limit; the paper has no MPC row.
#[test]
fn mpc_meets_table_1_in_all_8_paper_scenarios() {
    let v = json(&["paper", "--controller", "mpc", "--json"]);
    let rows = v["scenarios"].as_array().expect("scenarios");
    assert_eq!(rows.len(), 8);
    for r in rows {
        for k in ["tss", "overshoot", "ess"] {
            assert_eq!(r["meets"][k], true, "meets.{k}: {r}");
        }
        assert!(r["u_max_hz"].as_f64().expect("u_max") <= 350_000.0, "{r}");
        assert!(r["paper"].is_null(), "{r}");
        assert_eq!(r["design"]["method"], "mpc");
    }
}

/// The same scenarios through the node stack (encoder, driver, controller nodes on the
/// in-memory bus, stepped SYNC, whole encoder counts): with the encoder interface timing its
/// count edges (the shipped simulation), MPC meets Table 1 in all 8 scenarios.
#[test]
fn mpc_over_the_bus_meets_table_1_in_all_8_scenarios() {
    let v = json(&["paper", "--controller", "mpc", "--bus", "--json"]);
    // Deterministic: the step and the load are placed by the plant, not by when the
    // scenario's task gets to run.
    let again = json(&["paper", "--controller", "mpc", "--bus", "--json"]);
    assert_eq!(v, again, "two runs over the bus differ");
    let rows = v["scenarios"].as_array().expect("scenarios");
    assert_eq!(rows.len(), 8);
    for r in rows {
        for k in ["tss", "overshoot", "ess"] {
            assert_eq!(r["meets"][k], true, "meets.{k}: {r}");
        }
        assert!(r["u_max_hz"].as_f64().expect("u_max") <= 350_000.0, "{r}");
    }
}

/// What ships meets the specification on the paper's plant: the shipped configuration's law on
/// each loop (the MPC on every loop, the dither on the position loops), through the node stack
/// on whole encoder counts, meets Table 1 in all 8 scenarios.
#[test]
fn the_shipped_laws_meet_table_1_on_every_loop_over_the_bus() {
    // A stepped run says nothing it should not: no flood (the SYNC producer's window is the
    // cycle it starts) and no cycle budget (wall time means nothing there).
    let (ok, out, err) = torus(&["paper", "--controller", "configured", "--bus", "--json"]);
    assert!(ok, "{err}");
    assert!(!err.contains("WARN"), "{err}");
    let v: Value = serde_json::from_str(&out).expect("JSON");
    let rows = v["scenarios"].as_array().expect("scenarios");
    assert_eq!(rows.len(), 8);
    for r in rows {
        assert_eq!(r["controller"], "mpc", "{r}");
        let dither = r["friction_compensation"]["dither_hz"].as_f64();
        let want = if r["loop"] == "position" {
            20_000.0
        } else {
            0.0
        };
        assert_eq!(dither.unwrap_or(0.0), want, "{r}");
        for k in ["tss", "overshoot", "ess"] {
            assert_eq!(r["meets"][k], true, "meets.{k}: {r}");
        }
        assert!(r["u_max_hz"].as_f64().expect("u_max") <= 350_000.0, "{r}");
    }
}

/// Counts only (`edge_timing = false`, like the sysfs counter backend): the velocity loops'
/// load steps cannot meet Table 1 for any causal controller. With whole counts every 10 ms a
/// load is seen two periods late at the earliest, and the smallest peak deviation possible is
/// then 5.2 % (ascension) — docs/controllers.md, "MPC". Everything else still meets it.
#[test]
fn mpc_on_counts_only_misses_just_the_quantisation_bounded_load_steps() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut shipped = torus_testing::shipped();
    assert!(shipped.simulation.edge_timing);
    shipped.simulation.edge_timing = false;
    let cfg = torus_testing::write_config(dir.path(), &shipped);
    let c = cfg.to_str().expect("utf8");
    let v = json(&[
        "--config",
        c,
        "paper",
        "--controller",
        "mpc",
        "--bus",
        "--json",
    ]);
    let rows = v["scenarios"].as_array().expect("scenarios");
    assert_eq!(rows.len(), 8);
    for r in rows {
        let all = ["tss", "overshoot", "ess"]
            .iter()
            .all(|k| r["meets"][*k] == true);
        if r["loop"] == "velocity" && r["test"] == "disturbance" {
            assert!(
                r["meets"]["tss"] == true && r["meets"]["ess"] == true,
                "{r}"
            );
            let os = r["overshoot_pct"].as_f64().expect("%OS");
            assert!((5.0..15.0).contains(&os), "{r}");
        } else {
            assert!(all, "{r}");
        }
        assert!(r["u_max_hz"].as_f64().expect("u_max") <= 350_000.0, "{r}");
    }
}

/// The state-feedback velocity designs, run pole-matched at 10 ms, land on the paper's
/// continuous-time results (Table 6 and 8): ascension 0.22 s / 4.5 % / 162 kHz, declination
/// 0.5 s / 9.8 % / 170 kHz.
#[test]
fn sf_velocity_rows_reproduce_the_paper() {
    let v = json(&["paper", "--controller", "sf", "--json"]);
    let row = |axis: &str| {
        v["scenarios"]
            .as_array()
            .and_then(|a| {
                a.iter().find(|r| {
                    r["axis"] == axis && r["loop"] == "velocity" && r["test"] == "tracking"
                })
            })
            .cloned()
            .expect("row")
    };
    let asc = row("ascension");
    assert!(
        (asc["tss_s"].as_f64().expect("n") - 0.22).abs() < 0.01,
        "{asc}"
    );
    assert!(
        (asc["overshoot_pct"].as_f64().expect("n") - 4.5).abs() < 0.3,
        "{asc}"
    );
    assert!(
        (asc["u_max_hz"].as_f64().expect("n") - 162e3).abs() < 5e3,
        "{asc}"
    );
    let dec = row("declination");
    assert!(
        (dec["tss_s"].as_f64().expect("n") - 0.5).abs() < 0.06,
        "{dec}"
    );
    assert!(
        (dec["overshoot_pct"].as_f64().expect("n") - 9.8).abs() < 0.5,
        "{dec}"
    );
    assert!(
        (dec["u_max_hz"].as_f64().expect("n") - 170e3).abs() < 6e3,
        "{dec}"
    );
}

#[test]
fn paper_plots_writes_one_svg_per_scenario() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path().to_str().expect("utf8");
    let (ok, _, err) = torus(&["paper", "--controller", "pid", "--plots", d]);
    assert!(ok, "{err}");
    let svgs: Vec<_> = std::fs::read_dir(dir.path())
        .expect("dir")
        .filter_map(|e| e.ok())
        .filter(|e| e.path().extension().is_some_and(|x| x == "svg"))
        .collect();
    assert_eq!(svgs.len(), 8);
    let text = std::fs::read_to_string(dir.path().join("ascension-velocity-pid-tracking.svg"))
        .expect("svg");
    assert!(text.starts_with("<svg") && text.contains("350 kHz limit"));
}
