//! Closed-loop test scenarios of the paper, run against the simulated axis.
//!
//! * tracking: a reference step at t = 0 from rest;
//! * disturbance: the same step, then a load step at the plant input once the response has
//!   settled (the paper does not define its disturbance; this one is a constant load torque,
//!   such as imbalance or cable drag, expressed as the drive frequency producing that torque);
//! * sidereal: the position loop following `r(t) = rate·t` with the encoder quantising.
//!
//! The controller runs every `ts` on the encoder's measurement; the plant is integrated exactly
//! in `substeps` sub-steps per period so metrics and plots see the response between samples.

use serde::{Deserialize, Serialize};

use crate::axis::{AxisModel, LoopKind};
use crate::controller::LoopController;
use crate::encoder::EncoderTracker;
use crate::error::{ControlError, finite};
use crate::friction::FrictionCompensation;
use crate::mechanics::{AxisTwin, Mechanics};
use crate::metrics::{self, SpectralLine, StepInfo};
use crate::plant::{EdgeTimer, EncoderModel, MeasurementConfig};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum TestKind {
    Tracking,
    Disturbance,
    Sidereal,
}

impl TestKind {
    pub fn name(self) -> &'static str {
        match self {
            TestKind::Tracking => "tracking",
            TestKind::Disturbance => "disturbance",
            TestKind::Sidereal => "sidereal",
        }
    }
}

/// A load step: from `at_s` on, `hz` is added to the drive command at the plant input.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LoadStep {
    pub at_s: f64,
    pub hz: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScenarioSpec {
    pub loop_kind: LoopKind,
    pub test: TestKind,
    /// Step size (deg/s or deg), or ramp rate (deg/s) for `Sidereal`.
    pub reference: f64,
    pub duration_s: f64,
    pub load: Option<LoadStep>,
    /// Drive limit (Hz); `f64::INFINITY` simulates without saturation.
    pub u_limit: f64,
    pub measurement: MeasurementConfig,
    pub ts: f64,
    pub substeps: usize,
    /// Sidereal only: tracking-error statistics start here (after the start-up transient).
    pub settle_s: f64,
    /// Added to the law's command, as the axis-controller node adds it (position loops).
    pub friction: FrictionCompensation,
}

impl ScenarioSpec {
    /// A step from rest of `reference`, without saturation changes or load: the tracking test.
    pub fn tracking(
        loop_kind: LoopKind,
        reference: f64,
        duration_s: f64,
        ts: f64,
        measurement: MeasurementConfig,
    ) -> Self {
        Self {
            loop_kind,
            test: TestKind::Tracking,
            reference,
            duration_s,
            load: None,
            u_limit: crate::paper::U_LIMIT_HZ,
            measurement,
            ts,
            substeps: 10,
            settle_s: 0.0,
            friction: FrictionCompensation::default(),
        }
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        finite("reference", self.reference)?;
        finite("duration", self.duration_s)?;
        finite("ts", self.ts)?;
        if self.duration_s <= 0.0 || self.ts <= 0.0 || self.substeps == 0 {
            return Err(ControlError::OutOfRange {
                what: "scenario",
                reason: "duration, sample time and sub-steps must be positive".into(),
            });
        }
        if self.duration_s / self.ts > 1e8 {
            return Err(ControlError::OutOfRange {
                what: "duration",
                reason: format!("{} s is more than 10⁸ control periods", self.duration_s),
            });
        }
        if self.test == TestKind::Sidereal && self.loop_kind != LoopKind::Position {
            return Err(ControlError::OutOfRange {
                what: "test",
                reason: "sidereal tracking is a position-loop test".into(),
            });
        }
        if let Some(l) = self.load {
            finite("load time", l.at_s)?;
            finite("load", l.hz)?;
        }
        self.friction.validate()
    }

    fn reference_at(&self, t: f64) -> f64 {
        match self.test {
            TestKind::Sidereal => self.reference * t,
            _ => self.reference,
        }
    }

