//! The whole stack in one process: both axes' encoder, driver and controller nodes, the SYNC
//! producer and the simulated plant, each node its own task on an in-memory hub. This is the
//! default `torus sim` and the harness of the deterministic stack tests (with tokio's paused
//! clock, a minute of motion takes milliseconds). The nodes are the same code that runs one per
//! process on SocketCAN.

use std::time::Duration;

use tokio::sync::watch;
use tokio::task::JoinHandle;
use torus_control::controller::Controller;
use torus_protocol::nodes::AxisNodes;
use torus_protocol::{Message, RawFrame};

use crate::bus::{BusError, CanBus, MemoryBus, MemoryHub};
use crate::controller::{AxisControllerNode, AxisLimits, ControllerReport};
use crate::driver::{DriverNode, DriverReport};
use crate::encoder::{EncoderNode, EncoderReport};
use crate::hardware::{SimDrive, SimEncoder};
use crate::node::{Port, Timing};
use crate::plant::SharedPlant;
use crate::sync::{SyncMode, SyncNode, SyncReport};

pub struct AxisSetup {
    pub ids: AxisNodes,
    /// Run this axis' controller node (off for open-loop experiments, where a tool drives).
    pub run_controller: bool,
    pub velocity: Controller,
    pub position: Controller,
    pub limits: AxisLimits,
}

pub struct SystemSetup {
    pub timing: Timing,
    pub counts_per_rev: f64,
    pub limit_hz: i32,
    pub max_step_counts: i64,
    pub plant: SharedPlant,
    pub axes: [AxisSetup; 2],
    pub sync_id: u8,
    pub sync_mode: SyncMode,
    pub hub_capacity: usize,
}

/// A stop signal every node task listens to.
#[derive(Clone)]
pub struct StopSignal(watch::Receiver<bool>);

impl StopSignal {
    pub fn pair() -> (watch::Sender<bool>, StopSignal) {
        let (tx, rx) = watch::channel(false);
        (tx, StopSignal(rx))
    }

    pub async fn wait(mut self) {
        let _ = self.0.wait_for(|s| *s).await;
    }
}

/// Handles of one axis' node tasks; each can be aborted alone to simulate a dead process.
pub struct AxisTasks {
    pub encoder: JoinHandle<Result<EncoderReport, BusError>>,
    pub driver: JoinHandle<Result<DriverReport, BusError>>,
    pub controller: JoinHandle<Result<ControllerReport, BusError>>,
}

/// Opens a new connection to the bus for one node.
pub type Attach<B> = std::sync::Arc<dyn Fn() -> Result<B, BusError> + Send + Sync>;

pub struct RunningSystem<B = MemoryBus> {
    attach: Attach<B>,
    pub plant: SharedPlant,
    pub axes: Vec<AxisTasks>,
    pub sync: JoinHandle<Result<SyncReport, BusError>>,
    stop: watch::Sender<bool>,
}

#[derive(Debug, Default, serde::Serialize)]
pub struct SystemReport {
    pub encoders: Vec<Option<EncoderReport>>,
    pub drivers: Vec<Option<DriverReport>>,
    pub controllers: Vec<Option<ControllerReport>>,
    pub sync: Option<SyncReport>,
}

impl RunningSystem<MemoryBus> {
    /// Spawn every node on a fresh in-memory hub. Must run inside a tokio runtime.
    pub fn spawn(setup: SystemSetup) -> Self {
        let hub = MemoryHub::new(setup.hub_capacity);
        let attach: Attach<MemoryBus> = std::sync::Arc::new(move || Ok(hub.attach()));
        match Self::spawn_on(setup, attach) {
            Ok(s) => s,
            Err(_) => unreachable!("attaching to a memory hub cannot fail"),
        }
    }
}

