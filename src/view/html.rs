//! The self-contained HTML viewer: `assets/viewer/viewer.html` with three.js
//! (r170, MIT, vendored from the npm package `three@0.170.0`:
//! `build/three.module.min.js`, `examples/jsm/controls/OrbitControls.js`),
//! the viewer script, the scene description as JSON and the meshes and
//! motion as one base64 buffer, all inlined: the page loads nothing.
//!
//! Buffer sections (little-endian, 4-byte aligned, offsets in the JSON as
//! `{o, n}` = byte offset, element count): per mesh `f32` positions (body
//! frame, m) and `u32` indices, and for a contact mesh `u8` pressure per
//! kept frame per vertex (0 = no contact, 1..255 = the colour map over
//! (0, pressureMax]); `f32` kept-frame times; `f32` poses (frame x body x
//! [px py pz qx qy qz qw]); `f32` lines (frame x line x [a, b, force]);
//! `f32` main-plot x and y over the whole run.

use crate::error::{Error, Result};
use crate::view::scene::{Scene, SceneMesh};

const TEMPLATE: &str = include_str!("../../assets/viewer/viewer.html");
const VIEWER_JS: &str = include_str!("../../assets/viewer/viewer.js");
const THREE_JS: &str = include_str!("../../assets/viewer/three.module.min.js");
const ORBIT_JS: &str = include_str!("../../assets/viewer/OrbitControls.js");

/// Colour map stops (linear RGB) for pressure and line force, low to high.
pub const COLORMAP: [[f32; 3]; 6] = [
    [0.02, 0.03, 0.45],
    [0.0, 0.25, 1.0],
    [0.0, 0.85, 0.85],
    [0.15, 0.85, 0.1],
    [1.0, 0.8, 0.0],
    [0.85, 0.04, 0.02],
];

/// Colour of `x` in 0..1 on [`COLORMAP`].
pub fn colormap(x: f64) -> [f32; 3] {
    let x = x.clamp(0.0, 1.0) * (COLORMAP.len() - 1) as f64;
    let i = (x.floor() as usize).min(COLORMAP.len() - 2);
    let t = (x - i as f64) as f32;
    let (a, b) = (COLORMAP[i], COLORMAP[i + 1]);
    [
        a[0] * (1.0 - t) + b[0] * t,
        a[1] * (1.0 - t) + b[1] * t,
        a[2] * (1.0 - t) + b[2] * t,
    ]
}

/// Most points of the main plot's curve.
const PLOT_POINTS: usize = 4000;

/// Standard base64 (RFC 4648, with padding).
pub fn base64(bytes: &[u8]) -> String {
    const A: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(bytes.len().div_ceil(3) * 4);
    for c in bytes.chunks(3) {
        let n = (c[0] as u32) << 16
            | (*c.get(1).unwrap_or(&0) as u32) << 8
            | *c.get(2).unwrap_or(&0) as u32;
        s.push(A[(n >> 18) as usize & 63] as char);
        s.push(A[(n >> 12) as usize & 63] as char);
        s.push(if c.len() > 1 {
            A[(n >> 6) as usize & 63] as char
        } else {
            '='
        });
        s.push(if c.len() > 2 {
            A[n as usize & 63] as char
        } else {
            '='
        });
    }
    s
}

