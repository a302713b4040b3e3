//! Configuration errors name the key; the shipped file is the paper.

use torus_config::{ConfigError, TorusConfig};

const SHIPPED: &str = include_str!("../config/torus.toml");

fn load_variant(edit: impl Fn(&str) -> String) -> Result<TorusConfig, ConfigError> {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("torus.toml");
    std::fs::write(&path, edit(SHIPPED)).expect("write");
    TorusConfig::load(Some(&path))
}

#[test]
fn shipped_config_loads_and_holds_the_paper_gains() {
    let cfg = load_variant(|s| s.to_string()).expect("valid");
    let asc = cfg.axis(torus_control::axis::Axis::Ascension);
    assert_eq!(asc.model.a0, 1566.5);
    assert_eq!(asc.velocity.pid.kp, 73906.004);
    assert_eq!(asc.position.sf.k1, vec![-45.34, -1542.6, 83.47]);
}

#[test]
fn missing_key_is_named() {
    let err = load_variant(|s| s.replacen("kp = 73906.004\n", "", 1)).expect_err("missing kp");
    let msg = err.to_string();
    assert!(
        msg.contains("missing field `kp`") && msg.contains("axis.ascension.velocity.pid"),
        "{msg}"
    );
}

#[test]
fn wrong_type_is_named_with_its_line() {
    let err =
        load_variant(|s| s.replacen("ki = 151.872", "ki = \"fast\"", 1)).expect_err("wrong type");
    let msg = err.to_string();
    assert!(msg.contains("ki") && msg.contains("line"), "{msg}");
}

#[test]
fn non_finite_gain_is_named() {
    let err = load_variant(|s| s.replacen("kd = 481.80", "kd = nan", 1)).expect_err("nan");
    let msg = err.to_string();
    assert!(
        msg.contains("`axis.declination.velocity.pid.kd`") && msg.contains("finite"),
        "{msg}"
    );
    let err = load_variant(|s| s.replacen("k2 = 80.0", "k2 = inf", 1)).expect_err("inf");
    assert!(
        err.to_string().contains("`axis.ascension.position.sf.k2`"),
        "{err}"
    );
}

#[test]
fn unknown_key_is_rejected() {
    let err = load_variant(|s| s.replacen("period_s = 0.01", "period_s = 0.01\nperiod_ms = 10", 1))
        .expect_err("typo");
    assert!(err.to_string().contains("period_ms"), "{err}");
}

#[test]
fn wrong_number_of_state_gains_is_named() {
    let err =
        load_variant(|s| s.replacen("k1 = [187.98, 7248.94]", "k1 = [187.98]", 1)).expect_err("k1");
    let msg = err.to_string();
    assert!(
        msg.contains("axis.ascension.velocity.sf.k1") && msg.contains("needs 2"),
        "{msg}"
    );
}

#[test]
fn unreadable_file_names_the_path() {
    let err = TorusConfig::load(Some(std::path::Path::new("/nonexistent/torus.toml")))
        .expect_err("missing");
    assert!(err.to_string().contains("/nonexistent/torus.toml"), "{err}");
}

#[test]
fn built_in_copy_equals_the_shipped_file() {
    assert_eq!(torus_config::BUILTIN, SHIPPED);
}

/// The observatory's reference values in `torus_control::paper` (which the nodes' tests use
/// without a configuration file) are the shipped file's.
#[test]
fn shipped_site_and_mount_are_the_papers() {
    use torus_control::paper;
    let cfg = load_variant(|s| s.to_string()).expect("valid");
    assert_eq!(cfg.site, paper::site());
    assert_eq!(cfg.mount.working_area(), paper::working_area());
    assert_eq!(cfg.mount.frame().park, paper::PARK_DEG);
    let setup = cfg.mount_setup(true).expect("mount setup");
    assert_eq!(
        (setup.slew_velocity_deg_s, setup.slew_acceleration_deg_s2),
        (4.0, 2.0),
        "nodes/tests/common's mount setup"
    );
}

#[test]
fn bad_realtime_settings_are_named() {
    let err = load_variant(|s| s.replacen("policy = \"fifo\"", "policy = \"fast\"", 1))
        .expect_err("unknown policy");
    let msg = err.to_string();
    assert!(
        msg.contains("policy") && msg.contains("fifo") && msg.contains("line"),
        "{msg}"
    );
    let err = load_variant(|s| s.replacen("sync = 49", "sync = 100", 1)).expect_err("priority");
    let msg = err.to_string();
    assert!(
        msg.contains("`realtime.priority.sync`") && msg.contains("1..=99"),
        "{msg}"
    );
    let err = load_variant(|s| s.replacen("cycle_budget_us = 1000", "cycle_budget_us = 0", 1))
        .expect_err("budget");
    assert!(
        err.to_string().contains("`realtime.cycle_budget_us`"),
        "{err}"
    );
    let err = load_variant(|s| s.replacen("cpus = []", "cpus = [9999]", 1)).expect_err("cpus");
    assert!(err.to_string().contains("`realtime.cpus`"), "{err}");
}

