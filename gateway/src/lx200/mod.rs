//! The LX200 server: Meade's command set over TCP (port 9999, as OnStepX serves it), for
//! SkySafari, Stellarium (through a serial-to-TCP bridge), Cartes du Ciel and INDI's own
//! LX200 drivers. Each client has its own precision, target and move rate; every command goes
//! to the telescope service (no mount logic here).

pub mod command;
pub mod session;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream};

use crate::mount_client::MountClient;
use crate::service::TelescopeService;
use crate::tcp;
use command::{Frame, Framer};
pub use session::{Lx200Options, Lx200Session, SharedClock};

/// OnStepX's LX200 TCP port.
pub const DEFAULT_PORT: u16 = 9999;

/// A partial command waits this long for its `#`, then is forgotten.
const PARTIAL_TIMEOUT: Duration = Duration::from_secs(1);

/// What the server did, for its log line at exit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Lx200Report {
    pub clients: u64,
    pub clients_refused: u64,
    pub commands: u64,
    pub bad_values: u64,
    pub unknown: u64,
    pub too_long: u64,
}

#[derive(Debug, Default)]
struct Counts {
    commands: AtomicU64,
    bad_values: AtomicU64,
    unknown: AtomicU64,
    too_long: AtomicU64,
}

pub struct Lx200Server<S> {
    mount: MountClient<S>,
    opts: Lx200Options,
    clock: SharedClock,
    connections: Arc<tcp::ConnectionCounts>,
    counts: Counts,
}

impl<S: TelescopeService> Lx200Server<S> {
    pub fn new(mount: MountClient<S>, opts: Lx200Options) -> Self {
        Self {
            mount,
            opts,
            clock: SharedClock::default(),
            connections: Arc::default(),
            counts: Counts::default(),
        }
    }

    pub fn report(&self) -> Lx200Report {
        let c = &self.counts;
        Lx200Report {
            clients: self.connections.accepted.load(Ordering::Relaxed),
            clients_refused: self.connections.refused.load(Ordering::Relaxed),
            commands: c.commands.load(Ordering::Relaxed),
            bad_values: c.bad_values.load(Ordering::Relaxed),
            unknown: c.unknown.load(Ordering::Relaxed),
            too_long: c.too_long.load(Ordering::Relaxed),
        }
    }

    /// Serve LX200 on `listener` until `stop`.
    pub async fn serve(
        self: Arc<Self>,
        listener: TcpListener,
        stop: impl std::future::Future<Output = ()>,
    ) -> Lx200Report {
        let counts = Arc::clone(&self.connections);
        let server = Arc::clone(&self);
        tcp::serve(listener, stop, "LX200", counts, move |stream, peer| {
            Arc::clone(&server).client(stream, peer)
        })
        .await;
        self.report()
    }

    async fn client(self: Arc<Self>, stream: TcpStream, peer: SocketAddr) {
        let (mut rd, mut wr) = stream.into_split();
        let mut framer = Framer::default();
        let mut session = Lx200Session::default();
        let mut buf = [0u8; 512];
        let mut frames = Vec::new();
        loop {
            let read = if framer.is_partial() {
                match tokio::time::timeout(PARTIAL_TIMEOUT, rd.read(&mut buf)).await {
                    Ok(r) => r,
                    Err(_) => {
                        tracing::debug!(%peer, "LX200: a partial command forgotten");
                        framer.reset();
                        continue;
                    }
                }
            } else {
                rd.read(&mut buf).await
            };
            let n = match read {
                Ok(0) => break,
                Ok(n) => n,
                Err(e) => {
                    tracing::debug!(%peer, "LX200 read: {e}");
                    break;
                }
            };
            framer.push(&buf[..n], &mut frames);
            for frame in frames.drain(..) {
                let answer = match frame {
                    Frame::TooLong => {
                        self.counts.too_long.fetch_add(1, Ordering::Relaxed);
                        Some(b"0".to_vec())
                    }
                    Frame::Command(cmd) => {
                        self.counts.commands.fetch_add(1, Ordering::Relaxed);
                        match &cmd {
                            command::Command::BadValue(_) => {
                                self.counts.bad_values.fetch_add(1, Ordering::Relaxed);
                            }
                            command::Command::Unknown(_) => {
                                self.counts.unknown.fetch_add(1, Ordering::Relaxed);
                            }
                            _ => {}
                        }
                        session
                            .answer(cmd, &self.mount, &self.opts, &self.clock)
                            .await
                    }
                };
                if let Some(bytes) = answer
                    && let Err(e) = tcp::write(&mut wr, &bytes).await
                {
                    tracing::info!(%peer, "LX200 client dropped: {e}");
                    return;
                }
            }
        }
        tracing::info!(%peer, "LX200 client left");
    }
}

#[cfg(test)]
mod tests;
