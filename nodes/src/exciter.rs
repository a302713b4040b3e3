//! The exciter of `torus experiment`, a bus tool: it plays an input schedule into one axis and
//! keeps what the encoder reports, for identification. Pure: the caller feeds it the bus's
//! messages, sends what it asks for and writes its rows.
//!
//! * Velocity loop: open loop. The exciter *is* the axis' controller for the experiment: it
//!   answers each encoder sample with the drive command of the schedule (same `seq`, so the
//!   drive applies it in that cycle). The axis' controller node must not run.
//! * Position loop: closed loop. The exciter sends position setpoints to the axis' controller
//!   as the schedule changes level, and logs the drive's applied command.

use torus_control::axis::LoopKind;
use torus_control::friction_id::{FrictionTest, FrictionTestError};
use torus_protocol::Message;
use torus_protocol::can::{CountUnwrapper, DRIVE_LIMIT_HZ, DriveState, SetpointMode};
use torus_protocol::nodes::AxisNodes;

/// The input, in cycles.
#[derive(Debug, Clone)]
pub enum Schedule {
    /// Each level for `hold` cycles, then `rest` cycles at 0.
    Steps {
        levels: Vec<f64>,
        hold: u32,
        rest: u32,
    },
    /// A repeatable pseudo-random binary sequence between `amplitude` and a fifth of it, one
    /// bit per 5 cycles, for `cycles` cycles.
    Prbs { amplitude: f64, cycles: u32 },
    /// The friction and play test (velocity loop only): its commands follow the encoder.
    Friction(Box<FrictionTest>),
}

impl Schedule {
    /// The input at cycle `k`, or `None` when the experiment is over.
    pub fn at(&self, k: u32) -> Option<f64> {
        match self {
            Schedule::Prbs { amplitude, cycles } => {
                if k >= *cycles {
                    return None;
                }
                // 7-bit maximal LFSR.
                let mut lfsr: u8 = 0x5A;
                for _ in 0..(k / 5) {
                    let bit = ((lfsr >> 6) ^ (lfsr >> 5)) & 1;
                    lfsr = ((lfsr << 1) | bit) & 0x7F;
                }
                Some(if lfsr & 1 == 1 {
                    *amplitude
                } else {
                    amplitude * 0.2
                })
            }
            Schedule::Steps { levels, hold, rest } => {
                let hold = (*hold).max(1);
                let block = hold + rest;
                let level = *levels.get((k / block) as usize)?;
                Some(if k % block < hold { level } else { 0.0 })
            }
            Schedule::Friction(_) => None,
        }
    }
}

/// One logged cycle: time (s), input (Hz: the command sent, or the drive's applied one in the
/// position loop), position (deg), count-difference velocity (deg/s).
pub type ExcitationRow = [f64; 4];

pub struct Exciter {
    ids: AxisNodes,
    lp: LoopKind,
    schedule: Schedule,
    ts: f64,
    deg_per_count: f64,
    /// The drive has reported Enabled: lock-step with the drive has begun.
    enabled: bool,
    first_seq: Option<u16>,
    counts: CountUnwrapper,
    prev_position: f64,
    applied_hz: f64,
    last_setpoint: Option<f64>,
    rows: Vec<ExcitationRow>,
    /// The friction test's segment of each row (its code, `Segment::code`).
    segments: Vec<f64>,
    /// Why the friction test stopped early, if it did.
    failure: Option<FrictionTestError>,
    done: bool,
}

impl Exciter {
    pub fn new(
        ids: AxisNodes,
        lp: LoopKind,
        schedule: Schedule,
        ts: f64,
        counts_per_rev: f64,
    ) -> Self {
        Self {
            ids,
            lp,
            schedule,
            ts,
            deg_per_count: 360.0 / counts_per_rev,
            enabled: false,
            first_seq: None,
            counts: CountUnwrapper::default(),
            prev_position: 0.0,
            applied_hz: 0.0,
            last_setpoint: None,
            rows: Vec::new(),
            segments: Vec::new(),
            failure: None,
            done: false,
        }
    }

    /// React to one message from the bus; what to send goes to `out`. True once the schedule
    /// is over (nothing more is sent or logged).
    pub fn observe(&mut self, m: &Message, out: &mut Vec<Message>) -> bool {
        if self.done {
            return true;
        }
        match *m {
            Message::DriveStatus {
                node,
                applied_hz,
                state,
                ..
            } if node == self.ids.driver => {
                self.applied_hz = f64::from(applied_hz);
                self.enabled |= state == DriveState::Enabled;
            }
            // Until the drive reports Enabled, hold it at 0 Hz and log nothing: commands sent
            // before lock-step may be for past cycles (refused as stale), and logging them
            // would misalign the data. (In the position loop the controller holds it.)
            Message::EncoderSample { node, seq, .. }
                if node == self.ids.encoder && !self.enabled && self.lp == LoopKind::Velocity =>
            {
                out.push(Message::DriveCommand {
                    node: self.ids.driver,
                    hz: 0,
                    seq,
                });
            }
            Message::EncoderSample { node, .. } if node == self.ids.encoder && !self.enabled => {}
            Message::EncoderSample {
                node, counts, seq, ..
            } if node == self.ids.encoder => self.on_sample(counts, seq, out),
            _ => {}
        }
        self.done
    }

