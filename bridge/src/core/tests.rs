use super::*;
use torus_nodes::controller::AxisLimits;
use torus_protocol::can::TrackMode;
use torus_protocol::nodes::NodeIds;
use torus_protocol::telescope::TelescopeCommand;

fn core() -> BridgeCore {
    let limits = AxisLimits {
        max_velocity_deg_s: 10.0,
        min_position_deg: -180.0,
        max_position_deg: 180.0,
    };
    BridgeCore::new(BridgeConfig {
        id: 8,
        ids: NodeIds::default(),
        prefix: "torus/".into(),
        period_s: 0.01,
        telemetry_every: 2,
        limits: [limits; 2],
        heartbeat_timeout: Duration::from_millis(500),
        heartbeat_period: Duration::from_millis(100),
        min_setpoint_interval: Duration::from_millis(50),
        documents: BTreeMap::new(),
        telescope: None,
    })
}

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

fn sent(out: &[Out]) -> Vec<Message> {
    out.iter()
        .filter_map(|o| match o {
            Out::Send(m) => Some(*m),
            _ => None,
        })
        .collect()
}

#[test]
fn valid_setpoints_go_on_the_bus_and_bad_ones_are_refused_with_reasons() {
    let mut c = core();
    let mut out = vec![];
    let ok = SetpointMsg::new(SetpointMode::Velocity, 5.0).encode();
    c.on_setpoint(ms(0), "torus/axis/declination/setpoint", &ok, &mut out);
    assert_eq!(
        sent(&out),
        [Message::Setpoint {
            node: 6,
            mode: SetpointMode::Velocity,
            seq: 1,
            value: 5.0
        }]
    );
    out.clear();
    // Too soon after the last one, too fast, unknown axis, garbage: nothing is sent.
    c.on_setpoint(ms(10), "torus/axis/declination/setpoint", &ok, &mut out);
    let fast = SetpointMsg::new(SetpointMode::Velocity, 50.0).encode();
    c.on_setpoint(ms(100), "torus/axis/ascension/setpoint", &fast, &mut out);
    c.on_setpoint(ms(200), "torus/axis/polar/setpoint", &ok, &mut out);
    c.on_setpoint(
        ms(300),
        "torus/axis/ascension/setpoint",
        &[1, 2, 3],
        &mut out,
    );
    assert!(sent(&out).is_empty());
    let r = &c.report;
    assert_eq!((r.accepted, r.rejected, r.malformed), (1, 4, 1));
    c.flush_status(ms(300), &mut out);
    let Some(Out::MountStatus(s)) = out.last() else {
        panic!("{out:?}")
    };
    assert!(
        s.last_rejection
            .starts_with("torus/axis/ascension/setpoint:"),
        "{s:?}"
    );
}

/// Where the tube points and the mount's clock reach the status; a position frame older
/// than a second no longer counts.
#[test]
fn the_status_carries_the_mounts_position_clock_flags_and_sidereal_time() {
    use torus_control::{astro, mount::MountFrame, paper};
    let mut c = core();
    c.cfg.telescope = Some(crate::TelescopeView {
        frame: MountFrame {
            park: paper::PARK_DEG,
        },
        area: paper::working_area(),
        site: paper::site(),
    });
    let status = Message::TelescopeStatus {
        state: TelescopeState::Tracking,
        pier_side: torus_protocol::can::PierSideCode::West,
        track: TrackMode::Sidereal,
        refusal: RefusalCode::None,
        time_to_target_s: 0.0,
        following_error_arcsec: 0.0,
    };
    let utc = astro::Utc::parse_rfc3339("2026-12-12T03:00:00.25Z").expect("utc");
    let mut out = vec![];
    for m in [
        Message::TelescopeMotion {
            guiding: 0,
            moving: 0,
            guide_left_ra_ms: 0,
            guide_left_dec_ms: 0,
            flags: 1,
        },
        Message::TelescopeClock {
            utc_s: utc.unix_seconds().floor() as u32,
            utc_us: 250_000,
        },
        Message::TelescopePosition {
            ra_h: 5.9195,
            dec_deg: 7.4071,
        },
        Message::TelescopeHorizontal {
            alt_deg: 40.5,
            az_deg: 80.25,
        },
        status,
    ] {
        c.on_frame(ms(0), m, &mut out);
    }
    // The position holds for a second, then the mount is taken not to know.
    c.on_frame(ms(1500), status, &mut out);
    let st: Vec<_> = out
        .iter()
        .filter_map(|o| match o {
            Out::TelescopeStatus(s) => Some(s.clone()),
            _ => None,
        })
        .collect();
    let [first, second] = &st[..] else {
        panic!("{out:?}")
    };
    assert!(first.tracking && !first.at_home);
    let (ra, dec) = first.position().expect("position");
    assert!((ra - 5.9195).abs() < 1e-6 && (dec - 7.4071).abs() < 1e-5);
    assert_eq!((first.alt_deg, first.az_deg), (40.5, 80.25));
    assert!((first.utc_unix_s - utc.unix_seconds()).abs() < 1e-6);
    let (_, _, lst) = astro::sidereal_time(&paper::site(), utc).expect("lst");
    assert!(
        (first.lst_h - lst.rem_euclid(24.0)).abs() < 1e-9,
        "{first:?}"
    );
    assert_eq!(second.position(), None);
    assert_eq!(
        TelescopeStatusMsg::decode(&first.encode()),
        Ok(first.clone())
    );
}

