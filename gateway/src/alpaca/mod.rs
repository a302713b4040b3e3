//! The ASCOM Alpaca server: `/api/v1/telescope/0/<member>` (ITelescopeV4, [`telescope`]), the
//! management API, discovery on UDP, over HTTP or HTTPS, with optional basic authentication
//! and a read-only mode.
//!
//! Alpaca has no authentication of its own: whoever reaches the port commands the mount with
//! the gateway's operator rights. So it listens on loopback unless told otherwise, and on the
//! campus it should run with `--tls-cert/--tls-key` and `--users`.

mod ascom;
pub mod request;
pub mod telescope;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};

use http_body_util::{BodyExt, Full, Limited};
use hyper::body::{Bytes, Incoming};
use hyper::{Response, StatusCode, header};
use serde_json::{Value, json};
use tokio::net::{TcpListener, UdpSocket};

use crate::service::TelescopeService;
use crate::serving::{ServeError, TlsFiles, Users, tls_acceptor};
use request::{BadRequest, Route};
pub use telescope::{AlpacaTelescope, Answer, DeviceInfo, Outcome};

/// The datagram an Alpaca client sends to find servers (ASCOM discovery protocol 1).
pub const DISCOVERY_PROBE: &[u8] = b"alpacadiscovery1";
/// ASCOM's discovery port.
pub const DISCOVERY_PORT: u16 = 32227;

/// How the server runs.
#[derive(Debug, Clone)]
pub struct AlpacaConfig {
    pub device: DeviceInfo,
    pub tls: Option<TlsFiles>,
    pub users: Option<Users>,
    /// Where discovery listens (`None`: off).
    pub discovery: Option<SocketAddr>,
    /// The mount's key prefix, for a UniqueID that stays the same across restarts.
    pub prefix: String,
    pub location: String,
}

/// What happened, for the log at the end.
#[derive(Debug, Default, serde::Serialize)]
pub struct AlpacaReport {
    pub requests: u64,
    pub bad_requests: u64,
    pub device_errors: u64,
    pub unauthorized: u64,
    pub discovery_replies: u64,
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    bad_requests: AtomicU64,
    device_errors: AtomicU64,
    unauthorized: AtomicU64,
    discovery_replies: AtomicU64,
}

/// The server: one device, telescope 0.
pub struct AlpacaServer<S> {
    device: AlpacaTelescope<S>,
    cfg: AlpacaConfig,
    unique_id: String,
    /// Starts at 1, so a client can tell it is set (ConformU checks).
    transaction: AtomicU32,
    counters: Counters,
}

/// A UniqueID in UUID form from the mount's prefix: the same mount is the same device to
/// NINA's profile after every restart.
fn unique_id(prefix: &str) -> String {
    let fnv = |seed: u64| {
        let mut h = seed;
        for b in b"torus-alpaca-telescope:".iter().chain(prefix.as_bytes()) {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        h
    };
    let (a, b) = (fnv(0xcbf2_9ce4_8422_2325), fnv(0x6c62_272e_07bb_0142));
    format!(
        "{:08x}-{:04x}-{:04x}-{:04x}-{:012x}",
        a >> 32,
        (a >> 16) & 0xffff,
        a & 0xffff,
        b >> 48,
        b & 0xffff_ffff_ffff
    )
}

type Body = Full<Bytes>;

fn text(status: StatusCode, body: String) -> Response<Body> {
    let mut r = Response::new(Full::new(Bytes::from(body)));
    *r.status_mut() = status;
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        header::HeaderValue::from_static("text/plain; charset=utf-8"),
    );
    r
}

impl<S: TelescopeService> AlpacaServer<S> {
    pub fn new(service: S, cfg: AlpacaConfig) -> Self {
        Self {
            device: AlpacaTelescope::new(service, cfg.device.clone()),
            unique_id: unique_id(&cfg.prefix),
            cfg,
            transaction: AtomicU32::new(1),
            counters: Counters::default(),
        }
    }

    pub fn unique_id(&self) -> &str {
        &self.unique_id
    }

