//! The INDI server (KStars/Ekos, PHD2 on Linux): INDI's XML protocol spoken directly, no
//! indiserver needed (and it works behind one, as a remote server: `indiserver
//! "Torus Mount"@HOST:7624`). One device, "Torus Mount", with the standard telescope
//! properties ([`device`]); `set*Vector`s go to **every** connected client.
//!
//! * [`xml`]: INDI's XML as an element stream, and escaping.
//! * [`property`]: vectors, states, and their `def`/`set` messages.
//! * [`device`]: the device's properties, refreshed from the mount, and clients' requests.

pub mod device;
pub mod property;
mod vectors;
pub mod xml;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use tokio::io::AsyncReadExt;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Mutex, broadcast};

use torus_bridge::LinkError;
use torus_protocol::documents::PointingDocument;

use crate::mount_client::MountClient;
use crate::service::TelescopeService;
use crate::tcp;
pub use device::{DEVICE, IndiOptions, TorusDevice};

/// indiserver's port.
pub const DEFAULT_PORT: u16 = 7624;
/// How often the properties are brought up to the mount's status at most (it reports at
/// 10 Hz; INDI clients poll nothing, they are told).
const REFRESH_EVERY: Duration = Duration::from_millis(250);

/// How often the pointing model is asked of the bridge.
const POINTING_EVERY: Duration = Duration::from_secs(5);

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct IndiReport {
    pub clients: u64,
    pub clients_refused: u64,
    pub requests: u64,
    pub malformed: u64,
    /// Updates a slow client missed (it was sent the newest instead).
    pub lagged: u64,
}

pub struct IndiServer<S> {
    mount: MountClient<S>,
    device: Mutex<TorusDevice>,
    updates: broadcast::Sender<Arc<str>>,
    connections: Arc<tcp::ConnectionCounts>,
    requests: AtomicU64,
    malformed: AtomicU64,
    lagged: AtomicU64,
}

/// INDI's timestamp: UTC to the second, no zone.
pub fn timestamp() -> String {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs() as f64);
    crate::civil_time::iso8601(now)[..19].to_string()
}

impl<S: TelescopeService> IndiServer<S> {
    pub fn new(mount: MountClient<S>, opts: IndiOptions) -> Self {
        Self {
            mount,
            device: Mutex::new(TorusDevice::new(opts)),
            updates: broadcast::channel(1024).0,
            connections: Arc::default(),
            requests: AtomicU64::new(0),
            malformed: AtomicU64::new(0),
            lagged: AtomicU64::new(0),
        }
    }

    pub fn report(&self) -> IndiReport {
        IndiReport {
            clients: self.connections.accepted.load(Ordering::Relaxed),
            clients_refused: self.connections.refused.load(Ordering::Relaxed),
            requests: self.requests.load(Ordering::Relaxed),
            malformed: self.malformed.load(Ordering::Relaxed),
            lagged: self.lagged.load(Ordering::Relaxed),
        }
    }

    fn publish(&self, msgs: Vec<String>) {
        for m in msgs {
            // No receiver (no client yet) is fine.
            let _ = self.updates.send(Arc::from(m));
        }
    }

    /// Serve INDI on `listener` until `stop`.
    pub async fn serve(
        self: Arc<Self>,
        listener: TcpListener,
        stop: impl std::future::Future<Output = ()>,
    ) -> IndiReport {
        let refresher = tokio::spawn(Arc::clone(&self).refresh());
        let counts = Arc::clone(&self.connections);
        let server = Arc::clone(&self);
        tcp::serve(listener, stop, "INDI", counts, move |stream, peer| {
            Arc::clone(&server).client(stream, peer)
        })
        .await;
        refresher.abort();
        self.report()
    }

