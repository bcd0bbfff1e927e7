//! Output channels, the streaming CSV writer, recordings, Markdown tables and
//! SVG line plots.

use std::path::PathBuf;

use tkr::output::{closest, markdown_table, ChannelId, ChannelSet, CsvSink, Recording};
use tkr::plot::{line_plot_svg, nice_ticks, Series};

fn channels() -> ChannelSet {
    let mut set = ChannelSet::new();
    set.add("time", "s", "simulated time").unwrap();
    set.add("ap_displacement", "m", "AP displacement of the insert")
        .unwrap();
    set.add("ap_force", "N", "AP drawer force on the insert")
        .unwrap();
    set.add(
        "engaged_springs_medial",
        "1",
        "engaged springs, medial condyle",
    )
    .unwrap();
    set
}

fn tmp(name: &str) -> PathBuf {
    std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr_output_{}", std::process::id()))
        .join(name)
}

fn read(path: &PathBuf) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut r = csv::Reader::from_path(path).unwrap();
    let header = r.headers().unwrap().iter().map(String::from).collect();
    let rows = r
        .records()
        .map(|rec| {
            rec.unwrap()
                .iter()
                .map(|c| c.parse::<f64>().unwrap())
                .collect()
        })
        .collect();
    (header, rows)
}

#[test]
fn registry_ids_are_columns_and_names_unique() {
    let mut set = channels();
    assert_eq!(set.len(), 4);
    assert_eq!(set.id("ap_force").unwrap(), ChannelId(2));
    assert_eq!(set.get(ChannelId(1)).unwrap().unit, "m");
    assert_eq!(set.find("time").unwrap().description, "simulated time");
    let e = set.add("ap_force", "N", "again").unwrap_err().to_string();
    assert!(e.contains("ap_force") && e.contains("unique"), "{e}");
    for bad in ["", "ap force", "a,b", "x[1]"] {
        let e = set.add(bad, "m", "").unwrap_err().to_string();
        assert!(e.contains("name"), "{e}");
    }
    assert_eq!(set.len(), 4);
    let md = set.markdown();
    assert!(md.contains("| `ap_force` "), "{md}");
}

#[test]
fn unknown_names_suggest_the_closest_channel() {
    let set = channels();
    let e = set.id("ap_forse").unwrap_err().to_string();
    assert!(e.contains("did you mean 'ap_force'?"), "{e}");
    let e = set.id("engaged_springs_medal").unwrap_err().to_string();
    assert!(e.contains("did you mean 'engaged_springs_medial'?"), "{e}");
    // Nothing close: list the channels instead.
    let e = set.id("vv_angle").unwrap_err().to_string();
    assert!(!e.contains("did you mean"), "{e}");
    assert!(e.contains("`time`, `ap_displacement`"), "{e}");
    assert_eq!(
        closest("ap_displ", ["time", "ap_displacement"]),
        Some("ap_displacement")
    );
    assert_eq!(closest("xyz", ["time", "ap_force"]), None);
}

#[test]
fn csv_header_carries_units_and_rows_round_trip() {
    let set = channels();
    let path = tmp("round_trip.csv");
    let rows = vec![
        vec![0.0, 0.0, 0.0, 312.0],
        vec![0.001, 1.25e-7, -0.1, 300.0],
        vec![0.002, -3.0e-3, 123456.789, 12.0],
        vec![1.0 / 3.0, 2.0f64.sqrt() * 1e-3, -1e9, 0.0],
    ];
    let mut sink = CsvSink::create(&path, &set).unwrap();
    for r in &rows {
        sink.write_row(r).unwrap();
    }
    assert_eq!(sink.rows(), 4);
    assert_eq!(sink.finish().unwrap(), path);
    let (header, back) = read(&path);
    assert_eq!(
        header,
        [
            "time [s]",
            "ap_displacement [m]",
            "ap_force [N]",
            "engaged_springs_medial [1]"
        ]
    );
    assert_eq!(back, rows, "bit-exact round trip");
    // The same file back as a recording.
    let rec = Recording::read_csv(&path).unwrap();
    assert_eq!(rec.rows, rows);
    assert_eq!(rec.channels.find("ap_force").unwrap().unit, "N");
    assert_eq!(
        rec.column("ap_force").unwrap(),
        [0.0, -0.1, 123456.789, -1e9]
    );
}

