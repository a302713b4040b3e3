//! What a geared servo mount adds to the paper's identified dynamics: friction with sticking,
//! backlash between motor and axis, the gear train's periodic error, cable drag, wind on an
//! open tube, and a drive that resolves and delays its command. Each term is expressed as the
//! paper expresses its load step — a torque as the drive frequency that would produce it (Hz)
//! — or as an angle (arcsec), so it reads against Table 1's figures.
//!
//! [`AxisTwin`] is the paper's [`AxisPlant`] (the motor side: the identified model from drive
//! frequency to motor angle, in axis degrees) with these terms on top; the encoder reads the
//! axis. With every term off it is the paper's plant, bit for bit.

use serde::{Deserialize, Serialize};

use crate::axis::AxisModel;
use crate::error::{ControlError, finite};
use crate::noise::Gaussian;
use crate::plant::AxisPlant;

/// The sidereal rate, ″/s: periodic-error periods are given, as they are measured, in seconds
/// of sidereal tracking; the gear's phase is the motor angle.
const SIDEREAL_ARCSEC_S: f64 = crate::astro::rates::SIDEREAL;

/// Below this speed (deg/s, a thousandth of the sidereal rate) the axis is taken as at rest.
const REST_DEG_S: f64 = SIDEREAL_ARCSEC_S / 3600.0 * 1e-3;

/// Friction, as drive frequency (Hz): Coulomb + viscous + Stribeck, with a static breakaway
/// above the Coulomb level. At rest the axis sticks until the drive exceeds the breakaway.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Friction {
    /// Sliding (Coulomb) level, Hz.
    pub coulomb_hz: f64,
    /// Static breakaway level, Hz (≥ Coulomb; 0 = the Coulomb level).
    pub breakaway_hz: f64,
    /// Viscous part, Hz per deg/s.
    pub viscous_hz_per_deg_s: f64,
    /// Stribeck speed, deg/s: the friction falls from breakaway to Coulomb over this speed.
    pub stribeck_deg_s: f64,
}

impl Friction {
    fn breakaway(&self) -> f64 {
        self.breakaway_hz.max(self.coulomb_hz)
    }

    /// The friction opposing motion at `omega` (deg/s), Hz, signed against the motion.
    pub fn sliding(&self, omega: f64) -> f64 {
        let level = if self.stribeck_deg_s > 0.0 {
            let r = omega / self.stribeck_deg_s;
            self.coulomb_hz + (self.breakaway() - self.coulomb_hz) * (-r * r).exp()
        } else {
            self.coulomb_hz
        };
        level * omega.signum() + self.viscous_hz_per_deg_s * omega
    }

    fn is_off(&self) -> bool {
        self.coulomb_hz == 0.0 && self.breakaway_hz == 0.0 && self.viscous_hz_per_deg_s == 0.0
    }
}

/// One harmonic of the gear train's periodic error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Harmonic {
    /// Period at the sidereal rate, s.
    pub period_s: f64,
    /// Half of its peak-to-peak, arcsec.
    pub amplitude_arcsec: f64,
    #[serde(default)]
    pub phase_deg: f64,
}

/// Cable drag: a spring about `centre_deg` with a hysteresis band (a play operator of width
/// `hysteresis_deg`: the cables slip inside it).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CableDrag {
    /// Hz per degree away from the centre.
    pub stiffness_hz_per_deg: f64,
    pub centre_deg: f64,
    /// Torque of the hysteresis band at its edge, Hz.
    pub hysteresis_hz: f64,
    pub hysteresis_deg: f64,
}

/// Wind on the tube: a mean torque and gusts, Hz. The gusts are white noise through a
/// second-order low pass at `corner_hz` (a von Kármán-like spectrum: flat, then falling as
/// f⁻² past U/L), scaled to `gust_rms_hz`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Wind {
    pub mean_hz: f64,
    pub gust_rms_hz: f64,
    /// Corner of the gust spectrum, Hz (U/L: 5 m/s over a 2 m scale ≈ 0.4 Hz).
    pub corner_hz: f64,
}

