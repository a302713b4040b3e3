//! `torus sim`: the whole stack on the simulated telescope.

use std::time::Duration;

use anyhow::{Context, bail};
use clap::Args;
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::ControllerKind;
use torus_control::rate::{DISPLAY_WINDOW_S, WindowedRate};
use torus_nodes::bus::{CanBus, SocketCanBus};
use torus_nodes::clock::{NodeClock, Stalls, WorldClock};
use torus_nodes::plan::Attach;
use torus_nodes::plant::lock;
use torus_nodes::realtime::{ControlKind, ControlThread, Granted};
use torus_nodes::runtime::shutdown_signal;
use torus_nodes::sync::SyncMode;
use torus_nodes::system::{RunningSystem, SystemReport};
use torus_nodes::timer::Timers;
use torus_protocol::Message;
use torus_protocol::can::{
    AxisMask, AxisState, DriveState, MountCommandKind, SetpointMode, TelescopeState,
};

use super::{network_runtime, open_bus, print_json};

#[derive(Args)]
#[command(
    after_help = "Without --setpoint the telescope starts as the real mount powers up: \
    drives enabled, parked, waiting for a client (unpark, GOTO, track through Alpaca, INDI, \
    LX200, the dashboard or `torus client`). The status line shows the mount's state, both \
    axes, and the clients connected to the servers listed at the start.\n\n\
    Examples:\n  \
    torus sim                                             # parked, waiting for clients, until Ctrl-C\n  \
    torus sim --setpoint ascension:velocity:10 --setpoint declination:velocity:10 --duration 5\n  \
    torus sim --setpoint ascension:position:90 --duration 120 --fast --json\n  \
    torus sim --can vcan0                                 # same nodes, each on its own SocketCAN socket"
)]
pub(crate) struct SimCliArgs {
    /// Simulated time in s [default: until Ctrl-C]; with --setpoint, each step's figures
    /// cover exactly this long from the cycle its command reached the drive.
    #[arg(long, allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Faster than real time: SYNC steps as soon as both drives have reported the cycle.
    #[arg(long)]
    fast: bool,
    /// Run the nodes over this SocketCAN interface instead of the in-memory bus.
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// The simulated mount: the twin (the paper's identified dynamics with the mechanics of
    /// `[simulation.mechanics]`: friction, backlash, periodic error, cable, wind, drive), as a
    /// real geared mount behaves, or the paper's linear plant.
    #[arg(long, value_enum, default_value = "twin")]
    plant: torus_config::Plant,
    /// AXIS:MODE:VALUE, repeatable (mode velocity|position|stop): a scripted step, measured
    /// against Table 1 at the end [default: none, the telescope parked].
    #[arg(long = "setpoint", value_name = "AXIS:MODE:VALUE")]
    setpoints: Vec<SetpointArg>,
    /// Print metrics per axis (same keys as `torus simulate`) and node reports as JSON.
    #[arg(long)]
    json: bool,
    /// Do not start the Zenoh bridge (by default it listens on bridge.listen, loopback, so
    /// `torus client watch --connect tcp/127.0.0.1:7447` works from a second terminal).
    #[arg(long)]
    no_bridge: bool,
    /// Zenoh endpoint for the bridge to listen on instead of bridge.listen (repeatable).
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_listen: Vec<String>,
    /// Where the ASCOM Alpaca server (a Zenoh client of the bridge, as `torus alpaca`)
    /// listens.
    #[arg(long, default_value = "127.0.0.1:11111", value_name = "ADDR:PORT")]
    alpaca_listen: std::net::SocketAddr,
    /// Alpaca discovery's UDP address ("off" for none).
    #[arg(long, default_value = "0.0.0.0:32227", value_name = "ADDR:PORT|off")]
    alpaca_discovery: String,
    /// Do not start the Alpaca server.
    #[arg(long)]
    no_alpaca: bool,
    /// Where the LX200 server (as `torus lx200`) listens.
    #[arg(long, default_value = "127.0.0.1:9999", value_name = "ADDR:PORT")]
    lx200_listen: std::net::SocketAddr,
    /// Where Stellarium's telescope protocol is served ("off" for none).
    #[arg(long, default_value = "127.0.0.1:10001", value_name = "ADDR:PORT|off")]
    stellarium_listen: String,
    /// Do not start the LX200 and Stellarium servers.
    #[arg(long)]
    no_lx200: bool,
    /// Where the INDI server (as `torus indi`) listens.
    #[arg(long, default_value = "127.0.0.1:7624", value_name = "ADDR:PORT")]
    indi_listen: std::net::SocketAddr,
    /// Do not start the INDI server.
    #[arg(long)]
    no_indi: bool,
    /// Where the web dashboard (as `torus web`) is served.
    #[arg(long, default_value = "127.0.0.1:8080", value_name = "ADDR:PORT")]
    web_listen: std::net::SocketAddr,
    /// Do not start the web dashboard.
    #[arg(long)]
    no_web: bool,
}

