//! `torus node`: one node of the stack in this process.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use torus_config::{Backend as BoxBackend, TorusConfig};
use torus_control::axis::Axis;
use torus_nodes::bus::SocketCanBus;
use torus_nodes::hardware::serve_plant;
use torus_nodes::plan::{Attach, Backend, BusNode, StopSignal};
use torus_nodes::plant::{SharedPlant, lock};
use torus_nodes::realtime::{ControlKind, ControlThread, Policy};
use torus_nodes::runtime::shutdown_signal;
use torus_nodes::sync::SyncMode;
use torus_nodes::timer::Timers;

use super::{open_bus, runtime};

#[derive(Args)]
#[command(
    after_help = "A node runs until SIGINT/SIGTERM, then stops its motor (driver), prints a JSON \
report of what it counted and exits 0.\n\nExamples:\n  \
    torus node plant                                     # simulated telescope on bus.plant_link\n  \
    torus node plant --solves --zenoh-listen tcp/127.0.0.1:7448   # …and its simulated plate solves\n  \
    torus node driver --axis ascension --can can0\n  \
    torus node sync --can can0 --stepped                  # simulation only: SYNC as fast as the drives answer\n  \
    torus node sync --can vcan0 --paced                   # simulation on a slow host: at most once a period"
)]
pub(crate) struct NodeCliArgs {
    #[arg(value_enum)]
    kind: NodeKind,
    /// Axis of encoder, driver and controller nodes.
    #[arg(long, value_enum)]
    axis: Option<Axis>,
    /// Run this box's part ([boxes.NAME] in the config): its axis and hardware backend.
    #[arg(long = "box", value_name = "NAME")]
    box_name: Option<String>,
    /// CAN interface [default: bus.interface].
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// Stepped SYNC (simulation): no wall-clock supervision; the SYNC node waits for the drives.
    #[arg(long)]
    stepped: bool,
    /// SYNC node, simulated hardware only: SYNC on the period's grid, but never before every
    /// drive and encoder answered the last cycle (as `torus sim` paces it). For a stack on a
    /// host that cannot keep the period at all (a VM without acceleration): the nodes keep
    /// their real-time threads and wall-clock supervision, and the world slows down.
    #[arg(long, conflicts_with = "stepped")]
    paced: bool,
    /// SYNC node with --stepped: a drive whose controller (or itself) has been silent this
    /// long is no longer waited for, so that its supervision goes on counting [default: 10].
    /// A run in which no node is meant to die may set it long: a host that stalls a process
    /// for seconds then never breaks the lock-step.
    #[arg(long, value_name = "SECONDS", requires = "stepped", value_parser = clap::value_parser!(u32).range(1..))]
    step_past_after: Option<u32>,
    /// SYNC node: stop after N cycles.
    #[arg(long, value_name = "N")]
    cycles: Option<u32>,
    /// Plant node: the paper's linear plant, or the twin (`[simulation.mechanics]`).
    #[arg(long, value_enum, default_value = "paper")]
    plant: torus_config::Plant,
    /// Plant node: write the true trajectory (CSV) here on exit.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
    /// Plant node: also serve simulated plate solves ({prefix}/sim/solve, `torus client
    /// solve`) on a Zenoh session like the bridge's ([bridge] in the config). With --stepped
    /// (the mount's simulated clock) the config must set mount.epoch, so that both processes
    /// share it.
    #[arg(long)]
    solves: bool,
    /// Plant node with --solves: listen on these Zenoh endpoints instead of bridge.listen.
    #[arg(long, value_name = "ENDPOINT")]
    zenoh_listen: Vec<String>,
}

/// Which program this process is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum NodeKind {
    Encoder,
    Driver,
    Controller,
    Sync,
    /// The simulated telescope, serving the plant link ([simulation] in the config).
    Plant,
    /// The Zenoh bridge ([bridge] in the config).
    Bridge,
    /// The mount coordinator: GOTO, tracking, park ([mount] and [site] in the config).
    Mount,
}

impl NodeKind {
    fn name(self) -> String {
        format!("{self:?}").to_lowercase()
    }
}

/// Simulation only: generous, so a loaded machine (or a VM under TCG) does not fault the
/// encoder; a dead plant answers "connection refused" at once anyway.
const PLANT_LINK_TIMEOUT: Duration = Duration::from_secs(10);

