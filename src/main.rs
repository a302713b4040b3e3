//! `torus`: the one command for the Torus mount control stack. This file is the dispatcher;
//! each command, its arguments beside its handler, is in `cli/<command>.rs`.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use torus_config::TorusConfig;

mod cli;

#[derive(Parser)]
#[command(
    name = "torus",
    version,
    about = "Control stack for the Torus Cassegrain telescope mount (Universidad Sergio Arboleda)",
    long_about = "Control stack for the Torus Cassegrain telescope mount.\n\n\
        The paper's identified axis models, PID and state-feedback controllers, and the tools \
        around them. Start with `torus paper` to see the paper's Tables 6–8 recomputed, then \
        `torus simulate` to explore one loop.\n\n\
        Units: drive command in Hz of PWM frequency (signed), velocity deg/s, position deg.",
    after_help = "Examples:\n  \
        torus paper                              # Tables 6–8 beside the paper's values\n  \
        torus paper --controller sf --plots out  # one SVG per scenario\n  \
        torus simulate --axis declination --loop velocity --controller sf --plot dec.svg\n  \
        torus simulate --axis ascension --loop position --test sidereal --json\n  \
        torus step --num 1,5,5 --den 1,1.65,5,6.5,2\n  \
        torus model --axis ascension --loop velocity --discrete --json"
)]
struct Cli {
    /// Configuration file [default: config/torus.toml if present, else the built-in copy].
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    /// More log output on stderr (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Recompute the paper's Tables 6, 7 and 8 (4 loops × tracking/disturbance × PID/SF).
    Paper(cli::paper::PaperArgs),
    /// Simulate one loop on the simulated axis and report its metrics.
    Simulate(cli::simulate::SimulateArgs),
    /// Step-response metrics of any continuous transfer function (MATLAB step + stepinfo).
    Step(cli::step::StepArgs),
    /// Show an axis model: transfer function, state space (MATLAB tf2ss order), ZOH version.
    Model(cli::model::ModelArgs),
    /// Closed-loop poles of every configured loop: continuous design vs the 10 ms loop.
    Poles(cli::poles::PolesArgs),
    /// Measure controller and simulation throughput.
    Bench(cli::bench::BenchArgs),
    /// The whole stack (both axes' encoder, driver, controller nodes, SYNC, simulated plant)
    /// in this process, on the in-memory bus or on a CAN interface, with a live status line.
    Sim(cli::sim::SimCliArgs),
    /// Run one node of the stack in this process (one process per node on the mount).
    Node(cli::node::NodeCliArgs),
    /// Tools on a CAN interface: decode traffic, send operator commands, print the DBC.
    Can(cli::can::CanArgs),
    /// Remote client of the mount over Zenoh: watch telemetry, send setpoints and commands.
    Client(cli::client::ClientArgs),
    /// A Zenoh router for the observatory server (the zenoh library in router mode).
    Router(cli::router::RouterArgs),
    /// The campus link's certificate authority and certificates (TLS, mutual TLS).
    Certs(cli::certs::CertsArgs),
    /// ASCOM Alpaca telescope server (NINA, SharpCap, alpyca…), a Zenoh client of the bridge.
    Alpaca(cli::alpaca::AlpacaArgs),
    /// LX200 server (SkySafari, Stellarium, Cartes du Ciel, INDI's LX200 drivers) and
    /// Stellarium's telescope protocol, a Zenoh client of the bridge.
    Lx200(cli::lx200::Lx200Args),
    /// INDI server (KStars/Ekos, PHD2): device "Torus Mount", a Zenoh client of the bridge.
    Indi(cli::indi::IndiArgs),
    /// Live web dashboard (plots, sky chart, nodes, faults, refusals), a Zenoh client of the
    /// bridge.
    Web(cli::web::WebArgs),
    /// The paper's direct and inverse kinematics (section VI) of the mount.
    Kinematics(cli::kinematics::KinematicsArgs),
    /// Compute and draw the effective working area: axis ranges, horizon, tube against pier.
    Workspace(cli::workspace::WorkspaceArgs),
    /// Where a catalogue star is now (or at --time) and the axis angles that point at it.
    Pointing(cli::pointing::PointingCliArgs),
    /// The mount's pointing model (TPOINT terms fitted from syncs): show, fit, clear.
    PointingModel(cli::pointing_model::PointingModelArgs),
    /// Identify a continuous transfer function from experiment files (IV estimate + output
    /// error), ranked as the paper's Table 2.
    Identify(cli::identify::IdentifyCliArgs),
    /// Design PID or state-feedback gains by pole placement from tss/%OS (or explicit poles),
    /// then simulate the design with saturation against Table 1.
    Design(cli::design::DesignCliArgs),
    /// Excite one axis through its driver and log what its encoder reports (CSV for
    /// `torus identify`): velocity open loop, position closed loop.
    Experiment(cli::experiment::ExperimentCliArgs),
    /// Record an axis of a running stack (command, position, velocity) for `torus identify`,
    /// and optionally every raw frame (candump -L format).
    Record(cli::record::RecordCliArgs),
    /// A recording's axes (MCAP, from `torus record --mcap`) as SVG figures.
    Plot(cli::plot::PlotArgs),
    /// Play a recording back onto a quiet CAN bus, or into Zenoh under a replay prefix.
    Replay(cli::replay::ReplayArgs),
    /// Fuzz every decoder that takes outside input (frames, payloads, files, protocols).
    Fuzz(cli::fuzz::FuzzArgs),
    /// Commissioning a box: probe its devices, or a guarded manual move.
    Hw(cli::hw::HwArgs),
    /// Real-time timing: `torus rt check` runs the node loop here and judges it against
    /// `[realtime]` (quiet, or beside a CPU hog on every core).
    Rt(cli::rt::RtArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let log = init_tracing(cli.verbose);
    let code = match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    };
    drop(log);
    code
}

