//! Butterworth design and zero-phase filtering (issue 8 item 2) against the
//! closed-form responses, and explicit gap handling.

use std::f64::consts::PI;

use tkr::lab::filter::{
    fill_gaps, filter_with_gaps, find_gaps, Butterworth, Gap, GapOptions, Interpolation,
};

/// Bilinear-mapped Butterworth: |H(f)|^2 = 1/(1 + (tan(pi f/fs)/tan(pi fc/fs))^(2N)).
fn closed_form_power(n: usize, fc: f64, fs: f64, f: f64) -> f64 {
    let r = (PI * f / fs).tan() / (PI * fc / fs).tan();
    1.0 / (1.0 + r.powi(2 * n as i32))
}

/// Amplitude and phase of the component at `f` of `y` over samples `range`
/// (least-squares fit of a cos + b sin).
fn fit_sinusoid(y: &[f64], fs: f64, f: f64, range: std::ops::Range<usize>) -> (f64, f64) {
    let (mut cc, mut ss, mut cs, mut yc, mut ys) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for i in range {
        let w = 2.0 * PI * f * i as f64 / fs;
        let (c, s) = (w.cos(), w.sin());
        cc += c * c;
        ss += s * s;
        cs += c * s;
        yc += y[i] * c;
        ys += y[i] * s;
    }
    let det = cc * ss - cs * cs;
    let a = (yc * ss - ys * cs) / det;
    let b = (ys * cc - yc * cs) / det;
    // y = A sin(w + phi) = A (sin w cos phi + cos w sin phi): a = A sin phi, b = A cos phi.
    ((a * a + b * b).sqrt(), a.atan2(b))
}

#[test]
fn digital_magnitude_matches_the_bilinear_mapped_prototype() {
    for n in 1..=7 {
        for (fc, fs) in [(10.0, 100.0), (6.0, 1000.0), (30.0, 100.0)] {
            let bw = Butterworth::lowpass(n, fc, fs).unwrap();
            assert_eq!(bw.sections().len(), n.div_ceil(2));
            for f in [0.0, 0.3 * fc, 0.8 * fc, fc, 1.3 * fc, 2.0 * fc, 0.45 * fs] {
                let got = bw.magnitude(f).powi(2);
                let want = closed_form_power(n, fc, fs, f);
                assert!(
                    (got - want).abs() <= 1e-10 * want.max(1e-30) + 1e-15,
                    "N={n} fc={fc} fs={fs} f={f}: {got} vs {want}"
                );
            }
            // -3 dB at the cutoff for one pass.
            assert!((bw.magnitude(fc) - 0.5f64.sqrt()).abs() < 1e-12);
        }
    }
}

#[test]
fn filtfilt_gain_is_h_squared_with_zero_phase() {
    let bw = Butterworth::lab_default();
    let fs = 100.0;
    let n = 3000;
    for f in [2.0, 5.0, 10.0, 14.0, 20.0] {
        let phase = 0.7;
        let x: Vec<f64> = (0..n)
            .map(|i| (2.0 * PI * f * i as f64 / fs + phase).sin())
            .collect();
        let y = bw.filtfilt(&x).unwrap();
        let (amp, ph) = fit_sinusoid(&y, fs, f, 500..2500);
        let want = closed_form_power(4, 10.0, fs, f);
        assert!(
            (amp - want).abs() < 1e-6,
            "f={f}: gain {amp} vs |H|^2 {want}"
        );
        assert!(
            (ph - phase).abs() < 1e-6,
            "f={f}: phase {ph} vs {phase} (zero phase)"
        );
        if f == 10.0 {
            // -6 dB at the cutoff for the forward-backward filter.
            assert!((20.0 * amp.log10() + 6.0206).abs() < 1e-3, "{amp}");
        }
    }
    // The same fit sees the lag of one causal pass, so it can detect a lag.
    let x: Vec<f64> = (0..n)
        .map(|i| (2.0 * PI * 5.0 * i as f64 / fs).sin())
        .collect();
    let (_, ph) = fit_sinusoid(&bw.filter(&x), fs, 5.0, 500..2500);
    let want = bw.response(5.0).arg();
    assert!(
        (ph - want).abs() < 1e-6 && want < -0.5,
        "causal phase {ph} vs {want}"
    );
}

