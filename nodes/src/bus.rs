//! The one bus interface every node is written against, and its two implementations:
//! Linux SocketCAN (`can0` on the mount, `vcan` in tests) and an in-memory hub for unit tests
//! and the single-process simulation. A node never knows which one carries it.
//!
//! The in-memory hub can also be given a real bus's timing ([`BusTiming`]): frames then take
//! their transmission time at the bit rate, one at a time, and when several nodes have frames
//! waiting the lowest id goes first, as in CAN arbitration. vcan has neither, so this is where
//! bus saturation — a babbling node with a low id starving everything above it — is tested.

use std::collections::VecDeque;
use std::future::Future;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, SystemTime};

use thiserror::Error;
use tokio::sync::{Notify, broadcast};
use torus_protocol::RawFrame;

#[derive(Debug, Error)]
pub enum BusError {
    // The message carries the I/O error (nodes log `{e}`), so it is not also a `source`: a
    // report of the chain would say it twice.
    #[error("bus I/O failed: {0}")]
    Io(std::io::Error),
    #[error("bus closed")]
    Closed,
    /// The reader fell behind and the bus dropped frames (socket buffer or hub capacity).
    #[error("{0} frames were lost because this node read too slowly")]
    Lagged(u64),
    /// A frame this stack does not use (extended id, remote or error frame, CAN FD).
    #[error("foreign frame ignored: {0}")]
    Foreign(String),
    /// The node's transmit queue is full: the bus is saturated, and frames with lower ids win
    /// every arbitration (SocketCAN says ENOBUFS).
    #[error("transmit queue full: the bus is saturated")]
    TransmitQueueFull,
}

impl From<std::io::Error> for BusError {
    fn from(e: std::io::Error) -> Self {
        BusError::Io(e)
    }
}

impl BusError {
    /// Whether the node can keep going (count it) or must stop.
    pub fn is_fatal(&self) -> bool {
        matches!(self, BusError::Closed)
    }
}

/// Send and receive classic CAN frames. `recv` must be cancel-safe (nodes `select!` on it).
pub trait CanBus: Send {
    fn send(&mut self, frame: RawFrame) -> impl Future<Output = Result<(), BusError>> + Send;
    fn recv(&mut self) -> impl Future<Output = Result<RawFrame, BusError>> + Send;
    /// The next frame and when it arrived (Unix time), for recorders: the kernel's receive
    /// time where the bus keeps one (SocketCAN with [`SocketCanBus::enable_timestamps`]),
    /// the bus's clock otherwise. Nodes do not need it: they act on SYNC, not on arrival times.
    fn recv_stamped(
        &mut self,
    ) -> impl Future<Output = Result<(RawFrame, SystemTime), BusError>> + Send {
        async move {
            let f = self.recv().await?;
            Ok((f, SystemTime::now()))
        }
    }
    /// The next frame and when it arrived on this host, for the nodes' wake-up latency: the
    /// kernel's receive time on SocketCAN, the moment it was put on the hub in memory.
    fn recv_arrival(
        &mut self,
    ) -> impl Future<Output = Result<(RawFrame, std::time::Instant), BusError>> + Send {
        async move {
            let f = self.recv().await?;
            Ok((f, std::time::Instant::now()))
        }
    }
    /// Human-readable name (interface or hub).
    fn name(&self) -> String;
}

/// The monotonic instant of a system-clock time in the recent past (a kernel timestamp).
fn instant_of(at: SystemTime) -> std::time::Instant {
    let now = std::time::Instant::now();
    let ago = SystemTime::now().duration_since(at).unwrap_or_default();
    now.checked_sub(ago).unwrap_or(now)
}

/// In-memory broadcast hub: every attached handle sees every frame sent by the others, in
/// order, like sockets on one CAN interface (a handle does not receive its own frames).
#[derive(Clone)]
pub struct MemoryHub {
    tx: broadcast::Sender<Carried>,
    next_id: std::sync::Arc<std::sync::atomic::AtomicU64>,
    epoch: Epoch,
    arbiter: Option<Arc<Arbiter>>,
}

