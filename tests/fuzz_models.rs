//! Fuzzed model files (issue 25, "Fuzzed inputs"): structure-aware
//! mutations of the real files under models/ — implants
//! (models/implants/*.toml, parametric and mesh-based), the ASTM F1223 frame
//! (models/frames), the PCL ligament (models/ligaments), the Oxford rig
//! (models/rigs) and the fixation designs with their bone (models/fixation).
//! Each case applies one to three edits to the file's TOML tree or text: a
//! number swapped for NaN, an infinity, a huge, tiny, zero or negative value,
//! a value of the wrong type, a key deleted or unknown, an array element
//! duplicated or dropped, a value copied from elsewhere, the text truncated
//! or a byte flipped. Every case must end in an error naming the file, or a
//! compiled model whose numbers are all finite; no panic, no hang. Case
//! counts are printed (`cargo test --test fuzz_models -- --nocapture`) and
//! listed in docs/testing.md.

mod fuzz_support;

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use tkr::geometry::Mesh;
use tkr::implants::Implant;
use tkr::ligament::{LigamentData, Slack};
use tkr::micromotion::design::FixationDesign;
use tkr::multibody::MultibodyModel;
use tkr::rig::model::{ButtonDesign, RigModel};

use fuzz_support::{assert_all_finite, assert_names, config, mutate_toml_text, scaled, within};

fn model(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("models")
        .join(rel)
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(model(rel)).unwrap()
}

/// Proptest strategy: one to three edits, tree edits (kind < 16) weighted
/// three to one over text edits (kind 16 and up).
fn ops() -> impl Strategy<Value = Vec<(u8, u64)>> {
    prop::collection::vec(
        (prop_oneof![3 => 0u8..16, 1 => 16u8..26], any::<u64>()),
        1..4,
    )
}

fn check_mesh(label: &str, m: &Mesh) {
    assert!(
        m.vertices().iter().all(|v| v.iter().all(|x| x.is_finite()))
            && m.face_normals()
                .iter()
                .all(|n| n.iter().all(|x| x.is_finite()))
            && m.face_areas().iter().all(|a| a.is_finite() && *a > 0.0),
        "{label}: mesh {} holds non-finite numbers",
        m.name()
    );
}

/// Everything numeric an implant carries, checked finite.
fn check_implant(label: &str, i: &Implant) {
    check_mesh(label, &i.femoral.mesh);
    check_mesh(label, &i.insert.mesh);
    if let Some(p) = &i.patella {
        check_mesh(label, &p.mesh);
    }
    let mut d = format!(
        "{:?} {:?} {:?}",
        i.flexion_axis,
        i.tibiofemoral.layer(),
        i.tibiofemoral.params()
    );
    if let Some(pf) = &i.patellofemoral {
        d.push_str(&format!("{:?}", pf.layer()));
    }
    assert_all_finite(label, &d);
    assert!(!i.tibiofemoral.layer().is_empty(), "{label}: no springs");
}

/// Run one mutated implant file; returns whether it compiled.
fn run_implant(rel: &'static str, text: String, label: String) -> bool {
    let path = model(rel);
    let file = path.file_name().unwrap().to_string_lossy().into_owned();
    let l = label.clone();
    let r = within(&label, move || {
        Implant::from_toml(&text, &path).map(|i| {
            check_implant(&l, &i);
        })
    });
    match r {
        Ok(()) => true,
        Err(e) => {
            // Mesh-file errors too: they carry the model file and table.
            assert_names(&label, &e.to_string(), &file, &[]);
            false
        }
    }
}

static IMPLANT_CASES: AtomicUsize = AtomicUsize::new(0);
static IMPLANT_OK: AtomicUsize = AtomicUsize::new(0);

const CASES_IMPLANT_PARAMETRIC: u32 = 120;
const CASES_IMPLANT_MESH: u32 = 60;

#[test]
fn implant_files() {
    for (rel, cases) in [
        ("implants/ps_medium.toml", CASES_IMPLANT_PARAMETRIC),
        ("implants/grand_challenge_dm.toml", CASES_IMPLANT_MESH),
    ] {
        let text = read(rel);
        assert!(run_implant(rel, text.clone(), format!("{rel} as shipped")));
        let before = IMPLANT_CASES.load(Ordering::Relaxed);
        proptest!(config(cases), |(ops in ops())| {
            let t = mutate_toml_text(&text, &ops);
            if run_implant(rel, t, format!("{rel} ops {ops:?}")) {
                IMPLANT_OK.fetch_add(1, Ordering::Relaxed);
            }
            IMPLANT_CASES.fetch_add(1, Ordering::Relaxed);
        });
        let n = IMPLANT_CASES.load(Ordering::Relaxed) - before;
        println!("fuzz_models {rel}: {n} cases (config.cases = {cases})");
        assert!(n >= scaled(cases));
    }
    println!(
        "fuzz_models implants: {} of {} mutated files still compiled",
        IMPLANT_OK.load(Ordering::Relaxed),
        IMPLANT_CASES.load(Ordering::Relaxed)
    );
}

