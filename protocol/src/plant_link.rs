//! Link between simulated hardware (inside encoder and driver nodes) and the plant-simulator
//! process: one UDP datagram per request and per reply, postcard-encoded, versioned. This is
//! the simulation's stand-in for motor wires and encoder cables, not a bus protocol.
//!
//! Layout: `(version: u8, request_id: u32, body)` with `body` a [`PlantRequest`] or
//! [`PlantReply`] in postcard's serde encoding (varints, enum tag first).

use serde::{Deserialize, Serialize};
use thiserror::Error;

pub const VERSION: u8 = 2;
/// Largest datagram either side sends.
pub const MAX_DATAGRAM: usize = 256;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PlantRequest {
    /// Encoder read at the start of control cycle `cycle` (plant advances to `cycle·Ts`).
    ReadEncoder { axis: u8, cycle: u32 },
    /// Drive input from cycle `cycle` on (Hz; 0 when the drive is disabled).
    SetDrive { axis: u8, cycle: u32, hz: f64 },
    /// Load disturbance from now on (Hz of equivalent drive command).
    SetLoad { axis: u8, hz: f64 },
    /// True state, for test instrumentation.
    Truth { axis: u8 },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PlantReply {
    Encoder {
        axis: u8,
        cycle: u32,
        counts: i64,
        /// Time from the last count edge to the sample, s (`None` before the first edge).
        edge_age_s: Option<f64>,
    },
    Ack,
    Truth {
        axis: u8,
        time_s: f64,
        position_deg: f64,
        velocity_deg_s: f64,
        applied_hz: f64,
    },
    Error(String),
}

#[derive(Debug, Error, PartialEq)]
pub enum LinkError {
    #[error("plant link datagram is malformed: {0}")]
    Malformed(String),
    #[error("plant link version {0} is not {VERSION}")]
    Version(u8),
    #[error("plant link value invalid: {0}")]
    Invalid(&'static str),
}

pub fn encode<T: Serialize>(request_id: u32, body: &T) -> Result<Vec<u8>, LinkError> {
    postcard::to_allocvec(&(VERSION, request_id, body))
        .map_err(|e| LinkError::Malformed(e.to_string()))
}

pub fn decode<'a, T: Deserialize<'a>>(bytes: &'a [u8]) -> Result<(u32, T), LinkError> {
    let (version, id, body): (u8, u32, T) =
        postcard::from_bytes(bytes).map_err(|e| LinkError::Malformed(e.to_string()))?;
    if version != VERSION {
        return Err(LinkError::Version(version));
    }
    Ok((id, body))
}

impl PlantRequest {
    /// Axis index (0 ascension, 1 declination) and finite values.
    pub fn validate(&self) -> Result<(), LinkError> {
        let axis = match *self {
            PlantRequest::ReadEncoder { axis, .. } | PlantRequest::Truth { axis } => axis,
            PlantRequest::SetDrive { axis, hz, .. } | PlantRequest::SetLoad { axis, hz } => {
                if !hz.is_finite() {
                    return Err(LinkError::Invalid("hz must be finite"));
                }
                axis
            }
        };
        if axis > 1 {
            return Err(LinkError::Invalid(
                "axis must be 0 (ascension) or 1 (declination)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_rejections() {
        let req = PlantRequest::SetDrive {
            axis: 1,
            cycle: 7,
            hz: -1234.5,
        };
        let b = encode(42, &req).expect("encode");
        assert!(b.len() <= MAX_DATAGRAM);
        assert_eq!(decode::<PlantRequest>(&b).expect("decode"), (42, req));
        let mut bad = b.clone();
        bad[0] = 9;
        assert_eq!(decode::<PlantRequest>(&bad), Err(LinkError::Version(9)));
        assert!(decode::<PlantRequest>(&b[..3]).is_err());
        assert!(
            PlantRequest::SetLoad { axis: 2, hz: 0.0 }
                .validate()
                .is_err()
        );
        assert!(
            PlantRequest::SetLoad {
                axis: 0,
                hz: f64::NAN
            }
            .validate()
            .is_err()
        );
    }
}
