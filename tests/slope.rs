//! Tibial slope as a surgical variable: the insert is rotated about the ML
//! axis through the centre of its distal face by exactly the extra slope,
//! posterior side down, and the neutral position moves steadily with it.

use std::sync::Arc;

use tkr::implants::{resolve_implant, Implant};
use tkr::multibody::{fwd_position, CoordMode};
use tkr::testframe::run::find_neutral;
use tkr::testframe::{FrameOptions, FrameSim, TestFrame};

fn implant() -> Arc<Implant> {
    Arc::new(Implant::load(&resolve_implant("cr_condylar").unwrap()).unwrap())
}

#[test]
fn the_insert_rotates_by_the_extra_slope_about_its_cut() {
    let imp = implant();
    let flat = TestFrame::new(imp.clone(), FrameOptions::default()).unwrap();
    let sloped = TestFrame::new(
        imp.clone(),
        FrameOptions {
            slope: 4f64.to_radians(),
            ..FrameOptions::default()
        },
    )
    .unwrap();
    let pose = |f: &TestFrame| {
        let mut sim = FrameSim::new(f);
        let modes = sim.modes().clone();
        tkr::multibody::apply_modes(&f.mb, &modes, &mut sim.data);
        fwd_position(&f.mb, &mut sim.data);
        sim.data.body_pose[f.insert.index()]
    };
    let rel = pose(&flat).inverse() * pose(&sloped);
    let (axis, angle) = rel.rotation.axis_angle().unwrap();
    assert!((angle - 4f64.to_radians()).abs() < 1e-12, "{angle}");
    assert!((axis.z - 1.0).abs() < 1e-12, "about +Z: {axis:?}");
    // A posterior point of the insert goes down, an anterior one up.
    let post = rel * nalgebra::Point3::new(-0.02, 0.0, 0.0);
    let ant = rel * nalgebra::Point3::new(0.02, 0.0, 0.0);
    assert!(post.y < 0.0 && ant.y > 0.0);
    // The distal face centre stays where it was.
    let v = imp.insert.mesh.vertices();
    let y_min = v.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p.x), b.max(p.x))
        });
    let c = nalgebra::Point3::new(0.5 * (lo + hi), y_min, 0.0);
    assert!((rel * c - c).norm() < 1e-12);
    assert!(TestFrame::new(
        imp,
        FrameOptions {
            slope: f64::NAN,
            ..FrameOptions::default()
        }
    )
    .is_err());
}

#[test]
fn the_neutral_position_moves_steadily_with_slope() {
    let imp = implant();
    let neutral: Vec<f64> = [0.0, 2.0, 4.0, 6.0]
        .iter()
        .map(|d: &f64| {
            let f = TestFrame::new(
                imp.clone(),
                FrameOptions {
                    slope: d.to_radians(),
                    ..FrameOptions::default()
                },
            )
            .unwrap();
            let mut sim = FrameSim::new(&f);
            sim.set_mode(f.c.ie, CoordMode::Locked(0.0));
            find_neutral(&mut sim, 50.0, 1e-6).unwrap().0
        })
        .collect();
    let steps: Vec<f64> = neutral.windows(2).map(|w| w[1] - w[0]).collect();
    // Same sign every 2 deg, and of the size a dish of a few cm radius gives
    // (R * 2 deg is about 1.4 mm for R = 40 mm).
    assert!(
        steps.iter().all(|s| s.signum() == steps[0].signum()),
        "{neutral:?}"
    );
    assert!(
        steps.iter().all(|s| (2e-4..5e-3).contains(&s.abs())),
        "{steps:?}"
    );
}
