//! The stack as deployed: every node its own OS process (the plant simulator included),
//! talking over a real SocketCAN interface. Needs `TORUS_VCAN=<vcan interface>`; `scripts/test`
//! sets it, natively where the kernel has vcan and otherwise inside a VM (`scripts/vcan-vm`).
//! Without it every test here says it is skipped and passes.
//!
//! SYNC is stepped (the next cycle starts when both drives have reported), so the runs are
//! deterministic and no assertion depends on how fast the machine or the VM is. Waits have
//! generous deadlines that only guard against a hang.

mod common;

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
/// `torus sim`'s scripted steps of the paper's tracking test: both axes 10 °/s from rest.
const TABLE_1_STEPS: [&str; 4] = [
    "--setpoint",
    "ascension:velocity:10",
    "--setpoint",
    "declination:velocity:10",
];
const TS: f64 = 0.01;

fn iface() -> Option<String> {
    match std::env::var("TORUS_VCAN") {
        Ok(i) if !i.is_empty() => Some(i),
        _ => {
            eprintln!(
                "skipped: set TORUS_VCAN to a vcan interface (scripts/test does, natively or in a VM)"
            );
            None
        }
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

    /// Every loop runs `law` (the shipped config runs the MPC on the velocity loops and the
    /// PID on the position loops; these tests are about the bus, so they choose one law).
    fn with_law(iface: &str, port: u16, law: ControllerKind) -> Self {
        Self::configured(iface, port, Some(law))
    }

    fn configured(iface: &str, port: u16, law: Option<ControllerKind>) -> Self {
        let dir = tempfile::tempdir().expect("tempdir");
        let shipped =
            std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/config/torus.toml"))
                .expect("config");
        let mut cfg = shipped.replace(
            "plant_link = \"127.0.0.1:47800\"",
            &format!("plant_link = \"127.0.0.1:{port}\""),
        );
        if let Some(law) = law {
            let name = format!("controller = \"{}\"", law.name());
            cfg = cfg
                .replace("controller = \"pid\"", &name)
                .replace("controller = \"mpc\"", &name);
        }
        assert_ne!(cfg, shipped, "plant_link line not found in config");
        let config = dir.path().join("torus.toml");
        std::fs::write(&config, cfg).expect("write config");
        Self {
            dir,
            config,
            iface: iface.into(),
            children: Vec::new(),
            plant_args: Vec::new(),
        }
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
        let step: &[&str] = match (stepped, slow_host()) {
            (true, _) => &["--stepped"],
            (false, true) => &["--paced"],
            (false, false) => &[],
        };
        let args = [&["node", "sync", "--can", &iface][..], step].concat();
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

fn in_process(
    axis: Axis,
    lp: LoopKind,
    duration: f64,
    law: ControllerKind,
) -> (metrics::StepInfo, f64) {
    let reference = paper::requirement(axis, lp).reference;
    let meas = MeasurementConfig {
        quantise: true,
        ..Default::default()
    };
    let spec = ScenarioSpec::tracking(lp, reference, duration, TS, meas);
    let cfg = torus::config::TorusConfig::builtin().expect("config");
    // Built as a node builds it: velocity from count differences.
    let mut b = cfg.loop_build(axis, lp, law);
    b.measurement = meas;
    let (mut c, _) = cfg.controller(&b).expect("controller");
    let tr = scenario::simulate(&spec, &AxisModel::paper(axis), &mut c).expect("simulate");
    let (t, y) = tr.per_period(spec.substeps);
    (
        metrics::step_info(&t, &y, 0.0, reference),
        metrics::max_abs(&tr.u),
    )
}

/// Steps on both axes through seven processes on vcan reach the in-process metrics within
/// the same tolerance as the in-memory stack test: tss ±2 periods, %OS ±0.5 points, u_max
/// ±1 kHz. Meanwhile `candump` records the bus and `cantools` decodes it with the DBC.
async fn step_over_vcan(lp: LoopKind, duration: f64, port: u16, law: ControllerKind) {
    let Some(iface) = iface() else { return };
    let mut stack = Stack::with_law(&iface, port, law);
    let mut tool = tool(&iface);
    let dump = stack.dir.path().join("candump.log");
    let candump = Command::new("candump")
        .args(["-L", &iface])
        .stdout(std::fs::File::create(&dump).expect("dump file"))
        .spawn()
        .ok();
    if let Some(c) = candump {
        stack.children.push(("candump".into(), c));
    }
    stack.start(&mut tool).await;
    let (mode, values) = match lp {
        LoopKind::Velocity => (SetpointMode::Velocity, [10.0, 10.0]),
        LoopKind::Position => (SetpointMode::Position, [90.0, 180.0]),
    };
    enable_and_command(&mut tool, mode, values).await;
    // The setpoint takes effect on the controller's next sample: find that cycle from the bus.
    let first = tool
        .wait_for(HANG_GUARD, |m| matches!(m, Message::AxisStatus { node, mode: m2, .. } if *node == controller_of(0) && *m2 == mode))
        .await;
    assert!(first.is_some(), "controller took the setpoint");
    tool.wait_syncs((duration / TS) as u32 + 5, HANG_GUARD * 10)
        .await
        .expect("run");
    let sync = stack.stop("sync");
    for name in [
        "ascension-controller",
        "declination-controller",
        "ascension-encoder",
        "declination-encoder",
    ] {
        let _ = stack.stop(name);
    }
    let drivers = [
        stack.stop("ascension-driver"),
        stack.stop("declination-driver"),
    ];
    let _ = stack.stop("plant");
    eprintln!("sync report: {sync}");
    for (i, axis) in [Axis::Ascension, Axis::Declination].into_iter().enumerate() {
        let truth = read_truth(&stack.truth_file(), i);
        // The run starts at the cycle before the first non-zero drive input.
        let start = truth
            .iter()
            .position(|s| s.applied_hz != 0.0)
            .expect("the axis moved");
        let run = &truth[start.saturating_sub(1)..];
        let run = &run[..run.len().min((duration / TS) as usize + 1)];
        let reference = f64::from(values[i]);
        let fig = run_figures(run, lp, TS, reference, paper::U_LIMIT_HZ);
        let (bus, umax) = (fig.info, fig.u_max_hz);
        let (local, local_umax) = in_process(axis, lp, duration, law);
        eprintln!(
            "{law} {axis} {lp}: vcan tss {:.3} s %OS {:.2} u_max {umax:.0}; in-process {:.3} s {:.2} {local_umax:.0}",
            bus.tss_s, bus.overshoot_pct, local.tss_s, local.overshoot_pct
        );
        // MPC re-plans from its estimate every period, so one period's difference in when the
        // setpoint lands shifts its figures more than a PID's; it must meet Table 1 as well.
        let (tss_tol, os_tol) = match law {
            ControllerKind::Mpc => {
                let req = paper::requirement(axis, lp);
                assert!(bus.tss_s <= req.tss_s, "{axis} {lp}: tss {}", bus.tss_s);
                assert!(
                    bus.overshoot_pct <= req.overshoot_pct,
                    "{axis} {lp}: %OS {}",
                    bus.overshoot_pct
                );
                (3.0 * TS, 1.5)
            }
            _ => (2.0 * TS, 0.5),
        };
        assert!(
            (bus.tss_s - local.tss_s).abs() <= tss_tol + 1e-9,
            "{axis} {lp}: tss {} vs {}",
            bus.tss_s,
            local.tss_s
        );
        assert!(
            (bus.overshoot_pct - local.overshoot_pct).abs() <= os_tol,
            "{axis} {lp}: %OS {} vs {}",
            bus.overshoot_pct,
            local.overshoot_pct
        );
        assert!(
            (umax - local_umax).abs() <= 1000.0,
            "{axis} {lp}: u_max {umax} vs {local_umax}"
        );
        assert_eq!(
            drivers[i]["stale_while_enabled"], 0,
            "lock-step broken: {}",
            drivers[i]
        );
    }
    // Independent peers: candump saw the traffic; cantools decodes it with the DBC.
    if stack.children.iter().any(|(n, _)| n == "candump") {
        let (_, mut c) = stack.children.remove(
            stack
                .children
                .iter()
                .position(|(n, _)| n == "candump")
                .expect("candump"),
        );
        let _ = c.kill();
        let _ = c.wait();
        // The interpreter that has cantools (scripts/vcan-tests passes it into the VM).
        let python = std::env::var("TORUS_PYTHON").unwrap_or_else(|_| "python3".into());
        let out = Command::new(python)
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/peers/decode_candump.py"
            ))
            .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/protocol/torus.dbc"))
            .arg(&dump)
            .output()
            .expect("python3");
        let text = String::from_utf8_lossy(&out.stdout);
        eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "cantools decode failed");
        assert!(
            text.contains("AscDriver_DriveCommand") && text.contains("DecEncoder_EncoderSample"),
            "{text}"
        );
    } else {
        panic!("candump (Debian can-utils) is required for the peer check");
    }
}

