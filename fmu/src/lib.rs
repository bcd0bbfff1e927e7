//! tkr.fmu: the FMI 2.0 Co-Simulation C ABI. Glue only: every exported
//! function is one call into [`guard`], which null-checks the instance,
//! checks the call against the state table (`tkr::cosim::instance::allowed`),
//! catches panics (nothing unwinds into the host), maps errors to
//! `fmi2Status`, logs through the host's logger with the declared
//! categories, and moves the instance to the Error state when a step or
//! initialisation fails. All state lives in the instance (no globals, not
//! even caches: a host may unload the library after fmi2FreeInstance, and a
//! static is never freed), so many instances run side by side on several
//! threads and a library loaded again starts from nothing.
//!
//! Test hook: `TKR_FMU_PANIC=<fmi2 function>` in the environment when an
//! instance is created makes that function panic inside its guard (see
//! [`PANIC_HOOK`]); the tests use it to reach the panic-catching path.

// The exported functions take host pointers by definition of the C ABI; each
// null-checks them before use.
#![allow(
    non_snake_case,
    clippy::missing_safety_doc,
    clippy::not_unsafe_ptr_arg_deref
)]

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::panic::{catch_unwind, AssertUnwindSafe};

use tkr::cosim::instance::{allowed, Call, Instance, InstanceState, Machine, StepResult, Value};
use tkr::error::{Error, Result};

pub type Fmi2Status = c_int;
pub const OK: Fmi2Status = 0;
pub const WARNING: Fmi2Status = 1;
pub const DISCARD: Fmi2Status = 2;
pub const ERROR: Fmi2Status = 3;
pub const FATAL: Fmi2Status = 4;

type Logger =
    unsafe extern "C" fn(*mut c_void, *const c_char, Fmi2Status, *const c_char, *const c_char, ...);

/// fmi2CallbackFunctions.
#[repr(C)]
pub struct Callbacks {
    pub logger: Option<Logger>,
    pub allocate_memory: Option<unsafe extern "C" fn(usize, usize) -> *mut c_void>,
    pub free_memory: Option<unsafe extern "C" fn(*mut c_void)>,
    pub step_finished: Option<unsafe extern "C" fn(*mut c_void, Fmi2Status)>,
    pub component_environment: *mut c_void,
}

/// One instance: the engine instance plus what the host gave us.
pub struct Comp {
    inst: Instance,
    name: CString,
    logger: Option<Logger>,
    env: *mut c_void,
    logging_on: bool,
    /// Strings handed out by fmi2GetString, valid until the next call.
    strings: Vec<CString>,
    /// The fmi2 function that panics on purpose ([`PANIC_HOOK`]), if any.
    panic_in: Option<String>,
}

/// The fault-injection test hook: an environment variable naming one fmi2
/// function (`fmi2DoStep`, `fmi2ExitInitializationMode`, `fmi2Reset`,
/// `fmi2FreeInstance`, `fmi2Instantiate`, ...). Read once by
/// fmi2Instantiate, so a call costs one comparison of an `Option` when it is
/// unset; when set, every call of that function on the instances created
/// meanwhile panics inside its guard, before the engine runs, which is what
/// a bug in the engine would do. Nothing in the engine panics on purpose,
/// so without it no test could reach the panic path (docs/fmu.md).
pub const PANIC_HOOK: &str = "TKR_FMU_PANIC";

fn panic_hook() -> Option<String> {
    std::env::var(PANIC_HOOK).ok().filter(|f| !f.is_empty())
}

/// Panic if the test hook names `func`.
fn injected(panic_in: &Option<String>, func: &str) {
    if panic_in.as_deref() == Some(func) {
        panic!("{PANIC_HOOK}={func}: a panic injected by the test hook");
    }
}

/// What a caught panic said.
fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "no message".into())
}

/// `func: msg` with the function named once: engine errors raised for one
/// fmi2 call often start with its name already.
fn message(func: &str, msg: &str) -> String {
    match msg.strip_prefix(func).and_then(|r| r.strip_prefix(": ")) {
        Some(_) => msg.to_string(),
        None => format!("{func}: {msg}"),
    }
}

