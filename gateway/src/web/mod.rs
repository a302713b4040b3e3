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
//! Whoever reaches it sees the telescope, so it listens on loopback unless told otherwise.
//! Commands need a login ([`auth`]: the router's own users and rights): `POST /api/login`
//! (over HTTPS, or from this machine), `GET /api/me`, `POST /api/command` ([`commands`]),
//! `POST /api/logout`. An operator's command goes out through their own link to the router; an
//! observer's is refused here, and would be at the router.

pub mod auth;
pub mod commands;
pub mod dashboard;

use std::convert::Infallible;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;
use torus_protocol::documents::{ConfigDocument, StatusDocument};
use torus_protocol::telescope::TrackMode;

use http_body_util::{BodyExt, Full, Limited, combinators::BoxBody};
use hyper::body::{Bytes, Frame, Incoming};
use hyper::{Method, Request, Response, StatusCode, header};
use tokio::net::TcpListener;
use tokio::sync::{broadcast, mpsc, watch};

use crate::mount_client::MountClient;
use crate::service::{FRESH, TelescopeService};
use crate::serving::{ServeError, TlsFiles};
use auth::{Accounts, Role, Session, Sessions};
use commands::{Commander, NoCommands, PageCommand};
use dashboard::Dashboard;

/// A document of the bridge's, asked beside the frames.
enum Bridged {
    Config(ConfigDocument),
    Status(StatusDocument),
}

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
/// The largest login or command body.
const MAX_BODY: usize = 4096;
/// A failed login waits this long before its answer: guessing passwords is slow.
const LOGIN_FAILURE_DELAY: Duration = Duration::from_millis(400);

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
    pub logins: u64,
    pub logins_refused: u64,
    /// Commands sent to the mount (whatever its verdict), and refused here (no session, an
    /// observer's, a bad token or body).
    pub commands: u64,
    pub commands_refused: u64,
}

#[derive(Default)]
struct Counters {
    requests: AtomicU64,
    streams: AtomicU64,
    streams_open: AtomicU64,
    streams_refused: AtomicU64,
    frames_dropped: AtomicU64,
    logins: AtomicU64,
    logins_refused: AtomicU64,
    commands: AtomicU64,
    commands_refused: AtomicU64,
}

