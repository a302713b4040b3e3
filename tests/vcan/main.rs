//! The stack as deployed: every node its own OS process (the plant simulator included),
//! talking over a real SocketCAN interface. Needs `TORUS_VCAN=<vcan interface>`; `scripts/test`
//! sets it, natively where the kernel has vcan and otherwise inside a VM (`scripts/vcan-tests`).
//! Every test is `#[ignore]`d so that without the interface it shows as ignored, never as
//! passed: `scripts/vcan-tests` runs them with `--include-ignored`.
//!
//! SYNC is stepped (the next cycle starts when both drives have reported), so the runs are
//! deterministic and no assertion depends on how fast the machine or the VM is. Waits have
//! generous deadlines that only guard against a hang.

#[path = "../common/mod.rs"]
mod common;

mod faults;
mod loops;
mod mount;
mod realtime;
mod tools;

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::metrics;
use torus_control::paper;
use torus_control::plant::MeasurementConfig;
use torus_control::scenario::{self, ScenarioSpec};
use torus_nodes::bus::{CanBus, SocketCanBus};
use torus_nodes::node::Port;
use torus_nodes::plant::{TruthSample, run_figures};
use torus_nodes::system::{Tool, answer_every_sync};
use torus_protocol::can::{AxisMask, DriveState, FaultCode, MountCommandKind, SetpointMode};
use torus_protocol::nodes::NodeIds;
use torus_protocol::{Message, RawFrame};

const HANG_GUARD: Duration = Duration::from_secs(120);
/// `Stack::step_past_after_s` of a test in which no node dies: as long as SYNC waits at most.
const NO_NODE_DIES_S: u32 = 60;
/// `torus sim`'s scripted steps of the paper's tracking test: both axes 10 °/s from rest.
const TABLE_1_STEPS: [&str; 4] = [
    "--setpoint",
    "ascension:velocity:10",
    "--setpoint",
    "declination:velocity:10",
];
const TS: f64 = 0.01;

/// The vcan interface the tests run on. Every test here is `#[ignore]`d: without the
/// interface it shows as ignored, and run on purpose without one it fails and says why.
fn iface() -> String {
    match std::env::var("TORUS_VCAN") {
        Ok(i) if !i.is_empty() => i,
        _ => panic!(
            "TORUS_VCAN is not set: these tests need a vcan interface; scripts/vcan-tests creates one (natively or in a VM) and runs them"
        ),
    }
}

/// In a VM without acceleration (`scripts/vcan-tests` says so): the whole process stack
/// there runs some 15–30 cycles a second, stepped, so SYNC in real time is paced (`torus node
/// sync --paced`: on the period's grid, never before the last cycle was answered), while
/// every node keeps its real-time thread and wall-clock supervision.
fn slow_host() -> bool {
    std::env::var_os("TORUS_VCAN_SLOW").is_some_and(|v| v == "1")
}

/// The stack's processes; killed when dropped so a failing test leaves nothing behind.
struct Stack {
    dir: tempfile::TempDir,
    config: PathBuf,
    iface: String,
    children: Vec<(String, Child)>,
    /// More arguments for `torus node plant` (plate solves).
    plant_args: Vec<String>,
    /// Stepped SYNC steps past a node silent this long (`--step-past-after`). Long unless the
    /// test kills a node: in a VM under TCG a live process can stall for seconds, and being
    /// stepped past would break the lock-step that the trajectory comparisons rest on.
    step_past_after_s: Option<u32>,
}

impl Drop for Stack {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Stack {
    /// Config with a plant-link port of its own (tests run one after another, but a killed
    /// process may still hold the previous port for a moment).
    fn new(iface: &str, port: u16) -> Self {
        Self::with_law(iface, port, ControllerKind::Pid)
    }

    /// Every loop runs `law` alone, without the shipped dither (the shipped config runs the MPC
    /// on every loop, the dither on the position loops; these tests are about the bus, so they
    /// choose one law, as `torus paper --controller LAW` and the in-process reference do).
    fn with_law(iface: &str, port: u16, law: ControllerKind) -> Self {
        Self::configured(iface, port, Some(law))
    }

