//! `torus`: the one command for the Torus mount control stack.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Args, Parser, Subcommand, ValueEnum};
use serde_json::json;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::{ControllerKind, LoopController};
use torus_control::design::Discretisation;
use torus_control::lti::TransferFunction;
use torus_control::metrics;
use torus_control::scenario::{self, TestKind};
use torus_protocol::can::{MountCommandKind, SetpointMode, TrackMode};

use torus::config::TorusConfig;
use torus::report::{self, Overrides};
use torus_control::build::complex_pairs;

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
    Paper(PaperArgs),
    /// Simulate one loop on the simulated axis and report its metrics.
    Simulate(SimulateArgs),
    /// Step-response metrics of any continuous transfer function (MATLAB step + stepinfo).
    Step(StepArgs),
    /// Show an axis model: transfer function, state space (MATLAB tf2ss order), ZOH version.
    Model(ModelArgs),
    /// Closed-loop poles of every configured loop: continuous design vs the 10 ms loop.
    Poles(PolesArgs),
    /// Measure controller and simulation throughput.
    Bench(BenchArgs),
    /// The whole stack (both axes' encoder, driver, controller nodes, SYNC, simulated plant)
    /// in this process, on the in-memory bus or on a CAN interface, with a live status line.
    Sim(SimCliArgs),
    /// Run one node of the stack in this process (one process per node on the mount).
    Node(NodeCliArgs),
    /// Tools on a CAN interface: decode traffic, send operator commands, print the DBC.
    Can(CanArgs),
    /// Remote client of the mount over Zenoh: watch telemetry, send setpoints and commands.
    Client(ClientArgs),
    /// A Zenoh router for the observatory server (the zenoh library in router mode).
    Router(RouterArgs),
    /// The paper's direct and inverse kinematics (section VI) of the mount.
    Kinematics(KinematicsArgs),
    /// Compute and draw the effective working area: axis ranges, horizon, tube against pier.
    Workspace(WorkspaceArgs),
    /// Where a catalogue star is now (or at --time) and the axis angles that point at it.
    Pointing(PointingCliArgs),
    /// Identify a continuous transfer function from experiment files (IV estimate + output
    /// error), ranked as the paper's Table 2.
    Identify(IdentifyCliArgs),
    /// Design PID or state-feedback gains by pole placement from tss/%OS (or explicit poles),
    /// then simulate the design with saturation against Table 1.
    Design(DesignCliArgs),
    /// Excite one axis through its driver and log what its encoder reports (CSV for
    /// `torus identify`): velocity open loop, position closed loop.
    Experiment(ExperimentCliArgs),
    /// Record an axis of a running stack (command, position, velocity) for `torus identify`,
    /// and optionally every raw frame (candump -L format).
    Record(RecordCliArgs),
    /// Commissioning a box: probe its devices, or a guarded manual move.
    Hw(HwArgs),
}

#[derive(Args)]
struct HwArgs {
    #[command(subcommand)]
    command: HwCommand,
}

#[derive(Subcommand)]
enum HwCommand {
    /// Probe the box's PWM chip, GPIO lines and counter without moving anything.
    Check {
        #[arg(long = "box", value_name = "NAME")]
        box_name: String,
        #[arg(long)]
        json: bool,
    },
    /// Move the box's axis at a fixed frequency for a few seconds (commissioning). Refuses
    /// without --yes; honours the jog limit and the position limits; Ctrl-C stops it.
    Jog {
        /// The box to move [or give --axis: the box that drives it].
        #[arg(long = "box", value_name = "NAME", required_unless_present = "axis")]
        box_name: Option<String>,
        #[arg(long, value_enum, conflicts_with = "box_name")]
        axis: Option<Axis>,
        #[arg(long, allow_negative_numbers = true)]
        hz: f64,
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// The telescope is clear to move.
        #[arg(long)]
        yes: bool,
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus record --axis declination --can can0 --out dec.csv                 # until Ctrl-C\n  \
    torus record --axis ascension --can can0 --trigger setpoint --cycles 300 --out step.csv\n\n\
    With --trigger setpoint the recorder says `armed` on stderr once it holds --pretrigger \
    cycles; the next setpoint to the axis (from `torus client setpoint`, the mount node, a script) starts \
    the --cycles count. The file's `# trigger:` line names the row the setpoint went by.")]
struct RecordCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    #[arg(long, value_name = "FILE.csv")]
    out: PathBuf,
    /// Also write every frame here, candump -L format.
    #[arg(long, value_name = "FILE.log")]
    raw: Option<PathBuf>,
    /// Stop after N SYNC cycles (after the trigger, with --trigger) [default: until Ctrl-C].
    #[arg(long, value_name = "N")]
    cycles: Option<u32>,
    /// `setpoint`: wait for the next setpoint to this axis' controller and record from there
    /// (with the --pretrigger cycles before it), like a data logger's trigger.
    #[arg(long, value_enum)]
    trigger: Option<RecordTriggerArg>,
    /// Cycles kept from before the trigger: the steady state the response starts from.
    #[arg(long, value_name = "N", default_value_t = 100, requires = "trigger")]
    pretrigger: usize,
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum RecordTriggerArg {
    Setpoint,
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus experiment --axis ascension --loop velocity --sim --levels 50k,100k,250k,350k --out asc.csv\n  \
    torus experiment --axis declination --loop velocity --sim --input prbs --levels 200k --hold 20 --out prbs.csv\n  \
    torus experiment --axis ascension --loop position --sim --levels 10,30,-20 --hold 30 --out pos.csv\n\n\
    On the mount (--can can0) stop that axis' controller node first for velocity experiments: \
    this tool then commands the drive itself. Ctrl-C stops the axis and keeps what was recorded.")]
struct ExperimentCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum, default_value = "velocity")]
    lp: LoopKind,
    /// The simulated plant in this process (the default).
    #[arg(long)]
    sim: bool,
    /// Run the stack's nodes on this SocketCAN interface.
    #[arg(long, value_name = "IFACE", conflicts_with = "sim")]
    can: Option<String>,
    #[arg(long, value_enum, default_value = "steps")]
    input: InputArg,
    /// Step levels: Hz (velocity; `k` suffix = ×1000) or deg (position); PRBS uses the first.
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        default_value = "50k,100k,150k,200k,250k,300k,350k"
    )]
    levels: Vec<String>,
    /// Seconds each level is held (PRBS: per level given).
    #[arg(long, default_value_t = 2.0)]
    hold: f64,
    /// Seconds at rest between levels.
    #[arg(long, default_value_t = 1.0)]
    rest: f64,
    #[arg(long, value_name = "FILE.csv")]
    out: PathBuf,
    #[arg(long)]
    json: bool,
}

