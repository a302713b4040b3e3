//! What the gateway commands (`torus alpaca`, `torus indi`, `torus lx200`, `torus web`)
//! share: how they reach the bridge and what they learn from it, how they run until stopped,
//! their HTTPS files, and how `torus sim` starts them beside the bridge.

use std::path::PathBuf;
use std::pin::Pin;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use torus_bridge::{LinkOptions, MountLink};
use torus_config::TorusConfig;
use torus_gateway::service::TelescopeService;
use torus_gateway::serving::TlsFiles;
use torus_protocol::documents::ConfigDocument;

/// What ends a gateway: Ctrl-C or SIGTERM for its own command, the bridge's end under `torus sim`.
pub(crate) type Stop = Pin<Box<dyn Future<Output = ()> + Send>>;

/// A gateway's command: on the network runtime, with the link its arguments say, until
/// Ctrl-C or SIGTERM.
pub(crate) fn run_until_signal<Fut>(
    cfg: &TorusConfig,
    link: &BridgeLinkArgs,
    serve: impl FnOnce(LinkOptions, Stop) -> Fut,
) -> anyhow::Result<()>
where
    Fut: Future<Output = anyhow::Result<()>>,
{
    let link = link.options(cfg)?;
    super::network_runtime()?
        .block_on(async { serve(link, Box::pin(torus_nodes::runtime::shutdown_signal())).await })
}

/// The gateway's link to the bridge, or why there is none.
pub(crate) async fn connect(link: &LinkOptions) -> anyhow::Result<MountLink> {
    MountLink::connect(link)
        .await
        .with_context(|| format!("connecting to the bridge at {:?}", link.connect))
}

/// How a gateway says what it lets its clients do.
pub(crate) fn access(read_only: bool) -> &'static str {
    if read_only { "read-only" } else { "read-write" }
}

/// The manual-motion rates the mount accepts (deg/s, least and most), from the bridge's
/// configuration document; this host's configuration if the bridge is not up yet.
pub(crate) async fn move_rates(cfg: &TorusConfig, mount: &MountLink) -> (f64, f64) {
    let here = (
        torus_nodes::mount::MOVE_RATE_MIN_DEG_S,
        cfg.mount.slew_velocity_deg_s,
    );
    match tokio::time::timeout(Duration::from_secs(3), mount.read::<ConfigDocument>()).await {
        Ok(Ok(doc)) => (
            doc.telescope.move_rate_min_deg_s,
            doc.telescope.slew_velocity_deg_s,
        ),
        Ok(Err(e)) => {
            tracing::warn!("manual-motion rates from this host's configuration: {e}");
            here
        }
        Err(_) => {
            tracing::info!(
                "manual-motion rates from this host's configuration: the bridge did not answer within 3 s"
            );
            here
        }
    }
}

/// HTTPS for the gateways that speak HTTP (Alpaca, the dashboard).
#[derive(Args, Clone, Default)]
pub(crate) struct TlsArgs {
    /// HTTPS: the server's certificate chain (PEM).
    #[arg(long, requires = "tls_key", value_name = "FILE")]
    tls_cert: Option<PathBuf>,
    /// HTTPS: its private key (PEM).
    #[arg(long, requires = "tls_cert", value_name = "FILE")]
    tls_key: Option<PathBuf>,
}

impl TlsArgs {
    pub(crate) fn files(&self) -> Option<TlsFiles> {
        match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => Some(TlsFiles {
                cert: cert.clone(),
                key: key.clone(),
            }),
            _ => None,
        }
    }
}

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
    F: FnOnce(TorusConfig, LinkOptions, Stop) -> Fut + Send + 'static,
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
        let stop: Stop = Box::pin(async move {
            let _ = stopped.wait_for(|s| *s).await;
        });
        if let Err(e) = serve(cfg, link, stop).await {
            eprintln!("warning: the {what} server did not start: {e:#} ({flag} to run without it)");
        }
    });
}
