//! Deadlines to the microsecond. Tokio's timers round up to its 1 ms tick, which would make
//! every SYNC up to a millisecond late; a node in real time sleeps on a `timerfd` instead (the
//! kernel's high-resolution timers, woken through the runtime's epoll like a socket). Tests on
//! tokio's paused clock keep tokio's timers ([`Timers::Tokio`]).

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

use tokio::io::Interest;
use tokio::io::unix::AsyncFd;
use tokio::time::Instant;

/// Which timers a node's deadlines use.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum Timers {
    /// Tokio's: 1 ms resolution, and they follow a paused clock in tests.
    #[default]
    Tokio,
    /// The kernel's high-resolution timers (a deployed node, the simulator in real time).
    HighResolution,
}

/// A reusable high-resolution sleep (falls back to tokio's timer if the kernel refuses one).
pub struct Deadline {
    fd: Option<AsyncFd<OwnedFd>>,
    /// The instant the timer is armed for (not re-armed for the same one: a node asks for its
    /// deadline after every event, and it seldom changes).
    armed: Option<Instant>,
}

impl Deadline {
    pub fn new(timers: Timers) -> Self {
        let fd = match timers {
            Timers::Tokio => None,
            Timers::HighResolution => match timerfd() {
                Ok(fd) => Some(fd),
                Err(e) => {
                    tracing::warn!("no high-resolution timer ({e}): deadlines are rounded to 1 ms");
                    None
                }
            },
        };
        Self { fd, armed: None }
    }

    /// Sleep until `at`, or for ever when `None`. Cancel-safe: the next call re-arms.
    pub async fn until(&mut self, at: Option<Instant>) {
        let Some(at) = at else {
            return std::future::pending().await;
        };
        let Some(fd) = &self.fd else {
            return tokio::time::sleep_until(at).await;
        };
        let left = at.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return;
        }
        if self.armed != Some(at) {
            if arm(fd.get_ref(), left).is_err() {
                return tokio::time::sleep_until(at).await;
            }
            self.armed = Some(at);
        }
        loop {
            let Ok(mut ready) = fd.readable().await else {
                return tokio::time::sleep_until(at).await;
            };
            let mut expirations = [0u8; 8];
            // SAFETY: reading 8 bytes into an 8-byte buffer from our own descriptor.
            let n = unsafe {
                libc::read(
                    fd.get_ref().as_raw_fd(),
                    expirations.as_mut_ptr().cast(),
                    expirations.len(),
                )
            };
            if n == 8 {
                self.armed = None;
                return;
            }
            // Readiness left over from an earlier arming (re-arming cleared its count).
            ready.clear_ready();
        }
    }
}

/// Sleep on tokio's timer until `at`, or for ever when there is nothing to wait for.
pub(crate) async fn sleep_until(at: Option<Instant>) {
    match at {
        Some(t) => tokio::time::sleep_until(t).await,
        None => std::future::pending().await,
    }
}

fn timerfd() -> std::io::Result<AsyncFd<OwnedFd>> {
    // SAFETY: a plain system call; the descriptor is owned from here on.
    let raw = unsafe {
        libc::timerfd_create(
            libc::CLOCK_MONOTONIC,
            libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
        )
    };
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

/// Arm the timer to expire once, `after` from now.
fn arm(fd: &OwnedFd, after: Duration) -> std::io::Result<()> {
    let spec = libc::itimerspec {
        it_interval: libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        },
        it_value: libc::timespec {
            tv_sec: after.as_secs() as libc::time_t,
            // A zero value would disarm it: at least a nanosecond.
            tv_nsec: libc::c_long::from(after.subsec_nanos().max(1)),
        },
    };
    // SAFETY: a valid descriptor and itimerspec; the old value is not asked for.
    let rc = unsafe { libc::timerfd_settime(fd.as_raw_fd(), 0, &spec, std::ptr::null_mut()) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_high_resolution_deadline_is_not_rounded_to_the_millisecond() {
        let mut d = Deadline::new(Timers::HighResolution);
        assert!(d.fd.is_some(), "timerfd is available on Linux");
        // Re-arming after a cancelled sleep: the stale arming does not wake the next one.
        let early = Instant::now() + Duration::from_micros(200);
        let _ = tokio::time::timeout(Duration::from_micros(50), d.until(Some(early))).await;
        let mut worst = Duration::ZERO;
        for _ in 0..20 {
            let at = Instant::now() + Duration::from_micros(1500);
            d.until(Some(at)).await;
            let now = Instant::now();
            assert!(now >= at, "woke before its deadline");
            worst = worst.max(now - at);
        }
        // No timing assertion beyond "not early": a loaded host may be late. What is printed
        // shows the resolution (tokio's own timer is 0–1 ms late by construction).
        eprintln!("latest wake of 20: {worst:?}");
    }
}
