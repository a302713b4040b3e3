//! Commissioning one axis' friction and play (`torus experiment --friction`, `torus identify
//! --friction`): an open-loop test played into the drive, and the identification of its
//! record. Pure: the caller feeds encoder counts in and sends the commands out.
//!
//! The test, from rest, within the working area:
//! 1. **Breakaway ramps**: the drive ramps slowly from 0 until the axis moves, `ramps` times
//!    each way. The first ramp of each direction also takes up the play and is not used.
//!    A constant load (imbalance, the wind's mean) shifts both directions alike:
//!    breakaway = (u₊ − u₋)/2, load = −(u₊ + u₋)/2.
//! 2. **Sliding levels**: held drive levels, both ways, a multiple of the breakaway above the
//!    load found in 1. In steady sliding `u − ω/dc = F(ω) − load`, with `dc` the configured
//!    linear model's gain: a least-squares line in (sign ω, ω) gives Coulomb and viscous.
//!    Viscous is the part the linear model does not already hold (the paper's model was
//!    identified on the real mount, so its gain has the real mount's damping in it).
//! 3. **Reversal pulses**: identical short pulses from rest, in the pattern + + − −. The
//!    first pulse of each pair reverses and spends part of its motor travel taking up the
//!    play, which the encoder on the axis does not see: play = the second pulse's travel −
//!    the first's. Model-free; the cycles' pulses differ in length by a control period or
//!    more, so that the encoder's quantisation averages out over them.
//!
//! The Stribeck speed (where friction falls from breakaway to Coulomb) is far below the
//! slowest steady slide the open loop can hold (the falling friction makes sliding unstable
//! there), so this test bounds it rather than measures it.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::axis::AxisModel;
use crate::error::{ControlError, finite};
use crate::metrics;

/// How the test is played (`torus experiment --friction`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FrictionPlan {
    /// Breakaway ramps' slope, Hz/s: slow, so the axis is quasi-static when it lets go.
    pub ramp_hz_per_s: f64,
    /// A ramp that reaches this without motion ends the test (a brake on, a clamp).
    pub max_hz: f64,
    /// Ramps per direction (the first of each does not count).
    pub ramps: u32,
    /// Sliding levels above the load, as multiples of the breakaway.
    pub slide_levels: Vec<f64>,
    /// Each slide lasts until the axis has gone this far (and at least `slide_hold_s`): the
    /// steady speed is taken over the second half, where cable drag has stopped winding up
    /// the same at every level.
    pub slide_travel_deg: f64,
    pub slide_hold_s: f64,
    /// Reversal pulses' level above the load, × breakaway, and their shortest length.
    pub pulse_level: f64,
    pub pulse_s: f64,
    /// Cycles of + + − − pulses.
    pub pulse_cycles: u32,
    /// At rest after every ramp, slide and pulse.
    pub rest_s: f64,
    /// The test stops if the axis goes this far from where it started.
    pub max_travel_deg: f64,
}

impl Default for FrictionPlan {
    fn default() -> Self {
        Self {
            ramp_hz_per_s: 1000.0,
            max_hz: 100_000.0,
            ramps: 4,
            slide_levels: vec![1.25, 1.5, 2.0, 2.5, 3.0],
            slide_travel_deg: 4.0,
            slide_hold_s: 2.0,
            pulse_level: 1.5,
            pulse_s: 0.05,
            pulse_cycles: 80,
            rest_s: 0.3,
            max_travel_deg: 20.0,
        }
    }
}

