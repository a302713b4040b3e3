//! Bad arguments: every command refuses them with a message that names what is wrong.

use crate::common::torus;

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
