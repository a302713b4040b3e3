//! `torus.dbc` generated from the catalogue, so the bus can be decoded by any DBC tool.
//! Regenerate with `torus can dbc > protocol/torus.dbc`; a test keeps the checked-in copy equal.

use std::fmt::Write as _;

use crate::can::{self, Carriers, Command, FieldKind, Sender, frame_id, layout};
use crate::nodes::NodeIds;

/// The node ids a message exists at.
fn carriers(ids: &NodeIds, c: Carriers) -> Vec<u8> {
    let axes = [ids.ascension, ids.declination];
    match c {
        Carriers::Broadcast => vec![can::BROADCAST],
        Carriers::Every => ids.table().iter().map(|(id, ..)| *id).collect(),
        Carriers::AxisNodes => axes
            .iter()
            .flat_map(|a| [a.encoder, a.driver, a.controller])
            .collect(),
        Carriers::Encoders => axes.iter().map(|a| a.encoder).collect(),
        Carriers::Drivers => axes.iter().map(|a| a.driver).collect(),
        Carriers::Controllers => axes.iter().map(|a| a.controller).collect(),
        Carriers::Telescope => vec![ids.mount],
    }
}

/// Who transmits message `c` at node `node`.
fn transmitter(ids: &NodeIds, node: u8, c: Command) -> String {
    let sender = match c.sender() {
        Sender::Anyone => None,
        Sender::SyncNode => Some(ids.sync),
        Sender::Itself => Some(node),
        Sender::AxisController => ids.axis_of_driver(node).map(|a| ids.axis(a).controller),
        Sender::Bridge => Some(ids.bridge),
    };
    sender
        .and_then(|id| ids.name_of(id))
        .unwrap_or("Vector__XXX")
        .to_string()
}

/// Every frame of the catalogue at this node assignment: (id, DBC name, command, transmitter),
/// by id.
fn messages(ids: &NodeIds) -> Vec<(u16, String, Command, String)> {
    let mut out = Vec::new();
    for c in Command::ALL {
        for node in carriers(ids, c.carriers()) {
            let name = if c.is_broadcast() {
                c.name().to_string()
            } else {
                format!("{}_{}", ids.name_of(node).unwrap_or("Node"), c.name())
            };
            out.push((frame_id(node, c), name, c, transmitter(ids, node, c)));
        }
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
        let _ = writeln!(s, "CM_ BO_ {id} \"{}\";", c.comment());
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
            if let Some(t) = c.value_table(fl.name) {
                let entries: Vec<String> = t.iter().map(|(v, n)| format!("{v} \"{n}\"")).collect();
                let _ = writeln!(s, "VAL_ {id} {} {} ;", fl.name, entries.join(" "));
            }
        }
    }
    s
}
