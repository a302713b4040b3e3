//! Running the stack: one node per process (`torus node …`), the whole stack in one process
//! (`torus sim`), and bus tools (`torus can …`).

use std::io::{IsTerminal, Write as _};
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, bail};
use serde_json::json;
use torus_control::axis::{Axis, LoopKind};
use torus_nodes::bus::{BusError, CanBus, SocketCanBus};
use torus_nodes::controller::AxisControllerNode;
use torus_nodes::driver::DriverNode;
use torus_nodes::encoder::EncoderNode;
use torus_nodes::hardware::{LinkDrive, LinkEncoder, PlantLink, serve_plant};
use torus_nodes::node::Port;
use torus_nodes::plant::lock;
use torus_nodes::sync::{SyncMode, SyncNode};
use torus_nodes::system::{Attach, RunningSystem, Tool};
use torus_protocol::can::{
    AxisMask, AxisState, CountUnwrapper, DRIVE_LIMIT_HZ, DriveState, MountCommandKind, SetpointMode,
};
use torus_protocol::{Message, RawFrame};

use torus_nodes::runtime::shutdown_signal;

use crate::config::{SyncProducerRole, TorusConfig};

/// Stepped SYNC: a drive that is alive and commanded is waited for up to `STEP_MAX_WAIT`; one
/// whose commander (or itself) has been silent for `STEP_LIVENESS` is stepped past. Generous,
/// so that a loaded machine or a VM under TCG never breaks the lock-step (3 s was exceeded once
/// in 6 000 cycles with eight node processes under TCG).
const STEP_LIVENESS: Duration = Duration::from_secs(10);
const STEP_MAX_WAIT: Duration = Duration::from_secs(60);

/// Stepped SYNC over both axes' drives and encoders.
pub fn stepped_sync(ids: &torus_protocol::nodes::NodeIds) -> SyncMode {
    SyncMode::Stepped {
        drivers: vec![ids.ascension.driver, ids.declination.driver],
        encoders: vec![ids.ascension.encoder, ids.declination.encoder],
        liveness: STEP_LIVENESS,
        max_wait: STEP_MAX_WAIT,
    }
}

fn print_report(kind: &str, report: &impl serde::Serialize) -> anyhow::Result<()> {
    println!(
        "{}",
        serde_json::to_string(&json!({ "node": kind, "report": report }))?
    );
    Ok(())
}

fn open_bus(iface: &str) -> anyhow::Result<SocketCanBus> {
    SocketCanBus::open(iface).with_context(|| {
        format!("is `{iface}` up? (`ip link show {iface}`; for tests: `ip link add {iface} type vcan && ip link set up {iface}`)")
    })
}

