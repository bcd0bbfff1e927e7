//! Motion-data I/O (issue 8 item 1): .trc read/write with missing markers and
//! unit conversion, OpenSim .mot header, analog CSV; bad input names the
//! file, line and column.

use tkr::error::Error;
use tkr::lab::trc::{
    format_mot, format_trc, parse_analog_csv, parse_mot, parse_trc, MarkerData, MotionTable,
};
use tkr::math::Pt3;

const SAMPLE: &str = "PathFileType\t4\t(X/Y/Z)\tsample.trc\n\
DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n\
100.0\t100.0\t3\t2\tmm\t100.0\t1\t3\n\
Frame#\tTime\tLEPI\t\t\tMEPI\t\t\n\
\t\tX1\tY1\tZ1\tX2\tY2\tZ2\n\
\n\
1\t0.00\t10.0\t20.0\t30.0\t-1.5\t2.5\t1000\n\
2\t0.01\t11.0\t21.0\t31.0\t\t\t\n\
3\t0.02\t12.0\t22.0\t32.0\tNaN\tNaN\tNaN\t\n";

fn location(e: &Error) -> String {
    match e.root() {
        Error::Format { location, .. } => location.clone(),
        other => panic!("expected a format error, got {other}"),
    }
}

#[test]
fn trc_reads_mm_to_metres_and_missing_as_none() {
    let d = parse_trc(SAMPLE, "sample.trc").unwrap();
    assert_eq!(d.rate, 100.0);
    assert_eq!(d.names, vec!["LEPI", "MEPI"]);
    assert_eq!(d.frames, vec![1, 2, 3]);
    assert_eq!(d.time, vec![0.0, 0.01, 0.02]);
    let p = d.positions[0][0].unwrap();
    assert!((p - Pt3::new(0.010, 0.020, 0.030)).norm() < 1e-15);
    let q = d.positions[0][1].unwrap();
    assert!((q - Pt3::new(-0.0015, 0.0025, 1.0)).norm() < 1e-15);
    assert_eq!(
        d.positions[1][1], None,
        "empty fields are missing, not zero"
    );
    assert_eq!(d.positions[2][1], None, "NaN fields are missing");
    let [x, _, _] = d.coordinate_series(1);
    assert!(x[1].is_nan() && x[2].is_nan() && x[0] == -0.0015);
}

#[test]
fn trc_round_trip_in_m_and_mm() {
    let d = parse_trc(SAMPLE, "sample.trc").unwrap();
    for units in ["m", "mm"] {
        let text = format_trc(&d, "rt.trc", units).unwrap();
        let back = parse_trc(&text, "rt.trc").unwrap();
        assert_eq!(back.names, d.names);
        assert_eq!(back.frames, d.frames);
        assert_eq!(back.time, d.time);
        for (ra, rb) in d.positions.iter().zip(&back.positions) {
            for (a, b) in ra.iter().zip(rb) {
                match (a, b) {
                    (Some(a), Some(b)) => assert!((a - b).norm() < 1e-15, "{units}"),
                    (None, None) => {}
                    _ => panic!("missing-marker pattern changed ({units})"),
                }
            }
        }
    }
}

#[test]
fn trc_bad_input_names_line_and_column() {
    // Wrong first line.
    let e = parse_trc(&SAMPLE.replace("PathFileType", "Path"), "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 1");
    assert!(e.to_string().starts_with("a.trc: line 1"), "{e}");
    // Non-numeric field: row 2 (line 8), MEPI? no: LEPI Y is field 4.
    let bad = SAMPLE.replace("2\t0.01\t11.0\t21.0", "2\t0.01\t11.0\tabc");
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 8, column 4");
    assert!(e.to_string().contains("`abc` is not a number"), "{e}");
    // Too few fields on a row.
    let bad = SAMPLE.replace(
        "1\t0.00\t10.0\t20.0\t30.0\t-1.5\t2.5\t1000\n",
        "1\t0.00\t10.0\t20.0\t30.0\n",
    );
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 7");
    // Too many (non-empty) fields.
    let bad = SAMPLE.replace("\t1000\n", "\t1000\t5\n");
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 7, column 9");
    // A marker with only some coordinates.
    let bad = SAMPLE.replace(
        "2\t0.01\t11.0\t21.0\t31.0\t\t\t",
        "2\t0.01\t11.0\t21.0\t31.0\t4\t\t",
    );
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 8, column 6");
    // Header counts disagree with the data.
    let bad = SAMPLE.replace("100.0\t100.0\t3\t2", "100.0\t100.0\t4\t2");
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 3, column 3");
    let bad = SAMPLE.replace("100.0\t100.0\t3\t2", "100.0\t100.0\t3\t3");
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 4");
    // Unknown units.
    let bad = SAMPLE.replace("\tmm\t", "\tinch\t");
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 3, column 5");
    // Time not increasing.
    let bad = SAMPLE.replace("3\t0.02", "3\t0.01");
    let e = parse_trc(&bad, "a.trc").unwrap_err();
    assert_eq!(location(&e), "line 9, column 2");
}

#[test]
fn mot_header_and_round_trip() {
    let table = MotionTable {
        name: "knee".into(),
        labels: vec!["time".into(), "flexion".into(), "tx".into()],
        rows: vec![vec![0.0, 10.0, 0.001], vec![0.01, 12.5, -0.002]],
        in_degrees: true,
    };
    let text = format_mot(&table).unwrap();
    let head: Vec<&str> = text.lines().take(7).collect();
    assert_eq!(
        head,
        vec![
            "knee",
            "version=1",
            "nRows=2",
            "nColumns=3",
            "inDegrees=yes",
            "endheader",
            "time\tflexion\ttx"
        ]
    );
    assert_eq!(parse_mot(&text, "k.mot").unwrap(), table);
    let mut bad = table.clone();
    bad.rows[1].pop();
    assert!(format_mot(&bad).is_err());
    let e = parse_mot(&text.replace("nRows=2", "nRows=5"), "k.mot").unwrap_err();
    assert!(e.to_string().contains("nRows is 5"), "{e}");
}

#[test]
fn analog_csv_units_missing_and_errors() {
    let text = "time [s],dvrt1 [m],force [N]\n0,1e-6,10\n0.01,,11\n0.02,3e-6,12\n";
    let a = parse_analog_csv(text.as_bytes(), "a.csv").unwrap();
    assert_eq!(a.names, vec!["time", "dvrt1", "force"]);
    assert_eq!(a.units[1].as_deref(), Some("m"));
    assert_eq!(a.columns[2], vec![10.0, 11.0, 12.0]);
    assert!(
        a.columns[1][1].is_nan(),
        "empty analog cell is missing, not zero"
    );
    let e = parse_analog_csv("t,x\n0,1\n1,zz\n".as_bytes(), "a.csv").unwrap_err();
    assert_eq!(location(&e), "line 3, column 2");
    let e = parse_analog_csv("t,x\n0,1\n1,2,3\n".as_bytes(), "a.csv").unwrap_err();
    assert_eq!(location(&e), "line 3");
}

#[test]
fn marker_data_validate_catches_ragged_rows() {
    let d = MarkerData {
        rate: 100.0,
        camera_rate: 100.0,
        names: vec!["A".into(), "B".into()],
        frames: vec![1],
        time: vec![0.0],
        positions: vec![vec![None]],
    };
    assert!(format_trc(&d, "x.trc", "mm").is_err());
}
