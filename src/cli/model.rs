//! `torus model`: an axis model as transfer function and state space.

use clap::Args;
use torus::config::TorusConfig;
use torus_control::axis::{Axis, LoopKind};
use torus_control::build::complex_pairs;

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
    num: Vec<f64>,
    den: Vec<f64>,
    a: Vec<Vec<f64>>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: f64,
    state_order: String,
    poles: Vec<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    discrete: Option<DiscreteModel>,
}

/// The zero-order-hold discretisation at the control period.
#[derive(serde::Serialize)]
struct DiscreteModel {
    ts: f64,
    method: &'static str,
    num: Vec<f64>,
    den: Vec<f64>,
    a: Vec<Vec<f64>>,
    b: Vec<f64>,
    c: Vec<f64>,
    d: f64,
    poles: Vec<[f64; 2]>,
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
            a: matrix_rows(&dz.a),
            b: dz.b.iter().copied().collect(),
            c: dz.c.iter().copied().collect(),
            d: dz.d,
            poles: complex_pairs(&gz.poles()),
            num: gz.num,
            den: gz.den,
        })
    } else {
        None
    };
    let out = ModelReport {
        axis,
        lp,
        input: "drive frequency, Hz",
        output: lp.unit(),
        num: g.num.clone(),
        den: g.den.clone(),
        a: matrix_rows(&ss.a),
        b: ss.b.iter().copied().collect(),
        c: ss.c.iter().copied().collect(),
        d: ss.d,
        state_order: format!(
            "MATLAB tf2ss (controllable canonical, highest derivative first): x = {states}"
        ),
        poles: complex_pairs(&g.poles()),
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
        out.a, out.b, out.c, out.d
    );
    if let Some(d) = &out.discrete {
        println!(
            "\nZOH at Ts = {} s:\nG(z) = {:?} / {:?}",
            d.ts, d.num, d.den
        );
        println!("Φ = {:?}\nΓ = {:?}\nC = {:?}", d.a, d.b, d.c);
    }
    Ok(())
}
