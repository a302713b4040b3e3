//! `torus kinematics`: the paper's direct and inverse kinematics.

use clap::{Args, Subcommand};
use torus_config::TorusConfig;

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus kinematics forward --theta1 -90 --theta2 180 --json   # park: tube on the polar axis\n  \
    torus kinematics inverse --x -0.65 --y 0.4857 --z 0.8210 --json\n\n\
    θ1 turns about the polar axis, θ2 about the declination axis from the polar axis; \
    X east, Y north, Z up, metres, origin where the axes meet. Links from [mount.geometry].")]
pub(crate) struct KinematicsArgs {
    #[command(subcommand)]
    command: KinematicsCommand,
    /// Machine-readable output.
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
pub(crate) enum KinematicsCommand {
    /// Joint angles → tube front end (X, Y, Z).
    Forward {
        #[arg(long, allow_hyphen_values = true)]
        theta1: f64,
        #[arg(long, allow_hyphen_values = true)]
        theta2: f64,
    },
    /// Tube front end → joint angles (both solutions; --branch picks the one shown first).
    Inverse {
        #[arg(long, allow_hyphen_values = true)]
        x: f64,
        #[arg(long, allow_hyphen_values = true)]
        y: f64,
        #[arg(long, allow_hyphen_values = true)]
        z: f64,
        /// positive: the paper's root, θ2 in [0°, 180°]; negative: θ2 in [−180°, 0°].
        #[arg(long, value_enum, default_value = "positive")]
        branch: torus_control::kinematics::Branch,
    },
}

/// `torus kinematics forward|inverse`.
pub(crate) fn run(cfg: &TorusConfig, a: KinematicsArgs) -> anyhow::Result<()> {
    match a.command {
        KinematicsCommand::Forward { theta1, theta2 } => {
            torus::telescope::forward(cfg, theta1, theta2, a.json)
        }
        KinematicsCommand::Inverse { x, y, z, branch } => {
            torus::telescope::inverse(cfg, [x, y, z], branch, a.json)
        }
    }
}
