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

use super::{McapRecorder, Progress, RecordingError, RecordingReport, ZenohRecording, ZenohTopic};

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
/// tokio's); how far it has got to `progress`.
pub async fn record_can<B: CanBus>(
    bus: &mut B,
    bridge: BridgeConfig,
    path: &std::path::Path,
    duration: Option<Duration>,
    stop: impl std::future::Future<Output = ()>,
    progress: &mut dyn Progress,
) -> anyhow::Result<CanRecordingReport> {
    use anyhow::Context;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut rec = CanRecording::new(McapRecorder::new(std::io::BufWriter::new(file))?, bridge);
    let mut report = CanRecordingReport::default();
    let deadline = super::after(duration);
    tokio::pin!(stop);
    tokio::pin!(deadline);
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
        if progress.due() {
            progress.show(&format!(
                "recording: {} frames, {} messages, {} lost",
                report.frames,
                rec.telemetry.recorder.report().messages,
                report.lost
            ));
        }
    };
    let outcome = outcome.and_then(|()| Ok(rec.on_end()?));
    let messages = rec.telemetry.recorder.report().messages;
    progress.finish(&format!(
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