/// `torus node KIND`: until SIGINT/SIGTERM. The nodes of the control path run on a thread of
/// their own with `[realtime]`'s policy, and so does the plant (the devices' stand-in); the
/// bridge at normal priority.
pub(crate) fn run(cfg: &TorusConfig, a: NodeCliArgs) -> anyhow::Result<()> {
    let kind = match a.kind {
        NodeKind::Encoder => ControlKind::Encoder,
        NodeKind::Driver => ControlKind::Driver,
        NodeKind::Controller => ControlKind::Controller,
        NodeKind::Sync => ControlKind::Sync,
        NodeKind::Mount => ControlKind::Mount,
        NodeKind::Bridge => return runtime()?.block_on(run_node(cfg.clone(), a)),
        NodeKind::Plant => {
            // In real time the devices' stand-in answers on a real-time thread, as hardware
            // would whatever the host's load; its plate solves and files stay at normal
            // priority. Stepped, nothing waits on the clock: normal priority.
            let mut realtime = cfg.realtime.clone();
            if a.stepped {
                realtime.policy = Policy::Other;
                realtime.lock_memory = false;
                realtime.cpu_dma_latency_us = None;
            }
            let control = ControlThread::start("torus-plant", &realtime, ControlKind::Plant)
                .context("starting the plant's thread")?;
            return runtime()?.block_on(run_plant(cfg, &a, &control));
        }
    };
    let name = format!("torus-{}", a.kind.name());
    let control = ControlThread::start(&name, &cfg.realtime, kind)
        .with_context(|| format!("starting the {} node's thread", a.kind.name()))?;
    let g = control.granted();
    tracing::info!(
        scheduling = %g.scheduling,
        memory_locked = g.memory_locked,
        cpus = ?g.cpus,
        "{} node: control thread started", a.kind.name()
    );
    let waiter = tokio::runtime::Builder::new_current_thread()
        .build()
        .context("starting the async runtime")?;
    let cfg = cfg.clone();
    waiter
        .block_on(control.run(run_node(cfg, a)))
        .context("the node's thread")?
}

async fn run_node(cfg: TorusConfig, a: NodeCliArgs) -> anyhow::Result<()> {
    let cfg = &cfg;
    let iface = a.can.clone().unwrap_or_else(|| cfg.bus.interface.clone());
    let bx = match &a.box_name {
        Some(n) => Some((n.clone(), cfg.box_config(n)?.clone())),
        None => None,
    };
    if let (Some((n, b)), Some(axis)) = (&bx, a.axis)
        && b.axis != axis
    {
        bail!("--axis {axis} but box `{n}` drives the {} axis", b.axis);
    }
    if let Some((n, b)) = &bx
        && !b.nodes.contains(&a.kind.name())
    {
        bail!(
            "box `{n}` does not run the {} node (boxes.{n}.nodes = {:?})",
            a.kind.name(),
            b.nodes
        );
    }
    let axis = a.axis.or(bx.as_ref().map(|(_, b)| b.axis));
    let axis = || {
        axis.context(
            "this node belongs to an axis: pass --axis ascension|declination or --box NAME",
        )
    };
    let node = match a.kind {
        NodeKind::Mount => {
            let bus = open_bus(&iface)?;
            let mut node = cfg.mount_node(a.stepped)?;
            if !a.stepped {
                node.timing.timers = Timers::HighResolution;
            }
            let r = node.run(bus, shutdown_signal()).await?;
            return print_report("mount", &r);
        }
        NodeKind::Bridge => {
            let bus = open_bus(&iface)?;
            let session = torus::remote::bridge_session(cfg, None).await?;
            let r = torus::remote::run_bridge(cfg, bus, session, shutdown_signal()).await?;
            return print_report("bridge", &r);
        }
        NodeKind::Plant => bail!("the plant node starts from `run`, on its own thread"),
        NodeKind::Encoder => BusNode::Encoder(axis()?),
        NodeKind::Driver => BusNode::Driver(axis()?),
        NodeKind::Controller => BusNode::Controller(axis()?),
        NodeKind::Sync => BusNode::Sync,
    };
    let backend = match bx {
        Some((name, b)) if b.backend == BoxBackend::Linux => Backend::Devices {
            devices: b.devices(),
            key: format!("boxes.{name}"),
        },
        _ => Backend::PlantLink {
            addr: cfg.plant_link()?,
            timeout: PLANT_LINK_TIMEOUT,
        },
    };
    open_bus(&iface)?; // fail early with the helpful message
    let attach: Attach<SocketCanBus> = std::sync::Arc::new(move || SocketCanBus::open(&iface));
    let mut plan = cfg.node_plan(a.stepped, a.cycles)?;
    if a.paced {
        if matches!(backend, Backend::Devices { .. }) {
            bail!("--paced is for simulated hardware: a real mount's SYNC keeps the period");
        }
        // Waiting for a silent node at most half the drives' SYNC-loss backstop.
        let max_wait = Duration::from_millis(plan.timing.sync_loss_ms / 2);
        plan.sync.mode = SyncMode::paced_within(&cfg.bus.nodes, plan.timing.period(), max_wait);
    }
    if let Some(s) = a.step_past_after {
        let silence = Duration::from_secs(u64::from(s));
        plan.sync.mode = plan.sync.mode.clone().stepping_past_after(silence);
    }
    if !a.stepped {
        // A node in real time: SYNC's tick to the microsecond, not tokio's millisecond.
        plan.timing.timers = Timers::HighResolution;
    }
    let report = plan
        .run(node, backend, attach, StopSignal::on_shutdown())
        .await?;
    match report {
        torus_nodes::plan::NodeReport::Controller {
            controller,
            sync: Some(sync),
        } => {
            print_report("sync", &sync)?;
            print_report("controller", &controller)
        }
        torus_nodes::plan::NodeReport::Controller { controller, .. } => {
            print_report("controller", &controller)
        }
        r => print_report(&a.kind.name(), &r),
    }
}

