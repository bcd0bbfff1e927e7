//! A panic inside the FMU is caught: the call returns fmi2Error with a
//! logged message, the host process lives on, and the instance still takes
//! what FMI allows after an error (the getters, fmi2Reset,
//! fmi2FreeInstance). Nothing in the engine panics on purpose, so the
//! panics come from the test hook `TKR_FMU_PANIC=<fmi2 function>`
//! (`tkr_fmu::PANIC_HOOK`, docs/fmu.md), read when an instance is created.
//! One test: it sets the process environment.

mod common;
use common::host::{vr, Inst, DISCARD, ERROR, OK};

/// An instance created with the hook naming `func`.
fn with_panic_in(func: &str) -> Inst {
    std::env::set_var(tkr_fmu::PANIC_HOOK, func);
    let i = Inst::new();
    std::env::remove_var(tkr_fmu::PANIC_HOOK);
    i
}

fn short(i: &Inst) {
    assert_eq!(i.set_real(vr("cycles"), 0.5), OK);
    assert_eq!(i.set_real(vr("dt"), 0.2), OK);
}

fn assert_caught(i: &Inst, func: &str) {
    let m = i.last_log();
    assert!(
        m.starts_with(&format!(
            "[3 logStatusError] {func}: internal error (panic caught: "
        )) && m.contains("TKR_FMU_PANIC"),
        "{func}: {m}"
    );
}

#[test]
fn a_panic_inside_a_call_is_an_fmi2_error_and_the_instance_survives() {
    // In a step: fmi2Error, the Error state (getters yes, steps and
    // fmi2Terminate no), then fmi2Reset and a fresh run.
    let i = with_panic_in("fmi2DoStep");
    assert!(!i.c.is_null(), "{:?}", i.log());
    short(&i);
    assert_eq!(i.init(), OK, "{:?}", i.log());
    let (s, f0) = i.get_real(vr("ap_force"));
    assert_eq!(s, OK);
    assert_eq!(i.step(0.0, 0.2), ERROR);
    assert_caught(&i, "fmi2DoStep");
    let (s, f1) = i.get_real(vr("ap_force"));
    assert_eq!(s, OK, "fmi2GetReal in the Error state: {:?}", i.log());
    assert_eq!(f1.to_bits(), f0.to_bits(), "the state before the step");
    assert_eq!(i.step(0.0, 0.2), ERROR);
    assert!(
        i.last_log().contains("not allowed in state Error"),
        "{}",
        i.last_log()
    );
    assert_eq!(i.call("fmi2Terminate"), ERROR);
    assert_eq!(i.call("fmi2Reset"), OK, "{:?}", i.log());
    short(&i);
    assert_eq!(i.init(), OK, "{:?}", i.log());
    assert_eq!(i.step(0.0, 0.2), ERROR, "the hook still names fmi2DoStep");
    assert_caught(&i, "fmi2DoStep");
    let _ = i.free();

    // An instance created without the hook steps as usual.
    let plain = Inst::new();
    short(&plain);
    assert_eq!(plain.init(), OK);
    assert_eq!(plain.step(0.0, 0.2), OK, "{:?}", plain.log());

    // In initialisation: fmi2Error; fmi2Reset and fmi2FreeInstance work.
    let i = with_panic_in("fmi2ExitInitializationMode");
    short(&i);
    assert_eq!(i.init(), ERROR);
    assert_caught(&i, "fmi2ExitInitializationMode");
    assert_eq!(i.call("fmi2Reset"), OK);
    assert_eq!(i.call("fmi2EnterInitializationMode"), OK);
    let _ = i.free();

    // In a getter, a setter and FMU-state calls: fmi2Error each time.
    for func in ["fmi2GetReal", "fmi2SetReal", "fmi2GetFMUstate"] {
        let i = with_panic_in(func);
        let s = match func {
            "fmi2GetReal" => {
                assert_eq!(i.call("fmi2EnterInitializationMode"), OK);
                i.get_real(vr("axial_n")).0
            }
            "fmi2SetReal" => i.set_real(vr("axial_n"), 400.0),
            _ => i.get_state().0,
        };
        assert_eq!(s, ERROR, "{func}");
        assert_caught(&i, func);
        assert_eq!(i.call("fmi2Reset"), OK, "{func}");
        let _ = i.free();
    }

    // In fmi2Reset: fmi2Error; fmi2FreeInstance still frees it.
    let i = with_panic_in("fmi2Reset");
    short(&i);
    assert_eq!(i.init(), OK);
    assert_eq!(i.call("fmi2Reset"), ERROR);
    assert_caught(&i, "fmi2Reset");
    let (s, _) = i.get_real(vr("ap_force"));
    assert_eq!(s, OK, "fmi2GetReal after the failed reset: {:?}", i.log());
    let _ = i.free();

    // In fmi2FreeInstance: caught and logged; the instance is freed.
    let i = with_panic_in("fmi2FreeInstance");
    short(&i);
    assert_eq!(i.init(), OK);
    let last = i.free().last().cloned().unwrap_or_default();
    assert!(
        last.starts_with("[3 logStatusError] fmi2FreeInstance: internal error (panic caught: "),
        "{last}"
    );

    // In fmi2Instantiate: no instance, a logged message.
    let i = with_panic_in("fmi2Instantiate");
    assert!(i.c.is_null());
    assert_caught(&i, "fmi2Instantiate");

    // The process is still here, and a new instance runs to the end.
    let i = Inst::new();
    short(&i);
    assert_eq!(i.init(), OK);
    let mut t = 0.0;
    let mut n = 0;
    let last = loop {
        let s = i.step(t, 0.2);
        if s != OK {
            break s;
        }
        t += 0.2;
        n += 1;
        assert!(n < 100, "{:?}", i.log());
    };
    // 8 s at 0.2 s: 40 steps, then fmi2Discard (docs/fmu.md).
    assert_eq!((n, last), (40, DISCARD), "{:?}", i.log());
}