#[tokio::test]
async fn velocity_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Velocity, 2.0, 47_811, ControllerKind::Pid).await;
}

/// MPC in the controller processes: the same figures as in-process, and Table 1 met.
#[tokio::test]
async fn mpc_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Velocity, 2.0, 47_822, ControllerKind::Mpc).await;
    step_over_vcan(LoopKind::Position, 20.0, 47_823, ControllerKind::Mpc).await;
}

#[tokio::test]
async fn position_steps_over_vcan_match_the_in_process_simulation() {
    step_over_vcan(LoopKind::Position, 60.0, 47_812, ControllerKind::Pid).await;
}

async fn moving_stack(port: u16) -> Option<(Stack, Tool<SocketCanBus>)> {
    let iface = iface()?;
    let mut stack = Stack::new(&iface, port);
    let mut tool = tool(&iface);
    stack.start(&mut tool).await;
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    tool.wait_syncs(30, HANG_GUARD).await.expect("run");
    Some((stack, tool))
}

/// SIGKILL of the controller process: its driver zeroes and latches within 3 periods.
#[tokio::test]
async fn killing_the_controller_process_stops_its_drive() {
    let Some((mut stack, mut tool)) = moving_stack(47_813).await else {
        return;
    };
    stack.kill9("ascension-controller");
    let syncs = syncs_after_last(&mut tool, |m| matches!(m, Message::DriveCommand { node, .. } if *node == driver_of(0)), |m| {
        matches!(m, Message::Fault { node, code: FaultCode::CommandTimeout, .. } if *node == driver_of(0))
    })
    .await;
    assert!(
        syncs <= 4,
        "fault {syncs} SYNCs after the last command: 3 missed periods, detected on the next"
    );
    let st = tool
        .wait_for(
            HANG_GUARD,
            |m| matches!(m, Message::DriveStatus { node, .. } if *node == driver_of(0)),
        )
        .await;
    assert!(
        matches!(
            st,
            Some(Message::DriveStatus {
                state: DriveState::Fault,
                applied_hz: 0,
                ..
            })
        ),
        "{st:?}"
    );
    let d = stack.stop("ascension-driver");
    assert_eq!(d["fault"], FaultCode::CommandTimeout as u8);
    assert_eq!(d["last_applied_hz"], 0);
}

/// SIGKILL of an encoder process: the axis faults and commands zero.
#[tokio::test]
async fn a_silent_encoder_faults_the_axis() {
    let Some((mut stack, mut tool)) = moving_stack(47_814).await else {
        return;
    };
    stack.kill9("declination-encoder");
    let encoder = NodeIds::default().declination.encoder;
    let syncs = syncs_after_last(&mut tool, |m| matches!(m, Message::EncoderSample { node, .. } if *node == encoder), |m| {
        matches!(m, Message::Fault { node, code: FaultCode::EncoderTimeout, .. } if *node == controller_of(1))
    })
    .await;
    // The controller faults on the 4th SYNC after the last sample (3 missed periods). The
    // driver, uncommanded since then, faults on the same SYNC, and its Fault status releases
    // the next SYNC, which can reach the bus before the controller's Fault frame: an observer
    // may count one more. (The in-memory stack test pins the count exactly.)
    assert!(
        syncs <= 5,
        "fault {syncs} SYNCs after the last sample: 3 missed periods, detected on the next"
    );
    next_command_is_zero(&mut tool, 1).await;
}

/// E-stop stops both axes and keeps them stopped until cleared and re-enabled.
#[tokio::test]
async fn estop_stops_both_axes_until_cleared() {
    let Some((mut stack, mut tool)) = moving_stack(47_815).await else {
        return;
    };
    tool.send(Message::EStop {
        source: NodeIds::default().tool,
    })
    .await;
    for axis in 0..2 {
        let st = tool.wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Fault, .. } if *node == driver_of(axis))).await;
        assert!(st.is_some(), "axis {axis} drive latched");
    }
    // Asking again changes nothing.
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    let mut moving = false;
    let mut n = 0;
    tool.wait_for(HANG_GUARD, |m| {
        if let Message::DriveStatus { applied_hz, .. } = m {
            moving |= *applied_hz != 0;
            n += 1;
        }
        n >= 40
    })
    .await;
    assert!(!moving, "no drive may move while e-stopped");
    tool.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, HANG_GUARD).await.expect("SYNC");
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    for axis in 0..2 {
        let st = tool
            .wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, applied_hz, .. } if *node == driver_of(axis) && *applied_hz != 0))
            .await;
        assert!(st.is_some(), "axis {axis} moves again after clear + enable");
    }
    let _ = stack.stop("ascension-driver");
}

