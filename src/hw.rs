//! `torus hw check` and `torus hw jog`: a box's devices probed, and a guarded first move.

use std::time::Duration;

use anyhow::{Context, bail};
use serde::Serialize;
use torus_control::axis::Axis;
use torus_nodes::hardware::{DriveHardware, EncoderHardware};

use torus_config::{Backend, TorusConfig};

/// What `torus hw check` found of one device.
#[derive(Debug, Serialize)]
pub struct DeviceProbe {
    /// `pwm`, `gpio` or `counter`.
    pub device: &'static str,
    /// The configuration key that names it.
    pub key: String,
    pub ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub found: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// `torus hw check`: a box's devices.
#[derive(Debug, Serialize)]
pub struct BoxCheck {
    #[serde(rename = "box")]
    pub box_name: String,
    pub axis: Axis,
    pub backend: Backend,
    /// Every device usable.
    pub ok: bool,
    pub devices: Vec<DeviceProbe>,
}

/// `torus hw jog`: how far the axis went, and why it stopped.
#[derive(Debug, Serialize)]
pub struct Jogged {
    #[serde(rename = "box")]
    pub box_name: String,
    pub axis: Axis,
    pub hz: f64,
    pub start_deg: f64,
    pub end_deg: f64,
    pub moved_deg: f64,
    /// `done`, `interrupted` or `position limit`.
    pub stopped: &'static str,
}

fn probe<T>(
    device: &'static str,
    key: String,
    r: anyhow::Result<T>,
    show: impl Fn(&T) -> String,
) -> DeviceProbe {
    let (ok, found, error) = match r {
        Ok(v) => (true, Some(show(&v)), None),
        Err(e) => (false, None, Some(format!("{e:#}"))),
    };
    DeviceProbe {
        device,
        key,
        ok,
        found,
        error,
    }
}

/// Probe the box's devices without moving anything: the PWM chip and channel (and whether the
/// export file is writable), the GPIO chip and both lines (information only, nothing is
/// requested), and the counter (its value and function).
pub fn check(cfg: &TorusConfig, name: &str) -> anyhow::Result<BoxCheck> {
    let b = cfg.box_config(name)?;
    let key = |k: &str| format!("boxes.{name}.{k}");
    let mut items = Vec::new();
    items.push(probe(
        "pwm",
        key("pwm_chip"),
        (|| {
            let npwm: u32 = std::fs::read_to_string(b.pwm_chip.join("npwm"))
                .with_context(|| {
                    format!("{}: no PWM chip (npwm unreadable)", b.pwm_chip.display())
                })?
                .trim()
                .parse()
                .context("npwm is not a number")?;
            if b.pwm_channel >= npwm {
                bail!(
                    "pwm_channel {} but {} has {npwm} channels",
                    b.pwm_channel,
                    b.pwm_chip.display()
                );
            }
            let export = b.pwm_chip.join("export");
            std::fs::OpenOptions::new()
                .write(true)
                .open(&export)
                .with_context(|| format!("{}: not writable (udev rules?)", export.display()))?;
            Ok(npwm)
        })(),
        |n| {
            format!(
                "{} with {n} channels, channel {} usable",
                b.pwm_chip.display(),
                b.pwm_channel
            )
        },
    ));
    let chip = gpiocdev::chip::Chip::from_path(&b.gpio_chip)
        .map_err(|e| anyhow::anyhow!("{}: {e}", b.gpio_chip.display()));
    match chip {
        Ok(chip) => {
            for (k, offset) in [
                ("direction_line", b.direction_line),
                ("enable_line", b.enable_line),
            ] {
                items.push(probe(
                    "gpio",
                    key(k),
                    chip.line_info(offset).map_err(|e| {
                        anyhow::anyhow!("{} line {offset}: {e}", b.gpio_chip.display())
                    }),
                    |i| {
                        format!(
                            "{} line {offset} {:?}, used: {}",
                            b.gpio_chip.display(),
                            i.name,
                            i.used
                        )
                    },
                ));
            }
        }
        Err(e) => items.push(probe::<()>("gpio", key("gpio_chip"), Err(e), |_| {
            String::new()
        })),
    }
    items.push(probe(
        "counter",
        key("counter"),
        (|| {
            let count = std::fs::read_to_string(b.counter.join("count"))
                .with_context(|| format!("{}: no counter", b.counter.display()))?;
            let function = std::fs::read_to_string(b.counter.join("function"))
                .unwrap_or_else(|_| "unknown".into());
            Ok((count.trim().to_string(), function.trim().to_string()))
        })(),
        |(c, f)| format!("{} = {c} counts, function {f}", b.counter.display()),
    ));
    Ok(BoxCheck {
        box_name: name.to_string(),
        axis: b.axis,
        backend: b.backend,
        ok: items.iter().all(|i| i.ok),
        devices: items,
    })
}

/// A guarded manual move for commissioning: refuses without `yes`, refuses above the box's
/// jog limit, stops at the configured position limits and on Ctrl-C, and always drops enable.
pub async fn jog(
    cfg: &TorusConfig,
    name: &str,
    hz: f64,
    seconds: f64,
    yes: bool,
) -> anyhow::Result<Jogged> {
    let b = cfg.box_config(name)?;
    if !yes {
        bail!(
            "this moves the {} axis at {hz} Hz for {seconds} s: pass --yes if the telescope is clear to move",
            b.axis
        );
    }
    if !(hz.is_finite() && hz.abs() <= b.jog_limit_hz) {
        bail!(
            "--hz {hz} exceeds boxes.{name}.jog_limit_hz = {}",
            b.jog_limit_hz
        );
    }
    if !(seconds.is_finite() && seconds > 0.0 && seconds <= 60.0) {
        bail!("--seconds must be between 0 and 60");
    }
    let lim = cfg.axis_limits(b.axis);
    let deg_per_count = 360.0 / cfg.encoder.counts_per_rev;
    let key = format!("boxes.{name}");
    let mut drive = b.devices().open_drive(&key, cfg.control.u_limit_hz)?;
    let mut enc = b.devices().open_encoder(&key)?;
    let period = Duration::from_secs_f64(cfg.control.period_s);
    let start = enc.read(0).await?.counts as f64 * deg_per_count;
    enc.expect_motion(hz != 0.0);
    drive.set_enabled(true).await?;
    let mut tick = tokio::time::interval(period);
    let cycles = (seconds / cfg.control.period_s).round() as u32;
    let mut reason = "done";
    let mut pos = start;
    let result: anyhow::Result<()> = async {
        for k in 0..cycles {
            tokio::select! {
                _ = tick.tick() => {}
                _ = torus_nodes::runtime::shutdown_signal() => { reason = "interrupted"; break; }
            }
            pos = enc.read(k).await?.counts as f64 * deg_per_count;
            if pos < lim.min_position_deg || pos > lim.max_position_deg {
                reason = "position limit";
                break;
            }
            drive.write(k, hz).await?;
        }
        Ok(())
    }
    .await;
    // Whatever happened: output off, enable low.
    let stop = drive.set_enabled(false).await;
    result?;
    stop?;
    Ok(Jogged {
        box_name: name.to_string(),
        axis: b.axis,
        hz,
        start_deg: start,
        end_deg: pos,
        moved_deg: pos - start,
        stopped: reason,
    })
}
