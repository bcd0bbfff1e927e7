//! Laxity analysis on synthetic drawer curves with known answers: the
//! spline reproduces cubics exactly between knots' conditions, the laxities
//! match the analytic inverse of a known force-displacement law, and a
//! threshold that is never reached is reported with its reason.

use tkr::testframe::laxity::{laxity, CubicSpline, Laxity};

#[test]
fn the_natural_spline_interpolates_and_converges() {
    // Linear data: the natural spline is the line itself.
    let t: Vec<f64> = (0..11).map(|i| i as f64 * 0.1).collect();
    let y: Vec<f64> = t.iter().map(|v| 3.0 * v - 1.0).collect();
    let s = CubicSpline::new(&t, &y).unwrap();
    for k in 0..=100 {
        let x = k as f64 * 0.01;
        assert!((s.eval(x) - (3.0 * x - 1.0)).abs() < 1e-12);
    }
    // A smooth curve: error falls about 16x per halving (fourth order inside).
    let err = |n: usize| {
        let t: Vec<f64> = (0..=n).map(|i| i as f64 / n as f64).collect();
        let y: Vec<f64> = t.iter().map(|v| (2.0 * v).sin()).collect();
        let s = CubicSpline::new(&t, &y).unwrap();
        (0..=400)
            .map(|k| 0.25 + 0.5 * k as f64 / 400.0)
            .map(|x| (s.eval(x) - (2.0 * x).sin()).abs())
            .fold(0.0, f64::max)
    };
    let (e1, e2) = (err(20), err(40));
    assert!(e2 < e1 / 8.0, "{e1} {e2}");
    assert!(CubicSpline::new(&[0.0, 0.0], &[1.0, 2.0]).is_err());
    assert!(CubicSpline::new(&[0.0, 1.0], &[1.0, f64::NAN]).is_err());
}

/// A drawer cycle x(t) = A sin(w t) with F = k (x - x0) + c (x - x0)^3:
/// the displacement at F = +-70 N and 0 N solves the law exactly.
#[test]
fn laxities_match_the_inverse_of_a_known_law() {
    let (a, w, k, c, x0) = (0.008, std::f64::consts::PI / 4.0, 12_000.0, 2.0e8, 0.0007);
    let law = |x: f64| k * (x - x0) + c * (x - x0).powi(3);
    let invert = |f: f64| {
        let (mut lo, mut hi) = (-0.05, 0.05);
        for _ in 0..200 {
            let mid = 0.5 * (lo + hi);
            if law(mid) < f {
                lo = mid
            } else {
                hi = mid
            }
        }
        0.5 * (lo + hi)
    };
    let t: Vec<f64> = (0..=320).map(|i| i as f64 * 0.025).collect();
    let x: Vec<f64> = t.iter().map(|v| a * (w * v).sin()).collect();
    let f: Vec<f64> = x.iter().map(|&v| law(v)).collect();
    let r = laxity(&t, &x, &f, 70.0, None).unwrap();
    let ant = r.anterior.value().unwrap();
    let post = r.posterior.value().unwrap();
    let neu = r.neutral.value().unwrap();
    assert!(
        (ant - invert(70.0)).abs() < 2e-6,
        "{ant} vs {}",
        invert(70.0)
    );
    assert!(
        (post - invert(-70.0)).abs() < 2e-6,
        "{post} vs {}",
        invert(-70.0)
    );
    assert!((neu - x0).abs() < 2e-6, "{neu}");
    assert!(ant > neu && neu > post);
    // The threshold is a parameter.
    let r30 = laxity(&t, &x, &f, 30.0, None).unwrap();
    assert!((r30.anterior.value().unwrap() - invert(30.0)).abs() < 2e-6);
}

#[test]
fn a_threshold_not_reached_is_reported_with_its_reason() {
    let t: Vec<f64> = (0..=100).map(|i| i as f64 * 0.1).collect();
    // Saturates at 50 N: the insert's edge.
    let x: Vec<f64> = t.iter().map(|v| 0.001 * v).collect();
    let f: Vec<f64> = t.iter().map(|v| 50.0 * (v / 2.0).tanh()).collect();
    let r = laxity(&t, &x, &f, 70.0, None).unwrap();
    match &r.anterior {
        Laxity::NotReached(why) => assert!(why.contains("edge") && why.contains("50"), "{why}"),
        other => panic!("{other:?}"),
    }
    let r = laxity(&t, &x, &f, 70.0, Some("no equilibrium at t = 9.9 s")).unwrap();
    match &r.anterior {
        Laxity::NotReached(why) => assert!(why.contains("no equilibrium"), "{why}"),
        other => panic!("{other:?}"),
    }
    assert!(matches!(r.posterior, Laxity::NotReached(_)));
    assert!(laxity(&t, &x, &f, -1.0, None).is_err());
}
