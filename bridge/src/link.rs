//! A client's link to the mount through the bridge: the telescope's status and settings as the
//! bridge publishes them, the telescope service (a command in, the mount's verdict out) and the
//! configuration documents. Every gateway (Alpaca, INDI, LX200, the dashboard) stands on this
//! and holds no mount logic of its own.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use tokio::sync::{broadcast, watch};
use torus_protocol::remote::{
    AxisStateMsg, Payload, TelescopeCommandMsg, TelescopeReplyMsg, TelescopeSettingsMsg,
    TelescopeStatusMsg, VERSION,
};
use zenoh::bytes::Encoding;

/// How long the telescope service may take to answer (the mount answers within a cycle; the
/// rest is the network).
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("--connect tcp/HOST:PORT is required (the bridge, or the observatory router)")]
    NoEndpoint,
    #[error("--user and --password go together")]
    HalfCredentials,
    #[error("--tls-cert and --tls-key go together (the client's certificate and its key)")]
    HalfTlsIdentity,
    #[error(
        "{0}: TLS files are given but this endpoint is not tls/…: it would travel in the clear"
    )]
    TlsOnPlainEndpoint(String),
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(
        "no answer on {0} within {1:?}: is the bridge running, and may this user ask it (operator)?"
    )]
    NoAnswer(String, Duration),
    #[error("{key}: {reason}")]
    Refused { key: String, reason: String },
    #[error("{0}: {1}")]
    Decode(String, torus_protocol::remote::RemoteError),
    #[error("{0}: not JSON: {1}")]
    NotJson(String, serde_json::Error),
    #[error(transparent)]
    Document(#[from] torus_protocol::documents::DocumentError),
}

fn z(e: impl std::fmt::Display) -> LinkError {
    LinkError::Zenoh(e.to_string())
}

/// Where the mount is and who we are to it.
#[derive(Debug, Clone, Default)]
pub struct LinkOptions {
    pub connect: Vec<String>,
    pub prefix: String,
    pub user: Option<String>,
    pub password: Option<String>,
    /// How to check the router over `tls/` endpoints, and the certificate to show it.
    pub tls: Option<ClientTls>,
}

/// A client's TLS files (PEM): the CA that signed the router's certificate, and for mutual
/// TLS this client's certificate and key (its identity in the router's access control).
#[derive(Debug, Clone, Default)]
pub struct ClientTls {
    pub root_ca: PathBuf,
    pub certificate: Option<PathBuf>,
    pub private_key: Option<PathBuf>,
}

/// The telescope as last heard.
#[derive(Debug, Clone, Default)]
pub struct MountView {
    pub status: Option<TelescopeStatusMsg>,
    /// When `status` arrived (published, or in a service reply).
    pub heard: Option<Instant>,
    pub settings: Option<TelescopeSettingsMsg>,
    /// Each axis as its controller last reported it (ascension, declination): state, faults.
    pub axes: [Option<AxisStateMsg>; 2],
    /// The last status came with a service reply: a published status from before it (same
    /// cycle or earlier, overtaken on the way) must not replace it.
    after_reply: bool,
}

impl MountView {
    /// Whether the mount was heard within `within`.
    pub fn is_fresh(&self, within: Duration) -> bool {
        self.heard.is_some_and(|t| t.elapsed() <= within)
    }

    /// A status newer than the one held: later in the mount's time, or from a stack that
    /// restarted (its clock far behind).
    fn take_status(&mut self, s: TelescopeStatusMsg, from_reply: bool) {
        if let Some(old) = &self.status {
            let restarted = s.time_s < old.time_s - 5.0;
            let newer = if self.after_reply && !from_reply {
                s.time_s > old.time_s
            } else {
                s.time_s >= old.time_s
            };
            if !(newer || restarted) {
                return;
            }
        }
        self.status = Some(s);
        self.heard = Some(Instant::now());
        self.after_reply = from_reply;
    }
}