pub struct NodeArgs {
    pub kind: NodeKind,
    pub axis: Option<Axis>,
    /// Box whose part this is (`[boxes.NAME]`): its axis and hardware backend.
    pub box_name: Option<String>,
    pub iface: String,
    pub stepped: bool,
    pub cycles: Option<u32>,
    pub record: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum NodeKind {
    Encoder,
    Driver,
    Controller,
    Sync,
    Plant,
    /// The Zenoh bridge ([bridge] in the config).
    Bridge,
    /// The mount coordinator: GOTO, tracking, park ([mount] and [site] in the config).
    Mount,
}

/// One node in this process, until SIGINT/SIGTERM.
pub async fn run_node(cfg: &TorusConfig, a: NodeArgs) -> anyhow::Result<()> {
    let bx = match &a.box_name {
        Some(n) => Some((n.clone(), cfg.box_config(n)?.clone())),
        None => None,
    };
    if let (Some((n, b)), Some(axis)) = (&bx, a.axis)
        && b.axis != axis
    {
        bail!("--axis {axis} but box `{n}` drives the {} axis", b.axis);
    }
    if let Some((n, b)) = &bx {
        let kind = format!("{:?}", a.kind).to_lowercase();
        if !b.nodes.contains(&kind) {
            bail!(
                "box `{n}` does not run the {kind} node (boxes.{n}.nodes = {:?})",
                b.nodes
            );
        }
    }
    let axis_arg = a.axis.or(bx.as_ref().map(|(_, b)| b.axis));
    let linux = bx
        .as_ref()
        .filter(|(_, b)| b.backend == crate::config::Backend::Linux);
    let need_axis = || {
        axis_arg.context(
            "this node belongs to an axis: pass --axis ascension|declination or --box NAME",
        )
    };
    let ids = cfg.bus.nodes;
    // Simulation only: generous, so a loaded machine (or a VM under TCG) does not fault the
    // encoder; a dead plant answers "connection refused" at once anyway.
    let link_timeout = Duration::from_secs(10);
    match a.kind {
        NodeKind::Mount => {
            let bus = open_bus(&a.iface)?;
            let r = cfg
                .mount_node(a.stepped)?
                .run(bus, shutdown_signal())
                .await?;
            print_report("mount", &r)
        }
        NodeKind::Bridge => {
            let bus = open_bus(&a.iface)?;
            let session = crate::remote::bridge_session(cfg, None).await?;
            let r = crate::remote::run_bridge(cfg, bus, session, shutdown_signal()).await?;
            print_report("bridge", &r)
        }
        NodeKind::Plant => {
            let addr = cfg.plant_link()?;
            let socket = tokio::net::UdpSocket::bind(addr)
                .await
                .with_context(|| format!("binding the plant link on {addr}"))?;
            let mut sim = cfg.plant_sim()?;
            sim.set_recording(a.record.is_some());
            let plant = sim.shared();
            tracing::info!(%addr, "plant simulator serving");
            tokio::select! {
                r = serve_plant(socket, plant.clone()) => r.context("plant link")?,
                _ = shutdown_signal() => {}
            }
            if let Some(path) = &a.record {
                write_truth(path, &plant)?;
            }
            let p = lock(&plant);
            print_report("plant", &json!({"cycles": [p.cycle(0), p.cycle(1)]}))
        }
        NodeKind::Encoder => {
            let axis = need_axis()?;
            let id = ids.axis(axis.index()).encoder;
            let timing = cfg.timing(!a.stepped);
            let bus = open_bus(&a.iface)?;
            let steps = cfg.max_step_counts();
            let r = match linux {
                Some((name, b)) => {
                    let hw = b.devices().open_encoder(&format!("boxes.{name}"))?;
                    run_encoder(id, hw, timing, steps, bus).await?
                }
                None => {
                    let link = PlantLink::connect(cfg.plant_link()?, link_timeout).await?;
                    let hw = LinkEncoder {
                        link,
                        axis: axis.index(),
                    };
                    run_encoder(id, hw, timing, steps, bus).await?
                }
            };
            print_report("encoder", &r)
        }
        NodeKind::Driver => {
            let axis = need_axis()?;
            let id = ids.axis(axis.index()).driver;
            let timing = cfg.timing(!a.stepped);
            let limit_hz = cfg.drive_limit_hz();
            let bus = open_bus(&a.iface)?;
            let r = match linux {
                Some((name, b)) => {
                    if a.stepped {
                        bail!(
                            "--stepped is for the simulated plant only: real hardware runs in real time"
                        );
                    }
                    let hw = b
                        .devices()
                        .open_drive(&format!("boxes.{name}"), f64::from(limit_hz))?;
                    run_driver(id, axis.index(), hw, timing, limit_hz, bus).await?
                }
                None => {
                    let link = PlantLink::connect(cfg.plant_link()?, link_timeout).await?;
                    let hw = LinkDrive::new(link, axis.index());
                    run_driver(id, axis.index(), hw, timing, limit_hz, bus).await?
                }
            };
            print_report("driver", &r)
        }
        NodeKind::Controller => {
            let axis = need_axis()?;
            let axis_ids = ids.axis(axis.index());
            let node = AxisControllerNode {
                id: axis_ids.controller,
                axis: axis.index(),
                encoder: axis_ids.encoder,
                driver: axis_ids.driver,
                timing: cfg.timing(!a.stepped),
                counts_per_rev: cfg.encoder.counts_per_rev,
                limits: cfg.axis_limits(axis),
                velocity: cfg.node_controller(axis, LoopKind::Velocity, !a.stepped)?,
                position: cfg.node_controller(axis, LoopKind::Position, !a.stepped)?,
            };
            let with_sync = axis == Axis::Ascension
                && cfg.bus.sync_producer == SyncProducerRole::AscensionController;
            if with_sync {
                let sync = sync_node(cfg, a.stepped, a.cycles);
                let bus = open_bus(&a.iface)?;
                let (r, s) = tokio::join!(
                    node.run(open_bus(&a.iface)?, shutdown_signal()),
                    sync.run(bus, shutdown_signal())
                );
                print_report("sync", &s?)?;
                print_report("controller", &r?)
            } else {
                let r = node.run(open_bus(&a.iface)?, shutdown_signal()).await?;
                print_report("controller", &r)
            }
        }
        NodeKind::Sync => {
            if cfg.bus.sync_producer != SyncProducerRole::Node {
                bail!(
                    "bus.sync_producer is {:?}: SYNC is produced inside that node, not by `torus node sync`",
                    cfg.bus.sync_producer
                );
            }
            let r = sync_node(cfg, a.stepped, a.cycles)
                .run(open_bus(&a.iface)?, shutdown_signal())
                .await?;
            print_report("sync", &r)
        }
    }
}

async fn run_encoder<H: torus_nodes::hardware::EncoderHardware>(
    id: u8,
    hw: H,
    timing: torus_nodes::node::Timing,
    max_step_counts: i64,
    bus: SocketCanBus,
) -> Result<torus_nodes::encoder::EncoderReport, BusError> {
    EncoderNode {
        id,
        hw,
        timing,
        max_step_counts,
    }
    .run(bus, shutdown_signal())
    .await
}

async fn run_driver<H: torus_nodes::hardware::DriveHardware>(
    id: u8,
    axis: u8,
    hw: H,
    timing: torus_nodes::node::Timing,
    limit_hz: i32,
    bus: SocketCanBus,
) -> Result<torus_nodes::driver::DriverReport, BusError> {
    DriverNode {
        id,
        axis,
        hw,
        timing,
        limit_hz,
    }
    .run(bus, shutdown_signal())
    .await
}

fn sync_node(cfg: &TorusConfig, stepped: bool, cycles: Option<u32>) -> SyncNode {
    let ids = cfg.bus.nodes;
    let mode = if stepped {
        stepped_sync(&ids)
    } else {
        SyncMode::RealTime
    };
    SyncNode {
        id: ids.sync,
        timing: cfg.timing(!stepped),
        mode,
        max_cycles: cycles,
    }
}

fn write_truth(
    path: &std::path::Path,
    plant: &torus_nodes::plant::SharedPlant,
) -> anyhow::Result<()> {
    let p = lock(plant);
    let mut w = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?,
    );
    writeln!(w, "# torus plant truth: cycle period {} s", p.ts())?;
    writeln!(w, "axis,cycle,position_deg,velocity_deg_s,applied_hz")?;
    for axis in 0..2 {
        for s in p.history(axis) {
            writeln!(
                w,
                "{axis},{},{},{},{}",
                s.cycle, s.position_deg, s.velocity_deg_s, s.applied_hz
            )?;
        }
    }
    w.flush()?;
    Ok(())
}

/// One setpoint given on the command line: `AXIS:MODE:VALUE`, e.g. `ascension:velocity:10`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointArg {
    pub axis: Axis,
    pub mode: SetpointMode,
    pub value: f64,
}

impl std::str::FromStr for SetpointArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split(':').collect();
        let [axis, mode, value] = parts[..] else {
            return Err(format!(
                "{s:?}: expected AXIS:MODE:VALUE, e.g. ascension:velocity:10"
            ));
        };
        let axis = match axis {
            "ascension" | "ra" => Axis::Ascension,
            "declination" | "dec" => Axis::Declination,
            _ => return Err(format!("{axis:?}: axis is ascension or declination")),
        };
        let mode = match mode {
            "velocity" => SetpointMode::Velocity,
            "position" => SetpointMode::Position,
            "stop" => SetpointMode::Stop,
            _ => return Err(format!("{mode:?}: mode is velocity, position or stop")),
        };
        let value: f64 = value
            .parse()
            .map_err(|_| format!("{value:?} is not a number"))?;
        if !value.is_finite() {
            return Err(format!("{value} is not finite"));
        }
        Ok(Self { axis, mode, value })
    }
}