pub struct WebServer<S, C: Commander = NoCommands> {
    mount: MountClient<S>,
    cfg: WebConfig,
    frames: broadcast::Sender<Bytes>,
    latest: watch::Sender<Bytes>,
    /// The sky the mount cannot reach (`GET /api/working-area`), once the bridge said.
    working_area: watch::Sender<Bytes>,
    counters: Counters,
    /// Who may log in; none: nobody (the dashboard only shows).
    accounts: Option<Accounts>,
    commander: C,
    sessions: Sessions<C::Link>,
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

/// An API answer: JSON, never cached.
fn json(status: StatusCode, value: &serde_json::Value) -> Response<Body> {
    let mut r = full(status, "application/json", value.to_string());
    r.headers_mut().insert(
        header::CACHE_CONTROL,
        header::HeaderValue::from_static("no-store"),
    );
    r
}

fn refusal(status: StatusCode, reason: impl std::fmt::Display) -> Response<Body> {
    json(status, &serde_json::json!({ "error": reason.to_string() }))
}

fn header_str(req: &Request<Incoming>, name: impl header::AsHeaderName) -> Option<&str> {
    req.headers().get(name).and_then(|v| v.to_str().ok())
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Login {
    user: String,
    password: String,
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
    /// A dashboard that shows and takes no logins.
    pub fn new(service: S, cfg: WebConfig) -> Self {
        Self::with_commands(service, cfg, None, NoCommands)
    }
}

impl<S: TelescopeService, C: Commander> WebServer<S, C> {
    /// A dashboard `accounts` log in to; operators' commands go through `commander`.
    pub fn with_commands(
        service: S,
        cfg: WebConfig,
        accounts: Option<Accounts>,
        commander: C,
    ) -> Self {
        Self {
            // The shared link only reads: commands go through each operator's own.
            mount: MountClient::new(service, true),
            cfg,
            frames: broadcast::channel(FRAMES_QUEUED).0,
            latest: watch::channel(Bytes::from_static(b"{}")).0,
            working_area: watch::channel(Bytes::from_static(b"{\"cells\":[]}")).0,
            counters: Counters::default(),
            accounts,
            commander,
            sessions: Sessions::default(),
        }
    }

    pub fn report(&self) -> WebReport {
        let c = &self.counters;
        let n = |a: &AtomicU64| a.load(Ordering::Relaxed);
        WebReport {
            requests: n(&c.requests),
            streams: n(&c.streams),
            streams_refused: n(&c.streams_refused),
            frames_dropped: n(&c.frames_dropped),
            logins: n(&c.logins),
            logins_refused: n(&c.logins_refused),
            commands: n(&c.commands),
            commands_refused: n(&c.commands_refused),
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
                    if !have_config {
                        match me.mount.service().read::<ConfigDocument>().await {
                            Ok(c) => have_config = docs_tx.send(Bridged::Config(c)).await.is_ok(),
                            Err(e) => tracing::debug!("dashboard: bridge configuration: {e}"),
                        }
                    }
                    match me.mount.service().read::<StatusDocument>().await {
                        Ok(d) => {
                            if docs_tx.send(Bridged::Status(d)).await.is_err() {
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
            while let Ok(doc) = docs.try_recv() {
                let utc = view.status.as_ref().map_or(0.0, |s| s.utc_unix_s);
                match doc {
                    Bridged::Config(c) => {
                        dash.on_config_document(&c);
                        match serde_json::to_string(&c.telescope.unreachable_sky) {
                            Ok(w) => {
                                self.working_area.send_replace(Bytes::from(w));
                            }
                            Err(e) => tracing::warn!("dashboard: working area: {e}"),
                        }
                    }
                    Bridged::Status(d) => dash.on_status_document(&d, utc),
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

    /// One request: the page's files, the frames, logins and commands; nothing else.
    async fn respond(self: Arc<Self>, req: Request<Incoming>) -> Response<Body> {
        self.counters.requests.fetch_add(1, Ordering::Relaxed);
        let path = req.uri().path().to_string();
        let method = req.method().clone();
        let posted = matches!(path.as_str(), "/api/login" | "/api/logout" | "/api/command");
        if posted && method == Method::POST {
            if let Err(why) = self.same_origin(&req) {
                self.counters
                    .commands_refused
                    .fetch_add(1, Ordering::Relaxed);
                return refusal(StatusCode::FORBIDDEN, why);
            }
            return match path.as_str() {
                "/api/login" => self.login(req).await,
                "/api/logout" => self.logout(&req),
                _ => self.command(req).await,
            };
        }
        if method != Method::GET && method != Method::HEAD || posted {
            let allow = if posted { "POST" } else { "GET, HEAD" };
            let mut r = full(
                StatusCode::METHOD_NOT_ALLOWED,
                "text/plain; charset=utf-8",
                format!("{method} {path}: use {allow}"),
            );
            r.headers_mut()
                .insert(header::ALLOW, header::HeaderValue::from_static(allow));
            return r;
        }
        if path == "/api/me" {
            return self.me(&req);
        }
        self.show(&path)
    }

    /// What a GET shows.
    fn show(self: &Arc<Self>, path: &str) -> Response<Body> {
        match path {
            "/api/events" => self.events(),
            "/api/frame" => full(
                StatusCode::OK,
                "application/json",
                self.latest.borrow().clone(),
            ),
            // The tracking menu, from the vocabulary (every mode a person picks, then off).
            "/api/track-modes" => json(
                StatusCode::OK,
                &serde_json::json!(
                    TrackMode::rates()
                        .filter(|m| *m != TrackMode::Custom)
                        .chain([TrackMode::Off])
                        .map(TrackMode::label)
                        .collect::<Vec<_>>()
                ),
            ),
            "/api/working-area" => full(
                StatusCode::OK,
                "application/json",
                self.working_area.borrow().clone(),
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

    /// The live session a request's cookie names, and its token.
    fn session(&self, req: &Request<Incoming>) -> Option<(String, Session<C::Link>)> {
        let token = auth::cookie_token(header_str(req, header::COOKIE))?;
        self.sessions.get(token).map(|s| (token.to_string(), s))
    }

    /// A browser says where a POST comes from: it must be this dashboard's own page.
    fn same_origin(&self, req: &Request<Incoming>) -> Result<(), String> {
        let Some(origin) = header_str(req, header::ORIGIN) else {
            // Not a browser's cross-site request (those carry an Origin): scripts and curl.
            return Ok(());
        };
        let scheme = if self.cfg.tls.is_some() {
            "https"
        } else {
            "http"
        };
        let host = header_str(req, header::HOST).unwrap_or("");
        if origin == format!("{scheme}://{host}") {
            Ok(())
        } else {
            Err(format!("a request from {origin} is not this dashboard's"))
        }
    }

    fn private(&self, req: &Request<Incoming>) -> bool {
        let peer = req.extensions().get::<crate::http::Peer>().map(|p| p.0);
        password_may_travel(self.cfg.tls.is_some(), peer)
    }

    fn me(&self, req: &Request<Incoming>) -> Response<Body> {
        let logins = self.accounts.is_some();
        let body = match self.session(req) {
            Some((_, s)) => serde_json::json!({
                "user": s.user, "role": s.role, "csrf": s.csrf, "logins": logins,
            }),
            None => serde_json::json!({ "user": null, "role": null, "logins": logins }),
        };
        json(StatusCode::OK, &body)
    }

    async fn login(self: &Arc<Self>, req: Request<Incoming>) -> Response<Body> {
        let c = &self.counters;
        let Some(accounts) = &self.accounts else {
            c.logins_refused.fetch_add(1, Ordering::Relaxed);
            return refusal(
                StatusCode::FORBIDDEN,
                "this dashboard takes no logins (torus web --router-config FILE sets them up)",
            );
        };
        if !self.private(&req) {
            c.logins_refused.fetch_add(1, Ordering::Relaxed);
            return refusal(
                StatusCode::FORBIDDEN,
                "logins only over HTTPS (or from this machine): the password would travel in the clear",
            );
        }
        let body = match read_body(req).await {
            Ok(b) => b,
            Err(r) => return r,
        };
        let login: Login = match serde_json::from_slice(&body) {
            Ok(l) => l,
            Err(e) => {
                c.logins_refused.fetch_add(1, Ordering::Relaxed);
                return refusal(
                    StatusCode::BAD_REQUEST,
                    format!("a login is {{\"user\": …, \"password\": …}}: {e}"),
                );
            }
        };
        let Some(role) = accounts.check(&login.user, &login.password) else {
            c.logins_refused.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(user = %login.user, "dashboard: login refused");
            tokio::time::sleep(LOGIN_FAILURE_DELAY).await;
            return refusal(StatusCode::UNAUTHORIZED, "unknown user or wrong password");
        };
        let link = match role {
            Role::Operator => match self.commander.open(&login.user, &login.password).await {
                Ok(l) => Some(l),
                Err(e) => {
                    c.logins_refused.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(user = %login.user, "dashboard: {e}");
                    return refusal(StatusCode::BAD_GATEWAY, e);
                }
            },
            Role::Observer => None,
        };
        let (token, session) = match self.sessions.open(&login.user, role, link) {
            Ok(x) => x,
            Err(e) => return refusal(StatusCode::INTERNAL_SERVER_ERROR, e),
        };
        c.logins.fetch_add(1, Ordering::Relaxed);
        tracing::info!(user = %session.user, ?role, "dashboard: logged in");
        let mut r = json(
            StatusCode::OK,
            &serde_json::json!({
                "user": session.user, "role": session.role, "csrf": session.csrf, "logins": true,
            }),
        );
        with_cookie(&mut r, &auth::set_cookie(&token, self.cfg.tls.is_some()));
        r
    }

    fn logout(&self, req: &Request<Incoming>) -> Response<Body> {
        if let Some((token, s)) = self.session(req) {
            self.sessions.close(&token);
            tracing::info!(user = %s.user, "dashboard: logged out");
        }
        let mut r = json(StatusCode::OK, &serde_json::json!({ "user": null }));
        with_cookie(&mut r, &auth::clear_cookie(self.cfg.tls.is_some()));
        r
    }

    async fn command(self: &Arc<Self>, req: Request<Incoming>) -> Response<Body> {
        let refused = |status, why: &str| {
            self.counters
                .commands_refused
                .fetch_add(1, Ordering::Relaxed);
            refusal(status, why)
        };
        let Some((_, session)) = self.session(&req) else {
            return refused(
                StatusCode::UNAUTHORIZED,
                "log in first: commands need an operator",
            );
        };
        let csrf_ok =
            header_str(&req, auth::CSRF_HEADER).is_some_and(|t| auth::same_token(t, &session.csrf));
        if !csrf_ok {
            tracing::warn!(user = %session.user, "dashboard: a command without its session's token");
            return refused(
                StatusCode::FORBIDDEN,
                "missing or wrong x-torus-csrf: send commands from the dashboard's page",
            );
        }
        let (Role::Operator, Some(link)) = (session.role, &session.link) else {
            tracing::warn!(user = %session.user, "dashboard: an observer's command refused");
            return refused(
                StatusCode::FORBIDDEN,
                &format!("{} is an observer: observers do not command", session.user),
            );
        };
        let body = match read_body(req).await {
            Ok(b) => b,
            Err(r) => {
                self.counters
                    .commands_refused
                    .fetch_add(1, Ordering::Relaxed);
                return r;
            }
        };
        let cmd = match PageCommand::parse(&body) {
            Ok(c) => c,
            Err(e) => return refused(StatusCode::BAD_REQUEST, &e),
        };
        self.counters.commands.fetch_add(1, Ordering::Relaxed);
        let verdict = self.commander.send(link, cmd.outgoing()).await;
        tracing::info!(user = %session.user, ?cmd, verdict = verdict.verdict, reason = %verdict.reason, "dashboard: command");
        let status = if verdict.verdict == "failed" {
            StatusCode::BAD_GATEWAY
        } else {
            StatusCode::OK
        };
        json(status, &serde_json::json!(verdict))
    }

    /// Serve HTTP(S) on `listener` until `stop`.
    pub async fn serve(
        self: Arc<Self>,
        listener: TcpListener,
        stop: impl std::future::Future<Output = ()>,
    ) -> Result<WebReport, ServeError> {
        let tls = self
            .cfg
            .tls
            .as_ref()
            .map(crate::serving::tls_acceptor)
            .transpose()?;
        let framer = tokio::spawn(Arc::clone(&self).frames());
        let server = Arc::clone(&self);
        crate::http::serve(listener, tls, stop, move |req: Request<Incoming>| {
            Arc::clone(&server).respond(req)
        })
        .await;
        framer.abort();
        Ok(self.report())
    }
}

/// Whether a password may travel on a connection: over HTTPS, or from this machine.
fn password_may_travel(tls: bool, peer: Option<std::net::SocketAddr>) -> bool {
    tls || peer.is_some_and(|p| p.ip().is_loopback())
}

/// A login's or a command's body, at most [`MAX_BODY`] bytes.
async fn read_body(req: Request<Incoming>) -> Result<Bytes, Response<Body>> {
    match Limited::new(req.into_body(), MAX_BODY).collect().await {
        Ok(b) => Ok(b.to_bytes()),
        Err(e) => Err(refusal(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!("a body of at most {MAX_BODY} bytes: {e}"),
        )),
    }
}

/// `Set-Cookie: value` on `r` (our cookies are hex tokens and fixed attributes: always a valid
/// header value).
fn with_cookie(r: &mut Response<Body>, value: &str) {
    if let Ok(v) = header::HeaderValue::from_str(value) {
        r.headers_mut().insert(header::SET_COOKIE, v);
    }
}

#[cfg(test)]
mod tests;
