//! A client of the bridge, as the `torus client …` commands and the CLI's tools use it: one
//! session (with what went wrong said when it cannot open), the requests and the bridge's
//! verdicts as JSON documents, the credentials a client reads from files. The gateways stand on
//! [`crate::MountLink`] instead: a long-lived link with a fresh view of the mount.

use std::time::Duration;

use anyhow::{Context, bail};
use serde_json::json;
use torus_control::axis::Axis;
use torus_protocol::can::SetpointMode;
use torus_protocol::documents::{Document, DocumentError};
use torus_protocol::remote::{AxisStateMsg, MountStatusMsg, Payload, RemoteCommand};

use crate::LinkOptions as ClientOptions;

/// Check that a secret file (a password, a private key) exists and only its owner may read it.
pub fn private_file(path: &std::path::Path, what: &str) -> anyhow::Result<()> {
    let meta = std::fs::metadata(path).with_context(|| format!("{what} {}", path.display()))?;
    if !meta.is_file() {
        bail!("{what} {}: not a file", path.display());
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = meta.permissions().mode();
        if mode & 0o077 != 0 {
            bail!(
                "{what} {}: mode {:o}: others can read it; chmod 600 it",
                path.display(),
                mode & 0o777
            );
        }
    }
    Ok(())
}

/// A password from a file only its owner may read (a command line is visible to every local
/// user): the file's first line, trimmed.
pub fn password_file(path: &std::path::Path) -> anyhow::Result<String> {
    private_file(path, "--password-file")?;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--password-file {}", path.display()))?;
    let password = text.lines().next().unwrap_or("").trim().to_string();
    if password.is_empty() {
        bail!("--password-file {}: empty", path.display());
    }
    Ok(password)
}

/// The password to use: `--password-file`, else `--password`/`TORUS_PASSWORD`.
pub fn password(
    file: Option<&std::path::Path>,
    given: Option<String>,
) -> anyhow::Result<Option<String>> {
    match file {
        Some(f) => password_file(f).map(Some),
        None => Ok(given),
    }
}

/// A client session to the router or bridge of `o`.
pub async fn session(o: &ClientOptions) -> anyhow::Result<zenoh::Session> {
    let zc = crate::client_config(o)?;
    crate::open(zc).await.with_context(|| {
        let tls = o.connect.iter().any(|e| e.starts_with("tls/"));
        format!(
            "connecting to {:?}{}",
            o.connect,
            if tls {
                " (over TLS the router takes only certificates its CA signed and that have not expired: --zenoh-ca, --zenoh-cert, --zenoh-key; its log says which check failed)"
            } else {
                ""
            }
        )
    })
}

/// `torus client setpoint`: one setpoint, then the bridge's verdict from `mount/status`.
pub async fn setpoint(
    o: &ClientOptions,
    axis: Axis,
    mode: SetpointMode,
    value: f64,
) -> anyhow::Result<serde_json::Value> {
    let key = format!("{}/axis/{}/setpoint", o.prefix, axis.name());
    request(o, key, "SetpointMsg", crate::setpoint_payload(mode, value)).await
}

/// `torus client command`.
pub async fn command(
    o: &ClientOptions,
    command: RemoteCommand,
    axes: u8,
) -> anyhow::Result<serde_json::Value> {
    let key = format!("{}/mount/command", o.prefix);
    request(
        o,
        key,
        "MountCommandMsg",
        crate::command_payload(command, axes),
    )
    .await
}

/// `torus client goto|track|park|unpark|stop`: the mount node's verdict (through the bridge),
/// then the telescope's status.
pub async fn telescope(
    o: &ClientOptions,
    m: torus_protocol::remote::TelescopeCommandMsg,
) -> anyhow::Result<serde_json::Value> {
    use torus_protocol::can::RefusalCode;
    use torus_protocol::remote::TelescopeReplyMsg;
    // The telescope service: the command as a query, the mount's verdict as the reply.
    let s = session(o).await?;
    let key = format!("{}/mount/telescope/request", o.prefix);
    let encoding = zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(format!(
        "torus/{}/TelescopeCommandMsg",
        torus_protocol::remote::VERSION
    ));
    let replies = s
        .get(&key)
        .payload(m.encode())
        .encoding(encoding)
        .timeout(Duration::from_secs(5))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let Ok(reply) = replies.recv_async().await else {
        bail!("no answer on {key} within 5 s: is the bridge running, and may you ask it?");
    };
    let sample = reply
        .result()
        .map_err(|e| anyhow::anyhow!("{key}: {:?}", e.payload().to_bytes()))?;
    let r = TelescopeReplyMsg::decode(&sample.payload().to_bytes())?;
    let refusal = r.refusal;
    let side = r.pier_side.name();
    let mut out = if refusal == RefusalCode::None {
        json!({"verdict": "accepted", "pier_side": side})
    } else {
        json!({"verdict": "refused", "refusal": refusal.name(), "reason": r.reason})
    };
    if let Some(t) = &r.status {
        out["telescope"] = telescope_json(t);
    }
    Ok(out)
}