pub struct SimArgs {
    pub duration_s: f64,
    pub fast: bool,
    pub iface: Option<String>,
    pub json: bool,
    pub setpoints: Vec<SetpointArg>,
    /// Start the Zenoh bridge on this bus.
    pub bridge: bool,
    /// Bridge listen endpoints instead of bridge.listen.
    pub zenoh_listen: Vec<String>,
}

/// What the status line shows for one axis.
#[derive(Default, Clone, Copy)]
struct AxisView {
    mode: Option<SetpointMode>,
    state: Option<AxisState>,
    setpoint: f32,
    position: f32,
    velocity: f32,
    command: i32,
    drive: Option<DriveState>,
}

/// The whole stack in this process, on the in-memory bus or on `--can IFACE`.
pub async fn run_sim(cfg: &TorusConfig, a: SimArgs) -> anyhow::Result<()> {
    if !(a.duration_s.is_finite() && a.duration_s > 0.0 && a.duration_s <= 86_400.0) {
        bail!(
            "--duration must be between 0 and 86400 s, got {}",
            a.duration_s
        );
    }
    let ids = cfg.bus.nodes;
    let sync_mode = if a.fast {
        stepped_sync(&ids)
    } else {
        SyncMode::RealTime
    };
    let plant = cfg.plant_sim()?.shared();
    let setup = cfg.system_setup(plant, sync_mode)?;
    match &a.iface {
        None => {
            let sys = RunningSystem::spawn(setup);
            drive_sim(cfg, sys, &a).await
        }
        Some(iface) => {
            let name = iface.clone();
            open_bus(iface)?; // fail early with the helpful message
            let attach: Attach<SocketCanBus> =
                std::sync::Arc::new(move || SocketCanBus::open(&name));
            let sys = RunningSystem::spawn_on(setup, attach)?;
            drive_sim(cfg, sys, &a).await
        }
    }
}

async fn drive_sim<B: CanBus + 'static>(
    cfg: &TorusConfig,
    sys: RunningSystem<B>,
    a: &SimArgs,
) -> anyhow::Result<()> {
    let ids = cfg.bus.nodes;
    // The bridge rides on the same bus, like any node; it stops with the run.
    let (stop_bridge, bridge_stopped) = tokio::sync::watch::channel(false);
    let bridge = if a.bridge {
        let listen = (!a.zenoh_listen.is_empty()).then_some(a.zenoh_listen.as_slice());
        let session = crate::remote::bridge_session(cfg, listen)
            .await
            .context("starting the Zenoh bridge (--no-bridge runs without it)")?;
        let bus = sys.tool(ids.bridge)?.port.bus;
        let cfg = cfg.clone();
        let mut rx = bridge_stopped.clone();
        let eps = listen.unwrap_or(&cfg.bridge.listen);
        eprintln!(
            "Zenoh bridge listening on {eps:?}: torus client watch --connect {}",
            eps.first().map_or("…", |s| s.as_str())
        );
        Some(tokio::spawn(async move {
            crate::remote::run_bridge(&cfg, bus, session, async move {
                let _ = rx.wait_for(|s| *s).await;
            })
            .await
        }))
    } else {
        None
    };
    // The mount coordinator too, so a client can GOTO, track and park the simulated telescope.
    let mount = {
        let node = cfg.mount_node(a.fast)?;
        let bus = sys.attach()?;
        let mut rx = bridge_stopped.clone();
        tokio::spawn(node.run(bus, async move {
            let _ = rx.wait_for(|s| *s).await;
        }))
    };
    let out = drive_sim_inner(cfg, sys, a).await;
    let _ = stop_bridge.send(true);
    match mount.await {
        Ok(Ok(r)) => tracing::info!(?r, "mount node stopped"),
        Ok(Err(e)) => tracing::warn!("mount node: {e}"),
        Err(e) => tracing::warn!("mount node task: {e}"),
    }
    if let Some(b) = bridge {
        match b.await {
            Ok(Ok(r)) => tracing::info!(?r, "bridge stopped"),
            Ok(Err(e)) => tracing::warn!("bridge: {e:#}"),
            Err(e) => tracing::warn!("bridge task: {e}"),
        }
    }
    drop(bridge_stopped);
    out
}

