//! `torus lx200`: the LX200 server (Meade's command set over TCP) and Stellarium's telescope
//! protocol, a Zenoh client of the bridge like `torus alpaca`.

use std::net::SocketAddr;
use std::sync::Arc;

use anyhow::Context;
use clap::{Args, ValueEnum};
use torus_bridge::LinkOptions;
use torus_config::TorusConfig;
use torus_gateway::lx200::{Lx200Options, Lx200Server};
use torus_gateway::mount_client::{Epoch, MountClient};
use torus_gateway::stellarium::{self, StellariumServer};
use torus_gateway::tcp;

use super::gateway;

#[derive(Args, Clone)]
#[command(
    after_help = "Neither LX200 nor Stellarium's protocol authenticates anyone: whoever reaches \
    a port commands the mount with this gateway's operator rights. Both listen on loopback unless \
    told otherwise; on the campus network prefer --read-only, or a firewall that admits only the \
    planetarium hosts.\n\n\
    Examples:\n  \
    torus sim --duration 3600 &                      # starts both on 127.0.0.1:9999 and :10001 itself\n  \
    torus lx200 --connect tcp/127.0.0.1:7447 --listen 127.0.0.1:9998 --no-stellarium\n  \
    TORUS_PASSWORD=… torus lx200 --connect tcp/observatory:7447 --user operator --listen 0.0.0.0:9999\n  \
    printf ':GR#:GD#' | nc -q1 127.0.0.1 9999         # where the tube points (JNow)\n\n\
    SkySafari: Settings → Telescope → Meade LX200 Classic, connect via WiFi, the host, port 9999.\n\
    Stellarium: Telescope Control → \"External software or a remote computer\", port 10001."
)]
pub(crate) struct Lx200Args {
    #[command(flatten)]
    link: gateway::BridgeLinkArgs,
    #[command(flatten)]
    server: Lx200ServerArgs,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub(crate) enum EpochArg {
    /// Apparent place of date, as LX200 hand controllers, INDI and SkySafari use.
    Jnow,
    /// J2000 / ICRS, for clients set to send J2000.
    J2000,
}

/// The servers' own settings, shared with `torus sim`.
#[derive(Args, Clone)]
pub(crate) struct Lx200ServerArgs {
    /// LX200 TCP address.
    #[arg(long, default_value = "127.0.0.1:9999", value_name = "ADDR:PORT")]
    listen: SocketAddr,
    /// Which coordinates LX200 clients speak.
    #[arg(long, value_enum, default_value = "jnow")]
    epoch: EpochArg,
    /// Stellarium's telescope protocol (binary, J2000) on this TCP address.
    #[arg(long, default_value = "127.0.0.1:10001", value_name = "ADDR:PORT")]
    stellarium_listen: SocketAddr,
    /// No Stellarium protocol server.
    #[arg(long)]
    no_stellarium: bool,
    /// Refuse every command (position and site still answer).
    #[arg(long)]
    read_only: bool,
}

impl Lx200ServerArgs {
    /// The defaults, for `torus sim`.
    pub(crate) fn loopback(listen: SocketAddr, stellarium: Option<SocketAddr>) -> Self {
        Self {
            listen,
            epoch: EpochArg::Jnow,
            stellarium_listen: stellarium
                .unwrap_or(SocketAddr::from(([127, 0, 0, 1], stellarium::DEFAULT_PORT))),
            no_stellarium: stellarium.is_none(),
            read_only: false,
        }
    }
}

/// `torus lx200`.
pub(crate) fn run(cfg: &TorusConfig, a: Lx200Args) -> anyhow::Result<()> {
    gateway::run_until_signal(cfg, &a.link, |link, stop| async move {
        serve(cfg, &link, &a.server, stop).await
    })
}

/// Connect to the bridge, bind, say where, and serve until `stop`.
pub(crate) async fn serve(
    cfg: &TorusConfig,
    link: &LinkOptions,
    a: &Lx200ServerArgs,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let listener = tcp::bind(a.listen).await?;
    let stellarium_listener = if a.no_stellarium {
        None
    } else {
        Some(tcp::bind(a.stellarium_listen).await?)
    };
    let mount = Arc::new(gateway::connect(link).await?);
    let (move_min_deg_s, move_max_deg_s) = gateway::move_rates(cfg, &mount).await;
    let opts = Lx200Options {
        epoch: match a.epoch {
            EpochArg::Jnow => Epoch::JNow,
            EpochArg::J2000 => Epoch::J2000,
        },
        move_min_deg_s,
        move_max_deg_s,
    };
    let exposed = !a.listen.ip().is_loopback()
        || (!a.no_stellarium && !a.stellarium_listen.ip().is_loopback());
    if exposed && !a.read_only {
        eprintln!(
            "warning: the LX200/Stellarium servers listen beyond loopback without authentication (neither protocol has any): anyone who reaches them commands the mount with this gateway's rights (--read-only for a status feed)"
        );
    }
    let lx200 = Arc::new(Lx200Server::new(
        MountClient::new(Arc::clone(&mount), a.read_only),
        opts,
    ));
    let local = listener.local_addr().unwrap_or(a.listen);
    let (tx, rx) = tokio::sync::watch::channel(false);
    let stellarium_task = match stellarium_listener {
        Some(l) => {
            let server = Arc::new(StellariumServer::new(MountClient::new(
                Arc::clone(&mount),
                a.read_only,
            )));
            let at = l.local_addr().unwrap_or(a.stellarium_listen);
            eprintln!("Stellarium telescope server listening on {at} (J2000)");
            let mut rx = rx.clone();
            Some(tokio::spawn(server.serve(l, async move {
                let _ = rx.wait_for(|s| *s).await;
            })))
        }
        None => None,
    };
    eprintln!(
        "LX200 server listening on {local} ({:?}; {})",
        opts.epoch,
        gateway::access(a.read_only)
    );
    let mut rx2 = rx.clone();
    let serving = tokio::spawn(Arc::clone(&lx200).serve(listener, async move {
        let _ = rx2.wait_for(|s| *s).await;
    }));
    stop.await;
    let _ = tx.send(true);
    let report = serving.await.context("the LX200 server task")?;
    tracing::info!(?report, "LX200 server stopped");
    if let Some(t) = stellarium_task {
        let report = t.await.context("the Stellarium server task")?;
        tracing::info!(?report, "Stellarium server stopped");
    }
    Ok(())
}