/// The drive: the command it resolves (Hz steps) and the delay before it applies it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Drive {
    pub resolution_hz: f64,
    pub delay_s: f64,
}

/// Which plant a simulation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Plant {
    /// The paper's identified linear models (what Table 1 was designed on).
    #[default]
    Paper,
    /// The paper's models with the configured mechanics on top (`[simulation.mechanics]`):
    /// friction, backlash, periodic error, cable drag, wind, the drive's resolution and delay.
    Twin,
}

impl Plant {
    pub fn name(self) -> &'static str {
        match self {
            Plant::Paper => "paper",
            Plant::Twin => "twin",
        }
    }
}

/// The mechanical terms of one axis (`[simulation.mechanics.<axis>]`); all off by default.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mechanics {
    pub friction: Friction,
    /// Total play between motor and axis, arcsec.
    pub backlash_arcsec: f64,
    pub periodic_error: Vec<Harmonic>,
    pub cable: CableDrag,
    pub wind: Wind,
    pub drive: Drive,
}

impl Mechanics {
    /// Every number finite and in its range, or which one is not.
    pub fn validate(&self) -> Result<(), ControlError> {
        let nonneg = |what: &'static str, v: f64| -> Result<(), ControlError> {
            finite(what, v)?;
            if v < 0.0 {
                return Err(ControlError::OutOfRange {
                    what,
                    reason: format!("{v} must not be negative"),
                });
            }
            Ok(())
        };
        let f = &self.friction;
        nonneg("friction.coulomb_hz", f.coulomb_hz)?;
        nonneg("friction.breakaway_hz", f.breakaway_hz)?;
        nonneg("friction.viscous_hz_per_deg_s", f.viscous_hz_per_deg_s)?;
        nonneg("friction.stribeck_deg_s", f.stribeck_deg_s)?;
        nonneg("backlash_arcsec", self.backlash_arcsec)?;
        for h in &self.periodic_error {
            nonneg("periodic_error.amplitude_arcsec", h.amplitude_arcsec)?;
            finite("periodic_error.phase_deg", h.phase_deg)?;
            if !(h.period_s.is_finite() && h.period_s > 0.0) {
                return Err(ControlError::OutOfRange {
                    what: "periodic_error.period_s",
                    reason: format!("{} must be positive", h.period_s),
                });
            }
        }
        nonneg(
            "cable.stiffness_hz_per_deg",
            self.cable.stiffness_hz_per_deg,
        )?;
        finite("cable.centre_deg", self.cable.centre_deg)?;
        nonneg("cable.hysteresis_hz", self.cable.hysteresis_hz)?;
        nonneg("cable.hysteresis_deg", self.cable.hysteresis_deg)?;
        if self.cable.hysteresis_hz > 0.0 && self.cable.hysteresis_deg == 0.0 {
            return Err(ControlError::OutOfRange {
                what: "cable.hysteresis_deg",
                reason: "a hysteresis torque needs a band wider than 0".into(),
            });
        }
        finite("wind.mean_hz", self.wind.mean_hz)?;
        nonneg("wind.gust_rms_hz", self.wind.gust_rms_hz)?;
        nonneg("wind.corner_hz", self.wind.corner_hz)?;
        if self.wind.gust_rms_hz > 0.0 && self.wind.corner_hz == 0.0 {
            return Err(ControlError::OutOfRange {
                what: "wind.corner_hz",
                reason: "gusts need a corner frequency above 0".into(),
            });
        }
        nonneg("drive.resolution_hz", self.drive.resolution_hz)?;
        nonneg("drive.delay_s", self.drive.delay_s)?;
        if self.drive.delay_s > 1.0 {
            return Err(ControlError::OutOfRange {
                what: "drive.delay_s",
                reason: format!("{} s: a drive answers within a second", self.drive.delay_s),
            });
        }
        Ok(())
    }

    /// The gear's periodic error at motor angle `motor_deg`, arcsec.
    pub fn periodic_error_arcsec(&self, motor_deg: f64) -> f64 {
        let phase_s = motor_deg * 3600.0 / SIDEREAL_ARCSEC_S;
        self.periodic_error
            .iter()
            .map(|h| {
                h.amplitude_arcsec
                    * (std::f64::consts::TAU * phase_s / h.period_s + h.phase_deg.to_radians())
                        .sin()
            })
            .sum()
    }
}

