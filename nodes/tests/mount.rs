//! The telescope layer over the bus: the mount coordinator among the axis nodes on the
//! in-memory hub, stepped SYNC and tokio's paused clock, so ten minutes of tracking take
//! seconds and every run is the same. The encoder quantises (whole counts, 12.76″).

mod common;

use std::time::Duration;

use common::*;
use torus_control::astro::{self, Star, Utc};
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::Controller;
use torus_control::mount::{AxisAngles, AxisZone, separation_arcsec};
use torus_control::plant::MeasurementConfig;
use torus_control::pointing::{PointingModel, PointingTerms};
use torus_nodes::bus::MemoryBus;
use torus_nodes::mount::{MountNode, MountSetup};
use torus_nodes::plant::lock;
use torus_nodes::system::{RunningSystem, Tool};
use torus_protocol::Message;
use torus_protocol::can::{
    AxisMask, GuideDirection, PierSideCode, RefusalCode, SettingKey, TelescopeAxis,
    TelescopeCommandKind, TelescopeRequest, TelescopeState,
};
use torus_protocol::nodes::NodeIds;

const LONG: Duration = Duration::from_secs(3600);
/// 2026-12-12 03:00 UTC, 22:00 in Bogotá.
const EPOCH: &str = "2026-12-12T03:00:00Z";
/// Betelgeuse (Hipparcos, ICRS): about 2.5 h east of the meridian at the epoch.
const BETELGEUSE: (f64, f64) = (5.919_529, 7.407_064);

/// The mount at the observatory, its simulated clock starting at [`EPOCH`].
fn mount() -> MountSetup {
    mount_setup(Utc::parse_rfc3339(EPOCH).expect("epoch"))
}

struct Telescope {
    setup: MountSetup,
    sys: RunningSystem,
    tool: Tool<MemoryBus>,
    mount: tokio::task::JoinHandle<
        Result<torus_nodes::mount::MountReport, torus_nodes::bus::BusError>,
    >,
    stop: tokio::sync::watch::Sender<bool>,
}

impl Telescope {
    async fn start(setup: MountSetup) -> Self {
        Self::start_with(setup, None).await
    }

    /// With the mount node writing its pointing model to `pointing_file`.
    async fn start_with(setup: MountSetup, pointing_file: Option<std::path::PathBuf>) -> Self {
        Self::start_with_files(setup, pointing_file, None).await
    }

    /// With the mount node writing its pointing model and its settings to these files.
    async fn start_with_files(
        setup: MountSetup,
        pointing_file: Option<std::path::PathBuf>,
        settings_file: Option<std::path::PathBuf>,
    ) -> Self {
        Self::start_laws(setup, pointing_file, settings_file, |a| {
            pid(a, LoopKind::Velocity)
        })
        .await
    }

    /// With the velocity loops running `velocity` (the position loops their PID).
    async fn start_laws(
        setup: MountSetup,
        pointing_file: Option<std::path::PathBuf>,
        settings_file: Option<std::path::PathBuf>,
        velocity: impl Fn(Axis) -> Controller,
    ) -> Self {
        let ids = NodeIds::default();
        let meas = MeasurementConfig {
            quantise: true,
            ..Default::default()
        };
        let sys = spawn(setup_laws(stepped(), false, meas, velocity));
        let (stop, mut rx) = tokio::sync::watch::channel(false);
        let node = MountNode {
            id: ids.mount,
            ids,
            timing: timing(false),
            setup: setup.clone(),
            pointing_file,
            settings_file,
            enable_at_power_up: true,
        };
        let bus = sys.attach().expect("attach");
        let mount = tokio::spawn(node.run(bus, async move {
            let _ = rx.wait_for(|s| *s).await;
        }));
        let mut tool = sys.tool(ids.tool).expect("tool");
        tool.wait_syncs(5, LONG).await.expect("SYNC");
        tool.enable(AxisMask::BOTH, LONG).await.expect("enable");
        tool.wait_syncs(5, LONG).await.expect("SYNC");
        Self {
            setup,
            sys,
            tool,
            mount,
            stop,
        }
    }

    async fn command(&mut self, command: TelescopeCommandKind) {
        self.tool.send(Message::TelescopeCommand { command }).await;
    }

    async fn goto(&mut self, ra_h: f64, dec_deg: f64) {
        let (ra_h, dec_deg) = (ra_h as f32, dec_deg as f32);
        self.tool
            .send(Message::TelescopeGoto { ra_h, dec_deg })
            .await;
    }

    /// The first status within 20 cycles that matches (the answer to a command comes at
    /// once, but a periodic one sent just before it may come first); the last one seen if
    /// none does.
    async fn answer(&mut self, pred: impl Fn(&Message) -> bool) -> Message {
        let mut seen = None;
        let mut syncs = 0;
        self.tool
            .wait_for(LONG, |m| {
                if matches!(m, Message::Sync { .. }) {
                    syncs += 1;
                }
                let status = matches!(m, Message::TelescopeStatus { .. });
                if status {
                    seen = Some(*m);
                }
                syncs > 20 || (status && pred(m))
            })
            .await
            .expect("status");
        seen.expect("a status frame")
    }

    /// The status frame answering a command (sent at once, before the next SYNC's).
    async fn status(&mut self) -> Message {
        self.tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopeStatus { .. }))
            .await
            .expect("status")
    }

    /// The next TelescopePosition frame's ICRS place.
    async fn reported_position(&mut self) -> (f32, f32) {
        match self
            .tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopePosition { .. }))
            .await
        {
            Some(Message::TelescopePosition { ra_h, dec_deg, .. }) => (ra_h, dec_deg),
            other => panic!("no position frame: {other:?}"),
        }
    }

    /// The flags of the next TelescopeMotion frame (bit 0 tracking, bit 1 at home).
    async fn motion_flags(&mut self) -> u8 {
        match self
            .tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopeMotion { .. }))
            .await
        {
            Some(Message::TelescopeMotion { flags, .. }) => flags,
            other => panic!("no motion frame: {other:?}"),
        }
    }

    /// Unpark, GOTO `(ra_h, dec_deg)` and wait until the mount tracks it.
    async fn unpark_and_track(&mut self, (ra_h, dec_deg): (f64, f64)) {
        self.command(TelescopeCommandKind::Unpark).await;
        self.goto(ra_h, dec_deg).await;
        self.until_state(20_000, TelescopeState::Tracking)
            .await
            .expect("tracking after the slew");
    }

    /// SYNCs until the mount reports `state` (None after `max` cycles).
    async fn until_state(&mut self, max: u32, state: TelescopeState) -> Option<u32> {
        self.until(max, |m| state_of(m).is_some_and(|s| s.0 == state))
            .await
    }

    /// SYNCs until a status matches (None after `max` cycles).
    async fn until(&mut self, max: u32, pred: impl Fn(&Message) -> bool) -> Option<u32> {
        self.tool
            .syncs_until(max, LONG, |m| {
                matches!(m, Message::TelescopeStatus { .. }) && pred(m)
            })
            .await
    }

    /// True pointing (plant positions, not the quantised encoder) vs the target, arcsec, for
    /// every cycle from `from` on: the target from SOFA directly, independent of the node's
    /// interpolation.
    fn tracking_errors(&self, star: Star, from: u32) -> Vec<f64> {
        let p = lock(&self.sys.plant);
        let frame = self.setup.frame;
        let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
        let ts = TS;
        let (ra, dec) = (p.history(0), p.history(1));
        // The mount node's simulated clock: the epoch is SYNC cycle 0.
        ra.iter()
            .zip(dec.iter())
            .filter(|(a, _)| a.cycle >= from && a.cycle % 50 == 0)
            .map(|(a, d)| {
                let t = f64::from(a.cycle) * ts;
                let o = astro::observe(&self.setup.site, epoch.plus_seconds(t), &star)
                    .expect("observe");
                let (h, dd, _) = frame.axes([a.position_deg, d.position_deg]).to_hadec();
                separation_arcsec((o.ha_h * 15.0, o.dec_obs_deg), (h, dd))
            })
            .collect()
    }

    async fn shutdown(self) -> torus_nodes::mount::MountReport {
        let _ = self.stop.send(true);
        let r = self.mount.await.expect("join").expect("mount");
        self.sys.shutdown().await;
        r
    }
}

