//! Replays (issue 10, docs/viewer.md): a recorded AP drawer read back
//! against its own CSV rows and its contact force, the format's round trip,
//! the size budgets, the glb and VTK structure, the viewer page's content,
//! and bad input (no recording, truncated pose file, a mesh that cannot be
//! found) with no half-written output left behind.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use tkr::implants::{resolve_implant, Implant};
use tkr::math::{Pose, Pt3, Vec3};
use tkr::testframe::run::Method;
use tkr::testframe::test_spec::TestSpec;
use tkr::testframe::{FrameOptions, TestFrame};
use tkr::view::format::{
    BodySpec, ChannelSpec, ContactSpec, Frame, Header, LineSpec, MeshRef, PlotSpec, Replay,
    ReplayWriter, SourceSpec, Units,
};
use tkr::view::json::{self, Json};
use tkr::view::scene::{Budget, Scene};
use tkr::view::{view, ViewOptions};

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("view_replay")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// One short recorded drawer (+-3 mm, 1 s, 21 samples) shared by the
/// tests, with its rows and the frame it ran on.
struct Run {
    dir: PathBuf,
    rows: Vec<Vec<f64>>,
    frame: TestFrame,
}

fn run() -> &'static Run {
    static RUN: OnceLock<Run> = OnceLock::new();
    RUN.get_or_init(|| {
        let implant = Implant::load(&resolve_implant("ps_medium").unwrap()).unwrap();
        let frame = TestFrame::new(implant, FrameOptions::default()).unwrap();
        let mut spec = TestSpec::ap_drawer(3e-3, 3e-3, 300.0);
        spec.freq = 1.0;
        spec.cycles = 1.0;
        spec.sample_interval = 0.05;
        let dir = scratch("drawer");
        let mut rows = Vec::new();
        let (o, _, header) = tkr::view::record::run_test_recorded(
            &frame,
            &spec,
            &Method::QuasiStatic { tol: 1e-6 },
            &dir,
            "drawer",
            &mut |r| {
                rows.push(r.to_vec());
                Ok(())
            },
        )
        .unwrap();
        assert_eq!(o.samples, rows.len());
        assert_eq!(header, dir.join("drawer.replay.toml"));
        Run { dir, rows, frame }
    })
}

