//! `torus replay FILE`: a recording played back, at its own pace (or `--speed` times it), onto
//! a CAN bus (its raw frames, so the nodes' traffic re-lives for `torus can dump`, a bridge,
//! the dashboard) or into Zenoh under a replay prefix (its telemetry, for the dashboard and
//! any subscriber).
//!
//! A replay must never pass for the telescope: onto a bus it starts only when no node is heard
//! there for a while, and stops the moment one is (a replay among live nodes would be an
//! impostor: a second encoder, a second controller); into Zenoh it goes under its own prefix,
//! which the bridge's subscribers never match.

use std::time::Duration;

use torus_nodes::bus::{BusError, CanBus};
use torus_protocol::RawFrame;
use torus_protocol::remote::{
    AxisStateMsg, MountStatusMsg, Payload, TelescopeSettingsMsg, TelescopeStatusMsg,
};

use super::{AXES, FRAMES_TOPIC, Progress, RecordingError, read_messages};

/// What a recording holds to be replayed, checked before anything is sent.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Replayable {
    /// The raw frames (a CAN recording), with their arrival times (Unix ns).
    pub frames: Vec<(u64, RawFrame)>,
    /// The telemetry: time (Unix ns), key under the prefix (`axis/ascension/state`), the
    /// payload as the bridge publishes it.
    pub telemetry: Vec<(u64, String, Vec<u8>)>,
    /// Messages that did not read as what their channel carries (not replayed).
    pub bad: u64,
    /// Messages of channels that are not replayed (refusals; the bridge's own derivations).
    pub other: u64,
    pub truncated: bool,
}