/// Logs go to stderr through a thread of their own (a node's thread never waits on them);
/// the guard writes what is queued at exit.
fn init_tracing(verbose: u8) -> torus::logging::LogGuard {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    let (writer, guard) = torus::logging::LogWriter::stderr();
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(writer)
        // Colour only for a person at a terminal: `torus sim 2> log` stays plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    guard
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let cfg = || TorusConfig::load(cli.config.as_deref());
    match cli.command {
        Command::Paper(a) => cli::paper::paper(&cfg()?, &a),
        Command::Simulate(a) => cli::simulate::simulate(&cfg()?, &a),
        Command::Step(a) => cli::step::step(&a),
        Command::Model(a) => cli::model::model(&cfg()?, &a),
        Command::Poles(a) => cli::poles::poles(&cfg()?, &a),
        Command::Bench(a) => cli::bench::bench(&cfg()?, &a),
        Command::Sim(a) => cli::sim::run(&cfg()?, a),
        Command::Node(a) => cli::node::run(&cfg()?, a),
        Command::Can(a) => cli::can::run(&cfg()?, a),
        Command::Client(a) => cli::client::client(&cfg()?, a),
        Command::Router(a) => cli::router::run(a),
        Command::Certs(a) => cli::certs::run(a),
        Command::Alpaca(a) => cli::alpaca::run(&cfg()?, a),
        Command::Lx200(a) => cli::lx200::run(&cfg()?, a),
        Command::Indi(a) => cli::indi::run(&cfg()?, a),
        Command::Web(a) => cli::web::run(&cfg()?, a),
        Command::Kinematics(a) => cli::kinematics::run(&cfg()?, a),
        Command::Workspace(a) => cli::workspace::run(&cfg()?, a),
        Command::Pointing(a) => cli::pointing::run(&cfg()?, a),
        Command::PointingModel(a) => cli::pointing_model::run(&cfg()?, a),
        Command::Identify(a) => cli::identify::identify(&a, || Ok(cfg()?)),
        Command::Design(a) => cli::design::design(&cfg()?, &a),
        Command::Experiment(a) => cli::experiment::experiment(&cfg()?, a),
        Command::Hw(a) => cli::hw::run(&cfg()?, a),
        Command::Rt(a) => cli::rt::run(&cfg()?, a),
        Command::Record(a) => cli::record::run(&cfg()?, a),
        Command::Plot(a) => cli::plot::run(&a),
        Command::Replay(a) => cli::replay::run(&cfg()?, a),
        Command::Fuzz(a) => match cli::fuzz::run_fuzz(&a) {
            Ok(true) => Ok(()),
            Ok(false) => Err(anyhow::anyhow!("a decoder panicked")),
            Err(e) => Err(e),
        },
    }
}
