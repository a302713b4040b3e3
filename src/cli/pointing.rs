//! `torus pointing`: where a star is and the axis angles that point at it.

use clap::Args;
use torus_config::TorusConfig;

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus pointing --ra 6.7525 --dec -16.7161                     # Sirius, now\n  \
    torus pointing --ra 5.9195 --dec 7.4071 --time 2026-12-12T05:00:00Z --json\n\n\
    ICRS (J2000) place → apparent place (IAU 2006/2000A via SOFA) → observed hour angle, \
    declination, altitude, azimuth (refraction when [site].pressure_hpa > 0) → pier side and \
    axis angles, checked against the working area.")]
pub(crate) struct PointingCliArgs {
    /// ICRS right ascension, hours.
    #[arg(long)]
    ra: f64,
    /// ICRS declination, degrees.
    #[arg(long, allow_hyphen_values = true)]
    dec: f64,
    /// UTC instant, RFC 3339 [default: now].
    #[arg(long)]
    time: Option<String>,
    /// Proper motion μα·cosδ, mas/yr.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pm_ra: f64,
    /// Proper motion μδ, mas/yr.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pm_dec: f64,
    /// Parallax, mas.
    #[arg(long, default_value_t = 0.0)]
    parallax: f64,
    #[arg(long)]
    json: bool,
}

/// `torus pointing`.
pub(crate) fn run(cfg: &TorusConfig, a: PointingCliArgs) -> anyhow::Result<()> {
    let star = torus_control::astro::Star {
        pm_ra_cosdec_mas_yr: a.pm_ra,
        pm_dec_mas_yr: a.pm_dec,
        parallax_mas: a.parallax,
        ..torus_control::astro::Star::at(a.ra, a.dec)
    };
    let args = torus::telescope::PointingArgs {
        star,
        time: a.time.as_deref(),
        json: a.json,
    };
    torus::telescope::pointing(cfg, args)
}
