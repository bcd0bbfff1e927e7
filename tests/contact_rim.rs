//! Regression: the spring force at the open rim of the target surface.
//!
//! A spring whose closest target point lies on the rim counts as outside
//! (no force). Before the rim limit (docs/contact.md section 3) a spring
//! behind the surface read its full depth until its closest point reached the
//! rim, then nothing: a jump of k * depth that left the quasi-static Newton
//! without an equilibrium (the PS IE rotation stopped at 15 deg, the spine
//! corner against the femoral box wall). Now the penetration is
//! `min(depth, distance of the closest point to the rim)`, continuous.

use std::sync::Arc;

use tkr::contact::{ContactPair, ContactParams, SearchMode, TargetMesh};
use tkr::geometry::shapes::plate;
use tkr::geometry::springs::SpringLayer;
use tkr::math::{Mat6, Pose, Pt3, Vec3, Velocity};

const K: f64 = 4.4e5; // N/m, a condylar spring of the study's table

/// One spring at the origin with normal +y.
fn one_spring() -> SpringLayer {
    SpringLayer {
        points: vec![Pt3::origin()],
        normals: vec![Vec3::y()],
        areas: vec![1.7e-6],
        stiffness: vec![K],
        damping: vec![0.0],
        region: vec![0],
        region_names: vec!["spring".into()],
    }
}

/// A 20 mm square open plate facing -y (its rim at x, z = +-10 mm).
fn target() -> Arc<TargetMesh> {
    Arc::new(TargetMesh::new(plate(0.02, 0.02, 8, 8).unwrap().flipped()).unwrap())
}

fn pair() -> ContactPair {
    ContactPair::new(one_spring(), target(), ContactParams::default()).unwrap()
}

/// Sweep the plate, pressed `depth` onto the spring, along +x so that its
/// rim at x = -10 mm passes over the spring; (penetration, force) per step,
/// with the warm and the cold search.
fn sweep(p: &ContactPair, depth: f64, from: f64, to: f64, n: usize) -> Vec<(f64, f64, f64)> {
    let mut st = p.new_state();
    let mut warm = p.new_result();
    let mut cold = p.new_result();
    (0..=n)
        .map(|k| {
            // Plate centre at +x: the spring sits at distance 10 mm - x from
            // the rim at x_plate - 10 mm.
            let x = from + (to - from) * k as f64 / n as f64;
            let pose = Pose::translation(x, -depth, 0.0);
            for (out, mode, s) in [
                (&mut warm, SearchMode::Warm, &mut st),
                (&mut cold, SearchMode::Cold, &mut p.new_state()),
            ] {
                p.evaluate(
                    s,
                    out,
                    &pose,
                    &Velocity::ZERO,
                    &Pose::identity(),
                    &Velocity::ZERO,
                    mode,
                )
                .unwrap();
            }
            assert_eq!(
                warm.spring_force, cold.spring_force,
                "warm vs cold at x = {x}"
            );
            assert_eq!(warm.spring_penetration, cold.spring_penetration);
            assert_eq!(warm.stiffness, cold.stiffness);
            (x, warm.spring_penetration[0], warm.spring_force[0])
        })
        .collect()
}

#[test]
fn spring_force_is_continuous_across_the_rim() {
    let p = pair();
    for depth in [6e-5, 6.8e-4] {
        // The rim crosses the spring at x = 10 mm.
        let (from, to, n) = (0.009, 0.0102, 2400);
        let h = (to - from) / n as f64;
        let s = sweep(&p, depth, from, to, n);
        for w in s.windows(2) {
            let (x0, d0, f0) = w[0];
            let (_, d1, f1) = w[1];
            // Penetration is 1-Lipschitz in the motion; force k times that.
            assert!(
                (d1 - d0).abs() <= h * (1.0 + 1e-6),
                "depth {depth}: penetration jumps {d0} -> {d1} at x = {x0}"
            );
            assert!(
                (f1 - f0).abs() <= K * h * (1.0 + 1e-6),
                "depth {depth}: force jumps {f0} -> {f1} at x = {x0}"
            );
        }
        // Full depth away from the rim, a linear fade over the last `depth`
        // before it, nothing beyond.
        for &(x, d, f) in &s {
            let to_rim = 0.01 - x;
            let expect = depth.min(to_rim.max(0.0));
            assert!((d - expect).abs() < 1e-12, "x = {x}: {d} vs {expect}");
            assert!((f - K * expect).abs() < 1e-12 * K, "x = {x}: {f}");
        }
        assert_eq!(s[0].1, depth);
        assert_eq!(s.last().unwrap().2, 0.0);
    }
}

