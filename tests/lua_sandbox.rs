//! Hostile protocol scripts: every attack on the sandbox ends quickly with a
//! clear error that names the limit it hit, when the script is loaded, in a
//! per-sample hook, under `tkr run` and under `tkr sweep`. (The FMU's side
//! is in fmu/tests/sandbox.rs.)

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use tkr::lua::{Limits, Script};
use tkr::protocol::exec::Hook;
use tkr::protocol::spec::Plan;

/// An attack must end within this (the issue's bound); a run that has not
/// ended after `HANG` is reported as a hang.
const BOUND: Duration = Duration::from_secs(2);
const HANG: Duration = Duration::from_secs(30);

mod hostile;
use hostile::{attacks, hook_protocol, BUDGET, FINALIZER, TIME};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-sandbox-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Run `f` on its own thread; its result and how long it took, or a
/// failure naming `what` if it hangs.
fn timed<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> (T, Duration) {
    let (tx, rx) = mpsc::channel();
    let t0 = Instant::now();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    match rx.recv_timeout(HANG) {
        Ok(v) => (v, t0.elapsed()),
        Err(_) => panic!("{what}: still running after {HANG:?}"),
    }
}

fn check(what: &str, err: &str, limit: &str, took: Duration) {
    assert!(
        err.contains(limit),
        "{what}: the error should name '{limit}':\n{err}"
    );
    assert!(
        took < BOUND,
        "{what}: took {took:?}, over {BOUND:?}:\n{err}"
    );
    eprintln!("{what}: {took:?}: {err}");
}

#[test]
fn every_attack_ends_with_the_limit_named_when_the_script_loads() {
    for (what, src, limit) in attacks() {
        let (r, took) = timed(what, move || {
            Script::from_source(src, Path::new("hostile.lua"), &[], Limits::default())
                .err()
                .map(|e| e.to_string())
        });
        let e = r.unwrap_or_else(|| panic!("{what}: the script loaded"));
        assert!(e.contains("hostile.lua"), "{what}: names the script: {e}");
        check(what, &e, limit, took);
    }
}

#[test]
fn every_attack_in_a_hook_stops_the_run_with_the_limit_named() {
    for (what, body, limit) in attacks() {
        if limit == FINALIZER {
            // setmetatable's check is the same in a hook; its loop behind
            // pcall is the case that matters.
            continue;
        }
        let src = hook_protocol(body);
        let (mut script, plan) =
            Script::from_source(&src, Path::new("hostile.lua"), &[], Limits::default())
                .unwrap_or_else(|e| panic!("{what}: {e}"));
        let Plan::Single(p) = plan else {
            panic!("{what}: a single protocol")
        };
        let mut timed_hook = FirstCall {
            script: &mut script,
            first: None,
        };
        let r = tkr::protocol::exec::run_protocol(
            &p,
            Some(&mut timed_hook as &mut dyn Hook),
            &mut |_| Ok(()),
        );
        // From the first hook call: the drawer's set-up before it is not
        // the attack's.
        let took = timed_hook.first.expect("the hook was called").elapsed();
        let e = match r {
            Err(e) => e.to_string(),
            Ok(o) => o
                .stopped
                .unwrap_or_else(|| panic!("{what}: the run finished")),
        };
        assert!(e.contains("hook"), "{what}: names the hook: {e}");
        check(what, &e, limit, took);
    }
}

/// A hook that notes when it was first called.
struct FirstCall<'a> {
    script: &'a mut Script,
    first: Option<Instant>,
}

impl Hook for FirstCall<'_> {
    fn call(
        &mut self,
        hook: usize,
        phase: &str,
        names: &[String],
        row: &[f64],
    ) -> tkr::error::Result<Vec<(String, f64)>> {
        self.first.get_or_insert_with(Instant::now);
        self.script.call(hook, phase, names, row)
    }
}

