//! Hardware backends for a Linux box on the mount, through the kernel's standard user-space
//! interfaces, so any board with the peripherals works:
//!
//! * drive frequency: the PWM class (`/sys/class/pwm/pwmchipN/pwmM/{period,duty_cycle,enable}`,
//!   nanoseconds): `period = 1e9/|f|`, duty a fraction of it; 0 Hz disables the output;
//! * direction and drive-enable: GPIO character-device lines (`gpiocdev`); the enable line is
//!   active-high with a pull-down so that a dead process — whose line request the kernel
//!   releases — leaves the drive disabled (wire the SSt-1500-R enable input accordingly);
//! * encoder: the counter subsystem (`/sys/bus/counter/devices/counterN/countM/count`,
//!   quadrature x4), unwrapped across the counter's ceiling, with stuck/jump supervision.
//!
//! Filesystem and GPIO access go through [`Sysfs`] and [`OutputLine`] so the logic is tested
//! against a fake kernel with the same layout and rules.

use std::io;
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::hardware::{DriveHardware, EncoderHardware, EncoderReading, HwError};

/// The devices of one box on the mount (`[boxes.NAME]` in the configuration): the PWM
/// channel, direction and enable lines that drive the SSt-1500-R, and the counter that counts
/// the Gurley encoder.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxDevices {
    pub pwm_chip: PathBuf,
    pub pwm_channel: u32,
    /// Fraction of the period the step pulse is high.
    pub duty: f64,
    pub gpio_chip: PathBuf,
    pub direction_line: u32,
    pub enable_line: u32,
    /// The counter's count directory (`…/counterN/countM`).
    pub counter: PathBuf,
}

/// The drive of a box, on the real kernel.
pub type BoxDrive = LinuxDrive<RealSysfs, GpioLine>;

impl BoxDevices {
    /// The box's drive: PWM channel, direction and enable lines. Errors name the
    /// configuration key under `key` (e.g. `boxes.ra`).
    pub fn open_drive(&self, key: &str, max_hz: f64) -> Result<BoxDrive, HwError> {
        let k = |field: &str| format!("{key}.{field}");
        let pwm = PwmChannel::open(
            RealSysfs,
            &self.pwm_chip,
            self.pwm_channel,
            &k("pwm_chip/pwm_channel"),
        )?;
        let dir = GpioLine::request(
            &self.gpio_chip,
            self.direction_line,
            "torus-direction",
            &k("direction_line"),
        )?;
        let en = GpioLine::request(
            &self.gpio_chip,
            self.enable_line,
            "torus-enable",
            &k("enable_line"),
        )?;
        LinuxDrive::new(pwm, dir, en, self.duty, max_hz)
    }

    /// The box's encoder counter.
    pub fn open_encoder(&self, key: &str) -> Result<CounterEncoder<RealSysfs>, HwError> {
        CounterEncoder::open(RealSysfs, &self.counter, &format!("{key}.counter"))
    }
}

/// The sysfs operations the backends need.
pub trait Sysfs: Send {
    fn read(&self, path: &Path) -> io::Result<String>;
    fn write(&self, path: &Path, value: &str) -> io::Result<()>;
    fn exists(&self, path: &Path) -> bool;
}

/// The real filesystem.
pub struct RealSysfs;

impl Sysfs for RealSysfs {
    fn read(&self, path: &Path) -> io::Result<String> {
        std::fs::read_to_string(path)
    }
    fn write(&self, path: &Path, value: &str) -> io::Result<()> {
        std::fs::write(path, value)
    }
    fn exists(&self, path: &Path) -> bool {
        path.exists()
    }
}

/// Errors that name what was being opened, so a wrong config is obvious at start.
fn at(key: &str, path: &Path, e: io::Error) -> HwError {
    let hint = match e.kind() {
        io::ErrorKind::NotFound => {
            " (no such device: wrong chip/channel number, or driver not loaded)"
        }
        io::ErrorKind::PermissionDenied => {
            " (permission denied: see the udev rules in deploy/udev/)"
        }
        _ => "",
    };
    HwError::Io(io::Error::new(
        e.kind(),
        format!("{key}: {}: {e}{hint}", path.display()),
    ))
}