/// Garbage on the bus — wrong lengths, unknown ids, NaN, extended and remote frames — is
/// dropped and counted by the nodes, which keep running.
#[tokio::test]
async fn malformed_and_unknown_frames_are_dropped_and_counted() {
    let Some((mut stack, mut tool)) = moving_stack(47_816).await else {
        return;
    };
    let garbage = [
        RawFrame::new(0x046, &[1, 2]).expect("frame"),
        RawFrame::new(0x7FF, &[0xFF; 8]).expect("frame"),
        RawFrame::new(0x068, &[1, 0, 0, 0, 0, 0, 0xC0, 0x7F]).expect("frame"),
        RawFrame::new(0x002, &[7, 3]).expect("frame"),
    ];
    for _ in 0..25 {
        for g in garbage {
            tool.send_raw(g).await.expect("send");
        }
    }
    let extended = Command::new("cansend")
        .args([stack.iface.as_str(), "12345678#00"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    let remote = Command::new("cansend")
        .args([stack.iface.as_str(), "046#R"])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    tool.wait_syncs(20, HANG_GUARD)
        .await
        .expect("still running");
    let st = tool.wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, .. } if *node == driver_of(0))).await;
    assert!(st.is_some(), "driver still enabled");
    let d = stack.stop("ascension-driver");
    let c = stack.stop("ascension-controller");
    for r in [&d, &c] {
        assert!(r["bus"]["malformed"].as_u64().unwrap_or(0) >= 75, "{r}");
        if extended && remote {
            assert!(r["bus"]["foreign"].as_u64().unwrap_or(0) >= 2, "{r}");
        }
    }
}

/// The declination controller's next fault is `code` with `detail`, and it then commands zero.
async fn declination_faults(tool: &mut Tool<SocketCanBus>, code: FaultCode, detail: u32) {
    let fault = tool
        .wait_for(
            HANG_GUARD,
            |m| matches!(m, Message::Fault { node, .. } if *node == controller_of(1)),
        )
        .await;
    assert!(
        matches!(fault, Some(Message::Fault { code: c, detail: d, .. }) if (c, d) == (code, detail)),
        "{fault:?}, expected {code:?} {detail}"
    );
    next_command_is_zero(tool, 1).await;
}

/// Once the abuser is gone and the bus quiet, clear + enable runs the declination again, and
/// the ascension never faulted.
async fn declination_recovers(stack: &mut Stack, tool: &mut Tool<SocketCanBus>) {
    tool.wait_syncs(5, HANG_GUARD).await.expect("SYNC");
    tool.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, HANG_GUARD).await.expect("SYNC");
    enable_and_command(tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    let moving = tool
        .wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, applied_hz, .. } if *node == driver_of(1) && *applied_hz != 0))
        .await;
    assert!(
        moving.is_some(),
        "the declination moves again after clear + enable"
    );
    let asc = stack.stop("ascension-controller");
    assert!(asc["fault"].is_null(), "the ascension never faulted: {asc}");
}

/// A second encoder process answering the declination's SYNC with its own counts: the
/// controller uses neither sample, faults `Impostor` naming the encoder, and commands zero.
#[tokio::test]
async fn an_impostor_encoder_faults_its_axis_until_cleared() {
    let Some((mut stack, mut tool)) = moving_stack(47_826).await else {
        return;
    };
    let encoder = NodeIds::default().declination.encoder;
    let (stop, impostor) = answer_every_sync(bus(&stack.iface), 1, move |cycle| {
        Message::EncoderSample {
            node: encoder,
            counts: 123_456,
            seq: cycle as u16,
            edge_age_us: torus_protocol::can::EDGE_AGE_UNKNOWN,
        }
        .encode()
        .expect("frame")
    });
    declination_faults(&mut tool, FaultCode::Impostor, u32::from(encoder)).await;
    let _ = stop.send(true);
    assert!(impostor.await.expect("impostor") > 0);
    declination_recovers(&mut stack, &mut tool).await;
}

/// A device babbling the declination encoder's id (valid-looking samples, 200 a cycle, so
/// that a burst cannot spread under the threshold over the stepped SYNC's cycles): the
/// controller faults `BusFlood` naming the id, never drives on them, and clear + enable
/// recovers once it is quiet.
#[tokio::test]
async fn a_babbling_encoder_id_faults_its_axis_with_the_id_named() {
    let Some((mut stack, mut tool)) = moving_stack(47_827).await else {
        return;
    };
    let encoder = NodeIds::default().declination.encoder;
    let id = torus_protocol::can::frame_id(encoder, torus_protocol::can::Command::EncoderSample);
    let (stop, babbler) = answer_every_sync(bus(&stack.iface), 200, move |_| {
        RawFrame::new(id, &[0xFF; 8]).expect("frame")
    });
    declination_faults(&mut tool, FaultCode::BusFlood, u32::from(id)).await;
    let _ = stop.send(true);
    assert!(babbler.await.expect("babbler") > 200);
    declination_recovers(&mut stack, &mut tool).await;
    let dec = stack.stop("declination-controller");
    assert!(dec["bus"]["floods"].as_u64().unwrap_or(0) > 0, "{dec}");
}

/// Frames that sat in a queue while the link was down and arrive in a burst when it comes
/// back are for past cycles: never applied.
#[tokio::test]
async fn commands_queued_while_the_link_was_down_are_not_applied() {
    let Some((mut stack, mut tool)) = moving_stack(47_817).await else {
        return;
    };
    let mut queued = Vec::new();
    while queued.len() < 20 {
        if let Some(Message::DriveCommand { node, seq, .. }) = tool
            .wait_for(
                HANG_GUARD,
                |m| matches!(m, Message::DriveCommand { node, .. } if *node == driver_of(0)),
            )
            .await
        {
            // What a queue would hold: commands for those cycles, here at full speed.
            queued.push(Message::DriveCommand {
                node,
                hz: 350_000,
                seq,
            });
        }
    }
    let ip = |state: &str| {
        Command::new("ip")
            .args(["link", "set", stack.iface.as_str(), state])
            .status()
            .map(|s| s.success())
            .unwrap_or(false)
    };
    assert!(ip("down"), "ip link set down");
    let blocked = tool.port.bus.send(queued[0].encode().expect("frame")).await;
    assert!(blocked.is_err(), "a down link refuses frames");
    assert!(ip("up"), "ip link set up");
    for m in &queued {
        tool.send(*m).await;
    }
    tool.wait_syncs(10, HANG_GUARD)
        .await
        .expect("the stack resumes");
    let d = stack.stop("ascension-driver");
    assert!(d["stale_commands"].as_u64().unwrap_or(0) >= 20, "{d}");
    assert_ne!(d["last_applied_hz"], 350_000, "{d}");
    let _ = std::io::stderr().flush();
}

