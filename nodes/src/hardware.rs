//! Hardware behind the encoder and driver nodes, in the spirit of ros2_control: a node calls
//! `read()`/`write()` on its backend and a small lifecycle (`set_enabled`) without knowing
//! whether a motor, a simulated plant in the same process, or a plant process at the end of a
//! UDP link answers.

use std::future::Future;
use std::net::SocketAddr;
use std::time::Duration;

use thiserror::Error;
use tokio::net::UdpSocket;
use torus_protocol::plant_link::{self, MAX_DATAGRAM, PlantReply, PlantRequest};

use crate::plant::{SharedPlant, lock};

#[derive(Debug, Error)]
pub enum HwError {
    #[error("hardware I/O failed: {0}")]
    Io(#[from] std::io::Error),
    #[error("hardware did not answer within {0:?}")]
    Timeout(Duration),
    #[error("hardware answered nonsense: {0}")]
    Protocol(String),
}

/// One encoder sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderReading {
    /// Counts since power-up.
    pub counts: i64,
    /// Time from the last count edge to the sample, s, where the interface timestamps edges
    /// (a counter-timer capture: the M/T velocity measurement); `None` where it cannot.
    pub edge_age_s: Option<f64>,
}

/// An incremental encoder.
pub trait EncoderHardware: Send {
    /// Sample for control cycle `cycle`.
    fn read(&mut self, cycle: u32) -> impl Future<Output = Result<EncoderReading, HwError>> + Send;
}

/// A PWM-frequency drive with an enable line.
pub trait DriveHardware: Send {
    /// Output `hz` (signed) from control cycle `cycle` on.
    fn write(&mut self, cycle: u32, hz: f64) -> impl Future<Output = Result<(), HwError>> + Send;
    /// Power stage on/off. Disabling also zeroes the output.
    fn set_enabled(&mut self, on: bool) -> impl Future<Output = Result<(), HwError>> + Send;
}

/// Simulated encoder on a plant in the same process.
pub struct SimEncoder {
    pub plant: SharedPlant,
    pub axis: usize,
}

impl EncoderHardware for SimEncoder {
    async fn read(&mut self, cycle: u32) -> Result<EncoderReading, HwError> {
        let (counts, edge_age_s) = lock(&self.plant)
            .read_encoder(self.axis, cycle)
            .ok_or_else(|| HwError::Protocol(format!("no axis {}", self.axis)))?;
        Ok(EncoderReading { counts, edge_age_s })
    }
}

/// Simulated drive on a plant in the same process.
pub struct SimDrive {
    pub plant: SharedPlant,
    pub axis: usize,
    enabled: bool,
    last_cycle: u32,
}

impl SimDrive {
    pub fn new(plant: SharedPlant, axis: usize) -> Self {
        Self {
            plant,
            axis,
            enabled: false,
            last_cycle: 0,
        }
    }
}

impl DriveHardware for SimDrive {
    async fn write(&mut self, cycle: u32, hz: f64) -> Result<(), HwError> {
        self.last_cycle = cycle;
        let hz = if self.enabled { hz } else { 0.0 };
        lock(&self.plant)
            .set_drive(self.axis, cycle, hz)
            .ok_or_else(|| HwError::Protocol(format!("no axis {}", self.axis)))
    }

    async fn set_enabled(&mut self, on: bool) -> Result<(), HwError> {
        self.enabled = on;
        if !on {
            let c = self.last_cycle;
            lock(&self.plant).set_drive(self.axis, c, 0.0);
        }
        Ok(())
    }
}

/// Client end of the plant link (the plant runs in its own process).
pub struct PlantLink {
    socket: UdpSocket,
    next_id: u32,
    timeout: Duration,
}

impl PlantLink {
    pub async fn connect(plant: SocketAddr, timeout: Duration) -> Result<Self, HwError> {
        let bind: SocketAddr = if plant.is_ipv4() {
            "127.0.0.1:0"
        } else {
            "[::1]:0"
        }
        .parse()
        .map_err(|e| HwError::Protocol(format!("{e}")))?;
        let socket = UdpSocket::bind(bind).await?;
        socket.connect(plant).await?;
        Ok(Self {
            socket,
            next_id: 1,
            timeout,
        })
    }

    pub async fn call(&mut self, req: PlantRequest) -> Result<PlantReply, HwError> {
        let id = self.next_id;
        self.next_id = self.next_id.wrapping_add(1);
        let bytes = plant_link::encode(id, &req).map_err(|e| HwError::Protocol(e.to_string()))?;
        self.socket.send(&bytes).await?;
        let mut buf = [0u8; MAX_DATAGRAM];
        let deadline = tokio::time::Instant::now() + self.timeout;
        loop {
            let n = tokio::time::timeout_at(deadline, self.socket.recv(&mut buf))
                .await
                .map_err(|_| HwError::Timeout(self.timeout))??;
            match plant_link::decode::<PlantReply>(&buf[..n]) {
                Ok((rid, reply)) if rid == id => {
                    return match reply {
                        PlantReply::Error(e) => Err(HwError::Protocol(e)),
                        r => Ok(r),
                    };
                }
                // A late answer to an earlier, timed-out request: skip it.
                Ok(_) => continue,
                Err(e) => return Err(HwError::Protocol(e.to_string())),
            }
        }
    }
}

