//! Elastic-foundation contact against closed-form solutions (the model is
//! Simbody's TestElasticFoundationForce: sweep depth and velocity, compare
//! with the closed form).

use std::sync::Arc;

use tkr::contact::{ContactPair, ContactParams, SearchMode, TargetMesh};
use tkr::geometry::shapes::{plate, sphere_cap};
use tkr::geometry::springs::{RegionLayerSpec, SpringLayer};
use tkr::geometry::{Component, Mesh, RegionMap};
use tkr::math::{rot_z, Pose, Vec3, Velocity};

const KP: f64 = 2.6e11; // N/m^3: 4.4e5 N/m over 1.7 mm^2 (MODEL_SPEC table)

fn plate_layer(l: f64, n: usize, target_area: f64, c_p: Option<f64>) -> SpringLayer {
    let mesh = plate(l, l, n, n).unwrap();
    let regions = RegionMap::single("plate", mesh.num_triangles());
    let spec = RegionLayerSpec::foundation("plate", target_area, KP, c_p);
    SpringLayer::build(&Component { mesh, regions }, &[spec], "test").unwrap()
}

fn pair(layer: SpringLayer, target: Mesh) -> ContactPair {
    ContactPair::new(
        layer,
        Arc::new(TargetMesh::new(target).unwrap()),
        ContactParams::default(),
    )
    .unwrap()
}

fn press(pair: &ContactPair, target_pose: Pose, vel: Velocity) -> tkr::contact::ContactResult {
    let mut st = pair.new_state();
    let mut out = pair.new_result();
    pair.evaluate(
        &mut st,
        &mut out,
        &target_pose,
        &vel,
        &Pose::identity(),
        &Velocity::ZERO,
        SearchMode::Cold,
    )
    .unwrap();
    out
}

/// Sphere of radius R, centre at height R - d over the plate, shifted by
/// `dx` along x.
fn sphere_force(r: f64, d: f64, dx: f64, target_area: f64) -> (f64, f64) {
    // One fine cap (180k triangles) shared by every case.
    static CAP: std::sync::OnceLock<Arc<TargetMesh>> = std::sync::OnceLock::new();
    assert_eq!(r, 0.040);
    let cap = CAP
        .get_or_init(|| Arc::new(TargetMesh::new(sphere_cap(0.040, 0.2, 300).unwrap()).unwrap()));
    let l = 0.016;
    let p = ContactPair::new(
        plate_layer(l, 160, target_area, None),
        cap.clone(),
        ContactParams::default(),
    )
    .unwrap();
    let out = press(&p, Pose::translation(dx, r - d, 0.0), Velocity::ZERO);
    (out.force_on_base.y.abs(), out.moment_on_base.norm())
}

#[test]
fn sphere_on_foundation_matches_closed_form_and_converges() {
    let (r, d) = (0.040, 0.0004);
    // Closed form for vertical penetration (the textbook result) and for
    // penetration measured as the distance to the sphere, which is the
    // model's definition: the two differ by d / (3R).
    let vertical = std::f64::consts::PI * KP * (r * d * d - d * d * d / 3.0);
    let normal = std::f64::consts::PI * KP * (r * d * d - 2.0 * d * d * d / 3.0);
    // The spring lattice is not aligned with the contact circle, so measure
    // the worst error over several placements of the sphere at each density.
    let offsets = [0.0, 0.17e-3, 0.41e-3, 0.63e-3, 0.88e-3];
    let mut worst = Vec::new();
    for area in [1.7e-6, 0.425e-6, 0.106e-6] {
        let mut w: f64 = 0.0;
        for dx in offsets {
            let (f, _) = sphere_force(r, d, dx, area);
            if area == 1.7e-6 {
                let err_v = (f - vertical).abs() / vertical;
                assert!(
                    err_v < 0.01,
                    "F = {f} N vs closed form {vertical} N: error {err_v}"
                );
            }
            w = w.max((f - normal).abs() / normal);
        }
        eprintln!("target area {area:e} m^2: worst relative error {w:e}");
        worst.push(w);
    }
    assert!(
        worst[1] < worst[0] && worst[2] < worst[1],
        "no convergence under refinement: {worst:?}"
    );
    assert!(worst[2] < 1e-3, "{worst:?}");
}

#[test]
fn symmetric_sphere_load_gives_no_moment_and_separated_bodies_no_force() {
    let (r, d) = (0.040, 0.0004);
    let (f, m) = sphere_force(r, d, 0.0, 1.7e-6);
    assert!(
        m < 1e-9 * f * r,
        "moment {m} N m under a centred load {f} N"
    );
    let p = pair(
        plate_layer(0.03, 60, 1.7e-6, None),
        sphere_cap(r, 0.45, 100).unwrap(),
    );
    let out = press(&p, Pose::translation(0.0, r + 1e-4, 0.0), Velocity::ZERO);
    assert_eq!(out.engaged, 0);
    assert_eq!(out.force_on_base, Vec3::zeros());
    assert_eq!(out.moment_on_base, Vec3::zeros());
}

/// A rigid flat punch larger than the plate, its underside at y = -d.
fn punch() -> Mesh {
    plate(0.05, 0.05, 4, 4).unwrap().flipped()
}

