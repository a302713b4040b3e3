//! `torus identify --friction`: friction, load and play from a `torus experiment --friction`
//! file, with the axis' configured linear model, and the configuration block they make.

use std::path::Path;

use anyhow::{Context, bail};
use serde::Serialize;
use torus_config::TorusConfig;
use torus_control::axis::Axis;
use torus_control::friction_id::{FrictionIdentified, FrictionSample, Segment, identify_friction};

/// What `torus identify --friction --json` prints.
#[derive(Debug, Serialize)]
pub struct FrictionReport {
    pub file: String,
    pub axis: Axis,
    #[serde(flatten)]
    pub identified: FrictionIdentified,
    /// For the configuration: the twin of this mount and the dither that beats its breakaway.
    pub config_block: String,
}

/// Read and identify one friction test file.
pub fn identify_file(path: &Path, cfg: &TorusConfig) -> anyhow::Result<FrictionReport> {
    let record = crate::data::read(path)?;
    let axis = match record.comment("axis") {
        Some("ascension") => Axis::Ascension,
        Some("declination") => Axis::Declination,
        Some(other) => bail!(
            "{}: `# axis: {other}` is not ascension or declination",
            path.display()
        ),
        None => bail!(
            "{}: no `# axis:` line: is it a `torus experiment --friction` file?",
            path.display()
        ),
    };
    let col = |name: &str| {
        record.columns.iter().position(|c| c == name).with_context(|| {
            format!(
                "{}: no column `{name}` (a friction test file has t_s,u_hz,position_deg,velocity_deg_s,segment)",
                path.display()
            )
        })
    };
    let (t, u, p, s) = (
        col("t_s")?,
        col("u_hz")?,
        col("position_deg")?,
        col("segment")?,
    );
    let mut rows = Vec::with_capacity(record.rows.len());
    for (r, line) in record.rows.iter().zip(&record.lines) {
        let segment = Segment::from_code(r[s])
            .map_err(|e| anyhow::anyhow!("{}: line {line}: {e}", path.display()))?;
        rows.push(FrictionSample {
            t: r[t],
            u: r[u],
            position_deg: r[p],
            segment,
        });
    }
    let identified = identify_friction(&rows, &cfg.axis(axis).model)
        .with_context(|| format!("identifying friction from {}", path.display()))?;
    Ok(FrictionReport {
        file: path.display().to_string(),
        axis,
        config_block: config_block(axis, &identified),
        identified,
    })
}

/// The `[simulation.mechanics.<axis>]` keys the test measured, and the dither it suggests.
fn config_block(axis: Axis, f: &FrictionIdentified) -> String {
    let e = |v: torus_control::friction_id::Estimate| format!("± {:.0}", v.sigma);
    format!(
        "[simulation.mechanics.{axis}]\n\
         backlash_arcsec = {:.1}            # ± {:.1}\n\
         [simulation.mechanics.{axis}.friction]\n\
         breakaway_hz = {:.0}          # {}\n\
         coulomb_hz = {:.0}            # {} (with the cables' drag)\n\
         viscous_hz_per_deg_s = {:.0}   # {} (beyond the linear model's own damping)\n\
         # stribeck_deg_s: not resolved by the test (below {:.4} deg/s): keep the configured one\n\
         \n\
         # The constant load during the test (imbalance, wind): {:.0} Hz ± {:.0}.\n\
         # Friction compensation that breaks this breakaway (docs/controllers.md, \"Friction\"):\n\
         # [axis.{axis}.friction_compensation] dither_hz = {:.0}\n\
         # or, without a dither, a take-up of the play on reversals:\n\
         # backlash_arcsec = {:.1}, backlash_rate_deg_s = 0.01, backlash_kick_hz = {:.0}\n",
        f.backlash_arcsec.value,
        f.backlash_arcsec.sigma,
        f.breakaway_hz.value,
        e(f.breakaway_hz),
        f.coulomb_hz.value,
        e(f.coulomb_hz),
        f.viscous_hz_per_deg_s.value,
        e(f.viscous_hz_per_deg_s),
        f.stribeck_below_deg_s,
        f.load_hz.value,
        f.load_hz.sigma,
        (1.4 * f.breakaway_hz.value / 1000.0).round() * 1000.0,
        f.backlash_arcsec.value,
        f.coulomb_hz.value,
    )
}