impl FrictionPlan {
    pub fn validate(&self) -> Result<(), ControlError> {
        let positive = |what: &'static str, v: f64| -> Result<(), ControlError> {
            finite(what, v)?;
            if v <= 0.0 {
                return Err(ControlError::OutOfRange {
                    what,
                    reason: format!("{v} must be positive"),
                });
            }
            Ok(())
        };
        positive("ramp_hz_per_s", self.ramp_hz_per_s)?;
        positive("max_hz", self.max_hz)?;
        positive("slide_hold_s", self.slide_hold_s)?;
        positive("slide_travel_deg", self.slide_travel_deg)?;
        positive("pulse_s", self.pulse_s)?;
        positive("rest_s", self.rest_s)?;
        positive("max_travel_deg", self.max_travel_deg)?;
        if self.pulse_level <= 1.0 || !self.pulse_level.is_finite() {
            return Err(ControlError::OutOfRange {
                what: "pulse_level",
                reason: format!(
                    "{} × breakaway cannot break the axis away",
                    self.pulse_level
                ),
            });
        }
        if self.slide_levels.len() < 2 || self.slide_levels.iter().any(|l| l.is_nan() || *l <= 1.0)
        {
            return Err(ControlError::OutOfRange {
                what: "slide_levels",
                reason: "two or more levels, each above 1 × breakaway, are needed for a line"
                    .into(),
            });
        }
        if self.ramps < 2 || self.pulse_cycles < 1 {
            return Err(ControlError::OutOfRange {
                what: "ramps",
                reason: "two or more ramps a direction and one or more pulse cycles".into(),
            });
        }
        Ok(())
    }
}

/// Which part of the test a cycle belongs to (the record's `segment` column): each covers its
/// motion and the rest after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Segment {
    Ramp { dir: i8, n: u32 },
    Slide { dir: i8, n: u32 },
    Pulse { dir: i8, n: u32 },
}

impl Segment {
    fn parts(self) -> (&'static str, i8, u32) {
        match self {
            Segment::Ramp { dir, n } => ("ramp", dir, n),
            Segment::Slide { dir, n } => ("slide", dir, n),
            Segment::Pulse { dir, n } => ("pulse", dir, n),
        }
    }

    pub fn dir(self) -> i8 {
        self.parts().1
    }
}

impl fmt::Display for Segment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (kind, dir, n) = self.parts();
        write!(f, "{kind}{}{n}", if dir > 0 { '+' } else { '-' })
    }
}

impl Segment {
    /// The record's `segment` column: ±(kind × 100 000 + n), kind 1 ramp, 2 slide, 3 pulse,
    /// the sign the direction.
    pub fn code(self) -> f64 {
        let (kind, dir, n) = self.parts();
        let k = match kind {
            "ramp" => 1,
            "slide" => 2,
            _ => 3,
        };
        f64::from(dir) * f64::from(k * 100_000 + n.min(99_999))
    }

    pub fn from_code(code: f64) -> Result<Segment, String> {
        let bad = || {
            format!("segment {code} is not ±(kind × 100000 + n) with kind 1 ramp, 2 slide, 3 pulse")
        };
        if !(code.is_finite() && code.fract() == 0.0 && code.abs() < 400_000.0) {
            return Err(bad());
        }
        let dir = if code > 0.0 { 1 } else { -1 };
        let v = code.abs() as u32;
        let n = v % 100_000;
        match v / 100_000 {
            1 => Ok(Segment::Ramp { dir, n }),
            2 => Ok(Segment::Slide { dir, n }),
            3 => Ok(Segment::Pulse { dir, n }),
            _ => Err(bad()),
        }
    }
}

/// Why the test stopped before its end.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrictionTestError {
    #[error(
        "the axis did not move {dir} with the drive at {hz:.0} Hz (max_hz): a brake, a clamp, or the drive not enabled?"
    )]
    NoBreakaway { dir: char, hz: f64 },
    #[error(
        "the axis went {deg:.2}° from where the test began (max_travel_deg {max:.1}°): stopped"
    )]
    Travel { deg: f64, max: f64 },
}

#[derive(Debug, Clone, Copy)]
enum Phase {
    Ramps,
    Slides,
    Pulses,
    Done,
}

