//! Property tests of tkr.so through its C ABI (proptest; each test prints
//! how many cases it ran):
//! - fmi2DeSerializeFMUstate with random bytes and with real serialised
//!   states truncated, extended or altered: fmi2Error with a message naming
//!   the function and what is wrong, never a panic; an altered state that
//!   is still well formed is restored (or refused) without a panic.
//! - Random sequences of fmi2 calls checked against the FMI 2.0
//!   Co-Simulation state table, written out here from the standard (the
//!   masks of the Reference FMUs' fmi2Functions.c, Co-Simulation states),
//!   independently of `tkr::cosim::instance::allowed`: a call the table
//!   refuses returns fmi2Error with "not allowed" and changes nothing; an
//!   allowed call returns a status the standard permits for it, and OK
//!   where its arguments are valid.

use std::cell::Cell;
use std::ffi::c_void;

use proptest::prelude::*;
use proptest::test_runner::{Config, TestCaseError, TestRunner};

mod common;
use common::host::{vr, Inst, DISCARD, ERROR, OK};

fn runner(cases: u32) -> TestRunner {
    TestRunner::new(Config {
        cases,
        failure_persistence: None,
        ..Config::default()
    })
}

/// No message of `log` (from `from` on) says a panic was caught.
fn no_panic(log: &[String], from: usize) -> Result<(), TestCaseError> {
    for m in &log[from.min(log.len())..] {
        prop_assert!(!m.contains("panic caught"), "{}", m);
    }
    Ok(())
}

/// A real serialised state: the default protocol, shortened, 3 steps in.
fn real_state(i: &Inst) -> Vec<u8> {
    assert_eq!(i.set_real(vr("cycles"), 0.5), OK);
    assert_eq!(i.set_real(vr("dt"), 0.2), OK);
    assert_eq!(i.init(), OK, "{:?}", i.log());
    for k in 0..3 {
        assert_eq!(i.step(k as f64 * 0.2, 0.2), OK);
    }
    let (s, mut st) = i.get_state();
    assert_eq!(s, OK);
    let (s, bytes) = i.serialize(st);
    assert_eq!(s, OK);
    assert_eq!(i.free_state(&mut st), OK);
    bytes
}

/// Deserialise `bytes`: the status, and the handle freed again.
fn deserialize(i: &Inst, bytes: &[u8]) -> Result<(i32, *mut c_void), TestCaseError> {
    let before = i.log_len();
    let (s, st) = i.deserialize(bytes);
    prop_assert!(s == OK || s == ERROR, "status {}", s);
    if s == ERROR {
        prop_assert!(st.is_null());
        let m = i.last_log();
        prop_assert!(i.log_len() > before, "an error is logged");
        prop_assert!(
            m.starts_with("[3 logStatusError] fmi2DeSerializeFMUstate: ")
                && m.matches("fmi2DeSerializeFMUstate").count() == 1
                && m.contains("serializedState")
                && m.contains("expected bytes written by fmi2SerializeFMUstate"),
            "{}",
            m
        );
    }
    no_panic(&i.log(), before)?;
    Ok((s, st))
}