async fn drive_sim_inner<B: CanBus + 'static>(
    cfg: &TorusConfig,
    sys: RunningSystem<B>,
    a: &SimArgs,
) -> anyhow::Result<()> {
    let ids = cfg.bus.nodes;
    let ts = cfg.control.period_s;
    let mut tool: Tool<B> = sys.tool(ids.tool)?;
    let long = Duration::from_secs(30);
    // Let every node be heard, then enable and command.
    tool.wait_syncs(5, long)
        .await
        .context("no SYNC on the bus: is the stack running?")?;
    tool.enable(AxisMask::BOTH, long)
        .await
        .context("SYNC stopped")?;
    // t = 0 of a step is the cycle its first command reaches the drive, which the plant marks:
    // on a real bus the setpoint may be delivered cycles after this task sent it, and a window
    // that began on the rise would measure the overshoot from there.
    let mut starts = Vec::new();
    for sp in &a.setpoints {
        let i = sp.axis.index() as usize;
        let sent = {
            let mut p = lock(&sys.plant);
            p.mark_first_actuation(i, None);
            p.cycle(i).unwrap_or(0) + 1
        };
        tool.send(Message::Setpoint {
            node: ids.axis(sp.axis.index()).controller,
            mode: sp.mode,
            seq: 1,
            value: sp.value as f32,
        })
        .await;
        starts.push((*sp, sent));
    }
    let cycles = (a.duration_s / ts).round() as u32;
    let live = !a.json && std::io::stderr().is_terminal();
    let mut view = [AxisView::default(); 2];
    let mut seen = 0u32;
    let mut last_draw = tokio::time::Instant::now();
    let ctrl_of = |n: u8| ids.axis_of_controller(n).map(usize::from);
    let drv_of = |n: u8| ids.axis_of_driver(n).map(usize::from);
    let interrupted = tokio::select! {
        _ = async {
            while seen < cycles {
                let Ok(Some(m)) = tool.port.recv().await else { continue };
                match m {
                    Message::Sync { .. } => seen += 1,
                    Message::AxisTelemetry { node, position_deg, velocity_deg_s } => if let Some(i) = ctrl_of(node) {
                        view[i].position = position_deg;
                        view[i].velocity = velocity_deg_s;
                    },
                    Message::AxisStatus { node, mode, state, setpoint, .. } => if let Some(i) = ctrl_of(node) {
                        view[i].mode = Some(mode);
                        view[i].state = Some(state);
                        view[i].setpoint = setpoint;
                    },
                    Message::DriveStatus { node, state, applied_hz, .. } => if let Some(i) = drv_of(node) {
                        view[i].drive = Some(state);
                        view[i].command = applied_hz;
                    },
                    _ => {}
                }
                if live && last_draw.elapsed() > Duration::from_millis(200) {
                    last_draw = tokio::time::Instant::now();
                    eprint!("\r{}", status_line(f64::from(seen) * ts, &view));
                }
            }
        } => false,
        _ = shutdown_signal() => true,
    };
    if live {
        eprintln!("\r{}", status_line(f64::from(seen) * ts, &view));
    }
    // The run's figures cover the cycles counted above, not the ones SYNC keeps stepping
    // while the axes are disabled and the nodes shut down.
    let end: Vec<u32> = (0..2)
        .map(|i| lock(&sys.plant).cycle(i).unwrap_or(u32::MAX))
        .collect();
    // Stop the motion before reporting.
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: AxisMask::BOTH,
    })
    .await;
    let plant = sys.plant.clone();
    let report = sys.shutdown().await;
    let mut axes = Vec::new();
    for (sp, sent) in starts {
        let i = sp.axis.index() as usize;
        let p = lock(&plant);
        // A setpoint that never moved the drive (zero, or refused) is measured from its sending.
        let start = p.first_actuation(i).unwrap_or(sent);
        let h: Vec<_> = p
            .history(i)
            .iter()
            .filter(|s| s.cycle >= start && s.cycle <= end[i])
            .copied()
            .collect();
        let lp = if sp.mode == SetpointMode::Position {
            LoopKind::Position
        } else {
            LoopKind::Velocity
        };
        let fig = torus_nodes::plant::run_figures(&h, lp, ts, sp.value, cfg.control.u_limit_hz);
        axes.push(json!({
            "axis": sp.axis, "loop": lp, "controller": cfg.axis(sp.axis).loop_config(lp).controller,
            "reference": sp.value, "tss_s": fig.info.tss_s, "overshoot_pct": fig.info.overshoot_pct,
            "ess": fig.ess, "u_max_hz": fig.u_max_hz, "rise_s": fig.info.rise_s,
            "saturated_s": fig.saturated_s,
        }));
    }
    let out = json!({
        "duration_s": f64::from(seen) * ts, "interrupted": interrupted,
        "sync": if a.fast { "stepped" } else { "real-time" },
        "bus": a.iface.clone().unwrap_or_else(|| "memory".into()),
        "axes": axes, "nodes": report,
    });
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        for ax in out["axes"].as_array().into_iter().flatten() {
            println!(
                "{} {}: tss {:.3} s, overshoot {:.2} %, ess {:.4}, u_max {:.1} kHz",
                ax["axis"].as_str().unwrap_or_default(),
                ax["loop"].as_str().unwrap_or_default(),
                ax["tss_s"].as_f64().unwrap_or(f64::NAN),
                ax["overshoot_pct"].as_f64().unwrap_or(f64::NAN),
                ax["ess"].as_f64().unwrap_or(f64::NAN),
                ax["u_max_hz"].as_f64().unwrap_or(f64::NAN) / 1000.0
            );
        }
    }
    Ok(())
}

fn status_line(t: f64, v: &[AxisView; 2]) -> String {
    let one = |name: &str, a: &AxisView| {
        let mode = a.mode.map_or("-", |m| m.name());
        let state = a.state.map_or("-", |s| s.name());
        let drive = a.drive.map_or("-", |d| d.name());
        format!(
            "{name} {mode:>8} sp {:>8.3} pos {:>9.3}° vel {:>7.3}°/s cmd {:>7.1} kHz {state}/{drive}",
            a.setpoint,
            a.position,
            a.velocity,
            f64::from(a.command) / 1000.0
        )
    };
    format!(
        "t {t:>7.2} s │ {} │ {}",
        one("RA", &v[0]),
        one("DEC", &v[1])
    )
}

/// `torus can dump`: decode live frames with the catalogue, like candump with the DBC.
pub async fn can_dump(
    cfg: &TorusConfig,
    iface: &str,
    count: Option<u64>,
    json_out: bool,
) -> anyhow::Result<()> {
    let mut bus = open_bus(iface)?;
    let mut n = 0u64;
    let start = tokio::time::Instant::now();
    let names = cfg.bus.nodes;
    loop {
        if count.is_some_and(|c| n >= c) {
            return Ok(());
        }
        let frame = tokio::select! {
            f = bus.recv() => f,
            _ = shutdown_signal() => return Ok(()),
        };
        let t = start.elapsed().as_secs_f64();
        match frame {
            Ok(f) => {
                n += 1;
                let decoded = Message::decode(&f);
                let who = names.name_of(f.node()).unwrap_or(if f.node() == 0 {
                    "broadcast"
                } else {
                    "?"
                });
                if json_out {
                    let v = match &decoded {
                        Ok(m) => {
                            json!({"t": t, "id": f.id, "data": f.data(), "node": who, "message": format!("{m:?}")})
                        }
                        Err(e) => {
                            json!({"t": t, "id": f.id, "data": f.data(), "node": who, "error": e.to_string()})
                        }
                    };
                    println!("{v}");
                } else {
                    match decoded {
                        Ok(m) => println!("{t:>10.4}  {f:<32} {who:<14} {m:?}"),
                        Err(e) => println!("{t:>10.4}  {f:<32} {who:<14} INVALID: {e}"),
                    }
                }
            }
            Err(BusError::Foreign(what)) => println!("{t:>10.4}  (not ours) {what}"),
            Err(e) => return Err(e.into()),
        }
    }
}