/// `torus sim`: the nodes on a control thread of their own (real-time where granted), the
/// bridge, gateways and the status line on the network runtime beside them.
pub(crate) fn run(cfg: &TorusConfig, a: SimCliArgs) -> anyhow::Result<()> {
    network_runtime()?.block_on(run_sim(cfg, &a))
}

/// The longest gap between two readings of the simulated world's clock taken as time passing:
/// every node reads it each 10 ms SYNC, so a longer gap is the process not running (a loaded
/// host, a VM without acceleration, Ctrl-Z), which the world does not see. Well under every
/// supervision timeout (`sync_loss_ms` 200, the heartbeat's 350 ms).
const WORLD_MAX_STEP: Duration = Duration::from_millis(50);

/// The Alpaca gateway on loopback, a Zenoh client of the bridge like any other.
fn start_alpaca(
    cfg: &TorusConfig,
    bridge_endpoints: &[String],
    a: &SimCliArgs,
    stopped: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<()> {
    let mut server = super::alpaca::AlpacaServerArgs::loopback(a.alpaca_listen);
    match a.alpaca_discovery.as_str() {
        "off" => server.no_discovery = true,
        at => {
            server.discovery = at
                .parse()
                .with_context(|| format!("--alpaca-discovery {at:?}: ADDR:PORT or off"))?
        }
    }
    let serve = move |cfg: TorusConfig, link, stop| async move {
        super::alpaca::serve(&cfg, &link, &server, stop)
            .await
            .map(|_| ())
    };
    super::gateway::spawn_beside_bridge(
        cfg,
        bridge_endpoints,
        "Alpaca",
        "--no-alpaca",
        stopped,
        serve,
    );
    Ok(())
}

/// The LX200 and Stellarium servers on loopback, like the Alpaca one.
fn start_lx200(
    cfg: &TorusConfig,
    bridge_endpoints: &[String],
    a: &SimCliArgs,
    stopped: tokio::sync::watch::Receiver<bool>,
) -> anyhow::Result<()> {
    let stellarium = match a.stellarium_listen.as_str() {
        "off" => None,
        at => Some(
            at.parse()
                .with_context(|| format!("--stellarium-listen {at:?}: ADDR:PORT or off"))?,
        ),
    };
    let server = super::lx200::Lx200ServerArgs::loopback(a.lx200_listen, stellarium);
    let serve = move |cfg: TorusConfig, link, stop| async move {
        super::lx200::serve(&cfg, &link, &server, stop).await
    };
    super::gateway::spawn_beside_bridge(
        cfg,
        bridge_endpoints,
        "LX200",
        "--no-lx200",
        stopped,
        serve,
    );
    Ok(())
}

/// The INDI server on loopback, like the Alpaca one.
fn start_indi(
    cfg: &TorusConfig,
    bridge_endpoints: &[String],
    a: &SimCliArgs,
    stopped: tokio::sync::watch::Receiver<bool>,
) {
    let server = super::indi::IndiServerArgs::loopback(a.indi_listen);
    let serve = move |cfg: TorusConfig, link, stop| async move {
        super::indi::serve(&cfg, &link, &server, stop).await
    };
    super::gateway::spawn_beside_bridge(cfg, bridge_endpoints, "INDI", "--no-indi", stopped, serve);
}

/// The web dashboard on loopback, like the Alpaca server.
fn start_web(
    cfg: &TorusConfig,
    bridge_endpoints: &[String],
    a: &SimCliArgs,
    stopped: tokio::sync::watch::Receiver<bool>,
) {
    let server = super::web::WebServerArgs::loopback(a.web_listen);
    let serve = move |_cfg: TorusConfig, link, stop| async move {
        super::web::serve(&link, &server, None, stop).await
    };
    super::gateway::spawn_beside_bridge(
        cfg,
        bridge_endpoints,
        "web dashboard",
        "--no-web",
        stopped,
        serve,
    );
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

/// What the status line shows for one axis.
#[derive(Default, Clone, Copy)]
struct AxisView {
    mode: Option<SetpointMode>,
    state: Option<AxisState>,
    setpoint: f32,
    position: f32,
    /// Over a window (the per-period velocity reads 0 most periods while tracking).
    rate: Option<f64>,
    command: i32,
    drive: Option<DriveState>,
}

/// What `torus sim --json` prints.
#[derive(serde::Serialize)]
struct SimReport {
    /// Simulated time from the steps' sending to the end (each step's window is `--duration`).
    duration_s: f64,
    interrupted: bool,
    /// `stepped` or `real-time`.
    sync: &'static str,
    /// `twin` or `paper` (`--plant`).
    plant: &'static str,
    /// `memory` or the CAN interface.
    bus: String,
    /// How the nodes' thread was scheduled.
    realtime: Granted,
    /// Stalls of this process the simulated world did not see (real time only).
    stalls: Option<Stalls>,
    axes: Vec<AxisFigures>,
    nodes: SystemReport,
}

/// One step's figures (the keys of `torus simulate --json`).
#[derive(serde::Serialize)]
struct AxisFigures {
    axis: Axis,
    #[serde(rename = "loop")]
    lp: LoopKind,
    controller: ControllerKind,
    reference: f64,
    /// NaN (null) if it never settled.
    tss_s: f64,
    overshoot_pct: f64,
    ess: f64,
    u_max_hz: f64,
    rise_s: f64,
    saturated_s: f64,
}

impl std::fmt::Display for AxisFigures {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}: tss {:.3} s, overshoot {:.2} %, ess {:.4}, u_max {:.1} kHz",
            self.axis,
            self.lp,
            self.tss_s,
            self.overshoot_pct,
            self.ess,
            self.u_max_hz / 1000.0
        )
    }
}

