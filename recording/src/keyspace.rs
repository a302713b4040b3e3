//! Recording the bridge's key space (`torus record --mcap FILE --zenoh ENDPOINT`): what each
//! key carries and how its payloads go into the recording. The session is the caller's.

use std::io::{Seek, Write};

use serde_json::{Value, json};
use torus_protocol::remote::{
    AxisStateMsg, MountStatusMsg, NodeTimingMsg, Payload, RemoteError, TelescopeSettingsMsg,
    TelescopeStatusMsg,
};

use super::{AXES, McapRecorder, RecordingError};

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
