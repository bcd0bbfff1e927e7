//! Knee-rig protocols through the Lua layer (issue 7): `lua/squat.lua`,
//! `lua/chair_rise.lua`, a two-run `tkr.rig_study` (patellar kinematics
//! relative to the reference run, height checked, the same bytes on one
//! and two threads), and bad rig tables.

use std::path::{Path, PathBuf};

use tkr::lua::{Built, Limits, Script};
use tkr::protocol::sweep::SweepOptions;
use tkr::rig::{Activity, RigPlan};
use tkr::study::script::{run_script, ScriptRun};

fn lua(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("lua").join(name)
}

fn out(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn sets(items: &[(&str, &str)]) -> Vec<(String, String)> {
    items
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

#[test]
fn squat_script_writes_csv_with_units_plots_and_summary() {
    let dir = out("tkr_rig_lua_squat");
    let ran = run_script(
        &lua("squat.lua"),
        &sets(&[("start_deg", "30"), ("end_deg", "26"), ("step_deg", "2")]),
        &dir,
        SweepOptions::default(),
        &|_| {},
    )
    .unwrap();
    let ScriptRun::Rig {
        protocol, outcome, ..
    } = ran
    else {
        panic!("a rig run");
    };
    assert_eq!(protocol.name, "squat");
    let r = &outcome.result;
    assert_eq!(r.samples.len(), 3);
    assert!((r.samples[0].pose.knee_flexion - 30f64.to_radians()).abs() < 1e-12);
    // 2 deg at 7.5 deg/s between samples, unless the 5 mm/s motor needs
    // longer for the step's excursion.
    let de =
        (r.samples[1].pose.quadriceps_unstretched - r.samples[0].pose.quadriceps_unstretched).abs();
    let want = (2.0 / 7.5f64).max(de / 5e-3);
    assert!((r.samples[1].t - want).abs() < 1e-9, "{} s", r.samples[1].t);
    let csv = std::fs::read_to_string(dir.join("squat.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    for col in [
        "time [s]",
        "knee_flexion [rad]",
        "quadriceps_tension [N]",
        "tf_force [N]",
        "pf_force [N]",
        "patella_lateral_shift [m]",
    ] {
        assert!(header.contains(col), "{col} in {header}");
    }
    assert_eq!(csv.lines().count(), 4);
    for f in ["squat_forces.svg", "squat_patella.svg", "squat_summary.md"] {
        assert!(dir.join(f).is_file(), "{f}");
    }
}

#[test]
fn chair_rise_holds_both_poses_at_the_matched_tension() {
    let dir = out("tkr_rig_lua_chair");
    let ran = run_script(
        &lua("chair_rise.lua"),
        &sets(&[("flexed_deg", "40")]),
        &dir,
        SweepOptions::default(),
        &|_| {},
    )
    .unwrap();
    let ScriptRun::Rig { outcome, .. } = ran else {
        panic!("a rig run");
    };
    let s = &outcome.result.samples;
    assert_eq!(s.len(), 2);
    assert!((s[0].pose.knee_flexion - 40f64.to_radians()).abs() < 1e-12);
    assert!(s[1].pose.knee_flexion.abs() < 1e-12);
    let t = s[0].pose.quadriceps_tension;
    assert!(t > 100.0, "holding tension {t}");
    assert!((s[1].pose.quadriceps_tension - t).abs() < 1e-9 * t);
    // At extension under the same tension the patella presses harder on
    // the flange than the tendon line would alone: both contacts loaded.
    assert!(s[1].pose.pf_force_magnitude() > 0.0 && s[1].pose.tf_force_magnitude() > 0.0);
    let md = std::fs::read_to_string(dir.join("chair_rise_summary.md")).unwrap();
    assert!(md.contains("matched"), "{md}");
}

const STUDY: &str = r#"
local runs = {}
for _, c in ipairs { { "normal", 31.1, 51.5, 0 }, { "baja_moderate", 24.9, 45.1, 0 } } do
  runs[#runs + 1] = tkr.load_protocol("squat.lua", {
    button = "dome", start_deg = 30, end_deg = 20, step_deg = 10,
    height_mm = c[2], tendon_mm = c[3], elevation_mm = c[4],
    condition = c[1], group = "dome",
  }, c[1] .. "_dome")
end
return tkr.rig_study { name = "ph_test", runs = runs, reference = "normal" }
"#;

#[test]
fn rig_study_reports_kinematics_relative_to_the_reference() {
    let dir = out("tkr_rig_lua_study");
    std::fs::create_dir_all(&dir).unwrap();
    // The study script next to the library so that load_protocol finds
    // squat.lua; written into the scratch folder with a copy of squat.lua.
    std::fs::copy(lua("squat.lua"), dir.join("squat.lua")).unwrap();
    let script = dir.join("ph_test.lua");
    std::fs::write(&script, STUDY).unwrap();
    let res = dir.join("results");
    let ran = run_script(
        &script,
        &[],
        &res,
        SweepOptions {
            threads: Some(2),
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    let ScriptRun::RigStudy(rep) = ran else {
        panic!("a rig study");
    };
    assert_eq!(rep.runs.len(), 2);
    for r in &rep.runs {
        let o = r.outcome.as_ref().unwrap();
        let h = r.protocol.patellar_height.unwrap();
        assert!((o.result.setup_patellar_height - h).abs() < 1e-5);
        // The reference is the normal run's set-up pose (full extension).
        let rf = r.reference.unwrap();
        let normal = rep.runs[0].outcome.as_ref().unwrap();
        assert_eq!(rf.position, normal.result.setup_pose.patella_position);
    }
    // A lower patella (baja): at the same flexion the button sits lower
    // relative to the normal patella (SI), a check of the relative columns.
    let csv = std::fs::read_to_string(res.join("baja_moderate_dome.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| h.starts_with(name)).unwrap();
    assert!(header.contains(&"patella_lateral_shift_rel [m]"));
    let si = col("patella_si_rel");
    let first: Vec<f64> = csv
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    let normal_csv = std::fs::read_to_string(res.join("normal_dome.csv")).unwrap();
    let nfirst: Vec<f64> = normal_csv
        .lines()
        .nth(1)
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    assert!(
        first[si] < nfirst[si] - 0.003,
        "baja {} vs normal {}",
        first[si],
        nfirst[si]
    );
    let md = std::fs::read_to_string(&rep.summary_md).unwrap();
    assert!(
        md.contains("peak quadriceps [N]") && md.contains("baja_moderate"),
        "{md}"
    );
    assert!(rep.plots.iter().any(|p| p.ends_with("quadriceps_dome.svg")));
    // Determinism: the same study on one thread writes the same bytes.
    let res1 = dir.join("results_1");
    run_script(
        &script,
        &[],
        &res1,
        SweepOptions {
            threads: Some(1),
            ..Default::default()
        },
        &|_| {},
    )
    .unwrap();
    for f in ["summary.csv", "normal_dome.csv", "baja_moderate_dome.csv"] {
        assert_eq!(
            std::fs::read(res.join(f)).unwrap(),
            std::fs::read(res1.join(f)).unwrap(),
            "{f} differs between 2 threads and 1"
        );
    }
}

fn build(src: &str) -> Result<Built, String> {
    let path = lua("inline_test.lua");
    Script::built_from_source(src, &path, &[], Limits::default())
        .map(|(_, b)| b)
        .map_err(|e| e.to_string())
}

#[test]
fn bad_rig_tables_are_errors() {
    let e = build("return tkr.rig { activty = 'squat' }").err().unwrap();
    assert!(e.contains("did you mean 'activity'"), "{e}");
    let e = build("return tkr.rig { body_mass = -9.1 }").err().unwrap();
    assert!(e.contains("body_mass") && e.contains(">= 0"), "{e}");
    let e = build("return tkr.rig { model = { rig = 'oxford_rg' } }")
        .err()
        .unwrap();
    assert!(e.contains("did you mean 'oxford_rig'"), "{e}");
    let e = build("return tkr.rig { model = { button = 'flat' } }")
        .err()
        .unwrap();
    assert!(e.contains("button") && e.contains("dome"), "{e}");
    let e = build("return tkr.rig { activity = 'poses' }")
        .err()
        .unwrap();
    assert!(e.contains("needs `poses`"), "{e}");
    let e = build("return tkr.rig { activity = 'poses', poses = {0}, from = 1 }")
        .err()
        .unwrap();
    assert!(e.contains("`from` belongs"), "{e}");
    let e = build("return tkr.rig_study { runs = { tkr.rig { condition = 'baja' } } }")
        .err()
        .unwrap();
    assert!(e.contains("reference"), "{e}");
    // A rig script is not a test-frame protocol (sweep files).
    let e = Script::from_source(
        "return tkr.rig {}",
        &lua("inline_test.lua"),
        &[],
        Limits::default(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("knee-rig protocol"), "{e}");
    assert!(matches!(
        build("return tkr.rig {}"),
        Ok(Built::Rig(RigPlan::Single(_)))
    ));
    // Driven runs (activity = "drive"): what they need, named.
    for (src, want) in [
        (
            "return tkr.rig { activity = 'drive', profile = 300, duration = 1 }",
            "needs `quadriceps`",
        ),
        (
            "return tkr.rig { activity = 'drive', quadriceps = 'speed', profile = 300, duration = 1 }",
            "\"excursion\" or \"force\"",
        ),
        (
            "return tkr.rig { activity = 'drive', quadriceps = 'force', duration = 1 }",
            "needs `profile`",
        ),
        (
            "return tkr.rig { activity = 'drive', quadriceps = 'force', profile = 300 }",
            "needs `duration`",
        ),
        (
            "return tkr.rig { activity = 'drive', quadriceps = 'force', profile = 300, duration = 1, to = 0 }",
            "`to` does not belong",
        ),
        (
            "return tkr.rig { quadriceps = 'force' }",
            "belongs to activity = \"drive\"",
        ),
        (
            "return tkr.rig { activity = 'drive', quadriceps = 'force', profile = 300, duration = 1, dt = 2 }",
            "dt",
        ),
    ] {
        let e = build(src).err().unwrap_or_default();
        assert!(e.contains(want), "{src}: {e}");
    }
    let b = build(
        "return tkr.rig { activity = 'drive', from = tkr.deg(30), quadriceps = 'excursion', profile = tkr.ramp(0.002), duration = 2 }",
    )
    .unwrap();
    let Built::Rig(RigPlan::Single(p)) = b else {
        panic!("not a rig protocol")
    };
    assert!(matches!(
        p.activity,
        Activity::Drive {
            quantity: tkr::rig::protocol::QuadQuantity::Excursion,
            duration,
            dt,
            ..
        } if duration == 2.0 && dt == 0.04
    ));
}

/// Issue 7: the pseudo-baja-severe run with the anatomic button failed
/// (every initial guess of its squat missed for that set-up); its squat now
/// starts from the run's own set-up path and runs from where the straight
/// quadriceps line clears the component to extension: a real squat, no
/// higher than the script's 63 deg start, over more than 30 deg, on whole
/// degrees (where it starts depends on the model, so no angle is pinned).
#[test]
fn issue_7_pseudo_baja_severe_anatomic_runs() {
    let dir = out("tkr_rig_lua_pseudo_baja_severe_anatomic");
    let ran = run_script(
        &lua("patellar_height_study.lua"),
        &sets(&[
            ("buttons", "anatomic"),
            ("conditions", "normal,pseudo_baja_severe"),
        ]),
        &dir,
        SweepOptions::default(),
        &|_| {},
    )
    .unwrap();
    let ScriptRun::RigStudy(rep) = ran else {
        panic!("a rig study");
    };
    let r = rep
        .runs
        .iter()
        .find(|r| r.protocol.name == "pseudo_baja_severe_anatomic")
        .unwrap();
    let o = r.outcome.as_ref().unwrap_or_else(|e| panic!("{e}"));
    let s = &o.result.samples;
    let first = s[0].pose.knee_flexion.to_degrees();
    let last = s.last().unwrap().pose.knee_flexion.to_degrees();
    assert!(
        (30.0..=63.0 + 1e-9).contains(&first) && (first - first.round()).abs() < 1e-9,
        "starts at {first} deg"
    );
    assert!(
        s.windows(2)
            .all(|w| w[1].pose.knee_flexion < w[0].pose.knee_flexion),
        "flexion decreases monotonically"
    );
    assert!(last < 2.0 + 1e-9, "ends at {last} deg");
    assert!((o.result.setup_patellar_height - 0.0204).abs() < 1e-5);
}

#[test]
fn dynamic_squat_from_lua_matches_the_rust_api_and_bad_options_are_named() {
    let src = "return tkr.rig { name = 'dyn', from = math.rad(20), to = math.rad(18), \
               model = { button = 'dome' }, dynamic = { motor_rate = 0.004 } }";
    let Ok(Built::Rig(RigPlan::Single(p))) = build(src) else {
        panic!("a rig protocol");
    };
    // lua/squat.lua and lua/gait.lua (its own load: 63 kg) build the same
    // options from their parameters.
    for (script, body_mass) in [("squat.lua", 9.1), ("gait.lua", 63.0)] {
        let (_, b) = Script::built_from_source(
            &std::fs::read_to_string(lua(script)).unwrap(),
            &lua(script),
            &sets(&[("dynamic", "1"), ("motor_mm_s", "4")]),
            Limits::default(),
        )
        .unwrap();
        let Built::Rig(RigPlan::Single(q)) = b else {
            panic!("{script}: a rig protocol");
        };
        assert_eq!(q.dynamic, p.dynamic, "{script}");
        assert_eq!(q.options().body_mass, body_mass, "{script}");
    }
    let d = p.dynamic.clone().expect("dynamic options");
    assert_eq!(d.motor_rate, Some(0.004));
    let dir = out("tkr_rig_lua_dynamic");
    let (o, files) = tkr::rig::run_rig_to_dir(&p, &dir).unwrap();
    // The same run through the Rust API gives the same samples.
    let model = tkr::rig::load_model(&p).unwrap();
    let r = tkr::rig::dynamic::run_dynamic_squat(&model, &p.options(), &d).unwrap();
    assert_eq!(o.result.samples, r.result.samples);
    assert!(o.result.samples.len() > 5);
    let md = std::fs::read_to_string(&files.summary).unwrap();
    assert!(md.contains("in time (trbdf2"), "{md}");
    for (src, want) in [
        (
            "return tkr.rig { dynamic = { motor_rat = 0.004 } }",
            "did you mean 'motor_rate'",
        ),
        (
            "return tkr.rig { dynamic = { patella = 'heavy' } }",
            "massless",
        ),
        ("return tkr.rig { dynamic = 3 }", "`dynamic`"),
        ("return tkr.rig { dynamic = { rtol = -1 } }", "rtol"),
        (
            "return tkr.rig { activity = 'poses', poses = {0}, dynamic = true }",
            "dynamic",
        ),
    ] {
        let e = build(src).err().unwrap();
        assert!(e.contains(want), "{src}: {e}");
    }
}
