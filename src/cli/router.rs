//! `torus router`: the observatory server's Zenoh router.

use std::path::PathBuf;

use clap::Args;

use super::network_runtime;

#[derive(Args)]
#[command(
    after_help = "The observatory server runs this; the bridge on the mount connects to it \
(bridge.mode = \"client\") and campus clients connect to it. Authentication and access control \
come from the JSON5 file (config/zenoh/router.json5)."
)]
pub(crate) struct RouterArgs {
    /// Endpoint to listen on (repeatable).
    #[arg(long, value_name = "ENDPOINT", default_value = "tcp/0.0.0.0:7447")]
    listen: Vec<String>,
    /// Zenoh JSON5 configuration (users, ACL).
    #[arg(long, value_name = "FILE")]
    zenoh_config: Option<PathBuf>,
}

/// `torus router`.
pub(crate) fn run(a: RouterArgs) -> anyhow::Result<()> {
    network_runtime()?.block_on(torus::remote::run_router(
        &a.listen,
        a.zenoh_config.as_deref(),
    ))
}