    fn configured(iface: &str, port: u16, law: Option<ControllerKind>) -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut cfg = torus_testing::shipped();
        cfg.bus.plant_link = format!("127.0.0.1:{port}");
        if let Some(law) = law {
            for axis in [&mut cfg.axis.ascension, &mut cfg.axis.declination] {
                axis.velocity.controller = law;
                axis.position.controller = law;
                axis.friction_compensation = Default::default();
            }
        }
        let config = torus_testing::write_config(dir.path(), &cfg);
        Self {
            dir,
            config,
            iface: iface.into(),
            children: Vec::new(),
            plant_args: Vec::new(),
            step_past_after_s: Some(NO_NODE_DIES_S),
        }
    }

    /// Change this stack's configuration (typed) before its processes start.
    fn configure(&self, change: impl FnOnce(&mut torus_testing::TorusConfig)) {
        torus_testing::edit_config(&self.config, change);
    }

    fn spawn(&mut self, name: &str, args: &[&str]) {
        let child = Command::new(env!("CARGO_BIN_EXE_torus"))
            .arg("--config")
            .arg(&self.config)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        self.children.push((name.into(), child));
    }

    fn truth_file(&self) -> PathBuf {
        self.dir.path().join("truth.csv")
    }

    /// Plant, then the six axis nodes; SYNC last, once every node is heard.
    async fn start(&mut self, tool: &mut Tool<SocketCanBus>) {
        self.start_without(tool, &[]).await
    }

    /// The same, leaving out the named nodes (e.g. "ascension-controller").
    async fn start_without(&mut self, tool: &mut Tool<SocketCanBus>, skip: &[&str]) {
        self.start_nodes(tool, skip, true).await
    }

    /// The stack as on the mount: real-time SYNC every period, wall-clock supervision, each
    /// node on its real-time thread.
    async fn start_in_real_time(&mut self, tool: &mut Tool<SocketCanBus>) {
        self.start_nodes(tool, &[], false).await
    }

    async fn start_nodes(&mut self, tool: &mut Tool<SocketCanBus>, skip: &[&str], stepped: bool) {
        let step: &[&str] = if stepped { &["--stepped"] } else { &[] };
        let truth = self.truth_file();
        let iface = self.iface.clone();
        let mut args = vec!["node", "plant", "--record", truth.to_str().expect("utf8")];
        let extra = self.plant_args.clone();
        args.extend(extra.iter().map(String::as_str));
        self.spawn("plant", &args);
        wait_for_plant(&self.config).await;
        let ids = NodeIds::default();
        let mut pending = Vec::new();
        for (axis, nodes) in [
            ("ascension", ids.ascension),
            ("declination", ids.declination),
        ] {
            for (kind, id) in [
                ("encoder", nodes.encoder),
                ("driver", nodes.driver),
                ("controller", nodes.controller),
            ] {
                let name = format!("{axis}-{kind}");
                if skip.contains(&name.as_str()) {
                    continue;
                }
                let args = [&["node", kind, "--axis", axis, "--can", &iface][..], step].concat();
                self.spawn(&name, &args);
                pending.push(id);
            }
        }
        let heard = tool
            .wait_for(HANG_GUARD, |m| {
                if let Message::Heartbeat { node, .. } = m {
                    pending.retain(|n| n != node);
                }
                pending.is_empty()
            })
            .await;
        if heard.is_none() {
            let exited: Vec<String> = self
                .children
                .iter_mut()
                .filter_map(|(n, c)| c.try_wait().ok().flatten().map(|s| format!("{n}: {s}")))
                .collect();
            panic!("nodes {pending:?} never sent a heartbeat; exited: {exited:?}");
        }
        let patience = self.step_past_after_s.map(|s| s.to_string());
        let step: Vec<&str> = match (stepped, slow_host(), &patience) {
            (true, _, Some(s)) => vec!["--stepped", "--step-past-after", s],
            (true, _, None) => vec!["--stepped"],
            (false, true, _) => vec!["--paced"],
            (false, false, _) => vec![],
        };
        let args = [&["node", "sync", "--can", &iface][..], &step].concat();
        self.spawn("sync", &args);
        tool.wait_syncs(5, HANG_GUARD).await.expect("SYNC running");
    }