fn log_raw(
    logger: Option<Logger>,
    env: *mut c_void,
    name: &CStr,
    status: Fmi2Status,
    category: &str,
    msg: &str,
) {
    let Some(logger) = logger else { return };
    let cat = CString::new(category).unwrap_or_default();
    let text = CString::new(msg.replace('\0', " ")).unwrap_or_default();
    // A "%s" format: the message is never interpreted by printf.
    unsafe {
        logger(
            env,
            name.as_ptr(),
            status,
            cat.as_ptr(),
            c"%s".as_ptr(),
            text.as_ptr(),
        )
    };
}

impl Comp {
    fn log(&self, status: Fmi2Status, category: &str, msg: &str) {
        if status < ERROR && !self.logging_on {
            return;
        }
        log_raw(self.logger, self.env, &self.name, status, category, msg);
    }
}

/// The one path into the engine for every call.
fn guard(
    c: *mut c_void,
    func: &str,
    call: Option<Call>,
    fail_state: bool,
    f: impl FnOnce(&mut Comp) -> Result<Fmi2Status>,
) -> Fmi2Status {
    if c.is_null() {
        return ERROR;
    }
    let comp = unsafe { &mut *(c as *mut Comp) };
    if let Some(call) = call {
        if !allowed(call, comp.inst.machine) {
            comp.log(
                ERROR,
                "logStatusError",
                &format!("{func}: not allowed in state {:?}", comp.inst.machine),
            );
            return ERROR;
        }
    }
    match catch_unwind(AssertUnwindSafe(|| {
        injected(&comp.panic_in, func);
        f(&mut *comp)
    })) {
        Ok(Ok(s)) => {
            if comp.logging_on {
                comp.log(OK, "logAll", &format!("{func}: status {s}"));
            }
            s
        }
        Ok(Err(e)) => {
            comp.log(ERROR, "logStatusError", &message(func, &e.to_string()));
            if fail_state {
                comp.inst.machine = Machine::Error;
            }
            ERROR
        }
        Err(p) => {
            comp.log(
                ERROR,
                "logStatusError",
                &format!(
                    "{func}: internal error (panic caught: {}); the instance is in the Error state (fmi2Reset or fmi2FreeInstance)",
                    panic_text(p.as_ref())
                ),
            );
            comp.inst.machine = Machine::Error;
            ERROR
        }
    }
}

/// The host's string argument `what` of `func`.
fn cstr(p: *const c_char, func: &str, what: &str) -> Result<String> {
    if p.is_null() {
        return Err(Error::parameter(func, what, "NULL", "a string"));
    }
    Ok(unsafe { CStr::from_ptr(p) }.to_string_lossy().to_string())
}

fn slice<'a, T>(p: *const T, n: usize, func: &str, what: &str) -> Result<&'a [T]> {
    if n == 0 {
        return Ok(&[]);
    }
    if p.is_null() {
        return Err(Error::parameter(
            func,
            what,
            "NULL",
            format!("an array of {n}"),
        ));
    }
    Ok(unsafe { std::slice::from_raw_parts(p, n) })
}

fn slice_mut<'a, T>(p: *mut T, n: usize, func: &str, what: &str) -> Result<&'a mut [T]> {
    if n == 0 {
        return Ok(&mut []);
    }
    if p.is_null() {
        return Err(Error::parameter(
            func,
            what,
            "NULL",
            format!("an array of {n}"),
        ));
    }
    Ok(unsafe { std::slice::from_raw_parts_mut(p, n) })
}

#[no_mangle]
pub extern "C" fn fmi2GetTypesPlatform() -> *const c_char {
    c"default".as_ptr()
}

#[no_mangle]
pub extern "C" fn fmi2GetVersion() -> *const c_char {
    c"2.0".as_ptr()
}

