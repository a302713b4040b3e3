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

mod can;
mod keyspace;
mod read;
mod replay;
pub use can::*;
pub use keyspace::*;
pub use read::*;
pub use replay::*;

/// Where a recording or a replay that runs for minutes says how far it has got (the CLI's
/// status line on stderr; [`Silent`] in tests).
pub trait Progress: Send {
    /// Whether a line is due now: the caller builds the line only then.
    fn due(&self) -> bool;
    /// Show `line` if it is due.
    fn show(&mut self, line: &str);
    /// The last state, shown whether due or not.
    fn finish(&mut self, line: &str);
}

/// No progress shown.
pub struct Silent;

impl Progress for Silent {
    fn due(&self) -> bool {
        false
    }
    fn show(&mut self, _: &str) {}
    fn finish(&mut self, _: &str) {}
}

/// Resolves once `duration` has passed (tokio's clock), never without one.
pub async fn after(duration: Option<std::time::Duration>) {
    match duration {
        Some(d) => tokio::time::sleep(d).await,
        None => std::future::pending().await,
    }
}

/// A finished recording onto the disk (flushed, synced); its size.
pub fn sync_file(
    w: std::io::BufWriter<std::fs::File>,
    path: &std::path::Path,
) -> anyhow::Result<u64> {
    use anyhow::Context;
    let file = w
        .into_inner()
        .map_err(|e| anyhow::anyhow!("flushing {}: {}", path.display(), e.error()))?;
    file.sync_all()
        .with_context(|| format!("syncing {}", path.display()))?;
    Ok(file.metadata().map(|m| m.len()).unwrap_or(0))
}

/// The axes' names in topics, by index.
pub const AXES: [&str; 2] = ["ascension", "declination"];

/// Now, as Foxglove's timeline counts: Unix time, ns.
pub fn unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;
    use torus_protocol::remote::{AxisStateMsg, MountStatusMsg, Payload, VERSION};

    fn axis(axis: u8, t: f64, position: f32) -> Vec<u8> {
        AxisStateMsg {
            version: VERSION,
            axis,
            time_s: t,
            mode: torus_protocol::can::SetpointMode::Velocity,
            state: torus_protocol::can::AxisState::Running,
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
            axis_state: [Some(torus_protocol::can::AxisState::Running); 2],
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
