//! Messages a user reads, read back: the "did you mean" hint in one form,
//! articles, plurals, rounded angles, "file not found", and Lua's `print`
//! formatting values as Lua does. Each case was once garbled.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use tkr::cosim::instance::{Instance, Value};
use tkr::lua::{Limits, Script};
use tkr::protocol::exec::Hook;
use tkr::protocol::spec::{unknown, Plan};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-messages-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// No message may carry these: the shapes of the old garbling.
fn clean(e: &str) {
    for bad in [
        "expected did you mean",
        "? one of",
        " a integer",
        " a undefined",
        "os error",
        "1 runs",
        "Integer(",
        "Boolean(",
        "Table(Ref",
        "fmi2DoStep: fmi2DoStep",
    ] {
        assert!(!e.contains(bad), "'{bad}' in:\n{e}");
    }
}

#[test]
fn unknown_names_get_one_hint_after_what_was_expected() {
    let e = unknown("ctx", "coordinate", "apx", &["ap", "ml", "ie"]).to_string();
    assert_eq!(
        e,
        "ctx: parameter `coordinate` = 'apx': expected one of ap, ml, ie (did you mean 'ap'?)"
    );
    clean(&e);
    // One valid name: no "one of".
    let e = unknown("ctx", "coordinate", "apx", &["ap"]).to_string();
    assert_eq!(
        e,
        "ctx: parameter `coordinate` = 'apx': expected 'ap' (did you mean 'ap'?)"
    );
    // Through a script: a misspelt drive coordinate.
    let e = Script::from_source(
        "return tkr.protocol{ axial = 1, phases = {{ duration = 1, drive = { apx = 'free' } }} }",
        Path::new("hint.lua"),
        &[],
        Limits::default(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("unknown key 'apx' (did you mean 'ap'?)"), "{e}");
    clean(&e);
}

#[test]
fn a_hook_that_returns_a_number_is_named_with_its_article() {
    let src = r#"
        return tkr.protocol{
          name = "bad_hook", axial = 300, sample_interval = 0.25,
          phases = {{ duration = 1, drive = { ap = tkr.controlled(0) },
                      hook = function() return 5 end }},
        }"#;
    let (mut script, plan) =
        Script::from_source(src, Path::new("hook.lua"), &[], Limits::default()).unwrap();
    let Plan::Single(p) = plan else {
        panic!("a single protocol")
    };
    let r =
        tkr::protocol::exec::run_protocol(&p, Some(&mut script as &mut dyn Hook), &mut |_| Ok(()));
    let e = match r {
        Err(e) => e.to_string(),
        Ok(o) => o.stopped.expect("the run stops on the hook's error"),
    };
    assert!(
        e.contains("hook: returned an integer; expected nil or a table"),
        "{e}"
    );
    clean(&e);
}

/// A misspelt channel inside a hook is named with the closest channel,
/// instead of reading as nil.
#[test]
fn a_misspelt_channel_in_a_hook_gets_the_hint() {
    let src = r#"
        return tkr.protocol{
          name = "typo", axial = 300, sample_interval = 0.25,
          phases = {{ duration = 1, drive = { ap = tkr.controlled(0) },
                      hook = function(t, ch) return { ap = -ch.ap_forc } end }},
        }"#;
    let (mut script, plan) =
        Script::from_source(src, Path::new("typo.lua"), &[], Limits::default()).unwrap();
    let Plan::Single(p) = plan else {
        panic!("a single protocol")
    };
    let e =
        tkr::protocol::exec::run_protocol(&p, Some(&mut script as &mut dyn Hook), &mut |_| Ok(()))
            .unwrap_err()
            .to_string();
    assert!(
        e.contains("unknown channel 'ap_forc' (did you mean 'ap_force'?)"),
        "{e}"
    );
    assert!(e.contains("typo.lua"), "names the script: {e}");
    clean(&e);
}

#[test]
fn numbers_in_messages_are_rounded_to_what_was_meant() {
    assert_eq!(tkr::output::short(29.999999999999996), "30");
    assert_eq!(tkr::output::short(30f64.to_radians().to_degrees()), "30");
    assert_eq!(tkr::output::short(0.1 + 0.2), "0.3");
    assert_eq!(tkr::output::short(-1.5e-7), "-0.00000015");
    assert_eq!(tkr::output::short(f64::NAN), "NaN");
    assert_eq!(tkr::output::with_article("integer"), "an integer");
    assert_eq!(tkr::output::with_article("table"), "a table");
    assert_eq!(tkr::output::with_article("nil"), "nil");
}

/// An FMU resources folder over the repository's `lua/` and `models/`.
fn resources() -> PathBuf {
    let d = tmp("resources");
    let (vars, _) = tkr::cosim::variables::build_table(
        &root().join("lua/ap_drawer.lua"),
        &[root().join("lua/pcl_laxity.lua")],
        &root().join("models"),
    )
    .unwrap();
    std::fs::write(
        d.join("variables.tsv"),
        tkr::cosim::variables::write_table(&vars),
    )
    .unwrap();
    for sub in ["lua", "models"] {
        std::os::unix::fs::symlink(root().join(sub), d.join(sub)).unwrap();
    }
    d
}

#[test]
fn the_fmu_names_a_missing_protocol_as_not_found_with_one_hint() {
    let res = resources();
    let mut inst = Instance::new("messages", &res).unwrap();
    let vr = inst
        .variables()
        .iter()
        .find(|v| v.name == "protocol")
        .unwrap()
        .vr;
    inst.set(vr, Value::String("ap_drawr.lua".into())).unwrap();
    inst.setup_experiment(0.0).unwrap();
    inst.enter_initialization_mode().unwrap();
    let e = inst.exit_initialization_mode().err().unwrap().to_string();
    assert!(e.contains("file not found"), "{e}");
    assert!(e.contains("(did you mean 'ap_drawer.lua'?)"), "{e}");
    clean(&e);
}

fn tkr_cli(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_tkr"))
        .args(args)
        .current_dir(root())
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn the_cli_says_file_not_found_and_counts_runs_in_words() {
    let dir = tmp("cli");
    let missing = dir.join("missing.lua");
    let (ok, e) = tkr_cli(&[
        "run",
        missing.to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    assert!(!ok && e.contains("missing.lua: file not found"), "{e}");
    clean(&e);
    // A one-run sweep over a script that stops at once.
    std::fs::write(
        dir.join("one.lua"),
        "local p = tkr.params{ n = 1 }\nerror('stop here')",
    )
    .unwrap();
    let sweep = dir.join("one.toml");
    std::fs::write(
        &sweep,
        "name = \"one\"\nscript = \"one.lua\"\n[grid]\nn = [1]\n",
    )
    .unwrap();
    let (ok, e) = tkr_cli(&[
        "sweep",
        sweep.to_str().unwrap(),
        "--out",
        dir.join("s").to_str().unwrap(),
    ]);
    assert!(!ok && e.contains("sweep 'one': 1 run of "), "{e}");
    assert!(e.contains("stop here"), "{e}");
    clean(&e);
}

#[test]
fn print_shows_lua_values_as_lua_would() {
    let dir = tmp("print");
    let script = dir.join("print.lua");
    std::fs::write(
        &script,
        "print(1, false, nil, 2.5, 'text', {}, setmetatable({}, { __tostring = function() return 'custom' end }))\nerror('done')",
    )
    .unwrap();
    let (_, e) = tkr_cli(&[
        "run",
        script.to_str().unwrap(),
        "--out",
        dir.join("o").to_str().unwrap(),
    ]);
    let line = e
        .lines()
        .find(|l| l.contains("] 1\t"))
        .unwrap_or_else(|| panic!("no print line in:\n{e}"));
    let (tag, values) = line.split_once("] ").unwrap();
    assert!(tag.ends_with("print.lua"), "{line}");
    let v: Vec<&str> = values.split('\t').collect();
    assert_eq!(&v[..5], &["1", "false", "nil", "2.5", "text"], "{line}");
    assert!(v[5].starts_with("table: 0x"), "{line}");
    assert_eq!(v[6], "custom", "{line}");
    clean(&e);
}