/// `torus can command|setpoint|estop`: put one operator frame on the bus.
pub async fn can_send(cfg: &TorusConfig, iface: &str, msg: Message) -> anyhow::Result<()> {
    let frame: RawFrame = msg.encode().context("refusing to send")?;
    let mut port = Port::new(open_bus(iface)?, cfg.bus.nodes.tool);
    port.bus
        .send(frame)
        .await
        .with_context(|| format!("sending on {iface}"))?;
    println!("sent {frame}  {msg:?}");
    Ok(())
}

/// Bits on the wire of a classic 11-bit data frame with `n` data bytes: 47 fixed bits
/// (SOF, id, control, CRC, ACK, EOF, intermission) + 8n, plus worst-case stuffing of the
/// 34 + 8n stuffable bits (one stuff bit per 4 after the first).
pub fn frame_bits(n: usize, worst_case: bool) -> f64 {
    let data = 8 * n;
    let stuff = if worst_case { (34 + data - 1) / 4 } else { 0 };
    (47 + data + stuff) as f64
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

/// Latency from an axis' encoder sample to its drive command (as a bus observer sees them),
/// and frames/bus load per cycle, over `cycles` stepped cycles of both axes moving.
///
/// `real_time`: SYNC from the period timer (heartbeats then arrive at their true rate relative
/// to cycles, so frames per cycle and bus load are the mount's); otherwise stepped.
pub async fn bench_stack(
    cfg: &TorusConfig,
    iface: Option<&str>,
    cycles: u32,
    real_time: bool,
) -> anyhow::Result<serde_json::Value> {
    let ids = cfg.bus.nodes;
    let plant = cfg.plant_sim()?.shared();
    let mode = if real_time {
        SyncMode::RealTime
    } else {
        stepped_sync(&ids)
    };
    let setup = cfg.system_setup(plant, mode)?;
    match iface {
        None => {
            bench_on(
                cfg,
                RunningSystem::spawn(setup),
                cycles,
                "memory",
                real_time,
            )
            .await
        }
        Some(i) => {
            let name = i.to_string();
            open_bus(i)?;
            let attach: Attach<SocketCanBus> =
                std::sync::Arc::new(move || SocketCanBus::open(&name));
            bench_on(
                cfg,
                RunningSystem::spawn_on(setup, attach)?,
                cycles,
                i,
                real_time,
            )
            .await
        }
    }
}

async fn bench_on<B: CanBus + 'static>(
    cfg: &TorusConfig,
    sys: RunningSystem<B>,
    cycles: u32,
    bus: &str,
    real_time: bool,
) -> anyhow::Result<serde_json::Value> {
    let sync_label = if real_time { "real-time" } else { "stepped" };
    let ids = cfg.bus.nodes;
    let mut tool = sys.tool(ids.tool)?;
    let long = Duration::from_secs(30);
    tool.wait_syncs(5, long).await.context("no SYNC")?;
    tool.enable(AxisMask::BOTH, long)
        .await
        .context("SYNC stopped")?;
    for node in [ids.ascension.controller, ids.declination.controller] {
        tool.send(Message::Setpoint {
            node,
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 5.0,
        })
        .await;
    }
    tool.wait_syncs(10, long).await.context("SYNC stopped")?;
    let enc = [ids.ascension.encoder, ids.declination.encoder];
    let drv = [ids.ascension.driver, ids.declination.driver];
    let mut sample_at: [Option<(u16, tokio::time::Instant)>; 2] = [None, None];
    let mut latencies = Vec::with_capacity(2 * cycles as usize);
    let mut frames = 0u64;
    let mut bits_nominal = 0.0;
    let mut bits_worst = 0.0;
    let mut seen = 0u32;
    let started = tokio::time::Instant::now();
    while seen < cycles {
        let frame = match tokio::time::timeout(long, tool.port.bus.recv()).await {
            Ok(Ok(f)) => f,
            Ok(Err(e)) if e.is_fatal() => return Err(e.into()),
            Ok(Err(_)) => continue,
            Err(_) => bail!("bus went quiet"),
        };
        let now = tokio::time::Instant::now();
        frames += 1;
        bits_nominal += frame_bits(frame.data().len(), false);
        bits_worst += frame_bits(frame.data().len(), true);
        match Message::decode(&frame) {
            Ok(Message::Sync { .. }) => seen += 1,
            Ok(Message::EncoderSample { node, seq, .. }) => {
                if let Some(i) = enc.iter().position(|e| *e == node) {
                    sample_at[i] = Some((seq, now));
                }
            }
            Ok(Message::DriveCommand { node, seq, .. }) => {
                if let Some(i) = drv.iter().position(|d| *d == node)
                    && let Some((s, t)) = sample_at[i]
                    && s == seq
                {
                    latencies.push(now.duration_since(t).as_secs_f64() * 1e6);
                }
            }
            _ => {}
        }
    }
    let wall = started.elapsed().as_secs_f64();
    // Disable before stopping the nodes, or the drives' watchdogs fault (rightly) on the way out.
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.wait_syncs(2, long).await;
    let report = sys.shutdown().await;
    let inside: Vec<_> = report
        .controllers
        .iter()
        .flatten()
        .map(|c| c.cycle_latency)
        .collect();
    latencies.sort_by(f64::total_cmp);
    // The observer does not hear its own frames; every node's frames reach it.
    let per_cycle = frames as f64 / f64::from(cycles);
    let period = cfg.control.period_s;
    let load = |bitrate: f64, bits: f64| 100.0 * bits / f64::from(cycles) / (bitrate * period);
    Ok(json!({
        "bus": bus,
        "sync": sync_label,
        "cycles": cycles,
        "wall_s": wall,
        "cycles_per_s": f64::from(cycles) / wall,
        "controller_latency_us": inside,
        "observer_latency_us": {"p50": percentile(&latencies, 0.5), "p99": percentile(&latencies, 0.99), "max": latencies.last(), "n": latencies.len()},
        "frames_per_cycle": per_cycle,
        "bits_per_cycle": {"nominal": bits_nominal / f64::from(cycles), "worst_case_stuffing": bits_worst / f64::from(cycles)},
        "bus_load_pct": {
            "1000kbit": {"nominal": load(1e6, bits_nominal), "worst": load(1e6, bits_worst)},
            "500kbit": {"nominal": load(5e5, bits_nominal), "worst": load(5e5, bits_worst)},
        },
    }))
}

