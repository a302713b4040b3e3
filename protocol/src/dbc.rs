//! `torus.dbc` generated from the catalogue, so the bus can be decoded by any DBC tool.
//! Regenerate with `torus can dbc > protocol/torus.dbc`; a test keeps the checked-in copy equal.

use std::fmt::Write as _;

use crate::can::{self, Command, FieldKind, frame_id, layout};
use crate::nodes::NodeIds;

/// Which node transmits each per-node message, given the addressed/sending node.
fn transmitter(ids: &NodeIds, node: u8, c: Command) -> String {
    let name = |id| ids.name_of(id).unwrap_or("Vector__XXX").to_string();
    match c {
        // Addressed to a driver: sent by that axis' controller.
        Command::DriveCommand => {
            let ctrl = if node == ids.ascension.driver {
                ids.ascension.controller
            } else {
                ids.declination.controller
            };
            name(ctrl)
        }
        // Addressed to a controller: sent by the bridge, a tool or the mount node.
        Command::Setpoint => name(ids.bridge),
        // Addressed to the mount node: sent by the bridge.
        Command::TelescopeGoto | Command::TelescopeTrack | Command::TelescopeCommand => {
            name(ids.bridge)
        }
        _ => name(node),
    }
}

fn value_table(c: Command, field: &str) -> Option<Vec<(u8, &'static str)>> {
    use can::*;
    fn table<T: Copy>(
        all: &[T],
        v: fn(T) -> u8,
        n: fn(T) -> &'static str,
    ) -> Vec<(u8, &'static str)> {
        all.iter().map(|x| (v(*x), n(*x))).collect()
    }
    Some(match (c, field) {
        (Command::MountCommand, "command") => {
            table(MountCommandKind::ALL, |x| x as u8, MountCommandKind::name)
        }
        (Command::Heartbeat, "role") => table(NodeRole::ALL, |x| x as u8, NodeRole::name),
        (Command::Heartbeat, "state") => table(NodeState::ALL, |x| x as u8, NodeState::name),
        (Command::Fault, "code") => table(FaultCode::ALL, |x| x as u8, FaultCode::name),
        (Command::DriveStatus, "state") => table(DriveState::ALL, |x| x as u8, DriveState::name),
        (Command::Setpoint | Command::AxisStatus, "mode") => {
            table(SetpointMode::ALL, |x| x as u8, SetpointMode::name)
        }
        (Command::AxisStatus, "state") => table(AxisState::ALL, |x| x as u8, AxisState::name),
        (Command::TelescopeTrack | Command::TelescopeStatus, "mode" | "track") => {
            table(TrackMode::ALL, |x| x as u8, TrackMode::name)
        }
        (Command::TelescopeCommand, "command") => table(
            TelescopeCommandKind::ALL,
            |x| x as u8,
            TelescopeCommandKind::name,
        ),
        (Command::TelescopeStatus, "state") => {
            table(TelescopeState::ALL, |x| x as u8, TelescopeState::name)
        }
        (Command::TelescopeStatus, "pier_side") => {
            table(PierSideCode::ALL, |x| x as u8, PierSideCode::name)
        }
        (Command::TelescopeReply, "request") => {
            table(TelescopeRequest::ALL, |x| x as u8, TelescopeRequest::name)
        }
        (Command::TelescopeStatus | Command::TelescopeReply, "refusal") => {
            table(RefusalCode::ALL, |x| x as u8, RefusalCode::name)
        }
        _ => return None,
    })
}

fn messages(ids: &NodeIds) -> Vec<(u16, String, Command, String)> {
    let mut out = Vec::new();
    for c in Command::ALL.into_iter().filter(|c| c.is_broadcast()) {
        let tx = if c == Command::Sync {
            ids.name_of(ids.sync).unwrap_or("Vector__XXX")
        } else {
            "Vector__XXX"
        };
        out.push((frame_id(0, c), c.name().to_string(), c, tx.to_string()));
    }
    let per_node: [(u8, &[Command]); 8] = [
        (
            ids.ascension.encoder,
            &[Command::Heartbeat, Command::Fault, Command::EncoderSample],
        ),
        (
            ids.ascension.driver,
            &[
                Command::Heartbeat,
                Command::Fault,
                Command::DriveCommand,
                Command::DriveStatus,
            ],
        ),
        (
            ids.ascension.controller,
            &[
                Command::Heartbeat,
                Command::Fault,
                Command::Setpoint,
                Command::AxisStatus,
                Command::AxisTelemetry,
            ],
        ),
        (
            ids.declination.encoder,
            &[Command::Heartbeat, Command::Fault, Command::EncoderSample],
        ),
        (
            ids.declination.driver,
            &[
                Command::Heartbeat,
                Command::Fault,
                Command::DriveCommand,
                Command::DriveStatus,
            ],
        ),
        (
            ids.declination.controller,
            &[
                Command::Heartbeat,
                Command::Fault,
                Command::Setpoint,
                Command::AxisStatus,
                Command::AxisTelemetry,
            ],
        ),
        (ids.sync, &[Command::Heartbeat]),
        (
            ids.mount,
            &[
                Command::Heartbeat,
                Command::TelescopeGoto,
                Command::TelescopeTrack,
                Command::TelescopeCommand,
                Command::TelescopeStatus,
                Command::TelescopeTarget,
                Command::TelescopeReply,
            ],
        ),
    ];
    for (node, cmds) in per_node {
        let node_name = ids.name_of(node).unwrap_or("Node");
        for &c in cmds {
            out.push((
                frame_id(node, c),
                format!("{node_name}_{}", c.name()),
                c,
                transmitter(ids, node, c),
            ));
        }
    }
    for (node, name) in [(ids.bridge, "Bridge"), (ids.tool, "Tool")] {
        out.push((
            frame_id(node, Command::Heartbeat),
            format!("{name}_Heartbeat"),
            Command::Heartbeat,
            name.to_string(),
        ));
    }
    out.sort_by_key(|m| m.0);
    out
}

