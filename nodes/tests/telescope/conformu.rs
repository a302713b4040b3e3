//! ConformU's slews, pulse guides and rate offsets as procedures on a running [`Telescope`]:
//! each makes the moves in ConformU's order and returns what it read, so that the paper-plant
//! tests (`conformance.rs`) and the twin's (`twin.rs`) check the same things.

use super::*;
use torus_control::astro;
use torus_protocol::can::{GuideDirection, RefusalCode, SettingKey, TelescopeRequest};

/// The resolution of the reported place on an axis that stands still: one encoder count
/// (12.76″), since nothing moves the reading between counts. An axis that turns (RA while
/// tracking) sweeps through the counts, and the smoothed residual resolves it finer.
pub const COUNT_ARCSEC: f64 = 360.0 * 3600.0 / 101_600.0;

/// The shipped mount with the horizon limit lowered to 0° for a conformance run, as
/// docs/alpaca.md tells a ConformU user to (its HA ±9 targets are 3° high in Bogotá).
pub fn conformance_mount() -> MountSetup {
    let mut setup = mount();
    setup.area.horizon_deg = 0.0;
    setup
}

/// The mount's simulated clock now (the epoch is SYNC cycle 0).
pub fn now(scope: &Telescope) -> Utc {
    let cycle = lock(&scope.sys.plant).cycle(0).expect("cycle");
    Utc::parse_rfc3339(EPOCH)
        .expect("epoch")
        .plus_seconds(f64::from(cycle) * TS)
}

/// Reported change from `a` to `b` (RA h, Dec deg): (RA in ″ of RA, Dec ″).
pub fn change(a: (f32, f32), b: (f32, f32)) -> (f64, f64) {
    let dra = (f64::from(b.0) - f64::from(a.0) + 12.0).rem_euclid(24.0) - 12.0;
    (
        dra * 15.0 * 3600.0,
        (f64::from(b.1) - f64::from(a.1)) * 3600.0,
    )
}

/// Separation of the reported place from the target, arcsec.
pub fn off_target(reported: (f32, f32), (ra_h, dec_deg): (f64, f64)) -> f64 {
    separation_arcsec(
        (f64::from(reported.0) * 15.0, f64::from(reported.1)),
        (ra_h * 15.0, dec_deg),
    )
}

/// A slew as ConformU judges it, and the true pointing after it.
#[derive(Debug, Clone, Copy)]
pub struct Slew {
    pub ha_h: f64,
    pub dec_deg: f64,
    /// The reported place's distance from the target when Slewing went false.
    pub arrived: f64,
    /// When watched for 10 s after: what it saw.
    pub watched: Option<Watched>,
}

/// The 10 s after a slew.
#[derive(Debug, Clone, Copy)]
pub struct Watched {
    /// The reported place's distance from the target at their end, arcsec.
    pub later: f64,
    /// From Slewing going false until the true pointing first came within one count of the
    /// target, and until it stayed there for good (`None`: not within the 10 s), s.
    pub within_s: Option<f64>,
    pub stays_s: Option<f64>,
}

impl Slew {
    /// Slewing went false within 10″ of the target and (when watched) the place was still
    /// there 10 s later, and the true pointing came within one count in `within_s` and stayed
    /// there (or, with `stays` false, only came).
    pub fn holds(&self, within_s: f64, stays: bool) -> bool {
        let settled = |t: Option<f64>| t.is_some_and(|t| t <= within_s);
        self.arrived <= 10.0
            && self.watched.is_none_or(|w| {
                w.later <= 10.0 && settled(w.within_s) && (!stays || settled(w.stays_s))
            })
    }
}