/// A copy of the recorded run folder to break.
fn copy_run(name: &str) -> PathBuf {
    let d = scratch(name);
    for f in ["drawer.replay.toml", "drawer.replay.bin"] {
        std::fs::copy(run().dir.join(f), d.join(f)).unwrap();
    }
    d
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn recorded_drawer_reads_back_as_its_rows_and_its_contact() {
    let r = run();
    let replay = Replay::read(&r.dir.join("drawer.replay.toml")).unwrap();
    let h = &replay.header;
    assert_eq!(h.kind, "frame");
    assert_eq!(replay.frames.len(), r.rows.len());
    assert_eq!((h.plot.x.as_str(), h.plot.y.as_str()), ("ap", "ap_force"));
    let names: Vec<&str> = h.channels.iter().map(|c| c.name.as_str()).collect();
    let ap = names.iter().position(|n| *n == "ap").unwrap();
    let fx = names.iter().position(|n| *n == "contact_force_x").unwrap();
    // Channels: the CSV rows, to f32 precision.
    for (f, row) in replay.frames.iter().zip(&r.rows) {
        assert!(close(f.t, row[0], 1e-6));
        for (a, b) in f.channels.iter().zip(row) {
            assert!(close(*a, *b, 1e-6), "{a} vs {b}");
        }
    }
    // Spring anchors: the implant's layer.
    let layer = r.frame.implant.tibiofemoral.layer();
    assert_eq!(replay.springs[0].len(), layer.len());
    for (a, b) in replay.springs[0].iter().zip(&layer.points) {
        assert!((a - b).norm() < 1e-8);
    }
    let ins = h
        .bodies
        .iter()
        .position(|b| b.name == "tibial_insert")
        .unwrap();
    let x0 = replay.frames[0].poses[ins].translation.x;
    let mut engaged_frames = 0;
    for f in &replay.frames {
        // The insert's pose follows the AP channel (the drive).
        let dx = f.poses[ins].translation.x - x0;
        assert!((dx - (f.channels[ap] - replay.frames[0].channels[ap])).abs() < 2e-6);
        // Pressure x area x normal summed over the springs is the contact
        // force on the femur the run reported.
        let rot = f.poses[ins].rotation;
        let mut sum = Vec3::zeros();
        for (i, p) in f.pressures[0].iter().enumerate() {
            sum += *p * layer.areas[i] * (rot * layer.normals[i]);
        }
        let reported = Vec3::new(f.channels[fx], f.channels[fx + 1], f.channels[fx + 2]);
        assert!(
            (sum - reported).norm() < 1e-3 * reported.norm() + 1e-3,
            "t = {}: springs {sum:?} vs run {reported:?}",
            f.t
        );
        if f.pressures[0].iter().any(|p| *p > 0.0) {
            engaged_frames += 1;
        }
    }
    assert_eq!(engaged_frames, replay.frames.len());
}

fn toy_header() -> Header {
    Header {
        format: String::new(),
        version: 0,
        kind: "frame".into(),
        title: "toy <run> & \"quotes\"".into(),
        data: String::new(),
        frames: 0,
        units: Units::default(),
        source: SourceSpec::default(),
        plot: PlotSpec {
            x: "x".into(),
            y: "y".into(),
        },
        bodies: vec![
            BodySpec {
                name: "a".into(),
                mesh: MeshRef::Box {
                    center: [0.0; 3],
                    size: [0.01; 3],
                },
            },
            BodySpec {
                name: "b".into(),
                mesh: MeshRef::Segment {
                    from: [0.0; 3],
                    to: [0.0, 0.1, 0.0],
                    radius: 0.01,
                },
            },
        ],
        contacts: vec![ContactSpec {
            name: "c".into(),
            body: "b".into(),
            springs: 3,
        }],
        lines: vec![LineSpec {
            name: "l".into(),
            kind: "tendon".into(),
        }],
        channels: vec![
            ChannelSpec {
                name: "x".into(),
                unit: "m".into(),
            },
            ChannelSpec {
                name: "y".into(),
                unit: "N".into(),
            },
        ],
    }
}

fn toy_frame(k: usize) -> Frame {
    let s = k as f64;
    Frame {
        t: 0.1 * s,
        poses: vec![
            Pose::translation(0.001 * s, 0.0, 0.0),
            Pose::from_parts(
                nalgebra::Translation3::new(0.0, 0.002 * s, 0.0),
                nalgebra::UnitQuaternion::from_euler_angles(0.1 * s, 0.2, -0.3 * s),
            ),
        ],
        pressures: vec![vec![0.0, 1e6 * s, 2.5e5]],
        lines: vec![(Pt3::new(0.0, 0.0, s), Pt3::new(1.0, 2.0, 3.0), 10.0 * s)],
        channels: vec![0.001 * s, -5.0 * s],
    }
}

#[test]
fn format_round_trip() {
    let d = scratch("toy");
    let springs = [
        Pt3::new(0.0, 0.0, 0.0),
        Pt3::new(0.01, 0.0, 0.0),
        Pt3::new(0.0, 0.0, 0.01),
    ];
    let mut w = ReplayWriter::create(&d, "toy", toy_header(), &[&springs]).unwrap();
    for k in 0..5 {
        w.write(&toy_frame(k)).unwrap();
    }
    // A frame of the wrong shape is refused, not written.
    let mut bad = toy_frame(9);
    bad.pressures[0].pop();
    assert!(w.write(&bad).is_err());
    let path = w.finish().unwrap();
    let r = Replay::read(&path).unwrap();
    assert_eq!(r.header.frames, 5);
    assert_eq!(r.header.title, toy_header().title);
    assert_eq!(r.header.bodies, toy_header().bodies);
    let bytes = std::fs::metadata(d.join("toy.replay.bin")).unwrap().len() as usize;
    // 9 anchor floats, then 5 frames of 1 + 14 + 3 + 7 + 2 floats.
    assert_eq!(bytes, 4 * (9 + 5 * 27));
    assert_eq!(Some(bytes), r.header.data_bytes());
    for (k, f) in r.frames.iter().enumerate() {
        let e = toy_frame(k);
        assert!(close(f.t, e.t, 1e-7));
        for (a, b) in f.poses.iter().zip(&e.poses) {
            assert!((a.translation.vector - b.translation.vector).norm() < 1e-8);
            assert!(a.rotation.angle_to(&b.rotation) < 1e-6);
        }
        for (a, b) in f.pressures[0].iter().zip(&e.pressures[0]) {
            assert!(close(*a, *b, 1e-7));
        }
        assert!((f.lines[0].0 - e.lines[0].0).norm() < 1e-7);
        assert!(close(f.lines[0].2, e.lines[0].2, 1e-7));
        assert!(close(f.channels[1], e.channels[1], 1e-7));
    }
    assert_eq!(r.springs[0].len(), 3);

    // A zeroed orientation (frame 2, body b) is reported with where it is.
    let bin = d.join("toy.replay.bin");
    let mut raw = std::fs::read(&bin).unwrap();
    let at = 4 * (9 + 2 * 27 + 1 + 7 + 3);
    raw[at..at + 16].fill(0);
    std::fs::write(&bin, &raw).unwrap();
    let e = Replay::read(&path).unwrap_err().to_string();
    assert!(
        e.contains("frame 2, body 'b'") && e.contains("unit quaternion"),
        "{e}"
    );
    // Counts that overflow are refused, not multiplied.
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("frames = 5", &format!("frames = {}", usize::MAX / 2));
    std::fs::write(&path, text).unwrap();
    let e = Replay::read(&path).unwrap_err().to_string();
    assert!(e.contains("counts too large"), "{e}");
}

#[test]
fn folder_without_poses_says_how_to_record() {
    let d = scratch("no_poses");
    std::fs::write(d.join("ap-drawer.csv"), "time [s]\n0\n").unwrap();
    let e = view(&d, &ViewOptions::default()).unwrap_err().to_string();
    assert!(e.contains("no recorded poses"), "{e}");
    assert!(e.contains("--record"), "{e}");
    assert!(!d.join("viewer.html").exists());
}

fn leftovers(d: &Path) -> Vec<String> {
    std::fs::read_dir(d)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.contains(".tmp") || n.ends_with(".html") || n.ends_with(".glb"))
        .collect()
}

