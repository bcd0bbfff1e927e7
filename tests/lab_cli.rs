//! The lab CLI glue end to end on the worked example it generates
//! (`tkr lab example`): filter, angles against the known truth, register
//! against the known pose, contact, export to .mot, micromotion; outputs
//! carry units and bad input is a located error.

use std::path::{Path, PathBuf};

use tkr::cli::lab::{run, ContactArgs, LabCommand, Part, PoseFile, RegisterArgs};
use tkr::lab::filter::Interpolation;
use tkr::lab::jcs::Side;
use tkr::lab::micromotion::{SensorSetup, ThreeDof};
use tkr::lab::register::compare_registrations;
use tkr::lab::trc::{parse_analog_csv, read_mot, read_trc};
use tkr::math::{Pt3, Vec3};

fn scratch(name: &str) -> PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-lab-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn csv(path: &Path) -> tkr::lab::trc::AnalogData {
    parse_analog_csv(
        std::fs::File::open(path).unwrap(),
        &path.display().to_string(),
    )
    .unwrap()
}

#[test]
fn worked_example_filter_angles_register_contact_export() {
    let dir = scratch("example");
    let ex = dir.join("example");
    run(LabCommand::Example {
        side: Side::Right,
        noise_mm: 0.2,
        frames: 31,
        out: ex.clone(),
    })
    .unwrap();
    run(LabCommand::Info {
        trc: ex.join("trial.trc"),
    })
    .unwrap();
    let filt = dir.join("filter");
    run(LabCommand::Filter {
        trc: ex.join("trial.trc"),
        order: 4,
        cutoff: 10.0,
        max_gap: 10,
        interpolation: Interpolation::Cubic,
        units: "mm".into(),
        out: filt.clone(),
    })
    .unwrap();
    let f = read_trc(&filt.join("trial_filtered.trc")).unwrap();
    assert_eq!(f.num_frames(), 31);
    let ang = dir.join("angles");
    run(LabCommand::Angles {
        trc: filt.join("trial_filtered.trc"),
        markers: ex.join("markerset.toml"),
        cutoff: None,
        out: ang.clone(),
    })
    .unwrap();
    let got = csv(&ang.join("trial_filtered_angles.csv"));
    let truth = csv(&ex.join("truth.csv"));
    assert_eq!(got.names[1], "tf_flexion");
    assert_eq!(got.units[1].as_deref(), Some("deg"));
    assert_eq!(got.units[4].as_deref(), Some("m"));
    for c in 1..7 {
        assert_eq!(got.names[c], truth.names[c]);
        for r in 0..31 {
            // 0.2 mm marker noise: the static-frame landmark error dominates (a
            // systematic ~0.5 deg, ~1 mm at the tibial origin).
            let tol = if c <= 3 { 1.5 } else { 4e-3 };
            assert!(
                (got.columns[c][r] - truth.columns[c][r]).abs() < tol,
                "{} row {r}",
                got.names[c]
            );
        }
    }
    let rep = dir.join("replay");
    run(LabCommand::Replay {
        angles: ang.join("trial_filtered_angles.csv"),
        implant: "grand_challenge_dm".into(),
        seat_load: 700.0,
        out: rep.clone(),
    })
    .unwrap();
    let r = csv(&rep.join("replay.csv"));
    assert_eq!(r.names[2], "force_y");
    assert_eq!(r.units[2].as_deref(), Some("N"));
    assert_eq!(r.num_rows(), 31);
    assert!(
        (r.columns[2][0] - 700.0).abs() < 1.0,
        "seated at 700 N: {}",
        r.columns[2][0]
    );
    assert!(r.names.iter().any(|n| n == "medial_area"));
    let mot = read_mot(&ang.join("trial_filtered_angles.mot")).unwrap();
    assert_eq!(mot.rows.len(), 31);
    assert!(mot.in_degrees);

    let reg = dir.join("register");
    run(LabCommand::Register(RegisterArgs {
        points: ex.join("femoral_points.csv"),
        implant: "grand_challenge_dm".into(),
        part: Part::Femoral,
        mesh: None,
        fiducials_model: None,
        fiducials_measured: None,
        compare: Some(ex.join("femoral_truth.toml")),
        accept_rms_mm: 1.0,
        out: reg.clone(),
    }))
    .unwrap_err(); // from the identity, far from the answer: a reported failure
                   // From a start near the answer (a previous registration), it converges:
                   // use fiducials made from the true pose.
    let truth_pose = PoseFile::load(&ex.join("femoral_truth.toml")).unwrap();
    let model: Vec<Pt3> = vec![
        Pt3::new(0.02, -0.03, 0.03),
        Pt3::new(0.02, -0.03, -0.03),
        Pt3::new(-0.02, -0.02, 0.0),
        Pt3::new(0.03, 0.0, 0.0),
    ];
    let mut a = String::from("x [m],y [m],z [m]\n");
    let mut b = String::from("x [mm],y [mm],z [mm]\n");
    for m in &model {
        let q = truth_pose * m;
        a.push_str(&format!("{},{},{}\n", m.x, m.y, m.z));
        b.push_str(&format!(
            "{},{},{}\n",
            q.x * 1e3 + 0.1,
            q.y * 1e3,
            q.z * 1e3 - 0.1
        ));
    }
    std::fs::write(dir.join("fm.csv"), a).unwrap();
    std::fs::write(dir.join("fq.csv"), b).unwrap();
    run(LabCommand::Register(RegisterArgs {
        points: ex.join("femoral_points.csv"),
        implant: "grand_challenge_dm".into(),
        part: Part::Femoral,
        mesh: None,
        fiducials_model: Some(dir.join("fm.csv")),
        fiducials_measured: Some(dir.join("fq.csv")),
        compare: Some(ex.join("femoral_truth.toml")),
        accept_rms_mm: 1.0,
        out: reg.clone(),
    }))
    .unwrap();
    let got = PoseFile::load(&reg.join("registration.toml")).unwrap();
    let d = compare_registrations(&got, &truth_pose);
    // Final pose is the fiducial refinement (0.1 mm fiducial error).
    assert!(
        d.origin_offset < 0.5e-3 && d.rotation_angle < 1f64.to_radians(),
        "{d:?}"
    );

    let con = dir.join("contact");
    run(LabCommand::Contact(ContactArgs {
        implant: "grand_challenge_dm".into(),
        femoral_pose: None,
        insert_pose: None,
        femoral_offset_mm: None,
        seat_depth_mm: Some(0.3),
        threshold_mm: 0.86,
        measured_area_mm2: Some(100.0),
        trc: Some(ex.join("trial.trc")),
        markers: Some(ex.join("markerset.toml")),
        out: con.clone(),
    }))
    .unwrap();
    let text = std::fs::read_to_string(con.join("contact.csv")).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "region,area [mm^2],vertices,min_distance [mm]");
    for l in &lines[1..3] {
        let f: Vec<&str> = l.split(',').collect();
        let area: f64 = f[1].parse().unwrap();
        let deepest: f64 = f[3].parse().unwrap();
        assert!(area > 1.0, "{l}");
        assert!(deepest >= -0.3 - 1e-6, "{l}");
    }
    let ct = csv(&con.join("contact_trial.csv"));
    assert_eq!(ct.num_rows(), 31);
    assert_eq!(ct.names[2], "medial_area");
    // Frame 0 is the static frame the registration (identity + seat) is in.
    let deepest0 = ct.columns[3][0].min(ct.columns[5][0]);
    assert!((deepest0 + 0.3).abs() < 1e-5, "{deepest0}");
    let d = csv(&con.join("distances.csv"));
    assert_eq!(d.names[4], "distance");
    let deepest = d.columns[4].iter().fold(f64::INFINITY, |a, b| a.min(*b));
    assert!(
        (deepest + 0.3e-3).abs() < 1e-8,
        "seated at 0.3 mm: {deepest}"
    );

    let exp = dir.join("export");
    run(LabCommand::ExportMot {
        csv: ex.join("truth.csv"),
        out: exp.clone(),
    })
    .unwrap();
    let m = read_mot(&exp.join("truth.mot")).unwrap();
    assert_eq!(m.labels[0], "time");
    assert_eq!(m.rows.len(), 31);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn micromotion_command_on_known_motion() {
    let dir = scratch("micro");
    let contacts = [[30.0, 0.0, 30.0], [30.0, 0.0, -30.0], [-35.0, 10.0, 0.0]];
    let setup = format!(
        "units = \"mm\"\nreading_units = \"mm\"\nchannels = [\"s1\", \"s2\", \"s3\"]\nquadriceps = \"quad\"\n\
         [[sensor]]\ncontact = {:?}\naxis = [0.0, 1.0, 0.0]\n[[sensor]]\ncontact = {:?}\naxis = [0.0, 1.0, 0.0]\n\
         [[sensor]]\ncontact = {:?}\naxis = [0.0, 1.0, 0.0]\n\
         [[plane]]\nname = \"distal\"\npoints = [[0.0, -5.0, 20.0], [10.0, -5.0, -20.0], [-15.0, -5.0, 0.0]]\n",
        contacts[0], contacts[1], contacts[2]
    );
    std::fs::write(dir.join("setup.toml"), setup).unwrap();
    let s = SensorSetup::new(
        contacts.map(|c| Pt3::new(c[0] * 1e-3, c[1] * 1e-3, c[2] * 1e-3)),
        [Vec3::y(); 3],
    )
    .unwrap();
    // A slow motion (well inside the 10 Hz pass band) and a quadriceps peak.
    let mut text = String::from("time [s],s1 [mm],s2 [mm],s3 [mm],quad [N]\n");
    let dof = |t: f64| ThreeDof {
        ty: 50e-6 * (0.5 * t).sin(),
        vv: 1e-3 * (0.3 * t).sin(),
        fe: 0.0,
    };
    for i in 0..300 {
        let t = i as f64 / 100.0;
        let r = s.readings(&dof(t));
        text.push_str(&format!(
            "{t},{},{},{},{}\n",
            r[0] * 1e3,
            r[1] * 1e3,
            r[2] * 1e3,
            100.0 - (t - 1.0).powi(2)
        ));
    }
    std::fs::write(dir.join("r.csv"), text).unwrap();
    let out = dir.join("out");
    run(LabCommand::Micromotion {
        setup: dir.join("setup.toml"),
        readings: dir.join("r.csv"),
        no_filter: true,
        out: out.clone(),
    })
    .unwrap();
    let m = csv(&out.join("micromotion.csv"));
    assert_eq!(m.names[4], "distal");
    assert_eq!(m.units[4].as_deref(), Some("m"));
    // Frame 100 is the baseline (t = 1 s): zero motion there.
    assert_eq!(m.columns[4][100], 0.0);
    let truth_si = m.columns[1]
        .iter()
        .enumerate()
        .all(|(i, v)| (v - dof(i as f64 / 100.0).ty).abs() < 1e-12);
    assert!(truth_si);
    // Bad setup: a missing channel is a located error.
    std::fs::write(dir.join("r2.csv"), "time [s],s1 [mm]\n0,0\n").unwrap();
    let e = run(LabCommand::Micromotion {
        setup: dir.join("setup.toml"),
        readings: dir.join("r2.csv"),
        no_filter: true,
        out,
    })
    .unwrap_err();
    assert!(e.to_string().contains("no column `s2`"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn wand_command_static_point_and_rejection() {
    use tkr::lab::trc::{write_trc, MarkerData};
    let dir = scratch("wand");
    let base = Pt3::new(0.1, 0.2, 0.3);
    let u = Vec3::new(0.0, 0.6, 0.8);
    let m = [base, base + u * 0.05, base + u * 0.12];
    let mut data = MarkerData {
        rate: 100.0,
        camera_rate: 100.0,
        names: vec!["W1".into(), "W2".into(), "W3".into()],
        frames: vec![1, 2, 3],
        time: vec![0.0, 0.01, 0.02],
        positions: vec![m.map(Some).to_vec(); 3],
    };
    write_trc(&dir.join("ok.trc"), &data, "mm").unwrap();
    let out = dir.join("out");
    let names = vec!["W1".to_string(), "W2".to_string(), "W3".to_string()];
    run(LabCommand::Wand {
        trc: dir.join("ok.trc"),
        markers: names.clone(),
        offset_mm: 80.0,
        static_trial: true,
        out: out.clone(),
    })
    .unwrap();
    let t = csv(&out.join("tips.csv"));
    assert_eq!(t.units[2].as_deref(), Some("m"));
    let tip = base + u * 0.20;
    assert!((t.columns[2][0] - tip.x).abs() < 1e-9 && (t.columns[4][0] - tip.z).abs() < 1e-9);
    data.positions[2][1] = Some(m[1] + Vec3::x() * 0.6e-3);
    write_trc(&dir.join("bent.trc"), &data, "mm").unwrap();
    let e = run(LabCommand::Wand {
        trc: dir.join("bent.trc"),
        markers: names,
        offset_mm: 80.0,
        static_trial: true,
        out,
    })
    .unwrap_err();
    assert!(e.to_string().contains("rejected: frame 3"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}
