//! Real-time scheduling for the control path (`[realtime]` in `config/torus.toml`).
//!
//! The path SYNC → encoder sample → controller → drive command runs on threads of its own
//! ([`ControlThread`]) with a real-time policy (`SCHED_FIFO` by default), each node kind at its
//! priority, memory locked, optionally pinned to CPUs. Everything else of a process — the
//! bridge, gateways, recorders, the web server, the threads that write logs and files — runs at
//! normal priority on other threads, so that it can never starve the loop; threads the control
//! runtime starts for blocking work are put back to normal priority as they start.
//!
//! Without the privilege a node says once, clearly, what was not granted and how to grant it,
//! and carries on at normal priority (the simulator's world clock keeps a stalled simulation
//! from faulting; a deployed node's supervision still stops its motor if it falls behind).

use std::future::Future;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};

/// Scheduling policy of the control path.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// `SCHED_FIFO`: runs until it blocks or a higher priority wakes.
    Fifo,
    /// `SCHED_RR`: as FIFO, with round-robin time slices among equal priorities.
    Rr,
    /// `SCHED_OTHER`: no real-time scheduling (the kernel's fair share).
    Other,
}

/// `[realtime.priority]`: the real-time priority (1–99) of each node kind's thread.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Priorities {
    pub sync: u8,
    pub encoder: u8,
    pub controller: u8,
    pub driver: u8,
    pub mount: u8,
}

/// `[realtime]`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    pub policy: Policy,
    pub priority: Priorities,
    /// Lock the process's memory (`mlockall`) and pre-fault the control threads' stacks, so
    /// that no page fault lands on the hot path.
    pub lock_memory: bool,
    /// CPUs the control threads may run on (empty: any).
    pub cpus: Vec<usize>,
    /// The cycle's budget, µs: a wake-up, a handler or a SYNC → drive command path longer
    /// than this is counted and logged.
    pub cycle_budget_us: u32,
    /// Optional: hold the CPUs out of idle states that take longer than this to wake from
    /// (PM QoS, `/dev/cpu_dma_latency`) while the process runs; `None`: leave it to the kernel.
    #[serde(default)]
    pub cpu_dma_latency_us: Option<u32>,
}

impl Default for RealtimeConfig {
    /// Normal scheduling, nothing locked: what a test or a library user gets unless it asks.
    fn default() -> Self {
        Self {
            policy: Policy::Other,
            priority: Priorities {
                sync: 49,
                encoder: 48,
                controller: 47,
                driver: 46,
                mount: 40,
            },
            lock_memory: false,
            cpus: Vec::new(),
            cycle_budget_us: 1000,
            cpu_dma_latency_us: None,
        }
    }
}

impl RealtimeConfig {
    /// The first setting that makes no sense: its key (under `realtime.`) and why.
    pub fn check(&self) -> Result<(), (String, String)> {
        let p = &self.priority;
        for (key, v) in [
            ("sync", p.sync),
            ("encoder", p.encoder),
            ("controller", p.controller),
            ("driver", p.driver),
            ("mount", p.mount),
        ] {
            if !(1..=99).contains(&v) {
                return Err((
                    format!("priority.{key}"),
                    format!("must be 1..=99 (a real-time priority), got {v}"),
                ));
            }
        }
        let cpus = available_cpus();
        if let Some(c) = self.cpus.iter().find(|c| **c >= 1024) {
            return Err(("cpus".into(), format!("CPU {c} is not a CPU number")));
        }
        if let Some(n) = cpus
            && let Some(c) = self.cpus.iter().find(|c| **c >= n)
        {
            return Err((
                "cpus".into(),
                format!("CPU {c} does not exist here (CPUs 0..={})", n - 1),
            ));
        }
        if self.cycle_budget_us == 0 || self.cycle_budget_us > 1_000_000 {
            return Err((
                "cycle_budget_us".into(),
                format!("must be 1..=1000000 µs, got {}", self.cycle_budget_us),
            ));
        }
        Ok(())
    }