/// The second-order gust filter's state.
#[derive(Debug, Clone)]
struct Gusts {
    noise: Gaussian,
    x: [f64; 2],
    /// Input scale for unit output variance.
    scale: f64,
    /// Per-step pole of each of the two first-order stages.
    pole: f64,
}

impl Gusts {
    fn new(seed: u64, corner_hz: f64, dt: f64) -> Self {
        let pole = (-std::f64::consts::TAU * corner_hz * dt).exp();
        // Two identical first-order stages: the output variance of unit white input is
        // (1 + p²)/(1 − p²)³ · (1 − p)⁴ with the stages' gain (1 − p) each.
        let p2 = pole * pole;
        let var = (1.0 + p2) / (1.0 - p2).powi(3) * (1.0 - pole).powi(4);
        Self {
            noise: Gaussian::new(seed),
            x: [0.0; 2],
            scale: if var > 0.0 { 1.0 / var.sqrt() } else { 0.0 },
            pole,
        }
    }

    fn next(&mut self) -> f64 {
        let w = self.noise.sample() * self.scale;
        self.x[0] = self.pole * self.x[0] + (1.0 - self.pole) * w;
        self.x[1] = self.pole * self.x[1] + (1.0 - self.pole) * self.x[0];
        self.x[1]
    }
}

/// The paper's plant with the mechanics on top: motor side (the identified dynamics), play,
/// axis side (what the encoder reads).
#[derive(Debug, Clone)]
pub struct AxisTwin {
    plant: AxisPlant,
    mech: Mechanics,
    /// Axis angle without the periodic error: the motor angle through the play, deg.
    geared_deg: f64,
    stuck: bool,
    /// Cable play operator's output, deg.
    cable_z: f64,
    gusts: Option<Gusts>,
    /// Commands waiting out the drive's delay (oldest first), and how many steps it lasts.
    queue: std::collections::VecDeque<f64>,
    delay_steps: usize,
}

impl AxisTwin {
    /// `seed` drives the gusts (the same seed, the same wind).
    pub fn new(
        model: &AxisModel,
        dt: f64,
        u_limit: f64,
        mech: Mechanics,
        seed: u64,
    ) -> Result<Self, ControlError> {
        mech.validate()?;
        let plant = AxisPlant::new(model, dt, u_limit)?;
        let gusts =
            (mech.wind.gust_rms_hz > 0.0).then(|| Gusts::new(seed, mech.wind.corner_hz, dt));
        let delay_steps = (mech.drive.delay_s / dt).round() as usize;
        Ok(Self {
            plant,
            geared_deg: 0.0,
            stuck: !mech.friction.is_off(),
            cable_z: mech.cable.centre_deg,
            gusts,
            queue: std::collections::VecDeque::from(vec![0.0; delay_steps]),
            delay_steps,
            mech,
        })
    }

    pub fn dt(&self) -> f64 {
        self.plant.dt()
    }

    pub fn u_limit(&self) -> f64 {
        self.plant.u_limit()
    }

    pub fn mechanics(&self) -> &Mechanics {
        &self.mech
    }

