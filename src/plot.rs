//! Line plots as hand-written SVG (no dependency): force vs displacement,
//! torque vs angle, secondary motions, engaged springs vs time.
//!
//! Axes span "nice" tick values (steps 1, 2 or 5 x 10^n, [`nice_ticks`])
//! that cover the data; one `<polyline>` per series, distinct colours, a
//! legend at the right.

use std::fmt::Write as _;

use crate::error::{Error, Result};

/// One curve: `y` against `x` (equal lengths, finite values).
#[derive(Clone, Copy, Debug)]
pub struct Series<'a> {
    pub name: &'a str,
    pub x: &'a [f64],
    pub y: &'a [f64],
}

/// Colour-blind-friendly palette (Okabe-Ito, then a few more), cycled.
const COLOURS: [&str; 10] = [
    "#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#000000", "#f0e442",
    "#7f7f7f", "#8c564b",
];

const WIDTH: f64 = 760.0;
const HEIGHT: f64 = 480.0;
const LEFT: f64 = 84.0;
const RIGHT: f64 = 190.0;
const TOP: f64 = 40.0;
const BOTTOM: f64 = 56.0;

/// Tick values with a 1-2-5 step covering [min, max] with about `target`
/// intervals: the first tick is <= min, the last >= max. A degenerate range
/// (min == max) is widened around the value.
pub fn nice_ticks(min: f64, max: f64, target: usize) -> Vec<f64> {
    let (mut lo, mut hi) = if min <= max { (min, max) } else { (max, min) };
    if !(lo.is_finite() && hi.is_finite()) {
        return vec![0.0, 1.0];
    }
    if hi - lo <= 1e-12 * hi.abs().max(lo.abs()) {
        let d = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        lo -= d;
        hi += d;
    }
    let step = nice_step((hi - lo) / target.max(1) as f64);
    let kmin = (lo / step + 1e-9).floor() as i64;
    let kmax = (hi / step - 1e-9).ceil() as i64;
    (kmin..=kmax).map(|k| k as f64 * step).collect()
}

/// The smallest 1, 2 or 5 x 10^n >= raw.
fn nice_step(raw: f64) -> f64 {
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let m = if f <= 1.0 + 1e-9 {
        1.0
    } else if f <= 2.0 + 1e-9 {
        2.0
    } else if f <= 5.0 + 1e-9 {
        5.0
    } else {
        10.0
    };
    m * mag
}

/// Tick label with as many decimals as the step needs.
fn tick_label(v: f64, step: f64) -> String {
    let v = if v.abs() < 1e-9 * step { 0.0 } else { v };
    let biggest = v.abs().max(step);
    if step < 1e-4 || biggest >= 1e7 {
        let digits = ((biggest.log10().floor() - step.log10().floor()).max(0.0)) as usize;
        return format!("{v:.digits$e}");
    }
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    format!("{v:.decimals$}")
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// An SVG line plot of `series` with a title, axis labels (units belong in
/// them, e.g. "AP displacement [mm]") and a legend. Errors name the series
/// when x and y lengths differ or a value is non-finite, or when there is no
/// series at all.
pub fn line_plot_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
) -> Result<String> {
    let context = format!("plot `{title}`");
    if series.is_empty() {
        return Err(Error::parameter(
            context,
            "series",
            "none",
            "at least one series",
        ));
    }
    let [xmin, xmax, ymin, ymax] = data_extent(&context, series)?;
    let xt = nice_ticks(xmin, xmax, 8);
    let yt = nice_ticks(ymin, ymax, 6);
    let area = PlotArea {
        x0: xt[0],
        x1: xt[xt.len() - 1],
        y0: yt[0],
        y1: yt[yt.len() - 1],
        pw: WIDTH - LEFT - RIGHT,
        ph: HEIGHT - TOP - BOTTOM,
    };

    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" viewBox="0 0 {WIDTH} {HEIGHT}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(
        s,
        r#"<rect width="100%" height="100%" fill="white"/>
<text x="{:.1}" y="22" text-anchor="middle" font-size="15">{}</text>"#,
        LEFT + 0.5 * area.pw,
        xml_escape(title)
    );
    write_grid(&mut s, &area, &xt, &yt);
    write_frame_and_labels(&mut s, &area, x_label, y_label);
    write_curves(&mut s, &area, series);
    s.push_str("</svg>\n");
    Ok(s)
}

/// `[xmin, xmax, ymin, ymax]` over all points of `series` (0 to 1 when they
/// hold none); an error names a series whose x and y lengths differ or that
/// holds a non-finite value.
fn data_extent(context: &str, series: &[Series]) -> Result<[f64; 4]> {
    let (mut xmin, mut xmax, mut ymin, mut ymax) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for s in series {
        if s.x.len() != s.y.len() {
            return Err(Error::parameter(
                context,
                format!("series `{}`", s.name),
                format!("{} x values and {} y values", s.x.len(), s.y.len()),
                "x and y of equal length",
            ));
        }
        for (axis, values) in [("x", s.x), ("y", s.y)] {
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::parameter(
                    context,
                    format!("series `{}` {axis}[{i}]", s.name),
                    values[i],
                    "finite values (a plot cannot show NaN or infinity)",
                ));
            }
        }
        for (&x, &y) in s.x.iter().zip(s.y) {
            xmin = xmin.min(x);
            xmax = xmax.max(x);
            ymin = ymin.min(y);
            ymax = ymax.max(y);
        }
    }
    if xmin > xmax {
        (xmin, xmax, ymin, ymax) = (0.0, 1.0, 0.0, 1.0);
    }
    Ok([xmin, xmax, ymin, ymax])
}

