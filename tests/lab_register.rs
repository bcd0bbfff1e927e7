//! Implant registration (issue 8 item 4): Horn's step, ICP on the real Grand
//! Challenge femoral mesh from noisy sampled points with a known pose,
//! Levenberg-Marquardt on fiducials against the closed-form fit, comparison
//! of registrations, the wand, and failures reported as errors.

use std::path::Path;

use tkr::contact::TargetMesh;
use tkr::geometry::stl::read_stl;
use tkr::geometry::Mesh;
use tkr::lab::register::{
    compare_registrations, horn, icp, refine_fiducials, wand_static, wand_tip, IcpOptions,
    WAND_COLLINEAR_TOL,
};
use tkr::lab::rigid::{fit_rigid, from_euler_zyx};
use tkr::math::{Pose, Pt3, Rng, Vec3};

fn femoral_mesh() -> Mesh {
    let p =
        Path::new("/work/shared/data/implants/grand_challenge_DM/femoral_component_contact.stl");
    let p = if p.exists() {
        p.to_path_buf()
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("models/implants/meshes/grand_challenge_dm/femoral_component_contact.stl")
    };
    read_stl(&p).unwrap()
}

/// Points uniformly on the surface (triangles by area, uniform barycentric).
fn sample_surface(mesh: &Mesh, n: usize, rng: &mut Rng) -> Vec<Pt3> {
    let areas = mesh.face_areas();
    let total: f64 = areas.iter().sum();
    let mut cum = Vec::with_capacity(areas.len());
    let mut s = 0.0;
    for a in areas {
        s += a / total;
        cum.push(s);
    }
    (0..n)
        .map(|_| {
            let u = rng.uniform();
            let t = cum.partition_point(|c| *c < u).min(areas.len() - 1);
            let [a, b, c] = mesh.triangle(t);
            let (mut r1, mut r2) = (rng.uniform(), rng.uniform());
            if r1 + r2 > 1.0 {
                r1 = 1.0 - r1;
                r2 = 1.0 - r2;
            }
            a + (b - a) * r1 + (c - a) * r2
        })
        .collect()
}

fn truth() -> Pose {
    Pose::from_parts(
        Vec3::new(0.12, -0.03, 0.45).into(),
        from_euler_zyx(0.4, -0.2, 0.9),
    )
}

#[test]
fn horn_step_recovers_an_exact_transform() {
    let mut rng = Rng::new(7);
    let p: Vec<Pt3> = (0..10).map(|_| Pt3::from(rng.vec(0.05))).collect();
    let t = truth();
    let q: Vec<Pt3> = p.iter().map(|x| t * x).collect();
    let got = horn(&p, &q).unwrap();
    let d = compare_registrations(&got, &t);
    assert!(d.rotation_angle < 1e-12 && d.origin_offset < 1e-12, "{d:?}");
}

#[test]
fn icp_recovers_a_known_pose_of_the_real_femoral_mesh() {
    let mesh = femoral_mesh();
    let target = TargetMesh::new(mesh.clone()).unwrap();
    let mut rng = Rng::new(42);
    let sigma = 0.1e-3;
    let t = truth();
    let pts: Vec<Pt3> = sample_surface(&mesh, 400, &mut rng)
        .into_iter()
        .map(|p| t * p + rng.vec(sigma))
        .collect();
    // Start 6 deg and 4 mm away from the answer.
    let start = Pose::from_parts(
        (t.translation.vector + Vec3::new(0.003, -0.002, 0.002)).into(),
        from_euler_zyx(0.06, 0.04, -0.05) * t.rotation,
    );
    let r = icp(&pts, &target, &start, IcpOptions::default()).unwrap();
    let d = compare_registrations(&r.mesh_to_lab, &t);
    assert!(
        d.origin_offset < 0.1e-3,
        "origin off by {:.4} mm",
        d.origin_offset * 1e3
    );
    assert!(
        d.rotation_angle < 0.1f64.to_radians(),
        "rotation off by {} deg",
        d.rotation_angle.to_degrees()
    );
    // Fit error at the noise level: the mean |N(0, s^2)| per axis normal is 0.8 s.
    assert!(
        r.error.rms < 1.5 * sigma && r.error.rms > 0.5 * sigma,
        "{:?}",
        r.error
    );
    assert!(r.error.max >= r.error.mean && r.error.max < 6.0 * sigma);
}