    pub fn report(&self) -> AlpacaReport {
        let c = &self.counters;
        AlpacaReport {
            requests: c.requests.load(Ordering::Relaxed),
            bad_requests: c.bad_requests.load(Ordering::Relaxed),
            device_errors: c.device_errors.load(Ordering::Relaxed),
            unauthorized: c.unauthorized.load(Ordering::Relaxed),
            discovery_replies: c.discovery_replies.load(Ordering::Relaxed),
        }
    }

    fn next_transaction(&self) -> u32 {
        // 1..=u32::MAX, then round again (never 0).
        self.transaction
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| {
                Some(n.checked_add(1).unwrap_or(1))
            })
            .unwrap_or(1)
    }

    fn envelope(&self, req: &request::Request, value: Option<Value>, error: (u32, &str)) -> Value {
        let mut o = serde_json::Map::new();
        if let Some(v) = value {
            o.insert("Value".into(), v);
        }
        o.insert(
            "ClientTransactionID".into(),
            json!(req.client_transaction_id),
        );
        o.insert("ServerTransactionID".into(), json!(self.next_transaction()));
        o.insert("ErrorNumber".into(), json!(error.0));
        o.insert("ErrorMessage".into(), json!(error.1));
        Value::Object(o)
    }

    /// Answer one HTTP request (method, path, query, authorization header, body).
    pub async fn answer(
        &self,
        method: &str,
        path: &str,
        query: Option<&str>,
        authorization: Option<&str>,
        body: &[u8],
    ) -> (u16, &'static str, String) {
        self.counters.requests.fetch_add(1, Ordering::Relaxed);
        if let Some(users) = &self.cfg.users
            && !users.admits(authorization)
        {
            self.counters.unauthorized.fetch_add(1, Ordering::Relaxed);
            return (401, "text/plain", "authentication required".into());
        }
        let bad = |b: BadRequest| {
            self.counters.bad_requests.fetch_add(1, Ordering::Relaxed);
            (b.status, "text/plain", b.reason)
        };
        let req = match request::parse(method, path, query, body) {
            Ok(r) => r,
            Err(b) => return bad(b),
        };
        let value = match &req.route {
            Route::ApiVersions => json!([1]),
            Route::Description => json!({
                "ServerName": "Torus mount Alpaca server",
                "Manufacturer": "Universidad Sergio Arboleda (torus control stack)",
                "ManufacturerVersion": env!("CARGO_PKG_VERSION"),
                "Location": self.cfg.location,
            }),
            Route::ConfiguredDevices => json!([{
                "DeviceName": "Torus Mount",
                "DeviceType": "Telescope",
                "DeviceNumber": 0,
                "UniqueID": self.unique_id,
            }]),
            Route::Setup => {
                return (
                    200,
                    "text/html",
                    format!(
                        "<!doctype html><title>Torus Mount</title><h1>Torus Mount (Alpaca telescope 0)</h1>\
                         <p>Configured on the mount side: <code>config/torus.toml</code> and \
                         <code>torus client set</code>. This server is {}.</p>",
                        if self.cfg.device.read_only {
                            "read-only"
                        } else {
                            "read-write"
                        }
                    ),
                );
            }
            Route::Device { member } => {
                let (value, error) = match self.device.handle(member, &req).await {
                    Outcome::Bad(b) => return bad(b),
                    Outcome::Answer(Answer::Value(v)) => (Some(v), (0, String::new())),
                    Outcome::Answer(Answer::Done) => (None, (0, String::new())),
                    Outcome::Answer(Answer::Error(n, m)) => {
                        self.counters.device_errors.fetch_add(1, Ordering::Relaxed);
                        tracing::debug!(member, error = n, "{m}");
                        (None, (n, m))
                    }
                };
                let v = self.envelope(&req, value, (error.0, &error.1));
                return (200, "application/json", v.to_string());
            }
        };
        (
            200,
            "application/json",
            self.envelope(&req, Some(value), (0, "")).to_string(),
        )
    }

    async fn respond(&self, req: hyper::Request<Incoming>) -> Response<Body> {
        let (parts, body) = req.into_parts();
        let body = match Limited::new(body, request::MAX_BODY).collect().await {
            Ok(b) => b.to_bytes(),
            Err(e) => {
                self.counters.bad_requests.fetch_add(1, Ordering::Relaxed);
                return if e.is::<http_body_util::LengthLimitError>() {
                    text(
                        StatusCode::PAYLOAD_TOO_LARGE,
                        format!("the body exceeds {} bytes", request::MAX_BODY),
                    )
                } else {
                    text(StatusCode::BAD_REQUEST, format!("reading the body: {e}"))
                };
            }
        };
        let auth = parts
            .headers
            .get(header::AUTHORIZATION)
            .and_then(|h| h.to_str().ok());
        let (status, kind, out) = self
            .answer(
                parts.method.as_str(),
                parts.uri.path(),
                parts.uri.query(),
                auth,
                &body,
            )
            .await;
        let status = StatusCode::from_u16(status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
        let mut r = text(status, out);
        let kind = match kind {
            "application/json" => "application/json; charset=utf-8",
            "text/html" => "text/html; charset=utf-8",
            _ => "text/plain; charset=utf-8",
        };
        r.headers_mut()
            .insert(header::CONTENT_TYPE, header::HeaderValue::from_static(kind));
        if status == StatusCode::UNAUTHORIZED {
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Basic realm=\"Torus Alpaca\""),
            );
        }
        r
    }

    /// Bind the discovery socket, if discovery is configured. Bound before the server says it
    /// listens, so a probe sent as soon as it does is answered. A port in use is a warning:
    /// the HTTP server is what matters.
    pub async fn bind_discovery(&self) -> Option<UdpSocket> {
        let at = self.cfg.discovery?;
        match UdpSocket::bind(at).await {
            Ok(sock) => Some(sock),
            Err(e) => {
                tracing::warn!(
                    "Alpaca discovery not started: UDP {at}: {e} (another Alpaca server has it?)"
                );
                None
            }
        }
    }

    /// Serve HTTP(S) on `listener` (and discovery on `discovery`, from
    /// [`AlpacaServer::bind_discovery`]) until `stop`.
    pub async fn serve(
        self: Arc<Self>,
        listener: TcpListener,
        discovery: Option<UdpSocket>,
        stop: impl std::future::Future<Output = ()>,
    ) -> Result<AlpacaReport, ServeError> {
        let tls = self.cfg.tls.as_ref().map(tls_acceptor).transpose()?;
        let http_addr = listener
            .local_addr()
            .map_err(|e| ServeError::Listen(SocketAddr::from(([0, 0, 0, 0], 0)), e))?;
        let discovery =
            discovery.map(|sock| tokio::spawn(Arc::clone(&self).discovery(sock, http_addr)));
        let server = Arc::clone(&self);
        crate::http::serve(listener, tls, stop, move |req| {
            let server = Arc::clone(&server);
            async move { server.respond(req).await }
        })
        .await;
        if let Some(d) = discovery {
            d.abort();
        }
        Ok(self.report())
    }

    /// Answer discovery probes with the HTTP port. A server that listens on loopback only
    /// answers probes from loopback: a campus host could not reach the port it names.
    async fn discovery(self: Arc<Self>, sock: UdpSocket, http: SocketAddr) {
        let reply = json!({"AlpacaPort": http.port()}).to_string();
        let mut buf = [0u8; 512];
        loop {
            let (n, from) = match sock.recv_from(&mut buf).await {
                Ok(x) => x,
                Err(e) => {
                    tracing::warn!("discovery: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    continue;
                }
            };
            if !buf[..n].starts_with(DISCOVERY_PROBE) {
                continue;
            }
            if http.ip().is_loopback() && !from.ip().is_loopback() {
                continue;
            }
            match sock.send_to(reply.as_bytes(), from).await {
                Ok(_) => {
                    self.counters
                        .discovery_replies
                        .fetch_add(1, Ordering::Relaxed);
                }
                Err(e) => tracing::debug!(%from, "discovery reply: {e}"),
            }
        }
    }
}

#[cfg(test)]
mod tests;
