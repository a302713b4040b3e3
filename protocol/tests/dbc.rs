//! The checked-in DBC equals the generated one, and a DBC parser reads it back with the
//! catalogue's ids, lengths and layouts.

use torus_protocol::can::{Command, layout};
use torus_protocol::dbc;
use torus_protocol::nodes::NodeIds;

const CHECKED_IN: &str = include_str!("../torus.dbc");

#[test]
fn checked_in_dbc_is_up_to_date() {
    let generated = dbc::generate(&NodeIds::default());
    assert!(
        generated == CHECKED_IN,
        "protocol/torus.dbc is stale: regenerate with `cargo run -- can dbc > protocol/torus.dbc`"
    );
}

#[test]
fn dbc_parses_and_matches_the_catalogue() {
    let parsed = can_dbc::Dbc::try_from(CHECKED_IN).expect("can-dbc parses torus.dbc");
    assert!(
        parsed.messages.len() >= 30,
        "{} messages",
        parsed.messages.len()
    );
    for m in &parsed.messages {
        let id = match m.id {
            can_dbc::MessageId::Standard(id) => id,
            other => panic!("extended id {other:?}"),
        };
        let number = if id >= torus_protocol::can::TELESCOPE_BASE {
            id
        } else {
            id & 0x1F
        };
        let command = Command::from_number(number).expect("known command");
        assert_eq!(m.size as usize, command.dlc(), "{}", m.name);
        let fields = layout(command);
        assert_eq!(m.signals.len(), fields.len(), "{}", m.name);
        let mut bit = 0;
        for (s, f) in m.signals.iter().zip(fields) {
            assert_eq!(s.name, f.name);
            assert_eq!(s.start_bit, bit, "{}.{}", m.name, s.name);
            assert_eq!(s.size as usize, f.bytes() * 8);
            bit += s.size;
        }
    }
}