/// The host's logger and environment from fmi2CallbackFunctions.
fn host(cb: *const Callbacks) -> (Option<Logger>, *mut c_void) {
    if cb.is_null() {
        (None, std::ptr::null_mut())
    } else {
        let cb = unsafe { &*cb };
        (cb.logger, cb.component_environment)
    }
}

/// The `guid` attribute of a modelDescription.xml.
fn model_guid(xml: &str) -> Option<&str> {
    let at = xml.find(" guid=\"")? + " guid=\"".len();
    xml[at..].split('"').next()
}

/// fmuGUID against the FMU's GUID, always: from `resources/guid` (written
/// by the packager; every host unpacks resources/) and from
/// modelDescription.xml next to the resources folder when the host
/// unpacked it (fmpy's simulate_fmu does not). Neither readable, the two
/// disagreeing, a NULL GUID or another GUID is an error.
fn check_guid(guid: *const c_char, resources: &std::path::Path) -> Result<()> {
    let bad = |value: &str, expected: String| {
        Error::parameter("fmi2Instantiate", "fmuGUID", value, expected)
    };
    let file = resources.join("guid");
    let md = resources
        .parent()
        .unwrap_or(resources)
        .join("modelDescription.xml");
    let from_file = std::fs::read_to_string(&file).map(|t| t.trim().to_string());
    let from_md = std::fs::read_to_string(&md);
    let want = match (&from_file, &from_md) {
        (Err(e1), Err(e2)) => {
            return Err(bad(
                "unchecked",
                format!(
                    "the FMU's GUID, in {} or {}, neither of which can be read ({e1}; {e2}): fmuResourceLocation must be the resources folder of the unpacked FMU",
                    file.display(),
                    md.display()
                ),
            ))
        }
        (Ok(g), Err(_)) => g.clone(),
        (_, Ok(text)) => {
            let g = model_guid(text).ok_or_else(|| {
                bad(
                    "unchecked",
                    format!("the guid attribute of {} (it has none)", md.display()),
                )
            })?;
            if let Ok(f) = &from_file {
                if f != g {
                    return Err(bad(
                        "unchecked",
                        format!(
                            "one GUID in {} ({f}) and {} ({g}): parts of two builds of tkr.fmu are unpacked together",
                            file.display(),
                            md.display()
                        ),
                    ));
                }
            }
            g.to_string()
        }
    };
    if guid.is_null() {
        return Err(bad("NULL", format!("{want} (the FMU's GUID)")));
    }
    let g = unsafe { CStr::from_ptr(guid) }.to_string_lossy();
    if g != want {
        return Err(bad(
            &g,
            format!("{want} (the FMU's GUID): the host loaded another build of tkr.fmu"),
        ));
    }
    Ok(())
}

fn instantiate(
    name: *const c_char,
    kind: c_int,
    guid: *const c_char,
    resources: *const c_char,
    cb: *const Callbacks,
    logging_on: c_int,
) -> std::result::Result<*mut c_void, String> {
    let panic_in = panic_hook();
    injected(&panic_in, "fmi2Instantiate");
    let name_s = cstr(name, "fmi2Instantiate", "instanceName").unwrap_or_else(|_| "tkr".into());
    let (logger, env) = host(cb);
    if kind != 1 {
        return Err(format!(
            "parameter `fmuType` = {kind}: expected 1 (fmi2CoSimulation; tkr.fmu has no Model Exchange)"
        ));
    }
    let res = cstr(resources, "fmi2Instantiate", "fmuResourceLocation")
        .and_then(|r| tkr::cosim::package::resource_path(&r))
        .map_err(|e| e.to_string())?;
    // The resources folder first (its error names it), then the GUID.
    let inst = Instance::new(&name_s, &res).map_err(|e| e.to_string())?;
    check_guid(guid, &res).map_err(|e| e.to_string())?;
    Ok(Box::into_raw(Box::new(Comp {
        inst,
        name: CString::new(name_s.replace('\0', " ")).unwrap_or_default(),
        logger,
        env,
        logging_on: logging_on != 0,
        strings: Vec::new(),
        panic_in,
    })) as *mut c_void)
}

