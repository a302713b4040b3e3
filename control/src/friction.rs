//! Friction compensation for a position loop: what the law's own command gets on top of it
//! while the axis tracks or holds.
//!
//! **Dither**: a square wave of `dither_hz` with a period of `dither_period_cycles` control
//! periods, while the reference moves slower than `dither_below_deg_s`. At the sidereal rate
//! the drive needs tens of Hz to turn the axis against kHz of static friction, and a gust or
//! a count's correction that brings the axis to rest leaves it stuck until the law has wound
//! up past the breakaway: it then slips, overshoots, and sticks again (the stick-slip limit
//! cycle). A dither above the breakaway breaks the axis free every half period, so it never
//! sticks and friction acts as a smooth drag the law's integral or load observer takes up.
//! Its period is chosen against the drive's own dynamics: fast enough that the axis angle
//! ripples by a fraction of a count (the drive's ~6 Hz dynamics filter it), slow enough that
//! the motor's speed still swings past zero each half period. Chosen over a friction
//! observer because the encoder cannot tell a stuck axis from a slow one at 1.2 counts per
//! second; over a breakaway "kick" because a kick waits for the stick it should prevent.
//! The other remedies: Coulomb feed-forward with a smooth sign of the reference's rate does
//! nothing while the RA axis tracks one way (the load observer already holds that level), and
//! on a guide pulse across the Dec reversal the dither already gets the pulse's motion within a
//! count (nodes/tests/twin.rs).
//!
//! **Backlash take-up** (off unless `backlash_arcsec` is set): when the reference reverses,
//! the motor must cross the play before the axis (and its encoder) moves at all; the position
//! loop only starts to push once its error has grown. As OnStepX and EQMod do, the take-up
//! drives the motor across the play at a set rate at once: `backlash_rate_deg_s` fed forward
//! (through the model's DC gain) on top of `backlash_kick_hz` (the motor's friction: it is
//! stuck at the reversal, and a rate's few hundred Hz would not move it; `torus identify
//! --friction` measures it), for as long as crossing `backlash_arcsec` at that rate takes.
//! Measured on the twin against the dither (nodes/tests/twin.rs, docs/controllers.md).
//!
//! Pure: the cycle count and the reference's rate in, Hz out.

use serde::{Deserialize, Serialize};

use crate::error::{ControlError, finite};

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrictionCompensation {
    /// Dither amplitude, Hz (0: no dither).
    pub dither_hz: f64,
    /// Dither period, control periods (even, ≥ 2).
    pub dither_period_cycles: u32,
    /// Dither only while the reference moves slower than this, deg/s (tracking, guiding and
    /// holding; not slewing, where friction is sliding anyway).
    pub dither_below_deg_s: f64,
    /// The play the motor crosses when the reference reverses, arcsec (0: no take-up).
    pub backlash_arcsec: f64,
    /// The motor's rate while it takes up the play, deg/s.
    pub backlash_rate_deg_s: f64,
    /// Added to the take-up's rate while it lasts, the way it goes: the motor's friction
    /// (Coulomb level to breakaway), Hz.
    pub backlash_kick_hz: f64,
}

/// A reference slower than this has no direction (holding; refraction's drift on Dec): 0.36″/s.
pub const REVERSAL_BELOW_DEG_S: f64 = 1e-4;

impl FrictionCompensation {
    pub fn is_off(&self) -> bool {
        self.dither_hz == 0.0
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        let bad = |what, reason: String| Err(ControlError::OutOfRange { what, reason });
        for (what, v) in [
            ("dither_hz", self.dither_hz),
            ("dither_below_deg_s", self.dither_below_deg_s),
            ("backlash_arcsec", self.backlash_arcsec),
            ("backlash_rate_deg_s", self.backlash_rate_deg_s),
            ("backlash_kick_hz", self.backlash_kick_hz),
        ] {
            finite(what, v)?;
            if v < 0.0 {
                return bad(what, format!("must be ≥ 0, got {v}"));
            }
        }
        if self.dither_hz > 0.0 {
            let p = self.dither_period_cycles;
            if p < 2 || !p.is_multiple_of(2) {
                return bad(
                    "dither_period_cycles",
                    format!("a square wave needs an even period of at least 2 cycles, got {p}"),
                );
            }
            if self.dither_below_deg_s == 0.0 {
                return bad(
                    "dither_below_deg_s",
                    "with dither_hz set, the rate below which it acts must be > 0".into(),
                );
            }
        }
        if self.backlash_arcsec > 0.0 && self.backlash_rate_deg_s == 0.0 {
            return bad(
                "backlash_rate_deg_s",
                "with backlash_arcsec set, the take-up rate must be > 0".into(),
            );
        }
        Ok(())
    }

