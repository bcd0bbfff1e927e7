//! The Grand Challenge "DM" contact meshes shipped in models/: they load
//! through `MeshSource::build` from models/implants/grand_challenge_dm.toml,
//! match the counts in their README and, after placement, face and sit as
//! the README states in the tkr implant frame (+X anterior, +Y superior,
//! +Z lateral).

use std::path::{Path, PathBuf};

use tkr::geometry::regions::ranked_components;
use tkr::geometry::source::MeshSource;
use tkr::geometry::stl::read_stl;
use tkr::geometry::Component;
use tkr::math::Vec3;

fn implants_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/implants")
}

/// Parse one part table of grand_challenge_dm.toml; `source = "mesh"` is the
/// tag of the enclosing implant schema and is stripped here.
fn source(table: &str) -> MeshSource {
    let file = implants_dir().join("grand_challenge_dm.toml");
    let text = std::fs::read_to_string(&file).unwrap();
    let mut doc: toml::Table = toml::from_str(&text).unwrap();
    let mut part = doc.remove(table).unwrap().as_table().unwrap().clone();
    assert_eq!(part.remove("source").unwrap().as_str(), Some("mesh"));
    part.try_into().unwrap()
}

fn build(table: &str) -> Component {
    source(table)
        .build(
            &implants_dir(),
            &format!("grand_challenge_dm.toml [{table}]"),
        )
        .unwrap()
}

fn mean_unit_normal(c: &Component) -> Vec3 {
    c.mesh.mean_normal() / c.mesh.total_area()
}

fn assert_bounds(c: &Component, lo: [f64; 3], hi: [f64; 3]) {
    let (a, b) = c.mesh.bounds();
    for k in 0..3 {
        assert!(
            (a[k] - lo[k]).abs() < 1e-4,
            "{}: min[{k}] = {} vs {}",
            c.mesh.name(),
            a[k],
            lo[k]
        );
        assert!(
            (b[k] - hi[k]).abs() < 1e-4,
            "{}: max[{k}] = {} vs {}",
            c.mesh.name(),
            b[k],
            hi[k]
        );
    }
}

fn region_area(c: &Component, name: &str) -> f64 {
    let r = c
        .regions
        .index(name)
        .unwrap_or_else(|| panic!("no region {name}"));
    c.regions
        .faces(r)
        .iter()
        .map(|&f| c.mesh.face_areas()[f])
        .sum()
}

#[test]
fn counts_match_the_readme() {
    let dir = implants_dir().join("meshes/grand_challenge_dm");
    for (file, tris, verts) in [
        ("femoral_component_contact.stl", 24_960, 12_771),
        ("tibial_insert_contact.stl", 15_042, 7_692),
        ("patellar_button_contact.stl", 16_791, 8_529),
    ] {
        let m = read_stl(&dir.join(file)).unwrap();
        assert_eq!(m.num_triangles(), tris, "{file}");
        assert_eq!(m.vertices().len(), verts, "{file}");
        assert!(m.boundary_edge_count() > 0, "{file} is an open surface");
        assert_eq!(
            ranked_components(&m).1,
            1,
            "{file} is one connected surface"
        );
    }
    for (table, tris, verts) in [
        ("femoral", 24_960, 12_771),
        ("insert", 15_042, 7_692),
        ("patella", 16_791, 8_529),
    ] {
        let c = build(table);
        assert_eq!(c.mesh.num_triangles(), tris, "{table}");
        assert_eq!(c.mesh.vertices().len(), verts, "{table}");
        assert_eq!(c.regions.face_region().len(), tris, "{table}");
    }
}

