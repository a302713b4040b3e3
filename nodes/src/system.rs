//! The whole stack in one process: both axes' encoder, driver and controller nodes, the SYNC
//! producer and the simulated plant, each node its own task on an in-memory hub. This is the
//! default `torus sim` and the harness of the deterministic stack tests (with tokio's paused
//! clock, a minute of motion takes milliseconds). The nodes are the same code that runs one per
//! process on SocketCAN.

use std::time::Duration;

use tokio::sync::watch;
use tokio::task::JoinHandle;
use torus_control::axis::Axis;
use torus_protocol::{Message, RawFrame};

use crate::bus::{BusError, CanBus, MemoryBus, MemoryHub};
use crate::controller::ControllerReport;
use crate::driver::DriverReport;
use crate::encoder::EncoderReport;
use crate::hardware::{SimDrive, SimEncoder};
use crate::node::Port;
use crate::plan::{Attach, NodePlan, StopSignal};
use crate::plant::SharedPlant;
use crate::relay::{RelayBus, relay};
use crate::sync::SyncReport;

/// Handles of one axis' node tasks; each can be aborted alone to simulate a dead process.
pub struct AxisTasks {
    pub encoder: JoinHandle<Result<EncoderReport, BusError>>,
    pub driver: JoinHandle<Result<DriverReport, BusError>>,
    pub controller: JoinHandle<Result<ControllerReport, BusError>>,
}

pub struct RunningSystem<B = MemoryBus> {
    attach: Attach<B>,
    /// Where the node tasks run.
    runtime: tokio::runtime::Handle,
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
    /// Spawn every node of `plan` on a fresh in-memory hub, on the simulated `plant`. Must run
    /// inside a tokio runtime.
    pub fn spawn(plan: NodePlan, plant: SharedPlant) -> Self {
        Self::spawn_in(&tokio::runtime::Handle::current(), plan, plant)
    }

    /// As [`RunningSystem::spawn`], the node tasks on `runtime`.
    pub fn spawn_in(runtime: &tokio::runtime::Handle, plan: NodePlan, plant: SharedPlant) -> Self {
        let hub = MemoryHub::new(HUB_CAPACITY);
        let attach: Attach<MemoryBus> = std::sync::Arc::new(move || Ok(hub.attach()));
        match Self::spawn_with(runtime, plan, plant, attach) {
            Ok(s) => s,
            Err(_) => unreachable!("attaching to a memory hub cannot fail"),
        }
    }
}

/// Frames a slow reader of the in-memory hub may fall behind before it is told it lagged.
const HUB_CAPACITY: usize = 8192;