/// `bus.sync_producer = "ascension-controller"`: no SYNC process; the ascension controller
/// produces SYNC as a task of its own, and `torus node sync` refuses to run.
#[tokio::test]
async fn sync_can_be_a_role_of_the_ascension_controller() {
    let Some(iface) = iface() else { return };
    let mut stack = Stack::new(&iface, 47_818);
    let cfg = std::fs::read_to_string(&stack.config)
        .expect("config")
        .replace(
            "sync_producer = \"node\"",
            "sync_producer = \"ascension-controller\"",
        );
    std::fs::write(&stack.config, cfg).expect("config");
    let refused = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "--config",
            stack.config.to_str().expect("utf8"),
            "node",
            "sync",
            "--can",
            &iface,
        ])
        .output()
        .expect("torus");
    assert!(
        !refused.status.success()
            && String::from_utf8_lossy(&refused.stderr).contains("sync_producer")
    );
    let mut tool = tool(&iface);
    let truth = stack.truth_file();
    stack.spawn(
        "plant",
        &["node", "plant", "--record", truth.to_str().expect("utf8")],
    );
    wait_for_plant(&stack.config).await;
    for axis in ["declination", "ascension"] {
        for kind in ["encoder", "driver", "controller"] {
            stack.spawn(
                &format!("{axis}-{kind}"),
                &["node", kind, "--axis", axis, "--can", &iface, "--stepped"],
            );
        }
    }
    tool.wait_syncs(5, HANG_GUARD)
        .await
        .expect("SYNC from the ascension controller");
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, 5.0]).await;
    for axis in 0..2 {
        let st = tool
            .wait_for(HANG_GUARD, |m| matches!(m, Message::DriveStatus { node, state: DriveState::Enabled, applied_hz, .. } if *node == driver_of(axis) && *applied_hz != 0))
            .await;
        assert!(st.is_some(), "axis {axis} runs");
    }
}

