//! Joint angles of a marker trial end to end (issue 8 items 3 and 8): a
//! synthetic trial with known Grood-Suntay coordinates, exact and with marker
//! noise (filtered), both sides; the marker-set file; bad marker sets.

use tkr::lab::filter::{filter_markers, Butterworth, GapOptions};
use tkr::lab::jcs::Side;
use tkr::lab::synthetic::{marker_set_toml, synthetic_trial, SyntheticTrial};
use tkr::lab::trc::{format_trc, parse_trc};
use tkr::lab::trial::{joint_angles, MarkerSet};

fn truth_row(t: &SyntheticTrial, f: usize) -> [f64; 12] {
    let a = t.truth[f].tibiofemoral;
    let p = t.truth[f].patellofemoral;
    [
        a.flexion,
        a.adduction,
        a.internal_rotation,
        a.lateral,
        a.anterior,
        a.superior,
        p.flexion,
        p.medial_spin,
        p.lateral_tilt,
        p.lateral,
        p.anterior,
        p.superior,
    ]
}

#[test]
fn exact_trial_recovers_the_known_coordinates_on_both_sides() {
    for side in [Side::Right, Side::Left] {
        let t = synthetic_trial(side, 101, 100.0, 0.0, 1);
        // Through the file format (mm) and back, as a lab would.
        let text = format_trc(&t.data, "synthetic.trc", "mm").unwrap();
        let data = parse_trc(&text, "synthetic.trc").unwrap();
        let j = joint_angles(&data, &t.markers).unwrap();
        assert_eq!(j.labels.len(), 12);
        assert!(j.units.iter().take(3).all(|u| *u == "rad"));
        for f in 0..101 {
            for (k, w) in truth_row(&t, f).iter().enumerate() {
                assert!(
                    (j.rows[f][k] - w).abs() < 1e-10,
                    "{side:?} frame {f} {}: {} vs {w}",
                    j.labels[k],
                    j.rows[f][k]
                );
            }
        }
        // Flexion reaches 90 deg at the end.
        assert!((j.rows[100][0].to_degrees() - 90.0).abs() < 1e-8);
        let mot = j.to_motion_table("knee");
        assert_eq!(mot.labels[1], "tf_flexion");
        assert!((mot.rows[100][1] - 90.0).abs() < 1e-8 && mot.in_degrees);
        assert!(
            (mot.rows[100][6] - j.rows[100][5]).abs() < 1e-15,
            "translations stay in m"
        );
    }
}

#[test]
fn noisy_filtered_trial_is_within_the_noise_bound() {
    let t = synthetic_trial(Side::Right, 201, 100.0, 0.2e-3, 99);
    let (filtered, gaps) =
        filter_markers(&t.data, &Butterworth::lab_default(), GapOptions::default()).unwrap();
    assert!(gaps.is_empty());
    let j = joint_angles(&filtered, &t.markers).unwrap();
    let (mut ang, mut tr) = (0.0f64, 0.0f64);
    for f in 0..201 {
        let w = truth_row(&t, f);
        for (k, wk) in w.iter().enumerate().take(6) {
            let e = (j.rows[f][k] - wk).abs();
            if k < 3 {
                ang = ang.max(e);
            } else {
                tr = tr.max(e);
            }
        }
    }
    // 0.2 mm noise over landmarks ~80 mm apart: a few tenths of a degree.
    assert!(
        ang.to_degrees() < 1.5,
        "max angle error {} deg",
        ang.to_degrees()
    );
    assert!(tr < 2e-3, "max translation error {} m", tr);
    assert!(ang > 0.0 && tr > 0.0, "noise must show");
}

#[test]
fn marker_set_file_round_trip_and_bad_sets() {
    let t = synthetic_trial(Side::Left, 5, 100.0, 0.0, 1);
    let text = marker_set_toml(&t.markers);
    assert_eq!(MarkerSet::from_toml(&text, "set.toml").unwrap(), t.markers);
    let e = MarkerSet::from_toml(&text.replace("medial =", "medail ="), "set.toml").unwrap_err();
    assert!(
        e.to_string().contains("set.toml") && e.to_string().contains("medail"),
        "{e}"
    );
    let e = MarkerSet::from_toml(&text.replace("\"left\"", "\"up\""), "set.toml").unwrap_err();
    assert!(e.to_string().contains("side `up`"), "{e}");
    // A marker not in the trial.
    let mut bad = t.markers.clone();
    bad.tibia.cluster[1] = "T9".into();
    let e = joint_angles(&t.data, &bad).unwrap_err();
    assert!(e.to_string().contains("T9"), "{e}");
    // Collinear cluster.
    let mut bad = t.markers.clone();
    bad.femur.cluster = vec!["FME".into(), "FLE".into(), "FME".into()];
    let e = joint_angles(&t.data, &bad).unwrap_err();
    assert!(
        e.to_string().contains("femur") && e.to_string().contains("collinear"),
        "{e}"
    );
}

#[test]
fn frames_with_too_few_cluster_markers_are_nan_and_reported() {
    let mut t = synthetic_trial(Side::Right, 6, 100.0, 0.0, 1);
    let idx: Vec<usize> = ["T1", "T2"]
        .iter()
        .map(|n| t.data.marker(n).unwrap())
        .collect();
    for &i in &idx {
        t.data.positions[3][i] = None;
    }
    let p1 = t.data.marker("P1").unwrap();
    t.data.positions[4][p1] = None; // patella has three: two left, missing
    let j = joint_angles(&t.data, &t.markers).unwrap();
    assert!(
        j.rows[3][..6].iter().all(|v| v.is_nan()),
        "tibia lost in frame 3"
    );
    assert!(
        j.rows[3][6..].iter().all(|v| v.is_finite()),
        "patella still tracked"
    );
    assert!(j.rows[4][6..].iter().all(|v| v.is_nan()));
    assert_eq!(j.missing[1], ("tibia".to_string(), vec![3]));
    assert_eq!(j.missing[2], ("patella".to_string(), vec![4]));
}