/// The test as a state machine: one call a control cycle with the encoder's counts, one drive
/// command back.
#[derive(Debug, Clone)]
pub struct FrictionTest {
    plan: FrictionPlan,
    ts: f64,
    deg_per_count: f64,
    phase: Phase,
    /// Segment index within the phase, and cycles since it began.
    index: u32,
    k: u32,
    start: Option<i64>,
    seg_start: i64,
    /// The motion of this segment is over (resting since cycle `rest_from` of it).
    resting: bool,
    rest_from: u32,
    /// Ramps: the command of the last cycle the axis stood still, per ramp.
    breakaways: Vec<(i8, u32, f64)>,
    last_u: f64,
    load_hz: f64,
    breakaway_hz: f64,
}

impl FrictionTest {
    pub fn new(plan: FrictionPlan, ts: f64, deg_per_count: f64) -> Result<Self, ControlError> {
        plan.validate()?;
        finite("ts", ts)?;
        finite("deg_per_count", deg_per_count)?;
        if ts <= 0.0 || deg_per_count <= 0.0 {
            return Err(ControlError::OutOfRange {
                what: "ts",
                reason: "the period and the count must be positive".into(),
            });
        }
        Ok(Self {
            plan,
            ts,
            deg_per_count,
            phase: Phase::Ramps,
            index: 0,
            k: 0,
            start: None,
            seg_start: 0,
            resting: false,
            rest_from: 0,
            breakaways: Vec::new(),
            last_u: 0.0,
            load_hz: 0.0,
            breakaway_hz: 0.0,
        })
    }

    fn cycles(&self, s: f64) -> u32 {
        (s / self.ts).round().max(1.0) as u32
    }

    /// The command for this cycle and the segment it belongs to, given the counts the encoder
    /// reported for it; `None` when the test is over.
    pub fn next(&mut self, counts: i64) -> Result<Option<(f64, Segment)>, FrictionTestError> {
        let start = *self.start.get_or_insert(counts);
        let travel = (counts - start) as f64 * self.deg_per_count;
        if travel.abs() > self.plan.max_travel_deg {
            self.phase = Phase::Done;
            return Err(FrictionTestError::Travel {
                deg: travel,
                max: self.plan.max_travel_deg,
            });
        }
        loop {
            if self.k == 0 {
                self.seg_start = counts;
                self.resting = false;
            }
            let rest = self.cycles(self.plan.rest_s);
            let out = match self.phase {
                Phase::Done => return Ok(None),
                Phase::Ramps => self.ramp(counts, rest)?,
                Phase::Slides => self.slide(counts, rest),
                Phase::Pulses => self.pulse(rest),
            };
            match out {
                Some((u, seg)) => {
                    self.k += 1;
                    self.last_u = u;
                    return Ok(Some((u, seg)));
                }
                None => self.advance(),
            }
        }
    }

    /// The segment is over: the next one, or the next phase.
    fn advance(&mut self) {
        self.k = 0;
        self.index += 1;
        let p = &self.plan;
        let (len, next) = match self.phase {
            Phase::Ramps => (2 * p.ramps, Phase::Slides),
            Phase::Slides => (2 * p.slide_levels.len() as u32, Phase::Pulses),
            Phase::Pulses => (4 * p.pulse_cycles, Phase::Done),
            Phase::Done => (0, Phase::Done),
        };
        if self.index >= len {
            if matches!(self.phase, Phase::Ramps) {
                // Every ramp ended with a breakaway or stopped the test, so both ways count.
                (self.breakaway_hz, self.load_hz) = breakaway_and_load(&self.breakaways)
                    .map_or((f64::NAN, f64::NAN), |(b, l, _)| (b.value, l.value));
            }
            self.phase = next;
            self.index = 0;
        }
    }

