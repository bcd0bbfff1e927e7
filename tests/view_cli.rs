//! `tkr ... --record` and `tkr view` from the command line (issue 10): a
//! Lua protocol and a rig squat recorded and exported to all three
//! outputs; the squat's replay checked against its own CSV (contact forces
//! from the recorded pressures at the recomputed poses, tendon lines);
//! a run without --record refused with the way to record it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use tkr::math::Vec3;
use tkr::view::format::Replay;

fn scratch(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("view_cli")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn tkr(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tkr"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap()
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn lua_protocol_records_and_exports() {
    let d = scratch("lua");
    let ds = d.to_str().unwrap();
    ok(&tkr(&[
        "run",
        "lua/ap_drawer.lua",
        "--record",
        "--set",
        "cycles=1",
        "--set",
        "freq_hz=1",
        "--set",
        "dt=0.1",
        "--out",
        ds,
    ]));
    assert!(d.join("ap_drawer.replay.toml").is_file());
    let html = d.join("v.html");
    let glb = d.join("a.glb");
    let vtk = d.join("vtk");
    let o = tkr(&[
        "view",
        ds,
        "--out",
        html.to_str().unwrap(),
        "--gltf",
        glb.to_str().unwrap(),
        "--vtk",
        vtk.to_str().unwrap(),
    ]);
    ok(&o);
    assert!(std::fs::metadata(&html).unwrap().len() > 700_000);
    assert_eq!(&std::fs::read(&glb).unwrap()[..4], b"glTF");
    let replay = Replay::read(&d.join("ap_drawer.replay.toml")).unwrap();
    for k in 0..replay.frames.len() {
        assert!(vtk.join(format!("frame_{k:04}.vtp")).is_file());
    }
    assert!(vtk.join("replay.pvd").is_file());
    // Off by default: the same run without --record has nothing to view.
    let plain = scratch("plain");
    let ps = plain.to_str().unwrap();
    ok(&tkr(&[
        "run",
        "ap-drawer",
        "--cycles",
        "1",
        "--freq",
        "1",
        "--dt",
        "0.1",
        "--out",
        ps,
    ]));
    assert!(!plain.join("ap-drawer.replay.toml").exists());
    let o = tkr(&["view", ps]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        e.contains("no recorded poses") && e.contains("--record"),
        "{e}"
    );
    assert!(!plain.join("viewer.html").exists());
}

#[test]
fn rig_squat_replay_matches_its_csv() {
    let d = scratch("squat");
    let ds = d.to_str().unwrap();
    ok(&tkr(&[
        "rig", "squat", "--record", "--start", "50", "--end", "0", "--step", "5", "--out", ds,
    ]));
    ok(&tkr(&["view", ds]));
    assert!(d.join("viewer.html").is_file());
    let replay = Replay::read(&d.join("squat.replay.toml")).unwrap();
    let h = &replay.header;
    assert_eq!(h.kind, "rig");
    let rec = tkr::output::Recording::read_csv(&d.join("squat.csv")).unwrap();
    let flex = rec.column("knee_flexion").unwrap();
    assert_eq!(replay.frames.len(), flex.len());
    let model = tkr::rig::RigModel::load_with(
        &tkr::rig::default_rig_path(),
        tkr::rig::ButtonDesign::Implant,
    )
    .unwrap();
    let layers = [model.implant.tibiofemoral.layer(), model.pf_pair.layer()];
    let body = |name: &str| h.bodies.iter().position(|b| b.name == name).unwrap();
    let bases = [body("tibial_insert"), body("patella")];
    let quad = h.lines.iter().position(|l| l.name == "quadriceps").unwrap();
    for (c, col) in ["tf", "pf"].iter().enumerate() {
        let force = rec.column(&format!("{col}_force")).unwrap();
        let engaged = rec.column(&format!("{col}_engaged")).unwrap();
        for (k, f) in replay.frames.iter().enumerate() {
            let rot = f.poses[bases[c]].rotation;
            let mut sum = Vec3::zeros();
            let mut n = 0;
            for (i, p) in f.pressures[c].iter().enumerate() {
                sum += *p * layers[c].areas[i] * (rot * layers[c].normals[i]);
                n += (*p > 0.0) as usize;
            }
            assert!(
                (sum.norm() - force[k]).abs() < 2e-3 * force[k] + 1e-2,
                "{col} at {:.1} deg: {} from pressures, {} in the CSV",
                flex[k].to_degrees(),
                sum.norm(),
                force[k]
            );
            assert_eq!(n as f64, engaged[k], "{col} engaged springs");
        }
    }
    // Force lines: the quadriceps' tension, and the patellar tendon's
    // tension and length between its recorded end points.
    let quad_t = rec.column("quadriceps_tension").unwrap();
    let tendon = h
        .lines
        .iter()
        .position(|l| l.name == "patellar_tendon")
        .unwrap();
    let tendon_t = rec.column("patellar_tendon_tension").unwrap();
    let tendon_l = rec.column("patellar_tendon_length").unwrap();
    for (k, f) in replay.frames.iter().enumerate() {
        assert!((f.lines[quad].2 - quad_t[k]).abs() < 1e-3 * quad_t[k].abs() + 1e-3);
        let (a, b, t) = f.lines[tendon];
        assert!((t - tendon_t[k]).abs() < 1e-3 * tendon_t[k].abs() + 1e-3);
        assert!(
            ((a - b).norm() - tendon_l[k]).abs() < 1e-6,
            "{} vs {}",
            (a - b).norm(),
            tendon_l[k]
        );
    }
}

#[test]
fn ligament_lines_carry_the_runs_tensions() {
    let d = scratch("pcl");
    let ds = d.to_str().unwrap();
    ok(&tkr(&[
        "run",
        "lua/pcl_laxity.lua",
        "--record",
        "--set",
        "dt=0.25",
        "--set",
        "flexion_deg=90",
        "--out",
        ds,
    ]));
    let replay = Replay::read(&d.join("pcl_laxity.replay.toml")).unwrap();
    let rec = tkr::output::Recording::read_csv(&d.join("pcl_laxity.csv")).unwrap();
    let lines = &replay.header.lines;
    assert!(lines.len() >= 5, "{lines:?}");
    assert!(lines.iter().all(|l| l.kind == "ligament"));
    let mut taut = 0;
    for (i, l) in lines.iter().enumerate() {
        let force = rec.column(&format!("pcl_{}_force", l.name)).unwrap();
        assert_eq!(force.len(), replay.frames.len());
        for (f, want) in replay.frames.iter().zip(&force) {
            let (a, b, t) = f.lines[i];
            assert!(
                (t - want).abs() < 1e-4 * want.abs() + 1e-4,
                "{}: {t} vs {want}",
                l.name
            );
            // A ligament spans centimetres between femur and tibia.
            let len = (a - b).norm();
            assert!(len > 0.005 && len < 0.08, "{}: length {len}", l.name);
            taut += (t > 0.0) as usize;
        }
    }
    assert!(taut > 0, "no ligament element carried load");
}

#[test]
fn lua_rig_protocol_records() {
    let d = scratch("lua_squat");
    let ds = d.to_str().unwrap();
    ok(&tkr(&[
        "run",
        "lua/squat.lua",
        "--record",
        "--set",
        "start_deg=50",
        "--set",
        "end_deg=45",
        "--out",
        ds,
    ]));
    let replay = Replay::read(&d.join("squat.replay.toml")).unwrap();
    assert_eq!(replay.header.kind, "rig");
    assert_eq!(replay.header.source.button.as_deref(), Some("dome"));
    let rec = tkr::output::Recording::read_csv(&d.join("squat.csv")).unwrap();
    assert_eq!(rec.column("time").unwrap().len(), replay.frames.len());
    ok(&tkr(&["view", ds]));
    assert!(d.join("viewer.html").is_file());
    // A study of many runs is refused with the way out.
    let o = tkr(&[
        "run",
        "lua/patellar_height_study.lua",
        "--record",
        "--out",
        scratch("study").to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--record") && e.contains("one protocol"), "{e}");
}
