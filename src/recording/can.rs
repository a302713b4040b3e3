//! Recording a CAN interface: `torus record --mcap FILE --can IFACE`. Every frame goes raw to
//! `/can/frames` with the kernel's arrival time; the frames are also decoded as the bridge
//! decodes them, into the same telemetry channels a Zenoh recording has (`/axis/*/state`,
//! `/mount/status`, `/telescope/status`, `/telescope/settings`, `/refusals`), so Foxglove,
//! `torus plot` and `torus replay --zenoh` read either recording the same way.
//!
//! The recorder only listens: what the bridge's logic would send (its heartbeat, commands) is
//! dropped, so no node on the bus can tell it is there.

use std::io::{Seek, Write};
use std::time::Duration;

use serde_json::json;
use torus_bridge::{BridgeConfig, BridgeCore, Out};
use torus_nodes::bus::{BusError, CanBus};
use torus_protocol::nodes::NodeIds;
use torus_protocol::remote::Payload;
use torus_protocol::{Message, RawFrame};

use super::{McapRecorder, RecordingError, RecordingReport, ZenohRecording, ZenohTopic};

/// The raw frames' channel.
pub const FRAMES_TOPIC: &str = "/can/frames";

/// How often the bridge's timers run, in the bus's time: its summary and who is alive.
const TICK: Duration = Duration::from_secs(1);

/// A CAN bus into a recording.
pub struct CanRecording<W: Write + Seek> {
    /// The decoded telemetry (and, through it, the file).
    pub telemetry: ZenohRecording<W>,
    core: BridgeCore,
    names: NodeIds,
    /// The first frame's time (Unix ns): the bridge logic's time zero.
    first_ns: Option<u64>,
    last_ns: Option<u64>,
    next_tick: Duration,
    out: Vec<Out>,
}

impl<W: Write + Seek> CanRecording<W> {
    /// `bridge`: the configuration the bridge would run with (node ids, period, telescope).
    pub fn new(recorder: McapRecorder<W>, bridge: BridgeConfig) -> Self {
        Self {
            telemetry: ZenohRecording::new(recorder),
            names: bridge.ids,
            core: BridgeCore::new(bridge),
            first_ns: None,
            last_ns: None,
            next_tick: TICK,
            out: Vec::new(),
        }
    }

    /// The end of the recording: the bridge's summary as of the last frame, so even a
    /// recording shorter than a second (a stepped simulation) has one.
    pub fn on_end(&mut self) -> Result<(), RecordingError> {
        let (Some(first), Some(last)) = (self.first_ns, self.last_ns) else {
            return Ok(());
        };
        let now = Duration::from_nanos(last.saturating_sub(first));
        self.core.on_status_tick(now, &mut self.out);
        self.publish(last)
    }

    /// One frame, arrived at `time_ns` (Unix ns).
    pub fn on_frame(&mut self, frame: &RawFrame, time_ns: u64) -> Result<(), RecordingError> {
        let first = *self.first_ns.get_or_insert(time_ns);
        self.last_ns = Some(time_ns);
        let now = Duration::from_nanos(time_ns.saturating_sub(first));
        let decoded = Message::decode(frame);
        let node = frame.node();
        let who = self.names.frame_sender(frame);
        // Fields of fixed types (empty strings, not nulls): Foxglove's schema and plots want them.
        let v = json!({
            "id": frame.id,
            "node": node,
            "node_name": who,
            "data": frame.data(),
            "message": decoded.as_ref().map(|m| format!("{m:?}")).unwrap_or_default(),
            "error": decoded.as_ref().err().map(ToString::to_string).unwrap_or_default(),
        });
        self.telemetry
            .recorder
            .record(FRAMES_TOPIC, "torus.CanFrame", &v, time_ns)?;
        while now >= self.next_tick {
            let t = self.next_tick;
            self.core.on_heartbeat_tick(t, &mut self.out);
            self.core.on_status_tick(t, &mut self.out);
            self.next_tick += TICK;
        }
        if let Ok(m) = decoded {
            self.core.on_frame(now, m, &mut self.out);
        }
        self.publish(time_ns)
    }