#[test]
fn deserializing_random_or_damaged_bytes_is_an_error_never_a_panic() {
    let i = Inst::new();
    let real = real_state(&i);
    let (s, mut st) = i.deserialize(&real);
    assert_eq!(s, OK, "the real state itself: {:?}", i.log());
    assert_eq!(i.free_state(&mut st), OK);

    // Random bytes, sometimes with the right signature in front.
    let n = Cell::new(0usize);
    runner(2000)
        .run(
            &(any::<bool>(), prop::collection::vec(any::<u8>(), 0..600)),
            |(signed, tail)| {
                n.set(n.get() + 1);
                let bytes = if signed {
                    [b"TKRF\x03".as_slice(), &tail].concat()
                } else {
                    tail
                };
                let (s, mut st) = deserialize(&i, &bytes)?;
                if !signed || bytes.len() < 30 {
                    prop_assert_eq!(s, ERROR);
                }
                if s == OK {
                    prop_assert_eq!(i.free_state(&mut st), OK);
                }
                Ok(())
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!("fmi2DeSerializeFMUstate, random bytes: {} cases", n.get());
    let random = n.get();

    // The real state cut short or extended: always an error.
    n.set(0);
    let len = real.len();
    runner(1000)
        .run(
            &(
                0..len,
                prop::collection::vec(any::<u8>(), 1..64),
                any::<bool>(),
            ),
            |(cut, extra, extend)| {
                n.set(n.get() + 1);
                let bytes = if extend {
                    [real.as_slice(), &extra].concat()
                } else {
                    real[..cut].to_vec()
                };
                let (s, _) = deserialize(&i, &bytes)?;
                prop_assert_eq!(s, ERROR, "{} of {} bytes", bytes.len(), len);
                Ok(())
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "fmi2DeSerializeFMUstate, truncated or extended: {} cases",
        n.get()
    );
    let cut = n.get();

    // The real state with bytes changed: an error, or a state that
    // fmi2SetFMUstate restores or refuses (and a step from it runs or
    // fails), without a panic.
    n.set(0);
    let restored = Cell::new(0usize);
    runner(400)
        .run(
            &prop::collection::vec((0..len, any::<u8>()), 1..6),
            |edits| {
                n.set(n.get() + 1);
                let mut bytes = real.clone();
                for (at, b) in &edits {
                    bytes[*at] = *b;
                }
                let (s, mut st) = deserialize(&i, &bytes)?;
                if s == OK {
                    let before = i.log_len();
                    let set = i.set_state(st);
                    prop_assert!(set == OK || set == ERROR, "fmi2SetFMUstate {}", set);
                    if set == OK {
                        restored.set(restored.get() + 1);
                        if let (OK, t) = i.last_successful_time() {
                            let step = i.step(t, 0.2);
                            prop_assert!(
                                [OK, DISCARD, ERROR].contains(&step),
                                "fmi2DoStep {}",
                                step
                            );
                        }
                    }
                    no_panic(&i.log(), before)?;
                    prop_assert_eq!(i.free_state(&mut st), OK);
                }
                Ok(())
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "fmi2DeSerializeFMUstate, altered bytes: {} cases ({} restored by fmi2SetFMUstate)",
        n.get(),
        restored.get()
    );
    assert!(random >= 2000 && cut >= 1000 && n.get() >= 400);
}

/// The FMI 2.0 Co-Simulation states tkr.fmu can be in (never
/// stepInProgress or stepCanceled: fmi2DoStep is synchronous).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum St {
    Instantiated,
    InitializationMode,
    StepComplete,
    StepFailed,
    Terminated,
    Error,
}

/// One call of a sequence.
#[derive(Clone, Debug)]
enum Op {
    Setup(f64),
    Enter,
    Exit,
    Terminate,
    Reset,
    /// A fixed Real parameter (axial_n, cycles or dt).
    SetParam(usize, f64),
    /// The protocol parameter: a packaged script or a misspelt one.
    SetProtocol(bool),
    /// An Integer input (ap_input_mode): 0..2 valid.
    SetMode(i32),
    /// A Boolean input (axial_input_on) and a Real input (axial_input).
    SetAxial(bool, f64),
    GetReal(bool),
    GetInteger,
    GetBoolean,
    GetString,
    /// At the current time (or off it) with a step size.
    DoStep(bool, f64),
    GetState,
    SetState(usize),
    FreeState(usize),
    /// fmi2SerializeFMUstate and back (a new handle).
    Roundtrip(usize),
    Logging(bool),
    Status,
    CancelStep,
    /// fmi2FreeInstance and a new fmi2Instantiate.
    Reinstantiate,
}

fn op() -> impl Strategy<Value = Op> {
    let odd = prop_oneof![
        Just(0.2),
        Just(0.5),
        Just(1.0),
        Just(1e-3),
        Just(0.0),
        Just(-0.2),
        Just(f64::NAN),
        Just(f64::INFINITY),
        Just(1e300),
    ];
    let param = prop_oneof![
        Just(300.0),
        Just(500.0),
        Just(0.5),
        Just(0.2),
        Just(f64::NAN)
    ];
    prop_oneof![
        3 => odd.clone().prop_map(Op::Setup),
        4 => Just(Op::Enter),
        4 => Just(Op::Exit),
        2 => Just(Op::Terminate),
        2 => Just(Op::Reset),
        3 => (0..3usize, param).prop_map(|(k, v)| Op::SetParam(k, v)),
        1 => prop::bool::weighted(0.9).prop_map(Op::SetProtocol),
        2 => (-1..4i32).prop_map(Op::SetMode),
        2 => (any::<bool>(), prop_oneof![Just(300.0), Just(f64::NAN)]).prop_map(|(b, v)| Op::SetAxial(b, v)),
        3 => any::<bool>().prop_map(Op::GetReal),
        1 => Just(Op::GetInteger),
        1 => Just(Op::GetBoolean),
        1 => Just(Op::GetString),
        8 => (prop::bool::weighted(0.9), prop_oneof![
            6 => prop_oneof![Just(0.2), Just(0.5), Just(1e-3), Just(1.0)],
            1 => odd,
        ])
            .prop_map(|(at, h)| Op::DoStep(at, h)),
        2 => Just(Op::GetState),
        2 => (0..4usize).prop_map(Op::SetState),
        1 => (0..4usize).prop_map(Op::FreeState),
        1 => (0..4usize).prop_map(Op::Roundtrip),
        1 => any::<bool>().prop_map(Op::Logging),
        1 => Just(Op::Status),
        1 => Just(Op::CancelStep),
        1 => Just(Op::Reinstantiate),
    ]
}

/// The standard's table: may `op` be called in `s`? (fmi2Set* (Real, Integer, Boolean, String): the
/// call; the variable's own rule, a fixed parameter only before
/// fmi2ExitInitializationMode, is checked apart.)
fn spec_allows(op: &Op, s: St) -> bool {
    use St::*;
    match op {
        Op::Setup(_) | Op::Enter => s == Instantiated,
        Op::Exit => s == InitializationMode,
        Op::Terminate => matches!(s, StepComplete | StepFailed),
        Op::Reset | Op::GetState | Op::SetState(_) | Op::FreeState(_) | Op::Roundtrip(_) => true,
        Op::Logging(_) => true,
        Op::SetParam(..) | Op::SetProtocol(_) | Op::SetMode(_) | Op::SetAxial(..) => {
            matches!(s, Instantiated | InitializationMode | StepComplete)
        }
        Op::GetReal(_) | Op::GetInteger | Op::GetBoolean | Op::GetString => matches!(
            s,
            InitializationMode | StepComplete | StepFailed | Terminated | Error
        ),
        Op::DoStep(..) => s == StepComplete,
        Op::Status => matches!(s, StepComplete | StepFailed | Terminated),
        Op::CancelStep => false,
        Op::Reinstantiate => true,
    }
}

/// What the model knows of an instance.
#[derive(Clone, Debug)]
struct Model {
    st: St,
    time: f64,
    /// The protocol parameter names a packaged script.
    protocol_good: bool,
    /// A parameter was set to a value the script may refuse.
    odd_params: bool,
    /// An input mode or the axial input was set (a step may then fail for
    /// physical reasons).
    inputs_touched: bool,
}

impl Model {
    fn fresh() -> Model {
        Model {
            st: St::Instantiated,
            time: 0.0,
            protocol_good: true,
            odd_params: false,
            inputs_touched: false,
        }
    }
}

/// Run `ops` on `inst` from fmi2Reset; check every call.
/// Counts over all sequences.
#[derive(Default)]
struct Tally {
    calls: Cell<usize>,
    refused: Cell<usize>,
    ok: Cell<usize>,
    errors: Cell<usize>,
    steps: Cell<usize>,
}

fn bump(c: &Cell<usize>) {
    c.set(c.get() + 1);
}

fn check_sequence(inst: &mut Inst, ops: &[Op], tally: &Tally) -> Result<(), TestCaseError> {
    prop_assert_eq!(inst.call("fmi2Reset"), OK, "{:?}", inst.log());
    prop_assert_eq!(inst.set_debug_logging(false), OK);
    let mut m = Model::fresh();
    // Saved states: handle and the model at the time.
    let mut slots: Vec<(*mut c_void, Model)> = Vec::new();
    let params = ["axial_n", "cycles", "dt"];
    let result = (|| {
        for op in ops {
            bump(&tally.calls);
            let before = inst.log_len();
            let allowed = spec_allows(op, m.st);
            let was = m.clone();
            // The status, and whether the arguments were valid (then an
            // allowed call must succeed).
            let (status, valid): (i32, bool) = match op {
                Op::Setup(t) => {
                    let s = inst.setup(*t);
                    if s == OK {
                        m.time = *t;
                    }
                    (s, t.is_finite())
                }
                Op::Enter => {
                    let s = inst.call("fmi2EnterInitializationMode");
                    if s == OK {
                        m.st = St::InitializationMode;
                    }
                    (s, true)
                }
                Op::Exit => {
                    let s = inst.call("fmi2ExitInitializationMode");
                    if allowed {
                        m.st = if s == OK { St::StepComplete } else { St::Error };
                    }
                    (s, m.protocol_good && !m.odd_params)
                }
                Op::Terminate => {
                    let s = inst.call("fmi2Terminate");
                    if s == OK {
                        m.st = St::Terminated;
                    }
                    (s, true)
                }
                Op::Reset => {
                    let s = inst.call("fmi2Reset");
                    if s == OK {
                        m = Model::fresh();
                    }
                    (s, true)
                }
                Op::SetParam(k, v) => {
                    let s = inst.set_real(vr(params[*k]), *v);
                    // A fixed parameter after initialisation: refused by
                    // the variable's rule.
                    let fixed_ok = matches!(m.st, St::Instantiated | St::InitializationMode);
                    if allowed && !fixed_ok {
                        prop_assert_eq!(s, ERROR);
                        prop_assert!(inst.last_log().contains(params[*k]), "{}", inst.last_log());
                    }
                    // Values a script takes: cycles 0.5, dt 0.2 (and 300,
                    // 500 N loads); others are left out of the validity.
                    let takes = match *k {
                        0 => *v == 300.0 || *v == 500.0,
                        1 => *v == 0.5,
                        _ => *v == 0.2,
                    };
                    if s == OK && !takes {
                        // The script may refuse it at initialisation.
                        m.odd_params = true;
                    }
                    (s, v.is_finite() && fixed_ok)
                }
                Op::SetProtocol(good) => {
                    let name = if *good {
                        "ap_drawer.lua"
                    } else {
                        "ap_drawr.lua"
                    };
                    let s = inst.set_string(vr("protocol"), name);
                    let fixed_ok = matches!(m.st, St::Instantiated | St::InitializationMode);
                    if s == OK {
                        m.protocol_good = *good;
                    }
                    (s, fixed_ok)
                }
                Op::SetMode(v) => {
                    let s = inst.set_int(vr("ap_input_mode"), *v);
                    if s == OK && *v != 0 {
                        m.inputs_touched = true;
                    }
                    (s, (0..=2).contains(v))
                }
                Op::SetAxial(on, v) => {
                    let s1 = inst.set_bool(vr("axial_input_on"), *on);
                    let s2 = inst.set_real(vr("axial_input"), *v);
                    if allowed {
                        prop_assert_eq!(s1, OK, "{:?}", inst.log());
                    }
                    if s1 == OK && *on {
                        m.inputs_touched = true;
                    }
                    (s2, v.is_finite())
                }
                Op::GetReal(channel) => {
                    let name = if *channel { "ap_force" } else { "axial_n" };
                    let (s, v) = inst.get_real(vr(name));
                    if s == OK {
                        prop_assert!(v.is_finite(), "{} = {}", name, v);
                    }
                    // A channel needs the run (built on demand in
                    // initialisation mode; a failed one stays failed).
                    (s, !*channel)
                }
                Op::GetInteger => (inst.get_int(vr("ap_input_mode")).0, true),
                Op::GetBoolean => (inst.get_bool(vr("axial_input_on")).0, true),
                Op::GetString => {
                    let (s, v) = inst.get_string(vr("protocol"));
                    if s == OK {
                        prop_assert!(v.is_some());
                    }
                    (s, true)
                }
                Op::DoStep(at, h) => {
                    let t = if *at { m.time } else { m.time + 0.37 };
                    let s = inst.step(t, *h);
                    prop_assert!(
                        !allowed || [OK, DISCARD, ERROR].contains(&s),
                        "fmi2DoStep returned {}",
                        s
                    );
                    if allowed {
                        match s {
                            OK => m.time = t + h,
                            DISCARD => m.st = St::StepFailed,
                            _ => m.st = St::Error,
                        }
                    }
                    // A step at the current time, of a size > 0, runs (or
                    // ends the protocol: fmi2Discard), unless inputs or odd
                    // parameters make the engine fail it, or the time is so
                    // large that t + h == t.
                    let valid = *at
                        && h.is_finite()
                        && *h > 0.0
                        && !was.inputs_touched
                        && !was.odd_params
                        && was.time.abs() < 1e6;
                    (if s == DISCARD { OK } else { s }, valid)
                }
                Op::GetState => {
                    let (s, st) = inst.get_state();
                    if s == OK {
                        slots.push((st, m.clone()));
                    }
                    (s, true)
                }
                Op::SetState(k) => match slots.get(*k).cloned() {
                    Some((st, saved)) => {
                        let s = inst.set_state(st);
                        if s == OK {
                            m = saved;
                        } else {
                            m.st = St::Error;
                        }
                        (s, true)
                    }
                    None => {
                        let s = inst.set_state(std::ptr::null_mut());
                        if allowed {
                            prop_assert_eq!(s, ERROR);
                            m.st = St::Error;
                        }
                        (s, false)
                    }
                },
                Op::FreeState(k) => {
                    if *k < slots.len() {
                        let (mut st, _) = slots.remove(*k);
                        let s = inst.free_state(&mut st);
                        prop_assert!(st.is_null());
                        (s, true)
                    } else {
                        // fmi2FreeFMUstate with a NULL state is a no-op.
                        let mut st = std::ptr::null_mut();
                        (inst.free_state(&mut st), true)
                    }
                }
                Op::Roundtrip(k) => match slots.get(*k).cloned() {
                    Some((st, saved)) => {
                        let (s, bytes) = inst.serialize(st);
                        prop_assert_eq!(s, OK, "{:?}", inst.log());
                        let (s, back) = inst.deserialize(&bytes);
                        if s == OK {
                            slots.push((back, saved));
                        }
                        (s, true)
                    }
                    None => (inst.serialize(std::ptr::null_mut()).0, false),
                },
                Op::Logging(on) => (inst.set_debug_logging(*on), true),
                Op::Status => {
                    let (s, t) = inst.last_successful_time();
                    if s == OK && m.st == St::StepComplete {
                        prop_assert_eq!(t.to_bits(), m.time.to_bits());
                    }
                    (s, true)
                }
                Op::CancelStep => (inst.call("fmi2CancelStep"), false),
                Op::Reinstantiate => {
                    for (mut st, _) in slots.drain(..) {
                        prop_assert_eq!(inst.free_state(&mut st), OK);
                    }
                    let _ = std::mem::replace(inst, Inst::new()).free();
                    prop_assert!(!inst.c.is_null(), "{:?}", inst.log());
                    m = Model::fresh();
                    (OK, true)
                }
            };
            let from = if matches!(op, Op::Reinstantiate) {
                0
            } else {
                before
            };
            let new: Vec<String> = inst.log()[from..].to_vec();
            let refused = new.iter().any(|l| l.contains(": not allowed in state"));
            match (allowed, status) {
                (false, _) => bump(&tally.refused),
                (true, OK) => bump(&tally.ok),
                _ => bump(&tally.errors),
            }
            if allowed && status == OK && matches!(op, Op::DoStep(..)) {
                bump(&tally.steps);
            }
            if allowed {
                prop_assert!(
                    !refused,
                    "{:?} refused in state {:?}: {:?}",
                    op,
                    was.st,
                    new
                );
                prop_assert!(
                    [OK, DISCARD, ERROR].contains(&status),
                    "{:?}: status {}",
                    op,
                    status
                );
                if status == DISCARD {
                    prop_assert!(matches!(op, Op::DoStep(..) | Op::Status), "{:?}", op);
                }
                if valid {
                    prop_assert_eq!(status, OK, "{:?} in {:?}: {:?}", op, was.st, new);
                }
                if status == ERROR {
                    prop_assert!(
                        new.iter().any(|l| l.starts_with("[3 logStatusError] fmi2")),
                        "{:?}: an error is logged, naming the function: {:?}",
                        op,
                        new
                    );
                }
            } else {
                prop_assert_eq!(status, ERROR, "{:?} in state {:?}", op, was.st);
                prop_assert!(refused, "{:?} in {:?}: {:?}", op, was.st, new);
                prop_assert_eq!(m.st, was.st, "a refused call changes nothing");
            }
            no_panic(&new, 0)?;
        }
        Ok(())
    })();
    for (mut st, _) in slots {
        let _ = inst.free_state(&mut st);
    }
    result
}

#[test]
fn random_call_sequences_follow_the_fmi2_state_table() {
    let cell = std::cell::RefCell::new(Inst::new());
    assert!(!cell.borrow().c.is_null());
    let n = Cell::new(0usize);
    let tally = Tally::default();
    runner(200)
        .run(
            &(
                prop::bool::weighted(0.6),
                prop::collection::vec(op(), 1..40),
            ),
            |(init, tail)| {
                n.set(n.get() + 1);
                // Most sequences start with an initialisation, so that steps,
                // their ends and the states after them are reached too.
                let mut ops = if init {
                    vec![Op::Setup(0.0), Op::Enter, Op::Exit]
                } else {
                    Vec::new()
                };
                ops.extend(tail);
                check_sequence(&mut cell.borrow_mut(), &ops, &tally)
            },
        )
        .unwrap_or_else(|e| panic!("{e}"));
    eprintln!(
        "fmi2 call sequences against the state table: {} cases, {} calls ({} refused by the table, {} allowed and OK, {} allowed and an error; {} steps taken)",
        n.get(),
        tally.calls.get(),
        tally.refused.get(),
        tally.ok.get(),
        tally.errors.get(),
        tally.steps.get()
    );
    assert!(n.get() >= 200);
    // The sequences reach every kind of outcome.
    assert!(
        tally.refused.get() > 0
            && tally.ok.get() > 0
            && tally.errors.get() > 0
            && tally.steps.get() > 0
    );
}
