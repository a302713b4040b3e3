//! Reading recordings back, every length checked.

use std::collections::BTreeMap;

use torus_protocol::remote::{AxisStateMsg, Payload};

use super::{AXES, RecordingError};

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
/// Ours close a chunk at 512 kB; this bounds what a damaged or hostile file can make
/// the reader allocate.
pub const MAX_RECORD_BYTES: usize = 16 * 1024 * 1024;

/// One message of a recording as [`read_messages`] hands it over.
#[derive(Debug, Clone, Copy)]
pub struct RecordedMessage<'a> {
    pub topic: &'a str,
    /// When it was recorded (Unix ns; the bus's arrival time for CAN frames).
    pub log_time_ns: u64,
    pub data: &'a [u8],
}

/// How a walk through a recording went.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReadSummary {
    pub messages: u64,
    /// Messages on a channel the file never declared before them (skipped).
    pub orphans: u64,
    /// The file ends mid-record (cut short): what came before was read.
    pub truncated: bool,
}

/// Every message of an MCAP recording, in the order recorded, to `each`. A file cut short
/// (a crash, a full disk) reads up to its last whole record (`truncated`).
///
/// The framing is walked here rather than by mcap's readers, which take the lengths a file
/// states on trust (a damaged file made them allocate a terabyte, or loop for ever): every
/// length is checked against the bytes there are, and a chunk decompresses to at most
/// [`MAX_RECORD_BYTES`].
pub fn read_messages(
    bytes: &[u8],
    each: &mut dyn FnMut(RecordedMessage<'_>),
) -> Result<ReadSummary, RecordingError> {
    let body = bytes
        .strip_prefix(mcap::MAGIC)
        .ok_or_else(|| RecordingError::Damaged("no MCAP magic at the start".into()))?;
    let mut summary = ReadSummary::default();
    let mut channels: BTreeMap<u16, String> = BTreeMap::new();
    let whole = walk_records(body, &mut |opcode, data| {
        on_record(opcode, data, &mut channels, &mut summary, each, 0)
    })?;
    summary.truncated = !whole;
    Ok(summary)
}

/// The axis telemetry of an MCAP recording (`torus record --mcap`, from Zenoh or from CAN),
/// as [`read_messages`] reads it; each message is checked as the gateways check a payload,
/// and one that fails is counted and skipped.
pub fn read_axes(bytes: &[u8]) -> Result<RecordedAxes, RecordingError> {
    let mut out = RecordedAxes::default();
    let topics = AXES.map(|a| format!("/axis/{a}/state"));
    let summary = read_messages(bytes, &mut |m| {
        let Some(i) = topics.iter().position(|t| t == m.topic) else {
            out.other += 1;
            return;
        };
        match serde_json::from_slice::<AxisStateMsg>(m.data) {
            Ok(a) if a.check().is_ok() && usize::from(a.axis) == i => out.axes[i].states.push(a),
            _ => out.bad += 1,
        }
    })?;
    out.bad += summary.orphans;
    out.truncated = summary.truncated;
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
    channels: &mut BTreeMap<u16, String>,
    summary: &mut ReadSummary,
    each: &mut dyn FnMut(RecordedMessage<'_>),
    depth: u8,
) -> Result<(), RecordingError> {
    use mcap::records::op;
    match opcode {
        op::CHUNK if depth == 0 => {
            let records = chunk_records(data)?;
            walk_records(&records, &mut |o, d| {
                on_record(o, d, channels, summary, each, 1)
            })?;
        }
        // Parsed here, not by mcap's parser: it sizes what it allocates by the lengths a
        // record states (a 2 kB file made it reserve 800 MB).
        op::CHANNEL => {
            let (id, topic) = channel_record(data)?;
            channels.insert(id, topic.to_string());
        }
        op::MESSAGE => {
            let (channel, log_time_ns, data) = message_record(data)?;
            match channels.get(&channel) {
                Some(topic) => {
                    summary.messages += 1;
                    each(RecordedMessage {
                        topic,
                        log_time_ns,
                        data,
                    });
                }
                // A message before its channel: not a valid recording's.
                None => summary.orphans += 1,
            }
        }
        _ => {}
    }
    Ok(())
}

/// A Channel record's id and topic: `id u16, schema_id u16, topic (u32 length, UTF-8), …`.
fn channel_record(data: &[u8]) -> Result<(u16, &str), RecordingError> {
    let bad = |why: &str| RecordingError::Damaged(format!("a channel record: {why}"));
    let id = data
        .get(0..2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .ok_or_else(|| bad("cut short"))?;
    let len = data
        .get(4..8)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
        .ok_or_else(|| bad("cut short"))?;
    let topic = data
        .get(8..8usize.saturating_add(len))
        .ok_or_else(|| bad("topic longer than the record"))?;
    let topic = std::str::from_utf8(topic).map_err(|_| bad("topic is not UTF-8"))?;
    Ok((id, topic))
}

/// A Message record's channel, log time and data: `channel_id u16, sequence u32, log_time u64,
/// publish_time u64, data (the rest)`.
fn message_record(data: &[u8]) -> Result<(u16, u64, &[u8]), RecordingError> {
    if data.len() < 22 {
        return Err(RecordingError::Damaged(
            "a message record: cut short".into(),
        ));
    }
    let channel = u16::from_le_bytes([data[0], data[1]]);
    let mut t = [0u8; 8];
    t.copy_from_slice(&data[6..14]);
    Ok((channel, u64::from_le_bytes(t), &data[22..]))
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
            // Streamed, so what is held is what the chunk really decompresses to, not what it
            // claims; never more than it claims (the cap checked above).
            use std::io::Read;
            let decoder =
                zstd::stream::read::Decoder::new(records).map_err(|e| bad(format!("zstd: {e}")))?;
            let mut out = Vec::new();
            decoder
                .take(uncompressed as u64 + 1)
                .read_to_end(&mut out)
                .map_err(|e| bad(format!("zstd: {e}")))?;
            if out.len() != uncompressed {
                return Err(bad(format!(
                    "decompresses to {} bytes, not the {uncompressed} stated",
                    out.len()
                )));
            }
            Ok(out)
        }
        other => Err(bad(format!(
            "compression {:?} (only zstd and none are read)",
            String::from_utf8_lossy(other)
        ))),
    }
}
