//! `torus fuzz`: every decoder that takes outside input, fed mutated and random inputs.

use clap::Args;
use torus::fuzz::{TargetReport, run, targets};

use super::print_json;

#[derive(Args)]
#[command(
    after_help = "Targets: plant-link (simulation datagrams), http-headers (session cookie, \
    basic authentication, users files), can (frames), zenoh (every payload type), config \
    (torus.toml), csv (experiment files), mcap (recordings read back), dashboard-command, \
    indi-xml, lx200, stellarium, alpaca (requests). Inputs are valid ones mutated (bit flips, \
    bytes set, inserted, deleted, duplicated, spliced, boundary values), well-formed messages \
    with arbitrary fields (plant-link, can, zenoh) and random ones, from a seeded \
    generator: the same --seed gives the same inputs. A panic is counted and its first input \
    printed (hex); the exit status is 1 if any decoder panicked.\n\n\
    Examples:\n  \
    torus fuzz --inputs 100000                      # every target, a quick look\n  \
    torus fuzz --target zenoh --inputs 10000000     # the long run for one decoder\n  \
    cargo run --release -- fuzz --inputs 10000000 --json"
)]
pub(crate) struct FuzzArgs {
    /// Inputs per target.
    #[arg(long, default_value_t = 1_000_000)]
    inputs: u64,
    /// Only this target (repeatable) [default: all].
    #[arg(long = "target", value_name = "NAME")]
    targets: Vec<String>,
    /// Generator seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    #[arg(long)]
    json: bool,
}

pub(crate) fn run_fuzz(a: &FuzzArgs) -> anyhow::Result<bool> {
    let all = targets();
    for t in &a.targets {
        if !all.iter().any(|x| x.name == t) {
            anyhow::bail!(
                "--target {t:?}: not one of {}",
                all.iter().map(|x| x.name).collect::<Vec<_>>().join(", ")
            );
        }
    }
    // Panics are caught and counted; their messages would flood the terminal.
    let prev = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    // Progress on a terminal; quiet in a pipe or a log.
    let terminal = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut live = torus::live::LiveLine::new(terminal);
    let mut reports: Vec<TargetReport> = Vec::new();
    for t in all
        .iter()
        .filter(|t| a.targets.is_empty() || a.targets.iter().any(|n| n == t.name))
    {
        let r = run(t, a.inputs, a.seed, |k| {
            if terminal {
                live.show(&format!("{}: {k} of {} inputs", t.name, a.inputs));
            }
        });
        if terminal {
            live.finish(&format!("{}: done", t.name));
        }
        if !a.json {
            println!(
                "{:18} {:>11} inputs  {:>10.0} inputs/s  {} panics{}",
                r.target,
                r.inputs,
                r.inputs_per_s,
                r.panics,
                r.first_panic
                    .as_ref()
                    .map(|h| format!("  first: {h}"))
                    .unwrap_or_default()
            );
        }
        reports.push(r);
    }
    std::panic::set_hook(prev);
    if a.json {
        print_json(&reports)?;
    }
    Ok(reports.iter().all(|r| r.panics == 0))
}
