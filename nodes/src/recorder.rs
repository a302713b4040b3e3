//! The recorder, a bus tool: what `torus record` keeps of one axis, the bus's messages in and
//! experiment-file rows out. Pure: the caller feeds it messages and writes its rows.
//!
//! Each row pairs a cycle's encoder sample with the drive status that answers it (same `seq`);
//! a cycle whose sample or status was lost is missing, and counted. A trigger makes a recording start at a moment worth
//! having, the way a data logger's does: with `Trigger::Setpoint` the recorder keeps a
//! sliding window of the last `pretrigger` cycles until a setpoint to the axis' controller
//! goes by, and the cycle count runs from there. Recording "the next command" then does not
//! depend on how quickly whoever sends it follows the recorder's start.

use std::collections::VecDeque;

use torus_protocol::Message;
use torus_protocol::can::CountUnwrapper;
use torus_protocol::nodes::AxisNodes;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Trigger {
    /// Record from the first cycle.
    Immediate,
    /// Wait for a setpoint to the axis' controller, keeping `pretrigger` cycles before it.
    Setpoint { pretrigger: usize },
}

/// One recorded cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Cycles since the first sample, unwrapped from the 16-bit `seq` (which wraps every
    /// 65 536 cycles, 11 minutes at 10 ms).
    pub cycle: u64,
    pub u_hz: f64,
    pub position_deg: f64,
    pub velocity_deg_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Progress {
    Nothing,
    /// The pre-trigger window is full: a setpoint from now on is recorded with all of it.
    Armed,
    Triggered,
    /// The requested cycles after the trigger have gone by.
    Done,
}

pub struct AxisRecorder {
    ids: AxisNodes,
    deg_per_count: f64,
    ts: f64,
    trigger: Trigger,
    cycles: Option<u32>,
    counts: CountUnwrapper,
    /// The last sample: (seq, unwrapped cycle, position).
    last: Option<(u16, u64, f64)>,
    /// Samples waiting for their drive status: (seq, cycle, position, velocity), a few at most.
    pending: VecDeque<(u16, u64, f64, f64)>,
    rows: VecDeque<Row>,
    armed: bool,
    triggered: bool,
    /// Index in `rows` of the first row after the trigger.
    trigger_row: Option<usize>,
    syncs_after_trigger: u32,
}

impl AxisRecorder {
    pub fn new(
        ids: AxisNodes,
        counts_per_rev: f64,
        ts: f64,
        trigger: Trigger,
        cycles: Option<u32>,
    ) -> Self {
        let triggered = trigger == Trigger::Immediate;
        Self {
            ids,
            deg_per_count: 360.0 / counts_per_rev,
            ts,
            trigger,
            cycles,
            counts: CountUnwrapper::default(),
            last: None,
            pending: VecDeque::new(),
            rows: VecDeque::new(),
            armed: triggered,
            triggered,
            trigger_row: triggered.then_some(0),
            syncs_after_trigger: 0,
        }
    }

    pub fn observe(&mut self, m: &Message) -> Progress {
        match *m {
            Message::Sync { .. } if self.triggered => {
                self.syncs_after_trigger += 1;
                if self.cycles.is_some_and(|c| self.syncs_after_trigger >= c) {
                    return Progress::Done;
                }
            }
            Message::Setpoint { node, .. } | Message::PositionRamp { node, .. }
                if node == self.ids.controller && !self.triggered =>
            {
                self.triggered = true;
                self.trigger_row = Some(self.rows.len());
                return Progress::Triggered;
            }
            Message::EncoderSample {
                node, counts, seq, ..
            } if node == self.ids.encoder => self.sample(counts, seq),
            Message::DriveStatus {
                node,
                seq,
                applied_hz,
                ..
            } if node == self.ids.driver => return self.status(seq, applied_hz),
            _ => {}
        }
        Progress::Nothing
    }

    fn sample(&mut self, counts: i32, seq: u16) {
        // A repeat, or an older sample (a replay): the recording goes forward only.
        if self
            .last
            .is_some_and(|(s, ..)| seq == s || seq.wrapping_sub(s) >= 0x8000)
        {
            return;
        }
        let total = self.counts.unwrap(counts);
        let pos = total as f64 * self.deg_per_count;
        // A count difference over however many cycles passed (lost samples included). The
        // first sample has none: it only starts the differences (no row claims a velocity
        // that was not measured).
        let Some((s, c, p)) = self.last else {
            self.last = Some((seq, 0, pos));
            return;
        };
        let steps = seq.wrapping_sub(s).max(1);
        let cycle = c + u64::from(steps);
        self.last = Some((seq, cycle, pos));
        let vel = (pos - p) / (self.ts * f64::from(steps));
        self.pending.push_back((seq, cycle, pos, vel));
        while self.pending.len() > 4 {
            self.pending.pop_front();
        }
    }

