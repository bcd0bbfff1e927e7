//! The co-simulation instance (`tkr::cosim::instance`, what tkr.fmu runs)
//! over a resources folder made from the source tree: the implants an
//! instance builds are its own, kept across fmi2Reset and parameter
//! changes (a reset run builds nothing again) and not shared with another
//! instance through anything static (the library may be unloaded and
//! loaded again between instances; fmu/tests/unload.rs checks the memory).

use std::path::{Path, PathBuf};

use tkr::cosim::instance::{Instance, Value};
use tkr::cosim::variables::{build_table, write_table};

/// `resources/` as the packager lays it out: the variable table, and the
/// source tree's lua/ and models/ (linked).
fn resources() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("tkr-cosim-instance/resources");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let (vars, _) = build_table(
        &root.join("lua/ap_drawer.lua"),
        &[root.join("lua/pcl_laxity.lua")],
        &root.join("models"),
    )
    .unwrap();
    std::fs::write(dir.join("variables.tsv"), write_table(&vars)).unwrap();
    for d in ["lua", "models"] {
        std::os::unix::fs::symlink(root.join(d), dir.join(d)).unwrap();
    }
    dir
}

fn vr(i: &Instance, name: &str) -> u32 {
    i.variables()
        .iter()
        .find(|v| v.name == name)
        .unwrap_or_else(|| panic!("no variable {name}"))
        .vr
}

/// Short drawer parameters, initialisation, two steps; the AP force.
fn run(i: &mut Instance, axial: f64) -> f64 {
    for (n, v) in [("cycles", 0.5), ("dt", 0.2), ("axial_n", axial)] {
        let r = vr(i, n);
        i.set(r, Value::Real(v)).unwrap();
    }
    i.setup_experiment(0.0).unwrap();
    i.enter_initialization_mode().unwrap();
    i.exit_initialization_mode().unwrap();
    i.do_step(0.0, 0.2).unwrap();
    i.do_step(0.2, 0.2).unwrap();
    let r = vr(i, "ap_force");
    match i.get(r).unwrap() {
        Value::Real(f) => f,
        v => panic!("{v:?}"),
    }
}

#[test]
fn an_instance_keeps_its_implants_across_reset_and_shares_them_with_no_other() {
    let res = resources();
    let mut i = Instance::new("a", &res).unwrap();
    assert_eq!(i.implants().builds(), 0);
    let f1 = run(&mut i, 300.0);
    assert_eq!(i.implants().builds(), 1, "the default implant, built");
    i.reset();
    let f2 = run(&mut i, 300.0);
    assert_eq!(i.implants().builds(), 1, "kept across reset");
    assert_eq!(
        f1.to_bits(),
        f2.to_bits(),
        "the kept implant gives the same run"
    );
    i.reset();
    let f3 = run(&mut i, 500.0);
    assert_eq!(i.implants().builds(), 1, "another load, the same implant");
    assert_ne!(f3, f1);
    // Another protocol on another implant (the CR insert with its PCL).
    i.reset();
    let p = vr(&i, "protocol");
    i.set(p, Value::String("pcl_laxity.lua".into())).unwrap();
    let s = vr(&i, "settings");
    i.set(
        s,
        Value::String("travel_mm=2;dt=0.2;threshold_n=20;flexion_deg=30".into()),
    )
    .unwrap();
    i.setup_experiment(0.0).unwrap();
    i.enter_initialization_mode().unwrap();
    i.exit_initialization_mode().unwrap();
    assert_eq!(i.implants().builds(), 2);
    assert_eq!(i.implants().len(), 2, "both kept");
    // A second instance builds its own.
    let mut j = Instance::new("b", &res).unwrap();
    let g = run(&mut j, 300.0);
    assert_eq!(j.implants().builds(), 1);
    assert_eq!(g.to_bits(), f1.to_bits());
    drop(i);
    assert_eq!(j.implants().len(), 1);
}
