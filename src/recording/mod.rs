//! Recordings in MCAP (<https://mcap.dev>), for Foxglove: one channel per topic, JSON messages
//! with a JSON schema each (Foxglove plots their fields directly), in zstd-compressed chunks.
//!
//! A clean file whatever happens:
//! * Ctrl-C (or the duration running out) finishes the file: the last chunk, the summary and
//!   the indexes, the footer.
//! * The current chunk is closed every [`FLUSH_EVERY_NS`]: a recording cut off by a crash, a
//!   power cut or a full disk is readable up to its last closed chunk by any MCAP reader that
//!   reads linearly (Foxglove does; `mcap recover` restores its index).
//! * A write error (a full disk) stops the recording with the error and what was kept; it
//!   never panics and never goes on writing after a failed write.
//!
//! [`ZenohRecording`] fills one from the bridge's key space; every payload is decoded and
//! checked as the gateways check it, and one that does not decode is counted, not recorded.

use std::collections::BTreeMap;
use std::io::{Seek, Write};

use serde_json::{Value, json};
use torus_protocol::remote::{
    AxisStateMsg, MountStatusMsg, Payload, RemoteError, TelescopeSettingsMsg, TelescopeStatusMsg,
};

/// How often the current chunk is closed (mount time of recording, ns).
pub const FLUSH_EVERY_NS: u64 = 1_000_000_000;
/// Chunks close at this size too (zstd does well on a few hundred kB of similar JSON).
const CHUNK_BYTES: u64 = 512 * 1024;

#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("writing the recording: {0} (the file is readable up to its last closed chunk)")]
    Write(#[from] mcap::McapError),
    #[error("{topic}: {value} is not a JSON object")]
    NotAnObject { topic: String, value: String },
    #[error("reading the recording: {0}")]
    Read(mcap::McapError),
    #[error("reading the recording: {0}")]
    Damaged(String),
    #[error(
        "the recording holds no axis telemetry (/axis/ascension/state, /axis/declination/state)"
    )]
    NoAxes,
}

/// What a recording holds, for the command's report.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct RecordingReport {
    pub messages: u64,
    /// Messages per topic.
    pub topics: BTreeMap<String, u64>,
    /// Payloads that did not decode (never recorded).
    pub malformed: u64,
    /// The file's size once finished, bytes.
    pub bytes: u64,
}

/// A JSON schema of one message, from its JSON form: every field with its JSON type. Built
/// from the first message of a topic, so it always says what the messages hold.
pub fn json_schema(title: &str, value: &Value) -> Value {
    fn of(v: &Value) -> Value {
        match v {
            Value::Null => json!({}),
            Value::Bool(_) => json!({"type": "boolean"}),
            Value::Number(n) if n.is_f64() => json!({"type": "number"}),
            Value::Number(_) => json!({"type": "integer"}),
            Value::String(_) => json!({"type": "string"}),
            Value::Array(a) => match a.first() {
                Some(first) => json!({"type": "array", "items": of(first)}),
                None => json!({"type": "array"}),
            },
            Value::Object(o) => {
                let props: serde_json::Map<String, Value> =
                    o.iter().map(|(k, v)| (k.clone(), of(v))).collect();
                json!({"type": "object", "properties": props})
            }
        }
    }
    let mut s = of(value);
    if let Value::Object(o) = &mut s {
        o.insert("title".into(), json!(title));
        o.insert(
            "$schema".into(),
            json!("https://json-schema.org/draft/2020-12/schema"),
        );
    }
    s
}

pub struct McapRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: BTreeMap<String, u16>,
    report: RecordingReport,
    last_flush_ns: Option<u64>,
}

impl<W: Write + Seek> McapRecorder<W> {
    pub fn new(w: W) -> Result<Self, RecordingError> {
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .profile("")
            .library(concat!("torus ", env!("CARGO_PKG_VERSION")))
            .create(w)?;
        Ok(Self {
            writer,
            channels: BTreeMap::new(),
            report: RecordingReport::default(),
            last_flush_ns: None,
        })
    }

