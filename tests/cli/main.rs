//! The `torus` binary as a user runs it: real processes, real files, JSON parsed back.

#[path = "../common/mod.rs"]
mod common;

mod commissioning;

use common::{json, torus};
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

/// What ships meets the specification: the shipped configuration's law on each loop (the MPC
/// on the velocity loops, the PID on the position loops), through the node stack on whole
/// encoder counts, meets Table 1 in all 8 scenarios.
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
        let law = if r["loop"] == "velocity" {
            "mpc"
        } else {
            "pid"
        };
        assert_eq!(r["controller"], law, "{r}");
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

#[test]
fn bad_arguments_get_clear_errors() {
    let (ok, _, err) = torus(&[
        "simulate",
        "--axis",
        "ascension",
        "--loop",
        "velocity",
        "--test",
        "sidereal",
    ]);
    assert!(
        !ok && err.contains("sidereal tracking is a position-loop test"),
        "{err}"
    );
    let (ok, _, err) = torus(&[
        "simulate",
        "--axis",
        "ascension",
        "--loop",
        "velocity",
        "--duration",
        "-1",
    ]);
    assert!(!ok && err.contains("--duration"), "{err}");
    let (ok, _, err) = torus(&["simulate", "--axis", "north", "--loop", "velocity"]);
    assert!(!ok && err.contains("invalid value 'north'"), "{err}");
    // record: a pretrigger needs a trigger; a missing interface is named, with the fix, once.
    let record = [
        "record",
        "--axis",
        "declination",
        "--out",
        "/nonexistent/x.csv",
    ];
    let (ok, _, err) = torus(&[&record[..], &["--pretrigger", "5"]].concat());
    assert!(!ok && err.contains("--trigger"), "{err}");
    let (ok, _, err) = torus(&[&record[..], &["--can", "notacan0"]].concat());
    assert!(
        !ok && err.contains("is `notacan0` up?")
            && err.matches("opening CAN interface notacan0").count() == 1,
        "{err}"
    );
    // record --mcap: from CAN or from Zenoh, not both, and not mixed with the CSV recorder's
    // options; a missing interface said so before any file is made.
    let out_dir = tempfile::tempdir().expect("tempdir");
    let out = out_dir.path().join("x.mcap");
    let out_s = out.to_str().expect("utf8");
    let (ok, _, err) = torus(&["record"]);
    assert!(
        !ok && err.contains("--axis") && err.contains("--out"),
        "{err}"
    );
    let (ok, _, err) = torus(&["record", "--mcap", out_s, "--can", "notacan0"]);
    assert!(!ok && err.contains("is `notacan0` up?"), "{err}");
    assert!(!out.exists(), "a refused recording makes no file");
    let (ok, _, err) = torus(&[
        "record",
        "--mcap",
        out_s,
        "--can",
        "notacan0",
        "--zenoh",
        "tcp/127.0.0.1:1",
    ]);
    assert!(!ok && err.contains("not both"), "{err}");
    // replay: a file that is not a recording, a recording without frames onto a bus, a speed.
    let dir = tempfile::tempdir().expect("tempdir");
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not a recording").expect("write");
    let (ok, _, err) = torus(&["replay", junk.to_str().expect("utf8"), "--can", "notacan0"]);
    assert!(!ok && err.contains("no MCAP magic"), "{err}");
    let (ok, _, err) = torus(&["replay", "/nonexistent.mcap", "--can", "notacan0"]);
    assert!(!ok && err.contains("reading /nonexistent.mcap"), "{err}");
    let (ok, _, err) = torus(&["replay", junk.to_str().expect("utf8")]);
    assert!(!ok && err.contains("--can"), "{err}");
    let (ok, _, err) = torus(&["record", "--mcap", out_s, "--axis", "ascension"]);
    assert!(!ok && err.contains("cannot be used with"), "{err}");
    let (ok, _, err) = torus(&[
        "record",
        "--mcap",
        out_s,
        "--zenoh",
        "tcp/127.0.0.1:1",
        "--duration",
        "0",
    ]);
    assert!(!ok && err.contains("positive number of seconds"), "{err}");
}

