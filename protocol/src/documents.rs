//! The bridge's JSON documents, answered on `{prefix}/config/<name>`: one type per document,
//! which the bridge writes and every reader (the dashboard, INDI, Alpaca, `torus client
//! status`, scripts) reads. Readers ignore fields they do not know, so a field may be added
//! without a version; renaming or removing one is a change of [`crate::remote::VERSION`].
//!
//! `config/models` and `config/gains` are the configuration as written (transfer functions,
//! controller designs), for people and notebooks; no program depends on their shape.

use serde::{Deserialize, Serialize};

use crate::can::AxisState;
use crate::remote::finite;

/// A document that does not read as the type it should be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config/{document} does not read as a {document} document: {reason}")]
pub struct DocumentError {
    pub document: &'static str,
    pub reason: String,
}

/// What each document is called under `config/`.
pub trait Document: Serialize + for<'de> Deserialize<'de> {
    const NAME: &'static str;

    /// The document from its JSON, checked.
    fn from_json(v: &serde_json::Value) -> Result<Self, DocumentError> {
        let d = Self::deserialize(v).map_err(|e| DocumentError {
            document: Self::NAME,
            reason: e.to_string(),
        })?;
        d.check().map_err(|reason| DocumentError {
            document: Self::NAME,
            reason,
        })?;
        Ok(d)
    }

    fn to_json(&self) -> serde_json::Value {
        // A document is plain data (numbers, strings, lists): it always serialises.
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }

    /// What serde's types cannot say (ranges, finiteness).
    fn check(&self) -> Result<(), String> {
        Ok(())
    }
}

/// `config/config`: the figures of the configuration clients show or work with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ConfigDocument {
    pub period_s: f64,
    pub u_limit_hz: f64,
    pub counts_per_rev: f64,
    pub limits: AxisPair<AxisLimitsDocument>,
    /// The `[bridge]` section as configured, for people (no program reads it).
    pub bridge: serde_json::Value,
    pub telescope: TelescopeDocument,
    pub protocol: ProtocolVersions,
}