const CASES_FRAME: u32 = 300;
static FRAME_CASES: AtomicUsize = AtomicUsize::new(0);

/// The frame file through `MultibodyModel::load` (a temporary copy, so the
/// file-level error mapping is exercised too).
#[test]
fn frame_files() {
    let text = read("frames/astm_f1223.toml");
    let dir =
        Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("fuzz_frames_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let run = |t: String, label: String| -> bool {
        let path = dir.join("astm_f1223.toml");
        std::fs::write(&path, t).unwrap();
        let l = label.clone();
        let r = within(&label, move || {
            MultibodyModel::load(&path).map(|m| assert_all_finite(&l, &format!("{m:?}")))
        });
        match r {
            Ok(()) => true,
            Err(e) => {
                assert_names(&label, &e.to_string(), "astm_f1223", &[]);
                false
            }
        }
    };
    assert!(run(text.clone(), "frame as shipped".into()));
    let ok = AtomicUsize::new(0);
    proptest!(config(CASES_FRAME), |(ops in ops())| {
        if run(mutate_toml_text(&text, &ops), format!("frame ops {ops:?}")) {
            ok.fetch_add(1, Ordering::Relaxed);
        }
        FRAME_CASES.fetch_add(1, Ordering::Relaxed);
    });
    let n = FRAME_CASES.load(Ordering::Relaxed);
    println!(
        "fuzz_models frames/astm_f1223.toml: {n} cases (config.cases = {CASES_FRAME}), {} compiled",
        ok.load(Ordering::Relaxed)
    );
    let _ = std::fs::remove_dir_all(&dir);
    assert!(n >= scaled(CASES_FRAME));
}

const CASES_LIGAMENT: u32 = 300;
static LIGAMENT_CASES: AtomicUsize = AtomicUsize::new(0);

/// The PCL file, read and built with both tabulated slack lengths.
#[test]
fn ligament_files() {
    let rel = "ligaments/pcl.toml";
    let text = read(rel);
    let path = model(rel);
    let run = |t: String, label: String| -> bool {
        let p = path.clone();
        let l = label.clone();
        let r = within(&label, move || {
            let d = LigamentData::from_toml(&t, &p)?;
            assert_all_finite(&l, &format!("{d:?}"));
            for slack in [Slack::TableNormal, Slack::TableTight] {
                let lig = d.build(&slack)?;
                assert_all_finite(&l, &format!("{lig:?}"));
            }
            Ok::<_, tkr::error::Error>(())
        });
        match r {
            Ok(()) => true,
            Err(e) => {
                assert_names(&label, &e.to_string(), "pcl.toml", &[]);
                false
            }
        }
    };
    assert!(run(text.clone(), "pcl as shipped".into()));
    let ok = AtomicUsize::new(0);
    proptest!(config(CASES_LIGAMENT), |(ops in ops())| {
        if run(mutate_toml_text(&text, &ops), format!("pcl ops {ops:?}")) {
            ok.fetch_add(1, Ordering::Relaxed);
        }
        LIGAMENT_CASES.fetch_add(1, Ordering::Relaxed);
    });
    let n = LIGAMENT_CASES.load(Ordering::Relaxed);
    println!(
        "fuzz_models {rel}: {n} cases (config.cases = {CASES_LIGAMENT}), {} read and built",
        ok.load(Ordering::Relaxed)
    );
    assert!(n >= scaled(CASES_LIGAMENT));
}

const CASES_FIXATION: u32 = 300;
static FIXATION_CASES: AtomicUsize = AtomicUsize::new(0);

/// The fixation designs (cuts, pegs, bone, interface, sensors).
#[test]
fn fixation_files() {
    let total_ok = AtomicUsize::new(0);
    for rel in ["fixation/cr_5deg.toml", "fixation/cr_7deg.toml"] {
        let text = read(rel);
        let path = model(rel);
        let file = path.file_name().unwrap().to_string_lossy().into_owned();
        let run = |t: String, label: String| -> bool {
            let p = path.clone();
            let l = label.clone();
            let r = within(&label, move || {
                FixationDesign::from_toml(&t, &p).map(|d| {
                    assert_all_finite(&l, &format!("{d:?}"));
                    for pl in &d.planes {
                        let a = pl.area();
                        assert!(a.is_finite() && a > 0.0, "{l}: plane {} area {a}", pl.name);
                    }
                })
            });
            match r {
                Ok(()) => true,
                Err(e) => {
                    assert_names(&label, &e.to_string(), &file, &[]);
                    false
                }
            }
        };
        assert!(run(text.clone(), format!("{rel} as shipped")));
        let before = FIXATION_CASES.load(Ordering::Relaxed);
        proptest!(config(CASES_FIXATION / 2), |(ops in ops())| {
            if run(mutate_toml_text(&text, &ops), format!("{rel} ops {ops:?}")) {
                total_ok.fetch_add(1, Ordering::Relaxed);
            }
            FIXATION_CASES.fetch_add(1, Ordering::Relaxed);
        });
        let n = FIXATION_CASES.load(Ordering::Relaxed) - before;
        println!(
            "fuzz_models {rel}: {n} cases (config.cases = {})",
            CASES_FIXATION / 2
        );
    }
    let n = FIXATION_CASES.load(Ordering::Relaxed);
    println!(
        "fuzz_models fixation: {n} cases, {} compiled",
        total_ok.load(Ordering::Relaxed)
    );
    assert!(n >= scaled(CASES_FIXATION));
}

