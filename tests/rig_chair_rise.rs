//! Chair rise at 95 deg on the knee rig (issue 7 item 2): the quadriceps
//! wraps over the trochlea, and the patella rolls over the groove's
//! rounded end onto the condyles' rounded notch edges (docs/rig.md "Deep
//! flexion"). The equilibrium of every body at 95 deg is checked in
//! tests/rig_validation.rs.

use nalgebra::DVector;
use tkr::contact::SearchMode;
use tkr::math::Velocity;
use tkr::multibody::{fwd_position, MultibodyData};
use tkr::rig::*;

const LOADS: RigLoads = RigLoads {
    body_mass: 9.1,
    hamstring_mass: 0.0,
};

/// PF force (N) on the condyles and in all at a solved pose: springs
/// whose contact point (femoral frame) lies outside the notch strip
/// (|z| beyond the condyles' inner edges) and posterior of the groove's
/// distal end (angle about the distal arc's centre).
fn condyle_share(
    m: &RigModel,
    s: &RigSample,
    distal_radius: f64,
    trochlea_start_deg: f64,
    half_notch: f64,
) -> (f64, f64) {
    let mut data = MultibodyData::new(&m.mb);
    data.q.copy_from(&DVector::from_vec(s.q.clone()));
    fwd_position(&m.mb, &mut data);
    let fem = data.body_pose[m.b.femur.index()];
    let pat = data.body_pose[m.b.patella.index()];
    let mut st = m.pf_pair.new_state();
    let mut res = m.pf_pair.new_result();
    m.pf_pair
        .evaluate(
            &mut st,
            &mut res,
            &fem,
            &Velocity::ZERO,
            &pat,
            &Velocity::ZERO,
            SearchMode::Cold,
        )
        .unwrap();
    let (mut on, mut all) = (0.0, 0.0);
    for (i, f) in res.spring_force.iter().enumerate() {
        if *f <= 0.0 {
            continue;
        }
        let q = fem.inverse() * (pat * m.pf_pair.layer().points[i]);
        let theta = (-q.x).atan2(distal_radius - q.y).to_degrees();
        all += f;
        if q.z.abs() > half_notch && theta > trochlea_start_deg {
            on += f;
        }
    }
    (on, all)
}