/// One PWM channel.
pub struct PwmChannel<S> {
    fs: S,
    dir: PathBuf,
    key: String,
    period_ns: u64,
    duty_ns: u64,
    enabled: bool,
}

impl<S: Sysfs> PwmChannel<S> {
    /// Export channel `channel` of `chip` (e.g. `/sys/class/pwm/pwmchip0`) if needed and wait
    /// for the kernel to create it (export is asynchronous; udev then sets permissions).
    pub fn open(fs: S, chip: &Path, channel: u32, key: &str) -> Result<Self, HwError> {
        if !fs.exists(chip) {
            return Err(at(
                key,
                chip,
                io::Error::new(io::ErrorKind::NotFound, "PWM chip not found"),
            ));
        }
        let dir = chip.join(format!("pwm{channel}"));
        if !fs.exists(&dir) {
            let export = chip.join("export");
            fs.write(&export, &channel.to_string())
                .map_err(|e| at(key, &export, e))?;
            let mut waited = Duration::ZERO;
            while !fs.exists(&dir.join("enable")) {
                if waited > Duration::from_secs(2) {
                    return Err(at(
                        key,
                        &dir,
                        io::Error::new(io::ErrorKind::TimedOut, "exported channel never appeared"),
                    ));
                }
                std::thread::sleep(Duration::from_millis(2));
                waited += Duration::from_millis(2);
            }
        }
        let read_u64 = |name: &str| -> Result<u64, HwError> {
            let p = dir.join(name);
            let t = fs.read(&p).map_err(|e| at(key, &p, e))?;
            t.trim().parse().map_err(|_| {
                HwError::Protocol(format!("{key}: {}: not a number: {t:?}", p.display()))
            })
        };
        let period_ns = read_u64("period")?;
        let duty_ns = read_u64("duty_cycle")?;
        let mut ch = Self {
            fs,
            dir,
            key: key.into(),
            period_ns,
            duty_ns,
            enabled: false,
        };
        ch.set_enabled(false)?;
        Ok(ch)
    }

    fn put(&self, name: &str, v: u64) -> Result<(), HwError> {
        let p = self.dir.join(name);
        self.fs
            .write(&p, &v.to_string())
            .map_err(|e| at(&self.key, &p, e))
    }

    pub fn set_enabled(&mut self, on: bool) -> Result<(), HwError> {
        self.put("enable", u64::from(on))?;
        self.enabled = on;
        Ok(())
    }

    /// New period and duty, written in the order that keeps `duty ≤ period` at every step
    /// (the kernel refuses anything else).
    pub fn set(&mut self, period_ns: u64, duty_ns: u64) -> Result<(), HwError> {
        let duty_ns = duty_ns.min(period_ns);
        if period_ns >= self.duty_ns {
            self.put("period", period_ns)?;
            self.put("duty_cycle", duty_ns)?;
        } else {
            self.put("duty_cycle", duty_ns)?;
            self.put("period", period_ns)?;
        }
        self.period_ns = period_ns;
        self.duty_ns = duty_ns;
        Ok(())
    }

    pub fn state(&self) -> (u64, u64, bool) {
        (self.period_ns, self.duty_ns, self.enabled)
    }
}

/// A digital output (direction or enable).
pub trait OutputLine: Send {
    fn set(&mut self, active: bool) -> Result<(), HwError>;
}

/// A GPIO character-device line. Requested as output with a pull-down: when this process
/// exits or crashes the kernel releases the request, the pull-down takes the line low, and a
/// drive wired enable = active-high stops.
pub struct GpioLine {
    req: gpiocdev::Request,
}