#[no_mangle]
pub extern "C" fn fmi2Instantiate(
    name: *const c_char,
    kind: c_int,
    guid: *const c_char,
    resources: *const c_char,
    cb: *const Callbacks,
    _visible: c_int,
    logging_on: c_int,
) -> *mut c_void {
    let msg = match catch_unwind(|| instantiate(name, kind, guid, resources, cb, logging_on)) {
        Ok(Ok(c)) => return c,
        Ok(Err(e)) => message("fmi2Instantiate", &e),
        Err(p) => format!(
            "fmi2Instantiate: internal error (panic caught: {}); no instance",
            panic_text(p.as_ref())
        ),
    };
    // Logged under the instance's name when it is readable.
    let _ = catch_unwind(|| {
        let (logger, env) = host(cb);
        let cname = if name.is_null() {
            c"tkr".to_owned()
        } else {
            unsafe { CStr::from_ptr(name) }.to_owned()
        };
        log_raw(logger, env, &cname, ERROR, "logStatusError", &msg);
    });
    std::ptr::null_mut()
}

#[no_mangle]
pub extern "C" fn fmi2FreeInstance(c: *mut c_void) {
    if c.is_null() {
        return;
    }
    let comp = unsafe { Box::from_raw(c as *mut Comp) };
    let (logger, env, name) = (comp.logger, comp.env, comp.name.clone());
    // A panic drops the instance while unwinding: freed all the same.
    if let Err(p) = catch_unwind(AssertUnwindSafe(move || {
        injected(&comp.panic_in, "fmi2FreeInstance");
        drop(comp)
    })) {
        let _ = catch_unwind(AssertUnwindSafe(|| {
            log_raw(
                logger,
                env,
                &name,
                ERROR,
                "logStatusError",
                &format!(
                    "fmi2FreeInstance: internal error (panic caught: {}); the instance is freed",
                    panic_text(p.as_ref())
                ),
            )
        }));
    }
}