#[derive(Clone, Copy, ValueEnum)]
enum InputArg {
    Steps,
    Prbs,
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus identify run-250k.csv run-325k.csv --min-input 50000\n  \
    torus identify steps.csv --validate prbs.csv --json > model.json\n\n\
    Files are CSV with a header (t_s,u_hz,position_deg,velocity_deg_s) and `#` comments, as \
    `torus experiment` writes them. A `# velocity: count-difference` comment (written by the \
    stack) makes the fit model the velocity as the encoder node measures it: a position \
    difference over one period.")]
struct IdentifyCliArgs {
    #[arg(required = true, value_name = "FILE.csv")]
    files: Vec<PathBuf>,
    #[arg(long, default_value = "u_hz")]
    input: String,
    #[arg(long, default_value = "velocity_deg_s")]
    output: String,
    #[arg(long, default_value_t = 2)]
    poles: usize,
    #[arg(long, default_value_t = 0)]
    zeros: usize,
    /// Check the kept model on this file (fit, MSE, FPE).
    #[arg(long, value_name = "FILE.csv")]
    validate: Option<PathBuf>,
    /// Skip data sets whose peak input is below this (Hz); the paper used 50 kHz.
    #[arg(long, default_value_t = 0.0)]
    min_input: f64,
    /// Treat the output as a one-period average (a count-difference velocity) regardless of
    /// the file header, or `--average false` to force instantaneous samples.
    #[arg(long)]
    average: Option<bool>,
    /// The system's state at the first sample: `rest` (an experiment from standstill) or
    /// `estimate` (a recording that starts mid-motion) [default: as the file's
    /// `# initial_state:` line says; `torus record` writes `operating`, i.e. estimate].
    #[arg(long, value_enum)]
    initial: Option<torus_control::identify::InitialState>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
#[command(
    after_help = "Pole rule: dominant pair with σ = 4/tss and ζ from %OS, further real poles at 10σ \
(velocity: 3 poles; position SF: 4; position PID is the paper's PI, which places the dominant pair).\n\n\
Examples:\n  \
    torus design --axis declination --loop velocity --controller pid --tss 0.5 --overshoot 10\n  \
    torus design --axis ascension --loop velocity --controller sf --tss 0.2 --overshoot 5 --zeta 0.7\n  \
    torus design --axis declination --loop velocity --controller pid --zeta 0.59 --wn 13.532   # the paper's own parameters\n  \
    torus design --axis ascension --loop velocity --controller pid --poles=-200,-20+20.4j,-20-20.4j"
)]
struct DesignCliArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum)]
    lp: LoopKind,
    #[arg(long, value_enum, default_value = "pid")]
    controller: ControllerKind,
    /// 2 % settling time, s [default: Table 1].
    #[arg(long, value_name = "S")]
    tss: Option<f64>,
    /// Overshoot, % [default: Table 1].
    #[arg(long, value_name = "PCT")]
    overshoot: Option<f64>,
    /// Damping to use instead of the one implied by --overshoot.
    #[arg(long)]
    zeta: Option<f64>,
    /// Natural frequency of the dominant pair (rad/s) instead of σ = 4/tss.
    #[arg(long)]
    wn: Option<f64>,
    /// Explicit closed-loop poles (rad/s), e.g. -200,-20+20.4j,-20-20.4j.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    poles: Vec<String>,
    /// Model: JSON from `torus identify --json`, or gain/a1/a0 TOML [default: config].
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus sim                                             # both axes 10 °/s, 5 s, real time\n  \
    torus sim --setpoint ascension:position:90 --duration 120 --fast --json\n  \
    torus sim --can vcan0                                 # same nodes, each on its own SocketCAN socket")]
struct SimCliArgs {
    /// Simulated time in s.
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    duration: f64,
    /// Faster than real time: SYNC steps as soon as both drives have reported the cycle.
    #[arg(long)]
    fast: bool,
    /// Run the nodes over this SocketCAN interface instead of the in-memory bus.
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// AXIS:MODE:VALUE, repeatable (mode velocity|position|stop) [default: both axes velocity 10].
    #[arg(long = "setpoint", value_name = "AXIS:MODE:VALUE")]
    setpoints: Vec<torus::stack::SetpointArg>,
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
}

#[derive(Args)]
#[command(
    after_help = "A node runs until SIGINT/SIGTERM, then stops its motor (driver), prints a JSON \
report of what it counted and exits 0.\n\nExamples:\n  \
    torus node plant                                     # simulated telescope on bus.plant_link\n  \
    torus node driver --axis ascension --can can0\n  \
    torus node sync --can can0 --stepped                  # simulation only: SYNC as fast as the drives answer"
)]
struct NodeCliArgs {
    #[arg(value_enum)]
    kind: torus::stack::NodeKind,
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
    /// SYNC node: stop after N cycles.
    #[arg(long, value_name = "N")]
    cycles: Option<u32>,
    /// Plant node: write the true trajectory (CSV) here on exit.
    #[arg(long, value_name = "FILE")]
    record: Option<PathBuf>,
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus sim --duration 600 &                                  # the stack, with the bridge on loopback\n  \
    torus client watch --connect tcp/127.0.0.1:7447\n  \
    torus client setpoint --axis ascension --mode position --value 45 --connect tcp/127.0.0.1:7447\n  \
    torus client command enable --connect tcp/observatory:7447 --user operator --password …\n  \
    torus client status --connect tcp/127.0.0.1:7447 --json\n  \
    torus client unpark --connect tcp/127.0.0.1:7447\n  \
    torus client goto --ra 5.9195 --dec 7.4071 --connect tcp/127.0.0.1:7447   # Betelgeuse\n  \
    torus client track lunar --connect tcp/127.0.0.1:7447\n  \
    torus client park --connect tcp/127.0.0.1:7447")]
struct ClientArgs {
    #[command(subcommand)]
    command: ClientCommand,
    /// Zenoh endpoint of the bridge or router (repeatable, or comma-separated).
    #[arg(long, global = true, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Key prefix [default: bridge.prefix].
    #[arg(long, global = true)]
    prefix: Option<String>,
    /// User name for the router's user/password authentication.
    #[arg(long, global = true)]
    user: Option<String>,
    /// Password (prefer the TORUS_PASSWORD environment variable: command lines are visible).
    #[arg(long, global = true, env = "TORUS_PASSWORD", hide_env_values = true)]
    password: Option<String>,
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
enum ClientCommand {
    /// Live axis state (position, velocity, drive command, state) and which nodes are alive.
    Watch {
        /// Stop after N state messages.
        #[arg(long)]
        count: Option<u64>,
    },
    /// One setpoint for one axis; prints whether the bridge accepted it, or why not.
    Setpoint {
        #[arg(long, value_enum)]
        axis: Axis,
        #[arg(long, value_enum)]
        mode: SetpointMode,
        /// deg/s (velocity) or deg (position).
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        value: f64,
    },
    /// stop | clear | enable | disable | estop, for both axes unless --axis.
    Command {
        name: String,
        #[arg(long, value_enum)]
        axis: Option<Axis>,
    },
    /// The bridge's configuration, models, gains and status (its queryables).
    Status,
    /// Slew to an ICRS place (J2000 RA hours, Dec degrees), then track it.
    Goto {
        #[arg(long)]
        ra: f64,
        #[arg(long, allow_negative_numbers = true)]
        dec: f64,
    },
    /// Tracking rate: sidereal, lunar, solar, off, or custom with --ra-rate/--dec-rate (″/s).
    Track {
        #[arg(value_enum)]
        mode: TrackMode,
        /// Custom RA rate, arcsec/s (15.041067 = sidereal).
        #[arg(long, allow_negative_numbers = true, default_value_t = 15.041067)]
        ra_rate: f64,
        /// Custom Dec rate, arcsec/s.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        dec_rate: f64,
    },
    /// Slew to the park position (RA 0°, Dec −90°) and stay there.
    Park,
    /// Leave park (required before a GOTO).
    Unpark,
    /// Abort a slew or stop tracking; the axes hold where they are.
    Stop,
}

#[derive(Args)]
#[command(
    after_help = "The observatory server runs this; the bridge on the mount connects to it \
(bridge.mode = \"client\") and campus clients connect to it. Authentication and access control \
come from the JSON5 file (config/zenoh/router.json5)."
)]
struct RouterArgs {
    /// Endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT", default_value = "tcp/0.0.0.0:7447")]
    listen: Vec<String>,
    /// Zenoh JSON5 configuration (users, ACL).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
}

#[derive(Args)]
struct CanArgs {
    #[command(subcommand)]
    command: CanCommand,
}

