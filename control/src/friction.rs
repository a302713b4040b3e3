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
}

impl FrictionCompensation {
    pub fn is_off(&self) -> bool {
        self.dither_hz == 0.0
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        let bad = |what, reason: String| Err(ControlError::OutOfRange { what, reason });
        for (what, v) in [
            ("dither_hz", self.dither_hz),
            ("dither_below_deg_s", self.dither_below_deg_s),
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

#[cfg(test)]
mod tests {
    use super::*;

    fn dither() -> FrictionCompensation {
        FrictionCompensation {
            dither_hz: 20_000.0,
            dither_period_cycles: 4,
            dither_below_deg_s: 0.05,
        }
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
        ];
        for (c, field) in cases {
            let e = c.validate().expect_err("refused").to_string();
            assert!(e.contains(field), "{e} should name {field}");
        }
    }
}
