//! `torus web`: the live dashboard for browsers, a Zenoh client of the bridge like the other
//! gateways.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use torus_bridge::{LinkOptions, RouterAccess};
use torus_config::TorusConfig;
use torus_gateway::serving::Users;
use torus_gateway::tcp;
use torus_gateway::web::auth::Accounts;
use torus_gateway::web::commands::ZenohCommander;
use torus_gateway::web::{WebConfig, WebServer};

use super::gateway;

#[derive(Args, Clone)]
#[command(
    after_help = "The dashboard shows the mount live: per-axis plots of position, setpoint, \
    rate, drive command and following error; state, pier side, tracking, target and time to target; \
    an alt/az sky chart; nodes with their last-heard times; faults in words; refusals with their \
    reasons; the bus's load. It listens on loopback unless told otherwise; on the campus serve \
    it over HTTPS (--tls-cert/--tls-key).\n\n\
    Logins (--router-config): the router's own users and rights, from its configuration file. \
    Users the router lets command the mount are operators and get the telescope's controls \
    (unpark, GOTO, tracking, stop, park, e-stop, clear), each command sent through their own \
    session at the router; the others are observers and get none. The dashboard itself reads \
    with --user (an observer). Passwords travel only over HTTPS, or on loopback.\n\n\
    Examples:\n  \
    torus sim --duration 3600 &          # starts one on http://127.0.0.1:8080 itself (no logins)\n  \
    torus web --connect tcp/127.0.0.1:7447 --listen 127.0.0.1:8081\n  \
    TORUS_PASSWORD=… torus web --connect tcp/server:7447 --user observer \\\n      \
    --router-config /etc/torus/router.json5 --listen 0.0.0.0:8443 --tls-cert web.pem --tls-key web.key"
)]
pub(crate) struct WebArgs {
    #[command(flatten)]
    link: gateway::BridgeLinkArgs,
    #[command(flatten)]
    server: WebServerArgs,
    /// The observatory router's configuration (JSON5): its users log in, with its rights.
    #[arg(long, value_name = "FILE")]
    router_config: Option<PathBuf>,
    /// The router's user dictionary (`user:password` lines, mode 0600) [default: the one the
    /// router configuration names].
    #[arg(long, value_name = "FILE", requires = "router_config")]
    users: Option<PathBuf>,
}

#[derive(Args, Clone)]
pub(crate) struct WebServerArgs {
    /// Address to serve the dashboard on.
    #[arg(long, default_value = "127.0.0.1:8080", value_name = "ADDR:PORT")]
    listen: SocketAddr,
    #[command(flatten)]
    tls: gateway::TlsArgs,
}

impl WebServerArgs {
    pub(crate) fn loopback(listen: SocketAddr) -> Self {
        Self {
            listen,
            tls: gateway::TlsArgs::default(),
        }
    }
}

/// `torus web`.
pub(crate) fn run(cfg: &TorusConfig, a: WebArgs) -> anyhow::Result<()> {
    let prefix = a.link.options(cfg)?.prefix;
    let accounts = match &a.router_config {
        Some(path) => Some(accounts(path, a.users.as_deref(), &prefix)?),
        None => None,
    };
    gateway::run_until_signal(cfg, &a.link, |link, stop| async move {
        serve(&link, &a.server, accounts, stop).await
    })
}

/// The router's users, each an operator if its access control lets them command.
fn accounts(
    router_config: &std::path::Path,
    users: Option<&std::path::Path>,
    prefix: &str,
) -> anyhow::Result<Accounts> {
    let access = RouterAccess::load(router_config)?;
    let dictionary = users
        .map(std::path::Path::to_path_buf)
        .or_else(|| access.dictionary_file.clone())
        .with_context(|| {
            format!(
                "{} names no user dictionary (transport.auth.usrpwd.dictionary_file): give --users FILE",
                router_config.display()
            )
        })?;
    let users = Users::load(&dictionary)?;
    let accounts = Accounts::new(users, |u| access.may_command(u, prefix));
    if accounts.operators().is_empty() {
        eprintln!(
            "warning: the router lets none of {}'s users command {prefix}/**: every login is an observer",
            dictionary.display()
        );
    }
    Ok(accounts)
}

/// Connect to the bridge, bind, say where, and serve until `stop`.
pub(crate) async fn serve(
    link: &LinkOptions,
    a: &WebServerArgs,
    accounts: Option<Accounts>,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let tls = a.tls.files();
    let listener = tcp::bind(a.listen).await?;
    let mount = gateway::connect(link).await?;
    if !a.listen.ip().is_loopback() && tls.is_none() {
        eprintln!(
            "warning: the dashboard is served on {} over plain HTTP: anyone on the path sees the telescope's state (--tls-cert/--tls-key for HTTPS)",
            a.listen
        );
    }
    let scheme = if tls.is_some() { "https" } else { "http" };
    let logins = match &accounts {
        Some(a) => format!("logins: operators {}", a.operators().join(", ")),
        None => "no logins".to_string(),
    };
    // Operators' own sessions go where the dashboard's does, under their own names.
    let commander = ZenohCommander {
        link: LinkOptions {
            user: None,
            password: None,
            ..link.clone()
        },
    };
    let server = Arc::new(WebServer::with_commands(
        mount,
        WebConfig { tls },
        accounts,
        commander,
    ));
    let local = listener.local_addr().unwrap_or(a.listen);
    eprintln!("Web dashboard listening on {scheme}://{local}/ ({logins})");
    let report = server.serve(listener, stop).await?;
    tracing::info!(?report, "web dashboard stopped");
    Ok(())
}
