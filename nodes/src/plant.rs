//! The simulated Torus: both axes' dynamics (paper models, via `torus-control`), clocked by
//! the SYNC cycle so that a run is the same whether cycles come every 10 ms or as fast as the
//! nodes can go. Encoder reads advance the plant to `cycle·Ts`; a drive input applies from the
//! cycle it was set in.

use std::sync::{Arc, Mutex};

use torus_control::ControlError;
use torus_control::axis::AxisModel;
use torus_control::mechanics::{AxisTwin, Mechanics};
use torus_control::plant::{EdgeTimer, EncoderModel, MeasurementConfig};

/// One recorded control period of one axis (true values, not measurements).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TruthSample {
    pub cycle: u32,
    pub position_deg: f64,
    pub velocity_deg_s: f64,
    pub applied_hz: f64,
}

impl TruthSample {
    pub fn output(&self, lp: torus_control::axis::LoopKind) -> f64 {
        match lp {
            torus_control::axis::LoopKind::Velocity => self.velocity_deg_s,
            torus_control::axis::LoopKind::Position => self.position_deg,
        }
    }
}

/// Step figures of a recorded run: `samples` from the cycle the step was commanded, one per
/// period `ts`.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct RunFigures {
    pub info: torus_control::metrics::StepInfo,
    pub ess: f64,
    pub u_max_hz: f64,
    pub saturated_s: f64,
}

pub fn run_figures(
    samples: &[TruthSample],
    lp: torus_control::axis::LoopKind,
    ts: f64,
    reference: f64,
    u_limit: f64,
) -> RunFigures {
    use torus_control::metrics;
    let t: Vec<f64> = (0..samples.len()).map(|k| k as f64 * ts).collect();
    let y: Vec<f64> = samples.iter().map(|s| s.output(lp)).collect();
    let u: Vec<f64> = samples.iter().map(|s| s.applied_hz).collect();
    let y0 = y.first().copied().unwrap_or(0.0);
    RunFigures {
        info: metrics::step_info(&t, &y, y0, reference),
        ess: reference - y.last().copied().unwrap_or(f64::NAN),
        u_max_hz: metrics::max_abs(&u),
        saturated_s: metrics::time_saturated(&u, u_limit, ts),
    }
}

struct AxisSim {
    model: AxisModel,
    /// The paper's dynamics with the mount's mechanics on top (all off: the paper's plant).
    plant: AxisTwin,
    encoder: EncoderModel,
    edges: EdgeTimer,
    /// Whether the simulated interface reports edge times.
    edge_timing: bool,
    cycle: u32,
    substeps: usize,
    drive_hz: f64,
    load_hz: f64,
    /// A load step due at a cycle: `(cycle, hz)`, applied from that cycle on.
    load_at: Option<(u32, f64)>,
    /// Watching for the first nonzero drive input: `Some(load)` while waiting, with a load
    /// step to schedule `(cycles after it, hz)`.
    actuation_watch: Option<Option<(u32, f64)>>,
    /// The cycle whose interval first had a nonzero drive input since the watch began.
    first_actuation: Option<u32>,
    history: Vec<TruthSample>,
    record: bool,
}

impl AxisSim {
    fn advance_to(&mut self, cycle: u32) {
        while self.cycle < cycle {
            if let Some((at, hz)) = self.load_at
                && self.cycle >= at
            {
                self.load_hz = hz;
                self.load_at = None;
            }
            if self.drive_hz != 0.0
                && let Some(load) = self.actuation_watch.take()
            {
                self.first_actuation = Some(self.cycle);
                self.load_at = load.map(|(after, hz)| (self.cycle + after, hz));
            }
            let mut applied = 0.0;
            let h = self.plant.dt();
            for i in 0..self.substeps {
                let before = (self.plant.position(), self.plant.velocity());
                applied = self.plant.step(self.drive_hz, self.load_hz);
                let t0 = (f64::from(self.cycle) * self.substeps as f64 + i as f64) * h;
                let after = (self.plant.position(), self.plant.velocity());
                self.edges.advance(t0, h, before, after);
            }
            self.cycle += 1;
            if self.record {
                self.history.push(TruthSample {
                    cycle: self.cycle,
                    position_deg: self.plant.position(),
                    velocity_deg_s: self.plant.velocity(),
                    applied_hz: applied,
                });
            }
        }
    }
}

/// Both axes. Index 0 = ascension, 1 = declination.
pub struct PlantSim {
    axes: Vec<AxisSim>,
    ts: f64,
}