const CASES_RIG: u32 = 60;
static RIG_CASES: AtomicUsize = AtomicUsize::new(0);

/// The Oxford rig file (its implant is loaded and compiled with it).
#[test]
fn rig_files() {
    let rel = "rigs/oxford_rig.toml";
    let text = read(rel);
    let path = model(rel);
    let run = |t: String, label: String| -> bool {
        let p = path.clone();
        let l = label.clone();
        let r = within(&label, move || {
            RigModel::from_toml(&t, &p, ButtonDesign::Implant).map(|m| {
                check_implant(&l, &m.implant);
                let d = format!(
                    "{:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?} {:?}",
                    m.mb,
                    m.ankle,
                    m.ankle_on_tibia,
                    m.hip_on_femur,
                    m.flexion_point,
                    m.insert_slope,
                    m.insert_mount,
                    m.patella_reference,
                    [
                        m.quad_mount,
                        m.quad_on_patella,
                        m.tendon_on_patella,
                        m.hamstring_pulley
                    ],
                    [
                        m.quad_stiffness,
                        m.quad_max_rate,
                        m.quad_stroke,
                        m.tendon_stiffness,
                        m.tendon_length,
                        m.tubercle_ap,
                        m.tubercle_si,
                        m.hamstring_mass,
                        m.total_mass
                    ],
                    m.hamstring_insertions,
                    m.pcl,
                    m.joint_line_points,
                );
                assert_all_finite(&l, &d);
            })
        });
        match r {
            Ok(()) => true,
            Err(e) => {
                assert_names(&label, &e.to_string(), "oxford_rig", &[]);
                false
            }
        }
    };
    assert!(run(text.clone(), "rig as shipped".into()));
    let ok = AtomicUsize::new(0);
    proptest!(config(CASES_RIG), |(ops in ops())| {
        if run(mutate_toml_text(&text, &ops), format!("rig ops {ops:?}")) {
            ok.fetch_add(1, Ordering::Relaxed);
        }
        RIG_CASES.fetch_add(1, Ordering::Relaxed);
    });
    let n = RIG_CASES.load(Ordering::Relaxed);
    println!(
        "fuzz_models {rel}: {n} cases (config.cases = {CASES_RIG}), {} compiled",
        ok.load(Ordering::Relaxed)
    );
    assert!(n >= scaled(CASES_RIG));
}

/// Cases the fuzzing found, kept as regressions (each panicked or was
/// accepted with non-finite numbers before its fix).
#[test]
fn found_cases() {
    // A cam radius of 1e308 m: the cam's point count (circumference over
    // element size) overflowed the allocation ("capacity overflow" panic).
    // Parametric lengths are now capped at MAX_DIMENSION (0.5 m).
    let rel = "implants/ps_medium.toml";
    let text = read(rel).replacen("radius = 0.006", "radius = 1e308", 1);
    let p = model(rel);
    let e = within("cam radius 1e308", move || {
        Implant::from_toml(&text, &p).err().map(|e| e.to_string())
    })
    .expect("refused");
    assert!(
        e.contains("ps_medium.toml")
            && e.contains("[femoral]")
            && e.contains("cam.radius")
            && e.contains("0.5"),
        "{e}"
    );

    // A layer modulus of 1e308 Pa: each constant finite, the foundation
    // modulus E / h infinite, and so every spring's stiffness.
    let rel = "implants/grand_challenge_dm.toml";
    let text = read(rel).replacen("modulus = 46.3e6", "modulus = 1e308", 1);
    let p = model(rel);
    let e = within("modulus 1e308", move || {
        Implant::from_toml(&text, &p).err().map(|e| e.to_string())
    })
    .expect("refused");
    assert!(
        e.contains("grand_challenge_dm.toml")
            && e.contains("springs.insert")
            && e.contains("finite"),
        "{e}"
    );

    // Box positions of +-1e308 m: every check passed and the distal plane's
    // length was infinite.
    let rel = "fixation/cr_5deg.toml";
    let text = read(rel)
        .replacen("posterior_x = -0.021", "posterior_x = -1e308", 1)
        .replacen("anterior_x = 0.026", "anterior_x = 1e308", 1);
    let e = FixationDesign::from_toml(&text, &model(rel))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cr_5deg.toml") && e.contains("distal_medial plane") && e.contains("finite"),
        "{e}"
    );

    // An ultimate stress of NaN became the 1e12 Pa "no limit" cap.
    let text = read(rel).replacen("poisson = 0.3", "poisson = 0.3\nultimate_stress = nan", 1);
    let e = FixationDesign::from_toml(&text, &model(rel))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cr_5deg.toml") && e.contains("ultimate_stress"),
        "{e}"
    );
}