fn state_of(m: &Message) -> Option<(TelescopeState, RefusalCode, PierSideCode)> {
    match *m {
        Message::TelescopeStatus {
            state,
            refusal,
            pier_side,
            ..
        } => Some((state, refusal, pier_side)),
        _ => None,
    }
}

#[tokio::test(start_paused = true)]
async fn goto_a_star_then_ten_minutes_of_sidereal_tracking() {
    let mut scope = Telescope::start(mount()).await;
    // Parked at power-up: a GOTO is refused until unparked.
    scope.goto(BETELGEUSE.0, BETELGEUSE.1).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.1 != RefusalCode::None))
        .await;
    assert_eq!(
        state_of(&st),
        Some((
            TelescopeState::Parked,
            RefusalCode::Parked,
            PierSideCode::Unknown
        ))
    );
    scope.command(TelescopeCommandKind::Unpark).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 != TelescopeState::Parked))
        .await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Stopped));
    scope.goto(BETELGEUSE.0, BETELGEUSE.1).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 != TelescopeState::Stopped))
        .await;
    let Message::TelescopeStatus {
        state,
        refusal,
        pier_side,
        time_to_target_s,
        ..
    } = st
    else {
        unreachable!()
    };
    assert_eq!(
        (state, refusal),
        (TelescopeState::Slewing, RefusalCode::None),
        "{st:?}"
    );
    // East of the meridian: pier side west.
    assert_eq!(pier_side, PierSideCode::West);
    let slew_cycles = scope
        .until_state(20_000, TelescopeState::Tracking)
        .await
        .expect("tracking after the slew");
    let slewed = f64::from(slew_cycles) * 0.01;
    // The profile, then settling inside one encoder count before tracking starts.
    assert!(
        slewed >= f64::from(time_to_target_s) - 0.1 && slewed < f64::from(time_to_target_s) + 8.0,
        "slew {slewed} s, planned {time_to_target_s} s"
    );
    let tracking_from = lock(&scope.sys.plant).cycle(0).expect("cycle");
    let just_arrived = scope.reported_position().await;
    let off = separation_arcsec(
        (f64::from(just_arrived.0) * 15.0, f64::from(just_arrived.1)),
        (BETELGEUSE.0 * 15.0, BETELGEUSE.1),
    );
    eprintln!("reported position {off:.2}″ from the target as tracking starts");
    assert!(off < 16.0, "{just_arrived:?}: {off}″");
    // Ten minutes of tracking.
    scope.tool.wait_syncs(60_000, LONG).await.expect("SYNC");
    let Message::TelescopeStatus {
        state,
        following_error_arcsec,
        ..
    } = scope.status().await
    else {
        unreachable!()
    };
    assert_eq!(state, TelescopeState::Tracking);
    // What every client reports: the place the mount says it points at (through its model,
    // none here) is the target, within ConformU's 10″; the mount's clock is the epoch plus
    // the simulated time; the tracking flag is set.
    let (mut place, mut clock, mut flags) = (None, None, None);
    scope
        .tool
        .wait_for(LONG, |m| {
            match *m {
                Message::TelescopePosition { ra_h, dec_deg, .. } => place = Some((ra_h, dec_deg)),
                Message::TelescopeClock { utc_s, utc_us, .. } => {
                    clock = Some(f64::from(utc_s) + f64::from(utc_us) * 1e-6)
                }
                Message::TelescopeMotion { flags: f, .. } => flags = Some(f),
                _ => {}
            }
            place.is_some() && clock.is_some() && flags.is_some()
        })
        .await
        .expect("position, clock and motion frames");
    let (ra, dec) = place.expect("place");
    let off = separation_arcsec(
        (f64::from(ra) * 15.0, f64::from(dec)),
        (BETELGEUSE.0 * 15.0, BETELGEUSE.1),
    );
    eprintln!("reported position {off:.2}″ from the target after 10 min of tracking");
    assert!(off < 10.0, "reported {ra} h {dec}°: {off}″ from the target");
    let elapsed = f64::from(lock(&scope.sys.plant).cycle(0).expect("cycle")) * 0.01;
    let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch").unix_seconds();
    let clock = clock.expect("clock");
    assert!(
        (clock - epoch - elapsed).abs() < 0.5,
        "{clock} vs {epoch} + {elapsed}"
    );
    assert_eq!(flags, Some(1), "tracking, not at home");
    // Steady tracking: from 2 minutes on.
    let settle = 12_000;
    let star = Star::at(BETELGEUSE.0, BETELGEUSE.1);
    // From the start of tracking, acquisition included: the position loop takes over from
    // the velocity loop's dithering command and returns on its PI's 28 s tail.
    let e0 = scope.tracking_errors(star, tracking_from);
    let transient = e0.iter().copied().fold(0.0, f64::max);
    let e = scope.tracking_errors(star, tracking_from + settle);
    let rms = (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt();
    let max = e.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "GOTO {slewed:.2} s; tracking from 120 s to the end ({:.0} s): RMS {rms:.2}″, max {max:.2}″ (true pointing vs SOFA; encoder count 12.76″); node's own following error {following_error_arcsec:.1}″",
        e.len() as f64 * 0.5
    );
    let rms0 = (e0.iter().map(|x| x * x).sum::<f64>() / e0.len() as f64).sqrt();
    eprintln!("over all 10 minutes: RMS {rms0:.1}″, max {transient:.1}″");
    assert!(
        transient < 60.0 && rms0 < 15.0,
        "acquisition: RMS {rms0}″, max {transient}″"
    );
    assert!(e.len() >= 900, "{}", e.len());
    // Well inside one encoder count: the loop tracks between counts.
    assert!(rms < 4.0 && max < 10.0, "RMS {rms}″, max {max}″");
    let r = scope.shutdown().await;
    assert_eq!(
        (r.accepted, r.refused, r.flips, r.targets_lost),
        (2, 1, 0, 0),
        "{r:?}"
    );
}

/// Rigel (Hipparcos, ICRS): 18° south and 10 min of RA west of Betelgeuse, same pier side.
const RIGEL: (f64, f64) = (5.242_298, -8.201_638);

