//! What the tests share, whichever crate they test:
//!
//! * the shipped configuration as a typed [`TorusConfig`], which a test changes field by
//!   field and writes where its processes read it (never by editing TOML text);
//! * child processes that are killed and reaped with the test ([`KillOnDrop`]), started until
//!   they say they are up ([`spawn_until`], [`spawn_logged`]), and CPU hogs ([`cpu_hogs`]).
#![allow(clippy::expect_used, clippy::unwrap_used)] // test support: a failure is the test's

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

pub use torus_config::TorusConfig;

/// The shipped `config/torus.toml`, read as the stack reads it.
pub fn shipped() -> TorusConfig {
    TorusConfig::parse(include_str!("../../config/torus.toml"), "config/torus.toml")
        .expect("the shipped configuration")
}

/// [`shipped`] with supervision windows wider than a loaded host's scheduler stalls (up to
/// ~130 ms seen in CI): for tests about the network or the processes, where a stall must not
/// fault an axis under them (the 3-period supervision rightly would).
pub fn tolerant() -> TorusConfig {
    let mut cfg = shipped();
    widen_supervision(&mut cfg, 50, 3000);
    cfg
}

/// The nodes' period watchdogs to `periods` and the wall-clock backstops (heartbeat silence,
/// SYNC loss) to `wall_ms`.
pub fn widen_supervision(cfg: &mut TorusConfig, periods: u32, wall_ms: u64) {
    let t = &mut cfg.bus.timing;
    t.watchdog_periods = periods;
    t.encoder_timeout_periods = periods;
    t.driver_timeout_periods = periods;
    t.heartbeat_timeout_ms = wall_ms;
    t.sync_loss_ms = wall_ms;
}

/// Write `cfg` as `dir/torus.toml`, checked to read back; its path.
pub fn write_config(dir: &Path, cfg: &TorusConfig) -> PathBuf {
    let text = cfg.to_toml().expect("the configuration writes as TOML");
    TorusConfig::parse(&text, "written").expect("the written configuration reads back");
    let path = dir.join("torus.toml");
    std::fs::write(&path, text).expect("write the configuration");
    path
}

/// Change the configuration file at `path` in place.
pub fn edit_config(path: &Path, change: impl FnOnce(&mut TorusConfig)) {
    let text = std::fs::read_to_string(path).expect("read the configuration");
    let mut cfg = TorusConfig::parse(&text, &path.display().to_string()).expect("parse");
    change(&mut cfg);
    let dir = path.parent().expect("a file in a directory");
    assert_eq!(
        write_config(dir, &cfg),
        path,
        "edit_config wants DIR/torus.toml"
    );
}

/// A busy loop of normal priority on every core, as a compiler or a browser would make; each
/// ends when dropped, and also by itself once the test process is gone (a test killed with
/// SIGKILL runs no destructor: the loop checks that its parent is alive).
pub fn cpu_hogs() -> Vec<KillOnDrop> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    (0..cores)
        .map(|_| {
            KillOnDrop(
                Command::new("sh")
                    .args(["-c", "p=$PPID; while kill -0 $p 2>/dev/null; do :; done"])
                    .stdout(Stdio::null())
                    .spawn()
                    .expect("sh"),
            )
        })
        .collect()
}

/// A child process killed (and reaped) when dropped, so a failing test leaves nothing behind.
pub struct KillOnDrop(pub Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Start `cmd` and return once its stderr prints a line containing `marker` (then keep
/// draining stderr so the process never blocks on it).
pub fn spawn_until(cmd: Command, marker: &str) -> KillOnDrop {
    spawn_watching(cmd, marker, |_| {})
}

/// As [`spawn_until`], keeping what the process prints in `log`.
pub fn spawn_logged(cmd: Command, marker: &str, log: &Path) -> KillOnDrop {
    let mut file = std::fs::File::create(log).expect("log");
    spawn_watching(cmd, marker, move |l| {
        let _ = writeln!(file, "{l}");
    })
}

fn spawn_watching(
    mut cmd: Command,
    marker: &str,
    mut each_line: impl FnMut(&str) + Send + 'static,
) -> KillOnDrop {
    let mut child = cmd
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn");
    let stderr = child.stderr.take().expect("stderr");
    let mut lines = BufReader::new(stderr).lines();
    loop {
        match lines.next() {
            Some(Ok(l)) => {
                each_line(&l);
                if l.contains(marker) {
                    break;
                }
            }
            other => panic!("process ended before printing {marker:?}: {other:?}"),
        }
    }
    std::thread::spawn(move || {
        for l in lines.map_while(Result::ok) {
            each_line(&l);
        }
    });
    KillOnDrop(child)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_changed_configuration_is_written_and_read_back_changed() {
        let dir = std::env::temp_dir().join(format!("torus-testing-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = write_config(&dir, &tolerant());
        edit_config(&path, |c| c.mount.horizon_deg = 12.5);
        let back =
            TorusConfig::parse(&std::fs::read_to_string(&path).expect("read"), "x").expect("parse");
        assert_eq!(back.mount.horizon_deg, 12.5);
        assert_eq!(back.bus.timing.sync_loss_ms, 3000);
        std::fs::remove_dir_all(&dir).expect("clean");
    }
}
