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

    /// `(id, name)` of every node, names as used in the DBC.
    pub fn named(&self) -> Vec<(u8, &'static str)> {
        vec![
            (self.ascension.encoder, "AscEncoder"),
            (self.ascension.driver, "AscDriver"),
            (self.ascension.controller, "AscController"),
            (self.declination.encoder, "DecEncoder"),
            (self.declination.driver, "DecDriver"),
            (self.declination.controller, "DecController"),
            (self.sync, "Sync"),
            (self.bridge, "Bridge"),
            (self.tool, "Tool"),
            (self.mount, "Mount"),
        ]
    }

    /// Every id in 1..=63 and no two alike.
    pub fn validate(&self) -> Result<(), String> {
        let named = self.named();
        for (i, (id, name)) in named.iter().enumerate() {
            if *id == 0 || *id > crate::can::MAX_NODE {
                return Err(format!(
                    "{name} has id {id}: node ids are 1..=63 (0 is broadcast)"
                ));
            }
            if let Some((_, other)) = named[..i].iter().find(|(o, _)| o == id) {
                return Err(format!("{name} and {other} share node id {id}"));
            }
        }
        Ok(())
    }

    pub fn name_of(&self, id: u8) -> Option<&'static str> {
        self.named()
            .into_iter()
            .find(|(i, _)| *i == id)
            .map(|(_, n)| n)
    }
}