    /// The torque the environment puts on the motor side now (cable, wind), Hz.
    fn environment(&mut self) -> f64 {
        let c = self.mech.cable;
        let theta = self.plant.position();
        let mut hz = -c.stiffness_hz_per_deg * (theta - c.centre_deg);
        if c.hysteresis_deg > 0.0 {
            let half = c.hysteresis_deg / 2.0;
            self.cable_z = self.cable_z.clamp(theta - half, theta + half);
            hz -= c.hysteresis_hz * (theta - self.cable_z) / half;
        }
        hz += self.mech.wind.mean_hz;
        if let Some(g) = self.gusts.as_mut() {
            hz += self.mech.wind.gust_rms_hz * g.next();
        }
        hz
    }

    /// Advance one sub-step with drive command `u` and load `d` (Hz); returns the command the
    /// motor received (resolved, delayed and clamped by the drive).
    pub fn step(&mut self, u: f64, d: f64) -> f64 {
        let dr = self.mech.drive;
        let mut cmd = if u.is_finite() { u } else { 0.0 };
        if dr.resolution_hz > 0.0 {
            cmd = (cmd / dr.resolution_hz).round() * dr.resolution_hz;
        }
        if self.delay_steps > 0 {
            self.queue.push_back(cmd);
            cmd = self.queue.pop_front().unwrap_or(0.0);
        }
        let applied = cmd.clamp(-self.plant.u_limit(), self.plant.u_limit());
        let load = d + self.environment();
        let f = self.mech.friction;
        if f.is_off() {
            self.plant.step(applied, load);
        } else {
            let drive = applied + load;
            let omega = self.plant.velocity();
            if self.stuck || omega.abs() < REST_DEG_S {
                if drive.abs() <= f.breakaway() {
                    // Static friction holds whatever the drive asks below the breakaway.
                    self.stuck = true;
                    self.plant.set_state(self.plant.position(), 0.0);
                } else {
                    self.stuck = false;
                    self.plant
                        .step(applied, load - f.breakaway() * drive.signum());
                }
            } else {
                self.plant.step(applied, load - f.sliding(omega));
                // Through zero speed: the friction reverses, and holds if the drive cannot
                // break it away the other way.
                if self.plant.velocity().signum() != omega.signum() && drive.abs() <= f.breakaway()
                {
                    self.stuck = true;
                    self.plant.set_state(self.plant.position(), 0.0);
                }
            }
        }
        // The play: the axis follows the motor only once the motor has taken it up.
        let half = self.mech.backlash_arcsec / 3600.0 / 2.0;
        let m = self.plant.position();
        self.geared_deg = self.geared_deg.clamp(m - half, m + half);
        applied
    }

    /// The motor-side angle (the paper's plant), deg.
    pub fn motor_position(&self) -> f64 {
        self.plant.position()
    }

    /// The axis angle the encoder reads: the motor through the play, plus the gear's periodic
    /// error, deg.
    pub fn position(&self) -> f64 {
        self.geared_deg + self.mech.periodic_error_arcsec(self.plant.position()) / 3600.0
    }

    /// The motor-side speed, deg/s (the axis' between reversals).
    pub fn velocity(&self) -> f64 {
        self.plant.velocity()
    }

    pub fn acceleration(&self) -> f64 {
        self.plant.acceleration()
    }

    pub fn is_stuck(&self) -> bool {
        self.stuck
    }

