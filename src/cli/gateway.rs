//! What the gateway commands (`torus alpaca`, `torus lx200`) share: how they reach the bridge,
//! and how `torus sim` starts them beside it.

use clap::Args;
use torus::config::TorusConfig;
use torus_bridge::LinkOptions;

/// How a gateway reaches the bridge.
#[derive(Args, Clone)]
pub(crate) struct BridgeLinkArgs {
    /// Zenoh endpoint of the bridge or router (repeatable, or comma-separated).
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',', required = true)]
    connect: Vec<String>,
    /// Key prefix [default: bridge.prefix].
    #[arg(long)]
    prefix: Option<String>,
    /// User name for the router's authentication (the operator role commands the mount).
    #[arg(long)]
    user: Option<String>,
    /// Password (prefer the TORUS_PASSWORD environment variable or --password-file: command
    /// lines are visible to every local user).
    #[arg(long, env = "TORUS_PASSWORD", hide_env_values = true)]
    password: Option<String>,
    /// A file holding the password (mode 0600: refused if others may read it).
    #[arg(long, value_name = "FILE")]
    password_file: Option<std::path::PathBuf>,
}

impl BridgeLinkArgs {
    pub(crate) fn options(&self, cfg: &TorusConfig) -> anyhow::Result<LinkOptions> {
        Ok(LinkOptions {
            connect: self.connect.clone(),
            prefix: self
                .prefix
                .clone()
                .unwrap_or_else(|| cfg.bridge.prefix.clone()),
            user: self.user.clone(),
            password: torus::remote::password(
                self.password_file.as_deref(),
                self.password.clone(),
            )?,
        })
    }
}

/// For `torus sim`: run a gateway on loopback as a Zenoh client of the bridge, over the
/// bridge's first endpoint, until the bridge stops. A failure to start (a port in use) is a
/// warning: the stack runs without it. `what` names it, `flag` is the option that leaves it out.
pub(crate) fn spawn_beside_bridge<F, Fut>(
    cfg: &TorusConfig,
    bridge_endpoints: &[String],
    what: &'static str,
    flag: &'static str,
    mut stopped: tokio::sync::watch::Receiver<bool>,
    serve: F,
) where
    F: FnOnce(TorusConfig, LinkOptions, std::pin::Pin<Box<dyn Future<Output = ()> + Send>>) -> Fut
        + Send
        + 'static,
    Fut: Future<Output = anyhow::Result<()>> + Send,
{
    let Some(ep) = bridge_endpoints.first() else {
        // The bridge is a client of a router: the gateway needs an operator's credentials
        // there, which the gateway's own command takes.
        eprintln!(
            "note: the {what} server is not started: the bridge listens on no endpoint of its own (run it with --connect <router> --user operator)"
        );
        return;
    };
    let link = LinkOptions {
        connect: vec![ep.replace("0.0.0.0", "127.0.0.1")],
        prefix: cfg.bridge.prefix.clone(),
        user: None,
        password: None,
    };
    let cfg = cfg.clone();
    tokio::spawn(async move {
        let stop = Box::pin(async move {
            let _ = stopped.wait_for(|s| *s).await;
        });
        if let Err(e) = serve(cfg, link, stop).await {
            eprintln!("warning: the {what} server did not start: {e:#} ({flag} to run without it)");
        }
    });
}