/// A JSON string literal; `<` escaped so no `</script>` can appear.
pub fn json_str(s: &str) -> String {
    let mut o = String::from("\"");
    for ch in s.chars() {
        match ch {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            '<' => o.push_str("\\u003c"),
            c if (c as u32) < 0x20 => o.push_str(&format!("\\u{:04x}", c as u32)),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

fn json_num(x: f64) -> String {
    if x.is_finite() {
        format!("{x}")
    } else {
        "0".into()
    }
}

/// The byte buffer and its sections.
#[derive(Default)]
struct Payload {
    bytes: Vec<u8>,
}

impl Payload {
    fn align(&mut self) {
        while self.bytes.len() % 4 != 0 {
            self.bytes.push(0);
        }
    }
    fn f32s(&mut self, v: impl IntoIterator<Item = f64>) -> String {
        self.align();
        let o = self.bytes.len();
        let mut n = 0;
        for x in v {
            self.bytes.extend_from_slice(&(x as f32).to_le_bytes());
            n += 1;
        }
        format!("{{\"o\":{o},\"n\":{n}}}")
    }
    fn u32s(&mut self, v: impl IntoIterator<Item = u32>) -> String {
        self.align();
        let o = self.bytes.len();
        let mut n = 0;
        for x in v {
            self.bytes.extend_from_slice(&x.to_le_bytes());
            n += 1;
        }
        format!("{{\"o\":{o},\"n\":{n}}}")
    }
    fn u8s(&mut self, v: &[u8]) -> String {
        self.align();
        let o = self.bytes.len();
        self.bytes.extend_from_slice(v);
        format!("{{\"o\":{o},\"n\":{}}}", v.len())
    }
}

/// Display scale and label of a channel: lengths in mm, angles in deg.
fn axis(name: &str, unit: &str) -> String {
    let (scale, shown) = match unit {
        "m" => (1e3, "mm"),
        "rad" => (180.0 / std::f64::consts::PI, "deg"),
        u => (1.0, u),
    };
    format!(
        "{{\"name\":{},\"scale\":{},\"label\":{}}}",
        json_str(name),
        json_num(scale),
        json_str(&format!("{name} [{shown}]"))
    )
}

/// Pressure `p` (Pa) as a byte: 0 for none, else 1..255 over (0, max].
fn quantise(p: f64, max: f64) -> u8 {
    if p <= 0.0 || max <= 0.0 {
        0
    } else {
        (1.0 + 254.0 * (p / max).min(1.0)).round() as u8
    }
}

/// The JSON of the buffer sections and plot that the page's metadata lists.
struct Sections {
    /// One object per display mesh.
    meshes: Vec<String>,
    times: String,
    poses: String,
    line_data: String,
    plot: String,
}

/// The viewer page of `scene`.
pub fn viewer_html(scene: &Scene) -> Result<String> {
    let mut pl = Payload::default();
    let mut meshes = Vec::new();
    let mut mesh_notes = Vec::new();
    for m in &scene.meshes {
        meshes.push(mesh_json(scene, m, &mut pl));
        if m.mesh.cell > 0.0 {
            mesh_notes.push(format!(
                "{} {} to {} triangles",
                m.name,
                m.source_triangles,
                m.mesh.triangles.len()
            ));
        }
    }
    let [times, poses, line_data] = motion_sections(scene, &mut pl);
    let plot = plot_json(scene, &mut pl)?;
    let meta = meta_json(
        scene,
        &Sections {
            meshes,
            times,
            poses,
            line_data,
            plot,
        },
    );
    let note = viewer_note(scene, &mesh_notes);
    fill_template(&scene.replay.header.title, &note, &meta, &pl.bytes)
}

/// Mesh `m`'s JSON; its positions, indices and (for a contact mesh) the
/// quantised pressure of every kept frame go into `pl`.
fn mesh_json(scene: &Scene, m: &SceneMesh, pl: &mut Payload) -> String {
    let k_frames = scene.frames.len();
    let positions = pl.f32s(m.mesh.positions.iter().flatten().copied());
    let indices = pl.u32s(m.mesh.triangles.iter().flatten().copied());
    let pressure = if let Some(ci) = m.contact {
        let mut q = Vec::with_capacity(k_frames * m.mesh.positions.len());
        for k in 0..k_frames {
            q.extend(
                scene
                    .vertex_pressure(m, k)
                    .iter()
                    .map(|&p| quantise(p, scene.pressure_max[ci])),
            );
        }
        pl.u8s(&q)
    } else {
        "null".into()
    };
    let focus = matches!(
        scene.replay.header.bodies[m.body].mesh,
        crate::view::format::MeshRef::Implant { .. }
    );
    format!(
        "{{\"name\":{},\"body\":{},\"colour\":[{},{},{}],\"translucent\":{},\"focus\":{focus},\"positions\":{positions},\"indices\":{indices},\"pressure\":{pressure}}}",
        json_str(&m.name),
        m.body,
        m.colour[0],
        m.colour[1],
        m.colour[2],
        m.translucent
    )
}

/// Sections of the kept frames' times, body poses and force lines.
fn motion_sections(scene: &Scene, pl: &mut Payload) -> [String; 3] {
    let r = &scene.replay;
    let kept: Vec<&crate::view::format::Frame> =
        scene.frames.iter().map(|&i| &r.frames[i]).collect();
    let times = pl.f32s(kept.iter().map(|f| f.t));
    let poses = pl.f32s(kept.iter().flat_map(|f| {
        f.poses.iter().flat_map(|p| {
            let t = p.translation.vector;
            let q = p.rotation.quaternion().coords;
            [t.x, t.y, t.z, q.x, q.y, q.z, q.w]
        })
    }));
    let line_data = pl.f32s(kept.iter().flat_map(|f| {
        f.lines
            .iter()
            .flat_map(|(a, b, force)| [a.x, a.y, a.z, b.x, b.y, b.z, *force])
    }));
    [times, poses, line_data]
}

/// The main plot over the whole run (strided to [`PLOT_POINTS`]): its JSON,
/// with the x and y samples in `pl`.
fn plot_json(scene: &Scene, pl: &mut Payload) -> Result<String> {
    let r = &scene.replay;
    let h = &r.header;
    let find = |name: &str| -> Result<(usize, String)> {
        h.channels
            .iter()
            .position(|c| c.name == name)
            .map(|i| (i, h.channels[i].unit.clone()))
            .ok_or_else(|| {
                Error::format(
                    r.path.display().to_string(),
                    "plot",
                    format!("channel '{name}' not recorded"),
                )
            })
    };
    let (xi, xu) = find(&h.plot.x)?;
    let (yi, yu) = find(&h.plot.y)?;
    let stride = r.frames.len().div_ceil(PLOT_POINTS).max(1);
    let idx: Vec<usize> = (0..r.frames.len()).step_by(stride).collect();
    let xs = pl.f32s(idx.iter().map(|&i| r.frames[i].channels[xi]));
    let ys = pl.f32s(idx.iter().map(|&i| r.frames[i].channels[yi]));
    let frame_index: Vec<String> = scene
        .frames
        .iter()
        .map(|&i| ((i + stride / 2) / stride).min(idx.len() - 1).to_string())
        .collect();
    Ok(format!(
        "{{\"title\":{},\"x\":{},\"y\":{},\"xs\":{xs},\"ys\":{ys},\"frameIndex\":[{}]}}",
        json_str(&format!("{} vs {}", h.plot.y, h.plot.x)),
        axis(&h.plot.x, &xu),
        axis(&h.plot.y, &yu),
        frame_index.join(",")
    ))
}

/// The scene description the viewer script reads (`{{META}}`).
fn meta_json(scene: &Scene, s: &Sections) -> String {
    let r = &scene.replay;
    let h = &r.header;
    let bodies: Vec<String> = h.bodies.iter().map(|b| json_str(&b.name)).collect();
    let lines: Vec<String> = h
        .lines
        .iter()
        .map(|l| {
            format!(
                "{{\"name\":{},\"kind\":{}}}",
                json_str(&l.name),
                json_str(&l.kind)
            )
        })
        .collect();
    let cmap: Vec<String> = COLORMAP
        .iter()
        .map(|c| format!("[{},{},{}]", c[0], c[1], c[2]))
        .collect();
    let scales: Vec<String> = h
        .contacts
        .iter()
        .zip(&scene.pressure_max)
        .map(|(c, p)| {
            format!(
                "{{\"name\":{},\"max\":{}}}",
                json_str(&c.name),
                json_num(*p)
            )
        })
        .collect();
    let view = if h.kind == "rig" {
        [1.0, 0.35, 0.8]
    } else {
        [1.0, 0.7, 0.9]
    };
    format!(
        "{{\"title\":{},\"kind\":{},\"frames\":{},\"framesRecorded\":{},\"times\":{},\"poses\":{},\"bodies\":[{}],\"meshes\":[{}],\"lines\":[{}],\"lineData\":{},\"scales\":[{}],\"forceMax\":{},\"plot\":{},\"colormap\":[{}],\"background\":\"#20242c\",\"view\":[{},{},{}],\"playRate\":1}}",
        json_str(&h.title),
        json_str(&h.kind),
        scene.frames.len(),
        r.frames.len(),
        s.times,
        s.poses,
        bodies.join(","),
        s.meshes.join(","),
        lines.join(","),
        s.line_data,
        scales.join(","),
        json_num(scene.force_max),
        s.plot,
        cmap.join(","),
        view[0],
        view[1],
        view[2]
    )
}

/// The caption under the view (`{{NOTE}}`): frames shown, mesh decimation
/// (`mesh_notes`) and peak pressures.
fn viewer_note(scene: &Scene, mesh_notes: &[String]) -> String {
    let peaks: Vec<String> = scene
        .replay
        .header
        .contacts
        .iter()
        .zip(&scene.pressure_peak)
        .map(|(c, p)| format!("{} {:.1} MPa", c.name, p / 1e6))
        .collect();
    format!(
        "{} of {} recorded frames shown; meshes decimated for display: {}. Pressure: nearest spring of the elastic foundation; colours saturate above each contact's 95th percentile; peaks: {}.",
        scene.frames.len(),
        scene.replay.frames.len(),
        if mesh_notes.is_empty() {
            "none needed".to_string()
        } else {
            mesh_notes.join(", ")
        },
        peaks.join(", ")
    )
}

/// [`TEMPLATE`] with its placeholders filled: the page title, caption,
/// metadata JSON, the vendored scripts and `payload` as base64.
fn fill_template(title: &str, note: &str, meta: &str, payload: &[u8]) -> Result<String> {
    let escape_html = |s: &str| {
        s.replace('&', "&amp;")
            .replace('<', "&lt;")
            .replace('>', "&gt;")
    };
    for (name, text) in [
        ("three.js", THREE_JS),
        ("OrbitControls", ORBIT_JS),
        ("viewer", VIEWER_JS),
    ] {
        if text.to_ascii_lowercase().contains("</script") {
            return Err(Error::numerical(
                "viewer",
                format!("the vendored {name} contains </script and cannot be inlined"),
            ));
        }
    }
    // One pass over the template: a value is never scanned for further
    // placeholders.
    let mut out = String::with_capacity(THREE_JS.len() + 2 * payload.len() + 100_000);
    let mut rest = TEMPLATE;
    while let Some(i) = rest.find("{{") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 2..];
        let j = after
            .find("}}")
            .ok_or_else(|| Error::numerical("viewer template", "unclosed {{ placeholder"))?;
        match &after[..j] {
            "TITLE" => out.push_str(&escape_html(title)),
            "NOTE" => out.push_str(&escape_html(note)),
            "THREE" => out.push_str(THREE_JS),
            "ORBIT" => out.push_str(ORBIT_JS),
            "META" => out.push_str(meta),
            "PAYLOAD" => out.push_str(&base64(payload)),
            "VIEWER" => out.push_str(VIEWER_JS),
            other => {
                return Err(Error::numerical(
                    "viewer template",
                    format!("unknown placeholder {{{{{other}}}}}"),
                ))
            }
        }
        rest = &after[j + 2..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_known_vectors() {
        // RFC 4648 section 10.
        for (i, o) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(i.as_bytes()), o);
        }
    }

    #[test]
    fn json_strings_cannot_close_the_script() {
        assert_eq!(
            json_str("a</script>\"\n"),
            "\"a\\u003c/script>\\\"\\u000a\""
        );
    }

    #[test]
    fn quantised_pressure() {
        assert_eq!(quantise(0.0, 1e6), 0);
        assert_eq!(quantise(1.0, 1e6), 1);
        assert_eq!(quantise(1e6, 1e6), 255);
        assert_eq!(quantise(2e6, 1e6), 255);
        assert_eq!(colormap(0.0), COLORMAP[0]);
        assert_eq!(colormap(1.0), COLORMAP[5]);
    }
}