    /// Follow the mount: every change of its view, at most every [`REFRESH_EVERY`].
    async fn refresh(self: Arc<Self>) {
        let mut changes = self.mount.service().changes();
        let mut tick = tokio::time::interval(REFRESH_EVERY);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut pointing_due = tokio::time::Instant::now();
        loop {
            tick.tick().await;
            // The model changes with syncs and fits, seldom: asked for every few seconds,
            // outside the device's lock (the bridge may take its time answering).
            if tokio::time::Instant::now() >= pointing_due {
                pointing_due = tokio::time::Instant::now() + POINTING_EVERY;
                match self.mount.service().read::<PointingDocument>().await {
                    Ok(doc) => {
                        let msgs = self.device.lock().await.take_pointing(&doc, &timestamp());
                        self.publish(msgs);
                    }
                    Err(e @ LinkError::Document(_)) => tracing::warn!("INDI pointing model: {e}"),
                    Err(e) => tracing::debug!("INDI pointing model: {e}"),
                }
            }
            // Wait for news, but refresh at least once a second (the light goes Alert when the
            // mount falls silent).
            let _ = tokio::time::timeout(Duration::from_secs(1), changes.changed()).await;
            let msgs = self.device.lock().await.refresh(&self.mount, &timestamp());
            self.publish(msgs);
        }
    }

    async fn client(self: Arc<Self>, stream: TcpStream, peer: SocketAddr) {
        let (mut rd, mut wr) = stream.into_split();
        let mut updates = self.updates.subscribe();
        let mut xml = xml::XmlStream::default();
        let mut elements = Vec::new();
        let mut chunk = [0u8; 4096];
        // INDI sends a client updates once it has asked for the properties.
        let mut listening = false;
        // False once a write failed or timed out: its requests are still read and carried out.
        let mut writable = true;
        loop {
            tokio::select! {
                read = rd.read(&mut chunk) => {
                    let n = match read {
                        Ok(0) => break,
                        Ok(n) => n,
                        Err(e) => {
                            tracing::debug!(%peer, "INDI read: {e}");
                            break;
                        }
                    };
                    if let Err(e) = xml.push(&chunk[..n], &mut elements) {
                        // XML cannot resynchronise: say why, and end this client only.
                        self.malformed.fetch_add(1, Ordering::Relaxed);
                        tracing::warn!(%peer, "INDI client dropped: {e}");
                        let m = property::message(DEVICE, &timestamp(), &format!("malformed XML: {e}"));
                        let _ = tcp::write(&mut wr, m.as_bytes()).await;
                        return;
                    }
                    for el in elements.drain(..) {
                        let out = self.on_element(&el, &mut listening).await;
                        for m in out {
                            if writable && let Err(e) = tcp::write(&mut wr, m.as_bytes()).await {
                                // Keep reading: a client that sent a request and closed
                                // (indi_setprop does) still has it carried out.
                                tracing::info!(%peer, "INDI client stopped reading: {e}");
                                writable = false;
                            }
                        }
                    }
                }
                update = updates.recv() => {
                    let m = match update {
                        Ok(m) => m,
                        Err(broadcast::error::RecvError::Lagged(n)) => {
                            self.lagged.fetch_add(n, Ordering::Relaxed);
                            continue;
                        }
                        Err(broadcast::error::RecvError::Closed) => break,
                    };
                    if listening && writable && let Err(e) = tcp::write(&mut wr, m.as_bytes()).await {
                        tracing::info!(%peer, "INDI client stopped reading: {e}");
                        writable = false;
                    }
                }
            }
        }
        tracing::info!(%peer, "INDI client left");
    }

    /// One element from a client: what to send that client alone (definitions, refusals of
    /// malformed requests); updates for everyone go through the broadcast.
    async fn on_element(&self, el: &xml::Element, listening: &mut bool) -> Vec<String> {
        let ts = timestamp();
        match el.name.as_str() {
            "getProperties" => {
                *listening = true;
                let device = self.device.lock().await;
                let mut d = device.defs(el.attr("device"), el.attr("name"), &ts);
                if d.is_empty() && el.attr("device").is_none_or(|x| x == DEVICE) {
                    d.push(property::message(
                        DEVICE,
                        &ts,
                        &format!("no property {}", el.attr("name").unwrap_or("")),
                    ));
                }
                d
            }
            "newNumberVector" | "newSwitchVector" | "newTextVector" => {
                self.requests.fetch_add(1, Ordering::Relaxed);
                let out = self.device.lock().await.apply(el, &self.mount, &ts).await;
                self.publish(out);
                Vec::new()
            }
            // BLOBs: this device has none.
            "enableBLOB" | "newBLOBVector" => Vec::new(),
            other => vec![property::message(
                DEVICE,
                &ts,
                &format!("{other} is not an INDI client message"),
            )],
        }
    }
}