/// `torus hw check` on a box whose devices are a fake sysfs tree: finds the PWM chip and the
/// counter, reports the missing GPIO chip by its config key, exits non-zero.
#[test]
fn hw_check_probes_a_box_and_names_what_is_missing() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path();
    std::fs::create_dir_all(root.join("pwmchip0")).expect("pwm");
    std::fs::write(root.join("pwmchip0/npwm"), "2\n").expect("npwm");
    std::fs::write(root.join("pwmchip0/export"), "").expect("export");
    std::fs::create_dir_all(root.join("counter0/count0")).expect("counter");
    std::fs::write(root.join("counter0/count0/count"), "1234\n").expect("count");
    std::fs::write(root.join("counter0/count0/function"), "quadrature x4\n").expect("function");
    let mut cfg = torus_testing::shipped();
    let ra = cfg
        .boxes
        .get_mut("ra")
        .expect("the shipped config has box ra");
    ra.pwm_chip = root.join("pwmchip0");
    ra.gpio_chip = root.join("gpiochip9");
    ra.counter = root.join("counter0/count0");
    let cfg_path = torus_testing::write_config(root, &cfg);
    let c = cfg_path.to_str().expect("utf8");
    let (ok, out, _) = torus(&["--config", c, "hw", "check", "--box", "ra", "--json"]);
    assert!(!ok, "a missing GPIO chip fails the check");
    let v: Value = serde_json::from_str(&out).expect("json");
    let devices = v["devices"].as_array().expect("devices");
    let by = |d: &str| devices.iter().find(|x| x["device"] == d).cloned().expect(d);
    assert_eq!(by("pwm")["ok"], true, "{v}");
    assert_eq!(by("counter")["ok"], true, "{v}");
    assert!(
        by("counter")["found"]
            .as_str()
            .expect("found")
            .contains("1234 counts")
    );
    let gpio = by("gpio");
    assert_eq!(gpio["ok"], false);
    assert_eq!(gpio["key"], "boxes.ra.gpio_chip");
    assert!(gpio["error"].as_str().expect("error").contains("gpiochip9"));
}

#[test]
fn hw_jog_refuses_without_yes_and_above_the_jog_limit() {
    let (ok, _, err) = torus(&["hw", "jog", "--box", "dec", "--hz", "1000"]);
    assert!(!ok && err.contains("--yes"), "{err}");
    let (ok, _, err) = torus(&[
        "hw",
        "jog",
        "--axis",
        "declination",
        "--hz",
        "-60000",
        "--yes",
    ]);
    assert!(!ok && err.contains("jog_limit_hz"), "{err}");
    let (ok, _, err) = torus(&["node", "driver", "--box", "ra", "--axis", "declination"]);
    assert!(
        !ok && err.contains("box `ra` drives the ascension axis"),
        "{err}"
    );
}

/// Real character-device GPIO lines where the kernel has gpio-sim (configfs). Debian's stock
/// kernel and this CI kernel have neither gpio-sim nor gpio-mockup: `#[ignore]`d, and
/// `scripts/test` runs it where `/sys/kernel/config/gpio-sim` exists. The line logic is
/// tested everywhere with the release-on-close double in nodes/tests/linux_hw.rs.
#[test]
#[ignore = "needs gpio-sim (/sys/kernel/config/gpio-sim): scripts/test runs it where the kernel has it"]
fn gpio_lines_on_gpio_sim_when_available() {
    let configfs = std::path::Path::new("/sys/kernel/config/gpio-sim");
    assert!(
        configfs.exists(),
        "this kernel has no gpio-sim (/sys/kernel/config/gpio-sim missing)"
    );
    // gpio-sim: create a bank of 8 lines, request the enable line through GpioLine, check the
    // simulated line level follows, release, check it falls back to the pull-down.
    let dev = configfs.join(format!("torus{}", std::process::id()));
    let bank = dev.join("bank0");
    std::fs::create_dir_all(&bank).expect("gpio-sim device");
    std::fs::write(bank.join("num_lines"), "8").expect("num_lines");
    std::fs::write(dev.join("live"), "1").expect("live");
    let chip = std::fs::read_to_string(bank.join("chip_name")).expect("chip_name");
    let chip_path = std::path::PathBuf::from(format!("/dev/{}", chip.trim()));
    let value = |line: u32| {
        let sysfs = std::fs::read_dir(format!("/sys/bus/gpio/devices/{}", chip.trim()))
            .ok()
            .and_then(|_| {
                std::fs::read_to_string(format!(
                    "/sys/devices/platform/{}/{}/sim_gpio{line}/value",
                    std::fs::read_to_string(dev.join("dev_name"))
                        .unwrap_or_default()
                        .trim(),
                    chip.trim()
                ))
                .ok()
            });
        sysfs.map(|v| v.trim() == "1")
    };
    {
        let mut line = torus_nodes::linux::GpioLine::request(
            &chip_path,
            3,
            "torus-test",
            "boxes.test.enable_line",
        )
        .expect("request");
        torus_nodes::linux::OutputLine::set(&mut line, true).expect("set");
        if let Some(v) = value(3) {
            assert!(v, "line 3 high while requested");
        }
    }
    if let Some(v) = value(3) {
        assert!(!v, "line 3 low once released (pull-down)");
    }
    let _ = std::fs::write(dev.join("live"), "0");
    let _ = std::fs::remove_dir(&bank);
    let _ = std::fs::remove_dir(&dev);
}

