//! Identification recovers the paper's models from data simulated with realistic noise.

use torus_control::axis::{Axis, AxisModel};
use torus_control::identify::{Dataset, IdOptions, InitialState, OutputSampling, identify};
use torus_control::plant::{AxisPlant, EncoderModel, MeasurementConfig};

/// Open-loop experiment as the encoder node measures it: velocity from whole-count differences
/// over each 10 ms period (0.354 °/s resolution) plus Gaussian position noise `sigma_deg`.
fn experiment(axis: Axis, levels: &[f64], sigma_deg: f64, seed: u64) -> Dataset {
    let ts = 0.01;
    let m = AxisModel::paper(axis);
    let mut plant = AxisPlant::new(&m, ts / 10.0, 350_000.0).expect("plant");
    let mut enc = EncoderModel::new(MeasurementConfig {
        quantise: true,
        position_noise_deg: sigma_deg,
        seed,
        ..Default::default()
    })
    .expect("encoder");
    let (mut u, mut y) = (Vec::new(), Vec::new());
    for &level in levels {
        for k in 0..300 {
            let cmd = if k < 200 { level } else { 0.0 };
            let (_, v) = enc.measure(plant.position(), plant.velocity(), ts);
            u.push(cmd);
            y.push(v);
            for _ in 0..10 {
                plant.step(cmd, 0.0);
            }
        }
    }
    Dataset { ts, u, y }
}

/// The velocity column is a count difference: model it so.
const AVERAGED: IdOptions = IdOptions {
    poles: 2,
    zeros: 0,
    max_iterations: 200,
    sampling: OutputSampling::PeriodAverage,
    initial: InitialState::Rest,
};

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

/// Paper-like data (steps 50–350 kHz), quantised velocity plus 0.002° position noise
/// (~0.3 °/s velocity noise after differencing): every parameter within 2 %. Fitted as an
/// instantaneous velocity instead, the same data gives 13–21 % errors (see `OutputSampling`).
#[test]
fn recovers_both_axes_from_noisy_quantised_steps() {
    for (axis, seed) in [(Axis::Ascension, 3), (Axis::Declination, 4)] {
        let truth = AxisModel::paper(axis);
        let data = experiment(axis, &[50e3, 150e3, 250e3, 350e3, 100e3], 0.002, seed);
        let id = identify(&data, AVERAGED).expect("identify");
        let (k, a1, a0) = (id.num[0], id.den[1], id.den[2]);
        eprintln!(
            "{axis}: K {k:.5} ({:.2} %), a1 {a1:.3} ({:.2} %), a0 {a0:.1} ({:.2} %), fit {:.1} %, mse {:.4}, {} iterations",
            100.0 * rel(k, truth.gain),
            100.0 * rel(a1, truth.a1),
            100.0 * rel(a0, truth.a0),
            id.fit_pct,
            id.mse,
            id.iterations
        );
        assert!(
            rel(k, truth.gain) < 0.02 && rel(a1, truth.a1) < 0.02 && rel(a0, truth.a0) < 0.02,
            "{axis}: {id:?}"
        );
        assert!(id.fit_pct > 90.0);
    }
}

/// The paper's low-speed problem: below 50 kHz the axis turns under 3 °/s and the count
/// quantisation dominates. Such a data set fits worse, and ranking by fit keeps the fast one.
#[test]
fn low_speed_data_fits_worse_and_ranks_lower() {
    let axis = Axis::Declination;
    let slow = identify(&experiment(axis, &[10e3, 20e3, 30e3], 0.002, 7), AVERAGED).expect("slow");
    let fast = identify(
        &experiment(axis, &[100e3, 250e3, 325e3], 0.002, 8),
        AVERAGED,
    )
    .expect("fast");
    eprintln!(
        "slow fit {:.1} %, fast fit {:.1} %",
        slow.fit_pct, fast.fit_pct
    );
    assert!(
        fast.fit_pct > slow.fit_pct + 10.0,
        "fast {} slow {}",
        fast.fit_pct,
        slow.fit_pct
    );
    let truth = AxisModel::paper(axis);
    assert!(
        rel(fast.num[0] / fast.den[2], truth.gain / truth.a0) < 0.02,
        "DC gain from fast data"
    );
}
