//! `torus alpaca`: the ASCOM Alpaca telescope server, a Zenoh client of the bridge.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;
use torus_bridge::LinkOptions;
use torus_config::TorusConfig;
use torus_gateway::alpaca::{self, AlpacaConfig, AlpacaServer, DeviceInfo};
use torus_gateway::serving::{self, Users};

use super::gateway;

#[derive(Args, Clone)]
#[command(
    after_help = "Alpaca has no authentication of its own: whoever reaches the port commands \
    the mount with this gateway's operator rights. It listens on loopback unless --listen says \
    otherwise; on the campus network give it --tls-cert/--tls-key and --users, or --read-only.\n\n\
    Examples:\n  \
    torus sim --duration 3600 &                                  # starts one on 127.0.0.1:11111 itself\n  \
    torus alpaca --connect tcp/127.0.0.1:7447 --listen 127.0.0.1:11112\n  \
    TORUS_PASSWORD=… torus alpaca --connect tcp/observatory:7447 --user operator \\\n      \
    --listen 0.0.0.0:11111 --tls-cert alpaca.pem --tls-key alpaca.key --users /etc/torus/alpaca-users\n  \
    torus alpaca --connect tcp/observatory:7447 --listen 0.0.0.0:11111 --read-only   # a status board\n  \
    curl http://127.0.0.1:11111/api/v1/telescope/0/rightascension"
)]
pub(crate) struct AlpacaArgs {
    #[command(flatten)]
    link: gateway::BridgeLinkArgs,
    #[command(flatten)]
    server: AlpacaServerArgs,
}

/// The server's own settings, shared with `torus sim`.
#[derive(Args, Clone)]
pub(crate) struct AlpacaServerArgs {
    /// HTTP(S) address to serve on.
    #[arg(long, default_value = "127.0.0.1:11111", value_name = "ADDR:PORT")]
    listen: SocketAddr,
    /// UDP address for Alpaca discovery (0.0.0.0 answers clients that broadcast; a server on
    /// loopback answers loopback probes only).
    #[arg(long, default_value = "0.0.0.0:32227", value_name = "ADDR:PORT")]
    pub(crate) discovery: SocketAddr,
    /// No discovery responder.
    #[arg(long)]
    pub(crate) no_discovery: bool,
    #[command(flatten)]
    tls: super::gateway::TlsArgs,
    /// HTTP basic authentication: a file of `user:password` lines (mode 0600), as ASCOM
    /// Remote offers.
    #[arg(long, value_name = "FILE")]
    users: Option<PathBuf>,
    /// Refuse every command (reads and connecting still work).
    #[arg(long)]
    read_only: bool,
}

impl AlpacaServerArgs {
    /// The defaults, for `torus sim` (loopback, discovery on).
    pub(crate) fn loopback(listen: SocketAddr) -> Self {
        Self {
            listen,
            discovery: SocketAddr::from(([0, 0, 0, 0], alpaca::DISCOVERY_PORT)),
            no_discovery: false,
            tls: super::gateway::TlsArgs::default(),
            users: None,
            read_only: false,
        }
    }
}

/// `torus alpaca`.
pub(crate) fn run(cfg: &TorusConfig, a: AlpacaArgs) -> anyhow::Result<()> {
    gateway::run_until_signal(cfg, &a.link, |link, stop| async move {
        let report = serve(cfg, &link, &a.server, stop).await?;
        tracing::info!(?report, "Alpaca server stopped");
        Ok(())
    })
}

/// Connect to the bridge, bind, say where, and serve until `stop`.
pub(crate) async fn serve(
    cfg: &TorusConfig,
    link: &LinkOptions,
    a: &AlpacaServerArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<alpaca::AlpacaReport> {
    let listener = serving::bind(a.listen).await?;
    let users = a.users.as_deref().map(Users::load).transpose()?;
    let tls = a.tls.files();
    let mount = gateway::connect(link).await?;
    let move_rates = gateway::move_rates(cfg, &mount).await;
    let exposed = !a.listen.ip().is_loopback();
    let scheme = if tls.is_some() { "https" } else { "http" };
    if exposed && (tls.is_none() || users.is_none()) && !a.read_only {
        eprintln!(
            "warning: the Alpaca server listens on {} {}: anyone who reaches it commands the mount with this gateway's rights (--tls-cert/--tls-key, --users, or --read-only)",
            a.listen,
            match (tls.is_some(), users.is_some()) {
                (false, false) => "without TLS or authentication",
                (false, true) => "without TLS (passwords travel in the clear)",
                _ => "without authentication",
            },
        );
    }
    let server = Arc::new(AlpacaServer::new(
        mount,
        AlpacaConfig {
            device: DeviceInfo {
                read_only: a.read_only,
                move_rates,
            },
            tls,
            users,
            discovery: (!a.no_discovery).then_some(a.discovery),
            prefix: link.prefix.clone(),
            location: format!(
                "lat {:.4}°, lon {:.4}°",
                cfg.site.latitude_deg, cfg.site.longitude_deg
            ),
        },
    ));
    let discovery = server.bind_discovery().await;
    let local = listener.local_addr().unwrap_or(a.listen);
    eprintln!(
        "Alpaca server listening on {scheme}://{local}/api/v1/telescope/0/ ({}; discovery {})",
        gateway::access(a.read_only),
        if discovery.is_none() {
            "off".to_string()
        } else {
            format!("UDP {}", a.discovery)
        }
    );
    Ok(server.serve(listener, discovery, stop).await?)
}