#[derive(Subcommand)]
enum CanCommand {
    /// Decode live frames with the catalogue (like candump with the DBC).
    Dump {
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
        /// Stop after N frames.
        #[arg(long, value_name = "N")]
        count: Option<u64>,
        #[arg(long)]
        json: bool,
    },
    /// Print the DBC of the configured node ids (`torus can dbc > protocol/torus.dbc`).
    Dbc,
    /// Send a mount command: stop, clear, enable or disable.
    Command {
        #[arg(value_enum)]
        command: MountCommandKind,
        #[arg(long, value_enum, default_value = "both")]
        axes: AxesArg,
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
    },
    /// Send a setpoint to an axis controller.
    Setpoint {
        #[arg(long, value_enum)]
        axis: Axis,
        #[arg(long, value_enum)]
        mode: SetpointMode,
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        value: f64,
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
    },
    /// Broadcast an emergency stop (latched by every driver and controller until cleared).
    Estop {
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum AxesArg {
    Ascension,
    Declination,
    Both,
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerChoice {
    Pid,
    Sf,
    /// Constrained MPC (the paper's proposed remedy for saturation).
    Mpc,
    /// The paper's two laws only.
    Paper,
    All,
}

/// Settings shared by every command that runs a loop.
#[derive(Args, Clone, Copy)]
struct LoopTiming {
    /// Control period in s [default: control.period_s]. 0.001 emulates the paper's
    /// continuous-time simulation with the same gains.
    #[arg(long, value_name = "S")]
    period: Option<f64>,
    /// How continuous gains become discrete [default: control.discretisation].
    #[arg(long, value_enum)]
    discretisation: Option<Discretisation>,
}

#[derive(Args)]
struct PaperArgs {
    #[arg(long, value_enum, default_value = "all")]
    controller: ControllerChoice,
    /// Print JSON: {"scenarios":[…]}.
    #[arg(long)]
    json: bool,
    /// Write one SVG per scenario into DIR (created if missing).
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Run every scenario through the distributed stack instead: encoder, driver and
    /// axis-controller nodes on the in-memory CAN bus with stepped SYNC, the encoder
    /// quantising to whole counts and timing its count edges (`[simulation] edge_timing`),
    /// figures from the plant's true trajectory.
    #[arg(long, conflicts_with_all = ["plots", "period", "discretisation"])]
    bus: bool,
    #[command(flatten)]
    timing: LoopTiming,
}

#[derive(Args)]
struct SimulateArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum)]
    lp: LoopKind,
    #[arg(long, value_enum, default_value = "pid")]
    controller: ControllerKind,
    #[arg(long, value_enum, default_value = "tracking")]
    test: TestKind,
    /// Step size (deg/s or deg), or ramp rate for sidereal [default: Table 1 / sidereal rate].
    #[arg(long, value_name = "X", allow_negative_numbers = true)]
    reference: Option<f64>,
    /// Length of the run in s [default: from [scenario]].
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Simulate an ideal drive with no 350 kHz limit (and no controller clamp).
    #[arg(long)]
    no_saturation: bool,
    /// Quantise the encoder to whole counts (always on for sidereal).
    #[arg(long)]
    quantise: bool,
    #[arg(long)]
    json: bool,
    /// Write the time series (t_s,reference,output,u_hz).
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// Write an SVG figure.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[command(flatten)]
    timing: LoopTiming,
}