/// A frame on the in-memory hub: who put it there, the frame, and when it arrived.
type Carried = (u64, RawFrame, std::time::Instant);

/// A real bus's timing for the in-memory hub.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BusTiming {
    /// Bits per second (1 Mbit/s is classic CAN's highest).
    pub bit_rate: u32,
    /// Frames each node may have waiting to be sent; a send beyond fails with
    /// [`BusError::TransmitQueueFull`] (SocketCAN's default `txqueuelen` is 10).
    pub transmit_queue: usize,
    /// Each node sends its frames in the order it queued them, as SocketCAN's default
    /// queueing discipline does, rather than its lowest id first (a CAN controller's
    /// prioritised mailboxes, or a `prio` qdisc). In FIFO order one frame that cannot win
    /// arbitration blocks everything its node queued after it.
    pub fifo: bool,
}

impl BusTiming {
    /// Classic CAN at 1 Mbit/s, 16 frames of transmit queue per node, lowest id first.
    pub const CLASSIC_1M: BusTiming = BusTiming {
        bit_rate: 1_000_000,
        transmit_queue: 16,
        fifo: false,
    };

    /// Bits on the wire of a classic data frame with an 11-bit id and `len` data bytes, with
    /// worst-case bit stuffing and the interframe space: 47 + 8n + ⌊(34 + 8n − 1)/4⌋ (135
    /// bits for 8 bytes, 55 for none).
    pub fn frame_bits(len: usize) -> u32 {
        let data = 8 * len.min(8) as u32;
        47 + data + (34 + data - 1) / 4
    }

    /// How long the bus is busy with a frame of `len` data bytes.
    pub fn frame_time(&self, len: usize) -> Duration {
        let bits = u64::from(Self::frame_bits(len));
        Duration::from_nanos(bits * 1_000_000_000 / u64::from(self.bit_rate.max(1)))
    }
}

/// The bus of a timed hub: each node's transmit queue, and the task that puts one frame at a
/// time on the wire, lowest id first.
struct Arbiter {
    timing: BusTiming,
    queues: Mutex<Vec<VecDeque<(tokio::time::Instant, RawFrame)>>>,
    wake: Notify,
}

impl Arbiter {
    fn queues(&self) -> std::sync::MutexGuard<'_, Vec<VecDeque<(tokio::time::Instant, RawFrame)>>> {
        // A panic elsewhere while holding the lock leaves whole queues behind: still usable.
        self.queues.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn enqueue(&self, from: u64, frame: RawFrame) -> Result<(), BusError> {
        let mut queues = self.queues();
        let i = usize::try_from(from).map_err(|_| BusError::Closed)?;
        if queues.len() <= i {
            queues.resize_with(i + 1, VecDeque::new);
        }
        let q = &mut queues[i];
        if q.len() >= self.timing.transmit_queue {
            return Err(BusError::TransmitQueueFull);
        }
        let at = tokio::time::Instant::now();
        // Lowest id first (equal ids in the order sent), unless the node's queue is a FIFO.
        let place = if self.timing.fifo {
            q.len()
        } else {
            q.partition_point(|(_, f)| f.id <= frame.id)
        };
        q.insert(place, (at, frame));
        drop(queues);
        self.wake.notify_one();
        Ok(())
    }

    /// The frame that wins the arbitration starting at `at`, among those queued by then:
    /// the lowest id; between equal ids (two nodes sending one id: an impostor), the one
    /// queued first.
    fn arbitrate(
        queues: &mut [VecDeque<(tokio::time::Instant, RawFrame)>],
        at: tokio::time::Instant,
    ) -> Option<(u64, RawFrame)> {
        let (winner, _) = queues
            .iter()
            .enumerate()
            .filter_map(|(i, q)| {
                q.front()
                    .filter(|(t, _)| *t <= at)
                    .map(|(t, f)| (i, (f.id, *t)))
            })
            .min_by_key(|&(i, key)| (key, i))?;
        let (_, frame) = queues[winner].pop_front()?;
        Some((winner as u64, frame))
    }