#[test]
fn icp_failure_is_an_error_not_a_panic() {
    let mesh = femoral_mesh();
    let target = TargetMesh::new(mesh.clone()).unwrap();
    let mut rng = Rng::new(3);
    let t = truth();
    let pts: Vec<Pt3> = sample_surface(&mesh, 200, &mut rng)
        .into_iter()
        .map(|p| t * p)
        .collect();
    // Far start (turned 150 deg): either no convergence in few iterations or a
    // wrong minimum rejected by the acceptance RMS.
    let far = Pose::from_parts(t.translation, from_euler_zyx(2.6, 0.3, 0.0) * t.rotation);
    let opts = IcpOptions {
        max_iterations: 5,
        ..IcpOptions::default()
    };
    let e = icp(&pts, &target, &far, opts).unwrap_err();
    assert!(
        e.to_string().contains("did not converge in 5 iterations"),
        "{e}"
    );
    let opts = IcpOptions {
        max_iterations: 500,
        tol: 1e-7,
        accept_rms: 0.2e-3,
    };
    match icp(&pts, &target, &far, opts) {
        Err(e) => assert!(e.to_string().contains("ICP registration"), "{e}"),
        Ok(r) => {
            // If it does find the answer, it must be the right one.
            let d = compare_registrations(&r.mesh_to_lab, &t);
            assert!(d.rotation_angle < 0.01 && r.error.rms < 0.2e-3);
        }
    }
    assert!(icp(&pts[..2], &target, &t, IcpOptions::default()).is_err());
}

#[test]
fn levenberg_marquardt_matches_the_closed_form_fiducial_fit() {
    let mesh = femoral_mesh();
    let mut rng = Rng::new(11);
    // Eight femoral fiducials (MODEL_SPEC 6) spread over the component.
    let n = mesh.vertices().len();
    let model: Vec<Pt3> = (0..8).map(|k| mesh.vertices()[k * n / 8]).collect();
    let t = truth();
    let measured: Vec<Pt3> = model.iter().map(|m| t * m + rng.vec(0.2e-3)).collect();
    let start = Pose::from_parts(
        (t.translation.vector + Vec3::new(0.01, 0.005, -0.008)).into(),
        from_euler_zyx(0.2, -0.15, 0.1) * t.rotation,
    );
    let lm = refine_fiducials(&model, &measured, &start, 100).unwrap();
    // Independent truth: the SVD least-squares solution of the same problem.
    let svd = fit_rigid(&model, &measured, None).unwrap();
    let d = compare_registrations(&lm.mesh_to_lab, &svd.pose);
    assert!(d.rotation_angle < 1e-9 && d.origin_offset < 1e-9, "{d:?}");
    assert!((lm.error.rms - svd.rms).abs() < 1e-12);
    assert!(lm.error.max >= lm.error.mean);
    // Exact data: exact answer.
    let exact: Vec<Pt3> = model.iter().map(|m| t * m).collect();
    let lm = refine_fiducials(&model, &exact, &start, 100).unwrap();
    assert!(lm.error.max < 1e-10, "{:?}", lm.error);
    assert!(refine_fiducials(&model[..2], &exact[..2], &start, 100).is_err());
    let e = refine_fiducials(&model, &exact, &start, 1).unwrap_err();
    assert!(e.to_string().contains("did not converge"), "{e}");
}

