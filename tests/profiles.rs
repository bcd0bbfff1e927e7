//! Time profiles: analytic derivatives against central finite differences,
//! the cycle's shape and smoothness, hand-computed values, and bad input.

use std::f64::consts::PI;
use std::path::PathBuf;

use tkr::protocol::profile::Profile;

fn variants() -> Vec<(&'static str, Profile)> {
    vec![
        ("constant", Profile::Constant(300.0)),
        (
            "polynomial",
            Profile::Polynomial(vec![50.0, 12.0, -3.0, 0.25, -0.01]),
        ),
        (
            "fourier",
            Profile::Fourier {
                offset: 150.0,
                slope: 2.0,
                period: 8.0,
                a: vec![30.0, -10.0, 4.0],
                b: vec![-20.0, 5.0, 1.5],
            },
        ),
        (
            "table",
            Profile::Table {
                t: vec![0.0, 1.0, 2.5, 4.0],
                v: vec![0.0, 100.0, 40.0, 300.0],
            },
        ),
        ("cycle symmetric", Profile::cycle(-0.005, 0.005, 0.125, 3.0)),
        (
            "cycle asymmetric",
            Profile::cycle(-0.003, 0.008, 0.125, 2.5),
        ),
        (
            "cycle long ramp",
            Profile::Cycle {
                lo: -0.3,
                hi: 0.35,
                freq: 0.125,
                cycles: 1.0,
                ramp: 4.0,
            },
        ),
        ("ramp", Profile::Ramp { rate: 3.4e-3 }),
    ]
}

/// Central differences of (v, v') at t against the analytic (v', v'').
fn check_derivatives(name: &str, p: &Profile, t: f64) {
    let h = 1e-5;
    let (v, d1, d2) = p.eval(t);
    let (vp, d1p, _) = p.eval(t + h);
    let (vm, d1m, _) = p.eval(t - h);
    let fd1 = (vp - vm) / (2.0 * h);
    let fd2 = (d1p - d1m) / (2.0 * h);
    let fd2v = (vp - 2.0 * v + vm) / (h * h);
    let scale = 1.0 + v.abs() + d1.abs() + d2.abs();
    assert!(
        (fd1 - d1).abs() <= 1e-6 * scale,
        "{name} at t = {t}: v' = {d1}, finite difference {fd1}"
    );
    assert!(
        (fd2 - d2).abs() <= 1e-5 * scale,
        "{name} at t = {t}: v'' = {d2}, finite difference of v' {fd2}"
    );
    assert!(
        (fd2v - d2).abs() <= 2e-3 * scale,
        "{name} at t = {t}: v'' = {d2}, second difference of v {fd2v}"
    );
}

#[test]
fn derivatives_match_finite_differences_for_every_variant() {
    for (name, p) in variants() {
        p.validate(name).unwrap();
        let end = p.duration().unwrap_or(10.0);
        for i in 0..400 {
            // Avoid the table knots (kinks) by an irrational offset.
            let t = 0.0137 + (end + 1.0) * i as f64 / 400.0 * 0.999;
            if name == "table" && [1.0, 2.5, 4.0].iter().any(|k| (t - k).abs() < 1e-3) {
                continue;
            }
            check_derivatives(name, &p, t);
        }
    }
}

#[test]
fn cycle_starts_at_rest_reaches_both_limits_and_returns() {
    for (lo, hi) in [(-0.005, 0.005), (-0.003, 0.008), (-0.008, 0.002)] {
        let p = Profile::cycle(lo, hi, 0.125, 3.0);
        p.validate("cycle").unwrap();
        assert_eq!(p.eval(0.0), (0.0, 0.0, 0.0));
        let (v, d1, d2) = p.eval(1e-6);
        assert!(v.abs() < 1e-12 && d1.abs() < 1e-9 && d2.abs() < 1e-3);
        let end = p.duration().unwrap();
        assert!((end - (2.0 * 2.0 + 24.0)).abs() < 1e-12, "duration {end}");
        let (mut vmax, mut vmin) = (f64::NEG_INFINITY, f64::INFINITY);
        let n = 200_000;
        for i in 0..=n {
            let v = p.eval(end * i as f64 / n as f64).0;
            vmax = vmax.max(v);
            vmin = vmin.min(v);
        }
        assert!((vmax - hi).abs() < 1e-9 * hi, "max {vmax} vs hi {hi}");
        assert!((vmin - lo).abs() < 1e-9 * -lo, "min {vmin} vs lo {lo}");
        // Half-waves: the first peak after the ramp is `hi`, half a period
        // later `lo`, and the zero crossing is a quarter period in between.
        assert!((p.eval(2.0).0 - hi).abs() < 1e-15);
        assert!((p.eval(6.0).0 - lo).abs() < 1e-15);
        assert!(p.eval(4.0).0.abs() < 1e-15);
        // First motion is towards `hi` (anterior first), monotone ramp.
        let mut prev = 0.0;
        for i in 1..=1000 {
            let v = p.eval(2.0 * i as f64 / 1000.0).0;
            assert!(v >= prev, "ramp not monotone at step {i}");
            prev = v;
        }
        // Back at rest and held afterwards.
        assert_eq!(p.eval(end), (0.0, 0.0, 0.0));
        assert_eq!(p.eval(end + 5.0), (0.0, 0.0, 0.0));
    }
}

