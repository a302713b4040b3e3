//! Driver node: the only node that moves a motor, so the one that must stop it.
//!
//! State machine (CiA 402 in spirit): `Disabled` → enable → `Ready` (power stage on, 0 Hz) →
//! first valid command → `Enabled`. Any fault — command watchdog, e-stop, hardware error —
//! zeroes the output, drops the enable line and latches `Fault`; only a clear leaves it, and
//! only to `Disabled`, so motion always needs a fresh explicit enable.
//!
//! The watchdog is fed by valid `DriveCommand` frames for the current SYNC cycle and by
//! nothing else (not heartbeats, polls or status traffic): a monitor that keeps talking to the
//! drive cannot keep a motor alive. Commands for another cycle — for example frames that sat
//! in a transmit queue while the bus was down and arrive in a burst when it comes back — are
//! counted as stale and never applied.
//!
//! One command per cycle: a second for the same cycle is applied only if it is zero (stopping
//! is always allowed: a faulting controller zeroes the cycle it has already commanded). A
//! second, different, non-zero one means two senders command this drive — an impostor with
//! the controller's frames, or two controllers configured for one axis — and faults the drive
//! `Impostor`.

use std::collections::VecDeque;
use std::time::Duration;

use torus_protocol::Message;
use torus_protocol::can::{DriveState, FaultCode, MountCommandKind, NodeRole, NodeState};

use crate::bus::{BusError, CanBus};
use crate::hardware::{DriveHardware, HwError};
use crate::node::{BusCounters, Timing, cycle_after};
use crate::runtime::{self, DriveBackend, Effects, HwDone, HwRequest, NodeCore, NodeTime};
use crate::timing::TimingReport;

pub struct DriverNode<H> {
    pub id: u8,
    /// 0 = ascension, 1 = declination (bit in mount-command masks).
    pub axis: u8,
    pub hw: H,
    pub timing: Timing,
    /// Output clamp (Hz), at most the drive's 350 kHz.
    pub limit_hz: i32,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct DriverReport {
    pub state: Option<u8>,
    pub fault: Option<u8>,
    pub applied_commands: u64,
    pub stale_commands: u64,
    /// Stale commands that arrived while Enabled. In lock-step (stepped SYNC) this stays 0;
    /// stale commands just after an enable are expected (SYNC ran ahead while disabled).
    pub stale_while_enabled: u64,
    pub ignored_commands: u64,
    /// Repeats of the command already applied for a cycle.
    pub duplicate_commands: u64,
    pub clamped_commands: u64,
    pub stale_syncs: u64,
    pub last_applied_hz: i32,
    pub bus: BusCounters,
    pub timing: TimingReport,
}

impl<H: DriveHardware> DriverNode<H> {
    pub async fn run<B: CanBus>(
        self,
        bus: B,
        stop: impl std::future::Future<Output = ()> + Send,
    ) -> Result<DriverReport, BusError> {
        let core = DriverCore::new(self.id, self.axis, &self.timing, self.limit_hz);
        runtime::run(core, bus, DriveBackend(self.hw), &self.timing, stop).await
    }
}

/// Why the core asked for a hardware request: what its outcome means.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Purpose {
    /// A drive command for cycle `seq`: on success the drive is Enabled and reports it.
    Command { hz: i32, seq: u16 },
    /// Enable on request: on success, Ready at 0 Hz.
    Enable,
    /// A zero output that must work (after an enable, on a disable).
    Zero,
    /// Stopping the motor on a fault or exit: best effort, the enable line is what stops it.
    BestEffort,
}

