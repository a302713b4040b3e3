//! The Linux backends against a fake kernel (temp-dir sysfs tree with the kernel's rules, GPIO
//! line double with release-on-close), and a driver node on them.

mod common;

use std::time::Duration;

use torus_nodes::bus::MemoryHub;
use torus_nodes::driver::DriverNode;
use torus_nodes::hardware::{DriveHardware, EncoderHardware};
use torus_nodes::linux::fake::{FakeKernel, FakeLine};
use torus_nodes::linux::{CounterEncoder, LinuxDrive, OutputLine, PwmChannel};
use torus_nodes::node::Port;
use torus_nodes::plan::StopSignal;
use torus_nodes::system::Tool;
use torus_protocol::Message;
use torus_protocol::can::{AxisMask, DriveState, FaultCode, MountCommandKind};

fn kernel(delay: u32) -> (tempfile::TempDir, FakeKernel) {
    let dir = tempfile::tempdir().expect("tempdir");
    let k = FakeKernel::new(dir.path(), delay).expect("fake kernel");
    (dir, k)
}

fn drive(
    k: &FakeKernel,
    dir: &FakeLine,
    en: &FakeLine,
) -> LinuxDrive<FakeKernel, torus_nodes::linux::fake::HeldLine> {
    let pwm = PwmChannel::open(
        k.clone(),
        &k.root.join("pwmchip0"),
        1,
        "hardware.ascension.pwm",
    )
    .expect("pwm");
    LinuxDrive::new(pwm, dir.request(), en.request(), 0.5, 350_000.0).expect("drive")
}

#[test]
fn export_waits_for_the_channel_and_missing_devices_name_key_and_path() {
    let (_d, k) = kernel(5);
    let pwm =
        PwmChannel::open(k.clone(), &k.root.join("pwmchip0"), 0, "key").expect("export with delay");
    assert_eq!(pwm.state(), (0, 0, false));
    let err = PwmChannel::open(
        k.clone(),
        &k.root.join("pwmchip7"),
        0,
        "hardware.declination.pwm_chip",
    )
    .err()
    .expect("missing chip");
    let msg = err.to_string();
    assert!(
        msg.contains("hardware.declination.pwm_chip") && msg.contains("pwmchip7"),
        "{msg}"
    );
    let err = PwmChannel::open(
        k.clone(),
        &k.root.join("pwmchip0"),
        5,
        "hardware.x.pwm_channel",
    )
    .err()
    .expect("no channel 5");
    assert!(err.to_string().contains("hardware.x.pwm_channel"), "{err}");
}

#[tokio::test]
async fn frequency_becomes_period_with_kernel_safe_write_order() {
    let (_d, k) = kernel(0);
    let (dir, en) = (FakeLine::default(), FakeLine::default());
    let mut d = drive(&k, &dir, &en);
    d.set_enabled(true).await.expect("enable");
    assert!(en.is_high());
    d.write(1, 100_000.0).await.expect("100 kHz");
    assert_eq!(d.pwm.state(), (10_000, 5_000, true));
    assert!(dir.is_high(), "positive = forward");
    // 350 kHz: the new period (2857) is below the old duty (5000): duty must go first.
    d.write(2, 350_000.0)
        .await
        .expect("350 kHz (a wrong order would get EINVAL)");
    assert_eq!(d.pwm.state(), (2_857, 1_429, true));
    d.write(3, -50_000.0).await.expect("-50 kHz");
    assert_eq!(d.pwm.state(), (20_000, 10_000, true));
    assert!(!dir.is_high(), "negative = reverse");
    d.write(4, 2e6).await.expect("clamped");
    assert_eq!(d.pwm.state().0, 2_857, "clamped to 350 kHz");
    d.write(5, 0.0).await.expect("0 Hz");
    assert!(
        !d.pwm.state().2,
        "0 Hz disables the output instead of an infinite period"
    );
    d.write(6, f64::NAN).await.expect("NaN");
    assert!(!d.pwm.state().2);
    let log = k.log.lock().expect("log").clone();
    let i = log
        .iter()
        .position(|(f, v)| f == "duty_cycle" && v == "1429")
        .expect("duty write");
    let j = log
        .iter()
        .position(|(f, v)| f == "period" && v == "2857")
        .expect("period write");
    assert!(i < j, "duty before period when shrinking: {log:?}");
}

#[tokio::test]
async fn disabling_drops_output_then_enable_and_a_released_line_goes_low() {
    let (_d, k) = kernel(0);
    let (dir, en) = (FakeLine::default(), FakeLine::default());
    let mut d = drive(&k, &dir, &en);
    d.set_enabled(true).await.expect("enable");
    d.write(1, 100_000.0).await.expect("run");
    d.set_enabled(false).await.expect("disable");
    assert!(!en.is_high() && !d.pwm.state().2);
    // While disabled, commands do not start the output.
    d.write(2, 100_000.0).await.expect("ignored");
    assert!(!d.pwm.state().2);
    d.set_enabled(true).await.expect("enable");
    assert!(en.is_high());
    drop(d);
    assert!(!en.is_high(), "exit drops enable");
    // A crash: the kernel closes the request; the pull-down takes the line low.
    let mut held = en.request();
    held.set(true).expect("set");
    assert!(en.is_high());
    drop(held);
    assert!(!en.is_high(), "released line is low");
}

