//! Hostile protocol scripts inside tkr.fmu: each attack ends within 2 s in
//! fmi2Error with the limit named in the log, whether it runs when the
//! script loads (fmi2ExitInitializationMode) or in a per-sample hook
//! (fmi2DoStep); the instance then takes fmi2Reset, runs the default
//! protocol, and frees. The attacks are tests/hostile/mod.rs, the ones
//! tests/lua_sandbox.rs runs under `tkr run` and `tkr sweep`.

use std::time::{Duration, Instant};

mod common;
use common::host::{fmu, vr, Inst, ERROR, OK};

const BOUND: Duration = Duration::from_secs(2);

#[path = "../../tests/hostile/mod.rs"]
mod hostile;
use hostile::{attacks, hook_protocol};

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
    for (k, (what, body, limit)) in attacks().into_iter().enumerate() {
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
    for (k, (what, body, limit)) in attacks().into_iter().enumerate() {
        let script = dir().join(format!("hook{k}.lua"));
        std::fs::write(&script, hook_protocol(body)).unwrap();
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
