//! `torus model`: an axis model as transfer function and state space.

use clap::Args;
use serde_json::json;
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

pub(crate) fn model(cfg: &TorusConfig, a: &ModelArgs) -> anyhow::Result<()> {
    let axis: Axis = a.axis;
    let lp: LoopKind = a.lp;
    let g = cfg.axis(axis).model.loop_tf(lp);
    let ss = g.to_state_space();
    let states = match lp {
        LoopKind::Velocity => "[ẏ/K, y/K]",
        LoopKind::Position => "[ÿ/K, ẏ/K, y/K]",
    };
    let mut out = json!({
        "axis": axis, "loop": lp, "input": "drive frequency, Hz", "output": lp.unit(),
        "num": g.num, "den": g.den,
        "a": matrix_rows(&ss.a), "b": ss.b.iter().collect::<Vec<_>>(), "c": ss.c.iter().collect::<Vec<_>>(), "d": ss.d,
        "state_order": format!("MATLAB tf2ss (controllable canonical, highest derivative first): x = {states}"),
        "poles": complex_pairs(&g.poles()),
    });
    if a.discrete {
        let ts = cfg.control.period_s;
        let dz = ss.discretise_zoh(ts)?;
        let gz = dz.transfer_function()?;
        out["discrete"] = json!({
            "ts": ts, "method": "zoh",
            "num": gz.num, "den": gz.den,
            "a": matrix_rows(&dz.a), "b": dz.b.iter().collect::<Vec<_>>(), "c": dz.c.iter().collect::<Vec<_>>(), "d": dz.d,
            "poles": complex_pairs(&gz.poles()),
        });
    }
    if a.json {
        return print_json(&out);
    }
    println!(
        "{axis} {lp}: G(s) = {:?} / {:?}   (Hz → {})",
        g.num,
        g.den,
        lp.unit()
    );
    println!(
        "state order: {}",
        out["state_order"].as_str().unwrap_or_default()
    );
    println!(
        "A = {:?}\nB = {:?}\nC = {:?}\nD = {}",
        matrix_rows(&ss.a),
        ss.b.as_slice(),
        ss.c.iter().collect::<Vec<_>>(),
        ss.d
    );
    if let Some(d) = out.get("discrete") {
        println!(
            "\nZOH at Ts = {} s:\nG(z) = {} / {}",
            d["ts"], d["num"], d["den"]
        );
        println!("Φ = {}\nΓ = {}\nC = {}", d["a"], d["b"], d["c"]);
    }
    Ok(())
}
