//! A connection to an in-memory bus for a thread of normal priority (the bridge, a tool, the
//! simulator's status line) that shares no lock with the real-time thread the nodes run on.
//!
//! The hub's channel takes a lock on every send and on a reader's wait. A reader of normal
//! priority preempted while it holds that lock — a CPU hog is enough — would hold up the next
//! real-time send for as long as the hog runs (priority inversion: 20 ms seen). Here a task on
//! the real-time side is the hub's reader and writer; it trades frames with the other side
//! through two lock-free queues, and wakes it through an `eventfd` (a system call, no user-space
//! lock). A side that falls behind loses frames, counted as [`BusError::Lagged`], as on the hub.

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crossbeam_queue::ArrayQueue;
use tokio::io::Interest;
use tokio::io::unix::AsyncFd;
use torus_protocol::RawFrame;

use crate::bus::{BusError, CanBus};

/// Frames each way that may wait for the other side.
const DEPTH: usize = 4096;

/// One direction: the frames, when each arrived, and the other side's doorbell.
struct Lane {
    frames: ArrayQueue<(RawFrame, std::time::Instant)>,
    bell: AsyncFd<OwnedFd>,
    lost: AtomicU64,
}

impl Lane {
    fn new() -> std::io::Result<Self> {
        Ok(Self {
            frames: ArrayQueue::new(DEPTH),
            bell: eventfd()?,
            lost: AtomicU64::new(0),
        })
    }

