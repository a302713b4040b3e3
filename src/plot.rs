//! SVG figures like the paper's: reference and response over time, and the control signal with
//! the actuator limit drawn. Plain SVG text (no font or raster dependencies), readable in any
//! browser.

use std::fmt::Write as _;

pub struct Series<'a> {
    pub label: &'a str,
    pub colour: &'a str,
    pub dashed: bool,
    pub x: &'a [f64],
    pub y: &'a [f64],
}

pub struct Panel<'a> {
    pub y_label: &'a str,
    pub series: Vec<Series<'a>>,
    /// Horizontal lines (value, label), e.g. the ±350 kHz limit.
    pub limits: Vec<(f64, &'a str)>,
}

const W: f64 = 900.0;
const PANEL_H: f64 = 260.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 20.0;
const TOP: f64 = 40.0;
const GAP: f64 = 50.0;

/// "Nice" tick step for a range, 1-2-5 × 10ⁿ.
fn tick_step(span: f64) -> f64 {
    if span <= 0.0 || !span.is_finite() {
        return 1.0;
    }
    let raw = span / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let n = raw / mag;
    mag * if n < 1.5 {
        1.0
    } else if n < 3.5 {
        2.0
    } else if n < 7.5 {
        5.0
    } else {
        10.0
    }
}

fn fmt_tick(v: f64, step: f64) -> String {
    // Accumulated steps leave −1e-17 where 0 is meant: never print "-0".
    let v = if v.abs() < step * 1e-9 { 0.0 } else { v };
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10()).ceil() as usize
    };
    format!("{v:.decimals$}")
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Render panels stacked vertically, sharing the x axis label.
pub fn render(title: &str, x_label: &str, panels: &[Panel]) -> String {
    let h = TOP + panels.len() as f64 * (PANEL_H + GAP) + 10.0;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{h}" viewBox="0 0 {W} {h}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = writeln!(
        s,
        r#"<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>"#,
        W / 2.0,
        esc(title)
    );
    for (i, p) in panels.iter().enumerate() {
        let y0 = TOP + i as f64 * (PANEL_H + GAP);
        render_panel(&mut s, p, y0, x_label);
    }
    s.push_str("</svg>\n");
    s
}

fn render_panel(s: &mut String, p: &Panel, top: f64, x_label: &str) {
    let (pw, ph) = (W - LEFT - RIGHT, PANEL_H);
    let finite = |v: &&f64| v.is_finite();
    let xs = p.series.iter().flat_map(|s| s.x.iter()).filter(finite);
    let (xmin, xmax) = xs.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
    let ys = p
        .series
        .iter()
        .flat_map(|s| s.y.iter())
        .filter(finite)
        .copied()
        .chain(p.limits.iter().map(|l| l.0));
    let (mut ymin, mut ymax) = ys.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if xmin >= xmax || ymin > ymax {
        // Nothing to draw (a following error in velocity mode): say so where it would be.
        let _ = writeln!(
            s,
            r##"<rect x="{LEFT}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#444"/><text x="{:.1}" y="{:.1}" text-anchor="middle" fill="#888">{}: no data</text>"##,
            LEFT + pw / 2.0,
            top + ph / 2.0,
            esc(p.y_label)
        );
        return;
    }
    if ymin == ymax {
        ymin -= 1.0;
        ymax += 1.0;
    }
    let pad = 0.05 * (ymax - ymin);
    let (ymin, ymax) = (ymin - pad, ymax + pad);
    let sx = |x: f64| LEFT + (x - xmin) / (xmax - xmin) * pw;
    let sy = |y: f64| top + ph - (y - ymin) / (ymax - ymin) * ph;
    let _ = writeln!(
        s,
        r##"<rect x="{LEFT}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#444"/>"##
    );
    // Grid and ticks.
    let ystep = tick_step(ymax - ymin);
    let mut v = (ymin / ystep).ceil() * ystep;
    while v <= ymax {
        let y = sy(v);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#ddd"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            LEFT + pw,
            LEFT - 6.0,
            y + 4.0,
            fmt_tick(v, ystep)
        );
        v += ystep;
    }
    let xstep = tick_step(xmax - xmin);
    let mut v = (xmin / xstep).ceil() * xstep;
    while v <= xmax + 1e-12 {
        let x = sx(v);
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{top}" x2="{x:.1}" y2="{:.1}" stroke="#eee"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            top + ph,
            top + ph + 16.0,
            fmt_tick(v, xstep)
        );
        v += xstep;
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        LEFT + pw / 2.0,
        top + ph + 32.0,
        esc(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(18,{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        top + ph / 2.0,
        esc(p.y_label)
    );
    for (value, label) in &p.limits {
        let y = sy(*value);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#c00" stroke-dasharray="6,4"/><text x="{:.1}" y="{:.1}" fill="#c00">{}</text>"##,
            LEFT + pw,
            LEFT + 6.0,
            y - 4.0,
            esc(label)
        );
    }
    // Legend box top-right, drawn first so the curves stay visible through it.
    let lx = LEFT + pw - 150.0;
    let _ = writeln!(
        s,
        r##"<rect x="{lx:.1}" y="{:.1}" width="140" height="{:.1}" fill="white" fill-opacity="0.85" stroke="#ccc"/>"##,
        top + 6.0,
        8.0 + 16.0 * p.series.len() as f64
    );
    for (k, series) in p.series.iter().enumerate() {
        // At most ~2 points per pixel column: keeps files small for minute-long runs.
        let n = series.x.len().min(series.y.len());
        let stride = (n / 2000).max(1);
        let mut d = String::new();
        for i in (0..n)
            .step_by(stride)
            .chain(std::iter::once(n.saturating_sub(1)))
        {
            let (x, y) = (series.x[i], series.y[i]);
            if x.is_finite() && y.is_finite() {
                let _ = write!(
                    d,
                    "{}{:.1},{:.1}",
                    if d.is_empty() { "M" } else { " L" },
                    sx(x),
                    sy(y.clamp(ymin, ymax))
                );
            }
        }
        let dash = if series.dashed {
            r#" stroke-dasharray="5,3""#
        } else {
            ""
        };
        let _ = writeln!(
            s,
            r#"<path d="{d}" fill="none" stroke="{}" stroke-width="1.6"{dash}/>"#,
            series.colour
        );
        let ly = top + 18.0 + 16.0 * k as f64;
        let _ = writeln!(
            s,
            r#"<line x1="{:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{}" stroke-width="2"{dash}/><text x="{:.1}" y="{:.1}">{}</text>"#,
            lx + 8.0,
            lx + 32.0,
            series.colour,
            lx + 38.0,
            ly + 4.0,
            esc(series.label)
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_well_formed_svg_with_series_and_limits() {
        let x = [0.0, 1.0, 2.0];
        let y = [0.0, 1.0, 0.5];
        let svg = render(
            "t <1>",
            "time (s)",
            &[Panel {
                y_label: "u",
                series: vec![Series {
                    label: "u",
                    colour: "#06c",
                    dashed: false,
                    x: &x,
                    y: &y,
                }],
                limits: vec![(1.2, "limit")],
            }],
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(
            svg.contains("t &lt;1&gt;") && svg.contains("limit") && svg.contains("<path d=\"M")
        );
    }

    #[test]
    fn tick_steps_are_1_2_5() {
        assert_eq!(tick_step(10.0), 2.0);
        assert_eq!(tick_step(0.7), 0.1);
        assert_eq!(tick_step(350_000.0), 50_000.0);
    }
}