/// The driver node's state machine.
pub struct DriverCore {
    id: u8,
    axis: u8,
    watchdog_periods: u32,
    /// Wall-clock backstop for when SYNC itself is lost (`None` when SYNC is stepped).
    wall_timeout: Option<Duration>,
    limit: i32,
    state: DriveState,
    fault: Option<FaultCode>,
    applied_hz: i32,
    cycle: Option<u32>,
    /// SYNCs seen since the last valid command (while Ready/Enabled).
    missed: u32,
    /// The command taken for a cycle (seq, Hz after the clamp): a second must agree.
    commanded: Option<(u16, i32)>,
    /// The last id seen flooding the bus, and the cycle it was seen in: named when the
    /// watchdog trips soon after.
    flood: Option<(u16, Option<u32>)>,
    /// A fault report that did not get onto the bus, to send again.
    unsent_fault: Option<Message>,
    last_command: Duration,
    /// Hardware requests asked for and not yet answered, oldest first.
    asked: VecDeque<Purpose>,
    r: DriverReport,
}

impl DriverCore {
    pub fn new(id: u8, axis: u8, timing: &Timing, limit_hz: i32) -> Self {
        // The backstop: `sync_loss_ms`, and never less than the period watchdog plus half a
        // period of slack.
        let periods =
            Duration::from_secs_f64(timing.period_s * (f64::from(timing.watchdog_periods) + 0.5));
        let wall_timeout = periods.max(Duration::from_millis(timing.sync_loss_ms));
        Self {
            id,
            axis,
            watchdog_periods: timing.watchdog_periods,
            wall_timeout: timing.wall_clock.then_some(wall_timeout),
            limit: limit_hz.clamp(0, torus_protocol::can::DRIVE_LIMIT_HZ),
            state: DriveState::Disabled,
            fault: None,
            applied_hz: 0,
            cycle: None,
            missed: 0,
            commanded: None,
            flood: None,
            unsent_fault: None,
            last_command: Duration::ZERO,
            asked: VecDeque::new(),
            r: DriverReport::default(),
        }
    }

    fn ask(&mut self, request: HwRequest, purpose: Purpose, out: &mut Effects) {
        self.asked.push_back(purpose);
        out.hardware(request);
    }

    fn write(&mut self, hz: i32, purpose: Purpose, out: &mut Effects) {
        let cycle = self.cycle.unwrap_or(0);
        let hz = f64::from(hz);
        self.ask(HwRequest::Write { cycle, hz }, purpose, out);
    }

    /// Zero, disable, latch, and report the fault if it is new.
    fn fault_now(&mut self, code: FaultCode, detail: u32, out: &mut Effects) {
        let new = self.state != DriveState::Fault;
        self.state = DriveState::Fault;
        self.fault.get_or_insert(code);
        self.applied_hz = 0;
        self.stop_motor(out);
        if !new {
            return;
        }
        let window = self.watchdog_periods + 1;
        let recent = self.flood.filter(|&(_, seen)| match (seen, self.cycle) {
            (Some(seen), Some(now)) => now.wrapping_sub(seen) <= window,
            _ => true,
        });
        match recent {
            // The drive's status bits have no room for `BusFlood`: a watchdog trip is what it
            // knows, and the log says what starved it (the controllers report the flood).
            Some((id, _)) if code == FaultCode::CommandTimeout => tracing::warn!(
                node = self.id,
                ?code,
                detail,
                "drive faulted while id {id:#05X} floods the bus: output zero, enable low, latched"
            ),
            _ => tracing::warn!(
                node = self.id,
                ?code,
                detail,
                "drive faulted: output zero, enable low, latched"
            ),
        }
        out.send(Message::Fault {
            node: self.id,
            code,
            detail,
        });
        if let Some(c) = self.cycle {
            // Bits, as on every other status (every code a drive latches fits in 8).
            out.send(self.status(c as u16, code.bit() as u8, 0));
        }
    }

    fn stop_motor(&mut self, out: &mut Effects) {
        self.write(0, Purpose::BestEffort, out);
        self.ask(HwRequest::Enable(false), Purpose::BestEffort, out);
    }

    fn status(&self, seq: u16, faults: u8, applied_hz: i32) -> Message {
        Message::DriveStatus {
            node: self.id,
            state: self.state,
            faults,
            seq,
            applied_hz,
        }
    }

    fn live(&self) -> bool {
        matches!(self.state, DriveState::Ready | DriveState::Enabled)
    }