    pub fn cycle_budget(&self) -> std::time::Duration {
        std::time::Duration::from_micros(u64::from(self.cycle_budget_us))
    }

    fn priority_of(&self, kind: ControlKind) -> u8 {
        let p = &self.priority;
        match kind {
            ControlKind::Sync => p.sync,
            ControlKind::Encoder => p.encoder,
            ControlKind::Controller => p.controller,
            ControlKind::Driver => p.driver,
            ControlKind::Mount => p.mount,
            // Every node on one thread: the most urgent of them sets its priority.
            ControlKind::AllNodes | ControlKind::Plant => {
                p.sync.max(p.encoder).max(p.controller).max(p.driver)
            }
        }
    }
}

/// What a control thread runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControlKind {
    Sync,
    Encoder,
    Controller,
    Driver,
    Mount,
    /// Every node of the bus on one thread (the simulator: they stall together or not at all).
    AllNodes,
    /// The simulated hardware (`torus node plant`): it answers the encoders and drives as
    /// their devices would, so it runs above every node.
    Plant,
}

/// What the kernel granted a control thread.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Granted {
    /// E.g. `SCHED_FIFO 48`, or `SCHED_OTHER`.
    pub scheduling: String,
    pub realtime: bool,
    pub memory_locked: bool,
    /// The CPUs the thread is pinned to (`None`: not pinned).
    pub cpus: Option<Vec<usize>>,
    /// What was asked for and refused, each with how to grant it.
    pub refused: Vec<String>,
}

fn available_cpus() -> Option<usize> {
    std::thread::available_parallelism().ok().map(|n| n.get())
}

/// How to grant what was refused, for the messages (the shipped systemd units grant these).
fn how_rtprio(priority: u8) -> String {
    format!(
        "grant it with LimitRTPRIO={priority} (or more) in the systemd unit (deploy/systemd/torus-node@.service grants 49), `ulimit -r {priority}` in the shell that starts torus, or the capability CAP_SYS_NICE"
    )
}
const HOW_MEMLOCK: &str = "grant it with LimitMEMLOCK=infinity in the systemd unit (the shipped units do), `ulimit -l unlimited`, or the capability CAP_IPC_LOCK";

/// Say `message` once per process for `key` (a node applies its policy on every start of a
/// control thread; the operator needs to read it once).
fn say_once(slot: &'static OnceLock<()>, message: &str) {
    if slot.set(()).is_ok() {
        tracing::warn!("{message}");
    }
}

/// Apply `cfg` for `kind` to the calling thread: policy and priority, CPU affinity, and (once
/// per process) locked memory. What is refused is said once and left out; nothing fails.
pub fn apply_to_current_thread(cfg: &RealtimeConfig, kind: ControlKind) -> Granted {
    static SAID_SCHED: OnceLock<()> = OnceLock::new();
    static SAID_CPUS: OnceLock<()> = OnceLock::new();
    let mut refused = Vec::new();
    let priority = cfg.priority_of(kind);
    let (scheduling, realtime) = match cfg.policy {
        Policy::Other => ("SCHED_OTHER".to_string(), false),
        policy => {
            let (name, code) = match policy {
                Policy::Rr => ("SCHED_RR", libc::SCHED_RR),
                _ => ("SCHED_FIFO", libc::SCHED_FIFO),
            };
            match set_scheduler(code, i32::from(priority)) {
                Ok(()) => (format!("{name} {priority}"), true),
                Err(e) => {
                    let m = format!(
                        "real-time scheduling not granted ({name} priority {priority} for the {kind:?} thread: {e}): the control loop runs at normal priority, and a busy host can delay it; {}",
                        how_rtprio(priority)
                    );
                    say_once(&SAID_SCHED, &m);
                    refused.push(m);
                    ("SCHED_OTHER".to_string(), false)
                }
            }
        }
    };
    let cpus = if cfg.cpus.is_empty() {
        None
    } else {
        match set_affinity(&cfg.cpus) {
            Ok(()) => Some(cfg.cpus.clone()),
            Err(e) => {
                let m = format!(
                    "CPU affinity {:?} not applied ({e}): the control thread may run on any CPU",
                    cfg.cpus
                );
                say_once(&SAID_CPUS, &m);
                refused.push(m);
                None
            }
        }
    };
    if let Some(us) = cfg.cpu_dma_latency_us
        && let Err(m) = hold_cpu_latency(us)
    {
        refused.push(m);
    }
    let memory_locked = if cfg.lock_memory {
        match lock_memory() {
            Ok(()) => {
                prefault_stack();
                true
            }
            Err(m) => {
                refused.push(m.clone());
                false
            }
        }
    } else {
        false
    };
    Granted {
        scheduling,
        realtime,
        memory_locked,
        cpus,
        refused,
    }
}