    fn on_sample(&mut self, counts: i32, seq: u16, out: &mut Vec<Message>) {
        let start = *self.first_seq.get_or_insert(seq);
        let k = u32::from(seq.wrapping_sub(start));
        let first = self.counts.last().is_none();
        let position = self.counts.unwrap(counts) as f64 * self.deg_per_count;
        let velocity = if first {
            0.0
        } else {
            (position - self.prev_position) / self.ts
        };
        self.prev_position = position;
        let next = match &mut self.schedule {
            Schedule::Friction(test) => match test.next(self.counts.last().unwrap_or(0)) {
                Ok(next) => next.map(|(u, seg)| {
                    self.segments.push(seg.code());
                    u
                }),
                Err(e) => {
                    self.failure = Some(e);
                    None
                }
            },
            s => s.at(k),
        };
        let Some(level) = next else {
            // Whatever ended it, the drive is told 0 Hz this cycle.
            if self.lp == LoopKind::Velocity {
                out.push(Message::DriveCommand {
                    node: self.ids.driver,
                    hz: 0,
                    seq,
                });
            }
            self.done = true;
            return;
        };
        let u = match self.lp {
            LoopKind::Velocity => {
                let limit = f64::from(DRIVE_LIMIT_HZ);
                let hz = level.round().clamp(-limit, limit) as i32;
                out.push(Message::DriveCommand {
                    node: self.ids.driver,
                    hz,
                    seq,
                });
                f64::from(hz)
            }
            LoopKind::Position => {
                if self.last_setpoint != Some(level) {
                    self.last_setpoint = Some(level);
                    out.push(Message::Setpoint {
                        node: self.ids.controller,
                        mode: SetpointMode::Position,
                        seq: 1,
                        value: level as f32,
                    });
                }
                self.applied_hz
            }
        };
        self.rows
            .push([f64::from(k) * self.ts, u, position, velocity]);
    }

    pub fn rows(&self) -> &[ExcitationRow] {
        &self.rows
    }

    /// The friction test's segment codes, one per row (empty for other schedules).
    pub fn segments(&self) -> &[f64] {
        &self.segments
    }

    /// Why the friction test stopped before its end.
    pub fn failure(&self) -> Option<&FrictionTestError> {
        self.failure.as_ref()
    }

    /// The friction test's breakaway and load so far, Hz.
    pub fn friction_found(&self) -> Option<(f64, f64)> {
        match &self.schedule {
            Schedule::Friction(t) => Some(t.breakaway_and_load_hz()),
            _ => None,
        }
    }