    /// Puts frames on the wire until every hub and handle is gone. Frames are delivered
    /// when their transmission ends (under tokio's paused clock, at the next millisecond:
    /// its timer's resolution; the bus's throughput is kept exactly all the same).
    async fn run(a: Arc<Arbiter>, tx: broadcast::Sender<Carried>) {
        let mut free_at = tokio::time::Instant::now();
        let mut wire: VecDeque<(tokio::time::Instant, u64, RawFrame)> = VecDeque::new();
        loop {
            let now = tokio::time::Instant::now();
            let queued = {
                let mut queues = a.queues();
                // Arbitrate every frame whose turn on the wire begins by now.
                while let Some(first) = queues
                    .iter()
                    .filter_map(|q| q.front().map(|(t, _)| *t))
                    .min()
                {
                    let start = free_at.max(first);
                    if start > now {
                        break;
                    }
                    let Some((from, frame)) = Self::arbitrate(&mut queues, start) else {
                        break;
                    };
                    free_at = start + a.timing.frame_time(frame.data().len());
                    wire.push_back((free_at, from, frame));
                }
                queues.iter().any(|q| !q.is_empty())
            };
            while let Some(&(done, from, frame)) = wire.front() {
                if done > now {
                    break;
                }
                wire.pop_front();
                // No receivers is not an error on a CAN bus either.
                let _ = tx.send((from, frame, std::time::Instant::now()));
            }
            let next = wire.front().map(|w| w.0).or(queued.then_some(free_at));
            // Only this task holds the bus: every hub and handle is gone.
            if Arc::strong_count(&a) == 1 && wire.is_empty() {
                return;
            }
            tokio::select! {
                _ = a.wake.notified() => {}
                _ = crate::timer::sleep_until(next) => {}
            }
        }
    }
}

/// The hub's clock for arrival times: tokio's (paused in tests, so a recording of a simulated
/// minute has a minute of timestamps), started at the Unix time the hub was made.
#[derive(Clone, Copy)]
struct Epoch {
    at: tokio::time::Instant,
    unix: SystemTime,
}

impl Epoch {
    fn now(&self) -> SystemTime {
        self.unix + self.at.elapsed()
    }
}

impl MemoryHub {
    /// `capacity` frames may be queued per reader before it lags.
    pub fn new(capacity: usize) -> Self {
        let (tx, _) = broadcast::channel(capacity.max(16));
        Self {
            tx,
            next_id: Default::default(),
            epoch: Epoch {
                at: tokio::time::Instant::now(),
                unix: SystemTime::now(),
            },
            arbiter: None,
        }
    }

    /// A hub with a real bus's timing: one frame at a time at `timing.bit_rate`, lowest id
    /// first. Must be made inside a tokio runtime (the bus is a task of it).
    pub fn timed(capacity: usize, timing: BusTiming) -> Self {
        let mut hub = Self::new(capacity);
        let arbiter = Arc::new(Arbiter {
            timing,
            queues: Mutex::new(Vec::new()),
            wake: Notify::new(),
        });
        tokio::spawn(Arbiter::run(arbiter.clone(), hub.tx.clone()));
        hub.arbiter = Some(arbiter);
        hub
    }

    pub fn attach(&self) -> MemoryBus {
        let me = self
            .next_id
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        MemoryBus {
            tx: self.tx.clone(),
            rx: self.tx.subscribe(),
            me,
            epoch: self.epoch,
            arbiter: self.arbiter.clone(),
        }
    }
}

pub struct MemoryBus {
    tx: broadcast::Sender<Carried>,
    rx: broadcast::Receiver<Carried>,
    me: u64,
    epoch: Epoch,
    arbiter: Option<Arc<Arbiter>>,
}