#[no_mangle]
pub extern "C" fn fmi2SetDebugLogging(
    c: *mut c_void,
    on: c_int,
    _n: usize,
    _cats: *const *const c_char,
) -> Fmi2Status {
    guard(
        c,
        "fmi2SetDebugLogging",
        Some(Call::SetDebugLogging),
        false,
        |x| {
            x.logging_on = on != 0;
            Ok(OK)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2SetupExperiment(
    c: *mut c_void,
    _tol_defined: c_int,
    _tol: f64,
    start: f64,
    _stop_defined: c_int,
    _stop: f64,
) -> Fmi2Status {
    guard(
        c,
        "fmi2SetupExperiment",
        Some(Call::SetupExperiment),
        false,
        |x| x.inst.setup_experiment(start).map(|_| OK),
    )
}

#[no_mangle]
pub extern "C" fn fmi2EnterInitializationMode(c: *mut c_void) -> Fmi2Status {
    guard(
        c,
        "fmi2EnterInitializationMode",
        Some(Call::EnterInitializationMode),
        true,
        |x| x.inst.enter_initialization_mode().map(|_| OK),
    )
}

#[no_mangle]
pub extern "C" fn fmi2ExitInitializationMode(c: *mut c_void) -> Fmi2Status {
    guard(
        c,
        "fmi2ExitInitializationMode",
        Some(Call::ExitInitializationMode),
        true,
        |x| x.inst.exit_initialization_mode().map(|_| OK),
    )
}

#[no_mangle]
pub extern "C" fn fmi2Terminate(c: *mut c_void) -> Fmi2Status {
    guard(c, "fmi2Terminate", Some(Call::Terminate), false, |x| {
        x.inst.terminate();
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2Reset(c: *mut c_void) -> Fmi2Status {
    guard(c, "fmi2Reset", Some(Call::Reset), false, |x| {
        x.inst.reset();
        Ok(OK)
    })
}

fn get_all<T: Copy>(
    c: *mut c_void,
    func: &str,
    vr: *const u32,
    n: usize,
    out: *mut T,
    conv: fn(Value) -> Option<T>,
) -> Fmi2Status {
    guard(c, func, Some(Call::Get), false, |x| {
        let vr = slice(vr, n, func, "vr")?;
        let out = slice_mut(out, n, func, "value")?;
        for (k, r) in vr.iter().enumerate() {
            let v = x.inst.get(*r)?;
            out[k] = conv(v.clone()).ok_or_else(|| {
                Error::parameter(
                    func,
                    format!("vr {r}"),
                    format!("{v:?}"),
                    "a variable of this type",
                )
            })?;
        }
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetReal(c: *mut c_void, vr: *const u32, n: usize, v: *mut f64) -> Fmi2Status {
    get_all(c, "fmi2GetReal", vr, n, v, |v| {
        if let Value::Real(x) = v {
            Some(x)
        } else {
            None
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetInteger(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *mut c_int,
) -> Fmi2Status {
    get_all(c, "fmi2GetInteger", vr, n, v, |v| {
        if let Value::Integer(x) = v {
            Some(x)
        } else {
            None
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetBoolean(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *mut c_int,
) -> Fmi2Status {
    get_all(c, "fmi2GetBoolean", vr, n, v, |v| {
        if let Value::Boolean(x) = v {
            Some(x as c_int)
        } else {
            None
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetString(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *mut *const c_char,
) -> Fmi2Status {
    let func = "fmi2GetString";
    guard(c, func, Some(Call::Get), false, |x| {
        let vr = slice(vr, n, func, "vr")?;
        let out = slice_mut(v, n, func, "value")?;
        x.strings.clear();
        for r in vr {
            match x.inst.get(*r)? {
                Value::String(s) => x.strings.push(CString::new(s).unwrap_or_default()),
                other => {
                    return Err(Error::parameter(
                        "fmi2GetString",
                        format!("vr {r}"),
                        format!("{other:?}"),
                        "a String variable",
                    ))
                }
            }
        }
        for (k, s) in x.strings.iter().enumerate() {
            out[k] = s.as_ptr();
        }
        Ok(OK)
    })
}

fn set_all<T: Copy>(
    c: *mut c_void,
    func: &str,
    vr: *const u32,
    n: usize,
    v: *const T,
    conv: fn(T) -> Value,
) -> Fmi2Status {
    // The state table for the call, then per variable (a fixed parameter
    // only before the end of initialisation, an input also between steps).
    guard(c, func, Some(Call::Set), false, |x| {
        let vr = slice(vr, n, func, "vr")?;
        let v = slice(v, n, func, "value")?;
        for (r, val) in vr.iter().zip(v) {
            x.inst.set(*r, conv(*val))?;
        }
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetReal(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *const f64,
) -> Fmi2Status {
    set_all(c, "fmi2SetReal", vr, n, v, Value::Real)
}

#[no_mangle]
pub extern "C" fn fmi2SetInteger(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *const c_int,
) -> Fmi2Status {
    set_all(c, "fmi2SetInteger", vr, n, v, Value::Integer)
}

#[no_mangle]
pub extern "C" fn fmi2SetBoolean(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *const c_int,
) -> Fmi2Status {
    set_all(c, "fmi2SetBoolean", vr, n, v, |b| Value::Boolean(b != 0))
}

#[no_mangle]
pub extern "C" fn fmi2SetString(
    c: *mut c_void,
    vr: *const u32,
    n: usize,
    v: *const *const c_char,
) -> Fmi2Status {
    let func = "fmi2SetString";
    guard(c, func, Some(Call::Set), false, |x| {
        let vr = slice(vr, n, func, "vr")?;
        let v = slice(v, n, func, "value")?;
        for (r, p) in vr.iter().zip(v) {
            x.inst.set(*r, Value::String(cstr(*p, func, "value")?))?;
        }
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2DoStep(c: *mut c_void, t: f64, h: f64, _no_prior: c_int) -> Fmi2Status {
    guard(c, "fmi2DoStep", Some(Call::DoStep), true, |x| {
        match x.inst.do_step(t, h)? {
            StepResult::Ok => {
                if let Some(why) = x.inst.finished() {
                    x.log(
                        OK,
                        "logEvents",
                        &format!(
                            "protocol ended at t = {} s: {why}",
                            x.inst.last_successful_time()
                        ),
                    );
                }
                Ok(OK)
            }
            StepResult::Discard => {
                x.inst.machine = Machine::StepFailed;
                let why = x.inst.finished().unwrap_or_default();
                x.log(
                    DISCARD,
                    "logEvents",
                    &format!(
                        "fmi2DoStep: the protocol has ended ({why}); last successful time {} s",
                        x.inst.last_successful_time()
                    ),
                );
                Ok(DISCARD)
            }
        }
    })
}

#[no_mangle]
pub extern "C" fn fmi2CancelStep(c: *mut c_void) -> Fmi2Status {
    guard(c, "fmi2CancelStep", Some(Call::CancelStep), false, |_| {
        Ok(ERROR)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetStatus(c: *mut c_void, _kind: c_int, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetStatus", Some(Call::Status), false, |_| {
        Ok(DISCARD)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetRealStatus(c: *mut c_void, kind: c_int, v: *mut f64) -> Fmi2Status {
    guard(c, "fmi2GetRealStatus", Some(Call::Status), false, |x| {
        if kind != 2 || v.is_null() {
            return Ok(DISCARD);
        }
        unsafe { *v = x.inst.last_successful_time() };
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetIntegerStatus(c: *mut c_void, _kind: c_int, _v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetIntegerStatus", Some(Call::Status), false, |_| {
        Ok(DISCARD)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetBooleanStatus(c: *mut c_void, kind: c_int, v: *mut c_int) -> Fmi2Status {
    guard(c, "fmi2GetBooleanStatus", Some(Call::Status), false, |x| {
        if kind != 3 || v.is_null() {
            return Ok(DISCARD);
        }
        unsafe { *v = x.inst.terminated() as c_int };
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetStringStatus(
    c: *mut c_void,
    _kind: c_int,
    _v: *mut *const c_char,
) -> Fmi2Status {
    guard(c, "fmi2GetStringStatus", Some(Call::Status), false, |_| {
        Ok(DISCARD)
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetFMUstate(c: *mut c_void, s: *mut *mut c_void) -> Fmi2Status {
    guard(c, "fmi2GetFMUstate", Some(Call::GetFmuState), false, |x| {
        if s.is_null() {
            return Err(Error::parameter(
                "fmi2GetFMUstate",
                "FMUstate",
                "NULL",
                "a pointer to a state handle",
            ));
        }
        let st = x.inst.get_state();
        unsafe {
            if (*s).is_null() {
                *s = Box::into_raw(Box::new(st)) as *mut c_void;
            } else {
                *((*s) as *mut InstanceState) = st;
            }
        }
        Ok(OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetFMUstate(c: *mut c_void, s: *mut c_void) -> Fmi2Status {
    guard(c, "fmi2SetFMUstate", Some(Call::SetFmuState), true, |x| {
        if s.is_null() {
            return Err(Error::parameter(
                "fmi2SetFMUstate",
                "FMUstate",
                "NULL",
                "a state from fmi2GetFMUstate",
            ));
        }
        let st = unsafe { &*(s as *const InstanceState) };
        x.inst.set_state(st).map(|_| OK)
    })
}

#[no_mangle]
pub extern "C" fn fmi2FreeFMUstate(c: *mut c_void, s: *mut *mut c_void) -> Fmi2Status {
    guard(
        c,
        "fmi2FreeFMUstate",
        Some(Call::GetFmuState),
        false,
        |_| {
            if !s.is_null() && unsafe { !(*s).is_null() } {
                unsafe {
                    drop(Box::from_raw(*s as *mut InstanceState));
                    *s = std::ptr::null_mut();
                }
            }
            Ok(OK)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2SerializedFMUstateSize(
    c: *mut c_void,
    s: *mut c_void,
    size: *mut usize,
) -> Fmi2Status {
    guard(
        c,
        "fmi2SerializedFMUstateSize",
        Some(Call::GetFmuState),
        false,
        |_| {
            if s.is_null() || size.is_null() {
                return Err(Error::parameter(
                    "fmi2SerializedFMUstateSize",
                    "FMUstate/size",
                    "NULL",
                    "valid pointers",
                ));
            }
            unsafe { *size = (*(s as *const InstanceState)).to_bytes().len() };
            Ok(OK)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2SerializeFMUstate(
    c: *mut c_void,
    s: *mut c_void,
    bytes: *mut c_char,
    size: usize,
) -> Fmi2Status {
    guard(
        c,
        "fmi2SerializeFMUstate",
        Some(Call::GetFmuState),
        false,
        |_| {
            if s.is_null() {
                return Err(Error::parameter(
                    "fmi2SerializeFMUstate",
                    "FMUstate",
                    "NULL",
                    "a state from fmi2GetFMUstate",
                ));
            }
            let b = unsafe { &*(s as *const InstanceState) }.to_bytes();
            if b.len() != size {
                return Err(Error::parameter(
                    "fmi2SerializeFMUstate",
                    "size",
                    size,
                    format!("{} (fmi2SerializedFMUstateSize)", b.len()),
                ));
            }
            let out = slice_mut(
                bytes as *mut u8,
                size,
                "fmi2SerializeFMUstate",
                "serializedState",
            )?;
            out.copy_from_slice(&b);
            Ok(OK)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2DeSerializeFMUstate(
    c: *mut c_void,
    bytes: *const c_char,
    size: usize,
    s: *mut *mut c_void,
) -> Fmi2Status {
    guard(
        c,
        "fmi2DeSerializeFMUstate",
        Some(Call::SetFmuState),
        false,
        |_| {
            if s.is_null() {
                return Err(Error::parameter(
                    "fmi2DeSerializeFMUstate",
                    "FMUstate",
                    "NULL",
                    "a pointer to a state handle",
                ));
            }
            let st = InstanceState::from_bytes(slice(
                bytes as *const u8,
                size,
                "fmi2DeSerializeFMUstate",
                "serializedState",
            )?)?;
            unsafe {
                if (*s).is_null() {
                    *s = Box::into_raw(Box::new(st)) as *mut c_void;
                } else {
                    *((*s) as *mut InstanceState) = st;
                }
            }
            Ok(OK)
        },
    )
}

#[no_mangle]
pub extern "C" fn fmi2GetDirectionalDerivative(
    c: *mut c_void,
    _a: *const u32,
    _na: usize,
    _b: *const u32,
    _nb: usize,
    _dv: *const f64,
    _out: *mut f64,
) -> Fmi2Status {
    guard(c, "fmi2GetDirectionalDerivative", None, false, |_| {
        Err(Error::parameter(
            "fmi2GetDirectionalDerivative",
            "capability",
            "providesDirectionalDerivative=false",
            "not called",
        ))
    })
}

#[no_mangle]
pub extern "C" fn fmi2SetRealInputDerivatives(
    c: *mut c_void,
    _vr: *const u32,
    _n: usize,
    _o: *const c_int,
    _v: *const f64,
) -> Fmi2Status {
    guard(c, "fmi2SetRealInputDerivatives", None, false, |_| {
        Err(Error::parameter(
            "fmi2SetRealInputDerivatives",
            "capability",
            "canInterpolateInputs=false",
            "not called",
        ))
    })
}

#[no_mangle]
pub extern "C" fn fmi2GetRealOutputDerivatives(
    c: *mut c_void,
    _vr: *const u32,
    _n: usize,
    _o: *const c_int,
    _v: *mut f64,
) -> Fmi2Status {
    guard(c, "fmi2GetRealOutputDerivatives", None, false, |_| {
        Err(Error::parameter(
            "fmi2GetRealOutputDerivatives",
            "capability",
            "maxOutputDerivativeOrder=0",
            "not called",
        ))
    })
}

// Silence "unused" for the constants kept for completeness of the status set.
const _: [Fmi2Status; 2] = [WARNING, FATAL];