/// A GOTO, 30 s of tracking, a second GOTO: how long the second slew takes (s, from the
/// command to tracking, and what the mount planned), and how far from the target the mount
/// reports it points as tracking starts and the true pointing is 20 s later (arcsec). The
/// second GOTO is the one that matters: its velocity loops take over from the position
/// loops that were tracking, as in every session after the first target.
async fn goto_from_tracking(velocity: impl Fn(Axis) -> Controller) -> (f64, f64, f64, f64) {
    let mut scope = Telescope::start_laws(mount(), None, None, velocity).await;
    scope.unpark_and_track(BETELGEUSE).await;
    scope.tool.wait_syncs(3_000, LONG).await.expect("SYNC");
    scope.goto(RIGEL.0, RIGEL.1).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 == TelescopeState::Slewing))
        .await;
    let Message::TelescopeStatus {
        time_to_target_s, ..
    } = st
    else {
        unreachable!()
    };
    let cycles = scope
        .until_state(20_000, TelescopeState::Tracking)
        .await
        .expect("tracking after the second slew");
    let slewed = f64::from(cycles) * 0.01;
    let (ra, dec) = scope.reported_position().await;
    let reported = separation_arcsec(
        (f64::from(ra) * 15.0, f64::from(dec)),
        (RIGEL.0 * 15.0, RIGEL.1),
    );
    scope.tool.wait_syncs(2_000, LONG).await.expect("SYNC");
    let now = lock(&scope.sys.plant).cycle(0).expect("cycle");
    let truth = scope
        .tracking_errors(Star::at(RIGEL.0, RIGEL.1), now.saturating_sub(100))
        .into_iter()
        .fold(0.0, f64::max);
    let r = scope.shutdown().await;
    assert_eq!((r.accepted, r.refused, r.targets_lost), (3, 0, 0), "{r:?}");
    (slewed, f64::from(time_to_target_s), reported, truth)
}

/// Either velocity law the configuration offers lands a GOTO that starts from tracking: the
/// slew takes what was planned plus the settling, and the mount points at the target within
/// 16″ as it starts tracking. (The shipped velocity MPC once did not: its filter, idle while
/// the position loop tracked, took the whole move since for one innovation, and at the final
/// approach's rates, far below a count per period, it ran away.)
#[tokio::test(start_paused = true)]
async fn a_goto_from_tracking_lands_with_the_velocity_pid_and_the_velocity_mpc() {
    for (law, velocity) in [
        ("pid", pid as fn(Axis, LoopKind) -> Controller),
        ("mpc", |a, _| mpc_velocity(a)),
    ] {
        let (slewed, planned, reported, truth) =
            goto_from_tracking(|a| velocity(a, LoopKind::Velocity)).await;
        eprintln!(
            "velocity {law}: second GOTO {slewed:.2} s (planned {planned:.2} s); reported {reported:.1}″ from the target as tracking starts, true pointing within {truth:.1}″ 20 s later"
        );
        // The profile, then at most the mount's 8 s of settling through the velocity loop,
        // then the reported position on the target for half a second (under a second more).
        assert!(
            slewed >= planned - 0.1 && slewed < planned + 9.5,
            "{law}: slew {slewed} s, planned {planned} s"
        );
        assert!(
            reported < 16.0,
            "{law}: reported {reported}″ off as tracking starts"
        );
        // The position loop's PI pulls the rest in over its 28 s tail.
        assert!(truth < 60.0, "{law}: truly {truth}″ off 20 s into tracking");
    }
}

#[tokio::test(start_paused = true)]
async fn unreachable_targets_are_refused_with_the_reason_and_nothing_moves() {
    // A collision zone around where Betelgeuse is at the epoch (pier side west).
    let mut setup = mount();
    let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
    let o =
        astro::observe(&setup.site, epoch, &Star::at(BETELGEUSE.0, BETELGEUSE.1)).expect("observe");
    let a = AxisAngles::from_hadec(
        o.ha_h * 15.0,
        o.dec_obs_deg,
        torus_control::mount::PierSide::West,
    );
    setup.area.zones.push(AxisZone {
        name: "test strut".into(),
        ra_deg: [a.ra_deg - 10.0, a.ra_deg + 10.0],
        dec_deg: [a.dec_deg - 10.0, (a.dec_deg + 10.0).min(180.0)],
    });
    let mut scope = Telescope::start(setup).await;
    scope.command(TelescopeCommandKind::Unpark).await;
    scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 == TelescopeState::Stopped))
        .await;
    // At the epoch a star at RA 17 h is well below the horizon.
    scope.goto(17.0, -20.0).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.1 != RefusalCode::None))
        .await;
    assert_eq!(
        state_of(&st).map(|s| (s.0, s.1)),
        Some((TelescopeState::Stopped, RefusalCode::BelowHorizon))
    );
    scope.goto(BETELGEUSE.0, BETELGEUSE.1).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.1 == RefusalCode::Collision))
        .await;
    assert_eq!(
        state_of(&st).map(|s| (s.0, s.1)),
        Some((TelescopeState::Stopped, RefusalCode::Collision))
    );
    // Nothing moved.
    scope.tool.wait_syncs(200, LONG).await.expect("SYNC");
    let moved = {
        let p = lock(&scope.sys.plant);
        p.history(0)
            .iter()
            .chain(p.history(1))
            .map(|s| s.position_deg.abs())
            .fold(0.0, f64::max)
    };
    assert!(moved < 1e-3, "moved {moved}°");
    let r = scope.shutdown().await;
    assert_eq!((r.accepted, r.refused), (1, 2), "{r:?}");
}

#[tokio::test(start_paused = true)]
async fn tracking_flips_at_the_meridian_limit_and_parks() {
    // A star 3 min east of the meridian at the epoch; flip 1° (4 min) past it.
    let mut setup = mount();
    let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
    let (_, _, lst) = astro::sidereal_time(&setup.site, epoch).expect("lst");
    let ra = (lst + 0.05).rem_euclid(24.0);
    assert_eq!(setup.area.flip_limit_deg, 5.0);
    setup.area.flip_limit_deg = 1.0;
    let mut scope = Telescope::start(setup).await;
    scope.command(TelescopeCommandKind::Unpark).await;
    scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 == TelescopeState::Stopped))
        .await;
    scope.goto(ra, 10.0).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 != TelescopeState::Stopped))
        .await;
    assert_eq!(
        state_of(&st).map(|s| (s.0, s.2)),
        Some((TelescopeState::Slewing, PierSideCode::West)),
        "{st:?}"
    );
    scope
        .until_state(20_000, TelescopeState::Tracking)
        .await
        .expect("tracking");
    // The flip: about 7 minutes after the epoch, the mount changes sides and tracks on.
    let flip = scope
        .until_state(60_000, TelescopeState::Flipping)
        .await
        .expect("flip");
    let st = scope.status().await;
    assert_eq!(
        state_of(&st).map(|s| s.2),
        Some(PierSideCode::East),
        "{st:?}"
    );
    scope
        .until(20_000, |m| {
            state_of(m)
                .is_some_and(|s| s.0 == TelescopeState::Tracking && s.2 == PierSideCode::East)
        })
        .await
        .expect("tracking on the east side");
    eprintln!("flip after {:.0} s of tracking", f64::from(flip) * 0.01);
    // Park: back to RA 0°, Dec −90°.
    scope.command(TelescopeCommandKind::Park).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 != TelescopeState::Tracking))
        .await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Parking));
    scope
        .until_state(30_000, TelescopeState::Parked)
        .await
        .expect("parked");
    scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
    {
        let p = lock(&scope.sys.plant);
        let at = |k: usize| p.history(k).last().map_or(f64::NAN, |s| s.position_deg);
        // Loop coordinates are zero at park.
        assert!(
            at(0).abs() < 0.01 && at(1).abs() < 0.01,
            "{} {}",
            at(0),
            at(1)
        );
    }
    let r = scope.shutdown().await;
    assert_eq!(r.flips, 1, "{r:?}");
}

