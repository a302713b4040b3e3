//! `torus alpaca`: the ASCOM Alpaca telescope server, a Zenoh client of the bridge.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::Args;
use torus_bridge::{LinkOptions, MountLink};
use torus_config::TorusConfig;
use torus_gateway::alpaca::{self, AlpacaConfig, AlpacaServer, DeviceInfo};
use torus_gateway::serving::{self, TlsFiles, Users};
use torus_protocol::documents::ConfigDocument;

use super::network_runtime;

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
    link: super::gateway::BridgeLinkArgs,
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
    /// HTTPS: the server's certificate chain (PEM).
    #[arg(long, requires = "tls_key", value_name = "FILE")]
    tls_cert: Option<PathBuf>,
    /// HTTPS: its private key (PEM).
    #[arg(long, requires = "tls_cert", value_name = "FILE")]
    tls_key: Option<PathBuf>,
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
            tls_cert: None,
            tls_key: None,
            users: None,
            read_only: false,
        }
    }
}

/// `torus alpaca`.
pub(crate) fn run(cfg: &TorusConfig, a: AlpacaArgs) -> anyhow::Result<()> {
    network_runtime()?.block_on(async {
        let link = a.link.options(cfg)?;
        let report = serve(
            cfg,
            &link,
            &a.server,
            torus_nodes::runtime::shutdown_signal(),
        )
        .await?;
        tracing::info!(?report, "Alpaca server stopped");
        Ok(())
    })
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
            tracing::warn!("AxisRates from this host's configuration: {e}");
            here
        }
        Err(_) => {
            tracing::info!(
                "AxisRates from this host's configuration: the bridge did not answer within 3 s"
            );
            here
        }
    }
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
    let tls = match (&a.tls_cert, &a.tls_key) {
        (Some(cert), Some(key)) => Some(TlsFiles {
            cert: cert.clone(),
            key: key.clone(),
        }),
        _ => None,
    };
    let mount = MountLink::connect(link)
        .await
        .with_context(|| format!("connecting to the bridge at {:?}", link.connect))?;
    let move_rates = move_rates(cfg, &mount).await;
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
        if a.read_only {
            "read-only"
        } else {
            "read-write"
        },
        if discovery.is_none() {
            "off".to_string()
        } else {
            format!("UDP {}", a.discovery)
        }
    );
    Ok(server.serve(listener, discovery, stop).await?)
}
