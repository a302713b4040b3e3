//! What the dashboard shows, pure: axis samples, the telescope's status and the bridge's
//! status document in; one JSON frame out per display period, the same for every browser (it is
//! serialised once and sent to all).
//!
//! A frame carries the axis samples since the previous frame (all of the 100 Hz telemetry the
//! bridge publishes, so the plots lose nothing), the latest of everything else, and the recent
//! refusals with their reasons.

use std::collections::VecDeque;

use serde::Serialize;
use torus_control::rate::{DISPLAY_WINDOW_S, MOUNT_COUNT_DEG, WindowedRate};
use torus_protocol::can::{AxisState, PierSideCode, RefusalCode, SetpointMode, TrackMode};
use torus_protocol::documents::{ConfigDocument, NodeTiming, StatusDocument};
use torus_protocol::remote::{AxisStateMsg, TelescopeStatusMsg};

use crate::mount_client::is_slewing;

/// Refusals kept for the page.
const REFUSALS_KEPT: usize = 20;
/// Samples one frame may carry per axis (1 s at 100 Hz beyond a 10 Hz frame's ten): a browser
/// that falls behind is sent the newest.
const SAMPLES_PER_FRAME: usize = 200;

#[derive(Debug, Default, Clone, Serialize, PartialEq)]
pub struct Samples {
    /// The stack's time, s.
    pub t: Vec<f64>,
    pub position_deg: Vec<f64>,
    /// NaN outside position mode (the plot leaves a gap).
    pub setpoint_deg: Vec<Option<f64>>,
    /// Over a window: readable at tracking rates.
    pub rate_deg_s: Vec<Option<f64>>,
    pub command_khz: Vec<f64>,
    /// Setpoint − position in position mode, arcsec.
    pub error_arcsec: Vec<Option<f64>>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct AxisFrame {
    pub name: &'static str,
    pub state: &'static str,
    pub mode: &'static str,
    pub faults: String,
    pub position_deg: Option<f64>,
    pub rate_deg_s: Option<f64>,
    pub command_khz: Option<f64>,
    pub samples: Samples,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TelescopeFrame {
    pub state: &'static str,
    pub slewing: bool,
    pub tracking: bool,
    pub track_mode: &'static str,
    pub pier_side: &'static str,
    pub ra_h: Option<f64>,
    pub dec_deg: Option<f64>,
    pub alt_deg: f64,
    pub az_deg: f64,
    pub lst_h: f64,
    pub utc_unix_s: f64,
    pub target: Option<[f64; 2]>,
    pub target_alt_az: Option<[f64; 2]>,
    pub time_to_target_s: Option<f64>,
    pub following_error_arcsec: f64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct NodeFrame {
    pub name: String,
    pub heard_ms_ago: u64,
    /// The node's timing, as its timing frames report it (µs; `None` before they are heard).
    pub timing: Option<NodeTimingFrame>,
}

/// What the nodes panel shows of a node's timing (µs, since the node started).
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct NodeTimingFrame {
    pub wake_p99_us: Option<u64>,
    /// SYNC → the node's part of the cycle (controllers and drivers).
    pub cycle_p99_us: Option<u64>,
    /// The longest wake-up, handler or cycle.
    pub max_us: u64,
    pub over_budget: u64,
}

impl NodeTimingFrame {
    fn from_document(t: &NodeTiming) -> Option<Self> {
        t.all().next()?;
        Some(Self {
            wake_p99_us: t.wake.map(|f| u64::from(f.p99_us)),
            cycle_p99_us: t.cycle.map(|f| u64::from(f.p99_us)),
            max_us: t.all().map(|f| u64::from(f.max_us)).max().unwrap_or(0),
            over_budget: t.all().map(|f| u64::from(f.over_budget)).sum(),
        })
    }
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct RefusalFrame {
    /// The mount's UTC when it was seen.
    pub utc_unix_s: f64,
    pub reason: String,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BusFrame {
    pub received_per_s: f64,
    pub sent_per_s: f64,
    pub malformed: u64,
    pub lost: u64,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Frame {
    /// Whether the mount was heard recently (else the rest is the last that was).
    pub heard: bool,
    pub axes: [AxisFrame; 2],
    pub telescope: Option<TelescopeFrame>,
    pub nodes: Vec<NodeFrame>,
    pub refusals: Vec<RefusalFrame>,
    pub bus: Option<BusFrame>,
    pub horizon_deg: Option<f64>,
}

#[derive(Debug, Clone)]
struct AxisTrace {
    latest: Option<AxisStateMsg>,
    rate: WindowedRate,
    pending: Samples,
}

impl Default for AxisTrace {
    fn default() -> Self {
        Self {
            latest: None,
            rate: WindowedRate::new(MOUNT_COUNT_DEG, DISPLAY_WINDOW_S),
            pending: Samples::default(),
        }
    }
}

#[derive(Debug, Default)]
pub struct Dashboard {
    axes: [AxisTrace; 2],
    status: Option<TelescopeStatusMsg>,
    last_reason: String,
    refusals: VecDeque<RefusalFrame>,
    nodes: Vec<NodeFrame>,
    bus: Option<BusFrame>,
    /// Bus counters at the previous status document, with the mount's UTC then.
    last_counts: Option<(f64, u64, u64)>,
    horizon_deg: Option<f64>,
    latitude_deg: Option<f64>,
}

impl Dashboard {
    pub fn new() -> Self {
        Self::default()
    }

    /// One axis state from the telemetry.
    pub fn on_axis(&mut self, m: &AxisStateMsg) {
        let Some(a) = self.axes.get_mut(usize::from(m.axis)) else {
            return;
        };
        let position = f64::from(m.position_deg);
        a.rate.push(m.time_s, position);
        let in_position = Some(m.mode) == Some(SetpointMode::Position);
        let setpoint = in_position.then_some(f64::from(m.setpoint));
        let p = &mut a.pending;
        p.t.push(m.time_s);
        p.position_deg.push(position);
        p.setpoint_deg.push(setpoint);
        p.rate_deg_s.push(a.rate.rate());
        p.command_khz.push(f64::from(m.command_hz) / 1000.0);
        p.error_arcsec
            .push(setpoint.map(|s| (s - position) * 3600.0));
        if p.t.len() > SAMPLES_PER_FRAME {
            let drop = p.t.len() - SAMPLES_PER_FRAME;
            p.t.drain(..drop);
            p.position_deg.drain(..drop);
            p.setpoint_deg.drain(..drop);
            p.rate_deg_s.drain(..drop);
            p.command_khz.drain(..drop);
            p.error_arcsec.drain(..drop);
        }
        a.latest = Some(m.clone());
    }

    /// The telescope's status; a new refusal reason joins the list.
    pub fn on_status(&mut self, s: &TelescopeStatusMsg) {
        if s.refusal != RefusalCode::None && !s.reason.is_empty() && s.reason != self.last_reason {
            self.refusals.push_front(RefusalFrame {
                utc_unix_s: s.utc_unix_s,
                reason: s.reason.clone(),
            });
            self.refusals.truncate(REFUSALS_KEPT);
        }
        if s.refusal != RefusalCode::None {
            self.last_reason.clone_from(&s.reason);
        } else {
            self.last_reason.clear();
        }
        self.status = Some(s.clone());
    }

    /// The bridge's `config/status` document: nodes with their last-heard ages, bus counters.
    pub fn on_status_document(&mut self, doc: &StatusDocument, utc_unix_s: f64) {
        self.nodes = doc
            .nodes_heard
            .iter()
            .map(|n| NodeFrame {
                name: n.name.clone(),
                heard_ms_ago: n.heard_ms_ago,
                timing: n.timing.as_ref().and_then(NodeTimingFrame::from_document),
            })
            .collect();
        let bus = &doc.bridge.bus;
        if let Some((t0, rx0, tx0)) = self.last_counts {
            let dt = utc_unix_s - t0;
            if dt > 0.0 {
                self.bus = Some(BusFrame {
                    received_per_s: bus.received.saturating_sub(rx0) as f64 / dt,
                    sent_per_s: bus.sent.saturating_sub(tx0) as f64 / dt,
                    malformed: bus.malformed,
                    lost: bus.lost,
                });
            }
        }
        self.last_counts = Some((utc_unix_s, bus.received, bus.sent));
    }

    /// The site's latitude (the mount's settings), to place the target on the sky chart.
    pub fn on_latitude(&mut self, latitude_deg: f64) {
        self.latitude_deg = latitude_deg.is_finite().then_some(latitude_deg);
    }

    /// The bridge's `config/config` document: the horizon limit.
    pub fn on_config_document(&mut self, doc: &ConfigDocument) {
        self.horizon_deg = Some(doc.telescope.horizon_deg);
    }
}

impl Dashboard {
    /// The frame for this display period; the samples it carries are not sent again.
    pub fn frame(&mut self, heard: bool) -> Frame {
        let axes = [0, 1].map(|i| {
            let a = &mut self.axes[i];
            let samples = std::mem::take(&mut a.pending);
            let m = a.latest.as_ref();
            AxisFrame {
                name: ["RA", "Dec"][i],
                state: m.map(|m| m.state).map_or("unknown", AxisState::name),
                mode: m.map(|m| m.mode).map_or("unknown", SetpointMode::name),
                faults: m.map(AxisStateMsg::fault_words).unwrap_or_default(),
                position_deg: m.map(|m| f64::from(m.position_deg)),
                rate_deg_s: a.rate.rate(),
                command_khz: m.map(|m| f64::from(m.command_hz) / 1000.0),
                samples,
            }
        });
        Frame {
            heard,
            axes,
            telescope: self
                .status
                .as_ref()
                .map(|s| telescope_frame(s, self.latitude_deg)),
            nodes: self.nodes.clone(),
            refusals: self.refusals.iter().cloned().collect(),
            bus: self.bus.clone(),
            horizon_deg: self.horizon_deg,
        }
    }
}

/// Alt/az of an equatorial place for the chart's marker (geometric, no refraction: a few
/// arcminutes are nothing on a chart).
pub fn alt_az(ra_h: f64, dec_deg: f64, lst_h: f64, latitude_deg: f64) -> [f64; 2] {
    let (h, d, p) = (
        ((lst_h - ra_h) * 15.0).to_radians(),
        dec_deg.to_radians(),
        latitude_deg.to_radians(),
    );
    let alt = (p.sin() * d.sin() + p.cos() * d.cos() * h.cos()).asin();
    let az = (-d.cos() * h.sin()).atan2(d.sin() * p.cos() - d.cos() * p.sin() * h.cos());
    [alt.to_degrees(), az.to_degrees().rem_euclid(360.0)]
}

fn telescope_frame(s: &TelescopeStatusMsg, latitude_deg: Option<f64>) -> TelescopeFrame {
    TelescopeFrame {
        state: s.state.name(),
        slewing: is_slewing(s),
        tracking: s.tracking,
        track_mode: Some(s.track).map_or("unknown", TrackMode::name),
        pier_side: match Some(s.pier_side) {
            Some(PierSideCode::East) => "east",
            Some(PierSideCode::West) => "west",
            _ => "unknown",
        },
        ra_h: s.position.map(|p| p.ra_h),
        dec_deg: s.position.map(|p| p.dec_deg),
        alt_deg: s.alt_deg,
        az_deg: s.az_deg,
        lst_h: s.lst_h,
        utc_unix_s: s.utc_unix_s,
        target: s.target.map(|t| [t.ra_h, t.dec_deg]),
        target_alt_az: s
            .target
            .zip(latitude_deg)
            .map(|(t, lat)| alt_az(t.ra_h, t.dec_deg, s.lst_h, lat)),
        time_to_target_s: (s.target.is_some() && s.time_to_target_s > 0.0)
            .then_some(f64::from(s.time_to_target_s)),
        following_error_arcsec: f64::from(s.following_error_arcsec),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use torus_protocol::can::TelescopeState;

    use crate::testing::status;
    use torus_protocol::can::FaultCode;
    use torus_protocol::documents::{BridgeReport, BusCounters, NodeHeard, TimingFigures};
    use torus_protocol::remote::VERSION;

    fn axis(axis: u8, t: f64, mode: SetpointMode, setpoint: f32, position: f32) -> AxisStateMsg {
        AxisStateMsg {
            version: VERSION,
            axis,
            time_s: t,
            mode,
            state: AxisState::Running,
            setpoint,
            position_deg: position,
            velocity_deg_s: 0.0,
            command_hz: 1500.0,
            faults: 0,
        }
    }

    #[test]
    fn a_frame_carries_the_samples_since_the_last_one_once() {
        let mut d = Dashboard::new();
        for k in 0..10 {
            let t = f64::from(k) * 0.01;
            d.on_axis(&axis(
                0,
                t,
                SetpointMode::Position,
                10.0,
                10.0 - 0.001 * k as f32,
            ));
            d.on_axis(&axis(1, t, SetpointMode::Velocity, 2.0, 2.0 * t as f32));
        }
        let f = d.frame(true);
        assert_eq!(f.axes[0].samples.t.len(), 10);
        assert_eq!(f.axes[0].mode, "Position");
        assert_eq!(f.axes[0].command_khz, Some(1.5));
        // 9 mdeg behind the setpoint: 32.4″.
        let e = f.axes[0].samples.error_arcsec[9].expect("in position mode");
        assert!((e - 32.4).abs() < 0.01, "{e}");
        assert_eq!(
            f.axes[1].samples.setpoint_deg[0], None,
            "no position setpoint"
        );
        let rate = f.axes[1].rate_deg_s.expect("rate");
        assert!((rate - 2.0).abs() < 1e-3, "{rate}");
        let again = d.frame(true);
        assert!(again.axes[0].samples.t.is_empty(), "sent once");
        assert_eq!(
            again.axes[0].position_deg, f.axes[0].position_deg,
            "latest kept"
        );
        // A browser that falls behind gets the newest second, not an unbounded frame.
        for k in 0..1000 {
            d.on_axis(&axis(
                0,
                1.0 + f64::from(k) * 0.01,
                SetpointMode::Stop,
                0.0,
                0.0,
            ));
        }
        assert_eq!(d.frame(true).axes[0].samples.t.len(), SAMPLES_PER_FRAME);
        // An axis number out of range is ignored.
        d.on_axis(&axis(7, 0.0, SetpointMode::Stop, 0.0, 0.0));
    }

    #[test]
    fn alt_az_of_known_places() {
        // On the meridian at the latitude: the zenith; the pole at the latitude's altitude.
        let [alt, _] = alt_az(6.0, 4.6, 6.0, 4.6);
        assert!((alt - 90.0).abs() < 1e-6, "{alt}");
        let [alt, az] = alt_az(3.0, 90.0, 17.0, 4.6);
        assert!(
            (alt - 4.6).abs() < 1e-9 && az.min(360.0 - az) < 1e-6,
            "{alt} {az}"
        );
        // Six hours east of the meridian on the equator: rising due east.
        let [alt, az] = alt_az(12.0, 0.0, 6.0, 4.6);
        assert!(alt.abs() < 1e-9 && (az - 90.0).abs() < 1e-9, "{alt} {az}");
    }

    #[test]
    fn faults_refusals_nodes_and_bus_load_are_shown() {
        let mut d = Dashboard::new();
        let mut m = axis(1, 0.0, SetpointMode::Stop, 0.0, 0.0);
        m.state = AxisState::Fault;
        m.faults = FaultCode::EncoderTimeout.bit();
        d.on_axis(&m);
        let mut s = status(TelescopeState::Parked, 0);
        s.refusal = RefusalCode::AxisRange;
        s.reason = "parked: unpark first".into();
        d.on_status(&s);
        d.on_status(&s);
        s.refusal = RefusalCode::None;
        s.reason.clear();
        d.on_status(&s);
        s.refusal = RefusalCode::AxisRange;
        s.reason = "parked: unpark first".into();
        d.on_status(&s);
        let figures = |p99_us, max_us, over_budget| TimingFigures {
            p50_us: 0,
            p99_us,
            p999_us: 0,
            p9999_us: 0,
            max_us,
            over_budget,
        };
        let doc = |rx: u64, tx: u64| StatusDocument {
            axis_state: [None, None],
            nodes_alive: Vec::new(),
            nodes_heard: vec![
                NodeHeard {
                    name: "mount".into(),
                    heard_ms_ago: 40,
                    timing: None,
                },
                NodeHeard {
                    name: "ascension/controller".into(),
                    heard_ms_ago: 10,
                    timing: Some(NodeTiming {
                        wake: Some(figures(48, 400, 0)),
                        run: Some(figures(8, 60, 0)),
                        cycle: Some(figures(184, 2954, 2)),
                    }),
                },
            ],
            bridge: BridgeReport {
                bus: BusCounters {
                    received: rx,
                    sent: tx,
                    malformed: 2,
                    ..BusCounters::default()
                },
                ..BridgeReport::default()
            },
        };
        d.on_status_document(&doc(1000, 10), 100.0);
        d.on_status_document(&doc(1600, 30), 102.0);
        d.on_config_document(&crate::testing::config_document(10.0));
        let f = d.frame(true);
        assert_eq!(f.axes[1].state, "Fault");
        assert_eq!(f.axes[1].faults, "controller EncoderTimeout");
        assert_eq!(
            f.refusals.len(),
            2,
            "repeated reports once, a new refusal again"
        );
        assert_eq!(f.refusals[0].reason, "parked: unpark first");
        assert_eq!(
            f.nodes,
            vec![
                NodeFrame {
                    name: "mount".into(),
                    heard_ms_ago: 40,
                    timing: None,
                },
                NodeFrame {
                    name: "ascension/controller".into(),
                    heard_ms_ago: 10,
                    timing: Some(NodeTimingFrame {
                        wake_p99_us: Some(48),
                        cycle_p99_us: Some(184),
                        max_us: 2954,
                        over_budget: 2,
                    }),
                },
            ]
        );
        let bus = f.bus.expect("bus");
        assert_eq!(
            (bus.received_per_s, bus.sent_per_s, bus.malformed),
            (300.0, 10.0, 2)
        );
        assert_eq!(f.horizon_deg, Some(10.0));
        let t = f.telescope.expect("status");
        assert_eq!(
            (t.state, t.pier_side, t.track_mode),
            ("Parked", "west", "Sidereal")
        );
        let json = serde_json::to_string(&d.frame(false)).expect("serialises");
        assert!(json.contains("\"heard\":false"));
    }
}
