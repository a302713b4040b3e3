//! The telescope layer as deployed: `torus node mount` among the axis processes.

use super::*;

/// The telescope layer as deployed: `torus node mount` among the axis processes. Parked at
/// power-up it refuses a GOTO; unparked, a GOTO to Betelgeuse slews on pier side west and
/// tracks; a target below the horizon is refused. Then the observing workflow among the
/// processes: a plate solve from the plant process (over Zenoh), a sync to the mount node
/// (over CAN), and the next GOTO lands far closer than the first did. (Stepped
/// SYNC, simulated mount clock from `mount.epoch`; no timing assertions.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs a vcan interface in TORUS_VCAN: scripts/vcan-tests runs it"]
async fn mount_node_over_vcan_slews_tracks_and_refuses() {
    use torus_protocol::can::{
        PierSideCode, RefusalCode, TelescopeCommandKind, TelescopeRequest, TelescopeState,
    };
    let iface = iface();
    let mut stack = Stack::new(&iface, 47_824);
    // The plant process serves the simulated plate solves (its own Zenoh session, loopback).
    let solves = "tcp/127.0.0.1:47825";
    stack.plant_args = ["--solves", "--stepped", "--zenoh-listen", solves]
        .map(String::from)
        .to_vec();
    // Slews three times as brisk as the shipped ones (within the axes' 20 °/s): what is tested
    // is the layer among the processes, and every simulated second costs the VM four.
    stack.configure(|c| {
        c.mount.epoch = Some("2026-12-12T03:00:00Z".into());
        c.mount.slew_velocity_deg_s = 12.0;
        c.mount.slew_acceleration_deg_s2 = 6.0;
    });
    let mut tool = tool(&iface);
    // The mount process first: starting a process in the VM (a large binary over 9p) can
    // stall the others long enough to fault a running axis' supervision.
    let mount = NodeIds::default().mount;
    stack.spawn("mount", &["node", "mount", "--can", &iface, "--stepped"]);
    tool.wait_for(
        HANG_GUARD,
        |m| matches!(m, Message::Heartbeat { node, .. } if *node == mount),
    )
    .await
    .expect("mount node heartbeat");
    stack.start(&mut tool).await;
    for command in [MountCommandKind::ClearFaults, MountCommandKind::Enable] {
        tool.send(Message::MountCommand {
            command,
            axes: AxisMask::BOTH,
        })
        .await;
        tool.wait_syncs(3, HANG_GUARD).await.expect("SYNC");
    }
    let reply = |request: TelescopeRequest| move |m: &Message| matches!(m, Message::TelescopeReply { request: r, .. } if *r == request);
    let refusal_of = |m: Option<Message>| match m {
        Some(Message::TelescopeReply { refusal, .. }) => refusal,
        other => panic!("no reply: {other:?}"),
    };
    let goto = Message::TelescopeGoto {
        ra_h: 5.919_529,
        dec_deg: 7.407_064,
    };
    tool.send(goto).await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
            .await,
    );
    assert_eq!(r, RefusalCode::Parked);
    tool.send(Message::TelescopeCommand {
        command: TelescopeCommandKind::Unpark,
    })
    .await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Unpark))
            .await,
    );
    assert_eq!(r, RefusalCode::None);
    tool.send(goto).await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
            .await,
    );
    assert_eq!(r, RefusalCode::None);
    // The slew (some 15 s of simulated time), then tracking on pier side west.
    let tracking = tool
        .wait_for(Duration::from_secs(900), |m| {
            matches!(
                m,
                Message::TelescopeStatus {
                    state: TelescopeState::Tracking,
                    ..
                }
            )
        })
        .await;
    assert!(
        matches!(
            tracking,
            Some(Message::TelescopeStatus {
                pier_side: PierSideCode::West,
                ..
            })
        ),
        "{tracking:?}"
    );
    tool.send(Message::TelescopeGoto {
        ra_h: 17.0,
        dec_deg: -20.0,
    })
    .await;
    let r = refusal_of(
        tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
            .await,
    );
    assert_eq!(r, RefusalCode::BelowHorizon);
    // Still tracking the first target.
    let st = tool
        .wait_for(HANG_GUARD, |m| matches!(m, Message::TelescopeStatus { .. }))
        .await;
    assert!(
        matches!(
            st,
            Some(Message::TelescopeStatus {
                state: TelescopeState::Tracking,
                ..
            })
        ),
        "{st:?}"
    );
    // GOTO, solve, sync among the processes: the plate solve comes from the plant process
    // over Zenoh, the sync goes to the mount node over CAN. One sync on Betelgeuse fits the
    // model's offsets; a GOTO to Bellatrix, 8° away, then lands far closer than the first
    // GOTO did. (In memory, tests/mount.rs fits all eight terms from 20 stars.)
    // A client session to the plant's endpoint: in a loaded VM one attempt can outlast
    // zenoh's connect timeout, so a few (a hang guard, not a timing check).
    let mut session = None;
    for attempt in 1..=5 {
        let zc =
            torus_bridge::zenoh_config("client", &[], &[solves.to_string()], None).expect("zc");
        match torus_bridge::open(zc).await {
            Ok(s) => {
                session = Some(s);
                break;
            }
            Err(e) => eprintln!("zenoh session to the plant, attempt {attempt}: {e}"),
        }
    }
    let session = session.expect("a zenoh session to the plant's solves");
    let solve = || async {
        use torus_protocol::remote::{Payload, PlateSolveMsg};
        let replies = session
            .get("torus/sim/solve")
            .timeout(Duration::from_secs(60))
            .await
            .expect("query");
        let reply = replies.recv_async().await.expect("a plate solve");
        let sample = reply.result().expect("solve reply");
        PlateSolveMsg::decode(&sample.payload().to_bytes()).expect("PlateSolveMsg")
    };
    let mut misses = Vec::new();
    for (i, (ra_h, dec_deg)) in [
        (5.919_529, 7.407_064), // Betelgeuse (tracked already)
        (5.418_851, 6.349_703), // Bellatrix
    ]
    .into_iter()
    .enumerate()
    {
        if i > 0 {
            tool.send(Message::TelescopeGoto {
                ra_h: ra_h as f32,
                dec_deg: dec_deg as f32,
            })
            .await;
            let r = refusal_of(
                tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Goto))
                    .await,
            );
            assert_eq!(r, RefusalCode::None, "GOTO {ra_h} h {dec_deg}°");
            tool.wait_for(Duration::from_secs(900), |m| {
                matches!(
                    m,
                    Message::TelescopeStatus {
                        state: TelescopeState::Slewing,
                        ..
                    }
                )
            })
            .await
            .expect("slewing");
            tool.wait_for(Duration::from_secs(900), |m| {
                matches!(
                    m,
                    Message::TelescopeStatus {
                        state: TelescopeState::Tracking,
                        ..
                    }
                )
            })
            .await
            .expect("tracking");
        }
        // Into the tracking, past the settle (4 s).
        tool.wait_syncs(400, Duration::from_secs(900))
            .await
            .expect("SYNC");
        let s = solve().await;
        let miss = torus_control::mount::separation_arcsec(
            (ra_h * 15.0, dec_deg),
            (s.ra_h * 15.0, s.dec_deg),
        );
        // Past the test harness's capture: the figure belongs in the log.
        let _ = writeln!(
            std::io::stderr(),
            "over vcan: GOTO {ra_h:.4} h {dec_deg:+.3}°, the plate solve is {miss:.1}″ away"
        );
        misses.push(miss);
        if i == 0 {
            tool.send(Message::TelescopeSync {
                ra_h: s.ra_h as f32,
                dec_deg: s.dec_deg as f32,
            })
            .await;
            let r = refusal_of(
                tool.wait_for(HANG_GUARD, reply(TelescopeRequest::Sync))
                    .await,
            );
            assert_eq!(r, RefusalCode::None, "sync on {s:?}");
        }
    }
    // The unmodelled miss depends on the hour angle the stack has reached when the GOTO goes
    // out, and with SYNC stepped as fast as the VM runs that differs from run to run (89″ to
    // 170″ on Betelgeuse, 39″ to 116″ on Bellatrix after the sync): a gross check here, the
    // model's accuracy is the paused-clock test's (tests/mount.rs, 20 stars). A sync applied
    // with the wrong sign doubles the miss.
    assert!(
        misses[1] < 150.0,
        "GOTO misses {misses:?}: the model from the sync did not land the next GOTO"
    );
    let report = stack.stop("mount");
    assert_eq!(report["accepted"], 4, "{report}");
    assert_eq!(report["refused"], 2, "{report}");
}
