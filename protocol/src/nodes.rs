//! Node ids on the mount's bus. Deployments may renumber them in `config/torus.toml`; the
//! shipped DBC documents this default assignment.

use serde::{Deserialize, Serialize};

/// The three nodes of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisNodes {
    pub encoder: u8,
    pub driver: u8,
    pub controller: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeIds {
    pub ascension: AxisNodes,
    pub declination: AxisNodes,
    pub sync: u8,
    pub bridge: u8,
    /// Command-line tools (`torus can send`, tests) when they put frames on the bus.
    pub tool: u8,
    /// The mount coordinator (`torus node mount`): targets → axis setpoints.
    pub mount: u8,
}

impl Default for NodeIds {
    fn default() -> Self {
        Self {
            ascension: AxisNodes {
                encoder: 1,
                driver: 2,
                controller: 3,
            },
            declination: AxisNodes {
                encoder: 4,
                driver: 5,
                controller: 6,
            },
            sync: 7,
            bridge: 8,
            tool: 9,
            mount: 10,
        }
    }
}

impl NodeIds {
    /// Nodes of axis `index` (0 ascension, 1 declination; anything else is declination's).
    pub fn axis(&self, index: u8) -> AxisNodes {
        if index == 0 {
            self.ascension
        } else {
            self.declination
        }
    }

    /// Every node: its id, its DBC name and its name in the Zenoh key space.
    pub fn table(&self) -> [(u8, &'static str, &'static str); 10] {
        [
            (self.ascension.encoder, "AscEncoder", "ascension-encoder"),
            (self.ascension.driver, "AscDriver", "ascension-driver"),
            (
                self.ascension.controller,
                "AscController",
                "ascension-controller",
            ),
            (
                self.declination.encoder,
                "DecEncoder",
                "declination-encoder",
            ),
            (self.declination.driver, "DecDriver", "declination-driver"),
            (
                self.declination.controller,
                "DecController",
                "declination-controller",
            ),
            (self.sync, "Sync", "sync"),
            (self.bridge, "Bridge", "bridge"),
            (self.tool, "Tool", "tool"),
            (self.mount, "Mount", "mount"),
        ]
    }

    /// `(id, name)` of every node, names as used in the DBC.
    pub fn named(&self) -> Vec<(u8, &'static str)> {
        self.table()
            .into_iter()
            .map(|(id, dbc, _)| (id, dbc))
            .collect()
    }

    /// The node's name in the key space (`ascension-encoder`, `sync`, …; `node-N` if unknown).
    pub fn key_name(&self, id: u8) -> String {
        self.table()
            .into_iter()
            .find(|(i, ..)| *i == id)
            .map_or_else(|| format!("node-{id}"), |(.., key)| key.to_string())
    }

    /// The axis (0 ascension, 1 declination) whose node `pick` is `id`.
    fn axis_where(&self, id: u8, pick: fn(&AxisNodes) -> u8) -> Option<u8> {
        [self.ascension, self.declination]
            .iter()
            .position(|a| pick(a) == id)
            .map(|i| i as u8)
    }

    /// The axis whose controller is `id`.
    pub fn axis_of_controller(&self, id: u8) -> Option<u8> {
        self.axis_where(id, |a| a.controller)
    }

    /// The axis whose driver is `id`.
    pub fn axis_of_driver(&self, id: u8) -> Option<u8> {
        self.axis_where(id, |a| a.driver)
    }

    /// The axis whose encoder is `id`.
    pub fn axis_of_encoder(&self, id: u8) -> Option<u8> {
        self.axis_where(id, |a| a.encoder)
    }

    /// Every id in 1..=47 and no two alike.
    pub fn validate(&self) -> Result<(), String> {
        let named = self.named();
        for (i, (id, name)) in named.iter().enumerate() {
            if *id == 0 || *id > crate::can::MAX_NODE {
                return Err(format!(
                    "{name} has id {id}: node ids are 1..=47 (0 is broadcast, 48–63 address the telescope frames)"
                ));
            }
            if let Some((_, other)) = named[..i].iter().find(|(o, _)| o == id) {
                return Err(format!("{name} and {other} share node id {id}"));
            }
        }
        Ok(())
    }

    pub fn name_of(&self, id: u8) -> Option<&'static str> {
        self.table()
            .into_iter()
            .find(|(i, ..)| *i == id)
            .map(|(_, dbc, _)| dbc)
    }

    /// Who sent a frame of node `id`, for people: its name, `broadcast` for node 0, `?` for
    /// an id no node of this set has.
    pub fn sender_label(&self, id: u8) -> &'static str {
        self.name_of(id).unwrap_or(if id == crate::can::BROADCAST {
            "broadcast"
        } else {
            "?"
        })
    }

    /// Who sent `frame`, for people: [`Self::sender_label`] of its node, or `telescope` for a
    /// frame of the telescope block (the mount node's, or a client's to it).
    pub fn frame_sender(&self, frame: &crate::RawFrame) -> &'static str {
        if frame.is_telescope() {
            "telescope"
        } else {
            self.sender_label(frame.node())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_axes_by_id() {
        let ids = NodeIds::default();
        assert_eq!(ids.name_of(5), Some("DecDriver"));
        assert_eq!(ids.key_name(5), "declination-driver");
        assert_eq!(ids.key_name(10), "mount");
        assert_eq!(ids.key_name(42), "node-42");
        assert_eq!(ids.axis_of_controller(3), Some(0));
        assert_eq!(ids.axis_of_controller(6), Some(1));
        assert_eq!(ids.axis_of_controller(5), None);
        assert_eq!(ids.axis_of_driver(5), Some(1));
        assert_eq!(ids.axis_of_encoder(1), Some(0));
        assert!(ids.validate().is_ok());
    }
}