/// One authority over the axes: while parked the controllers refuse direct setpoints and
/// nothing moves; otherwise a direct setpoint takes the axes over (the mount goes to Manual and
/// commands nothing), until a telescope command takes them back.
#[tokio::test(start_paused = true)]
async fn a_parked_mount_keeps_the_axes_and_a_direct_setpoint_takes_them_over_otherwise() {
    let ids = NodeIds::default();
    let direct = |value: f32| Message::Setpoint {
        node: ids.ascension.controller,
        mode: torus_protocol::can::SetpointMode::Velocity,
        seq: 1,
        value,
    };
    let mut scope = Telescope::start(mount()).await;
    // The controllers learn the state from the mount's status (10 Hz).
    scope
        .until(20, |m| state_of(m).is_some())
        .await
        .expect("status");
    scope.tool.send(direct(5.0)).await;
    scope.tool.wait_syncs(200, LONG).await.expect("SYNC");
    let moved = {
        let p = lock(&scope.sys.plant);
        p.history(0)
            .iter()
            .map(|s| s.position_deg.abs())
            .fold(0.0, f64::max)
    };
    assert!(moved < 1e-3, "parked, yet moved {moved}°");
    assert_eq!(
        state_of(&scope.status().await).map(|s| s.0),
        Some(TelescopeState::Parked)
    );
    // Unparked and slewing: a direct setpoint takes over.
    scope.command(TelescopeCommandKind::Unpark).await;
    scope.goto(BETELGEUSE.0, BETELGEUSE.1).await;
    scope
        .until_state(50, TelescopeState::Slewing)
        .await
        .expect("slewing");
    scope.tool.send(direct(0.0)).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 != TelescopeState::Slewing))
        .await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Manual));
    // The mount commands nothing now: the ascension axis follows the direct 0 °/s, while
    // declination keeps the last velocity the slew gave it.
    scope.tool.wait_syncs(300, LONG).await.expect("SYNC");
    let drift = {
        let p = lock(&scope.sys.plant);
        let h = p.history(0);
        let last = h.len() - 1;
        h[last].position_deg - h[last - 100].position_deg
    };
    // (The slew ran at up to 4 °/s; a loop holding 0 °/s dithers between counts.)
    assert!(
        drift.abs() < 0.05,
        "ascension moved {drift}° in the last second"
    );
    // A telescope command takes the axes back.
    scope.command(TelescopeCommandKind::Stop).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 != TelescopeState::Manual))
        .await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Stopped));
    let r = scope.shutdown().await;
    assert_eq!(r.takeovers, 1, "{r:?}");
}

/// Where the tube truly points, observed (HA deg, Dec deg), with the plant's shafts where
/// they are and the mount's mechanical errors `truth`.
fn true_pointing(scope: &Telescope, truth: &PointingTerms) -> (f64, f64, u32) {
    let p = lock(&scope.sys.plant);
    let (a, d) = (p.truth(0).expect("ra"), p.truth(1).expect("dec"));
    let cycle = p.cycle(0).expect("cycle");
    let shafts = scope.setup.frame.axes([a.0, d.0]);
    let (ha, dec, _) = truth
        .to_ideal(shafts, scope.setup.site.latitude_deg)
        .to_hadec();
    (ha, dec, cycle)
}

/// Stars spread over the sky the mount can reach at the epoch: HA −50..50°, Dec −40..60°.
fn spread(n: usize, seed: u64, setup: &MountSetup) -> Vec<Star> {
    let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
    let (_, _, lst) = astro::sidereal_time(&setup.site, epoch).expect("lst");
    let mut g = torus_control::noise::Gaussian::new(seed);
    let mut next = || g.uniform();
    (0..n)
        .map(|_| {
            let ha = -50.0 + 100.0 * next();
            let dec = -40.0 + 100.0 * next();
            Star::at((lst - ha / 15.0).rem_euclid(24.0), dec)
        })
        .collect()
}

/// GOTO each star; once tracking, how far the tube truly points from it (arcsec), and the
/// plate solve of where it does point (ICRS).
async fn goto_and_solve(
    scope: &mut Telescope,
    star: Star,
    truth: &PointingTerms,
    settle: u32,
) -> (f64, (f64, f64)) {
    scope.goto(star.ra_h, star.dec_deg).await;
    // (A status sent before the GOTO took effect still says Tracking.)
    scope
        .until(100, |m| {
            state_of(m)
                .is_some_and(|s| matches!(s.0, TelescopeState::Slewing | TelescopeState::Flipping))
        })
        .await
        .expect("slewing");
    scope
        .until_state(30_000, TelescopeState::Tracking)
        .await
        .expect("tracking after the GOTO");
    // Past the acquisition transient (the position loop's PI tail, tens of arcseconds for
    // the first minute, as `goto_a_star_then_ten_minutes_of_sidereal_tracking` measures).
    scope.tool.wait_syncs(settle, LONG).await.expect("SYNC");
    let (ha, dec, cycle) = true_pointing(scope, truth);
    let utc = Utc::parse_rfc3339(EPOCH)
        .expect("epoch")
        .plus_seconds(f64::from(cycle) * TS);
    let want = astro::observed_hadec(&scope.setup.site, utc, &star).expect("observe");
    let miss = separation_arcsec(want, (ha, dec));
    let solved = astro::icrs_of_observed(&scope.setup.site, utc, ha, dec).expect("solve");
    (miss, solved)
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// The workflow of NINA or Ekos: GOTO, plate-solve, sync, on 20 stars; the model fitted from
/// them; then GOTOs to 20 other stars land within two encoder counts (26″). The mount's
/// mechanical errors are arcminutes, as a real mount's; a plate solve of the true pointing
/// stands in for the camera.
#[tokio::test(start_paused = true)]
async fn syncs_on_twenty_stars_fit_a_model_that_lands_the_next_twenty_gotos() {
    let truth = PointingTerms {
        ih: 300.0,
        id: -240.0,
        ch: 90.0,
        np: -45.0,
        ma: 120.0,
        me: -150.0,
        tf: 30.0,
        daf: -15.0,
    };
    let setup = mount();
    let (first, second) = (spread(20, 1, &setup), spread(20, 2, &setup));
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("pointing-model.json");
    let mut scope = Telescope::start_with(setup, Some(file.clone())).await;
    scope.command(TelescopeCommandKind::Unpark).await;
    // Without a model: where 20 GOTOs land.
    let mut before = Vec::new();
    for star in &first {
        before.push(goto_and_solve(&mut scope, *star, &truth, 6000).await.0);
    }
    // The same stars again, each synced on its plate solve.
    for star in &first {
        let (_, (ra_h, dec_deg)) = goto_and_solve(&mut scope, *star, &truth, 500).await;
        let (ra_h, dec_deg) = (ra_h as f32, dec_deg as f32);
        scope
            .tool
            .send(Message::TelescopeSync { ra_h, dec_deg })
            .await;
        let reply = scope
            .tool
            .wait_for(LONG, |m| {
                matches!(
                    m,
                    Message::TelescopeReply {
                        request: TelescopeRequest::Sync,
                        ..
                    }
                )
            })
            .await;
        assert!(
            matches!(
                reply,
                Some(Message::TelescopeReply {
                    refusal: RefusalCode::None,
                    ..
                })
            ),
            "{reply:?}"
        );
    }
    let mut after = Vec::new();
    for star in second {
        after.push(goto_and_solve(&mut scope, star, &truth, 6000).await.0);
    }
    let max = after.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "GOTO miss (true pointing 60 s into tracking) without a model: RMS {:.1}″ (max {:.1}″); 20 other stars after 20 syncs: RMS {:.1}″ (max {max:.1}″)",
        rms(&before),
        before.iter().copied().fold(0.0, f64::max),
        rms(&after)
    );
    assert!(
        rms(&before) > 120.0,
        "the errors are arcminutes: {before:?}"
    );
    assert!(rms(&after) <= 26.0, "{after:?}");
    let r = scope.shutdown().await;
    assert_eq!(r.refused, 0, "{r:?}");
    // The mount node saved the model it fitted: every term, near the truth.
    let model =
        PointingModel::parse(&std::fs::read_to_string(&file).expect("saved")).expect("parses");
    let fit = model.fit.expect("a fit");
    assert_eq!((fit.observations, fit.terms.len()), (20, 8), "{fit:?}");
    for t in &fit.terms {
        eprintln!(
            "{:<4} fitted {:>8.1}″ ± {:>4.1}″, truth {:>7.1}″",
            t.term.name(),
            t.value,
            t.sigma,
            truth.get(t.term)
        );
        assert!(
            (t.value - truth.get(t.term)).abs() < 30.0,
            "{t:?} vs {}",
            truth.get(t.term)
        );
    }
    eprintln!(
        "fit: RMS {:.1}″ before, {:.1}″ after",
        fit.rms_before_arcsec, fit.rms_after_arcsec
    );
}