    /// The reference's rate: what friction compensation reads the direction from.
    fn rate_at(&self) -> f64 {
        match self.test {
            TestKind::Sidereal => self.reference,
            _ => 0.0,
        }
    }

    fn load_at(&self, t: f64) -> f64 {
        match self.load {
            Some(l) if t >= l.at_s => l.hz,
            _ => 0.0,
        }
    }
}

/// Time series of one run at the sub-step rate: `u[i]` is applied on `[t[i], t[i+1])`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Trace {
    pub t: Vec<f64>,
    pub r: Vec<f64>,
    /// True output (deg/s or deg), not the quantised measurement.
    pub y: Vec<f64>,
    pub u: Vec<f64>,
}

impl Trace {
    /// `(t, y)` at the control instants only (every `substeps`-th sample), as a bus observer
    /// sampling once per period sees the run.
    pub fn per_period(&self, substeps: usize) -> (Vec<f64>, Vec<f64>) {
        let step = substeps.max(1);
        let t = self.t.iter().step_by(step).copied().collect();
        let y = self.y.iter().step_by(step).copied().collect();
        (t, y)
    }
}

/// Run `controller` against a fresh simulated axis: the paper's plant.
pub fn simulate(
    spec: &ScenarioSpec,
    model: &AxisModel,
    controller: &mut dyn LoopController,
) -> Result<Trace, ControlError> {
    simulate_on(spec, model, &Mechanics::default(), 0, controller)
}

/// Run `controller` against a fresh simulated axis with `mechanics` on top of the paper's
/// plant (friction, backlash, periodic error, cable, wind, drive; `seed` drives the gusts).
/// The trace's output is the axis the encoder reads; with every term off it is [`simulate`]'s,
/// bit for bit.
pub fn simulate_on(
    spec: &ScenarioSpec,
    model: &AxisModel,
    mechanics: &Mechanics,
    seed: u64,
    controller: &mut dyn LoopController,
) -> Result<Trace, ControlError> {
    spec.validate()?;
    let dt = spec.ts / spec.substeps as f64;
    let mut plant = AxisTwin::new(model, dt, spec.u_limit, mechanics.clone(), seed)?;
    let mut encoder = EncoderModel::new(spec.measurement)?;
    // Whole counts are processed as the axis-controller node does (M/T velocity where the
    // interface times edges), so in-process and bus runs measure alike.
    let m = spec.measurement;
    let q = encoder.deg_per_count();
    let mut edges = EdgeTimer::new(q);
    let mut tracker = EncoderTracker::new(q, spec.ts);
    let periods = (spec.duration_s / spec.ts).round() as usize;
    let n = periods * spec.substeps + 1;
    let mut tr = Trace {
        t: Vec::with_capacity(n),
        r: Vec::with_capacity(n),
        y: Vec::with_capacity(n),
        u: Vec::with_capacity(n),
    };
    let output = |p: &AxisTwin| match spec.loop_kind {
        LoopKind::Velocity => p.velocity(),
        LoopKind::Position => p.position(),
    };
    let horizon = controller.preview_horizon();
    let mut preview = Vec::with_capacity(horizon + 1);
    let mut take_up = crate::friction::TakeUp::default();
    let hz_per_deg_s = 1.0 / model.dc_gain();
    for k in 0..periods {
        let tk = k as f64 * spec.ts;
        let (pos_m, vel_m) = if m.quantise {
            let age = edges.age(tk).filter(|_| m.edge_timing);
            let est = tracker.update(encoder.counts(plant.position()), 1, age);
            if spec.loop_kind == LoopKind::Velocity {
                controller.set_encoder_angle(est.angle);
            }
            (est.angle.angle_deg, est.velocity_deg_s)
        } else {
            encoder.measure(plant.position(), plant.velocity(), spec.ts)
        };
        let y_m = match spec.loop_kind {
            LoopKind::Velocity => vel_m,
            LoopKind::Position => pos_m,
        };
        // The scenario's reference is known in advance: a law that can use preview gets it.
        preview.clear();
        preview.extend((0..=horizon).map(|i| spec.reference_at(tk + i as f64 * spec.ts)));
        let u = controller.update_previewed(&preview, y_m);
        let u = if spec.friction.is_off() {
            u
        } else {
            let rate = spec.rate_at();
            let take_up = take_up.command(&spec.friction, rate, spec.ts, hz_per_deg_s);
            (u + spec.friction.command(k as u64, rate) + take_up).clamp(-spec.u_limit, spec.u_limit)
        };
        for j in 0..spec.substeps {
            let t = tk + j as f64 * dt;
            tr.t.push(t);
            tr.r.push(spec.reference_at(t));
            tr.y.push(output(&plant));
            let before = (plant.position(), plant.velocity());
            let applied = plant.step(u, spec.load_at(t));
            if m.quantise && m.edge_timing {
                edges.advance(t, dt, before, (plant.position(), plant.velocity()));
            }
            tr.u.push(applied);
        }
    }
    let t_end = periods as f64 * spec.ts;
    tr.t.push(t_end);
    tr.r.push(spec.reference_at(t_end));
    tr.y.push(output(&plant));
    tr.u.push(*tr.u.last().unwrap_or(&0.0));
    Ok(tr)
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DisturbanceMetrics {
    /// Largest `|y − r|` after the load step.
    pub peak_deviation: f64,
    /// From the load step until `|y − r|` stays within 2 % of `|r|` (0 if it never left).
    pub recovery_s: f64,
    /// `|r − y|` at the end of the run (mean over its last tenth when the encoder quantises).
    pub residual: f64,
}

/// The true axis angle against the ideal track (what the encoder cannot see between counts),
/// over the statistics window.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SiderealMetrics {
    pub rms_error_arcsec: f64,
    pub max_error_arcsec: f64,
    pub peak_to_peak_arcsec: f64,
    /// The error's strongest spectral lines (periodic error, a limit cycle), largest first.
    pub lines: Vec<SpectralLine>,
    /// Windows of [`STOP_WINDOW_PERIODS`] in which the axis did not advance along the track:
    /// it stuck or went back (stick-slip), of `windows`.
    pub stops: usize,
    pub windows: usize,
    /// Window over which the statistics were taken.
    pub from_s: f64,
    pub to_s: f64,
}

