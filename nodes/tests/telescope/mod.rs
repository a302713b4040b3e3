//! The telescope harness of the mount tests: the mount coordinator among the axis nodes on
//! the in-memory hub, stepped SYNC and tokio's paused clock (`mount.rs`, `conformance.rs`).
#![allow(dead_code)]

pub mod conformu;

use std::time::Duration;

use crate::common::*;
use torus_control::astro::{self, Star, Utc};
use torus_control::axis::{Axis, LoopKind};
use torus_control::controller::Controller;
use torus_control::mount::{AxisAngles, separation_arcsec};
use torus_control::plant::MeasurementConfig;
use torus_nodes::bus::MemoryBus;
use torus_nodes::mount::{MountNode, MountSetup};
use torus_nodes::plant::lock;
use torus_nodes::system::{RunningSystem, Tool};
use torus_protocol::Message;
use torus_protocol::can::{
    AxisMask, PierSideCode, RefusalCode, TelescopeCommandKind, TelescopeState,
};
use torus_protocol::nodes::NodeIds;

pub const LONG: Duration = Duration::from_secs(3600);
/// 2026-12-12 03:00 UTC, 22:00 in Bogotá.
pub const EPOCH: &str = "2026-12-12T03:00:00Z";
/// Betelgeuse (Hipparcos, ICRS): about 2.5 h east of the meridian at the epoch.
pub const BETELGEUSE: (f64, f64) = (5.919_529, 7.407_064);

/// The mount at the observatory, its simulated clock starting at [`EPOCH`].
pub fn mount() -> MountSetup {
    mount_setup(Utc::parse_rfc3339(EPOCH).expect("epoch"))
}

pub struct Telescope {
    pub setup: MountSetup,
    pub sys: RunningSystem,
    pub tool: Tool<MemoryBus>,
    pub mount: tokio::task::JoinHandle<
        Result<torus_nodes::mount::MountReport, torus_nodes::bus::BusError>,
    >,
    pub stop: tokio::sync::watch::Sender<bool>,
}

impl Telescope {
    pub async fn start(setup: MountSetup) -> Self {
        Self::start_with(setup, None).await
    }

    /// With the mount node writing its pointing model to `pointing_file`.
    pub async fn start_with(setup: MountSetup, pointing_file: Option<std::path::PathBuf>) -> Self {
        Self::start_with_files(setup, pointing_file, None).await
    }

    /// With the mount node writing its pointing model and its settings to these files.
    pub async fn start_with_files(
        setup: MountSetup,
        pointing_file: Option<std::path::PathBuf>,
        settings_file: Option<std::path::PathBuf>,
    ) -> Self {
        Self::start_laws(setup, pointing_file, settings_file, |a| {
            pid(a, LoopKind::Velocity)
        })
        .await
    }

    /// With the velocity loops running `velocity` (the position loops their PID).
    pub async fn start_laws(
        setup: MountSetup,
        pointing_file: Option<std::path::PathBuf>,
        settings_file: Option<std::path::PathBuf>,
        velocity: impl Fn(Axis) -> Controller,
    ) -> Self {
        Self::start_measured(setup, pointing_file, settings_file, true, velocity).await
    }

    /// With the encoders quantising to whole counts or not.
    pub async fn start_measured(
        setup: MountSetup,
        pointing_file: Option<std::path::PathBuf>,
        settings_file: Option<std::path::PathBuf>,
        quantise: bool,
        velocity: impl Fn(Axis) -> Controller,
    ) -> Self {
        let meas = MeasurementConfig {
            quantise,
            ..Default::default()
        };
        let plant = setup_laws(stepped(), false, meas, velocity);
        Self::start_plant(setup, pointing_file, settings_file, plant).await
    }

