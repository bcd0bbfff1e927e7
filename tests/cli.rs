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
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-cli-{}-{name}", std::process::id()));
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
    let imp = tkr::implants::Implant::load(&tkr::implants::resolve_implant("ps_medium").unwrap())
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

#[test]
fn run_ap_drawer_and_ie_rotation_write_csv_and_plots() {
    let out = tmp("run-ap");
    let o = tkr(&[
        "run",
        "ap-drawer",
        "--cycles",
        "0.5",
        "--dt",
        "0.25",
        "--anterior",
        "3",
        "--posterior",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = tkr::output::Recording::read_csv(&out.join("ap-drawer.csv")).unwrap();
    let ap = rec.column("ap").unwrap();
    let force = rec.column("ap_force").unwrap();
    // Half a cycle: out to the anterior limit and back. Pushing the insert
    // anteriorly up the dish takes a positive (anterior) actuator force.
    let peak = ap.iter().cloned().fold(f64::MIN, f64::max);
    assert!(
        (peak - 0.003).abs() < 1e-9,
        "anterior limit reached: {peak}"
    );
    let k = ap.iter().position(|&x| x == peak).unwrap();
    assert!(
        force[k] > 5.0,
        "AP force at the anterior limit {}",
        force[k]
    );
    for f in [
        "ap-drawer_force.svg",
        "ap-drawer_secondary.svg",
        "ap-drawer_springs.svg",
    ] {
        assert!(
            std::fs::read_to_string(out.join(f))
                .unwrap()
                .starts_with("<svg"),
            "{f}"
        );
    }
    let out = tmp("run-ie");
    let o = tkr(&[
        "run",
        "ie-rotation",
        "--cycles",
        "0.5",
        "--dt",
        "0.25",
        "--amplitude",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = tkr::output::Recording::read_csv(&out.join("ie-rotation.csv")).unwrap();
    let ie = rec.column("ie").unwrap();
    assert!((ie.iter().cloned().fold(f64::MIN, f64::max) - 10f64.to_radians()).abs() < 1e-9);
}

#[test]
fn run_rejects_unknown_secondary_dof_and_solver() {
    let o = tkr(&[
        "run",
        "ap-drawer",
        "--free",
        "vv,xx",
        "--out",
        tmp("bad-free").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("xx") && e.contains("ml, vv, ie"), "{e}");
    let o = tkr(&[
        "run",
        "ap-drawer",
        "--solver",
        "rk99",
        "--out",
        tmp("bad-solver").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("rk99"));
    for (flag, value, name) in [
        ("--velocity-atol", "-1", "velocity_atol"),
        ("--rtol", "0", "rtol"),
    ] {
        let o = tkr(&[
            "run",
            "ap-drawer",
            "--solver",
            "trbdf2",
            &format!("{flag}={value}"),
            "--out",
            tmp("bad-tolerance").to_str().unwrap(),
        ]);
        assert!(!o.status.success(), "{flag}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(name), "{e}");
    }
}

#[test]
fn run_replays_a_measured_axial_load_table() {
    let dir = tmp("axial");
    std::fs::create_dir_all(&dir).unwrap();
    let table = dir.join("load.csv");
    std::fs::write(&table, "time [s],axial_load [N]\n0,100\n2,300\n100,300\n").unwrap();
    let out = dir.join("out");
    let o = tkr(&[
        "run",
        "ap-drawer",
        "--cycles",
        "0.5",
        "--dt",
        "0.5",
        "--anterior",
        "2",
        "--posterior",
        "2",
        "--axial-csv",
        table.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rec = tkr::output::Recording::read_csv(&out.join("ap-drawer.csv")).unwrap();
    let t = rec.column("time").unwrap();
    let w = rec.column("axial_load").unwrap();
    let fy = rec.column("contact_force_y").unwrap();
    for i in 0..t.len() {
        let expect = if t[i] < 2.0 {
            100.0 + 100.0 * t[i]
        } else {
            300.0
        };
        assert!(
            (w[i] - expect).abs() < 1e-9,
            "t = {}: {} vs {expect}",
            t[i],
            w[i]
        );
        assert!(
            (fy[i] - expect).abs() < 1e-3,
            "contact carries the replayed load at t = {}",
            t[i]
        );
    }
    let bad = dir.join("bad.csv");
    std::fs::write(&bad, "time,axial_load\n0,100\n1,\n").unwrap();
    let o = tkr(&[
        "run",
        "ap-drawer",
        "--axial-csv",
        bad.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bad.csv") && e.contains("line 3"), "{e}");
}

/// The lab toolkit through the binary, by the names of issue 8 and under
/// `tkr lab`: the synthetic example, `trc info`, `trc filter`, `export mot`;
/// a missing file is an error naming it.
#[test]
fn lab_commands_run_under_both_names() {
    let out = tmp("lab");
    let ex = out.join("example");
    let o = tkr(&[
        "lab",
        "example",
        "--frames",
        "41",
        "--out",
        ex.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let trc = ex.join("trial.trc");
    let a = tkr(&["trc", "info", trc.to_str().unwrap()]);
    let b = tkr(&["lab", "info", trc.to_str().unwrap()]);
    assert!(a.status.success(), "{}", String::from_utf8_lossy(&a.stderr));
    assert_eq!(a.stdout, b.stdout);
    assert!(!a.stdout.is_empty());
    let filtered = out.join("filtered");
    let o = tkr(&[
        "trc",
        "filter",
        trc.to_str().unwrap(),
        "--out",
        filtered.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains(filtered.to_str().unwrap()));
    let o = tkr(&["trc", "info", out.join("missing.trc").to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.trc"));
}