    fn status(&mut self, seq: u16, applied_hz: i32) -> Progress {
        let Some(i) = self.pending.iter().position(|(s, ..)| *s == seq) else {
            return Progress::Nothing;
        };
        let (_, cycle, pos, vel) = self.pending[i];
        // Samples older than this one will not be answered any more.
        self.pending.drain(..=i);
        self.rows.push_back(Row {
            cycle,
            u_hz: f64::from(applied_hz),
            position_deg: pos,
            velocity_deg_s: vel,
        });
        if let (false, Trigger::Setpoint { pretrigger }) = (self.triggered, self.trigger) {
            while self.rows.len() > pretrigger {
                self.rows.pop_front();
            }
            if !self.armed && self.rows.len() >= pretrigger {
                self.armed = true;
                return Progress::Armed;
            }
        }
        Progress::Nothing
    }

    pub fn triggered(&self) -> bool {
        self.triggered
    }

    /// Cycles missing between the kept rows: a sample or a status never seen (lost frames).
    /// The file's time then has gaps, which identification refuses.
    pub fn missing(&self) -> u32 {
        self.rows
            .iter()
            .zip(self.rows.iter().skip(1))
            .map(|(a, b)| b.cycle.saturating_sub(a.cycle).saturating_sub(1))
            .sum::<u64>()
            .min(u32::MAX.into()) as u32
    }

    /// Index of the first row at or after the trigger.
    pub fn trigger_row(&self) -> Option<usize> {
        self.trigger_row
    }