pub fn telescope_json(t: &torus_protocol::remote::TelescopeStatusMsg) -> serde_json::Value {
    json!({
        "state": t.state.name(),
        "pier_side": t.pier_side.name(),
        "track": t.track.name(),
        "refusal": t.refusal.name(),
        "reason": t.reason,
        "target": t.target.map(|p| json!({"ra_h": p.ra_h, "dec_deg": p.dec_deg})),
        "time_to_target_s": t.time_to_target_s,
        "following_error_arcsec": t.following_error_arcsec,
        "axis_ra_deg": t.axis_ra_deg, "axis_dec_deg": t.axis_dec_deg,
        "alt_deg": t.alt_deg, "az_deg": t.az_deg,
        "guiding": {
            "north": t.guiding & 1 != 0, "south": t.guiding & 2 != 0,
            "east": t.guiding & 4 != 0, "west": t.guiding & 8 != 0,
        },
        "moving": {"ascension": t.moving & 1 != 0, "declination": t.moving & 2 != 0},
        "tracking": t.tracking,
        "at_home": t.at_home,
        "position": t.position().map(|(ra, dec)| json!({"ra_h": ra, "dec_deg": dec})),
        "utc_unix_s": t.utc_unix_s,
        "lst_h": t.lst_h,
    })
}

/// Put one request and read the bridge's verdict from `mount/status`.
async fn request(
    o: &ClientOptions,
    key: String,
    schema: &str,
    payload: Vec<u8>,
) -> anyhow::Result<serde_json::Value> {
    let s = session(o).await?;
    let status = s
        .declare_subscriber(format!("{}/mount/status", o.prefix))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let before = latest_status(&status, Duration::from_millis(1500)).await;
    let encoding = zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(format!(
        "torus/{}/{schema}",
        torus_protocol::remote::VERSION
    ));
    s.put(key, payload)
        .encoding(encoding)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    verdict(&status, before).await
}

async fn latest_status(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    within: Duration,
) -> Option<MountStatusMsg> {
    let deadline = tokio::time::Instant::now() + within;
    let mut last = None;
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        if let Ok(m) = MountStatusMsg::decode(&s.payload().to_bytes()) {
            last = Some(m);
            break;
        }
    }
    last
}

/// The request counts as accepted when the bridge's `accepted` counter moves, refused when
/// `rejected` does (with its reason). Without a status from the bridge, say so.
async fn verdict(
    sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    before: Option<MountStatusMsg>,
) -> anyhow::Result<serde_json::Value> {
    let Some(before) = before else {
        return Ok(
            json!({"sent": true, "verdict": "unknown", "reason": "no mount status from the bridge (not reachable, or not allowed to read it)"}),
        );
    };
    let deadline = tokio::time::Instant::now() + Duration::from_secs(3);
    while let Ok(Ok(s)) = tokio::time::timeout_at(deadline, sub.recv_async()).await {
        let Ok(m) = MountStatusMsg::decode(&s.payload().to_bytes()) else {
            continue;
        };
        if m.rejected > before.rejected {
            return Ok(json!({"sent": true, "verdict": "refused", "reason": m.last_rejection}));
        }
        if m.accepted > before.accepted {
            return Ok(json!({"sent": true, "verdict": "accepted"}));
        }
    }
    Ok(
        json!({"sent": true, "verdict": "unknown", "reason": "the bridge did not count it within 3 s (denied by access control?)"}),
    )
}

