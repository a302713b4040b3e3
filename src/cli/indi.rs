//! `torus indi`: the INDI server (KStars/Ekos, PHD2 on Linux), a Zenoh client of the bridge
//! like `torus alpaca`.

use std::net::SocketAddr;
use std::sync::Arc;

use clap::Args;
use torus_bridge::LinkOptions;
use torus_config::TorusConfig;
use torus_gateway::indi::{IndiOptions, IndiServer};
use torus_gateway::mount_client::MountClient;
use torus_gateway::tcp;

use super::gateway;

#[derive(Args, Clone)]
#[command(
    after_help = "INDI authenticates nobody: whoever reaches the port commands the mount with this \
    gateway's operator rights. It listens on loopback unless told otherwise; 7624 is also \
    indiserver's port, so on a host that runs one give --listen another address (or chain ours \
    behind it: indiserver \"Torus Mount\"@127.0.0.1:7625).\n\n\
    Examples:\n  \
    torus sim --duration 3600 &                      # starts one on 127.0.0.1:7624 itself\n  \
    torus indi --connect tcp/127.0.0.1:7447 --listen 127.0.0.1:7625\n  \
    indi_getprop -p 7624 'Torus Mount.EQUATORIAL_EOD_COORD.*'\n  \
    indi_setprop -p 7624 'Torus Mount.TELESCOPE_PARK.UNPARK=On'\n\n\
    KStars/Ekos: a profile with a remote host (this host, port 7624) and the mount \"Torus Mount\".\n\
    PHD2: mount \"INDI Mount\", server this host:7624, device \"Torus Mount\"."
)]
pub(crate) struct IndiArgs {
    #[command(flatten)]
    link: gateway::BridgeLinkArgs,
    #[command(flatten)]
    server: IndiServerArgs,
}

#[derive(Args, Clone)]
pub(crate) struct IndiServerArgs {
    /// TCP address to serve INDI on.
    #[arg(long, default_value = "127.0.0.1:7624", value_name = "ADDR:PORT")]
    listen: SocketAddr,
    /// Refuse every command (properties still update).
    #[arg(long)]
    read_only: bool,
}

impl IndiServerArgs {
    pub(crate) fn loopback(listen: SocketAddr) -> Self {
        Self {
            listen,
            read_only: false,
        }
    }
}

/// `torus indi`.
pub(crate) fn run(cfg: &TorusConfig, a: IndiArgs) -> anyhow::Result<()> {
    gateway::run_until_signal(cfg, &a.link, |link, stop| async move {
        serve(cfg, &link, &a.server, stop).await
    })
}

/// Connect to the bridge, bind, say where, and serve until `stop`.
pub(crate) async fn serve(
    cfg: &TorusConfig,
    link: &LinkOptions,
    a: &IndiServerArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let listener = tcp::bind(a.listen).await?;
    let mount = gateway::connect(link).await?;
    let (move_min_deg_s, move_max_deg_s) = gateway::move_rates(cfg, &mount).await;
    if !a.listen.ip().is_loopback() && !a.read_only {
        eprintln!(
            "warning: the INDI server listens on {} without authentication (INDI has none): anyone who reaches it commands the mount with this gateway's rights (--read-only for a status feed)",
            a.listen
        );
    }
    let server = Arc::new(IndiServer::new(
        MountClient::new(mount, a.read_only),
        IndiOptions {
            move_min_deg_s,
            move_max_deg_s,
        },
    ));
    let local = listener.local_addr().unwrap_or(a.listen);
    eprintln!(
        "INDI server listening on {local} (device \"Torus Mount\"; {})",
        gateway::access(a.read_only)
    );
    let report = server.serve(listener, stop).await;
    tracing::info!(?report, "INDI server stopped");
    Ok(())
}
