//! Contact on the implant models: the real Grand Challenge pair resting under
//! load, the analytic contact stiffness against finite differences, and the
//! PS model's symmetric seat.

use tkr::contact::press::{press, press_free_vv};
use tkr::contact::SearchMode;
use tkr::implants::{resolve_implant, Implant};
use tkr::math::{rot_x, rot_y, rot_z, Pose, Velocity};

fn load(name: &str) -> Implant {
    Implant::load(&resolve_implant(name).unwrap()).unwrap()
}

#[test]
fn real_grand_challenge_femur_rests_on_both_condyles_in_force_balance() {
    let imp = load("grand_challenge_dm");
    let w = 700.0;
    let (seat, vv) = press_free_vv(&imp.tibiofemoral, &imp.flexion_axis, 0.0, w).unwrap();
    let c = &seat.contact;
    // Force balance: contact carries the load, no VV moment about the load point;
    // the insert's reaction is equal and opposite.
    assert!(
        (c.force_on_target.y - w).abs() < 1e-6 * w,
        "{}",
        c.force_on_target.y
    );
    assert!(
        c.moment_on_target.x.abs() < 1e-5 * w,
        "{}",
        c.moment_on_target.x
    );
    assert_eq!(c.force_on_base, -c.force_on_target);
    let sum: f64 = c.regions.iter().map(|r| r.force.y).sum();
    assert!((sum - c.force_on_target.y).abs() < 1e-9 * w);
    for r in &c.regions {
        assert!(r.engaged > 10, "{} engaged on {}", r.engaged, r.name);
        assert!(r.normal_force > 0.2 * w, "{}: {} N", r.name, r.normal_force);
    }
    assert!(vv.abs() < 0.1, "VV {vv} rad");
    // Medial condyle centre of pressure medial (z < 0), lateral lateral.
    assert!(c.regions[0].centre_of_pressure.z < -0.01 && c.regions[1].centre_of_pressure.z > 0.01);
}

#[test]
fn ps_seat_is_symmetric_and_contact_stiffness_matches_finite_differences() {
    let imp = load("ps_medium");
    let pair = &imp.tibiofemoral;
    let seat = press(pair, &imp.flexion_axis, 0.0, 700.0).unwrap();
    let c = &seat.contact;
    let (m, l) = (&c.regions[0], &c.regions[1]);
    assert!(m.engaged > 10 && l.engaged > 10);
    assert!(
        (m.normal_force - l.normal_force).abs() < 0.05 * 700.0,
        "{} vs {}",
        m.normal_force,
        l.normal_force
    );
    assert_eq!(c.regions[2].engaged, 0, "spine clear of the femur at 0 deg");

    // Central differences of the wrench on the femur over a twist about its
    // origin (world frame) against K = -dW/dq.
    let wrench = |pose: &Pose| {
        let mut st = pair.new_state();
        let mut out = pair.new_result();
        pair.evaluate(
            &mut st,
            &mut out,
            pose,
            &Velocity::ZERO,
            &Pose::identity(),
            &Velocity::ZERO,
            SearchMode::Cold,
        )
        .unwrap();
        nalgebra::Vector6::new(
            out.force_on_target.x,
            out.force_on_target.y,
            out.force_on_target.z,
            out.moment_on_target.x,
            out.moment_on_target.y,
            out.moment_on_target.z,
        )
    };
    let o = seat.pose.translation.vector;
    let perturb = |j: usize, h: f64| -> Pose {
        if j < 3 {
            let mut t = nalgebra::Vector3::zeros();
            t[j] = h;
            Pose::translation(t.x, t.y, t.z) * seat.pose
        } else {
            let r = [rot_x, rot_y, rot_z][j - 3](h);
            Pose::from_parts(nalgebra::Translation3::from(o - r * o), r) * seat.pose
        }
    };
    let k = &c.stiffness;
    for j in [1, 3, 5] {
        let h = if j < 3 { 2e-8 } else { 2e-7 };
        let fd = -(wrench(&perturb(j, h)) - wrench(&perturb(j, -h))) / (2.0 * h);
        let col = k.column(j).into_owned();
        let err = (fd - col).norm() / col.norm();
        assert!(
            err < 0.03,
            "column {j}: analytic {col:?} vs finite differences {fd:?} (error {err})"
        );
    }
}

/// The seating press (first touch by rays, then doubling steps and Newton)
/// finds the seat that plain bisection of the load curve finds: an
/// independent root finder on the same contact, with cold searches.
#[test]
fn seating_press_matches_bisection_of_the_load_curve() {
    use tkr::contact::press::femur_pose;
    for (name, load_n) in [("ps_medium", 300.0), ("cr_condylar", 712.0)] {
        let imp = load(name);
        let pair = &imp.tibiofemoral;
        for deg in [0.0f64, 30.0, 60.0, 90.0] {
            let flex = deg.to_radians();
            let seat = press(pair, &imp.flexion_axis, flex, load_n).unwrap();
            // Bisection on F_y(y) - W with a cold search at every point.
            let mut state = pair.new_state();
            let mut out = pair.new_result();
            let mut force = |y: f64| {
                pair.evaluate(
                    &mut state,
                    &mut out,
                    &femur_pose(&imp.flexion_axis, flex, y),
                    &Velocity::ZERO,
                    &Pose::identity(),
                    &Velocity::ZERO,
                    SearchMode::Cold,
                )
                .unwrap();
                out.force_on_target.y - load_n
            };
            // From 0.5 mm below the seat (inside the foundation's 1 mm range,
            // where the force grows with depth) to 5 mm above it.
            let (mut lo, mut hi) = (seat.y - 5e-4, seat.y + 5e-3);
            assert!(force(lo) > 0.0 && force(hi) < 0.0, "{name} {deg}: bracket");
            while hi - lo > 1e-11 {
                let mid = 0.5 * (lo + hi);
                if force(mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            assert!(
                (seat.y - 0.5 * (lo + hi)).abs() < 1e-8,
                "{name} at {deg} deg: press {} m, bisection {} m ({} iterations)",
                seat.y,
                0.5 * (lo + hi),
                seat.iterations
            );
            assert!(seat.iterations <= 12, "{name} {deg}: {}", seat.iterations);
        }
    }
}