/// `torus sim --can IFACE` runs the same nodes over SocketCAN and reaches the in-memory
/// figures; `torus can dump` decodes the traffic meanwhile.
#[tokio::test]
async fn sim_over_can_matches_sim_in_memory_and_can_dump_decodes_it() {
    let Some(iface) = iface() else { return };
    let torus = env!("CARGO_BIN_EXE_torus");
    // Start the runs only once the dump listens: under TCG a process can take longer to start
    // than the stepped run on CAN lasts, and a dump that opened its socket after it would wait
    // for its 300 frames for ever (the in-memory run puts nothing on the bus).
    let dump = ListeningDump::start(&iface, 300);
    // The VM is not real-time and its stalls exceed the shipped 200 ms SYNC-loss backstop,
    // which the in-process sim also enforces: widen supervision, and leave the Zenoh bridge
    // out (tests/bridge.rs covers it). This test is about CAN against memory.
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("torus.toml");
    std::fs::write(&config, common::tolerant_config()).expect("write config");
    let run = |extra: &[&str]| {
        let out = Command::new(torus)
            .arg("--config")
            .arg(&config)
            .args(["sim", "--fast", "--no-bridge", "--duration", "2", "--json"])
            .args(TABLE_1_STEPS)
            .args(extra)
            .output()
            .expect("sim");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("json")
    };
    let on_can = run(&["--can", &iface]);
    let in_memory = run(&[]);
    // The step's t = 0 is the cycle it reaches the drive, wherever the bus delivers the
    // setpoint; the tolerance of the other bus comparisons stays.
    for (k, tol) in [
        ("tss_s", 2.0 * TS + 1e-9),
        ("overshoot_pct", 0.5),
        ("u_max_hz", 1000.0),
    ] {
        for axis in 0..2 {
            let (a, b) = (
                on_can["axes"][axis][k]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{k} missing on CAN: {on_can:#}")),
                in_memory["axes"][axis][k]
                    .as_f64()
                    .unwrap_or_else(|| panic!("{k} missing in memory: {in_memory:#}")),
            );
            assert!(
                (a - b).abs() <= tol,
                "axis {axis} {k}: can {a} vs memory {b}\non CAN: {on_can:#}\nin memory: {in_memory:#}"
            );
        }
    }
    dump.heard_the_stack();
}

/// `torus record --mcap --can` of `torus sim --can`: every frame with the kernel's arrival
/// time and the telemetry decoded, read back by Python's `mcap`; stopped by Ctrl-C, it is a
/// finished file. `torus replay --can` puts the frames back on the quiet bus (`torus can dump`
/// decodes them), and refuses a bus where a node speaks.
#[tokio::test]
async fn a_can_recording_reads_back_and_replays_onto_a_quiet_bus() {
    use std::io::BufRead as _;
    let Some(iface) = iface() else { return };
    let torus = env!("CARGO_BIN_EXE_torus");
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("torus.toml");
    std::fs::write(&config, common::tolerant_config()).expect("write config");
    let file = dir.path().join("bus.mcap");
    let mut recorder = Command::new(torus)
        .arg("--config")
        .arg(&config)
        .args([
            "record",
            "--mcap",
            file.to_str().expect("utf8"),
            "--can",
            &iface,
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("torus record");
    let mut lines = std::io::BufReader::new(recorder.stderr.take().expect("stderr")).lines();
    loop {
        let l = lines.next().expect("recorder's first line").expect("line");
        if l.starts_with("recording ") && l.contains(&iface) {
            break;
        }
    }
    std::thread::spawn(move || for _ in lines {});
    let sim = Command::new(torus)
        .arg("--config")
        .arg(&config)
        .args([
            "sim",
            "--fast",
            "--no-bridge",
            "--duration",
            "2",
            "--json",
            "--can",
            &iface,
        ])
        .args(TABLE_1_STEPS)
        .output()
        .expect("sim");
    assert!(
        sim.status.success(),
        "{}",
        String::from_utf8_lossy(&sim.stderr)
    );
    let killed = Command::new("kill")
        .args(["-INT", &recorder.id().to_string()])
        .status()
        .expect("kill");
    assert!(killed.success());
    let out = recorder.wait_with_output().expect("record");
    assert!(out.status.success(), "Ctrl-C ends the recording cleanly");
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("report");
    let frames = report["frames"].as_u64().expect("frames");
    assert!(frames > 1000, "{report}");
    assert_eq!(report["lost"], 0, "{report}");

    let r = common::mcap_read_back(&file);
    assert_eq!(r["summary"], true, "finished on Ctrl-C: {r}");
    assert_eq!(r["compression"], serde_json::json!(["zstd"]));
    let raw = &r["topics"]["/can/frames"];
    assert_eq!(raw["count"].as_u64(), Some(frames), "{r}");
    assert_eq!(raw["schema_encoding"], "jsonschema");
    assert_eq!(raw["schema"]["properties"]["id"]["type"], "integer");
    for topic in [
        "/axis/ascension/state",
        "/axis/declination/state",
        "/mount/status",
    ] {
        let t = &r["topics"][topic];
        assert!(t["count"].as_u64() > Some(0), "{topic}: {r}");
        assert_eq!(t["count"], report["topics"][topic], "{topic}");
    }
    // 2 s of stepped SYNC at 10 ms: some 200 reports an axis.
    let n = r["topics"]["/axis/ascension/state"]["count"]
        .as_u64()
        .unwrap_or(0);
    assert!((150..=260).contains(&n), "{n} ascension states");
    let last = &r["last"]["/can/frames"];
    assert!(
        last["message"].as_str().is_some_and(|m| !m.is_empty()),
        "{last}"
    );

    // Replayed onto the quiet bus: a dump hears the stack's traffic again.
    let dump = ListeningDump::start(&iface, 300);
    let replay = |extra: &[&str]| {
        Command::new(torus)
            .arg("--config")
            .arg(&config)
            .args([
                "replay",
                file.to_str().expect("utf8"),
                "--can",
                &iface,
                "--json",
            ])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("replay")
    };
    let played = replay(&["--quiet", "0.5", "--speed", "4"])
        .wait_with_output()
        .expect("replay");
    assert!(
        played.status.success(),
        "{}",
        String::from_utf8_lossy(&played.stderr)
    );
    let played: serde_json::Value = serde_json::from_slice(&played.stdout).expect("report");
    assert_eq!(played["sent"].as_u64(), Some(frames), "{played}");
    dump.heard_the_stack();

    // A node on the bus (a heartbeat every 50 ms): the replay refuses to start.
    let mut node = tool(&iface);
    let mut child = replay(&["--quiet", "1"]);
    let deadline = tokio::time::Instant::now() + HANG_GUARD;
    while child.try_wait().expect("replay").is_none() {
        assert!(
            tokio::time::Instant::now() < deadline,
            "the replay never ended"
        );
        let beat = RawFrame::new((5 << 5) | 0x03, &[0; 8]).expect("frame");
        node.send_raw(beat).await.expect("send");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let refused = child.wait_with_output().expect("replay");
    assert!(!refused.status.success());
    let text = String::from_utf8_lossy(&refused.stderr);
    assert!(text.contains("a live node is on"), "{text}");
}

/// `torus experiment --can`: a tool among running node processes. Refused while that axis'
/// controller runs; with it stopped, the recorded open-loop steps identify the model.
#[tokio::test]
async fn experiment_over_can_records_data_that_identifies_the_model() {
    let Some(iface) = iface() else { return };
    let mut stack = Stack::new(&iface, 47_819);
    let mut tool = tool(&iface);
    stack
        .start_without(&mut tool, &["ascension-controller"])
        .await;
    let torus = env!("CARGO_BIN_EXE_torus");
    let cfg = stack.config.to_str().expect("utf8").to_string();
    let refused = Command::new(torus)
        .args([
            "--config",
            &cfg,
            "experiment",
            "--axis",
            "declination",
            "--can",
            &iface,
            "--out",
            "/dev/null",
        ])
        .output()
        .expect("torus");
    assert!(
        !refused.status.success()
            && String::from_utf8_lossy(&refused.stderr).contains("controller"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let csv = stack.dir.path().join("asc.csv");
    let out = Command::new(torus)
        .args([
            "--config",
            &cfg,
            "experiment",
            "--axis",
            "ascension",
            "--can",
            &iface,
            "--levels",
            "100k,250k,350k",
            "--hold",
            "1",
            "--rest",
            "0.5",
            "--out",
        ])
        .arg(&csv)
        .output()
        .expect("experiment");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let id = Command::new(torus)
        .args(["identify", "--json"])
        .arg(&csv)
        .output()
        .expect("identify");
    assert!(
        id.status.success(),
        "{}",
        String::from_utf8_lossy(&id.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&id.stdout).expect("json");
    let (k, a1, a0) = (
        v["num"][0].as_f64().expect("K"),
        v["den"][1].as_f64().expect("a1"),
        v["den"][2].as_f64().expect("a0"),
    );
    eprintln!(
        "identified over vcan: K {k} a1 {a1} a0 {a0}, fit {}",
        v["fit_pct"]
    );
    for (got, want) in [(k, 0.09809), (a1, 52.0), (a0, 1566.5)] {
        assert!((got - want).abs() / want < 0.02, "K {k} a1 {a1} a0 {a0}");
    }
}

/// `torus record --trigger setpoint` of normal operation (a closed-loop velocity step from
/// 5 deg/s) gives a file from which `torus identify` recovers the declination model, and a
/// raw candump-format log.
#[tokio::test]
async fn record_during_operation_feeds_identification() {
    let Some((stack, mut tool)) = moving_stack(47_820).await else {
        return;
    };
    let csv = stack.dir.path().join("rec.csv");
    let raw = stack.dir.path().join("rec.log");
    let mut rec = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args([
            "--config",
            stack.config.to_str().expect("utf8"),
            "record",
            "--axis",
            "declination",
            "--can",
            &stack.iface,
            "--trigger",
            "setpoint",
            "--pretrigger",
            "100",
            "--cycles",
            "200",
            "--out",
        ])
        .arg(&csv)
        .arg("--raw")
        .arg(&raw)
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .expect("record");
    // Wait for the recorder to say it is armed (a line on its stderr: it holds 100 cycles of
    // the steady state), then step the axis: the step is in the file however slowly this
    // process gets to send it.
    let mut err = std::io::BufReader::new(rec.stderr.take().expect("stderr"));
    let mut said = String::new();
    loop {
        let mut line = String::new();
        let n = std::io::BufRead::read_line(&mut err, &mut line).expect("read");
        assert!(n > 0, "the recorder exited before arming: {said}");
        said.push_str(&line);
        if line.starts_with("armed") {
            break;
        }
    }
    assert!(said.starts_with("recording"), "{said}");
    tool.send(Message::Setpoint {
        node: controller_of(1),
        mode: SetpointMode::Velocity,
        seq: 7,
        value: 15.0,
    })
    .await;
    let status = rec.wait().expect("record");
    assert!(status.success());
    let text = std::fs::read_to_string(&csv).expect("csv");
    assert!(
        text.lines().filter(|l| !l.starts_with('#')).count() > 250,
        "{text}"
    );
    assert!(text.contains("# trigger: setpoint at row 100"), "{text}");
    assert!(text.contains("# missing_cycles: 0"), "{text}");
    assert!(
        std::fs::read_to_string(&raw)
            .expect("raw")
            .lines()
            .any(|l| l.contains("#"))
    );
    let id = Command::new(env!("CARGO_BIN_EXE_torus"))
        .args(["identify", "--json"])
        .arg(&csv)
        .output()
        .expect("identify");
    assert!(
        id.status.success(),
        "{}",
        String::from_utf8_lossy(&id.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&id.stdout).expect("json");
    eprintln!("identified from recorded operation: {v}");
    // Closed loop, starting mid-motion: the initial state is estimated (the file says so).
    assert_eq!(v["initial_state"], "estimate", "{v}");
    let (k, a1, a0) = (
        v["num"][0].as_f64().expect("K"),
        v["den"][1].as_f64().expect("a1"),
        v["den"][2].as_f64().expect("a0"),
    );
    for (got, want) in [(k / a0, 0.1267 / 2018.0), (a1, 34.72), (a0, 2018.0)] {
        assert!(
            (got - want).abs() / want < 0.03,
            "K {k} a1 {a1} a0 {a0} from\n{text}"
        );
    }
    assert!(v["fit_pct"].as_f64().expect("fit") > 90.0, "{v}");
}

/// The telescope layer as deployed: `torus node mount` among the axis processes. Parked at
/// power-up it refuses a GOTO; unparked, a GOTO to Betelgeuse slews on pier side west and
/// tracks; a target below the horizon is refused. Then the observing workflow among the
/// processes: a plate solve from the plant process (over Zenoh), a sync to the mount node
/// (over CAN), and the next GOTO lands far closer than the first did. (Stepped
/// SYNC, simulated mount clock from `mount.epoch`; no timing assertions.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mount_node_over_vcan_slews_tracks_and_refuses() {
    use torus_protocol::can::{
        PierSideCode, RefusalCode, TelescopeCommandKind, TelescopeRequest, TelescopeState,
    };
    let Some(iface) = iface() else { return };
    let mut stack = Stack::new(&iface, 47_824);
    // The plant process serves the simulated plate solves (its own Zenoh session, loopback).
    let solves = "tcp/127.0.0.1:47825";
    stack.plant_args = ["--solves", "--stepped", "--zenoh-listen", solves]
        .map(String::from)
        .to_vec();
    let text = std::fs::read_to_string(&stack.config).expect("config");
    let dated = text.replace(
        "# epoch = \"2026-12-12T05:00:00Z\"",
        "epoch = \"2026-12-12T03:00:00Z\"",
    );
    assert_ne!(dated, text, "mount.epoch line not found");
    std::fs::write(&stack.config, dated).expect("config");
    let mut tool = tool(&iface);
    // The mount process first: starting a process in the VM (a large binary over 9p) can
    // stall the others long enough to fault a running axis' supervision.
    let mount = NodeIds::default().mount;
    stack.spawn("mount", &["node", "mount", "--can", &iface, "--stepped"]);
    tool.wait_for(
        HANG_GUARD,
        |m| matches!(m, Message::Heartbeat { node, .. } if *node == mount),
    )
    .await
    .expect("mount node heartbeat");
    stack.start(&mut tool).await;
    for command in [MountCommandKind::ClearFaults, MountCommandKind::Enable] {
        tool.send(Message::MountCommand {
            command,
            axes: AxisMask::BOTH,
        })
        .await;
        tool.wait_syncs(3, HANG_GUARD).await.expect("SYNC");
    }
    let reply = |request: TelescopeRequest| move |m: &Message| matches!(m, Message::TelescopeReply { request: r, .. } if *r == request);
    let refusal_of = |m: Option<Message>| match m {
        Some(Message::TelescopeReply { refusal, .. }) => refusal,
        other => panic!("no reply: {other:?}"),
    };
    let goto = Message::TelescopeGoto {
        node: mount,
        ra_h: 5.919_529,
        dec_deg: 7.407_064,
    };
    tool.send(goto).await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
            .await,
    );
    assert_eq!(r, RefusalCode::Parked);
    tool.send(Message::TelescopeCommand {
        node: mount,
        command: TelescopeCommandKind::Unpark,
    })
    .await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Unpark))
            .await,
    );
    assert_eq!(r, RefusalCode::None);
    tool.send(goto).await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
            .await,
    );
    assert_eq!(r, RefusalCode::None);
    // The slew (about 70 s of simulated time), then tracking on pier side west.
    let tracking = tool
        .wait_for(Duration::from_secs(900), |m| {
            matches!(
                m,
                Message::TelescopeStatus {
                    state: TelescopeState::Tracking,
                    ..
                }
            )
        })
        .await;
    assert!(
        matches!(
            tracking,
            Some(Message::TelescopeStatus {
                pier_side: PierSideCode::West,
                ..
            })
        ),
        "{tracking:?}"
    );
    tool.send(Message::TelescopeGoto {
        node: mount,
        ra_h: 17.0,
        dec_deg: -20.0,
    })
    .await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
            .await,
    );
    assert_eq!(r, RefusalCode::BelowHorizon);
    // Still tracking the first target.
    let st = tool
        .wait_for(HANG_GUARD, |m| matches!(m, Message::TelescopeStatus { .. }))
        .await;
    assert!(
        matches!(
            st,
            Some(Message::TelescopeStatus {
                state: TelescopeState::Tracking,
                ..
            })
        ),
        "{st:?}"
    );
    // GOTO, solve, sync among the processes: the plate solve comes from the plant process
    // over Zenoh, the sync goes to the mount node over CAN. One sync on Betelgeuse fits the
    // model's offsets; a GOTO to Bellatrix, 8° away, then lands far closer than the first
    // GOTO did. (In memory, tests/mount.rs fits all eight terms from 20 stars.)
    let zc = torus_bridge::zenoh_config("client", &[], &[solves.to_string()], None).expect("zc");
    let session = torus_bridge::open(zc).await.expect("zenoh session");
    let solve = || async {
        use torus_protocol::remote::{Payload, PlateSolveMsg};
        let replies = session
            .get("torus/sim/solve")
            .timeout(Duration::from_secs(60))
            .await
            .expect("query");
        let reply = replies.recv_async().await.expect("a plate solve");
        let sample = reply.result().expect("solve reply");
        PlateSolveMsg::decode(&sample.payload().to_bytes()).expect("PlateSolveMsg")
    };
    let mut misses = Vec::new();
    for (i, (ra_h, dec_deg)) in [
        (5.919_529, 7.407_064), // Betelgeuse (tracked already)
        (5.418_851, 6.349_703), // Bellatrix
    ]
    .into_iter()
    .enumerate()
    {
        if i > 0 {
            tool.send(Message::TelescopeGoto {
                node: mount,
                ra_h: ra_h as f32,
                dec_deg: dec_deg as f32,
            })
            .await;
            let r = refusal_of(
                tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
                    .await,
            );
            assert_eq!(r, RefusalCode::None, "GOTO {ra_h} h {dec_deg}°");
            tool.wait_for(Duration::from_secs(900), |m| {
                matches!(
                    m,
                    Message::TelescopeStatus {
                        state: TelescopeState::Slewing,
                        ..
                    }
                )
            })
            .await
            .expect("slewing");
            tool.wait_for(Duration::from_secs(900), |m| {
                matches!(
                    m,
                    Message::TelescopeStatus {
                        state: TelescopeState::Tracking,
                        ..
                    }
                )
            })
            .await
            .expect("tracking");
        }
        // Into the tracking, past the settle.
        tool.wait_syncs(1000, Duration::from_secs(900))
            .await
            .expect("SYNC");
        let s = solve().await;
        let miss = torus_control::mount::separation_arcsec(
            (ra_h * 15.0, dec_deg),
            (s.ra_h * 15.0, s.dec_deg),
        );
        // Past the test harness's capture: the figure belongs in the log.
        let _ = writeln!(
            std::io::stderr(),
            "over vcan: GOTO {ra_h:.4} h {dec_deg:+.3}°, the plate solve is {miss:.1}″ away"
        );
        misses.push(miss);
        if i == 0 {
            tool.send(Message::TelescopeSync {
                node: mount,
                ra_h: s.ra_h as f32,
                dec_deg: s.dec_deg as f32,
            })
            .await;
            let r = refusal_of(
                tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Sync))
                    .await,
            );
            assert_eq!(r, RefusalCode::None, "sync on {s:?}");
        }
    }
    // The unmodelled miss depends on the hour angle the stack has reached when the GOTO goes
    // out, and with SYNC stepped as fast as the VM runs that differs from run to run (89″ to
    // 170″ on Betelgeuse, 39″ to 116″ on Bellatrix after the sync): a gross check here, the
    // model's accuracy is the paused-clock test's (tests/mount.rs, 20 stars). A sync applied
    // with the wrong sign doubles the miss.
    assert!(
        misses[1] < 150.0,
        "GOTO misses {misses:?}: the model from the sync did not land the next GOTO"
    );
    let report = stack.stop("mount");
    assert_eq!(report["accepted"], 4, "{report}");
    assert_eq!(report["refused"], 2, "{report}");
}

