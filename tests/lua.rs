//! The Lua protocol layer: scripts in lua/ run (short versions), one script
//! gives the same numbers through the CLI, the Rust API and the TestSpec
//! path, sweeps are thread-count independent, and the sandbox turns bad or
//! hostile scripts into clear errors.

use std::path::{Path, PathBuf};
use std::process::Command;

use tkr::lua::{Limits, Script};
use tkr::output::Recording;
use tkr::protocol::exec::{run_to_csv, Hook};
use tkr::protocol::spec::{Plan, Protocol};
use tkr::protocol::sweep::SweepOptions;
use tkr::study::script::{run_script, ScriptRun};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-lua-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn sets(s: &[(&str, &str)]) -> Vec<(String, String)> {
    s.iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

fn quiet(_: tkr::protocol::sweep::SweepProgress) {}

fn threads(n: usize) -> SweepOptions {
    SweepOptions {
        threads: Some(n),
        resume: false,
    }
}

fn load_src(src: &str, s: &[(&str, &str)], limits: Limits) -> tkr::error::Result<(Script, Plan)> {
    Script::from_source(src, Path::new("tests/inline.lua"), &sets(s), limits)
}

/// The single protocol an inline script builds.
fn protocol_of(src: &str, s: &[(&str, &str)]) -> Protocol {
    match load_src(src, s, Limits::default()).unwrap().1 {
        Plan::Single(p) => p,
        Plan::Sweep(_) => panic!("a single protocol"),
    }
}

/// Run `p` through the engine, keeping every recorded row.
fn run_rows(p: &Protocol) -> tkr::error::Result<(tkr::protocol::exec::Outcome, Vec<Vec<f64>>)> {
    let mut rows = Vec::new();
    let o = tkr::protocol::exec::run_protocol(p, None, &mut |r| {
        rows.push(r.to_vec());
        Ok(())
    })?;
    Ok((o, rows))
}

fn error_of(src: &str) -> String {
    match load_src(src, &[], Limits::default()) {
        Ok(_) => panic!("script should have failed:\n{src}"),
        Err(e) => e.to_string(),
    }
}

/// Short settings for every script in lua/: a new script without an entry
/// here fails the test, so every script runs in the suite.
fn short_settings(script: &str) -> Vec<(&'static str, &'static str)> {
    match script {
        "ap_drawer.lua" => vec![("cycles", "0.5"), ("dt", "0.25")],
        "ie_rotation.lua" => vec![("cycles", "0.5"), ("dt", "0.25"), ("amplitude_deg", "5")],
        "astm_f1223.lua" => vec![
            ("flexions_deg", "0,45"),
            ("loads_n", "300"),
            ("cycles", "0.5"),
            ("dt", "0.25"),
            ("ie_amplitude_deg", "5"),
        ],
        "secondary_dof_study.lua" => vec![
            ("cycles", "0.5"),
            ("only", "ps_ap"),
            ("ie_amplitude_deg", "5"),
        ],
        "pcl_laxity.lua" => vec![("travel_mm", "4"), ("dt", "0.2"), ("threshold_n", "30")],
        "pcl_study.lua" => vec![
            ("quick", "true"),
            ("only", "cond_normal_f00"),
            ("dt", "0.2"),
            ("threshold_n", "30"),
        ],
        // Knee-rig scripts (issue 7): a few poses each.
        "squat.lua" => vec![("start_deg", "20"), ("end_deg", "16"), ("step_deg", "2")],
        "gait.lua" => vec![("start_deg", "12"), ("end_deg", "10"), ("step_deg", "2")],
        "chair_rise.lua" => vec![("flexed_deg", "20")],
        "quadriceps_drive.lua" => vec![
            ("start_deg", "20"),
            ("to", "1"),
            ("duration_s", "0.4"),
            ("dt", "0.1"),
        ],
        "patellar_height_study.lua" => vec![
            ("buttons", "dome"),
            ("conditions", "normal"),
            ("start_deg", "20"),
            ("step_deg", "5"),
        ],
        "micromotion.lua" => vec![
            ("designs", "cr_5deg"),
            ("step_deg", "10"),
            ("chair_deg", "20"),
        ],
        other => panic!("lua/{other} has no short settings in tests/lua.rs"),
    }
}

#[test]
fn every_script_in_lua_runs() {
    let mut scripts: Vec<PathBuf> = std::fs::read_dir(root().join("lua"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "lua"))
        .collect();
    scripts.sort();
    assert!(scripts.len() >= 4);
    for path in scripts {
        let name = path.file_name().unwrap().to_string_lossy().to_string();
        let src = std::fs::read_to_string(&path).unwrap();
        assert!(
            src.starts_with("-- ") && src.contains("Parameters"),
            "{name}: needs a header comment saying what it does and its parameters"
        );
        let out = tmp(&name.replace(".lua", ""));
        let r = run_script(
            &path,
            &sets(&short_settings(&name)),
            &out,
            threads(2),
            &quiet,
        )
        .unwrap_or_else(|e| panic!("{name}: {e}"));
        match r {
            ScriptRun::Single { outcome, csv, .. } => {
                assert!(outcome.samples > 5, "{name}: {outcome:?}");
                assert!(outcome.stopped.is_none(), "{name}: {outcome:?}");
                let rec = Recording::read_csv(&csv).unwrap();
                assert!(rec.column("time").unwrap().iter().all(|v| v.is_finite()));
            }
            ScriptRun::Sweep { summaries, summary } => {
                assert!(!summaries.is_empty());
                for s in &summaries {
                    assert!(s.error.is_none(), "{name}: {}: {:?}", s.name, s.error);
                    assert!(s.samples > 5, "{name}: {}", s.name);
                    assert!(out.join(format!("{}.csv", s.name)).exists());
                }
                assert!(summary.exists() && out.join("summary.csv").exists());
            }
            ScriptRun::Rig { outcome, files, .. } => {
                assert!(!outcome.result.samples.is_empty(), "{name}");
                assert!(files.csv.exists() && files.summary.exists(), "{name}");
            }
            ScriptRun::RigStudy(rep) => {
                assert!(!rep.runs.is_empty(), "{name}");
                for r in &rep.runs {
                    assert!(
                        r.outcome.is_ok(),
                        "{name}: {}: {:?}",
                        r.protocol.name,
                        r.outcome
                    );
                }
                assert!(
                    rep.summary_csv.exists() && rep.summary_md.exists(),
                    "{name}"
                );
            }
            ScriptRun::Micromotion(rep) => {
                assert!(rep.failures.is_empty(), "{name}: {:?}", rep.failures);
                assert_eq!(rep.rows.len(), 3 * 8, "{name}");
                assert!(rep.table_csv.exists() && rep.table_md.exists(), "{name}");
            }
        }
    }
}

/// The same AP drawer three ways: `tkr run lua/ap_drawer.lua` (CLI), the
/// script through the Rust API, and `TestSpec::ap_drawer` built in Rust
/// (no Lua at all). All bit for bit.
#[test]
fn ap_drawer_is_bit_identical_from_the_cli_the_rust_api_and_testspec() {
    let script = root().join("lua/ap_drawer.lua");
    let s = [("cycles", "0.5"), ("dt", "0.1"), ("axial_n", "400")];
    let cli_out = tmp("cli");
    let status = Command::new(env!("CARGO_BIN_EXE_tkr"))
        .args(["run", script.to_str().unwrap()])
        .args(
            s.iter()
                .flat_map(|(k, v)| ["--set".to_string(), format!("{k}={v}")]),
        )
        .args(["--out", cli_out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let cli_csv = std::fs::read(cli_out.join("ap_drawer.csv")).unwrap();

    let api_out = tmp("api");
    let (_, plan) = Script::load(&script, &sets(&s), Limits::default()).unwrap();
    let Plan::Single(p) = plan else {
        panic!("a single protocol")
    };
    let implant = tkr::protocol::exec::load_implant(&p).unwrap();
    let (r, _, csv) = run_to_csv(&p, implant.clone(), &api_out, None, &mut |_| {}).unwrap();
    r.unwrap();
    assert_eq!(
        std::fs::read(csv).unwrap(),
        cli_csv,
        "CLI and Rust API differ"
    );

    // TestSpec, no Lua.
    use tkr::lua::frame_tests::run_test;
    use tkr::testframe::test_spec::TestSpec;
    let frame = tkr::testframe::TestFrame::new(implant, Default::default()).unwrap();
    let mut spec = TestSpec::ap_drawer(5e-3, 5e-3, 400.0);
    spec.cycles = 0.5;
    spec.sample_interval = 0.1;
    let mut rows = Vec::new();
    run_test(
        &frame,
        &spec,
        &tkr::testframe::run::Method::QuasiStatic { tol: 1e-6 },
        &mut |r| {
            rows.push(r.to_vec());
            Ok(())
        },
    )
    .unwrap();
    let rec = Recording::read_csv(&cli_out.join("ap_drawer.csv")).unwrap();
    let names = tkr::testframe::test_spec::channels(&frame);
    for (k, c) in names.iter().enumerate() {
        let n = &c.name;
        let col = rec.column(n).unwrap();
        assert_eq!(col.len(), rows.len());
        for (a, r) in col.iter().zip(&rows) {
            assert_eq!(a.to_bits(), r[k].to_bits(), "channel {n}");
        }
    }
}

/// Quasi-static, TR-BDF2 and Dormand-Prince agree on a slow drawer within
/// 2 % of the peak force (tolerances: Newton 1e-6 N; rtol 1e-4, atol 1e-7).
#[test]
fn three_methods_agree_on_a_slow_drawer_through_the_script() {
    let script = root().join("lua/ap_drawer.lua");
    let mut forces = Vec::new();
    for solver in ["quasi-static", "trbdf2", "dopri5"] {
        let out = tmp(&format!("solver-{solver}"));
        let s = [
            ("cycles", "0.5"),
            ("freq_hz", "0.25"),
            ("anterior_mm", "2"),
            ("posterior_mm", "2"),
            ("dt", "0.1"),
            ("solver", solver),
        ];
        let ScriptRun::Single { csv, .. } =
            run_script(&script, &sets(&s), &out, SweepOptions::default(), &quiet)
                .unwrap_or_else(|e| panic!("{solver}: {e}"))
        else {
            panic!()
        };
        forces.push(
            Recording::read_csv(&csv)
                .unwrap()
                .column("ap_force")
                .unwrap(),
        );
    }
    let peak = forces[0].iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(peak > 1.0, "the drawer loads the insert: {peak} N");
    for f in &forces[1..] {
        assert_eq!(f.len(), forces[0].len());
        let worst = f
            .iter()
            .zip(&forces[0])
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(worst <= 0.02 * peak, "worst {worst} N vs peak {peak} N");
    }
}

/// Quasi-static frame without gravity: the AP actuator holds the insert
/// carriage against the contact and drives it through the slider's viscous
/// damping, so its force equals the contact force on the femur along X plus
/// c_ap times the prescribed velocity at every sample; SI carries the axial
/// load through the contact; and the symmetric PS design settles at ML = 0.
#[test]
fn actuator_balances_contact_and_symmetric_neutral_is_centred() {
    let src = r#"
        local m = tkr.cycle{lo = -0.004, hi = 0.004, freq = 0.25, cycles = 0.5}
        return tkr.protocol{
          name = "balance", axial = 500, sample_interval = 0.2,
          phases = {{ duration = tkr.duration(m), drive = { ap = tkr.prescribe(m), vv = "free" } }},
        }"#;
    let p = protocol_of(src, &[]);
    let (o, rows) = run_rows(&p).unwrap();
    // Mirror-symmetric up to the spring clustering (as in tests/test_frame.rs).
    assert!(o.neutral.ml.abs() < 5e-5, "neutral ML {}", o.neutral.ml);
    let frame =
        tkr::protocol::exec::build_frame(&p, tkr::protocol::exec::load_implant(&p).unwrap())
            .unwrap();
    let ch = tkr::protocol::exec::channels_of(&p, &frame).unwrap();
    let i = |n: &str| ch.index("test", n).unwrap();
    let (fa, fx, w, fy) = (
        i("ap_force"),
        i("contact_force_x"),
        i("axial_load"),
        i("contact_force_y"),
    );
    let c_ap = frame.mb.coord_spec(frame.c.ap).damping;
    assert!(c_ap > 0.0);
    let tkr::protocol::spec::Driver::Prescribe(m) = &p.phases[0].drivers[0].1 else {
        panic!()
    };
    let peak = rows.iter().fold(0.0f64, |m, r| m.max(r[fa].abs()));
    assert!(peak > 5.0, "{peak}");
    for r in &rows {
        let expected = r[fx] + c_ap * m.eval(r[0]).1;
        assert!(
            (r[fa] - expected).abs() <= 1e-5 * peak,
            "t = {}: {} vs {expected}",
            r[0],
            r[fa]
        );
        // SI carries the axial load through the contact.
        assert!((r[fy] - r[w]).abs() <= 1e-4 * r[w], "{} vs {}", r[fy], r[w]);
    }
}

#[test]
fn a_sweep_is_bit_identical_on_one_and_two_threads() {
    let script = root().join("lua/astm_f1223.lua");
    let s = sets(&[
        ("flexions_deg", "0,30"),
        ("loads_n", "300"),
        ("cycles", "0.5"),
        ("dt", "0.25"),
        ("ie_amplitude_deg", "5"),
    ]);
    let (a, b) = (tmp("threads1"), tmp("threads2"));
    run_script(&script, &s, &a, threads(1), &quiet).unwrap();
    run_script(&script, &s, &b, threads(2), &quiet).unwrap();
    let mut files: Vec<_> = std::fs::read_dir(&a)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    files.sort();
    // Four CSVs, the two summaries and the folder of run records.
    assert_eq!(files.len(), 4 + 2 + 1, "{files:?}");
    for f in files.into_iter().filter(|f| f != ".runs") {
        assert_eq!(
            std::fs::read(a.join(&f)).unwrap(),
            std::fs::read(b.join(&f)).unwrap(),
            "{f:?} differs"
        );
    }
}

/// Two phases: push the insert anteriorly at a constant rate until the AP
/// force passes 15 N (stop rule, then next phase), then hold it there.
#[test]
fn phases_switch_on_a_stop_rule_and_time_runs_on() {
    let src = r#"
        return tkr.protocol{
          name = "push_hold", axial = 300, sample_interval = 0.05,
          phases = {
            { name = "push", duration = 10, drive = { ap = tkr.prescribe(tkr.ramp(0.002)) },
              stop = tkr.when("ap_force", ">", 15, "next") },
            { name = "hold", duration = 0.5, drive = { ap = "lock" } },
          },
        }"#;
    let p = protocol_of(src, &[]);
    let (o, rows) = run_rows(&p).unwrap();
    assert!(o.stopped.is_none(), "{o:?}");
    let n = rows[0].len();
    let (t, ap, f, ph) = (0, 1, 2, n - 1);
    assert!(rows.windows(2).all(|w| w[1][t] > w[0][t]), "time increases");
    let k = rows
        .iter()
        .position(|r| r[ph] == 2.0)
        .expect("second phase ran");
    assert!(rows[k - 1][f] > 15.0 && rows[k - 2][f] <= 15.0);
    // Held: AP stays where the push stopped.
    for r in &rows[k..] {
        assert_eq!(r[ap], rows[k - 1][ap]);
    }
    let t_end = rows.last().unwrap()[t];
    assert!((t_end - (rows[k - 1][t] + 0.5)).abs() < 1e-9, "{t_end}");
}

/// A hook closes a force loop the tables cannot express: a proportional
/// controller on the AP load that drives the insert to 1 mm anterior.
#[test]
fn a_hook_controls_a_load_driven_coordinate() {
    let src = r#"
        local target = 0.001
        return tkr.protocol{
          name = "controller", axial = 300, sample_interval = 0.05,
          phases = {{
            duration = 4, drive = { ap = tkr.controlled(0) },
            hook = function(t, ch, phase)
              return { ap = ch.ap_force + 2e4 * (target - ch.ap) }
            end,
          }},
        }"#;
    let (mut script, plan) = load_src(src, &[], Limits::default()).unwrap();
    let Plan::Single(p) = plan else { panic!() };
    assert_eq!(script.hook_count(), 1);
    let mut rows = Vec::new();
    tkr::protocol::exec::run_protocol(&p, Some(&mut script as &mut dyn Hook), &mut |r| {
        rows.push(r.to_vec());
        Ok(())
    })
    .unwrap();
    let last = rows.last().unwrap();
    assert!((last[1] - 0.001).abs() < 5e-5, "AP {} m", last[1]);
    assert!(
        last[2] > 1.0,
        "the controller pushes anteriorly: {} N",
        last[2]
    );
}

#[test]
fn syntax_and_runtime_errors_name_the_script_and_line() {
    let e = error_of("local x = = 3");
    assert!(
        e.contains("tests/inline.lua:1") && e.contains("syntax"),
        "{e}"
    );
    let e = error_of("local t = nil\n\nreturn t.x");
    assert!(e.contains("tests/inline.lua:3"), "{e}");
    let e = error_of("return os.exit(1)");
    assert!(e.contains("os"), "{e}");
    let e = error_of("return io.open('/etc/passwd')");
    assert!(e.contains("io"), "{e}");
    let e = error_of("return require('x')");
    assert!(e.contains("require"), "{e}");
    let e = error_of("return dofile('/etc/passwd')");
    assert!(e.contains("dofile"), "{e}");
    let e = error_of("return 42");
    assert!(e.contains("must return tkr.protocol"), "{e}");
}

#[test]
fn runaway_scripts_hit_the_instruction_budget_and_memory_limit() {
    let small = Limits {
        memory: 16 << 20,
        instructions: 5_000_000,
        ..Limits::default()
    };
    let e = load_src("while true do end", &[], small)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("instruction budget") && e.contains("inline.lua"),
        "{e}"
    );
    let e = load_src(
        "local t = {} for i = 1, 1e9 do t[i] = string.rep('x', 1024) .. i end",
        &[],
        // string.rep is charged by its count: a budget that lets the
        // allocation run into the memory limit.
        Limits {
            instructions: 1 << 40,
            ..small
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("memory limit"), "{e}");
}

#[test]
fn wrong_types_and_unknown_keys_are_rejected_with_the_line_and_a_suggestion() {
    let e = error_of("return tkr.protocol{\n axial = 300,\n phases = {{ duration = 'ten' }} }");
    assert!(
        e.contains("inline.lua:1") && e.contains("duration") && e.contains("number"),
        "{e}"
    );
    let e = error_of("\nreturn tkr.protocol{ axal = 300, phases = {{ duration = 1 }} }");
    assert!(
        e.contains("inline.lua:2") && e.contains("did you mean 'axial'"),
        "{e}"
    );
    let e = error_of(
        "return tkr.protocol{ axial = 1, phases = {{ duration = 1, drive = { apx = 'free' } }} }",
    );
    assert!(e.contains("did you mean 'ap'"), "{e}");
    let e = error_of(
        "return tkr.protocol{ axial = 1, solver = 'trbfd2', phases = {{ duration = 1 }} }",
    );
    assert!(e.contains("did you mean 'trbdf2'"), "{e}");
    let e = error_of(
        "return tkr.protocol{ axial = 1, solver = 'trbdf2', velocity_atol = -1, phases = {{ duration = 1 }} }",
    );
    assert!(e.contains("velocity_atol"), "{e}");
    let p = protocol_of(
        "return tkr.protocol{ axial = 1, solver = 'trbdf2', atol = 1e-6, velocity_atol = 2e-5, phases = {{ duration = 1 }} }",
        &[],
    );
    match &p.method {
        tkr::testframe::run::Method::Dynamic { options, .. } => {
            assert_eq!((options.atol, options.velocity_atol), (1e-6, Some(2e-5)))
        }
        m => panic!("{m:?}"),
    }
    // lua/ap_drawer.lua passes its tolerance parameters on (and so does the
    // FMU, whose parameters are the default script's).
    let src = std::fs::read_to_string("lua/ap_drawer.lua").unwrap();
    let set = [
        ("solver", "trbdf2"),
        ("rtol", "1e-3"),
        ("atol", "1e-5"),
        ("velocity_atol", "3e-4"),
    ];
    let (_, plan) = load_src(&src, &set, Limits::default()).unwrap();
    let Plan::Single(p) = plan else { panic!() };
    match &p.method {
        tkr::testframe::run::Method::Dynamic { options, .. } => assert_eq!(
            (options.rtol, options.atol, options.velocity_atol),
            (1e-3, 1e-5, Some(3e-4))
        ),
        m => panic!("{m:?}"),
    }
    let (_, plan) = load_src(&src, &[("solver", "trbdf2")], Limits::default()).unwrap();
    let Plan::Single(p) = plan else { panic!() };
    match &p.method {
        tkr::testframe::run::Method::Dynamic { options, .. } => assert_eq!(
            (options.rtol, options.atol, options.velocity_atol),
            (1e-4, 1e-7, None)
        ),
        m => panic!("{m:?}"),
    }
    let e = error_of("return tkr.protocol{ axial = 1, phases = {{ duration = 1, drive = { ap = tkr.ramp(1) } }} }");
    assert!(e.contains("tkr.prescribe"), "{e}");
    // --set of a parameter the script does not declare.
    let src = "local p = tkr.params{ cycles = 3 }\nreturn tkr.protocol{ axial = 1, phases = {{ duration = p.cycles }} }";
    let e = load_src(src, &[("cylces", "1")], Limits::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("did you mean 'cycles'"), "{e}");
    let e = load_src(src, &[("cycles", "many")], Limits::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("cycles=many") && e.contains("number"), "{e}");
    assert_eq!(protocol_of(src, &[("cycles", "2")]).phases[0].duration, 2.0);
}

#[test]
fn unknown_channels_and_nan_profiles_are_rejected_when_the_run_starts() {
    let src =
        r#"return tkr.protocol{ axial = 300, record = {"ap_forse"}, phases = {{ duration = 1 }} }"#;
    let e = run_rows(&protocol_of(src, &[])).unwrap_err().to_string();
    assert!(e.contains("did you mean 'ap_force'"), "{e}");

    let e =
        error_of("return tkr.protocol{ axial = tkr.constant(0/0), phases = {{ duration = 1 }} }");
    assert!(e.contains("finite"), "{e}");
    // Finite coefficients, but the axial load overflows during the run.
    let src = r#"return tkr.protocol{ name = "overflow", axial = tkr.polynomial{300, 0, 1e308},
        sample_interval = 0.5, phases = {{ name = "load", duration = 3 }} }"#;
    let e = run_rows(&protocol_of(src, &[])).unwrap_err().to_string();
    assert!(
        e.contains("phase 1 ('load')") && e.contains("axial profile is not finite"),
        "{e}"
    );
}

#[test]
fn cli_runs_a_script_and_reports_bad_input_on_stderr() {
    let bin = env!("CARGO_BIN_EXE_tkr");
    let o = Command::new(bin)
        .args(["run", "lua/ap_drawer.lua", "--set", "cycels=1"])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("did you mean 'cycles'"), "{err}");
    let o = Command::new(bin)
        .args(["run", "lua/no_such_script.lua"])
        .current_dir(root())
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no_such_script.lua"));
}

/// Typed settings (the FMU's parameters) reach `tkr.params` as the values
/// they are; a value of the wrong type is refused naming the parameter.
#[test]
fn typed_settings_keep_their_type() {
    use tkr::lua::Setting;
    let path = root().join("lua/ap_drawer.lua");
    let models = tkr::implants::models_dir();
    let load = |sets: &[(&str, Setting)]| {
        let sets: Vec<(String, Setting)> = sets
            .iter()
            .map(|(k, v)| (k.to_string(), v.clone()))
            .collect();
        Script::load_built_typed(&path, &sets, Limits::default(), &models)
    };
    let x = 0.1 + 0.2; // not a short decimal: kept to the last bit
    let (_, built) = load(&[
        ("axial_n", Setting::Number(x * 1000.0)),
        ("compliance", Setting::Bool(true)),
        ("free", Setting::Text("ml,vv".into())),
    ])
    .unwrap();
    let tkr::lua::Built::Frame(Plan::Single(p)) = built else {
        panic!("a protocol")
    };
    assert!(p.model.frame.compliance);
    assert!(p
        .params
        .iter()
        .any(|(k, v)| k == "axial_n" && v == &format!("{}", x * 1000.0)));
    let e = load(&[("compliance", Setting::Number(1.0))])
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("--set compliance=1: expected true or false"),
        "{e}"
    );
    let e = load(&[("axial_n", Setting::Bool(true))])
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("--set axial_n=true: expected a finite number"),
        "{e}"
    );
}

#[test]
fn a_tensile_axial_load_is_refused_by_name() {
    let drawer = Path::new(env!("CARGO_MANIFEST_DIR")).join("lua/ap_drawer.lua");
    let e = Script::load(&drawer, &sets(&[("axial_n", "-300")]), Limits::default())
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("axial_n = -300") && e.contains(">= 0 N"), "{e}");
    // A profile that turns tensile part-way through a phase (300 N falling
    // 100 N/s over 4 s crosses 0 at 3 s) is refused naming the phase.
    let src = r#"return tkr.protocol { name = "pull", axial = tkr.table { t = { 0, 4 }, v = { 300, -100 } },
        phases = { { name = "hold", duration = 4, drive = { ap = tkr.lock(0) } } } }"#;
    let e = load_src(src, &[], Limits::default())
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("phase 1 ('hold')") && e.contains("axial") && e.contains(">= 0 N"),
        "{e}"
    );
}
