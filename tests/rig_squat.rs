//! The knee rig's quasi-static squat (docs/rig.md): whole-rig and patellar
//! equilibrium recomputed from the solved poses, the quadriceps force against
//! virtual work of the solved path, the CSV channels, bad input.

use nalgebra::{DVector, Vector3};
use tkr::contact::SearchMode;
use tkr::math::{Pt3, Velocity};
use tkr::multibody::{fwd_position, potential_energy, MultibodyData};
use tkr::rig::*;

fn model() -> RigModel {
    RigModel::load(&default_rig_path()).expect("built-in rig loads")
}

fn normal_setup(m: &RigModel) -> TendonSetup {
    TendonSetup::of_rig(m)
}

const LOADS: RigLoads = RigLoads {
    body_mass: 9.1,
    hamstring_mass: 0.0,
};

/// Ground reaction at the ankle carries everything; the patella, free in six
/// DOF, is in equilibrium under the forces recomputed here from its pose:
/// contact (re-evaluated), both tendons and its weight.
#[test]
fn rig_and_patella_in_equilibrium() {
    let m = model();
    let setup = normal_setup(&m);
    let s = solve_pose(&m, &setup, &LOADS, 30.0, 1e-6).unwrap();
    assert!((s.knee_flexion - 30f64.to_radians()).abs() < 1e-12);
    let g = 9.81;
    // Vertical: ankle = body weight + every body's weight (slider is frictionless).
    let total = (LOADS.body_mass + m.total_mass) * g;
    assert!(
        (s.ankle_force[1] - total).abs() < 1e-4,
        "ankle {} vs weight {total}",
        s.ankle_force[1]
    );
    // Leg (femur, tibia, insert, patella) about the hip: the only other
    // external forces are the hip force (through the centre) and gravity, so
    // the horizontal moments of ankle force and gravity about the hip vanish.
    let mut data = MultibodyData::new(&m.mb);
    data.q.copy_from(&DVector::from_vec(s.q.clone()));
    fwd_position(&m.mb, &mut data);
    let pose = |b: tkr::multibody::BodyId| data.body_pose[b.index()];
    let hip = pose(m.b.femur) * m.hip_on_femur;
    let ankle = pose(m.b.tibia) * m.ankle_on_tibia;
    let mut mom = (ankle - hip).cross(&Vector3::from(s.ankle_force));
    for b in [m.b.femur, m.b.tibia, m.b.insert, m.b.patella] {
        let spec = m.mb.body_spec(b);
        let c = pose(b) * Pt3::from(spec.com);
        mom += (c - hip).cross(&Vector3::new(0.0, -spec.mass * g, 0.0));
    }
    // (TF and patellar link bodies weigh 1e-6 kg each: 1e-5 N at < 0.5 m.)
    assert!(
        mom.x.abs() < 1e-3 && mom.z.abs() < 1e-3,
        "moment about the hip {mom:?}"
    );
    // Patella.
    let pp = pose(m.b.patella);
    let fem = pose(m.b.femur);
    let tib = pose(m.b.tibia);
    let mut st = m.pf_pair.new_state();
    let mut res = m.pf_pair.new_result();
    m.pf_pair
        .evaluate(
            &mut st,
            &mut res,
            &fem,
            &Velocity::ZERO,
            &pp,
            &Velocity::ZERO,
            SearchMode::Cold,
        )
        .unwrap();
    let att_q = pp * m.quad_on_patella;
    let mount = fem * m.quad_mount;
    let fq = s.quadriceps_tension * (mount - att_q).normalize();
    let att_t = pp * m.tendon_on_patella;
    let tub = tib * Pt3::new(m.tubercle_ap, m.tubercle_si, 0.0);
    let l = (tub - att_t).norm();
    let ft = m.tendon_stiffness * (l - m.tendon_length).max(0.0) * (tub - att_t) / l;
    let w = Vector3::new(0.0, -m.mb.body_spec(m.b.patella).mass * g, 0.0);
    let o = Pt3::from(pp.translation.vector);
    let f = res.force_on_base + fq + ft + w;
    let mo = res.moment_on_base + (att_q - o).cross(&fq) + (att_t - o).cross(&ft);
    let scale = s.quadriceps_tension;
    assert!(scale > 50.0, "quadriceps {scale}");
    assert!(f.norm() < 1e-4 * scale, "patella force balance {f:?}");
    assert!(mo.norm() < 1e-5 * scale, "patella moment balance {mo:?}");
    assert!((s.patellar_tendon_tension - ft.norm()).abs() < 1e-6 * scale);
}