/// A busy loop on every core of the VM (a CPU hog of normal priority); killed when dropped.
fn cpu_hogs() -> Vec<common::KillOnDrop> {
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    (0..cores)
        .map(|_| {
            common::KillOnDrop(
                Command::new("sh")
                    .args(["-c", "while :; do :; done"])
                    .spawn()
                    .expect("sh"),
            )
        })
        .collect()
}

/// Every node its own process, in real time as on the mount (SYNC every 10 ms, wall-clock
/// supervision, each node on its SCHED_FIFO thread, memory locked), both axes moving, beside a
/// CPU hog on every core of a VM without acceleration: no node faults. (No timing is
/// asserted: the VM is far slower than the mount. The PID on every loop: there, the shipped
/// MPC's QP alone takes longer than a period, and its bounded-time fallback is measured by
/// `torus bench` in the VM instead — docs/realtime.md. What is asserted is that a load of
/// normal priority cannot take the loop's time.)
#[tokio::test]
async fn node_processes_in_real_time_beside_a_cpu_hog_never_fault() {
    let Some(iface) = iface() else { return };
    let mut stack = Stack::with_law(&iface, 47_828, ControllerKind::Pid);
    let mut tool = tool(&iface);
    stack.start_in_real_time(&mut tool).await;
    let hogs = cpu_hogs();
    enable_and_command(&mut tool, SetpointMode::Velocity, [5.0, -5.0]).await;
    let mut faults = Vec::new();
    let mut moving = [false; 2];
    let mut syncs = 0;
    while syncs < 1000 {
        match tool.wait_for(HANG_GUARD, |_| true).await {
            Some(Message::Sync { .. }) => syncs += 1,
            Some(Message::Fault { node, code, detail }) => faults.push((node, code, detail)),
            Some(Message::DriveStatus {
                node,
                state: DriveState::Enabled,
                applied_hz,
                ..
            }) if applied_hz != 0 => {
                for (axis, moving) in moving.iter_mut().enumerate() {
                    *moving |= node == driver_of(axis);
                }
            }
            Some(_) => {}
            None => panic!("the bus went quiet"),
        }
    }
    drop(hogs);
    assert!(faults.is_empty(), "{faults:?}");
    assert_eq!(moving, [true, true], "both axes driven");
    disable_both(&mut tool).await;
    for name in ["ascension-controller", "declination-controller"] {
        let r = stack.stop(name);
        assert!(r["fault"].is_null(), "{name}: {r}");
        eprintln!("{name} timing (TCG, loaded): {}", r["timing"]["cycle"]);
    }
}

