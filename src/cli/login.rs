//! Who a Zenoh client is to the router, the same for every command that connects (`torus
//! client`, the gateways, `torus record`/`replay --zenoh`): user and password, and the TLS
//! files. Each can come from the environment, so that nothing secret need be on a command line
//! (every local user sees those in `ps`).

use std::path::PathBuf;

use clap::Args;
use torus_bridge::{ClientTls, LinkOptions};

#[derive(Args, Clone, Debug, Default)]
pub(crate) struct ZenohLogin {
    /// User name for the router's user/password authentication.
    #[arg(long, global = true, env = "TORUS_USER")]
    user: Option<String>,
    /// Password. Prefer TORUS_PASSWORD or --password-file: command lines are visible to every
    /// local user.
    #[arg(long, global = true, env = "TORUS_PASSWORD", hide_env_values = true)]
    password: Option<String>,
    /// A file holding the password (mode 0600: refused if others may read it).
    #[arg(long, global = true, value_name = "FILE", env = "TORUS_PASSWORD_FILE")]
    password_file: Option<PathBuf>,
    /// For tls/ endpoints: the CA certificate that signed the router's (PEM; `torus certs`).
    #[arg(long, global = true, value_name = "FILE", env = "TORUS_ZENOH_CA")]
    zenoh_ca: Option<PathBuf>,
    /// For a router asking for client certificates (mutual TLS): this client's certificate.
    #[arg(long, global = true, value_name = "FILE", env = "TORUS_ZENOH_CERT")]
    zenoh_cert: Option<PathBuf>,
    /// The key of --zenoh-cert (mode 0600: refused if others may read it).
    #[arg(long, global = true, value_name = "FILE", env = "TORUS_ZENOH_KEY")]
    zenoh_key: Option<PathBuf>,
}

impl ZenohLogin {
    /// The link to `connect` under `prefix`, with these credentials checked (files readable,
    /// secrets not readable by others, pairs complete).
    pub(crate) fn link(&self, connect: Vec<String>, prefix: String) -> anyhow::Result<LinkOptions> {
        let password =
            torus_bridge::client::password(self.password_file.as_deref(), self.password.clone())?;
        let tls = match (&self.zenoh_ca, &self.zenoh_cert, &self.zenoh_key) {
            (None, None, None) => None,
            (None, _, _) => anyhow::bail!(
                "--zenoh-cert/--zenoh-key need --zenoh-ca (the CA that signed the router's certificate)"
            ),
            (Some(ca), cert, key) => {
                if let Some(k) = key {
                    torus_bridge::client::private_file(k, "--zenoh-key")?;
                }
                Some(ClientTls {
                    root_ca: ca.clone(),
                    certificate: cert.clone(),
                    private_key: key.clone(),
                })
            }
        };
        Ok(LinkOptions {
            connect,
            prefix,
            user: self.user.clone(),
            password,
            tls,
        })
    }

    /// Whether any credential was given (a command that needs none says so).
    pub(crate) fn is_given(&self) -> bool {
        self.user.is_some()
            || self.password_file.is_some()
            || self.zenoh_ca.is_some()
            || self.zenoh_cert.is_some()
            || self.zenoh_key.is_some()
    }
}