#[test]
fn truncated_pose_file_is_an_error_and_the_old_viewer_stays() {
    let d = copy_run("truncated");
    let html = d.join("viewer.html");
    std::fs::write(&html, "previous viewer").unwrap();
    let bin = d.join("drawer.replay.bin");
    let bytes = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &bytes[..bytes.len() - 10]).unwrap();
    let opts = ViewOptions {
        html: Some(html.clone()),
        glb: Some(d.join("x.glb")),
        ..Default::default()
    };
    let e = view(&d, &opts).unwrap_err().to_string();
    assert!(e.contains("drawer.replay.bin"), "{e}");
    assert!(e.contains("truncated"), "{e}");
    assert!(e.contains(&format!("expected {}", bytes.len())), "{e}");
    assert_eq!(std::fs::read_to_string(&html).unwrap(), "previous viewer");
    assert_eq!(leftovers(&d), vec!["viewer.html".to_string()]);
}

#[test]
fn a_mesh_that_cannot_be_found_is_an_error() {
    // The implant model is gone (recorded file and name).
    let d = copy_run("no_model");
    let h = d.join("drawer.replay.toml");
    let text = std::fs::read_to_string(&h).unwrap();
    let text = text
        .replace("implant = \"ps_medium\"", "implant = \"no_such_implant\"")
        .lines()
        .map(|l| {
            if l.starts_with("implant_file") {
                "implant_file = \"/nonexistent/no_such_implant.toml\"".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&h, text).unwrap();
    let e = view(&d, &ViewOptions::default()).unwrap_err().to_string();
    assert!(e.contains("cannot be found"), "{e}");
    assert!(e.contains("no_such_implant"), "{e}");
    assert!(e.contains("drawer.replay.toml"), "{e}");
    assert!(leftovers(&d).is_empty(), "{:?}", leftovers(&d));

    // The model is there but has no such part.
    let d = copy_run("no_part");
    let h = d.join("drawer.replay.toml");
    let text = std::fs::read_to_string(&h)
        .unwrap()
        .replace("part = \"insert\"", "part = \"kneecap\"");
    std::fs::write(&h, text).unwrap();
    let e = view(&d, &ViewOptions::default()).unwrap_err().to_string();
    assert!(e.contains("body 'tibial_insert'"), "{e}");
    assert!(e.contains("'kneecap'"), "{e}");
    assert!(leftovers(&d).is_empty(), "{:?}", leftovers(&d));
}

fn scene(budget: Budget) -> Scene {
    Scene::build(
        Replay::read(&run().dir.join("drawer.replay.toml")).unwrap(),
        budget,
    )
    .unwrap()
}

#[test]
fn meshes_and_frames_within_budget() {
    let full = scene(Budget {
        triangles_per_mesh: usize::MAX,
        ..Default::default()
    });
    let small = scene(Budget {
        triangles_per_mesh: 3000,
        max_frames: 7,
        ..Default::default()
    });
    let n = run().rows.len();
    assert_eq!(full.frames, (0..n).collect::<Vec<_>>());
    assert!(small.frames.len() <= 7, "{:?}", small.frames);
    assert_eq!(*small.frames.last().unwrap(), n - 1);
    assert_eq!(small.frames[0], 0);
    for (a, b) in full.meshes.iter().zip(&small.meshes) {
        assert_eq!(a.source_triangles, b.source_triangles);
        if a.source_triangles > 3000 {
            assert!(b.mesh.triangles.len() <= 3000, "{}", b.name);
            assert!(b.mesh.triangles.len() > 1000, "{}", b.name);
            assert_eq!(a.mesh.triangles.len(), a.source_triangles);
        }
    }
    // Pressure reaches the display vertices of the insert only, and the
    // decimated insert still shows the contact.
    for s in [&full, &small] {
        let ins = s.meshes.iter().find(|m| m.name == "tibial_insert").unwrap();
        assert!(ins.contact.is_some());
        let p = s.vertex_pressure(ins, 0);
        assert_eq!(p.len(), ins.mesh.positions.len());
        assert!(p.iter().any(|x| *x > 0.0));
        let fem = s
            .meshes
            .iter()
            .find(|m| m.name == "femoral_component")
            .unwrap();
        assert!(s.vertex_pressure(fem, 0).is_empty());
    }
    // A byte budget below one frame per pose still keeps first and last.
    let tiny = scene(Budget {
        motion_bytes: 1,
        ..Default::default()
    });
    assert_eq!(tiny.frames, vec![0, n - 1]);
}

#[test]
fn glb_parses_back_with_matching_counts() {
    let s = scene(Budget {
        triangles_per_mesh: 4000,
        max_frames: 10,
        ..Default::default()
    });
    let bytes = tkr::view::glb::scene_glb(&s).unwrap();
    let (doc, bin) = tkr::view::glb::read_glb(&bytes, "test.glb").unwrap();
    let arr = |j: &Json, k: &str| j.get(k).and_then(|v| v.as_arr()).unwrap().to_vec();
    let num = |j: &Json, k: &str| j.get(k).and_then(|v| v.as_usize()).unwrap();
    assert_eq!(
        doc.get("asset").unwrap().get("version").unwrap().as_str(),
        Some("2.0")
    );
    let accessors = arr(&doc, "accessors");
    let views = arr(&doc, "bufferViews");
    assert_eq!(num(&arr(&doc, "buffers")[0], "byteLength"), bin.len());
    for v in &views {
        assert!(num(v, "byteOffset") + num(v, "byteLength") <= bin.len());
        assert_eq!(num(v, "byteOffset") % 4, 0);
    }
    let comps = |t: &str| match t {
        "SCALAR" => 1,
        "VEC3" => 3,
        "VEC4" => 4,
        _ => panic!("{t}"),
    };
    for a in &accessors {
        let v = &views[num(a, "bufferView")];
        let n = num(a, "count") * comps(a.get("type").unwrap().as_str().unwrap());
        assert_eq!(4 * n, num(v, "byteLength"));
    }
    let meshes = arr(&doc, "meshes");
    let nodes = arr(&doc, "nodes");
    assert_eq!(meshes.len(), s.meshes.len());
    assert_eq!(nodes.len(), s.meshes.len());
    for (m, sm) in meshes.iter().zip(&s.meshes) {
        let prim = &arr(m, "primitives")[0];
        let attrs = prim.get("attributes").unwrap();
        let pos = &accessors[num(attrs, "POSITION")];
        assert_eq!(num(pos, "count"), sm.mesh.positions.len());
        assert_eq!(arr(pos, "min").len(), 3);
        assert_eq!(
            num(&accessors[num(attrs, "COLOR_0")], "count"),
            sm.mesh.positions.len()
        );
        assert_eq!(
            num(&accessors[num(prim, "indices")], "count"),
            3 * sm.mesh.triangles.len()
        );
    }
    let anim = &arr(&doc, "animations")[0];
    let channels = arr(anim, "channels");
    let samplers = arr(anim, "samplers");
    assert_eq!(channels.len(), 2 * s.meshes.len());
    for sm in &samplers {
        let input = &accessors[num(sm, "input")];
        assert_eq!(num(input, "count"), s.frames.len());
        assert_eq!(arr(input, "min")[0].as_f64(), Some(0.0));
        let out = &accessors[num(sm, "output")];
        assert_eq!(num(out, "count"), s.frames.len());
    }
    // The insert is coloured (pressure at the peak frame), not plain.
    let ins = s
        .meshes
        .iter()
        .position(|m| m.name == "tibial_insert")
        .unwrap();
    let ca = &accessors[num(
        arr(&meshes[ins], "primitives")[0]
            .get("attributes")
            .unwrap(),
        "COLOR_0",
    )];
    let v = &views[num(ca, "bufferView")];
    let o = num(v, "byteOffset");
    let cols: Vec<f32> = bin[o..o + num(v, "byteLength")]
        .chunks(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    let plain = s.meshes[ins].colour;
    assert!(cols.chunks(3).any(|c| c != plain));
    // Broken files are reported.
    assert!(tkr::view::glb::read_glb(&bytes[..bytes.len() - 4], "t").is_err());
    let mut bad = bytes.clone();
    bad[0] = b'x';
    assert!(tkr::view::glb::read_glb(&bad, "t").is_err());
    // Deterministic.
    assert_eq!(bytes, tkr::view::glb::scene_glb(&s).unwrap());
}

/// Attribute `name` of the first tag of `tag` in `s`.
fn attr(s: &str, name: &str) -> usize {
    let i = s.find(&format!("{name}=\"")).unwrap() + name.len() + 2;
    s[i..i + s[i..].find('"').unwrap()].parse().unwrap()
}

/// Tags balance (a small well-formedness check: every element closed in
/// order).
fn balanced(xml: &str) -> bool {
    let mut stack: Vec<String> = Vec::new();
    let mut rest = xml;
    while let Some(i) = rest.find('<') {
        let j = rest[i..].find('>').unwrap() + i;
        let tag = &rest[i + 1..j];
        rest = &rest[j + 1..];
        if tag.starts_with('?') || tag.ends_with('/') {
            continue;
        }
        if let Some(name) = tag.strip_prefix('/') {
            if stack.pop().as_deref() != Some(name) {
                return false;
            }
        } else {
            stack.push(tag.split_whitespace().next().unwrap().to_string());
        }
    }
    stack.is_empty()
}

fn array_len(piece: &str, name: &str) -> usize {
    let i = piece.find(&format!("Name=\"{name}\"")).unwrap();
    let start = i + piece[i..].find('>').unwrap() + 1;
    let end = start + piece[start..].find("</DataArray>").unwrap();
    piece[start..end].split_whitespace().count()
}

#[test]
fn vtk_series_counts_match() {
    let d = scratch("vtk");
    let opts = ViewOptions {
        vtk: Some(d.clone()),
        ..Default::default()
    };
    let wrote = view(&run().dir, &opts).unwrap();
    assert_eq!(wrote, vec![d.join("replay.pvd")]);
    let pvd = std::fs::read_to_string(d.join("replay.pvd")).unwrap();
    assert!(balanced(&pvd));
    let files: Vec<&str> = pvd
        .split("file=\"")
        .skip(1)
        .map(|s| &s[..s.find('"').unwrap()])
        .collect();
    assert_eq!(files.len(), run().rows.len());
    let times: Vec<f64> = pvd
        .split("timestep=\"")
        .skip(1)
        .map(|s| s[..s.find('"').unwrap()].parse().unwrap())
        .collect();
    assert!(times.windows(2).all(|w| w[1] > w[0]));
    for f in [files[0], files[files.len() / 2]] {
        let xml = std::fs::read_to_string(d.join(f)).unwrap();
        assert!(xml.starts_with("<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\""));
        assert!(balanced(&xml), "{f}");
        let pieces: Vec<&str> = xml.split("<Piece ").skip(1).collect();
        assert_eq!(pieces.len(), 5); // 5 bodies, no ligament lines
        let mut engaged = 0;
        for p in pieces {
            let (np, ntri) = (attr(p, "NumberOfPoints"), attr(p, "NumberOfPolys"));
            assert_eq!(array_len(p, "Points"), 3 * np);
            assert_eq!(array_len(p, "pressure"), np);
            let conn: Vec<&str> = p.split("Name=\"connectivity\"").collect();
            assert_eq!(conn.len(), 3); // Lines and Polys
            assert_eq!(array_len(conn[2], "offsets"), ntri);
            let c = &conn[2][conn[2].find('>').unwrap() + 1..];
            let idx: Vec<usize> = c[..c.find('<').unwrap()]
                .split_whitespace()
                .map(|x| x.parse().unwrap())
                .collect();
            assert_eq!(idx.len(), 3 * ntri);
            assert!(idx.iter().all(|&i| i < np));
            let pi = p.find("Name=\"pressure\"").unwrap();
            let ps = &p[pi + p[pi..].find('>').unwrap() + 1..];
            engaged += ps[..ps.find('<').unwrap()]
                .split_whitespace()
                .filter(|x| x.parse::<f64>().unwrap() > 0.0)
                .count();
        }
        assert!(engaged > 0, "{f}: no pressure on any vertex");
    }
}

#[test]
fn viewer_page_is_self_contained() {
    let d = copy_run("page");
    let wrote = view(&d, &ViewOptions::default()).unwrap();
    assert_eq!(wrote, vec![d.join("viewer.html")]);
    let page = std::fs::read_to_string(d.join("viewer.html")).unwrap();
    assert!(page.len() < 8 << 20, "{} bytes", page.len());
    // Nothing to fetch: no external scripts, styles or links. The vendored
    // three.js carries namespace strings (http://www.w3.org/...), so the
    // check is on the page around it.
    let three = include_str!("../assets/viewer/three.module.min.js");
    let orbit = include_str!("../assets/viewer/OrbitControls.js");
    let outside = page.replace(three, "").replace(orbit, "");
    for bad in ["http://", "https://", "<link", "src=", "@import", "url("] {
        assert!(!outside.contains(bad), "page refers to {bad}");
    }
    // The scene description parses and matches the replay.
    let meta_at = page
        .find("<script type=\"application/json\" id=\"meta\">")
        .unwrap();
    let m = &page[meta_at..];
    let m = &m[m.find('>').unwrap() + 1..m.find("</script>").unwrap()];
    let meta = json::parse(m, "meta").unwrap();
    assert_eq!(
        meta.get("frames").unwrap().as_usize(),
        Some(run().rows.len())
    );
    let meshes = meta.get("meshes").unwrap().as_arr().unwrap();
    assert_eq!(meshes.len(), 5);
    let contact: Vec<&Json> = meshes
        .iter()
        .filter(|m| m.get("pressure") != Some(&Json::Null))
        .collect();
    assert_eq!(contact.len(), 1);
    assert_eq!(
        contact[0].get("name").unwrap().as_str(),
        Some("tibial_insert")
    );
    // The payload holds every section the description points into.
    let p_at = page.find("id=\"payload\">").unwrap() + "id=\"payload\">".len();
    let b64 = &page[p_at..p_at + page[p_at..].find('<').unwrap()];
    let bytes = b64.len() / 4 * 3 - b64.chars().rev().take_while(|c| *c == '=').count();
    let end = |s: &Json, size: usize| {
        s.get("o").unwrap().as_usize().unwrap() + size * s.get("n").unwrap().as_usize().unwrap()
    };
    for mm in meshes {
        assert!(end(mm.get("positions").unwrap(), 4) <= bytes);
        assert!(end(mm.get("indices").unwrap(), 4) <= bytes);
    }
    assert!(end(meta.get("poses").unwrap(), 4) <= bytes);
    // Deterministic.
    let again = copy_run("page2");
    view(&again, &ViewOptions::default()).unwrap();
    assert_eq!(
        page,
        std::fs::read_to_string(again.join("viewer.html")).unwrap()
    );
}
