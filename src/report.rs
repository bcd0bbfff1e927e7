//! Result files for contact runs: the per-region summary (CSV with units,
//! and a console table) and the contact-pressure map of a spring layer
//! (SVG, top view).

use std::fmt::Write as _;
use std::path::Path;

use crate::contact::{ContactResult, RegionSummary};
use crate::error::{Error, Result};
use crate::geometry::springs::SpringLayer;

/// Columns of the region summary CSV: name, unit, extractor.
type Column = (&'static str, &'static str, fn(&RegionSummary) -> f64);

/// `normal_force` is the sum of the springs' normal-force magnitudes;
/// `axial_force` the region's share of the axial (+Y) load, the +Y
/// component of its resultant on the femoral component (smaller, since the
/// springs' normals tilt away from the axis).
const COLUMNS: [Column; 9] = [
    ("engaged_springs", "1", |r| r.engaged as f64),
    ("normal_force", "N", |r| r.normal_force),
    ("axial_force", "N", |r| r.force.y),
    ("contact_area", "m^2", |r| r.area),
    ("peak_pressure", "Pa", |r| r.peak_pressure),
    ("mean_pressure", "Pa", |r| {
        if r.area > 0.0 {
            r.normal_force / r.area
        } else {
            0.0
        }
    }),
    ("cop_x", "m", |r| r.centre_of_pressure.x),
    ("cop_y", "m", |r| r.centre_of_pressure.y),
    ("cop_z", "m", |r| r.centre_of_pressure.z),
];

/// CSV text: one row per region; the header carries the units.
pub fn region_csv(result: &ContactResult) -> String {
    let mut s = String::from("region");
    for (n, u, _) in COLUMNS {
        let _ = write!(s, ",{n} [{u}]");
    }
    s.push('\n');
    for r in &result.regions {
        s.push_str(&r.name);
        for (_, _, f) in COLUMNS {
            let _ = write!(s, ",{:.9e}", f(r));
        }
        s.push('\n');
    }
    s
}

/// A console table in engineering units (N, mm^2, MPa, mm).
pub fn region_table(result: &ContactResult) -> String {
    let mut s = format!(
        "{:<10} {:>8} {:>10} {:>10} {:>10} {:>10} {:>24}\n",
        "region", "engaged", "normal N", "axial N", "area mm2", "peak MPa", "centre of pressure mm"
    );
    for r in &result.regions {
        let c = r.centre_of_pressure;
        let _ = writeln!(
            s,
            "{:<10} {:>8} {:>10.2} {:>10.2} {:>10.2} {:>10.3} {:>8.2} {:>7.2} {:>7.2}",
            r.name,
            r.engaged,
            r.normal_force,
            r.force.y,
            r.area * 1e6,
            r.peak_pressure * 1e-6,
            c.x * 1e3,
            c.y * 1e3,
            c.z * 1e3
        );
    }
    s
}

/// Contact-pressure map of `layer` seen from above (+Y): x (anterior) up,
/// z (lateral) to the right; one disc per spring of its area, coloured by
/// pressure, with a colour bar in MPa.
pub fn pressure_map_svg(layer: &SpringLayer, result: &ContactResult, title: &str) -> String {
    let (mut xmin, mut xmax, mut zmin, mut zmax) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for p in &layer.points {
        xmin = xmin.min(p.x);
        xmax = xmax.max(p.x);
        zmin = zmin.min(p.z);
        zmax = zmax.max(p.z);
    }
    let pad = 0.003;
    let (w_m, h_m) = (zmax - zmin + 2.0 * pad, xmax - xmin + 2.0 * pad);
    let scale = 640.0 / w_m.max(h_m); // px per metre
    let (w, h) = (w_m * scale, h_m * scale);
    let peak = (0..layer.len())
        .map(|i| result.spring_force[i] / layer.areas[i])
        .fold(0.0, f64::max);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{:.0}" height="{:.0}" viewBox="0 0 {:.1} {:.1}" font-family="sans-serif" font-size="12">"#,
        w + 110.0,
        h + 40.0,
        w + 110.0,
        h + 40.0
    );
    let _ = writeln!(
        s,
        r#"<rect width="100%" height="100%" fill="white"/><text x="4" y="14">{}</text>"#,
        xml_escape(title)
    );
    let _ = writeln!(s, r#"<g transform="translate(0,24)">"#);
    for i in 0..layer.len() {
        let p = layer.points[i];
        let cx = (p.z - zmin + pad) * scale;
        let cy = (xmax + pad - p.x) * scale;
        let r = (layer.areas[i] / std::f64::consts::PI).sqrt() * scale;
        let pr = result.spring_force[i] / layer.areas[i];
        let fill = if pr > 0.0 {
            colour(pr / peak)
        } else {
            "#e4e4e4".to_string()
        };
        let _ = writeln!(
            s,
            r#"<circle cx="{cx:.2}" cy="{cy:.2}" r="{r:.2}" fill="{fill}"/>"#
        );
    }
    // Orientation labels and the colour bar.
    let _ = writeln!(
        s,
        r#"<text x="{:.0}" y="12" text-anchor="middle">anterior</text>"#,
        0.5 * w
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.0}" y="{:.0}" text-anchor="end">lateral &#8594;</text>"#,
        w - 4.0,
        h - 4.0
    );
    for k in 0..=20 {
        let f = k as f64 / 20.0;
        let y = h - f * h * 0.8 - 0.1 * h;
        let _ = writeln!(
            s,
            r#"<rect x="{:.1}" y="{:.1}" width="16" height="{:.1}" fill="{}"/>"#,
            w + 20.0,
            y - 0.04 * h,
            0.045 * h,
            colour(f)
        );
        if k % 5 == 0 {
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}">{:.1}</text>"#,
                w + 40.0,
                y,
                f * peak * 1e-6
            );
        }
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}">MPa</text>"#,
        w + 40.0,
        0.06 * h
    );
    s.push_str("</g></svg>\n");
    s
}