/// Put the calling thread back to normal scheduling (threads a control runtime starts for
/// blocking work: file writes must not run at the loop's priority).
pub fn reset_current_thread_to_normal() {
    let _ = set_scheduler(libc::SCHED_OTHER, 0);
    if let Some(n) = available_cpus() {
        let all: Vec<usize> = (0..n).collect();
        let _ = set_affinity(&all);
    }
}

fn set_scheduler(policy: libc::c_int, priority: libc::c_int) -> std::io::Result<()> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: `pthread_self` is the calling thread; `param` is a valid sched_param.
    let rc = unsafe { libc::pthread_setschedparam(libc::pthread_self(), policy, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(std::io::Error::from_raw_os_error(rc))
    }
}

fn set_affinity(cpus: &[usize]) -> std::io::Result<()> {
    // SAFETY: cpu_set_t is plain data; CPU_ZERO/CPU_SET write within it for cpu < 1024
    // (checked by `RealtimeConfig::check`).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_ZERO(&mut set);
        for &c in cpus.iter().filter(|c| **c < 1024) {
            libc::CPU_SET(c, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
            Ok(())
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
}

/// Whether the process holds `capability` (a bit of CapEff in /proc/self/status).
fn has_capability(bit: u32) -> bool {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .is_some_and(|caps| caps & (1 << bit) != 0)
}

const CAP_IPC_LOCK: u32 = 14;

/// Lock every page of the process, now and later, and keep the allocator from handing memory
/// back (a page given back is a page fault next time). Once per process; later calls return
/// the first outcome. Refused unless the lock cannot run out: with a finite RLIMIT_MEMLOCK and
/// no CAP_IPC_LOCK, `MCL_FUTURE` would make the first allocation past the limit fail, and the
/// process abort, hours later.
pub fn lock_memory() -> Result<(), String> {
    static LOCKED: OnceLock<Result<(), String>> = OnceLock::new();
    LOCKED
        .get_or_init(|| {
            let r = try_lock_memory();
            if let Err(m) = &r {
                tracing::warn!("{m}");
            }
            r
        })
        .clone()
}

fn try_lock_memory() -> Result<(), String> {
    let mut limit = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: a valid rlimit to write into.
    let have_limit = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut limit) } == 0;
    let unlimited = have_limit && limit.rlim_cur == libc::RLIM_INFINITY;
    if !unlimited && !has_capability(CAP_IPC_LOCK) {
        let mib = if have_limit {
            format!("{} KiB", limit.rlim_cur / 1024)
        } else {
            "unknown".into()
        };
        return Err(format!(
            "memory not locked (RLIMIT_MEMLOCK is {mib}, not unlimited, and no CAP_IPC_LOCK): a page fault can stall the control loop; {HOW_MEMLOCK}"
        ));
    }
    // SAFETY: plain system calls on this process.
    unsafe {
        if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
            let e = std::io::Error::last_os_error();
            return Err(format!(
                "memory not locked (mlockall: {e}): a page fault can stall the control loop; {HOW_MEMLOCK}"
            ));
        }
        #[cfg(target_env = "gnu")]
        {
            // Freed memory stays with the process (no trimming, no per-allocation mmap).
            libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
            libc::mallopt(libc::M_MMAP_MAX, 0);
        }
    }
    Ok(())
}