    /// `t_s, u_hz, position_deg, velocity_deg_s`, time from the first kept row.
    pub fn rows(&self) -> Vec<[f64; 4]> {
        let Some(first) = self.rows.front().map(|r| r.cycle) else {
            return Vec::new();
        };
        self.rows
            .iter()
            .map(|r| {
                [
                    (r.cycle - first) as f64 * self.ts,
                    r.u_hz,
                    r.position_deg,
                    r.velocity_deg_s,
                ]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use torus_protocol::can::{DriveState, SetpointMode};

    const IDS: AxisNodes = AxisNodes {
        encoder: 1,
        driver: 2,
        controller: 3,
    };

    fn sample(seq: u16, counts: i32) -> Message {
        Message::EncoderSample {
            node: IDS.encoder,
            counts,
            seq,
            edge_age_us: 0,
        }
    }

    fn status(seq: u16, hz: i32) -> Message {
        Message::DriveStatus {
            node: IDS.driver,
            state: DriveState::Enabled,
            faults: 0,
            seq,
            applied_hz: hz,
        }
    }

    fn setpoint() -> Message {
        Message::Setpoint {
            node: IDS.controller,
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 15.0,
        }
    }

    /// 101 600 counts/rev with ts = 0.01: 10 counts per cycle is 3.543 deg/s.
    fn cycle(r: &mut AxisRecorder, seq: u16) -> Vec<Progress> {
        let c = i32::from(seq) * 10;
        [
            Message::Sync { cycle: seq.into() },
            sample(seq, c),
            status(seq, 1000 * i32::from(seq)),
        ]
        .iter()
        .map(|m| r.observe(m))
        // As `torus record` does: nothing more once done.
        .scan(false, |done, p| {
            let was = *done;
            *done |= p == Progress::Done;
            (!was).then_some(p)
        })
        .collect()
    }

    #[test]
    fn pairs_samples_with_their_statuses_by_seq() {
        let mut r = AxisRecorder::new(IDS, 101_600.0, 0.01, Trigger::Immediate, None);
        r.observe(&sample(1, 0)); // starts the differences: no row
        r.observe(&status(1, 3));
        r.observe(&sample(2, 10));
        r.observe(&status(2, 5));
        r.observe(&status(2, 5)); // a repeat is no second row
        r.observe(&sample(3, 20)); // its status is lost
        r.observe(&sample(4, 30));
        r.observe(&sample(2, 10)); // replayed: ignored
        r.observe(&status(4, 7));
        let rows = r.rows();
        assert_eq!(rows.len(), 2, "{rows:?}");
        assert_eq!(rows[0][1], 5.0);
        assert_eq!(rows[1][0], 0.02);
        assert_eq!(rows[1][1], 7.0);
        let v = 10.0 * 360.0 / 101_600.0 / 0.01;
        assert!((rows[1][3] - v).abs() < 1e-9, "{rows:?}");
        assert_eq!(r.missing(), 1);
    }

    #[test]
    fn velocity_spans_lost_samples() {
        let mut r = AxisRecorder::new(IDS, 101_600.0, 0.01, Trigger::Immediate, None);
        for m in [
            sample(1, 0),
            sample(2, 10),
            status(2, 0),
            sample(5, 40),
            status(5, 0),
        ] {
            r.observe(&m);
        }
        let v = 10.0 * 360.0 / 101_600.0 / 0.01;
        let rows = r.rows();
        assert!((rows[1][3] - v).abs() < 1e-9, "{rows:?}");
        assert!((rows[1][0] - 0.03).abs() < 1e-12);
        assert_eq!(r.missing(), 2);
    }

    #[test]
    fn counts_unwrap_across_the_32_bit_wrap() {
        let mut r = AxisRecorder::new(IDS, 101_600.0, 0.01, Trigger::Immediate, None);
        for m in [
            sample(1, i32::MAX - 14),
            sample(2, i32::MAX - 4),
            status(2, 0),
            sample(3, i32::MIN + 5),
            status(3, 0),
        ] {
            r.observe(&m);
        }
        let rows = r.rows();
        let dp = rows[1][2] - rows[0][2];
        assert!((dp - 10.0 * 360.0 / 101_600.0).abs() < 1e-9, "{dp}");
        assert!((rows[1][3] - rows[0][3]).abs() < 1e-9, "{rows:?}");
    }

    #[test]
    fn setpoint_trigger_keeps_the_window_before_it_and_counts_cycles_after() {
        let trigger = Trigger::Setpoint { pretrigger: 5 };
        let mut r = AxisRecorder::new(IDS, 101_600.0, 0.01, trigger, Some(3));
        let mut armed_at = None;
        for seq in 1..=20 {
            if cycle(&mut r, seq).contains(&Progress::Armed) {
                armed_at = Some(seq);
            }
        }
        // Cycle 1's sample only starts the differences: 2..=6 fill the window.
        assert_eq!(armed_at, Some(6), "armed once the window is full");
        assert!(!r.triggered());
        assert_eq!(r.observe(&setpoint()), Progress::Triggered);
        assert_eq!(r.observe(&setpoint()), Progress::Nothing);
        let mut done = false;
        for seq in 21..=30 {
            if cycle(&mut r, seq).contains(&Progress::Done) {
                done = true;
                break;
            }
        }
        assert!(done);
        let rows = r.rows();
        // 16..=20 before the trigger; SYNCs 21, 22, 23 after it, the third ending the run
        // before its sample.
        assert_eq!(rows.len(), 5 + 2, "{rows:?}");
        assert_eq!(r.trigger_row(), Some(5));
        assert_eq!(rows[0][0], 0.0);
        assert_eq!(rows[0][1], 16_000.0);
        assert!((rows[6][0] - 0.06).abs() < 1e-12);
        assert_eq!(r.missing(), 0);
    }

    #[test]
    fn time_runs_on_across_the_16_bit_seq_wrap() {
        // 70 000 cycles (11.7 min) through seq = 65 535 → 0.
        let mut r = AxisRecorder::new(IDS, 101_600.0, 0.01, Trigger::Immediate, None);
        for k in 0..70_000u32 {
            let seq = k as u16;
            r.observe(&sample(seq, k as i32));
            r.observe(&status(seq, 0));
        }
        let rows = r.rows();
        assert_eq!(rows.len(), 69_999);
        assert!(
            rows.windows(2)
                .all(|w| (w[1][0] - w[0][0] - 0.01).abs() < 1e-9)
        );
        assert!((rows[69_998][0] - 699.98).abs() < 1e-6);
        assert_eq!(r.missing(), 0);
    }

    #[test]
    fn other_nodes_frames_are_ignored() {
        let mut r = AxisRecorder::new(IDS, 101_600.0, 0.01, Trigger::Immediate, None);
        let other = Message::EncoderSample {
            node: 9,
            counts: 1,
            seq: 1,
            edge_age_us: 0,
        };
        r.observe(&other);
        r.observe(&status(1, 0));
        assert!(r.rows().is_empty());
    }
}
