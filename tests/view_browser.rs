//! The viewer in a real browser (issue 10): a knee-rig squat and an AP
//! drawer are recorded, their viewers written, and headless Chromium (Debian's `chromium`, WebGL
//! through SwiftShader, no GPU) opens it at two slider positions. The
//! screenshots must show the meshes (pixels unlike the background in the
//! 3D view's centre) and differ from each other; the browser console must
//! hold the viewer's ready line and nothing else (the GL driver's
//! performance note on reading pixels back excepted).
//!
//! Chromium missing or unable to render is a failure, not a skip: `.ci/run`
//! installs it. `TKR_CHROMIUM` names another binary. With
//! `TKR_README_SCREENSHOT=1` the second screenshot is copied to
//! `docs/img/squat_replay.png` (the README's picture).

use std::path::{Path, PathBuf};
use std::process::Command;

use tkr::rig::{default_rig_path, run_squat, ButtonDesign, RigModel, SquatOptions};
use tkr::view::{view, ViewOptions};

const WIDTH: usize = 1200;
const HEIGHT: usize = 800;
/// The 3D view is the page left of the 380 px side panel.
const VIEW_WIDTH: usize = WIDTH - 380;
/// The scene background, #20242c.
const BACKGROUND: [u8; 3] = [0x20, 0x24, 0x2c];

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("view_browser")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn chromium() -> PathBuf {
    if let Some(p) = std::env::var_os("TKR_CHROMIUM") {
        return PathBuf::from(p);
    }
    for name in ["chromium", "chromium-browser", "google-chrome"] {
        for dir in std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default()) {
            let p = dir.join(name);
            if p.is_file() {
                return p;
            }
        }
    }
    panic!(
        "no Chromium found (looked for chromium, chromium-browser, google-chrome on PATH, and TKR_CHROMIUM): \
         install Debian's package with `apt-get install -y chromium` (.ci/run does)"
    );
}

/// Open `html` at `#f=<frac>` and screenshot it; returns the console lines.
fn shoot(html: &Path, frac: f64, png: &Path, profile: &Path) -> Vec<String> {
    let url = format!("file://{}#f={frac}", html.canonicalize().unwrap().display());
    let out = Command::new(chromium())
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--disable-quic",
            // WebGL without a GPU: ANGLE on SwiftShader.
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--hide-scrollbars",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=20000",
        ])
        .arg(format!("--window-size={WIDTH},{HEIGHT}"))
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(format!("--screenshot={}", png.display()))
        .arg(&url)
        .output()
        .expect("start chromium");
    let log = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        out.status.success() && png.is_file(),
        "chromium failed ({}) on {url}:\n{log}",
        out.status
    );
    log.lines()
        .filter(|l| l.contains(":CONSOLE"))
        .map(|l| l.to_string())
        .collect()
}

/// Decode an 8-bit RGB or RGBA, non-interlaced PNG (what Chromium writes)
/// to RGB pixels.
fn decode_png(bytes: &[u8]) -> (usize, usize, Vec<[u8; 3]>) {
    use std::io::Read;
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    let mut at = 8;
    let (mut w, mut h, mut channels) = (0usize, 0usize, 0usize);
    let mut idat = Vec::new();
    while at + 8 <= bytes.len() {
        let len = u32::from_be_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
        let kind = &bytes[at + 4..at + 8];
        let data = &bytes[at + 8..at + 8 + len];
        match kind {
            b"IHDR" => {
                w = u32::from_be_bytes(data[0..4].try_into().unwrap()) as usize;
                h = u32::from_be_bytes(data[4..8].try_into().unwrap()) as usize;
                assert_eq!(data[8], 8, "bit depth");
                channels = match data[9] {
                    2 => 3,
                    6 => 4,
                    c => panic!("PNG colour type {c}"),
                };
                assert_eq!(data[12], 0, "interlaced PNG");
            }
            b"IDAT" => idat.extend_from_slice(data),
            b"IEND" => break,
            _ => {}
        }
        at += 12 + len;
    }
    let mut raw = Vec::new();
    flate2::read::ZlibDecoder::new(&idat[..])
        .read_to_end(&mut raw)
        .unwrap();
    let stride = w * channels;
    assert_eq!(raw.len(), h * (stride + 1));
    let mut img = vec![0u8; h * stride];
    for y in 0..h {
        let filter = raw[y * (stride + 1)];
        let line = &raw[y * (stride + 1) + 1..(y + 1) * (stride + 1)];
        for x in 0..stride {
            let a = if x >= channels {
                img[y * stride + x - channels]
            } else {
                0
            } as i32;
            let b = if y > 0 { img[(y - 1) * stride + x] } else { 0 } as i32;
            let c = if x >= channels && y > 0 {
                img[(y - 1) * stride + x - channels]
            } else {
                0
            } as i32;
            let pred = match filter {
                0 => 0,
                1 => a,
                2 => b,
                3 => (a + b) / 2,
                4 => {
                    let p = a + b - c;
                    let (pa, pb, pc) = ((p - a).abs(), (p - b).abs(), (p - c).abs());
                    if pa <= pb && pa <= pc {
                        a
                    } else if pb <= pc {
                        b
                    } else {
                        c
                    }
                }
                f => panic!("PNG filter {f}"),
            };
            img[y * stride + x] = (line[x] as i32 + pred) as u8;
        }
    }
    let px = img.chunks(channels).map(|p| [p[0], p[1], p[2]]).collect();
    (w, h, px)
}

fn diff(a: [u8; 3], b: [u8; 3]) -> i32 {
    (0..3).map(|k| (a[k] as i32 - b[k] as i32).abs()).sum()
}