impl Document for ConfigDocument {
    const NAME: &'static str = "config";
    fn check(&self) -> Result<(), String> {
        finite("period_s", self.period_s)?;
        let t = &self.telescope;
        finite("telescope.slew_velocity_deg_s", t.slew_velocity_deg_s)?;
        finite("telescope.move_rate_min_deg_s", t.move_rate_min_deg_s)?;
        if !(-90.0..=90.0).contains(&t.horizon_deg) {
            return Err(format!(
                "telescope.horizon_deg = {} is not an altitude",
                t.horizon_deg
            ));
        }
        t.unreachable_sky.check()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisPair<T> {
    pub ascension: T,
    pub declination: T,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AxisLimitsDocument {
    pub max_velocity_deg_s: f64,
    pub min_position_deg: f64,
    pub max_position_deg: f64,
}

/// What gateways tell their clients (ASCOM's AxisRates, INDI's slew rates, the dashboard's
/// sky chart).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TelescopeDocument {
    pub slew_velocity_deg_s: f64,
    pub move_rate_min_deg_s: f64,
    pub horizon_deg: f64,
    pub unreachable_sky: UnreachableSky,
}

/// The sky the mount cannot reach: cells `[alt, az]` (deg) of `step_deg` on a side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnreachableSky {
    pub step_deg: f64,
    pub cells: Vec<[f64; 2]>,
}

impl UnreachableSky {
    fn check(&self) -> Result<(), String> {
        if !(self.step_deg.is_finite() && (0.5..=30.0).contains(&self.step_deg)) {
            return Err(format!(
                "unreachable_sky.step_deg = {} is not 0.5..=30",
                self.step_deg
            ));
        }
        match self
            .cells
            .iter()
            .find(|[alt, az]| !((-90.0..=90.0).contains(alt) && (0.0..=360.0).contains(az)))
        {
            Some(c) => Err(format!("unreachable_sky cell {c:?} is not [alt, az]")),
            None => Ok(()),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ProtocolVersions {
    pub can: u8,
    pub remote: u8,
}

/// `config/status`: the bridge's view of the bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StatusDocument {
    /// Each axis controller's state, `null` until heard.
    pub axis_state: [Option<AxisState>; 2],
    pub nodes_alive: Vec<String>,
    pub nodes_heard: Vec<NodeHeard>,
    pub bridge: BridgeReport,
}

impl Document for StatusDocument {
    const NAME: &'static str = "status";
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NodeHeard {
    pub name: String,
    pub heard_ms_ago: u64,
    /// `None` before the node's first timing report.
    pub timing: Option<NodeTiming>,
}

/// A node's timing since it started (µs): how late it woke for SYNC, how long its handlers
/// ran, and SYNC → done; each `None` until measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NodeTiming {
    pub wake: Option<TimingFigures>,
    pub run: Option<TimingFigures>,
    pub cycle: Option<TimingFigures>,
}

impl NodeTiming {
    pub fn all(&self) -> impl Iterator<Item = &TimingFigures> {
        [&self.wake, &self.run, &self.cycle].into_iter().flatten()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimingFigures {
    pub p50_us: u16,
    pub p99_us: u16,
    pub p999_us: u16,
    pub p9999_us: u16,
    pub max_us: u16,
    /// Samples over the node's cycle budget since it started (saturating).
    pub over_budget: u16,
}

/// What the bridge has done since it started.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct BridgeReport {
    pub published: u64,
    pub publish_errors: u64,
    /// Publications dropped because Zenoh had not taken the earlier ones yet: the bus reader
    /// never waits for the network.
    pub publish_dropped: u64,
    pub accepted: u32,
    pub rejected: u32,
    pub malformed: u32,
    pub queries: u64,
    pub bus: BusCounters,
}

/// Counters every node keeps; a dropped frame is counted, never silently ignored.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct BusCounters {
    pub received: u64,
    pub sent: u64,
    /// Frames of our protocol that failed validation.
    pub malformed: u64,
    /// Frames this stack does not use (extended, remote, error frames).
    pub foreign: u64,
    /// Frames lost because the node read too slowly.
    pub lost: u64,
    pub send_errors: u64,
    /// Receive errors (e.g. the interface went down); the node backs off and carries on.
    pub recv_errors: u64,
    /// Times an id was seen flooding the bus (once per id per cycle it floods).
    pub floods: u64,
}

/// `config/pointing`: the pointing model in force, as the mount node reports it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointingDocument {
    pub observations: u8,
    /// Fitted terms by name (`IH`, `ID`, `NP`, …), arcsec; a term not fitted is absent.
    pub terms_arcsec: std::collections::BTreeMap<String, PointingTerm>,
    pub rms_after_arcsec: Option<f32>,
    pub rms_before_arcsec: Option<f32>,
}

impl Document for PointingDocument {
    const NAME: &'static str = "pointing";
    fn check(&self) -> Result<(), String> {
        for (name, t) in &self.terms_arcsec {
            finite(name, f64::from(t.value))?;
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PointingTerm {
    /// As the mount's CAN frames carry it.
    pub value: f32,
    /// `None` where the fit could not tell.
    pub sigma: Option<f32>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_document_reads_back_what_was_written() {
        let d = PointingDocument {
            observations: 3,
            terms_arcsec: [(
                "IH".to_string(),
                PointingTerm {
                    value: -42.5,
                    sigma: Some(1.5),
                },
            )]
            .into(),
            rms_after_arcsec: Some(4.0),
            rms_before_arcsec: None,
        };
        assert_eq!(PointingDocument::from_json(&d.to_json()), Ok(d));
    }

    #[test]
    fn a_bad_document_says_which_and_why() {
        let e = PointingDocument::from_json(&serde_json::json!({"terms_arcsec": {}}))
            .expect_err("no observations");
        assert!(e.to_string().contains("config/pointing"), "{e}");
        assert!(e.to_string().contains("observations"), "{e}");
        let e = ConfigDocument::from_json(&serde_json::json!({"period_s": 0.01}))
            .expect_err("half a document");
        assert_eq!(e.document, "config");
    }

    #[test]
    fn unknown_fields_are_ignored_so_documents_can_grow() {
        let v = serde_json::json!({"observations": 0, "terms_arcsec": {},
            "rms_after_arcsec": null, "rms_before_arcsec": null, "later": 1});
        assert!(PointingDocument::from_json(&v).is_ok());
    }

    #[test]
    fn cells_off_the_sky_are_refused() {
        let sky = |cells| UnreachableSky {
            step_deg: 5.0,
            cells,
        };
        assert!(sky(vec![[10.0, 180.0]]).check().is_ok());
        assert!(sky(vec![[95.0, 180.0]]).check().is_err());
        assert!(sky(vec![[10.0, -1.0]]).check().is_err());
        let mut s = sky(vec![]);
        s.step_deg = f64::NAN;
        assert!(s.check().is_err());
    }
}
