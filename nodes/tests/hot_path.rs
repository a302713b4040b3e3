//! The control path allocates nothing once it runs: every node of both axes on the in-memory
//! bus, warmed up, then a thousand cycles with every heap allocation on this thread counted.
//! The nodes all run as tasks of this test's single-threaded runtime, so what this thread
//! allocates is what they allocate (and the test's own waiting, which allocates nothing).

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use common::*;
use torus_control::axis::Axis;
use torus_protocol::Message;
use torus_protocol::can::{AxisMask, SetpointMode};
use torus_protocol::nodes::NodeIds;

/// The system allocator, counting this thread's allocations while `COUNTING` is set.
struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: the thread-locals may be gone while a thread exits.
    let on = COUNTING.try_with(Cell::get).unwrap_or(false);
    if on {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call is forwarded to the system allocator unchanged.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Both axes running the stack for 1000 cycles after a warm-up, the ascension on its velocity
/// loop and the declination on its position loop; every allocation on this thread counted.
async fn allocations_in_1000_cycles(
    velocity: impl Fn(Axis) -> torus_control::controller::Controller,
) -> u64 {
    let meas = torus_control::plant::MeasurementConfig {
        quantise: true,
        edge_timing: true,
        ..Default::default()
    };
    // Real-time SYNC and wall-clock supervision, as on the mount (under the paused clock).
    let (plan, plant) = setup_laws(torus_nodes::sync::SyncMode::RealTime, true, meas, velocity);
    // The simulator's own record of the truth (for figures) is not the control path.
    torus_nodes::plant::lock(&plant).set_recording(false);
    let sys = spawn((plan, plant));
    let ids = NodeIds::default();
    let within = Duration::from_secs(60);
    let mut tool = sys.tool(ids.tool).expect("tool");
    tool.enable(AxisMask::BOTH, within).await.expect("enabled");
    for (axis, mode, value) in [
        (Axis::Ascension, SetpointMode::Velocity, 2.0),
        (Axis::Declination, SetpointMode::Position, 5.0),
    ] {
        tool.send(Message::Setpoint {
            node: ids.axis(axis.index()).controller,
            mode,
            seq: 1,
            value,
        })
        .await;
    }
    // Warm up: buffers grow to their size, the solver's workspace settles, every heartbeat
    // and timing frame has gone out once.
    tool.wait_syncs(500, within).await.expect("SYNC");
    ALLOCATIONS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(true));
    tool.wait_syncs(1000, within).await.expect("SYNC");
    COUNTING.with(|c| c.set(false));
    let allocations = ALLOCATIONS.with(Cell::get);
    let report = sys.shutdown().await;
    assert!(
        report.drivers.iter().flatten().all(|d| d.fault.is_none()),
        "{report:?}"
    );
    allocations
}

#[tokio::test(start_paused = true)]
async fn a_thousand_cycles_of_the_pid_stack_allocate_nothing() {
    let n = allocations_in_1000_cycles(|a| pid(a, torus_control::axis::LoopKind::Velocity)).await;
    assert_eq!(n, 0, "the control path allocated {n} times in 1000 cycles");
}

/// The shipped MPC allocates one small table per solve inside Clarabel (its timers' map of
/// sub-timers, cleared and refilled at every solve; clarabel 0.11 has no way to switch them
/// off): served from the allocator's free list, with memory locked and never trimmed. Nothing
/// else on the path allocates.
#[tokio::test(start_paused = true)]
async fn the_mpc_stack_allocates_only_clarabels_timer_table_once_a_solve() {
    let n = allocations_in_1000_cycles(mpc_velocity).await;
    // One MPC solves (the ascension's velocity loop); the declination's follows, unsolved.
    assert!(
        n <= 1000 + 10,
        "{n} allocations in 1000 cycles of one MPC solve each"
    );
}
