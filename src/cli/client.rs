//! `torus client`: a remote client of the mount over Zenoh.

use anyhow::bail;
use clap::{Args, Subcommand};
use torus_config::TorusConfig;
use torus_control::axis::Axis;
use torus_protocol::can::{SetpointMode, TrackMode};
use torus_protocol::telescope::TelescopeCommand;

use super::{network_runtime, print_json};

#[derive(Args)]
#[command(after_help = "Examples:\n  \
    torus sim --duration 600 &                                  # the stack, with the bridge on loopback\n  \
    torus client watch --connect tcp/127.0.0.1:7447\n  \
    torus client setpoint --axis ascension --mode position --value 45 --connect tcp/127.0.0.1:7447\n  \
    torus client command enable --connect tcp/observatory:7447 --user operator --password …\n  \
    torus client status --connect tcp/127.0.0.1:7447 --json\n  \
    torus client unpark --connect tcp/127.0.0.1:7447\n  \
    torus client goto --ra 5.9195 --dec 7.4071 --connect tcp/127.0.0.1:7447   # Betelgeuse\n  \
    torus client track lunar --connect tcp/127.0.0.1:7447\n  \
    torus client sync --ra 5.9212 --dec 7.4102 --connect tcp/127.0.0.1:7447   # a plate solve
  \
    torus client park --connect tcp/127.0.0.1:7447")]
pub(crate) struct ClientArgs {
    #[command(subcommand)]
    command: ClientCommand,
    /// Zenoh endpoint of the bridge or router (repeatable, or comma-separated).
    #[arg(long, global = true, value_name = "ENDPOINT")]
    connect: Vec<String>,
    /// Key prefix [default: bridge.prefix].
    #[arg(long, global = true)]
    prefix: Option<String>,
    #[command(flatten)]
    login: super::login::ZenohLogin,
    #[arg(long, global = true)]
    json: bool,
}

#[derive(Subcommand)]
pub(crate) enum ClientCommand {
    /// Live axis state (position, velocity, drive command, state) and which nodes are alive.
    Watch {
        /// Stop after N state messages.
        #[arg(long)]
        count: Option<u64>,
    },
    /// One setpoint for one axis; prints whether the bridge accepted it, or why not.
    Setpoint {
        #[arg(long, value_enum)]
        axis: Axis,
        #[arg(long, value_enum)]
        mode: SetpointMode,
        /// deg/s (velocity) or deg (position).
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        value: f64,
    },
    /// stop | clear | enable | disable | estop, for both axes unless --axis.
    Command {
        name: String,
        #[arg(long, value_enum)]
        axis: Option<Axis>,
    },
    /// The bridge's configuration, models, gains and status (its queryables).
    Status,
    /// Slew to an ICRS place (J2000 RA hours, Dec degrees), then track it.
    Goto {
        #[arg(long)]
        ra: f64,
        #[arg(long, allow_negative_numbers = true)]
        dec: f64,
    },
    /// Tracking rate: sidereal, lunar, solar, king, off, or custom with --ra-rate/--dec-rate
    /// (″/s). For offsets on top of a rate (comets), `set ra-rate-offset|dec-rate-offset`.
    Track {
        #[arg(value_enum)]
        mode: TrackMode,
        /// Custom RA rate, arcsec/s (15.041067 = sidereal).
        #[arg(long, allow_negative_numbers = true, default_value_t = 15.041067)]
        ra_rate: f64,
        /// Custom Dec rate, arcsec/s.
        #[arg(long, allow_negative_numbers = true, default_value_t = 0.0)]
        dec_rate: f64,
    },
    /// Slew to the park position (the configured one, or the last `set-park`) and stay there.
    Park,
    /// Leave park (required before a GOTO).
    Unpark,
    /// Abort every motion (slew, tracking, guide pulses, manual moves); the axes hold where
    /// they are.
    Stop,
    /// A guide pulse while tracking: north/south move Dec, east/west RA, at the guide rate
    /// (`mount.guide_rate_sidereal`, 0.5× sidereal by default: 7.5″/s).
    Guide {
        #[arg(value_enum)]
        direction: torus_protocol::can::GuideDirection,
        /// Pulse length, ms (1..=60000).
        ms: u32,
    },
    /// Manual motion (a hand paddle): move an axis at RATE deg/s (positive = RA or Dec
    /// increasing) on top of tracking until `move AXIS 0`; tracking resumes from where it
    /// stops. |RATE| from the guide rate (0.0021°/s) to the slew velocity; the axis stops by
    /// itself at the edge of the working area.
    Move {
        #[arg(value_enum)]
        axis: torus_protocol::can::TelescopeAxis,
        #[arg(allow_negative_numbers = true)]
        rate: f64,
    },
    /// Slew to an altitude and azimuth (deg; azimuth north = 0°, east = 90°) and stop there.
    GotoAltaz {
        #[arg(long)]
        alt: f64,
        #[arg(long)]
        az: f64,
    },
    /// Which side of the pier a GOTO to this ICRS place now would put the tube on (nothing
    /// moves): "pier_side" in the answer, or why it cannot go there.
    Destination {
        #[arg(long)]
        ra: f64,
        #[arg(long, allow_negative_numbers = true)]
        dec: f64,
    },
    /// Make the current pose the park position.
    SetPark,
    /// Change a mount setting: latitude, longitude (deg, east +), elevation (m), utc-offset
    /// (s added to the mount's clock), guide-rate-ra, guide-rate-dec (″/s; RA in ″ of RA),
    /// ra-rate-offset, dec-rate-offset (″/s on top of the tracking rate: comets). Site, clock
    /// offset and guide rates persist in `mount.settings`.
    Set {
        #[arg(value_enum)]
        key: torus_protocol::can::SettingKey,
        #[arg(allow_negative_numbers = true)]
        value: f64,
    },
    /// The mount's settings, as it reports them.
    Settings,
    /// Slew to the home pose and stop: the pose the incremental encoders count from at
    /// power-up (the configured `mount.park`).
    Home,
    /// The telescope points at this ICRS place now (a plate solve): a pointing observation;
    /// the mount refits its model (one sync: an offset).
    Sync {
        #[arg(long)]
        ra: f64,
        #[arg(long, allow_negative_numbers = true)]
        dec: f64,
    },
    /// Forget the pointing model and its observations.
    ClearModel,
    /// Simulated telescope only: plate-solve where the tube truly points (ICRS, with the
    /// simulator's mechanical errors and ~1″ noise), as a camera and solver would.
    Solve {
        /// Then sync the mount on the solved place (GOTO, solve, sync: the NINA workflow).
        #[arg(long)]
        sync: bool,
    },
}

