//! The web dashboard: one page, served by this binary (no build step, nothing to install), that
//! shows the mount live: per-axis plots of position, setpoint, rate, drive command and following
//! error over a scrolling minute; the telescope's state, pier side, tracking, target and time to
//! target; where the tube points on an alt/az sky chart with the horizon limit; the nodes with
//! their last-heard times; faults in words; the refusals with their reasons; the bus's load.
//!
//! * [`dashboard`]: what is shown, pure (samples and statuses in, one JSON frame out).
//! * This module: the HTTP(S) shell on hyper (as the Alpaca server), the page's files, and
//!   the frames as server-sent events: `GET /api/events` (10 frames/s, every browser the same
//!   serialised frame), `GET /api/frame` (the latest, for scripts).
//!
//! It shows; it does not command (no route changes anything): whoever reaches it sees the
//! telescope, so it listens on loopback unless told otherwise.

pub mod dashboard;

use std::convert::Infallible;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

use http_body_util::{BodyExt, Full, combinators::BoxBody};
use hyper::body::{Bytes, Frame};
use hyper::{Method, Response, StatusCode, header};
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc, watch};

use crate::alpaca::{AlpacaError, TlsFiles};
use crate::mount_client::MountClient;
use crate::service::{FRESH, TelescopeService};
use dashboard::Dashboard;

/// The dashboard's port by default.
pub const DEFAULT_PORT: u16 = 8080;
/// Frames per second sent to browsers: display rate, not the 100 Hz telemetry (which the
/// frames carry in full).
const FRAME_EVERY: Duration = Duration::from_millis(100);
/// How often the bridge's status document (nodes, bus counters) is asked for.
const STATUS_EVERY: Duration = Duration::from_secs(1);
/// Frames a browser may fall behind by before it misses some (counted).
const FRAMES_QUEUED: usize = 8;
/// Browsers at once.
const MAX_STREAMS: u64 = 64;

#[derive(Debug, Clone, Default)]
pub struct WebConfig {
    pub tls: Option<TlsFiles>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct WebReport {
    pub requests: u64,
    pub streams: u64,
    pub streams_refused: u64,
    /// Frames a slow browser missed.
    pub frames_dropped: u64,
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    streams: AtomicU64,
    streams_open: AtomicU64,
    streams_refused: AtomicU64,
    frames_dropped: AtomicU64,
}

pub struct WebServer<S> {
    mount: MountClient<S>,
    cfg: WebConfig,
    frames: broadcast::Sender<Bytes>,
    latest: watch::Sender<Bytes>,
    counters: Counters,
}

/// The page's files, in the binary.
struct Asset {
    path: &'static str,
    kind: &'static str,
    body: &'static [u8],
}

const ASSETS: &[Asset] = &[
    Asset {
        path: "/",
        kind: "text/html; charset=utf-8",
        body: include_bytes!("assets/index.html"),
    },
    Asset {
        path: "/app.js",
        kind: "text/javascript; charset=utf-8",
        body: include_bytes!("assets/app.js"),
    },
    Asset {
        path: "/style.css",
        kind: "text/css; charset=utf-8",
        body: include_bytes!("assets/style.css"),
    },
    Asset {
        path: "/vendor/uPlot.iife.min.js",
        kind: "text/javascript; charset=utf-8",
        body: include_bytes!("assets/vendor/uPlot.iife.min.js"),
    },
    Asset {
        path: "/vendor/uPlot.min.css",
        kind: "text/css; charset=utf-8",
        body: include_bytes!("assets/vendor/uPlot.min.css"),
    },
    Asset {
        path: "/vendor/uPlot.LICENSE",
        kind: "text/plain; charset=utf-8",
        body: include_bytes!("assets/vendor/uPlot.LICENSE"),
    },
];

type Body = BoxBody<Bytes, Infallible>;

fn full(status: StatusCode, kind: &'static str, body: impl Into<Bytes>) -> Response<Body> {
    let mut r = Response::new(Full::new(body.into()).boxed());
    *r.status_mut() = status;
    r.headers_mut()
        .insert(header::CONTENT_TYPE, header::HeaderValue::from_static(kind));
    r
}

/// One server-sent event carrying a JSON frame.
fn sse_event(json: &[u8]) -> Bytes {
    let mut event = Vec::with_capacity(json.len() + 8);
    event.extend_from_slice(b"data: ");
    event.extend_from_slice(json);
    event.extend_from_slice(b"\n\n");
    Bytes::from(event)
}

/// Server-sent events from a queue the frame loop fills; ends when the browser goes.
struct EventStream(mpsc::Receiver<Bytes>);

impl hyper::body::Body for EventStream {
    type Data = Bytes;
    type Error = Infallible;
    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Infallible>>> {
        self.0.poll_recv(cx).map(|b| b.map(|b| Ok(Frame::data(b))))
    }
}

/// Decrements the open-stream count when a stream ends, however it ends.
struct OpenStream<'a>(&'a AtomicU64);

