//! What runs: the typed plan of the bus's node set — both axes' encoder, driver and controller
//! and the SYNC producer, with their timing, controllers and limits — built once from the
//! configuration (by the CLI, which owns the file) and launched here, the same plan either way:
//!
//! * one node per process on a real bus: [`NodePlan::run`] (`torus node encoder|driver|…`), its
//!   hardware from a [`Backend`] (the box's Linux devices, or a simulated plant in another
//!   process over the plant link);
//! * every node a task of one process: [`crate::system::RunningSystem`] (`torus sim`, the
//!   tests, the benches), on the in-memory hub or one SocketCAN socket per node.

use std::net::SocketAddr;
use std::time::Duration;

use tokio::sync::watch;
use torus_control::axis::Axis;
use torus_control::controller::Controller;
use torus_protocol::nodes::AxisNodes;

use crate::bus::{BusError, CanBus};
use crate::controller::{AxisControllerNode, AxisLimits, ControllerReport};
use crate::driver::{DriverNode, DriverReport};
use crate::encoder::{EncoderNode, EncoderReport};
use crate::hardware::{HwError, LinkDrive, LinkEncoder, PlantLink, SimDrive, SimEncoder};
use crate::linux::BoxDevices;
use crate::node::Timing;
use crate::plant::SharedPlant;
use crate::sync::{SyncMode, SyncNode, SyncReport};
use torus_control::friction::FrictionCompensation;

/// One axis' nodes.
pub struct AxisPlan {
    pub ids: AxisNodes,
    /// Run this axis' controller node (off for open-loop experiments, where a tool drives).
    pub run_controller: bool,
    pub velocity: Controller,
    pub position: Controller,
    pub limits: AxisLimits,
    /// Hz per deg/s that holds the axis at a rate (the model's DC gain inverted): a ramp's
    /// feed-forward.
    pub hz_per_deg_s: f64,
    /// Added to the position loop's command while it holds or follows a ramp (the dither).
    pub friction: FrictionCompensation,
}

/// Who sends SYNC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum SyncProducerRole {
    /// Its own process: `torus node sync`.
    Node,
    /// A task inside the ascension axis-controller process.
    AscensionController,
}

pub struct SyncPlan {
    pub id: u8,
    pub mode: SyncMode,
    pub producer: SyncProducerRole,
    /// Stop after this many cycles (scripted runs); `None` runs until stopped.
    pub max_cycles: Option<u32>,
}

/// The node set of the bus.
pub struct NodePlan {
    /// Real-time (`wall_clock`) or stepped supervision, matching `sync.mode`.
    pub timing: Timing,
    pub counts_per_rev: f64,
    /// Drive output clamp (Hz).
    pub limit_hz: i32,
    /// Largest believable encoder change in one period (counts); more is a fault.
    pub max_step_counts: i64,
    /// Index 0 = ascension, 1 = declination.
    pub axes: [AxisPlan; 2],
    pub sync: SyncPlan,
    /// The mount node, whose parked status locks the controllers' setpoints.
    pub mount_id: u8,
}

/// Where an encoder's or a drive's hardware is.
pub enum Backend {
    /// A simulated plant in this process.
    InProcess(SharedPlant),
    /// The simulated plant of `torus node plant`, over the plant link; `timeout` per request.
    PlantLink { addr: SocketAddr, timeout: Duration },
    /// The box's own devices; `key` names them in errors (e.g. `boxes.ra`).
    Devices { devices: BoxDevices, key: String },
}

/// One node of the plan, for a process of its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusNode {
    Encoder(Axis),
    Driver(Axis),
    /// The axis controller (and the SYNC producer with it, where the plan says so).
    Controller(Axis),
    Sync,
}

/// What a node counted, when it stopped (serialised as the node's own report).
#[derive(Debug, serde::Serialize)]
#[serde(untagged)]
#[allow(clippy::large_enum_variant)] // one report per process, at its exit
pub enum NodeReport {
    Encoder(EncoderReport),
    Driver(DriverReport),
    Controller {
        controller: ControllerReport,
        /// When the controller's process produced SYNC too.
        sync: Option<SyncReport>,
    },
    Sync(SyncReport),
}

#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("{what}: {source}")]
    Hardware {
        what: &'static str,
        #[source]
        source: HwError,
    },
    /// The plan does not allow it (the reason says which setting).
    #[error("{0}")]
    Refused(String),
}

/// Opens a new connection to the bus for one node.
pub type Attach<B> = std::sync::Arc<dyn Fn() -> Result<B, BusError> + Send + Sync>;

/// A stop signal every node task listens to.
#[derive(Clone)]
pub struct StopSignal(watch::Receiver<bool>);

impl StopSignal {
    pub fn pair() -> (watch::Sender<bool>, StopSignal) {
        let (tx, rx) = watch::channel(false);
        (tx, StopSignal(rx))
    }

    /// Raised on SIGINT or SIGTERM (the process's own nodes).
    pub fn on_shutdown() -> StopSignal {
        let (tx, rx) = Self::pair();
        tokio::spawn(async move {
            crate::runtime::shutdown_signal().await;
            let _ = tx.send(true);
        });
        rx
    }

    pub async fn wait(mut self) {
        let _ = self.0.wait_for(|s| *s).await;
    }
}

