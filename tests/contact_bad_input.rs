//! Bad spring-layer and contact input gives errors that name the file,
//! region and parameter and say what was expected.

use std::path::Path;

use tkr::geometry::shapes::plate;
use tkr::geometry::springs::{Material, RegionLayerSpec, SpringLayer};
use tkr::geometry::{Component, RegionMap};
use tkr::implants::{resolve_implant, Implant};

fn component() -> Component {
    let mesh = plate(0.01, 0.01, 10, 10).unwrap();
    let regions = RegionMap::single("medial", mesh.num_triangles());
    Component { mesh, regions }
}

fn spec() -> RegionLayerSpec {
    RegionLayerSpec::per_spring("medial", 1.7e-6, 4.4e5, 200.0)
}

fn err(s: RegionLayerSpec) -> String {
    SpringLayer::build(&component(), &[s], "model.toml")
        .unwrap_err()
        .to_string()
}

#[test]
fn non_positive_stiffness_area_and_thickness_are_rejected() {
    let e = err(RegionLayerSpec {
        stiffness: Some(0.0),
        ..spec()
    });
    assert!(
        e.contains("model.toml")
            && e.contains("medial")
            && e.contains("stiffness")
            && e.contains("> 0"),
        "{e}"
    );
    let e = err(RegionLayerSpec {
        stiffness: Some(f64::NAN),
        ..spec()
    });
    assert!(e.contains("stiffness") && e.contains("NaN"), "{e}");
    let e = err(RegionLayerSpec {
        target_area: -1e-6,
        ..spec()
    });
    assert!(e.contains("target_area") && e.contains("> 0"), "{e}");
    let mat = |modulus, poisson, thickness| RegionLayerSpec {
        stiffness: None,
        material: Some(Material {
            modulus,
            poisson,
            thickness,
        }),
        ..spec()
    };
    let e = err(mat(46e6, 0.46, 0.0));
    assert!(
        e.contains("material") && e.contains("thickness") && e.contains("> 0"),
        "{e}"
    );
    let e = err(mat(-1.0, 0.46, 0.005));
    assert!(e.contains("modulus"), "{e}");
    let e = err(RegionLayerSpec {
        damping: Some(-5.0),
        ..spec()
    });
    assert!(e.contains("damping") && e.contains(">= 0"), "{e}");
}

#[test]
fn poisson_ratio_at_or_above_half_is_rejected() {
    for nu in [0.5, 0.6] {
        let s = RegionLayerSpec {
            stiffness: None,
            material: Some(Material {
                modulus: 46e6,
                poisson: nu,
                thickness: 0.005,
            }),
            ..spec()
        };
        let e = err(s);
        assert!(e.contains("poisson") && e.contains("0.5"), "{e}");
    }
}

#[test]
fn unknown_or_empty_regions_and_conflicting_laws_are_rejected() {
    let e = err(RegionLayerSpec {
        region: "spine".into(),
        ..spec()
    });
    assert!(e.contains("spine") && e.contains("medial"), "{e}");
    let e = err(RegionLayerSpec {
        pressure_stiffness: Some(1e11),
        ..spec()
    });
    assert!(e.contains("exactly one"), "{e}");
    let e = SpringLayer::build(&component(), &[], "model.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("at least one region"), "{e}");
}

#[test]
fn model_file_errors_name_the_file_and_the_table() {
    let path = resolve_implant("ps_medium").unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = text.replacen("stiffness = 4.4e5", "stiffness = -4.4e5", 1);
    let e = Implant::from_toml(&bad, &path).err().unwrap().to_string();
    assert!(
        e.contains("ps_medium.toml") && e.contains("springs.insert") && e.contains("stiffness"),
        "{e}"
    );
    let e = Implant::from_toml("name = 3", Path::new("broken.toml"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("broken.toml") && e.contains("line 1"), "{e}");
    let e = resolve_implant("ps_mediun").unwrap_err().to_string();
    assert!(e.contains("ps_mediun") && e.contains("ps_medium"), "{e}");
}