impl Drop for OpenStream<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

impl<S: TelescopeService> WebServer<S> {
    pub fn new(service: S, cfg: WebConfig) -> Self {
        Self {
            // Read-only: nothing here commands.
            mount: MountClient::new(service, true),
            cfg,
            frames: broadcast::channel(FRAMES_QUEUED).0,
            latest: watch::channel(Bytes::from_static(b"{}")).0,
            counters: Counters::default(),
        }
    }

    pub fn report(&self) -> WebReport {
        let c = &self.counters;
        WebReport {
            requests: c.requests.load(Ordering::Relaxed),
            streams: c.streams.load(Ordering::Relaxed),
            streams_refused: c.streams_refused.load(Ordering::Relaxed),
            frames_dropped: c.frames_dropped.load(Ordering::Relaxed),
        }
    }

    /// Gather the mount's telemetry and statuses into a frame every [`FRAME_EVERY`].
    async fn frames(self: Arc<Self>) {
        let service = self.mount.service();
        let mut axes = service.axis_states();
        let mut dash = Dashboard::new();
        let (docs_tx, mut docs) = mpsc::channel(4);
        // The bridge's documents, asked beside the frames so a slow answer delays no frame;
        // the asker ends once this loop (its receiver) is gone.
        {
            let me = Arc::clone(&self);
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(STATUS_EVERY);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                let mut have_config = false;
                loop {
                    tick.tick().await;
                    if !have_config && let Ok(c) = me.mount.service().document("config").await {
                        have_config = docs_tx.send(("config", c)).await.is_ok();
                    }
                    match me.mount.service().document("status").await {
                        Ok(d) => {
                            if docs_tx.send(("status", d)).await.is_err() {
                                return;
                            }
                        }
                        Err(e) => tracing::debug!("dashboard: bridge status: {e}"),
                    }
                }
            })
        };
        let mut tick = tokio::time::interval(FRAME_EVERY);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut last_status_time = f64::NAN;
        loop {
            tick.tick().await;
            loop {
                match axes.try_recv() {
                    Ok(m) => dash.on_axis(&m),
                    Err(broadcast::error::TryRecvError::Lagged(n)) => {
                        tracing::debug!("dashboard: {n} axis states missed");
                    }
                    Err(_) => break,
                }
            }
            let view = service.view();
            if let Some(st) = &view.settings {
                dash.on_latitude(st.latitude_deg);
            }
            if let Some(s) = &view.status
                && s.time_s != last_status_time
            {
                last_status_time = s.time_s;
                dash.on_status(s);
            }
            while let Ok((name, doc)) = docs.try_recv() {
                let utc = view.status.as_ref().map_or(0.0, |s| s.utc_unix_s);
                match name {
                    "config" => dash.on_config_document(&doc),
                    _ => dash.on_status_document(&doc, utc),
                }
            }
            let frame = dash.frame(view.is_fresh(FRESH));
            let json = match serde_json::to_vec(&frame) {
                Ok(j) => j,
                Err(e) => {
                    tracing::warn!("dashboard frame: {e}");
                    continue;
                }
            };
            let event = sse_event(&json);
            self.latest.send_replace(Bytes::from(json));
            // No browser yet is fine.
            let _ = self.frames.send(event);
        }
    }

    fn events(self: &Arc<Self>) -> Response<Body> {
        let c = &self.counters;
        if c.streams_open.fetch_add(1, Ordering::Relaxed) >= MAX_STREAMS {
            c.streams_open.fetch_sub(1, Ordering::Relaxed);
            c.streams_refused.fetch_add(1, Ordering::Relaxed);
            return full(
                StatusCode::SERVICE_UNAVAILABLE,
                "text/plain; charset=utf-8",
                format!("{MAX_STREAMS} dashboards are open already"),
            );
        }
        c.streams.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = mpsc::channel(FRAMES_QUEUED);
        let mut frames = self.frames.subscribe();
        let me = Arc::clone(self);
        tokio::spawn(async move {
            let _open = OpenStream(&me.counters.streams_open);
            // Start with the latest frame, so the page fills at once.
            let first = sse_event(&me.latest.borrow().clone());
            if tx.send(first).await.is_err() {
                return;
            }
            loop {
                let frame = match frames.recv().await {
                    Ok(f) => f,
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        me.counters.frames_dropped.fetch_add(n, Ordering::Relaxed);
                        continue;
                    }
                    Err(broadcast::error::RecvError::Closed) => return,
                };
                match tx.try_send(frame) {
                    Ok(()) => {}
                    // A browser that does not keep up misses frames, never slows the others.
                    Err(mpsc::error::TrySendError::Full(_)) => {
                        me.counters.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(mpsc::error::TrySendError::Closed(_)) => return,
                }
            }
        });
        let mut r = Response::new(BodyExt::boxed(EventStream(rx)));
        let h = r.headers_mut();
        h.insert(
            header::CONTENT_TYPE,
            header::HeaderValue::from_static("text/event-stream"),
        );
        h.insert(
            header::CACHE_CONTROL,
            header::HeaderValue::from_static("no-store"),
        );
        r
    }

    /// One request: the page's files, the frames; nothing else.
    fn respond(self: &Arc<Self>, method: &Method, path: &str) -> Response<Body> {
        self.counters.requests.fetch_add(1, Ordering::Relaxed);
        if method != Method::GET && method != Method::HEAD {
            let mut r = full(
                StatusCode::METHOD_NOT_ALLOWED,
                "text/plain; charset=utf-8",
                format!("{method} {path}: the dashboard only shows (GET)"),
            );
            r.headers_mut()
                .insert(header::ALLOW, header::HeaderValue::from_static("GET, HEAD"));
            return r;
        }
        match path {
            "/api/events" => self.events(),
            "/api/frame" => full(
                StatusCode::OK,
                "application/json",
                self.latest.borrow().clone(),
            ),
            _ => match ASSETS.iter().find(|a| a.path == path) {
                Some(a) => full(StatusCode::OK, a.kind, Bytes::from_static(a.body)),
                None => full(
                    StatusCode::NOT_FOUND,
                    "text/plain; charset=utf-8",
                    format!("{path}: no such page (the dashboard is at /)"),
                ),
            },
        }
    }

    /// Serve HTTP(S) on `listener` until `stop`.
    pub async fn serve(
        self: Arc<Self>,
        listener: TcpListener,
        stop: impl std::future::Future<Output = ()>,
    ) -> Result<WebReport, AlpacaError> {
        let tls = self
            .cfg
            .tls
            .as_ref()
            .map(crate::alpaca::tls_acceptor)
            .transpose()?;
        let framer = tokio::spawn(Arc::clone(&self).frames());
        let server = Arc::clone(&self);
        crate::http::serve(listener, tls, stop, move |req: hyper::Request<_>| {
            let answer = server.respond(req.method(), req.uri().path());
            async move { answer }
        })
        .await;
        framer.abort();
        Ok(self.report())
    }
}

#[cfg(test)]
mod tests;
