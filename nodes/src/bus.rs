//! The one bus interface every node is written against, and its two implementations:
//! Linux SocketCAN (`can0` on the mount, `vcan` in tests) and an in-memory hub for unit tests
//! and the single-process simulation. A node never knows which one carries it.

use std::future::Future;
use std::time::SystemTime;

use thiserror::Error;
use tokio::sync::broadcast;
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
    /// Human-readable name (interface or hub).
    fn name(&self) -> String;
}

/// In-memory broadcast hub: every attached handle sees every frame sent by the others, in
/// order, like sockets on one CAN interface (a handle does not receive its own frames).
#[derive(Clone)]
pub struct MemoryHub {
    tx: broadcast::Sender<(u64, RawFrame)>,
    next_id: std::sync::Arc<std::sync::atomic::AtomicU64>,
    epoch: Epoch,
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
        }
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
        }
    }
}

pub struct MemoryBus {
    tx: broadcast::Sender<(u64, RawFrame)>,
    rx: broadcast::Receiver<(u64, RawFrame)>,
    me: u64,
    epoch: Epoch,
}

impl CanBus for MemoryBus {
    async fn send(&mut self, frame: RawFrame) -> Result<(), BusError> {
        // No receivers is not an error on a CAN bus either: the frame is simply not heard.
        let _ = self.tx.send((self.me, frame));
        Ok(())
    }

    async fn recv(&mut self) -> Result<RawFrame, BusError> {
        loop {
            match self.rx.recv().await {
                Ok((from, f)) if from != self.me => return Ok(f),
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
        Ok(Self {
            socket,
            iface: iface.into(),
            stamped: false,
        })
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
