//! `torus router`: the observatory server's Zenoh router.

use std::path::PathBuf;

use clap::Args;

use super::network_runtime;

#[derive(Args)]
#[command(
    after_help = "The observatory server runs this; the bridge on the mount and campus clients connect \
to it over TLS (tls/HOST:7448), gateways on the server itself over loopback TCP. Authentication \
(passwords, client certificates) and access control come from the JSON5 file:\n  \
    torus router --zenoh-config /etc/torus/router.json5   # config/zenoh/router.json5, certificates from `torus certs`\n\
Without a file it listens on loopback only, with no authentication: for trying things out."
)]
pub(crate) struct RouterArgs {
    /// Endpoint to listen on (repeatable) [default: the file's `listen`, else tcp/127.0.0.1:7447].
    #[arg(long, value_name = "ENDPOINT")]
    listen: Vec<String>,
    /// Zenoh JSON5 configuration (endpoints, TLS, users, ACL).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
}

/// `torus router`.
pub(crate) fn run(a: RouterArgs) -> anyhow::Result<()> {
    let listen = match (&a.zenoh_config, a.listen.is_empty()) {
        (None, true) => vec!["tcp/127.0.0.1:7447".to_string()],
        _ => a.listen.clone(),
    };
    network_runtime()?.block_on(torus::remote::run_router(
        &listen,
        a.zenoh_config.as_deref(),
    ))
}