#[derive(Args)]
struct StepArgs {
    /// Numerator coefficients, highest power first, comma separated (e.g. 0.09809).
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        allow_negative_numbers = true
    )]
    num: Vec<f64>,
    /// Denominator coefficients, highest power first (e.g. 1,52,1566.5).
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        allow_negative_numbers = true
    )]
    den: Vec<f64>,
    /// Simulated time in s [default: long enough for the slowest pole to die out].
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Sample spacing of the computed response in s [default: duration/200000, i.e. the
    /// continuous-time values]. MATLAB picks its own grid; pass it to reproduce its figures.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    dt: Option<f64>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct ModelArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum)]
    lp: LoopKind,
    /// Also show the zero-order-hold discretisation at the control period.
    #[arg(long)]
    discrete: bool,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
struct PolesArgs {
    #[arg(long)]
    json: bool,
    /// Control period in s [default: control.period_s].
    #[arg(long, value_name = "S")]
    period: Option<f64>,
}

#[derive(Args)]
struct BenchArgs {
    #[arg(long)]
    json: bool,
    /// Controller updates per measurement.
    #[arg(long, default_value_t = 5_000_000)]
    iterations: u64,
    /// Stack cycles for the bus benchmark (both axes, stepped SYNC).
    #[arg(long, default_value_t = 5_000)]
    cycles: u32,
    /// Also run the bus benchmark on this SocketCAN interface.
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// Only the Zenoh bridge: CAN frame → subscriber latency with 1 and 50 subscribers, and
    /// CPU use at 100 Hz for two axes (loopback TCP, ports 47950–47951).
    #[arg(long)]
    bridge: bool,
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus kinematics forward --theta1 -90 --theta2 180 --json   # park: tube on the polar axis\n  \
    torus kinematics inverse --x -0.65 --y 0.4857 --z 0.8210 --json\n\n\
    θ1 turns about the polar axis, θ2 about the declination axis from the polar axis; \
    X east, Y north, Z up, metres, origin where the axes meet. Links from [mount.geometry].")]
struct KinematicsArgs {
    #[command(subcommand)]
    command: KinematicsCommand,
    /// Machine-readable output.
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
enum KinematicsCommand {
    /// Joint angles → tube front end (X, Y, Z).
    Forward {
        #[arg(long, allow_hyphen_values = true)]
        theta1: f64,
        #[arg(long, allow_hyphen_values = true)]
        theta2: f64,
    },
    /// Tube front end → joint angles (both solutions; --branch picks the one shown first).
    Inverse {
        #[arg(long, allow_hyphen_values = true)]
        x: f64,
        #[arg(long, allow_hyphen_values = true)]
        y: f64,
        #[arg(long, allow_hyphen_values = true)]
        z: f64,
        /// positive: the paper's root, θ2 in [0°, 180°]; negative: θ2 in [−180°, 0°].
        #[arg(long, value_enum, default_value = "positive")]
        branch: torus_control::kinematics::Branch,
    },
}

#[derive(Args)]
#[command(after_help = "Example:\n  torus workspace --plot workspace.svg\n\n\
    Samples every pair of axis angles, classifies each pose (reachable on pier side east or \
    west, below the horizon limit, tube against the pier or a configured zone, outside the \
    axis range) and reports how much of the sky above the horizon the mount reaches. The \
    same checks refuse targets and setpoints in the running stack.")]
struct WorkspaceArgs {
    /// Grid step of the axis angles, deg.
    #[arg(long, default_value_t = 2.0)]
    step: f64,
    /// Write the figure (SVG): the sky by pier side, and the tube's front end as in the paper.
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus pointing --ra 6.7525 --dec -16.7161                     # Sirius, now\n  \
    torus pointing --ra 5.9195 --dec 7.4071 --time 2026-12-12T05:00:00Z --json\n\n\
    ICRS (J2000) place → apparent place (IAU 2006/2000A via SOFA) → observed hour angle, \
    declination, altitude, azimuth (refraction when [site].pressure_hpa > 0) → pier side and \
    axis angles, checked against the working area.")]
struct PointingCliArgs {
    /// ICRS right ascension, hours.
    #[arg(long)]
    ra: f64,
    /// ICRS declination, degrees.
    #[arg(long, allow_hyphen_values = true)]
    dec: f64,
    /// UTC instant, RFC 3339 [default: now].
    #[arg(long)]
    time: Option<String>,
    /// Proper motion μα·cosδ, mas/yr.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pm_ra: f64,
    /// Proper motion μδ, mas/yr.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pm_dec: f64,
    /// Parallax, mas.
    #[arg(long, default_value_t = 0.0)]
    parallax: f64,
    #[arg(long)]
    json: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_tracing(cli.verbose);
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_tracing(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        // Colour only for a person at a terminal: `torus sim 2> log` stays plain text.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let cfg = || TorusConfig::load(cli.config.as_deref());
    match cli.command {
        Command::Paper(a) => paper(&cfg()?, &a),
        Command::Simulate(a) => simulate(&cfg()?, &a),
        Command::Step(a) => step(&a),
        Command::Model(a) => model(&cfg()?, &a),
        Command::Poles(a) => poles(&cfg()?, &a),
        Command::Bench(a) => bench(&cfg()?, &a),
        Command::Sim(a) => stack_command(&cfg()?, StackCommand::Sim(a)),
        Command::Node(a) => stack_command(&cfg()?, StackCommand::Node(a)),
        Command::Can(a) => stack_command(&cfg()?, StackCommand::Can(a)),
        Command::Client(a) => client(&cfg()?, a),
        Command::Kinematics(a) => match a.command {
            KinematicsCommand::Forward { theta1, theta2 } => {
                torus::telescope::forward(&cfg()?, theta1, theta2, a.json)
            }
            KinematicsCommand::Inverse { x, y, z, branch } => {
                torus::telescope::inverse(&cfg()?, [x, y, z], branch, a.json)
            }
        },
        Command::Workspace(a) => {
            torus::telescope::workspace(&cfg()?, a.step, a.plot.as_deref(), a.json)
        }
        Command::Pointing(a) => torus::telescope::pointing(
            &cfg()?,
            torus::telescope::PointingArgs {
                star: torus_control::astro::Star {
                    pm_ra_cosdec_mas_yr: a.pm_ra,
                    pm_dec_mas_yr: a.pm_dec,
                    parallax_mas: a.parallax,
                    ..torus_control::astro::Star::at(a.ra, a.dec)
                },
                time: a.time.as_deref(),
                json: a.json,
            },
        ),
        Command::Router(a) => {
            let rt = network_runtime()?;
            rt.block_on(torus::remote::run_router(
                &a.listen,
                a.zenoh_config.as_deref(),
            ))
        }
        Command::Identify(a) => identify(&a),
        Command::Design(a) => design(&cfg()?, &a),
        Command::Experiment(a) => experiment(&cfg()?, a),
        Command::Hw(a) => {
            let cfg = cfg()?;
            match a.command {
                HwCommand::Check { box_name, json } => {
                    let out = torus::hw::check(&cfg, &box_name)?;
                    let ok = out["ok"] == true;
                    if json {
                        print_json(&out)?;
                    } else {
                        println!(
                            "box {box_name} ({} axis, backend {}):",
                            out["axis"].as_str().unwrap_or_default(),
                            out["backend"].as_str().unwrap_or_default()
                        );
                        for d in out["devices"].as_array().into_iter().flatten() {
                            let (mark, text) = if d["ok"] == true {
                                ("ok  ", d["found"].as_str())
                            } else {
                                ("FAIL", d["error"].as_str())
                            };
                            println!(
                                "  {mark} {:<8} {:<28} {}",
                                d["device"].as_str().unwrap_or_default(),
                                d["key"].as_str().unwrap_or_default(),
                                text.unwrap_or_default()
                            );
                        }
                    }
                    if !ok {
                        bail!("box {box_name}: some devices are missing or unusable (see above)");
                    }
                    Ok(())
                }
                HwCommand::Jog {
                    box_name,
                    axis,
                    hz,
                    seconds,
                    yes,
                    json,
                } => {
                    let box_name = match (box_name, axis) {
                        (Some(b), _) => b,
                        (None, Some(a)) => {
                            let axis: Axis = a;
                            cfg.boxes
                                .iter()
                                .find(|(_, b)| b.axis == axis)
                                .map(|(n, _)| n.clone())
                                .with_context(|| {
                                    format!("no box in [boxes] drives the {axis} axis")
                                })?
                        }
                        (None, None) => bail!("give --box NAME or --axis"),
                    };
                    let rt = runtime()?;
                    let out = rt.block_on(torus::hw::jog(&cfg, &box_name, hz, seconds, yes))?;
                    if json {
                        return print_json(&out);
                    }
                    println!(
                        "moved {:.4}° ({})",
                        out["moved_deg"].as_f64().unwrap_or(f64::NAN),
                        out["stopped"].as_str().unwrap_or_default()
                    );
                    Ok(())
                }
            }
        }
        Command::Record(a) => {
            let cfg = cfg()?;
            let args = torus::stack::RecordArgs {
                axis: a.axis,
                iface: a.can.clone().unwrap_or_else(|| cfg.bus.interface.clone()),
                out: a.out.clone(),
                raw: a.raw.clone(),
                cycles: a.cycles,
                trigger: match a.trigger {
                    None => torus::record::Trigger::Immediate,
                    Some(RecordTriggerArg::Setpoint) => torus::record::Trigger::Setpoint {
                        pretrigger: a.pretrigger,
                    },
                },
            };
            let rt = runtime()?;
            let out = rt.block_on(torus::stack::record(&cfg, args))?;
            if a.json {
                return print_json(&out);
            }
            print_written(&out);
            Ok(())
        }
    }
}

fn parse_level(s: &str) -> anyhow::Result<f64> {
    let t = s.trim();
    let (body, scale) = match t.strip_suffix('k') {
        Some(b) => (b, 1000.0),
        None => (t, 1.0),
    };
    let v: f64 = body
        .parse()
        .map_err(|_| anyhow::anyhow!("level {s:?} is not a number (e.g. 250k or 250000)"))?;
    if !v.is_finite() {
        bail!("level {s:?} is not finite");
    }
    Ok(v * scale)
}

fn experiment(cfg: &TorusConfig, a: ExperimentCliArgs) -> anyhow::Result<()> {
    let levels = a
        .levels
        .iter()
        .map(|l| parse_level(l))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let args = torus::stack::ExperimentArgs {
        axis: a.axis,
        lp: a.lp,
        levels,
        prbs: matches!(a.input, InputArg::Prbs),
        hold_s: a.hold,
        rest_s: a.rest,
        out: a.out.clone(),
        iface: a.can.clone(),
    };
    let rt = runtime()?;
    let out = rt.block_on(torus::stack::run_experiment(cfg, args))?;
    if a.json {
        return print_json(&out);
    }
    print_written(&out);
    Ok(())
}

fn identify(a: &IdentifyCliArgs) -> anyhow::Result<()> {
    let args = torus::sysid::IdentifyArgs {
        files: a.files.clone(),
        input: a.input.clone(),
        output: a.output.clone(),
        poles: a.poles,
        zeros: a.zeros,
        validate: a.validate.clone(),
        min_input_hz: a.min_input,
        average: a.average,
        initial: a.initial.map(|i| match i {
            torus_control::identify::InitialState::Rest => {
                torus_control::identify::InitialState::Rest
            }
            torus_control::identify::InitialState::Estimate => {
                torus_control::identify::InitialState::Estimate
            }
        }),
    };
    let out = torus::sysid::identify_files(&args)?;
    if a.json {
        return print_json(&out);
    }
    println!(
        "kept {}: G(s) = {} / {}",
        out["kept"].as_str().unwrap_or_default(),
        out["num"],
        out["den"]
    );
    println!(
        "fit {:.2} %, FPE {:.4}, MSE {:.4}, {} samples, {}",
        out["fit_pct"].as_f64().unwrap_or(f64::NAN),
        out["fpe"].as_f64().unwrap_or(f64::NAN),
        out["mse"].as_f64().unwrap_or(f64::NAN),
        out["n_samples"],
        if out["initial_state"] == "estimate" {
            "initial state estimated (the file starts mid-motion)"
        } else {
            "from rest"
        }
    );
    println!("\nranking (fit, FPE, MSE):");
    for r in out["ranking"].as_array().into_iter().flatten() {
        println!(
            "  {:<40} {:>7.2} % {:>10.4} {:>10.4}",
            r["file"].as_str().unwrap_or_default(),
            r["fit_pct"].as_f64().unwrap_or(f64::NAN),
            r["fpe"].as_f64().unwrap_or(f64::NAN),
            r["mse"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(v) = out.get("validation") {
        println!(
            "validation on {}: fit {:.2} %",
            v["file"].as_str().unwrap_or_default(),
            v["fit_pct"].as_f64().unwrap_or(f64::NAN)
        );
    }
    if let Some(b) = out["config_block"].as_str() {
        println!("\nfor config/torus.toml ([axis.<axis>.model]):\n{b}");
    }
    Ok(())
}

fn parse_pole(s: &str) -> anyhow::Result<torus_control::Complex<f64>> {
    let t = s.trim().replace(' ', "");
    let bad = || anyhow::anyhow!("{s:?} is not a pole (write -20 or -20+20.4j)");
    if let Some(body) = t.strip_suffix('j') {
        // Split at the last sign that is not the leading one.
        let cut = body
            .char_indices()
            .skip(1)
            .filter(|(_, c)| *c == '+' || *c == '-')
            .map(|(i, _)| i)
            .last()
            .ok_or_else(bad)?;
        let re: f64 = body[..cut].parse().map_err(|_| bad())?;
        let im: f64 = body[cut..].parse().map_err(|_| bad())?;
        Ok(torus_control::Complex::new(re, im))
    } else {
        Ok(torus_control::Complex::new(
            t.parse().map_err(|_| bad())?,
            0.0,
        ))
    }
}

fn design(cfg: &TorusConfig, a: &DesignCliArgs) -> anyhow::Result<()> {
    let axis: Axis = a.axis;
    let lp: LoopKind = a.lp;
    let req = torus_control::paper::requirement(axis, lp);
    let poles = a
        .poles
        .iter()
        .map(|p| parse_pole(p))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let args = torus::sysid::DesignArgs {
        axis,
        lp,
        kind: a.controller,
        tss_s: a.tss.unwrap_or(req.tss_s),
        overshoot_pct: a.overshoot.unwrap_or(req.overshoot_pct),
        zeta: a.zeta,
        wn: a.wn,
        poles,
        model: a.model.clone(),
    };
    let out = torus::sysid::design(cfg, &args)?;
    if a.json {
        return print_json(&out);
    }
    let gains: Vec<String> = ["kp", "ki", "kd", "k1", "k2"]
        .iter()
        .filter_map(|k| out.get(*k).map(|v| format!("{k} = {v}")))
        .collect();
    println!("{axis} {lp} {}: {}", a.controller, gains.join(", "));
    println!("poles: {}", out["poles"]);
    let s = &out["simulation"];
    println!(
        "simulated at Ts = {} s ({}): tss {:.3} s, %OS {:.2}, ess {:.4}, u_max {:.1} kHz; Table 1 met: {}",
        s["period_s"],
        s["discretisation"],
        s["tss_s"].as_f64().unwrap_or(f64::NAN),
        s["overshoot_pct"].as_f64().unwrap_or(f64::NAN),
        s["ess"].as_f64().unwrap_or(f64::NAN),
        s["u_max_hz"].as_f64().unwrap_or(f64::NAN) / 1000.0,
        s["meets"]
    );
    Ok(())
}

enum StackCommand {
    Sim(SimCliArgs),
    Node(NodeCliArgs),
    Can(CanArgs),
}

/// The stack commands, on the one-worker runtime of [`runtime`].
fn stack_command(cfg: &TorusConfig, c: StackCommand) -> anyhow::Result<()> {
    use torus::stack::{self, NodeKind};
    use torus_protocol::Message;
    use torus_protocol::can::AxisMask;
    let rt = runtime()?;
    let iface = |o: Option<String>| o.unwrap_or_else(|| cfg.bus.interface.clone());
    rt.block_on(async {
        match c {
            StackCommand::Sim(a) => {
                let setpoints = if a.setpoints.is_empty() {
                    ["ascension:velocity:10", "declination:velocity:10"]
                        .iter()
                        .filter_map(|s| s.parse().ok())
                        .collect()
                } else {
                    a.setpoints
                };
                stack::run_sim(
                    cfg,
                    stack::SimArgs {
                        duration_s: a.duration,
                        fast: a.fast,
                        iface: a.can,
                        json: a.json,
                        setpoints,
                        bridge: !a.no_bridge,
                        zenoh_listen: a.zenoh_listen,
                    },
                )
                .await
            }
            StackCommand::Node(a) => {
                let kind = match a.kind {
                    torus::stack::NodeKind::Encoder => NodeKind::Encoder,
                    torus::stack::NodeKind::Driver => NodeKind::Driver,
                    torus::stack::NodeKind::Controller => NodeKind::Controller,
                    torus::stack::NodeKind::Sync => NodeKind::Sync,
                    torus::stack::NodeKind::Plant => NodeKind::Plant,
                    torus::stack::NodeKind::Bridge => NodeKind::Bridge,
                    torus::stack::NodeKind::Mount => NodeKind::Mount,
                };
                let args = stack::NodeArgs {
                    kind,
                    axis: a.axis,
                    box_name: a.box_name,
                    iface: iface(a.can),
                    stepped: a.stepped,
                    cycles: a.cycles,
                    record: a.record,
                };
                stack::run_node(cfg, args).await
            }
            StackCommand::Can(a) => match a.command {
                CanCommand::Dump { can, count, json } => {
                    stack::can_dump(cfg, &iface(can), count, json).await
                }
                CanCommand::Dbc => {
                    print!("{}", torus_protocol::dbc::generate(&cfg.bus.nodes));
                    Ok(())
                }
                CanCommand::Command { command, axes, can } => {
                    let axes = match axes {
                        AxesArg::Ascension => AxisMask::ASCENSION,
                        AxesArg::Declination => AxisMask::DECLINATION,
                        AxesArg::Both => AxisMask::BOTH,
                    };
                    stack::can_send(cfg, &iface(can), Message::MountCommand { command, axes }).await
                }
                CanCommand::Setpoint {
                    axis,
                    mode,
                    value,
                    can,
                } => {
                    let node = cfg.bus.nodes.axis(axis.index()).controller;
                    cfg.axis_limits(axis)
                        .check(mode, value)
                        .map_err(anyhow::Error::msg)?;
                    stack::can_send(
                        cfg,
                        &iface(can),
                        Message::Setpoint {
                            node,
                            mode,
                            seq: 1,
                            value: value as f32,
                        },
                    )
                    .await
                }
                CanCommand::Estop { can } => {
                    stack::can_send(
                        cfg,
                        &iface(can),
                        Message::EStop {
                            source: cfg.bus.nodes.tool,
                        },
                    )
                    .await
                }
            },
        }
    })
}

fn apply_timing(b: &mut torus_control::build::LoopBuild, t: LoopTiming) -> anyhow::Result<()> {
    if let Some(p) = t.period {
        if !(p.is_finite() && p > 0.0 && p <= 1.0) {
            bail!("--period must be between 0 and 1 s, got {p}");
        }
        b.period_s = p;
    }
    if let Some(d) = t.discretisation {
        b.discretisation = d;
    }
    Ok(())
}

/// `torus client …`: a Zenoh session on the network runtime, one request, its verdict.
fn client(cfg: &TorusConfig, a: ClientArgs) -> anyhow::Result<()> {
    use torus::remote::{self, ClientOptions};
    let o = ClientOptions {
        connect: remote::endpoints(&a.connect),
        prefix: a.prefix.unwrap_or_else(|| cfg.bridge.prefix.clone()),
        user: a.user,
        password: a.password,
    };
    let rt = network_runtime()?;
    let out = match a.command {
        ClientCommand::Watch { count } => {
            return rt.block_on(remote::client_watch(&o, a.json, count));
        }
        ClientCommand::Setpoint { axis, mode, value } => {
            rt.block_on(remote::client_setpoint(&o, axis, mode, value))?
        }
        ClientCommand::Command { name, axis } => {
            let Some(command) = torus_bridge::parse_command(&name) else {
                bail!("unknown command {name:?}: stop, clear, enable, disable or estop");
            };
            let axes = match axis {
                None => 0b11,
                Some(Axis::Ascension) => 0b01,
                Some(Axis::Declination) => 0b10,
            };
            rt.block_on(remote::client_command(&o, command, axes))?
        }
        ClientCommand::Status => rt.block_on(remote::client_status(&o))?,
        ClientCommand::Goto { ra, dec } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::goto(ra, dec);
            rt.block_on(remote::client_telescope(&o, m))?
        }
        ClientCommand::Track {
            mode,
            ra_rate,
            dec_rate,
        } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::track(mode, ra_rate, dec_rate);
            rt.block_on(remote::client_telescope(&o, m))?
        }
        ClientCommand::Park | ClientCommand::Unpark | ClientCommand::Stop => {
            use torus_protocol::can::TelescopeRequest;
            let r = match a.command {
                ClientCommand::Park => TelescopeRequest::Park,
                ClientCommand::Unpark => TelescopeRequest::Unpark,
                _ => TelescopeRequest::Stop,
            };
            let m = torus_protocol::remote::TelescopeCommandMsg::new(r);
            rt.block_on(remote::client_telescope(&o, m))?
        }
    };
    if a.json {
        print_json(&out)?;
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    if out["verdict"] == "refused" {
        bail!("refused: {}", out["reason"].as_str().unwrap_or_default());
    }
    Ok(())
}

/// One worker thread: the nodes' tasks interleave as on a single core, and Zenoh (the bridge)
/// refuses tokio's current-thread scheduler.
fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    multi_thread_runtime(Some(1))
}

/// A worker per core, for commands that are only Zenoh clients or a router.
fn network_runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    multi_thread_runtime(None)
}

fn multi_thread_runtime(workers: Option<usize>) -> anyhow::Result<tokio::runtime::Runtime> {
    let mut b = tokio::runtime::Builder::new_multi_thread();
    if let Some(n) = workers {
        b.worker_threads(n);
    }
    b.enable_all().build().context("starting the async runtime")
}

/// `{"out": …, "samples": …}` from experiment and record, for a person.
fn print_written(out: &serde_json::Value) {
    let file = out["out"].as_str().unwrap_or_default();
    println!("{} samples written to {file}", out["samples"]);
}

fn print_json(v: &impl serde::Serialize) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string_pretty(v)?);
    Ok(())
}

fn write_file(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

fn paper(cfg: &TorusConfig, a: &PaperArgs) -> anyhow::Result<()> {
    let kinds: &[ControllerKind] = match a.controller {
        ControllerChoice::Pid => &[ControllerKind::Pid],
        ControllerChoice::Sf => &[ControllerKind::StateFeedback],
        ControllerChoice::Mpc => &[ControllerKind::Mpc],
        ControllerChoice::Paper => &ControllerKind::PAPER,
        ControllerChoice::All => &ControllerKind::ALL,
    };
    if let Some(dir) = &a.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let mut rows = Vec::new();
    if a.bus {
        let progress = std::io::IsTerminal::is_terminal(&std::io::stderr());
        for &kind in kinds {
            for lp in LoopKind::ALL {
                for test in [TestKind::Tracking, TestKind::Disturbance] {
                    if progress {
                        eprint!("\rover the bus: {kind} {lp} {}        ", test.name());
                    }
                    rows.extend(
                        runtime()?
                            .block_on(torus::stack::scenario_over_bus(cfg, lp, kind, test))?,
                    );
                }
            }
        }
        if progress {
            eprintln!();
        }
        rows.sort_by_key(|r| (r.controller, r.axis, r.lp, r.test));
    }
    for &kind in kinds.iter().filter(|_| !a.bus) {
        for axis in Axis::ALL {
            for lp in LoopKind::ALL {
                for test in [TestKind::Tracking, TestKind::Disturbance] {
                    let mut b = cfg.loop_build(axis, lp, kind);
                    apply_timing(&mut b, a.timing)?;
                    let run = report::run(cfg, &b, test, Overrides::default())?;
                    if let Some(dir) = &a.plots {
                        let name = format!("{axis}-{lp}-{}-{}.svg", kind.name(), test.name());
                        write_file(&dir.join(name), &report::figure(&run))?;
                    }
                    rows.push(run.row);
                }
            }
        }
    }
    if a.json {
        return print_json(&json!({ "scenarios": rows }));
    }
    let b = {
        let mut b = cfg.loop_build(Axis::Ascension, LoopKind::Velocity, ControllerKind::Pid);
        apply_timing(&mut b, a.timing)?;
        b
    };
    println!(
        "Paper Tables 6 (tracking), 7 (disturbance) and 8 (u_max), recomputed at Ts = {} ms, {:?} discretisation{}.\n\
         Our value, ✓/✗ against Table 1, (the paper's value).\n",
        b.period_s * 1000.0,
        b.discretisation,
        if a.bus {
            ", through the node stack on the in-memory bus (quantising encoder)"
        } else {
            ""
        }
    );
    print!("{}", report::table(&rows));
    for &kind in kinds {
        let mine: Vec<_> = rows.iter().filter(|r| r.controller == kind).collect();
        let met = mine
            .iter()
            .filter(|r| r.meets.is_some_and(|m| m.tss && m.overshoot && m.ess))
            .count();
        println!("{kind}: meets Table 1 in {met} of {} scenarios", mine.len());
    }
    println!("\n{}", report::requirements_footer());
    println!(
        "Disturbance rows: tss = recovery time after a {} Hz load step, %OS = peak deviation as % of the reference, ess = residual.",
        cfg.scenario.load_hz
    );
    if let Some(dir) = &a.plots {
        println!("Figures written to {}", dir.display());
    }
    Ok(())
}

fn simulate(cfg: &TorusConfig, a: &SimulateArgs) -> anyhow::Result<()> {
    let mut b = cfg.loop_build(a.axis, a.lp, a.controller);
    apply_timing(&mut b, a.timing)?;
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        bail!("--duration must be a positive number of seconds, got {d}");
    }
    if let Some(r) = a.reference
        && !r.is_finite()
    {
        bail!("--reference must be a finite number, got {r}");
    }
    let ov = Overrides {
        reference: a.reference,
        duration_s: a.duration,
        no_saturation: a.no_saturation,
        quantise: a.quantise,
    };
    let run = report::run(cfg, &b, a.test, ov)?;
    if let Some(p) = &a.csv {
        report::write_csv(p, &run)?;
    }
    if let Some(p) = &a.plot {
        write_file(p, &report::figure(&run))?;
    }
    if a.json {
        return print_json(&run.row);
    }
    print!("{}", report::table(std::slice::from_ref(&run.row)));
    let d = &run.row.design;
    println!(
        "design: {} — {}; discrete spectral radius {:.4}",
        d.method, d.note, d.spectral_radius
    );
    Ok(())
}

fn step(a: &StepArgs) -> anyhow::Result<()> {
    let g = TransferFunction::new(&a.num, &a.den).context("--num/--den")?;
    let Some(final_value) = g.dc_gain().filter(|_| g.is_stable()) else {
        bail!(
            "the system is not asymptotically stable (poles {:?}): its step response has no final value",
            g.poles()
        );
    };
    let slowest = g
        .poles()
        .iter()
        .map(|p| -p.re)
        .fold(f64::INFINITY, f64::min);
    let duration = match a.duration {
        Some(d) if d.is_finite() && d > 0.0 => d,
        Some(d) => bail!("--duration must be positive, got {d}"),
        // e^{-15} of the slowest mode is left: far inside the 2 % band.
        None => {
            if slowest.is_finite() {
                15.0 / slowest
            } else {
                10.0
            }
        }
    };
    let (n, dt) = match a.dt {
        None => (200_000usize, duration / 200_000.0),
        Some(dt) if dt.is_finite() && dt > 0.0 && duration / dt <= 1e7 => {
            ((duration / dt).ceil() as usize, dt)
        }
        Some(dt) => bail!("--dt must be positive and give at most 10⁷ samples, got {dt}"),
    };
    let d = g.to_state_space().discretise_zoh(dt)?;
    let mut x = nalgebra::DVector::zeros(d.order());
    let (mut t, mut y) = (Vec::with_capacity(n + 1), Vec::with_capacity(n + 1));
    for k in 0..=n {
        t.push(k as f64 * dt);
        y.push((&d.c * &x)[0] + d.d);
        x = &d.a * &x + &d.b;
    }
    let info = metrics::step_info(&t, &y, 0.0, final_value);
    if a.json {
        return print_json(&json!({
            "rise_s": info.rise_s, "tss_s": info.tss_s, "overshoot_pct": info.overshoot_pct,
            "peak": info.peak, "peak_s": info.peak_s, "final": info.final_value,
            "poles": complex_pairs(&g.poles()), "duration_s": duration,
        }));
    }
    println!("rise time (10–90 %)   {:.4} s", info.rise_s);
    println!("settling time (2 %)   {:.4} s", info.tss_s);
    println!("overshoot             {:.4} %", info.overshoot_pct);
    println!(
        "peak                  {:.4} at {:.4} s",
        info.peak, info.peak_s
    );
    println!("final value           {:.6}", info.final_value);
    Ok(())
}

fn matrix_rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

fn model(cfg: &TorusConfig, a: &ModelArgs) -> anyhow::Result<()> {
    let axis: Axis = a.axis;
    let lp: LoopKind = a.lp;
    let g = cfg.axis(axis).model.loop_tf(lp);
    let ss = g.to_state_space();
    let states = match lp {
        LoopKind::Velocity => "[ẏ/K, y/K]",
        LoopKind::Position => "[ÿ/K, ẏ/K, y/K]",
    };
    let mut out = json!({
        "axis": axis, "loop": lp, "input": "drive frequency, Hz", "output": lp.unit(),
        "num": g.num, "den": g.den,
        "a": matrix_rows(&ss.a), "b": ss.b.iter().collect::<Vec<_>>(), "c": ss.c.iter().collect::<Vec<_>>(), "d": ss.d,
        "state_order": format!("MATLAB tf2ss (controllable canonical, highest derivative first): x = {states}"),
        "poles": complex_pairs(&g.poles()),
    });
    if a.discrete {
        let ts = cfg.control.period_s;
        let dz = ss.discretise_zoh(ts)?;
        let gz = dz.transfer_function()?;
        out["discrete"] = json!({
            "ts": ts, "method": "zoh",
            "num": gz.num, "den": gz.den,
            "a": matrix_rows(&dz.a), "b": dz.b.iter().collect::<Vec<_>>(), "c": dz.c.iter().collect::<Vec<_>>(), "d": dz.d,
            "poles": complex_pairs(&gz.poles()),
        });
    }
    if a.json {
        return print_json(&out);
    }
    println!(
        "{axis} {lp}: G(s) = {:?} / {:?}   (Hz → {})",
        g.num,
        g.den,
        lp.unit()
    );
    println!(
        "state order: {}",
        out["state_order"].as_str().unwrap_or_default()
    );
    println!(
        "A = {:?}\nB = {:?}\nC = {:?}\nD = {}",
        matrix_rows(&ss.a),
        ss.b.as_slice(),
        ss.c.iter().collect::<Vec<_>>(),
        ss.d
    );
    if let Some(d) = out.get("discrete") {
        println!(
            "\nZOH at Ts = {} s:\nG(z) = {} / {}",
            d["ts"], d["num"], d["den"]
        );
        println!("Φ = {}\nΓ = {}\nC = {}", d["a"], d["b"], d["c"]);
    }
    Ok(())
}

fn poles(cfg: &TorusConfig, a: &PolesArgs) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    for axis in Axis::ALL {
        for lp in LoopKind::ALL {
            for kind in ControllerKind::PAPER {
                let mut entry = json!({"axis": axis, "loop": lp, "controller": kind});
                for method in [Discretisation::Direct, Discretisation::PoleMatched] {
                    let mut b = cfg.loop_build(axis, lp, kind);
                    b.discretisation = method;
                    if let Some(p) = a.period {
                        b.period_s = p;
                    }
                    let (_, d) = cfg.controller(&b)?;
                    let ideal: Vec<[f64; 2]> = d
                        .continuous_poles
                        .iter()
                        .map(|p| {
                            let z = (torus_control::Complex::new(p[0], p[1]) * b.period_s).exp();
                            [z.re, z.im]
                        })
                        .collect();
                    entry["continuous_poles"] = json!(d.continuous_poles);
                    entry["ideal_z"] = json!(ideal);
                    let key = match method {
                        Discretisation::Direct => "direct",
                        Discretisation::PoleMatched => "pole_matched",
                    };
                    entry[key] = json!(d);
                }
                rows.push(entry);
            }
        }
    }
    if a.json {
        return print_json(&json!({ "loops": rows }));
    }
    println!(
        "{:<12} {:<9} {:<4} │ {:>28} │ {:>10} │ {:>12}",
        "axis", "loop", "ctrl", "fastest continuous pole", "ρ direct", "ρ matched"
    );
    for r in &rows {
        let fastest = r["continuous_poles"]
            .as_array()
            .map(|v| {
                v.iter()
                    .filter_map(|p| Some((p[0].as_f64()?, p[1].as_f64()?)))
                    .fold((0.0, 0.0), |acc: (f64, f64), p| {
                        if p.0.hypot(p.1) > acc.0.hypot(acc.1) {
                            p
                        } else {
                            acc
                        }
                    })
            })
            .unwrap_or((0.0, 0.0));
        println!(
            "{:<12} {:<9} {:<4} │ {:>28} │ {:>10.4} │ {:>12.4}   {}",
            r["axis"].as_str().unwrap_or_default(),
            r["loop"].as_str().unwrap_or_default(),
            r["controller"].as_str().unwrap_or_default(),
            format!("{:.2}{:+.2}j rad/s", fastest.0, fastest.1),
            r["direct"]["spectral_radius"].as_f64().unwrap_or(f64::NAN),
            r["pole_matched"]["spectral_radius"]
                .as_f64()
                .unwrap_or(f64::NAN),
            r["pole_matched"]["note"].as_str().unwrap_or_default(),
        );
    }
    println!(
        "\nρ = largest |z| of the discrete closed loop (< 1 stable; closer to 1 = slower, lighter damping)."
    );
    Ok(())
}

/// A loop controller whose every update is timed (for `torus bench`).
struct TimedUpdates<C> {
    inner: C,
    wall_s: Vec<f64>,
}

impl<C: LoopController> LoopController for TimedUpdates<C> {
    fn update(&mut self, reference: f64, measurement: f64) -> f64 {
        self.update_previewed(&[reference], measurement)
    }
    fn reset(&mut self) {
        self.inner.reset()
    }
    fn track(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        self.inner.track(u_applied, reference, measurement)
    }
    fn kind(&self) -> ControllerKind {
        self.inner.kind()
    }
    fn preview_horizon(&self) -> usize {
        self.inner.preview_horizon()
    }
    fn set_encoder_angle(&mut self, angle: torus_control::encoder::EncoderAngle) {
        self.inner.set_encoder_angle(angle)
    }
    fn update_previewed(&mut self, future: &[f64], measurement: f64) -> f64 {
        let t = Instant::now();
        let u = self.inner.update_previewed(future, measurement);
        self.wall_s.push(t.elapsed().as_secs_f64());
        u
    }
}

fn bench(cfg: &TorusConfig, a: &BenchArgs) -> anyhow::Result<()> {
    use std::hint::black_box;
    if a.bridge {
        let rt = network_runtime()?;
        let one = rt.block_on(torus::remote::bench_bridge(cfg, 1, 10.0, 47_950))?;
        let fifty = rt.block_on(torus::remote::bench_bridge(cfg, 50, 10.0, 47_951))?;
        let out = json!({"bridge_1_subscriber": one, "bridge_50_subscribers": fifty});
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(());
    }
    let n = a.iterations.max(1);
    let mut figures = serde_json::Map::new();
    for kind in ControllerKind::PAPER {
        let b = cfg.loop_build(Axis::Ascension, LoopKind::Position, kind);
        let (mut c, _) = cfg.controller(&b)?;
        let start = Instant::now();
        let mut y = 0.0;
        for k in 0..n {
            let u = c.update(black_box(90.0), black_box(y));
            y = black_box(u * 1e-9 + (k % 7) as f64 * 1e-3);
        }
        let secs = start.elapsed().as_secs_f64();
        figures.insert(
            format!("{}_updates_per_s", kind.name()),
            json!(n as f64 / secs),
        );
        figures.insert(
            format!("{}_ns_per_update", kind.name()),
            json!(secs * 1e9 / n as f64),
        );
    }
    for kind in ControllerKind::ALL {
        let b = cfg.loop_build(Axis::Ascension, LoopKind::Position, kind);
        let (mut c, _) = cfg.controller(&b)?;
        let mut spec = cfg.scenario(&b, TestKind::Tracking);
        spec.duration_s = 60.0;
        let model = cfg.axis(Axis::Ascension).model;
        let start = Instant::now();
        let tr = scenario::simulate(&spec, &model, &mut c)?;
        let secs = start.elapsed().as_secs_f64();
        black_box(&tr);
        figures.insert(
            format!("position_60s_{}_wall_ms", kind.name()),
            json!(secs * 1e3),
        );
        figures.insert(
            format!("position_60s_{}_realtime_factor", kind.name()),
            json!(60.0 / secs),
        );
    }
    // MPC: wall time of every update (observer + QP solve) over long runs of both loops with
    // a load step, which is when the constraints are active; measured as on a node (whole
    // counts, edge-timed).
    for lp in LoopKind::ALL {
        let mut b = cfg.loop_build(Axis::Ascension, lp, ControllerKind::Mpc);
        b.measurement.quantise = true;
        let (c, _) = cfg.controller(&b)?;
        let mut spec = cfg.scenario(&b, TestKind::Disturbance);
        spec.measurement.quantise = true;
        if lp == LoopKind::Velocity {
            // 100 repetitions' worth of updates.
            spec.duration_s *= 100.0;
            spec.load = spec.load.map(|l| torus_control::scenario::LoadStep {
                at_s: spec.duration_s / 2.0,
                ..l
            });
        }
        let mut timed = TimedUpdates {
            inner: c,
            wall_s: Vec::new(),
        };
        scenario::simulate(&spec, &cfg.axis(Axis::Ascension).model, &mut timed)?;
        let mut w = std::mem::take(&mut timed.wall_s);
        w.sort_by(f64::total_cmp);
        let at = |p: f64| w[((w.len() - 1) as f64 * p).round() as usize] * 1e6;
        figures.insert(
            format!("mpc_{lp}_update_us"),
            json!({"n": w.len(), "p50": at(0.5), "p99": at(0.99), "max": at(1.0), "fallbacks": timed.inner.fallbacks()}),
        );
    }
    // The telescope layer: one full SOFA pointing (ICRS → observed; the mount node does one
    // per second), one inverse kinematics, one working-area check of a target.
    {
        use torus_control::astro::{Star, Utc, observe};
        let utc = Utc::parse_rfc3339("2026-12-12T03:00:00Z")?;
        let star = Star::at(5.919_529, 7.407_064);
        let reps = (n / 1000).clamp(100, 10_000);
        let start = Instant::now();
        for k in 0..reps {
            black_box(observe(
                &cfg.site,
                utc.plus_seconds(k as f64),
                black_box(&star),
            )?);
        }
        figures.insert(
            "pointing_observe_us".into(),
            json!(start.elapsed().as_secs_f64() * 1e6 / reps as f64),
        );
        let g = cfg.mount.geometry;
        let q = torus_control::kinematics::JointAngles {
            theta1_deg: -60.0,
            theta2_deg: 60.0,
        };
        let p = torus_control::kinematics::forward(&g, q);
        let start = Instant::now();
        for _ in 0..n {
            black_box(torus_control::kinematics::inverse(
                &g,
                black_box(p),
                torus_control::kinematics::Branch::Positive,
            )?);
        }
        figures.insert(
            "kinematics_inverse_ns".into(),
            json!(start.elapsed().as_secs_f64() * 1e9 / n as f64),
        );
        let area = cfg.mount.working_area();
        let start = Instant::now();
        for k in 0..reps {
            let _ = black_box(area.pose_for(black_box(-30.0 + (k % 60) as f64), 10.0, None));
        }
        figures.insert(
            "working_area_target_check_us".into(),
            json!(start.elapsed().as_secs_f64() * 1e6 / reps as f64),
        );
    }
    let start = Instant::now();
    for kind in ControllerKind::PAPER {
        for axis in Axis::ALL {
            for lp in LoopKind::ALL {
                for test in [TestKind::Tracking, TestKind::Disturbance] {
                    black_box(report::run(
                        cfg,
                        &cfg.loop_build(axis, lp, kind),
                        test,
                        Overrides::default(),
                    )?);
                }
            }
        }
    }
    figures.insert(
        "paper_16_scenarios_wall_ms".into(),
        json!(start.elapsed().as_secs_f64() * 1e3),
    );
    figures.insert(
        "build_profile".into(),
        json!(if cfg!(debug_assertions) {
            "debug"
        } else {
            "release"
        }),
    );
    // Identification of 10⁵ samples (steps 50–350 kHz on the ascension model, exact data).
    {
        use torus_control::identify::{Dataset, IdOptions, identify, simulate_tf};
        let m = cfg.axis(Axis::Ascension).model;
        let mut u = Vec::with_capacity(100_000);
        while u.len() < 100_000 {
            for level in [50e3, 150e3, 250e3, 350e3, 100e3] {
                u.extend(std::iter::repeat_n(level, 200));
                u.extend(std::iter::repeat_n(0.0, 100));
            }
        }
        u.truncate(100_000);
        let y = simulate_tf(&m.velocity_tf(), cfg.control.period_s, &u)?;
        let data = Dataset {
            ts: cfg.control.period_s,
            u,
            y,
        };
        let start = Instant::now();
        let id = identify(&data, IdOptions::default())?;
        figures.insert(
            "identify_1e5_samples_ms".into(),
            json!(start.elapsed().as_secs_f64() * 1e3),
        );
        figures.insert("identify_1e5_iterations".into(), json!(id.iterations));
    }
    let rt = runtime()?;
    // Stepped: the processing chain as fast as it goes (latency, cycles/s). Real time: 3 s at
    // the 10 ms period, for the frames per cycle and bus load the mount will see.
    let stack = rt.block_on(torus::stack::bench_stack(cfg, None, a.cycles, false))?;
    figures.insert("stack_memory_stepped".into(), stack);
    let stack = rt.block_on(torus::stack::bench_stack(cfg, None, 300, true))?;
    figures.insert("stack_memory_real_time".into(), stack);
    if let Some(iface) = &a.can {
        let stack = rt.block_on(torus::stack::bench_stack(cfg, Some(iface), a.cycles, false))?;
        figures.insert(format!("stack_{iface}_stepped"), stack);
        let stack = rt.block_on(torus::stack::bench_stack(cfg, Some(iface), 300, true))?;
        figures.insert(format!("stack_{iface}_real_time"), stack);
    }
    if a.json {
        return print_json(&figures);
    }
    for (k, v) in &figures {
        match v.as_f64() {
            Some(x) => println!("{k:<36} {x:>14.1}"),
            None if v.is_object() => println!("{k:<36} {}", serde_json::to_string_pretty(v)?),
            None => println!("{k:<36} {v:>14}"),
        }
    }
    Ok(())
}
