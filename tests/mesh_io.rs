//! Mesh file formats end to end: STL (binary and ASCII) and OBJ round trips,
//! format detection, and one test per kind of bad input, each checking that
//! the error names the file, the element (facet / line / triangle / region)
//! and what was expected.

use std::path::{Path, PathBuf};

use tkr::geometry::obj::parse_obj;
use tkr::geometry::regions::{Axis, RegionSpec};
use tkr::geometry::stl::{parse_stl, read_stl, write_stl, write_stl_ascii};
use tkr::geometry::{load_mesh, Mesh, RegionMap, RegionRule};

/// A unique path in the temp folder (process id + tag), removed on drop.
struct TempFile(PathBuf);

impl TempFile {
    fn new(tag: &str) -> TempFile {
        TempFile(
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
                .join(format!("tkr_mesh_io_{}_{tag}", std::process::id())),
        )
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn insert_mesh_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models/implants/meshes/grand_challenge_dm/tibial_insert_contact.stl")
}

/// Binary STL bytes with the given header text and facets (normals zero,
/// attribute bytes set to garbage to check they are ignored).
fn binary_stl(header: &str, facets: &[[[f32; 3]; 3]]) -> Vec<u8> {
    let mut h = header.as_bytes().to_vec();
    h.resize(80, b' ');
    h.extend_from_slice(&(facets.len() as u32).to_le_bytes());
    for f in facets {
        for _ in 0..3 {
            h.extend_from_slice(&0.5f32.to_le_bytes()); // wrong stored normal
        }
        for v in f {
            for c in v {
                h.extend_from_slice(&c.to_le_bytes());
            }
        }
        h.extend_from_slice(&[0xAB, 0xCD]);
    }
    h
}

/// Two triangles forming the unit square in z = 0, wound counter-clockwise
/// seen from +Z.
const SQUARE: [[[f32; 3]; 3]; 2] = [
    [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0]],
    [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
];

fn ascii_square() -> String {
    let mut s = String::from("solid square\n");
    for f in SQUARE {
        s += "  facet normal 0 0 1\n    outer loop\n";
        for v in f {
            s += &format!("      vertex {} {} {}\n", v[0], v[1], v[2]);
        }
        s += "    endloop\n  endfacet\n";
    }
    s += "endsolid square\n";
    s
}

fn err(r: Result<Mesh, tkr::error::Error>) -> String {
    r.expect_err("expected an error").to_string()
}

/// Assert `e` contains every one of `parts`.
fn has(e: &str, parts: &[&str]) {
    for p in parts {
        assert!(e.contains(p), "error `{e}` lacks `{p}`");
    }
}

fn same_mesh(a: &Mesh, b: &Mesh) {
    assert_eq!(a.triangles(), b.triangles());
    assert_eq!(a.vertices(), b.vertices());
    for (x, y) in a.face_areas().iter().zip(b.face_areas()) {
        assert!((x - y).abs() <= 1e-12 * x, "{x} vs {y}");
    }
    assert!((a.total_area() - b.total_area()).abs() < 1e-12 * a.total_area());
}

#[test]
fn binary_round_trip_is_exact_for_f32_meshes() {
    let m = read_stl(&insert_mesh_path()).unwrap();
    let tmp = TempFile::new("rt.stl");
    write_stl(&tmp.0, &m).unwrap();
    let back = read_stl(&tmp.0).unwrap();
    same_mesh(&m, &back);
    // Stored normals are written from the winding.
    let bytes = std::fs::read(&tmp.0).unwrap();
    assert_eq!(bytes.len(), 84 + 50 * m.num_triangles());
    let n0: Vec<f32> = (0..3)
        .map(|k| f32::from_le_bytes(bytes[84 + 4 * k..88 + 4 * k].try_into().unwrap()))
        .collect();
    let want = m.face_normals()[0];
    for k in 0..3 {
        assert!((n0[k] as f64 - want[k]).abs() < 1e-6);
    }
}

#[test]
fn ascii_round_trip_is_exact() {
    let m = read_stl(&insert_mesh_path()).unwrap();
    // Move off the f32 grid so the test also covers full f64 precision.
    let v = m
        .vertices()
        .iter()
        .map(|p| p * (1.0 + 1e-9) + tkr::math::Vec3::new(1e-7, 0.0, 0.0))
        .collect();
    let m = Mesh::new("shifted", v, m.triangles().to_vec()).unwrap();
    let tmp = TempFile::new("rt_ascii.STL");
    write_stl_ascii(&tmp.0, &m).unwrap();
    let text = std::fs::read_to_string(&tmp.0).unwrap();
    assert!(text.starts_with("solid shifted\n") && text.trim_end().ends_with("endsolid shifted"));
    let back = load_mesh(&tmp.0).unwrap(); // upper-case extension
    same_mesh(&m, &back);
}

#[test]
fn binary_file_starting_with_solid_is_read_as_binary() {
    let bytes = binary_stl("solid but actually binary", &SQUARE);
    let m = parse_stl(&bytes, "solid.stl").unwrap();
    assert_eq!(m.num_triangles(), 2);
    assert_eq!(m.vertices().len(), 4);
    assert!((m.total_area() - 1.0).abs() < 1e-12);
    // Normal from the winding, not the stored (0.5, 0.5, 0.5).
    assert!(m.face_normals().iter().all(|n| (n.z - 1.0).abs() < 1e-12));
    // And the same square in ASCII.
    let a = parse_stl(ascii_square().as_bytes(), "a.stl").unwrap();
    same_mesh(&m, &a);
}

#[test]
fn truncated_binary_names_the_facet() {
    let mut bytes = binary_stl("x", &SQUARE);
    bytes.truncate(84 + 50 + 20);
    has(
        &err(parse_stl(&bytes, "cut.stl")),
        &["cut.stl", "facet 1", "truncated", "expected 184 bytes"],
    );
    // A binary file whose header starts with "solid", truncated inside the
    // facets (it holds NUL bytes, so it is not taken for ASCII).
    let mut bytes = binary_stl("solid x", &SQUARE);
    bytes.truncate(84 + 30);
    has(
        &err(parse_stl(&bytes, "solid_cut.stl")),
        &[
            "solid_cut.stl",
            "facet 0",
            "truncated",
            "expected 184 bytes",
        ],
    );
    // Truncated header.
    let bytes = binary_stl("x", &SQUARE)[..60].to_vec();
    has(
        &err(parse_stl(&bytes, "head.stl")),
        &[
            "head.stl",
            "byte 60",
            "expected a binary STL of at least 84 bytes",
        ],
    );
}

#[test]
fn facet_count_not_matching_the_size_is_an_error() {
    let mut bytes = binary_stl("x", &SQUARE);
    bytes.extend_from_slice(&[0; 7]);
    has(
        &err(parse_stl(&bytes, "long.stl")),
        &[
            "long.stl",
            "byte 184",
            "7 bytes after the 2 facets",
            "expected exactly 184 bytes",
        ],
    );
    let mut bytes = binary_stl("x", &SQUARE);
    bytes[80..84].copy_from_slice(&5u32.to_le_bytes());
    has(
        &err(parse_stl(&bytes, "count.stl")),
        &[
            "count.stl",
            "facet 2",
            "declares 5 facets",
            "expected 334 bytes",
        ],
    );
}

#[test]
fn non_finite_coordinates_name_facet_and_vertex() {
    let mut f = SQUARE;
    f[1][2][1] = f32::NAN;
    let e = err(parse_stl(&binary_stl("x", &f), "nan.stl"));
    has(
        &e,
        &[
            "nan.stl",
            "facet 1, vertex 2",
            "not finite",
            "expected finite",
        ],
    );
    let mut f = SQUARE;
    f[0][1][0] = f32::INFINITY;
    has(
        &err(parse_stl(&binary_stl("x", &f), "inf.stl")),
        &["inf.stl", "facet 0, vertex 1", "not finite"],
    );
    for bad in ["nan", "inf", "-infinity"] {
        let text = ascii_square().replacen("vertex 1 1 0", &format!("vertex 1 {bad} 0"), 1);
        let e = err(parse_stl(text.as_bytes(), "nan_ascii.stl"));
        has(
            &e,
            &[
                "nan_ascii.stl",
                "line 6",
                "facet 0, vertex 2",
                "not finite",
                "expected a finite number",
            ],
        );
    }
    let e = err(parse_obj(
        "v 0 0 0\nv 1 NaN 0\nv 0 1 0\nf 1 2 3\n",
        "nan.obj",
    ));
    has(&e, &["nan.obj", "line 2", "vertex 2", "not finite"]);
}

#[test]
fn malformed_ascii_stl_names_the_line() {
    let cases: [(&str, &str, &[&str]); 6] = [
        // bad number
        (
            "vertex 1 0 0",
            "vertex 1 0,5 0",
            &[
                "line 5",
                "facet 0, vertex 1",
                "`0,5` is not a number",
                "expected a decimal number",
            ],
        ),
        // missing coordinate
        (
            "vertex 1 0 0",
            "vertex 1 0",
            &["line 5", "missing z coordinate", "expected `vertex x y z`"],
        ),
        // missing vertex line
        (
            "      vertex 1 0 0\n",
            "",
            &[
                "line 6",
                "facet 0",
                "has 2 `vertex` lines",
                "expected exactly 3",
            ],
        ),
        // 4 vertices
        (
            "      vertex 1 0 0\n",
            "      vertex 1 0 0\n      vertex 5 5 5\n      vertex 6 6 6\n",
            &["line 7", "4th `vertex`", "expected exactly 3"],
        ),
        // missing endloop
        (
            "    endloop\n  endfacet\n  facet",
            "  endfacet\n  facet",
            &["line 7", "expected `vertex x y z` or `endloop`"],
        ),
        // garbage between facets
        (
            "  endfacet\n  facet",
            "  endfacet\n  bogus\n  facet",
            &["line 9", "`bogus`", "expected `facet normal`"],
        ),
    ];
    for (from, to, want) in cases {
        let text = ascii_square().replacen(from, to, 1);
        let e = err(parse_stl(text.as_bytes(), "bad.stl"));
        has(&e, &["bad.stl"]);
        has(&e, want);
    }
    // File ends before `endsolid`.
    let text = ascii_square().replace("endsolid square\n", "");
    has(
        &err(parse_stl(text.as_bytes(), "short.stl")),
        &[
            "short.stl",
            "line 16",
            "file ends early",
            "expected `endsolid`",
        ],
    );
}

#[test]
fn zero_area_triangle_is_named() {
    let mut f = SQUARE.to_vec();
    f.push([[2.0, 0.0, 0.0], [3.0, 0.0, 0.0], [4.0, 0.0, 0.0]]);
    has(
        &err(parse_stl(&binary_stl("x", &f), "flat.stl")),
        &[
            "flat.stl",
            "triangle 2",
            "zero area",
            "expected a non-degenerate triangle",
        ],
    );
    let e = err(parse_obj(
        "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n",
        "flat.obj",
    ));
    has(
        &e,
        &["flat.obj", "triangle 0 (face on line 4)", "zero area"],
    );
}

#[test]
fn inconsistent_winding_is_named() {
    let mut f = SQUARE;
    f[1].swap(1, 2);
    has(
        &err(parse_stl(&binary_stl("x", &f), "wind.stl")),
        &[
            "wind.stl",
            "triangle 1",
            "winding is inconsistent with triangle 0",
            "expected neighbouring triangles",
        ],
    );
}

#[test]
fn obj_quads_negative_indices_and_ignored_statements() {
    let text = "mtllib a.mtl\no cube\n# two quads sharing an edge\nv 0 0 0\nv 1 0 0\nv 1 1 0 1.0\nv 0 1 0\n\
                vt 0 0\nvn 0 0 1\ng top\ns off\nusemtl m\nf 1/1/1 2/1/1 3/1/1 4/1/1\n\
                v 2 0 0\nv 2 1 0\nf -5//1 -2//1 -1//1 -4//1\n";
    let m = parse_obj(text, "q.obj").unwrap();
    assert_eq!(m.num_triangles(), 4);
    assert_eq!(m.vertices().len(), 6);
    assert!((m.total_area() - 2.0).abs() < 1e-12);
    // Fans around each polygon's first corner.
    assert_eq!(&m.triangles()[..2], &[[0, 1, 2], [0, 2, 3]]);
    assert_eq!(&m.triangles()[2..4], &[[1, 4, 5], [1, 5, 2]]);
    assert!(m
        .face_normals()
        .iter()
        .take(4)
        .all(|n| (n.z - 1.0).abs() < 1e-12));
}

#[test]
fn bad_obj_names_the_line() {
    let base = "v 0 0 0\nv 1 0 0\nv 0 1 0\n";
    let cases: [(&str, &[&str]); 6] = [
        (
            "f 1 2 4",
            &["line 4", "vertex index 4 is out of range", "expected 1..=3"],
        ),
        ("f 1 2 -4", &["line 4", "vertex index -4 is out of range"]),
        ("f 1 2 0", &["line 4", "vertex index 0 is out of range"]),
        (
            "f 1 2",
            &["line 4", "face has 2 corners; expected at least 3"],
        ),
        (
            "f 1 2 3/x",
            &[
                "line 4",
                "`3/x` is malformed",
                "expected `i`, `i/t`, `i//n` or `i/t/n`",
            ],
        ),
        (
            "v 1 2 three",
            &["line 4", "vertex 4: z coordinate `three` is not a number"],
        ),
    ];
    for (line, want) in cases {
        let e = err(parse_obj(&format!("{base}{line}\n"), "bad.obj"));
        has(&e, &["bad.obj"]);
        has(&e, want);
    }
    has(
        &err(parse_obj("# nothing\n", "empty.obj")),
        &["empty.obj", "no triangles", "expected at least one"],
    );
}

#[test]
fn empty_region_is_named_with_the_model_file() {
    let m = parse_stl(&binary_stl("x", &SQUARE), "sq.stl").unwrap();
    let specs = [
        RegionSpec {
            name: "all".into(),
            rules: vec![],
        },
        RegionSpec {
            name: "never".into(),
            rules: vec![RegionRule::Coordinate {
                axis: Axis::Z,
                min: Some(0.5),
                max: None,
            }],
        },
    ];
    let e = RegionMap::from_rules(&m, &specs, "model.toml [insert]")
        .unwrap_err()
        .to_string();
    has(
        &e,
        &[
            "model.toml [insert]",
            "region `never`",
            "is empty",
            "sq.stl",
            "expected its rules to select at least one triangle",
        ],
    );
}

#[test]
fn unknown_extension_and_missing_file() {
    let e = load_mesh(Path::new("/nonexistent/part.ply"))
        .unwrap_err()
        .to_string();
    has(
        &e,
        &[
            "part.ply",
            "unknown mesh file extension `.ply`",
            "expected `.stl` or `.obj`",
        ],
    );
    let e = load_mesh(Path::new("/nonexistent/part"))
        .unwrap_err()
        .to_string();
    has(&e, &["part", "(none)"]);
    let e = load_mesh(Path::new("/nonexistent/part.obj"))
        .unwrap_err()
        .to_string();
    has(&e, &["/nonexistent/part.obj"]);
}

#[test]
fn arbitrary_bytes_never_panic() {
    // Deterministic pseudo-random inputs (xorshift), some starting with "solid".
    let mut s: u64 = 0x9E37_79B9_7F4A_7C15;
    let ascii = ascii_square().into_bytes();
    for i in 0..2000 {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        let len = (s % 400) as usize;
        let mut b: Vec<u8> = if i % 2 == 0 {
            ascii[..len.min(ascii.len())].to_vec()
        } else {
            (0..len)
                .map(|k| (s.rotate_left(k as u32) & 0xFF) as u8)
                .collect()
        };
        if i % 3 == 0 && !b.is_empty() {
            let k = (s as usize) % b.len();
            b[k] = (s >> 8) as u8;
        }
        let _ = parse_stl(&b, "fuzz.stl");
        let _ = parse_obj(&String::from_utf8_lossy(&b), "fuzz.obj");
    }
}
