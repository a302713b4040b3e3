//! `config/torus.toml`: schema, loading and validation.
//!
//! Parsing rejects unknown keys, missing keys and wrong types (the TOML parser's message shows
//! the line and the key); validation then rejects values that parse but make no sense
//! (non-finite gains, negative periods, …) with the full dotted key path.

use std::path::{Path, PathBuf};

use serde::Deserialize;
use thiserror::Error;
use torus_control::axis::{Axis, AxisModel, LoopKind};
use torus_control::build::{self, DesignReport, LoopBuild, LoopLaws, PidLaw, SfLaw};
use torus_control::controller::{Controller, ControllerKind};
use torus_control::design::Discretisation;
use torus_control::pid::{AntiWindup, DerivativeOn, PidGains};
use torus_control::plant::MeasurementConfig;
use torus_control::scenario::{LoadStep, ScenarioSpec, TestKind};
use torus_nodes::controller::AxisLimits;
use torus_nodes::node::Timing;
use torus_protocol::nodes::NodeIds;

/// The configuration shipped in the repository, used when no file is given or found.
pub const BUILTIN: &str = include_str!("../config/torus.toml");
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
    #[error("configuration {origin}: `{key}` {reason}")]
    Invalid {
        origin: String,
        key: String,
        reason: String,
    },
}

#[derive(Debug, Clone, Deserialize)]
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
    #[serde(skip)]
    pub origin: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SyncProducerRole {
    /// Its own process: `torus node sync`.
    Node,
    /// A task inside the ascension axis-controller process.
    AscensionController,
}

#[derive(Debug, Clone, Deserialize)]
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
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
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
    /// Simulation only: the UTC instant (RFC 3339) of the first SYNC. Without it the mount
    /// node reads the system clock (real-time SYNC) or starts from now (stepped SYNC).
    #[serde(default)]
    pub epoch: Option<String>,
    pub geometry: torus_control::kinematics::MountGeometry,
    pub pier: torus_control::mount::Pier,
    #[serde(default)]
    pub zones: Vec<torus_control::mount::AxisZone>,
}

impl MountConfig {
    pub fn working_area(&self) -> torus_control::mount::WorkingArea {
        torus_control::mount::WorkingArea {
            geometry: self.geometry,
            ra_range_deg: self.ra_range_deg,
            dec_range_deg: self.dec_range_deg,
            horizon_deg: self.horizon_deg,
            flip_limit_deg: self.flip_limit_deg,
            pier: self.pier,
            zones: self.zones.clone(),
        }
    }

    pub fn frame(&self) -> torus_control::mount::MountFrame {
        torus_control::mount::MountFrame { park: self.park }
    }
}

/// `[bridge]`: the Zenoh side of the bridge node.
#[derive(Debug, Clone, Deserialize, serde::Serialize)]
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The simulated plant over `bus.plant_link`.
    Sim,
    /// PWM class, GPIO character device and counter subsystem of this box.
    Linux,
}

/// One Linux box on the mount: which axis it drives and with which devices.
#[derive(Debug, Clone, Deserialize)]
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

