//! `torus pointing-model`: fitting, showing and clearing the model on files.

use crate::common::{json, torus};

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