/// Total potential (gravity, body weight, patellar tendon, contact springs)
/// at a solved pose, by independent sums.
fn potential(m: &RigModel, q: &[f64]) -> (f64, f64) {
    let setup = normal_setup(m);
    let mut sim = RigSim::new(m, &setup, &LOADS).unwrap();
    sim.data.q.copy_from(&DVector::from_vec(q.to_vec()));
    let s = sim.sample().unwrap();
    let mut v = potential_energy(&m.mb, &sim.data) + LOADS.body_mass * 9.81 * s.hip_height;
    let pt = s.patellar_tendon_length - m.tendon_length;
    v += 0.5 * m.tendon_stiffness * pt.max(0.0).powi(2);
    for (pair, res) in [(&m.implant.tibiofemoral, &sim.tf), (&m.pf_pair, &sim.pf)] {
        let k = &pair.layer().stiffness;
        for (i, p) in res.spring_penetration.iter().enumerate() {
            v += 0.5 * k[i] * p * p;
        }
    }
    (v, s.quadriceps_length)
}

/// Virtual work along the solved path: T dl_quad/dtheta + dV/dtheta = 0,
/// central differences over solved poses 1 deg apart.
#[test]
fn quadriceps_force_matches_virtual_work() {
    let m = model();
    for centre in [20.0, 40.0] {
        let opts = SquatOptions {
            start_flexion_deg: centre + 1.0,
            end_flexion_deg: centre - 1.0,
            step_deg: 1.0,
            tolerance: 1e-7,
            ..Default::default()
        };
        let r = run_squat(&m, &opts).unwrap();
        assert_eq!(r.samples.len(), 3);
        let (vp, lp) = potential(&m, &r.samples[0].pose.q);
        let (vm, lm) = potential(&m, &r.samples[2].pose.q);
        let t = r.samples[1].pose.quadriceps_tension;
        let work_quad = t * (lp - lm);
        let dv = vp - vm;
        let err = (work_quad + dv).abs() / work_quad.abs();
        assert!(
            err < 0.02,
            "at {centre} deg: T dl = {work_quad} J, dV = {dv} J (rel. error {err})"
        );
    }
}

#[test]
fn squat_runs_to_extension_and_writes_csv() {
    let m = model();
    let r = run_squat(&m, &SquatOptions::default()).unwrap();
    let first = &r.samples[0].pose;
    let last = &r.samples.last().unwrap().pose;
    assert!((first.knee_flexion - 63f64.to_radians()).abs() < 1e-9);
    assert!(last.knee_flexion < 5f64.to_radians(), "{}", r.end_reason);
    // Quadriceps tension falls towards extension (a lever that shortens).
    assert!(first.quadriceps_tension > 5.0 * last.quadriceps_tension.max(1.0));
    assert!((r.peak_quadriceps_tension - first.quadriceps_tension).abs() < 1e-9);
    for s in &r.samples {
        assert!(s.pose.tf_engaged > 0 && s.pose.pf_engaged > 0);
        assert!(s.pose.hip_height > 0.7 && s.pose.hip_height < 0.87);
    }
    // The timeline of a rate-limited motor: each step lasts the longer of
    // the commanded 7.5 deg/s and the 5 mm/s the actuator can pull, computed
    // here from the poses' actuator positions (l - T/k of the quadriceps).
    let rate = SquatOptions::default().rate_deg_s;
    let mut slowed = 0;
    for w in r.samples.windows(2) {
        let dt = w[1].t - w[0].t;
        let dflex = (w[1].pose.knee_flexion - w[0].pose.knee_flexion)
            .abs()
            .to_degrees();
        let de = (w[1].pose.quadriceps_unstretched - w[0].pose.quadriceps_unstretched).abs();
        let want = (dflex / rate).max(de / m.quad_max_rate);
        assert!(
            (dt - want).abs() < 1e-9 * want,
            "dt {dt} s, expected {want} s"
        );
        assert!(de / dt <= m.quad_max_rate * (1.0 + 1e-9));
        if de / m.quad_max_rate > dflex / rate {
            slowed += 1;
        }
    }
    // A quadriceps moment arm of about 45 mm needs ~5.9 mm/s at 7.5 deg/s:
    // the 5 mm/s motor must slow the deep part of the squat.
    assert!(slowed > 0 && r.motor_limited, "slowed {slowed} steps");
    assert!(r.max_excursion_rate <= m.quad_max_rate * (1.0 + 1e-9));
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("tkr_rig_squat_test");
    std::fs::create_dir_all(&dir).unwrap();
    let path = write_squat_csv(&dir.join("squat.csv"), &r).unwrap();
    let text = std::fs::read_to_string(path).unwrap();
    let header = text.lines().next().unwrap();
    assert!(header.contains("quadriceps_tension [N]"), "{header}");
    assert!(header.contains("knee_flexion [rad]"));
    assert!(header.contains("patella_lateral_shift [m]"));
    assert_eq!(text.lines().count(), r.samples.len() + 1);
}