#[test]
fn flat_punch_force_is_kp_area_depth() {
    let l = 0.02;
    let layer = plate_layer(l, 80, 1.7e-6, None);
    let p = pair(layer, punch());
    for d in [1e-6, 1e-5, 1e-4] {
        let out = press(&p, Pose::translation(0.0, -d, 0.0), Velocity::ZERO);
        let expect = KP * l * l * d;
        assert!(
            (out.force_on_base.y + expect).abs() < 1e-9 * expect,
            "d = {d}: {} vs {expect}",
            out.force_on_base.y
        );
        assert!((out.regions[0].area - l * l).abs() < 1e-12);
        assert!((out.regions[0].peak_pressure - KP * d).abs() < 1e-6 * KP * d);
    }
}

#[test]
fn tilted_punch_moment_converges_to_kp_tilt_second_moment() {
    let (l, d, tilt) = (0.02_f64, 2e-4_f64, 0.004_f64);
    // The punch plane through (0, -d, 0) rotated by `tilt` about z: the
    // penetration at x is d - x tan(tilt) and the moment about z is
    // k_p tan(tilt) I, I = l^4 / 12 (plus the x-lever of d, which cancels).
    let expect = KP * tilt.tan() * l.powi(4) / 12.0;
    let mut errs = Vec::new();
    for (area, n) in [(1.7e-6, 80), (0.4e-6, 120), (0.1e-6, 200)] {
        let p = pair(plate_layer(l, n, area, None), punch());
        let pose = Pose::from_parts(nalgebra::Translation3::new(0.0, -d, 0.0), rot_z(tilt));
        let out = press(&p, pose, Velocity::ZERO);
        let mz = out.moment_on_base.z;
        errs.push((mz - expect).abs() / expect);
    }
    assert!(errs[0] < 0.02, "moment error at default density {errs:?}");
    assert!(
        errs[2] < errs[0] / 4.0,
        "moment does not converge: {errs:?}"
    );
}

#[test]
fn damping_term_follows_velocity_sweep_and_never_pulls() {
    let (l, d, c_p) = (0.02, 1e-5, 1e9); // c_p in N s/m^3
    let p = pair(plate_layer(l, 40, 1.7e-6, Some(c_p)), punch());
    let a = l * l;
    for v in [-0.01, -0.002, -0.001, 0.0, 0.001, 0.005, 0.02] {
        // Target moving with velocity v in -y (v > 0 = approaching).
        let out = press(
            &p,
            Pose::translation(0.0, -d, 0.0),
            Velocity {
                v: Vec3::new(0.0, -v, 0.0),
                w: Vec3::zeros(),
            },
        );
        let expect = (KP * a * d + c_p * a * v).max(0.0);
        let got = -out.force_on_base.y;
        assert!(
            (got - expect).abs() <= 1e-9 * (KP * a * d),
            "v = {v}: {got} vs {expect}"
        );
    }
}

#[test]
fn regularised_friction_opposes_slip_with_mu_times_normal_force() {
    let (l, d, mu) = (0.02, 1e-5, 0.07); // mu of Sathasivam and Walker
    let layer = plate_layer(l, 40, 1.7e-6, None);
    let params = ContactParams {
        friction: mu,
        ..ContactParams::default()
    };
    let p = ContactPair::new(layer, Arc::new(TargetMesh::new(punch()).unwrap()), params).unwrap();
    let v_eps = params.friction_velocity;
    for v in [0.1 * v_eps, v_eps, 100.0 * v_eps] {
        // Punch slides anteriorly (+x): friction pulls the insert along +x and
        // holds the punch back with mu N v / sqrt(v^2 + v_eps^2).
        let out = press(
            &p,
            Pose::translation(0.0, -d, 0.0),
            Velocity {
                v: Vec3::new(v, 0.0, 0.0),
                w: Vec3::zeros(),
            },
        );
        let n = out.force_on_target.y;
        let expect = -mu * n * v / (v * v + v_eps * v_eps).sqrt();
        assert!(
            (out.force_on_target.x - expect).abs() < 1e-9 * n,
            "v = {v}: {} vs {expect}",
            out.force_on_target.x
        );
        assert!(
            (n - KP * l * l * d).abs() < 1e-9 * n,
            "friction must not change the normal force"
        );
        assert_eq!(out.force_on_base, -out.force_on_target);
    }
}

/// A search state or a result made for another spring layer is refused by
/// name, not indexed out of bounds.
#[test]
fn state_and_result_of_another_layer_are_refused() {
    let target = || sphere_cap(0.02, 0.45, 16).unwrap();
    let a = pair(plate_layer(0.02, 10, 4e-6, None), target());
    let b = pair(plate_layer(0.02, 20, 1e-6, None), target());
    assert_ne!(a.layer().len(), b.layer().len());
    let pose = Pose::new(Vec3::new(0.0, 0.0191, 0.0), Vec3::zeros());
    let eval = |st: &mut tkr::contact::SearchState, out: &mut tkr::contact::ContactResult| {
        a.evaluate(
            st,
            out,
            &pose,
            &Velocity::ZERO,
            &Pose::identity(),
            &Velocity::ZERO,
            SearchMode::Warm,
        )
        .unwrap_err()
        .to_string()
    };
    let e = eval(&mut b.new_state(), &mut a.new_result());
    assert!(
        e.contains("search state belongs to another spring layer"),
        "{e}"
    );
    let e = eval(&mut a.new_state(), &mut b.new_result());
    assert!(
        e.contains("contact result belongs to another spring layer"),
        "{e}"
    );
}