/// The plotting area: data ranges at its edges (the outer ticks) and its
/// size in pixels; it starts at (`LEFT`, `TOP`).
struct PlotArea {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    pw: f64,
    ph: f64,
}

impl PlotArea {
    /// Pixel column of data `x`.
    fn px(&self, x: f64) -> f64 {
        LEFT + (x - self.x0) / (self.x1 - self.x0) * self.pw
    }

    /// Pixel row of data `y` (SVG rows grow downwards).
    fn py(&self, y: f64) -> f64 {
        TOP + (self.y1 - y) / (self.y1 - self.y0) * self.ph
    }
}

/// Grid lines, ticks and tick labels at the tick values `xt` and `yt`.
fn write_grid(s: &mut String, a: &PlotArea, xt: &[f64], yt: &[f64]) {
    let (pw, ph) = (a.pw, a.ph);
    let xstep = if xt.len() > 1 { xt[1] - xt[0] } else { 1.0 };
    let ystep = if yt.len() > 1 { yt[1] - yt[0] } else { 1.0 };
    for &x in xt {
        let xp = a.px(x);
        let _ = writeln!(
            s,
            r##"<line x1="{xp:.2}" y1="{TOP:.2}" x2="{xp:.2}" y2="{:.2}" stroke="#e0e0e0"/><text x="{xp:.2}" y="{:.2}" text-anchor="middle">{}</text>"##,
            TOP + ph,
            TOP + ph + 16.0,
            tick_label(x, xstep)
        );
    }
    for &y in yt {
        let yp = a.py(y);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT:.2}" y1="{yp:.2}" x2="{:.2}" y2="{yp:.2}" stroke="#e0e0e0"/><text x="{:.2}" y="{:.2}" text-anchor="end">{}</text>"##,
            LEFT + pw,
            LEFT - 6.0,
            yp + 4.0,
            tick_label(y, ystep)
        );
    }
}

/// The frame round the area, zero lines where zero is inside it, and the
/// axis labels.
fn write_frame_and_labels(s: &mut String, a: &PlotArea, x_label: &str, y_label: &str) {
    let (pw, ph) = (a.pw, a.ph);
    let _ = writeln!(
        s,
        r##"<rect x="{LEFT:.2}" y="{TOP:.2}" width="{pw:.2}" height="{ph:.2}" fill="none" stroke="#000"/>"##
    );
    if a.x0 < 0.0 && a.x1 > 0.0 {
        let xp = a.px(0.0);
        let _ = writeln!(
            s,
            r##"<line x1="{xp:.2}" y1="{TOP:.2}" x2="{xp:.2}" y2="{:.2}" stroke="#9e9e9e"/>"##,
            TOP + ph
        );
    }
    if a.y0 < 0.0 && a.y1 > 0.0 {
        let yp = a.py(0.0);
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT:.2}" y1="{yp:.2}" x2="{:.2}" y2="{yp:.2}" stroke="#9e9e9e"/>"##,
            LEFT + pw
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.2}" y="{:.2}" text-anchor="middle">{}</text>"#,
        LEFT + 0.5 * pw,
        HEIGHT - 14.0,
        xml_escape(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(18,{:.2}) rotate(-90)" text-anchor="middle">{}</text>"#,
        TOP + 0.5 * ph,
        xml_escape(y_label)
    );
}

/// One polyline per series and its legend entry, colours cycling through
/// [`COLOURS`].
fn write_curves(s: &mut String, a: &PlotArea, series: &[Series]) {
    for (k, ser) in series.iter().enumerate() {
        let colour = COLOURS[k % COLOURS.len()];
        let mut points = String::new();
        for (&x, &y) in ser.x.iter().zip(ser.y) {
            let _ = write!(points, "{:.2},{:.2} ", a.px(x), a.py(y));
        }
        let _ = writeln!(
            s,
            r#"<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{}"/>"#,
            points.trim_end()
        );
        let ly = TOP + 10.0 + 20.0 * k as f64;
        let lx = LEFT + a.pw + 14.0;
        let _ = writeln!(
            s,
            r#"<line x1="{lx:.2}" y1="{ly:.2}" x2="{:.2}" y2="{ly:.2}" stroke="{colour}" stroke-width="3"/><text x="{:.2}" y="{:.2}">{}</text>"#,
            lx + 22.0,
            lx + 28.0,
            ly + 4.0,
            xml_escape(ser.name)
        );
    }
}