/// ConformU's SlewToHaDec: RA = local sidereal time − HA, Dec as given, then wait until the
/// mount stops saying Slewing; if `watch`, 10 s more. Returns what was read.
pub async fn slew_to_hadec(scope: &mut Telescope, ha_h: f64, dec_deg: f64, watch: bool) -> Slew {
    let (_, _, last) = astro::sidereal_time(&scope.setup.site, now(scope)).expect("LST");
    let ra_h = (last - ha_h).rem_euclid(24.0);
    scope.goto(ra_h, dec_deg).await;
    let st = scope
        .answer(|m| state_of(m).is_some_and(|s| s.0 == TelescopeState::Slewing))
        .await;
    assert_eq!(
        state_of(&st).map(|s| (s.0, s.1)),
        Some((TelescopeState::Slewing, RefusalCode::None)),
        "GOTO HA {ha_h} h Dec {dec_deg}°"
    );
    scope
        .until_state(30_000, TelescopeState::Tracking)
        .await
        .expect("tracking after the slew");
    let target = (ra_h, dec_deg);
    let arrived_at = lock(&scope.sys.plant).cycle(0).expect("cycle");
    let arrived = off_target(scope.reported_position().await, target);
    let mut watched = None;
    if watch {
        scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
        let later = off_target(scope.reported_position().await, target);
        let errors = scope.true_errors(Star::at(ra_h, dec_deg), arrived_at, 5);
        let t0 = f64::from(arrived_at) * TS;
        let within_s = errors
            .iter()
            .find(|(_, e)| *e <= COUNT_ARCSEC)
            .map(|(t, _)| t - t0);
        let stays_s = match errors.iter().rposition(|(_, e)| *e > COUNT_ARCSEC) {
            None => Some(0.0),
            Some(i) => errors.get(i + 1).map(|(t, _)| t - t0),
        };
        watched = Some(Watched {
            later,
            within_s,
            stays_s,
        });
    }
    Slew {
        ha_h,
        dec_deg,
        arrived,
        watched,
    }
}