/// The DBC text for a node assignment.
pub fn generate(ids: &NodeIds) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "VERSION \"torus-protocol {}\"\n", can::VERSION);
    s.push_str("NS_ :\n    CM_\n    VAL_\n    SIG_VALTYPE_\n\nBS_:\n\n");
    let names: Vec<&str> = ids.named().into_iter().map(|(_, n)| n).collect();
    let _ = writeln!(s, "BU_: {}\n", names.join(" "));
    let msgs = messages(ids);
    for (id, name, c, tx) in &msgs {
        let _ = writeln!(s, "BO_ {id} {name}: {} {tx}", c.dlc());
        let mut bit = 0;
        for fl in layout(*c) {
            let size = fl.bytes() * 8;
            let signed = matches!(fl.kind, FieldKind::I16 | FieldKind::I32 | FieldKind::F32);
            // "0.1 s": a scaled integer field.
            let (factor, unit) = match fl.unit.split_once(' ') {
                Some((f, u)) if f.parse::<f64>().is_ok() => (f, u),
                _ => ("1", fl.unit),
            };
            let scale = factor.parse::<f64>().unwrap_or(1.0);
            let (min, max) = match fl.kind {
                FieldKind::U8 => (0.0, 255.0),
                FieldKind::U16 => (0.0, 65535.0 * scale),
                FieldKind::I16 => (-32768.0 * scale, 32767.0 * scale),
                FieldKind::U32 => (0.0, 4294967295.0),
                FieldKind::I32 if fl.unit == "Hz" => {
                    let limit = f64::from(can::DRIVE_LIMIT_HZ);
                    (-limit, limit)
                }
                FieldKind::I32 => (-2147483648.0, 2147483647.0),
                FieldKind::F32 => (-100000.0, 100000.0),
            };
            let unit = unit.replace('|', " or ");
            let _ = writeln!(
                s,
                " SG_ {} : {bit}|{size}@1{} ({factor},0) [{min}|{max}] \"{unit}\" Vector__XXX",
                fl.name,
                if signed { "-" } else { "+" }
            );
            bit += size;
        }
        s.push('\n');
    }
    for (id, _, c, _) in &msgs {
        let _ = writeln!(s, "CM_ BO_ {id} \"{}\";", comment(*c));
    }
    s.push('\n');
    for (id, _, c, _) in &msgs {
        for fl in layout(*c).iter().filter(|f| f.kind == FieldKind::F32) {
            let _ = writeln!(s, "SIG_VALTYPE_ {id} {} : 1;", fl.name);
        }
    }
    s.push('\n');
    for (id, _, c, _) in &msgs {
        for fl in layout(*c) {
            if let Some(t) = value_table(*c, fl.name) {
                let entries: Vec<String> = t.iter().map(|(v, n)| format!("{v} \"{n}\"")).collect();
                let _ = writeln!(s, "VAL_ {id} {} {} ;", fl.name, entries.join(" "));
            }
        }
    }
    s
}

fn comment(c: Command) -> &'static str {
    match c {
        Command::EStop => {
            "Emergency stop: every driver zeroes its output and latches a fault until cleared"
        }
        Command::Sync => "Control-cycle tick (10 ms): encoders sample, controllers run once",
        Command::MountCommand => {
            "Stop, clear faults, enable or disable the axes in the mask (bit0 ascension, bit1 declination)"
        }
        Command::Heartbeat => "Node alive, every 100 ms: role, NMT-like state, fault bits",
        Command::Fault => "Emergency report, sent once when the node faults",
        Command::EncoderSample => "Encoder counts sampled on SYNC seq (101600 counts/rev)",
        Command::DriveCommand => {
            "PWM frequency for the addressed drive, valid for SYNC cycle seq only"
        }
        Command::DriveStatus => "Drive state and the command that reached the drive in cycle seq",
        Command::Setpoint => "Setpoint for the addressed axis controller",
        Command::AxisStatus => "Axis-controller mode, state, fault bits and setpoint",
        Command::AxisTelemetry => "Axis position and velocity as the controller measures them",
        Command::TelescopeGoto => "Slew to this ICRS place (RA h, Dec deg), then track it",
        Command::TelescopeTrack => {
            "Tracking rate: off, sidereal, lunar, solar or custom (RA, Dec arcsec/s)"
        }
        Command::TelescopeCommand => "Stop, park or unpark the telescope",
        Command::TelescopeStatus => {
            "Telescope state, pier side, tracking, last refusal, slew time left, following error"
        }
        Command::TelescopeTarget => "The mount node's current target (ICRS RA h, Dec deg)",
        Command::TelescopeReply => "Verdict on each telescope command, in the order received",
    }
}
