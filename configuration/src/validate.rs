//! Validation of a parsed configuration: values that parse but make no sense are refused with
//! their full key path.

use super::*;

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
    pub(super) fn validate(&self) -> Result<(), ConfigError> {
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
        self.check_axes(&c)?;
        self.check_bridge(&c)?;
        self.check_mount(&c)?;
        self.check_simulation(&c)?;
        self.check_scenario(&c)?;
        self.check_bus(&c)?;
        if let Err((key, reason)) = self.realtime.check() {
            return Err(c.fail(format!("realtime.{key}"), reason));
        }
        Ok(())
    }

    /// Each axis: its models, loops, gains and limits.
    fn check_axes(&self, c: &Check) -> Result<(), ConfigError> {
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
        Ok(())
    }

    /// The bridge's key prefix, endpoints and rates; the boxes' node kinds.
    fn check_bridge(&self, c: &Check) -> Result<(), ConfigError> {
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
            if let Some(e) = eps
                .iter()
                .find(|e| !e.starts_with("tcp/") && !e.starts_with("tls/"))
            {
                return Err(c.fail(
                    k,
                    format!("{e:?}: this build speaks tcp/HOST:PORT and tls/HOST:PORT only"),
                ));
            }
            // TLS needs its files, which live in the Zenoh configuration file.
            if let Some(e) = eps.iter().find(|e| e.starts_with("tls/"))
                && b.zenoh_config.is_none()
            {
                return Err(c.fail(
                    k,
                    format!(
                        "{e:?}: TLS needs bridge.zenoh_config naming the CA and this bridge's certificate (config/zenoh/bridge.example.json5)"
                    ),
                ));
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
        Ok(())
    }

    /// The site and the mount: working area, park, epoch, slews, guide rates.
    fn check_mount(&self, c: &Check) -> Result<(), ConfigError> {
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
        for r in m.guide_rate_sidereal {
            if !(r.is_finite() && r > 0.0 && r <= 4.0) {
                return Err(c.fail(
                    "mount.guide_rate_sidereal",
                    format!("{r} is not a guide rate: 0 < rate ≤ 4 × sidereal"),
                ));
            }
        }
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
        Ok(())
    }

    /// The simulated plant.
    fn check_simulation(&self, c: &Check) -> Result<(), ConfigError> {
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
        c.non_negative(
            "simulation.plate_solve_noise_arcsec",
            self.simulation.plate_solve_noise_arcsec,
        )?;
        self.simulation
            .pointing_errors
            .validate()
            .map_err(|e| c.fail("simulation.pointing_errors", e.to_string()))?;
        for (axis, m) in [
            ("ascension", &self.simulation.mechanics.ascension),
            ("declination", &self.simulation.mechanics.declination),
        ] {
            m.validate()
                .map_err(|e| c.fail(format!("simulation.mechanics.{axis}"), e.to_string()))?;
        }
        for (axis, a) in [
            ("ascension", &self.axis.ascension),
            ("declination", &self.axis.declination),
        ] {
            a.friction_compensation
                .validate()
                .map_err(|e| c.fail(format!("axis.{axis}.friction_compensation"), e.to_string()))?;
        }
        if self.simulation.plate_solve_noise_arcsec > 60.0 {
            return Err(c.fail(
                "simulation.plate_solve_noise_arcsec",
                "at most 60″ (a plate solve is better than an arcminute)",
            ));
        }
        Ok(())
    }

    /// The paper's test scenarios.
    fn check_scenario(&self, c: &Check) -> Result<(), ConfigError> {
        let s = &self.scenario;
        c.positive("scenario.velocity_duration_s", s.velocity_duration_s)?;
        c.positive("scenario.position_duration_s", s.position_duration_s)?;
        c.finite("scenario.load_hz", s.load_hz)?;
        c.finite("scenario.sidereal_rate_deg_s", s.sidereal_rate_deg_s)?;
        c.positive("scenario.sidereal_duration_s", s.sidereal_duration_s)?;
        c.non_negative("scenario.sidereal_settle_s", s.sidereal_settle_s)?;
        if s.sidereal_settle_s >= s.sidereal_duration_s {
            return Err(c.fail(
                "scenario.sidereal_settle_s",
                "must be shorter than scenario.sidereal_duration_s",
            ));
        }
        Ok(())
    }

    /// The bus (interface, bitrate, plant link, timing, node ids) and the boxes' hardware.
    fn check_bus(&self, c: &Check) -> Result<(), ConfigError> {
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
        Ok(())
    }
}