    fn on_sync(&mut self, cycle: u32, out: &mut Effects) {
        if self.cycle.is_some_and(|c| !cycle_after(cycle, c)) {
            self.r.stale_syncs += 1;
            return;
        }
        self.cycle = Some(cycle);
        if self.live() {
            self.missed += 1;
            if self.missed > self.watchdog_periods {
                self.fault_now(FaultCode::CommandTimeout, self.missed - 1, out);
            }
        }
        // Nothing to wait for in these states: report the cycle now.
        if matches!(self.state, DriveState::Disabled | DriveState::Fault) {
            // Bits, as the controller and the heartbeat carry them (every code fits in 8).
            let faults = self.fault.map_or(0, |f| f.bit() as u8);
            out.send(self.status(cycle as u16, faults, 0));
        }
    }

    fn on_command(&mut self, hz: i32, seq: u16, out: &mut Effects) {
        match (self.state, self.cycle) {
            (DriveState::Ready | DriveState::Enabled, Some(c)) if seq == c as u16 => {
                let clamped = hz.clamp(-self.limit, self.limit);
                match self.commanded {
                    Some((s, taken)) if s == seq && taken == clamped => {
                        self.r.duplicate_commands += 1;
                        return;
                    }
                    Some((s, _)) if s == seq && clamped != 0 => {
                        self.fault_now(FaultCode::Impostor, u32::from(self.id), out);
                        return;
                    }
                    _ => {}
                }
                self.commanded = Some((seq, clamped));
                if clamped != hz {
                    self.r.clamped_commands += 1;
                }
                self.write(clamped, Purpose::Command { hz: clamped, seq }, out);
            }
            (state @ (DriveState::Ready | DriveState::Enabled), _) => {
                self.r.stale_commands += 1;
                if state == DriveState::Enabled {
                    self.r.stale_while_enabled += 1;
                }
                tracing::debug!(node = self.id, seq, cycle = ?self.cycle, "stale drive command not applied");
            }
            _ => self.r.ignored_commands += 1,
        }
    }

    fn on_mount_command(&mut self, command: MountCommandKind, out: &mut Effects) {
        match command {
            MountCommandKind::Enable if self.state == DriveState::Disabled => {
                self.ask(HwRequest::Enable(true), Purpose::Enable, out);
            }
            MountCommandKind::Disable if self.state != DriveState::Fault => {
                self.write(0, Purpose::Zero, out);
                self.ask(HwRequest::Enable(false), Purpose::BestEffort, out);
                self.applied_hz = 0;
                self.state = DriveState::Disabled;
            }
            MountCommandKind::ClearFaults if self.state == DriveState::Fault => {
                self.state = DriveState::Disabled;
                self.fault = None;
                self.unsent_fault = None;
            }
            _ => {}
        }
    }
}

impl NodeCore for DriverCore {
    type Report = DriverReport;
    const ROLE: NodeRole = NodeRole::Driver;

    fn id(&self) -> u8 {
        self.id
    }

    /// Power-up: enable line low, output zero.
    fn on_start(&mut self, out: &mut Effects) {
        self.ask(HwRequest::Enable(false), Purpose::BestEffort, out);
    }

    fn on_message(&mut self, _now: NodeTime, msg: Message, out: &mut Effects) {
        match msg {
            Message::Sync { cycle } => self.on_sync(cycle, out),
            Message::DriveCommand { node, hz, seq } if node == self.id => {
                self.on_command(hz, seq, out)
            }
            Message::MountCommand { command, axes } if axes.contains(self.axis) => {
                self.on_mount_command(command, out)
            }
            Message::EStop { .. } => self.fault_now(FaultCode::EStop, 0, out),
            _ => {}
        }
    }