/// A Zenoh client session to the bridge (or through the observatory router).
pub struct MountLink {
    session: zenoh::Session,
    prefix: String,
    view: watch::Sender<MountView>,
    axis_states: broadcast::Sender<AxisStateMsg>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

/// Axis states a slow reader of [`MountLink::axis_states`] may fall behind by (2 s of both
/// axes at 100 Hz) before it misses some.
pub const AXIS_STATES_HELD: usize = 400;

impl MountLink {
    /// Open the session and subscribe to the telescope's status and settings. Returns at once;
    /// the view fills as the bridge publishes (10 Hz status, settings every second).
    pub async fn connect(o: &LinkOptions) -> Result<Self, LinkError> {
        let mut zc = client_config(o)?;
        // A gateway outlives the bridge's restarts: keep reconnecting in the background.
        for (k, v) in [
            ("connect/timeout_ms", "0"),
            ("connect/exit_on_failure", "false"),
        ] {
            zc.insert_json5(k, v).map_err(z)?;
        }
        let session = crate::open(zc).await.map_err(z)?;
        let prefix = o.prefix.trim_end_matches('/').to_string();
        let (view, _) = watch::channel(MountView::default());
        let tx = view.clone();
        let status = session
            .declare_subscriber(format!("{prefix}/mount/telescope/status"))
            .callback(move |sample| {
                match TelescopeStatusMsg::decode(&sample.payload().to_bytes()) {
                    Ok(s) => {
                        tx.send_modify(|v| v.take_status(s, false));
                    }
                    Err(e) => tracing::warn!("telescope status: {e}"),
                }
            })
            .await
            .map_err(z)?;
        let tx = view.clone();
        let settings = session
            .declare_subscriber(format!("{prefix}/mount/telescope/settings"))
            .callback(move |sample| {
                match TelescopeSettingsMsg::decode(&sample.payload().to_bytes()) {
                    Ok(s) => {
                        tx.send_modify(|v| v.settings = Some(s));
                    }
                    Err(e) => tracing::warn!("telescope settings: {e}"),
                }
            })
            .await
            .map_err(z)?;
        let tx = view.clone();
        let (axis_tx, _) = broadcast::channel(AXIS_STATES_HELD);
        let every = axis_tx.clone();
        let axes = session
            .declare_subscriber(format!("{prefix}/axis/*/state"))
            .callback(
                move |sample| match AxisStateMsg::decode(&sample.payload().to_bytes()) {
                    // Up to 100 Hz: held without waking the view's watchers, which the 10 Hz
                    // telescope status wakes; every one to those who plot them.
                    Ok(a) => {
                        let i = usize::from(a.axis.min(1));
                        // No receiver is fine.
                        let _ = every.send(a.clone());
                        tx.send_if_modified(|v| {
                            v.axes[i] = Some(a);
                            false
                        });
                    }
                    Err(e) => tracing::warn!("axis state: {e}"),
                },
            )
            .await
            .map_err(z)?;
        Ok(Self {
            session,
            prefix,
            view,
            axis_states: axis_tx,
            _subscribers: vec![status, settings, axes],
        })
    }

    /// The telescope as last heard.
    pub fn view(&self) -> MountView {
        self.view.borrow().clone()
    }

    /// Changes of the view, for a gateway that pushes updates (INDI, the dashboard).
    pub fn subscribe(&self) -> watch::Receiver<MountView> {
        self.view.subscribe()
    }

    /// Every axis state as it arrives (the view keeps only the last), for plots.
    pub fn axis_states(&self) -> broadcast::Receiver<AxisStateMsg> {
        self.axis_states.subscribe()
    }

    /// The telescope service: send `cmd`, return the mount's verdict and the status it led
    /// to (which the view takes at once, so a slew shows as slewing from the reply on).
    pub async fn request(&self, cmd: &TelescopeCommandMsg) -> Result<TelescopeReplyMsg, LinkError> {
        let r = ask_telescope(&self.session, &self.prefix, cmd).await?;
        if let Some(s) = &r.status {
            let s = s.clone();
            self.view.send_modify(|v| v.take_status(s, true));
        }
        Ok(r)
    }