/// `torus client …`: a Zenoh session on the network runtime, one request, its verdict.
pub(crate) fn client(cfg: &TorusConfig, a: ClientArgs) -> anyhow::Result<()> {
    use torus_bridge::client as bridge_client;
    let o = a.login.link(
        bridge_client::endpoints(&a.connect),
        a.prefix.unwrap_or_else(|| cfg.bridge.prefix.clone()),
    )?;
    let rt = network_runtime()?;
    let out = match a.command {
        ClientCommand::Watch { count } => {
            return rt.block_on(torus::remote::client_watch(&o, a.json, count));
        }
        ClientCommand::Setpoint { axis, mode, value } => {
            rt.block_on(bridge_client::setpoint(&o, axis, mode, value))?
        }
        ClientCommand::Command { name, axis } => {
            let Some(command) = torus_bridge::parse_command(&name) else {
                bail!("unknown command {name:?}: stop, clear, enable, disable or estop");
            };
            let axes = match axis {
                None => 0b11,
                Some(Axis::Ascension) => 0b01,
                Some(Axis::Declination) => 0b10,
            };
            rt.block_on(bridge_client::command(&o, command, axes))?
        }
        ClientCommand::Status => rt.block_on(bridge_client::status(&o))?,
        ClientCommand::Goto { ra, dec } => {
            let m =
                torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::goto(ra, dec));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Track {
            mode,
            ra_rate,
            dec_rate,
        } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::track(
                mode, ra_rate, dec_rate,
            ));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Solve { sync } => {
            let solved = rt.block_on(bridge_client::solve(&o))?;
            let mut out = serde_json::json!({ "solve": solved });
            if sync {
                let m = torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::sync(
                    solved.ra_h,
                    solved.dec_deg,
                ));
                out["sync"] = rt.block_on(bridge_client::telescope(&o, m))?;
            }
            out
        }
        ClientCommand::Sync { ra, dec } => {
            let m =
                torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::sync(ra, dec));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Guide { direction, ms } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::guide(
                direction, ms,
            ));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Move { axis, rate } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::move_axis(
                axis, rate,
            ));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Set { key, value } => {
            let m =
                torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::set(key, value));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Settings => rt.block_on(bridge_client::settings(&o))?,
        ClientCommand::Destination { ra, dec } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::new(
                TelescopeCommand::destination(ra, dec),
            );
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::GotoAltaz { alt, az } => {
            let m = torus_protocol::remote::TelescopeCommandMsg::new(TelescopeCommand::goto_altaz(
                alt, az,
            ));
            rt.block_on(bridge_client::telescope(&o, m))?
        }
        ClientCommand::Park
        | ClientCommand::Unpark
        | ClientCommand::Stop
        | ClientCommand::ClearModel
        | ClientCommand::SetPark
        | ClientCommand::Home => {
            let r = match a.command {
                ClientCommand::Park => TelescopeCommand::Park,
                ClientCommand::Unpark => TelescopeCommand::Unpark,
                ClientCommand::ClearModel => TelescopeCommand::ClearModel,
                ClientCommand::SetPark => TelescopeCommand::SetPark,
                ClientCommand::Home => TelescopeCommand::Home,
                _ => TelescopeCommand::Stop,
            };
            let m = torus_protocol::remote::TelescopeCommandMsg::new(r);
            rt.block_on(bridge_client::telescope(&o, m))?
        }
    };
    if a.json {
        print_json(&out)?;
    } else {
        println!("{}", serde_json::to_string_pretty(&out)?);
    }
    // A solve-and-sync carries the sync's verdict.
    let verdict = out.get("sync").unwrap_or(&out);
    if verdict["verdict"] == "refused" {
        bail!(
            "refused: {}",
            verdict["reason"].as_str().unwrap_or_default()
        );
    }
    Ok(())
}