impl<B: CanBus + 'static> RunningSystem<B> {
    /// Spawn every node, each on its own connection from `attach` (e.g. one SocketCAN socket
    /// per node, as separate processes would have).
    pub fn spawn_on(setup: SystemSetup, attach: Attach<B>) -> Result<Self, BusError> {
        let (stop, signal) = StopSignal::pair();
        let mut axes = Vec::new();
        for (i, ax) in setup.axes.into_iter().enumerate() {
            let encoder = EncoderNode {
                id: ax.ids.encoder,
                hw: SimEncoder {
                    plant: setup.plant.clone(),
                    axis: i,
                },
                timing: setup.timing,
                max_step_counts: setup.max_step_counts,
            };
            let driver = DriverNode {
                id: ax.ids.driver,
                axis: i as u8,
                hw: SimDrive::new(setup.plant.clone(), i),
                timing: setup.timing,
                limit_hz: setup.limit_hz,
            };
            let controller = AxisControllerNode {
                id: ax.ids.controller,
                axis: i as u8,
                encoder: ax.ids.encoder,
                driver: ax.ids.driver,
                timing: setup.timing,
                counts_per_rev: setup.counts_per_rev,
                limits: ax.limits,
                velocity: ax.velocity,
                position: ax.position,
            };
            axes.push(AxisTasks {
                encoder: tokio::spawn(encoder.run(attach()?, signal.clone().wait())),
                driver: tokio::spawn(driver.run(attach()?, signal.clone().wait())),
                controller: if ax.run_controller {
                    tokio::spawn(controller.run(attach()?, signal.clone().wait()))
                } else {
                    tokio::spawn(async { Ok(ControllerReport::default()) })
                },
            });
        }
        let sync = SyncNode {
            id: setup.sync_id,
            timing: setup.timing,
            mode: setup.sync_mode,
            max_cycles: None,
        };
        let sync = tokio::spawn(sync.run(attach()?, signal.wait()));
        Ok(Self {
            attach,
            plant: setup.plant,
            axes,
            sync,
            stop,
        })
    }

    /// A new connection to the bus, for a node spawned beside the system (e.g. the mount
    /// coordinator).
    pub fn attach(&self) -> Result<B, BusError> {
        (self.attach)()
    }

    /// A port for commands and observation (node id `tool`).
    pub fn tool(&self, id: u8) -> Result<Tool<B>, BusError> {
        Ok(Tool {
            port: Port::new((self.attach)()?, id),
        })
    }

    /// Stop every node and collect their reports (aborted nodes report `None`).
    pub async fn shutdown(self) -> SystemReport {
        let _ = self.stop.send(true);
        let mut rep = SystemReport::default();
        for a in self.axes {
            rep.encoders.push(a.encoder.await.ok().and_then(Result::ok));
            rep.drivers.push(a.driver.await.ok().and_then(Result::ok));
            rep.controllers
                .push(a.controller.await.ok().and_then(Result::ok));
        }
        rep.sync = self.sync.await.ok().and_then(Result::ok);
        rep
    }
}

/// A tool on the bus: sends commands, waits for what it expects to see.
pub struct Tool<B> {
    pub port: Port<B>,
}

impl<B: CanBus> Tool<B> {
    pub async fn send(&mut self, msg: Message) {
        self.port.send(msg).await;
    }

    /// Put arbitrary bytes on the bus (fault injection).
    pub async fn send_raw(&mut self, frame: RawFrame) -> Result<(), BusError> {
        self.port.bus.send(frame).await
    }

    /// Wait until `pred` matches a message, for at most `within` (tokio time); returns it.
    pub async fn wait_for(
        &mut self,
        within: Duration,
        mut pred: impl FnMut(&Message) -> bool,
    ) -> Option<Message> {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            let m = tokio::time::timeout_at(deadline, self.port.recv())
                .await
                .ok()?;
            match m {
                Ok(Some(m)) if pred(&m) => return Some(m),
                Ok(_) => continue,
                Err(e) if e.is_fatal() => return None,
                Err(_) => continue,
            }
        }
    }

    /// Enable the drives of `axes` and let two cycles pass so they are Ready.
    pub async fn enable(
        &mut self,
        axes: torus_protocol::can::AxisMask,
        within: Duration,
    ) -> Option<()> {
        self.send(Message::MountCommand {
            command: torus_protocol::can::MountCommandKind::Enable,
            axes,
        })
        .await;
        self.wait_syncs(2, within).await
    }

    /// Let `n` SYNCs pass; `None` if the bus went quiet for `within`.
    pub async fn wait_syncs(&mut self, n: u32, within: Duration) -> Option<()> {
        let mut seen = 0;
        self.wait_for(within, |m| {
            if matches!(m, Message::Sync { .. }) {
                seen += 1;
            }
            seen >= n
        })
        .await
        .map(|_| ())
    }

    /// Count SYNCs until `pred` matches (None if not within `max_syncs`).
    pub async fn syncs_until(
        &mut self,
        max_syncs: u32,
        within: Duration,
        mut pred: impl FnMut(&Message) -> bool,
    ) -> Option<u32> {
        let mut syncs = 0;
        self.wait_for(within, |m| {
            if matches!(m, Message::Sync { .. }) {
                syncs += 1;
            }
            pred(m) || syncs > max_syncs
        })
        .await?;
        (syncs <= max_syncs).then_some(syncs)
    }
}