    fn on_hardware(
        &mut self,
        now: NodeTime,
        _request: HwRequest,
        result: Result<HwDone, HwError>,
        out: &mut Effects,
    ) {
        let Some(purpose) = self.asked.pop_front() else {
            return;
        };
        match (purpose, result) {
            (Purpose::BestEffort, _) => {}
            (Purpose::Command { hz, seq }, Ok(_)) => {
                // A fault (e-stop, watchdog) between the ask and now leaves it latched.
                if !self.live() {
                    return;
                }
                self.applied_hz = hz;
                self.state = DriveState::Enabled;
                self.missed = 0;
                self.last_command = now.since_start;
                self.r.applied_commands += 1;
                out.cycle_done();
                out.send(self.status(seq, 0, hz));
            }
            (Purpose::Enable, Ok(_)) => {
                self.state = DriveState::Ready;
                self.missed = 0;
                self.last_command = now.since_start;
                self.write(0, Purpose::Zero, out);
            }
            (Purpose::Zero, Ok(_)) => self.applied_hz = 0,
            (Purpose::Enable, Err(e)) => {
                tracing::error!(node = self.id, "enable failed: {e}");
                self.fault_now(FaultCode::Hardware, 0, out);
            }
            (Purpose::Command { .. } | Purpose::Zero, Err(e)) => {
                tracing::error!(node = self.id, "drive write failed: {e}");
                self.fault_now(FaultCode::Hardware, 0, out);
            }
        }
    }

    fn on_send_failed(&mut self, msg: &Message) {
        if matches!(msg, Message::Fault { .. }) {
            self.unsent_fault = Some(*msg);
        }
    }

    fn on_bus_flood(&mut self, _now: NodeTime, id: u16, _out: &mut Effects) {
        self.flood = Some((id, self.cycle));
    }

    fn deadline(&self) -> Option<Duration> {
        let timeout = self.wall_timeout?;
        self.live().then(|| self.last_command + timeout)
    }

    fn on_deadline(&mut self, now: NodeTime, out: &mut Effects) {
        let Some(timeout) = self.wall_timeout else {
            return;
        };
        let silent = now.since_start.saturating_sub(self.last_command);
        if self.live() && silent >= timeout {
            let ms = silent.as_millis().min(u32::MAX.into()) as u32;
            self.fault_now(FaultCode::CommandTimeout, ms, out);
        }
    }

    fn on_heartbeat(&mut self, _now: NodeTime, out: &mut Effects) {
        // A fault report the bus refused (a saturated bus) goes again until it gets out.
        if let Some(m) = self.unsent_fault.take() {
            out.send(m);
        }
        let state = match self.state {
            DriveState::Disabled => NodeState::PreOperational,
            DriveState::Ready | DriveState::Enabled => NodeState::Operational,
            DriveState::Fault => NodeState::Fault,
        };
        out.heartbeat(state, self.fault.map_or(0, |f| f.bit()));
    }

    /// Process exit: stop the motor (the report still says how the drive stood).
    fn on_stop(&mut self, out: &mut Effects) {
        self.stop_motor(out);
    }

