//! `torus can`: tools on a CAN interface.

use anyhow::Context;
use clap::{Args, Subcommand, ValueEnum};
use serde_json::json;
use torus_config::TorusConfig;
use torus_control::axis::Axis;
use torus_nodes::bus::{BusError, CanBus};
use torus_nodes::node::Port;
use torus_nodes::runtime::shutdown_signal;
use torus_protocol::can::{MountCommandKind, SetpointMode};
use torus_protocol::{Message, RawFrame};

use super::{open_bus, runtime};

#[derive(Args)]
pub(crate) struct CanArgs {
    #[command(subcommand)]
    command: CanCommand,
}

#[derive(Subcommand)]
pub(crate) enum CanCommand {
    /// Decode live frames with the catalogue (like candump with the DBC).
    Dump {
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
        /// Stop after N frames.
        #[arg(long, value_name = "N")]
        count: Option<u64>,
        #[arg(long)]
        json: bool,
    },
    /// Print the DBC of the configured node ids (`torus can dbc > protocol/torus.dbc`).
    Dbc,
    /// Send a mount command: stop, clear, enable or disable.
    Command {
        #[arg(value_enum)]
        command: MountCommandKind,
        #[arg(long, value_enum, default_value = "both")]
        axes: AxesArg,
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
    },
    /// Send a setpoint to an axis controller.
    Setpoint {
        #[arg(long, value_enum)]
        axis: Axis,
        #[arg(long, value_enum)]
        mode: SetpointMode,
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        value: f64,
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
    },
    /// Broadcast an emergency stop (latched by every driver and controller until cleared).
    Estop {
        #[arg(long, value_name = "IFACE")]
        can: Option<String>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum AxesArg {
    Ascension,
    Declination,
    Both,
}

/// `torus can dump|dbc|command|setpoint|estop`.
pub(crate) fn run(cfg: &TorusConfig, a: CanArgs) -> anyhow::Result<()> {
    use torus_protocol::can::AxisMask;
    let iface = |o: Option<String>| o.unwrap_or_else(|| cfg.bus.interface.clone());
    let rt = runtime()?;
    match a.command {
        CanCommand::Dump { can, count, json } => {
            rt.block_on(can_dump(cfg, &iface(can), count, json))
        }
        CanCommand::Dbc => {
            print!("{}", torus_protocol::dbc::generate(&cfg.bus.nodes));
            Ok(())
        }
        CanCommand::Command { command, axes, can } => {
            let axes = match axes {
                AxesArg::Ascension => AxisMask::ASCENSION,
                AxesArg::Declination => AxisMask::DECLINATION,
                AxesArg::Both => AxisMask::BOTH,
            };
            let m = Message::MountCommand { command, axes };
            rt.block_on(can_send(cfg, &iface(can), m))
        }
        CanCommand::Setpoint {
            axis,
            mode,
            value,
            can,
        } => {
            let node = cfg.bus.nodes.axis(axis.index()).controller;
            cfg.axis_limits(axis)
                .check(mode, value)
                .map_err(anyhow::Error::msg)?;
            let m = Message::Setpoint {
                node,
                mode,
                seq: 1,
                value: value as f32,
            };
            rt.block_on(can_send(cfg, &iface(can), m))
        }
        CanCommand::Estop { can } => {
            let m = Message::EStop {
                source: cfg.bus.nodes.tool,
            };
            rt.block_on(can_send(cfg, &iface(can), m))
        }
    }
}

/// `torus can dump`: decode live frames with the catalogue, like candump with the DBC.
async fn can_dump(
    cfg: &TorusConfig,
    iface: &str,
    count: Option<u64>,
    json_out: bool,
) -> anyhow::Result<()> {
    let mut bus = open_bus(iface)?;
    // On stderr, so that a script (or a test) knows nothing sent from now on is missed.
    eprintln!("listening on {iface} (Ctrl-C stops)");
    let mut n = 0u64;
    let start = tokio::time::Instant::now();
    let names = cfg.bus.nodes;
    loop {
        if count.is_some_and(|c| n >= c) {
            return Ok(());
        }
        let frame = tokio::select! {
            f = bus.recv() => f,
            _ = shutdown_signal() => return Ok(()),
        };
        let t = start.elapsed().as_secs_f64();
        match frame {
            Ok(f) => {
                n += 1;
                let decoded = Message::decode(&f);
                let who = names.frame_sender(&f);
                if json_out {
                    let v = match &decoded {
                        Ok(m) => {
                            json!({"t": t, "id": f.id, "data": f.data(), "node": who, "message": format!("{m:?}")})
                        }
                        Err(e) => {
                            json!({"t": t, "id": f.id, "data": f.data(), "node": who, "error": e.to_string()})
                        }
                    };
                    println!("{v}");
                } else {
                    match decoded {
                        Ok(m) => println!("{t:>10.4}  {f:<32} {who:<14} {m:?}"),
                        Err(e) => println!("{t:>10.4}  {f:<32} {who:<14} INVALID: {e}"),
                    }
                }
            }
            Err(BusError::Foreign(what)) => println!("{t:>10.4}  (not ours) {what}"),
            Err(e) => return Err(e.into()),
        }
    }
}

/// `torus can command|setpoint|estop`: put one operator frame on the bus.
async fn can_send(cfg: &TorusConfig, iface: &str, msg: Message) -> anyhow::Result<()> {
    let frame: RawFrame = msg.encode().context("refusing to send")?;
    let mut port = Port::new(open_bus(iface)?, cfg.bus.nodes.tool);
    port.bus
        .send(frame)
        .await
        .with_context(|| format!("sending on {iface}"))?;
    println!("sent {frame}  {msg:?}");
    Ok(())
}
