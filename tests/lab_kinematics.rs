//! Rigid cluster fits, Euler ZYX and Grood-Suntay (issue 8 item 3), against
//! known synthetic transforms and the physical meaning of each angle.

use std::f64::consts::FRAC_PI_2;

use nalgebra::UnitQuaternion;
use tkr::lab::jcs::{
    patellofemoral, patellofemoral_compose, segment_frame, tibiofemoral, tibiofemoral_compose,
    Landmarks, PatellofemoralAngles, Side, TibiofemoralAngles,
};
use tkr::lab::rigid::{euler_zyx, fit_rigid, from_euler_zyx, track_cluster, Cluster};
use tkr::lab::trc::MarkerData;
use tkr::math::{rot_x, rot_y, rot_z, Pose, Pt3, Rng, Vec3};

fn cluster() -> Vec<Pt3> {
    // A 4-marker cluster about 60 mm across (not coplanar).
    vec![
        Pt3::new(0.0, 0.0, 0.0),
        Pt3::new(0.06, 0.0, 0.005),
        Pt3::new(0.0, 0.05, -0.004),
        Pt3::new(0.03, 0.03, 0.02),
    ]
}

fn known_pose() -> Pose {
    Pose::from_parts(
        Vec3::new(0.31, -0.12, 0.9).into(),
        from_euler_zyx(0.7, -0.3, 1.1),
    )
}

fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    (
        a.rotation.angle_to(&b.rotation),
        (a.translation.vector - b.translation.vector).norm(),
    )
}

#[test]
fn rigid_fit_recovers_a_known_transform_and_error_scales_with_noise() {
    let p = cluster();
    let truth = known_pose();
    let q: Vec<Pt3> = p.iter().map(|x| truth * x).collect();
    let fit = fit_rigid(&p, &q, None).unwrap();
    let (ang, tr) = pose_error(&fit.pose, &truth);
    assert!(ang < 1e-12 && tr < 1e-12 && fit.rms < 1e-12, "{ang} {tr}");
    assert!(!fit.reflection_corrected);

    // Mean error over trials at two noise levels: proportional to the noise.
    let mut rng = Rng::new(0x1234_5678);
    let mut mean = |sigma: f64| {
        let (mut sa, mut st) = (0.0, 0.0);
        for _ in 0..200 {
            let qn: Vec<Pt3> = q.iter().map(|x| x + rng.vec(sigma)).collect();
            let f = fit_rigid(&p, &qn, None).unwrap();
            let (a, t) = pose_error(&f.pose, &truth);
            sa += a / 200.0;
            st += t / 200.0;
        }
        (sa, st)
    };
    let (a1, t1) = mean(1e-4);
    let (a2, t2) = mean(1e-3);
    // Size ~0.04 m: angle error ~ sigma / 0.04, translation ~ sigma.
    assert!(a1 < 1e-4 / 0.04 * 3.0 && t1 < 3e-4, "{a1} {t1}");
    let (ra, rt) = (a2 / a1, t2 / t1);
    assert!((7.0..14.0).contains(&ra), "angle error ratio {ra}");
    assert!((7.0..14.0).contains(&rt), "translation error ratio {rt}");
}

#[test]
fn rigid_fit_reflection_case_gives_a_proper_rotation() {
    // Planar cluster: the unconstrained SVD solution may be a mirror image;
    // the fit must still be exact and proper.
    let planar = vec![
        Pt3::new(0.0, 0.0, 0.0),
        Pt3::new(0.05, 0.0, 0.0),
        Pt3::new(0.0, 0.04, 0.0),
        Pt3::new(0.05, 0.04, 0.0),
    ];
    let truth = known_pose();
    let q: Vec<Pt3> = planar.iter().map(|x| truth * x).collect();
    let fit = fit_rigid(&planar, &q, None).unwrap();
    let (ang, tr) = pose_error(&fit.pose, &truth);
    assert!(ang < 1e-9 && tr < 1e-12, "{ang} {tr}");
    // Mirrored measurement of a 3-D cluster: the unconstrained answer is a
    // reflection (det -1); the fit returns a rotation and flags it.
    let p = cluster();
    let mirror = |x: &Pt3| Pt3::new(x.x, x.y, -x.z);
    let q: Vec<Pt3> = p.iter().map(|x| truth * mirror(x)).collect();
    let fit = fit_rigid(&p, &q, None).unwrap();
    assert!(fit.reflection_corrected);
    let det = fit
        .pose
        .rotation
        .to_rotation_matrix()
        .matrix()
        .determinant();
    assert!((det - 1.0).abs() < 1e-12, "det {det}");
    assert!(
        fit.rms > 1e-3,
        "a mirror image cannot fit exactly: {}",
        fit.rms
    );
}