/// `torus client status`: the queryable's status document and the latest mount status.
pub async fn status(o: &ClientOptions) -> anyhow::Result<serde_json::Value> {
    let s = session(o).await?;
    let p = &o.prefix;
    let replies = s
        .get(format!("{p}/config/**"))
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut docs = serde_json::Map::new();
    while let Ok(r) = replies.recv_async().await {
        if let Ok(sample) = r.result() {
            let key = sample.key_expr().as_str().to_string();
            let v: serde_json::Value = serde_json::from_slice(&sample.payload().to_bytes())
                .unwrap_or_else(|e| json!({"error": format!("not JSON: {e}")}));
            // Shown as it came, but a document that is not what its readers expect is said.
            if let Err(e) = check_document(&key, &v) {
                tracing::warn!("{e}");
            }
            docs.insert(key, v);
        }
    }
    if docs.is_empty() {
        bail!("no reply from a bridge under {p}/config/** (is it running, and may you query it?)");
    }
    Ok(serde_json::Value::Object(docs))
}

fn check_document(key: &str, v: &serde_json::Value) -> Result<(), DocumentError> {
    use torus_protocol::documents::{ConfigDocument, PointingDocument, StatusDocument};
    match key.rsplit('/').next() {
        Some(ConfigDocument::NAME) => ConfigDocument::from_json(v).map(drop),
        Some(StatusDocument::NAME) => StatusDocument::from_json(v).map(drop),
        Some(PointingDocument::NAME) => PointingDocument::from_json(v).map(drop),
        _ => Ok(()),
    }
}

/// `torus client settings`: the mount's settings as the bridge last heard them (it publishes
/// them every second).
pub async fn settings(o: &ClientOptions) -> anyhow::Result<serde_json::Value> {
    use torus_protocol::remote::{Payload, TelescopeSettingsMsg};
    let s = session(o).await?;
    let key = format!("{}/mount/telescope/settings", o.prefix);
    let sub = s
        .declare_subscriber(&key)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let sample = tokio::time::timeout(Duration::from_secs(5), sub.recv_async())
        .await
        .map_err(|_| {
            anyhow::anyhow!(
                "no settings on {key} within 5 s: is the bridge running, and the mount node?"
            )
        })?
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let m = TelescopeSettingsMsg::decode(&sample.payload().to_bytes())?;
    Ok(settings_json(&m))
}

pub fn settings_json(m: &torus_protocol::remote::TelescopeSettingsMsg) -> serde_json::Value {
    use torus_protocol::can::SettingKey;
    let mut out = serde_json::Map::new();
    for (k, v) in SettingKey::ALL.iter().zip(m.values()) {
        // UtcOffset → utc_offset, as `torus client set` spells it (with dashes).
        let mut name = String::new();
        for (i, c) in k.name().chars().enumerate() {
            if c.is_uppercase() && i > 0 {
                name.push('_');
            }
            name.push(c.to_ascii_lowercase());
        }
        out.insert(name, json!(v));
    }
    serde_json::Value::Object(out)
}

/// `torus client solve`: a simulated plate solve of where the tube points now (only where a
/// plant is simulated: a real mount serves no such key).
pub async fn solve(o: &ClientOptions) -> anyhow::Result<torus_protocol::remote::PlateSolveMsg> {
    use torus_protocol::remote::{Payload, PlateSolveMsg};
    let s = session(o).await?;
    let key = format!("{}/sim/solve", o.prefix);
    let replies = s
        .get(&key)
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    // The first reply is the answer (one simulator serves the key).
    let Ok(r) = replies.recv_async().await else {
        bail!(
            "no plate solve from {key}: only a simulated telescope answers it (`torus sim`), and the router lets operators ask"
        )
    };
    match r.result() {
        Ok(sample) => Ok(PlateSolveMsg::decode(&sample.payload().to_bytes())?),
        Err(e) => bail!(
            "the plate solve failed: {}",
            String::from_utf8_lossy(&e.payload().to_bytes())
        ),
    }
}

