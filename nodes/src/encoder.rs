//! Encoder node: on every SYNC, sample the encoder and publish the counts.

use torus_protocol::Message;
use torus_protocol::can::{EDGE_AGE_UNKNOWN, FaultCode, NodeRole, NodeState};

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
                                let edge_age_us = edge_age_us(edge_age_s);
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

/// The wire's edge age: whole microseconds, [`EDGE_AGE_UNKNOWN`] when none is known or it does
/// not fit (an edge 65.535 ms or more old says little about the velocity now).
pub fn edge_age_us(age_s: Option<f64>) -> u16 {
    match age_s {
        Some(a) if a.is_finite() && a >= 0.0 && a * 1e6 < f64::from(EDGE_AGE_UNKNOWN) - 0.5 => {
            (a * 1e6).round() as u16
        }
        _ => EDGE_AGE_UNKNOWN,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_age_on_the_wire() {
        assert_eq!(edge_age_us(Some(0.000_123_4)), 123);
        assert_eq!(edge_age_us(Some(0.0)), 0);
        assert_eq!(edge_age_us(Some(0.065_534)), 65_534);
        assert_eq!(edge_age_us(Some(0.065_535)), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_us(Some(3.0)), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_us(None), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_us(Some(f64::NAN)), EDGE_AGE_UNKNOWN);
        assert_eq!(edge_age_us(Some(-1e-6)), EDGE_AGE_UNKNOWN);
    }
}
