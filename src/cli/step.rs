//! `torus step`: MATLAB step + stepinfo for any G(s).

use anyhow::{Context, bail};
use clap::Args;
use serde_json::json;
use torus_control::build::complex_pairs;
use torus_control::lti::TransferFunction;
use torus_control::metrics;

use super::print_json;

#[derive(Args)]
pub(crate) struct StepArgs {
    /// Numerator coefficients, highest power first, comma separated (e.g. 0.09809).
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        allow_negative_numbers = true
    )]
    num: Vec<f64>,
    /// Denominator coefficients, highest power first (e.g. 1,52,1566.5).
    #[arg(
        long,
        value_delimiter = ',',
        required = true,
        allow_negative_numbers = true
    )]
    den: Vec<f64>,
    /// Simulated time in s [default: long enough for the slowest pole to die out].
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    duration: Option<f64>,
    /// Sample spacing of the computed response in s [default: duration/200000, i.e. the
    /// continuous-time values]. MATLAB picks its own grid; pass it to reproduce its figures.
    #[arg(long, value_name = "S", allow_negative_numbers = true)]
    dt: Option<f64>,
    #[arg(long)]
    json: bool,
}

pub(crate) fn step(a: &StepArgs) -> anyhow::Result<()> {
    let g = TransferFunction::new(&a.num, &a.den).context("--num/--den")?;
    let Some(final_value) = g.dc_gain().filter(|_| g.is_stable()) else {
        bail!(
            "the system is not asymptotically stable (poles {:?}): its step response has no final value",
            g.poles()
        );
    };
    let slowest = g
        .poles()
        .iter()
        .map(|p| -p.re)
        .fold(f64::INFINITY, f64::min);
    let duration = match a.duration {
        Some(d) if d.is_finite() && d > 0.0 => d,
        Some(d) => bail!("--duration must be positive, got {d}"),
        // e^{-15} of the slowest mode is left: far inside the 2 % band.
        None => {
            if slowest.is_finite() {
                15.0 / slowest
            } else {
                10.0
            }
        }
    };
    let (n, dt) = match a.dt {
        None => (200_000usize, duration / 200_000.0),
        Some(dt) if dt.is_finite() && dt > 0.0 && duration / dt <= 1e7 => {
            ((duration / dt).ceil() as usize, dt)
        }
        Some(dt) => bail!("--dt must be positive and give at most 10⁷ samples, got {dt}"),
    };
    let d = g.to_state_space().discretise_zoh(dt)?;
    let mut x = nalgebra::DVector::zeros(d.order());
    let (mut t, mut y) = (Vec::with_capacity(n + 1), Vec::with_capacity(n + 1));
    for k in 0..=n {
        t.push(k as f64 * dt);
        y.push((&d.c * &x)[0] + d.d);
        x = &d.a * &x + &d.b;
    }
    let info = metrics::step_info(&t, &y, 0.0, final_value);
    if a.json {
        return print_json(&json!({
            "rise_s": info.rise_s, "tss_s": info.tss_s, "overshoot_pct": info.overshoot_pct,
            "peak": info.peak, "peak_s": info.peak_s, "final": info.final_value,
            "poles": complex_pairs(&g.poles()), "duration_s": duration,
        }));
    }
    println!("rise time (10–90 %)   {:.4} s", info.rise_s);
    println!("settling time (2 %)   {:.4} s", info.tss_s);
    println!("overshoot             {:.4} %", info.overshoot_pct);
    println!(
        "peak                  {:.4} at {:.4} s",
        info.peak, info.peak_s
    );
    println!("final value           {:.6}", info.final_value);
    Ok(())
}