    fn report(&self, stats: &runtime::RuntimeStats) -> DriverReport {
        DriverReport {
            state: Some(self.state as u8),
            fault: self.fault.map(|f| f as u8),
            last_applied_hz: self.applied_hz,
            bus: stats.bus,
            timing: stats.timing,
            ..self.r
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::runtime::Effect;
    use torus_protocol::can::AxisMask;

    /// A core and a stand-in for the shell that answers every hardware request with `ok`.
    struct Bench {
        core: DriverCore,
        hw_ok: bool,
        writes: Vec<f64>,
        enables: Vec<bool>,
    }

    impl Bench {
        fn new(wall_clock: bool) -> Self {
            let mut b = Self {
                core: DriverCore::new(2, 0, &Timing::for_tests(wall_clock), 300_000),
                hw_ok: true,
                writes: vec![],
                enables: vec![],
            };
            let mut out = Effects::default();
            b.core.on_start(&mut out);
            b.carry_out(0.0, out);
            b
        }

        fn carry_out(&mut self, t: f64, mut out: Effects) -> Vec<Message> {
            let mut queue: VecDeque<Effect> = out.take().into();
            let mut sent = vec![];
            while let Some(e) = queue.pop_front() {
                match e {
                    Effect::Send(m) => sent.push(m),
                    Effect::Hardware(r) => {
                        match r {
                            HwRequest::Write { hz, .. } => self.writes.push(hz),
                            HwRequest::Enable(on) => self.enables.push(on),
                            HwRequest::Read { .. } => unreachable!("a drive does not read"),
                        }
                        let result = if self.hw_ok {
                            Ok(HwDone::Written)
                        } else {
                            Err(HwError::Protocol("unplugged".into()))
                        };
                        let mut more = Effects::default();
                        self.core.on_hardware(NodeTime::at(t), r, result, &mut more);
                        queue.extend(more.take());
                    }
                    _ => {}
                }
            }
            sent
        }

        fn msg(&mut self, t: f64, m: Message) -> Vec<Message> {
            let mut out = Effects::default();
            self.core.on_message(NodeTime::at(t), m, &mut out);
            self.carry_out(t, out)
        }

        fn enable(&mut self) {
            let m = Message::MountCommand {
                command: MountCommandKind::Enable,
                axes: AxisMask::ASCENSION,
            };
            self.msg(0.0, m);
        }

        fn command(&mut self, t: f64, hz: i32, seq: u16) -> Vec<Message> {
            self.msg(t, Message::DriveCommand { node: 2, hz, seq })
        }
    }

    #[test]
    fn powers_up_disabled_and_reports_each_cycle() {
        let mut b = Bench::new(false);
        assert_eq!(b.enables, [false]);
        let sent = b.msg(0.0, Message::Sync { cycle: 1 });
        assert!(matches!(
            sent[..],
            [Message::DriveStatus {
                state: DriveState::Disabled,
                seq: 1,
                ..
            }]
        ));
        assert!(b.command(0.0, 1000, 1).is_empty(), "disabled: not applied");
        assert_eq!(b.core.r.ignored_commands, 1);
    }

    #[test]
    fn enable_then_commands_for_the_current_cycle_only() {
        let mut b = Bench::new(false);
        b.enable();
        assert_eq!(b.enables, [false, true]);
        assert_eq!(b.core.state, DriveState::Ready);
        b.msg(0.01, Message::Sync { cycle: 1 });
        let sent = b.command(0.01, 400_000, 1);
        assert_eq!(
            sent,
            [Message::DriveStatus {
                node: 2,
                state: DriveState::Enabled,
                faults: 0,
                seq: 1,
                applied_hz: 300_000
            }],
            "clamped to the configured limit"
        );
        assert_eq!(b.writes.last(), Some(&300_000.0));
        assert!(
            b.command(0.01, 1000, 0).is_empty(),
            "another cycle's command is stale"
        );
        assert_eq!((b.core.r.stale_commands, b.core.r.clamped_commands), (1, 1));
    }

    #[test]
    fn a_second_different_command_for_a_cycle_faults_impostor_but_zero_is_taken() {
        let mut b = Bench::new(false);
        b.enable();
        b.msg(0.01, Message::Sync { cycle: 1 });
        b.command(0.01, 1000, 1);
        assert!(
            b.command(0.01, 1000, 1).is_empty(),
            "a repeat is not applied again"
        );
        assert_eq!(b.core.r.duplicate_commands, 1);
        // A faulting controller zeroes the cycle it commanded: stopping is always allowed.
        b.command(0.01, 0, 1);
        assert_eq!(
            (b.writes.last(), b.core.state),
            (Some(&0.0), DriveState::Enabled)
        );
        // Two senders disagreeing on a non-zero command: nothing acts on either.
        b.msg(0.02, Message::Sync { cycle: 2 });
        b.command(0.02, 2000, 2);
        let sent = b.command(0.02, -90_000, 2);
        assert!(
            sent.iter().any(|m| matches!(
                m,
                Message::Fault {
                    code: FaultCode::Impostor,
                    detail: 2,
                    ..
                }
            )),
            "{sent:?}"
        );
        assert!(sent.iter().any(|m| matches!(
            m,
            Message::DriveStatus { state: DriveState::Fault, faults, .. }
                if *faults == FaultCode::Impostor.bit() as u8
        )));
        assert_eq!(
            (b.writes.last(), b.enables.last()),
            (Some(&0.0), Some(&false))
        );
        assert_eq!(b.core.state, DriveState::Fault);
    }

    #[test]
    fn every_code_a_drive_latches_fits_its_status_bits() {
        for code in [
            FaultCode::CommandTimeout,
            FaultCode::EStop,
            FaultCode::Hardware,
            FaultCode::Impostor,
        ] {
            assert!(code.bit() <= u32::from(u8::MAX), "{code:?}");
        }
    }

    #[test]
    fn watchdog_e_stop_and_clear() {
        let mut b = Bench::new(false);
        b.enable();
        let mut faults = vec![];
        for cycle in 1..=4 {
            faults.extend(b.msg(0.0, Message::Sync { cycle }));
        }
        assert!(
            faults.iter().any(|m| matches!(
                m,
                Message::Fault {
                    code: FaultCode::CommandTimeout,
                    detail: 3,
                    ..
                }
            )),
            "{faults:?}"
        );
        assert_eq!(b.core.state, DriveState::Fault);
        assert_eq!(b.enables.last(), Some(&false), "enable dropped");
        // Its status carries the fault as a bit, like the controller's.
        let status = b.msg(0.0, Message::Sync { cycle: 5 });
        assert!(
            status.iter().any(|m| matches!(
                m,
                Message::DriveStatus { faults, .. } if u32::from(*faults) == FaultCode::CommandTimeout.bit()
            )),
            "{status:?}"
        );
        // Latched: enable does nothing until a clear, which leaves it Disabled.
        b.enable();
        assert_eq!(b.core.state, DriveState::Fault);
        b.msg(
            0.0,
            Message::MountCommand {
                command: MountCommandKind::ClearFaults,
                axes: AxisMask::BOTH,
            },
        );
        assert_eq!(b.core.state, DriveState::Disabled);
        b.enable();
        let sent = b.msg(0.0, Message::EStop { source: 9 });
        assert!(matches!(
            sent[0],
            Message::Fault {
                code: FaultCode::EStop,
                ..
            }
        ));
        assert!(
            b.msg(0.0, Message::EStop { source: 9 }).is_empty(),
            "reported once"
        );
    }

    #[test]
    fn a_failed_write_faults_the_drive() {
        let mut b = Bench::new(false);
        b.enable();
        b.msg(0.0, Message::Sync { cycle: 1 });
        b.hw_ok = false;
        let sent = b.command(0.0, 1000, 1);
        assert!(matches!(
            sent[..],
            [
                Message::Fault {
                    code: FaultCode::Hardware,
                    ..
                },
                Message::DriveStatus {
                    state: DriveState::Fault,
                    ..
                }
            ]
        ));
    }

    #[test]
    fn wall_clock_backstop_when_sync_is_lost() {
        let mut b = Bench::new(true);
        assert_eq!(b.core.deadline(), None, "disabled: nothing to supervise");
        b.enable();
        // max(3.5 periods, 200 ms) after the enable.
        assert_eq!(b.core.deadline(), Some(Duration::from_millis(200)));
        let mut out = Effects::default();
        b.core.on_deadline(NodeTime::at(0.25), &mut out);
        let sent = b.carry_out(0.25, out);
        assert!(matches!(
            sent[0],
            Message::Fault {
                code: FaultCode::CommandTimeout,
                detail: 250,
                ..
            }
        ));
        assert_eq!(b.core.deadline(), None);
    }

    #[test]
    fn stopping_stops_the_motor_but_reports_the_drive_as_it_stood() {
        let mut b = Bench::new(false);
        b.enable();
        let mut out = Effects::default();
        b.core.on_stop(&mut out);
        b.carry_out(0.0, out);
        assert_eq!(b.writes.last(), Some(&0.0));
        assert_eq!(b.enables.last(), Some(&false));
        let r = b.core.report(&runtime::RuntimeStats::default());
        assert_eq!((r.state, r.fault), (Some(DriveState::Ready as u8), None));
    }
}
