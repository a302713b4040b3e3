//! The cycle planner: each SYNC, what the axes should do — hold, slew, settle, track, move —
//! and the estimate of where the tube points that the mount reports.

use super::*;

impl MountCoordinator {
    /// One cycle at time `t`: the setpoints to send, if any.
    /// One cycle at time `t`: the setpoints to send, if any; and the estimate of where the
    /// axes are for what the mount reports (see [`Self::pointing_at`]).
    pub fn step(&mut self, t: f64) -> Option<AxisSetpoints> {
        let sp = self.plan_cycle(t);
        self.estimate(t, sp);
        sp
    }

    pub(super) fn hold(&mut self, t: f64, hold: [f64; 2]) -> Option<AxisSetpoints> {
        // Refresh once a second; the controllers keep their last setpoint meanwhile.
        if t - self.last_hold_sent >= 1.0 {
            self.last_hold_sent = t;
            Some(hold.map(AxisSetpoint::Position))
        } else {
            None
        }
    }

    /// The cycle's position reference to the axis reckoning (`reckoning.rs`): what the
    /// axes follow while tracking or holding still; none on slews and manual moves.
    pub(super) fn estimate(&mut self, t: f64, sp: Option<AxisSetpoints>) {
        let reference = match (self.activity, sp.map(|s| s.map(AxisSetpoint::position))) {
            (Activity::Tracking, Some([Some(a), Some(b)])) => Some([a, b]),
            (Activity::Stopped { hold }, _) if !self.moves.engaged() => Some(hold),
            (Activity::Slewing { .. }, _) => self.settle_goal,
            _ => None,
        };
        self.axes.update(t, reference);
        self.check_arrival(t);
    }

    /// After a slew, until the position the mount reports is on the target (or hold pose) and
    /// stays there for `ARRIVE_CYCLES`: the slew is not over for clients (ASCOM's Slewing),
    /// though the position loops already have the axes. Gives up after `ARRIVE_MAX_S`, saying so.
    fn check_arrival(&mut self, t: f64) {
        let Some(a) = self.arriving else {
            return;
        };
        let goal = match self.activity {
            Activity::Tracking => self.target_hadec(t).ok(),
            Activity::Stopped { hold } => {
                let (h, d, _) = self.sky_of(self.setup.frame.axes(hold)).to_hadec();
                Some((h, d))
            }
            _ => {
                self.arriving = None;
                return;
            }
        };
        let reported = self.axes.estimate().map(|e| {
            let (h, d, _) = self.sky_of(self.setup.frame.axes(e)).to_hadec();
            (h, d)
        });
        let off = match (goal, reported) {
            (Some(g), Some(r)) => separation_arcsec(g, r),
            _ => f64::INFINITY,
        };
        self.arriving = a.cycle(t, off);
    }

    pub(super) fn plan_cycle(&mut self, t: f64) -> Option<AxisSetpoints> {
        self.advance(t);
        self.settle_goal = None;
        // A faulted axis refuses setpoints; stop planning motion it cannot follow.
        let moving = matches!(self.activity, Activity::Slewing { .. } | Activity::Tracking)
            || self.moves.active();
        if moving && let Err(e) = self.ready() {
            self.refusal = RefusalCode::NotReady;
            self.reason = e;
            self.stop_here();
            return None;
        }
        match self.activity {
            Activity::Parked => self.plan_parked(),
            Activity::Manual => None,
            Activity::Stopped { hold } => self.plan_stopped(t, hold),
            Activity::Slewing {
                slew, start, then, ..
            } => self.plan_slewing(t, slew, start, then),
            Activity::Tracking => self.plan_tracking(t),
        }
    }

    /// Parked.
    fn plan_parked(&mut self) -> Option<AxisSetpoints> {
        // After a park slew: one position setpoint to the park pose, which the
        // controllers then hold (they take no other setpoint while the mount is
        // parked). At power-up the axes stand at park already.
        let hold = self.setup.frame.loop_positions(self.park_axes());
        if self.park_hold && self.ready().is_ok() {
            self.park_hold = false;
            Some(hold.map(AxisSetpoint::Position))
        } else {
            None
        }
    }

    /// Stopped, holding `hold` (loop positions), or moved from there by hand.
    fn plan_stopped(&mut self, t: f64, hold: [f64; 2]) -> Option<AxisSetpoints> {
        self.following_error_arcsec = 0.0;
        if self.moves.engaged() {
            let axes = self.moved(self.setup.frame.axes(hold));
            let sp = self.setpoints_for(axes, [0.0; 2]);
            self.settle_moves(t, axes);
            return Some(sp);
        }
        if self.ready().is_ok() {
            self.hold(t, hold)
        } else {
            None
        }
    }

