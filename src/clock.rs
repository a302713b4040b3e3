//! UTC from the command line or the system clock.

use torus_control::astro::Utc;

/// `time` (RFC 3339) if given, else now by the system clock.
pub fn utc_at(time: Option<&str>) -> anyhow::Result<Utc> {
    match time {
        Some(t) => Ok(Utc::parse_rfc3339(t)?),
        None => torus_config::utc_now(),
    }
}
