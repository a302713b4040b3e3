//! `torus sim`: the whole stack on the simulated telescope.

use clap::Args;
use torus::config::TorusConfig;

use super::runtime;

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus sim                                             # both axes 10 °/s, 5 s, real time\n  \
    torus sim --setpoint ascension:position:90 --duration 120 --fast --json\n  \
    torus sim --can vcan0                                 # same nodes, each on its own SocketCAN socket")]
pub(crate) struct SimCliArgs {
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

/// `torus sim`.
pub(crate) fn run(cfg: &TorusConfig, a: SimCliArgs) -> anyhow::Result<()> {
    let setpoints = if a.setpoints.is_empty() {
        ["ascension:velocity:10", "declination:velocity:10"]
            .iter()
            .filter_map(|s| s.parse().ok())
            .collect()
    } else {
        a.setpoints
    };
    let args = torus::stack::SimArgs {
        duration_s: a.duration,
        fast: a.fast,
        iface: a.can,
        json: a.json,
        setpoints,
        bridge: !a.no_bridge,
        zenoh_listen: a.zenoh_listen,
    };
    runtime()?.block_on(torus::stack::run_sim(cfg, args))
}