#[test]
fn bad_input_is_reported() {
    let m = model();
    // Tendon shorter than the tubercle's depth below the joint line.
    let short = TendonSetup {
        tendon_length: 0.02,
        ..normal_setup(&m)
    };
    let e = RigSim::new(&m, &short, &LOADS).err().unwrap().to_string();
    assert!(e.contains("tendon_length"), "{e}");
    // Negative weights.
    let e = RigSim::new(
        &m,
        &normal_setup(&m),
        &RigLoads {
            body_mass: -1.0,
            hamstring_mass: 0.0,
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("body_mass"), "{e}");
    let e = run_squat(
        &m,
        &SquatOptions {
            body_mass: -9.1,
            ..Default::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("body_mass"), "{e}");
    // Unknown button.
    let e = ButtonDesign::parse("mushroom").err().unwrap().to_string();
    assert!(e.contains("dome") && e.contains("anatomic"), "{e}");
    // Negative webbing stiffness in the rig file.
    let text = std::fs::read_to_string(default_rig_path()).unwrap();
    let bad = text.replacen(
        "stiffness_per_layer = 174618.0",
        "stiffness_per_layer = -174618.0",
        1,
    );
    assert_ne!(bad, text);
    let e = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("stiffness_per_layer") && e.contains("> 0"),
        "{e}"
    );
    // Quadriceps routed through the femoral component: a low mount behind
    // the anterior flange, the straight line (no wrap: over the wrap
    // profile the line would run round the flange's top).
    let wrap = text.find("[quadriceps.wrap]").unwrap();
    let next = wrap + text[wrap..].find("[patellar_tendon]").unwrap();
    let straight = format!("{}{}", &text[..wrap], &text[next..]);
    let bad = straight
        .replacen("mount_ap = 0.060", "mount_ap = -0.03", 1)
        .replacen("mount_height = 0.30", "mount_height = 0.07", 1);
    assert_ne!(bad, text);
    let mb = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant).unwrap();
    let e = solve_pose(&mb, &normal_setup(&mb), &LOADS, 30.0, 1e-6)
        .unwrap_err()
        .to_string();
    assert!(e.contains("quadriceps route"), "{e}");
    // A wrap profile so thick that the mount lies inside it.
    let bad = text.replacen("half_thickness = 0.0015", "half_thickness = 0.5", 1);
    assert_ne!(bad, text);
    let e = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("quadriceps.wrap") && e.contains("half_thickness") && e.contains("mount"),
        "{e}"
    );
    // Unknown field.
    let bad = text.replacen("[pelvis]", "[pelvis]\nheight = 1.0", 1);
    let e = RigModel::from_toml(&bad, &default_rig_path(), ButtonDesign::Implant)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("height"), "{e}");
}