#[test]
fn filtfilt_keeps_a_peak_in_place_and_constants_at_the_edges() {
    let bw = Butterworth::lab_default();
    // Asymmetric in position (peak at sample 37 of 200): a lag would move it.
    let x: Vec<f64> = (0..200)
        .map(|i| (-((i as f64 - 37.0) / 6.0).powi(2)).exp())
        .collect();
    let y = bw.filtfilt(&x).unwrap();
    let peak = (0..y.len()).max_by(|&a, &b| y[a].total_cmp(&y[b])).unwrap();
    assert_eq!(peak, 37);
    // Symmetric around the peak to rounding (zero phase).
    for k in 1..20 {
        assert!((y[37 - k] - y[37 + k]).abs() < 1e-3, "k={k}");
    }
    for len in [2, 5, 16, 200] {
        let c = vec![3.7; len];
        for v in bw.filtfilt(&c).unwrap() {
            assert!((v - 3.7).abs() < 1e-12, "len {len}: {v}");
        }
    }
}

#[test]
fn bad_design_parameters_are_errors() {
    assert!(Butterworth::lowpass(0, 10.0, 100.0).is_err());
    assert!(Butterworth::lowpass(4, 50.0, 100.0).is_err());
    assert!(Butterworth::lowpass(4, -1.0, 100.0).is_err());
    assert!(Butterworth::lowpass(4, 10.0, f64::NAN).is_err());
    let e = Butterworth::lab_default()
        .filtfilt(&[1.0, f64::NAN, 2.0])
        .unwrap_err();
    assert!(e.to_string().contains("sample 1"), "{e}");
}

#[test]
fn gaps_are_found_reported_and_filled_exactly_on_polynomials() {
    let nan = f64::NAN;
    let x = [nan, 1.0, 2.0, nan, nan, 5.0, 6.0, nan];
    assert_eq!(
        find_gaps(&x),
        vec![
            Gap { start: 0, len: 1 },
            Gap { start: 3, len: 2 },
            Gap { start: 7, len: 1 }
        ]
    );
    // Linear fill reproduces a line; end gaps stay missing.
    let (y, r) = fill_gaps(&x, 5, Interpolation::Linear);
    assert_eq!(y[3], 3.0);
    assert_eq!(y[4], 4.0);
    assert!(y[0].is_nan() && y[7].is_nan());
    assert_eq!(
        r.iter().map(|g| g.filled).collect::<Vec<_>>(),
        vec![false, true, false]
    );
    // Cubic fill reproduces a cubic.
    let p = |t: f64| 0.5 * t * t * t - 2.0 * t * t + t - 3.0;
    let mut c: Vec<f64> = (0..12).map(|i| p(i as f64)).collect();
    for v in &mut c[4..7] {
        *v = nan;
    }
    let (y, _) = fill_gaps(&c, 3, Interpolation::Cubic);
    for (i, yi) in y.iter().enumerate().take(7).skip(4) {
        assert!(
            (yi - p(i as f64)).abs() < 1e-9,
            "{i}: {} vs {}",
            yi,
            p(i as f64)
        );
    }
    // Too long for the limit: reported, left missing.
    let (y, r) = fill_gaps(&c, 2, Interpolation::Cubic);
    assert!(!r[0].filled && y[4..7].iter().all(|v| v.is_nan()));
}

#[test]
fn filter_with_gaps_never_zeroes_a_gap() {
    let bw = Butterworth::lab_default();
    let mut x = vec![2.5; 100];
    for v in &mut x[40..70] {
        *v = f64::NAN;
    }
    x[10] = f64::NAN;
    let (y, r) = filter_with_gaps(&bw, &x, GapOptions::default()).unwrap();
    assert_eq!(r.len(), 2);
    assert!(r[0].filled && !r[1].filled);
    for (i, v) in y.iter().enumerate() {
        if (40..70).contains(&i) {
            assert!(v.is_nan(), "sample {i} should stay missing");
        } else {
            assert!((v - 2.5).abs() < 1e-12, "sample {i}: {v}");
        }
    }
}