impl BoxConfig {
    /// The box's devices, as the nodes open them.
    pub fn devices(&self) -> torus_nodes::linux::BoxDevices {
        torus_nodes::linux::BoxDevices {
            pwm_chip: self.pwm_chip.clone(),
            pwm_channel: self.pwm_channel,
            duty: self.duty,
            gpio_chip: self.gpio_chip.clone(),
            direction_line: self.direction_line,
            enable_line: self.enable_line,
            counter: self.counter.clone(),
        }
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    pub ascension: AxisLimits,
    pub declination: AxisLimits,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    pub period_s: f64,
    pub u_limit_hz: f64,
    pub discretisation: Discretisation,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    pub counts_per_rev: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxesConfig {
    pub ascension: AxisConfig,
    pub declination: AxisConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisConfig {
    pub model: AxisModel,
    pub velocity: LoopConfig,
    pub position: LoopConfig,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    pub controller: ControllerKind,
    pub pid: PidConfig,
    pub sf: SfConfig,
    pub mpc: torus_control::mpc::MpcTuning,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AntiWindupKind {
    None,
    BackCalculation,
    Conditional,
}

#[derive(Debug, Clone, Deserialize)]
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

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SfConfig {
    pub k1: Vec<f64>,
    pub k2: f64,
    pub observer_speed: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationConfig {
    pub substeps: usize,
    pub quantise: bool,
    pub position_noise_deg: f64,
    pub velocity_noise_deg_s: f64,
    pub seed: u64,
    /// The simulated encoder interface times count edges (M/T velocity on the nodes).
    pub edge_timing: bool,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    pub velocity_duration_s: f64,
    pub position_duration_s: f64,
    pub load_hz: f64,
    pub sidereal_rate_deg_s: f64,
    pub sidereal_duration_s: f64,
    pub sidereal_settle_s: f64,
}

/// Collects the first validation failure with its key path.
struct Check<'a> {
    origin: &'a str,
}

impl Check<'_> {
    fn fail(&self, key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
        ConfigError::Invalid {
            origin: self.origin.into(),
            key: key.into(),
            reason: reason.into(),
        }
    }

    fn finite(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.fail(key, format!("must be a finite number, got {v}")))
        }
    }

    fn positive(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        self.finite(key, v)?;
        if v > 0.0 {
            Ok(v)
        } else {
            Err(self.fail(key, format!("must be > 0, got {v}")))
        }
    }

    fn non_negative(&self, key: &str, v: f64) -> Result<f64, ConfigError> {
        self.finite(key, v)?;
        if v >= 0.0 {
            Ok(v)
        } else {
            Err(self.fail(key, format!("must be ≥ 0, got {v}")))
        }
    }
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

    fn validate(&self) -> Result<(), ConfigError> {
        let c = Check {
            origin: &self.origin,
        };
        if self.schema != SCHEMA {
            return Err(c.fail(
                "schema",
                format!("is {}, this program reads schema {SCHEMA}", self.schema),
            ));
        }
        c.positive("control.period_s", self.control.period_s)?;
        c.positive("control.u_limit_hz", self.control.u_limit_hz)?;
        c.positive("encoder.counts_per_rev", self.encoder.counts_per_rev)?;
        for axis in Axis::ALL {
            let a = self.axis(axis);
            for (k, v) in [
                ("gain", a.model.gain),
                ("a1", a.model.a1),
                ("a0", a.model.a0),
            ] {
                c.positive(&format!("axis.{axis}.model.{k}"), v)?;
            }
            for lp in LoopKind::ALL {
                let l = a.loop_config(lp);
                let p = format!("axis.{axis}.{lp}");
                for (k, v) in [("kp", l.pid.kp), ("ki", l.pid.ki), ("kd", l.pid.kd)] {
                    c.finite(&format!("{p}.pid.{k}"), v)?;
                }
                c.non_negative(&format!("{p}.pid.tf"), l.pid.tf)?;
                if let Some(tt) = l.pid.tt {
                    c.positive(&format!("{p}.pid.tt"), tt)?;
                }
                if let Some(w) = l.pid.setpoint_weight
                    && !(0.0..=1.0).contains(&w)
                {
                    return Err(c.fail(
                        format!("{p}.pid.setpoint_weight"),
                        format!("must be within 0..=1, got {w}"),
                    ));
                }
                let states = match lp {
                    LoopKind::Velocity => 2,
                    LoopKind::Position => 3,
                };
                if l.sf.k1.len() != states {
                    return Err(c.fail(
                        format!("{p}.sf.k1"),
                        format!(
                            "needs {states} gains for the {lp} model, got {}",
                            l.sf.k1.len()
                        ),
                    ));
                }
                for (i, v) in l.sf.k1.iter().enumerate() {
                    c.finite(&format!("{p}.sf.k1[{i}]"), *v)?;
                }
                c.finite(&format!("{p}.sf.k2"), l.sf.k2)?;
                c.positive(&format!("{p}.sf.observer_speed"), l.sf.observer_speed)?;
                l.mpc
                    .validate()
                    .map_err(|e| c.fail(format!("{p}.mpc"), e.to_string()))?;
            }
        }
        let b = &self.bridge;
        if b.prefix.is_empty()
            || b.prefix.starts_with('/')
            || b.prefix.ends_with('/')
            || b.prefix.contains(['*', '$', '?', '#'])
        {
            return Err(c.fail(
                "bridge.prefix",
                format!(
                    "{:?} must be a plain key like \"torus\" or \"obs/torus\"",
                    b.prefix
                ),
            ));
        }
        if b.mode != "peer" && b.mode != "client" {
            return Err(c.fail(
                "bridge.mode",
                format!("{:?} must be \"peer\" or \"client\"", b.mode),
            ));
        }
        for (k, eps) in [("bridge.listen", &b.listen), ("bridge.connect", &b.connect)] {
            if let Some(e) = eps.iter().find(|e| !e.starts_with("tcp/")) {
                return Err(c.fail(k, format!("{e:?}: this build speaks tcp/HOST:PORT only")));
            }
        }
        if b.telemetry_every == 0 {
            return Err(c.fail("bridge.telemetry_every", "must be ≥ 1"));
        }
        for (name, bx) in &self.boxes {
            const KINDS: [&str; 7] = [
                "encoder",
                "driver",
                "controller",
                "sync",
                "bridge",
                "plant",
                "mount",
            ];
            if let Some(n) = bx.nodes.iter().find(|n| !KINDS.contains(&n.as_str())) {
                return Err(c.fail(
                    format!("boxes.{name}.nodes"),
                    format!("unknown node {n:?}: one of {KINDS:?}"),
                ));
            }
        }
        self.site
            .validate()
            .map_err(|e| c.fail("site", e.to_string()))?;
        let m = &self.mount;
        m.working_area()
            .validate()
            .map_err(|e| c.fail("mount", e))?;
        let park = torus_control::mount::AxisAngles {
            ra_deg: m.park[0],
            dec_deg: m.park[1],
        };
        m.working_area()
            .check_pose(park)
            .map_err(|e| c.fail("mount.park", e.reason))?;
        if let Some(e) = &m.epoch {
            torus_control::astro::Utc::parse_rfc3339(e)
                .map_err(|err| c.fail("mount.epoch", err.to_string()))?;
        }
        c.positive("mount.slew_velocity_deg_s", m.slew_velocity_deg_s)?;
        c.positive("mount.slew_acceleration_deg_s2", m.slew_acceleration_deg_s2)?;
        for axis in Axis::ALL {
            let max = match axis {
                Axis::Ascension => self.limits.ascension.max_velocity_deg_s,
                Axis::Declination => self.limits.declination.max_velocity_deg_s,
            };
            if m.slew_velocity_deg_s > max {
                return Err(c.fail(
                    "mount.slew_velocity_deg_s",
                    format!(
                        "{} exceeds limits.{axis}.max_velocity_deg_s = {max}",
                        m.slew_velocity_deg_s
                    ),
                ));
            }
        }
        if (m.geometry.alpha_deg - (90.0 - self.site.latitude_deg)).abs() > 1.0 {
            tracing::warn!(
                "mount.geometry.alpha_deg = {} but a polar-aligned mount at latitude {}° has {}°",
                m.geometry.alpha_deg,
                self.site.latitude_deg,
                90.0 - self.site.latitude_deg
            );
        }
        if self.simulation.substeps == 0 || self.simulation.substeps > 1000 {
            return Err(c.fail("simulation.substeps", "must be between 1 and 1000"));
        }
        c.non_negative(
            "simulation.position_noise_deg",
            self.simulation.position_noise_deg,
        )?;
        c.non_negative(
            "simulation.velocity_noise_deg_s",
            self.simulation.velocity_noise_deg_s,
        )?;
        let s = &self.scenario;
        c.positive("scenario.velocity_duration_s", s.velocity_duration_s)?;
        c.positive("scenario.position_duration_s", s.position_duration_s)?;
        c.finite("scenario.load_hz", s.load_hz)?;
        c.finite("scenario.sidereal_rate_deg_s", s.sidereal_rate_deg_s)?;
        c.positive("scenario.sidereal_duration_s", s.sidereal_duration_s)?;
        c.non_negative("scenario.sidereal_settle_s", s.sidereal_settle_s)?;
        let b = &self.bus;
        if b.interface.is_empty() || b.interface.len() > 15 {
            return Err(c.fail(
                "bus.interface",
                "must be a network interface name (1–15 characters)",
            ));
        }
        if b.bitrate == 0 || b.bitrate > 1_000_000 {
            return Err(c.fail(
                "bus.bitrate",
                format!(
                    "must be 1..=1000000 bit/s for classic CAN, got {}",
                    b.bitrate
                ),
            ));
        }
        if b.plant_link.parse::<std::net::SocketAddr>().is_err() {
            return Err(c.fail(
                "bus.plant_link",
                format!("must be an address:port, got {:?}", b.plant_link),
            ));
        }
        let mut t = b.timing;
        t.period_s = self.control.period_s;
        t.validate().map_err(|e| c.fail("bus.timing", e))?;
        b.nodes.validate().map_err(|e| c.fail("bus.nodes", e))?;
        for axis in Axis::ALL {
            let l = self.axis_limits(axis);
            let key = |k: &str| format!("limits.{axis}.{k}");
            c.positive(&key("max_velocity_deg_s"), l.max_velocity_deg_s)?;
            c.finite(&key("min_position_deg"), l.min_position_deg)?;
            c.finite(&key("max_position_deg"), l.max_position_deg)?;
            if l.min_position_deg >= l.max_position_deg {
                return Err(c.fail(key("min_position_deg"), "must be below max_position_deg"));
            }
        }
        for (name, bx) in &self.boxes {
            let key = |k: &str| format!("boxes.{name}.{k}");
            if !(bx.duty > 0.0 && bx.duty < 1.0) {
                return Err(c.fail(
                    key("duty"),
                    format!("must be between 0 and 1, got {}", bx.duty),
                ));
            }
            c.positive(&key("jog_limit_hz"), bx.jog_limit_hz)?;
            if bx.jog_limit_hz > self.control.u_limit_hz {
                return Err(c.fail(key("jog_limit_hz"), "must not exceed control.u_limit_hz"));
            }
            if bx.direction_line == bx.enable_line {
                return Err(c.fail(key("enable_line"), "must differ from direction_line"));
            }
        }
        if s.sidereal_settle_s >= s.sidereal_duration_s {
            return Err(c.fail(
                "scenario.sidereal_settle_s",
                "must be shorter than scenario.sidereal_duration_s",
            ));
        }
        Ok(())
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

    pub fn axis_limits(&self, axis: Axis) -> AxisLimits {
        match axis {
            Axis::Ascension => self.limits.ascension,
            Axis::Declination => self.limits.declination,
        }
    }

    /// The drive's output clamp (Hz): `control.u_limit_hz`, at most what the drive takes.
    pub fn drive_limit_hz(&self) -> i32 {
        let drive = f64::from(torus_protocol::can::DRIVE_LIMIT_HZ);
        self.control.u_limit_hz.min(drive) as i32
    }

    /// Node timing at the control period; `wall_clock` supervision for real-time SYNC.
    pub fn timing(&self, wall_clock: bool) -> Timing {
        Timing {
            period_s: self.control.period_s,
            wall_clock,
            ..self.bus.timing
        }
    }

    pub fn plant_link(&self) -> anyhow::Result<std::net::SocketAddr> {
        use anyhow::Context;
        self.bus
            .plant_link
            .parse()
            .with_context(|| format!("bus.plant_link = {:?}", self.bus.plant_link))
    }

    /// The loop controller a node runs for `axis`/`lp`, with the law chosen in the config. Its
    /// velocity input is the encoder node's count difference; `realtime` = SYNC from the
    /// wall clock (MPC solves then have a deadline).
    pub fn node_controller(
        &self,
        axis: Axis,
        lp: LoopKind,
        realtime: bool,
    ) -> anyhow::Result<Controller> {
        let kind = self.axis(axis).loop_config(lp).controller;
        let mut b = self.loop_build(axis, lp, kind);
        b.measurement.quantise = true;
        b.realtime = realtime;
        Ok(self.controller(&b)?.0)
    }

    /// Largest believable encoder change in one period: 10× the fastest the drive can turn
    /// either axis (DC gain × limit).
    pub fn max_step_counts(&self) -> i64 {
        let fastest = Axis::ALL
            .iter()
            .map(|a| self.axis(*a).model.dc_gain() * self.control.u_limit_hz)
            .fold(0.0, f64::max);
        (10.0 * fastest * self.control.period_s * self.encoder.counts_per_rev / 360.0).ceil() as i64
    }

    /// The mount node's setup; `stepped` SYNC runs faster than real time, so its clock is
    /// simulated (from `mount.epoch`, or now).
    pub fn mount_setup(&self, stepped: bool) -> anyhow::Result<torus_nodes::mount::MountSetup> {
        use torus_control::astro::Utc;
        use torus_nodes::mount::MountClock;
        let clock = match (&self.mount.epoch, stepped) {
            (Some(e), _) => MountClock::Simulated {
                epoch: Utc::parse_rfc3339(e)
                    .map_err(|err| anyhow::anyhow!("mount.epoch: {err}"))?,
            },
            (None, true) => MountClock::Simulated {
                epoch: crate::clock::utc_at(None)?,
            },
            (None, false) => MountClock::System,
        };
        Ok(torus_nodes::mount::MountSetup {
            area: self.mount.working_area(),
            frame: self.mount.frame(),
            site: self.site,
            clock,
            period_s: self.control.period_s,
            slew_velocity_deg_s: self.mount.slew_velocity_deg_s,
            slew_acceleration_deg_s2: self.mount.slew_acceleration_deg_s2,
        })
    }

    /// The mount coordinator node (`torus node mount`, and inside `torus sim`).
    pub fn mount_node(&self, stepped: bool) -> anyhow::Result<torus_nodes::mount::MountNode> {
        Ok(torus_nodes::mount::MountNode {
            id: self.bus.nodes.mount,
            ids: self.bus.nodes,
            timing: self.timing(!stepped),
            setup: self.mount_setup(stepped)?,
        })
    }

    pub fn plant_sim(&self) -> anyhow::Result<torus_nodes::plant::PlantSim> {
        let models = [
            self.axis(Axis::Ascension).model,
            self.axis(Axis::Declination).model,
        ];
        Ok(torus_nodes::plant::PlantSim::new(
            models,
            self.control.period_s,
            self.simulation.substeps,
            self.control.u_limit_hz,
            self.measurement(),
        )?)
    }

    /// Everything `RunningSystem` needs, from this file.
    pub fn system_setup(
        &self,
        plant: torus_nodes::plant::SharedPlant,
        sync_mode: torus_nodes::sync::SyncMode,
    ) -> anyhow::Result<torus_nodes::system::SystemSetup> {
        use torus_nodes::system::AxisSetup;
        let wall_clock = sync_mode == torus_nodes::sync::SyncMode::RealTime;
        let axis = |a: Axis, ids| -> anyhow::Result<AxisSetup> {
            Ok(AxisSetup {
                ids,
                run_controller: true,
                velocity: self.node_controller(a, LoopKind::Velocity, wall_clock)?,
                position: self.node_controller(a, LoopKind::Position, wall_clock)?,
                limits: self.axis_limits(a),
            })
        };
        Ok(torus_nodes::system::SystemSetup {
            timing: self.timing(wall_clock),
            counts_per_rev: self.encoder.counts_per_rev,
            limit_hz: self.drive_limit_hz(),
            max_step_counts: self.max_step_counts(),
            plant,
            axes: [
                axis(Axis::Ascension, self.bus.nodes.ascension)?,
                axis(Axis::Declination, self.bus.nodes.declination)?,
            ],
            sync_id: self.bus.nodes.sync,
            sync_mode,
            hub_capacity: 8192,
        })
    }

    pub fn measurement(&self) -> MeasurementConfig {
        MeasurementConfig {
            quantise: self.simulation.quantise,
            counts_per_rev: self.encoder.counts_per_rev,
            position_noise_deg: self.simulation.position_noise_deg,
            velocity_noise_deg_s: self.simulation.velocity_noise_deg_s,
            seed: self.simulation.seed,
            edge_timing: self.simulation.edge_timing,
        }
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

impl PidConfig {
    pub fn gains(&self) -> PidGains {
        PidGains {
            kp: self.kp,
            ki: self.ki,
            kd: self.kd,
            tf: self.tf,
        }
    }

    pub fn anti_windup(&self) -> AntiWindup {
        match self.anti_windup {
            AntiWindupKind::None => AntiWindup::None,
            AntiWindupKind::BackCalculation => AntiWindup::BackCalculation { tt: self.tt },
            AntiWindupKind::Conditional => AntiWindup::Conditional,
        }
    }
}

impl TorusConfig {
    pub fn loop_build(&self, axis: Axis, lp: LoopKind, kind: ControllerKind) -> LoopBuild {
        LoopBuild {
            axis,
            lp,
            kind,
            period_s: self.control.period_s,
            discretisation: self.control.discretisation,
            u_limit: self.control.u_limit_hz,
            measurement: self.measurement(),
            realtime: false,
        }
    }

    /// Every law configured for one loop.
    pub fn loop_laws(&self, axis: Axis, lp: LoopKind) -> LoopLaws {
        let a = self.axis(axis);
        let l = a.loop_config(lp);
        LoopLaws {
            model: a.model,
            pid: PidLaw {
                gains: l.pid.gains(),
                derivative_on: l.pid.derivative_on,
                anti_windup: l.pid.anti_windup(),
                setpoint_weight: l.pid.setpoint_weight.unwrap_or(1.0),
            },
            sf: SfLaw {
                k1: l.sf.k1.clone(),
                k2: l.sf.k2,
                observer_speed: l.sf.observer_speed,
            },
            mpc: l.mpc,
        }
    }

    /// The discrete controller for one loop, with the report of how its gains were obtained.
    pub fn controller(&self, b: &LoopBuild) -> anyhow::Result<(Controller, DesignReport)> {
        use anyhow::Context;
        build::controller(b, &self.loop_laws(b.axis, b.lp)).with_context(|| {
            format!(
                "designing the discrete controller for `axis.{}.{}.{}`",
                b.axis, b.lp, b.kind
            )
        })
    }

    /// The paper's scenario for one loop, as configured.
    pub fn scenario(&self, b: &LoopBuild, test: TestKind) -> ScenarioSpec {
        let s = &self.scenario;
        let base = match b.lp {
            LoopKind::Velocity => s.velocity_duration_s,
            LoopKind::Position => s.position_duration_s,
        };
        let reference = match test {
            TestKind::Sidereal => s.sidereal_rate_deg_s,
            _ => torus_control::paper::requirement(b.axis, b.lp).reference,
        };
        let (duration_s, load) = match test {
            TestKind::Tracking => (base, None),
            TestKind::Disturbance => (
                2.0 * base,
                Some(LoadStep {
                    at_s: base,
                    hz: s.load_hz,
                }),
            ),
            TestKind::Sidereal => (s.sidereal_duration_s, None),
        };
        let mut measurement = self.measurement();
        if test == TestKind::Sidereal {
            measurement.quantise = true;
        }
        ScenarioSpec {
            loop_kind: b.lp,
            test,
            reference,
            duration_s,
            load,
            u_limit: b.u_limit,
            measurement,
            ts: b.period_s,
            substeps: self.simulation.substeps,
            settle_s: s.sidereal_settle_s,
        }
    }
}