/// The axes as the plant has them (true angles, not the quantised encoders).
fn true_axes(scope: &Telescope) -> AxisAngles {
    let p = lock(&scope.sys.plant);
    let last = |i| p.history(i).last().map_or(0.0, |s| s.position_deg);
    scope.setup.frame.axes([last(0), last(1)])
}

/// Mean offset of the true pointing (plant angles, not the quantised encoder) from `star`
/// over cycles `from..to`: (hour angle, declination), arcsec.
fn mean_offset(scope: &Telescope, star: Star, from: u32, to: u32) -> (f64, f64) {
    let p = lock(&scope.sys.plant);
    let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
    let (mut sh, mut sd, mut n) = (0.0, 0.0, 0.0);
    for (a, d) in p.history(0).iter().zip(p.history(1).iter()) {
        if a.cycle < from || a.cycle >= to || a.cycle % 5 != 0 {
            continue;
        }
        let t = f64::from(a.cycle) * TS;
        let o = astro::observe(&scope.setup.site, epoch.plus_seconds(t), &star).expect("observe");
        let (h, dd, _) = scope
            .setup
            .frame
            .axes([a.position_deg, d.position_deg])
            .to_hadec();
        sh += torus_control::kinematics::wrap180(h - o.ha_h * 15.0) * 3600.0;
        sd += (dd - o.dec_obs_deg) * 3600.0;
        n += 1.0;
    }
    (sh / n, sd / n)
}

/// Pulse guiding while tracking, measured on the simulator's true angles: each pulse moves the
/// pointing by rate × duration (0.5× sidereal: 7.52″/s), which the 12.76″ encoder alone could
/// not show; guiding is reported from the moment a pulse is accepted; guiding while not
/// tracking, or with a bad duration, is refused with the reason.
#[tokio::test(start_paused = true)]
async fn guide_pulses_move_the_true_pointing_by_rate_times_duration() {
    let mut scope = Telescope::start(mount()).await;
    scope.command(TelescopeCommandKind::Unpark).await;
    let guide = |direction, duration_ms| Message::TelescopeGuide {
        direction,
        duration_ms,
    };
    // Not tracking yet: refused.
    scope.tool.send(guide(GuideDirection::East, 500)).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.1 != RefusalCode::None))
        .await;
    assert_eq!(state_of(&st).map(|s| s.1), Some(RefusalCode::NotTracking));
    scope.goto(BETELGEUSE.0, BETELGEUSE.1).await;
    scope
        .until_state(20_000, TelescopeState::Tracking)
        .await
        .expect("tracking");
    scope.tool.send(guide(GuideDirection::North, 0)).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.1 != RefusalCode::None))
        .await;
    assert_eq!(state_of(&st).map(|s| s.1), Some(RefusalCode::BadRequest));
    // Past the position loop's acquisition tail.
    scope.tool.wait_syncs(12_000, LONG).await.expect("SYNC");
    let star = Star::at(BETELGEUSE.0, BETELGEUSE.1);
    let rate = torus_nodes::mount::GUIDE_RATE_DEFAULT;
    let mut figures = Vec::new();
    for (direction, ms) in [
        (GuideDirection::East, 2000u16),
        (GuideDirection::West, 2000),
        (GuideDirection::North, 2000),
        (GuideDirection::South, 2000),
        (GuideDirection::West, 100),
        (GuideDirection::East, 100),
    ] {
        let before_from = lock(&scope.sys.plant).cycle(0).expect("cycle");
        scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
        let before_to = lock(&scope.sys.plant).cycle(0).expect("cycle");
        scope.tool.send(guide(direction, ms)).await;
        // Guiding from the answer on (the motion frame right after the reply), over when the
        // pulse is.
        let reply = scope
            .tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopeReply { .. }))
            .await
            .expect("reply");
        assert!(
            matches!(
                reply,
                Message::TelescopeReply {
                    request: TelescopeRequest::Guide,
                    refusal: RefusalCode::None,
                    ..
                }
            ),
            "{reply:?}"
        );
        let motion = scope
            .tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopeMotion { .. }))
            .await
            .expect("motion");
        let Message::TelescopeMotion { guiding, .. } = motion else {
            unreachable!()
        };
        let bit = 1u8 << (direction as u8);
        assert_eq!(guiding, bit, "{direction:?}: {motion:?}");
        let done = scope
            .tool
            .syncs_until(1000, LONG, |m| {
                matches!(m, Message::TelescopeMotion { guiding: 0, .. })
            })
            .await
            .expect("the pulse ends");
        assert!(
            (u32::from(ms) / 10 - 2..u32::from(ms) / 10 + 12).contains(&done),
            "{direction:?} {ms} ms: guiding for {done} cycles"
        );
        // The position loop's tail, then the same window again.
        scope.tool.wait_syncs(6000, LONG).await.expect("SYNC");
        let after_from = lock(&scope.sys.plant).cycle(0).expect("cycle");
        scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
        let after_to = lock(&scope.sys.plant).cycle(0).expect("cycle");
        let a = mean_offset(&scope, star, before_from, before_to);
        let b = mean_offset(&scope, star, after_from, after_to);
        // East = +RA = −HA; north = +Dec.
        let (moved, want) = match direction {
            GuideDirection::East => (a.0 - b.0, rate * f64::from(ms) / 1000.0),
            GuideDirection::West => (b.0 - a.0, rate * f64::from(ms) / 1000.0),
            GuideDirection::North => (b.1 - a.1, rate * f64::from(ms) / 1000.0),
            GuideDirection::South => (a.1 - b.1, rate * f64::from(ms) / 1000.0),
        };
        eprintln!(
            "guide {direction:?} {ms} ms: moved {moved:.2}″ (rate × duration {want:.2}″, {:+.1} %)",
            100.0 * (moved - want) / want
        );
        figures.push((direction, ms, moved, want));
    }
    // RA: within 5 % (100 ms pulses within 30 %: 0.75″ against the 12.76″ count). Dec: the
    // axis stands still while tracking, so its quantised loop rests on whole encoder counts
    // and a pulse moves the nearest whole number of counts (the setpoint, and so the sum of
    // many pulses, is exact; the true angle is within half a count of it).
    let count = 360.0 * 3600.0 / 101_600.0;
    for (direction, ms, moved, want) in figures {
        if matches!(direction, GuideDirection::North | GuideDirection::South) {
            let counts = (want / count).round() * count;
            assert!(
                (moved - counts).abs() <= 0.1 * count,
                "{direction:?} {ms} ms moved {moved:.2}″, want {counts:.2}″ (whole counts of {want:.2}″)"
            );
            continue;
        }
        let tol = if ms >= 1000 { 0.05 } else { 0.3 };
        assert!(
            (moved - want).abs() <= tol * want,
            "{direction:?} {ms} ms moved {moved:.2}″, want {want:.2}″ ± {:.0} %",
            tol * 100.0
        );
    }
    scope.shutdown().await;
}