/// A guide pulse sent, and accepted at once.
pub async fn send_guide(scope: &mut Telescope, direction: GuideDirection, ms: u16) {
    scope
        .tool
        .send(Message::TelescopeGuide {
            direction,
            duration_ms: ms,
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
        "{direction:?}: {reply:?}"
    );
}

/// One guide pulse as a client makes it: accepted at once, then wait until the mount says the
/// pulse is over.
pub async fn pulse(scope: &mut Telescope, direction: GuideDirection, ms: u16) {
    send_guide(scope, direction, ms).await;
    scope
        .tool
        .syncs_until(u32::from(ms) / 10 + 100, LONG, |m| {
            matches!(m, Message::TelescopeMotion { guiding: 0, .. })
        })
        .await
        .expect("the pulse ends");
}

/// One reading of a move on the reported place against what it should be.
#[derive(Debug, Clone)]
pub struct Move {
    pub what: String,
    /// The reported motion the way it was asked, and the other axis' (on the sky), arcsec.
    pub moved: f64,
    pub want: f64,
    pub other: f64,
    /// What ConformU (or the place's resolution) allows on each.
    pub tol: f64,
    pub other_tol: f64,
}

impl Move {
    pub fn holds(&self) -> bool {
        (self.moved - self.want).abs() <= self.tol && self.other.abs() <= self.other_tol
    }
}

/// ConformU's pulse-guide test and its slews, in its order: at HA −9, +9, −3, +3 (Dec 87.5° at
/// ±9 h, 3° high here; the latitude at ±3 h) a slew, then 5 s pulses N, S, E, W read on the
/// reported place, each 37.6″ (0.5× sidereal) the right way. RA (an axis that turns while
/// tracking, so the smoothed reading resolves finer than a count) within ConformU's 1″ (2.5″
/// of RA near the pole, 0.1″ on the sky); Dec (at rest on whole 12.76″ counts) within one
/// count; the other axis by less.
pub async fn pulse_guides_at_four_hour_angles(scope: &mut Telescope) -> (Vec<Slew>, Vec<Move>) {
    scope.command(TelescopeCommandKind::Unpark).await;
    let want = torus_nodes::mount::GUIDE_RATE_DEFAULT * 5.0;
    let lat = scope.setup.site.latitude_deg;
    let (mut slews, mut moves) = (Vec::new(), Vec::new());
    for (ha, dec) in [(-9.0, 87.5), (9.0, 87.5), (-3.0, lat), (3.0, lat)] {
        let polar = dec > 80.0;
        slews.push(slew_to_hadec(scope, ha, dec, true).await);
        for direction in [
            GuideDirection::North,
            GuideDirection::South,
            GuideDirection::East,
            GuideDirection::West,
        ] {
            let before = scope.reported_position().await;
            pulse(scope, direction, 5000).await;
            let after = scope.reported_position().await;
            let (dra, ddec) = change(before, after);
            // The other axis on the sky: near the pole and the horizon (HA ±9 h, Dec 87.5°,
            // 3° high) a Dec pulse moves the reported RA by tens of ″ of RA, 1–2″ on the sky:
            // guiding turns the axes, and refraction's gradient 3° up moves the place with them.
            let dra_sky = dra * dec.to_radians().cos();
            // RA near the pole: 2.5″ of RA is 0.1″ on the sky.
            let (ra_tol, sky_tol) = if polar { (2.5, 2.0) } else { (1.0, 1.0) };
            let (moved, other, tol, other_tol) = match direction {
                GuideDirection::North => (ddec, dra_sky, COUNT_ARCSEC, sky_tol),
                GuideDirection::South => (-ddec, dra_sky, COUNT_ARCSEC, sky_tol),
                GuideDirection::East => (dra, ddec, ra_tol, COUNT_ARCSEC),
                GuideDirection::West => (-dra, ddec, ra_tol, COUNT_ARCSEC),
            };
            moves.push(Move {
                what: format!("HA {ha:+} h {direction:?} 5 s"),
                moved,
                want,
                other,
                tol,
                other_tol,
            });
        }
    }
    (slews, moves)
}

/// ConformU's rate-offset test: slew to HA −3 and +3 h at Dec 40°, set RightAscensionRate or
/// DeclinationRate, wait 10 s, read the reported place. Both axes, ±0.05″/s and ±40″/s: each
/// within 5 % of rate × 10 s, or within what the reported place resolves (one count on an axis
/// at rest with the 12.76″ encoder), and the other axis still.
pub async fn rate_offsets(scope: &mut Telescope) -> (Vec<Slew>, Vec<Move>) {
    scope.command(TelescopeCommandKind::Unpark).await;
    let set = |key, value| Message::TelescopeSet { key, value };
    let (mut slews, mut moves) = (Vec::new(), Vec::new());
    for ha in [-3.0, 3.0] {
        slews.push(slew_to_hadec(scope, ha, 40.0, false).await);
        for (key, rate) in [
            (SettingKey::RaRateOffset, 40.0),
            (SettingKey::RaRateOffset, -40.0),
            (SettingKey::RaRateOffset, 0.05),
            (SettingKey::RaRateOffset, -0.05),
            (SettingKey::DecRateOffset, 40.0),
            (SettingKey::DecRateOffset, -40.0),
            (SettingKey::DecRateOffset, 0.05),
            (SettingKey::DecRateOffset, -0.05),
        ] {
            let before = scope.reported_position().await;
            scope.tool.send(set(key, rate)).await;
            scope.tool.wait_syncs(1000, LONG).await.expect("SYNC");
            let after = scope.reported_position().await;
            scope.tool.send(set(key, 0.0)).await;
            let (dra, ddec) = change(before, after);
            let ra = key == SettingKey::RaRateOffset;
            let (moved, other) = if ra { (dra, ddec) } else { (ddec, dra) };
            let want = f64::from(rate) * 10.0;
            let resolves = if ra { 1.0 } else { COUNT_ARCSEC };
            moves.push(Move {
                what: format!("HA {ha:+} h {key:?} {rate:+}″/s for 10 s"),
                moved,
                want,
                other,
                tol: (0.05 * want.abs()).max(resolves),
                other_tol: if ra { COUNT_ARCSEC } else { 1.0 },
            });
            scope.tool.wait_syncs(300, LONG).await.expect("SYNC");
        }
    }
    (slews, moves)
}

/// Prints each slew and move; returns the moves that do not hold.
pub fn report(plant: &str, slews: &[Slew], moves: &[Move]) -> Vec<Move> {
    for s in slews {
        let after = |t: Option<f64>| {
            t.map_or_else(|| "not within 10 s".into(), |t| format!("after {t:.2} s"))
        };
        let watched = match s.watched {
            None => String::new(),
            Some(w) => format!(
                ", {:.1}″ 10 s later; the true pointing within one count of it {}, for good {}",
                w.later,
                after(w.within_s),
                after(w.stays_s)
            ),
        };
        eprintln!(
            "{plant}: HA {:+} h Dec {:.1}°: Slewing over {:.1}″ from the target{watched}",
            s.ha_h, s.dec_deg, s.arrived
        );
    }
    for m in moves {
        eprintln!(
            "{plant}: {}: moved {:+.2}″ (want {:+.2} ± {:.2}″), other axis {:+.2}″ (± {:.2}″){}",
            m.what,
            m.moved,
            m.want,
            m.tol,
            m.other,
            m.other_tol,
            if m.holds() { "" } else { "  MISSES" }
        );
    }
    moves.iter().filter(|m| !m.holds()).cloned().collect()
}