    /// On a twin: the paper's plant with `mechanics`, the encoders quantising; both loops'
    /// laws given.
    pub async fn start_twin(
        setup: MountSetup,
        mechanics: [torus_control::mechanics::Mechanics; 2],
        velocity: impl Fn(Axis) -> Controller,
        position: impl Fn(Axis) -> Controller,
        friction: [torus_control::friction::FrictionCompensation; 2],
    ) -> Self {
        let meas = MeasurementConfig {
            quantise: true,
            ..Default::default()
        };
        let mut plant = setup_on(stepped(), false, meas, velocity, mechanics, position);
        for (a, f) in plant.0.axes.iter_mut().zip(friction) {
            a.friction = f;
        }
        Self::start_plant(setup, None, None, plant).await
    }

    async fn start_plant(
        setup: MountSetup,
        pointing_file: Option<std::path::PathBuf>,
        settings_file: Option<std::path::PathBuf>,
        plant: Setup,
    ) -> Self {
        let ids = NodeIds::default();
        let sys = spawn(plant);
        let (stop, mut rx) = tokio::sync::watch::channel(false);
        let node = MountNode {
            id: ids.mount,
            ids,
            timing: timing(false),
            setup: setup.clone(),
            pointing_file,
            settings_file,
            enable_at_power_up: true,
        };
        let bus = sys.attach().expect("attach");
        let mount = tokio::spawn(node.run(bus, async move {
            let _ = rx.wait_for(|s| *s).await;
        }));
        let mut tool = sys.tool(ids.tool).expect("tool");
        tool.wait_syncs(5, LONG).await.expect("SYNC");
        tool.enable(AxisMask::BOTH, LONG).await.expect("enable");
        tool.wait_syncs(5, LONG).await.expect("SYNC");
        Self {
            setup,
            sys,
            tool,
            mount,
            stop,
        }
    }

    pub async fn command(&mut self, command: TelescopeCommandKind) {
        self.tool.send(Message::TelescopeCommand { command }).await;
    }

    pub async fn goto(&mut self, ra_h: f64, dec_deg: f64) {
        let (ra_h, dec_deg) = (ra_h as f32, dec_deg as f32);
        self.tool
            .send(Message::TelescopeGoto { ra_h, dec_deg })
            .await;
    }

    /// The first status within 20 cycles that matches (the answer to a command comes at
    /// once, but a periodic one sent just before it may come first); the last one seen if
    /// none does.
    pub async fn answer(&mut self, pred: impl Fn(&Message) -> bool) -> Message {
        let mut seen = None;
        let mut syncs = 0;
        self.tool
            .wait_for(LONG, |m| {
                if matches!(m, Message::Sync { .. }) {
                    syncs += 1;
                }
                let status = matches!(m, Message::TelescopeStatus { .. });
                if status {
                    seen = Some(*m);
                }
                syncs > 20 || (status && pred(m))
            })
            .await
            .expect("status");
        seen.expect("a status frame")
    }

