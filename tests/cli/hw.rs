//! `torus hw`: probing a box's devices and jogging, on fake sysfs trees and gpio-sim.

use crate::common::torus;
use serde_json::Value;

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