    /// Queue a frame (the caller rings). Ringing only when the queue looked empty lost
    /// wake-ups: between that look and the push the reader could take the last frame and go
    /// to sleep, and the frame pushed then stayed unseen — and every later push found the
    /// queue not empty, so the reader never woke again (an unprivileged `torus sim` under
    /// load: its status reader stopped at cycle 280 while the nodes ran 22 000 more). So
    /// every push is followed by a ring; a reader that is awake only finds the bell set.
    fn put(&self, frame: RawFrame, at: std::time::Instant) {
        if self.frames.push((frame, at)).is_err() {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Queue a frame and ring.
    fn push(&self, frame: RawFrame, at: std::time::Instant) {
        self.put(frame, at);
        ring(&self.bell);
    }

    /// The next frame, waiting for one; the frames lost since the last call first, as
    /// `Lagged`.
    async fn pop(&self) -> Result<(RawFrame, std::time::Instant), BusError> {
        loop {
            let lost = self.lost.swap(0, Ordering::Relaxed);
            if lost > 0 {
                return Err(BusError::Lagged(lost));
            }
            if let Some(f) = self.frames.pop() {
                return Ok(f);
            }
            let mut ready = self.bell.readable().await.map_err(BusError::Io)?;
            // Reset the bell before looking again: a ring from now on wakes the next wait.
            if !drain(&self.bell) {
                ready.clear_ready();
            }
        }
    }
}

fn eventfd() -> std::io::Result<AsyncFd<OwnedFd>> {
    // SAFETY: a plain system call; the descriptor is owned from here on.
    let raw = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
    if raw < 0 {
        return Err(std::io::Error::last_os_error());
    }
    // SAFETY: `raw` is a new descriptor nobody else owns; the OwnedFd keeps it open for as
    // long as the AsyncFd that owns it.
    unsafe {
        AsyncFd::register_with_interest(OwnedFd::from_raw_fd(raw), Interest::READABLE)
            .map_err(std::io::Error::from)
    }
}

fn ring(bell: &AsyncFd<OwnedFd>) {
    let one: u64 = 1;
    // SAFETY: writing 8 bytes from a u64 to our own eventfd; a full counter (EAGAIN) means
    // it is already ringing.
    unsafe {
        libc::write(
            bell.get_ref().as_raw_fd(),
            (&one as *const u64).cast(),
            std::mem::size_of::<u64>(),
        );
    }
}

/// Read the bell's count (resetting it); whether it had rung.
fn drain(bell: &AsyncFd<OwnedFd>) -> bool {
    let mut count = [0u8; 8];
    // SAFETY: reading 8 bytes into an 8-byte buffer from our own eventfd.
    let n = unsafe { libc::read(bell.get_ref().as_raw_fd(), count.as_mut_ptr().cast(), 8) };
    n == 8
}

struct Lanes {
    /// Hub → the outside.
    out: Lane,
    /// The outside → hub.
    inward: Lane,
}

/// The outside's end: a [`CanBus`] for any thread.
pub struct RelayBus {
    lanes: Arc<Lanes>,
    name: String,
}

impl CanBus for RelayBus {
    async fn send(&mut self, frame: RawFrame) -> Result<(), BusError> {
        self.lanes.inward.push(frame, std::time::Instant::now());
        Ok(())
    }

    async fn recv(&mut self) -> Result<RawFrame, BusError> {
        Ok(self.lanes.out.pop().await?.0)
    }

    async fn recv_arrival(&mut self) -> Result<(RawFrame, std::time::Instant), BusError> {
        self.lanes.out.pop().await
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}

/// Connect `bus` (an attachment to the hub) to the outside through a relay task spawned on
/// `runtime` (the nodes' real-time runtime). The task ends when the [`RelayBus`] is dropped
/// and the hub closes, or the hub closes.
pub fn relay<B: CanBus + 'static>(
    runtime: &tokio::runtime::Handle,
    mut bus: B,
) -> std::io::Result<RelayBus> {
    let name = format!("{} (relayed)", bus.name());
    // Each doorbell is registered with the runtime that waits on it: the real-time side must
    // not be woken by a reactor of normal priority.
    let out = Lane::new()?;
    let inward = {
        let _inside = runtime.enter();
        Lane::new()?
    };
    let lanes = Arc::new(Lanes { out, inward });
    let inside = lanes.clone();
    runtime.spawn(async move {
        // Look now and then whether the outside is still there.
        let mut check = tokio::time::interval(std::time::Duration::from_millis(500));
        loop {
            // The outside gone: nobody to relay for.
            if Arc::strong_count(&inside) == 1 {
                return;
            }
            tokio::select! {
                got = bus.recv_arrival() => {
                    // The frame and every one queued behind it, then one ring for them all
                    // once the nodes woken with this relay have run: waking a thread on
                    // another CPU is what costs (tens of µs in a VM), not queueing.
                    let mut ring_now = false;
                    let mut got = Some(got);
                    while let Some(g) = got.take() {
                        match g {
                            Ok((f, at)) => {
                                inside.out.put(f, at);
                                ring_now = true;
                            }
                            Err(BusError::Lagged(n)) => {
                                inside.out.lost.fetch_add(n, Ordering::Relaxed);
                                ring_now = true;
                            }
                            Err(e) if e.is_fatal() => return,
                            Err(_) => {}
                        }
                        got = tokio::select! {
                            biased;
                            g = bus.recv_arrival() => Some(g),
                            () = std::future::ready(()) => None,
                        };
                    }
                    if ring_now {
                        tokio::task::yield_now().await;
                        ring(&inside.out.bell);
                    }
                },
                got = inside.inward.pop() => match got {
                    Ok((f, _)) => {
                        let _ = bus.send(f).await;
                    }
                    Err(BusError::Lagged(_)) => {}
                    Err(_) => return,
                },
                _ = check.tick() => {}
            }
        }
    });
    Ok(RelayBus { lanes, name })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::MemoryHub;

    #[tokio::test]
    async fn frames_cross_both_ways_in_order() {
        let hub = MemoryHub::new(64);
        let mut node = hub.attach();
        let mut outside = relay(&tokio::runtime::Handle::current(), hub.attach()).expect("relay");
        for i in 0..10u16 {
            node.send(RawFrame::new(0x100 + i, &[i as u8]).expect("frame"))
                .await
                .expect("send");
        }
        for i in 0..10u16 {
            assert_eq!(outside.recv().await.expect("recv").id, 0x100 + i);
        }
        outside
            .send(RawFrame::new(0x200, &[]).expect("frame"))
            .await
            .expect("send");
        assert_eq!(node.recv().await.expect("recv").id, 0x200);
    }

    #[tokio::test]
    async fn an_outside_that_falls_behind_is_told_what_it_lost() {
        let hub = MemoryHub::new(2 * DEPTH);
        let mut node = hub.attach();
        let mut outside = relay(&tokio::runtime::Handle::current(), hub.attach()).expect("relay");
        let n = DEPTH + 100;
        for _ in 0..n {
            node.send(RawFrame::new(0x100, &[]).expect("frame"))
                .await
                .expect("send");
        }
        // Let the relay task move them: it runs when this task waits.
        let mut got = 0;
        let mut lost = 0;
        while got + lost < n as u64 {
            match outside.recv().await {
                Ok(_) => got += 1,
                Err(BusError::Lagged(k)) => lost += k,
                Err(e) => panic!("{e}"),
            }
        }
        assert_eq!(lost, 100);
        assert_eq!(got, DEPTH as u64);
    }
}
