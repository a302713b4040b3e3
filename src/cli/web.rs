//! `torus web`: the live dashboard for browsers, a Zenoh client of the bridge like the other
//! gateways.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use torus::config::TorusConfig;
use torus_bridge::{LinkOptions, MountLink};
use torus_gateway::alpaca::TlsFiles;
use torus_gateway::tcp;
use torus_gateway::web::{WebConfig, WebServer};

use super::network_runtime;

#[derive(Args, Clone)]
#[command(
    after_help = "The dashboard shows the mount live: per-axis plots of position, setpoint, \
    rate, drive command and following error; state, pier side, tracking, target and time to target; \
    an alt/az sky chart; nodes with their last-heard times; faults in words; refusals with their \
    reasons; the bus's load. It shows and does not command. It listens on loopback unless told \
    otherwise; on the campus serve it over HTTPS (--tls-cert/--tls-key).\n\n\
    Examples:\n  \
    torus sim --duration 3600 &          # starts one on http://127.0.0.1:8080 itself\n  \
    torus web --connect tcp/127.0.0.1:7447 --listen 127.0.0.1:8081\n  \
    torus web --connect tls/server:7448 --listen 0.0.0.0:8443 --tls-cert web.pem --tls-key web.key"
)]
pub(crate) struct WebArgs {
    #[command(flatten)]
    link: super::gateway::BridgeLinkArgs,
    #[command(flatten)]
    server: WebServerArgs,
}

#[derive(Args, Clone)]
pub(crate) struct WebServerArgs {
    /// Address to serve the dashboard on.
    #[arg(long, default_value = "127.0.0.1:8080", value_name = "ADDR:PORT")]
    listen: SocketAddr,
    /// HTTPS: the certificate chain (PEM).
    #[arg(long, requires = "tls_key", value_name = "FILE")]
    tls_cert: Option<PathBuf>,
    /// HTTPS: its private key (PEM).
    #[arg(long, requires = "tls_cert", value_name = "FILE")]
    tls_key: Option<PathBuf>,
}

impl WebServerArgs {
    pub(crate) fn loopback(listen: SocketAddr) -> Self {
        Self {
            listen,
            tls_cert: None,
            tls_key: None,
        }
    }
}

/// `torus web`.
pub(crate) fn run(cfg: &TorusConfig, a: WebArgs) -> anyhow::Result<()> {
    network_runtime()?.block_on(async {
        let link = a.link.options(cfg)?;
        serve(&link, &a.server, torus_nodes::runtime::shutdown_signal()).await
    })
}

/// Connect to the bridge, bind, say where, and serve until `stop`.
pub(crate) async fn serve(
    link: &LinkOptions,
    a: &WebServerArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let tls = match (&a.tls_cert, &a.tls_key) {
        (Some(cert), Some(key)) => Some(TlsFiles {
            cert: cert.clone(),
            key: key.clone(),
        }),
        _ => None,
    };
    let listener = tcp::bind(a.listen).await?;
    let mount = MountLink::connect(link)
        .await
        .with_context(|| format!("connecting to the bridge at {:?}", link.connect))?;
    if !a.listen.ip().is_loopback() && tls.is_none() {
        eprintln!(
            "warning: the dashboard is served on {} over plain HTTP: anyone on the path sees the telescope's state (--tls-cert/--tls-key for HTTPS)",
            a.listen
        );
    }
    let scheme = if tls.is_some() { "https" } else { "http" };
    let server = Arc::new(WebServer::new(mount, WebConfig { tls }));
    let local = listener.local_addr().unwrap_or(a.listen);
    eprintln!("Web dashboard listening on {scheme}://{local}/");
    let report = server.serve(listener, stop).await?;
    tracing::info!(?report, "web dashboard stopped");
    Ok(())
}
