//! Replay of measured kinematics on the simulated implant (issue 8): the
//! first-frame seat equals the library's independent press solver, pure
//! flexion replays as the implant's own flexion about its axis, and a tibial
//! drawer moves the femur the opposite way by the same amount.

use std::path::Path;

use tkr::contact::press::{femur_pose, press};
use tkr::implants::Implant;
use tkr::lab::jcs::TibiofemoralAngles;
use tkr::lab::replay::{femoral_pose, replay};

fn coords(flexion_deg: f64, anterior: f64) -> TibiofemoralAngles {
    TibiofemoralAngles {
        flexion: flexion_deg.to_radians(),
        adduction: 0.0,
        internal_rotation: 0.0,
        lateral: 0.0,
        anterior,
        superior: -0.032,
    }
}

#[test]
fn replay_seats_like_press_and_follows_flexion_and_drawer() {
    let imp = Implant::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("models/implants/grand_challenge_dm.toml"),
    )
    .unwrap();
    let pair = &imp.tibiofemoral;
    let axis = imp.flexion_axis;
    let load = 700.0;
    let kin: Vec<(f64, TibiofemoralAngles)> = (0..5)
        .map(|i| (0.1 * i as f64, coords(5.0 * i as f64, 0.0)))
        .chain(std::iter::once((0.5, coords(0.0, 0.002))))
        .collect();
    let r = replay(pair, &axis, &kin, load).unwrap();
    assert_eq!(r.frames.len(), 6);
    // Seat at frame 0 = press at 0 deg (an independent Newton/bisection solver).
    let seated = press(pair, &axis, 0.0, load).unwrap();
    let y0 = r.si_offset + 0.032; // the femoral origin sits 32 mm above the tibial one
    assert!(
        (seated.y - y0).abs() < 1e-7,
        "press {} vs replay {}",
        seated.y,
        y0
    );
    assert!(
        (r.frames[0].force.y - load).abs() < 1e-3 * load,
        "{:?}",
        r.frames[0].force
    );
    // Pure flexion: the implant's own flexion about its axis at the same height.
    for f in 0..5 {
        let want = femur_pose(&axis, (5.0 * f as f64).to_radians(), y0);
        let got = r.frames[f].femur;
        assert!(got.rotation.angle_to(&want.rotation) < 1e-12, "frame {f}");
        assert!(
            (got.translation.vector - want.translation.vector).norm() < 1e-12,
            "frame {f}"
        );
        assert!(r.frames[f].force.y > 0.0);
    }
    // Anterior tibial drawer of 2 mm at 0 deg: the femur 2 mm posterior.
    let d = r.frames[5].femur.translation.vector - r.frames[0].femur.translation.vector;
    assert!(
        (d.x + 0.002).abs() < 1e-12 && d.y.abs() < 1e-12 && d.z.abs() < 1e-12,
        "{d:?}"
    );
    // The pose routine itself: zero coordinates = the axis point at the origin.
    let p = femoral_pose(&coords(0.0, 0.0), &axis.0, 0.0);
    assert!((p.translation.vector.y - 0.032).abs() < 1e-15);
    // An untracked first frame cannot seat.
    let mut bad = kin.clone();
    bad[0].1.flexion = f64::NAN;
    assert!(replay(pair, &axis, &bad, load).is_err());
    assert!(replay(pair, &axis, &kin, -1.0).is_err());
}