impl NodePlan {
    fn axis_plan(&self, axis: Axis) -> &AxisPlan {
        &self.axes[axis.index() as usize]
    }

    pub fn encoder<H>(&self, axis: Axis, hw: H) -> EncoderNode<H> {
        EncoderNode {
            id: self.axis_plan(axis).ids.encoder,
            hw,
            timing: self.timing,
            max_step_counts: self.max_step_counts,
        }
    }

    pub fn driver<H>(&self, axis: Axis, hw: H) -> DriverNode<H> {
        DriverNode {
            id: self.axis_plan(axis).ids.driver,
            axis: axis.index(),
            hw,
            timing: self.timing,
            limit_hz: self.limit_hz,
        }
    }

    pub fn controller(&self, axis: Axis) -> AxisControllerNode {
        let a = self.axis_plan(axis);
        AxisControllerNode {
            id: a.ids.controller,
            axis: axis.index(),
            encoder: a.ids.encoder,
            driver: a.ids.driver,
            mount: self.mount_id,
            timing: self.timing,
            counts_per_rev: self.counts_per_rev,
            limits: a.limits,
            velocity: a.velocity.clone(),
            position: a.position.clone(),
            hz_per_deg_s: a.hz_per_deg_s,
            friction: a.friction,
        }
    }

    pub fn sync_node(&self) -> SyncNode {
        SyncNode {
            id: self.sync.id,
            timing: self.timing,
            mode: self.sync.mode.clone(),
            max_cycles: self.sync.max_cycles,
        }
    }

    /// Run one node of the plan until `stop`, each of its bus connections from `attach`.
    pub async fn run<B: CanBus + 'static>(
        &self,
        node: BusNode,
        backend: Backend,
        attach: Attach<B>,
        stop: StopSignal,
    ) -> Result<NodeReport, LaunchError> {
        let stepped = !self.timing.wall_clock;
        match node {
            BusNode::Encoder(axis) => {
                let i = axis.index() as usize;
                let bus = attach()?;
                let r = match backend {
                    Backend::InProcess(plant) => {
                        let hw = SimEncoder { plant, axis: i };
                        self.encoder(axis, hw).run(bus, stop.wait()).await?
                    }
                    Backend::PlantLink { addr, timeout } => {
                        let link = connect(addr, timeout).await?;
                        let hw = LinkEncoder {
                            link,
                            axis: axis.index(),
                        };
                        self.encoder(axis, hw).run(bus, stop.wait()).await?
                    }
                    Backend::Devices { devices, key } => {
                        let hw =
                            devices
                                .open_encoder(&key)
                                .map_err(|source| LaunchError::Hardware {
                                    what: "opening the encoder",
                                    source,
                                })?;
                        self.encoder(axis, hw).run(bus, stop.wait()).await?
                    }
                };
                Ok(NodeReport::Encoder(r))
            }
            BusNode::Driver(axis) => {
                let i = axis.index() as usize;
                let bus = attach()?;
                let r = match backend {
                    Backend::InProcess(plant) => {
                        let hw = SimDrive::new(plant, i);
                        self.driver(axis, hw).run(bus, stop.wait()).await?
                    }
                    Backend::PlantLink { addr, timeout } => {
                        let hw = LinkDrive::new(connect(addr, timeout).await?, axis.index());
                        self.driver(axis, hw).run(bus, stop.wait()).await?
                    }
                    Backend::Devices { .. } if stepped => {
                        return Err(LaunchError::Refused(
                            "--stepped is for the simulated plant only: real hardware runs in real time"
                                .into(),
                        ));
                    }
                    Backend::Devices { devices, key } => {
                        let hw = devices.open_drive(&key, f64::from(self.limit_hz)).map_err(
                            |source| LaunchError::Hardware {
                                what: "opening the drive",
                                source,
                            },
                        )?;
                        self.driver(axis, hw).run(bus, stop.wait()).await?
                    }
                };
                Ok(NodeReport::Driver(r))
            }
            BusNode::Controller(axis) => {
                let node = self.controller(axis);
                let with_sync = axis == Axis::Ascension
                    && self.sync.producer == SyncProducerRole::AscensionController;
                if with_sync {
                    let (r, s) = tokio::join!(
                        node.run(attach()?, stop.clone().wait()),
                        self.sync_node().run(attach()?, stop.wait())
                    );
                    Ok(NodeReport::Controller {
                        controller: r?,
                        sync: Some(s?),
                    })
                } else {
                    let r = node.run(attach()?, stop.wait()).await?;
                    Ok(NodeReport::Controller {
                        controller: r,
                        sync: None,
                    })
                }
            }
            BusNode::Sync => {
                if self.sync.producer != SyncProducerRole::Node {
                    return Err(LaunchError::Refused(format!(
                        "bus.sync_producer is {:?}: SYNC is produced inside that node, not by `torus node sync`",
                        self.sync.producer
                    )));
                }
                Ok(NodeReport::Sync(
                    self.sync_node().run(attach()?, stop.wait()).await?,
                ))
            }
        }
    }
}

async fn connect(addr: SocketAddr, timeout: Duration) -> Result<PlantLink, LaunchError> {
    PlantLink::connect(addr, timeout)
        .await
        .map_err(|source| LaunchError::Hardware {
            what: "reaching the plant simulator (is `torus node plant` running?)",
            source,
        })
}
