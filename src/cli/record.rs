//! `torus record`: record an axis of a running stack for identification.

use std::io::Write as _;
use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use torus::live::LiveLine;
use torus_config::TorusConfig;
use torus_control::axis::Axis;
use torus_nodes::bus::CanBus;
use torus_nodes::runtime::shutdown_signal;
use torus_protocol::Message;
use torus_recording::{McapRecorder, RecordingReport, ZenohRecording, ZenohTopic, unix_ns};

use super::{open_bus, print_json, runtime};

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus record --axis declination --can can0 --out dec.csv                 # until Ctrl-C\n  \
    torus record --axis ascension --can can0 --trigger setpoint --cycles 300 --out step.csv\n  \
    torus record --mcap night.mcap --zenoh tcp/127.0.0.1:7447 --duration 600  # for Foxglove\n  \
    torus record --mcap bus.mcap --can can0          # every frame, and the telemetry decoded\n\n\
    With --trigger setpoint the recorder says `armed` on stderr once it holds --pretrigger \
    cycles; the next setpoint to the axis (from `torus client setpoint`, the mount node, a script) starts \
    the --cycles count. The file's `# trigger:` line names the row the setpoint went by.")]
pub(crate) struct RecordCliArgs {
    /// The axis to record as an experiment file (CSV).
    #[arg(long, value_enum, required_unless_present = "mcap")]
    axis: Option<Axis>,
    #[arg(long, value_name = "IFACE")]
    can: Option<String>,
    /// The experiment file (CSV, for `torus identify`).
    #[arg(long, value_name = "FILE.csv", required_unless_present = "mcap")]
    out: Option<PathBuf>,
    /// Record for Foxglove instead: an MCAP file (JSON channels with schemas, zstd chunks)
    /// of both axes' telemetry, the mount's and the telescope's status, settings and refusals,
    /// from the bridge over Zenoh (--zenoh), or from a CAN interface (--can, or bus.interface):
    /// then every frame too, raw, with the kernel's arrival time, on /can/frames.
    #[arg(long, value_name = "FILE.mcap", conflicts_with_all = ["axis", "out", "raw", "trigger"])]
    mcap: Option<PathBuf>,
    /// With --mcap: the bridge's or the router's Zenoh endpoint (repeatable, or comma-separated).
    #[arg(
        long,
        value_name = "ENDPOINT",
        value_delimiter = ',',
        requires = "mcap"
    )]
    zenoh: Vec<String>,
    /// With --mcap: stop after S seconds [default: until Ctrl-C].
    #[arg(long, value_name = "S", requires = "mcap")]
    duration: Option<f64>,
    /// With --zenoh: key prefix [default: bridge.prefix].
    #[arg(long, requires = "mcap")]
    prefix: Option<String>,
    /// With --zenoh: who the recorder is to the router (observer rights suffice).
    #[command(flatten)]
    login: super::login::ZenohLogin,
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
pub(crate) enum RecordTriggerArg {
    Setpoint,
}

/// `torus record`.
pub(crate) fn run(cfg: &TorusConfig, a: RecordCliArgs) -> anyhow::Result<()> {
    if let Some(path) = &a.mcap {
        return record_mcap(cfg, &a, path);
    }
    let (Some(axis), Some(out)) = (a.axis, a.out.clone()) else {
        bail!("--axis and --out are required (or --mcap FILE)");
    };
    let args = RecordArgs {
        axis,
        iface: a.can.clone().unwrap_or_else(|| cfg.bus.interface.clone()),
        out,
        raw: a.raw.clone(),
        cycles: a.cycles,
        trigger: match a.trigger {
            None => torus_nodes::recorder::Trigger::Immediate,
            Some(RecordTriggerArg::Setpoint) => torus_nodes::recorder::Trigger::Setpoint {
                pretrigger: a.pretrigger,
            },
        },
    };
    let out = runtime()?.block_on(record(cfg, args))?;
    if a.json {
        return print_json(&out);
    }
    println!("{} samples written to {}", out.samples, out.out);
    Ok(())
}

/// `torus record --mcap FILE --zenoh ENDPOINT`.
fn record_mcap(cfg: &TorusConfig, a: &RecordCliArgs, path: &std::path::Path) -> anyhow::Result<()> {
    let duration = match a.duration {
        Some(s) if s.is_finite() && s > 0.0 => Some(std::time::Duration::from_secs_f64(s)),
        Some(s) => bail!("--duration {s}: a positive number of seconds"),
        None => None,
    };
    if a.zenoh.is_empty() {
        return record_mcap_can(cfg, a, path, duration);
    }
    if a.can.is_some() {
        bail!("--mcap records from one source: --can IFACE or --zenoh ENDPOINT, not both");
    }
    let o = a.login.link(
        torus_bridge::client::endpoints(&a.zenoh),
        a.prefix
            .clone()
            .unwrap_or_else(|| cfg.bridge.prefix.clone()),
    )?;
    let report =
        super::network_runtime()?.block_on(record_zenoh(&o, path, duration, shutdown_signal()))?;
    if a.json {
        return print_json(&report);
    }
    println!(
        "{} messages ({} topics, {} malformed) in {}, {} bytes",
        report.messages,
        report.topics.len(),
        report.malformed,
        path.display(),
        report.bytes
    );
    Ok(())
}