/// Ask the kernel not to put CPUs into idle states slower than `us` to wake from, for as long
/// as the process runs (the request lasts while the file stays open). Once per process.
fn hold_cpu_latency(us: u32) -> Result<(), String> {
    static HELD: OnceLock<Result<std::fs::File, String>> = OnceLock::new();
    HELD.get_or_init(|| {
        use std::io::Write;
        let path = "/dev/cpu_dma_latency";
        let r = std::fs::OpenOptions::new()
            .write(true)
            .open(path)
            .and_then(|mut f| {
                f.write_all(&(us.min(i32::MAX as u32) as i32).to_ne_bytes())?;
                Ok(f)
            })
            .map_err(|e| {
                format!(
                    "CPU idle latency not held at {us} µs ({path}: {e}): waking from a deep idle state can make the loop late; grant it with deploy/udev/60-torus.rules (group torus may write {path}) or run as root"
                )
            });
        if let Err(m) = &r {
            tracing::warn!("{m}");
        }
        r
    })
    .as_ref()
    .map(|_| ())
    .map_err(Clone::clone)
}

/// Touch the stack a control thread will use, so its pages are there (locked) before the
/// first cycle rather than faulted in during one.
fn prefault_stack() {
    const BYTES: usize = 256 * 1024;
    let buf = std::hint::black_box([0u8; BYTES]);
    std::hint::black_box(&buf);
}

/// The stack of a control thread (what [`prefault_stack`] touches is well inside it).
const CONTROL_STACK: usize = 2 * 1024 * 1024;

/// A thread for the control path: the configured policy, a current-thread tokio runtime that
/// the nodes are spawned onto ([`ControlThread::handle`]), normal priority for whatever blocking
/// work the runtime starts. Stops (ending its tasks) when dropped.
pub struct ControlThread {
    handle: tokio::runtime::Handle,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
    granted: Granted,
}

impl ControlThread {
    /// Start the thread and its runtime; `name` shows in `top -H` and `ps -L`.
    pub fn start(name: &str, cfg: &RealtimeConfig, kind: ControlKind) -> std::io::Result<Self> {
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let cfg = cfg.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .stack_size(CONTROL_STACK)
            .spawn(move || {
                let granted = apply_to_current_thread(&cfg, kind);
                let rt = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    // A current-thread runtime starts threads only for blocking work.
                    .on_thread_start(reset_current_thread_to_normal)
                    .build();
                let rt = match rt {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = ready_tx.send(Err(e));
                        return;
                    }
                };
                let _ = ready_tx.send(Ok((rt.handle().clone(), granted)));
                rt.block_on(async {
                    let _ = stopped.await;
                });
            })?;
        let (handle, granted) = ready_rx
            .recv()
            .map_err(|_| std::io::Error::other("the control thread ended at start"))??;
        Ok(Self {
            handle,
            stop: Some(stop),
            thread: Some(thread),
            granted,
        })
    }

    /// Where to spawn the control path's tasks.
    pub fn handle(&self) -> &tokio::runtime::Handle {
        &self.handle
    }

    pub fn granted(&self) -> &Granted {
        &self.granted
    }

    /// Run `task` on this thread and wait for it (a node process: its one node).
    pub async fn run<F>(&self, task: F) -> Result<F::Output, tokio::task::JoinError>
    where
        F: Future + Send + 'static,
        F::Output: Send + 'static,
    {
        self.handle.spawn(task).await
    }
}