/// Unparked at the park pose (4.6° below the horizon here), a manual move that raises the
/// tube is the way out (ConformU moves both axes there; before, every move was refused "below
/// the horizon"): Dec off the pole at 1°/s moves (at this latitude nearly along the horizon:
/// the tube rises by hundredths of a degree), it stops when asked, and a move back towards the
/// pole, which lowers the tube, is refused.
#[tokio::test(start_paused = true)]
async fn from_park_a_manual_move_that_raises_the_tube_is_the_way_out() {
    let mut scope = Telescope::start(mount()).await;
    let mv = |axis, rate_deg_s| Message::TelescopeMove { axis, rate_deg_s };
    scope.command(TelescopeCommandKind::Unpark).await;
    scope.tool.wait_syncs(100, LONG).await.expect("SYNC");
    let (alt0, _) = scope.setup.area.altaz(true_axes(&scope));
    assert!(alt0 < 0.0, "park is below the horizon here: {alt0}");
    scope.tool.send(mv(TelescopeAxis::Declination, 1.0)).await;
    let refused = std::cell::Cell::new(None);
    scope
        .until(300, |m| {
            let s = state_of(m);
            if let Some((_, code, _)) = s
                && code != RefusalCode::None
            {
                refused.set(Some(code));
                return true;
            }
            s.is_some_and(|s| s.0 == TelescopeState::Moving)
        })
        .await
        .expect("moving, or refused");
    assert_eq!(refused.get(), None, "the move up from park was refused");
    scope.tool.wait_syncs(300, LONG).await.expect("SYNC");
    let (alt1, _) = scope.setup.area.altaz(true_axes(&scope));
    eprintln!("moved 3 s from park: altitude {alt0:.2}° → {alt1:.2}°");
    assert!(alt1 > alt0, "{alt0} → {alt1}");
    scope.tool.send(mv(TelescopeAxis::Declination, 0.0)).await;
    scope
        .until_state(3000, TelescopeState::Stopped)
        .await
        .expect("stopped when asked");
    // Back towards the pole lowers the tube: refused, nothing moves.
    scope.tool.send(mv(TelescopeAxis::Declination, -1.0)).await;
    let st = scope
        .until(300, |m| {
            state_of(m).is_some_and(|s| s.1 != RefusalCode::None)
        })
        .await;
    assert!(
        st.is_some(),
        "lowering the tube below the horizon was not refused"
    );
    scope.shutdown().await;
}

/// At home (unparked at the park pose, 4.6° below the horizon here) tracking switched on
/// tracks: the tube points at the pole, so the RA axis turns at the sidereal rate and the tube
/// stays where it is (ConformU sets Tracking there and reads it back; before, it read true
/// while nothing moved, and the next guide pulse was refused "needs the mount tracking").
/// Guide pulses are then taken.
#[tokio::test(start_paused = true)]
async fn at_home_tracking_on_turns_the_ra_axis_and_keeps_the_tube_in_place() {
    let mut scope = Telescope::start(mount()).await;
    scope.command(TelescopeCommandKind::Unpark).await;
    scope.tool.wait_syncs(100, LONG).await.expect("SYNC");
    let start = true_axes(&scope);
    let (alt0, _) = scope.setup.area.altaz(start);
    assert!(alt0 < 0.0, "home is below the horizon here: {alt0}");
    scope
        .tool
        .send(Message::TelescopeTrack {
            mode: torus_protocol::can::TrackMode::Sidereal,
            ra_rate_arcsec_s: 0.0,
            dec_rate_arcsec_s: 0.0,
        })
        .await;
    scope
        .until_state(300, TelescopeState::Tracking)
        .await
        .expect("tracking at home");
    assert_eq!(scope.motion_flags().await & 1, 1, "the tracking flag");
    scope.tool.wait_syncs(6000, LONG).await.expect("SYNC");
    let later = true_axes(&scope);
    let (alt1, _) = scope.setup.area.altaz(later);
    let turned = (later.ra_deg - start.ra_deg).abs() * 3600.0;
    eprintln!(
        "tracking at home for 60 s: RA axis turned {turned:.1}″ (sidereal 902.5″), altitude {alt0:.4}° → {alt1:.4}°"
    );
    assert!(
        (turned - 60.0 * 15.041).abs() < 30.0,
        "RA axis turned {turned}″"
    );
    assert!((alt1 - alt0).abs() < 1.0 / 60.0, "{alt0} → {alt1}");
    let st = scope.status().await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Tracking));
    scope
        .tool
        .send(Message::TelescopeGuide {
            direction: GuideDirection::North,
            duration_ms: 1000,
        })
        .await;
    let reply = scope
        .tool
        .wait_for(LONG, |m| matches!(m, Message::TelescopeReply { .. }))
        .await
        .expect("reply");
    assert!(
        matches!(
            reply,
            Message::TelescopeReply {
                request: TelescopeRequest::Guide,
                refusal: RefusalCode::None,
                ..
            }
        ),
        "{reply:?}"
    );
    scope.shutdown().await;
}