/// `torus record --mcap FILE --zenoh ENDPOINT`: the bridge's telemetry, statuses and
/// refusals into `path` until `stop` or `duration`; progress on stderr (in place on a
/// terminal, a line a second otherwise).
async fn record_zenoh(
    o: &torus::remote::ClientOptions,
    path: &std::path::Path,
    duration: Option<std::time::Duration>,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RecordingReport> {
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut rec = ZenohRecording::new(McapRecorder::new(std::io::BufWriter::new(file))?);
    let keys = torus_bridge::client::KeySpace::open(o).await?;
    let mut subs = keys
        .subscribe(ZenohTopic::ALL.iter().map(|t| (*t, t.key(&o.prefix))), 4096)
        .await?;
    eprintln!("recording {} into {}", o.prefix, path.display());
    let deadline = torus_recording::after(duration);
    tokio::pin!(stop);
    tokio::pin!(deadline);
    let mut live = LiveLine::stderr();
    let outcome: anyhow::Result<()> = loop {
        tokio::select! {
            _ = &mut stop => break Ok(()),
            _ = &mut deadline => break Ok(()),
            got = subs.payloads.recv() => {
                let Some((topic, payload)) = got else { break Ok(()) };
                if let Err(e) = rec.on_payload(topic, &payload, unix_ns()) {
                    break Err(e.into());
                }
                if live.due() {
                    let r = rec.recorder.report();
                    live.show(&format!("recording: {} messages, {} malformed", r.messages, r.malformed));
                }
            }
        }
    };
    drop(subs);
    let r = rec.recorder.report().clone();
    live.finish(&format!(
        "recorded: {} messages, {} malformed",
        r.messages, r.malformed
    ));
    if let Err(e) = outcome {
        // Finishing may fail too (the disk is full): what was closed stays readable.
        let _ = rec.recorder.finish();
        return Err(e.context(format!("{} messages were recorded before it", r.messages)));
    }
    let (w, mut report) = rec.recorder.finish()?;
    report.bytes = torus_recording::sync_file(w, path)?;
    keys.close().await;
    Ok(report)
}

/// `torus record --mcap FILE [--can IFACE]`.
fn record_mcap_can(
    cfg: &TorusConfig,
    a: &RecordCliArgs,
    path: &std::path::Path,
    duration: Option<std::time::Duration>,
) -> anyhow::Result<()> {
    if a.prefix.is_some() || a.login.is_given() {
        bail!(
            "--prefix and the login options (--user, --password-file, --zenoh-*) are for --zenoh; a CAN recording needs none"
        );
    }
    let iface = a.can.clone().unwrap_or_else(|| cfg.bus.interface.clone());
    let bridge = cfg.bridge_config()?;
    let report = runtime()?.block_on(async {
        let mut bus = open_bus(&iface)?;
        bus.enable_timestamps()?;
        eprintln!("recording {} into {}", bus.name(), path.display());
        let mut live = LiveLine::stderr();
        torus_recording::record_can(
            &mut bus,
            bridge,
            path,
            duration,
            shutdown_signal(),
            &mut live,
        )
        .await
    })?;
    if a.json {
        return print_json(&report);
    }
    println!(
        "{} frames ({} lost, {} foreign), {} messages ({} topics) in {}, {} bytes",
        report.frames,
        report.lost,
        report.foreign,
        report.recording.messages,
        report.recording.topics.len(),
        path.display(),
        report.recording.bytes
    );
    Ok(())
}

/// What `torus record --json` prints.
#[derive(serde::Serialize)]
struct Recorded {
    out: String,
    samples: usize,
    /// SYNC cycles seen.
    cycles: u32,
    /// The row the trigger's setpoint went by.
    trigger_row: Option<usize>,
    missing_cycles: u32,
    interrupted: bool,
}

struct RecordArgs {
    axis: Axis,
    iface: String,
    out: PathBuf,
    raw: Option<PathBuf>,
    cycles: Option<u32>,
    trigger: torus_nodes::recorder::Trigger,
}

/// `torus record`: what an axis did during normal operation, as an experiment file (the
/// command from the drive's status, position and count-difference velocity from the encoder),
/// and optionally every raw frame in candump `-L` format.
async fn record(cfg: &TorusConfig, a: RecordArgs) -> anyhow::Result<Recorded> {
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
    torus::data::write(&a.out, &comments, &rows)?;
    Ok(Recorded {
        out: a.out.display().to_string(),
        samples: rows.len(),
        cycles: syncs,
        trigger_row,
        missing_cycles: missing,
        interrupted,
    })
}