/// Encoder read over the plant link.
pub struct LinkEncoder {
    pub link: PlantLink,
    pub axis: u8,
}

impl EncoderHardware for LinkEncoder {
    async fn read(&mut self, cycle: u32) -> Result<EncoderReading, HwError> {
        match self
            .link
            .call(PlantRequest::ReadEncoder {
                axis: self.axis,
                cycle,
            })
            .await?
        {
            PlantReply::Encoder {
                counts, edge_age_s, ..
            } => match edge_age_s {
                Some(a) if !(a.is_finite() && a >= 0.0) => {
                    Err(HwError::Protocol(format!("edge age {a} s is not a time")))
                }
                _ => Ok(EncoderReading { counts, edge_age_s }),
            },
            other => Err(HwError::Protocol(format!(
                "expected Encoder, got {other:?}"
            ))),
        }
    }
}

/// Drive over the plant link.
pub struct LinkDrive {
    pub link: PlantLink,
    pub axis: u8,
    enabled: bool,
    last_cycle: u32,
}

impl LinkDrive {
    pub fn new(link: PlantLink, axis: u8) -> Self {
        Self {
            link,
            axis,
            enabled: false,
            last_cycle: 0,
        }
    }
}

impl DriveHardware for LinkDrive {
    async fn write(&mut self, cycle: u32, hz: f64) -> Result<(), HwError> {
        self.last_cycle = cycle;
        let hz = if self.enabled { hz } else { 0.0 };
        match self
            .link
            .call(PlantRequest::SetDrive {
                axis: self.axis,
                cycle,
                hz,
            })
            .await?
        {
            PlantReply::Ack => Ok(()),
            other => Err(HwError::Protocol(format!("expected Ack, got {other:?}"))),
        }
    }

    async fn set_enabled(&mut self, on: bool) -> Result<(), HwError> {
        self.enabled = on;
        if !on {
            let c = self.last_cycle;
            self.write(c, 0.0).await?;
        }
        Ok(())
    }
}

/// Serve the plant link: the plant-simulator process's main loop. Returns on socket error.
pub async fn serve_plant(socket: UdpSocket, plant: SharedPlant) -> std::io::Result<()> {
    let mut buf = [0u8; MAX_DATAGRAM];
    let mut malformed: u64 = 0;
    loop {
        let (n, from) = socket.recv_from(&mut buf).await?;
        let (id, reply) = match plant_link::decode::<PlantRequest>(&buf[..n]) {
            Ok((id, req)) => (id, answer(&plant, req)),
            Err(e) => {
                malformed += 1;
                tracing::warn!(%from, malformed, "dropping plant-link datagram: {e}");
                continue;
            }
        };
        match plant_link::encode(id, &reply) {
            Ok(bytes) => {
                socket.send_to(&bytes, from).await?;
            }
            Err(e) => tracing::error!("cannot encode plant reply: {e}"),
        }
    }
}

fn answer(plant: &SharedPlant, req: PlantRequest) -> PlantReply {
    if let Err(e) = req.validate() {
        return PlantReply::Error(e.to_string());
    }
    let mut p = lock(plant);
    match req {
        PlantRequest::ReadEncoder { axis, cycle } => match p.read_encoder(axis.into(), cycle) {
            Some((counts, edge_age_s)) => PlantReply::Encoder {
                axis,
                cycle,
                counts,
                edge_age_s,
            },
            None => PlantReply::Error(format!("no axis {axis}")),
        },
        PlantRequest::SetDrive { axis, cycle, hz } => match p.set_drive(axis.into(), cycle, hz) {
            Some(()) => PlantReply::Ack,
            None => PlantReply::Error(format!("no axis {axis}")),
        },
        PlantRequest::SetLoad { axis, hz } => match p.set_load(axis.into(), hz) {
            Some(()) => PlantReply::Ack,
            None => PlantReply::Error(format!("no axis {axis}")),
        },
        PlantRequest::Truth { axis } => {
            let ts = p.ts();
            match (p.truth(axis.into()), p.cycle(axis.into())) {
                (Some((pos, vel, u)), Some(c)) => PlantReply::Truth {
                    axis,
                    time_s: f64::from(c) * ts,
                    position_deg: pos,
                    velocity_deg_s: vel,
                    applied_hz: u,
                },
                _ => PlantReply::Error(format!("no axis {axis}")),
            }
        }
    }
}
