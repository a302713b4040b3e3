//! Slews (to a place, an alt/az, park, home), guide pulses and manual motion: the commands
//! that move the tube, and how manual motion becomes setpoints.

use super::*;

impl MountCoordinator {
    /// Plan a slew from where the axes are to the target as it will be on arrival.
    pub(super) fn plan_to_target(
        &mut self,
        t: f64,
        keep_side: Option<PierSide>,
    ) -> Result<(Slew, PierSide), (RefusalCode, String)> {
        let from = self
            .measured_axes()
            .ok_or((RefusalCode::NotReady, "no telemetry".to_string()))?;
        let (v, a) = (
            self.setup.slew_velocity_deg_s,
            self.setup.slew_acceleration_deg_s2,
        );
        let mut arrive = t;
        let mut plan = None;
        // The target moves during the slew: aim at where it will be (two refinements suffice).
        for _ in 0..3 {
            let (ha, dec) = self
                .target_hadec(arrive)
                .map_err(|e| (RefusalCode::InvalidTarget, e))?;
            let (to, side) = match keep_side {
                Some(s) => {
                    let to = AxisAngles::from_hadec(ha, dec, s);
                    self.setup
                        .area
                        .check_target(to)
                        .map_err(|e| (Self::code_of(e.code), e.reason))?;
                    (to, s)
                }
                None => self
                    .setup
                    .area
                    .pose_for(ha, dec, None)
                    .map_err(|e| (Self::code_of(e.code), e.reason))?,
            };
            // Where the axes must go for the tube to see it (the pointing model).
            let to = self.through_model(to);
            let slew = Slew::new(from, to, v, a);
            arrive = t + slew.duration();
            plan = Some((slew, side));
        }
        let (slew, side) = plan.ok_or((RefusalCode::InvalidTarget, "no plan".to_string()))?;
        let (to, _) = slew.at(slew.duration());
        self.setup.area.check_path(from, to).map_err(|e| {
            (
                Self::code_of(e.code),
                format!("the slew path is blocked: {}", e.reason),
            )
        })?;
        // Still reachable once there (it may set during a long slew).
        self.setup
            .area
            .check_target(to)
            .map_err(|e| (Self::code_of(e.code), e.reason))?;
        Ok((slew, side))
    }

    /// The pier side a GOTO to `star` starting at `t` would use, or why it cannot go there.
    pub(super) fn destination(&mut self, t: f64, star: &Star) -> Result<PierSide, String> {
        if let Err(e) = star.validate() {
            self.refuse(RefusalCode::InvalidTarget, e.to_string())?;
        }
        let Some(utc) = self.utc_at(t) else {
            self.refuse(RefusalCode::NotReady, "no time reference yet".into())?;
            return Err(String::new());
        };
        let (ha, dec) = match astro::observed_hadec(self.settings.site(), utc, star) {
            Ok(v) => v,
            Err(e) => {
                self.refuse(RefusalCode::InvalidTarget, e.to_string())?;
                return Err(String::new());
            }
        };
        match self.setup.area.pose_for(ha, dec, None) {
            Ok((_, side)) => Ok(side),
            Err(e) => {
                let code = Self::code_of(e.code);
                self.refuse(code, e.reason)?;
                Err(String::new())
            }
        }
    }

    /// Park and home: a slew to a fixed pose (`path` names it in the refusal), when the axes
    /// are ready and the way there is clear.
    pub(super) fn slew_to_pose(
        &mut self,
        t: f64,
        pose: AxisAngles,
        path: &str,
        then: After,
    ) -> Result<(), String> {
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        let Some(from) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        if let Err(e) = self.setup.area.check_path(from, pose) {
            return self.refuse(
                Self::code_of(e.code),
                format!("the path {path} is blocked: {}", e.reason),
            );
        }
        let slew = Slew::new(
            from,
            pose,
            self.setup.slew_velocity_deg_s,
            self.setup.slew_acceleration_deg_s2,
        );
        self.clear_motion();
        self.start_slew(slew, t, then, false);
        Ok(())
    }

