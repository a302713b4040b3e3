//! Guide pulses: each moves the target at the guide rate for its duration, on top of tracking.
//! Pure bookkeeping over an explicit time; the coordinator decides when a pulse is allowed.

use torus_protocol::can::GuideDirection;

/// A guide pulse on one axis: the target moves at `rate` ″/s (RA: ″ of RA) from `start` to
/// `end`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pulse {
    rate: f64,
    start: f64,
    end: f64,
}

impl Pulse {
    /// How far the pulse has moved the target by `t`, ″.
    fn moved_by(&self, t: f64) -> f64 {
        self.rate * (t.min(self.end) - self.start).max(0.0)
    }
}

/// Pulses in progress per axis (0 RA, 1 Dec), and what finished pulses added to the target
/// (″: RA, Dec) since it was last anchored.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(super) struct Guiding {
    pulses: [Option<Pulse>; 2],
    guided: [f64; 2],
}

impl Guiding {
    /// Start a pulse of `ms` towards `direction` at `t`, at `rates` ″/s (RA, Dec). A new
    /// pulse on an axis replaces the one in progress, which counts up to now.
    pub(super) fn pulse(&mut self, t: f64, direction: GuideDirection, ms: u32, rates: [f64; 2]) {
        let (k, sign) = match direction {
            GuideDirection::North => (1, 1.0),
            GuideDirection::South => (1, -1.0),
            GuideDirection::East => (0, 1.0),
            GuideDirection::West => (0, -1.0),
        };
        if let Some(p) = self.pulses[k] {
            self.guided[k] += p.moved_by(t);
        }
        self.pulses[k] = Some(Pulse {
            rate: sign * rates[k],
            start: t,
            end: t + f64::from(ms) / 1000.0,
        });
    }

    /// What guiding has added to the target by `t`, ″ (RA, Dec).
    pub(super) fn offset(&self, t: f64) -> [f64; 2] {
        let mut g = self.guided;
        for (k, p) in self.pulses.iter().enumerate() {
            if let Some(p) = p {
                g[k] += p.moved_by(t);
            }
        }
        g
    }

    /// Bits 0–3: a pulse north, south, east, west in progress.
    pub(super) fn bits(&self) -> u8 {
        let bit = |k: usize, pos: u8, neg: u8| match self.pulses[k] {
            Some(p) if p.rate >= 0.0 => pos,
            Some(_) => neg,
            None => 0,
        };
        bit(1, 1, 2) | bit(0, 4, 8)
    }

    /// Time left of each axis' pulse at `t`, s.
    pub(super) fn left(&self, t: f64) -> [f64; 2] {
        self.pulses.map(|p| p.map_or(0.0, |p| (p.end - t).max(0.0)))
    }

    /// A new anchor taken at `t` already includes the guiding so far: pulses in progress go
    /// on from there.
    pub(super) fn anchored(&mut self, t: f64) {
        self.guided = [0.0; 2];
        for p in self.pulses.iter_mut().flatten() {
            p.start = t.min(p.end);
        }
    }

    /// Finish the pulses that are over by `t`.
    pub(super) fn advance(&mut self, t: f64) {
        for k in 0..2 {
            if let Some(p) = self.pulses[k]
                && t >= p.end
            {
                self.guided[k] += p.moved_by(t);
                self.pulses[k] = None;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATES: [f64; 2] = [7.5, 7.0];

    #[test]
    fn a_pulse_moves_the_target_at_the_guide_rate_for_its_duration() {
        let mut g = Guiding::default();
        g.pulse(10.0, GuideDirection::East, 2000, RATES);
        assert_eq!(g.bits(), 4);
        assert_eq!(g.offset(11.0), [7.5, 0.0]);
        assert_eq!(g.left(11.5), [0.5, 0.0]);
        g.advance(12.5);
        assert_eq!(g.bits(), 0, "over");
        assert_eq!(g.offset(20.0), [15.0, 0.0], "kept after the pulse");
    }

    #[test]
    fn directions_have_their_axis_and_sign() {
        for (d, bits, offset) in [
            (GuideDirection::North, 1, [0.0, 7.0]),
            (GuideDirection::South, 2, [0.0, -7.0]),
            (GuideDirection::East, 4, [7.5, 0.0]),
            (GuideDirection::West, 8, [-7.5, 0.0]),
        ] {
            let mut g = Guiding::default();
            g.pulse(0.0, d, 1000, RATES);
            assert_eq!((g.bits(), g.offset(5.0)), (bits, offset), "{d:?}");
        }
    }

    #[test]
    fn a_new_pulse_replaces_the_one_in_progress_which_counts_up_to_then() {
        let mut g = Guiding::default();
        g.pulse(0.0, GuideDirection::North, 4000, RATES);
        g.pulse(1.0, GuideDirection::South, 1000, RATES);
        assert_eq!(g.offset(10.0), [0.0, 0.0], "+7 then −7");
        assert_eq!(g.bits(), 2);
    }

    #[test]
    fn an_anchor_keeps_what_guiding_did_and_pulses_go_on_from_it() {
        let mut g = Guiding::default();
        g.pulse(0.0, GuideDirection::West, 2000, RATES);
        g.anchored(1.0);
        assert_eq!(g.offset(1.0), [0.0, 0.0], "the anchor has the first second");
        assert_eq!(g.offset(3.0), [-7.5, 0.0], "the second second on top");
        // The RA pulse ends; one on Dec starts.
        g.advance(3.0);
        g.pulse(3.0, GuideDirection::North, 1000, RATES);
        assert_eq!(g.bits(), 1);
        assert_eq!(g.offset(3.0), [-7.5, 0.0], "the finished pulse is kept");
        assert_eq!(g.left(3.25), [0.0, 0.75]);
    }
}
