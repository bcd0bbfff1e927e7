//! Hostile protocol scripts inside tkr.fmu: each attack ends within 2 s in
//! fmi2Error with the limit named in the log, whether it runs when the
//! script loads (fmi2ExitInitializationMode) or in a per-sample hook
//! (fmi2DoStep); the instance then takes fmi2Reset, runs the default
//! protocol, and frees. (The same attacks under `tkr run` and `tkr sweep`:
//! tests/lua_sandbox.rs.)

use std::time::{Duration, Instant};

mod common;
use common::host::{fmu, vr, Inst, ERROR, OK};

const BOUND: Duration = Duration::from_secs(2);

/// (what, script body, the limit its error must name).
const ATTACKS: [(&str, &str, &str); 6] = [
    (
        "pcall loop",
        "while true do pcall(function() while true do end end) end",
        "instruction budget",
    ),
    (
        "xpcall handler that never returns",
        "while true do xpcall(function() error('x') end, function() while true do end end) end",
        "instruction budget",
    ),
    (
        "finalizer",
        "setmetatable({}, { __gc = function() while true do end end })",
        "finalizers (__gc) are not allowed",
    ),
    (
        "backtracking pattern",
        r#"local a = string.find(string.rep("a", 300), string.rep(".-", 10) .. "b")"#,
        "matching steps",
    ),
    (
        "string.rep of the empty string",
        r#"local s = string.rep("", 1e15)"#,
        "instruction budget",
    ),
    (
        "error object whose __tostring never returns",
        "error(setmetatable({}, { __tostring = function() while true do end end }))",
        "instruction budget",
    ),
];

fn dir() -> std::path::PathBuf {
    let d = fmu().dir.parent().unwrap().join("hostile");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// After the error: fmi2Reset, then the default protocol initialises.
fn still_usable(i: &Inst, what: &str) {
    assert_eq!(i.call("fmi2Reset"), OK, "{what}: reset: {:?}", i.log());
    assert_eq!(i.set_real(vr("cycles"), 0.5), OK);
    assert_eq!(i.init(), OK, "{what}: default protocol: {:?}", i.log());
}

#[test]
fn an_attack_when_the_script_loads_is_an_fmi2error_naming_the_limit() {
    for (k, (what, body, limit)) in ATTACKS.iter().enumerate() {
        let script = dir().join(format!("load{k}.lua"));
        std::fs::write(&script, body).unwrap();
        let i = Inst::new();
        assert_eq!(i.set_string(vr("protocol"), script.to_str().unwrap()), OK);
        let t0 = Instant::now();
        assert_eq!(i.init(), ERROR, "{what}");
        let took = t0.elapsed();
        let m = i.last_log();
        assert!(
            m.contains("fmi2ExitInitializationMode") && m.contains(limit),
            "{what}: {m}"
        );
        assert!(took < BOUND, "{what}: {took:?}: {m}");
        eprintln!("{what}: {took:?}");
        still_usable(&i, what);
        let log = i.free();
        assert!(!log.iter().any(|l| l.contains("panic")), "{what}: {log:?}");
    }
}

#[test]
fn an_attack_in_a_hook_is_an_fmi2error_naming_the_limit() {
    for (k, (what, body, limit)) in ATTACKS.iter().enumerate() {
        let script = dir().join(format!("hook{k}.lua"));
        std::fs::write(
            &script,
            format!(
                r#"
                return tkr.protocol{{
                  name = "hostile", axial = 300, sample_interval = 0.25,
                  phases = {{{{
                    duration = 1, drive = {{ ap = tkr.controlled(0) }},
                    hook = function(t, ch, phase)
                      do {body} end
                      return {{ ap = 0 }}
                    end,
                  }}}},
                }}"#
            ),
        )
        .unwrap();
        let i = Inst::new();
        assert_eq!(i.set_string(vr("protocol"), script.to_str().unwrap()), OK);
        assert_eq!(i.init(), OK, "{what}: {:?}", i.log());
        let t0 = Instant::now();
        let mut status = OK;
        let mut t = 0.0;
        while status == OK && t < 1.0 {
            status = i.step(t, 0.25);
            t += 0.25;
        }
        let took = t0.elapsed();
        assert_eq!(status, ERROR, "{what}: {:?}", i.log());
        let m = i.last_log();
        assert!(m.contains("fmi2DoStep") && m.contains(limit), "{what}: {m}");
        assert!(took < BOUND, "{what}: {took:?}: {m}");
        eprintln!("{what} (hook): {took:?}");
        still_usable(&i, what);
        drop(i.free());
    }
}