impl Drop for MemoryBus {
    fn drop(&mut self) {
        // Let a timed bus notice when its last handle is gone.
        if let Some(a) = &self.arbiter {
            a.wake.notify_one();
        }
    }
}

impl CanBus for MemoryBus {
    async fn send(&mut self, frame: RawFrame) -> Result<(), BusError> {
        if let Some(a) = &self.arbiter {
            return a.enqueue(self.me, frame);
        }
        // No receivers is not an error on a CAN bus either: the frame is simply not heard.
        let _ = self.tx.send((self.me, frame, std::time::Instant::now()));
        Ok(())
    }

    async fn recv(&mut self) -> Result<RawFrame, BusError> {
        Ok(self.recv_arrival().await?.0)
    }

    async fn recv_arrival(&mut self) -> Result<(RawFrame, std::time::Instant), BusError> {
        loop {
            match self.rx.recv().await {
                Ok((from, f, at)) if from != self.me => return Ok((f, at)),
                Ok(_) => continue,
                Err(broadcast::error::RecvError::Lagged(n)) => return Err(BusError::Lagged(n)),
                Err(broadcast::error::RecvError::Closed) => return Err(BusError::Closed),
            }
        }
    }

    async fn recv_stamped(&mut self) -> Result<(RawFrame, SystemTime), BusError> {
        let f = self.recv().await?;
        Ok((f, self.epoch.now()))
    }

    fn name(&self) -> String {
        "memory".into()
    }
}

/// A SocketCAN raw socket on `iface`.
pub struct SocketCanBus {
    socket: socketcan::tokio::CanSocket,
    iface: String,
    /// The kernel stamps each frame's arrival (SO_TIMESTAMPNS).
    stamped: bool,
}

impl SocketCanBus {
    pub fn open(iface: &str) -> Result<Self, BusError> {
        let socket = socketcan::tokio::CanSocket::open(iface).map_err(|e| {
            BusError::Io(std::io::Error::new(
                e.kind(),
                format!("opening CAN interface {iface}: {e}"),
            ))
        })?;
        enlarge_receive_buffer(&socket, iface);
        let mut bus = Self {
            socket,
            iface: iface.into(),
            stamped: false,
        };
        // Kernel arrival times make the nodes' wake-up latency the time from the frame's
        // arrival, not from when the reader was scheduled; without them it reads zero.
        if let Err(e) = bus.enable_timestamps() {
            tracing::debug!(%iface, "no kernel receive timestamps: {e}");
        }
        Ok(bus)
    }

    /// Have the kernel stamp every frame's arrival (SO_TIMESTAMPNS), for
    /// [`CanBus::recv_stamped`]: the time the frame reached the socket layer, not the time a
    /// busy reader got round to it.
    pub fn enable_timestamps(&mut self) -> Result<(), BusError> {
        use socketcan::SocketOptions;
        self.socket.set_recv_timestamp(true).map_err(|e| {
            BusError::Io(std::io::Error::new(
                e.kind(),
                format!("{}: SO_TIMESTAMPNS: {e}", self.iface),
            ))
        })?;
        self.stamped = true;
        Ok(())
    }
}

/// A received frame as this stack uses it: classic, data, 11-bit id.
fn classic_frame(f: &socketcan::CanFrame) -> Result<RawFrame, BusError> {
    use socketcan::{EmbeddedFrame, Frame, Id};
    if f.is_error_frame() {
        return Err(BusError::Foreign(format!("error frame {:X}", f.raw_id())));
    }
    if f.is_remote_frame() {
        return Err(BusError::Foreign(format!("remote frame {:X}", f.raw_id())));
    }
    match f.id() {
        Id::Standard(id) => {
            RawFrame::new(id.as_raw(), f.data()).map_err(|e| BusError::Foreign(e.to_string()))
        }
        Id::Extended(id) => Err(BusError::Foreign(format!("extended id {:X}", id.as_raw()))),
    }
}