/// What `torus experiment` drives.
#[derive(Debug, Clone)]
pub struct ExperimentArgs {
    pub axis: Axis,
    pub lp: LoopKind,
    /// Steps (Hz for velocity, deg for position), or PRBS amplitude (first level).
    pub levels: Vec<f64>,
    pub prbs: bool,
    pub hold_s: f64,
    pub rest_s: f64,
    pub out: PathBuf,
    pub iface: Option<String>,
}

/// The input at cycle `k` of the experiment, or `None` when it is over.
fn schedule(a: &ExperimentArgs, ts: f64, k: u32) -> Option<f64> {
    let hold = (a.hold_s / ts).round().max(1.0) as u32;
    let rest = (a.rest_s / ts).round() as u32;
    if a.prbs {
        let total = hold * a.levels.len().max(1) as u32;
        if k >= total {
            return None;
        }
        // 7-bit maximal LFSR, one bit per 5 cycles: a repeatable binary sequence.
        let mut lfsr: u8 = 0x5A;
        for _ in 0..(k / 5) {
            let bit = ((lfsr >> 6) ^ (lfsr >> 5)) & 1;
            lfsr = ((lfsr << 1) | bit) & 0x7F;
        }
        let amp = a.levels.first().copied().unwrap_or(0.0);
        return Some(if lfsr & 1 == 1 { amp } else { amp * 0.2 });
    }
    let block = hold + rest;
    let i = (k / block) as usize;
    let level = *a.levels.get(i)?;
    Some(if k % block < hold { level } else { 0.0 })
}

/// Drive one axis through its driver (velocity: open loop, this tool is the controller) or its
/// controller (position: closed loop, setpoint steps) and log what the encoder reports.
pub async fn run_experiment(
    cfg: &TorusConfig,
    a: ExperimentArgs,
) -> anyhow::Result<serde_json::Value> {
    let limit = cfg.control.u_limit_hz;
    let lim = cfg.axis_limits(a.axis);
    if a.levels.is_empty() {
        bail!("--levels needs at least one value");
    }
    for l in &a.levels {
        match a.lp {
            LoopKind::Velocity if !(l.is_finite() && l.abs() <= limit) => {
                bail!("level {l} Hz is outside ±{limit} Hz (control.u_limit_hz)")
            }
            LoopKind::Position => lim
                .check(SetpointMode::Position, *l)
                .map_err(anyhow::Error::msg)?,
            _ => {}
        }
    }
    if !(a.hold_s > 0.0 && a.rest_s >= 0.0 && a.hold_s.is_finite() && a.rest_s.is_finite()) {
        bail!("--hold must be > 0 s and --rest ≥ 0 s");
    }
    match &a.iface {
        // On a bus: a tool among the running nodes, nothing spawned.
        Some(iface) => {
            let mut tool = Tool {
                port: Port::new(open_bus(iface)?, cfg.bus.nodes.tool),
            };
            if a.lp == LoopKind::Velocity {
                let ctrl = cfg.bus.nodes.axis(a.axis.index()).controller;
                let heard = tool
                    .wait_for(Duration::from_millis(500), |m| matches!(m, Message::AxisStatus { node, .. } | Message::Heartbeat { node, .. } if *node == ctrl))
                    .await;
                if heard.is_some() {
                    bail!(
                        "the {} axis controller (node {ctrl}) is running: stop it first, this open-loop experiment commands the drive itself",
                        a.axis
                    );
                }
            }
            experiment_with(cfg, &mut tool, &a).await
        }
        // Simulated: the whole stack in this process, this axis' controller not run (velocity).
        None => {
            let ids = cfg.bus.nodes;
            let plant = cfg.plant_sim()?.shared();
            let mode = stepped_sync(&ids);
            let mut setup = cfg.system_setup(plant, mode)?;
            setup.axes[a.axis.index() as usize].run_controller = a.lp == LoopKind::Position;
            let sys = RunningSystem::spawn(setup);
            let mut tool = sys.tool(cfg.bus.nodes.tool)?;
            let out = experiment_with(cfg, &mut tool, &a).await;
            let _ = sys.shutdown().await;
            out
        }
    }
}