#[test]
fn rigid_fit_rejects_too_few_or_collinear_markers() {
    let p = vec![Pt3::origin(), Pt3::new(0.01, 0.0, 0.0)];
    assert!(fit_rigid(&p, &p, None).is_err());
    let line = vec![
        Pt3::origin(),
        Pt3::new(0.01, 0.0, 0.0),
        Pt3::new(0.03, 0.0, 0.0),
    ];
    let e = fit_rigid(&line, &line, None).unwrap_err();
    assert!(e.to_string().contains("collinear"), "{e}");
}

#[test]
fn cluster_track_uses_visible_markers_and_reports_missing_frames() {
    let p = cluster();
    let names: Vec<String> = (0..4).map(|i| format!("M{i}")).collect();
    let poses: Vec<Pose> = (0..4)
        .map(|f| {
            Pose::from_parts(
                Vec3::new(0.01 * f as f64, 0.0, 0.0).into(),
                rot_z(0.1 * f as f64),
            )
        })
        .collect();
    let mut positions: Vec<Vec<Option<Pt3>>> = poses
        .iter()
        .map(|t| p.iter().map(|x| Some(t * x)).collect())
        .collect();
    positions[2][1] = None; // three left: still fitted
    positions[3][0] = None;
    positions[3][2] = None; // two left: missing
    let data = MarkerData {
        rate: 100.0,
        camera_rate: 100.0,
        names: names.clone(),
        frames: vec![1, 2, 3, 4],
        time: vec![0.0, 0.01, 0.02, 0.03],
        positions,
    };
    let c = Cluster::from_frame("thigh", &data, &names, 0).unwrap();
    let track = track_cluster(&data, &c).unwrap();
    assert_eq!(track.missing_frames, vec![3]);
    assert!(track.poses[3].is_none() && track.rms[3].is_nan());
    for (f, truth) in poses.iter().enumerate().take(3) {
        let (a, t) = pose_error(track.poses[f].as_ref().unwrap(), truth);
        assert!(a < 1e-12 && t < 1e-12, "frame {f}");
    }
    let bad = vec!["M0".to_string(), "nope".to_string()];
    assert!(Cluster::from_frame("thigh", &data, &bad, 0).is_err());
}

#[test]
fn euler_zyx_round_trip_and_gimbal_lock() {
    for &(z, y, x) in &[(0.3, -0.2, 1.2), (-2.5, 1.3, -0.4), (3.0, 0.0, 0.1)] {
        let q = from_euler_zyx(z, y, x);
        // Independent: the same rotation as fixed-axis X, then Y, then Z.
        let fixed = rot_z(z) * rot_y(y) * rot_x(x);
        assert!(q.angle_to(&fixed) < 1e-14);
        let (a, b, c) = euler_zyx(&q);
        assert!((a - z).abs() < 1e-12 && (b - y).abs() < 1e-12 && (c - x).abs() < 1e-12);
    }
    // Gimbal lock: any split of z - x gives the same matrix; the decomposition rebuilds it.
    let q = from_euler_zyx(0.4, FRAC_PI_2, 0.25);
    let (a, b, c) = euler_zyx(&q);
    assert_eq!(c, 0.0);
    assert!(from_euler_zyx(a, b, c).angle_to(&q) < 1e-7);
}

fn femur_pose() -> Pose {
    Pose::from_parts(
        Vec3::new(0.2, 0.9, -0.1).into(),
        UnitQuaternion::from_euler_angles(0.2, -0.5, 0.3),
    )
}

#[test]
fn grood_suntay_recovers_synthetic_motions_on_both_sides() {
    let femur = femur_pose();
    for side in [Side::Right, Side::Left] {
        for k in [
            TibiofemoralAngles {
                flexion: 0.3,
                adduction: 0.05,
                internal_rotation: -0.15,
                lateral: 0.002,
                anterior: -0.004,
                superior: -0.03,
            },
            TibiofemoralAngles {
                flexion: 1.7,
                adduction: -0.1,
                internal_rotation: 0.4,
                lateral: -0.001,
                anterior: 0.006,
                superior: -0.035,
            },
        ] {
            let tibia = tibiofemoral_compose(&femur, &k, side);
            let got = tibiofemoral(&femur, &tibia, side).unwrap();
            for (g, w) in [
                (got.flexion, k.flexion),
                (got.adduction, k.adduction),
                (got.internal_rotation, k.internal_rotation),
                (got.lateral, k.lateral),
                (got.anterior, k.anterior),
                (got.superior, k.superior),
            ] {
                assert!((g - w).abs() < 1e-12, "{side:?}: {got:?} vs {k:?}");
            }
        }
        let p = PatellofemoralAngles {
            flexion: 0.9,
            medial_spin: 0.07,
            lateral_tilt: 0.12,
            lateral: 0.003,
            anterior: 0.02,
            superior: -0.01,
        };
        let pat = patellofemoral_compose(&femur, &p, side);
        let got = patellofemoral(&femur, &pat, side).unwrap();
        assert!((got.flexion - p.flexion).abs() < 1e-12);
        assert!((got.medial_spin - p.medial_spin).abs() < 1e-12);
        assert!((got.lateral_tilt - p.lateral_tilt).abs() < 1e-12);
        assert!((got.anterior - p.anterior).abs() < 1e-12);
    }
}