    fn pid(&self, name: &str) -> u32 {
        self.children
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, c)| c.id())
            .expect("process")
    }

    fn kill9(&mut self, name: &str) {
        let (_, c) = self
            .children
            .iter_mut()
            .find(|(n, _)| n == name)
            .expect("process");
        c.kill().expect("SIGKILL");
        let _ = c.wait();
    }

    /// SIGTERM one node and parse the JSON report it prints on the way out.
    fn stop(&mut self, name: &str) -> serde_json::Value {
        let pid = self.pid(name);
        let ok = Command::new("kill")
            .args(["-TERM", &pid.to_string()])
            .status()
            .expect("kill");
        assert!(ok.success());
        let i = self
            .children
            .iter()
            .position(|(n, _)| n == name)
            .expect("process");
        let (_, child) = self.children.remove(i);
        let out = child.wait_with_output().expect("wait");
        assert!(out.status.success(), "{name} exited with {}", out.status);
        let text = String::from_utf8_lossy(&out.stdout);
        let line = text
            .lines()
            .rev()
            .find(|l| l.contains("\"report\""))
            .unwrap_or_else(|| panic!("{name} printed no report: {text}"));
        serde_json::from_str::<serde_json::Value>(line).expect("report JSON")["report"].clone()
    }
}

/// Readiness probe of the plant's UDP link, with a deadline.
async fn wait_for_plant(config: &Path) {
    let text = std::fs::read_to_string(config).expect("config");
    let addr = text
        .lines()
        .find_map(|l| {
            l.strip_prefix("plant_link = \"")
                .and_then(|r| r.strip_suffix('"'))
        })
        .and_then(|a| a.parse().ok())
        .expect("plant_link");
    let deadline = tokio::time::Instant::now() + HANG_GUARD;
    while tokio::time::Instant::now() < deadline {
        if let Ok(mut link) =
            torus_nodes::hardware::PlantLink::connect(addr, Duration::from_millis(200)).await
            && link
                .call(torus_protocol::plant_link::PlantRequest::Truth { axis: 0 })
                .await
                .is_ok()
        {
            return;
        }
    }
    panic!("plant never answered on {addr}");
}

/// After a node was killed: SYNCs between the last frame it sent (`last`) and `done`. Exact,
/// whenever the kill landed within a cycle.
async fn syncs_after_last(
    tool: &mut Tool<SocketCanBus>,
    last: impl Fn(&Message) -> bool,
    done: impl Fn(&Message) -> bool,
) -> u32 {
    let mut syncs = 0;
    let hit = tool
        .wait_for(HANG_GUARD, |m| {
            if last(m) {
                syncs = 0;
            } else if matches!(m, Message::Sync { .. }) {
                syncs += 1;
            }
            done(m)
        })
        .await;
    assert!(hit.is_some(), "no fault");
    syncs
}

/// `torus can dump --json` of `count` frames, started and listening.
struct ListeningDump {
    child: Child,
    stderr: std::io::BufReader<std::process::ChildStderr>,
    count: usize,
}