    /// What the bridge logic put out, into the telemetry channels.
    fn publish(&mut self, time_ns: u64) -> Result<(), RecordingError> {
        for o in self.out.drain(..) {
            let (topic, payload) = match o {
                Out::AxisState(_, m) => (ZenohTopic::AxisState, m.encode()),
                Out::MountStatus(m) => (ZenohTopic::MountStatus, m.encode()),
                Out::TelescopeStatus(m) => (ZenohTopic::TelescopeStatus, m.encode()),
                Out::TelescopeSettings(m) => (ZenohTopic::TelescopeSettings, m.encode()),
                Out::NodeTiming(m) => (ZenohTopic::NodeTiming, m.encode()),
                // Heartbeats, commands, answers, tokens: the recorder only listens.
                _ => continue,
            };
            self.telemetry.on_payload(topic, &payload, time_ns)?;
        }
        Ok(())
    }
}

/// What `torus record --mcap --can` reports besides the file's contents.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct CanRecordingReport {
    #[serde(flatten)]
    pub recording: RecordingReport,
    pub frames: u64,
    /// Frames the socket dropped before they were read (a busy machine).
    pub lost: u64,
    /// Frames this stack does not use (error, remote, extended, FD), not recorded.
    pub foreign: u64,
}

/// `torus record --mcap FILE --can IFACE` on any bus (SocketCAN with the kernel's timestamps
/// on the mount, the in-memory hub in tests), until `stop` or `duration` (the bus's clock:
/// tokio's); progress on stderr.
pub async fn record_can<B: CanBus>(
    bus: &mut B,
    bridge: BridgeConfig,
    path: &std::path::Path,
    duration: Option<Duration>,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<CanRecordingReport> {
    use anyhow::Context;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut rec = CanRecording::new(McapRecorder::new(std::io::BufWriter::new(file))?, bridge);
    eprintln!("recording {} into {}", bus.name(), path.display());
    let mut report = CanRecordingReport::default();
    let deadline = super::after(duration);
    tokio::pin!(stop);
    tokio::pin!(deadline);
    let mut live = crate::live::LiveLine::stderr();
    let outcome: anyhow::Result<()> = loop {
        let got = tokio::select! {
            _ = &mut stop => break Ok(()),
            _ = &mut deadline => break Ok(()),
            got = bus.recv_stamped() => got,
        };
        let (frame, at) = match got {
            Ok(x) => x,
            Err(BusError::Lagged(n)) => {
                report.lost += n;
                continue;
            }
            Err(BusError::Foreign(_)) => {
                report.foreign += 1;
                continue;
            }
            Err(e) if e.is_fatal() => break Err(e.into()),
            Err(e) => {
                tracing::warn!("recording: {e}");
                continue;
            }
        };
        report.frames += 1;
        let ns = at
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        if let Err(e) = rec.on_frame(&frame, ns) {
            break Err(e.into());
        }
        if live.due() {
            live.show(&format!(
                "recording: {} frames, {} messages, {} lost",
                report.frames,
                rec.telemetry.recorder.report().messages,
                report.lost
            ));
        }
    };
    let outcome = outcome.and_then(|()| Ok(rec.on_end()?));
    let messages = rec.telemetry.recorder.report().messages;
    live.finish(&format!(
        "recorded: {} frames, {messages} messages, {} lost",
        report.frames, report.lost
    ));
    if let Err(e) = outcome {
        // Finishing may fail too (the disk is full): what was closed stays readable.
        let _ = rec.telemetry.recorder.finish();
        return Err(e.context(format!("{messages} messages were recorded before it")));
    }
    let (w, mut recording) = rec.telemetry.recorder.finish()?;
    recording.bytes = super::sync_file(w, path)?;
    report.recording = recording;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{BUILTIN, TorusConfig};
    use crate::recording::{load_replay, read_axes, read_messages, replay_can};
    use torus_nodes::bus::MemoryHub;
    use torus_nodes::system::RunningSystem;
    use torus_protocol::can::{AxisMask, SetpointMode};

    fn config() -> TorusConfig {
        TorusConfig::parse(BUILTIN, "shipped").expect("shipped config")
    }

    /// `frames` onto `bus` with the shipped node names, never interrupted.
    async fn replay<B: CanBus>(
        bus: &mut B,
        frames: &[(u64, RawFrame)],
        speed: f64,
        quiet: Duration,
    ) -> Result<crate::recording::ReplayReport, crate::recording::ReplayError> {
        let names = config().bus.nodes;
        replay_can(bus, &names, frames, speed, quiet, std::future::pending()).await
    }

    /// The stack on the in-memory hub, real-time SYNC on tokio's paused clock, both axes
    /// moving; recorded from the bus for `seconds`.
    async fn record_moving_stack(path: &std::path::Path, seconds: u64) -> CanRecordingReport {
        let cfg = config();
        let sys = RunningSystem::spawn(
            cfg.node_plan(false, None).expect("plan"),
            cfg.plant_sim().expect("plant").shared(),
        );
        let ids = cfg.bus.nodes;
        let mut tool = sys.tool(ids.tool).expect("tool");
        let mut bus = sys.attach().expect("bus");
        tool.enable(AxisMask::BOTH, Duration::from_secs(5))
            .await
            .expect("enabled");
        for (axis, value) in [(0, 2.0), (1, -1.0)] {
            tool.send(Message::Setpoint {
                node: ids.axis(axis).controller,
                mode: SetpointMode::Velocity,
                seq: 1,
                value,
            })
            .await;
        }
        let bridge = crate::remote::bridge_config(&cfg).expect("bridge config");
        let report = record_can(
            &mut bus,
            bridge,
            path,
            Some(Duration::from_secs(seconds)),
            std::future::pending(),
        )
        .await
        .expect("recorded");
        let _ = sys.shutdown().await;
        report
    }

    #[tokio::test(start_paused = true)]
    async fn a_bus_recording_holds_every_frame_and_the_telemetry_decoded() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bus.mcap");
        let report = record_moving_stack(&path, 3).await;
        assert_eq!(report.lost, 0, "{report:?}");
        let topics = &report.recording.topics;
        assert_eq!(topics[FRAMES_TOPIC], report.frames);
        // 100 Hz SYNC over 3 s: some 300 reports an axis (the bridge's telemetry_every).
        for axis in ["ascension", "declination"] {
            let n = topics[&format!("/axis/{axis}/state")];
            assert!((250..=310).contains(&n), "{axis}: {n} states");
        }
        assert!(topics["/mount/status"] >= 2, "{topics:?}");
        let bytes = std::fs::read(&path).expect("file");
        // The frames: every one a valid frame, times from the bus's clock (3 s of them).
        let content = load_replay(&bytes).expect("replayable");
        assert_eq!(content.frames.len() as u64, report.frames);
        let span = content.frames.last().expect("last").0 - content.frames[0].0;
        assert!((2.9e9..=3.0e9).contains(&(span as f64)), "{span} ns");
        let mut sync_text = 0;
        read_messages(&bytes, &mut |m| {
            if m.topic == FRAMES_TOPIC && m.data.windows(6).any(|w| w == b"\"Sync ") {
                sync_text += 1;
            }
        })
        .expect("read");
        assert!(
            sync_text >= 290,
            "decoded frames name their message: {sync_text}"
        );
        // The telemetry: both axes moving as commanded.
        let axes = read_axes(&bytes).expect("axes");
        let last = |i: usize| axes.axes[i].states.last().expect("states").clone();
        assert!((last(0).velocity_deg_s - 2.0).abs() < 0.2, "{:?}", last(0));
        assert!((last(1).velocity_deg_s + 1.0).abs() < 0.2, "{:?}", last(1));
    }

    #[tokio::test(start_paused = true)]
    async fn a_replay_onto_a_quiet_bus_reproduces_the_recorded_telemetry() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bus.mcap");
        record_moving_stack(&path, 2).await;
        let bytes = std::fs::read(&path).expect("file");
        let content = load_replay(&bytes).expect("replayable");
        let recorded = read_axes(&bytes).expect("axes");

        // Onto a fresh hub, with a recorder listening: the same telemetry comes out.
        let cfg = config();
        let hub = MemoryHub::new(8192);
        let mut player = hub.attach();
        let mut listener = hub.attach();
        let again = dir.path().join("again.mcap");
        let bridge = crate::remote::bridge_config(&cfg).expect("bridge config");
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let recorder = tokio::spawn({
            let again = again.clone();
            async move {
                record_can(&mut listener, bridge, &again, None, async {
                    let _ = stop_rx.await;
                })
                .await
            }
        });
        let played = replay(&mut player, &content.frames, 1.0, Duration::from_secs(1))
            .await
            .expect("replayed");
        assert_eq!(played.sent, content.frames.len() as u64);
        assert!(!played.interrupted);
        // The paused clock moves on only once every task is idle: after this, the recorder has
        // read everything that was sent.
        tokio::time::sleep(Duration::from_millis(10)).await;
        let _ = stop_tx.send(());
        let rerecorded = recorder.await.expect("task").expect("recorded");
        assert_eq!(rerecorded.frames, played.sent);
        let replayed = read_axes(&std::fs::read(&again).expect("file")).expect("axes");
        for i in 0..2 {
            assert_eq!(replayed.axes[i], recorded.axes[i], "axis {i}");
        }
        // Paced as recorded: 2 s of frames took 2 s (of tokio's clock) after the quiet second.
        assert!((played.span_s - 2.0).abs() < 0.02, "{played:?}");
    }

    #[tokio::test(start_paused = true)]
    async fn a_replay_among_live_nodes_is_refused_and_stops_when_one_appears() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("bus.mcap");
        record_moving_stack(&path, 1).await;
        let content = load_replay(&std::fs::read(&path).expect("file")).expect("replayable");
        let cfg = config();

        // A running stack on the bus: refused before a frame is sent.
        let sys = RunningSystem::spawn(
            cfg.node_plan(false, None).expect("plan"),
            cfg.plant_sim().expect("plant").shared(),
        );
        let mut player = sys.attach().expect("bus");
        let e = replay(&mut player, &content.frames, 1.0, Duration::from_secs(2))
            .await
            .expect_err("live nodes");
        let text = e.to_string();
        assert!(text.contains("a live node is on memory"), "{text}");
        let _ = sys.shutdown().await;

        // A quiet bus where a node speaks up mid-replay: the replay stops there.
        let hub = MemoryHub::new(8192);
        let mut player = hub.attach();
        let mut node = hub.attach();
        let intruder = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(1500)).await;
            // Any frame of node 5's (its heartbeat's id).
            let f = RawFrame::new(5 << 5 | 0x03, &[0; 8]).expect("frame");
            node.send(f).await.expect("send");
            node
        });
        let e = replay(&mut player, &content.frames, 1.0, Duration::from_secs(1))
            .await
            .expect_err("a node appeared");
        assert!(e.to_string().contains("from node 5"), "{e}");
        let _ = intruder.await;

        // Nothing to put on a bus in a Zenoh recording; a nonsense speed.
        let e = replay(&mut player, &[], 1.0, Duration::ZERO)
            .await
            .expect_err("no frames");
        assert!(e.to_string().contains("--zenoh"), "{e}");
        let e = replay(&mut player, &content.frames, 0.0, Duration::ZERO)
            .await
            .expect_err("speed");
        assert!(e.to_string().contains("--speed"), "{e}");
    }
}
