//! The telescope layer over the bus: the mount coordinator among the axis nodes on the
//! in-memory hub, stepped SYNC and tokio's paused clock, so ten minutes of tracking take
//! seconds and every run is the same. The encoder quantises (whole counts, 12.76″).

mod common;
mod telescope;

use common::*;
use telescope::*;
use torus_control::astro::{self, Star, Utc};
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::Controller;
use torus_control::mount::{AxisAngles, AxisZone, separation_arcsec};
use torus_control::pointing::{PointingModel, PointingTerms};
use torus_nodes::mount::MountSetup;
use torus_nodes::plant::lock;
use torus_protocol::Message;
use torus_protocol::can::{
    PierSideCode, RefusalCode, TelescopeAxis, TelescopeCommandKind, TelescopeRequest,
    TelescopeState,
};
use torus_protocol::nodes::NodeIds;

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
