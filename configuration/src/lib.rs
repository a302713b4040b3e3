//! `config/torus.toml`, the one file that describes the system: its schema and loading (this
//! file), its validation (`validate.rs`), and what is built from it for the control core and the
//! nodes (`building.rs`). A crate of its own so that the CLI, the tests and every tool read the
//! system from the same typed description.
//!
//! Parsing rejects unknown keys, missing keys and wrong types (the TOML parser's message shows
//! the line and the key); validation then rejects values that parse but make no sense
//! (non-finite gains, negative periods, …) with the full dotted key path.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use thiserror::Error;
use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::build::{DesignReport, LoopBuild, LoopLaws, PidLaw, SfLaw};
use torus_control::controller::{Controller, ControllerKind};
use torus_control::design::Discretisation;
pub use torus_control::mechanics::Plant;
use torus_control::pid::{AntiWindup, DerivativeOn, PidGains};
use torus_control::plant::MeasurementConfig;
use torus_control::scenario::{LoadStep, ScenarioSpec, TestKind};
use torus_nodes::controller::AxisLimits;
use torus_nodes::node::Timing;
use torus_protocol::nodes::NodeIds;

mod bridge;

/// Now, by the system clock (a stepped simulation without `mount.epoch` starts there).
pub fn utc_now() -> anyhow::Result<torus_control::astro::Utc> {
    use anyhow::Context;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .context("system clock before 1970")?;
    Ok(torus_control::astro::Utc::from_unix(now.as_secs_f64())?)
}

/// The configuration shipped in the repository, used when no file is given or found.
pub const BUILTIN: &str = include_str!("../../config/torus.toml");
pub const DEFAULT_PATH: &str = "config/torus.toml";
pub const SCHEMA: u32 = 1;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("cannot read configuration {path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("configuration {origin} is not valid:\n{source}")]
    Parse {
        origin: String,
        source: Box<toml::de::Error>,
    },
    #[error("configuration {origin} does not write as TOML: {source}")]
    Write {
        origin: String,
        source: toml::ser::Error,
    },
    #[error("configuration {origin}: `{key}` {reason}")]
    Invalid {
        origin: String,
        key: String,
        reason: String,
    },
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TorusConfig {
    pub schema: u32,
    pub control: ControlConfig,
    pub encoder: EncoderConfig,
    pub axis: AxesConfig,
    pub simulation: SimulationConfig,
    pub scenario: ScenarioConfig,
    pub bus: BusConfig,
    pub bridge: BridgeSection,
    pub limits: LimitsConfig,
    pub site: torus_control::astro::Site,
    pub mount: MountConfig,
    pub boxes: std::collections::BTreeMap<String, BoxConfig>,
    pub realtime: torus_nodes::realtime::RealtimeConfig,
    #[serde(skip)]
    pub origin: String,
}

pub use torus_nodes::plan::SyncProducerRole;

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BusConfig {
    pub interface: String,
    pub bitrate: u32,
    pub sync_producer: SyncProducerRole,
    pub plant_link: String,
    pub timing: Timing,
    pub nodes: NodeIds,
}

/// `[mount]`: the working area, park position and slew limits of the telescope layer.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MountConfig {
    pub ra_range_deg: [f64; 2],
    pub dec_range_deg: [f64; 2],
    pub horizon_deg: f64,
    pub flip_limit_deg: f64,
    /// Axis angles (RA, Dec) at power-up: the incremental encoders count from here.
    pub park: [f64; 2],
    pub slew_velocity_deg_s: f64,
    pub slew_acceleration_deg_s2: f64,
    /// Pulse-guide rates (RA, Dec) as fractions of the sidereal rate.
    #[serde(default = "default_guide_rate")]
    pub guide_rate_sidereal: [f64; 2],
    /// Simulation only: the UTC instant (RFC 3339) of the first SYNC. Without it the mount
    /// node reads the system clock (real-time SYNC) or starts from now (stepped SYNC).
    #[serde(default)]
    pub epoch: Option<String>,
    /// The pointing model's file: the mount node reads it at start and writes it on every
    /// sync or clear (`torus pointing-model show|fit|clear`). Without it the model lives in
    /// the mount node's memory only.
    #[serde(default)]
    pub pointing_model: Option<std::path::PathBuf>,
    /// The settings clients change at run time (site, clock offset, guide rates, park
    /// position): read at start over the values above, written on every change. Without it
    /// they last until the mount node stops.
    #[serde(default)]
    pub settings: Option<std::path::PathBuf>,
    /// Enable each axis's drive once its encoder, controller and drive are up (the mount
    /// powers up holding its park, as `torus sim` does); a drive that faults later waits for
    /// an operator's clear and enable.
    pub enable_at_power_up: bool,
    pub geometry: torus_control::kinematics::MountGeometry,
    pub pier: torus_control::mount::Pier,
    #[serde(default)]
    pub zones: Vec<torus_control::mount::AxisZone>,
}