#[test]
fn non_finite_values_and_wrong_lengths_are_rejected_with_channel_and_time() {
    let set = channels();
    let path = tmp("non_finite.csv");
    let mut sink = CsvSink::create(&path, &set).unwrap();
    sink.write_row(&[0.0, 0.0, 1.0, 10.0]).unwrap();
    let e = sink
        .write_row(&[0.25, 1e-3, f64::NAN, 10.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("`ap_force`") && e.contains("NaN"), "{e}");
    assert!(e.contains("time = 0.25 s"), "{e}");
    assert!(e.contains("non_finite.csv"), "{e}");
    let e = sink
        .write_row(&[0.5, f64::INFINITY, 0.0, 1.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("`ap_displacement`") && e.contains("inf"), "{e}");
    let e = sink.write_row(&[0.5, 0.0]).unwrap_err().to_string();
    assert!(e.contains("2 values") && e.contains("(4)"), "{e}");
    // Rejected rows are not written.
    sink.write_row(&[0.5, 0.0, 2.0, 9.0]).unwrap();
    sink.finish().unwrap();
    let (_, rows) = read(&path);
    assert_eq!(
        rows,
        vec![vec![0.0, 0.0, 1.0, 10.0], vec![0.5, 0.0, 2.0, 9.0]]
    );
}

#[test]
fn a_sink_abandoned_mid_run_leaves_its_rows_readable() {
    let set = channels();
    // Dropped (e.g. the run returned an error) and leaked (no destructor
    // ran, as after a crash): both leave every written row on disk.
    for (name, leak) in [("dropped.csv", false), ("leaked.csv", true)] {
        let path = tmp(name);
        let mut sink = CsvSink::create(&path, &set).unwrap();
        for k in 0..3 {
            sink.write_row(&[k as f64 * 0.01, 1e-4 * k as f64, 5.0, 100.0])
                .unwrap();
        }
        if leak {
            std::mem::forget(sink);
        } else {
            drop(sink);
        }
        let (header, rows) = read(&path);
        assert_eq!(header.len(), 4);
        assert_eq!(rows.len(), 3, "{name}");
        assert_eq!(rows[2], [0.02, 2e-4, 5.0, 100.0]);
    }
}

#[test]
fn recording_columns_and_unknown_column() {
    let mut rec = Recording::new(channels());
    rec.push(vec![0.0, 1.0, 2.0, 3.0]).unwrap();
    rec.push(vec![0.1, 1.5, 2.5, 3.5]).unwrap();
    assert!(rec.push(vec![0.2]).is_err());
    assert_eq!(rec.column("ap_displacement").unwrap(), [1.0, 1.5]);
    let e = rec.column("ap_displacment").unwrap_err().to_string();
    assert!(e.contains("did you mean 'ap_displacement'?"), "{e}");
}

#[test]
fn markdown_table_pads_and_escapes() {
    let header = ["run", "peak AP force [N]"].map(String::from);
    let rows = vec![
        vec!["CR locked".to_string(), "412.5".to_string()],
        vec!["a|b".to_string()],
    ];
    let md = markdown_table(&header, &rows);
    let lines: Vec<&str> = md.lines().collect();
    assert_eq!(lines.len(), 4);
    assert_eq!(lines[0], "| run       | peak AP force [N] |");
    assert_eq!(lines[1], "| --------- | ----------------- |");
    assert_eq!(lines[2], "| CR locked | 412.5             |");
    assert_eq!(lines[3], "| a\\|b      |                   |");
}

fn is_nice(step: f64) -> bool {
    let mag = 10f64.powf(step.log10().floor());
    let m = step / mag;
    [1.0, 2.0, 5.0, 10.0].iter().any(|n| (m - n).abs() < 1e-9)
}

#[test]
fn ticks_are_nice_and_cover_the_data() {
    for (lo, hi) in [
        (0.0, 1.0),
        (-0.0051, 0.0049),
        (-387.2, 412.9),
        (3.0, 3.0),
        (0.0, 0.0),
        (1e-7, 3.3e-7),
        (-2.0e6, 7.5e7),
        (12.0, 13.7),
        (-20.0 * std::f64::consts::PI / 180.0, 0.35),
    ] {
        let t = nice_ticks(lo, hi, 6);
        assert!(t.len() >= 2 && t.len() <= 14, "{lo}..{hi}: {t:?}");
        let step = t[1] - t[0];
        assert!(is_nice(step), "{lo}..{hi}: step {step}");
        for w in t.windows(2) {
            assert!(((w[1] - w[0]) - step).abs() < 1e-9 * step, "{t:?}");
        }
        let eps = 1e-9 * step;
        assert!(
            t[0] <= lo + eps && *t.last().unwrap() >= hi - eps,
            "{lo}..{hi}: {t:?}"
        );
        // Tight: no whole empty interval at either end.
        assert!(
            t[1] > lo - eps && t[t.len() - 2] < hi + eps || lo == hi,
            "{t:?}"
        );
        for v in &t {
            let k = v / step;
            assert!(
                (k - k.round()).abs() < 1e-6,
                "tick {v} not a multiple of {step}"
            );
        }
    }
}

#[test]
fn plot_is_well_formed_with_one_polyline_per_series() {
    let x: Vec<f64> = (0..50).map(|i| -5.0 + 0.2 * i as f64).collect();
    let y1: Vec<f64> = x.iter().map(|v| 40.0 * v).collect();
    let y2: Vec<f64> = x.iter().map(|v| 8.0 * v * v - 100.0).collect();
    let y3: Vec<f64> = x.iter().map(|v| -30.0 * v.sin()).collect();
    let series = [
        Series {
            name: "compliant",
            x: &x,
            y: &y1,
        },
        Series {
            name: "rigid <ref>",
            x: &x,
            y: &y2,
        },
        Series {
            name: "CR & PS",
            x: &x,
            y: &y3,
        },
    ];
    let svg = line_plot_svg("AP force vs displacement", "AP [mm]", "force [N]", &series).unwrap();
    assert!(svg.starts_with("<svg "), "{}", &svg[..40]);
    assert!(svg.trim_end().ends_with("</svg>"));
    assert_eq!(svg.matches("<polyline").count(), 3);
    assert_eq!(svg.matches("<svg").count(), 1);
    assert!(svg.contains("AP force vs displacement") && svg.contains("force [N]"));
    assert!(svg.contains("rigid &lt;ref&gt;") && svg.contains("CR &amp; PS"));
    assert!(!svg.contains("NaN"));
    // Distinct colours.
    let strokes: std::collections::BTreeSet<&str> = svg
        .match_indices("<polyline fill=\"none\" stroke=\"")
        .map(|(i, m)| &svg[i + m.len()..i + m.len() + 7])
        .collect();
    assert_eq!(strokes.len(), 3);
    // Every opened element is closed (self-closing or paired).
    assert_eq!(svg.matches("<text").count(), svg.matches("</text>").count());
    for tag in ["<line ", "<rect ", "<polyline "] {
        for (i, _) in svg.match_indices(tag) {
            let end = svg[i..].find('>').unwrap();
            assert!(svg[i..i + end + 1].ends_with("/>"), "{tag} not closed");
        }
    }
    // Tick labels of the y axis include a nice value.
    assert!(svg.contains(">-200<") || svg.contains(">-100<"), "y ticks");
}

#[test]
fn plot_rejects_bad_series_naming_them() {
    let x = [0.0, 1.0, 2.0];
    let short = [0.0, 1.0];
    let nan = [0.0, f64::NAN, 2.0];
    let e = line_plot_svg(
        "p",
        "x",
        "y",
        &[Series {
            name: "ap_force",
            x: &x,
            y: &short,
        }],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("ap_force") && e.contains("equal length"), "{e}");
    let e = line_plot_svg(
        "p",
        "x",
        "y",
        &[Series {
            name: "ie_torque",
            x: &x,
            y: &nan,
        }],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("ie_torque") && e.contains("y[1]"), "{e}");
    assert!(line_plot_svg("p", "x", "y", &[]).is_err());
}
