use super::*;
use crate::axis::Axis;
use crate::mechanics::{AxisTwin, CableDrag, Drive, Friction, Harmonic, Mechanics, Wind};
use crate::noise::Gaussian;

const TS: f64 = 0.01;
const SUBSTEPS: usize = 10;
const DEG_PER_COUNT: f64 = 360.0 / 101_600.0;

/// Play the test into a twin with these mechanics, as the stack would: one command a cycle,
/// the encoder's counts (nearest count) read at the start of each cycle.
fn record(
    axis: Axis,
    mech: Mechanics,
    plan: FrictionPlan,
) -> Result<Vec<FrictionSample>, FrictionTestError> {
    let model = AxisModel::paper(axis);
    let mut twin = AxisTwin::new(&model, TS / SUBSTEPS as f64, 350_000.0, mech, 3).expect("twin");
    let mut test = FrictionTest::new(plan, TS, DEG_PER_COUNT).expect("test");
    let mut rows = Vec::new();
    for k in 0..2_000_000u32 {
        let counts = (twin.position() / DEG_PER_COUNT).round() as i64;
        let Some((u, segment)) = test.next(counts)? else {
            return Ok(rows);
        };
        rows.push(FrictionSample {
            t: f64::from(k) * TS,
            u,
            position_deg: counts as f64 * DEG_PER_COUNT,
            segment,
        });
        for _ in 0..SUBSTEPS {
            twin.step(u, 0.0);
        }
    }
    panic!("the test never ended");
}

/// A mount the identifier is not shown: friction, play and load drawn from `seed`, with the
/// shipped periodic error and cable drag on top, the wind's mean (no gusts: commissioning is
/// done on a calm night or in a closed dome) and the drive's resolution and delay.
fn hidden(seed: u64) -> Mechanics {
    let mut g = Gaussian::new(seed);
    let mut between = |lo: f64, hi: f64| lo + (hi - lo) * g.uniform();
    let breakaway = between(8_000.0, 20_000.0);
    let pe = [
        (230.5, 3.433),
        (122.0, 1.173),
        (49.4, 0.374),
        (9.56, 0.233),
        (76.84, 0.238),
    ];
    Mechanics {
        friction: Friction {
            breakaway_hz: breakaway,
            coulomb_hz: breakaway * between(0.6, 0.85),
            viscous_hz_per_deg_s: between(200.0, 800.0),
            stribeck_deg_s: 0.002,
        },
        backlash_arcsec: between(3.0, 40.0),
        periodic_error: pe
            .iter()
            .map(|&(period_s, amplitude_arcsec)| Harmonic {
                period_s,
                amplitude_arcsec,
                phase_deg: between(0.0, 360.0),
            })
            .collect(),
        cable: CableDrag {
            stiffness_hz_per_deg: 40.0,
            centre_deg: 0.0,
            hysteresis_hz: 500.0,
            hysteresis_deg: 2.0,
        },
        wind: Wind {
            mean_hz: between(-8_000.0, 8_000.0),
            gust_rms_hz: 0.0,
            corner_hz: 0.4,
        },
        drive: Drive {
            resolution_hz: 10.0,
            delay_s: 0.001,
        },
    }
}

fn within(what: &str, got: Estimate, want: f64, tol: f64) {
    assert!(
        (got.value - want).abs() <= tol,
        "{what}: {:.1} ± {:.1} against {want:.1} (tolerance {tol:.1})",
        got.value,
        got.sigma
    );
}

