//! What the gateway commands (`torus alpaca`, `torus lx200`) share: how they reach the bridge,
//! and how `torus sim` starts them beside it.

use clap::Args;
use torus_bridge::LinkOptions;
use torus_config::TorusConfig;

/// How a gateway reaches the bridge.
#[derive(Args, Clone)]
pub(crate) struct BridgeLinkArgs {
    /// Zenoh endpoint of the bridge or router (repeatable, or comma-separated).
    #[arg(long, value_name = "ENDPOINT", value_delimiter = ',', required = true)]
    connect: Vec<String>,
    /// Key prefix [default: bridge.prefix].
    #[arg(long)]
    prefix: Option<String>,
    /// Who the gateway is to the router (the operator role commands the mount).
    #[command(flatten)]
    login: super::login::ZenohLogin,
}

impl BridgeLinkArgs {
    pub(crate) fn options(&self, cfg: &TorusConfig) -> anyhow::Result<LinkOptions> {
        self.login.link(
            self.connect.clone(),
            self.prefix
                .clone()
                .unwrap_or_else(|| cfg.bridge.prefix.clone()),
        )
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
        tls: None,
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