#[test]
fn a_parked_mount_keeps_the_axes_from_zenoh_clients_too() {
    let mut c = core();
    let mut out = vec![];
    let status = |state| Message::TelescopeStatus {
        state,
        pier_side: torus_protocol::can::PierSideCode::Unknown,
        track: TrackMode::Sidereal,
        refusal: RefusalCode::None,
        time_to_target_s: 0.0,
        following_error_arcsec: 0.0,
    };
    c.on_frame(ms(0), status(TelescopeState::Parked), &mut out);
    let go = SetpointMsg::new(SetpointMode::Velocity, 5.0).encode();
    c.on_setpoint(ms(100), "torus/axis/ascension/setpoint", &go, &mut out);
    assert!(sent(&out).is_empty());
    c.flush_status(ms(100), &mut out);
    let Some(Out::MountStatus(s)) = out.last() else {
        panic!("{out:?}")
    };
    assert!(s.last_rejection.contains("parked"), "{s:?}");
    // Stop is always taken; unparked, setpoints go out (and the mount goes Manual).
    let stop = SetpointMsg::new(SetpointMode::Stop, 0.0).encode();
    out.clear();
    c.on_setpoint(ms(200), "torus/axis/ascension/setpoint", &stop, &mut out);
    assert_eq!(sent(&out).len(), 1);
    c.on_frame(ms(250), status(TelescopeState::Stopped), &mut out);
    out.clear();
    c.on_setpoint(ms(300), "torus/axis/ascension/setpoint", &go, &mut out);
    assert_eq!(sent(&out).len(), 1);
}

#[test]
fn liveliness_follows_heartbeats() {
    let mut c = core();
    let hb = |node| Message::Heartbeat {
        node,
        role: NodeRole::Encoder,
        state: NodeState::Operational,
        errors: 0,
        counter: 1,
    };
    let mut out = vec![];
    c.on_frame(ms(0), hb(1), &mut out);
    c.on_frame(ms(100), hb(1), &mut out);
    c.on_frame(ms(100), hb(8), &mut out);
    assert_eq!(
        out,
        [Out::NodeUp(1)],
        "once, and never for the bridge itself"
    );
    out.clear();
    c.on_heartbeat_tick(ms(500), &mut out);
    assert_eq!(sent(&out).len(), 1, "our own heartbeat");
    assert!(!out.contains(&Out::NodeDown(1)));
    c.on_heartbeat_tick(ms(700), &mut out);
    assert!(out.contains(&Out::NodeDown(1)));
    assert!(c.mount_status().nodes_alive.is_empty());
}

#[test]
fn a_flood_of_refusals_publishes_the_status_at_most_every_holdoff() {
    let mut c = core();
    let mut out = Vec::new();
    let bad = SetpointMsg::new(SetpointMode::Velocity, 1e6).encode();
    let statuses = |out: &[Out]| {
        out.iter()
            .filter(|o| matches!(o, Out::MountStatus(_)))
            .count()
    };
    // 1 000 refusals in 100 ms: two statuses (at 0 and at 50 ms), each with the counts.
    for k in 0..1000u64 {
        let now = Duration::from_micros(k * 100);
        c.on_setpoint(now, "torus/axis/ascension/setpoint", &bad, &mut out);
        c.flush_status(now, &mut out);
    }
    assert_eq!(c.report.rejected, 1000);
    assert_eq!(statuses(&out), 2, "{out:?}");
    // The last refusals are not lost: the next flush after the hold-off publishes them.
    c.flush_status(ms(150), &mut out);
    assert_eq!(statuses(&out), 3);
    let Some(Out::MountStatus(s)) = out.last() else {
        panic!("{out:?}")
    };
    assert_eq!(s.rejected, 1000);
    // Nothing new, nothing published.
    c.flush_status(ms(400), &mut out);
    assert_eq!(statuses(&out), 3);
}

#[test]
fn telemetry_is_published_every_nth_report() {
    let mut c = core();
    let mut out = vec![];
    let t = Message::AxisTelemetry {
        node: 3,
        position_deg: 1.0,
        velocity_deg_s: 2.0,
    };
    for _ in 0..4 {
        c.on_frame(ms(0), t, &mut out);
    }
    assert_eq!(out.len(), 2);
    assert!(matches!(&out[0], Out::AxisState(0, m) if m.position_deg == 1.0));
}

#[test]
fn telescope_commands_wait_for_the_mounts_verdict() {
    let mut c = core();
    let mut out = vec![];
    let key = "torus/mount/telescope/command";
    c.on_telescope_command(
        ms(0),
        key,
        &TelescopeCommandMsg::new(TelescopeCommand::goto(5.9, 7.4)).encode(),
        &mut out,
    );
    assert!(matches!(sent(&out)[..], [Message::TelescopeGoto { .. }]));
    let refused = Message::TelescopeReply {
        request: TelescopeRequest::Goto,
        refusal: RefusalCode::BelowHorizon,
        pier_side: PierSideCode::Unknown,
    };
    c.on_frame(ms(100), refused, &mut out);
    assert_eq!(c.report.rejected, 1);
    assert!(
        c.mount_status()
            .last_rejection
            .contains("refused by the mount")
    );
    // A command nobody answers is refused after the timeout.
    let park = TelescopeCommandMsg::new(TelescopeCommand::Park).encode();
    c.on_telescope_command(ms(1000), key, &park, &mut out);
    c.on_status_tick(ms(2500), &mut out);
    assert_eq!(c.report.rejected, 1, "not yet");
    c.on_status_tick(ms(3100), &mut out);
    assert_eq!(c.report.rejected, 2);
    assert!(
        c.mount_status()
            .last_rejection
            .contains("no answer from the mount node")
    );
}