    /// One message on `topic` (a channel, added with its schema on first use) at `time_ns`
    /// (Unix ns: Foxglove's timeline).
    pub fn record(
        &mut self,
        topic: &str,
        schema: &str,
        value: &Value,
        time_ns: u64,
    ) -> Result<(), RecordingError> {
        if !value.is_object() {
            return Err(RecordingError::NotAnObject {
                topic: topic.into(),
                value: value.to_string(),
            });
        }
        let channel = match self.channels.get(topic) {
            Some(c) => *c,
            None => {
                let schema_json = json_schema(schema, value).to_string();
                let sid = self
                    .writer
                    .add_schema(schema, "jsonschema", schema_json.as_bytes())?;
                let c = self
                    .writer
                    .add_channel(sid, topic, "json", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), c);
                c
            }
        };
        let data = value.to_string();
        let sequence = *self.report.topics.get(topic).unwrap_or(&0) as u32;
        self.writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence,
                log_time: time_ns,
                publish_time: time_ns,
            },
            data.as_bytes(),
        )?;
        self.report.messages += 1;
        *self.report.topics.entry(topic.to_string()).or_insert(0) += 1;
        match self.last_flush_ns {
            None => self.last_flush_ns = Some(time_ns),
            Some(t) if time_ns.saturating_sub(t) >= FLUSH_EVERY_NS => {
                self.writer.flush()?;
                self.last_flush_ns = Some(time_ns);
            }
            Some(_) => {}
        }
        Ok(())
    }

    pub fn malformed(&mut self) {
        self.report.malformed += 1;
    }

    pub fn report(&self) -> &RecordingReport {
        &self.report
    }

    /// Close the file: last chunk, summary, indexes, footer. The writer back, for its size.
    pub fn finish(mut self) -> Result<(W, RecordingReport), RecordingError> {
        self.writer.finish()?;
        let report = std::mem::take(&mut self.report);
        Ok((self.writer.into_inner(), report))
    }
}

/// What a Zenoh key carries, and where it goes in the recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohTopic {
    AxisState,
    MountStatus,
    TelescopeStatus,
    TelescopeSettings,
}

impl ZenohTopic {
    pub const ALL: [ZenohTopic; 4] = [
        ZenohTopic::AxisState,
        ZenohTopic::MountStatus,
        ZenohTopic::TelescopeStatus,
        ZenohTopic::TelescopeSettings,
    ];