#[test]
fn registration_comparison_reports_offset_and_axis_angles() {
    let a = truth();
    // b: a turned 2 deg about a's own Z axis and moved 1.5 mm.
    let b = Pose::from_parts(
        (a.translation.vector + Vec3::new(0.0009, 0.0012, 0.0)).into(),
        a.rotation * tkr::math::rot_z(2f64.to_radians()),
    );
    let d = compare_registrations(&a, &b);
    assert!((d.origin_offset - 0.0015).abs() < 1e-12);
    assert!((d.axis_angles[0] - 2f64.to_radians()).abs() < 1e-12);
    assert!((d.axis_angles[1] - 2f64.to_radians()).abs() < 1e-12);
    assert!(d.axis_angles[2].abs() < 1e-7, "Z is the rotation axis");
}

#[test]
fn wand_tip_and_collinearity_check() {
    let base = Pt3::new(0.1, 0.2, 0.3);
    let u = Vec3::new(1.0, 2.0, -2.0) / 3.0;
    let m = [base, base + u * 0.05, base + u * 0.12];
    let tip = wand_tip(m, 0.08, WAND_COLLINEAR_TOL).unwrap();
    assert!((tip - (base + u * 0.20)).norm() < 1e-14);
    // Middle marker 0.4 mm off the line: accepted; 0.6 mm: rejected.
    let perp = Vec3::new(2.0, -1.0, 0.0).normalize();
    let ok = [m[0], m[1] + perp * 0.4e-3, m[2]];
    assert!(wand_tip(ok, 0.08, WAND_COLLINEAR_TOL).is_ok());
    let bad = [m[0], m[1] + perp * 0.6e-3, m[2]];
    let e = wand_tip(bad, 0.08, WAND_COLLINEAR_TOL).unwrap_err();
    assert!(e.to_string().contains("0.600 mm off the line"), "{e}");
    let e = wand_static(&[m, m, bad], 0.08, WAND_COLLINEAR_TOL).unwrap_err();
    assert!(e.to_string().contains("frame 2"), "{e}");
    let (mean, spread) = wand_static(&[m, m], 0.08, WAND_COLLINEAR_TOL).unwrap();
    assert!((mean - tip).norm() < 1e-14 && spread < 1e-14);
}

#[test]
fn wand_through_a_trial_lists_rejected_frames() {
    use tkr::lab::register::wand_trial;
    use tkr::lab::trc::MarkerData;
    let base = Pt3::new(0.1, 0.2, 0.3);
    let u = Vec3::new(0.0, 0.6, 0.8);
    let perp = Vec3::x();
    let m = [base, base + u * 0.05, base + u * 0.12];
    let mut positions = vec![m.map(Some).to_vec(); 4];
    positions[1][1] = Some(m[1] + perp * 0.7e-3); // bent: rejected
    positions[2][2] = None; // missing marker
    let data = MarkerData {
        rate: 100.0,
        camera_rate: 100.0,
        names: vec!["W1".into(), "W2".into(), "W3".into()],
        frames: vec![1, 2, 3, 4],
        time: vec![0.0, 0.01, 0.02, 0.03],
        positions,
    };
    let names = ["W1".to_string(), "W2".to_string(), "W3".to_string()];
    let w = wand_trial(&data, &names, 0.08, WAND_COLLINEAR_TOL).unwrap();
    let tip = base + u * 0.20;
    assert!((w.tips[0].unwrap() - tip).norm() < 1e-14);
    assert!((w.tips[3].unwrap() - tip).norm() < 1e-14);
    assert_eq!(
        w.rejected.iter().map(|r| r.0).collect::<Vec<_>>(),
        vec![1, 2]
    );
    assert!(
        w.rejected[0].1.contains("0.700 mm off the line"),
        "{}",
        w.rejected[0].1
    );
    let bad = ["W1".to_string(), "W2".to_string(), "W9".to_string()];
    assert!(wand_trial(&data, &bad, 0.08, WAND_COLLINEAR_TOL).is_err());
}