    /// Apply a setting the mount accepted to the view at once, so reading it back right after
    /// writing it shows the new value (the mount's own report follows within a second).
    pub fn note_setting(&self, key: torus_protocol::can::SettingKey, value: f64) {
        self.view.send_modify(|v| {
            if let Some(s) = &mut v.settings {
                let mut values = s.values();
                values[key as usize] = value;
                *s = TelescopeSettingsMsg::from_values(values);
            }
        });
    }

    /// One of the bridge's JSON documents (`config/<name>`: config, models, gains, status,
    /// pointing).
    pub async fn document(&self, name: &str) -> Result<serde_json::Value, LinkError> {
        let key = format!("{}/config/{name}", self.prefix);
        let timeout = Duration::from_secs(3);
        let replies = self.session.get(&key).timeout(timeout).await.map_err(z)?;
        let reply = replies
            .recv_async()
            .await
            .map_err(|_| LinkError::NoAnswer(key.clone(), timeout))?;
        let sample = reply.result().map_err(|e| LinkError::Refused {
            key: key.clone(),
            reason: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
        })?;
        serde_json::from_slice(&sample.payload().to_bytes()).map_err(|e| LinkError::NotJson(key, e))
    }

    pub async fn close(self) -> Result<(), LinkError> {
        self.session.close().await.map_err(z)
    }
}

/// A client session's configuration: the endpoints, the user if there is one, and the TLS
/// files if the link is TLS.
pub fn client_config(o: &LinkOptions) -> Result<zenoh::Config, LinkError> {
    if o.connect.is_empty() {
        return Err(LinkError::NoEndpoint);
    }
    let mut zc = crate::zenoh_config("client", &[], &o.connect, None).map_err(z)?;
    let mut set = |k: &str, v: &str| -> Result<(), LinkError> {
        zc.insert_json5(k, &serde_json::to_string(v).map_err(z)?)
            .map_err(z)
    };
    match (&o.user, &o.password) {
        (Some(u), Some(p)) => {
            set("transport/auth/usrpwd/user", u)?;
            set("transport/auth/usrpwd/password", p)?;
        }
        (None, None) => {}
        _ => return Err(LinkError::HalfCredentials),
    }
    if let Some(t) = &o.tls {
        // A CA given for a plain endpoint is a mistake that would leave the link open.
        if let Some(plain) = o.connect.iter().find(|e| !e.starts_with("tls/")) {
            return Err(LinkError::TlsOnPlainEndpoint(plain.clone()));
        }
        set(
            "transport/link/tls/root_ca_certificate",
            &path_str(&t.root_ca)?,
        )?;
        match (&t.certificate, &t.private_key) {
            (Some(c), Some(k)) => {
                set("transport/link/tls/connect_certificate", &path_str(c)?)?;
                set("transport/link/tls/connect_private_key", &path_str(k)?)?;
                // Zenoh presents a client certificate only when told mTLS is on.
                zc.insert_json5("transport/link/tls/enable_mtls", "true")
                    .map_err(z)?;
            }
            (None, None) => {}
            _ => return Err(LinkError::HalfTlsIdentity),
        }
    }
    Ok(zc)
}

fn path_str(p: &std::path::Path) -> Result<String, LinkError> {
    p.to_str()
        .map(str::to_string)
        .ok_or_else(|| z(format!("{}: not UTF-8", p.display())))
}

/// The telescope service on `session`: send `cmd`, return the mount's verdict.
async fn ask_telescope(
    session: &zenoh::Session,
    prefix: &str,
    cmd: &TelescopeCommandMsg,
) -> Result<TelescopeReplyMsg, LinkError> {
    let key = format!("{prefix}/mount/telescope/request");
    let encoding = Encoding::APPLICATION_OCTET_STREAM
        .with_schema(format!("torus/{VERSION}/TelescopeCommandMsg"));
    let replies = session
        .get(&key)
        .payload(cmd.encode())
        .encoding(encoding)
        .timeout(REQUEST_TIMEOUT)
        .await
        .map_err(z)?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| LinkError::NoAnswer(key.clone(), REQUEST_TIMEOUT))?;
    let sample = reply.result().map_err(|e| LinkError::Refused {
        key: key.clone(),
        reason: String::from_utf8_lossy(&e.payload().to_bytes()).into_owned(),
    })?;
    TelescopeReplyMsg::decode(&sample.payload().to_bytes()).map_err(|e| LinkError::Decode(key, e))
}

