//! `torus certs`: the campus link's certificate authority and certificates.

use std::path::PathBuf;

use clap::{Args, Subcommand};
use torus::certs::{self, Validity};

use super::print_json;

#[derive(Args)]
#[command(
    after_help = "A campus deployment, once (on a machine off the network, if you can):\n  \
    torus certs ca                                       # /etc/torus/tls/ca.pem and ca.key\n  \
    torus certs issue router --host observatory.example --host 10.0.0.2\n  \
    torus certs issue bridge                             # the mount's\n  \
    torus certs issue operator                           # one per role, or per person (add the\n  \
    torus certs issue observer                           #   name to the router's ACL subjects)\n\n\
Give ca.pem to every machine; NAME.pem and NAME.key only to NAME's (the key is mode 0600). The router \
(config/zenoh/router.json5) accepts only certificates this CA signed, and a client's certificate's \
name is its role in the access control. Clients: --connect tls/HOST:7448 --zenoh-ca ca.pem \
--zenoh-cert NAME.pem --zenoh-key NAME.key (or TORUS_ZENOH_CA/CERT/KEY). See the README's security section."
)]
pub(crate) struct CertsArgs {
    #[command(subcommand)]
    command: CertsCommand,
    /// Where the CA and the certificates live.
    #[arg(
        long,
        global = true,
        value_name = "DIR",
        default_value = "/etc/torus/tls"
    )]
    dir: PathBuf,
    /// How long the certificate is valid, days [default: 3650 for the CA, 365 otherwise].
    #[arg(long, global = true)]
    days: Option<u32>,
    /// First valid day, YYYY-MM-DD (UTC) [default: now].
    #[arg(long, global = true, value_name = "DATE", value_parser = certs::parse_date)]
    start: Option<(i32, u8, u8)>,
    /// Replace files that exist.
    #[arg(long, global = true)]
    force: bool,
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
enum CertsCommand {
    /// Make the certificate authority (ca.pem, ca.key).
    Ca,
    /// Issue NAME.pem and NAME.key, signed by the CA.
    Issue {
        /// The certificate's common name: a role (operator, observer, bridge) or the router.
        name: String,
        /// Where a server is reached: DNS name or IP address (repeatable) [default: NAME].
        #[arg(long, value_name = "HOST")]
        host: Vec<String>,
    },
}

/// `torus certs`.
pub(crate) fn run(a: CertsArgs) -> anyhow::Result<()> {
    let (issued, days) = match &a.command {
        CertsCommand::Ca => (None, a.days.unwrap_or(3650)),
        CertsCommand::Issue { name, host } => (Some((name, host)), a.days.unwrap_or(365)),
    };
    let validity = Validity {
        start: a.start,
        days,
    };
    let out = match issued {
        None => certs::make_ca(&a.dir, validity, a.force)?,
        Some((name, hosts)) => certs::issue(&a.dir, name, hosts, validity, a.force)?,
    };
    if a.json {
        return print_json(&out);
    }
    println!(
        "{}: {} and {} (valid {} to {}{})",
        out.name,
        out.certificate.display(),
        out.private_key.display(),
        out.not_before,
        out.not_after,
        if out.hosts.is_empty() {
            String::new()
        } else {
            format!(", for {}", out.hosts.join(", "))
        }
    );
    Ok(())
}