/// The whole stack in this process, on the in-memory bus or on `--can IFACE`.
pub async fn run_sim(cfg: &TorusConfig, a: &SimCliArgs) -> anyhow::Result<()> {
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0 && d <= 86_400.0)
    {
        bail!("--duration must be between 0 and 86400 s, got {d}");
    }
    let mut plan = cfg.node_plan(a.fast, None)?;
    // In real time the nodes, the plant and their supervision share the world's clock and
    // SYNC waits for each cycle to be answered: a stall of this process pauses the simulated
    // telescope instead of faulting it (`--fast` steps as fast as the nodes answer anyway).
    let world = (!a.fast).then(|| WorldClock::leaked(WORLD_MAX_STEP));
    if let Some(w) = world {
        plan.timing.clock = NodeClock::World(w);
        plan.timing.timers = Timers::HighResolution;
        plan.sync.mode = SyncMode::paced(&cfg.bus.nodes, plan.timing.period());
    }
    let mut sim = cfg.plant_sim(a.plant)?;
    // The true trajectory is kept only for a scripted step's figures: a simulator left
    // running for a night must not grow with it.
    sim.set_recording(!a.setpoints.is_empty());
    let plant = sim.shared();
    // Every node of the bus on one thread: they stall together or not at all, so a stall is
    // the world's. The mount coordinator, whose astronomy takes far longer than a node's
    // cycle, on its own at its lower priority (as on the mount, where it is its own process).
    let control = ControlThread::start("torus-nodes", &cfg.realtime, ControlKind::AllNodes)
        .context("starting the nodes' thread")?;
    let mount = ControlThread::start("torus-mount", &cfg.realtime, ControlKind::Mount)
        .context("starting the mount node's thread")?;
    if !a.json {
        eprintln!("{}", plant_line(a.plant));
        eprintln!("{}", realtime_line(control.granted()));
    }
    let sim = Sim {
        world,
        control: &control,
        mount: &mount,
    };
    match &a.can {
        None => {
            let sys = RunningSystem::spawn_in(control.handle(), plan, plant);
            drive_sim(cfg, sys, a, &sim).await
        }
        Some(iface) => {
            let name = iface.clone();
            open_bus(iface)?; // fail early with the helpful message
            let attach: Attach<SocketCanBus> =
                std::sync::Arc::new(move || SocketCanBus::open(&name));
            let sys = RunningSystem::spawn_with(control.handle(), plan, plant, attach)?;
            drive_sim(cfg, sys, a, &sim).await
        }
    }
}