impl<B: CanBus + 'static> RunningSystem<B> {
    /// Spawn every node of `plan` on the simulated `plant`, each on its own connection from
    /// `attach` (e.g. one SocketCAN socket per node, as separate processes would have).
    pub fn spawn_on(
        plan: NodePlan,
        plant: SharedPlant,
        attach: Attach<B>,
    ) -> Result<Self, BusError> {
        Self::spawn_with(&tokio::runtime::Handle::current(), plan, plant, attach)
    }

    /// As [`RunningSystem::spawn_on`], the node tasks on `runtime` (a
    /// [`crate::realtime::ControlThread`]'s, so that the control path has its thread to itself).
    pub fn spawn_with(
        runtime: &tokio::runtime::Handle,
        plan: NodePlan,
        plant: SharedPlant,
        attach: Attach<B>,
    ) -> Result<Self, BusError> {
        let (stop, signal) = StopSignal::pair();
        let mut axes = Vec::new();
        for (i, axis) in Axis::ALL.into_iter().enumerate() {
            let encoder = plan.encoder(
                axis,
                SimEncoder {
                    plant: plant.clone(),
                    axis: i,
                },
            );
            let driver = plan.driver(axis, SimDrive::new(plant.clone(), i));
            let controller = plan.controller(axis);
            axes.push(AxisTasks {
                encoder: runtime.spawn(encoder.run(attach()?, signal.clone().wait())),
                driver: runtime.spawn(driver.run(attach()?, signal.clone().wait())),
                controller: if plan.axes[i].run_controller {
                    runtime.spawn(controller.run(attach()?, signal.clone().wait()))
                } else {
                    runtime.spawn(async { Ok(ControllerReport::default()) })
                },
            });
        }
        let sync = runtime.spawn(plan.sync_node().run(attach()?, signal.wait()));
        Ok(Self {
            attach,
            runtime: runtime.clone(),
            plant,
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

    /// A connection for a thread of normal priority (the bridge, the status line): relayed
    /// through the nodes' runtime, so that it shares no lock with their thread.
    pub fn attach_outside(&self) -> Result<RelayBus, BusError> {
        relay(&self.runtime, (self.attach)()?).map_err(BusError::Io)
    }

    /// As [`RunningSystem::tool`], relayed as [`RunningSystem::attach_outside`].
    pub fn tool_outside(&self, id: u8) -> Result<Tool<RelayBus>, BusError> {
        Ok(Tool {
            port: Port::new(self.attach_outside()?, id),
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

/// One axis' step for [`RunningSystem::step_both`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRequest {
    pub mode: torus_protocol::can::SetpointMode,
    pub reference: f64,
    /// A load step at the plant input: `(cycles after the step, Hz)`.
    pub load: Option<(u32, f64)>,
    /// Cycles to record after the step.
    pub periods: u32,
}

#[derive(Debug, thiserror::Error)]
pub enum StepError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("SYNC stopped (no SYNC for {0:?})")]
    SyncStopped(Duration),
    #[error("the step never reached the drives (setpoint refused?)")]
    NeverActuated,
}

impl<B: CanBus + 'static> RunningSystem<B> {
    /// Enable both axes, step each to its reference at once and return each axis' true
    /// trajectory: `periods + 1` samples from the cycle its first command reached the drive
    /// (the step's t = 0), whichever cycle the bus delivered the setpoint in. The load comes a
    /// fixed number of cycles after that, marked by the plant itself, so nothing depends on
    /// when this task looks. `within`: the longest the bus may go without a SYNC.
    pub async fn step_both(
        &self,
        tool_id: u8,
        ids: &torus_protocol::nodes::NodeIds,
        steps: [StepRequest; 2],
        within: Duration,
    ) -> Result<[Vec<crate::plant::TruthSample>; 2], StepError> {
        use crate::plant::lock;
        let mut tool = self.tool(tool_id)?;
        let stopped = || StepError::SyncStopped(within);
        tool.wait_syncs(5, within).await.ok_or_else(stopped)?;
        tool.enable(torus_protocol::can::AxisMask::BOTH, within)
            .await
            .ok_or_else(stopped)?;
        let sent = {
            let mut p = lock(&self.plant);
            [0, 1].map(|i| {
                p.mark_first_actuation(i, steps[i].load);
                p.cycle(i).unwrap_or(0)
            })
        };
        for (i, step) in steps.iter().enumerate() {
            tool.send(Message::Setpoint {
                node: ids.axis(i as u8).controller,
                mode: step.mode,
                seq: 1,
                value: step.reference as f32,
            })
            .await;
        }
        let start = loop {
            tool.wait_syncs(1, within).await.ok_or_else(stopped)?;
            let p = lock(&self.plant);
            let start = [0, 1].map(|i| p.first_actuation(i));
            if let [Some(a), Some(d)] = start
                && p.cycle(0).unwrap_or(0) > a + steps[0].periods
                && p.cycle(1).unwrap_or(0) > d + steps[1].periods
            {
                break [a, d];
            }
            if start.iter().any(Option::is_none) && p.cycle(0).unwrap_or(0) > sent[0] + 1000 {
                return Err(StepError::NeverActuated);
            }
        };
        let p = lock(&self.plant);
        Ok([0, 1].map(|i| {
            p.history(i)
                .iter()
                .filter(|s| s.cycle >= start[i] && s.cycle <= start[i] + steps[i].periods)
                .copied()
                .collect()
        }))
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

/// Fault injection: `bus` answers every SYNC with `per_cycle` frames of `reply(cycle)` until
/// the returned sender says `true` — an impostor at one a cycle (a second encoder answering
/// with the encoder's id), a babbler above the flood threshold. The task resolves to the
/// frames it got onto the bus.
pub fn answer_every_sync<B: CanBus + 'static>(
    mut bus: B,
    per_cycle: usize,
    reply: impl Fn(u32) -> RawFrame + Send + 'static,
) -> (watch::Sender<bool>, JoinHandle<u64>) {
    let (stop, mut stopped) = watch::channel(false);
    let task = tokio::spawn(async move {
        let mut sent = 0;
        loop {
            let f = tokio::select! {
                f = bus.recv() => f,
                _ = stopped.changed() => return sent,
            };
            if let Ok(f) = f
                && let Ok(Message::Sync { mut cycle }) = Message::decode(&f)
            {
                // A device answers the SYNC of now: if this task fell behind (a slow host),
                // the SYNCs already waiting are read first and only the newest answered,
                // never a burst of answers to old ones.
                while let Ok(Ok(f)) = tokio::time::timeout(Duration::ZERO, bus.recv()).await {
                    if let Ok(Message::Sync { cycle: newer }) = Message::decode(&f) {
                        cycle = newer;
                    }
                }
                for _ in 0..per_cycle {
                    if bus.send(reply(cycle)).await.is_ok() {
                        sent += 1;
                    }
                }
            }
        }
    });
    (stop, task)
}
