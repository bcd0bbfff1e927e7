//! Patellar height (MODEL_SPEC 4): the tubercle calibration sets the five
//! conditions of MODEL_SPEC 4.1, and the height measured here, independently
//! of the library's measurement (button vertices and the insert's dish
//! bottoms from the meshes and the solved poses), equals the table's value.

use nalgebra::DVector;
use tkr::math::Pt3;
use tkr::multibody::{fwd_position, MultibodyData};
use tkr::rig::*;

/// (name, patellar height, tendon length, joint-line elevation), m.
const CONDITIONS: [(&str, f64, f64, f64); 5] = [
    ("normal", 0.0311, 0.0515, 0.0),
    ("patella baja, severe", 0.0204, 0.0395, 0.0),
    ("pseudo patella baja, severe", 0.0204, 0.0510, 0.0106),
    ("patella baja, moderate", 0.0249, 0.0451, 0.0),
    ("pseudo patella baja, moderate", 0.0249, 0.0510, 0.0050),
];

/// Height of the lowest button vertex above the plane through the lowest
/// articular points of the two dishes (normal: perpendicular to the ML line
/// between them and to the tibial AP axis), from the meshes and the pose.
fn measured_height(m: &RigModel, q: &[f64]) -> f64 {
    let mut data = MultibodyData::new(&m.mb);
    data.q.copy_from(&DVector::from_vec(q.to_vec()));
    fwd_position(&m.mb, &mut data);
    let ins = data.body_pose[m.b.insert.index()];
    let tib = data.body_pose[m.b.tibia.index()];
    let pat = data.body_pose[m.b.patella.index()];
    let axis = tib.rotation * nalgebra::Vector3::y();
    let mesh = &m.implant.insert.mesh;
    // Lowest upward-facing insert vertex on each side, along the tibial axis.
    let mut low = [None::<Pt3>, None::<Pt3>];
    for (t, tri) in mesh.triangles().iter().enumerate() {
        if (ins.rotation * mesh.face_normals()[t]).dot(&axis) < 0.7 {
            continue;
        }
        for &v in tri {
            let local = mesh.vertices()[v as usize];
            let p = ins * local;
            let side = usize::from(local.z > 0.0);
            if local.z != 0.0 && low[side].is_none_or(|b| (p - b).dot(&axis) < 0.0) {
                low[side] = Some(p);
            }
        }
    }
    let (a, b) = (low[0].unwrap(), low[1].unwrap());
    let ap = tib.rotation * nalgebra::Vector3::x();
    let mut n = ap.cross(&(b - a)).normalize();
    if n.dot(&axis) < 0.0 {
        n = -n;
    }
    m.button_mesh()
        .vertices()
        .iter()
        .map(|v| (pat * v - a).dot(&n))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn five_conditions_reach_their_patellar_height() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    let loads = RigLoads {
        body_mass: 9.1,
        hamstring_mass: 0.0,
    };
    let mut shifts = Vec::new();
    for (name, height, tendon, elevation) in CONDITIONS {
        let setup = TendonSetup {
            tendon_length: tendon,
            joint_line_elevation: elevation,
            tubercle_shift: 0.0,
            pcl_slack: None,
        };
        let s = calibrate_tubercle(&m, &setup, &loads, height, 50.0, 1e-6)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let pose = measure_patellar_height(&m, &s, &loads, 50.0, 1e-6).unwrap();
        let h = measured_height(&m, &pose.q);
        assert!(
            (h - height).abs() < 2e-6,
            "{name}: measured {h} m, configured {height} m"
        );
        assert!((pose.patellar_height - h).abs() < 1e-9);
        assert!(pose.knee_flexion.abs() < 1e-12);
        assert!((pose.quadriceps_tension - 50.0).abs() < 1e-12);
        shifts.push(s.tubercle_shift - elevation);
    }
    // Geometry: relative to the normal condition the tubercle moves by about
    // the change of height minus the change of tendon length (the tendon
    // runs nearly along the tibial axis at full extension).
    let (h0, t0) = (CONDITIONS[0].1, CONDITIONS[0].2);
    for (k, (name, h, t, _)) in CONDITIONS.iter().enumerate().skip(1) {
        let moved = shifts[k] - shifts[0];
        let expect = (h - h0) - (t - t0);
        assert!(
            (moved - expect).abs() < 1e-3,
            "{name}: tubercle moved {moved} m, expected about {expect} m"
        );
    }
}

#[test]
fn unreachable_height_is_reported() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    let loads = RigLoads {
        body_mass: 9.1,
        hamstring_mass: 0.0,
    };
    // A 60 mm patellar height with a 39.5 mm tendon needs the tubercle above
    // the joint line.
    let setup = TendonSetup {
        tendon_length: 0.0395,
        joint_line_elevation: 0.0,
        tubercle_shift: 0.0,
        pcl_slack: None,
    };
    let e = calibrate_tubercle(&m, &setup, &loads, 0.060, 50.0, 1e-6)
        .expect_err("unreachable")
        .to_string();
    assert!(
        e.contains("patellar height 60.0 mm cannot be reached"),
        "{e}"
    );
}
