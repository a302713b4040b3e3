//! Recording the bridge's key space: `torus record --mcap FILE --zenoh ENDPOINT`.

use std::io::{Seek, Write};

use serde_json::{Value, json};
use torus_protocol::remote::{
    AxisStateMsg, MountStatusMsg, NodeTimingMsg, Payload, RemoteError, TelescopeSettingsMsg,
    TelescopeStatusMsg,
};

use super::{AXES, McapRecorder, RecordingError, RecordingReport, unix_ns};

/// What a Zenoh key carries, and where it goes in the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohTopic {
    AxisState,
    MountStatus,
    TelescopeStatus,
    TelescopeSettings,
    NodeTiming,
}

impl ZenohTopic {
    pub const ALL: [ZenohTopic; 5] = [
        ZenohTopic::AxisState,
        ZenohTopic::MountStatus,
        ZenohTopic::TelescopeStatus,
        ZenohTopic::TelescopeSettings,
        ZenohTopic::NodeTiming,
    ];

    /// The key expression under the bridge's prefix.
    pub fn key(self, prefix: &str) -> String {
        let k = match self {
            ZenohTopic::AxisState => "axis/*/state",
            ZenohTopic::MountStatus => "mount/status",
            ZenohTopic::TelescopeStatus => "mount/telescope/status",
            ZenohTopic::TelescopeSettings => "mount/telescope/settings",
            ZenohTopic::NodeTiming => "node/*/timing",
        };
        format!("{prefix}/{k}")
    }
}

/// The bridge's statuses and telemetry into a recording: each payload decoded (and refused
/// if it does not), to its topic; refusals, the mount's and the bridge's, to `/refusals` as
/// they appear.
pub struct ZenohRecording<W: Write + Seek> {
    pub recorder: McapRecorder<W>,
    last_mount_refusal: String,
    last_bridge_rejection: String,
}

impl<W: Write + Seek> ZenohRecording<W> {
    pub fn new(recorder: McapRecorder<W>) -> Self {
        Self {
            recorder,
            last_mount_refusal: String::new(),
            last_bridge_rejection: String::new(),
        }
    }

    /// One payload from `topic`'s key at `time_ns`.
    pub fn on_payload(
        &mut self,
        topic: ZenohTopic,
        payload: &[u8],
        time_ns: u64,
    ) -> Result<(), RecordingError> {
        let decoded = self.decode(topic, payload);
        let (name, schema, value) = match decoded {
            Ok(x) => x,
            Err(e) => {
                tracing::warn!("recording: {e}");
                self.recorder.malformed();
                return Ok(());
            }
        };
        self.recorder.record(&name, schema, &value, time_ns)?;
        let refusal = match topic {
            ZenohTopic::TelescopeStatus => {
                let reason = if value["refusal"] != 0 {
                    value["reason"].as_str().unwrap_or("").to_string()
                } else {
                    String::new()
                };
                changed(&mut self.last_mount_refusal, reason).map(|r| ("mount", r))
            }
            ZenohTopic::MountStatus => {
                let reason = value["last_rejection"].as_str().unwrap_or("").to_string();
                changed(&mut self.last_bridge_rejection, reason).map(|r| ("bridge", r))
            }
            _ => None,
        };
        if let Some((by, reason)) = refusal {
            let v = json!({"by": by, "reason": reason, "time_s": value["time_s"]});
            self.recorder
                .record("/refusals", "torus.Refusal", &v, time_ns)?;
        }
        Ok(())
    }

    fn decode(
        &self,
        topic: ZenohTopic,
        payload: &[u8],
    ) -> Result<(String, &'static str, Value), RemoteError> {
        let json = |v: Result<Value, serde_json::Error>, what: &'static str| {
            v.map_err(|e| RemoteError::Invalid {
                what,
                reason: e.to_string(),
            })
        };
        Ok(match topic {
            ZenohTopic::AxisState => {
                let m = AxisStateMsg::decode(payload)?;
                let name = format!("/axis/{}/state", AXES[usize::from(m.axis.min(1))]);
                let mut v = json(serde_json::to_value(&m), "AxisStateMsg")?;
                v["fault_words"] = json!(m.fault_words());
                (name, "torus.AxisState", v)
            }
            ZenohTopic::MountStatus => {
                let m = MountStatusMsg::decode(payload)?;
                let v = json(serde_json::to_value(&m), "MountStatusMsg")?;
                ("/mount/status".into(), "torus.MountStatus", v)
            }
            ZenohTopic::TelescopeStatus => {
                let m = TelescopeStatusMsg::decode(payload)?;
                let v = json(serde_json::to_value(&m), "TelescopeStatusMsg")?;
                ("/telescope/status".into(), "torus.TelescopeStatus", v)
            }
            ZenohTopic::TelescopeSettings => {
                let m = TelescopeSettingsMsg::decode(payload)?;
                let v = json(serde_json::to_value(&m), "TelescopeSettingsMsg")?;
                ("/telescope/settings".into(), "torus.TelescopeSettings", v)
            }
            ZenohTopic::NodeTiming => {
                let m = NodeTimingMsg::decode(payload)?;
                let v = json(serde_json::to_value(&m), "NodeTimingMsg")?;
                (format!("/node/{}/timing", m.name), "torus.NodeTiming", v)
            }
        })
    }
}

/// `Some(new)` if it differs from what was held (then held), a new non-empty reason.
fn changed(held: &mut String, new: String) -> Option<String> {
    if *held == new {
        return None;
    }
    held.clone_from(&new);
    (!new.is_empty()).then_some(new)
}

/// `torus record --mcap FILE --zenoh ENDPOINT`: the bridge's telemetry, statuses and
/// refusals into `path` until `stop` or `duration`; progress on stderr (in place on a
/// terminal, a line a second otherwise).
pub async fn record_zenoh(
    o: &crate::remote::ClientOptions,
    path: &std::path::Path,
    duration: Option<std::time::Duration>,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<RecordingReport> {
    use anyhow::Context;
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut rec = ZenohRecording::new(McapRecorder::new(std::io::BufWriter::new(file))?);
    let session = crate::remote::client_session(o).await?;
    let mut subs = Vec::new();
    for topic in ZenohTopic::ALL {
        let key = topic.key(&o.prefix);
        let sub = session
            .declare_subscriber(&key)
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        subs.push((topic, sub));
    }
    eprintln!("recording {} into {}", o.prefix, path.display());
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(ZenohTopic, Vec<u8>)>(4096);
    let mut forwarders = Vec::new();
    for (topic, sub) in subs {
        let tx = tx.clone();
        forwarders.push(tokio::spawn(async move {
            while let Ok(sample) = sub.recv_async().await {
                if tx
                    .send((topic, sample.payload().to_bytes().into_owned()))
                    .await
                    .is_err()
                {
                    return;
                }
            }
        }));
    }
    drop(tx);
    let deadline = super::after(duration);
    tokio::pin!(stop);
    tokio::pin!(deadline);
    let mut live = crate::live::LiveLine::stderr();
    let outcome: anyhow::Result<()> = loop {
        tokio::select! {
            _ = &mut stop => break Ok(()),
            _ = &mut deadline => break Ok(()),
            got = rx.recv() => {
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
    for f in forwarders {
        f.abort();
    }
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
    report.bytes = super::sync_file(w, path)?;
    let _ = session.close().await;
    Ok(report)
}