    /// Seconds logged so far.
    pub fn recorded_s(&self) -> f64 {
        self.rows.last().map_or(0.0, |r| r[0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use torus_protocol::nodes::NodeIds;

    fn ids() -> AxisNodes {
        NodeIds::default().ascension
    }

    fn sample(counts: i32, seq: u16) -> Message {
        Message::EncoderSample {
            node: ids().encoder,
            counts,
            seq,
            edge_age_us: 0,
        }
    }

    fn enabled() -> Message {
        Message::DriveStatus {
            node: ids().driver,
            state: DriveState::Enabled,
            faults: 0,
            seq: 0,
            applied_hz: 0,
        }
    }

    #[test]
    fn steps_hold_then_rest_then_end() {
        let s = Schedule::Steps {
            levels: vec![1.0, 2.0],
            hold: 2,
            rest: 1,
        };
        let got: Vec<_> = (0..7).map(|k| s.at(k)).collect();
        assert_eq!(
            got,
            [
                Some(1.0),
                Some(1.0),
                Some(0.0),
                Some(2.0),
                Some(2.0),
                Some(0.0),
                None
            ]
        );
    }

    #[test]
    fn prbs_is_binary_repeatable_and_ends() {
        let s = Schedule::Prbs {
            amplitude: 100.0,
            cycles: 500,
        };
        let a: Vec<_> = (0..500).map(|k| s.at(k).expect("in range")).collect();
        assert!(a.iter().all(|v| *v == 100.0 || *v == 20.0));
        assert!(a.contains(&100.0) && a.contains(&20.0));
        assert_eq!(
            a,
            (0..500)
                .map(|k| s.at(k).expect("again"))
                .collect::<Vec<_>>()
        );
        assert_eq!(s.at(500), None);
    }

    #[test]
    fn velocity_holds_zero_until_enabled_then_plays_the_schedule_in_the_samples_cycle() {
        let schedule = Schedule::Steps {
            levels: vec![50_000.0, 500_000.0],
            hold: 1,
            rest: 0,
        };
        let mut e = Exciter::new(ids(), LoopKind::Velocity, schedule, 0.01, 101_600.0);
        let mut out = Vec::new();
        assert!(!e.observe(&sample(0, 7), &mut out));
        assert_eq!(
            out,
            [Message::DriveCommand {
                node: ids().driver,
                hz: 0,
                seq: 7
            }]
        );
        assert!(e.rows().is_empty(), "nothing logged before lock-step");
        out.clear();
        e.observe(&enabled(), &mut out);
        e.observe(&sample(0, 8), &mut out);
        e.observe(&sample(100, 9), &mut out);
        // The second level is clamped to the drive's limit.
        assert_eq!(
            out,
            [
                Message::DriveCommand {
                    node: ids().driver,
                    hz: 50_000,
                    seq: 8
                },
                Message::DriveCommand {
                    node: ids().driver,
                    hz: DRIVE_LIMIT_HZ,
                    seq: 9
                },
            ]
        );
        let v = 100.0 * 360.0 / 101_600.0 / 0.01;
        assert_eq!(e.rows()[1][0], 0.01);
        assert!((e.rows()[1][3] - v).abs() < 1e-9);
        out.clear();
        assert!(e.observe(&sample(200, 10), &mut out), "schedule over");
        assert_eq!(
            out,
            [Message::DriveCommand {
                node: ids().driver,
                hz: 0,
                seq: 10
            }],
            "the drive is told 0 Hz when the schedule ends"
        );
        assert_eq!(e.rows().len(), 2);
    }

    #[test]
    fn the_friction_test_ramps_on_the_encoder_and_a_runaway_stops_it_at_zero() {
        use torus_control::friction_id::{FrictionPlan, Segment};
        let plan = FrictionPlan {
            max_travel_deg: 1.0,
            ..FrictionPlan::default()
        };
        let test = FrictionTest::new(plan, 0.01, 360.0 / 101_600.0).expect("test");
        let mut e = Exciter::new(
            ids(),
            LoopKind::Velocity,
            Schedule::Friction(Box::new(test)),
            0.01,
            101_600.0,
        );
        let mut out = Vec::new();
        e.observe(&enabled(), &mut out);
        for seq in 1..=50 {
            e.observe(&sample(0, seq), &mut out);
        }
        // A still axis: the ramp climbs 10 Hz a cycle (1 kHz/s), segment ramp+0.
        let hz: Vec<i32> = out
            .iter()
            .filter_map(|m| match m {
                Message::DriveCommand { hz, .. } => Some(*hz),
                _ => None,
            })
            .collect();
        assert_eq!(hz[..4], [0, 10, 20, 30]);
        let ramp = Segment::Ramp { dir: 1, n: 0 }.code();
        assert!(e.segments().iter().all(|s| *s == ramp) && e.segments().len() == 50);
        // The axis runs away past max_travel: the test ends, the drive gets 0 Hz.
        out.clear();
        assert!(e.observe(&sample(400, 51), &mut out));
        assert_eq!(
            out,
            [Message::DriveCommand {
                node: ids().driver,
                hz: 0,
                seq: 51
            }]
        );
        let why = e.failure().expect("stopped").to_string();
        assert!(why.contains("max_travel_deg"), "{why}");
    }

    #[test]
    fn position_sends_a_setpoint_per_level_change_and_logs_the_applied_command() {
        let schedule = Schedule::Steps {
            levels: vec![10.0, -5.0],
            hold: 2,
            rest: 0,
        };
        let mut e = Exciter::new(ids(), LoopKind::Position, schedule, 0.01, 101_600.0);
        let mut out = Vec::new();
        e.observe(&sample(0, 1), &mut out);
        assert!(out.is_empty(), "the controller holds the drive meanwhile");
        e.observe(&enabled(), &mut out);
        for seq in 2..6 {
            e.observe(
                &Message::DriveStatus {
                    node: ids().driver,
                    state: DriveState::Enabled,
                    faults: 0,
                    seq,
                    applied_hz: 1000 * i32::from(seq),
                },
                &mut out,
            );
            e.observe(&sample(0, seq), &mut out);
        }
        let setpoints: Vec<f32> = out
            .iter()
            .filter_map(|m| match m {
                Message::Setpoint { value, .. } => Some(*value),
                _ => None,
            })
            .collect();
        assert_eq!(setpoints, [10.0, -5.0]);
        assert_eq!(e.rows()[0][1], 2000.0);
    }
}