impl Drop for ControlThread {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The host's own floor, as cyclictest measures it: a thread at `kind`'s policy that sleeps to
/// each `period` on the monotonic clock (absolute, `clock_nanosleep`) and records how late it
/// woke, until `stop`. Nothing of ours runs in between, so what it measures is the kernel's
/// and the machine's latency.
pub fn timer_latency(
    cfg: &RealtimeConfig,
    kind: ControlKind,
    period: std::time::Duration,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::io::Result<std::thread::JoinHandle<crate::timing::TimingHistogram>> {
    let cfg = cfg.clone();
    std::thread::Builder::new()
        .name("torus-timer".into())
        .stack_size(CONTROL_STACK)
        .spawn(move || {
            apply_to_current_thread(&cfg, kind);
            let mut h = crate::timing::TimingHistogram::new(cfg.cycle_budget());
            let step = period.as_nanos().min(i64::MAX as u128) as i64;
            let mut next = monotonic_ns() + step;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                sleep_until_ns(next);
                let late = monotonic_ns().saturating_sub(next).max(0);
                h.record(std::time::Duration::from_nanos(late as u64));
                next += step;
                // Behind by whole periods (a stall): carry on from now, as SYNC does.
                let now = monotonic_ns();
                if next <= now {
                    next = now + step;
                }
            }
            h
        })
}

fn monotonic_ns() -> i64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid timespec to write into.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec * 1_000_000_000 + ts.tv_nsec
}

fn sleep_until_ns(at: i64) {
    let ts = libc::timespec {
        tv_sec: at / 1_000_000_000,
        tv_nsec: at % 1_000_000_000,
    };
    // SAFETY: a valid timespec; interrupted sleeps are simply measured as they are.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        );
    }
}

/// A CPU hog on each of `n` threads at normal priority (spinning and touching memory, as a
/// compiler or a browser does) until `stop`: the load `torus rt check --load` runs beside the
/// loop.
pub fn cpu_hogs(
    n: usize,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Vec<std::thread::JoinHandle<u64>> {
    (0..n)
        .filter_map(|i| {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name(format!("torus-hog{i}"))
                .spawn(move || {
                    reset_current_thread_to_normal();
                    // 8 MiB: more than a cache holds, so the hog competes for memory too.
                    let mut buf = vec![0u64; 1 << 20];
                    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
                    let mut rounds = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        for k in 0..4096 {
                            x ^= x << 13;
                            x ^= x >> 7;
                            x ^= x << 17;
                            let i = (x as usize ^ k) & (buf.len() - 1);
                            buf[i] = buf[i].wrapping_add(x);
                        }
                        rounds += 1;
                    }
                    std::hint::black_box(&buf);
                    rounds
                })
                .ok()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> RealtimeConfig {
        RealtimeConfig {
            policy: Policy::Fifo,
            lock_memory: true,
            ..RealtimeConfig::default()
        }
    }

    #[test]
    fn bad_settings_name_their_key() {
        let mut c = shipped();
        c.priority.controller = 0;
        assert_eq!(
            c.check().map_err(|e| e.0),
            Err("priority.controller".into())
        );
        let mut c = shipped();
        c.priority.sync = 100;
        assert_eq!(c.check().map_err(|e| e.0), Err("priority.sync".into()));
        let mut c = shipped();
        c.cpus = vec![4096];
        assert_eq!(c.check().map_err(|e| e.0), Err("cpus".into()));
        let mut c = shipped();
        c.cycle_budget_us = 0;
        assert_eq!(c.check().map_err(|e| e.0), Err("cycle_budget_us".into()));
        assert_eq!(shipped().check(), Ok(()));
    }

    #[test]
    fn one_thread_for_every_node_takes_the_most_urgent_priority() {
        let c = shipped();
        assert_eq!(c.priority_of(ControlKind::AllNodes), 49);
        assert_eq!(c.priority_of(ControlKind::Mount), 40);
    }

    #[test]
    fn normal_scheduling_is_always_granted() {
        let t = ControlThread::start("torus-test", &RealtimeConfig::default(), ControlKind::Sync)
            .expect("thread");
        assert_eq!(t.granted().scheduling, "SCHED_OTHER");
        assert!(t.granted().refused.is_empty());
        let rt = tokio::runtime::Builder::new_current_thread()
            .build()
            .expect("rt");
        let name = rt.block_on(t.run(async { std::thread::current().name().map(String::from) }));
        assert_eq!(name.ok().flatten().as_deref(), Some("torus-test"));
    }
}
