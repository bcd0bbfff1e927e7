//! Fuzzed mesh files (issue 25, "Fuzzed inputs"): the STL reader (binary and
//! ASCII) and the OBJ reader on random bytes and on structure-aware
//! mutations of real files (the Grand Challenge insert mesh, and STL / OBJ
//! text written from it): truncation, flipped bytes, facet counts that claim
//! more or fewer triangles than the file holds, coordinates swapped for NaN,
//! infinities and huge values, lines deleted or duplicated. Every input must
//! end in an error naming the file and the place (byte, facet, line,
//! triangle, vertex), or in a mesh whose numbers are all finite; no panic,
//! no hang. Case counts are printed (`cargo test --test fuzz_mesh --
//! --nocapture`) and listed in docs/testing.md.

mod fuzz_support;

use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

use proptest::prelude::*;
use tkr::geometry::obj::parse_obj;
use tkr::geometry::stl::{parse_stl, write_stl_ascii};
use tkr::geometry::Mesh;

use fuzz_support::{assert_names, config, mutate_text, scaled, within, Pick};

const CASES_BYTES: u32 = 400;
const CASES_BINARY: u32 = 300;
const CASES_TEXT: u32 = 300;

/// Where an STL / OBJ error may point.
const LOCATIONS: &[&str] = &["byte ", "facet ", "line ", "triangle ", "vertex ", "mesh"];

/// A valid mesh must carry only finite numbers: unit normals, positive areas.
fn check_mesh(label: &str, m: &Mesh) {
    assert!(m.num_triangles() > 0, "{label}: empty mesh accepted");
    for (i, v) in m.vertices().iter().enumerate() {
        assert!(
            v.iter().all(|x| x.is_finite()),
            "{label}: vertex {i} not finite: {v}"
        );
    }
    for (t, (n, a)) in m.face_normals().iter().zip(m.face_areas()).enumerate() {
        assert!(
            n.iter().all(|x| x.is_finite()) && (n.norm() - 1.0).abs() < 1e-9,
            "{label}: triangle {t} normal {n} is not a finite unit vector"
        );
        assert!(
            a.is_finite() && *a > 0.0,
            "{label}: triangle {t} area {a} is not finite and positive"
        );
    }
}

fn run_stl(label: &str, bytes: Vec<u8>) {
    let name = "fuzz.stl".to_string();
    let l = label.to_string();
    let r = within(label, move || {
        parse_stl(&bytes, &name).map_err(|e| e.to_string())
    });
    match r {
        Ok(m) => check_mesh(&l, &m),
        Err(e) => assert_names(&l, &e, "fuzz.stl", LOCATIONS),
    }
}

fn run_obj(label: &str, text: String) {
    let l = label.to_string();
    let r = within(label, move || {
        parse_obj(&text, "fuzz.obj").map_err(|e| e.to_string())
    });
    match r {
        Ok(m) => check_mesh(&l, &m),
        Err(e) => assert_names(&l, &e, "fuzz.obj", LOCATIONS),
    }
}

/// The first 200 facets of the real Grand Challenge insert mesh, as the
/// binary STL bytes of the file (header, count, records).
fn small_binary() -> &'static Vec<u8> {
    static B: OnceLock<Vec<u8>> = OnceLock::new();
    B.get_or_init(|| {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models/implants/meshes/grand_challenge_dm/tibial_insert_contact.stl");
        let full = std::fs::read(&path).expect("the Grand Challenge insert mesh");
        let n = 200usize;
        let mut b = full[..80].to_vec();
        b.extend_from_slice(&(n as u32).to_le_bytes());
        b.extend_from_slice(&full[84..84 + 50 * n]);
        parse_stl(&b, "subset").expect("the subset is a valid mesh");
        b
    })
}

/// The same facets as ASCII STL and as OBJ text.
fn texts() -> &'static (String, String) {
    static T: OnceLock<(String, String)> = OnceLock::new();
    T.get_or_init(|| {
        let m = parse_stl(small_binary(), "subset").unwrap();
        let tmp = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("tkr_fuzz_mesh_{}.stl", std::process::id()));
        write_stl_ascii(&tmp, &m).unwrap();
        let ascii = std::fs::read_to_string(&tmp).unwrap();
        let _ = std::fs::remove_file(&tmp);
        let mut obj = String::from("# fuzz seed\no part\n");
        for v in m.vertices() {
            writeln!(obj, "v {:e} {:e} {:e}", v.x, v.y, v.z).unwrap();
        }
        for (t, tri) in m.triangles().iter().enumerate() {
            // Every corner form the reader knows, in turn.
            let [a, b, c] = tri.map(|i| i + 1);
            let line = match t % 4 {
                0 => format!("f {a} {b} {c}"),
                1 => format!("f {a}/1 {b}/1 {c}/1"),
                2 => format!("f {a}//1 {b}//1 {c}//1"),
                _ => format!("f {a}/1/1 {b}/1/1 {c}/1/1"),
            };
            obj.push_str(&line);
            obj.push('\n');
        }
        parse_obj(&obj, "seed.obj").expect("the OBJ seed is valid");
        (ascii, obj)
    })
}