#[test]
fn the_budget_is_shared_with_nested_loads() {
    let dir = tmp("nested");
    // Each script alone stays under the budget; the chain does not.
    let spend = "local x = 0 for i = 1, 5e6 do x = x + i end";
    std::fs::write(
        dir.join("child.lua"),
        format!("{spend}\nreturn tkr.protocol{{ axial = 300, phases = {{{{ duration = 1 }}}} }}"),
    )
    .unwrap();
    let parent = format!(
        "{spend}\nlocal p = tkr.load_protocol('child.lua')\nlocal q = tkr.load_protocol('child.lua')\nreturn p"
    );
    let limits = Limits {
        instructions: 20_000_000,
        ..Limits::default()
    };
    // The loop is two instructions per turn (add, forloop): 10 M for each
    // script, 30 M for the chain.
    if let Err(e) = Script::from_source(spend, &dir.join("alone.lua"), &[], limits) {
        let e = e.to_string();
        assert!(!e.contains(BUDGET), "one script alone: {e}");
    }
    let e = Script::from_source(&parent, &dir.join("parent.lua"), &[], limits)
        .err()
        .map(|e| e.to_string())
        .expect("the chain of loads must exceed the shared budget");
    assert!(e.contains(BUDGET), "{e}");
}

#[test]
fn the_wall_clock_limit_stops_what_the_budget_allows() {
    let limits = Limits {
        instructions: u64::MAX,
        time: Duration::from_millis(300),
        ..Limits::default()
    };
    let (e, took) = timed("wall clock", move || {
        Script::from_source(
            "while true do pcall(function() while true do end end) end",
            Path::new("slow.lua"),
            &[],
            limits,
        )
        .err()
        .map(|e| e.to_string())
        .unwrap()
    });
    check("wall clock", &e, TIME, took);
    assert!(took >= Duration::from_millis(300), "{took:?}");
}

#[test]
fn coroutines_are_not_loaded() {
    let e = Script::from_source(
        "local co = coroutine.wrap(function() while true do end end) co()",
        Path::new("co.lua"),
        &[],
        Limits::default(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("coroutine"), "{e}");
}

/// `require` reaches the built-in modules only: a module runs once and its
/// value is kept; any other name, a path above all, is an error that says
/// what can be required.
#[test]
fn require_reaches_only_the_built_in_modules() {
    let load = |src: &str| {
        Script::from_source(src, Path::new("req.lua"), &[], Limits::default()).map(|_| ())
    };
    load(
        r#"local a = require "tkr.frame_test"
           local b = require("tkr.frame_test")
           assert(type(a) == "table" and rawequal(a, b), "kept")
           assert(type(a.protocol) == "function")
           return tkr.protocol{ name = "r", axial = 300,
             phases = {{ duration = 1, drive = a.secondary("ml", { "ml", "vv" }) }} }"#,
    )
    .unwrap();
    for (name, hint) in [
        ("os", None),
        ("tkr.frame_tset", Some("did you mean 'tkr.frame_test'?")),
        ("../../etc/passwd", None),
        ("/etc/passwd", None),
        ("lua/ap_drawer.lua", None),
    ] {
        let e = load(&format!("return require '{name}'"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("require: no built-in module '{name}'"))
                && e.contains("scripts can require 'tkr.frame_test' (they cannot load files)"),
            "{name}: {e}"
        );
        if let Some(h) = hint {
            assert!(e.contains(h), "{name}: {e}");
        }
    }
    let e = load("return require(42)").unwrap_err().to_string();
    assert!(
        e.contains("expected a module name")
            && (e.contains("a number") || e.contains("an integer")),
        "{e}"
    );
}

/// A protocol built inside a module names the calling script as its
/// origin (the script's text is then an input of a sweep's run record),
/// with the line when the call is not a tail call, without one when it is.
#[test]
fn a_protocol_built_in_a_module_names_the_script() {
    let dir = tmp("module_origin");
    let body = |ret: &str| {
        format!(
            "local ft = require \"tkr.frame_test\"\nlocal p = tkr.params(ft.defaults {{}})\n{ret} ft.protocol(\"m\", p, {{ duration = 1 }})\n"
        )
    };
    let tail = dir.join("tail.lua");
    std::fs::write(&tail, body("return")).unwrap();
    let kept = dir.join("kept.lua");
    std::fs::write(&kept, body("local x =") + "return x\n").unwrap();
    let origin = |path: &Path| {
        let (_, plan) = Script::load(path, &[], Limits::default()).unwrap();
        let Plan::Single(p) = plan else { panic!() };
        p.origin
    };
    assert_eq!(origin(&tail), tail.display().to_string());
    assert_eq!(origin(&kept), format!("{}:3", kept.display()));
}

/// The drawer and the rotation share their definition: a bad `free` names
/// the script's own DOFs, and the rotation now takes the tolerances and a
/// stop rule as the drawer does.
#[test]
fn the_frame_tests_share_one_definition() {
    let load = |script: &str, sets: &[(&str, &str)]| {
        let sets: Vec<(String, String)> = sets
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        Script::load(&root().join("lua").join(script), &sets, Limits::default())
    };
    let e = load("ie_rotation.lua", &[("free", "ie")])
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("unknown secondary DOF 'ie' (expected ml, vv or ap)"),
        "{e}"
    );
    let e = load("ap_drawer.lua", &[("free", "ap")])
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("unknown secondary DOF 'ap' (expected ml, vv or ie)"),
        "{e}"
    );
    let (_, plan) = load(
        "ie_rotation.lua",
        &[
            ("solver", "trbdf2"),
            ("atol", "1e-6"),
            ("stop_torque_nm", "2"),
        ],
    )
    .unwrap();
    let Plan::Single(p) = plan else { panic!() };
    let text = format!("{:?}", p.method);
    assert!(text.contains("atol: 1e-6"), "{text}");
    assert_eq!(p.phases[0].stops.len(), 2, "|IE torque| > 2 N m either way");
    assert_eq!(p.phases[0].stops[0].channel, "ie_torque");
}

