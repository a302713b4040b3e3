//! The whole stack on the twin (the paper's plant with the shipped mechanics of
//! `config/torus.toml`: friction, backlash, periodic error, cable, wind, drive): what the
//! mount truly does when it tracks. Deterministic (stepped SYNC, paused clock, seeded wind):
//! the figures are the same every run; they are printed, and what must hold is asserted.

mod common;
mod telescope;

use common::{TS, mpc, mpc_velocity, pid, shipped};
use telescope::*;
use torus_control::astro::Star;
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::Controller;
use torus_control::friction::FrictionCompensation;
use torus_control::mechanics::Mechanics;
use torus_control::metrics;
use torus_control::scenario::STOP_WINDOW_PERIODS;
use torus_nodes::plant::lock;
use torus_protocol::can::TelescopeState;

/// The shipped twin: `[simulation.mechanics.<axis>]` of the shipped configuration.
fn shipped_mechanics() -> [Mechanics; 2] {
    ["ascension", "declination"].map(|axis| shipped(&["simulation", "mechanics", axis]))
}

/// The friction compensation chosen on the twin and shipped (docs/controllers.md): the
/// shipped `[axis.<axis>.friction_compensation]`, its dither ±20 kHz.
fn dither() -> [FrictionCompensation; 2] {
    let d = ["ascension", "declination"]
        .map(|axis| shipped::<FrictionCompensation>(&["axis", axis, "friction_compensation"]));
    assert!(d.iter().all(|f| f.dither_hz == 20_000.0), "{d:?}");
    d
}

/// Tracking statistics of one run: true pointing against the ideal track (SOFA), arcsec,
/// every half second from `from` on.
struct Figures {
    rms: f64,
    peak_to_peak: f64,
    max: f64,
}

fn figures(e: &[f64]) -> Figures {
    let rms = metrics::rms(e);
    let max = e.iter().copied().fold(0.0, f64::max);
    let min = e.iter().copied().fold(f64::INFINITY, f64::min);
    Figures {
        rms,
        peak_to_peak: max - min,
        max,
    }
}

/// The true RA axis' motion while it tracks: how often it stops or goes back over 0.12 s
/// (a whole number of dither periods, so the dither's own reversals average out; stick-slip
/// shows as stops on the sidereal ramp) and the amplitude of its motion about its mean rate.
fn stick_slip(scope: &Telescope, from: u32) -> (usize, f64) {
    let p = lock(&scope.sys.plant);
    let ra: Vec<(f64, f64)> = p
        .history(0)
        .iter()
        .filter(|s| s.cycle >= from)
        .map(|s| (f64::from(s.cycle) * TS, s.position_deg))
        .collect();
    let positions: Vec<f64> = ra.iter().map(|r| r.1).collect();
    let stops = metrics::stops(&positions, STOP_WINDOW_PERIODS, 1.0);
    // About the best straight line: the limit cycle's amplitude, arcsec.
    let Some((slope, mt, mp)) = metrics::least_squares_line(ra.iter().copied()) else {
        return (stops, 0.0);
    };
    let dev = ra
        .iter()
        .map(|r| (r.1 - mp - slope * (r.0 - mt)) * 3600.0)
        .fold(0.0, |a: f64, d| a.max(d.abs()));
    (stops, dev)
}

/// Ten minutes of sidereal tracking of Betelgeuse on the twin with the MPC velocity loop
/// for the slew and `position` for tracking (the rate fed forward): the true error from
/// 120 s on (RMS, peak to peak, max), the RA axis' velocity reversals and its motion about
/// its mean rate, arcsec.
async fn track_on_the_twin(
    position: fn(Axis) -> Controller,
    friction: [FrictionCompensation; 2],
) -> (Figures, usize, f64) {
    track_on(shipped_mechanics(), position, friction).await
}

/// [`track_on_the_twin`] on the given mechanics (all off: the paper's plant).
async fn track_on(
    mechanics: [Mechanics; 2],
    position: fn(Axis) -> Controller,
    friction: [FrictionCompensation; 2],
) -> (Figures, usize, f64) {
    let mut scope =
        Telescope::start_twin(mount(), mechanics, mpc_velocity, position, friction).await;
    scope.unpark_and_track(BETELGEUSE).await;
    let from = lock(&scope.sys.plant).cycle(0).expect("cycle");
    scope.tool.wait_syncs(60_000, LONG).await.expect("SYNC");
    assert_eq!(
        state_of(&scope.status().await).map(|s| s.0),
        Some(TelescopeState::Tracking)
    );
    let star = Star::at(BETELGEUSE.0, BETELGEUSE.1);
    let steady = figures(&scope.tracking_errors(star, from + 12_000));
    let (stops, cycle) = stick_slip(&scope, from + 12_000);
    let _ = scope.shutdown().await;
    (steady, stops, cycle)
}

