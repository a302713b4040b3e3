//! The one interface a control node runs every period, whatever the law behind it.

use serde::{Deserialize, Serialize};

use crate::encoder::EncoderAngle;
use crate::mpc::Mpc;
use crate::pid::Pid;
use crate::state_feedback::StateFeedback;

/// Control law families of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum ControllerKind {
    Pid,
    #[serde(rename = "sf")]
    #[cfg_attr(feature = "clap", value(name = "sf"))]
    StateFeedback,
    /// Constrained model predictive control (not in the paper; its conclusion asks for it).
    Mpc,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 3] = [
        ControllerKind::Pid,
        ControllerKind::StateFeedback,
        ControllerKind::Mpc,
    ];
    /// The two laws of the paper.
    pub const PAPER: [ControllerKind; 2] = [ControllerKind::Pid, ControllerKind::StateFeedback];

    pub fn name(self) -> &'static str {
        match self {
            ControllerKind::Pid => "pid",
            ControllerKind::StateFeedback => "sf",
            ControllerKind::Mpc => "mpc",
        }
    }
}

impl std::fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A discrete loop controller with a fixed period: reference and measurement in, drive
/// command (Hz, already within the actuator limit) out.
pub trait LoopController {
    fn update(&mut self, reference: f64, measurement: f64) -> f64;
    /// Return to rest (zero internal state).
    fn reset(&mut self);
    /// Follow a command `u_applied` that another source applied this period. A node calls it
    /// every period the loop is not in control, so that the loop's state is the axis's own
    /// when it takes over (an MPC filter left behind would read the whole move since as one
    /// innovation, and plan against a load that is not there).
    fn track(&mut self, u_applied: f64, reference: f64, measurement: f64);
    /// Take control now, bumplessly, from a command `u_applied`, with zero error. Laws that
    /// rebuild their state from the measurement (PID, state feedback) re-seed it as
    /// [`LoopController::track`] does; a law whose state `track` kept current (the MPC's
    /// filter) starts planning from it.
    fn take_over(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        self.track(u_applied, reference, measurement);
    }
    fn kind(&self) -> ControllerKind;
    /// Periods of reference preview the law can use (0: it looks only at the present).
    fn preview_horizon(&self) -> usize {
        0
    }
    /// One period with the future reference known: `future[i]` is the reference `i` periods
    /// from now, `future[0]` the present one (never empty).
    fn update_previewed(&mut self, future: &[f64], measurement: f64) -> f64 {
        self.update(future.first().copied().unwrap_or(f64::NAN), measurement)
    }
    /// One period following a reference that moves: `reference` now, changing at `rate` per
    /// second (a tracking position loop); `u_rate` is the command that holds that rate in
    /// steady state (the rate over the model's DC gain). A law with preview plans along the
    /// ramp; the others add `u_rate` to their output, so that no error has to build up to
    /// drive the axis at the rate (the lag a position loop otherwise shows on a ramp).
    fn update_ramp(&mut self, reference: f64, rate: f64, u_rate: f64, measurement: f64) -> f64 {
        let _ = (rate, u_rate);
        self.update(reference, measurement)
    }
    /// Take control of a position, held or moving, from `u_applied`. A law that feeds the
    /// rate forward ([`LoopController::update_ramp`]; 0 for a hold) starts its own part at
    /// zero: the feed-forward is then the model's whole steady command, and what the axis
    /// needs beyond it (a load) is the integral's to learn. Seeding it from the applied
    /// command instead starts a slow position integral (the paper's Ti = 28 s) from the
    /// velocity loop's dither between counts, which pushed the axis 60″ off for half a
    /// minute after a slew came to rest. A law with a load estimate of its own (the MPC's
    /// filter) takes over from `u_applied` as [`LoopController::take_over`] does.
    fn take_over_position(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        let _ = u_applied;
        self.take_over(0.0, reference, measurement);
    }
    /// Periods in which the law could not compute its command and applied its documented
    /// fallback (MPC solver failures); 0 for laws that cannot fail.
    fn fallbacks(&self) -> u64 {
        0
    }
    /// The encoder angle behind the next measurement, where a node has it: laws with a
    /// measurement model (MPC's filter) measure it directly, at the edge when one was timed,
    /// instead of rebuilding it from the velocity.
    fn set_encoder_angle(&mut self, _angle: EncoderAngle) {}
}

/// Either law, chosen at run time from the configuration.
// One controller per loop: the variants' size difference costs nothing worth a Box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum Controller {
    Pid(Pid),
    StateFeedback(StateFeedback),
    Mpc(Box<Mpc>),
}

impl LoopController for Controller {
    fn update(&mut self, reference: f64, measurement: f64) -> f64 {
        match self {
            Controller::Pid(c) => c.update(reference, measurement),
            Controller::StateFeedback(c) => c.update(reference, measurement),
            Controller::Mpc(c) => c.update(reference, measurement),
        }
    }

    fn reset(&mut self) {
        match self {
            Controller::Pid(c) => c.reset(),
            Controller::StateFeedback(c) => c.reset(),
            Controller::Mpc(c) => c.reset(),
        }
    }

    fn track(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        match self {
            Controller::Pid(c) => c.track(u_applied, reference, measurement),
            Controller::StateFeedback(c) => c.track(u_applied, measurement),
            Controller::Mpc(c) => c.track(u_applied, measurement),
        }
    }

    fn take_over(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        match self {
            Controller::Mpc(c) => c.take_over(u_applied, measurement),
            _ => self.track(u_applied, reference, measurement),
        }
    }

    fn kind(&self) -> ControllerKind {
        match self {
            Controller::Pid(_) => ControllerKind::Pid,
            Controller::StateFeedback(_) => ControllerKind::StateFeedback,
            Controller::Mpc(_) => ControllerKind::Mpc,
        }
    }

    fn preview_horizon(&self) -> usize {
        match self {
            Controller::Mpc(c) => c.tuning().horizon,
            _ => 0,
        }
    }

    fn update_previewed(&mut self, future: &[f64], measurement: f64) -> f64 {
        match self {
            Controller::Mpc(c) => c.update_previewed(future, measurement),
            _ => self.update(future.first().copied().unwrap_or(f64::NAN), measurement),
        }
    }

    fn update_ramp(&mut self, reference: f64, rate: f64, u_rate: f64, measurement: f64) -> f64 {
        match self {
            Controller::Pid(c) => c.update_with_feedforward(reference, measurement, u_rate),
            Controller::StateFeedback(c) => {
                c.update_with_feedforward(reference, measurement, u_rate)
            }
            Controller::Mpc(c) => c.update_ramp(reference, rate, measurement),
        }
    }

    fn take_over_position(&mut self, u_applied: f64, reference: f64, measurement: f64) {
        match self {
            Controller::Mpc(c) => c.take_over(u_applied, measurement),
            _ => self.take_over(0.0, reference, measurement),
        }
    }

    fn set_encoder_angle(&mut self, angle: EncoderAngle) {
        if let Controller::Mpc(c) = self {
            c.set_encoder_angle(angle);
        }
    }

    fn fallbacks(&self) -> u64 {
        match self {
            Controller::Mpc(c) => c.stats().fallbacks,
            _ => 0,
        }
    }
}
