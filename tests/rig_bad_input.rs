//! Bad input to the knee rig (issue 7 item 6): a patella out of its groove,
//! a quadriceps that cannot extend the knee (a stall with the force reached,
//! within bounded time), a pose the model cannot reach (bounded, named).
//! The other cases (tendon routed through the femoral component, negative
//! weights, unreachable patellar height, bad file values) are in
//! tests/rig_squat.rs and tests/rig_patellar_height.rs.

use std::time::Instant;
use tkr::rig::*;

fn text() -> String {
    std::fs::read_to_string(default_rig_path()).unwrap()
}

const LOADS: RigLoads = RigLoads {
    body_mass: 9.1,
    hamstring_mass: 0.0,
};

fn setup(m: &RigModel) -> TendonSetup {
    TendonSetup::of_rig(m)
}

#[test]
fn patella_out_of_its_groove_is_an_error() {
    // The patella's reference 30 mm lateral of the groove: the solve
    // either finds no equilibrium or one off the groove; both are errors
    // that say so.
    let t = text();
    let bad = t.replacen(
        "reference = [0.040, 0.042, 0.0]",
        "reference = [0.040, 0.042, 0.030]",
        1,
    );
    assert_ne!(bad, t);
    let m = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant).unwrap();
    let e = solve_pose(&m, &setup(&m), &LOADS, 30.0, 1e-6)
        .unwrap_err()
        .to_string();
    assert!(e.contains("groove"), "{e}");
    // The check itself on a solved pose moved out of the groove.
    let m = RigModel::load(&default_rig_path()).unwrap();
    let s = solve_pose(&m, &setup(&m), &LOADS, 30.0, 1e-6).unwrap();
    let mut sim = RigSim::new(&m, &setup(&m), &LOADS).unwrap();
    sim.data
        .q
        .copy_from(&nalgebra::DVector::from_vec(s.q.clone()));
    sim.data.q[m.c.patella_translation[2].index()] += 0.02;
    let e = sim.sample().unwrap_err().to_string();
    assert!(
        e.contains("patella out of its groove") && e.contains("lateral shift"),
        "{e}"
    );
}

#[test]
fn quadriceps_that_cannot_extend_the_knee_is_a_stall() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    let started = Instant::now();
    let e = run_squat(
        &m,
        &SquatOptions {
            start_flexion_deg: 40.0,
            end_flexion_deg: 30.0,
            step_deg: 5.0,
            max_quadriceps_force: Some(150.0),
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("quadriceps stall at 40.00 deg"), "{e}");
    assert!(e.contains("force reached 150.0 N"), "{e}");
    assert!(started.elapsed().as_secs() < 120);
    // The same limit in the rig file.
    let t = text();
    let bad = t.replacen("stroke = 0.23", "stroke = 0.23\nmax_force = 150.0", 1);
    assert_ne!(bad, t);
    let m = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant).unwrap();
    assert_eq!(m.quad_max_force, Some(150.0));
    let bad = t.replacen("stroke = 0.23", "stroke = 0.23\nmax_force = -1.0", 1);
    let e = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("max_force"), "{e}");
}

#[test]
fn negative_hamstring_and_counterweight_are_errors() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    for (opts, key) in [
        (
            SquatOptions {
                hamstring_mass: Some(-9.0),
                ..Default::default()
            },
            "hamstring_mass",
        ),
        (
            SquatOptions {
                counterweight: -1.0,
                ..Default::default()
            },
            "counterweight",
        ),
        (
            SquatOptions {
                counterweight: 10.0,
                ..Default::default()
            },
            "counterweight",
        ),
    ] {
        let e = run_squat(&m, &opts).unwrap_err().to_string();
        assert!(e.contains(key), "{e}");
    }
    let t = text();
    let bad = t.replacen("mass = 0.0\n", "mass = -9.0\n", 1);
    assert_ne!(bad, t);
    let e = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("hamstrings") && e.contains("mass"), "{e}");
}

#[test]
fn a_negative_or_missing_carriage_damper_is_handled() {
    let t = text();
    let bad = t.replacen("slider_damping = 28.0", "slider_damping = -1.0", 1);
    assert_ne!(bad, t);
    let e = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("pelvis") && e.contains("slider_damping"), "{e}");
    // A rig file without the key gets the documented default.
    let lines: Vec<&str> = t.lines().collect();
    let start = lines
        .iter()
        .position(|l| l.starts_with("slider_damping"))
        .unwrap();
    // The key's comment continues on indented lines.
    let end = (start + 1..lines.len())
        .find(|&i| !lines[i].starts_with(' '))
        .unwrap();
    let without = [&lines[..start], &lines[end..]].concat().join("\n");
    let m = RigModel::from_toml(&without, &default_rig_path(), ButtonDesign::Implant).unwrap();
    assert_eq!(m.mb.coord_spec(m.c.pelvis_y).damping, 28.0);
}