/// Which simulated mount runs, said at the start: the default changed to the twin.
fn plant_line(plant: torus_config::Plant) -> &'static str {
    match plant {
        torus_config::Plant::Twin => {
            "simulated mount: the twin (the paper's axes with [simulation.mechanics]: friction, backlash, periodic error, cable, wind, drive; --plant paper for the paper's linear plant)"
        }
        torus_config::Plant::Paper => {
            "simulated mount: the paper's linear plant (--plant twin adds [simulation.mechanics])"
        }
    }
}

/// What `torus sim` runs its nodes on.
struct Sim<'a> {
    /// The simulated world's clock (real time; `None` with `--fast`).
    world: Option<&'static WorldClock>,
    control: &'a ControlThread,
    mount: &'a ControlThread,
}

/// One line on how the control path is scheduled.
pub(crate) fn realtime_line(g: &Granted) -> String {
    let mut parts = vec![g.scheduling.clone()];
    if g.memory_locked {
        parts.push("memory locked".into());
    }
    if let Some(c) = &g.cpus {
        parts.push(format!("CPUs {c:?}"));
    }
    let note = if g.refused.is_empty() {
        String::new()
    } else {
        " (not all of [realtime] was granted: see the warning above)".to_string()
    };
    format!(
        "control path: {} on a thread of its own{note}",
        parts.join(", ")
    )
}