    /// The command to add in control period `cycle` while the reference moves at `rate_deg_s`.
    pub fn command(&self, cycle: u64, rate_deg_s: f64) -> f64 {
        let slow = rate_deg_s.abs() < self.dither_below_deg_s; // false for NaN: no dither
        if self.dither_hz == 0.0 || self.dither_period_cycles < 2 || !slow {
            return 0.0;
        }
        let half = u64::from(self.dither_period_cycles / 2);
        if (cycle / half).is_multiple_of(2) {
            self.dither_hz
        } else {
            -self.dither_hz
        }
    }
}

/// The backlash take-up's state: the way the reference last moved, and how much of the play
/// the motor has still to cross.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TakeUp {
    /// +1, −1, or 0 before the reference has moved.
    direction: f64,
    remaining_deg: f64,
}

impl TakeUp {
    /// The reference's rate this period, in a loop that drives the axis through the play by
    /// itself (a slew in the velocity loop): the way it goes is noted, no take-up is owed.
    pub fn follow(&mut self, rate_deg_s: f64) {
        if rate_deg_s.abs() >= REVERSAL_BELOW_DEG_S {
            self.direction = rate_deg_s.signum();
            self.remaining_deg = 0.0;
        }
    }

    /// The command to add to the position loop's this period (Hz), the reference moving at
    /// `rate_deg_s`: the kick and the take-up rate through `hz_per_deg_s` (the model's DC gain
    /// inverted) from a reversal until the play is crossed, the last period's share in
    /// proportion.
    pub fn command(
        &mut self,
        comp: &FrictionCompensation,
        rate_deg_s: f64,
        ts: f64,
        hz_per_deg_s: f64,
    ) -> f64 {
        let play = comp.backlash_arcsec / 3600.0;
        if play <= 0.0 || comp.backlash_rate_deg_s <= 0.0 {
            return 0.0;
        }
        if rate_deg_s.abs() >= REVERSAL_BELOW_DEG_S {
            let way = rate_deg_s.signum();
            if self.direction != 0.0 && way != self.direction {
                // Reversed, perhaps in the middle of a take-up: the motor goes back across
                // what it crossed of the play so far.
                self.remaining_deg = play - self.remaining_deg;
            }
            self.direction = way;
        }
        if self.remaining_deg <= 0.0 {
            return 0.0;
        }
        let step = comp.backlash_rate_deg_s * ts;
        let share = (self.remaining_deg / step).min(1.0);
        self.remaining_deg = (self.remaining_deg - step).max(0.0);
        self.direction * (comp.backlash_kick_hz + comp.backlash_rate_deg_s * hz_per_deg_s) * share
    }