/// The wrench on the target for a pose (moment about the point `o`, fixed
/// in the world, so that a translation does not move the reference point),
/// and the analytic stiffness.
fn wrench(p: &ContactPair, pose: &Pose, o: &Vec3) -> (nalgebra::Vector6<f64>, Mat6) {
    let mut out = p.new_result();
    p.evaluate(
        &mut p.new_state(),
        &mut out,
        pose,
        &Velocity::ZERO,
        &Pose::identity(),
        &Velocity::ZERO,
        SearchMode::Cold,
    )
    .unwrap();
    let f = out.force_on_target;
    let m = out.moment_on_target + (pose.translation.vector - o).cross(&f);
    (
        nalgebra::Vector6::new(f.x, f.y, f.z, m.x, m.y, m.z),
        out.stiffness,
    )
}

#[test]
fn stiffness_near_the_rim_matches_finite_differences() {
    let p = pair();
    // Spring 0.1 mm from the rim under a 0.3 mm deep, slightly tilted plate:
    // the rim limits the penetration (fade branch).
    let base = Pose::translation(0.0099, -3e-4, 0.0002)
        * Pose::from_parts(
            nalgebra::Translation3::identity(),
            nalgebra::UnitQuaternion::from_euler_angles(0.001, 0.002, 0.003),
        );
    let o = base.translation.vector;
    let (w0, k) = wrench(&p, &base, &o);
    // Penetration ~0.1 mm (the distance to the rim), not the 0.3 mm depth.
    assert!(
        (w0[1] - K * 1e-4).abs() < 0.2 * K * 1e-4,
        "force {} N",
        w0[1]
    );
    let h = 1e-8;
    for j in 0..6 {
        let perturb = |s: f64| {
            let mut tw = nalgebra::Vector6::zeros();
            tw[j] = s;
            let dt = Vec3::new(tw[0], tw[1], tw[2]);
            let dr = nalgebra::UnitQuaternion::from_scaled_axis(Vec3::new(tw[3], tw[4], tw[5]));
            // Twist in the world frame about the target origin.
            let t = base.translation.vector + dt;
            Pose::from_parts(t.into(), dr * base.rotation)
        };
        let fd = -(wrench(&p, &perturb(h), &o).0 - wrench(&p, &perturb(-h), &o).0) / (2.0 * h);
        let col = k.column(j).into_owned();
        let scale = k.norm();
        assert!(
            (fd - col).norm() < 1e-5 * scale,
            "column {j}: analytic {col:?} vs finite differences {fd:?}"
        );
    }
}

#[test]
fn ps_ie_rotation_at_300_n_runs_to_20_deg() {
    use tkr::implants::{resolve_implant, Implant};
    use tkr::lua::frame_tests::run_test;
    use tkr::testframe::run::Method;
    use tkr::testframe::test_spec::TestSpec;
    use tkr::testframe::{FrameOptions, TestFrame};
    let imp = Arc::new(Implant::load(&resolve_implant("ps_medium").unwrap()).unwrap());
    for compliance in [false, true] {
        let frame = TestFrame::new(
            imp.clone(),
            FrameOptions {
                compliance,
                ..FrameOptions::default()
            },
        )
        .unwrap();
        let mut spec = TestSpec::ie_rotation(20f64.to_radians(), 300.0);
        spec.cycles = 1.0;
        let mut ie_max = 0f64;
        let mut ie_min = 0f64;
        let ie = tkr::testframe::test_spec::channels(&frame)
            .iter()
            .position(|c| c.name == "ie")
            .unwrap();
        let (o, _) = run_test(
            &frame,
            &spec,
            &Method::QuasiStatic { tol: 1e-6 },
            &mut |r| {
                ie_max = ie_max.max(r[ie]);
                ie_min = ie_min.min(r[ie]);
                Ok(())
            },
        )
        .unwrap();
        assert!(o.stopped.is_none(), "compliance {compliance}: {o:?}");
        assert!(
            ie_max.to_degrees() > 19.99 && ie_min.to_degrees() < -19.99,
            "IE range {} .. {} deg",
            ie_min.to_degrees(),
            ie_max.to_degrees()
        );
    }
}