impl PlantSim {
    pub fn new(
        models: [AxisModel; 2],
        ts: f64,
        substeps: usize,
        u_limit: f64,
        measurement: MeasurementConfig,
    ) -> Result<Self, ControlError> {
        let mut axes = Vec::new();
        for (i, m) in models.iter().enumerate() {
            let mut meas = measurement;
            meas.seed = measurement.seed.wrapping_add(i as u64);
            let dt = ts / substeps.max(1) as f64;
            axes.push(AxisSim {
                model: *m,
                plant: AxisTwin::new(m, dt, u_limit, Mechanics::default(), meas.seed)?,
                encoder: EncoderModel::new(meas)?,
                edges: EdgeTimer::new(360.0 / meas.counts_per_rev),
                edge_timing: meas.edge_timing,
                cycle: 0,
                substeps: substeps.max(1),
                drive_hz: 0.0,
                load_hz: 0.0,
                load_at: None,
                actuation_watch: None,
                first_actuation: None,
                history: Vec::new(),
                record: true,
            });
        }
        Ok(Self { axes, ts })
    }

    /// The mount's mechanics on each axis (friction, backlash, periodic error, cable drag,
    /// wind, drive), the gusts from `seed`: before the first cycle, the axes at rest at zero.
    pub fn with_mechanics(
        mut self,
        mechanics: [Mechanics; 2],
        seed: u64,
    ) -> Result<Self, ControlError> {
        for (i, (a, m)) in self.axes.iter_mut().zip(mechanics).enumerate() {
            let dt = a.plant.dt();
            let u_limit = a.plant.u_limit();
            a.plant = AxisTwin::new(&a.model, dt, u_limit, m, seed.wrapping_add(i as u64))?;
        }
        Ok(self)
    }

    pub fn shared(self) -> SharedPlant {
        Arc::new(Mutex::new(self))
    }

    pub fn ts(&self) -> f64 {
        self.ts
    }

    /// Stop recording history (long-running plant processes).
    pub fn set_recording(&mut self, on: bool) {
        for a in &mut self.axes {
            a.record = on;
        }
    }

    fn axis(&mut self, axis: usize) -> Option<&mut AxisSim> {
        self.axes.get_mut(axis)
    }

    /// Encoder counts at the start of `cycle`, and the time since the last count edge (s; on
    /// the noiseless trajectory, as the interface's counter-timer sees the encoder's lines).
    pub fn read_encoder(&mut self, axis: usize, cycle: u32) -> Option<(i64, Option<f64>)> {
        let ts = self.ts;
        let a = self.axis(axis)?;
        a.advance_to(cycle);
        let p = a.plant.position();
        let age = a
            .edges
            .age(f64::from(a.cycle) * ts)
            .filter(|_| a.edge_timing);
        Some((a.encoder.counts(p), age))
    }

    /// Drive input from `cycle` on (a late input applies from the plant's current cycle).
    pub fn set_drive(&mut self, axis: usize, cycle: u32, hz: f64) -> Option<()> {
        let a = self.axis(axis)?;
        a.advance_to(cycle);
        a.drive_hz = if hz.is_finite() { hz } else { 0.0 };
        Some(())
    }

    pub fn set_load(&mut self, axis: usize, hz: f64) -> Option<()> {
        let a = self.axis(axis)?;
        a.load_hz = if hz.is_finite() { hz } else { 0.0 };
        Some(())
    }

    /// From now on, note the first cycle with a nonzero drive input ([`Self::first_actuation`])
    /// and, given `load = (after, hz)`, apply a load of `hz` from `after` cycles after it: a
    /// scenario's step and load, exactly, however the nodes' messages interleave with the caller.
    pub fn mark_first_actuation(&mut self, axis: usize, load: Option<(u32, f64)>) -> Option<()> {
        let a = self.axis(axis)?;
        a.actuation_watch =
            Some(load.map(|(after, hz)| (after, if hz.is_finite() { hz } else { 0.0 })));
        a.first_actuation = None;
        Some(())
    }

    /// The cycle found by [`Self::mark_first_actuation`]: its state is the step's t = 0.
    pub fn first_actuation(&self, axis: usize) -> Option<u32> {
        self.axes.get(axis).and_then(|a| a.first_actuation)
    }

    pub fn cycle(&self, axis: usize) -> Option<u32> {
        self.axes.get(axis).map(|a| a.cycle)
    }

    /// True position, velocity and the drive input now.
    pub fn truth(&self, axis: usize) -> Option<(f64, f64, f64)> {
        self.axes
            .get(axis)
            .map(|a| (a.plant.position(), a.plant.velocity(), a.drive_hz))
    }

    pub fn history(&self, axis: usize) -> &[TruthSample] {
        self.axes.get(axis).map_or(&[], |a| &a.history)
    }
}

pub type SharedPlant = Arc<Mutex<PlantSim>>;

/// Lock the plant; a poisoned lock (a panic elsewhere) still holds consistent numbers.
pub fn lock(p: &SharedPlant) -> std::sync::MutexGuard<'_, PlantSim> {
    p.lock().unwrap_or_else(|e| e.into_inner())
}