/// A stop is looked for over this many control periods: a whole number of any dither's
/// period of 2, 4, 6 or 12 periods, so that its own reversals average out.
pub const STOP_WINDOW_PERIODS: usize = 12;

/// Figures of one run. For `Disturbance`, `tss_s`, `overshoot_pct` and `ess` describe the
/// response to the load (recovery time, peak deviation as % of the reference, residual); for
/// `Tracking` they are `stepinfo` values of the step.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ScenarioMetrics {
    pub tss_s: f64,
    pub overshoot_pct: f64,
    pub ess: f64,
    pub u_max_hz: f64,
    pub rise_s: f64,
    pub peak: f64,
    pub peak_s: f64,
    pub saturated_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub disturbance: Option<DisturbanceMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sidereal: Option<SiderealMetrics>,
}

/// Band (fraction of the reference) for settling and recovery.
pub const BAND: f64 = 0.02;

pub fn evaluate(spec: &ScenarioSpec, tr: &Trace) -> ScenarioMetrics {
    let dt = spec.ts / spec.substeps as f64;
    let y_end = tr.y.last().copied().unwrap_or(f64::NAN);
    let r_end = tr.r.last().copied().unwrap_or(f64::NAN);
    let u_max_hz = metrics::max_abs(&tr.u);
    let saturated_s = metrics::time_saturated(&tr.u, spec.u_limit, dt);
    // Tracking part: up to the load step, if any.
    let split = spec
        .load
        .map(|l| tr.t.partition_point(|t| *t < l.at_s))
        .unwrap_or(tr.t.len())
        .max(2)
        .min(tr.t.len());
    // With a quantising or noisy encoder the loop dithers around its final value, and the
    // instantaneous last sample measures that dither, not a steady error: the final value is
    // then the mean over the last tenth of the run (the estimate a person reads off a plot).
    let noisy = spec.measurement.quantise
        || spec.measurement.position_noise_deg > 0.0
        || spec.measurement.velocity_noise_deg_s > 0.0;
    let final_error = if noisy {
        let from = tr.t.len() - (tr.t.len() / 10).max(1);
        let n = (tr.t.len() - from) as f64;
        tr.r[from..]
            .iter()
            .zip(&tr.y[from..])
            .map(|(r, y)| r - y)
            .sum::<f64>()
            / n
    } else {
        r_end - y_end
    };
    let y0 = tr.y.first().copied().unwrap_or(0.0);
    // The closed loop has integral action, so its DC gain is 1 and its final value is the
    // reference: what MATLAB's `stepinfo` of the closed-loop model uses as `yfinal`.
    let info: StepInfo = metrics::step_info(&tr.t[..split], &tr.y[..split], y0, spec.reference);
    let mut m = ScenarioMetrics {
        tss_s: info.tss_s,
        overshoot_pct: info.overshoot_pct,
        ess: final_error,
        u_max_hz,
        rise_s: info.rise_s,
        peak: info.peak,
        peak_s: info.peak_s,
        saturated_s,
        disturbance: None,
        sidereal: None,
    };
    match spec.test {
        TestKind::Tracking => {}
        TestKind::Disturbance => {
            let at = spec.load.map_or(0.0, |l| l.at_s);
            let dev: Vec<f64> = tr.y[split..]
                .iter()
                .zip(&tr.r[split..])
                .map(|(y, r)| y - r)
                .collect();
            let peak_deviation = metrics::max_abs(&dev);
            let band = BAND * spec.reference.abs();
            let recovery_s = match dev.iter().rposition(|d| d.abs() > band) {
                None => 0.0,
                Some(i) if split + i + 1 >= tr.t.len() => f64::NAN,
                Some(i) => tr.t[split + i + 1] - at,
            };
            let residual = final_error.abs();
            m.disturbance = Some(DisturbanceMetrics {
                peak_deviation,
                recovery_s,
                residual,
            });
            m.tss_s = recovery_s;
            m.overshoot_pct = 100.0 * peak_deviation / spec.reference.abs();
            m.ess = residual;
        }
        TestKind::Sidereal => {
            let from =
                tr.t.partition_point(|t| *t < spec.settle_s)
                    .min(tr.t.len().saturating_sub(1));
            let err: Vec<f64> = tr.y[from..]
                .iter()
                .zip(&tr.r[from..])
                .map(|(y, r)| (r - y) * 3600.0)
                .collect();
            let hi = err.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let lo = err.iter().copied().fold(f64::INFINITY, f64::min);
            // The spectrum on a 0.1 s grid (lines up to 5 Hz: the periodic error's, the
            // gusts', a limit cycle's), stops at the control instants.
            let sub = spec.substeps.max(1);
            let every = ((0.1 / dt).round() as usize).max(1);
            let coarse: Vec<f64> = err.iter().step_by(every).copied().collect();
            let at_samples: Vec<f64> = tr.y[from..].iter().step_by(sub).copied().collect();
            m.sidereal = Some(SiderealMetrics {
                rms_error_arcsec: metrics::rms(&err),
                max_error_arcsec: metrics::max_abs(&err),
                peak_to_peak_arcsec: hi - lo,
                lines: metrics::spectral_lines(&coarse, every as f64 * dt, 3),
                stops: metrics::stops(&at_samples, STOP_WINDOW_PERIODS, spec.reference),
                windows: at_samples.len() / STOP_WINDOW_PERIODS,
                from_s: tr.t[from],
                to_s: tr.t.last().copied().unwrap_or(0.0),
            });
            m.tss_s = f64::NAN;
            m.overshoot_pct = f64::NAN;
        }
    }
    m
}
