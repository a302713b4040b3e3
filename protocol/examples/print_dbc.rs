//! Print the DBC for the default node assignment (same as `torus can dbc`).
fn main() {
    print!(
        "{}",
        torus_protocol::dbc::generate(&torus_protocol::nodes::NodeIds::default())
    );
}