/// Start-up in any order, at any speed: the node processes started one by one, seconds
/// apart, each before the peers it listens to (SYNC first, the encoders last), in real time
/// (wall-clock supervision) in a VM without acceleration, ten and more times slower than the
/// mount. Each waits pre-operational until its peers answer, the mount node enables both
/// drives at power-up, and no fault is ever latched.
#[tokio::test]
async fn node_processes_started_one_by_one_in_any_order_come_up_enabled() {
    let Some(iface) = iface() else { return };
    let mut stack = Stack::with_law(&iface, 47_830, ControllerKind::Pid);
    let mut tool = tool(&iface);
    let truth = stack.truth_file();
    stack.spawn(
        "plant",
        &["node", "plant", "--record", truth.to_str().expect("utf8")],
    );
    wait_for_plant(&stack.config).await;
    let mut faults = Vec::new();
    let node = |kind: &str, axis: &str| {
        let mut args = vec!["node".to_string(), kind.to_string()];
        if !axis.is_empty() {
            args.extend(["--axis".to_string(), axis.to_string()]);
        }
        args.extend(["--can".to_string(), iface.clone()]);
        args
    };
    let order = [
        ("sync", {
            let mut args = node("sync", "");
            if slow_host() {
                args.push("--paced".into());
            }
            args
        }),
        ("mount", node("mount", "")),
        ("declination-controller", node("controller", "declination")),
        ("ascension-driver", node("driver", "ascension")),
        ("ascension-controller", node("controller", "ascension")),
        ("declination-driver", node("driver", "declination")),
        ("declination-encoder", node("encoder", "declination")),
        ("ascension-encoder", node("encoder", "ascension")),
    ];
    for (name, args) in order {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        stack.spawn(name, &args);
        // Three seconds before the next one, watching the bus for faults meanwhile.
        let until = tokio::time::Instant::now() + Duration::from_secs(3);
        loop {
            let left = until.saturating_duration_since(tokio::time::Instant::now());
            if left.is_zero() {
                break;
            }
            if let Some(Message::Fault { node, code, detail }) = tool
                .wait_for(left, |m| matches!(m, Message::Fault { .. }))
                .await
            {
                faults.push((node, code, detail));
            }
        }
    }
    let mut enabled = [false; 2];
    let up = tool
        .wait_for(HANG_GUARD, |m| {
            match *m {
                Message::DriveStatus { node, state, .. } => {
                    for (axis, enabled) in enabled.iter_mut().enumerate() {
                        if node == driver_of(axis) {
                            *enabled = state == DriveState::Enabled;
                        }
                    }
                }
                Message::Fault { node, code, detail } => faults.push((node, code, detail)),
                _ => {}
            }
            enabled == [true, true]
        })
        .await;
    assert!(
        up.is_some(),
        "both drives enabled at power-up: {enabled:?}, faults {faults:?}"
    );
    // And they stay so for a hundred cycles.
    let mut syncs = 0;
    while syncs < 100 {
        match tool.wait_for(HANG_GUARD, |_| true).await {
            Some(Message::Sync { .. }) => syncs += 1,
            Some(Message::Fault { node, code, detail }) => faults.push((node, code, detail)),
            Some(_) => {}
            None => panic!("the bus went quiet"),
        }
    }
    assert!(faults.is_empty(), "{faults:?}");
    disable_both(&mut tool).await;
    for name in ["ascension-controller", "declination-controller"] {
        let r = stack.stop(name);
        assert!(r["fault"].is_null(), "{name}: {r}");
    }
}

