//! A babbling node and impostors on a bus with real timing: the in-memory hub carries frames
//! at 1 Mbit/s, one at a time, lowest id first (`BusTiming::CLASSIC_1M`), with SYNC from the
//! 10 ms timer and wall-clock supervision, on tokio's paused clock. vcan has no bit rate, so
//! this is where starvation and the time to a safe state are measured; `tests/vcan/` of the
//! workspace shows the same behaviour among real processes, without timing.

mod common;

use std::time::Duration;

use common::*;
use tokio::sync::watch;
use torus_nodes::bus::{BusError, BusTiming, CanBus, MemoryBus, MemoryHub};
use torus_nodes::plan::Attach;
use torus_nodes::plant::lock;
use torus_nodes::sync::SyncMode;
use torus_nodes::system::{RunningSystem, Tool, answer_every_sync};
use torus_protocol::can::{
    AxisMask, AxisState, EDGE_AGE_UNKNOWN, FaultCode, MountCommandKind, SetpointMode,
};
use torus_protocol::nodes::NodeIds;
use torus_protocol::{Message, RawFrame};

const LONG: Duration = Duration::from_secs(60);
const VELOCITY: f32 = 5.0;

/// The stack on a 1 Mbit/s bus, both axes running at [`VELOCITY`], and a tool (node 9).
async fn running_on_a_timed_bus(timing: BusTiming) -> (RunningSystem, Tool<MemoryBus>, MemoryHub) {
    let (plan, plant) = setup(SyncMode::RealTime, true);
    let hub = MemoryHub::timed(8192, timing);
    let h = hub.clone();
    let attach: Attach<MemoryBus> = std::sync::Arc::new(move || Ok(h.attach()));
    let sys = RunningSystem::spawn_on(plan, plant, attach).expect("spawn");
    let ids = NodeIds::default();
    let mut tool = sys.tool(ids.tool).expect("tool");
    tool.wait_syncs(5, LONG).await.expect("SYNC runs");
    tool.enable(AxisMask::BOTH, LONG).await.expect("enabled");
    for axis in 0..2 {
        set_velocity(&mut tool, axis, VELOCITY).await;
    }
    tool.wait_syncs(200, LONG).await.expect("running");
    for axis in 0..2 {
        let v = velocity(&sys, axis);
        assert!(
            (v - f64::from(VELOCITY)).abs() < 0.05,
            "axis {axis} at {v} deg/s"
        );
    }
    (sys, tool, hub)
}

async fn set_velocity(tool: &mut Tool<MemoryBus>, axis: u8, value: f32) {
    let ids = NodeIds::default();
    tool.send(Message::Setpoint {
        node: ids.axis(axis).controller,
        mode: SetpointMode::Velocity,
        seq: 1,
        value,
    })
    .await;
}

fn velocity(sys: &RunningSystem, axis: usize) -> f64 {
    lock(&sys.plant).truth(axis).expect("axis").1
}

fn drive_hz(sys: &RunningSystem, axis: usize) -> f64 {
    lock(&sys.plant).truth(axis).expect("axis").2
}