    /// The status frame answering a command (sent at once, before the next SYNC's).
    pub async fn status(&mut self) -> Message {
        self.tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopeStatus { .. }))
            .await
            .expect("status")
    }

    /// The next TelescopePosition frame's ICRS place.
    pub async fn reported_position(&mut self) -> (f32, f32) {
        match self
            .tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopePosition { .. }))
            .await
        {
            Some(Message::TelescopePosition { ra_h, dec_deg, .. }) => (ra_h, dec_deg),
            other => panic!("no position frame: {other:?}"),
        }
    }

    /// The flags of the next TelescopeMotion frame (bit 0 tracking, bit 1 at home).
    pub async fn motion_flags(&mut self) -> u8 {
        match self
            .tool
            .wait_for(LONG, |m| matches!(m, Message::TelescopeMotion { .. }))
            .await
        {
            Some(Message::TelescopeMotion { flags, .. }) => flags,
            other => panic!("no motion frame: {other:?}"),
        }
    }

    /// Unpark, GOTO `(ra_h, dec_deg)` and wait until the mount tracks it.
    pub async fn unpark_and_track(&mut self, (ra_h, dec_deg): (f64, f64)) {
        self.command(TelescopeCommandKind::Unpark).await;
        self.goto(ra_h, dec_deg).await;
        self.until_state(20_000, TelescopeState::Tracking)
            .await
            .expect("tracking after the slew");
    }

    /// SYNCs until the mount reports `state` (None after `max` cycles).
    pub async fn until_state(&mut self, max: u32, state: TelescopeState) -> Option<u32> {
        self.until(max, |m| state_of(m).is_some_and(|s| s.0 == state))
            .await
    }

    /// SYNCs until a status matches (None after `max` cycles).
    pub async fn until(&mut self, max: u32, pred: impl Fn(&Message) -> bool) -> Option<u32> {
        self.tool
            .syncs_until(max, LONG, |m| {
                matches!(m, Message::TelescopeStatus { .. }) && pred(m)
            })
            .await
    }

    /// True pointing (plant positions, not the quantised encoder) vs the target, arcsec, every
    /// half second from `from` on: the target from SOFA directly, independent of the node's
    /// interpolation.
    pub fn tracking_errors(&self, star: Star, from: u32) -> Vec<f64> {
        self.true_errors(star, from, 50)
            .into_iter()
            .map(|(_, e)| e)
            .collect()
    }

    /// (time s, true pointing's distance from `star` ″) every `every` cycles from `from` on.
    pub fn true_errors(&self, star: Star, from: u32, every: u32) -> Vec<(f64, f64)> {
        let p = lock(&self.sys.plant);
        let frame = self.setup.frame;
        let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
        let (ra, dec) = (p.history(0), p.history(1));
        // The mount node's simulated clock: the epoch is SYNC cycle 0.
        ra.iter()
            .zip(dec.iter())
            .filter(|(a, _)| a.cycle >= from && a.cycle % every == 0)
            .map(|(a, d)| {
                let t = f64::from(a.cycle) * TS;
                let o = astro::observe(&self.setup.site, epoch.plus_seconds(t), &star)
                    .expect("observe");
                let (h, dd, _) = frame.axes([a.position_deg, d.position_deg]).to_hadec();
                (
                    t,
                    separation_arcsec((o.ha_h * 15.0, o.dec_obs_deg), (h, dd)),
                )
            })
            .collect()
    }

    pub async fn shutdown(self) -> torus_nodes::mount::MountReport {
        let _ = self.stop.send(true);
        let r = self.mount.await.expect("join").expect("mount");
        self.sys.shutdown().await;
        r
    }
}

pub fn state_of(m: &Message) -> Option<(TelescopeState, RefusalCode, PierSideCode)> {
    match *m {
        Message::TelescopeStatus {
            state,
            refusal,
            pier_side,
            ..
        } => Some((state, refusal, pier_side)),
        _ => None,
    }
}

/// The axes as the plant has them (true angles, not the quantised encoders).
pub fn true_axes(scope: &Telescope) -> AxisAngles {
    let p = lock(&scope.sys.plant);
    let last = |i| p.history(i).last().map_or(0.0, |s| s.position_deg);
    scope.setup.frame.axes([last(0), last(1)])
}

/// Mean offset of the true pointing (plant angles, not the quantised encoder) from `star`
/// over cycles `from..to`: (hour angle, declination), arcsec.
pub fn mean_offset(scope: &Telescope, star: Star, from: u32, to: u32) -> (f64, f64) {
    let p = lock(&scope.sys.plant);
    let epoch = Utc::parse_rfc3339(EPOCH).expect("epoch");
    let (mut sh, mut sd, mut n) = (0.0, 0.0, 0.0);
    for (a, d) in p.history(0).iter().zip(p.history(1).iter()) {
        if a.cycle < from || a.cycle >= to || a.cycle % 5 != 0 {
            continue;
        }
        let t = f64::from(a.cycle) * TS;
        let o = astro::observe(&scope.setup.site, epoch.plus_seconds(t), &star).expect("observe");
        let (h, dd, _) = scope
            .setup
            .frame
            .axes([a.position_deg, d.position_deg])
            .to_hadec();
        sh += torus_control::kinematics::wrap180(h - o.ha_h * 15.0) * 3600.0;
        sd += (dd - o.dec_obs_deg) * 3600.0;
        n += 1.0;
    }
    (sh / n, sd / n)
}
