//! Stellarium's own telescope protocol (its Telescope Control plugin, "Stellarium, directly
//! connected" / "external software"): binary over TCP, Stellarium the client, port 10000 +
//! slot (10001 for slot 1). Little-endian, J2000.
//!
//! * Goto, client → server, 20 bytes: u16 length (20), u16 type (0), i64 client time (µs),
//!   u32 RA (2³² = 24 h), i32 Dec (2³⁰ = 90°).
//! * Position, server → client, 24 bytes every 0.5 s: u16 length (24), u16 type (0), i64
//!   server time (µs), u32 RA, i32 Dec, i32 status (0 = OK).
//!
//! A message of another type is skipped by its length; a length under 4 or over
//! [`MAX_MESSAGE`] is garbage and ends the connection.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream};
use torus_protocol::remote::TelescopeCommandMsg;
use torus_protocol::telescope::TelescopeCommand;

use crate::mount_client::{Epoch, MountClient};
use crate::service::TelescopeService;
use crate::tcp;

/// Slot 1's port.
pub const DEFAULT_PORT: u16 = 10001;
/// The longest message accepted, bytes.
pub const MAX_MESSAGE: usize = 256;
/// How often the position goes out (Stellarium's own servers: 0.5 s).
pub const POSITION_EVERY: Duration = Duration::from_millis(500);

/// A message from Stellarium.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Incoming {
    /// Go to this J2000 place (h, deg).
    Goto { ra_h: f64, dec_deg: f64 },
    /// A message of another type, skipped.
    Other(u16),
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StellariumError {
    #[error("message length {0} is outside 4..={MAX_MESSAGE}: not Stellarium's protocol")]
    Length(usize),
    #[error("a goto message must be 20 bytes, this one says {0}")]
    GotoLength(usize),
    #[error("declination {0}° is outside −90..=90°")]
    Dec(f64),
}

/// Take whole messages off the front of `buf` (what is left is a partial message).
pub fn decode(buf: &mut Vec<u8>, out: &mut Vec<Incoming>) -> Result<(), StellariumError> {
    loop {
        if buf.len() < 4 {
            return Ok(());
        }
        let len = usize::from(u16::from_le_bytes([buf[0], buf[1]]));
        let kind = u16::from_le_bytes([buf[2], buf[3]]);
        if !(4..=MAX_MESSAGE).contains(&len) {
            return Err(StellariumError::Length(len));
        }
        if kind == 0 && len != 20 {
            return Err(StellariumError::GotoLength(len));
        }
        if buf.len() < len {
            return Ok(());
        }
        let msg: Vec<u8> = buf.drain(..len).collect();
        if kind != 0 {
            out.push(Incoming::Other(kind));
            continue;
        }
        let ra = u32::from_le_bytes([msg[12], msg[13], msg[14], msg[15]]);
        let dec = i32::from_le_bytes([msg[16], msg[17], msg[18], msg[19]]);
        let ra_h = f64::from(ra) * 24.0 / 4_294_967_296.0;
        let dec_deg = f64::from(dec) * 90.0 / 1_073_741_824.0;
        if torus_protocol::telescope::check_dec_deg(dec_deg).is_err() {
            return Err(StellariumError::Dec(dec_deg));
        }
        out.push(Incoming::Goto { ra_h, dec_deg });
    }
}

