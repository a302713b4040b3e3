//! Every node's timing, from its `NodeTiming` / `NodeTimingTail` frames (each node sends one a
//! heartbeat, in turn): kept per node and published on `{prefix}/node/{name}/timing` at most
//! once a second per node, and in the `config/status` document.

use std::collections::BTreeMap;
use std::time::Duration;
use torus_protocol::documents::NodeTiming;

use torus_protocol::Message;
use torus_protocol::can::TimingMetric;
use torus_protocol::remote::{NodeTimingMsg, TimingFiguresMsg, VERSION};

/// The least time between two publications of one node's timing.
pub const TIMING_EVERY: Duration = Duration::from_secs(1);

#[derive(Debug, Clone, Default)]
struct NodeView {
    figures: [TimingFiguresMsg; 3],
    /// Something new since the last publication.
    changed: bool,
    published: Option<Duration>,
}

/// What the bridge knows of each node's timing.
#[derive(Debug, Default)]
pub struct NodeTimings {
    nodes: BTreeMap<u8, NodeView>,
}

impl NodeTimings {
    /// Take in a timing frame (any other message is ignored).
    pub fn on_frame(&mut self, m: &Message) {
        let (node, metric) = match *m {
            Message::NodeTiming { node, metric, .. }
            | Message::NodeTimingTail { node, metric, .. } => (node, metric),
            _ => return,
        };
        let v = self.nodes.entry(node).or_default();
        let f = &mut v.figures[metric as usize];
        f.measured = true;
        match *m {
            Message::NodeTiming {
                p50_us,
                p99_us,
                p999_us,
                ..
            } => {
                f.p50_us = p50_us;
                f.p99_us = p99_us;
                f.p999_us = p999_us;
            }
            Message::NodeTimingTail {
                p9999_us,
                max_us,
                over_budget,
                ..
            } => {
                f.p9999_us = p9999_us;
                f.max_us = max_us;
                f.over_budget = over_budget;
            }
            _ => {}
        }
        v.changed = true;
    }

    /// The nodes whose timing is due for publication at `now` (changed, and not published in
    /// the last [`TIMING_EVERY`]).
    pub fn due(&mut self, now: Duration, name: impl Fn(u8) -> String) -> Vec<NodeTimingMsg> {
        let mut out = Vec::new();
        for (node, v) in &mut self.nodes {
            let recent = v
                .published
                .is_some_and(|t| now.saturating_sub(t) < TIMING_EVERY);
            if !v.changed || recent {
                continue;
            }
            v.changed = false;
            v.published = Some(now);
            out.push(message(*node, name(*node), &v.figures));
        }
        out
    }

    /// One node's timing as the status document shows it (`None` before its first frame).
    pub fn document(&self, node: u8) -> Option<NodeTiming> {
        let v = self.nodes.get(&node)?;
        let metric = |m: TimingMetric| v.figures[m as usize].figures();
        Some(NodeTiming {
            wake: metric(TimingMetric::Wake),
            run: metric(TimingMetric::Run),
            cycle: metric(TimingMetric::Cycle),
        })
    }
}

fn message(node: u8, name: String, f: &[TimingFiguresMsg; 3]) -> NodeTimingMsg {
    NodeTimingMsg {
        version: VERSION,
        node,
        name,
        wake: f[TimingMetric::Wake as usize],
        run: f[TimingMetric::Run as usize],
        cycle: f[TimingMetric::Cycle as usize],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    impl NodeTimings {
        fn due_named(&mut self, now: Duration) -> Vec<NodeTimingMsg> {
            self.due(now, |n| format!("node{n}"))
        }
    }

    #[test]
    fn frames_make_one_publication_a_second_per_node() {
        let mut t = NodeTimings::default();
        let s = Duration::from_secs;
        assert!(t.due_named(s(0)).is_empty());
        t.on_frame(&Message::NodeTiming {
            node: 3,
            metric: TimingMetric::Cycle,
            p50_us: 60,
            p99_us: 180,
            p999_us: 400,
        });
        t.on_frame(&Message::NodeTimingTail {
            node: 3,
            metric: TimingMetric::Cycle,
            p9999_us: 900,
            max_us: 2_900,
            over_budget: 2,
        });
        let first = t.due_named(s(1));
        assert_eq!(first.len(), 1);
        let m = &first[0];
        assert_eq!(
            (m.node, m.cycle.p99_us, m.cycle.max_us, m.cycle.over_budget),
            (3, 180, 2_900, 2)
        );
        assert!(m.cycle.measured && !m.wake.measured);
        // A new frame half a second later waits for the second to pass.
        t.on_frame(&Message::NodeTiming {
            node: 3,
            metric: TimingMetric::Wake,
            p50_us: 20,
            p99_us: 90,
            p999_us: 300,
        });
        assert!(t.due_named(Duration::from_millis(1_500)).is_empty());
        assert_eq!(t.due_named(s(2)).len(), 1);
        assert!(
            t.due_named(s(5)).is_empty(),
            "nothing new, nothing published"
        );
        let doc = t.document(3).expect("heard");
        assert_eq!(doc.cycle.map(|c| c.max_us), Some(2_900));
        assert!(doc.run.is_none());
    }
}
