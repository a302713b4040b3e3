//! `torus model`: an axis model as transfer function and state space.

use clap::Args;
use nalgebra::{DMatrix, DVector, RowDVector};
use torus_config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::build::complex_pairs;
use torus_control::lti::TransferFunction;

use super::print_json;

#[derive(Args)]
pub(crate) struct ModelArgs {
    #[arg(long, value_enum)]
    axis: Axis,
    #[arg(long = "loop", value_enum)]
    lp: LoopKind,
    /// Also show the zero-order-hold discretisation at the control period.
    #[arg(long)]
    discrete: bool,
    #[arg(long)]
    json: bool,
}

pub(crate) fn matrix_rows(m: &nalgebra::DMatrix<f64>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| m.row(i).iter().copied().collect())
        .collect()
}

/// What `torus model --json` prints: the loop's transfer function and MATLAB-order state space.
#[derive(serde::Serialize)]
struct ModelReport {
    axis: Axis,
    #[serde(rename = "loop")]
    lp: LoopKind,
    input: &'static str,
    output: &'static str,
    state_order: String,
    #[serde(flatten)]
    system: LinearSystem,
    #[serde(skip_serializing_if = "Option::is_none")]
    discrete: Option<DiscreteModel>,
}

/// The zero-order-hold discretisation at the control period.
#[derive(serde::Serialize)]
struct DiscreteModel {
    ts: f64,
    method: &'static str,
    #[serde(flatten)]
    system: LinearSystem,
}

/// One system, both ways: transfer function, state space, poles.
#[derive(serde::Serialize)]
struct LinearSystem {
    num: Vec<f64>,
    den: Vec<f64>,
    a: Vec<Vec<f64>>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: f64,
    poles: Vec<[f64; 2]>,
}

impl LinearSystem {
    /// `tf` with its state-space matrices (continuous or discrete).
    fn new(
        tf: &TransferFunction,
        a: &DMatrix<f64>,
        b: &DVector<f64>,
        c: &RowDVector<f64>,
        d: f64,
    ) -> Self {
        Self {
            num: tf.num.clone(),
            den: tf.den.clone(),
            a: matrix_rows(a),
            b: b.iter().copied().collect(),
            c: c.iter().copied().collect(),
            d,
            poles: complex_pairs(&tf.poles()),
        }
    }
}

pub(crate) fn model(cfg: &TorusConfig, a: &ModelArgs) -> anyhow::Result<()> {
    let axis: Axis = a.axis;
    let lp: LoopKind = a.lp;
    let g = cfg.axis(axis).model.loop_tf(lp);
    let ss = g.to_state_space();
    let states = match lp {
        LoopKind::Velocity => "[ẏ/K, y/K]",
        LoopKind::Position => "[ÿ/K, ẏ/K, y/K]",
    };
    let ts = cfg.control.period_s;
    let discrete = if a.discrete {
        let dz = ss.discretise_zoh(ts)?;
        let gz = dz.transfer_function()?;
        Some(DiscreteModel {
            ts,
            method: "zoh",
            system: LinearSystem::new(&gz, &dz.a, &dz.b, &dz.c, dz.d),
        })
    } else {
        None
    };
    let out = ModelReport {
        axis,
        lp,
        input: "drive frequency, Hz",
        output: lp.unit(),
        state_order: format!(
            "MATLAB tf2ss (controllable canonical, highest derivative first): x = {states}"
        ),
        system: LinearSystem::new(&g, &ss.a, &ss.b, &ss.c, ss.d),
        discrete,
    };
    if a.json {
        return print_json(&out);
    }
    println!(
        "{axis} {lp}: G(s) = {:?} / {:?}   (Hz → {})",
        g.num,
        g.den,
        lp.unit()
    );
    println!("state order: {}", out.state_order);
    println!(
        "A = {:?}\nB = {:?}\nC = {:?}\nD = {}",
        out.system.a, out.system.b, out.system.c, out.system.d
    );
    if let Some(d) = &out.discrete {
        println!(
            "\nZOH at Ts = {} s:\nG(z) = {:?} / {:?}",
            d.ts, d.system.num, d.system.den
        );
        println!(
            "Φ = {:?}\nΓ = {:?}\nC = {:?}",
            d.system.a, d.system.b, d.system.c
        );
    }
    Ok(())
}
