//! Encoder node: on every SYNC, sample the encoder and publish the counts.

use torus_protocol::Message;
use torus_protocol::can::{FaultCode, NodeRole, NodeState, edge_age_to_wire};

use crate::bus::{BusError, CanBus};
use crate::hardware::{EncoderHardware, EncoderReading};
use crate::node::{BusCounters, Heartbeat, Port, Timing, cycle_after};

pub struct EncoderNode<H> {
    pub id: u8,
    pub hw: H,
    pub timing: Timing,
    /// Largest believable change in one period (counts); more is a fault.
    pub max_step_counts: i64,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct EncoderReport {
    pub samples: u64,
    pub stale_syncs: u64,
    pub fault: Option<u8>,
    pub bus: BusCounters,
}

impl<H: EncoderHardware> EncoderNode<H> {
    /// Serve until `stop` resolves, then return what happened.
    pub async fn run<B: CanBus>(
        mut self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<EncoderReport, BusError> {
        tokio::pin!(stop);
        let mut port = Port::new(bus, self.id);
        let mut hb = Heartbeat::new(NodeRole::Encoder);
        let mut beat = tokio::time::interval(self.timing.heartbeat_period());
        beat.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut report = EncoderReport::default();
        let mut fault: Option<FaultCode> = None;
        let mut last_cycle: Option<u32> = None;
        let mut prev: Option<i64> = None;
        loop {
            report.bus = port.counters;
            tokio::select! {
                _ = &mut stop => return Ok(report),
                m = port.recv() => {
                    let Some(Message::Sync { cycle }) = m? else { continue };
                    if last_cycle.is_some_and(|c| !cycle_after(cycle, c)) {
                        report.stale_syncs += 1;
                        continue;
                    }
                    last_cycle = Some(cycle);
                    if fault.is_some() {
                        continue; // a faulted encoder goes silent: its consumers time out
                    }
                    let code = match self.hw.read(cycle).await {
                        Ok(EncoderReading { counts, edge_age_s }) => {
                            let jump = prev.map(|p| (counts - p).abs()).unwrap_or(0);
                            prev = Some(counts);
                            if jump > self.max_step_counts {
                                Some((FaultCode::EncoderJump, jump.min(u32::MAX.into()) as u32))
                            } else {
                                let edge_age_us = edge_age_to_wire(edge_age_s);
                                // Counts travel modulo 2³²; consumers unwrap the difference.
                                let counts = counts as i32;
                                port.send(Message::EncoderSample { node: self.id, counts, seq: cycle as u16, edge_age_us }).await;
                                report.samples += 1;
                                None
                            }
                        }
                        Err(e) => {
                            tracing::error!(node = self.id, "encoder read failed: {e}");
                            Some((FaultCode::Hardware, 0))
                        }
                    };
                    if let Some((code, detail)) = code {
                        fault = Some(code);
                        report.fault = Some(code as u8);
                        port.send(Message::Fault { node: self.id, code, detail }).await;
                    }
                }
                _ = beat.tick() => {
                    let (state, errors) = match fault {
                        Some(c) => (NodeState::Fault, c.bit()),
                        None => (NodeState::Operational, 0),
                    };
                    let m = hb.message(self.id, state, errors);
                    port.send(m).await;
                }
            }
        }
    }
}