fn default_guide_rate() -> [f64; 2] {
    [0.5, 0.5]
}

/// `[bridge]`: the Zenoh side of the bridge node.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeSection {
    /// Key prefix of everything the bridge publishes and serves.
    pub prefix: String,
    /// "peer" (listen for clients directly) or "client" (connect to a router).
    pub mode: String,
    /// Zenoh endpoints to listen on, e.g. "tcp/127.0.0.1:7447".
    pub listen: Vec<String>,
    /// Zenoh endpoints to connect to (the observatory router).
    pub connect: Vec<String>,
    /// Publish axis state every N controller reports (1 = every cycle).
    pub telemetry_every: u32,
    /// Fewest milliseconds between two accepted setpoints for one axis.
    pub min_setpoint_interval_ms: u64,
    /// Optional: a Zenoh JSON5 file (authentication, ACL); the keys above override it.
    pub zenoh_config: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The simulated plant over `bus.plant_link`.
    Sim,
    /// PWM class, GPIO character device and counter subsystem of this box.
    Linux,
}

impl Backend {
    /// As in the file.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Sim => "sim",
            Backend::Linux => "linux",
        }
    }
}

/// One Linux box on the mount: which axis it drives and with which devices.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BoxConfig {
    pub axis: Axis,
    /// Which nodes run on this box: encoder, driver, controller, sync, bridge, plant.
    pub nodes: Vec<String>,
    pub backend: Backend,
    pub pwm_chip: PathBuf,
    pub pwm_channel: u32,
    pub duty: f64,
    pub gpio_chip: PathBuf,
    pub direction_line: u32,
    pub enable_line: u32,
    pub counter: PathBuf,
    pub jog_limit_hz: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    pub ascension: AxisLimits,
    pub declination: AxisLimits,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    pub period_s: f64,
    pub u_limit_hz: f64,
    pub discretisation: Discretisation,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    pub counts_per_rev: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AxesConfig {
    pub ascension: AxisConfig,
    pub declination: AxisConfig,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    pub model: AxisModel,
    pub velocity: LoopConfig,
    pub position: LoopConfig,
    /// Added to the position loop's command while it tracks or holds (dither, Coulomb
    /// feed-forward); absent = off.
    #[serde(default)]
    pub friction_compensation: torus_control::friction::FrictionCompensation,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    pub controller: ControllerKind,
    pub pid: PidConfig,
    pub sf: SfConfig,
    pub mpc: torus_control::mpc::MpcTuning,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum AntiWindupKind {
    None,
    BackCalculation,
    Conditional,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PidConfig {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
    pub tf: f64,
    pub derivative_on: DerivativeOn,
    pub anti_windup: AntiWindupKind,
    /// Optional: back-calculation tracking time; absent = √(Ti·Td) (Ti when Kd = 0).
    pub tt: Option<f64>,
    /// Optional: set-point weight b of the proportional term (2-DOF PID); absent = 1, the
    /// paper's form.
    pub setpoint_weight: Option<f64>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SfConfig {
    pub k1: Vec<f64>,
    pub k2: f64,
    pub observer_speed: f64,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    pub substeps: usize,
    pub quantise: bool,
    pub position_noise_deg: f64,
    pub velocity_noise_deg_s: f64,
    pub seed: u64,
    /// The simulated encoder interface times count edges (M/T velocity on the nodes).
    pub edge_timing: bool,
    /// The simulated plate solve's noise, σ per axis on the sky, arcsec.
    pub plate_solve_noise_arcsec: f64,
    /// The simulated mount's mechanical truth: its pointing errors (TPOINT terms, arcsec),
    /// seen only through the simulated plate solve. All zero: a perfect mount.
    pub pointing_errors: torus_control::pointing::PointingTerms,
    /// The simulated mount's mechanics per axis (friction, backlash, periodic error, cable
    /// drag, wind, the drive's resolution and delay); absent or all zero: the paper's plant.
    #[serde(default)]
    pub mechanics: SimulationMechanics,
}

/// `[simulation.mechanics.ascension]` and `[simulation.mechanics.declination]`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationMechanics {
    pub ascension: torus_control::mechanics::Mechanics,
    pub declination: torus_control::mechanics::Mechanics,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    pub velocity_duration_s: f64,
    pub position_duration_s: f64,
    pub load_hz: f64,
    pub sidereal_rate_deg_s: f64,
    pub sidereal_duration_s: f64,
    pub sidereal_settle_s: f64,
}

impl TorusConfig {
    /// Load `path`; with `None`, `config/torus.toml` if it exists, else the built-in copy.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        let path = match path {
            Some(p) => p.to_path_buf(),
            None if Path::new(DEFAULT_PATH).exists() => PathBuf::from(DEFAULT_PATH),
            None => {
                tracing::info!(
                    "no {DEFAULT_PATH} here: using the built-in configuration (paper values)"
                );
                return Self::parse(BUILTIN, "(built-in)");
            }
        };
        let text = std::fs::read_to_string(&path).map_err(|source| ConfigError::Read {
            path: path.clone(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    pub fn builtin() -> Result<Self, ConfigError> {
        Self::parse(BUILTIN, "(built-in)")
    }

    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let mut cfg: TorusConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.into(),
            source: Box::new(e),
        })?;
        cfg.origin = origin.into();
        cfg.validate()?;
        Ok(cfg)
    }

    /// The configuration as a file, which [`Self::parse`] reads back to an equal one: tests
    /// and tools change typed fields and write this, rather than editing TOML text.
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string(self).map_err(|source| ConfigError::Write {
            origin: self.origin.clone(),
            source,
        })
    }

    pub fn axis(&self, axis: Axis) -> &AxisConfig {
        match axis {
            Axis::Ascension => &self.axis.ascension,
            Axis::Declination => &self.axis.declination,
        }
    }

    /// A box by name, with the list of names in the error.
    pub fn box_config(&self, name: &str) -> anyhow::Result<&BoxConfig> {
        self.boxes.get(name).ok_or_else(|| {
            let names: Vec<&str> = self.boxes.keys().map(String::as_str).collect();
            anyhow::anyhow!(
                "no box `{name}` in [boxes] (configured: {})",
                names.join(", ")
            )
        })
    }
}

impl AxisConfig {
    pub fn loop_config(&self, lp: LoopKind) -> &LoopConfig {
        match lp {
            LoopKind::Velocity => &self.velocity,
            LoopKind::Position => &self.position,
        }
    }
}

mod building;
mod validate;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_configuration_writes_as_a_file_that_reads_back_the_same() {
        let cfg = TorusConfig::parse(include_str!("../../config/torus.toml"), "torus.toml")
            .expect("the shipped configuration");
        let text = cfg.to_toml().expect("writes");
        let mut again = TorusConfig::parse(&text, "written").expect("reads back");
        assert_eq!(again.to_toml().expect("writes"), text);
        again.origin.clone_from(&cfg.origin);
        assert_eq!(
            format!("{again:?}"),
            format!("{cfg:?}"),
            "every section, every field"
        );
    }
}