/// Open the viewer `html` of a replay of `frames` frames at the fractions
/// `fracs` of the run; check the console and the pictures; returns the
/// screenshot paths.
fn check_viewer(dir: &Path, html: &Path, frames: usize, fracs: [f64; 2]) -> Vec<PathBuf> {
    let mut shots = Vec::new();
    for (i, frac) in fracs.into_iter().enumerate() {
        let png = dir.join(format!("shot_{i}.png"));
        let console = shoot(html, frac, &png, &dir.join(format!("profile_{i}")));
        let expected = (frac * (frames - 1) as f64).round() as usize;
        let ready = format!("tkr viewer ready: frame {expected} of {frames}, 0 errors");
        assert!(
            console.iter().any(|l| l.contains(&ready)),
            "no '{ready}' in the console:\n{}",
            console.join("\n")
        );
        let others: Vec<&String> = console
            .iter()
            .filter(|l| {
                !l.contains("tkr viewer ready") && !l.contains("GPU stall due to ReadPixels")
            })
            .collect();
        assert!(others.is_empty(), "console messages:\n{others:?}");
        let (w, h, px) = decode_png(&std::fs::read(&png).unwrap());
        assert_eq!((w, h), (WIDTH, HEIGHT));
        shots.push((png, px));
    }

    // Meshes drawn: the centre of the 3D view is mostly not background
    // (the camera frames the implant), its corners mostly are.
    let region = |x0: usize, x1: usize, y0: usize, y1: usize| {
        (y0..y1).flat_map(move |y| (x0..x1).map(move |x| y * WIDTH + x))
    };
    let (cx, cy) = (VIEW_WIDTH / 2, HEIGHT / 2);
    let centre: Vec<usize> = region(cx - 150, cx + 150, cy - 150, cy + 150).collect();
    let corner: Vec<usize> = region(0, 40, HEIGHT - 40, HEIGHT).collect();
    for (png, px) in &shots {
        let drawn = centre
            .iter()
            .filter(|&&i| diff(px[i], BACKGROUND) > 30)
            .count();
        assert!(
            drawn * 100 > 30 * centre.len(),
            "{}: only {drawn} of {} centre pixels differ from the background",
            png.display(),
            centre.len()
        );
        let bg = corner
            .iter()
            .filter(|&&i| diff(px[i], BACKGROUND) <= 6)
            .count();
        assert!(
            bg * 100 > 90 * corner.len(),
            "{}: background not where expected",
            png.display()
        );
        // The pressure colours of the insert appear (saturated blue to red,
        // unlike the grey and ivory of the parts).
        let coloured = region(0, VIEW_WIDTH, 0, HEIGHT)
            .filter(|&i| {
                let [r, g, b] = px[i];
                let (mx, mn) = (r.max(g).max(b) as i32, r.min(g).min(b) as i32);
                mx - mn > 90
            })
            .count();
        assert!(
            coloured > 20,
            "{}: no pressure colours ({coloured} pixels)",
            png.display()
        );
    }
    let view_px: Vec<usize> = region(0, VIEW_WIDTH, 0, HEIGHT).collect();
    let changed = view_px
        .iter()
        .filter(|&&i| diff(shots[0].1[i], shots[1].1[i]) > 30)
        .count();
    assert!(
        changed * 1000 > 5 * view_px.len(),
        "the two slider positions look alike ({changed} of {} pixels differ)",
        view_px.len()
    );
    shots.into_iter().map(|s| s.0).collect()
}

#[test]
fn squat_replay_renders_in_chromium() {
    let dir = scratch("squat");
    let rig = default_rig_path();
    let model = RigModel::load_with(&rig, ButtonDesign::Implant).unwrap();
    let opts = SquatOptions::default();
    let result = run_squat(&model, &opts).unwrap();
    tkr::view::record::record_squat(&model, &rig, &opts, &result, &dir).unwrap();
    let html = dir.join("viewer.html");
    assert_eq!(
        view(&dir, &ViewOptions::default()).unwrap(),
        vec![html.clone()]
    );
    let shots = check_viewer(&dir, &html, result.samples.len(), [0.0, 0.6]);
    if std::env::var_os("TKR_README_SCREENSHOT").is_some() {
        let to = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/img/squat_replay.png");
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::copy(&shots[1], &to).unwrap();
    }
}

#[test]
fn drawer_replay_renders_in_chromium() {
    use tkr::implants::{resolve_implant, Implant};
    use tkr::testframe::test_spec::TestSpec;
    use tkr::testframe::{FrameOptions, TestFrame};
    let dir = scratch("drawer");
    let implant = Implant::load(&resolve_implant("ps_medium").unwrap()).unwrap();
    let frame = TestFrame::new(implant, FrameOptions::default()).unwrap();
    // +-5 mm in one 1 s cycle: anterior at a quarter, posterior at three.
    let mut spec = TestSpec::ap_drawer(5e-3, 5e-3, 300.0);
    spec.freq = 1.0;
    spec.cycles = 1.0;
    spec.sample_interval = 0.05;
    let mut n = 0;
    tkr::view::record::run_test_recorded(
        &frame,
        &spec,
        &tkr::testframe::run::Method::QuasiStatic { tol: 1e-6 },
        &dir,
        "drawer",
        &mut |_| {
            n += 1;
            Ok(())
        },
    )
    .unwrap();
    let html = dir.join("drawer.html");
    let opts = ViewOptions {
        html: Some(html.clone()),
        ..Default::default()
    };
    view(&dir, &opts).unwrap();
    check_viewer(&dir, &html, n, [0.25, 0.75]);
}