    /// Place the axis at rest at `position`, or moving steadily at `velocity` (the play
    /// centred, the periodic error as the gear stands).
    pub fn set_state(&mut self, position: f64, velocity: f64) {
        self.plant.set_state(position, velocity);
        self.geared_deg = position;
        self.cable_z = position;
        self.stuck = velocity == 0.0 && !self.mech.friction.is_off();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::Axis;

    const DT: f64 = 0.001;

    fn twin(mech: Mechanics) -> AxisTwin {
        AxisTwin::new(&AxisModel::paper(Axis::Ascension), DT, 350_000.0, mech, 7).expect("twin")
    }

    fn run(t: &mut AxisTwin, seconds: f64, u: f64) {
        for _ in 0..(seconds / DT).round() as usize {
            t.step(u, 0.0);
        }
    }

    #[test]
    fn with_every_term_off_it_is_the_papers_plant_bit_for_bit() {
        let model = AxisModel::paper(Axis::Declination);
        let mut p = AxisPlant::new(&model, DT, 350_000.0).expect("plant");
        let mut t = AxisTwin::new(&model, DT, 350_000.0, Mechanics::default(), 1).expect("twin");
        for k in 0..5000 {
            let u = 1000.0 * ((k as f64) * 0.01).sin() + if k > 2500 { 4e5 } else { 0.0 };
            assert_eq!(p.step(u, 50.0), t.step(u, 50.0));
            assert_eq!(p.position().to_bits(), t.position().to_bits(), "step {k}");
            assert_eq!(p.velocity().to_bits(), t.velocity().to_bits());
        }
    }

    #[test]
    fn below_the_breakaway_the_axis_sticks_and_above_it_slides_at_the_coulomb_level() {
        let friction = Friction {
            coulomb_hz: 400.0,
            breakaway_hz: 600.0,
            viscous_hz_per_deg_s: 0.0,
            stribeck_deg_s: 0.001,
        };
        let mut t = twin(Mechanics {
            friction,
            ..Default::default()
        });
        run(&mut t, 2.0, 550.0);
        assert_eq!(t.position(), 0.0, "held by static friction");
        assert!(t.is_stuck());
        // Past the breakaway it moves, and settles where drive − Coulomb drives it.
        run(&mut t, 5.0, 2000.0);
        let dc = AxisModel::paper(Axis::Ascension).dc_gain();
        let want = dc * (2000.0 - 400.0);
        assert!(
            (t.velocity() - want).abs() < 1e-3 * want,
            "{} vs {want}",
            t.velocity()
        );
        // Drive off: it stops and stays stopped.
        run(&mut t, 3.0, 0.0);
        let p = t.position();
        assert!(t.is_stuck() && t.velocity() == 0.0);
        run(&mut t, 1.0, 300.0);
        assert_eq!(t.position(), p);
    }

    #[test]
    fn the_play_is_taken_up_before_the_axis_reverses() {
        let mut t = twin(Mechanics {
            backlash_arcsec: 20.0,
            ..Default::default()
        });
        run(&mut t, 2.0, 1000.0);
        let (m0, a0) = (t.motor_position(), t.position());
        // Forward: the axis trails the motor by half the play.
        assert!(
            ((m0 - a0) * 3600.0 - 10.0).abs() < 1e-6,
            "{}",
            (m0 - a0) * 3600.0
        );
        // Back: the motor runs on while it stops (the axis with it), then turns; by less
        // than the play after the turn, the axis does not move.
        while t.velocity() >= 0.0 {
            t.step(-1000.0, 0.0);
        }
        let (m_turn, a_turn) = (t.motor_position(), t.position());
        assert!(m_turn >= m0 && a_turn >= a0);
        while t.motor_position() > m_turn - 15.0 / 3600.0 {
            t.step(-1000.0, 0.0);
        }
        let moved = (t.position() - a_turn) * 3600.0;
        assert!(moved.abs() < 1e-9, "axis moved {moved}″ inside the play");
        // Beyond it, the axis follows, half the play ahead.
        run(&mut t, 2.0, -1000.0);
        assert!(((t.position() - t.motor_position()) * 3600.0 - 10.0).abs() < 1e-6);
    }

    #[test]
    fn the_periodic_error_has_its_periods_at_the_sidereal_rate() {
        let mech = Mechanics {
            periodic_error: vec![Harmonic {
                period_s: 100.0,
                amplitude_arcsec: 5.0,
                phase_deg: 0.0,
            }],
            ..Default::default()
        };
        // A quarter period of sidereal motion: the full amplitude; a whole one: back to zero.
        let quarter = 25.0 * SIDEREAL_ARCSEC_S / 3600.0;
        assert!((mech.periodic_error_arcsec(quarter) - 5.0).abs() < 1e-9);
        assert!(mech.periodic_error_arcsec(4.0 * quarter).abs() < 1e-9);
        let mut t = twin(mech);
        t.set_state(quarter, 0.0);
        assert!(((t.position() - quarter) * 3600.0 - 5.0).abs() < 1e-9);
    }

    #[test]
    fn the_cable_pulls_back_to_its_centre_with_hysteresis() {
        let cable = CableDrag {
            stiffness_hz_per_deg: 100.0,
            centre_deg: 0.0,
            hysteresis_hz: 50.0,
            hysteresis_deg: 1.0,
        };
        let mut t = twin(Mechanics {
            cable,
            ..Default::default()
        });
        t.set_state(10.0, 0.0);
        t.cable_z = 10.5; // last moved down: the band's upper edge
        let down = t.environment();
        t.cable_z = 9.5; // last moved up
        let up = t.environment();
        assert!((down - (-1000.0 + 50.0)).abs() < 1e-9, "{down}");
        assert!((up - (-1000.0 - 50.0)).abs() < 1e-9, "{up}");
    }

    #[test]
    fn gusts_are_the_same_for_a_seed_and_have_the_rms_asked() {
        let mech = Mechanics {
            wind: Wind {
                mean_hz: 30.0,
                gust_rms_hz: 20.0,
                corner_hz: 0.4,
            },
            ..Default::default()
        };
        let samples = |seed| {
            let mut t = AxisTwin::new(
                &AxisModel::paper(Axis::Ascension),
                DT,
                350_000.0,
                mech.clone(),
                seed,
            )
            .expect("twin");
            (0..400_000).map(|_| t.environment()).collect::<Vec<f64>>()
        };
        let (a, b, c) = (samples(3), samples(3), samples(4));
        assert_eq!(a, b);
        assert_ne!(a, c);
        let n = a.len() as f64;
        let mean = a.iter().sum::<f64>() / n;
        let rms = (a.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        assert!((mean - 30.0).abs() < 5.0, "mean {mean}");
        assert!((rms - 20.0).abs() < 4.0, "rms {rms}");
    }

    #[test]
    fn the_drive_resolves_and_delays_its_command() {
        let mut t = twin(Mechanics {
            drive: Drive {
                resolution_hz: 10.0,
                delay_s: 0.003,
            },
            ..Default::default()
        });
        let applied: Vec<f64> = [104.0, 0.0, 0.0, 0.0, 0.0]
            .iter()
            .map(|&u| t.step(u, 0.0))
            .collect();
        assert_eq!(applied, vec![0.0, 0.0, 0.0, 100.0, 0.0]);
    }

    #[test]
    fn bad_numbers_are_refused_with_what_is_wrong() {
        for (m, what) in [
            (
                Mechanics {
                    backlash_arcsec: -1.0,
                    ..Default::default()
                },
                "backlash_arcsec",
            ),
            (
                Mechanics {
                    periodic_error: vec![Harmonic {
                        period_s: 0.0,
                        amplitude_arcsec: 1.0,
                        phase_deg: 0.0,
                    }],
                    ..Default::default()
                },
                "periodic_error.period_s",
            ),
            (
                Mechanics {
                    wind: Wind {
                        gust_rms_hz: 1.0,
                        ..Default::default()
                    },
                    ..Default::default()
                },
                "wind.corner_hz",
            ),
            (
                Mechanics {
                    friction: Friction {
                        coulomb_hz: f64::NAN,
                        ..Default::default()
                    },
                    ..Default::default()
                },
                "friction.coulomb_hz",
            ),
        ] {
            let e = m.validate().expect_err(what);
            assert!(e.to_string().contains(what), "{e}");
        }
    }
}