    /// Every slew starts here: the settle count starts afresh with it.
    pub(super) fn start_slew(&mut self, slew: Slew, t: f64, then: After, flip: bool) {
        self.settled_cycles = 0;
        self.track_armed = false;
        self.track_floor_alt = None;
        self.arriving = None;
        self.activity = Activity::Slewing {
            slew,
            start: t,
            then,
            flip,
        };
        self.time_to_target_s = slew.duration();
    }

    pub(super) fn goto_altaz(&mut self, t: f64, alt: f64, az: f64) -> Result<(), String> {
        if !((0.0..=90.0).contains(&alt) && (0.0..360.0).contains(&az)) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("alt {alt}°, az {az}°: altitude is 0..=90°, azimuth 0 ≤ az < 360°"),
            );
        }
        if self.activity == Activity::Parked {
            return self.refuse_parked();
        }
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        let (ha, dec) = self.setup.area.hadec_of_altaz(alt, az);
        let previous = (self.sky.get(), self.guiding, self.moves);
        self.clear_motion();
        self.sky.set(Some(Target::Fixed { ha, dec }));
        match self.plan_to_target(t, None) {
            Ok((slew, side)) => {
                self.side = Some(side);
                tracing::info!(alt, az, seconds = slew.duration(), "slewing to alt/az");
                self.start_slew(slew, t, After::Stop, false);
                Ok(())
            }
            Err((code, reason)) => {
                let target;
                (target, self.guiding, self.moves) = previous;
                self.sky.set(target);
                self.refuse(code, reason)
            }
        }
    }

    pub(super) fn guide(
        &mut self,
        t: f64,
        direction: GuideDirection,
        ms: u32,
    ) -> Result<(), String> {
        if !(1..=MAX_GUIDE_MS).contains(&ms) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("a guide pulse lasts 1..={MAX_GUIDE_MS} ms, not {ms}"),
            );
        }
        match self.activity {
            Activity::Parked => {
                return self.refuse_parked();
            }
            Activity::Slewing { .. } => {
                return self.refuse(
                    RefusalCode::Busy,
                    "the mount is slewing: guide once it tracks".into(),
                );
            }
            Activity::Tracking => {}
            _ => {
                return self.refuse(
                    RefusalCode::NotTracking,
                    "guiding needs the mount tracking: start tracking first".into(),
                );
            }
        }
        let rates = self.settings.guide_rates();
        self.guiding.pulse(t, direction, ms, rates);
        Ok(())
    }

    pub(super) fn move_axis(&mut self, axis: usize, rate: f64) -> Result<(), String> {
        let (lo, hi) = self.move_rates();
        if axis > 1 {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("axis {axis}: the mount has axes 0 (ascension) and 1 (declination)"),
            );
        }
        if !(rate == 0.0 || (rate.is_finite() && (lo..=hi).contains(&rate.abs()))) {
            return self.refuse(
                RefusalCode::BadRequest,
                format!("a manual rate is 0 (stop) or {lo:.5}..={hi} deg/s either way, not {rate}"),
            );
        }
        if rate == 0.0 {
            self.moves.ask(axis, 0.0);
            return Ok(());
        }
        match self.activity {
            Activity::Parked => {
                return self.refuse_parked();
            }
            Activity::Slewing { .. } => {
                return self.refuse(
                    RefusalCode::Busy,
                    "the mount is slewing: stop it first, or wait".into(),
                );
            }
            // A telescope command takes the axes back from direct setpoints.
            Activity::Manual => self.stop_here(),
            _ => {}
        }
        if let Err(e) = self.ready() {
            return self.refuse(RefusalCode::NotReady, e);
        }
        let Some(here) = self.measured_axes() else {
            return self.refuse(RefusalCode::NotReady, "no telemetry".into());
        };
        let mut probe = here;
        let step = self.move_signs()[axis] * rate * MOVE_LOOKAHEAD_S;
        if axis == 0 {
            probe.ra_deg += step;
        } else {
            probe.dec_deg += step;
        }
        if let Err(e) = self.setup.area.check_move(here, probe) {
            let name = ["ascension", "declination"][axis];
            return self.refuse(
                Self::code_of(e.code),
                format!("the {name} axis cannot move that way: {}", e.reason),
            );
        }
        self.moves.ask(axis, rate);
        Ok(())
    }

    /// `base` moved by manual motion; an axis about to leave the working area is stopped (it
    /// decelerates) with the reason.
    pub(super) fn moved(&mut self, base: AxisAngles) -> AxisAngles {
        // Sky directions to axis directions: RA grows as the RA axis angle falls (it follows
        // the hour angle); on pier side West the Dec axis angle is 180° − Dec.
        let sign = self.move_signs();
        let pose = |o: [f64; 2]| AxisAngles {
            ra_deg: base.ra_deg + sign[0] * o[0],
            dec_deg: base.dec_deg + sign[1] * o[1],
        };
        let offsets = self.moves.offsets();
        for k in 0..2 {
            let a = self.setup.slew_acceleration_deg_s2;
            let Some(ahead) = self.moves.reach(k, a, MOVE_LOOKAHEAD_S) else {
                continue;
            };
            let mut probe = offsets;
            probe[k] += ahead;
            if let Err(e) = self.setup.area.check_move(pose(offsets), pose(probe)) {
                let axis = ["ascension", "declination"][k];
                let reason = format!(
                    "manual motion of the {axis} axis stopped at the edge of the working area: {}",
                    e.reason
                );
                tracing::warn!("{reason}");
                self.refusal = Self::code_of(e.code);
                self.reason = reason;
                self.moves.ask(k, 0.0);
            }
        }
        pose(offsets)
    }

    /// Axis angle per unit of manual motion (positive = RA or Dec increasing).
    pub(super) fn move_signs(&self) -> [f64; 2] {
        let dec = match self.side {
            Some(PierSide::West) => -1.0,
            _ => 1.0,
        };
        [-1.0, dec]
    }

    /// Setpoints for `axes` (where the axes should be now) with `vff` the feed-forward
    /// velocity of the unmoved target, deg/s: velocity setpoints with position feedback on an
    /// axis in manual motion; on the others a ramp at `vff` (a hold where it is 0).
    pub(super) fn setpoints_for(&mut self, axes: AxisAngles, vff: [f64; 2]) -> AxisSetpoints {
        let p = self.setup.frame.loop_positions(axes);
        let lim = 1.25 * self.setup.slew_velocity_deg_s;
        let max_rest = (SETTLE_MAX_S / self.setup.period_s) as u32;
        let mut out = [0, 1].map(|k| match vff[k] {
            0.0 => AxisSetpoint::Position(p[k]),
            rate => AxisSetpoint::Ramp {
                position: p[k],
                rate,
            },
        });
        let signs = self.move_signs();
        for k in 0..2 {
            if self.moves.axis_active(k) {
                let m = self.axes.measured()[k].unwrap_or(p[k]);
                self.moves
                    .rest_cycle(k, (p[k] - m).abs() <= SETTLE_TOL_DEG, max_rest);
                let rate = signs[k] * self.moves.rate(k);
                out[k] =
                    AxisSetpoint::Velocity((vff[k] + rate + SLEW_KP * (p[k] - m)).clamp(-lim, lim));
            }
        }
        out
    }

    /// Manual motion has come to rest with the axes moved: what they point at now becomes the
    /// target (tracked from here) or the hold position.
    pub(super) fn settle_moves(&mut self, t: f64, axes: AxisAngles) {
        if !self.moves.came_to_rest_moved() {
            return;
        }
        self.moves = ManualMotion::default();
        match self.activity {
            Activity::Tracking => {
                let (ha, dec, side) = self.sky_of(axes).to_hadec();
                self.guiding.anchored(t);
                self.sky.set(Some(Target::Here { ha, dec, since: t }));
                self.side = Some(side);
            }
            Activity::Stopped { .. } => {
                self.activity = Activity::Stopped {
                    hold: self.setup.frame.loop_positions(axes),
                };
                self.last_hold_sent = f64::NEG_INFINITY;
            }
            _ => {}
        }
    }
}