    fn ramp(
        &mut self,
        counts: i64,
        rest: u32,
    ) -> Result<Option<(f64, Segment)>, FrictionTestError> {
        let dir: i8 = if self.index < self.plan.ramps { 1 } else { -1 };
        let seg = Segment::Ramp {
            dir,
            n: self.index % self.plan.ramps,
        };
        if !self.resting {
            // Two counts: one flicker of an encoder edge is not motion.
            if (counts - self.seg_start).abs() >= 2 {
                self.breakaways.push((dir, seg.parts().2, self.last_u));
                self.resting = true;
                self.rest_from = self.k;
            } else {
                let u = f64::from(dir) * self.plan.ramp_hz_per_s * self.k as f64 * self.ts;
                if u.abs() > self.plan.max_hz {
                    self.phase = Phase::Done;
                    return Err(FrictionTestError::NoBreakaway {
                        dir: if dir > 0 { '+' } else { '-' },
                        hz: self.plan.max_hz,
                    });
                }
                return Ok(Some((u, seg)));
            }
        }
        Ok((self.k < self.rest_from + rest).then_some((0.0, seg)))
    }

    /// The level `x` × breakaway above the load, in direction `dir`.
    fn level(&self, dir: i8, x: f64) -> f64 {
        // An axis without friction (the paper's plant) still gets slides that move it.
        -self.load_hz + f64::from(dir) * x * self.breakaway_hz.max(1000.0)
    }

    /// The breakaway and load the ramps found (0 until they are over), Hz.
    pub fn breakaway_and_load_hz(&self) -> (f64, f64) {
        (self.breakaway_hz, self.load_hz)
    }

    fn slide(&mut self, counts: i64, rest: u32) -> Option<(f64, Segment)> {
        let n = self.index / 2;
        let dir: i8 = if self.index.is_multiple_of(2) { 1 } else { -1 };
        let x = *self.plan.slide_levels.get(n as usize)?;
        let seg = Segment::Slide { dir, n };
        if !self.resting {
            let gone = (counts - self.seg_start).abs() as f64 * self.deg_per_count;
            let held = self.k >= self.cycles(self.plan.slide_hold_s);
            // A slide that stalls ends too: a minute is far longer than any steady slide.
            if !(held && gone >= self.plan.slide_travel_deg) && self.k < self.cycles(60.0) {
                return Some((self.level(dir, x), seg));
            }
            self.resting = true;
            self.rest_from = self.k;
        }
        (self.k < self.rest_from + rest).then_some((0.0, seg))
    }

    fn pulse(&mut self, rest: u32) -> Option<(f64, Segment)> {
        let cycle = self.index / 4;
        let dir: i8 = if self.index % 4 < 2 { 1 } else { -1 };
        let len = self.cycles(self.plan.pulse_s) + cycle % 5;
        let seg = Segment::Pulse { dir, n: self.index };
        let u = if self.k < len {
            self.level(dir, self.plan.pulse_level)
        } else {
            0.0
        };
        (self.k < len + rest).then_some((u, seg))
    }
}

/// Breakaway and constant load, with their standard errors, from the ramps' breakaway
/// commands `(direction, ramp number, Hz)`, and how many ramps counted: the first ramp each
/// way is left out (it also took up the play). `None` without a counted ramp each way.
fn breakaway_and_load(ramps: &[(i8, u32, f64)]) -> Option<(Estimate, Estimate, usize)> {
    let way = |d: i8| mean(ramps.iter().filter(|r| r.0 == d && r.1 > 0).map(|r| r.2));
    let (up, down) = (way(1), way(-1));
    if up.2 == 0 || down.2 == 0 {
        return None;
    }
    // One ramp a way has no spread: its σ reads 0 (NaN otherwise).
    let sigma = ((up.1.powi(2) + down.1.powi(2)).sqrt() / 2.0).max(0.0);
    Some((
        Estimate {
            value: (up.0 - down.0) / 2.0,
            sigma,
        },
        Estimate {
            value: -(up.0 + down.0) / 2.0,
            sigma,
        },
        up.2 + down.2,
    ))
}

/// Mean, and its standard error, of the values.
fn mean(v: impl Iterator<Item = f64>) -> (f64, f64, usize) {
    let v: Vec<f64> = v.collect();
    let n = v.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let m = v.iter().sum::<f64>() / n as f64;
    let var = if n > 1 {
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        f64::NAN
    };
    (m, (var / n as f64).sqrt(), n)
}