#[test]
fn the_hidden_friction_and_play_of_a_twin_come_back_within_ten_percent_and_two_arcsec() {
    for (seed, axis) in [
        (1, Axis::Ascension),
        (2, Axis::Declination),
        (3, Axis::Ascension),
        (4, Axis::Declination),
    ] {
        let mech = hidden(seed);
        let rows = record(axis, mech.clone(), FrictionPlan::default()).expect("test ran");
        let got = identify_friction(&rows, &AxisModel::paper(axis)).expect("identified");
        let f = mech.friction;
        eprintln!(
            "seed {seed} {axis:?}: {} s; breakaway {:.0} ({:.0}) coulomb {:.0} ({:.0}) viscous {:.0} ({:.0}) load {:.0} ({:.0}) play {:.1} ± {:.1} ({:.1}) stribeck < {:.4}",
            rows.len() as f64 * TS,
            got.breakaway_hz.value,
            f.breakaway_hz,
            got.coulomb_hz.value,
            f.coulomb_hz,
            got.viscous_hz_per_deg_s.value,
            f.viscous_hz_per_deg_s,
            got.load_hz.value,
            mech.wind.mean_hz,
            got.backlash_arcsec.value,
            got.backlash_arcsec.sigma,
            mech.backlash_arcsec,
            got.stribeck_below_deg_s,
        );
        within(
            "breakaway",
            got.breakaway_hz,
            f.breakaway_hz,
            0.1 * f.breakaway_hz,
        );
        // Sliding, the cables' hysteresis drags like Coulomb friction: the test measures both.
        let sliding = f.coulomb_hz + mech.cable.hysteresis_hz;
        within("coulomb + cable", got.coulomb_hz, sliding, 0.05 * sliding);
        within("coulomb", got.coulomb_hz, f.coulomb_hz, 0.1 * f.coulomb_hz);
        within(
            "viscous",
            got.viscous_hz_per_deg_s,
            f.viscous_hz_per_deg_s,
            0.1 * f.viscous_hz_per_deg_s,
        );
        within("backlash", got.backlash_arcsec, mech.backlash_arcsec, 2.0);
        assert!(
            got.stribeck_below_deg_s >= f.stribeck_deg_s,
            "{}",
            got.stribeck_below_deg_s
        );
    }
}

#[test]
fn a_clamped_axis_and_a_runaway_stop_the_test_with_the_reason() {
    let clamped = Mechanics {
        friction: Friction {
            breakaway_hz: 200_000.0,
            coulomb_hz: 150_000.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let plan = FrictionPlan {
        max_hz: 50_000.0,
        ramp_hz_per_s: 20_000.0,
        ..Default::default()
    };
    let err = record(Axis::Ascension, clamped, plan).expect_err("no breakaway");
    assert!(
        matches!(err, FrictionTestError::NoBreakaway { dir: '+', .. }),
        "{err}"
    );
    let plan = FrictionPlan {
        max_travel_deg: 0.5,
        ..Default::default()
    };
    let err = record(Axis::Ascension, hidden(5), plan).expect_err("too far");
    assert!(matches!(err, FrictionTestError::Travel { .. }), "{err}");
    assert!(err.to_string().contains("max_travel_deg"), "{err}");
}

#[test]
fn segments_read_back_from_their_codes_and_bad_codes_are_named() {
    for s in [
        Segment::Ramp { dir: 1, n: 0 },
        Segment::Slide { dir: -1, n: 3 },
        Segment::Pulse { dir: 1, n: 47 },
    ] {
        assert_eq!(Segment::from_code(s.code()), Ok(s));
    }
    assert_eq!(Segment::Slide { dir: -1, n: 3 }.code(), -200_003.0);
    assert_eq!(Segment::Slide { dir: -1, n: 3 }.to_string(), "slide-3");
    for bad in [0.0, 1.5, 400_001.0, 50_000.0, f64::NAN] {
        let err = Segment::from_code(bad).expect_err("bad code");
        assert!(err.contains("kind"), "{err}");
    }
}

#[test]
fn a_plan_that_cannot_identify_is_refused_with_the_field_named() {
    let bad = [
        FrictionPlan {
            ramps: 1,
            ..Default::default()
        },
        FrictionPlan {
            slide_levels: vec![1.5],
            ..Default::default()
        },
        FrictionPlan {
            slide_levels: vec![0.9, 2.0],
            ..Default::default()
        },
        FrictionPlan {
            pulse_level: 1.0,
            ..Default::default()
        },
        FrictionPlan {
            rest_s: f64::NAN,
            ..Default::default()
        },
    ];
    for (plan, field) in bad.into_iter().zip([
        "ramps",
        "slide_levels",
        "slide_levels",
        "pulse_level",
        "rest_s",
    ]) {
        let err = plan.validate().expect_err(field).to_string();
        assert!(err.contains(field), "{err}");
    }
}

#[test]
fn a_record_without_the_parts_is_refused_not_guessed() {
    let err = identify_friction(&[], &AxisModel::paper(Axis::Ascension)).expect_err("empty");
    assert!(err.to_string().contains("ramp"), "{err}");
}