/// The paper's PID position loop and the position MPC, tracking on the twin, the MPC without
/// and with the dither. Friction and wind are kHz-level loads: the PID's slow integral takes
/// tens of seconds to answer them; the MPC's load observer follows the stick-slip only in
/// part until the dither keeps the axis from sticking. The test asserts that the mount goes
/// on tracking the star, that the dither takes out the stick-slip (fewer stops, a smaller
/// error), and prints what each achieves.
#[tokio::test(start_paused = true)]
async fn sidereal_tracking_on_the_twin() {
    let off = [FrictionCompensation::default(); 2];
    let mut rms = Vec::new();
    for (name, law, friction) in [
        (
            "PID",
            (|a| pid(a, LoopKind::Position)) as fn(Axis) -> Controller,
            off,
        ),
        ("MPC", |a| mpc(a, LoopKind::Position), off),
        ("MPC with dither", |a| mpc(a, LoopKind::Position), dither()),
    ] {
        let (f, stops, cycle) = track_on_the_twin(law, friction).await;
        eprintln!(
            "twin, sidereal, {name} position loop, from 120 s to 600 s: true error RMS {:.1}″, peak to peak {:.1}″, max {:.1}″; RA axis: {stops} stops or reversals over 0.12 s, {cycle:.1}″ about its mean rate",
            f.rms, f.peak_to_peak, f.max
        );
        assert!(f.rms.is_finite() && f.max < 3600.0, "{name}: lost the star");
        rms.push(f.rms);
    }
    assert!(
        rms[2] < 0.5 * rms[1],
        "the dither should take out most of the stick-slip: {:.1}″ with it against {:.1}″ without",
        rms[2],
        rms[1]
    );
}

/// The shipped laws (the velocity MPC, the position MPC with the dither) on the paper's linear
/// plant, where nothing sticks and the dither only ripples the axes (the declination's 6-period
/// dither swings the whole stiff axis; its period is chosen for the twin's play): within one
/// encoder count RMS of the star, printed beside the MPC without the dither and the paper's PID.
#[tokio::test(start_paused = true)]
async fn the_shipped_laws_track_on_the_papers_plant_too() {
    let off = [FrictionCompensation::default(); 2];
    for (name, law, friction) in [
        (
            "paper's PID, no dither",
            (|a| pid(a, LoopKind::Position)) as fn(Axis) -> Controller,
            off,
        ),
        ("MPC, no dither", |a| mpc(a, LoopKind::Position), off),
        (
            "shipped: MPC with dither",
            |a| mpc(a, LoopKind::Position),
            dither(),
        ),
    ] {
        let (f, stops, cycle) = track_on(Default::default(), law, friction).await;
        eprintln!(
            "paper's plant, sidereal, {name} position loop, from 120 s to 600 s: true error RMS {:.1}″, peak to peak {:.1}″, max {:.1}″; RA axis: {stops} stops or reversals over 0.12 s, {cycle:.1}″ about its mean rate",
            f.rms, f.peak_to_peak, f.max
        );
        assert!(f.rms < conformu::COUNT_ARCSEC, "{name}: RMS {:.1}″", f.rms);
    }
}

/// The sky Dec offset of the true pointing from `star`, mean over `secs` from now on, arcsec.
async fn dec_offset_over(scope: &mut Telescope, star: Star, secs: f64) -> f64 {
    let from = lock(&scope.sys.plant).cycle(0).expect("cycle");
    let cycles = (secs / TS) as u32;
    scope.tool.wait_syncs(cycles, LONG).await.expect("SYNC");
    mean_offset(scope, star, from, from + cycles).1
}

/// Three 2 s guide pulses on the twin, the position MPC tracking with `friction`: north, then
/// south (the Dec axis reverses through its 30″ play), then south again. Each pulse's true
/// motion on the sky (mean over 2 s before it against 2 s from 1 s after it), arcsec.
async fn guide_pulses_across_a_reversal(friction: [FrictionCompensation; 2]) -> Vec<f64> {
    use torus_protocol::Message;
    use torus_protocol::can::GuideDirection;
    let mut scope = twin_scope(mount(), friction).await;
    scope.unpark_and_track(BETELGEUSE).await;
    scope.tool.wait_syncs(6_000, LONG).await.expect("SYNC");
    let star = Star::at(BETELGEUSE.0, BETELGEUSE.1);
    let mut moved = Vec::new();
    for (direction, sign) in [
        (GuideDirection::North, 1.0),
        (GuideDirection::South, -1.0),
        (GuideDirection::South, -1.0),
    ] {
        let before = dec_offset_over(&mut scope, star, 2.0).await;
        scope
            .tool
            .send(Message::TelescopeGuide {
                direction,
                duration_ms: 2000,
            })
            .await;
        scope.tool.wait_syncs(300, LONG).await.expect("SYNC");
        let after = dec_offset_over(&mut scope, star, 2.0).await;
        moved.push(sign * (after - before));
        scope.tool.wait_syncs(1_000, LONG).await.expect("SYNC");
    }
    assert_eq!(
        state_of(&scope.status().await).map(|s| s.0),
        Some(TelescopeState::Tracking)
    );
    let _ = scope.shutdown().await;
    moved
}

