//! What the configuration builds: node timing, controllers, the mount's and the plant's
//! setups, scenarios.

use super::*;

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
            cycle_budget: self.realtime.cycle_budget(),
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
                epoch: crate::utc_now()?,
            },
            (None, false) => MountClock::System,
        };
        let settings = self.mount_settings()?;
        let mut site = self.site;
        site.latitude_deg = settings.latitude_deg;
        site.longitude_deg = settings.longitude_deg;
        site.height_m = settings.elevation_m;
        Ok(torus_nodes::mount::MountSetup {
            area: self.mount.working_area(),
            frame: torus_control::mount::MountFrame {
                park: settings.park_deg,
            },
            site,
            clock,
            period_s: self.control.period_s,
            slew_velocity_deg_s: self.mount.slew_velocity_deg_s,
            slew_acceleration_deg_s2: self.mount.slew_acceleration_deg_s2,
            starts_parked: true,
            pointing: self.pointing_model()?,
            guide_rate_arcsec_s: settings.guide_rate_arcsec_s,
            utc_offset_s: settings.utc_offset_s,
        })
    }

    /// The settings in `mount.settings` (none yet: those of this file); a file that does not
    /// parse is refused with the reason.
    pub fn mount_settings(&self) -> anyhow::Result<torus_control::mount::MountSettings> {
        use anyhow::Context;
        let here = torus_control::mount::MountSettings {
            latitude_deg: self.site.latitude_deg,
            longitude_deg: self.site.longitude_deg,
            elevation_m: self.site.height_m,
            utc_offset_s: 0.0,
            guide_rate_arcsec_s: self
                .mount
                .guide_rate_sidereal
                .map(|r| r * torus_control::astro::rates::SIDEREAL),
            park_deg: self.mount.park,
        };
        let Some(path) = &self.mount.settings else {
            return Ok(here);
        };
        match std::fs::read_to_string(path) {
            Ok(text) => torus_control::mount::MountSettings::parse(&text)
                .map_err(|e| anyhow::anyhow!(e))
                .with_context(|| format!("mount.settings {}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(here),
            Err(e) => Err(anyhow::anyhow!("mount.settings {}: {e}", path.display())),
        }
    }

    /// The mount's frame: the park it powers up in (from `mount.settings` when a client set
    /// one) is where the incremental encoders count from.
    pub fn frame(&self) -> anyhow::Result<torus_control::mount::MountFrame> {
        Ok(torus_control::mount::MountFrame {
            park: self.mount_settings()?.park_deg,
        })
    }

    /// The pointing model in `mount.pointing_model` (none yet: a perfect mount); a file that
    /// does not parse is refused with the reason.
    pub fn pointing_model(&self) -> anyhow::Result<torus_control::pointing::PointingModel> {
        use anyhow::Context;
        let Some(path) = &self.mount.pointing_model else {
            return Ok(Default::default());
        };
        match std::fs::read_to_string(path) {
            Ok(text) => torus_control::pointing::PointingModel::parse(&text)
                .with_context(|| format!("mount.pointing_model {}", path.display())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Default::default()),
            Err(e) => Err(anyhow::anyhow!(
                "mount.pointing_model {}: {e}",
                path.display()
            )),
        }
    }

    /// The mount coordinator node (`torus node mount`, and inside `torus sim`).
    pub fn mount_node(&self, stepped: bool) -> anyhow::Result<torus_nodes::mount::MountNode> {
        Ok(torus_nodes::mount::MountNode {
            id: self.bus.nodes.mount,
            ids: self.bus.nodes,
            timing: self.timing(!stepped),
            setup: self.mount_setup(stepped)?,
            pointing_file: self.mount.pointing_model.clone(),
            settings_file: self.mount.settings.clone(),
            enable_at_power_up: self.mount.enable_at_power_up,
        })
    }

    /// The mechanics an axis' simulation runs with: none on the paper's plant, the
    /// configured `[simulation.mechanics.<axis>]` on the twin.
    pub fn mechanics(&self, plant: Plant, axis: Axis) -> torus_control::mechanics::Mechanics {
        match (plant, axis) {
            (Plant::Paper, _) => Default::default(),
            (Plant::Twin, Axis::Ascension) => self.simulation.mechanics.ascension.clone(),
            (Plant::Twin, Axis::Declination) => self.simulation.mechanics.declination.clone(),
        }
    }

    /// The simulated mount for the node stack: both axes on `plant`.
    pub fn plant_sim(&self, plant: Plant) -> anyhow::Result<torus_nodes::plant::PlantSim> {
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
        )?
        .with_mechanics(
            Axis::ALL.map(|a| self.mechanics(plant, a)),
            self.simulation.seed,
        )?)
    }

    /// The bus's node set, from this file: real-time SYNC and wall-clock supervision, or
    /// `stepped` (simulation only) with SYNC as fast as the drives answer; the SYNC producer
    /// stops after `max_cycles` if given.
    pub fn node_plan(
        &self,
        stepped: bool,
        max_cycles: Option<u32>,
    ) -> anyhow::Result<torus_nodes::plan::NodePlan> {
        use torus_nodes::plan::{AxisPlan, NodePlan, SyncPlan};
        use torus_nodes::sync::SyncMode;
        let wall_clock = !stepped;
        let axis = |a: Axis| -> anyhow::Result<AxisPlan> {
            Ok(AxisPlan {
                ids: self.bus.nodes.axis(a.index()),
                run_controller: true,
                velocity: self.node_controller(a, LoopKind::Velocity, wall_clock)?,
                position: self.node_controller(a, LoopKind::Position, wall_clock)?,
                limits: self.axis_limits(a),
                hz_per_deg_s: 1.0 / self.axis(a).model.dc_gain(),
                friction: self.axis(a).friction_compensation,
            })
        };
        let mode = if stepped {
            SyncMode::stepped(&self.bus.nodes)
        } else {
            SyncMode::RealTime
        };
        Ok(NodePlan {
            timing: self.timing(wall_clock),
            counts_per_rev: self.encoder.counts_per_rev,
            limit_hz: self.drive_limit_hz(),
            max_step_counts: self.max_step_counts(),
            axes: [axis(Axis::Ascension)?, axis(Axis::Declination)?],
            sync: SyncPlan {
                id: self.bus.nodes.sync,
                mode,
                producer: self.bus.sync_producer,
                max_cycles,
            },
            mount_id: self.bus.nodes.mount,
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
        torus_control::build::controller(b, &self.loop_laws(b.axis, b.lp)).with_context(|| {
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
            friction: match b.lp {
                LoopKind::Position => self.axis(b.axis).friction_compensation,
                LoopKind::Velocity => Default::default(),
            },
        }
    }
}