impl GpioLine {
    pub fn request(chip: &Path, offset: u32, consumer: &str, key: &str) -> Result<Self, HwError> {
        let req = gpiocdev::Request::builder()
            .on_chip(chip)
            .with_consumer(consumer)
            .with_line(offset)
            .as_output(gpiocdev::line::Value::Inactive)
            .with_bias(gpiocdev::line::Bias::PullDown)
            .request()
            .map_err(|e| {
                HwError::Io(io::Error::other(format!(
                    "{key}: {} line {offset}: {e}",
                    chip.display()
                )))
            })?;
        Ok(Self { req })
    }
}

impl OutputLine for GpioLine {
    fn set(&mut self, active: bool) -> Result<(), HwError> {
        let v = if active {
            gpiocdev::line::Value::Active
        } else {
            gpiocdev::line::Value::Inactive
        };
        self.req
            .set_lone_value(v)
            .map_err(|e| HwError::Io(io::Error::other(e.to_string())))
    }
}

/// The SSt-1500-R behind PWM + direction + enable.
pub struct LinuxDrive<S, L: OutputLine> {
    pub pwm: PwmChannel<S>,
    pub direction: L,
    pub enable: L,
    /// Fraction of the period the step pulse is high (the drive's input spec; default 0.5).
    pub duty: f64,
    /// Drive input range (Hz); commands are clamped to it.
    pub max_hz: f64,
    enabled: bool,
}

impl<S: Sysfs, L: OutputLine> LinuxDrive<S, L> {
    pub fn new(
        pwm: PwmChannel<S>,
        direction: L,
        mut enable: L,
        duty: f64,
        max_hz: f64,
    ) -> Result<Self, HwError> {
        enable.set(false)?;
        Ok(Self {
            pwm,
            direction,
            enable,
            duty: duty.clamp(0.01, 0.99),
            max_hz,
            enabled: false,
        })
    }

    fn apply(&mut self, hz: f64) -> Result<(), HwError> {
        let hz = if hz.is_finite() {
            hz.clamp(-self.max_hz, self.max_hz)
        } else {
            0.0
        };
        // Below 1 Hz the period would exceed a second: treat as stop rather than ask the
        // kernel for an absurd (or infinite) period.
        if hz.abs() < 1.0 || !self.enabled {
            return self.pwm.set_enabled(false);
        }
        self.direction.set(hz > 0.0)?;
        let period = (1e9 / hz.abs()).round() as u64;
        let duty = (period as f64 * self.duty).round() as u64;
        self.pwm.set(period, duty)?;
        if !self.pwm.state().2 {
            self.pwm.set_enabled(true)?;
        }
        Ok(())
    }
}

impl<S: Sysfs, L: OutputLine> DriveHardware for LinuxDrive<S, L> {
    async fn write(&mut self, _cycle: u32, hz: f64) -> Result<(), HwError> {
        self.apply(hz)
    }

    async fn set_enabled(&mut self, on: bool) -> Result<(), HwError> {
        if !on {
            // Output off first, then the enable line: nothing moves in between.
            let r = self.pwm.set_enabled(false);
            self.enabled = false;
            self.enable.set(false)?;
            return r;
        }
        self.enable.set(true)?;
        self.enabled = true;
        Ok(())
    }
}

impl<S, L: OutputLine> Drop for LinuxDrive<S, L> {
    fn drop(&mut self) {
        // Normal exit: drop enable explicitly (a crash relies on the pull-down).
        let _ = self.enable.set(false);
    }
}

/// A quadrature counter channel read as counts since start, unwrapped across its ceiling.
pub struct CounterEncoder<S> {
    fs: S,
    count: PathBuf,
    key: String,
    /// Counter wraps at `ceiling + 1` (from `countM/ceiling`, or 2³² if absent).
    modulus: i64,
    last_raw: Option<i64>,
    total: i64,
    /// Largest believable change per read (counts); more is a fault.
    pub max_step: i64,
    /// Reads with no change while the last command was non-zero before it is "stuck".
    pub stuck_after: u32,
    unchanged: u32,
    /// Set by the driver side when the axis is commanded to move (see `expect_motion`).
    moving: bool,
}