/// One person's commands, in their own session with their own credentials, so the router's
/// access control judges each command by who sent it (a gateway's shared session reads as an
/// observer). Nothing is subscribed: the shared [`MountLink`] shows the result.
pub struct CommandLink {
    session: zenoh::Session,
    prefix: String,
}

impl CommandLink {
    /// Open the session; fails if the router refuses the credentials or cannot be reached.
    pub async fn connect(o: &LinkOptions) -> Result<Self, LinkError> {
        let session = crate::open(client_config(o)?).await.map_err(z)?;
        Ok(Self {
            session,
            prefix: o.prefix.trim_end_matches('/').to_string(),
        })
    }

    /// The telescope service: the mount's verdict on `cmd`.
    pub async fn request(&self, cmd: &TelescopeCommandMsg) -> Result<TelescopeReplyMsg, LinkError> {
        ask_telescope(&self.session, &self.prefix, cmd).await
    }

    /// A mount command (e-stop, clear faults, ...) to the axes in `axes` (bit 0 ascension,
    /// bit 1 declination). Published: the router drops it silently for a user without the
    /// right, and the mount's status shows its effect.
    pub async fn mount_command(
        &self,
        command: torus_protocol::remote::RemoteCommand,
        axes: u8,
    ) -> Result<(), LinkError> {
        let key = format!("{}/mount/command", self.prefix);
        self.session
            .put(&key, crate::command_payload(command, axes))
            .encoding(
                Encoding::APPLICATION_OCTET_STREAM
                    .with_schema(format!("torus/{VERSION}/MountCommandMsg")),
            )
            .await
            .map_err(z)
    }

    pub async fn close(self) -> Result<(), LinkError> {
        self.session.close().await.map_err(z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use torus_protocol::can::TelescopeState;

    fn status(time_s: f64, state: TelescopeState) -> TelescopeStatusMsg {
        TelescopeStatusMsg {
            time_s,
            ..TelescopeStatusMsg::new(state)
        }
    }

    /// The reply's status (Slewing) is not undone by a published status of the same cycle that
    /// was sent before the command was carried out; later ones, and a restarted stack's, win.
    #[test]
    fn a_service_reply_is_not_overtaken_by_an_older_publication() {
        let mut v = MountView::default();
        v.take_status(status(10.0, TelescopeState::Stopped), false);
        v.take_status(status(10.1, TelescopeState::Slewing), true);
        v.take_status(status(10.1, TelescopeState::Stopped), false);
        v.take_status(status(10.0, TelescopeState::Stopped), false);
        assert_eq!(
            v.status.as_ref().map(|s| s.state),
            Some(TelescopeState::Slewing)
        );
        v.take_status(status(10.2, TelescopeState::Slewing), false);
        v.take_status(status(10.2, TelescopeState::Tracking), false);
        assert_eq!(
            v.status.as_ref().map(|s| s.state),
            Some(TelescopeState::Tracking)
        );
        v.take_status(status(0.1, TelescopeState::Parked), false);
        assert_eq!(
            v.status.as_ref().map(|s| s.state),
            Some(TelescopeState::Parked)
        );
    }
}