/// One cycle of the record: time (s), drive command (Hz), axis position (deg), segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionSample {
    pub t: f64,
    pub u: f64,
    pub position_deg: f64,
    pub segment: Segment,
}

/// A value with its standard error (1σ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub sigma: f64,
}

/// What the record says about the axis (`torus identify --friction`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrictionIdentified {
    pub breakaway_hz: Estimate,
    pub coulomb_hz: Estimate,
    pub viscous_hz_per_deg_s: Estimate,
    /// The constant load the axis carried (imbalance, wind): positive pushes it forwards.
    pub load_hz: Estimate,
    pub backlash_arcsec: Estimate,
    /// The Stribeck speed is below this (deg/s): at the slowest slide no excess over the
    /// Coulomb line was seen.
    pub stribeck_below_deg_s: f64,
    pub ramps: usize,
    pub slides: usize,
    pub reversals: usize,
    /// RMS of the sliding line's residual, Hz.
    pub residual_hz: f64,
}

fn not_enough(what: &'static str, reason: String) -> ControlError {
    ControlError::OutOfRange { what, reason }
}

/// Identify friction, load and play from a record of [`FrictionTest`], with the axis' linear
/// model (drive Hz to deg/s) as configured.
pub fn identify_friction(
    rows: &[FrictionSample],
    model: &AxisModel,
) -> Result<FrictionIdentified, ControlError> {
    model.validate()?;
    let segments = split(rows);
    // 1. Ramps: the command of the last cycle before the axis left its place for good.
    let mut ramps = Vec::new();
    for (seg, r) in &segments {
        if let Segment::Ramp { dir, n } = *seg {
            let p0 = r[0].position_deg;
            // The last still sample's command: the axis let go under it (or the one before,
            // within a cycle and the time to travel one count).
            if let Some(i) = r.iter().rposition(|s| s.position_deg == p0)
                && i + 1 < r.len()
            {
                ramps.push((dir, n, r[i].u));
            }
        }
    }
    let (breakaway, load, counted_ramps) = breakaway_and_load(&ramps).ok_or_else(|| {
        not_enough(
            "ramps",
            "the record needs a ramp after the first each way on which the axis broke away".into(),
        )
    })?;

    // 2. Slides: the steady speed over the hold's last half, and the command that held it.
    let dc = model.dc_gain();
    let mut points = Vec::new();
    for (seg, r) in &segments {
        if let Segment::Slide { .. } = seg {
            let held: Vec<&FrictionSample> = r.iter().filter(|s| s.u != 0.0).collect();
            let tail = &held[held.len() / 2..];
            if tail.len() < 10 {
                continue;
            }
            let Some((omega, ..)) =
                metrics::least_squares_line(tail.iter().map(|s| (s.t, s.position_deg)))
            else {
                continue;
            };
            points.push((omega, tail[0].u - omega / dc));
        }
    }
    let line = sliding_line(&points)?;
    let [c0, coulomb, viscous] = line.coef;
    let residual_hz = line.rms;

    // 3. Reversal pulses: each reversing pulse against the next one the same way.
    let pulses: Vec<(i8, f64)> = segments
        .iter()
        .enumerate()
        .filter(|(_, (seg, _))| matches!(seg, Segment::Pulse { .. }))
        .map(|(i, (seg, r))| {
            let end = segments
                .get(i + 1)
                .map_or(r[r.len() - 1].position_deg, |n| n.1[0].position_deg);
            (seg.dir(), (end - r[0].position_deg) * 3600.0)
        })
        .collect();
    let mut play = Vec::new();
    for w in pulses.windows(3) {
        let [(d0, _), (d1, reversing), (d2, same)] = [w[0], w[1], w[2]];
        if d0 != d1 && d1 == d2 {
            play.push(f64::from(d1) * (same - reversing));
        }
    }
    let b = mean(play.iter().copied());
    if b.2 == 0 {
        return Err(not_enough(
            "pulses",
            "the record needs reversal pulses followed by a pulse the same way".into(),
        ));
    }

    // The Stribeck bound: where exp(−(ω/vs)²) of the breakaway's excess falls under 2σ of
    // the line's residual at the slowest slide.
    let slowest = points
        .iter()
        .map(|p| p.0.abs())
        .fold(f64::INFINITY, f64::min);
    let excess = (breakaway.value - coulomb.value).max(0.0);
    let floor = (2.0 * residual_hz).max(1.0);
    let stribeck_below_deg_s = if excess > floor {
        slowest / (excess / floor).ln().sqrt()
    } else {
        slowest
    };
    Ok(FrictionIdentified {
        breakaway_hz: breakaway,
        coulomb_hz: coulomb,
        viscous_hz_per_deg_s: viscous,
        load_hz: Estimate {
            value: -c0.value,
            sigma: c0.sigma,
        }
        .combined(load),
        backlash_arcsec: Estimate {
            value: b.0,
            sigma: b.1,
        },
        stribeck_below_deg_s,
        ramps: counted_ramps,
        slides: points.len(),
        reversals: b.2,
        residual_hz,
    })
}