impl<S: Sysfs> CounterEncoder<S> {
    pub fn open(fs: S, count_dir: &Path, key: &str) -> Result<Self, HwError> {
        let count = count_dir.join("count");
        let raw = fs.read(&count).map_err(|e| at(key, &count, e))?;
        raw.trim().parse::<i64>().map_err(|_| {
            HwError::Protocol(format!("{key}: {}: not a count: {raw:?}", count.display()))
        })?;
        let ceiling = fs
            .read(&count_dir.join("ceiling"))
            .ok()
            .and_then(|t| t.trim().parse::<i64>().ok());
        Ok(Self {
            fs,
            count,
            key: key.into(),
            modulus: ceiling.map_or(1 << 32, |c| c + 1),
            last_raw: None,
            total: 0,
            max_step: 2_000,
            stuck_after: 50,
            unchanged: 0,
            moving: false,
        })
    }

    /// Whether the axis is being driven (a counter that never changes while driven is stuck).
    pub fn expect_motion(&mut self, moving: bool) {
        self.moving = moving;
        if !moving {
            self.unchanged = 0;
        }
    }

    pub fn read_counts(&mut self) -> Result<i64, HwError> {
        let t = self
            .fs
            .read(&self.count)
            .map_err(|e| at(&self.key, &self.count, e))?;
        let raw: i64 = t
            .trim()
            .parse()
            .map_err(|_| HwError::Protocol(format!("{}: not a count: {t:?}", self.key)))?;
        if let Some(last) = self.last_raw {
            // Shortest signed distance on the counter's circle: unwraps over- and underflow.
            let m = self.modulus;
            let mut d = (raw - last).rem_euclid(m);
            if d > m / 2 {
                d -= m;
            }
            if d.abs() > self.max_step {
                return Err(HwError::Protocol(format!(
                    "{}: counter jumped {d} counts in one period",
                    self.key
                )));
            }
            self.unchanged = if d == 0 && self.moving {
                self.unchanged + 1
            } else {
                0
            };
            if self.unchanged > self.stuck_after {
                return Err(HwError::Protocol(format!(
                    "{}: counter stuck for {} periods while driven",
                    self.key, self.unchanged
                )));
            }
            self.total += d;
        }
        self.last_raw = Some(raw);
        Ok(self.total)
    }
}

impl<S: Sysfs> EncoderHardware for CounterEncoder<S> {
    /// The sysfs count carries no edge time (the counter chrdev's timestamped events would).
    async fn read(&mut self, _cycle: u32) -> Result<EncoderReading, HwError> {
        Ok(EncoderReading {
            counts: self.read_counts()?,
            edge_age_s: None,
        })
    }
}

/// A fake kernel for tests: a real directory tree in a temp dir with the PWM and counter
/// layouts, and the kernel's rules applied on every write.
pub mod fake {
    use std::io;
    use std::path::{Path, PathBuf};
    use std::sync::{Arc, Mutex};

    use super::{OutputLine, Sysfs};
    use crate::hardware::HwError;

    #[derive(Clone)]
    pub struct FakeKernel {
        pub root: PathBuf,
        /// `exists(pwmN/enable)` is false this many times after an export (the kernel and udev
        /// create the channel asynchronously).
        pub export_delay_polls: Arc<Mutex<u32>>,
        pending: Arc<Mutex<u32>>,
        pub log: Arc<Mutex<Vec<(String, String)>>>,
    }

    impl FakeKernel {
        /// `root/pwmchip0` with `npwm` 2 and `root/counter0/count0` with a ceiling.
        pub fn new(root: &Path, export_delay_polls: u32) -> io::Result<Self> {
            std::fs::create_dir_all(root.join("pwmchip0"))?;
            std::fs::write(root.join("pwmchip0/npwm"), "2\n")?;
            std::fs::write(root.join("pwmchip0/export"), "")?;
            std::fs::create_dir_all(root.join("counter0/count0"))?;
            std::fs::write(root.join("counter0/count0/count"), "0\n")?;
            std::fs::write(root.join("counter0/count0/ceiling"), "65535\n")?;
            std::fs::write(root.join("counter0/count0/function"), "quadrature x4\n")?;
            Ok(Self {
                root: root.into(),
                export_delay_polls: Arc::new(Mutex::new(export_delay_polls)),
                pending: Arc::new(Mutex::new(0)),
                log: Default::default(),
            })
        }