fn print_report(kind: &str, report: &impl serde::Serialize) -> anyhow::Result<()> {
    #[derive(serde::Serialize)]
    struct Line<'a, R> {
        node: &'a str,
        report: &'a R,
    }
    println!("{}", serde_json::to_string(&Line { node: kind, report })?);
    Ok(())
}

/// The simulated telescope, serving encoder reads and drive writes on the plant link.
async fn run_plant(
    cfg: &TorusConfig,
    a: &NodeCliArgs,
    control: &ControlThread,
) -> anyhow::Result<()> {
    let record = a.record.as_deref();
    if a.solves && a.stepped && cfg.mount.epoch.is_none() {
        bail!(
            "--solves --stepped: set mount.epoch in the config, so that the plant's plate solves and the mount node share one simulated clock"
        );
    }
    let addr = cfg.plant_link()?;
    let mut sim = cfg.plant_sim(a.plant)?;
    sim.set_recording(record.is_some());
    let plant = sim.shared();
    // The simulated camera beside the simulated telescope: nothing else knows where the tube
    // truly points.
    let (stop_solves, solves_stopped) = tokio::sync::watch::channel(false);
    let solves = if a.solves {
        let listen = (!a.zenoh_listen.is_empty()).then_some(a.zenoh_listen.as_slice());
        let session = torus::remote::bridge_session(cfg, listen)
            .await
            .context("starting the plate solver's Zenoh session")?;
        let mut solver = torus_nodes::sky::PlateSolver {
            plant: plant.clone(),
            frame: cfg.frame()?,
            truth: cfg.simulation.pointing_errors,
            site: cfg.site,
            clock: cfg.mount_setup(a.stepped)?.clock,
            period_s: cfg.control.period_s,
            sigma_arcsec: cfg.simulation.plate_solve_noise_arcsec,
            noise: torus_control::noise::Gaussian::new(cfg.simulation.seed),
        };
        let prefix = cfg.bridge.prefix.clone();
        let mut rx = solves_stopped.clone();
        eprintln!(
            "plate solves on {prefix}/sim/solve, Zenoh listening on {:?}",
            listen.unwrap_or(&cfg.bridge.listen)
        );
        Some(tokio::spawn(async move {
            let stop = async move {
                let _ = rx.wait_for(|s| *s).await;
            };
            let solve = move || solver.solve(std::time::SystemTime::now());
            torus_bridge::serve_plate_solves(&session, &prefix, solve, stop).await
        }))
    } else {
        None
    };
    tracing::info!(%addr, "plant simulator serving");
    let served = plant.clone();
    let link = control.handle().spawn(async move {
        let socket = tokio::net::UdpSocket::bind(addr)
            .await
            .with_context(|| format!("binding the plant link on {addr}"))?;
        serve_plant(socket, served).await.context("plant link")
    });
    tokio::select! {
        r = link => r.context("the plant's thread")??,
        _ = shutdown_signal() => {}
    }
    let _ = stop_solves.send(true);
    if let Some(s) = solves {
        match s.await {
            Ok(Err(e)) => tracing::warn!("plate solves: {e}"),
            Err(e) => tracing::warn!("plate solves task: {e}"),
            Ok(Ok(())) => {}
        }
    }
    if let Some(path) = record {
        write_truth(path, &plant)?;
    }
    #[derive(serde::Serialize)]
    struct PlantReport {
        cycles: [Option<u32>; 2],
    }
    let p = lock(&plant);
    print_report(
        "plant",
        &PlantReport {
            cycles: [p.cycle(0), p.cycle(1)],
        },
    )
}

/// The plant's true trajectory of both axes, CSV.
fn write_truth(path: &Path, plant: &SharedPlant) -> anyhow::Result<()> {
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
