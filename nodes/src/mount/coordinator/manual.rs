//! Manual motion (a hand paddle, ASCOM's MoveAxis): each axis ramps at the slew acceleration
//! to the rate asked, on top of the target or the hold position, and once at rest stays on the
//! velocity loop until it has settled on the new place. Pure bookkeeping over explicit time
//! steps; the coordinator checks the working area and turns it into setpoints.

use super::SETTLE_CYCLES;

/// Manual motion of one axis: the rate asked for, the rate reached, and the angle moved so
/// far (deg, deg/s); `settled` cycles within one count and `rest` cycles since it stopped.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct AxisMove {
    want: f64,
    rate: f64,
    offset: f64,
    settled: u32,
    rest: u32,
}

impl AxisMove {
    fn active(&self) -> bool {
        self.want != 0.0 || self.rate != 0.0 || (self.offset != 0.0 && self.settled < SETTLE_CYCLES)
    }
}

/// Both axes' manual motion (0 RA, 1 Dec).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct ManualMotion {
    axes: [AxisMove; 2],
}

impl ManualMotion {
    /// Move `axis` at `rate` deg/s (0: decelerate to a stop).
    pub(super) fn ask(&mut self, axis: usize, rate: f64) {
        self.axes[axis].want = rate;
    }

    /// Some axis moves, or has not yet settled where it stopped.
    pub(super) fn active(&self) -> bool {
        self.axes.iter().any(AxisMove::active)
    }

    pub(super) fn axis_active(&self, axis: usize) -> bool {
        self.axes[axis].active()
    }

    /// Active, or moved away from the target or hold position (until that is taken over).
    pub(super) fn engaged(&self) -> bool {
        self.axes.iter().any(|m| m.active() || m.offset != 0.0)
    }

    /// At rest and settled with the axes moved: the new place should be taken over.
    pub(super) fn came_to_rest_moved(&self) -> bool {
        !self.active() && self.axes.iter().any(|m| m.offset != 0.0)
    }

    /// Bit 0: the RA axis moves, bit 1: the Dec axis.
    pub(super) fn bits(&self) -> u8 {
        u8::from(self.axes[0].active()) | u8::from(self.axes[1].active()) << 1
    }

    /// The angles moved so far, deg.
    pub(super) fn offsets(&self) -> [f64; 2] {
        self.axes.map(|m| m.offset)
    }

    /// The rate reached on `axis`, deg/s.
    pub(super) fn rate(&self, axis: usize) -> f64 {
        self.axes[axis].rate
    }

    /// How far ahead of its offset `axis` may go before it can stop (its stopping distance at
    /// `accel` plus `lookahead_s` at the asked rate), deg; `None` when no motion is asked.
    pub(super) fn reach(&self, axis: usize, accel: f64, lookahead_s: f64) -> Option<f64> {
        let m = self.axes[axis];
        (m.want != 0.0).then(|| m.rate * m.rate.abs() / (2.0 * accel) + m.want * lookahead_s)
    }

    /// Ramp every active axis towards its asked rate over `dt` s at `accel` deg/s².
    pub(super) fn advance(&mut self, dt: f64, accel: f64) {
        for m in &mut self.axes {
            if m.active() {
                let dv = accel * dt;
                let before = m.rate;
                m.rate += (m.want - m.rate).clamp(-dv, dv);
                m.offset += 0.5 * (before + m.rate) * dt;
            }
        }
    }

    /// One cycle of an axis at rest: count it, and whether it is within the tolerance;
    /// after `max_rest` cycles it counts as settled whatever the error.
    pub(super) fn rest_cycle(&mut self, axis: usize, within_tolerance: bool, max_rest: u32) {
        let m = &mut self.axes[axis];
        if m.want != 0.0 || m.rate != 0.0 {
            return;
        }
        m.rest += 1;
        m.settled = if within_tolerance { m.settled + 1 } else { 0 };
        if m.rest > max_rest {
            m.settled = SETTLE_CYCLES;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ACCEL: f64 = 2.0;

    #[test]
    fn an_axis_ramps_to_the_rate_and_back_to_rest() {
        let mut m = ManualMotion::default();
        assert!(!m.active() && m.bits() == 0);
        m.ask(1, 1.0);
        assert_eq!(m.bits(), 2);
        m.advance(0.25, ACCEL);
        assert_eq!(m.rate(1), 0.5, "half way after a quarter second at 2°/s²");
        m.advance(0.25, ACCEL);
        m.advance(1.0, ACCEL);
        assert_eq!(m.rate(1), 1.0);
        // 0.25 s ramp (avg 0.25) + 0.25 s ramp (avg 0.75) + 1 s at 1°/s.
        assert!((m.offsets()[1] - (0.0625 + 0.1875 + 1.0)).abs() < 1e-12);
        m.ask(1, 0.0);
        m.advance(1.0, ACCEL);
        assert_eq!(m.rate(1), 0.0);
        assert!(m.active(), "not settled yet");
        assert!(m.engaged() && !m.came_to_rest_moved());
    }

    #[test]
    fn a_stopped_axis_settles_after_enough_cycles_within_one_count_or_gives_up() {
        let mut m = ManualMotion::default();
        m.ask(0, -0.5);
        m.advance(1.0, ACCEL);
        m.ask(0, 0.0);
        m.advance(1.0, ACCEL);
        for _ in 0..SETTLE_CYCLES {
            m.rest_cycle(0, true, 10_000);
        }
        assert!(!m.active() && m.came_to_rest_moved());
        let mut far = ManualMotion::default();
        far.ask(0, 0.5);
        far.advance(1.0, ACCEL);
        far.ask(0, 0.0);
        far.advance(1.0, ACCEL);
        for _ in 0..=20 {
            far.rest_cycle(0, false, 20);
        }
        assert!(!far.active(), "gave up waiting after max_rest");
    }

    #[test]
    fn reach_is_the_stopping_distance_plus_the_lookahead() {
        let mut m = ManualMotion::default();
        assert_eq!(m.reach(0, ACCEL, 0.5), None);
        m.ask(0, 1.0);
        m.advance(1.0, ACCEL);
        // At 1°/s: stopping 0.25°, lookahead 0.5 s × 1°/s.
        assert_eq!(m.reach(0, ACCEL, 0.5), Some(0.75));
    }
}