#[test]
fn insert_faces_up_and_splits_into_similar_halves() {
    let c = build("insert");
    let n = mean_unit_normal(&c);
    assert!(n.y > 0.9 && n.x.abs() < 0.05 && n.z.abs() < 0.05, "{n}");
    assert_bounds(&c, [-0.0207, 0.0059, -0.0396], [0.0262, 0.0154, 0.0396]);
    assert_eq!(c.regions.names(), &["medial", "lateral"]);
    let (m, l) = (region_area(&c, "medial"), region_area(&c, "lateral"));
    assert!(
        (m + l - c.mesh.total_area()).abs() < 1e-12,
        "every triangle assigned"
    );
    assert!(
        m > 0.0 && l > 0.0 && (m / l - 1.0).abs() < 0.15,
        "medial {m} lateral {l}"
    );
    // Medial is -Z in the tkr frame: every medial centroid has z <= 0.
    let r = c.regions.index("medial").unwrap();
    assert!(c
        .regions
        .faces(r)
        .iter()
        .all(|&f| c.mesh.centroid(f).z <= 0.0));
}

#[test]
fn femoral_faces_down_flange_anterior_condyles_over_the_insert() {
    let c = build("femoral");
    let n = mean_unit_normal(&c);
    assert!(
        n.y < -0.3 && n.y.abs() > 5.0 * n.x.abs() && n.y.abs() > 5.0 * n.z.abs(),
        "{n}"
    );
    assert_bounds(&c, [-0.0342, -0.0351, -0.0378], [0.0322, 0.0198, 0.0372]);
    let (m, l) = (region_area(&c, "medial"), region_area(&c, "lateral"));
    assert!(
        (m + l - c.mesh.total_area()).abs() < 1e-12,
        "every triangle assigned"
    );
    assert!(
        m > 0.0 && l > 0.0 && (m / l - 1.0).abs() < 0.2,
        "medial {m} lateral {l}"
    );

    // The highest part of the surface is the anterior flange (+X).
    let v = c.mesh.vertices();
    assert!(v.iter().filter(|p| p.y > 0.012).all(|p| p.x > 0.02));

    // Distal-most point of each condyle lies inside the insert's X/Z
    // footprint, on the matching side; the insert lies above its origin and
    // the condyles below the femoral origin.
    let insert = build("insert");
    let (ilo, ihi) = insert.mesh.bounds();
    assert!(ilo.y > 0.0);
    for (side, sign) in [("medial", -1.0), ("lateral", 1.0)] {
        let r = c.regions.index(side).unwrap();
        let lowest = c
            .regions
            .faces(r)
            .into_iter()
            .map(|f| c.mesh.centroid(f))
            .min_by(|a, b| a.y.total_cmp(&b.y))
            .unwrap();
        assert!(lowest.y < -0.03, "{side} {lowest}");
        assert!(lowest.z * sign > 0.01, "{side} condyle at z = {}", lowest.z);
        assert!(
            ilo.x < lowest.x && lowest.x < ihi.x && ilo.z < lowest.z && lowest.z < ihi.z,
            "{side} {lowest}"
        );
    }
}

#[test]
fn patella_dome_faces_posterior() {
    let c = build("patella");
    let n = mean_unit_normal(&c);
    assert!(n.x < -0.6 && n.y.abs() < 0.05 && n.z.abs() < 0.05, "{n}");
    assert_bounds(&c, [-0.0106, -0.0191, -0.0191], [-0.0012, 0.0191, 0.0191]);
    assert_eq!(c.regions.names(), &["button"]);
    assert_eq!(c.regions.faces(0).len(), c.mesh.num_triangles());
}

#[test]
fn flip_and_default_region_options() {
    let mut s = source("patella");
    s.regions.clear();
    s.flip_normals = true;
    let c = s
        .build_with_default(&implants_dir(), "test", "dome")
        .unwrap();
    assert_eq!(c.regions.names(), &["dome"]);
    assert!(mean_unit_normal(&c).x > 0.6);
    let c = s.build(&implants_dir(), "test").unwrap();
    assert_eq!(c.regions.names(), &[tkr::geometry::source::DEFAULT_REGION]);
}