/// Manual motion on top of tracking: the axis moves at the rate, `move 0` stops it and
/// tracking goes on from where it stopped; a rate outside the declared range is refused; a
/// move towards the edge of the working area stops there by itself with the reason; `stop`
/// aborts everything. Then an alt/az slew ends stopped at that altitude and azimuth, and home
/// returns to the power-up pose.
#[tokio::test(start_paused = true)]
async fn manual_moves_alt_az_slews_and_home() {
    let mut scope = Telescope::start(mount()).await;
    let mv = |axis, rate_deg_s| Message::TelescopeMove { axis, rate_deg_s };
    scope.unpark_and_track(BETELGEUSE).await;
    scope.tool.wait_syncs(500, LONG).await.expect("SYNC");
    // Out of range: refused, nothing moves.
    scope.tool.send(mv(TelescopeAxis::Declination, 50.0)).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.1 != RefusalCode::None))
        .await;
    assert_eq!(state_of(&st).map(|s| s.1), Some(RefusalCode::BadRequest));
    // 1°/s on Dec for 3 s, then stop: about 3° further north, tracking again.
    let (_, dec0, _) = true_axes(&scope).to_hadec();
    scope.tool.send(mv(TelescopeAxis::Declination, 1.0)).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 == TelescopeState::Moving))
        .await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Moving));
    scope.tool.wait_syncs(300, LONG).await.expect("SYNC");
    let (_, dec_mid, _) = true_axes(&scope).to_hadec();
    scope.tool.send(mv(TelescopeAxis::Declination, 0.0)).await;
    let n = scope
        .until_state(3000, TelescopeState::Tracking)
        .await
        .expect("tracking after the move");
    let (_, dec_end, _) = true_axes(&scope).to_hadec();
    eprintln!("at the stop Dec {dec_mid:.3}°, tracking after {n} cycles at {dec_end:.3}°");
    scope.tool.wait_syncs(1500, LONG).await.expect("SYNC");
    let (_, dec1, _) = true_axes(&scope).to_hadec();
    eprintln!("moved 1°/s for 3 s: Dec {dec0:.3}° → {dec1:.3}°");
    assert!(
        (dec1 - dec0 - 3.0).abs() < 0.3,
        "Dec {dec0:.3}° → {dec1:.3}°"
    );
    // Tracking holds the new place: the true pointing stays there (sidereal).
    let (h1, d1, _) = true_axes(&scope).to_hadec();
    scope.tool.wait_syncs(3000, LONG).await.expect("SYNC");
    let (h2, d2, _) = true_axes(&scope).to_hadec();
    let sidereal_deg = astro::rates::SIDEREAL * 30.0 / 3600.0;
    assert!(
        ((h2 - h1) - sidereal_deg).abs() < 0.01 && (d2 - d1).abs() < 0.01,
        "HA {h1:.4} → {h2:.4}, Dec {d1:.4} → {d2:.4}"
    );
    // Towards the horizon: stops by itself at the edge of the working area, with the reason.
    scope.tool.send(mv(TelescopeAxis::Declination, -4.0)).await;
    let stopped_by = std::cell::Cell::new(None);
    scope
        .until(30_000, |m| {
            let s = state_of(m);
            if let Some((st, code, _)) = s
                && st != TelescopeState::Moving
                && code != RefusalCode::None
            {
                stopped_by.set(Some(code));
                return true;
            }
            false
        })
        .await
        .expect("the move stops at the edge of the working area");
    let stopped_by = stopped_by.get();
    let here = true_axes(&scope);
    let (alt, _) = scope.setup.area.altaz(here);
    eprintln!("manual move stopped by {stopped_by:?} at altitude {alt:.2}°, axes {here:?}");
    assert!(
        matches!(
            stopped_by,
            Some(RefusalCode::BelowHorizon | RefusalCode::Collision | RefusalCode::AxisRange)
        ),
        "{stopped_by:?}"
    );
    assert!(
        scope.setup.area.check_target(here).is_ok(),
        "stopped outside the working area: {here:?}"
    );
    // Stop aborts everything; then an alt/az slew.
    scope.command(TelescopeCommandKind::Stop).await;
    scope
        .tool
        .send(Message::TelescopeGotoAltAz {
            alt_deg: 45.0,
            az_deg: 120.0,
        })
        .await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 == TelescopeState::Slewing))
        .await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Slewing));
    scope
        .until_state(20_000, TelescopeState::Stopped)
        .await
        .expect("stopped after the alt/az slew");
    // Where the mount says it points once stopped, as a client shows it (ConformU reads it
    // as soon as Slewing is false): the encoders' reading at rest, so within the settle band
    // of each axis (0.003°, under one 12.76″ count): 15″ on the sky at most.
    let reported = scope
        .tool
        .wait_for(LONG, |m| matches!(m, Message::TelescopeHorizontal { .. }))
        .await;
    let Some(Message::TelescopeHorizontal {
        alt_deg, az_deg, ..
    }) = reported
    else {
        panic!("no horizontal frame: {reported:?}");
    };
    let off = separation_arcsec((az_deg.into(), alt_deg.into()), (120.0, 45.0));
    eprintln!("reported alt/az {alt_deg:.4}°, {az_deg:.4}° ({off:.1}″ from the request)");
    assert!(off < 16.0, "reported {alt_deg}, {az_deg}");
    assert_eq!(scope.motion_flags().await, 0, "stopped: not tracking");
    scope.tool.wait_syncs(2000, LONG).await.expect("SYNC");
    let (alt, az) = scope.setup.area.altaz(true_axes(&scope));
    eprintln!("alt/az slew to 45°, 120°: at {alt:.3}°, {az:.3}°");
    assert!(
        separation_arcsec((alt, az), (45.0, 120.0)) < 60.0,
        "at {alt}, {az}"
    );
    // Home: the power-up pose, stopped (not parked).
    scope.command(TelescopeCommandKind::Home).await;
    scope
        .until_state(100, TelescopeState::Slewing)
        .await
        .expect("slewing home");
    scope
        .until_state(30_000, TelescopeState::Stopped)
        .await
        .expect("home");
    scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
    let home = true_axes(&scope);
    let park = scope.setup.frame.park;
    assert!(
        (home.ra_deg - park[0]).abs() < 0.01 && (home.dec_deg - park[1]).abs() < 0.01,
        "{home:?}"
    );
    assert_eq!(scope.motion_flags().await, 2, "at home");
    scope.shutdown().await;
}