/// Frames in a femur-aligned lab (identity femur): the physical meaning of
/// each coordinate, built without the composition routine.
#[test]
fn grood_suntay_signs_mean_the_anatomy() {
    let femur = Pose::identity();
    let deg = 20f64.to_radians();
    // Right knee: +Z lateral. Left knee: +Z medial.
    for side in [Side::Right, Side::Left] {
        let lateral = Vec3::z() * side.sign();
        // Flexion: the tibia's distal end swings posterior (-X).
        let down = Vec3::new(-deg.sin(), -deg.cos(), 0.0);
        let y = -down;
        let x = y.cross(&Vec3::z());
        let flexed = frame(x.normalize(), y, Pt3::origin());
        let k = tibiofemoral(&femur, &flexed, side).unwrap();
        assert!((k.flexion - deg).abs() < 1e-12 && k.adduction.abs() < 1e-12);
        // Varus (adduction): the distal end moves medially (-lateral).
        let down = -Vec3::y() * deg.cos() - lateral * deg.sin();
        let y = -down;
        let flexed = frame(Vec3::x(), y, Pt3::origin());
        let k = tibiofemoral(&femur, &flexed, side).unwrap();
        assert!((k.adduction - deg).abs() < 1e-12, "{side:?} {k:?}");
        // Internal rotation: the tibia's anterior axis turns medially.
        let ant = Vec3::x() * deg.cos() - lateral * deg.sin();
        let k = tibiofemoral(&femur, &frame(ant, Vec3::y(), Pt3::origin()), side).unwrap();
        assert!((k.internal_rotation - deg).abs() < 1e-12, "{side:?} {k:?}");
        // Drawer and shift at 90 deg flexion: along the tibia's own anterior axis.
        let y = Vec3::x(); // long axis pointing anterior (distal end posterior)
        let x = y.cross(&Vec3::z());
        let o = Pt3::from(x * 0.005 + lateral * 0.002);
        let k = tibiofemoral(&femur, &frame(x, y, o), side).unwrap();
        assert!((k.flexion - FRAC_PI_2).abs() < 1e-12);
        assert!((k.anterior - 0.005).abs() < 1e-12 && (k.lateral - 0.002).abs() < 1e-12);
        // Patellar lateral tilt: the lateral border moves posterior.
        let zl = Vec3::z() * deg.cos() - Vec3::x() * deg.sin() * side.sign();
        let x = Vec3::y().cross(&zl);
        let k = patellofemoral(&femur, &frame(x, Vec3::y(), Pt3::origin()), side).unwrap();
        assert!((k.lateral_tilt - deg).abs() < 1e-12, "{side:?} {k:?}");
    }
}

fn frame(x: Vec3, y: Vec3, o: Pt3) -> Pose {
    let x = x.normalize();
    let y = y.normalize();
    let z = x.cross(&y);
    let m = nalgebra::Matrix3::from_columns(&[x, y, z]);
    Pose::from_parts(
        o.coords.into(),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m)),
    )
}

#[test]
fn segment_frame_from_landmarks_of_a_known_pose() {
    let truth = femur_pose();
    for side in [Side::Right, Side::Left] {
        let s = side.sign();
        // Landmarks in the anatomical frame, slightly off-axis (the shaft point
        // not exactly above the midpoint is re-orthogonalised away only in Z).
        let l = Landmarks {
            medial: truth * Pt3::new(0.0, 0.0, -0.04 * s),
            lateral: truth * Pt3::new(0.0, 0.0, 0.04 * s),
            distal: truth * Pt3::origin(),
            proximal: truth * Pt3::new(0.0, 0.25, 0.0),
        };
        let f = segment_frame(&l, side).unwrap();
        let (a, t) = pose_error(&f, &truth);
        assert!(a < 1e-12 && t < 1e-12, "{side:?}: {a} {t}");
    }
    let p = Pt3::new(0.0, 0.0, 0.0);
    let bad = Landmarks {
        medial: p,
        lateral: Pt3::new(0.0, 0.1, 0.0),
        distal: p,
        proximal: Pt3::new(0.0, 0.3, 0.0),
    };
    assert!(segment_frame(&bad, Side::Right).is_err());
}