/// Parse `--connect` lists given as repeated flags or comma lists.
pub fn endpoints(v: &[String]) -> Vec<String> {
    v.iter()
        .flat_map(|s| s.split(','))
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

/// What `torus client watch` hears: axis states as they come, nodes as they come and go.
#[derive(Debug, Clone)]
pub enum WatchEvent {
    Axis(AxisStateMsg),
    NodeUp(String),
    NodeDown(String),
}

type Subscription =
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>;

/// A client's view of the axes and the nodes' liveliness (nodes alive when it starts first).
pub struct Watch {
    states: Subscription,
    nodes: Subscription,
    /// Axis states that did not decode (a newer protocol, or damage on the way).
    pub undecodable: u64,
    _session: zenoh::Session,
}

/// Open a session and watch the mount under `o.prefix`.
pub async fn watch(o: &ClientOptions) -> anyhow::Result<Watch> {
    let s = session(o).await?;
    let p = &o.prefix;
    let states = s
        .declare_subscriber(format!("{p}/axis/*/state"))
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let nodes = s
        .liveliness()
        .declare_subscriber(format!("{p}/node/*"))
        .history(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    Ok(Watch {
        states,
        nodes,
        undecodable: 0,
        _session: s,
    })
}

impl Watch {
    /// The next thing heard; `None` once the session is closed.
    pub async fn next(&mut self) -> Option<WatchEvent> {
        loop {
            tokio::select! {
                n = self.nodes.recv_async() => {
                    let n = n.ok()?;
                    let name = n.key_expr().as_str().rsplit('/').next().unwrap_or("").to_string();
                    return Some(match n.kind() {
                        zenoh::sample::SampleKind::Put => WatchEvent::NodeUp(name),
                        zenoh::sample::SampleKind::Delete => WatchEvent::NodeDown(name),
                    });
                }
                m = self.states.recv_async() => {
                    let m = m.ok()?;
                    match AxisStateMsg::decode(&m.payload().to_bytes()) {
                        Ok(msg) => return Some(WatchEvent::Axis(msg)),
                        Err(e) => {
                            self.undecodable += 1;
                            tracing::debug!("{}: {e}", m.key_expr());
                        }
                    }
                }
            }
        }
    }
}

/// Raw payloads by key, for the tools that record and replay the key space: a client session
/// that publishes bytes and merges subscriptions into one channel.
pub struct KeySpace {
    session: zenoh::Session,
}

/// Payloads from several keys, each tagged with what the caller knows its key by; the
/// forwarding tasks end with it.
pub struct Subscriptions<T> {
    pub payloads: tokio::sync::mpsc::Receiver<(T, Vec<u8>)>,
    forwarders: Vec<tokio::task::JoinHandle<()>>,
}

impl<T> Drop for Subscriptions<T> {
    fn drop(&mut self) {
        for f in &self.forwarders {
            f.abort();
        }
    }
}

/// A subscription by callback ([`KeySpace::on_each`]), undeclared when dropped.
pub struct CallbackSubscription {
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl KeySpace {
    pub async fn open(o: &ClientOptions) -> anyhow::Result<Self> {
        Ok(Self {
            session: session(o).await?,
        })
    }

    pub async fn put(&self, key: &str, payload: Vec<u8>) -> anyhow::Result<()> {
        self.session
            .put(key, payload)
            .await
            .map_err(|e| anyhow::anyhow!("publishing {key}: {e}"))
    }

    /// Subscribe to every `(tag, key)`; what arrives comes out tagged, at most `capacity`
    /// waiting (a slow reader holds the subscribers back, as Zenoh's own channels would).
    pub async fn subscribe<T: Copy + Send + 'static>(
        &self,
        keys: impl IntoIterator<Item = (T, String)>,
        capacity: usize,
    ) -> anyhow::Result<Subscriptions<T>> {
        let (tx, payloads) = tokio::sync::mpsc::channel(capacity);
        let mut forwarders = Vec::new();
        for (tag, key) in keys {
            let sub = self
                .session
                .declare_subscriber(&key)
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
            let tx = tx.clone();
            forwarders.push(tokio::spawn(async move {
                while let Ok(sample) = sub.recv_async().await {
                    let bytes = sample.payload().to_bytes().into_owned();
                    if tx.send((tag, bytes)).await.is_err() {
                        return;
                    }
                }
            }));
        }
        Ok(Subscriptions {
            payloads,
            forwarders,
        })
    }

    /// Call `f` on each payload under `key` as Zenoh delivers it, on Zenoh's own thread (for
    /// latency measurements: no channel in between). It is called until the handle is dropped.
    pub async fn on_each(
        &self,
        key: &str,
        f: impl Fn(&[u8]) + Send + Sync + 'static,
    ) -> anyhow::Result<CallbackSubscription> {
        let sub = self
            .session
            .declare_subscriber(key)
            .callback(move |sample| f(&sample.payload().to_bytes()))
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        Ok(CallbackSubscription { _sub: sub })
    }

    pub async fn close(self) {
        if let Err(e) = self.session.close().await {
            tracing::debug!("closing the session: {e}");
        }
    }
}
