//! Experiment files: `t_s,u_hz,position_deg,velocity_deg_s` CSV with `#` header comments, as
//! `torus experiment` and `torus record` write them and `torus identify` reads them.
//!
//! Header comments carry `key: value` facts; `velocity: count-difference` says the velocity
//! column is a difference of encoder positions over one period (how the nodes measure it),
//! which identification must model; `initial_state: operating` says the file starts
//! mid-motion (a recording of normal operation), so identification estimates the initial
//! state instead of assuming rest.

use std::io::Write as _;
use std::path::Path;

use anyhow::{Context, bail};
use torus_control::identify::{Dataset, InitialState, OutputSampling};

pub const COLUMNS: [&str; 4] = ["t_s", "u_hz", "position_deg", "velocity_deg_s"];

/// One experiment file in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Record {
    pub comments: Vec<(String, String)>,
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
    /// File line (1-based) of each row, for error messages.
    pub lines: Vec<usize>,
}

impl Record {
    pub fn comment(&self, key: &str) -> Option<&str> {
        self.comments
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    fn column(&self, name: &str) -> anyhow::Result<usize> {
        self.columns
            .iter()
            .position(|c| c == name)
            .with_context(|| format!("no column `{name}` (columns: {})", self.columns.join(", ")))
    }

    /// The file's own word on its first sample: `initial_state: operating` (as `torus record`
    /// writes) is mid-motion; `rest`, or no such line (experiments), is at rest.
    pub fn initial_state(&self) -> anyhow::Result<InitialState> {
        match self.comment("initial_state") {
            None | Some("rest") => Ok(InitialState::Rest),
            Some("operating") => Ok(InitialState::Estimate),
            Some(other) => bail!("`# initial_state: {other}`: expected `rest` or `operating`"),
        }
    }

    /// Input/output pair for identification, checked: finite values, increasing uniformly
    /// sampled time, a non-constant input. Errors name the file line.
    pub fn dataset(&self, input: &str, output: &str) -> anyhow::Result<(Dataset, OutputSampling)> {
        let (ti, ui, yi) = (
            self.column("t_s")?,
            self.column(input)?,
            self.column(output)?,
        );
        if self.rows.len() < 3 {
            bail!(
                "only {} samples: too short to identify anything",
                self.rows.len()
            );
        }
        let t: Vec<f64> = self.rows.iter().map(|r| r[ti]).collect();
        let ts = t[1] - t[0];
        if ts.is_nan() || ts <= 0.0 {
            bail!("{}: time does not increase", self.line_of(1));
        }
        for k in 1..t.len() {
            let dt = t[k] - t[k - 1];
            if dt.is_nan() || dt <= 0.0 {
                bail!(
                    "{}: time {} is not after {} (time must increase)",
                    self.line_of(k),
                    t[k],
                    t[k - 1]
                );
            }
            if (dt - ts).abs() > 0.01 * ts {
                bail!(
                    "{}: sampling is not uniform (step {dt} s, first step {ts} s)",
                    self.line_of(k)
                );
            }
        }
        let u: Vec<f64> = self.rows.iter().map(|r| r[ui]).collect();
        let y: Vec<f64> = self.rows.iter().map(|r| r[yi]).collect();
        if u.iter().all(|v| *v == u[0]) {
            bail!(
                "column `{input}` is constant ({}): it excites nothing",
                u[0]
            );
        }
        let sampling =
            if output == "velocity_deg_s" && self.comment("velocity") == Some("count-difference") {
                OutputSampling::PeriodAverage
            } else {
                OutputSampling::Instant
            };
        Ok((Dataset { ts, u, y }, sampling))
    }

    fn line_of(&self, k: usize) -> String {
        format!("line {}", self.lines.get(k).copied().unwrap_or(0))
    }
}

/// Parse CSV text; every error names its line.
pub fn parse(text: &str) -> anyhow::Result<Record> {
    let mut comments = Vec::new();
    let mut columns: Option<Vec<String>> = None;
    let mut rows = Vec::new();
    let mut lines = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if let Some(c) = line.strip_prefix('#') {
            if let Some((k, v)) = c.split_once(':') {
                comments.push((k.trim().to_string(), v.trim().to_string()));
            }
            continue;
        }
        match &columns {
            None => columns = Some(line.split(',').map(|c| c.trim().to_string()).collect()),
            Some(cols) => {
                let fields: Vec<&str> = line.split(',').collect();
                if fields.len() != cols.len() {
                    bail!(
                        "line {n}: {} fields, the header has {}",
                        fields.len(),
                        cols.len()
                    );
                }
                let mut row = Vec::with_capacity(fields.len());
                for (f, name) in fields.iter().zip(cols) {
                    let v: f64 = f.trim().parse().with_context(|| {
                        format!(
                            "line {n}: `{}` in column `{name}` is not a number",
                            f.trim()
                        )
                    })?;
                    if !v.is_finite() {
                        bail!("line {n}: column `{name}` is {v}: every value must be finite");
                    }
                    row.push(v);
                }
                rows.push(row);
                lines.push(n);
            }
        }
    }
    let columns =
        columns.context("no header line (expected t_s,u_hz,position_deg,velocity_deg_s)")?;
    Ok(Record {
        comments,
        columns,
        rows,
        lines,
    })
}

pub fn read(path: &Path) -> anyhow::Result<Record> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse(&text).with_context(|| format!("in {}", path.display()))
}

/// What the friction test's `segment` column holds (its `# segment:` comment).
pub const SEGMENT_CODES: &str = "±(kind × 100000 + n): kind 1 breakaway ramp, 2 slide, 3 reversal pulse; the sign is the direction";

/// Write an experiment file.
pub fn write(path: &Path, comments: &[(&str, String)], rows: &[[f64; 4]]) -> anyhow::Result<()> {
    write_rows(path, comments, rows, None)
}

/// Write a friction test's file: the experiment columns and each row's `segment`.
pub fn write_with_segments(
    path: &Path,
    comments: &[(&str, String)],
    rows: &[[f64; 4]],
    segments: &[f64],
) -> anyhow::Result<()> {
    if segments.len() != rows.len() {
        bail!("{} segments for {} rows", segments.len(), rows.len());
    }
    write_rows(path, comments, rows, Some(segments))
}

fn write_rows(
    path: &Path,
    comments: &[(&str, String)],
    rows: &[[f64; 4]],
    segments: Option<&[f64]>,
) -> anyhow::Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    for (k, v) in comments {
        writeln!(w, "# {k}: {v}")?;
    }
    write!(w, "{}", COLUMNS.join(","))?;
    writeln!(w, "{}", if segments.is_some() { ",segment" } else { "" })?;
    for (i, r) in rows.iter().enumerate() {
        write!(w, "{:.6},{},{},{}", r[0], r[1], r[2], r[3])?;
        match segments.and_then(|s| s.get(i)) {
            Some(s) => writeln!(w, ",{s}")?,
            None => writeln!(w)?,
        }
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))
}