async fn drive_sim<B: CanBus + 'static>(
    cfg: &TorusConfig,
    sys: RunningSystem<B>,
    a: &SimCliArgs,
    sim: &Sim<'_>,
) -> anyhow::Result<()> {
    // The mount coordinator (built here: the plate solver keeps the mount's clock).
    let mut node = cfg.mount_node(a.fast)?;
    if let Some(w) = sim.world {
        node.timing.clock = NodeClock::World(w);
        node.timing.timers = Timers::HighResolution;
    }
    // The bridge rides on the same bus, like any node; it stops with the run.
    let (stop_bridge, bridge_stopped) = tokio::sync::watch::channel(false);
    let bridge = if !a.no_bridge {
        let listen = (!a.zenoh_listen.is_empty()).then_some(a.zenoh_listen.as_slice());
        let session = torus::remote::bridge_session(cfg, listen)
            .await
            .context("starting the Zenoh bridge (--no-bridge runs without it)")?;
        let bus = sys.attach_outside()?;
        let cfg = cfg.clone();
        let mut rx = bridge_stopped.clone();
        let eps = listen.unwrap_or(&cfg.bridge.listen);
        eprintln!(
            "Zenoh bridge listening on {eps:?}: torus client watch --connect {}",
            eps.first().map_or("…", |s| s.as_str())
        );
        // The simulator also stands in for the camera and plate solver (`torus client solve`).
        let mut solver = torus_nodes::sky::PlateSolver {
            plant: sys.plant.clone(),
            frame: cfg.frame()?,
            truth: cfg.simulation.pointing_errors,
            site: cfg.site,
            clock: node.setup.clock,
            period_s: cfg.control.period_s,
            sigma_arcsec: cfg.simulation.plate_solve_noise_arcsec,
            noise: torus_control::noise::Gaussian::new(cfg.simulation.seed),
        };
        let (solves, prefix, mut solve_rx) = (
            session.clone(),
            cfg.bridge.prefix.clone(),
            bridge_stopped.clone(),
        );
        tokio::spawn(async move {
            let stop = async move {
                let _ = solve_rx.wait_for(|s| *s).await;
            };
            let solve = move || solver.solve(std::time::SystemTime::now());
            if let Err(e) = torus_bridge::serve_plate_solves(&solves, &prefix, solve, stop).await {
                tracing::warn!("simulated plate solves: {e}");
            }
        });
        if !a.no_alpaca {
            start_alpaca(&cfg, eps, a, bridge_stopped.clone())?;
        }
        if !a.no_lx200 {
            start_lx200(&cfg, eps, a, bridge_stopped.clone())?;
        }
        if !a.no_indi {
            start_indi(&cfg, eps, a, bridge_stopped.clone());
        }
        if !a.no_web {
            start_web(&cfg, eps, a, bridge_stopped.clone());
        }
        Some(tokio::spawn(async move {
            torus::remote::run_bridge(&cfg, bus, session, async move {
                let _ = rx.wait_for(|s| *s).await;
            })
            .await
        }))
    } else {
        None
    };
    // The mount coordinator too, so a client can GOTO, track and park the simulated telescope.
    // Scripted steps drive the axes directly, which a parked mount forbids: then it starts
    // unparked, in Manual, and the first telescope command takes the axes back. Stop-only
    // scripts (`--setpoint ascension:stop:0 …`) run the telescope as it powers up: parked.
    let mount = {
        node.setup.starts_parked = a.setpoints.iter().all(|s| s.mode == SetpointMode::Stop);
        if !node.setup.starts_parked {
            eprintln!(
                "the mount starts unparked, in manual: --setpoint drives the axes directly until a telescope command (goto, track, stop, park) takes them back"
            );
        }
        // Relayed like the bridge: a thread of its own must not take the nodes' locks.
        let bus = sys.attach_outside()?;
        let mut rx = bridge_stopped.clone();
        sim.mount.handle().spawn(node.run(bus, async move {
            let _ = rx.wait_for(|s| *s).await;
        }))
    };
    let out = drive_sim_inner(cfg, sys, a, sim).await;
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
    a: &SimCliArgs,
    sim: &Sim<'_>,
) -> anyhow::Result<()> {
    let ids = cfg.bus.nodes;
    let ts = cfg.control.period_s;
    let mut tool = sys.tool_outside(ids.tool)?;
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
    // `--duration` is each step's own length from its t = 0, counted on the plant's (= SYNC's)
    // cycle numbers: a reader that lags the stepped nodes, or still holds SYNCs queued before
    // the steps, or a setpoint delivered a varying number of cycles late, can neither shorten
    // nor stretch a step's window, and `--fast` gives the same figures every time.
    let base = lock(&sys.plant).cycle(0).unwrap_or(0);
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
    let cycles = a.duration.map(|d| (d / ts).round() as u32);
    let ports = server_ports(cfg, a);
    let port_numbers: Vec<u16> = ports.iter().map(|(p, _)| *p).collect();
    let mut mount: Option<TelescopeState> = None;
    let mut live = (!a.json).then(torus::live::LiveLine::stderr);
    let mut view = [AxisView::default(); 2];
    let count_deg = 360.0 / cfg.encoder.counts_per_rev;
    let mut rates = [(); 2].map(|_| WindowedRate::new(count_deg, DISPLAY_WINDOW_S));
    let mut seen = 0u32;
    let ctrl_of = |n: u8| ids.axis_of_controller(n).map(usize::from);
    let drv_of = |n: u8| ids.axis_of_driver(n).map(usize::from);
    let interrupted = tokio::select! {
        _ = async {
            let mut done = false;
            while !done {
                let Ok(Some(m)) = tool.port.recv().await else { continue };
                match m {
                    // Counted from SYNC's own cycle number: this reader runs at normal
                    // priority and may miss frames (stepped, the nodes outrun it).
                    Message::Sync { cycle } => {
                        seen = seen.max(cycle.saturating_sub(base));
                        // Each step's start is at or after `base`: the last one ends the run.
                        done = cycles.is_some_and(|c| {
                            let p = lock(&sys.plant);
                            let last = starts.iter().map(|(sp, sent)| step_start(&p, sp, *sent)).max();
                            cycle >= last.unwrap_or(base).saturating_add(c)
                        });
                    }
                    Message::AxisTelemetry { node, position_deg, .. } => if let Some(i) = ctrl_of(node) {
                        view[i].position = position_deg;
                        rates[i].push(f64::from(seen) * ts, f64::from(position_deg));
                        view[i].rate = rates[i].rate();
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
                    Message::TelescopeStatus { state, .. } => mount = Some(state),
                    _ => {}
                }
                if let Some(l) = &mut live && l.due() {
                    let clients = torus::clients::connected(&port_numbers);
                    let stalls = sim.world.map(WorldClock::stalls);
                    l.show(&status_line(f64::from(seen) * ts, mount, &view, clients.as_ref(), &ports, stalls));
                }
            }
        } => false,
        _ = shutdown_signal() => true,
    };
    if let Some(l) = &mut live {
        let clients = torus::clients::connected(&port_numbers);
        l.finish(&status_line(
            f64::from(seen) * ts,
            mount,
            &view,
            clients.as_ref(),
            &ports,
            sim.world.map(WorldClock::stalls),
        ));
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
    let axes = step_figures(cfg, &plant, starts, &end, cycles);
    let out = SimReport {
        duration_s: f64::from(seen) * ts,
        interrupted,
        sync: if a.fast { "stepped" } else { "real-time" },
        plant: a.plant.name(),
        bus: a.can.clone().unwrap_or_else(|| "memory".into()),
        realtime: sim.control.granted().clone(),
        stalls: sim.world.map(WorldClock::stalls),
        axes,
        nodes: report,
    };
    if a.json {
        return print_json(&out);
    }
    for ax in &out.axes {
        println!("{ax}");
    }
    Ok(())
}

/// A step's t = 0: the cycle its first command reached the drive, or, for a setpoint that never
/// moved the drive (zero, or refused), its sending.
fn step_start(p: &torus_nodes::plant::PlantSim, sp: &SetpointArg, sent: u32) -> u32 {
    p.first_actuation(sp.axis.index() as usize).unwrap_or(sent)
}

/// Each scripted step's figures from the plant's history: `cycles` from its t = 0 (all of it
/// to `end` without a duration).
fn step_figures(
    cfg: &TorusConfig,
    plant: &torus_nodes::plant::SharedPlant,
    starts: Vec<(SetpointArg, u32)>,
    end: &[u32],
    cycles: Option<u32>,
) -> Vec<AxisFigures> {
    let mut axes = Vec::new();
    for (sp, sent) in starts {
        let i = sp.axis.index() as usize;
        let p = lock(plant);
        let start = step_start(&p, &sp, sent);
        let last = cycles.map_or(end[i], |c| end[i].min(start.saturating_add(c)));
        let h: Vec<_> = p
            .history(i)
            .iter()
            .filter(|s| s.cycle >= start && s.cycle <= last)
            .copied()
            .collect();
        let lp = if sp.mode == SetpointMode::Position {
            LoopKind::Position
        } else {
            LoopKind::Velocity
        };
        let fig = torus_nodes::plant::run_figures(
            &h,
            lp,
            cfg.control.period_s,
            sp.value,
            cfg.control.u_limit_hz,
        );
        axes.push(AxisFigures {
            axis: sp.axis,
            lp,
            controller: cfg.axis(sp.axis).loop_config(lp).controller,
            reference: sp.value,
            tss_s: fig.info.tss_s,
            overshoot_pct: fig.info.overshoot_pct,
            ess: fig.ess,
            u_max_hz: fig.u_max_hz,
            rise_s: fig.info.rise_s,
            saturated_s: fig.saturated_s,
        });
    }
    axes
}

/// The servers `torus sim` started, by port, for the clients on the status line.
fn server_ports(cfg: &TorusConfig, a: &SimCliArgs) -> Vec<(u16, &'static str)> {
    let mut ports = Vec::new();
    if a.no_bridge {
        return ports;
    }
    let listen = if a.zenoh_listen.is_empty() {
        &cfg.bridge.listen
    } else {
        &a.zenoh_listen
    };
    for ep in listen {
        if let Some(p) = ep.rsplit(':').next().and_then(|p| p.parse().ok()) {
            ports.push((p, "zenoh"));
        }
    }
    if !a.no_alpaca {
        ports.push((a.alpaca_listen.port(), "alpaca"));
    }
    if !a.no_lx200 {
        ports.push((a.lx200_listen.port(), "lx200"));
        if let Ok(s) = a.stellarium_listen.parse::<std::net::SocketAddr>() {
            ports.push((s.port(), "stellarium"));
        }
    }
    if !a.no_indi {
        ports.push((a.indi_listen.port(), "indi"));
    }
    if !a.no_web {
        ports.push((a.web_listen.port(), "web"));
    }
    ports
}

fn status_line(
    t: f64,
    mount: Option<TelescopeState>,
    v: &[AxisView; 2],
    clients: Option<&std::collections::BTreeMap<u16, usize>>,
    ports: &[(u16, &str)],
    stalls: Option<Stalls>,
) -> String {
    let one = |name: &str, a: &AxisView| {
        let mode = a.mode.map_or("-", |m| m.name());
        let state = a.state.map_or("-", |s| s.name());
        let drive = a.drive.map_or("-", |d| d.name());
        format!(
            "{name} {mode:>8} sp {:>8.3} pos {:>9.3}° rate {:>8}°/s cmd {:>7.1} kHz {state}/{drive}",
            a.setpoint,
            a.position,
            a.rate.map_or("—".to_string(), |r| format!("{r:.4}")),
            f64::from(a.command) / 1000.0
        )
    };
    // Only the servers someone is connected to (the gateways' own Zenoh sessions count).
    let who: Vec<String> = match clients {
        Some(c) => ports
            .iter()
            .filter_map(|(p, name)| c.get(p).map(|n| format!("{name} {n}")))
            .collect(),
        None => Vec::new(),
    };
    let clients = if ports.is_empty() {
        String::new()
    } else if who.is_empty() {
        " │ clients none".to_string()
    } else {
        format!(" │ clients {}", who.join(", "))
    };
    // The world paused while the process did not run: say so, and for how long.
    let stalled = match stalls {
        Some(s) if s.count > 0 => format!(
            " │ stalled {}× (longest {:.0} ms)",
            s.count,
            s.longest.as_secs_f64() * 1e3
        ),
        _ => String::new(),
    };
    format!(
        "t {t:>7.2} s │ mount {} │ {} │ {}{clients}{stalled}",
        mount.map_or("-", |m| m.name()),
        one("RA", &v[0]),
        one("DEC", &v[1])
    )
}