impl Estimate {
    /// The inverse-variance mean of two estimates of one value.
    fn combined(self, other: Estimate) -> Estimate {
        let (wa, wb) = (self.sigma.powi(-2), other.sigma.powi(-2));
        if !(wa.is_finite() && wb.is_finite()) || wa + wb == 0.0 {
            return if self.sigma.is_finite() { self } else { other };
        }
        Estimate {
            value: (self.value * wa + other.value * wb) / (wa + wb),
            sigma: (wa + wb).powf(-0.5),
        }
    }
}

/// The record cut at every change of segment, in order.
fn split(rows: &[FrictionSample]) -> Vec<(Segment, &[FrictionSample])> {
    let mut out = Vec::new();
    let mut begin = 0;
    for i in 1..=rows.len() {
        if i == rows.len() || rows[i].segment != rows[begin].segment {
            out.push((rows[begin].segment, &rows[begin..i]));
            begin = i;
        }
    }
    out
}

struct Line {
    coef: [Estimate; 3],
    rms: f64,
}

/// `y = c0 + coulomb · sign ω + viscous · ω` by least squares, with standard errors.
fn sliding_line(points: &[(f64, f64)]) -> Result<Line, ControlError> {
    let ways = |d: f64| points.iter().filter(|p| p.0.signum() == d).count();
    if ways(1.0) < 2 || ways(-1.0) < 2 {
        return Err(not_enough(
            "slides",
            format!(
                "the record needs two or more steady slides each way, has {} forwards and {} backwards",
                ways(1.0),
                ways(-1.0)
            ),
        ));
    }
    let x = nalgebra::DMatrix::from_fn(points.len(), 3, |i, j| match j {
        0 => 1.0,
        1 => points[i].0.signum(),
        _ => points[i].0,
    });
    let y = nalgebra::DVector::from_iterator(points.len(), points.iter().map(|p| p.1));
    let xtx = x.transpose() * &x;
    let inv = xtx.try_inverse().ok_or_else(|| {
        ControlError::Singular("the slides do not separate Coulomb from viscous".into())
    })?;
    let beta = &inv * x.transpose() * &y;
    let r = &y - &x * &beta;
    let dof = (points.len() as f64 - 3.0).max(1.0);
    let s2 = r.norm_squared() / dof;
    let coef = [0, 1, 2].map(|i| Estimate {
        value: beta[i],
        sigma: (s2 * inv[(i, i)]).sqrt(),
    });
    Ok(Line {
        coef,
        rms: (r.norm_squared() / points.len() as f64).sqrt(),
    })
}

#[cfg(test)]
mod tests;
