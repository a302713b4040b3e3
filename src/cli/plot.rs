//! `torus plot`: a recording's axes as SVG figures, like `torus paper --plots`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Args;
use torus::plot::{Panel, Series, render};
use torus_control::rate::{DISPLAY_WINDOW_S, MOUNT_COUNT_DEG, WindowedRate};
use torus_protocol::can::SetpointMode;
use torus_recording::{AxisTrace, read_axes};

use super::{print_json, write_file};

#[derive(Args)]
#[command(
    after_help = "One figure per axis: position and setpoint (°), rate (°/s, over a \
    window of at least 20 encoder counts, as the dashboard shows it), drive command (kHz) and \
    following error (″, in position mode), over the recording's time (the stack's clock, from \
    its first sample). A recording cut short (a crash, a full disk) plots up to its last whole \
    chunk.\n\n\
    Examples:\n  \
    torus record --mcap night.mcap --zenoh tcp/127.0.0.1:7447 --duration 600\n  \
    torus plot night.mcap                  # night-ascension.svg, night-declination.svg\n  \
    torus plot night.mcap --out figures/ --json"
)]
pub(crate) struct PlotArgs {
    /// The recording (MCAP, from `torus record --mcap`).
    #[arg(value_name = "FILE.mcap")]
    file: PathBuf,
    /// Directory for the figures [default: the recording's].
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print what was written as JSON.
    #[arg(long)]
    json: bool,
}

#[derive(serde::Serialize)]
struct Figure {
    axis: &'static str,
    path: PathBuf,
    samples: usize,
    duration_s: f64,
}

const AXES: [&str; 2] = ["ascension", "declination"];

/// The four panels of one axis, `t0` the recording's first time.
fn figure(name: &str, trace: &AxisTrace, t0: f64) -> String {
    let s = &trace.states;
    let t: Vec<f64> = s.iter().map(|m| m.time_s - t0).collect();
    let position: Vec<f64> = s.iter().map(|m| f64::from(m.position_deg)).collect();
    let in_position = |m: &torus_protocol::remote::AxisStateMsg| m.mode == SetpointMode::Position;
    let setpoint: Vec<f64> = s
        .iter()
        .map(|m| {
            if in_position(m) {
                f64::from(m.setpoint)
            } else {
                f64::NAN
            }
        })
        .collect();
    let mut windowed = WindowedRate::new(MOUNT_COUNT_DEG, DISPLAY_WINDOW_S);
    let rate: Vec<f64> = s
        .iter()
        .map(|m| {
            windowed.push(m.time_s, f64::from(m.position_deg));
            windowed.rate().unwrap_or(f64::NAN)
        })
        .collect();
    let command: Vec<f64> = s.iter().map(|m| f64::from(m.command_hz) / 1000.0).collect();
    let error: Vec<f64> = setpoint
        .iter()
        .zip(&position)
        .map(|(sp, p)| (sp - p) * 3600.0)
        .collect();
    let series = |label, colour, y| Series {
        label,
        colour,
        dashed: false,
        x: &t,
        y,
    };
    let panels = [
        Panel {
            y_label: "position (°)",
            series: vec![
                series("position", "#1f77b4", &position),
                Series {
                    dashed: true,
                    ..series("setpoint", "#d62728", &setpoint)
                },
            ],
            limits: vec![],
        },
        Panel {
            y_label: "rate (°/s)",
            series: vec![series("rate", "#2ca02c", &rate)],
            limits: vec![],
        },
        Panel {
            y_label: "drive command (kHz)",
            series: vec![series("command", "#9467bd", &command)],
            limits: vec![],
        },
        Panel {
            y_label: "following error (″, position mode)",
            series: vec![series("error", "#ff7f0e", &error)],
            limits: vec![],
        },
    ];
    render(&format!("{name} axis, recorded"), "t (s)", &panels)
}

pub(crate) fn run(a: &PlotArgs) -> anyhow::Result<()> {
    let bytes = std::fs::read(&a.file).with_context(|| format!("reading {}", a.file.display()))?;
    let rec = read_axes(&bytes).with_context(|| a.file.display().to_string())?;
    if rec.truncated {
        eprintln!("warning: the recording ends mid-record (cut short?): plotted up to there");
    }
    if rec.bad > 0 {
        eprintln!(
            "warning: {} axis messages did not read as axis states and are left out",
            rec.bad
        );
    }
    let dir = match &a.out {
        Some(d) => d.clone(),
        None => a
            .file
            .parent()
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let stem = a
        .file
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("recording");
    let t0 = rec
        .axes
        .iter()
        .filter_map(|a| a.states.first())
        .map(|m| m.time_s)
        .fold(f64::INFINITY, f64::min);
    let mut figures = Vec::new();
    for (name, trace) in AXES.iter().zip(&rec.axes) {
        let (Some(first), Some(last)) = (trace.states.first(), trace.states.last()) else {
            eprintln!("{name}: no telemetry in the recording");
            continue;
        };
        let path = dir.join(format!("{stem}-{name}.svg"));
        write_file(&path, &figure(name, trace, t0))?;
        figures.push(Figure {
            axis: name,
            path,
            samples: trace.states.len(),
            duration_s: last.time_s - first.time_s,
        });
    }
    if a.json {
        return print_json(&figures);
    }
    for f in &figures {
        println!(
            "{}: {} samples over {:.1} s → {}",
            f.axis,
            f.samples,
            f.duration_s,
            f.path.display()
        );
    }
    Ok(())
}
