//! Fuzzed lab and load-table inputs (issue 25, "Fuzzed inputs"): the `.trc`
//! marker reader, the OpenSim `.mot` / `.sto` reader and the analog-channel
//! CSV reader (src/lab/trc.rs), and the measured load tables of
//! `--axial-csv` and `tkr.table_csv` (`Profile::from_csv`). Inputs are
//! random bytes and mutations of well-formed files (numbers swapped for
//! NaN, infinities, huge values, fractions, words; fields and lines added,
//! dropped, duplicated or swapped; truncation; flipped bytes; carriage
//! returns and stray quotes). Every case ends in an error naming the file
//! and the line, or data whose numbers are finite (NaN only where a format
//! defines it as a missing sample); no panic, no hang. Case counts are
//! printed (`cargo test --test fuzz_lab -- --nocapture`) and listed in
//! docs/testing.md.

mod fuzz_support;

use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use tkr::lab::trc::{format_mot, parse_analog_csv, parse_mot, parse_trc, MotionTable};
use tkr::protocol::profile::Profile;

use fuzz_support::{assert_names, config, mutate_text, scaled, within, Pick};

const CASES_RANDOM: u32 = 300;
const CASES_TRC: u32 = 400;
const CASES_MOT: u32 = 300;
const CASES_CSV: u32 = 300;
const CASES_LOADS: u32 = 300;

/// Text edits of a seed file, chosen by proptest.
fn edits() -> impl Strategy<Value = Vec<(u8, u64)>> {
    prop::collection::vec((0u8..10, any::<u64>()), 1..4)
}

fn apply(seed: &str, ops: &[(u8, u64)], sep: char) -> String {
    let mut t = seed.to_string();
    for &(op, s) in ops {
        t = mutate_text(&t, op, &mut Pick::new(s), sep);
    }
    t
}

/// A well-formed `.trc` file: 4 markers, 40 frames at 100 Hz, in mm, with
/// one marker missing (empty fields) on some frames and NaN on others.
fn trc_seed() -> String {
    let names = ["LEPI", "MEPI", "TIB1", "TIB2"];
    let n = 40;
    let mut s = String::from("PathFileType\t4\t(X/Y/Z)\tseed.trc\n");
    s.push_str("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n");
    writeln!(s, "100\t100\t{n}\t4\tmm\t100\t1\t{n}").unwrap();
    s.push_str("Frame#\tTime");
    for m in names {
        write!(s, "\t{m}\t\t").unwrap();
    }
    s.push_str("\n\t");
    for k in 1..=names.len() {
        write!(s, "\tX{k}\tY{k}\tZ{k}").unwrap();
    }
    s.push_str("\n\n");
    for f in 0..n {
        write!(s, "{}\t{}", f + 1, f as f64 / 100.0).unwrap();
        for m in 0..names.len() {
            if m == 2 && f % 7 == 3 {
                s.push_str("\t\t\t");
            } else if m == 3 && f % 11 == 5 {
                s.push_str("\tNaN\tNaN\tNaN");
            } else {
                let a = f as f64 * 0.3 + m as f64 * 10.0;
                write!(
                    s,
                    "\t{:.3}\t{:.3}\t{:.3}",
                    20.0 + a,
                    -35.5 + 0.5 * a,
                    110.25 - a
                )
                .unwrap();
            }
        }
        s.push('\n');
    }
    s
}