/// Blue-green-yellow-red ramp for f in [0, 1].
fn colour(f: f64) -> String {
    let f = f.clamp(0.0, 1.0);
    let stops = [
        (0.0, [49, 54, 149]),
        (0.35, [69, 170, 120]),
        (0.7, [254, 224, 70]),
        (1.0, [215, 25, 28]),
    ];
    let k = stops
        .iter()
        .rposition(|(x, _)| *x <= f)
        .unwrap_or(0)
        .min(stops.len() - 2);
    let (x0, c0) = stops[k];
    let (x1, c1) = stops[k + 1];
    let t = (f - x0) / (x1 - x0);
    let c: Vec<u8> = (0..3)
        .map(|i| (c0[i] as f64 + t * (c1[i] as f64 - c0[i] as f64)).round() as u8)
        .collect();
    format!("#{:02x}{:02x}{:02x}", c[0], c[1], c[2])
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Write `text` to `dir/name`, creating `dir`.
pub fn write_text(dir: &Path, name: &str, text: &str) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join(name);
    std::fs::write(&path, text).map_err(|e| Error::io(&path, e))?;
    Ok(path)
}

/// The plots of a frame run from its recording, into `dir` as
/// `<stem>_force.svg` (AP force vs displacement when `drive` is `ap`, IE
/// torque vs angle when `ie`; none otherwise), `<stem>_secondary.svg` (SI,
/// ML, AP in mm and VV in deg vs time) and `<stem>_springs.svg` (engaged
/// springs per region vs time). Channels the recording lacks are left out.
pub fn run_plots(
    dir: &Path,
    stem: &str,
    title: &str,
    rec: &crate::output::Recording,
    drive: Option<&str>,
) -> Result<Vec<std::path::PathBuf>> {
    use crate::plot::{line_plot_svg, Series};
    let has = |n: &str| rec.channels.iter().any(|c| c.name == n);
    let scaled = |n: &str, k: f64| -> Result<Vec<f64>> {
        Ok(rec.column(n)?.iter().map(|v| v * k).collect())
    };
    let mut wrote = Vec::new();
    let deg = 180.0 / std::f64::consts::PI;
    let force = match drive {
        Some("ap") => Some((
            "ap",
            "ap_force",
            "AP displacement [mm]",
            "AP force [N]",
            1e3,
        )),
        Some("ie") => Some((
            "ie",
            "ie_torque",
            "IE rotation [deg]",
            "IE torque [N m]",
            deg,
        )),
        _ => None,
    };
    if let Some((x, y, xl, yl, k)) = force.filter(|f| has(f.0) && has(f.1)) {
        let (xs, ys) = (scaled(x, k)?, rec.column(y)?);
        let svg = line_plot_svg(
            title,
            xl,
            yl,
            &[Series {
                name: y,
                x: &xs,
                y: &ys,
            }],
        )?;
        wrote.push(write_text(dir, &format!("{stem}_force.svg"), &svg)?);
    }
    if !has("time") {
        return Ok(wrote);
    }
    let t = rec.column("time")?;
    let motions: Vec<(&str, Vec<f64>)> = [
        ("si", "SI [mm]", 1e3),
        ("ml", "ML [mm]", 1e3),
        ("vv", "VV [deg]", deg),
        ("ap", "AP [mm]", 1e3),
    ]
    .into_iter()
    .filter(|(n, _, _)| has(n))
    .map(|(n, label, k)| Ok((label, scaled(n, k)?)))
    .collect::<Result<_>>()?;
    let series: Vec<Series> = motions
        .iter()
        .map(|(n, v)| Series {
            name: n,
            x: &t,
            y: v,
        })
        .collect();
    if !series.is_empty() {
        let svg = line_plot_svg("secondary motions", "time [s]", "mm / deg", &series)?;
        wrote.push(write_text(dir, &format!("{stem}_secondary.svg"), &svg)?);
    }
    let counts: Vec<(String, Vec<f64>)> = rec
        .channels
        .iter()
        .filter_map(|c| {
            c.name
                .strip_prefix("engaged_springs_")
                .map(|r| (r.to_string(), c.name.clone()))
        })
        .map(|(r, n)| Ok((r, rec.column(&n)?)))
        .collect::<Result<_>>()?;
    let series: Vec<Series> = counts
        .iter()
        .map(|(r, v)| Series {
            name: r,
            x: &t,
            y: v,
        })
        .collect();
    if !series.is_empty() {
        let svg = line_plot_svg("engaged springs", "time [s]", "springs", &series)?;
        wrote.push(write_text(dir, &format!("{stem}_springs.svg"), &svg)?);
    }
    Ok(wrote)
}
