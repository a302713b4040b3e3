//! What ConformU and PHD2 check, reproduced on the telescope layer (the mount coordinator among
//! the axis nodes, stepped SYNC, paused clock): syncs that hold, rate offsets and guide pulses
//! that move what they say, tracking that tells the truth, a way out from below the horizon.
//! ConformU reads the mount's reported place (RightAscension, Declination) before and after;
//! PHD2 sees the star on its camera: the true pointing, here the plant's angles.

mod common;
mod telescope;

use telescope::conformu::*;
use telescope::*;
use torus_control::astro::Star;
use torus_control::mount::separation_arcsec;
use torus_nodes::plant::lock;
use torus_protocol::Message;
use torus_protocol::can::{
    GuideDirection, PierSideCode, RefusalCode, SettingKey, TelescopeAxis, TelescopeCommandKind,
    TelescopeRequest, TelescopeState,
};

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
        // Guiding from the answer on (the motion frame right after the reply), over when the
        // pulse is.
        send_guide(&mut scope, direction, ms).await;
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
    let count = COUNT_ARCSEC;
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
    send_guide(&mut scope, GuideDirection::North, 1000).await;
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

/// ConformU's pulse-guide test and its slews (telescope::conformu): at HA −9, +9, −3, +3 a
/// slew, Slewing over only within 10″ of the target and still there 10 s later, then 5 s
/// pulses N, S, E, W each 37.6″ the right way on the reported place; the true pointing
/// settles within one count of the target within 5 s of the arrival.
#[tokio::test(start_paused = true)]
async fn conformu_s_pulse_guides_move_what_they_say_at_four_hour_angles() {
    let mut scope = Telescope::start(conformance_mount()).await;
    let (slews, moves) = pulse_guides_at_four_hour_angles(&mut scope).await;
    let misses = report("paper plant", &slews, &moves);
    assert!(slews.iter().all(|s| s.holds(5.0, true)), "{slews:#?}");
    assert!(misses.is_empty(), "{misses:#?}");
    scope.shutdown().await;
}

/// ConformU's rate-offset test (telescope::conformu): at HA −3 and +3 h, Dec 40°, both axes'
/// offsets of ±0.05″/s and ±40″/s move the reported place by rate × 10 s within 5 % (or what
/// the place resolves), the other axis still.
#[tokio::test(start_paused = true)]
async fn conformu_s_rate_offsets_move_the_reported_place_at_the_rate() {
    let mut scope = Telescope::start(conformance_mount()).await;
    let (slews, moves) = rate_offsets(&mut scope).await;
    let misses = report("paper plant", &slews, &moves);
    assert!(slews.iter().all(|s| s.holds(5.0, true)), "{slews:#?}");
    assert!(misses.is_empty(), "{misses:#?}");
    scope.shutdown().await;
}

/// PHD2's calibration as it makes it: on a star near the equator, 12 pulses of 750 ms west,
/// then east back, then 12 north and south back, an exposure (1 s) after each; the star's place
/// on the camera (the true pointing) gives each axis' rate and direction. The rates match the
/// guide rate (RA × cos Dec) within 5 % and the axes are square within 5° (PHD2 warns past
/// 20 % and 12.5°).
#[tokio::test(start_paused = true)]
async fn a_phd2_calibration_finds_the_guide_rates_and_square_axes() {
    let mut scope = Telescope::start(mount()).await;
    scope.unpark_and_track(BETELGEUSE).await;
    scope.tool.wait_syncs(6000, LONG).await.expect("SYNC");
    let star = Star::at(BETELGEUSE.0, BETELGEUSE.1);
    let cos_dec = BETELGEUSE.1.to_radians().cos();
    // The star on the camera, averaged over a 1 s exposure: (west, north) arcsec on the sky.
    async fn expose(scope: &mut Telescope, star: Star, cos_dec: f64) -> (f64, f64) {
        let from = lock(&scope.sys.plant).cycle(0).expect("cycle");
        scope.tool.wait_syncs(100, LONG).await.expect("SYNC");
        let to = lock(&scope.sys.plant).cycle(0).expect("cycle");
        let (ha, dec) = mean_offset(scope, star, from, to);
        // Pointing further west (larger HA) puts the star further east on the camera; the
        // sign does not matter for the rates, only for the directions' consistency.
        (ha * cos_dec, dec)
    }
    let mut legs = Vec::new();
    for (out, back) in [
        (GuideDirection::West, GuideDirection::East),
        (GuideDirection::North, GuideDirection::South),
    ] {
        let start = expose(&mut scope, star, cos_dec).await;
        for _ in 0..12 {
            pulse(&mut scope, out, 750).await;
            expose(&mut scope, star, cos_dec).await;
        }
        let end = expose(&mut scope, star, cos_dec).await;
        for _ in 0..12 {
            pulse(&mut scope, back, 750).await;
            expose(&mut scope, star, cos_dec).await;
        }
        let home = expose(&mut scope, star, cos_dec).await;
        let (dx, dy) = (end.0 - start.0, end.1 - start.1);
        let rate = dx.hypot(dy) / 9.0;
        let angle = dy.atan2(dx).to_degrees();
        let returned = (home.0 - start.0).hypot(home.1 - start.1);
        eprintln!(
            "PHD2 calibration {out:?}: {rate:.3}″/s at {angle:.1}°, back to {returned:.2}″ from the start"
        );
        legs.push((rate, angle));
    }
    let g = torus_nodes::mount::GUIDE_RATE_DEFAULT;
    let (ra, dec) = (legs[0], legs[1]);
    let square = ((ra.1 - dec.1).rem_euclid(180.0) - 90.0).abs();
    eprintln!(
        "PHD2 calibration: RA {:.3}″/s (want {:.3}, {:+.1} %), Dec {:.3}″/s (want {g:.3}, {:+.1} %), axes {square:.2}° from square",
        ra.0,
        g * cos_dec,
        100.0 * (ra.0 / (g * cos_dec) - 1.0),
        dec.0,
        100.0 * (dec.0 / g - 1.0)
    );
    assert!(
        (ra.0 / (g * cos_dec) - 1.0).abs() <= 0.05,
        "RA rate {}",
        ra.0
    );
    assert!((dec.0 / g - 1.0).abs() <= 0.05, "Dec rate {}", dec.0);
    assert!(square <= 5.0, "{square}° from square");
    scope.shutdown().await;
}