fn mot_seed() -> String {
    let labels: Vec<String> = ["time", "knee_angle_r", "knee_adduction_r", "tf_anterior"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let rows = (0..30)
        .map(|i| {
            let t = i as f64 * 0.01;
            vec![t, 60.0 * t, -2.0 + t, 0.003 * t]
        })
        .collect();
    format_mot(&MotionTable {
        name: "seed".into(),
        labels,
        rows,
        in_degrees: true,
    })
    .unwrap()
}

fn analog_seed() -> String {
    let mut s = String::from("time [s],dvrt1 [mm],dvrt2 [mm],dvrt3 [mm],quadriceps [N]\n");
    for i in 0..40 {
        let t = i as f64 * 0.01;
        let gap = if i % 9 == 4 {
            String::new()
        } else {
            format!("{:.4}", 0.1 * t)
        };
        writeln!(
            s,
            "{t},{:.4},{gap},{:.4},{:.1}",
            0.02 * t,
            -0.05 * t,
            400.0 + 10.0 * t
        )
        .unwrap();
    }
    s
}

fn loads_seed() -> String {
    let mut s =
        String::from("# measured axial load, bench log\ntime [s],axial_force [N],ap_force [N]\n");
    for i in 0..40 {
        let t = i as f64 * 0.05;
        writeln!(s, "{t},{:.2},{:.2}", -200.0 - 50.0 * t, 10.0 * t).unwrap();
    }
    s
}

fn check_trc(label: &str, text: String) {
    let l = label.to_string();
    let r = within(label, move || parse_trc(&text, "fuzz.trc"));
    match r {
        Ok(d) => {
            d.validate("fuzz.trc")
                .unwrap_or_else(|e| panic!("{l}: accepted data fails validate: {e}"));
            assert!(d.rate.is_finite() && d.rate > 0.0, "{l}: rate {}", d.rate);
            assert!(
                d.camera_rate.is_finite() && d.camera_rate > 0.0,
                "{l}: camera rate {}",
                d.camera_rate
            );
            assert!(!d.time.is_empty(), "{l}: no rows accepted");
            assert!(
                d.time.iter().all(|t| t.is_finite()),
                "{l}: time {:?}",
                d.time
            );
            assert!(
                d.time.windows(2).all(|w| w[1] > w[0]),
                "{l}: time not increasing"
            );
            for row in &d.positions {
                for p in row.iter().flatten() {
                    assert!(p.iter().all(|x| x.is_finite()), "{l}: marker position {p}");
                }
            }
        }
        Err(e) => assert_names(&l, &e.to_string(), "fuzz.trc", &["line "]),
    }
}

fn check_mot(label: &str, text: String) {
    let l = label.to_string();
    let r = within(label, move || parse_mot(&text, "fuzz.mot"));
    match r {
        Ok(t) => {
            for row in &t.rows {
                assert_eq!(row.len(), t.labels.len(), "{l}: ragged row accepted");
                assert!(row.iter().all(|v| v.is_finite()), "{l}: row {row:?}");
            }
        }
        Err(e) => assert_names(&l, &e.to_string(), "fuzz.mot", &["line "]),
    }
}

fn check_analog(label: &str, text: String) {
    let l = label.to_string();
    let r = within(label, move || parse_analog_csv(text.as_bytes(), "fuzz.csv"));
    match r {
        Ok(a) => {
            assert_eq!(a.names.len(), a.columns.len(), "{l}");
            let n = a.num_rows();
            for (c, col) in a.columns.iter().enumerate() {
                assert_eq!(col.len(), n, "{l}: column {c} length");
                // NaN marks a missing sample (documented); nothing else may be non-finite.
                assert!(
                    col.iter().all(|v| !v.is_infinite()),
                    "{l}: column {c} {col:?}"
                );
            }
        }
        Err(e) => assert_names(&l, &e.to_string(), "fuzz.csv", &["line "]),
    }
}

fn loads_path(tag: &str) -> PathBuf {
    std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("fuzz_loads_{}_{tag}.csv", std::process::id()))
}

static LOAD_FILES: AtomicUsize = AtomicUsize::new(0);

fn check_loads(label: &str, bytes: Vec<u8>, column: &'static str) {
    // One file per case: the tests of this file run on parallel threads.
    let path = loads_path(&LOAD_FILES.fetch_add(1, Ordering::Relaxed).to_string());
    std::fs::write(&path, bytes).unwrap();
    let l = label.to_string();
    let p = path.clone();
    let r = within(label, move || Profile::from_csv(&p, "time", column));
    let _ = std::fs::remove_file(&path);
    match r {
        Ok(Profile::Table { t, v }) => {
            assert!(t.len() >= 2 && t.len() == v.len(), "{l}: table shape");
            assert!(
                t.iter().chain(&v).all(|x| x.is_finite()),
                "{l}: non-finite table"
            );
            assert!(
                t.windows(2).all(|w| w[1] > w[0]),
                "{l}: time not increasing"
            );
        }
        Ok(other) => panic!("{l}: a CSV gave {other:?}"),
        Err(e) => assert_names(&l, &e.to_string(), "fuzz_loads_", &["line ", "header"]),
    }
}

static RANDOM_RUN: AtomicUsize = AtomicUsize::new(0);