/// A script that loads itself stops at the nesting limit, and the limit is
/// the interpreter's own (a second load on the same thread starts at 0).
#[test]
fn a_script_that_loads_itself_stops_at_the_nesting_limit() {
    let dir = tmp("self_load");
    let path = dir.join("self.lua");
    std::fs::write(&path, "return tkr.load_protocol(\"self.lua\")\n").unwrap();
    for _ in 0..2 {
        let e = Script::load(&path, &[], Limits::default())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("nested more than 4 deep"), "{e}");
    }
    let ok = dir.join("ok.lua");
    std::fs::write(
        &ok,
        "return tkr.protocol{ name = \"ok\", axial = 300, phases = {{ duration = 1 }} }\n",
    )
    .unwrap();
    Script::load(&ok, &[], Limits::default()).unwrap();
}

/// Legitimate uses of the guarded functions still work.
#[test]
fn guarded_library_functions_behave_as_lua_documents() {
    let src = r#"
        local parts = {}
        for x in string.gmatch("ml, vv ,ie", "[^,%s]+") do parts[#parts + 1] = x end
        assert(table.concat(parts, "|") == "ml|vv|ie")
        assert(("  pad  "):match("^%s*(.-)%s*$") == "pad")
        assert(string.find("abc", "b", 1, true) == 2)
        local s, n = string.gsub("a-b-c", "-", "+")
        assert(s == "a+b+c" and n == 2)
        assert(string.rep("ab", 3, ",") == "ab,ab,ab")
        local t = { 3, 1, 2 }
        table.sort(t)
        table.insert(t, 1, 0)
        assert(table.remove(t, 1) == 0 and table.concat(t, ",") == "1,2,3")
        assert(table.concat(table.move({ 1, 2, 3 }, 1, 3, 2, {}), ",", 2, 4) == "1,2,3")
        local ok, e = pcall(error, "caught")
        assert(not ok and e:find("caught"))
        local ok2, e2 = xpcall(function() error("x") end, function(m) return "handled: " .. m end)
        assert(not ok2 and e2:find("handled"))
        local mt = setmetatable({}, { __index = function() return 7 end })
        assert(mt.anything == 7)
        local a = math.random()
        return tkr.protocol{ axial = 300, phases = {{ duration = 1 }}, name = string.format("r%.17g", a) }
    "#;
    let name = |_: ()| match Script::from_source(src, Path::new("ok.lua"), &[], Limits::default())
        .unwrap_or_else(|e| panic!("{e}"))
        .1
    {
        Plan::Single(p) => p.name,
        Plan::Sweep(_) => panic!("a single protocol"),
    };
    // math.random starts from a fixed seed: the same protocol every run.
    assert_eq!(name(()), name(()));
    // The library's own argument errors still name the function.
    let e = Script::from_source(
        "string.rep()",
        Path::new("args.lua"),
        &[],
        Limits::default(),
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("bad argument #1 to 'rep'"), "{e}");
}

fn tkr_bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tkr"));
    c.current_dir(root())
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

/// Run the CLI; its stderr, exit status and run time (killed after HANG).
fn run_cli(what: &str, args: &[&str]) -> (String, bool, Duration) {
    let mut child = tkr_bin().args(args).spawn().unwrap();
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let took = t0.elapsed();
            let out = child.wait_with_output().unwrap();
            return (
                String::from_utf8_lossy(&out.stderr).to_string(),
                status.success(),
                took,
            );
        }
        if t0.elapsed() > HANG {
            let _ = child.kill();
            panic!("{what}: tkr {args:?} still running after {HANG:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn tkr_run_and_tkr_sweep_end_every_attack_with_the_limit_named() {
    let dir = tmp("cli");
    for (k, (what, body, limit)) in attacks().into_iter().enumerate() {
        // Under `tkr run`: the attack as the script.
        let script = dir.join(format!("attack{k}.lua"));
        std::fs::write(&script, body).unwrap();
        let out = dir.join(format!("run{k}"));
        let (err, ok, took) = run_cli(
            what,
            &[
                "run",
                script.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert!(!ok, "{what}: tkr run succeeded");
        check(&format!("tkr run: {what}"), &err, limit, took);
        // Under `tkr sweep`: a sweep file over a script that declares a
        // parameter, then attacks.
        let swept = dir.join(format!("swept{k}.lua"));
        std::fs::write(
            &swept,
            format!("local p = tkr.params{{ n = 1 }}\ndo {body} end\nreturn tkr.protocol{{ axial = 300, phases = {{{{ duration = 1 }}}} }}"),
        )
        .unwrap();
        let sweep = dir.join(format!("sweep{k}.toml"));
        std::fs::write(
            &sweep,
            format!("name = \"hostile\"\nscript = \"swept{k}.lua\"\n[grid]\nn = [1]\n"),
        )
        .unwrap();
        let out = dir.join(format!("sweep{k}"));
        let (err, ok, took) = run_cli(
            what,
            &[
                "sweep",
                sweep.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
        );
        assert!(!ok, "{what}: tkr sweep succeeded");
        check(&format!("tkr sweep: {what}"), &err, limit, took);
    }
}

#[test]
fn the_cli_sets_the_time_limit_and_rejects_a_bad_one() {
    let dir = tmp("cli-time");
    let script = dir.join("slow.lua");
    std::fs::write(
        &script,
        "while true do pcall(function() while true do end end) end",
    )
    .unwrap();
    let (err, ok, _) = run_cli(
        "bad limit",
        &["--lua-time-limit", "-1", "run", script.to_str().unwrap()],
    );
    assert!(!ok && err.contains("--lua-time-limit"), "{err}");
    let (err, ok, _) = run_cli(
        "short limit",
        &[
            "--lua-time-limit",
            "0.05",
            "run",
            script.to_str().unwrap(),
            "--out",
            dir.join("out").to_str().unwrap(),
        ],
    );
    assert!(!ok, "{err}");
    // 0.05 s is reached long before the 50 M instruction budget.
    assert!(err.contains("time limit of 0.05 s"), "{err}");
}
