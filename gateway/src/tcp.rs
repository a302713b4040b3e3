//! The TCP shell the stream protocols share (LX200, Stellarium, INDI): accept, one task per
//! client, a cap on clients, and stop.

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};

/// How long a client may leave a reply unread before it is dropped: one that never reads
/// must not hold a task and its buffers for ever.
pub const WRITE_TIMEOUT: Duration = Duration::from_secs(5);

/// Clients at once, per server (planetarium, guider, scheduler and a few scripts).
pub const MAX_CLIENTS: usize = 32;

/// Counts every server keeps.
#[derive(Debug, Default)]
pub struct ConnectionCounts {
    pub accepted: AtomicU64,
    pub refused: AtomicU64,
}

/// Serve `listener` until `stop`, each client on its own task through `client`.
pub async fn serve<F, Fut>(
    listener: TcpListener,
    stop: impl Future<Output = ()>,
    what: &'static str,
    counts: Arc<ConnectionCounts>,
    client: F,
) where
    F: Fn(TcpStream, SocketAddr) -> Fut,
    Fut: Future<Output = ()> + Send + 'static,
{
    tokio::pin!(stop);
    let mut clients = tokio::task::JoinSet::new();
    loop {
        let accepted = tokio::select! {
            _ = &mut stop => break,
            Some(_) = clients.join_next(), if !clients.is_empty() => continue,
            a = listener.accept() => a,
        };
        let (mut stream, peer) = match accepted {
            Ok(x) => x,
            Err(e) => {
                // Out of file descriptors and the like: keep serving the others.
                tracing::warn!("{what}: accept: {e}");
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
        };
        if clients.len() >= MAX_CLIENTS {
            counts.refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!("{what}: {peer} refused: {MAX_CLIENTS} clients already");
            let _ = stream.shutdown().await;
            continue;
        }
        counts.accepted.fetch_add(1, Ordering::Relaxed);
        let _ = stream.set_nodelay(true);
        tracing::info!("{what}: client {peer}");
        clients.spawn(client(stream, peer));
    }
    clients.abort_all();
}

/// Write all of `bytes`, or give up after [`WRITE_TIMEOUT`].
pub async fn write(w: &mut (impl AsyncWriteExt + Unpin), bytes: &[u8]) -> Result<(), String> {
    match tokio::time::timeout(WRITE_TIMEOUT, w.write_all(bytes)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(e.to_string()),
        Err(_) => Err(format!(
            "the client read nothing for {} s",
            WRITE_TIMEOUT.as_secs()
        )),
    }
}

#[derive(Debug, thiserror::Error)]
pub enum BindError {
    #[error("{0} is in use (another server has it: give --listen another address)")]
    InUse(SocketAddr),
    #[error("listening on {0}: {1}")]
    Listen(SocketAddr, std::io::Error),
}

/// Bind a server's TCP address; a port in use says so.
pub async fn bind(addr: SocketAddr) -> Result<TcpListener, BindError> {
    TcpListener::bind(addr).await.map_err(|e| match e.kind() {
        std::io::ErrorKind::AddrInUse => BindError::InUse(addr),
        _ => BindError::Listen(addr, e),
    })
}