/// Disable both drives before a test stops its nodes: a controller stopped under an enabled
/// drive faults it, rightly.
async fn disable_both(tool: &mut Tool<SocketCanBus>) {
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(3, HANG_GUARD).await.expect("SYNC");
}

/// `torus sim --can` in a VM without acceleration (SYNC cannot keep 100 Hz there): it comes
/// up with no fault — parked, drives enabled by the mount at power-up — and an independent
/// client's raw frames (`cansend`: unpark, then a velocity step on both axes) drive both axes,
/// with no fault. The simulated world runs as slowly as the VM lets it.
#[tokio::test]
async fn sim_over_can_in_a_slow_vm_comes_up_and_follows_raw_frames() {
    let Some(iface) = iface() else { return };
    let mut tool = tool(&iface);
    let mut sim = common::KillOnDrop(
        Command::new(env!("CARGO_BIN_EXE_torus"))
            .args([
                "sim",
                "--can",
                &iface,
                "--no-bridge",
                "--duration",
                "40",
                "--json",
            ])
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .stdout(Stdio::piped())
            .spawn()
            .expect("torus sim --can"),
    );
    let ids = NodeIds::default();
    // Up: both drives enabled (by the mount node's power-up) and the mount parked.
    let mut enabled = [false; 2];
    let mut parked = false;
    let mut faults = Vec::new();
    let up = tool
        .wait_for(HANG_GUARD, |m| {
            match *m {
                Message::DriveStatus { node, state, .. } => {
                    for (axis, enabled) in enabled.iter_mut().enumerate() {
                        if node == driver_of(axis) {
                            *enabled = matches!(state, DriveState::Ready | DriveState::Enabled);
                        }
                    }
                }
                Message::TelescopeStatus { node, state, .. } if node == ids.mount => {
                    parked = state == torus_protocol::can::TelescopeState::Parked;
                }
                Message::Fault { node, code, .. } => faults.push((node, code)),
                _ => {}
            }
            enabled == [true, true] && parked
        })
        .await;
    assert!(
        up.is_some(),
        "came up enabled and parked: {enabled:?} {parked}"
    );
    let cansend = |m: Message| {
        let f = m.encode().expect("frame");
        let hex: String = f.data().iter().map(|b| format!("{b:02X}")).collect();
        let ok = Command::new("cansend")
            .args([iface.as_str(), &format!("{:03X}#{hex}", f.id)])
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        assert!(ok, "cansend {m:?}");
    };
    cansend(Message::TelescopeCommand {
        node: ids.mount,
        command: torus_protocol::can::TelescopeCommandKind::Unpark,
    });
    tool.wait_syncs(20, HANG_GUARD).await.expect("SYNC");
    for axis in 0..2 {
        cansend(Message::Setpoint {
            node: controller_of(axis),
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 2.0,
        });
    }
    let mut moving = [0u32; 2];
    let driven = tool
        .wait_for(HANG_GUARD, |m| {
            match *m {
                Message::DriveStatus {
                    node,
                    state: DriveState::Enabled,
                    applied_hz,
                    ..
                } if applied_hz != 0 => {
                    for (axis, moving) in moving.iter_mut().enumerate() {
                        if node == driver_of(axis) {
                            *moving += 1;
                        }
                    }
                }
                Message::Fault { node, code, .. } => faults.push((node, code)),
                _ => {}
            }
            moving.iter().all(|n| *n > 200)
        })
        .await;
    assert!(
        driven.is_some(),
        "both axes driven for 200 cycles: {moving:?}"
    );
    assert!(faults.is_empty(), "{faults:?}");
    // Its report once its 40 s of simulated time are done.
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut sim.0.stdout.take().expect("stdout"), &mut out)
        .expect("read the report");
    let _ = sim.0.wait();
    let report: serde_json::Value = serde_json::from_slice(&out).expect("json report");
    for kind in ["drivers", "controllers"] {
        for n in report["nodes"][kind].as_array().into_iter().flatten() {
            assert!(n["fault"].is_null(), "{kind}: {n}");
        }
    }
    eprintln!("torus sim --can in the VM: stalls {}", report["stalls"]);
}