/// What a CAN socket may queue unread, bytes (the kernel counts about 1 KiB per frame).
const RECEIVE_BUFFER: libc::c_int = 4 << 20;

/// Give the socket room for a burst while its node is busy: a full receive queue drops frames
/// silently (a reply among them). The default (about 200 frames) overflowed in a slow VM with
/// SYNC stepped as fast as the nodes answer. As root the system's cap is lifted
/// (SO_RCVBUFFORCE); otherwise the kernel grants up to net.core.rmem_max.
fn enlarge_receive_buffer(socket: &impl std::os::fd::AsRawFd, iface: &str) {
    let fd = socket.as_raw_fd();
    let size = RECEIVE_BUFFER;
    let set = |opt: libc::c_int| {
        // SAFETY: a valid socket descriptor, and a c_int option value of the right length.
        unsafe {
            libc::setsockopt(
                fd,
                libc::SOL_SOCKET,
                opt,
                (&size as *const libc::c_int).cast(),
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            ) == 0
        }
    };
    if !set(libc::SO_RCVBUFFORCE) && !set(libc::SO_RCVBUF) {
        tracing::debug!(%iface, "CAN receive buffer left at the system default");
    }
}

impl CanBus for SocketCanBus {
    async fn send(&mut self, frame: RawFrame) -> Result<(), BusError> {
        use socketcan::EmbeddedFrame;
        let id = socketcan::StandardId::new(frame.id)
            .ok_or_else(|| BusError::Foreign(format!("id {:X} is not 11-bit", frame.id)))?;
        let f = socketcan::CanFrame::new(id, frame.data())
            .ok_or_else(|| BusError::Foreign("payload longer than 8 bytes".into()))?;
        self.socket.write_frame(f).await?;
        Ok(())
    }

    async fn recv(&mut self) -> Result<RawFrame, BusError> {
        let f = self.socket.read_frame().await?;
        classic_frame(&f)
    }

    async fn recv_arrival(&mut self) -> Result<(RawFrame, std::time::Instant), BusError> {
        if !self.stamped {
            let f = self.recv().await?;
            return Ok((f, std::time::Instant::now()));
        }
        let (f, at) = self.socket.read_frame_with_timestamp().await?;
        Ok((classic_frame(&f)?, instant_of(at)))
    }

    async fn recv_stamped(&mut self) -> Result<(RawFrame, SystemTime), BusError> {
        if !self.stamped {
            let f = self.recv().await?;
            return Ok((f, SystemTime::now()));
        }
        let (f, at) = self.socket.read_frame_with_timestamp().await?;
        Ok((classic_frame(&f)?, at))
    }

