//! The CR knee rig with the retained PCL rope (MODEL_SPEC 5, docs/rig.md
//! "CR rig"), by checks that can fail for independent reasons:
//!
//! - the rope's attachments in `models/rigs/oxford_rig_cr.toml` against the
//!   anatomical line of action recomputed here from the PCL data
//!   (`models/ligaments/pcl.toml`);
//! - the micromotion study's squat on the CR rig (16 kg, 9 kg hamstrings,
//!   35 mm patellar height) runs from 60 deg to about 4 deg;
//! - in every sample the rope tension equals `996 (l - l0) / l0` with `l`
//!   recomputed here from the attachment points of the output pose;
//! - the rope carries its 270 N pretension at 30 deg;
//! - the CSV declares the rope columns with their units.
//!
//! Per-body equilibrium with the rope: tests/rig_validation.rs.

use nalgebra::{DVector, Vector3};
use tkr::ligament::LigamentData;
use tkr::multibody::{fwd_position, MultibodyData};
use tkr::rig::*;

fn cr() -> RigModel {
    RigModel::load_with(
        &default_rig_path().with_file_name("oxford_rig_cr.toml"),
        ButtonDesign::Dome,
    )
    .expect("CR rig loads")
}

#[test]
fn rope_attachments_follow_the_anatomical_line_of_action() {
    let m = cr();
    let r = m.pcl.expect("the CR rig has a PCL rope");
    assert!(RigModel::load(&default_rig_path()).unwrap().pcl.is_none());
    assert_eq!(r.stiffness, 996.0);
    assert_eq!(r.pretension, 270.0);
    assert!((r.pretension_flexion - 30f64.to_radians()).abs() < 1e-15);
    assert!((r.diameter - 0.0058).abs() < 1e-15);
    let d = LigamentData::load_pcl().unwrap();
    let n = d.elements.len() as f64;
    let cf = d
        .elements
        .iter()
        .fold(Vector3::zeros(), |a, e| a + e.femur.coords)
        / n;
    let ct = d
        .elements
        .iter()
        .fold(Vector3::zeros(), |a, e| a + e.tibia.coords)
        / n;
    // Femoral exit at the anatomical origin (the centroid of the femoral
    // insertions), to the file's 0.01 mm rounding.
    assert!(
        (r.on_femur.coords - cf).norm() < 2e-5,
        "femoral exit {:?} vs centroid {cf:?}",
        r.on_femur
    );
    // Tibial attachment on the anatomical line, 34 mm below the joint line.
    let u = (ct - cf).normalize();
    let v = r.on_tibia.coords - cf;
    let off = (v - u * v.dot(&u)).norm();
    assert!(off < 2e-5, "tibial attachment {off} m off the line");
    assert!(v.dot(&u) > 0.0, "beyond the tibial insertions");
    assert!((r.on_tibia.y + 0.034).abs() < 1e-12);
}

#[test]
fn cr_squat_rope_tension_from_the_pose_and_270_n_at_30_deg() {
    let m = cr();
    let rope = m.pcl.unwrap();
    let opts = SquatOptions {
        start_flexion_deg: 60.0,
        end_flexion_deg: 4.0,
        step_deg: 2.0,
        body_mass: 16.0,
        hamstring_mass: Some(9.0),
        patellar_height: Some(0.035),
        button: ButtonDesign::Dome,
        ..Default::default()
    };
    let r = run_squat(&m, &opts).unwrap_or_else(|e| panic!("CR squat: {e}"));
    let first = r.samples.first().unwrap().pose.knee_flexion.to_degrees();
    let last = r.samples.last().unwrap().pose.knee_flexion.to_degrees();
    assert!(r.start_note.is_none(), "{:?}", r.start_note);
    assert!((first - 60.0).abs() < 1e-9, "starts at {first} deg");
    assert!(last <= 6.0 + 1e-9, "ends at {last} deg: {}", r.end_reason);
    assert!((r.setup_patellar_height - 0.035).abs() < 1e-5);
    let l0 = r
        .setup
        .pcl_slack
        .expect("the run set the rope's slack length");
    let mut data = MultibodyData::new(&m.mb);
    let mut at30 = None;
    let mut taut = 0;
    for s in &r.samples {
        data.q.copy_from(&DVector::from_vec(s.pose.q.clone()));
        fwd_position(&m.mb, &mut data);
        let a = data.body_pose[m.b.femur.index()] * rope.on_femur;
        let b = data.body_pose[m.b.tibia.index()] * rope.on_tibia;
        let l = (a - b).norm();
        let t = (996.0 * (l - l0) / l0).max(0.0);
        let deg = s.pose.knee_flexion.to_degrees();
        assert!(
            (s.pose.pcl_length - l).abs() < 1e-12,
            "{deg} deg: length {} vs {l}",
            s.pose.pcl_length
        );
        assert!(
            (s.pose.pcl_tension - t).abs() < 1e-9 * t.max(1.0),
            "{deg} deg: tension {} N vs 996 (l - l0) / l0 = {t} N",
            s.pose.pcl_tension
        );
        if t > 0.0 {
            taut += 1;
        }
        if (deg - 30.0).abs() < 1e-9 {
            at30 = Some(t);
        }
    }
    let t30 = at30.expect("a sample at 30 deg");
    eprintln!(
        "CR squat {first}->{last} deg, {} poses, slack {:.3} mm, rope {t30:.3} N at 30 deg, taut in {taut}; peak quadriceps {:.1} N",
        r.samples.len(),
        l0 * 1e3,
        r.peak_quadriceps_tension
    );
    assert!((t30 - 270.0).abs() < 0.5, "rope at 30 deg: {t30} N");
    assert!(taut >= r.samples.len() / 2, "rope taut in {taut} poses");
    // The CSV declares the rope's columns.
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("tkr-rig-cr");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let csv = write_squat_csv(&dir.join("squat.csv"), &r).unwrap();
    let text = std::fs::read_to_string(csv).unwrap();
    let header = text.lines().next().unwrap();
    assert!(
        header.contains("pcl_tension [N]") && header.contains("pcl_length [m]"),
        "{header}"
    );
}

#[test]
fn bad_rope_values_are_named() {
    let path = default_rig_path().with_file_name("oxford_rig_cr.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    for (from, to, name) in [
        ("stiffness = 996.0", "stiffness = -996.0", "stiffness"),
        (
            "tibial_attachment = [-0.03513, -0.03400, -0.00031]",
            "tibial_attachment = [-0.03513, 0.00400, -0.00031]",
            "tibial_attachment",
        ),
        (
            "pretension_flexion_deg = 30.0",
            "pretension_flexion_deg = 200.0",
            "pretension_flexion_deg",
        ),
    ] {
        assert!(text.contains(from), "{from}");
        let bad = text.replace(from, to);
        let e = RigModel::from_toml(&bad, &path, ButtonDesign::Dome)
            .err()
            .expect("a bad rope is an error")
            .to_string();
        assert!(
            e.contains(name) && e.contains("[pcl]") && e.contains("oxford_rig_cr.toml"),
            "{e}"
        );
    }
}