#[test]
fn cycle_is_c2_at_every_junction() {
    for p in [
        Profile::cycle(-0.003, 0.008, 0.125, 2.5),
        Profile::cycle(-0.005, 0.005, 0.125, 3.0),
        Profile::Cycle {
            lo: -0.3,
            hi: 0.35,
            freq: 0.125,
            cycles: 1.0,
            ramp: 4.0,
        },
    ] {
        let Profile::Cycle {
            freq, cycles, ramp, ..
        } = p
        else {
            unreachable!()
        };
        let junctions = [0.0, ramp, ramp + cycles / freq, 2.0 * ramp + cycles / freq];
        for tj in junctions {
            let e = 1e-9;
            let (a, b) = (p.eval(tj - e), p.eval(tj + e));
            let scale = 1.0 + a.2.abs();
            assert!((a.0 - b.0).abs() < 1e-9, "value jumps at {tj}: {a:?} {b:?}");
            assert!(
                (a.1 - b.1).abs() < 1e-8,
                "velocity jumps at {tj}: {a:?} {b:?}"
            );
            assert!(
                (a.2 - b.2).abs() < 1e-5 * scale,
                "acceleration jumps at {tj}: {a:?} {b:?}"
            );
        }
    }
}

#[test]
fn fourier_matches_a_hand_computed_value() {
    let p = Profile::Fourier {
        offset: 100.0,
        slope: 5.0,
        period: 8.0,
        a: vec![10.0, 2.0],
        b: vec![-4.0, 1.0],
    };
    // t = 1 s, w = pi/4: cos(pi/4) = sin(pi/4) = sqrt(2)/2, cos(pi/2) = 0, sin(pi/2) = 1.
    let r = 0.5f64.sqrt();
    let w = PI / 4.0;
    let v = 100.0 + 5.0 + 10.0 * r - 4.0 * r + 1.0;
    let d1 = 5.0 + w * (-10.0 * r - 4.0 * r) + 2.0 * w * (-2.0);
    let d2 = -w * w * (10.0 * r - 4.0 * r) - 4.0 * w * w * 1.0;
    let (pv, pd1, pd2) = p.eval(1.0);
    assert!((pv - v).abs() < 1e-12, "{pv} vs {v}");
    assert!((pd1 - d1).abs() < 1e-12, "{pd1} vs {d1}");
    assert!((pd2 - d2).abs() < 1e-12, "{pd2} vs {d2}");
}

#[test]
fn polynomial_and_ramp_values() {
    let p = Profile::Polynomial(vec![1.0, 2.0, 3.0]);
    assert_eq!(p.eval(2.0), (17.0, 14.0, 6.0));
    let r = Profile::Ramp { rate: 3.4e-3 };
    assert_eq!(r.eval(2.0), (6.8e-3, 3.4e-3, 0.0));
    assert_eq!(r.eval(-1.0), (0.0, 0.0, 0.0));
    assert_eq!(r.duration(), None);
}

#[test]
fn table_interpolates_and_holds_outside() {
    let p = Profile::Table {
        t: vec![1.0, 2.0, 4.0],
        v: vec![10.0, 30.0, 20.0],
    };
    assert_eq!(p.eval(0.0), (10.0, 0.0, 0.0));
    assert_eq!(p.eval(1.5), (20.0, 20.0, 0.0));
    assert_eq!(p.eval(2.0), (30.0, -5.0, 0.0));
    assert_eq!(p.eval(3.0), (25.0, -5.0, 0.0));
    assert_eq!(p.eval(4.0), (20.0, 0.0, 0.0));
    assert_eq!(p.eval(9.0), (20.0, 0.0, 0.0));
    assert_eq!(p.duration(), Some(4.0));
}