/// `torus pointing-model fit|show|clear` on files: the fit recovers the terms that made the
/// observations, a file that is not observations is refused and the model stays.
#[test]
fn pointing_model_fit_show_and_clear() {
    use torus_control::mount::{AxisAngles, PierSide};
    use torus_control::pointing::{Observation, PointingTerms};
    let truth = PointingTerms {
        ih: 200.0,
        id: -100.0,
        ma: 60.0,
        me: -40.0,
        ..Default::default()
    };
    let obs: Vec<Observation> = (0..12)
        .map(|k| {
            let ha = -60.0 + 10.0 * f64::from(k);
            let dec = -30.0 + 7.0 * f64::from(k);
            let side = if ha < 0.0 {
                PierSide::West
            } else {
                PierSide::East
            };
            let sky = AxisAngles::from_hadec(ha, dec, side);
            Observation {
                mount: truth.to_mount(sky, 4.6015),
                sky,
            }
        })
        .collect();
    let dir = tempfile::tempdir().expect("tempdir");
    let (obs_file, model) = (dir.path().join("obs.json"), dir.path().join("model.json"));
    std::fs::write(&obs_file, serde_json::to_string(&obs).expect("json")).expect("write");
    let m = model.to_str().expect("utf8");
    let v = json(&[
        "pointing-model",
        "fit",
        obs_file.to_str().expect("utf8"),
        "--file",
        m,
        "--json",
    ]);
    assert!(
        (v["terms"]["ih"].as_f64().expect("ih") - 200.0).abs() < 1e-6,
        "{v}"
    );
    assert!(
        (v["terms"]["me"].as_f64().expect("me") + 40.0).abs() < 1e-6,
        "{v}"
    );
    let (ok, out, _) = torus(&["pointing-model", "show", "--file", m]);
    assert!(
        ok && out.contains("IH") && out.contains("12 observations"),
        "{out}"
    );
    // Not observations: refused, and the model file stays as it was.
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "{\"not\": \"observations\"}").expect("write");
    let before = std::fs::read_to_string(&model).expect("model");
    let (ok, _, err) = torus(&[
        "pointing-model",
        "fit",
        bad.to_str().expect("utf8"),
        "--file",
        m,
    ]);
    assert!(!ok && err.contains("neither a model file"), "{err}");
    assert_eq!(std::fs::read_to_string(&model).expect("model"), before);
    let (ok, _, err) = torus(&["pointing-model", "clear", "--file", m]);
    assert!(ok, "{err}");
    let v = json(&["pointing-model", "show", "--file", m, "--json"]);
    assert!(v["terms"]["ih"] == 0.0, "{v}");
}

/// `torus sim` with no script powers up as the mount does: parked, waiting for clients, until
/// Ctrl-C; its status line (one plain line a second into a pipe) shows the mount's state and
/// who is connected to the servers it started.
#[test]
fn sim_waits_parked_for_clients_until_ctrl_c() {
    use std::io::{BufRead, BufReader};
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(["sim", "--zenoh-listen", "tcp/127.0.0.1:47941"])
        .args([
            "--alpaca-listen",
            "127.0.0.1:47942",
            "--alpaca-discovery",
            "off",
        ])
        .args([
            "--lx200-listen",
            "127.0.0.1:47943",
            "--stellarium-listen",
            "off",
        ])
        .args([
            "--indi-listen",
            "127.0.0.1:47944",
            "--web-listen",
            "127.0.0.1:47945",
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("torus sim");
    let mut lines = BufReader::new(child.stderr.take().expect("stderr")).lines();
    let mut next_line = |what: &str| loop {
        let l = lines
            .next()
            .unwrap_or_else(|| panic!("sim ended before {what}"))
            .expect("line");
        if l.contains(what) {
            return l;
        }
    };
    next_line("INDI server listening on 127.0.0.1:47944");
    let l = next_line("mount Parked");
    assert!(l.contains("Idle/Enabled"), "drives enabled, axes idle: {l}");
    // An INDI client connects: the line counts it.
    let client = std::net::TcpStream::connect("127.0.0.1:47944").expect("connect");
    let l = next_line("indi 1");
    assert!(l.contains("zenoh "), "the gateways' own sessions: {l}");
    drop(client);
    let killed = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    std::thread::spawn(move || for _ in lines {});
    let out = child.wait_with_output().expect("sim");
    assert!(out.status.success(), "Ctrl-C ends it cleanly");
}
