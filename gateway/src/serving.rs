//! What the HTTP gateways (Alpaca, the dashboard) share: binding their port with a clear
//! error, HTTPS from PEM files, and basic-authentication users compared in constant time.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use tokio::net::TcpListener;

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(
        "{0} is in use: another server (a second `torus alpaca` or `torus web`)? Choose another with --listen ADDR:PORT"
    )]
    InUse(SocketAddr),
    #[error("listening on {0}: {1}")]
    Listen(SocketAddr, std::io::Error),
    #[error("{path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error("TLS: {0}")]
    Tls(String),
}

/// HTTPS: a certificate chain and its private key, PEM files.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

/// Basic-authentication users: `user:password` per line (the Zenoh router's dictionary
/// format), a file readable by its owner only.
#[derive(Clone, Default)]
pub struct Users(Vec<(String, String)>);

impl std::fmt::Debug for Users {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_list()
            .entries(self.0.iter().map(|(u, _)| u))
            .finish()
    }
}

impl Users {
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut v = Vec::new();
        for (n, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            match line.split_once(':') {
                Some((u, p)) if !u.is_empty() && !p.is_empty() => {
                    v.push((u.to_string(), p.to_string()))
                }
                _ => return Err(format!("line {}: expected user:password", n + 1)),
            }
        }
        if v.is_empty() {
            return Err("no users".into());
        }
        Ok(Self(v))
    }

    /// Read the file, refusing one that others may read (passwords in it).
    pub fn load(path: &Path) -> Result<Self, ServeError> {
        let file_err = |reason: String| ServeError::File {
            path: path.to_path_buf(),
            reason,
        };
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(path)
                .map_err(|e| file_err(e.to_string()))?
                .permissions()
                .mode();
            if mode & 0o077 != 0 {
                return Err(file_err(format!(
                    "mode {:o}: others can read the passwords; chmod 600 it",
                    mode & 0o777
                )));
            }
        }
        let text = std::fs::read_to_string(path).map_err(|e| file_err(e.to_string()))?;
        Self::parse(&text).map_err(file_err)
    }

    /// Whether an `Authorization` header carries one of the users.
    pub fn admits(&self, header: Option<&str>) -> bool {
        use base64::Engine;
        let Some(b64) = header.and_then(|h| h.strip_prefix("Basic ")) else {
            return false;
        };
        let Ok(raw) = base64::engine::general_purpose::STANDARD.decode(b64.trim()) else {
            return false;
        };
        let Some(colon) = raw.iter().position(|b| *b == b':') else {
            return false;
        };
        self.check(&raw[..colon], &raw[colon + 1..])
    }

    /// Whether `user` is one of the users and `password` theirs.
    pub fn check(&self, user: &[u8], password: &[u8]) -> bool {
        // Every entry compared in full: the time taken says nothing of which part matched.
        let mut ok = false;
        for (u, p) in &self.0 {
            ok |= same(u.as_bytes(), user) & same(p.as_bytes(), password);
        }
        ok
    }

    /// The users' names.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.0.iter().map(|(u, _)| u.as_str())
    }
}

/// Equal bytes, compared in time that depends on the lengths only.
pub(crate) fn same(a: &[u8], b: &[u8]) -> bool {
    let mut d = a.len() ^ b.len();
    for (i, x) in a.iter().enumerate() {
        d |= usize::from(x ^ b.get(i).copied().unwrap_or(0));
    }
    d == 0
}

/// Bind the HTTP port, saying clearly when it is taken.
pub async fn bind(addr: SocketAddr) -> Result<TcpListener, ServeError> {
    TcpListener::bind(addr).await.map_err(|e| match e.kind() {
        std::io::ErrorKind::AddrInUse => ServeError::InUse(addr),
        _ => ServeError::Listen(addr, e),
    })
}

pub(crate) fn tls_acceptor(files: &TlsFiles) -> Result<tokio_rustls::TlsAcceptor, ServeError> {
    use tokio_rustls::rustls;
    use tokio_rustls::rustls::pki_types::pem::PemObject;
    use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&files.cert)
        .and_then(|it| it.collect::<Result<Vec<_>, _>>())
        .map_err(|e| ServeError::File {
            path: files.cert.clone(),
            reason: format!("not a PEM certificate chain: {e}"),
        })?;
    if certs.is_empty() {
        return Err(ServeError::File {
            path: files.cert.clone(),
            reason: "no certificate in it".into(),
        });
    }
    let key = PrivateKeyDer::from_pem_file(&files.key).map_err(|e| ServeError::File {
        path: files.key.clone(),
        reason: format!("not a PEM private key: {e}"),
    })?;
    // ring keeps the build lean (aws-lc-rs needs cmake and a long C build); its key exchange
    // is X25519/P-256 without the post-quantum hybrid, which is why rustls deprecates it.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .map_err(|e| ServeError::Tls(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| ServeError::Tls(format!("certificate and key: {e}")))?;
    Ok(tokio_rustls::TlsAcceptor::from(Arc::new(config)))
}