    /// The key expression under the bridge's prefix.
    pub fn key(self, prefix: &str) -> String {
        let k = match self {
            ZenohTopic::AxisState => "axis/*/state",
            ZenohTopic::MountStatus => "mount/status",
            ZenohTopic::TelescopeStatus => "mount/telescope/status",
            ZenohTopic::TelescopeSettings => "mount/telescope/settings",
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

const AXES: [&str; 2] = ["ascension", "declination"];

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
    let deadline = async {
        match duration {
            Some(d) => tokio::time::sleep(d).await,
            None => std::future::pending().await,
        }
    };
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
    let file = w
        .into_inner()
        .map_err(|e| anyhow::anyhow!("flushing {}: {}", path.display(), e.error()))?;
    file.sync_all()
        .with_context(|| format!("syncing {}", path.display()))?;
    report.bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    let _ = session.close().await;
    Ok(report)
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// One axis's telemetry as recorded, in the order it was recorded.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AxisTrace {
    pub states: Vec<AxisStateMsg>,
}

/// Both axes' telemetry read back from a recording.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordedAxes {
    /// Ascension, declination.
    pub axes: [AxisTrace; 2],
    /// Messages on other channels (statuses, settings, refusals).
    pub other: u64,
    /// Axis messages that did not read as an axis state of their channel's axis (skipped).
    pub bad: u64,
    /// The file ends mid-record (cut short): what came before was read.
    pub truncated: bool,
}

/// The longest record a recording may hold, bytes (a message, a chunk, compressed or not).
/// Ours close a chunk at [`CHUNK_BYTES`]; this bounds what a damaged or hostile file can make
/// the reader allocate.
pub const MAX_RECORD_BYTES: usize = 16 * 1024 * 1024;

/// The axis telemetry of an MCAP recording (`torus record --mcap`). A file cut short (a crash,
/// a full disk) reads up to its last whole record (`truncated`); each message is checked as
/// the gateways check a payload, and one that fails is counted and skipped.
///
/// The framing is walked here rather than by mcap's readers, which take the lengths a file
/// states on trust (a damaged file made them allocate a terabyte, or loop for ever): every
/// length is checked against the bytes there are, and a chunk decompresses to at most
/// [`MAX_RECORD_BYTES`].
pub fn read_axes(bytes: &[u8]) -> Result<RecordedAxes, RecordingError> {
    let bad = |why: &str| RecordingError::Damaged(why.to_string());
    let body = bytes
        .strip_prefix(mcap::MAGIC)
        .ok_or_else(|| bad("no MCAP magic at the start"))?;
    let mut out = RecordedAxes::default();
    let mut channels: BTreeMap<u16, Option<usize>> = BTreeMap::new();
    let whole = walk_records(body, &mut |opcode, data| {
        on_record(opcode, data, &mut channels, &mut out, 0)
    })?;
    out.truncated = !whole;
    if out.axes.iter().all(|a| a.states.is_empty()) {
        return Err(RecordingError::NoAxes);
    }
    Ok(out)
}

/// What is done with each record: its opcode and body.
type OnRecord<'a> = dyn FnMut(u8, &[u8]) -> Result<(), RecordingError> + 'a;

/// Call `each` with every whole `[opcode u8][length u64][body]` record in `bytes`; whether the
/// last one was whole (the file was not cut short).
fn walk_records(mut bytes: &[u8], each: &mut OnRecord<'_>) -> Result<bool, RecordingError> {
    while !bytes.is_empty() {
        if bytes == mcap::MAGIC || bytes.len() < 9 {
            return Ok(bytes == mcap::MAGIC);
        }
        let opcode = bytes[0];
        let mut len = [0u8; 8];
        len.copy_from_slice(&bytes[1..9]);
        let len = u64::from_le_bytes(len);
        let Some(data) = usize::try_from(len).ok().and_then(|l| bytes.get(9..9 + l)) else {
            return Ok(false);
        };
        each(opcode, data)?;
        bytes = &bytes[9 + data.len()..];
    }
    Ok(true)
}

fn on_record(
    opcode: u8,
    data: &[u8],
    channels: &mut BTreeMap<u16, Option<usize>>,
    out: &mut RecordedAxes,
    depth: u8,
) -> Result<(), RecordingError> {
    use mcap::records::{Record, op};
    match opcode {
        op::CHUNK if depth == 0 => {
            let records = chunk_records(data)?;
            walk_records(&records, &mut |o, d| on_record(o, d, channels, out, 1))?;
        }
        op::CHANNEL | op::MESSAGE => {
            match mcap::parse_record(opcode, data).map_err(RecordingError::Read)? {
                Record::Channel(c) => {
                    let axis = AXES
                        .iter()
                        .position(|a| c.topic == format!("/axis/{a}/state"));
                    channels.insert(c.id, axis);
                }
                Record::Message { header, data } => match channels.get(&header.channel_id) {
                    Some(Some(i)) => match serde_json::from_slice::<AxisStateMsg>(&data) {
                        Ok(a) if a.check().is_ok() && usize::from(a.axis) == *i => {
                            out.axes[*i].states.push(a)
                        }
                        _ => out.bad += 1,
                    },
                    Some(None) => out.other += 1,
                    // A message before its channel: not a valid recording's.
                    None => out.bad += 1,
                },
                _ => {}
            }
        }
        _ => {}
    }
    Ok(())
}

/// A chunk's records, decompressed (zstd or none) to at most [`MAX_RECORD_BYTES`].
fn chunk_records(data: &[u8]) -> Result<Vec<u8>, RecordingError> {
    let bad = |why: String| RecordingError::Damaged(format!("a chunk: {why}"));
    let u64_at = |at: usize| -> Result<u64, RecordingError> {
        let b = data
            .get(at..at + 8)
            .ok_or_else(|| bad("cut short".into()))?;
        let mut x = [0u8; 8];
        x.copy_from_slice(b);
        Ok(u64::from_le_bytes(x))
    };
    // start, end (u64 each), uncompressed size (u64), crc (u32), compression (u32 + text),
    // records' length (u64), records.
    let uncompressed = u64_at(16)?;
    let name_len = data
        .get(28..32)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
        .ok_or_else(|| bad("cut short".into()))?;
    let compression = data
        .get(32..32usize.saturating_add(name_len))
        .ok_or_else(|| bad("cut short".into()))?;
    let at = 32 + name_len;
    let records_len = u64_at(at)?;
    let records = usize::try_from(records_len)
        .ok()
        .and_then(|l| data.get(at + 8..at + 8 + l))
        .ok_or_else(|| {
            bad(format!(
                "{records_len} bytes of records stated, fewer there"
            ))
        })?;
    let uncompressed = usize::try_from(uncompressed)
        .ok()
        .filter(|u| *u <= MAX_RECORD_BYTES)
        .ok_or_else(|| {
            bad(format!(
                "{uncompressed} bytes uncompressed: more than {MAX_RECORD_BYTES}"
            ))
        })?;
    match compression {
        b"" => Ok(records.to_vec()),
        b"zstd" => {
            zstd::bulk::decompress(records, uncompressed).map_err(|e| bad(format!("zstd: {e}")))
        }
        other => Err(bad(format!(
            "compression {:?} (only zstd and none are read)",
            String::from_utf8_lossy(other)
        ))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;
    use torus_protocol::remote::VERSION;

    fn axis(axis: u8, t: f64, position: f32) -> Vec<u8> {
        AxisStateMsg {
            version: VERSION,
            axis,
            time_s: t,
            mode: 1,
            state: 1,
            setpoint: 1.0,
            position_deg: position,
            velocity_deg_s: 1.0,
            command_hz: 1000.0,
            faults: 0,
        }
        .encode()
    }

    fn messages(bytes: &[u8]) -> Vec<(String, Value)> {
        mcap::MessageStream::new_with_options(bytes, mcap::read::Options::IgnoreEndMagic.into())
            .expect("an MCAP file")
            .map_while(Result::ok)
            .map(|m| {
                (
                    m.channel.topic.clone(),
                    serde_json::from_slice(&m.data).expect("JSON"),
                )
            })
            .collect()
    }

    #[test]
    fn a_recording_reads_back_with_its_channels_schemas_and_values() {
        let mut r = ZenohRecording::new(McapRecorder::new(Cursor::new(Vec::new())).expect("new"));
        for k in 0..300u32 {
            let t = f64::from(k) * 0.01;
            let ns = 1_800_000_000_000_000_000 + u64::from(k) * 10_000_000;
            r.on_payload(ZenohTopic::AxisState, &axis(0, t, t as f32), ns)
                .expect("record");
            r.on_payload(ZenohTopic::AxisState, &axis(1, t, -(t as f32)), ns)
                .expect("record");
        }
        // Garbage is counted, not recorded.
        r.on_payload(ZenohTopic::MountStatus, b"\x03garbage", 0)
            .expect("skipped");
        let (cursor, report) = r.recorder.finish().expect("finish");
        assert_eq!(report.messages, 600);
        assert_eq!(report.malformed, 1);
        assert_eq!(report.topics["/axis/declination/state"], 300);
        let bytes = cursor.into_inner();
        let summary = mcap::Summary::read(&bytes)
            .expect("summary")
            .expect("present");
        assert_eq!(summary.channels.len(), 2);
        let ch = summary.channels.values().next().expect("channel");
        assert_eq!(ch.message_encoding, "json");
        let schema = ch.schema.as_ref().expect("schema");
        assert_eq!(schema.encoding, "jsonschema");
        let s: Value = serde_json::from_slice(&schema.data).expect("schema JSON");
        assert_eq!(s["properties"]["position_deg"]["type"], "number");
        assert_eq!(s["properties"]["axis"]["type"], "integer");
        let msgs = messages(&bytes);
        assert_eq!(msgs.len(), 600);
        let last = msgs
            .iter()
            .rev()
            .find(|(t, _)| t == "/axis/declination/state")
            .expect("declination");
        assert!((last.1["position_deg"].as_f64().expect("f64") + 2.99).abs() < 1e-4);
        // Compressed: 600 JSON messages of ~200 bytes in far less.
        assert!(bytes.len() < 40_000, "{} bytes", bytes.len());
    }

    #[test]
    fn refusals_are_recorded_once_each_as_they_appear() {
        let mut r = ZenohRecording::new(McapRecorder::new(Cursor::new(Vec::new())).expect("new"));
        let mut s = MountStatusMsg {
            version: VERSION,
            time_s: 1.0,
            axis_state: [1, 1],
            nodes_alive: vec![1],
            accepted: 1,
            rejected: 0,
            malformed: 0,
            last_rejection: String::new(),
        };
        for reason in [
            "",
            "velocity 1000 deg/s exceeds ±20",
            "velocity 1000 deg/s exceeds ±20",
            "",
        ] {
            s.last_rejection = reason.into();
            r.on_payload(ZenohTopic::MountStatus, &s.encode(), 5)
                .expect("record");
        }
        let (cursor, report) = r.recorder.finish().expect("finish");
        assert_eq!(report.topics["/refusals"], 1);
        let msgs = messages(&cursor.into_inner());
        let refusal = msgs.iter().find(|(t, _)| t == "/refusals").expect("one");
        assert_eq!(refusal.1["by"], "bridge");
    }

    /// A disk that fills after `room` bytes; what reached it stays readable after.
    struct FillingDisk {
        data: std::sync::Arc<std::sync::Mutex<Vec<u8>>>,
        pos: usize,
        room: usize,
    }

    impl Write for FillingDisk {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            if self.pos + buf.len() > self.room {
                return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
            }
            let mut d = self.data.lock().expect("lock");
            if d.len() < self.pos + buf.len() {
                d.resize(self.pos + buf.len(), 0);
            }
            d[self.pos..self.pos + buf.len()].copy_from_slice(buf);
            self.pos += buf.len();
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Seek for FillingDisk {
        fn seek(&mut self, pos: std::io::SeekFrom) -> std::io::Result<u64> {
            let len = self.data.lock().expect("lock").len() as i64;
            let to = match pos {
                std::io::SeekFrom::Start(p) => p as i64,
                std::io::SeekFrom::End(o) => len + o,
                std::io::SeekFrom::Current(o) => self.pos as i64 + o,
            };
            self.pos = usize::try_from(to).map_err(|_| std::io::Error::other("seek before 0"))?;
            Ok(self.pos as u64)
        }
    }

    #[test]
    fn a_full_disk_stops_the_recording_with_an_error_and_keeps_what_was_flushed() {
        let data = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let disk = FillingDisk {
            data: std::sync::Arc::clone(&data),
            pos: 0,
            room: 20_000,
        };
        let mut r = ZenohRecording::new(McapRecorder::new(disk).expect("new"));
        let mut failed = None;
        for k in 0..100_000u32 {
            // Both axes at 100 Hz: a chunk closes every second of recording.
            let ns = u64::from(k) * 5_000_000;
            let t = f64::from(k) * 0.005;
            let payload = axis((k % 2) as u8, t, t as f32);
            if let Err(e) = r.on_payload(ZenohTopic::AxisState, &payload, ns) {
                failed = Some((k, e));
                break;
            }
        }
        let (k, e) = failed.expect("the disk fills");
        assert!(e.to_string().contains("last closed chunk"), "{e}");
        assert!(
            r.recorder.finish().is_err(),
            "no room for the summary either"
        );
        // What reached the disk reads back: whole chunks, every message in them intact.
        let bytes = data.lock().expect("lock").clone();
        let msgs = messages(&bytes);
        assert!(msgs.len() > 200, "{} of {k} messages readable", msgs.len());
        assert!(msgs.iter().all(|(_, v)| v["position_deg"].is_f64()));
        // And `torus plot` reads it as far as it goes.
        let axes = read_axes(&bytes).expect("a cut-off recording reads");
        let n = axes.axes[0].states.len() + axes.axes[1].states.len();
        assert_eq!(n, msgs.len());
    }

    #[test]
    fn axis_telemetry_reads_back_checked_and_in_order() {
        let mut r = McapRecorder::new(Cursor::new(Vec::new())).expect("new");
        let state = |axis: u8, t: f64| -> Value {
            let m = AxisStateMsg::decode(&self::axis(axis, t, t as f32)).expect("decode");
            serde_json::to_value(&m).expect("json")
        };
        for k in 0..50u32 {
            let t = f64::from(k) * 0.01;
            r.record("/axis/ascension/state", "torus.AxisState", &state(0, t), 1)
                .expect("record");
            r.record(
                "/axis/declination/state",
                "torus.AxisState",
                &state(1, t),
                1,
            )
            .expect("record");
        }
        // An ascension state on declination's channel, a state out of range, another channel.
        r.record(
            "/axis/declination/state",
            "torus.AxisState",
            &state(0, 1.0),
            1,
        )
        .expect("record");
        let mut bad = state(0, 1.0);
        bad["state"] = json!(9);
        r.record("/axis/ascension/state", "torus.AxisState", &bad, 1)
            .expect("record");
        r.record("/mount/status", "torus.MountStatus", &json!({"a": 1}), 1)
            .expect("record");
        let (cursor, _) = r.finish().expect("finish");
        let axes = read_axes(&cursor.into_inner()).expect("read");
        assert_eq!(axes.axes[0].states.len(), 50);
        assert_eq!(axes.axes[1].states.len(), 50);
        assert!(
            axes.axes[1]
                .states
                .windows(2)
                .all(|w| w[0].time_s < w[1].time_s)
        );
        assert_eq!((axes.bad, axes.other), (2, 1));

        // Not a recording, or one without axes: an error that says so.
        let e = read_axes(b"not an mcap file")
            .expect_err("garbage")
            .to_string();
        assert!(e.contains("reading the recording"), "{e}");
        let mut r = McapRecorder::new(Cursor::new(Vec::new())).expect("new");
        r.record("/mount/status", "torus.MountStatus", &json!({"a": 1}), 1)
            .expect("record");
        let (cursor, _) = r.finish().expect("finish");
        let e = read_axes(&cursor.into_inner())
            .expect_err("no axes")
            .to_string();
        assert!(e.contains("no axis telemetry"), "{e}");
    }
}
