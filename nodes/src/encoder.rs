//! Encoder node: on every SYNC, sample the encoder and publish the counts.

use torus_protocol::Message;
use torus_protocol::can::{FaultCode, NodeRole, NodeState, edge_age_to_wire};

use crate::bus::{BusError, CanBus};
use crate::hardware::{EncoderHardware, EncoderReading, HwError};
use crate::node::{BusCounters, Timing, cycle_after};
use crate::runtime::{self, Effects, EncoderBackend, HwDone, HwRequest, NodeCore, NodeTime};
use crate::timing::TimingReport;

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
    pub timing: TimingReport,
}

impl<H: EncoderHardware> EncoderNode<H> {
    /// Serve until `stop` resolves, then return what happened.
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<EncoderReport, BusError> {
        let core = EncoderCore::new(self.id, self.max_step_counts);
        runtime::run(core, bus, EncoderBackend(self.hw), &self.timing, stop).await
    }
}

/// The encoder node's state and reactions.
pub struct EncoderCore {
    id: u8,
    max_step_counts: i64,
    fault: Option<FaultCode>,
    last_cycle: Option<u32>,
    prev: Option<i64>,
    samples: u64,
    stale_syncs: u64,
}

impl EncoderCore {
    pub fn new(id: u8, max_step_counts: i64) -> Self {
        Self {
            id,
            max_step_counts,
            fault: None,
            last_cycle: None,
            prev: None,
            samples: 0,
            stale_syncs: 0,
        }
    }

    fn fault(&mut self, code: FaultCode, detail: u32, out: &mut Effects) {
        self.fault = Some(code);
        out.send(Message::Fault {
            node: self.id,
            code,
            detail,
        });
    }

    fn reading(&mut self, cycle: u32, r: EncoderReading, out: &mut Effects) {
        let jump = self.prev.map(|p| (r.counts - p).abs()).unwrap_or(0);
        self.prev = Some(r.counts);
        if jump > self.max_step_counts {
            return self.fault(
                FaultCode::EncoderJump,
                jump.min(u32::MAX.into()) as u32,
                out,
            );
        }
        out.send(Message::EncoderSample {
            node: self.id,
            // Counts travel modulo 2³²; consumers unwrap the difference.
            counts: r.counts as i32,
            seq: cycle as u16,
            edge_age_us: edge_age_to_wire(r.edge_age_s),
        });
        self.samples += 1;
    }
}

impl NodeCore for EncoderCore {
    type Report = EncoderReport;
    const ROLE: NodeRole = NodeRole::Encoder;

    fn id(&self) -> u8 {
        self.id
    }

    fn on_message(&mut self, _now: NodeTime, msg: Message, out: &mut Effects) {
        let Message::Sync { cycle } = msg else {
            return;
        };
        if self.last_cycle.is_some_and(|c| !cycle_after(cycle, c)) {
            self.stale_syncs += 1;
            return;
        }
        self.last_cycle = Some(cycle);
        // A faulted encoder goes silent: its consumers time out.
        if self.fault.is_none() {
            out.hardware(HwRequest::Read { cycle });
        }
    }

    fn on_hardware(
        &mut self,
        _now: NodeTime,
        request: HwRequest,
        result: Result<HwDone, HwError>,
        out: &mut Effects,
    ) {
        let HwRequest::Read { cycle } = request else {
            return;
        };
        match result {
            Ok(HwDone::Read(r)) => self.reading(cycle, r, out),
            Ok(other) => {
                tracing::error!(node = self.id, "encoder answered {other:?} to a read");
                self.fault(FaultCode::Hardware, 0, out);
            }
            Err(e) => {
                tracing::error!(node = self.id, "encoder read failed: {e}");
                self.fault(FaultCode::Hardware, 0, out);
            }
        }
    }

    fn on_heartbeat(&mut self, _now: NodeTime, out: &mut Effects) {
        match self.fault {
            Some(c) => out.heartbeat(NodeState::Fault, c.bit()),
            None => out.heartbeat(NodeState::Operational, 0),
        }
    }

    fn report(&self, stats: &runtime::RuntimeStats) -> EncoderReport {
        EncoderReport {
            samples: self.samples,
            stale_syncs: self.stale_syncs,
            fault: self.fault.map(|c| c as u8),
            bus: stats.bus,
            timing: stats.timing,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::Effect;

    fn sync(core: &mut EncoderCore, cycle: u32) -> Vec<Effect> {
        let mut out = Effects::default();
        core.on_message(NodeTime::at(0.0), Message::Sync { cycle }, &mut out);
        out.take()
    }

    fn read(core: &mut EncoderCore, cycle: u32, counts: i64) -> Vec<Message> {
        let mut out = Effects::default();
        let r = EncoderReading {
            counts,
            edge_age_s: Some(1e-3),
        };
        core.on_hardware(
            NodeTime::at(0.0),
            HwRequest::Read { cycle },
            Ok(HwDone::Read(r)),
            &mut out,
        );
        out.messages()
    }

    #[test]
    fn samples_each_new_cycle_and_ignores_old_ones() {
        let mut c = EncoderCore::new(1, 1000);
        assert_eq!(
            sync(&mut c, 5),
            [Effect::Hardware(HwRequest::Read { cycle: 5 })]
        );
        assert_eq!(
            read(&mut c, 5, 10),
            [Message::EncoderSample {
                node: 1,
                counts: 10,
                seq: 5,
                edge_age_us: 1000
            }]
        );
        assert!(sync(&mut c, 5).is_empty());
        assert!(sync(&mut c, 4).is_empty());
        assert_eq!(c.stale_syncs, 2);
    }

    #[test]
    fn a_jump_faults_and_silences_the_encoder() {
        let mut c = EncoderCore::new(1, 1000);
        sync(&mut c, 1);
        read(&mut c, 1, 0);
        sync(&mut c, 2);
        let m = read(&mut c, 2, 5000);
        assert_eq!(
            m,
            [Message::Fault {
                node: 1,
                code: FaultCode::EncoderJump,
                detail: 5000
            }]
        );
        assert!(
            sync(&mut c, 3).is_empty(),
            "a faulted encoder reads nothing"
        );
        let mut out = Effects::default();
        c.on_heartbeat(NodeTime::at(1.0), &mut out);
        assert_eq!(
            out.take(),
            [Effect::Heartbeat {
                state: NodeState::Fault,
                errors: FaultCode::EncoderJump.bit()
            }]
        );
    }

    #[test]
    fn a_failed_read_is_a_hardware_fault() {
        let mut c = EncoderCore::new(1, 1000);
        sync(&mut c, 1);
        let mut out = Effects::default();
        c.on_hardware(
            NodeTime::at(0.0),
            HwRequest::Read { cycle: 1 },
            Err(HwError::Timeout(std::time::Duration::from_millis(5))),
            &mut out,
        );
        assert!(matches!(
            out.messages()[..],
            [Message::Fault {
                code: FaultCode::Hardware,
                ..
            }]
        ));
    }
}