impl ListeningDump {
    fn start(iface: &str, count: usize) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_torus"))
            .args([
                "can",
                "dump",
                "--can",
                iface,
                "--count",
                &count.to_string(),
                "--json",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("dump");
        let mut stderr = std::io::BufReader::new(child.stderr.take().expect("dump stderr"));
        let mut line = String::new();
        while !line.contains("listening on") {
            line.clear();
            let n = std::io::BufRead::read_line(&mut stderr, &mut line).expect("dump stderr");
            assert!(n > 0, "torus can dump ended before listening");
        }
        Self {
            child,
            stderr,
            count,
        }
    }

    /// Wait for its frames: all of them decoded, the stack's SYNC, encoder and drive among them.
    fn heard_the_stack(self) {
        let out = self.child.wait_with_output().expect("dump");
        drop(self.stderr);
        let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        assert_eq!(lines.len(), self.count);
        let decoded = |what: &str| {
            lines
                .iter()
                .filter(|l| l["message"].as_str().is_some_and(|m| m.starts_with(what)))
                .count()
        };
        assert!(
            decoded("Sync") > 0 && decoded("EncoderSample") > 0 && decoded("DriveCommand") > 0,
            "{lines:?}"
        );
    }
}

fn bus(iface: &str) -> SocketCanBus {
    SocketCanBus::open(iface).expect("open vcan")
}

fn tool(iface: &str) -> Tool<SocketCanBus> {
    Tool {
        port: Port::new(bus(iface), NodeIds::default().tool),
    }
}

fn controller_of(axis: usize) -> u8 {
    let ids = NodeIds::default();
    if axis == 0 {
        ids.ascension.controller
    } else {
        ids.declination.controller
    }
}

fn driver_of(axis: usize) -> u8 {
    let ids = NodeIds::default();
    if axis == 0 {
        ids.ascension.driver
    } else {
        ids.declination.driver
    }
}

/// The next drive command to `axis`'s driver is zero (a faulted axis holds its drive).
async fn next_command_is_zero(tool: &mut Tool<SocketCanBus>, axis: usize) {
    let cmd = tool
        .wait_for(
            HANG_GUARD,
            |m| matches!(m, Message::DriveCommand { node, .. } if *node == driver_of(axis)),
        )
        .await;
    assert!(
        matches!(cmd, Some(Message::DriveCommand { hz: 0, .. })),
        "{cmd:?}"
    );
}

async fn enable_and_command(tool: &mut Tool<SocketCanBus>, mode: SetpointMode, values: [f32; 2]) {
    tool.send(Message::MountCommand {
        command: MountCommandKind::Enable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, HANG_GUARD).await.expect("SYNC");
    for (axis, value) in values.into_iter().enumerate() {
        tool.send(Message::Setpoint {
            node: controller_of(axis),
            mode,
            seq: 1,
            value,
        })
        .await;
    }
}

/// One axis' true trajectory from the plant's CSV.
fn read_truth(path: &Path, axis: usize) -> Vec<TruthSample> {
    let text = std::fs::read_to_string(path).expect("truth csv");
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.starts_with("axis"))
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f.len() == 5 && f[0] == axis.to_string()).then(|| TruthSample {
                cycle: f[1].parse().unwrap_or(0),
                position_deg: f[2].parse().unwrap_or(f64::NAN),
                velocity_deg_s: f[3].parse().unwrap_or(f64::NAN),
                applied_hz: f[4].parse().unwrap_or(f64::NAN),
            })
        })
        .collect()
}

/// A step simulated in process: its figures and its trajectory, one sample per period.
struct InProcess {
    info: metrics::StepInfo,
    u_max_hz: f64,
    y: Vec<f64>,
}

fn in_process(axis: Axis, lp: LoopKind, duration: f64, law: ControllerKind) -> InProcess {
    let reference = paper::requirement(axis, lp).reference;
    let meas = MeasurementConfig {
        quantise: true,
        ..Default::default()
    };
    let spec = ScenarioSpec::tracking(lp, reference, duration, TS, meas);
    let cfg = torus_config::TorusConfig::builtin().expect("config");
    // Built as a node builds it: velocity from count differences.
    let mut b = cfg.loop_build(axis, lp, law);
    b.measurement = meas;
    let (mut c, _) = cfg.controller(&b).expect("controller");
    let tr = scenario::simulate(&spec, &AxisModel::paper(axis), &mut c).expect("simulate");
    let (t, y) = tr.per_period(spec.substeps);
    InProcess {
        info: metrics::step_info(&t, &y, 0.0, reference),
        u_max_hz: metrics::max_abs(&tr.u),
        y,
    }
}

/// A stack with both axes moving at 5 °/s, and a tool on its bus.
async fn moving_stack(port: u16) -> (Stack, Tool<SocketCanBus>) {
    let iface = iface();
    let mut stack = Stack::new(&iface, port);
    // The faults tests kill nodes: SYNC steps past a silent one as shipped.
    stack.step_past_after_s = None;
    let mut tool = tool(&iface);
    stack.start(&mut tool).await;
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    tool.wait_syncs(30, HANG_GUARD).await.expect("run");
    (stack, tool)
}