/// Settings from a client: refused out of range with the reason; a clock offset, the site and
/// the guide rates persist (the node writes its settings file) and every listener hears the
/// new values at once; rate offsets move the tracked place on top of sidereal (comets); King's
/// rate is a tracking mode.
#[tokio::test(start_paused = true)]
async fn settings_from_a_client_persist_and_rate_offsets_move_the_target() {
    let dir = tempfile::tempdir().expect("tempdir");
    let file = dir.path().join("mount-settings.json");
    let mut scope = Telescope::start_with_files(mount(), None, Some(file.clone())).await;
    let set = |key, value| Message::TelescopeSet { key, value };
    let verdict = |m: &Message| match *m {
        Message::TelescopeReply {
            request: TelescopeRequest::Set,
            refusal,
            ..
        } => Some(refusal),
        _ => None,
    };
    for (key, value, want) in [
        (SettingKey::Latitude, 91.0, RefusalCode::BadRequest),
        (SettingKey::ParkRa, 10.0, RefusalCode::BadRequest),
        (SettingKey::GuideRateDec, 0.0, RefusalCode::BadRequest),
        (SettingKey::UtcOffset, 2.5, RefusalCode::None),
        (SettingKey::GuideRateRa, 10.0, RefusalCode::None),
        (SettingKey::Elevation, 2650.0, RefusalCode::None),
    ] {
        scope.tool.send(set(key, value)).await;
        let reply = scope
            .tool
            .wait_for(LONG, |m| verdict(m).is_some())
            .await
            .expect("reply");
        assert_eq!(verdict(&reply), Some(want), "{key:?} = {value}");
    }
    // The value is on the bus right after the reply.
    let heard = scope
        .tool
        .wait_for(LONG, |m| {
            matches!(
                m,
                Message::TelescopeSetting {
                    key: SettingKey::Elevation,
                    ..
                }
            )
        })
        .await
        .expect("setting frame");
    assert!(
        matches!(heard, Message::TelescopeSetting { value, .. } if value == 2650.0),
        "{heard:?}"
    );
    // Rate offsets on top of sidereal: +20″/s in Dec, −30″/s in RA, for 60 s.
    scope.command(TelescopeCommandKind::Unpark).await;
    // Where a GOTO would go, asked first: nothing moves.
    for ((ra_h, dec_deg), want) in [
        (BETELGEUSE, (RefusalCode::None, PierSideCode::West)),
        (
            (17.0, -20.0),
            (RefusalCode::BelowHorizon, PierSideCode::Unknown),
        ),
    ] {
        scope
            .tool
            .send(Message::TelescopeDestination {
                ra_h: ra_h as f32,
                dec_deg: dec_deg as f32,
            })
            .await;
        let reply = scope
            .tool
            .wait_for(LONG, |m| {
                matches!(
                    m,
                    Message::TelescopeReply {
                        request: TelescopeRequest::Destination,
                        ..
                    }
                )
            })
            .await
            .expect("reply");
        let Message::TelescopeReply {
            refusal, pier_side, ..
        } = reply
        else {
            unreachable!()
        };
        assert_eq!((refusal, pier_side), want, "{ra_h} h {dec_deg}°");
    }
    let st = scope.status().await;
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Stopped));
    scope.goto(BETELGEUSE.0, BETELGEUSE.1).await;
    scope
        .until_state(20_000, TelescopeState::Tracking)
        .await
        .expect("tracking");
    scope.tool.wait_syncs(12_000, LONG).await.expect("SYNC");
    let star = Star::at(BETELGEUSE.0, BETELGEUSE.1);
    let c0 = lock(&scope.sys.plant).cycle(0).expect("cycle");
    scope.tool.wait_syncs(500, LONG).await.expect("SYNC");
    let c1 = lock(&scope.sys.plant).cycle(0).expect("cycle");
    let before = mean_offset(&scope, star, c0, c1);
    scope.tool.send(set(SettingKey::DecRateOffset, 20.0)).await;
    scope.tool.send(set(SettingKey::RaRateOffset, -30.0)).await;
    scope.tool.wait_syncs(6000, LONG).await.expect("SYNC");
    scope.tool.send(set(SettingKey::DecRateOffset, 0.0)).await;
    scope.tool.send(set(SettingKey::RaRateOffset, 0.0)).await;
    scope.tool.wait_syncs(6000, LONG).await.expect("SYNC");
    let c2 = lock(&scope.sys.plant).cycle(0).expect("cycle");
    scope.tool.wait_syncs(500, LONG).await.expect("SYNC");
    let c3 = lock(&scope.sys.plant).cycle(0).expect("cycle");
    let after = mean_offset(&scope, star, c2, c3);
    // 60 s: Dec +1200″; RA −1800″ of RA, i.e. hour angle +1800″.
    let (dha, ddec) = (after.0 - before.0, after.1 - before.1);
    eprintln!("rate offsets for 60 s: HA {dha:+.1}″ (want +1800), Dec {ddec:+.1}″ (want +1200)");
    // Dec rests on whole encoder counts before and after (±6.4″ each).
    assert!((dha - 1800.0).abs() < 20.0 && (ddec - 1200.0).abs() < 30.0);
    // King's rate.
    scope
        .tool
        .send(Message::TelescopeTrack {
            mode: torus_protocol::can::TrackMode::King,
            ra_rate_arcsec_s: 0.0,
            dec_rate_arcsec_s: 0.0,
        })
        .await;
    let st = scope
        .tool
        .wait_for(LONG, |m| {
            matches!(
                m,
                Message::TelescopeStatus {
                    track: torus_protocol::can::TrackMode::King,
                    ..
                }
            )
        })
        .await
        .expect("king");
    assert_eq!(state_of(&st).map(|s| s.0), Some(TelescopeState::Tracking));
    scope.shutdown().await;
    // The node wrote what persists (not the rate offsets).
    let saved = torus_control::mount::MountSettings::parse(
        &std::fs::read_to_string(&file).expect("settings file"),
    )
    .expect("parse");
    assert_eq!(
        (
            saved.utc_offset_s,
            saved.guide_rate_arcsec_s[0],
            saved.elevation_m
        ),
        (2.5, 10.0, 2650.0)
    );
}

/// A sync moves nothing (ASCOM's rule, and ConformU's 60′ test): tracking goes on from the
/// synced place, the mount reports that place at once and keeps reporting it, and the axes
/// only track. A second sync back restores the first place.
#[tokio::test(start_paused = true)]
async fn a_sync_moves_nothing_and_the_mount_reports_the_synced_place() {
    let mut scope = Telescope::start(mount()).await;
    scope.unpark_and_track(BETELGEUSE).await;
    scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
    let before = true_axes(&scope);
    // 60′ north of where it points.
    let synced = (BETELGEUSE.0, BETELGEUSE.1 + 1.0);
    scope
        .tool
        .send(Message::TelescopeSync {
            ra_h: synced.0 as f32,
            dec_deg: synced.1 as f32,
        })
        .await;
    let reply = scope
        .tool
        .wait_for(LONG, |m| matches!(m, Message::TelescopeReply { .. }))
        .await;
    assert!(
        matches!(
            reply,
            Some(Message::TelescopeReply {
                refusal: RefusalCode::None,
                ..
            })
        ),
        "{reply:?}"
    );
    let sky = |p: (f32, f32)| (f64::from(p.0) * 15.0, f64::from(p.1));
    // The answer itself carries the new place, before its status (a client reads the
    // position as soon as the sync returns), however recently a periodic status carried one.
    let mut answered = None;
    scope
        .tool
        .wait_for(LONG, |m| {
            if let Message::TelescopePosition { ra_h, dec_deg, .. } = m {
                answered = Some((*ra_h, *dec_deg));
            }
            matches!(m, Message::TelescopeStatus { .. })
        })
        .await
        .expect("the status answering the sync");
    let now = answered.expect("a position frame with the answer to the sync");
    let off = separation_arcsec(sky(now), (synced.0 * 15.0, synced.1));
    eprintln!("reported {off:.1}″ from the synced place right after the sync");
    assert!(off < 16.0, "{now:?}");
    // Half a minute on: still there, and the axes moved only by tracking (7.5′ of RA).
    scope.tool.wait_syncs(3000, LONG).await.expect("SYNC");
    let later = scope.reported_position().await;
    let off = separation_arcsec(sky(later), (synced.0 * 15.0, synced.1));
    let after = true_axes(&scope);
    eprintln!(
        "30 s later: {off:.1}″ from it; Dec axis moved {:.1}″",
        (after.dec_deg - before.dec_deg).abs() * 3600.0
    );
    assert!(off < 16.0, "{later:?}");
    assert!(
        (after.dec_deg - before.dec_deg).abs() * 3600.0 < 30.0,
        "{before:?} → {after:?}"
    );
    scope.shutdown().await;
}