async fn experiment_with<B: CanBus>(
    cfg: &TorusConfig,
    tool: &mut Tool<B>,
    a: &ExperimentArgs,
) -> anyhow::Result<serde_json::Value> {
    let ts = cfg.control.period_s;
    let ids = cfg.bus.nodes.axis(a.axis.index());
    let long = Duration::from_secs(30);
    let mask = AxisMask::only(a.axis.index()).context("no such axis")?;
    tool.wait_syncs(5, long)
        .await
        .context("no SYNC on the bus")?;
    tool.enable(mask, long).await.context("SYNC stopped")?;
    let deg_per_count = 360.0 / cfg.encoder.counts_per_rev;
    let mut rows: Vec<[f64; 4]> = Vec::new();
    let mut k0: Option<u16> = None;
    let mut counts_seen = CountUnwrapper::default();
    let mut prev_pos = 0.0;
    let mut applied = 0.0;
    let mut last_setpoint: Option<f64> = None;
    // Position experiments run through the controller, which enables the drive itself.
    let mut enabled = false;
    let progress = std::io::stderr().is_terminal();
    let interrupted = tokio::select! {
        r = async {
            loop {
                let Ok(Some(m)) = tool.port.recv().await else { continue };
                match m {
                    Message::DriveStatus { node, applied_hz, state, .. } if node == ids.driver => {
                        applied = f64::from(applied_hz);
                        enabled |= state == DriveState::Enabled;
                    }
                    Message::EncoderSample { node, seq, .. } if node == ids.encoder && !enabled && a.lp == LoopKind::Velocity => {
                        // Until the drive reports Enabled, hold it at 0 Hz and record nothing:
                        // commands sent before lock-step may be for past cycles (refused as
                        // stale), and logging them would misalign the data.
                        tool.send(Message::DriveCommand { node: ids.driver, hz: 0, seq }).await;
                    }
                    Message::EncoderSample { node, .. } if node == ids.encoder && !enabled => {}
                    Message::EncoderSample { node, counts, seq, .. } if node == ids.encoder => {
                        let start = *k0.get_or_insert(seq);
                        let k = u32::from(seq.wrapping_sub(start));
                        let first = counts_seen.last().is_none();
                        let total = counts_seen.unwrap(counts);
                        let pos = total as f64 * deg_per_count;
                        let vel = if first { 0.0 } else { (pos - prev_pos) / ts };
                        prev_pos = pos;
                        let Some(level) = schedule(a, ts, k) else { return Ok::<(), anyhow::Error>(()) };
                        let u = match a.lp {
                            LoopKind::Velocity => {
                                let limit = f64::from(DRIVE_LIMIT_HZ);
                                let hz = level.round().clamp(-limit, limit) as i32;
                                tool.send(Message::DriveCommand { node: ids.driver, hz, seq }).await;
                                f64::from(hz)
                            }
                            LoopKind::Position => {
                                if last_setpoint != Some(level) {
                                    last_setpoint = Some(level);
                                    tool.send(Message::Setpoint { node: ids.controller, mode: SetpointMode::Position, seq: 1, value: level as f32 }).await;
                                }
                                applied
                            }
                        };
                        rows.push([f64::from(k) * ts, u, pos, vel]);
                        if progress && k % 100 == 0 {
                            eprint!("\rexperiment: {:>8.2} s recorded", f64::from(k) * ts);
                        }
                    }
                    _ => {}
                }
            }
        } => { r?; false }
        _ = shutdown_signal() => true,
    };
    if progress {
        eprintln!();
    }
    // Stop the axis whatever happened.
    tool.send(Message::MountCommand {
        command: MountCommandKind::Disable,
        axes: mask,
    })
    .await;
    let _ = tool.wait_syncs(2, long).await;
    let source = a
        .iface
        .as_deref()
        .map_or("simulated plant (in-memory bus)".to_string(), |i| {
            format!("bus {i}")
        });
    let comments = [
        (
            "torus experiment",
            format!(
                "axis {} loop {} {}",
                a.axis,
                a.lp,
                if a.lp == LoopKind::Velocity {
                    "open loop"
                } else {
                    "closed loop"
                }
            ),
        ),
        ("axis", a.axis.to_string()),
        ("sample_time_s", ts.to_string()),
        ("source", source),
        (
            "input",
            if a.prbs {
                format!("prbs amplitude {}", a.levels[0])
            } else {
                format!(
                    "steps {:?} hold {} s rest {} s",
                    a.levels, a.hold_s, a.rest_s
                )
            },
        ),
        ("velocity", "count-difference".to_string()),
        ("interrupted", interrupted.to_string()),
    ];
    crate::data::write(&a.out, &comments, &rows)?;
    Ok(
        json!({"out": a.out.display().to_string(), "samples": rows.len(), "interrupted": interrupted}),
    )
}

pub struct RecordArgs {
    pub axis: Axis,
    pub iface: String,
    pub out: PathBuf,
    pub raw: Option<PathBuf>,
    pub cycles: Option<u32>,
    pub trigger: torus_nodes::recorder::Trigger,
}

/// `torus record`: what an axis did during normal operation, as an experiment file (the
/// command from the drive's status, position and count-difference velocity from the encoder),
/// and optionally every raw frame in candump `-L` format.
pub async fn record(cfg: &TorusConfig, a: RecordArgs) -> anyhow::Result<serde_json::Value> {
    use torus_nodes::recorder::{AxisRecorder, Progress, Trigger};
    let ts = cfg.control.period_s;
    let ids = cfg.bus.nodes.axis(a.axis.index());
    let mut bus = open_bus(&a.iface)?;
    // Scripts (and the vcan test) wait for these lines: the socket is open; the trigger armed.
    eprintln!("recording {} axis on {}", a.axis, a.iface);
    if let Trigger::Setpoint { pretrigger } = a.trigger {
        eprintln!(
            "waiting for {pretrigger} cycles of history, then for a setpoint to the {} controller (node {})",
            a.axis, ids.controller
        );
    }
    let mut raw = match &a.raw {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let mut rec = AxisRecorder::new(ids, cfg.encoder.counts_per_rev, ts, a.trigger, a.cycles);
    let mut syncs = 0u32;
    let started = std::time::SystemTime::now();
    let interrupted = tokio::select! {
        r = async {
            loop {
                let frame = match bus.recv().await {
                    Ok(f) => f,
                    Err(e) if e.is_fatal() => return Err(e.into()),
                    Err(_) => continue,
                };
                if let Some(w) = raw.as_mut() {
                    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0);
                    let hex: String = frame.data().iter().map(|b| format!("{b:02X}")).collect();
                    writeln!(w, "({t:.6}) {} {:03X}#{hex}", a.iface, frame.id)?;
                }
                let Ok(m) = Message::decode(&frame) else { continue };
                if matches!(m, Message::Sync { .. }) {
                    syncs += 1;
                }
                match rec.observe(&m) {
                    Progress::Armed => eprintln!("armed: a setpoint now starts the recording"),
                    Progress::Triggered => eprintln!("triggered by {m:?}"),
                    Progress::Done => return Ok::<(), anyhow::Error>(()),
                    Progress::Nothing => {}
                }
            }
        } => { r?; false }
        _ = shutdown_signal() => true,
    };
    if let Some(w) = raw.as_mut() {
        w.flush()?;
    }
    let when = started
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let rows = rec.rows();
    let missing = rec.missing();
    if missing > 0 {
        tracing::warn!(
            missing,
            "cycles missing from the recording (frames lost: a busy bus or this process too slow); `torus identify` refuses files with gaps"
        );
    }
    let trigger_row = rec.trigger_row();
    let trigger_text = match (a.trigger, trigger_row) {
        (Trigger::Immediate, _) => "none".to_string(),
        (Trigger::Setpoint { .. }, Some(k)) => format!("setpoint at row {k}"),
        (Trigger::Setpoint { .. }, None) => "setpoint, never seen".to_string(),
    };
    let comments = [
        ("torus record", format!("axis {} on {}", a.axis, a.iface)),
        ("axis", a.axis.to_string()),
        ("sample_time_s", ts.to_string()),
        ("source", format!("bus {} from unix time {when}", a.iface)),
        ("velocity", "count-difference".to_string()),
        // Recorded mid-motion: identification estimates the initial state.
        ("initial_state", "operating".to_string()),
        ("trigger", trigger_text),
        ("missing_cycles", missing.to_string()),
        ("interrupted", interrupted.to_string()),
    ];
    crate::data::write(&a.out, &comments, &rows)?;
    Ok(json!({
        "out": a.out.display().to_string(),
        "samples": rows.len(),
        "cycles": syncs,
        "trigger_row": trigger_row,
        "missing_cycles": missing,
        "interrupted": interrupted,
    }))
}