        fn num(&self, p: &Path) -> u64 {
            std::fs::read_to_string(p)
                .ok()
                .and_then(|t| t.trim().parse().ok())
                .unwrap_or(0)
        }

        pub fn set_count(&self, v: i64) {
            let _ = std::fs::write(self.root.join("counter0/count0/count"), format!("{v}\n"));
        }
    }

    fn einval(what: &str) -> io::Error {
        io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("Invalid argument ({what})"),
        )
    }

    impl Sysfs for FakeKernel {
        fn read(&self, path: &Path) -> io::Result<String> {
            std::fs::read_to_string(path)
        }

        fn write(&self, path: &Path, value: &str) -> io::Result<()> {
            let name = path
                .file_name()
                .and_then(|n| n.to_str())
                .unwrap_or_default()
                .to_string();
            let dir = path.parent().unwrap_or(Path::new("/"));
            let v: u64 = value.trim().parse().map_err(|_| einval("not a number"))?;
            match name.as_str() {
                "export" => {
                    let ch = dir.join(format!("pwm{v}"));
                    if v >= self.num(&dir.join("npwm")) {
                        return Err(einval("no such channel"));
                    }
                    if ch.exists() {
                        return Err(io::Error::new(
                            io::ErrorKind::ResourceBusy,
                            "Device or resource busy",
                        ));
                    }
                    std::fs::create_dir_all(&ch)?;
                    for (f, init) in [("period", "0"), ("duty_cycle", "0"), ("enable", "0")] {
                        std::fs::write(ch.join(f), format!("{init}\n"))?;
                    }
                    let delay = *self
                        .export_delay_polls
                        .lock()
                        .unwrap_or_else(|e| e.into_inner());
                    *self.pending.lock().unwrap_or_else(|e| e.into_inner()) = delay;
                }
                "duty_cycle" if v > self.num(&dir.join("period")) => {
                    return Err(einval("duty_cycle > period"));
                }
                "period" if v < self.num(&dir.join("duty_cycle")) => {
                    return Err(einval("period < duty_cycle"));
                }
                "enable" if v > 1 => return Err(einval("enable is 0 or 1")),
                "enable" if v == 1 && self.num(&dir.join("period")) == 0 => {
                    return Err(einval("period not set"));
                }
                _ => {}
            }
            self.log
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .push((name.clone(), value.to_string()));
            if name != "export" {
                std::fs::write(path, format!("{value}\n"))?;
            }
            Ok(())
        }

        fn exists(&self, path: &Path) -> bool {
            if path.file_name().is_some_and(|n| n == "enable") {
                let mut p = self.pending.lock().unwrap_or_else(|e| e.into_inner());
                if *p > 0 {
                    *p -= 1;
                    return false;
                }
            }
            path.exists()
        }
    }

    /// A GPIO line double with the kernel's request semantics: while held, the line follows
    /// `set`; released (dropped, as when the process dies), it goes to its bias level (low).
    #[derive(Clone, Default)]
    pub struct FakeLine {
        pub level: Arc<Mutex<bool>>,
    }

    pub struct HeldLine {
        level: Arc<Mutex<bool>>,
    }

    impl FakeLine {
        pub fn request(&self) -> HeldLine {
            HeldLine {
                level: self.level.clone(),
            }
        }
        pub fn is_high(&self) -> bool {
            *self.level.lock().unwrap_or_else(|e| e.into_inner())
        }
    }

    impl OutputLine for HeldLine {
        fn set(&mut self, active: bool) -> Result<(), HwError> {
            *self.level.lock().unwrap_or_else(|e| e.into_inner()) = active;
            Ok(())
        }
    }

    impl Drop for HeldLine {
        fn drop(&mut self) {
            // Released: the pull-down wins.
            *self.level.lock().unwrap_or_else(|e| e.into_inner()) = false;
        }
    }
}