/// `[simulation.mechanics.<axis>]`: absent in the shipped file (the paper's plant), read when
/// given, a bad number named with its axis.
#[test]
fn simulated_mechanics_are_read_and_bad_ones_named() {
    use torus_config::Plant;
    use torus_control::axis::Axis;
    let shipped = load_variant(|s| s.to_string()).expect("valid");
    // The twin's shipped numbers (docs/paper.md, "The twin's numbers"): a breakaway of 4 % of
    // the drive on RA, and PHD2's periodic-error profile at 10″ peak to peak.
    let ra = &shipped.simulation.mechanics.ascension;
    assert_eq!(ra.friction.breakaway_hz, 0.04 * shipped.control.u_limit_hz);
    let pe: Vec<f64> = (0..864_000)
        .map(|i| ra.periodic_error_arcsec(f64::from(i) * 0.1 * 15.041 / 3600.0))
        .collect();
    let pp =
        pe.iter().copied().fold(f64::MIN, f64::max) - pe.iter().copied().fold(f64::MAX, f64::min);
    assert!(
        (pp - 10.0).abs() < 0.05,
        "periodic error {pp}″ peak to peak over a day"
    );
    // The paper's plant has none of it, whatever the file says.
    for axis in Axis::ALL {
        assert_eq!(shipped.mechanics(Plant::Paper, axis), Default::default());
    }
    assert_eq!(
        shipped
            .mechanics(Plant::Twin, Axis::Declination)
            .backlash_arcsec,
        30.0
    );
    assert!(shipped.plant_sim(Plant::Twin).is_ok());
    // Without the section: no mechanics, the twin is the paper's plant.
    let bare = load_variant(|s| {
        let k = s
            .find("[simulation.mechanics.ascension]")
            .expect("mechanics");
        let end = s.find("[scenario]").expect("scenario");
        format!("{}{}", &s[..k], &s[end..])
    })
    .expect("without mechanics");
    assert_eq!(
        bare.simulation.mechanics,
        torus_config::SimulationMechanics::default()
    );
    let err = load_variant(|s| s.replace("backlash_arcsec = 30.0", "backlash_arcsec = -1.0"))
        .expect_err("negative play");
    let msg = err.to_string();
    assert!(
        msg.contains("simulation.mechanics.declination") && msg.contains("backlash_arcsec"),
        "{msg}"
    );
}

/// `[axis.<axis>.friction_compensation]`: the dither shipped on (±20 kHz, the period chosen per
/// axis), the take-up off; absent means off; a bad value is named with its axis.
#[test]
fn friction_compensation_is_read_and_bad_ones_named() {
    use torus_control::axis::{Axis, LoopKind};
    use torus_control::controller::ControllerKind;
    use torus_control::scenario::TestKind;
    let shipped = load_variant(|s| s.to_string()).expect("valid");
    for (axis, period) in [(Axis::Ascension, 4), (Axis::Declination, 6)] {
        let f = shipped.axis(axis).friction_compensation;
        assert_eq!(f.dither_hz, 20_000.0, "{axis}: the dither ships on");
        assert_eq!(f.backlash_arcsec, 0.0, "{axis}: the take-up ships off");
        assert_eq!(f.dither_period_cycles, period);
        let off =
            load_variant(|s| s.replace("dither_hz = 20000.0", "dither_hz = 0.0")).expect("off");
        assert!(
            off.axis(axis).friction_compensation.is_off(),
            "{axis}: 0 is off"
        );
        // The position loop's scenario carries it; the velocity loop's never does.
        let pos = shipped.scenario(
            &shipped.loop_build(axis, LoopKind::Position, ControllerKind::Mpc),
            TestKind::Sidereal,
        );
        assert_eq!(pos.friction.dither_hz, 20_000.0);
        let vel = shipped.scenario(
            &shipped.loop_build(axis, LoopKind::Velocity, ControllerKind::Mpc),
            TestKind::Tracking,
        );
        assert!(vel.friction.is_off());
    }
    let bare = load_variant(|s| {
        let k = s
            .find("[axis.declination.friction_compensation]")
            .expect("section");
        let end = s.find("[axis.declination.model]").expect("model");
        format!("{}{}", &s[..k], &s[end..])
    })
    .expect("without the section");
    assert!(bare.axis(Axis::Declination).friction_compensation.is_off());
    let err = load_variant(|s| s.replace("dither_period_cycles = 6", "dither_period_cycles = 5"))
        .expect_err("an odd period");
    let msg = err.to_string();
    assert!(
        msg.contains("axis.declination.friction_compensation")
            && msg.contains("dither_period_cycles"),
        "{msg}"
    );
}
