//! The Zenoh sessions the stack opens besides the clients': the bridge's own, the observatory
//! router's, and a bridge listening with mutual TLS as the campus router does (benchmarks).
//! The CLI holds them as [`Session`]s and configures none of Zenoh itself.

use std::path::Path;

use crate::{BridgeError, z, zenoh_config};

pub use zenoh::Session;

/// How the bridge's session reaches the observatory: the `[bridge]` section's Zenoh part.
#[derive(Debug, Clone, Copy)]
pub struct BridgeSession<'a> {
    /// "peer", "client" or "router".
    pub mode: &'a str,
    pub listen: &'a [String],
    pub connect: &'a [String],
    /// A Zenoh configuration file (TLS, authentication) under these settings.
    pub file: Option<&'a Path>,
}

impl BridgeSession<'_> {
    /// Open it. The mount must come up whether or not the observatory network is there: it
    /// does not wait for the router, and keeps retrying in the background (1 s, backing off
    /// to 4 s).
    pub async fn open(&self) -> Result<Session, BridgeError> {
        let mut zc = zenoh_config(self.mode, self.listen, self.connect, self.file)?;
        for (k, v) in [
            ("connect/timeout_ms", "0"),
            ("connect/exit_on_failure", "false"),
        ] {
            zc.insert_json5(k, v).map_err(|e| z(format!("{k}: {e}")))?;
        }
        crate::open(zc).await
    }
}

/// A bridge's peer session listening on `endpoint` with mutual TLS: `dir` holds `ca.pem`,
/// `bridge.pem` and `bridge.key` (as `torus certs` writes them).
pub async fn listening_with_mtls(endpoint: &str, dir: &Path) -> Result<Session, BridgeError> {
    let mut zc = zenoh_config("peer", &[endpoint.to_string()], &[], None)?;
    for (k, f) in [
        ("root_ca_certificate", "ca.pem"),
        ("listen_certificate", "bridge.pem"),
        ("listen_private_key", "bridge.key"),
    ] {
        let path = dir.join(f).to_string_lossy().into_owned();
        let value = serde_json::to_string(&path).map_err(z)?;
        zc.insert_json5(&format!("transport/link/tls/{k}"), &value)
            .map_err(|e| z(format!("{k}: {e}")))?;
    }
    zc.insert_json5("transport/link/tls/enable_mtls", "true")
        .map_err(z)?;
    crate::open(zc).await
}

/// The observatory router (the zenoh library in router mode): its session and the endpoints
/// it listens on, from `listen` or its configuration file.
pub struct Router {
    pub session: Session,
    pub listening: Vec<String>,
}

impl Router {
    pub async fn start(listen: &[String], file: Option<&Path>) -> Result<Self, BridgeError> {
        let zc = zenoh_config("router", listen, &[], file)?;
        let listening = zc
            .get_json("listen/endpoints")
            .ok()
            .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok())
            .map(|v| endpoint_list(&v))
            .unwrap_or_default();
        Ok(Self {
            session: crate::open(zc).await?,
            listening,
        })
    }

    /// Its Zenoh id, as peers and logs name it.
    pub fn id(&self) -> String {
        self.session.zid().to_string()
    }

    pub async fn close(self) -> Result<(), BridgeError> {
        self.session.close().await.map_err(z)
    }
}

/// The endpoints of a `listen/endpoints` value: a list, or a map of lists per mode.
fn endpoint_list(v: &serde_json::Value) -> Vec<String> {
    match v {
        serde_json::Value::String(s) => vec![s.clone()],
        serde_json::Value::Array(a) => a.iter().flat_map(endpoint_list).collect(),
        serde_json::Value::Object(m) => m.get("router").map(endpoint_list).unwrap_or_default(),
        _ => vec![],
    }
}

/// A TCP endpoint reachable from other machines (anything but 127.0.0.0/8, ::1, localhost).
pub fn plain_off_loopback(endpoint: &str) -> bool {
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return false;
    };
    let host = addr.split('#').next().unwrap_or(addr);
    let host = match host.rsplit_once(':') {
        Some((h, _)) => h.trim_start_matches('[').trim_end_matches(']'),
        None => host,
    };
    match host.parse::<std::net::IpAddr>() {
        Ok(ip) => !ip.is_loopback(),
        Err(_) => host != "localhost",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_off_loopback_are_told() {
        for e in [
            "tcp/0.0.0.0:7447",
            "tcp/192.168.1.5:7447",
            "tcp/observatory:7447",
        ] {
            assert!(plain_off_loopback(e), "{e}");
        }
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "tls/0.0.0.0:7447",
        ] {
            assert!(!plain_off_loopback(e), "{e}");
        }
    }

    #[test]
    fn listen_endpoints_read_as_a_list_or_per_mode() {
        let v = serde_json::json!({"router": ["tcp/a:1", "tls/b:2"], "peer": ["tcp/c:3"]});
        assert_eq!(endpoint_list(&v), ["tcp/a:1", "tls/b:2"]);
        assert_eq!(endpoint_list(&serde_json::json!("tcp/a:1")), ["tcp/a:1"]);
    }
}
