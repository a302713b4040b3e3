//! The mount's two axes and their identified models (paper Table 3).

use serde::{Deserialize, Serialize};

use crate::error::{ControlError, finite};
use crate::lti::TransferFunction;

/// One of the two axes of the German equatorial mount.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum Axis {
    Ascension,
    Declination,
}

impl Axis {
    pub const ALL: [Axis; 2] = [Axis::Ascension, Axis::Declination];

    pub fn name(self) -> &'static str {
        match self {
            Axis::Ascension => "ascension",
            Axis::Declination => "declination",
        }
    }

    /// 0 for ascension, 1 for declination: the axis' place in pairs, masks and node tables.
    pub fn index(self) -> u8 {
        match self {
            Axis::Ascension => 0,
            Axis::Declination => 1,
        }
    }
}

impl std::fmt::Display for Axis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Which quantity a loop controls.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, PartialOrd, Ord)]
#[serde(rename_all = "lowercase")]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
pub enum LoopKind {
    /// Output deg/s; model `K/(s² + a1 s + a0)`.
    Velocity,
    /// Output deg; model `K/(s³ + a1 s² + a0 s)`.
    Position,
}

impl LoopKind {
    pub const ALL: [LoopKind; 2] = [LoopKind::Velocity, LoopKind::Position];

    pub fn name(self) -> &'static str {
        match self {
            LoopKind::Velocity => "velocity",
            LoopKind::Position => "position",
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            LoopKind::Velocity => "deg/s",
            LoopKind::Position => "deg",
        }
    }
}

impl std::fmt::Display for LoopKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Velocity dynamics `K/(s² + a1 s + a0)` from drive frequency (Hz) to axis rate (deg/s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisModel {
    /// K, (deg/s²)/Hz.
    pub gain: f64,
    /// a1, 1/s.
    pub a1: f64,
    /// a0, 1/s².
    pub a0: f64,
}

impl AxisModel {
    /// Paper Table 3.
    pub const fn paper(axis: Axis) -> Self {
        match axis {
            Axis::Ascension => AxisModel {
                gain: 0.09809,
                a1: 52.0,
                a0: 1566.5,
            },
            Axis::Declination => AxisModel {
                gain: 0.1267,
                a1: 34.72,
                a0: 2018.0,
            },
        }
    }

    /// Positive, finite parameters (a stable, causal velocity model).
    pub fn validate(&self) -> Result<(), ControlError> {
        for (what, v) in [("gain", self.gain), ("a1", self.a1), ("a0", self.a0)] {
            finite(what, v)?;
            if v <= 0.0 {
                return Err(ControlError::OutOfRange {
                    what,
                    reason: format!("must be positive for a stable velocity model, got {v}"),
                });
            }
        }
        Ok(())
    }

    pub fn velocity_tf(&self) -> TransferFunction {
        TransferFunction {
            num: vec![self.gain],
            den: vec![1.0, self.a1, self.a0],
        }
    }

    pub fn position_tf(&self) -> TransferFunction {
        TransferFunction {
            num: vec![self.gain],
            den: vec![1.0, self.a1, self.a0, 0.0],
        }
    }

    pub fn loop_tf(&self, kind: LoopKind) -> TransferFunction {
        match kind {
            LoopKind::Velocity => self.velocity_tf(),
            LoopKind::Position => self.position_tf(),
        }
    }

    /// Steady velocity per Hz of drive command, (deg/s)/Hz.
    pub fn dc_gain(&self) -> f64 {
        self.gain / self.a0
    }
}