    fn name(&self) -> String {
        self.iface.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn memory_hub_delivers_to_others_not_to_self() {
        let hub = MemoryHub::new(64);
        let mut a = hub.attach();
        let mut b = hub.attach();
        let f = RawFrame::new(0x123, &[1, 2, 3]).expect("frame");
        a.send(f).await.expect("send");
        assert_eq!(b.recv().await.expect("recv"), f);
        let g = RawFrame::new(0x124, &[]).expect("frame");
        b.send(g).await.expect("send");
        assert_eq!(
            a.recv().await.expect("recv"),
            g,
            "a skips nothing but its own frames"
        );
    }

    fn frame(id: u16) -> RawFrame {
        RawFrame::new(id, &[0xAA; 8]).expect("frame")
    }

    #[test]
    fn frame_times_are_those_of_classic_can() {
        assert_eq!(BusTiming::frame_bits(8), 135);
        assert_eq!(BusTiming::frame_bits(0), 55);
        let t = BusTiming::CLASSIC_1M;
        assert_eq!(t.frame_time(8), Duration::from_micros(135));
    }

    /// Send `n` frames of `id` as fast as the transmit queue takes them.
    async fn send_all(bus: &mut MemoryBus, id: u16, n: usize) {
        let mut sent = 0;
        while sent < n {
            match bus.send(frame(id)).await {
                Ok(()) => sent += 1,
                Err(BusError::TransmitQueueFull) => {
                    tokio::time::sleep(Duration::from_millis(1)).await
                }
                Err(e) => panic!("{e}"),
            }
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_timed_bus_carries_frames_at_its_bit_rate() {
        let hub = MemoryHub::timed(64, BusTiming::CLASSIC_1M);
        let mut a = hub.attach();
        let mut b = hub.attach();
        let t0 = tokio::time::Instant::now();
        let n = 2000;
        let send = async { send_all(&mut a, 0x123, n).await };
        let recv = async {
            for _ in 0..n {
                b.recv().await.expect("recv");
            }
            t0.elapsed()
        };
        let ((), took) = tokio::join!(send, recv);
        // 2000 × 135 µs = 270 ms, delivered at the paused clock's 1 ms resolution.
        let ms = took.as_secs_f64() * 1e3;
        assert!((270.0..=272.0).contains(&ms), "{ms} ms for {n} frames");
    }

    #[tokio::test(start_paused = true)]
    async fn the_lowest_id_wins_arbitration() {
        let hub = MemoryHub::timed(64, BusTiming::CLASSIC_1M);
        let mut high = hub.attach();
        let mut low = hub.attach();
        let mut rx = hub.attach();
        for _ in 0..5 {
            high.send(frame(0x300)).await.expect("queued");
        }
        for _ in 0..5 {
            low.send(frame(0x100)).await.expect("queued");
        }
        let mut order = Vec::new();
        for _ in 0..10 {
            order.push(rx.recv().await.expect("recv").id);
        }
        assert_eq!(order, [[0x100; 5], [0x300; 5]].concat());
    }

    #[tokio::test(start_paused = true)]
    async fn a_babbling_low_id_starves_the_rest_until_it_stops() {
        let hub = MemoryHub::timed(8192, BusTiming::CLASSIC_1M);
        let mut babbler = hub.attach();
        let mut node = hub.attach();
        let mut rx = hub.attach();
        let (stop, mut stopped) = tokio::sync::watch::channel(false);
        let babble = tokio::spawn(async move {
            while !*stopped.borrow() {
                if babbler.send(frame(0x010)).await.is_err() {
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_millis(1)) => {}
                        _ = stopped.changed() => {}
                    }
                }
            }
        });
        tokio::time::sleep(Duration::from_millis(5)).await;
        // The node's frames queue up behind the flood, then its queue is full.
        let mut queued = 0;
        while node.send(frame(0x200)).await.is_ok() {
            queued += 1;
        }
        assert_eq!(queued, BusTiming::CLASSIC_1M.transmit_queue);
        let mut babbled = 0u32;
        let during = async {
            loop {
                let f = rx.recv().await.expect("recv");
                assert_eq!(f.id, 0x010, "only the babbler is heard while it babbles");
                babbled += 1;
            }
        };
        let _ = tokio::time::timeout(Duration::from_millis(500), during).await;
        // At full rate: 505 ms since it started / 135 µs = 3740 frames.
        assert!(
            (3725..=3745).contains(&babbled),
            "{babbled} frames in 505 ms"
        );
        stop.send(true).expect("babbler alive");
        babble.await.expect("babbler");
        let mut heard = 0;
        while heard < queued {
            if rx.recv().await.expect("recv").id == 0x200 {
                heard += 1;
            }
        }
    }

    #[tokio::test]
    async fn slow_reader_is_told_it_lagged() {
        let hub = MemoryHub::new(16);
        let mut a = hub.attach();
        let mut b = hub.attach();
        for i in 0..40u16 {
            a.send(RawFrame::new(i, &[]).expect("frame"))
                .await
                .expect("send");
        }
        assert!(matches!(b.recv().await, Err(BusError::Lagged(_))));
        assert!(b.recv().await.is_ok(), "and then carries on");
    }
}
