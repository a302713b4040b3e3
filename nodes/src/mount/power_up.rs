//! Power-up, as the mount comes up: the nodes start in any order and at any speed, and once an
//! axis's encoder is up, its controller operational (it hears SYNC, its encoder and its
//! driver) and its drive healthy and disabled, the mount enables that drive — once. A drive
//! that faults later stays down until an operator clears and enables it: recovery is never
//! automatic.

use torus_protocol::Message;
use torus_protocol::can::{AxisMask, DriveState, NodeState};
use torus_protocol::nodes::NodeIds;

#[derive(Debug, Clone, Copy, Default)]
struct AxisUp {
    encoder: bool,
    controller: bool,
    drive_disabled: bool,
    /// Enabled at power-up (or found enabled): nothing more to do for this axis.
    done: bool,
}

/// What the mount knows of each axis's nodes on the way up.
#[derive(Debug, Clone)]
pub struct PowerUp {
    ids: NodeIds,
    axes: [AxisUp; 2],
}

impl PowerUp {
    /// `enable`: whether to enable the drives at all (`mount.enable_at_power_up`).
    pub fn new(ids: NodeIds, enable: bool) -> Self {
        let axis = AxisUp {
            done: !enable,
            ..AxisUp::default()
        };
        Self {
            ids,
            axes: [axis; 2],
        }
    }

    /// Take note of `msg`; the axes to enable now, if any.
    pub fn heard(&mut self, msg: &Message) -> Option<AxisMask> {
        let (axis, up) = match *msg {
            Message::Heartbeat { node, state, .. } => {
                if let Some(k) = self.ids.axis_of_encoder(node) {
                    (k, Some((true, state == NodeState::Operational)))
                } else if let Some(k) = self.ids.axis_of_controller(node) {
                    (k, Some((false, state == NodeState::Operational)))
                } else {
                    return None;
                }
            }
            Message::DriveStatus {
                node,
                state,
                faults,
                ..
            } => {
                let k = self.ids.axis_of_driver(node)?;
                let a = &mut self.axes[usize::from(k)];
                a.drive_disabled = state == DriveState::Disabled && faults == 0;
                // Someone enabled it already: not ours to do.
                if matches!(state, DriveState::Ready | DriveState::Enabled) {
                    a.done = true;
                }
                (k, None)
            }
            _ => return None,
        };
        let a = &mut self.axes[usize::from(axis)];
        match up {
            Some((true, ok)) => a.encoder = ok,
            Some((false, ok)) => a.controller = ok,
            None => {}
        }
        if a.done || !(a.encoder && a.controller && a.drive_disabled) {
            return None;
        }
        a.done = true;
        tracing::info!(
            axis,
            "power-up: the axis's encoder, controller and drive are up; enabling the drive"
        );
        AxisMask::only(axis)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use torus_protocol::can::NodeRole;

    fn heartbeat(node: u8, role: NodeRole, state: NodeState) -> Message {
        Message::Heartbeat {
            node,
            role,
            state,
            errors: 0,
            counter: 1,
        }
    }

    fn drive(node: u8, state: DriveState) -> Message {
        Message::DriveStatus {
            node,
            state,
            faults: 0,
            seq: 1,
            applied_hz: 0,
        }
    }

    #[test]
    fn each_axis_is_enabled_once_when_its_three_nodes_are_up_in_any_order() {
        let ids = NodeIds::default();
        let a = ids.ascension;
        let d = ids.declination;
        let mut p = PowerUp::new(ids, true);
        // Declination's drive first, then its controller still waiting for its peers.
        assert_eq!(p.heard(&drive(d.driver, DriveState::Disabled)), None);
        let waiting = heartbeat(
            d.controller,
            NodeRole::AxisController,
            NodeState::PreOperational,
        );
        assert_eq!(p.heard(&waiting), None);
        assert_eq!(
            p.heard(&heartbeat(
                d.encoder,
                NodeRole::Encoder,
                NodeState::Operational
            )),
            None
        );
        let ready = heartbeat(
            d.controller,
            NodeRole::AxisController,
            NodeState::Operational,
        );
        assert_eq!(p.heard(&ready), AxisMask::only(1));
        // Once: later frames change nothing.
        assert_eq!(p.heard(&ready), None);
        assert_eq!(p.heard(&drive(d.driver, DriveState::Disabled)), None);
        // Ascension, its controller up before its encoder.
        assert_eq!(
            p.heard(&heartbeat(
                a.controller,
                NodeRole::AxisController,
                NodeState::Operational
            )),
            None
        );
        assert_eq!(p.heard(&drive(a.driver, DriveState::Disabled)), None);
        assert_eq!(
            p.heard(&heartbeat(
                a.encoder,
                NodeRole::Encoder,
                NodeState::Operational
            )),
            AxisMask::only(0)
        );
    }

    #[test]
    fn a_faulted_or_already_enabled_drive_and_a_mount_told_not_to_are_left_alone() {
        let ids = NodeIds::default();
        let a = ids.ascension;
        let up = |p: &mut PowerUp| {
            p.heard(&heartbeat(
                a.encoder,
                NodeRole::Encoder,
                NodeState::Operational,
            ));
            p.heard(&heartbeat(
                a.controller,
                NodeRole::AxisController,
                NodeState::Operational,
            ))
        };
        let mut p = PowerUp::new(ids, true);
        p.heard(&drive(a.driver, DriveState::Fault));
        assert_eq!(up(&mut p), None, "a faulted drive waits for an operator");
        let mut p = PowerUp::new(ids, true);
        p.heard(&drive(a.driver, DriveState::Ready));
        p.heard(&drive(a.driver, DriveState::Disabled));
        assert_eq!(
            up(&mut p),
            None,
            "enabled by someone else, then disabled: theirs"
        );
        let mut p = PowerUp::new(ids, false);
        p.heard(&drive(a.driver, DriveState::Disabled));
        assert_eq!(up(&mut p), None);
    }
}
