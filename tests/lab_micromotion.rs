//! Three-sensor micromotion (issue 8 item 6, MODEL_SPEC 5): readings made
//! from a known synthetic rigid motion by an independent numerical
//! line-plane intersection are inverted back to the motion, and the per-plane
//! micromotion from the peak-quadriceps baseline matches the truth.

use tkr::lab::micromotion::{micromotion, CutPlane, SensorSetup, ThreeDof};
use tkr::math::{Pose, Pt3, Vec3};

fn setup() -> SensorSetup {
    SensorSetup::new(
        [
            Pt3::new(0.03, 0.0, 0.03),
            Pt3::new(0.03, 0.0, -0.03),
            Pt3::new(-0.035, 0.01, 0.0),
        ],
        // Two SI sensors and one tilted, to exercise the general geometry.
        [Vec3::y(), Vec3::y(), Vec3::new(0.2, 1.0, 0.1)],
    )
    .unwrap()
}

/// Reading of one sensor for a component pose, by bisection on the sensor
/// line for the point that lies on the moved wing plane (the wing is the
/// plane through c normal to a in component coordinates).
fn reading_by_bisection(c: Pt3, a: Vec3, pose: &Pose) -> f64 {
    let a = a.normalize();
    let inv = pose.inverse();
    let g = |l: f64| (inv * (c + a * l) - c).dot(&a);
    let (mut lo, mut hi) = (-1e-2, 1e-2);
    assert!(g(lo) * g(hi) < 0.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if g(lo) * g(mid) <= 0.0 {
            hi = mid
        } else {
            lo = mid
        }
    }
    0.5 * (lo + hi)
}

fn truth(f: usize) -> ThreeDof {
    let t = f as f64 / 100.0;
    ThreeDof {
        ty: 80e-6 * (6.0 * t).sin() - 20e-6,
        vv: 2e-3 * (4.0 * t).cos(),
        fe: -3e-3 * (5.0 * t + 0.3).sin(),
    }
}

#[test]
fn readings_invert_to_the_known_motion() {
    let s = setup();
    for f in [0, 13, 50, 99] {
        let d = truth(f);
        let pose = d.pose();
        let r: [f64; 3] =
            std::array::from_fn(|k| reading_by_bisection(s.contacts[k], s.axes[k], &pose));
        // The model's own forward readings agree with the independent ones.
        let m = s.readings(&d);
        for k in 0..3 {
            assert!(
                (m[k] - r[k]).abs() < 1e-15,
                "sensor {k}: {} vs {}",
                m[k],
                r[k]
            );
        }
        let got = s.reconstruct(r).unwrap();
        assert!((got.ty - d.ty).abs() < 1e-13, "{got:?} vs {d:?}");
        assert!(
            (got.vv - d.vv).abs() < 1e-11 && (got.fe - d.fe).abs() < 1e-11,
            "{got:?} vs {d:?}"
        );
    }
}

#[test]
fn micromotion_per_plane_from_the_peak_quadriceps_baseline() {
    let s = setup();
    let frames = 100;
    let readings: Vec<[f64; 3]> = (0..frames)
        .map(|f| {
            let pose = truth(f).pose();
            std::array::from_fn(|k| reading_by_bisection(s.contacts[k], s.axes[k], &pose))
        })
        .collect();
    let peak = 37;
    let quad: Vec<f64> = (0..frames)
        .map(|f| 500.0 - (f as f64 - peak as f64).powi(2))
        .collect();
    let planes = vec![
        CutPlane {
            name: "anterior".into(),
            points: (0..6)
                .map(|i| Pt3::new(0.025, 0.01 + 0.004 * i as f64, -0.01 + 0.004 * i as f64))
                .collect(),
        },
        CutPlane {
            name: "distal".into(),
            points: (0..8)
                .map(|i| Pt3::new(-0.02 + 0.005 * i as f64, -0.005, 0.02 - 0.005 * i as f64))
                .collect(),
        },
    ];
    let m = micromotion(&s, &planes, &readings, &quad).unwrap();
    assert_eq!(m.baseline_frame, peak);
    let base = truth(peak).pose();
    let mut want_max = [(0.0f64, 0usize); 2];
    for f in 0..frames {
        let t = truth(f).pose();
        for (k, pl) in planes.iter().enumerate() {
            let want = pl
                .points
                .iter()
                .map(|p| (t * p - base * p).norm())
                .fold(0.0, f64::max);
            assert!(
                (m.per_frame[f][k] - want).abs() < 1e-12,
                "frame {f} plane {k}"
            );
            if want > want_max[k].0 {
                want_max[k] = (want, f);
            }
        }
    }
    assert_eq!(m.per_frame[peak], vec![0.0, 0.0]);
    for (got, want) in m.trial_max.iter().zip(&want_max) {
        assert!((got.0 - want.0).abs() < 1e-12);
        assert_eq!(got.1, want.1);
        // Magnitudes of the synthetic motion: tens of um, not zero.
        assert!(got.0 > 20e-6 && got.0 < 500e-6, "{:?}", got);
    }
}

#[test]
fn bad_layouts_and_inputs_are_errors() {
    // All contacts in the sagittal plane (z = 0) with SI axes: VV is not observed.
    let e = SensorSetup::new(
        [
            Pt3::new(0.03, 0.0, 0.0),
            Pt3::new(-0.03, 0.0, 0.0),
            Pt3::new(0.0, 0.01, 0.0),
        ],
        [Vec3::y(); 3],
    )
    .unwrap_err();
    assert!(e.to_string().contains("layout"), "{e}");
    assert!(SensorSetup::new([Pt3::origin(); 3], [Vec3::zeros(); 3]).is_err());
    let s = setup();
    assert!(s.reconstruct([f64::NAN, 0.0, 0.0]).is_err());
    let planes = vec![CutPlane {
        name: "p".into(),
        points: vec![],
    }];
    assert!(micromotion(&s, &planes, &[[0.0; 3]], &[1.0]).is_err());
    let planes = vec![CutPlane {
        name: "p".into(),
        points: vec![Pt3::origin()],
    }];
    assert!(micromotion(&s, &planes, &[[0.0; 3]], &[]).is_err());
}
