use thiserror::Error;

/// Everything that can go wrong in the control mathematics. Messages name the offending quantity
/// so that a caller can add context (a config key, a CLI flag) and show it unchanged.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ControlError {
    #[error("{what} must be finite, got {value}")]
    NotFinite { what: &'static str, value: f64 },
    #[error("{what} is out of range: {reason}")]
    OutOfRange { what: &'static str, reason: String },
    #[error("transfer function is invalid: {0}")]
    InvalidTransferFunction(String),
    #[error("dimension mismatch: {0}")]
    Dimension(String),
    #[error("system is not controllable/observable enough to place poles: {0}")]
    Singular(String),
    #[error("design is not feasible: {0}")]
    Infeasible(String),
}

/// Check that a value is finite, naming it in the error.
pub fn finite(what: &'static str, value: f64) -> Result<f64, ControlError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ControlError::NotFinite { what, value })
    }
}