static BYTES_RUN: AtomicUsize = AtomicUsize::new(0);
static BINARY_RUN: AtomicUsize = AtomicUsize::new(0);
static ASCII_RUN: AtomicUsize = AtomicUsize::new(0);
static OBJ_RUN: AtomicUsize = AtomicUsize::new(0);

/// Random bytes, with and without an STL-like start, and random text as OBJ.
#[test]
fn random_bytes_stl_and_obj() {
    let cfg = config(CASES_BYTES);
    proptest!(cfg, |(body in prop::collection::vec(any::<u8>(), 0..600), prefix in 0u8..4)| {
        let mut b = match prefix {
            0 => Vec::new(),
            1 => b"solid x\n".to_vec(),
            2 => {
                // A header and a count that matches the body length, so the
                // bytes go to the binary parser whole.
                let mut h = vec![b' '; 80];
                h.extend_from_slice(&((body.len() / 50) as u32).to_le_bytes());
                h
            }
            _ => b"facet normal 0 0 1\nouter loop\nvertex ".to_vec(),
        };
        b.extend_from_slice(&body);
        if prefix == 2 {
            b.truncate(84 + 50 * (body.len() / 50));
        }
        run_stl(&format!("random bytes (prefix {prefix})"), b.clone());
        run_obj("random text", String::from_utf8_lossy(&b).into_owned());
        BYTES_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = BYTES_RUN.load(Ordering::Relaxed);
    println!(
        "fuzz_mesh random bytes: {n} cases (config.cases = {CASES_BYTES}), each as STL and as OBJ"
    );
    assert!(n >= scaled(CASES_BYTES));
}

/// Binary STL from the real mesh: the facet count set to a lie (up to
/// u32::MAX), truncation, byte flips, coordinates replaced by NaN / inf /
/// huge / subnormal floats, records duplicated or dropped.
#[test]
fn mutated_binary_stl() {
    let cfg = config(CASES_BINARY);
    proptest!(cfg, |(ops in prop::collection::vec((0u8..7, any::<u64>()), 1..4))| {
        let mut b = small_binary().clone();
        for &(op, seed) in &ops {
            let mut p = Pick::new(seed);
            match op {
                0 => {
                    // A facet count that disagrees with the size.
                    let n = *p.choose(&[0u32, 1, 199, 201, 1 << 20, u32::MAX / 50, u32::MAX / 50 + 1, u32::MAX]);
                    // (After a truncation into the header there is no
                    // count field left to set.)
                    if b.len() >= 84 {
                        b[80..84].copy_from_slice(&n.to_le_bytes());
                    }
                }
                1 => {
                    let k = p.below(b.len() + 1);
                    b.truncate(k);
                }
                2 => {
                    if !b.is_empty() {
                        let k = p.below(b.len());
                        b[k] ^= 1 << p.below(8);
                    }
                }
                3 => {
                    // One coordinate (or stored normal) replaced.
                    let facets = b.len().saturating_sub(84) / 50;
                    if facets > 0 {
                        let f = p.below(facets);
                        let c = p.below(12);
                        let v = *p.choose(&[f32::NAN, f32::INFINITY, f32::NEG_INFINITY, f32::MAX, -f32::MAX, 1e30, 1e20, 1e10, 1e-45, 0.0]);
                        let o = 84 + 50 * f + 4 * c;
                        b[o..o + 4].copy_from_slice(&v.to_le_bytes());
                    }
                }
                4 => {
                    // A record duplicated and the count kept in step.
                    let facets = b.len().saturating_sub(84) / 50;
                    if facets > 0 && b.len() == 84 + 50 * facets {
                        let f = p.below(facets);
                        let rec = b[84 + 50 * f..84 + 50 * (f + 1)].to_vec();
                        b.extend_from_slice(&rec);
                        b[80..84].copy_from_slice(&((facets + 1) as u32).to_le_bytes());
                    }
                }
                5 => {
                    // A header beginning with `solid` (as some exporters write).
                    if b.len() >= 5 {
                        b[..5].copy_from_slice(b"solid");
                    }
                }
                _ => {
                    // Every vertex of one facet collapsed onto one point.
                    let facets = b.len().saturating_sub(84) / 50;
                    if facets > 0 {
                        let o = 84 + 50 * p.below(facets) + 12;
                        let first = b[o..o + 12].to_vec();
                        b[o + 12..o + 24].copy_from_slice(&first);
                        b[o + 24..o + 36].copy_from_slice(&first);
                    }
                }
            }
        }
        run_stl(&format!("binary STL ops {ops:?}"), b);
        BINARY_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = BINARY_RUN.load(Ordering::Relaxed);
    println!("fuzz_mesh binary STL mutations: {n} cases (config.cases = {CASES_BINARY})");
    assert!(n >= scaled(CASES_BINARY));
}

/// ASCII STL and OBJ text of the real mesh with numbers swapped for bad
/// ones, lines deleted / duplicated / swapped, truncation, flipped bytes,
/// stray separators and carriage returns.
#[test]
fn mutated_ascii_stl_and_obj() {
    let cfg = config(CASES_TEXT);
    let (ascii, obj) = texts();
    proptest!(cfg, |(ops in prop::collection::vec((0u8..10, any::<u64>()), 1..4))| {
        let mut a = ascii.clone();
        let mut o = obj.clone();
        for &(op, seed) in &ops {
            a = mutate_text(&a, op, &mut Pick::new(seed), ' ');
            o = mutate_text(&o, op, &mut Pick::new(seed), ' ');
        }
        run_stl(&format!("ASCII STL ops {ops:?}"), a.into_bytes());
        ASCII_RUN.fetch_add(1, Ordering::Relaxed);
        run_obj(&format!("OBJ ops {ops:?}"), o);
        OBJ_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let (na, no) = (
        ASCII_RUN.load(Ordering::Relaxed),
        OBJ_RUN.load(Ordering::Relaxed),
    );
    println!("fuzz_mesh ASCII STL mutations: {na} cases, OBJ mutations: {no} cases (config.cases = {CASES_TEXT})");
    assert!(na >= scaled(CASES_TEXT) && no >= scaled(CASES_TEXT));
}

/// Cases the fuzzing found, kept as regressions (each failed before the fix
/// named in its comment).
#[test]
fn found_cases() {
    // The full real file with a count that claims one facet more: a clean
    // truncation error naming the facet and the byte counts.
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/implants/meshes/grand_challenge_dm/tibial_insert_contact.stl");
    let mut full = std::fs::read(path).unwrap();
    let n = u32::from_le_bytes(full[80..84].try_into().unwrap());
    full[80..84].copy_from_slice(&(n + 1).to_le_bytes());
    let e = parse_stl(&full, "big.stl").unwrap_err().to_string();
    assert!(
        e.contains("big.stl") && e.contains(&format!("facet {n}")) && e.contains("truncated"),
        "{e}"
    );
}

/// Coordinates beyond 9.2 m put the weld grid's cell keys at i64::MAX, and
/// the neighbour cells `key + 1` overflowed (a panic in debug builds, found
/// by every mutation that wrote a large float into a record). Welding now
/// wraps the neighbour keys; the distance test decides as before.
#[test]
fn found_large_coordinates_weld() {
    let mut b = vec![b' '; 80];
    b.extend_from_slice(&2u32.to_le_bytes());
    let s = 2e10f32;
    for tri in [
        [[0.0, 0.0, 0.0], [s, 0.0, 0.0], [s, s, 0.0]],
        [[0.0, 0.0, 0.0], [s, s, 0.0], [0.0, s, 0.0]],
    ] {
        b.extend_from_slice(&[0u8; 12]);
        for v in tri {
            for c in v {
                b.extend_from_slice(&f32::to_le_bytes(c));
            }
        }
        b.extend_from_slice(&[0, 0]);
    }
    let m = within("2e10 m square", move || parse_stl(&b, "huge.stl")).unwrap();
    assert_eq!((m.vertices().len(), m.num_triangles()), (4, 2));
    check_mesh("2e10 m square", &m);
}

/// Coordinates whose cross products overflow gave an infinite area (and a
/// NaN normal from inf / inf) or an infinite bounding box that made every
/// triangle "zero area"; both are now named as overflows.
#[test]
fn found_overflowing_coordinates() {
    let e = parse_obj("v 0 0 0\nv 1e100 0 0\nv 0 1e100 0\nf 1 2 3\n", "big.obj")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("big.obj") && e.contains("triangle 0") && e.contains("overflows"),
        "{e}"
    );
    let e = parse_obj("v -1e308 0 0\nv 1e308 0 0\nv 0 1 0\nf 1 2 3\n", "wide.obj")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("wide.obj") && e.contains("bounding box") && e.contains("overflows"),
        "{e}"
    );
}