/// What a replay did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ReplayReport {
    pub sent: u64,
    /// The recording's span that was played, s (of its own time).
    pub played_s: f64,
    pub span_s: f64,
    pub speed: f64,
    /// Stopped early (Ctrl-C) rather than at the recording's end.
    pub interrupted: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(
        "a live node is on {bus}: heard {heard} from {who} — replaying among live nodes would impersonate them (stop the stack, or replay into Zenoh with --zenoh)"
    )]
    LiveBus {
        bus: String,
        heard: String,
        who: String,
    },
    #[error(
        "the recording holds no raw CAN frames (recorded from Zenoh): replay it into Zenoh with --zenoh"
    )]
    NoFrames,
    #[error("the recording holds no telemetry to publish")]
    NoTelemetry,
    #[error("--speed {0}: a positive factor (1 = as recorded)")]
    Speed(f64),
    #[error(transparent)]
    Recording(#[from] RecordingError),
    #[error("the bus: {0}")]
    Bus(#[from] BusError),
}

/// The replayable content of a recording. Every message is checked as a gateway checks a
/// payload: a frame must be a valid classic frame, a telemetry message must decode and pass
/// its checks.
pub fn load_replay(bytes: &[u8]) -> Result<Replayable, RecordingError> {
    let mut out = Replayable::default();
    let axis_topics = AXES.map(|a| format!("/axis/{a}/state"));
    let summary = read_messages(bytes, &mut |m| {
        let t = m.log_time_ns;
        if m.topic == FRAMES_TOPIC {
            match frame_of(m.data) {
                Some(f) => out.frames.push((t, f)),
                None => out.bad += 1,
            }
            return;
        }
        let decoded: Option<Option<(String, Vec<u8>)>> = if let Some(i) =
            axis_topics.iter().position(|a| a == m.topic)
        {
            Some(
                checked::<AxisStateMsg>(m.data)
                    .filter(|s| usize::from(s.axis) == i)
                    .map(|s| (format!("axis/{}/state", AXES[i]), s.encode())),
            )
        } else {
            match m.topic {
                "/mount/status" => Some(
                    checked::<MountStatusMsg>(m.data).map(|s| ("mount/status".into(), s.encode())),
                ),
                "/telescope/status" => Some(
                    checked::<TelescopeStatusMsg>(m.data)
                        .map(|s| ("mount/telescope/status".into(), s.encode())),
                ),
                "/telescope/settings" => Some(
                    checked::<TelescopeSettingsMsg>(m.data)
                        .map(|s| ("mount/telescope/settings".into(), s.encode())),
                ),
                _ => None,
            }
        };
        match decoded {
            Some(Some((key, payload))) => out.telemetry.push((t, key, payload)),
            Some(None) => out.bad += 1,
            None => out.other += 1,
        }
    })?;
    out.bad += summary.orphans;
    out.truncated = summary.truncated;
    Ok(out)
}

/// A message's JSON, if it reads as a `T` that passes its checks.
fn checked<T: Payload + serde::de::DeserializeOwned>(data: &[u8]) -> Option<T> {
    serde_json::from_slice::<T>(data)
        .ok()
        .filter(|m| m.check().is_ok())
}

/// A `/can/frames` message's frame: an 11-bit id and at most 8 bytes.
fn frame_of(data: &[u8]) -> Option<RawFrame> {
    #[derive(serde::Deserialize)]
    struct Frame {
        id: u16,
        data: Vec<u8>,
    }
    let f: Frame = serde_json::from_slice(data).ok()?;
    RawFrame::new(f.id, &f.data).ok()
}

fn check_speed(speed: f64) -> Result<(), ReplayError> {
    if speed.is_finite() && speed > 0.0 {
        Ok(())
    } else {
        Err(ReplayError::Speed(speed))
    }
}

/// When the item recorded at `t` (ns) is due, `speed` times as fast, from `start`.
fn due(start: tokio::time::Instant, t0: u64, t: u64, speed: f64) -> tokio::time::Instant {
    start + Duration::from_secs_f64(t.saturating_sub(t0) as f64 * 1e-9 / speed)
}

/// Who sent `frame`, for a message.
fn sender(frame: &RawFrame, names: &torus_protocol::nodes::NodeIds) -> String {
    let n = frame.node();
    match names.name_of(n) {
        Some(name) => format!("node {n} ({name})"),
        None => format!("node {n}"),
    }
}

/// Play `frames` onto `bus`: first `quiet` listening (a frame heard: refused), then each frame
/// at its time, stopping if any frame not ours is heard (a node came up), or on `stop`.
pub async fn replay_can<B: CanBus>(
    bus: &mut B,
    names: &torus_protocol::nodes::NodeIds,
    frames: &[(u64, RawFrame)],
    speed: f64,
    quiet: Duration,
    stop: impl std::future::Future<Output = ()>,
    progress: &mut dyn Progress,
) -> Result<ReplayReport, ReplayError> {
    check_speed(speed)?;
    let (Some(first), Some(last)) = (frames.first(), frames.last()) else {
        return Err(ReplayError::NoFrames);
    };
    let live = |bus: &B, heard: Result<RawFrame, BusError>| match heard {
        Ok(frame) => ReplayError::LiveBus {
            bus: bus.name(),
            heard: format!("frame {frame}"),
            who: sender(&frame, names),
        },
        Err(BusError::Foreign(what)) => ReplayError::LiveBus {
            bus: bus.name(),
            heard: what,
            who: "a sender this stack does not know".into(),
        },
        Err(e) => e.into(),
    };
    tokio::pin!(stop);
    // Is anybody there?
    tokio::select! {
        heard = bus.recv() => return Err(live(bus, heard)),
        _ = tokio::time::sleep(quiet) => {}
        _ = &mut stop => return Ok(ReplayReport { speed, interrupted: true, ..Default::default() }),
    }
    let t0 = first.0;
    let mut report = ReplayReport {
        speed,
        span_s: last.0.saturating_sub(t0) as f64 * 1e-9,
        ..Default::default()
    };
    let start = tokio::time::Instant::now();
    let mut progress = Played {
        out: progress,
        span_s: report.span_s,
    };
    for (t, frame) in frames {
        tokio::select! {
            biased;
            _ = &mut stop => {
                report.interrupted = true;
                break;
            }
            heard = bus.recv() => return Err(live(bus, heard)),
            _ = tokio::time::sleep_until(due(start, t0, *t, speed)) => {}
        }
        bus.send(*frame).await?;
        report.sent += 1;
        report.played_s = t.saturating_sub(t0) as f64 * 1e-9;
        progress.show(report.played_s, report.sent);
    }
    progress.finish(report.played_s, report.sent);
    Ok(report)
}

/// Publish `telemetry` with `put` (a key under the replay prefix, a payload), each at its time.
pub async fn replay_telemetry<F, Fut>(
    telemetry: &[(u64, String, Vec<u8>)],
    speed: f64,
    mut put: F,
    stop: impl std::future::Future<Output = ()>,
    progress: &mut dyn Progress,
) -> anyhow::Result<ReplayReport>
where
    F: FnMut(&str, &[u8]) -> Fut,
    Fut: std::future::Future<Output = anyhow::Result<()>>,
{
    check_speed(speed)?;
    let (Some(first), Some(last)) = (telemetry.first(), telemetry.last()) else {
        return Err(ReplayError::NoTelemetry.into());
    };
    let t0 = first.0;
    let mut report = ReplayReport {
        speed,
        span_s: last.0.saturating_sub(t0) as f64 * 1e-9,
        ..Default::default()
    };
    tokio::pin!(stop);
    let start = tokio::time::Instant::now();
    let mut progress = Played {
        out: progress,
        span_s: report.span_s,
    };
    for (t, key, payload) in telemetry {
        tokio::select! {
            biased;
            _ = &mut stop => {
                report.interrupted = true;
                break;
            }
            _ = tokio::time::sleep_until(due(start, t0, *t, speed)) => {}
        }
        put(key, payload).await?;
        report.sent += 1;
        report.played_s = t.saturating_sub(t0) as f64 * 1e-9;
        progress.show(report.played_s, report.sent);
    }
    progress.finish(report.played_s, report.sent);
    Ok(report)
}

/// How far a replay has got, as a line.
struct Played<'a> {
    out: &'a mut dyn Progress,
    span_s: f64,
}

impl Played<'_> {
    fn show(&mut self, at_s: f64, sent: u64) {
        if self.out.due() {
            self.out.show(&format!(
                "replaying: {at_s:.1} of {:.1} s, {sent} sent",
                self.span_s
            ));
        }
    }

    fn finish(&mut self, at_s: f64, sent: u64) {
        self.out.finish(&format!(
            "replayed: {at_s:.1} of {:.1} s, {sent} sent",
            self.span_s
        ));
    }
}