#[tokio::test]
async fn counter_unwraps_and_detects_jumps_and_stuck_counts() {
    let (_d, k) = kernel(0);
    let mut c = CounterEncoder::open(
        k.clone(),
        &k.root.join("counter0/count0"),
        "hardware.ascension.counter",
    )
    .expect("counter");
    k.set_count(65_530);
    assert_eq!(c.read(0).await.expect("read").counts, 0);
    k.set_count(5); // over the 65535 ceiling: +11
    assert_eq!(c.read(1).await.expect("read").counts, 11);
    k.set_count(65_534); // back under: −7
    assert_eq!(c.read(2).await.expect("read").counts, 4);
    assert_eq!(
        c.read(3).await.expect("read").edge_age_s,
        None,
        "sysfs counts carry no edge time"
    );
    k.set_count(30_000);
    assert!(
        c.read(3)
            .await
            .expect_err("jump")
            .to_string()
            .contains("jumped")
    );
    // Stuck: driven but unchanged for too long.
    let mut c =
        CounterEncoder::open(k.clone(), &k.root.join("counter0/count0"), "k").expect("counter");
    c.stuck_after = 3;
    c.expect_motion(true);
    let mut err = None;
    for cycle in 0..10 {
        if let Err(e) = c.read(cycle).await {
            err = Some(e);
            break;
        }
    }
    assert!(err.expect("stuck detected").to_string().contains("stuck"));
    let e = CounterEncoder::open(
        k.clone(),
        &k.root.join("counter3/count0"),
        "hardware.declination.counter",
    )
    .err()
    .expect("missing");
    assert!(
        e.to_string().contains("hardware.declination.counter")
            && e.to_string().contains("counter3"),
        "{e}"
    );
}

/// A driver node on the Linux backends: the enable line drops and the PWM stops when the
/// controller goes silent, on e-stop, and when the node stops.
async fn sync(t: &mut Tool<torus_nodes::bus::MemoryBus>, cycle: &mut u32) -> u32 {
    *cycle += 1;
    t.send(Message::Sync { cycle: *cycle }).await;
    *cycle
}

#[tokio::test(start_paused = true)]
async fn driver_node_drops_enable_on_fault_estop_and_exit() {
    let (_d, k) = kernel(0);
    let (dir, en) = (FakeLine::default(), FakeLine::default());
    let hub = MemoryHub::new(256);
    let (stop, signal) = StopSignal::pair();
    let node = DriverNode {
        id: 2,
        axis: 0,
        hw: drive(&k, &dir, &en),
        timing: common::timing(false),
        limit_hz: 350_000,
    };
    let task = tokio::spawn(node.run(hub.attach(), signal.wait()));
    let mut t = Tool {
        port: Port::new(hub.attach(), 9),
    };
    let mut cycle = 0u32;
    sync(&mut t, &mut cycle).await;
    t.send(Message::MountCommand {
        command: MountCommandKind::Enable,
        axes: AxisMask::ASCENSION,
    })
    .await;
    for _ in 0..5 {
        let c = sync(&mut t, &mut cycle).await;
        t.send(Message::DriveCommand {
            node: 2,
            hz: 120_000,
            seq: c as u16,
        })
        .await;
        t.wait_for(Duration::from_secs(1), |m| {
            matches!(m, Message::DriveStatus { .. })
        })
        .await;
    }
    assert!(en.is_high() && k.root.join("pwmchip0/pwm1/enable").exists());
    assert_eq!(
        std::fs::read_to_string(k.root.join("pwmchip0/pwm1/period"))
            .expect("period")
            .trim(),
        "8333"
    );
    // Controller silent: 4 SYNCs without a command.
    for _ in 0..4 {
        sync(&mut t, &mut cycle).await;
    }
    let f = t
        .wait_for(Duration::from_secs(1), |m| {
            matches!(
                m,
                Message::Fault {
                    code: FaultCode::CommandTimeout,
                    ..
                }
            )
        })
        .await;
    assert!(f.is_some());
    assert!(!en.is_high(), "enable dropped on fault");
    assert_eq!(
        std::fs::read_to_string(k.root.join("pwmchip0/pwm1/enable"))
            .expect("enable")
            .trim(),
        "0"
    );
    // Clear, enable, run, e-stop.
    t.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::ASCENSION,
    })
    .await;
    t.send(Message::MountCommand {
        command: MountCommandKind::Enable,
        axes: AxisMask::ASCENSION,
    })
    .await;
    let c = sync(&mut t, &mut cycle).await;
    t.send(Message::DriveCommand {
        node: 2,
        hz: 50_000,
        seq: c as u16,
    })
    .await;
    let st = t
        .wait_for(Duration::from_secs(1), |m| {
            matches!(
                m,
                Message::DriveStatus {
                    state: DriveState::Enabled,
                    ..
                }
            )
        })
        .await;
    assert!(st.is_some() && en.is_high());
    t.send(Message::EStop { source: 9 }).await;
    t.wait_for(Duration::from_secs(1), |m| {
        matches!(
            m,
            Message::Fault {
                code: FaultCode::EStop,
                ..
            }
        )
    })
    .await;
    assert!(!en.is_high(), "enable dropped on e-stop");
    // Exit.
    t.send(Message::MountCommand {
        command: MountCommandKind::ClearFaults,
        axes: AxisMask::ASCENSION,
    })
    .await;
    t.send(Message::MountCommand {
        command: MountCommandKind::Enable,
        axes: AxisMask::ASCENSION,
    })
    .await;
    let _ = stop.send(true);
    let _ = task.await;
    assert!(!en.is_high(), "enable dropped on exit");
}
