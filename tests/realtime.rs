//! `torus sim` on a busy machine and without the privilege it asks for: the simulated world
//! runs as on a quiet one, and what is not granted is said once.

mod common;

use std::process::Command;

/// The paper's steps on both loops with the shipped laws: the MPC on the ascension's velocity
/// loop, the MPC with the dither on the declination's position loop.
const STEPS: [&str; 4] = [
    "--setpoint",
    "ascension:velocity:10",
    "--setpoint",
    "declination:position:180",
];

fn sim(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_torus"));
    // The paper's plant: the twin's wind and periodic error run on the plant's clock, so a step
    // that starts a few cycles later (real time against stepped) meets other gusts.
    cmd.args(["sim", "--no-bridge", "--json", "--plant", "paper"])
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"));
    cmd
}

/// `(success, stdout as JSON, stderr)`.
fn run(mut cmd: Command) -> (bool, serde_json::Value, String) {
    let out = cmd.output().expect("run torus sim");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let json = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.success(),
        json,
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Faults in a `torus sim --json` report's nodes.
fn faults(report: &serde_json::Value) -> Vec<String> {
    let mut f = Vec::new();
    for kind in ["encoders", "drivers", "controllers"] {
        for n in report["nodes"][kind].as_array().into_iter().flatten() {
            if !n["fault"].is_null() {
                f.push(format!("{kind}: {}", n["fault"]));
            }
        }
    }
    f
}

/// Both steps beside a CPU hog on every core, for `TORUS_LOAD_S` seconds (60 by default;
/// `scripts/test` runs 20, docs/testing.md names the long run): nothing faults, and every figure is
/// within the bus's tolerance of what the same steps give on a quiet machine (stepped as fast as
/// the nodes answer, where timing cannot matter) — the nodes run at real-time priority, and what
/// the host still takes from them the simulated world does not see. (This test runs alone:
/// `.config/nextest.toml`.)
#[test]
fn a_run_beside_a_cpu_hog_on_every_core_is_a_quiet_run() {
    let seconds = std::env::var("TORUS_LOAD_S").unwrap_or_else(|_| "60".into());
    let mut quiet = sim(&["--fast", "--duration", &seconds]);
    quiet.args(STEPS);
    let (ok, reference, err) = run(quiet);
    assert!(ok, "quiet run: {err}");
    let hogs = torus_testing::cpu_hogs();
    let mut loaded = sim(&["--duration", &seconds]);
    loaded.args(STEPS);
    let (ok, report, err) = run(loaded);
    drop(hogs);
    assert!(ok, "loaded run: {err}");
    assert!(faults(&report).is_empty(), "{:?}\n{err}", faults(&report));
    // The same tolerance as the bus against the in-process simulation (nodes/tests/stack.rs):
    // real-time SYNC samples the plant a few µs off the period's grid, where the stepped
    // reference samples it exactly on it; a stall would show as seconds.
    let (a, b) = (&reference["axes"], &report["axes"]);
    for (i, step) in [10.0, 180.0].into_iter().enumerate() {
        let tolerance = [
            ("tss_s", 0.02),
            ("rise_s", 0.02),
            ("overshoot_pct", 0.5),
            ("u_max_hz", 1000.0),
            ("ess", 0.01 * step),
        ];
        for (key, tol) in tolerance {
            let (want, got) = (a[i][key].as_f64(), b[i][key].as_f64());
            let same = match (want, got) {
                (Some(w), Some(g)) => (w - g).abs() <= tol,
                (w, g) => w == g,
            };
            assert!(
                same,
                "axis {i} {key}: {got:?} loaded, {want:?} quiet (±{tol})"
            );
        }
    }
    eprintln!(
        "loaded: stalls {}, scheduling {}; ess {} / {} loaded, {} / {} quiet",
        report["stalls"],
        report["realtime"]["scheduling"],
        b[0]["ess"],
        b[1]["ess"],
        a[0]["ess"],
        a[1]["ess"]
    );
}

/// Without the privilege (as user `nobody`): said once, clearly, with how to grant it, and the
/// stack runs on at normal priority.
#[test]
fn without_the_privilege_it_says_so_once_and_runs_on() {
    // SAFETY: geteuid has no preconditions.
    let root = unsafe { libc_geteuid() } == 0;
    let args = ["--duration", "3", "--setpoint", "ascension:velocity:1"];
    let cmd = if root {
        let mut c = Command::new("setpriv");
        c.args(["--reuid=65534", "--regid=65534", "--clear-groups", "--"])
            .arg(env!("CARGO_BIN_EXE_torus"))
            .args(["sim", "--no-bridge", "--json"])
            .args(args)
            .current_dir(env!("CARGO_MANIFEST_DIR"));
        c
    } else {
        sim(&args)
    };
    let (ok, report, err) = run(cmd);
    assert!(ok, "{err}");
    let granted = &report["realtime"];
    if granted["realtime"] == true {
        eprintln!("this user may schedule in real time: nothing to refuse");
        return;
    }
    assert_eq!(
        err.matches("real-time scheduling not granted").count(),
        1,
        "said once: {err}"
    );
    assert!(err.contains("LimitRTPRIO"), "and how to grant it: {err}");
    assert!(
        err.matches("memory not locked").count() == 1 && err.contains("LimitMEMLOCK"),
        "{err}"
    );
    assert_eq!(granted["scheduling"], "SCHED_OTHER");
    assert_eq!(
        report["plant"], "twin",
        "torus sim runs the twin by default"
    );
    assert!(faults(&report).is_empty(), "{:?}", faults(&report));
    assert!(
        report["duration_s"].as_f64().unwrap_or(0.0) >= 2.9,
        "{report}"
    );
}

unsafe extern "C" {
    #[link_name = "geteuid"]
    fn libc_geteuid() -> u32;
}
