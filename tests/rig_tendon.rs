//! The rig's tendon law (`ForceLaw::Linear`, webbing): closed form, zero
//! when slack, energy derivative, stiffness, bad parameters; and the
//! patellar tendon of a solved rig pose.

use tkr::ligament::{Element, ForceLaw};
use tkr::math::{Pose, Pt3, Vec3};
use tkr::rig::model::WEBBING_STIFFNESS_PER_LAYER;

#[test]
fn linear_law_closed_form_and_slack() {
    let k = 2.0 * WEBBING_STIFFNESS_PER_LAYER;
    // 17.8 kg/mm per layer, doubled: 349 236 N/m.
    assert!((k - 349_236.0).abs() < 1e-6, "{k}");
    let law = ForceLaw::Linear { stiffness: k };
    let l0 = 0.0515;
    for i in -20..=20 {
        let d = i as f64 * 1e-4;
        let l = l0 + d;
        let f = law.tension(l, l0, 0.3);
        if d <= 0.0 {
            assert_eq!(f, 0.0, "slack at {d}");
            assert_eq!(law.stiffness(l, l0), 0.0);
            assert_eq!(law.energy(l, l0), 0.0);
        } else {
            assert!(
                (f - k * d).abs() < 1e-9 * k * d.max(1e-9),
                "{f} vs {}",
                k * d
            );
            assert_eq!(law.stiffness(l, l0), k);
            // dE/dl = f (central difference).
            let h = 1e-7;
            let de = (law.energy(l + h, l0) - law.energy(l - h, l0)) / (2.0 * h);
            assert!((de - f).abs() < 1e-5 * f.max(1.0), "{de} vs {f}");
            assert!((law.energy(l, l0) - 0.5 * k * d * d).abs() < 1e-12);
        }
    }
    assert_eq!(law.scaled(0.5), ForceLaw::Linear { stiffness: 0.5 * k });
}

#[test]
fn linear_law_rejects_bad_stiffness() {
    for k in [-1.0, 0.0, f64::NAN] {
        let e = ForceLaw::Linear { stiffness: k }
            .validate("tendon")
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("stiffness"), "{e}");
        let e = Element::new(
            "patellar_tendon",
            "pt",
            Pt3::origin(),
            Pt3::new(0.0, -0.05, 0.0),
            ForceLaw::Linear { stiffness: k },
            0.05,
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("stiffness"), "{e}");
    }
}

#[test]
fn element_force_points_along_the_tendon() {
    let k = 349_236.0;
    let e = Element::new(
        "patellar_tendon",
        "pt",
        Pt3::origin(),
        Pt3::origin(),
        ForceLaw::Linear { stiffness: k },
        0.05,
    )
    .unwrap();
    let a = Pose::identity();
    let b = Pose::translation(0.01, -0.0505, 0.0);
    let st = e.calc_state(&a, &b, &Default::default(), &Default::default());
    let l = (0.01f64.powi(2) + 0.0505f64.powi(2)).sqrt();
    assert!((st.tension - k * (l - 0.05)).abs() < 1e-9);
    let u = Vec3::new(0.01, -0.0505, 0.0) / l;
    assert!((st.force_a - st.tension * u).norm() < 1e-9);
    // Slack: shorter than l0, no force.
    let b = Pose::translation(0.0, -0.049, 0.0);
    let st = e.calc_state(&a, &b, &Default::default(), &Default::default());
    assert_eq!(st.tension, 0.0);
    assert_eq!(st.force_a, Vec3::zeros());
}