    /// Motor travel still owed to the play, deg.
    pub fn remaining_deg(&self) -> f64 {
        self.remaining_deg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dither() -> FrictionCompensation {
        FrictionCompensation {
            dither_hz: 20_000.0,
            dither_period_cycles: 4,
            dither_below_deg_s: 0.05,
            ..FrictionCompensation::default()
        }
    }

    fn take_up() -> FrictionCompensation {
        FrictionCompensation {
            backlash_arcsec: 36.0,
            backlash_rate_deg_s: 0.004,
            ..FrictionCompensation::default()
        }
    }

    #[test]
    fn a_reversal_drives_the_motor_across_the_play_at_the_rate() {
        let (c, ts, k) = (take_up(), 0.01, 20_000.0);
        c.validate().expect("valid");
        let mut t = TakeUp::default();
        // The first motion sets the way; nothing is owed for it.
        assert_eq!(t.command(&c, 0.002, ts, k), 0.0);
        assert_eq!(t.command(&c, 0.0, ts, k), 0.0);
        // Reversed: 36″ = 0.01° at 0.004°/s is 2.5 s, 250 periods at −80 Hz (the last share
        // in proportion), then nothing.
        let u: Vec<f64> = (0..300).map(|_| t.command(&c, -0.002, ts, k)).collect();
        let crossed: f64 = u.iter().map(|u| -u / k * ts).sum();
        assert!((crossed - 0.01).abs() < 1e-12, "{crossed}");
        assert!(
            u[..249].iter().all(|u| (u + 80.0).abs() < 1e-9),
            "{:?}",
            &u[..3]
        );
        assert!(u[252..].iter().all(|u| *u == 0.0));
        // Holding (no direction) and going on the same way owe nothing.
        assert_eq!(t.command(&c, 0.0, ts, k), 0.0);
        assert_eq!(t.command(&c, -0.002, ts, k), 0.0);
    }

    #[test]
    fn the_kick_rides_on_the_take_up_rate_the_way_it_goes() {
        let c = FrictionCompensation {
            backlash_kick_hz: 8_000.0,
            ..take_up()
        };
        let mut t = TakeUp::default();
        t.command(&c, -0.002, 0.01, 20_000.0);
        assert_eq!(t.command(&c, 0.002, 0.01, 20_000.0), 8_080.0);
    }

    #[test]
    fn a_reversal_in_the_middle_of_a_take_up_goes_back_what_it_crossed() {
        let (c, ts, k) = (take_up(), 0.01, 20_000.0);
        let mut t = TakeUp::default();
        t.command(&c, 0.002, ts, k);
        for _ in 0..100 {
            t.command(&c, -0.002, ts, k); // 0.004° of the 0.01° crossed
        }
        assert!((t.remaining_deg() - 0.006).abs() < 1e-12);
        let u = t.command(&c, 0.002, ts, k);
        assert!((u - 80.0).abs() < 1e-9);
        assert!(
            (t.remaining_deg() - (0.004 - 0.00004)).abs() < 1e-12,
            "{}",
            t.remaining_deg()
        );
    }

    #[test]
    fn a_slew_notes_the_way_and_cancels_what_was_owed() {
        let (c, ts, k) = (take_up(), 0.01, 20_000.0);
        let mut t = TakeUp::default();
        t.command(&c, 0.002, ts, k);
        t.command(&c, -0.002, ts, k);
        t.follow(-2.0);
        assert_eq!(t.remaining_deg(), 0.0);
        assert_eq!(t.command(&c, -0.002, ts, k), 0.0);
        // Off: nothing, whatever the reference does.
        let off = FrictionCompensation::default();
        let mut t = TakeUp::default();
        assert_eq!(
            t.command(&off, 0.002, ts, k) + t.command(&off, -0.002, ts, k),
            0.0
        );
    }

    #[test]
    fn off_by_default_and_adds_nothing() {
        let c = FrictionCompensation::default();
        assert!(c.is_off());
        c.validate().expect("the default is valid");
        assert_eq!(c.command(0, 0.004), 0.0);
        assert_eq!(c.command(7, -3.0), 0.0);
    }

    #[test]
    fn dither_is_a_zero_mean_square_wave_of_its_period() {
        let c = dither();
        c.validate().expect("valid");
        let wave: Vec<f64> = (0..8).map(|k| c.command(k, 0.004)).collect();
        assert_eq!(
            wave,
            [20e3, 20e3, -20e3, -20e3, 20e3, 20e3, -20e3, -20e3].to_vec()
        );
        let mean: f64 = (0..400).map(|k| c.command(k, 0.0)).sum::<f64>() / 400.0;
        assert_eq!(mean, 0.0);
    }

    #[test]
    fn dither_stops_while_slewing() {
        let c = dither();
        assert_eq!(c.command(0, 0.05), 0.0);
        assert_eq!(c.command(0, -4.0), 0.0);
        assert_eq!(c.command(0, -0.049), 20e3);
    }

    #[test]
    fn no_dither_for_a_rate_that_is_not_a_number() {
        assert_eq!(dither().command(0, f64::NAN), 0.0);
    }

    #[test]
    fn bad_settings_are_refused_with_the_field_named() {
        let cases = [
            (
                FrictionCompensation {
                    dither_period_cycles: 3,
                    ..dither()
                },
                "dither_period_cycles",
            ),
            (
                FrictionCompensation {
                    dither_period_cycles: 0,
                    ..dither()
                },
                "dither_period_cycles",
            ),
            (
                FrictionCompensation {
                    dither_below_deg_s: 0.0,
                    ..dither()
                },
                "dither_below_deg_s",
            ),
            (
                FrictionCompensation {
                    dither_hz: -1.0,
                    ..dither()
                },
                "dither_hz",
            ),
            (
                FrictionCompensation {
                    dither_hz: f64::NAN,
                    ..dither()
                },
                "dither_hz",
            ),
            (
                FrictionCompensation {
                    backlash_arcsec: 30.0,
                    ..dither()
                },
                "backlash_rate_deg_s",
            ),
            (
                FrictionCompensation {
                    backlash_arcsec: -1.0,
                    ..dither()
                },
                "backlash_arcsec",
            ),
        ];
        for (c, field) in cases {
            let e = c.validate().expect_err("refused").to_string();
            assert!(e.contains(field), "{e} should name {field}");
        }
    }
}