#[test]
fn chair_rise_holds_95_deg_and_full_extension_at_the_matched_tension() {
    let out = std::env::temp_dir().join(format!("tkr_chair_rise_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let script = format!("{}/lua/chair_rise.lua", env!("CARGO_MANIFEST_DIR"));
    tkr::study::script::run_script(
        std::path::Path::new(&script),
        &[],
        &out,
        tkr::protocol::sweep::SweepOptions::default(),
        &|_| {},
    )
    .unwrap();
    let mut rd = csv::Reader::from_path(out.join("chair_rise.csv")).unwrap();
    let h = rd.headers().unwrap().clone();
    let col = |n: &str| {
        h.iter()
            .position(|c| c == n)
            .unwrap_or_else(|| panic!("{n}"))
    };
    let rows: Vec<Vec<f64>> = rd
        .records()
        .map(|r| r.unwrap().iter().map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 2);
    let (fl, t, pf) = (
        col("knee_flexion [rad]"),
        col("quadriceps_tension [N]"),
        col("pf_force [N]"),
    );
    assert!(
        (rows[0][fl].to_degrees() - 95.0).abs() < 1e-9,
        "{}",
        rows[0][fl]
    );
    assert!(rows[1][fl].abs() < 1e-9);
    // Matched: the extended pose is held at the flexed pose's tension.
    assert_eq!(rows[0][t], rows[1][t]);
    // Deep flexion needs far more than the squat's start (about 0.8 kN at
    // 63 deg): the quadriceps' moment arm shrinks as it wraps.
    assert!(rows[0][t] > 1200.0, "{} N at 95 deg", rows[0][t]);
    assert!(rows[0][pf] > 0.5 * rows[0][t] && rows[1][pf] > 0.0);
    let _ = std::fs::remove_dir_all(&out);
}

/// From 85 to 98 deg the patella leaves the groove's end for the condyles:
/// their share of the PF force grows, and at 95 deg some of it is there.
/// The quadriceps wrap grows with flexion.
#[test]
fn patella_rides_onto_the_condyles_in_deep_flexion() {
    let m = RigModel::load(&default_rig_path()).unwrap();
    let setup = TendonSetup::of_rig(&m);
    // The rig implant's femoral parameters, read from its file.
    let path = format!(
        "{}/models/implants/ps_medium_rig.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    let table: toml::Table = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let f: tkr::geometry::implant::FemoralParams =
        toml::from_str(&toml::to_string(&table["femoral"]).unwrap()).unwrap();
    let (r, t0) = (f.distal_radius, f.trochlea_start_deg);
    let half_notch = 0.5 * (f.condyle_spacing - f.condyle_width);
    let mut shares = Vec::new();
    let mut wraps = Vec::new();
    for deg in [85.0, 95.0, 98.0] {
        let s = solve_pose(&m, &setup, &LOADS, deg, 1e-6).unwrap();
        let (on, all) = condyle_share(&m, &s, r, t0, half_notch);
        // Spring forces summed as scalars: at least the resultant.
        assert!(
            all >= s.pf_force_magnitude() * (1.0 - 1e-9),
            "PF {all} vs {}",
            s.pf_force_magnitude()
        );
        shares.push(on / all);
        let mut data = MultibodyData::new(&m.mb);
        data.q.copy_from(&DVector::from_vec(s.q.clone()));
        fwd_position(&m.mb, &mut data);
        let fem = data.body_pose[m.b.femur.index()];
        let att = fem.inverse() * (data.body_pose[m.b.patella.index()] * m.quad_on_patella);
        let path = m.quad_path(&att);
        assert!(path.length > (att - m.quad_mount).norm());
        wraps.push(path.wrap_angle);
    }
    eprintln!("condyle share of the PF force at 85/95/98 deg: {shares:?}; wrap {wraps:?} rad");
    assert!(shares[0] < 0.02, "{shares:?}");
    assert!(shares[1] > 0.03 && shares[2] > shares[1], "{shares:?}");
    assert!(
        wraps[0] > 0.0 && wraps[1] > wraps[0] && wraps[2] > wraps[1],
        "{wraps:?}"
    );
}

/// The micromotion study's chair rise on the CR rig (MODEL_SPEC 5: 9 kg of
/// hamstrings, patellar height 35 mm): both poses hold at the matched
/// tension. The flexed pose needs about twice the tension without the
/// hamstrings (their cable pulls the tibia towards the pelvis, as more
/// body weight would), and at full extension that tension stretches the
/// doubled webbing by about 8 mm: the button stays in the groove (less
/// than the 15 mm out-of-groove limit lateral) on the 53 mm flange
/// (docs/rig.md, "Chair rise"), and the patella's PF force balances its
/// tendons.
#[test]
fn cr_chair_rise_with_hamstrings_holds_both_poses_in_the_groove() {
    let m = RigModel::load_with(
        &default_rig_path().with_file_name("oxford_rig_cr.toml"),
        ButtonDesign::Dome,
    )
    .unwrap();
    let opts = SquatOptions {
        button: ButtonDesign::Dome,
        hamstring_mass: Some(9.0),
        patellar_height: Some(0.035),
        ..Default::default()
    };
    let r = run_poses(&m, &opts, &[95f64.to_radians(), 0.0], true).unwrap();
    let (flexed, extended) = (&r.samples[0].pose, &r.samples[1].pose);
    assert!((flexed.knee_flexion.to_degrees() - 95.0).abs() < 1e-9);
    assert!(extended.knee_flexion.abs() < 1e-9);
    assert_eq!(flexed.quadriceps_tension, extended.quadriceps_tension);
    let without = run_poses(
        &m,
        &SquatOptions {
            hamstring_mass: Some(0.0),
            ..opts.clone()
        },
        &[95f64.to_radians()],
        true,
    )
    .unwrap();
    let ratio = flexed.quadriceps_tension / without.samples[0].pose.quadriceps_tension;
    assert!(ratio > 1.5 && ratio < 2.5, "{ratio}");
    for pose in [flexed, extended] {
        // In the groove: inside the rig's own out-of-groove limit, on the
        // button's springs.
        let shift = pose.patella_position[2];
        assert!(shift.abs() < 0.015, "{} mm lateral", shift * 1e3);
        assert!(pose.pf_engaged > 0);
        // The patella (0.02 kg) balances its two tendons with the PF force
        // alone, so |N| lies between the difference and the sum of the
        // tensions (triangle inequality; 1 N for its weight).
        let n = pose.pf_force.iter().map(|x| x * x).sum::<f64>().sqrt();
        let (q, p) = (pose.quadriceps_tension, pose.patellar_tendon_tension);
        assert!(
            n > (q - p).abs() - 1.0 && n < q + p + 1.0,
            "{n} N vs {q} N, {p} N"
        );
    }
}

/// With the quadriceps mount 60 mm anterior of the shaft (the PS rig's), the
/// CR extended pose at the matched tension is out of reach: near extension
/// the 7 deg quadriceps angle pulls the patella laterally by about 0.12 T
/// while the groove's facets push back by at most about 0.36 of the small
/// PF force (docs/rig.md, "Chair rise"). The error names the pose and says
/// where the patella was: far lateral, on a few springs.
#[test]
fn cr_extended_pose_with_the_anterior_mount_reports_the_patella_subluxing() {
    let path = default_rig_path().with_file_name("oxford_rig_cr.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let line = text
        .lines()
        .find(|l| l.starts_with("mount_ap"))
        .expect("a mount_ap line");
    let text = text.replace(line, "mount_ap = 0.060");
    let m = RigModel::from_toml(&text, &path, ButtonDesign::Dome).unwrap();
    let opts = SquatOptions {
        button: ButtonDesign::Dome,
        hamstring_mass: Some(9.0),
        patellar_height: Some(0.035),
        ..Default::default()
    };
    let e = run_poses(&m, &opts, &[95f64.to_radians(), 0.0], true)
        .map(|r| r.samples.len())
        .expect_err("the extended pose fails")
        .to_string();
    assert!(e.contains("static pose 2 of 2"), "{e}");
    let shift: f64 = e
        .split("patella ")
        .nth(1)
        .and_then(|r| r.split(" mm lateral").next())
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("no lateral shift in: {e}"));
    assert!(shift > 10.0, "{shift} mm: {e}");
}
