//! `torus replay`: a recording played back onto a CAN bus or into Zenoh.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use torus::live::LiveLine;
use torus_config::TorusConfig;
use torus_nodes::runtime::shutdown_signal;
use torus_recording::{ReplayReport, load_replay, replay_can, replay_telemetry};

use super::{network_runtime, open_bus, print_json, runtime};

#[derive(Args)]
#[command(
    after_help = "Onto a bus (--can): the recording's raw frames (a CAN recording, \
    `torus record --mcap FILE --can IFACE`), each at its time, so `torus can dump`, a bridge and \
    its dashboard re-live them. Only onto a quiet bus: the replay listens for --quiet seconds \
    first and refuses if any node is heard, and stops the moment one is (a replay among live \
    nodes would be an impostor: a second encoder, a second controller).\n\n\
    Into Zenoh (--zenoh): the recording's telemetry (from either kind of recording) under the \
    replay prefix, which no bridge subscriber matches; watch it with \
    `torus client watch --prefix torus/replay` or `torus web --prefix torus/replay`.\n\n\
    Examples:\n  \
    torus replay bus.mcap --can vcan0\n  \
    torus replay night.mcap --zenoh tcp/127.0.0.1:7447 --speed 10 --user operator"
)]
pub(crate) struct ReplayArgs {
    /// The recording (MCAP, from `torus record --mcap`).
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// How many times faster than recorded (0.5: half speed).
    #[arg(long, value_name = "X", default_value_t = 1.0)]
    speed: f64,
    /// Onto this CAN interface.
    #[arg(
        long,
        value_name = "IFACE",
        conflicts_with = "zenoh",
        required_unless_present = "zenoh"
    )]
    can: Option<String>,
    /// Into Zenoh through this endpoint (the router's, or a bridge's); repeatable.
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',')]
    zenoh: Vec<String>,
    /// With --zenoh: the key prefix to publish under [default: bridge.prefix + "/replay"].
    #[arg(long, requires = "zenoh")]
    prefix: Option<String>,
    /// With --zenoh: who the player is to the router (the router's ACL decides who may
    /// publish replays: operators in the shipped configuration).
    #[command(flatten)]
    login: super::login::ZenohLogin,
    /// With --can: how long the bus must be quiet before the replay starts, s.
    #[arg(long, value_name = "S", default_value_t = 2.0, requires = "can")]
    quiet: f64,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(cfg: &TorusConfig, a: ReplayArgs) -> anyhow::Result<()> {
    let bytes = std::fs::read(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    let content = load_replay(&bytes).with_context(|| a.file.display().to_string())?;
    if content.truncated {
        tracing::warn!("{} is cut short: replaying what it holds", a.file.display());
    }
    if content.bad > 0 {
        tracing::warn!(bad = content.bad, "messages that do not check are left out");
    }
    let report: ReplayReport = if let Some(iface) = &a.can {
        if !(a.quiet.is_finite() && a.quiet >= 0.0) {
            bail!("--quiet {}: seconds, 0 or more", a.quiet);
        }
        if content.frames.is_empty() {
            return Err(torus_recording::ReplayError::NoFrames.into());
        }
        let quiet = std::time::Duration::from_secs_f64(a.quiet);
        eprintln!(
            "replaying {} frames onto {iface} once it has been quiet for {} s",
            content.frames.len(),
            a.quiet
        );
        runtime()?.block_on(async {
            let mut bus = open_bus(iface)?;
            let r = replay_can(
                &mut bus,
                &cfg.bus.nodes,
                &content.frames,
                a.speed,
                quiet,
                shutdown_signal(),
                &mut LiveLine::stderr(),
            )
            .await?;
            anyhow::Ok(r)
        })?
    } else {
        let prefix = a
            .prefix
            .clone()
            .unwrap_or_else(|| format!("{}/replay", cfg.bridge.prefix.trim_end_matches('/')));
        if prefix.trim_end_matches('/') == cfg.bridge.prefix.trim_end_matches('/') {
            bail!(
                "--prefix {prefix} is the bridge's own: a replay there would pass for the telescope; use a prefix of its own (default {}/replay)",
                cfg.bridge.prefix
            );
        }
        let o = a
            .login
            .link(torus_bridge::client::endpoints(&a.zenoh), prefix.clone())?;
        eprintln!(
            "replaying {} messages into Zenoh under {prefix}",
            content.telemetry.len()
        );
        network_runtime()?.block_on(replay_zenoh(
            &o,
            &content.telemetry,
            a.speed,
            shutdown_signal(),
        ))?
    };
    if a.json {
        return print_json(&report);
    }
    println!(
        "{} sent, {:.1} of {:.1} s at {}×{}",
        report.sent,
        report.played_s,
        report.span_s,
        report.speed,
        if report.interrupted {
            " (interrupted)"
        } else {
            ""
        }
    );
    Ok(())
}

/// `torus replay FILE --zenoh ENDPOINT`: the telemetry published under `o.prefix` (the replay
/// prefix), through a client session.
async fn replay_zenoh(
    o: &torus::remote::ClientOptions,
    telemetry: &[(u64, String, Vec<u8>)],
    speed: f64,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<ReplayReport> {
    let keys = torus_bridge::client::KeySpace::open(o).await?;
    let prefix = o.prefix.trim_end_matches('/');
    let s = &keys;
    let report = replay_telemetry(
        telemetry,
        speed,
        |key, payload| {
            let key = format!("{prefix}/{key}");
            let payload = payload.to_vec();
            async move { s.put(&key, payload).await }
        },
        stop,
        &mut LiveLine::stderr(),
    )
    .await;
    keys.close().await;
    report
}