/// The paper's scenario for one loop and law through the node stack: every node a task on the
/// in-memory bus, stepped SYNC, the encoder quantising as the real one does (and timing edges
/// where `[simulation] edge_timing` says so). Both axes run at once; the figures come from the
/// plant's true trajectory, one sample per cycle.
pub async fn scenario_over_bus(
    cfg: &TorusConfig,
    lp: LoopKind,
    kind: torus_control::controller::ControllerKind,
    test: torus_control::scenario::TestKind,
) -> anyhow::Result<Vec<crate::report::ScenarioRow>> {
    use torus_control::scenario::{self, TestKind, Trace};
    if test == TestKind::Sidereal {
        bail!("the sidereal test is not one of the paper's scenarios");
    }
    let mut cfg = cfg.clone();
    for axis in [&mut cfg.axis.ascension, &mut cfg.axis.declination] {
        match lp {
            LoopKind::Velocity => axis.velocity.controller = kind,
            LoopKind::Position => axis.position.controller = kind,
        }
    }
    let ids = cfg.bus.nodes;
    let plant = cfg.plant_sim()?.shared();
    let sys = RunningSystem::spawn(cfg.system_setup(plant.clone(), stepped_sync(&ids))?);
    let mut tool = sys.tool(ids.tool)?;
    let long = Duration::from_secs(600);
    let out = async {
        tool.wait_syncs(5, long).await.context("no SYNC")?;
        tool.enable(AxisMask::BOTH, long)
            .await
            .context("SYNC stopped")?;
        let mode = match lp {
            LoopKind::Velocity => SetpointMode::Velocity,
            LoopKind::Position => SetpointMode::Position,
        };
        let ts = cfg.control.period_s;
        let mut specs = Vec::new();
        for axis in Axis::ALL {
            let b = cfg.loop_build(axis, lp, kind);
            let mut spec = cfg.scenario(&b, test);
            spec.substeps = 1;
            spec.measurement.quantise = true;
            specs.push((b, spec));
        }
        let periods = (specs[0].1.duration_s / ts).round() as u32;
        // t = 0 is the cycle in which the step's first command reaches the drive, and the load
        // comes a fixed number of cycles after it, whichever cycle the bus delivers the
        // setpoint in: the plant marks both, so nothing depends on when this task looks.
        let sent = {
            let mut p = lock(&plant);
            [0, 1].map(|i| {
                p.mark_first_actuation(
                    i,
                    specs[i]
                        .1
                        .load
                        .map(|l| ((l.at_s / ts).round() as u32, l.hz)),
                );
                p.cycle(i).unwrap_or(0)
            })
        };
        for (i, (_, spec)) in specs.iter().enumerate() {
            tool.send(Message::Setpoint {
                node: ids.axis(i as u8).controller,
                mode,
                seq: 1,
                value: spec.reference as f32,
            })
            .await;
        }
        let start = loop {
            tool.wait_syncs(1, long).await.context("SYNC stopped")?;
            let p = lock(&plant);
            let start = [0, 1].map(|i| p.first_actuation(i));
            if let [Some(a), Some(d)] = start
                && p.cycle(0).unwrap_or(0) > a + periods
                && p.cycle(1).unwrap_or(0) > d + periods
            {
                break [a, d];
            }
            if start.iter().any(Option::is_none) && p.cycle(0).unwrap_or(0) > sent[0] + 1000 {
                bail!("the step never reached the drives (setpoint refused?)");
            }
        };
        let mut rows = Vec::new();
        for (i, (b, spec)) in specs.into_iter().enumerate() {
            let p = lock(&plant);
            let mut tr = Trace::default();
            for s in p
                .history(i)
                .iter()
                .filter(|s| s.cycle >= start[i] && s.cycle <= start[i] + periods)
            {
                tr.t.push(f64::from(s.cycle - start[i]) * ts);
                tr.r.push(spec.reference);
                tr.y.push(s.output(lp));
                tr.u.push(s.applied_hz);
            }
            drop(p);
            let m = scenario::evaluate(&spec, &tr);
            let (_, design) = cfg.controller(&b)?;
            rows.push(crate::report::row(&b, test, &spec, &m, design));
        }
        Ok::<_, anyhow::Error>(rows)
    }
    .await;
    let _ = sys.shutdown().await;
    out
}