    /// Slewing along `slew` since `start`, then settling on the goal and going on to `then`.
    fn plan_slewing(
        &mut self,
        t: f64,
        slew: Slew,
        start: f64,
        then: After,
    ) -> Option<AxisSetpoints> {
        let tau = t - start;
        self.time_to_target_s = (slew.duration() - tau).max(0.0);
        if tau >= slew.duration() && tau < slew.duration() + SETTLE_MAX_S {
            // Settle on the goal (the target as it moves now, or park).
            let goal = match then {
                After::Park => Some((self.settings.park(), [0.0, 0.0])),
                After::Stop => Some((slew.at(slew.duration()).0, [0.0, 0.0])),
                After::Track => {
                    let side = self.side.unwrap_or(PierSide::East);
                    self.target_hadec(t).ok().map(|(ha, dec)| {
                        (
                            self.through_model(AxisAngles::from_hadec(ha, dec, side)),
                            [self.sky.ra_rate() / 3600.0, 0.0],
                        )
                    })
                }
            };
            if let (Some((goal, vff)), Some(m)) = (goal, self.measured_axes()) {
                let g = self.setup.frame.loop_positions(goal);
                let mm = self.setup.frame.loop_positions(m);
                let err = [g[0] - mm[0], g[1] - mm[1]];
                // The reckoning smooths against the goal from the settle on, so the position
                // reported as the slew ends has settled with it.
                self.settle_goal = Some(g);
                if err[0].abs() > SETTLE_TOL_DEG || err[1].abs() > SETTLE_TOL_DEG {
                    self.settled_cycles = 0;
                } else {
                    self.settled_cycles += 1;
                }
                if self.settled_cycles < SETTLE_CYCLES {
                    let lim = self.setup.slew_velocity_deg_s;
                    return Some([0, 1].map(|k| {
                        AxisSetpoint::Velocity((vff[k] + SLEW_KP * err[k]).clamp(-lim, lim))
                    }));
                }
            }
        }
        if tau >= slew.duration() {
            match then {
                After::Park => {
                    self.activity = Activity::Parked;
                    self.park_hold = true;
                    self.side = None;
                    self.last_hold_sent = f64::NEG_INFINITY;
                    return self.plan_cycle(t);
                }
                After::Stop => {
                    let (end, _) = slew.at(slew.duration());
                    let hold = self.setup.frame.loop_positions(end);
                    self.activity = Activity::Stopped { hold };
                    self.last_hold_sent = f64::NEG_INFINITY;
                    self.arriving = Some(Arrival::since(t));
                    return self.plan_cycle(t);
                }
                After::Track if self.sky.mode() == TrackMode::Off => {
                    let (end, _) = slew.at(slew.duration());
                    let hold = self.setup.frame.loop_positions(end);
                    self.activity = Activity::Stopped { hold };
                    self.last_hold_sent = f64::NEG_INFINITY;
                    self.arriving = Some(Arrival::since(t));
                    return self.plan_cycle(t);
                }
                After::Track => {
                    self.activity = Activity::Tracking;
                    self.arriving = Some(Arrival::since(t));
                    return self.plan_cycle(t);
                }
            }
        }
        let (p, v) = slew.at(tau);
        let p = self.setup.frame.loop_positions(p);
        let lim = 1.25 * self.setup.slew_velocity_deg_s;
        let measured = self.axes.measured();
        Some([0, 1].map(|k| {
            let m = measured[k].unwrap_or(p[k]);
            AxisSetpoint::Velocity((v[k] + SLEW_KP * (p[k] - m)).clamp(-lim, lim))
        }))
    }

    /// Tracking the target (and the meridian flip when it comes), or moved off it by hand.
    fn plan_tracking(&mut self, t: f64) -> Option<AxisSetpoints> {
        let (ha, dec) = match self.target_hadec(t) {
            Ok(v) => v,
            Err(e) => {
                self.refusal = RefusalCode::TargetLost;
                self.reason = e;
                self.stop_here();
                return None;
            }
        };
        let side = self.side.unwrap_or(PierSide::East);
        let manual = self.moves.engaged();
        if side == PierSide::West
            && !manual
            && self.setup.area.pier_side_for(ha, Some(side)) == PierSide::East
        {
            // Past the flip limit: slew over to pier side East and carry on.
            match self.plan_to_target(t, Some(PierSide::East)) {
                Ok((slew, s)) => {
                    tracing::info!(ha, seconds = slew.duration(), "meridian flip");
                    self.side = Some(s);
                    self.report.flips += 1;
                    self.start_slew(slew, t, After::Track, true);
                    return self.plan_cycle(t);
                }
                Err((_, reason)) => {
                    self.target_lost(format!("meridian flip impossible: {reason}"));
                    return None;
                }
            }
        }
        let unmoved = self.through_model(AxisAngles::from_hadec(ha, dec, side));
        let axes = if manual { self.moved(unmoved) } else { unmoved };
        if let Err(e) = self.setup.area.check_target(axes) {
            // Tracking from below the horizon limit (at home) goes on while the tube does not
            // get lower than where it started.
            let floor = self
                .track_floor_alt
                .filter(|_| e.code == Refusal::BelowHorizon);
            if !floor.is_some_and(|f| self.setup.area.altaz(axes).0 >= f) {
                self.target_lost(e.reason);
                return None;
            }
        }
        if let Some(m) = self.measured_axes() {
            let (mh, md, _) = self.sky_of(m).to_hadec();
            let (th, td, _) = self.sky_of(axes).to_hadec();
            self.following_error_arcsec = separation_arcsec((th, td), (mh, md));
        }
        self.time_to_target_s = 0.0;
        // Feed-forward: how the target alone moves the axes (sidereal, custom rates and
        // offsets, guide pulses), over the next period.
        let dt = self.setup.period_s;
        let vff = match self.target_hadec(t + dt) {
            Ok((h, d)) => {
                let later = self.through_model(AxisAngles::from_hadec(h, d, side));
                [
                    torus_control::kinematics::wrap180(later.ra_deg - unmoved.ra_deg) / dt,
                    torus_control::kinematics::wrap180(later.dec_deg - unmoved.dec_deg) / dt,
                ]
            }
            Err(_) => [0.0; 2],
        };
        if !manual {
            let p = self.setup.frame.loop_positions(axes);
            return Some([0, 1].map(|k| AxisSetpoint::Ramp {
                position: p[k],
                rate: vff[k],
            }));
        }
        let sp = self.setpoints_for(axes, vff);
        self.settle_moves(t, axes);
        Some(sp)
    }

    pub(super) fn target_lost(&mut self, reason: String) {
        tracing::warn!("tracking stopped: {reason}");
        self.refusal = RefusalCode::TargetLost;
        self.reason = reason;
        self.report.targets_lost += 1;
        self.stop_here();
    }
}