/// Poll the plant every millisecond until axis `axis`'s drive output is zero; how long that
/// took, or `None` after `within`.
async fn time_to_zero_drive(
    sys: &RunningSystem,
    axis: usize,
    within: Duration,
) -> Option<Duration> {
    let t0 = tokio::time::Instant::now();
    while t0.elapsed() < within {
        if drive_hz(sys, axis) == 0.0 {
            return Some(t0.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    None
}

/// A device stuck transmitting `id` at the full rate of the bus until `stop`.
fn babble(
    mut bus: MemoryBus,
    id: u16,
    mut stop: watch::Receiver<bool>,
) -> tokio::task::JoinHandle<u64> {
    tokio::spawn(async move {
        let frame = RawFrame::new(id, &[0xFF; 8]).expect("frame");
        let mut sent = 0;
        while !*stop.borrow() {
            match bus.send(frame).await {
                Ok(()) => sent += 1,
                // Its queue is full: the bus is as busy as it can be.
                Err(BusError::TransmitQueueFull) => tokio::select! {
                    _ = tokio::time::sleep(Duration::from_millis(1)) => {}
                    _ = stop.changed() => {}
                },
                Err(e) => panic!("babbler: {e}"),
            }
        }
        sent
    })
}

/// Once the bus is quiet (a frame the abuser queued before it stopped may still be on its way),
/// clear the faults, enable, and run `axis` again: it must reach the velocity.
async fn clear_enable_and_run(sys: &RunningSystem, tool: &mut Tool<MemoryBus>, axis: usize) {
    tool.wait_syncs(3, LONG).await.expect("SYNC");
    tool.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::BOTH,
    })
    .await;
    tool.enable(AxisMask::BOTH, LONG).await.expect("enabled");
    set_velocity(tool, axis as u8, VELOCITY).await;
    tool.wait_syncs(300, LONG).await.expect("running");
    let v = velocity(sys, axis);
    assert!(
        (v - f64::from(VELOCITY)).abs() < 0.05,
        "axis {axis} recovered to {v} deg/s"
    );
}

/// What each controller of `nodes` says of its fault once the bus carries it: the fault bits
/// of its status, and the code and detail of its fault report (sent again until the bus
/// takes it).
async fn reported_faults(tool: &mut Tool<MemoryBus>, nodes: &[u8]) -> Vec<(u16, FaultCode, u32)> {
    let mut bits = vec![None; nodes.len()];
    let mut report = vec![None; nodes.len()];
    tool.wait_for(LONG, |m| {
        match *m {
            Message::AxisStatus {
                node,
                state: AxisState::Fault,
                faults,
                ..
            } => {
                if let Some(i) = nodes.iter().position(|&n| n == node) {
                    bits[i] = Some(faults);
                }
            }
            Message::Fault { node, code, detail } => {
                if let Some(i) = nodes.iter().position(|&n| n == node) {
                    report[i] = Some((code, detail));
                }
            }
            _ => {}
        }
        !bits.contains(&None) && !report.contains(&None)
    })
    .await
    .expect("the faults are reported");
    bits.into_iter()
        .zip(report)
        .filter_map(|(b, r)| Some((b?, r?.0, r?.1)))
        .collect()
}

async fn reported_fault(tool: &mut Tool<MemoryBus>, node: u8) -> (u16, FaultCode, u32) {
    reported_faults(tool, &[node]).await[0]
}

/// A babbler at id 0x07F wins every arbitration against the declination's frames (ids 0x080
/// and up) and loses every one against the ascension's (below 0x07F): the declination is
/// starved into its safe state within its watchdog time with a fault naming the babbler,
/// the ascension runs on undisturbed, and clear + enable recovers once the bus is quiet.
#[tokio::test(start_paused = true)]
async fn a_babbling_node_starves_only_the_ids_above_it_and_the_axis_stops_safely() {
    let (sys, mut tool, hub) = running_on_a_timed_bus(BusTiming::CLASSIC_1M).await;
    let ids = NodeIds::default();
    let period = Duration::from_secs_f64(TS);
    const BABBLER: u16 = 0x07F;

    let (stop, stopped) = watch::channel(false);
    let babbler = babble(hub.attach(), BABBLER, stopped);
    let to_zero = time_to_zero_drive(&sys, 1, Duration::from_secs(1))
        .await
        .expect("the declination drive stopped");
    // Its watchdog: three SYNCs without a command, tripping on the fourth; plus the last
    // command of the cycle the flood began in, and the paused clock's 1 ms.
    let watchdog = period * (timing(true).watchdog_periods + 2) + Duration::from_millis(1);
    assert!(
        to_zero <= watchdog,
        "declination stopped after {to_zero:?} (watchdog {watchdog:?})"
    );
    println!(
        "declination drive at zero {:.1} ms after the babbling began",
        to_zero.as_secs_f64() * 1e3
    );

    // The ascension keeps its speed through a second of flood.
    let mut worst: f64 = 0.0;
    for _ in 0..100 {
        tokio::time::sleep(period).await;
        worst = worst.max((velocity(&sys, 0) - f64::from(VELOCITY)).abs());
        assert_ne!(drive_hz(&sys, 0), 0.0, "the ascension is driven throughout");
    }
    assert!(
        worst < 0.05,
        "ascension off its speed by {worst} deg/s under the flood"
    );
    stop.send(true).expect("babbler");
    let babbled = babbler.await.expect("babbler");
    assert!(
        babbled > 7000,
        "{babbled} frames: the bus's full rate for over a second"
    );

    // Once the bus is quiet the faults get out: the declination controller's names the babbler.
    let reported = reported_fault(&mut tool, ids.declination.controller).await;
    let flood = (
        FaultCode::BusFlood.bit() as u16,
        FaultCode::BusFlood,
        u32::from(BABBLER),
    );
    assert_eq!(reported, flood);
    clear_enable_and_run(&sys, &mut tool, 1).await;

    let rep = sys.shutdown().await;
    let asc = rep.controllers[0].expect("ascension");
    assert_eq!(asc.fault, None, "the ascension never faulted");
    assert!(asc.bus.floods > 0, "it saw the flood: {:?}", asc.bus);
    assert!(
        rep.controllers[1].expect("declination").bus.send_errors > 0,
        "starved"
    );
}

/// The declination's drive output is zero within a period (and the bus's few ms) of an
/// impostor's first frame; how long it took.
async fn declination_stops_within_a_period(sys: &RunningSystem) -> Duration {
    let to_zero = time_to_zero_drive(sys, 1, Duration::from_secs(1))
        .await
        .expect("the declination drive stopped");
    let period = Duration::from_secs_f64(TS);
    assert!(
        to_zero <= period + Duration::from_millis(5),
        "stopped after {to_zero:?}"
    );
    to_zero
}

/// A second encoder answering the declination's SYNC with its own counts: the controller
/// sees two samples for one cycle, uses neither, stops the axis in that cycle with
/// `Impostor`, and runs again after clear + enable once the impostor is gone.
#[tokio::test(start_paused = true)]
async fn an_impostor_encoder_is_caught_in_the_cycle_it_answers() {
    let (sys, mut tool, hub) = running_on_a_timed_bus(BusTiming::CLASSIC_1M).await;
    let ids = NodeIds::default();
    let encoder = ids.declination.encoder;
    let (stop, fake) = answer_every_sync(hub.attach(), 1, move |cycle| {
        let sample = Message::EncoderSample {
            node: encoder,
            counts: 123_456,
            seq: cycle as u16,
            edge_age_us: EDGE_AGE_UNKNOWN,
        };
        sample.encode().expect("valid sample")
    });
    let to_zero = declination_stops_within_a_period(&sys).await;
    println!(
        "declination drive at zero {:.1} ms after the impostor began",
        to_zero.as_secs_f64() * 1e3
    );
    let reported = reported_fault(&mut tool, ids.declination.controller).await;
    let impostor = FaultCode::Impostor;
    assert_eq!(
        reported,
        (impostor.bit() as u16, impostor, u32::from(encoder))
    );
    // Held at zero while the impostor keeps answering.
    tool.wait_syncs(50, LONG).await.expect("SYNC");
    assert_eq!(drive_hz(&sys, 1), 0.0);
    stop.send(true).expect("impostor");
    assert!(fake.await.expect("impostor") > 50);
    clear_enable_and_run(&sys, &mut tool, 1).await;
    let rep = sys.shutdown().await;
    assert_eq!(rep.controllers[0].expect("ascension").fault, None);
    let dec = rep.controllers[1].expect("declination");
    assert!(dec.conflicting_samples > 50, "{dec:?}");
    assert_eq!(dec.fault, None, "cleared");
}

/// A second controller commanding the declination's drive: two different commands for one
/// cycle, so the drive drops its enable line and latches `Impostor`.
#[tokio::test(start_paused = true)]
async fn an_impostor_controller_makes_the_drive_drop_its_enable() {
    let (sys, mut tool, hub) = running_on_a_timed_bus(BusTiming::CLASSIC_1M).await;
    let ids = NodeIds::default();
    let driver = ids.declination.driver;
    let (stop, fake) = answer_every_sync(hub.attach(), 1, move |cycle| {
        let command = Message::DriveCommand {
            node: driver,
            hz: 120_000,
            seq: cycle as u16,
        };
        command.encode().expect("valid command")
    });
    let to_zero = declination_stops_within_a_period(&sys).await;
    println!(
        "declination drive at zero {:.1} ms after the impostor controller began",
        to_zero.as_secs_f64() * 1e3
    );
    let fault = tool
        .wait_for(
            LONG,
            |m| matches!(m, Message::Fault { node, .. } if *node == driver),
        )
        .await;
    assert!(
        matches!(
            fault,
            Some(Message::Fault {
                code: FaultCode::Impostor,
                ..
            })
        ),
        "{fault:?}"
    );
    tool.wait_syncs(20, LONG).await.expect("SYNC");
    assert_eq!(
        drive_hz(&sys, 1),
        0.0,
        "latched: the impostor's commands are not applied"
    );
    stop.send(true).expect("impostor");
    fake.await.expect("impostor");
    clear_enable_and_run(&sys, &mut tool, 1).await;
    let rep = sys.shutdown().await;
    assert_eq!(rep.drivers[0].expect("ascension").fault, None);
}

/// The same babbler where each node's frames leave in the order queued (SocketCAN's default
/// queueing discipline): the SYNC producer's heartbeat (0x0E3) cannot win against 0x07F, and
/// every SYNC queued behind it waits too. Both axes lose SYNC, and both drives stop on the
/// wall-clock backstop; the controllers name the flood. Safe, but the whole mount stops: the
/// reason a mount box gives can0 a priority queue (docs/deployment.md).
#[tokio::test(start_paused = true)]
async fn in_fifo_order_one_starved_frame_blocks_sync_and_every_drive_stops_on_its_backstop() {
    let fifo = BusTiming {
        fifo: true,
        ..BusTiming::CLASSIC_1M
    };
    let (sys, mut tool, hub) = running_on_a_timed_bus(fifo).await;
    let ids = NodeIds::default();
    let (stop, stopped) = watch::channel(false);
    let babbler = babble(hub.attach(), 0x07F, stopped);
    // SYNC stops at the producer's next heartbeat (within its 100 ms period), and each drive
    // stops on its backstop after the last command it heard.
    let t = timing(true);
    let backstop = Duration::from_millis(t.heartbeat_period_ms + t.sync_loss_ms)
        + 2 * Duration::from_secs_f64(TS);
    let t0 = tokio::time::Instant::now();
    let mut stopped_at = [None; 2];
    while stopped_at.contains(&None) && t0.elapsed() < Duration::from_secs(2) {
        for (axis, at) in stopped_at.iter_mut().enumerate() {
            if at.is_none() && drive_hz(&sys, axis) == 0.0 {
                *at = Some(t0.elapsed());
            }
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    for (axis, at) in stopped_at.iter().enumerate() {
        let t = at.expect("drive stopped");
        assert!(t <= backstop, "axis {axis} stopped after {t:?}");
        println!(
            "FIFO order: axis {axis} drive at zero {:.0} ms after the babbling began",
            t.as_secs_f64() * 1e3
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    stop.send(true).expect("babbler");
    babbler.await.expect("babbler");
    let controllers = [ids.ascension.controller, ids.declination.controller];
    let flood = FaultCode::BusFlood;
    assert_eq!(
        reported_faults(&mut tool, &controllers).await,
        [(flood.bit() as u16, flood, 0x07F); 2]
    );
    clear_enable_and_run(&sys, &mut tool, 0).await;
    let rep = sys.shutdown().await;
    for d in &rep.drivers {
        assert_eq!(d.expect("driver").fault, None, "cleared");
    }
}