/// Guide pulses across the Dec reversal (rate × duration 15.04″ at the default guide rate):
/// with nothing for the play the reversing pulse falls short by about the play; with the
/// dither (the twin's law) the motor swings inside the play and every pulse moves within one
/// count of what it should; a backlash take-up (30″ at 0.02°/s on the Coulomb level, no
/// dither) is measured beside them.
#[tokio::test(start_paused = true)]
async fn guide_pulses_across_a_dec_reversal_on_the_twin() {
    let want = torus_nodes::mount::GUIDE_RATE_DEFAULT * 2.0;
    let off = [FrictionCompensation::default(); 2];
    let take_up = [0, 1].map(|i| FrictionCompensation {
        backlash_arcsec: if i == 1 { 30.0 } else { 0.0 },
        backlash_rate_deg_s: 0.02,
        backlash_kick_hz: 8_400.0,
        ..off[i]
    });
    let mut dithered = Vec::new();
    for (name, friction) in [
        ("nothing for the play", off),
        ("the dither", dither()),
        ("a backlash take-up", take_up),
    ] {
        let moved = guide_pulses_across_a_reversal(friction).await;
        eprintln!(
            "twin, 2 s guide pulses (rate × duration {want:.2}″) with {name}, true motion on the sky: north {:.1}″, south across the reversal {:.1}″, south again {:.1}″",
            moved[0], moved[1], moved[2]
        );
        if name == "the dither" {
            dithered = moved;
        }
    }
    let count = telescope::conformu::COUNT_ARCSEC;
    assert!(
        dithered.iter().all(|m| (m - want).abs() <= count),
        "with the dither every pulse within one count of {want:.2}″: {dithered:?}"
    );
}

/// The twin with the laws chosen on it: the velocity MPC for the slews, the position MPC for
/// tracking, with `friction` on it.
async fn twin_scope(
    setup: torus_nodes::mount::MountSetup,
    friction: [FrictionCompensation; 2],
) -> Telescope {
    Telescope::start_twin(
        setup,
        shipped_mechanics(),
        mpc_velocity,
        |a| mpc(a, LoopKind::Position),
        friction,
    )
    .await
}

/// One of ConformU's procedures (telescope::conformu) on the twin with the dither, and what
/// holds there: wind gusts move the true axes by several ″ in 5–10 s (the tracking error
/// above), so ConformU's 1″ on RA and on the other axis is met only in part (the misses are
/// printed); Slewing over within 10″ of the target and the true pointing within one count of
/// it within 5 s, and each move within one count (12.76″) of what was asked, the other axis
/// within one count, are asserted.
async fn conformu_on_the_twin(
    what: &str,
    procedure: impl AsyncFnOnce(
        &mut Telescope,
    ) -> (
        Vec<telescope::conformu::Slew>,
        Vec<telescope::conformu::Move>,
    ),
) {
    use telescope::conformu::*;
    let mut scope = twin_scope(conformance_mount(), dither()).await;
    let (slews, moves) = procedure(&mut scope).await;
    let misses = report("twin", &slews, &moves);
    let _ = scope.shutdown().await;
    eprintln!(
        "twin: {} of {} {what} within ConformU's tolerances",
        moves.len() - misses.len(),
        moves.len()
    );
    assert!(slews.iter().all(|s| s.holds(5.0, false)), "{slews:#?}");
    let off: Vec<&Move> = moves
        .iter()
        .filter(|m| {
            (m.moved - m.want).abs() > COUNT_ARCSEC.max(m.tol) || m.other.abs() > COUNT_ARCSEC
        })
        .collect();
    assert!(off.is_empty(), "{off:#?}");
}

/// ConformU's pulse-guide test and its slews on the twin (the same procedure as
/// conformance.rs on the paper's plant): the slews at four hour angles and 5 s pulses, 37.6″.
#[tokio::test(start_paused = true)]
async fn conformu_s_pulse_guides_on_the_twin() {
    conformu_on_the_twin("pulses", async |scope| {
        telescope::conformu::pulse_guides_at_four_hour_angles(scope).await
    })
    .await;
}

/// ConformU's rate-offset test on the twin: ±0.05″/s and ±40″/s on both axes, each move
/// within 5 % of rate × 10 s or one count.
#[tokio::test(start_paused = true)]
async fn conformu_s_rate_offsets_on_the_twin() {
    conformu_on_the_twin("rate offsets", async |scope| {
        telescope::conformu::rate_offsets(scope).await
    })
    .await;
}
