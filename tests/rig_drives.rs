//! The rig's quadriceps actuation modes agree: the actuator position
//! (unstretched length of the quadriceps line) matching the tension that
//! holds a pose at prescribed flexion gives the same pose back, a shorter
//! one extends the knee; and the hamstring weight reaches the ground through
//! the ankle.

use nalgebra::{DVector, Vector3};
use tkr::rig::*;

fn setup(m: &RigModel) -> TendonSetup {
    TendonSetup::of_rig(m)
}

fn sim_at<'m>(m: &'m RigModel, loads: &RigLoads, s: &RigSample) -> RigSim<'m> {
    let mut sim = RigSim::new(m, &setup(m), loads).unwrap();
    sim.data.q.copy_from(&DVector::from_vec(s.q.clone()));
    sim.quad_tension = s.quadriceps_tension;
    sim.ankle_force = Vector3::from(s.ankle_force);
    sim
}

#[test]
fn force_and_excursion_drives_reproduce_the_pose() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    let loads = RigLoads {
        body_mass: 9.1,
        hamstring_mass: 0.0,
    };
    let s = solve_pose(&m, &setup(&m), &loads, 30.0, 1e-7).unwrap();
    // (A prescribed force is not checked this way: the tension that holds a
    // squat pose grows with flexion, so at constant force the pose is an
    // unstable equilibrium, docs/rig.md.)
    let k = m.c.knee[0].index();
    // Excursion drive: the actuator where the webbing carries that tension,
    // started 0.2 deg away (the webbing is stiff: 0.2 deg is ~50 N).
    let mut sim = sim_at(&m, &loads, &s);
    sim.data.q[k] -= 0.2f64.to_radians();
    sim.solve(Drive::Excursion(s.quadriceps_unstretched), 1e-7)
        .unwrap();
    let e = sim.sample().unwrap();
    assert!((e.knee_flexion - s.knee_flexion).abs() < 1e-6);
    assert!((e.quadriceps_tension - s.quadriceps_tension).abs() < 1e-3 * s.quadriceps_tension);
    // A shorter actuator line extends the knee.
    let mut sim = sim_at(&m, &loads, &s);
    sim.solve(Drive::Excursion(s.quadriceps_unstretched - 0.0005), 1e-7)
        .unwrap();
    let shorter = sim.sample().unwrap();
    assert!(
        shorter.knee_flexion < s.knee_flexion - 0.3f64.to_radians(),
        "{} vs {}",
        shorter.knee_flexion,
        s.knee_flexion
    );
    // Bad drive values.
    let mut sim = sim_at(&m, &loads, &s);
    let e = sim.solve(Drive::Force(-1.0), 1e-7).unwrap_err().to_string();
    assert!(e.contains("quadriceps force"), "{e}");
    assert!(sim.solve(Drive::Excursion(f64::NAN), 1e-7).is_err());
}

#[test]
fn hamstring_weight_is_carried_to_the_ankle() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    let loads = RigLoads {
        body_mass: 9.1,
        hamstring_mass: 9.0,
    };
    let s = solve_pose(&m, &setup(&m), &loads, 30.0, 1e-6).unwrap();
    let total = (loads.body_mass + loads.hamstring_mass + m.total_mass) * 9.81;
    assert!(
        (s.ankle_force[1] - total).abs() < 1e-4,
        "{} vs {total}",
        s.ankle_force[1]
    );
    // The hamstrings flex the knee: more quadriceps than without them.
    let s0 = solve_pose(
        &m,
        &setup(&m),
        &RigLoads {
            hamstring_mass: 0.0,
            ..loads
        },
        30.0,
        1e-6,
    )
    .unwrap();
    assert!(s.quadriceps_tension > s0.quadriceps_tension + 10.0);
}