/// Random bytes through every reader, raw and after a valid first line.
#[test]
fn random_bytes_every_reader() {
    proptest!(config(CASES_RANDOM), |(body in prop::collection::vec(any::<u8>(), 0..400), head in 0u8..4)| {
        let prefix: &[u8] = match head {
            0 => b"",
            1 => b"PathFileType\t4\t(X/Y/Z)\tx.trc\n",
            2 => b"x\nversion=1\nendheader\ntime\ta\n",
            _ => b"time,axial_force\n",
        };
        let mut b = prefix.to_vec();
        b.extend_from_slice(&body);
        let text = String::from_utf8_lossy(&b).into_owned();
        check_trc("random trc", text.clone());
        check_mot("random mot", text.clone());
        check_analog("random analog csv", text);
        check_loads("random load table", b, "axial_force");
        RANDOM_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = RANDOM_RUN.load(Ordering::Relaxed);
    println!("fuzz_lab random bytes: {n} cases (config.cases = {CASES_RANDOM}), each through the .trc, .mot, analog CSV and load-table readers");
    assert!(n >= scaled(CASES_RANDOM));
}

static TRC_RUN: AtomicUsize = AtomicUsize::new(0);

#[test]
fn mutated_trc() {
    let seed = trc_seed();
    check_trc("trc seed", seed.clone());
    assert!(parse_trc(&seed, "seed.trc").is_ok());
    proptest!(config(CASES_TRC), |(ops in edits())| {
        check_trc(&format!("trc ops {ops:?}"), apply(&seed, &ops, '\t'));
        TRC_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = TRC_RUN.load(Ordering::Relaxed);
    println!("fuzz_lab .trc mutations: {n} cases (config.cases = {CASES_TRC})");
    assert!(n >= scaled(CASES_TRC));
}

static MOT_RUN: AtomicUsize = AtomicUsize::new(0);

#[test]
fn mutated_mot() {
    let seed = mot_seed();
    assert!(parse_mot(&seed, "seed.mot").is_ok());
    proptest!(config(CASES_MOT), |(ops in edits())| {
        check_mot(&format!("mot ops {ops:?}"), apply(&seed, &ops, '\t'));
        MOT_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = MOT_RUN.load(Ordering::Relaxed);
    println!("fuzz_lab .mot mutations: {n} cases (config.cases = {CASES_MOT})");
    assert!(n >= scaled(CASES_MOT));
}

static CSV_RUN: AtomicUsize = AtomicUsize::new(0);

#[test]
fn mutated_analog_csv() {
    let seed = analog_seed();
    assert!(parse_analog_csv(seed.as_bytes(), "seed.csv").is_ok());
    proptest!(config(CASES_CSV), |(ops in edits())| {
        check_analog(&format!("analog csv ops {ops:?}"), apply(&seed, &ops, ','));
        CSV_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = CSV_RUN.load(Ordering::Relaxed);
    println!("fuzz_lab analog CSV mutations: {n} cases (config.cases = {CASES_CSV})");
    assert!(n >= scaled(CASES_CSV));
}

static LOADS_RUN: AtomicUsize = AtomicUsize::new(0);

/// The measured load table of `--axial-csv` (column `axial_force`).
#[test]
fn mutated_load_tables() {
    let seed = loads_seed();
    let p = loads_path("seed");
    std::fs::write(&p, &seed).unwrap();
    assert!(Profile::from_csv(&p, "time", "axial_force").is_ok());
    let _ = std::fs::remove_file(&p);
    proptest!(config(CASES_LOADS), |(ops in edits())| {
        check_loads(&format!("load table ops {ops:?}"), apply(&seed, &ops, ',').into_bytes(), "axial_force");
        LOADS_RUN.fetch_add(1, Ordering::Relaxed);
    });
    let n = LOADS_RUN.load(Ordering::Relaxed);
    println!("fuzz_lab load-table CSV mutations: {n} cases (config.cases = {CASES_LOADS})");
    assert!(n >= scaled(CASES_LOADS));
}

/// Inputs that were accepted with non-finite numbers inside (a NaN time, a
/// NaN camera rate, infinite coordinates read as "missing", a fractional
/// frame count, NaN in a motion file, an infinite analog sample), kept as
/// regressions: each is now an error naming the file, line and column.
#[test]
fn found_non_finite_values() {
    let seed = trc_seed();
    let rows: Vec<&str> = seed.lines().collect();
    let cases = [
        (
            seed.replacen("\n2\t0.01\t", "\n2\tNaN\t", 1),
            "line 8, column 2",
            "time",
        ),
        (
            seed.replacen("\n100\t100\t", "\n100\tNaN\t", 1),
            "line 3, column 2",
            "CameraRate",
        ),
        (
            seed.replacen("100\t100\t40\t", "100\t100\t40.5\t", 1),
            "line 3, column 3",
            "NumFrames",
        ),
        (
            seed.replacen(rows[6], &rows[6].replacen("\t20.000\t", "\tinf\t", 1), 1),
            "line 7, column 3",
            "infinite",
        ),
    ];
    for (text, at, what) in cases {
        let e = parse_trc(&text, "f.trc").unwrap_err().to_string();
        assert!(
            e.contains("f.trc") && e.contains(at) && e.contains(what),
            "{at}: {e}"
        );
    }
    let mot = mot_seed();
    let e = parse_mot(&mot.replacen("\n0.01\t", "\nnan\t", 1), "f.mot")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("f.mot") && e.contains("column 1") && e.contains("not a finite"),
        "{e}"
    );
    let e = parse_mot(&mot.replacen("nRows=30", "nRows=-1", 1), "f.mot")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("f.mot: line 3") && e.contains("not a count"),
        "{e}"
    );
    let csv = analog_seed().replacen("\n0.01,0.0002,", "\n0.01,inf,", 1);
    let e = parse_analog_csv(csv.as_bytes(), "f.csv")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("f.csv: line 3, column 2") && e.contains("infinite"),
        "{e}"
    );
}