fn write_tmp(name: &str, text: &str) -> PathBuf {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr_profiles_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn csv_table_is_read_with_units_in_headers_and_comments() {
    let path = write_tmp(
        "load.csv",
        "# measured axial load\ntime [s],ap [m],axial_force [N]\n0,0,0\n0.5,0.001,150\n1.0,0.002,300\n",
    );
    let p = Profile::from_csv(&path, "time", "axial_force").unwrap();
    assert_eq!(
        p,
        Profile::Table {
            t: vec![0.0, 0.5, 1.0],
            v: vec![0.0, 150.0, 300.0]
        }
    );
    p.validate("load.csv").unwrap();
    assert_eq!(p.eval(0.25).0, 75.0);
    // The exact header text also matches.
    assert!(Profile::from_csv(&path, "time [s]", "axial_force [N]").is_ok());
}

fn csv_err(name: &str, text: &str, value_column: &str) -> String {
    let path = write_tmp(name, text);
    let e = Profile::from_csv(&path, "time", value_column)
        .unwrap_err()
        .to_string();
    assert!(e.contains(name), "error does not name the file: {e}");
    e
}

#[test]
fn bad_csv_tables_name_file_line_and_cause() {
    let e = csv_err("missing.csv", "time,force\n0,1\n1,2\n", "axial_force");
    assert!(e.contains("line 1") && e.contains("axial_force"), "{e}");
    assert!(
        e.contains("`time`, `force`"),
        "lists available columns: {e}"
    );

    let e = csv_err("gap.csv", "time,force\n0,1\n1,\n2,3\n", "force");
    assert!(e.contains("line 3") && e.contains("gap"), "{e}");

    let e = csv_err("short_row.csv", "time,other,force\n0,1,1\n1,2\n", "force");
    assert!(e.contains("line 3") && e.contains("gap"), "{e}");

    let e = csv_err("text.csv", "time,force\n0,1\n1,abc\n", "force");
    assert!(e.contains("line 3") && e.contains("abc"), "{e}");

    let e = csv_err("nan.csv", "time,force\n0,1\n1,NaN\n", "force");
    assert!(e.contains("line 3") && e.contains("finite"), "{e}");

    let e = csv_err("backwards.csv", "time,force\n0,1\n1,2\n0.5,3\n", "force");
    assert!(e.contains("line 4") && e.contains("increasing"), "{e}");

    let e = csv_err("repeat.csv", "time,force\n0,1\n0,2\n", "force");
    assert!(e.contains("line 3") && e.contains("increasing"), "{e}");

    let e = csv_err("one_row.csv", "time,force\n0,1\n", "force");
    assert!(e.contains("at least 2"), "{e}");

    let e = csv_err("empty.csv", "time,force\n", "force");
    assert!(e.contains("at least 2"), "{e}");

    let missing =
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("tkr_profiles_no_such_file.csv");
    let e = Profile::from_csv(&missing, "time", "force")
        .unwrap_err()
        .to_string();
    assert!(e.contains("tkr_profiles_no_such_file.csv"), "{e}");
}

fn bad(p: Profile, wants: &[&str]) {
    let e = p.validate("test.lua: axial_load").unwrap_err().to_string();
    assert!(e.contains("test.lua: axial_load"), "{e}");
    for w in wants {
        assert!(e.contains(w), "expected `{w}` in: {e}");
    }
}

#[test]
fn bad_parameters_name_context_parameter_and_expectation() {
    bad(Profile::Constant(f64::NAN), &["constant", "finite"]);
    bad(Profile::Polynomial(vec![]), &["polynomial", "at least one"]);
    bad(
        Profile::Polynomial(vec![1.0, f64::INFINITY]),
        &["polynomial[1]"],
    );
    let fourier = |period: f64, a: Vec<f64>, b: Vec<f64>| Profile::Fourier {
        offset: 0.0,
        slope: 0.0,
        period,
        a,
        b,
    };
    bad(fourier(0.0, vec![1.0], vec![1.0]), &["period", "> 0"]);
    bad(fourier(-8.0, vec![1.0], vec![1.0]), &["period"]);
    bad(fourier(8.0, vec![1.0, 2.0], vec![1.0]), &["`b`", "(2)"]);
    bad(fourier(8.0, vec![1.0], vec![f64::NAN]), &["b[0]"]);
    let table = |t: Vec<f64>, v: Vec<f64>| Profile::Table { t, v };
    bad(
        table(vec![0.0, 1.0], vec![1.0]),
        &["`v`", "one value per time"],
    );
    bad(table(vec![0.0], vec![1.0]), &["at least 2"]);
    bad(table(vec![], vec![]), &["at least 2"]);
    bad(
        table(vec![0.0, 1.0, 1.0], vec![1.0, 2.0, 3.0]),
        &["t[2]", "strictly increasing"],
    );
    bad(table(vec![0.0, 1.0], vec![1.0, f64::NAN]), &["v[1]"]);
    let cycle = |lo: f64, hi: f64, freq: f64, cycles: f64, ramp: f64| Profile::Cycle {
        lo,
        hi,
        freq,
        cycles,
        ramp,
    };
    bad(cycle(0.001, 0.005, 0.125, 3.0, 2.0), &["`lo`", "< 0"]);
    bad(cycle(-0.005, 0.0, 0.125, 3.0, 2.0), &["`hi`", "> 0"]);
    bad(cycle(-0.005, 0.005, 0.0, 3.0, 2.0), &["`freq`"]);
    bad(cycle(-0.005, 0.005, f64::NAN, 3.0, 2.0), &["`freq`"]);
    bad(
        cycle(-0.005, 0.005, 0.125, 2.3, 2.0),
        &["`cycles`", "multiple of 0.5"],
    );
    bad(cycle(-0.005, 0.005, 0.125, -1.0, 2.0), &["`cycles`"]);
    bad(cycle(-0.005, 0.005, 0.125, 3.0, 0.0), &["`ramp`"]);
    bad(
        cycle(-0.005, 0.005, 0.125, 3.0, 10.0),
        &["`ramp`", "monotone"],
    );
    bad(Profile::Ramp { rate: f64::NAN }, &["rate"]);
}
