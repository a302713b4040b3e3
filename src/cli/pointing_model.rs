//! `torus pointing-model`: the mount's pointing model file, shown, fitted or cleared.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use torus_config::TorusConfig;
use torus_control::pointing::{self, Observation, PointingModel, Term};

use super::print_json;

#[derive(Args)]
#[command(
    after_help = "The mount node reads the file (mount.pointing_model) at start and \
writes it on every sync. While it runs, sync and clear over the bus or Zenoh \
(`torus client sync --ra H --dec D`, `torus client clear-model`): it does not reread the file.\n\n\
Examples:\n  \
    torus pointing-model show\n  \
    torus pointing-model fit tonight.json --file model.json   # observations of another file\n  \
    torus pointing-model clear"
)]
pub(crate) struct PointingModelArgs {
    #[command(subcommand)]
    command: ModelCommand,
    /// The model file [default: mount.pointing_model].
    #[arg(long, global = true, value_name = "FILE")]
    file: Option<PathBuf>,
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
enum ModelCommand {
    /// The terms in force, each with its uncertainty, and the fit's RMS before and after.
    Show,
    /// Fit the observations of OBS (a model file, or a JSON list of {mount, sky} axis
    /// angles) and write the model; a fit that fails leaves the file as it was.
    Fit {
        #[arg(value_name = "OBS.json")]
        observations: PathBuf,
    },
    /// A perfect mount: no terms, no observations.
    Clear,
}

pub(crate) fn run(cfg: &TorusConfig, a: PointingModelArgs) -> anyhow::Result<()> {
    let file = match a.file.or_else(|| cfg.mount.pointing_model.clone()) {
        Some(f) => f,
        None => bail!("no model file: pass --file FILE or set mount.pointing_model"),
    };
    let lat = cfg.site.latitude_deg;
    match a.command {
        ModelCommand::Show => {
            let m = read(&file)?;
            if a.json {
                return print_json(&m);
            }
            show(&file, &m);
            Ok(())
        }
        ModelCommand::Fit { observations } => {
            let text = std::fs::read_to_string(&observations)
                .with_context(|| format!("reading {}", observations.display()))?;
            let obs: Vec<Observation> = match PointingModel::parse(&text) {
                Ok(m) => m.observations,
                Err(_) => serde_json::from_str(&text).with_context(|| {
                    format!(
                        "{}: neither a model file nor a list of observations",
                        observations.display()
                    )
                })?,
            };
            let fit = pointing::fit(&obs, lat)
                .context("the fit is refused; the model file is unchanged")?;
            let m = PointingModel {
                terms: fit.model,
                observations: obs,
                fit: Some(fit),
            };
            write(&file, &m)?;
            if a.json {
                return print_json(&m);
            }
            show(&file, &m);
            Ok(())
        }
        ModelCommand::Clear => {
            write(&file, &PointingModel::default())?;
            println!("{}: cleared (a perfect mount)", file.display());
            Ok(())
        }
    }
}

fn read(file: &Path) -> anyhow::Result<PointingModel> {
    match std::fs::read_to_string(file) {
        Ok(text) => PointingModel::parse(&text).with_context(|| file.display().to_string()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(PointingModel::default()),
        Err(e) => Err(anyhow::anyhow!("{}: {e}", file.display())),
    }
}

/// Atomically: a crash mid-write leaves the previous file.
fn write(file: &Path, m: &PointingModel) -> anyhow::Result<()> {
    let tmp = file.with_extension("json.tmp");
    std::fs::write(&tmp, m.to_json()).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, file).with_context(|| format!("writing {}", file.display()))
}

fn show(file: &Path, m: &PointingModel) {
    println!("{}: {} observations", file.display(), m.observations.len());
    match &m.fit {
        Some(f) => {
            println!(
                "fit of {} stars: sky RMS {:.1}″ without the model, {:.1}″ with it",
                f.observations, f.rms_before_arcsec, f.rms_after_arcsec
            );
            for t in &f.terms {
                println!(
                    "  {:<4} {:>9.1}″ ± {:>5.1}″  {}",
                    t.term.name(),
                    t.value,
                    t.sigma,
                    t.term.describe()
                );
            }
            if !f.undetermined.is_empty() {
                let names: Vec<&str> = f.undetermined.iter().map(|t| t.name()).collect();
                println!(
                    "  not determined by these stars (held at 0): {}",
                    names.join(" ")
                );
            }
        }
        None => {
            for t in Term::ALL {
                println!(
                    "  {:<4} {:>9.1}″  {}",
                    t.name(),
                    m.terms.get(t),
                    t.describe()
                );
            }
        }
    }
}
