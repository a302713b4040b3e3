//! UTC from the command line or the system clock.

use anyhow::Context;
use torus_control::astro::Utc;

/// `time` (RFC 3339) if given, else now by the system clock.
pub fn utc_at(time: Option<&str>) -> anyhow::Result<Utc> {
    match time {
        Some(t) => Ok(Utc::parse_rfc3339(t)?),
        None => {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .context("system clock before 1970")?;
            Ok(Utc::from_unix(now.as_secs_f64())?)
        }
    }
}