/// The 24-byte position report.
pub fn encode_position(time_us: i64, ra_h: f64, dec_deg: f64, status: i32) -> [u8; 24] {
    let ra = ((ra_h.rem_euclid(24.0) / 24.0 * 4_294_967_296.0).round() as u64 % (1 << 32)) as u32;
    let dec = (dec_deg.clamp(-90.0, 90.0) / 90.0 * 1_073_741_824.0).round() as i32;
    let mut m = [0u8; 24];
    m[0..2].copy_from_slice(&24u16.to_le_bytes());
    m[4..12].copy_from_slice(&time_us.to_le_bytes());
    m[12..16].copy_from_slice(&ra.to_le_bytes());
    m[16..20].copy_from_slice(&dec.to_le_bytes());
    m[20..24].copy_from_slice(&status.to_le_bytes());
    m
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct StellariumReport {
    pub clients: u64,
    pub clients_refused: u64,
    pub gotos: u64,
    pub gotos_refused: u64,
    pub garbage: u64,
}

pub struct StellariumServer<S> {
    mount: MountClient<S>,
    connections: Arc<tcp::ConnectionCounts>,
    gotos: AtomicU64,
    gotos_refused: AtomicU64,
    garbage: AtomicU64,
}

impl<S: TelescopeService> StellariumServer<S> {
    pub fn new(mount: MountClient<S>) -> Self {
        Self {
            mount,
            connections: Arc::default(),
            gotos: AtomicU64::new(0),
            gotos_refused: AtomicU64::new(0),
            garbage: AtomicU64::new(0),
        }
    }

    pub fn report(&self) -> StellariumReport {
        StellariumReport {
            clients: self.connections.accepted.load(Ordering::Relaxed),
            clients_refused: self.connections.refused.load(Ordering::Relaxed),
            gotos: self.gotos.load(Ordering::Relaxed),
            gotos_refused: self.gotos_refused.load(Ordering::Relaxed),
            garbage: self.garbage.load(Ordering::Relaxed),
        }
    }

    pub async fn serve(
        self: Arc<Self>,
        listener: TcpListener,
        stop: impl std::future::Future<Output = ()>,
    ) -> StellariumReport {
        let counts = Arc::clone(&self.connections);
        let server = Arc::clone(&self);
        tcp::serve(listener, stop, "Stellarium", counts, move |stream, peer| {
            Arc::clone(&server).client(stream, peer)
        })
        .await;
        self.report()
    }

    async fn client(self: Arc<Self>, stream: TcpStream, peer: SocketAddr) {
        let (mut rd, mut wr) = stream.into_split();
        let mut buf = Vec::with_capacity(2 * MAX_MESSAGE);
        let mut chunk = [0u8; 512];
        let mut incoming = Vec::new();
        let mut tick = tokio::time::interval(POSITION_EVERY);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tokio::select! {
                _ = tick.tick() => {
                    // Nothing to say until the mount has said where it points.
                    let Ok(Some((ra, dec))) = self.mount.position(Epoch::J2000) else {
                        continue;
                    };
                    let now_us = SystemTime::now()
                        .duration_since(UNIX_EPOCH)
                        .map_or(0, |d| d.as_micros() as i64);
                    if let Err(e) = tcp::write(&mut wr, &encode_position(now_us, ra, dec, 0)).await {
                        tracing::info!(%peer, "Stellarium client dropped: {e}");
                        return;
                    }
                }
                read = rd.read(&mut chunk) => {
                    let n = match read {
                        Ok(0) => break,
                        Ok(n) => n,
                        Err(e) => {
                            tracing::debug!(%peer, "Stellarium read: {e}");
                            break;
                        }
                    };
                    buf.extend_from_slice(&chunk[..n]);
                    if let Err(e) = decode(&mut buf, &mut incoming) {
                        self.garbage.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!(%peer, "Stellarium client dropped: {e}");
                        return;
                    }
                    for m in incoming.drain(..) {
                        if let Incoming::Goto { ra_h, dec_deg } = m {
                            self.gotos.fetch_add(1, Ordering::Relaxed);
                            // The protocol has no answer: a refusal is logged, and the
                            // position shows the mount did not go.
                            let cmd = TelescopeCommandMsg::new(TelescopeCommand::goto(ra_h.rem_euclid(24.0), dec_deg));
                            if let Err(r) = self.mount.ask(cmd).await {
                                self.gotos_refused.fetch_add(1, Ordering::Relaxed);
                                tracing::warn!(%peer, "Stellarium goto {ra_h:.4} h {dec_deg:.4}° refused: {r}");
                            }
                        }
                    }
                }
            }
        }
        tracing::info!(%peer, "Stellarium client left");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn goto(ra: u32, dec: i32) -> Vec<u8> {
        let mut m = vec![20, 0, 0, 0];
        m.extend(123i64.to_le_bytes());
        m.extend(ra.to_le_bytes());
        m.extend(dec.to_le_bytes());
        m
    }

    #[test]
    fn goto_messages_decode_across_reads_and_garbage_is_refused() {
        // Betelgeuse: 5h55m10.3s, +7°24′25″.
        let ra = (5.919_5 / 24.0 * 4_294_967_296.0) as u32;
        let dec = (7.407 / 90.0 * 1_073_741_824.0) as i32;
        let mut stream = goto(ra, dec);
        stream.extend([8, 0, 7, 0, 1, 2, 3, 4]); // another type, skipped
        stream.extend(goto(0, -1_073_741_824));
        let mut out = Vec::new();
        let mut buf = Vec::new();
        for chunk in stream.chunks(7) {
            buf.extend_from_slice(chunk);
            decode(&mut buf, &mut out).expect("decode");
        }
        assert!(buf.is_empty());
        assert_eq!(out.len(), 3);
        match out[0] {
            Incoming::Goto { ra_h, dec_deg } => {
                assert!((ra_h - 5.919_5).abs() * 3600.0 < 0.01, "{ra_h}");
                assert!((dec_deg - 7.407).abs() * 3600.0 < 0.01, "{dec_deg}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(out[1], Incoming::Other(7));
        assert_eq!(
            out[2],
            Incoming::Goto {
                ra_h: 0.0,
                dec_deg: -90.0
            }
        );
        for bad in [
            vec![2u8, 0, 0, 0],
            vec![0xff, 0xff, 0, 0],
            vec![24, 0, 0, 0],
        ] {
            let mut b = bad.clone();
            b.resize(24, 0);
            assert!(decode(&mut b, &mut Vec::new()).is_err(), "{bad:?}");
        }
        let mut b = goto(0, i32::MAX);
        assert!(matches!(
            decode(&mut b, &mut Vec::new()),
            Err(StellariumError::Dec(_))
        ));
    }

    #[test]
    fn the_position_report_is_the_goto_layout_plus_status() {
        let m = encode_position(42, 18.0, -45.0, 0);
        assert_eq!(&m[0..4], &[24, 0, 0, 0]);
        assert_eq!(i64::from_le_bytes(m[4..12].try_into().expect("8")), 42);
        assert_eq!(
            u32::from_le_bytes(m[12..16].try_into().expect("4")),
            3 << 30
        );
        assert_eq!(
            i32::from_le_bytes(m[16..20].try_into().expect("4")),
            -(1 << 29)
        );
        let m = encode_position(0, 23.999_999_999, 90.0, 0);
        assert_eq!(u32::from_le_bytes(m[12..16].try_into().expect("4")), 0);
        assert_eq!(
            i32::from_le_bytes(m[16..20].try_into().expect("4")),
            1 << 30
        );
    }
}
