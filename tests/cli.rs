//! The `tkr` binary end to end: the main job writes its files and says where,
//! export round-trips through STL, bad input exits non-zero with the error on
//! stderr.

use std::process::Command;

fn tkr(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_tkr"))
        .args(args)
        .output()
        .unwrap()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("tkr-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn contact_writes_summary_and_pressure_map() {
    let out = tmp("contact");
    let o = tkr(&[
        "contact",
        "--implant",
        "cr_condylar",
        "--load",
        "500",
        "--out",
        out.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        stdout.contains("medial") && stdout.contains("lateral") && stdout.contains("wrote"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(out.join("contact_regions.csv")).unwrap();
    assert!(
        csv.starts_with("region,engaged_springs [1],normal_force [N]"),
        "{csv}"
    );
    // The two condyles carry the load between them.
    let total: f64 = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap().parse::<f64>().unwrap())
        .sum();
    assert!((total - 500.0).abs() < 25.0, "{total}");
    let svg = std::fs::read_to_string(out.join("pressure_map.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("MPa"));
}

#[test]
fn implant_export_round_trips_through_stl() {
    let out = tmp("export");
    let o = tkr(&[
        "implant",
        "export",
        "ps_medium",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let fem = tkr::geometry::stl::read_stl(&out.join("ps_medium_femoral.stl")).unwrap();
    let cam = tkr::geometry::stl::read_stl(&out.join("ps_medium_femoral_cam.stl")).unwrap();
    let imp = tkr::model::implant::Implant::load(
        &tkr::model::implant::resolve_implant("ps_medium").unwrap(),
    )
    .unwrap();
    assert_eq!(fem.num_triangles(), imp.femoral.mesh.num_triangles());
    assert!(cam.num_triangles() > 0);
    assert!((fem.total_area() - imp.femoral.mesh.total_area()).abs() < 1e-6 * fem.total_area());
}

#[test]
fn bad_input_exits_non_zero_with_a_clear_error() {
    let o = tkr(&[
        "contact",
        "--implant",
        "no_such_implant",
        "--out",
        tmp("bad").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no_such_implant") && err.contains("ps_medium"),
        "{err}"
    );
    let o = tkr(&[
        "contact",
        "--load=-5",
        "--out",
        tmp("bad2").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("load"));
}
