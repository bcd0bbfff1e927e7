//! A minimal FMI 2.0 host for the C-ABI tests (fmu/tests/abi.rs, faults.rs,
//! fuzz.rs, sandbox.rs, unload.rs): tkr.so from an FMU packed for the test
//! binary, loaded once with libloading, and instances whose logger keeps
//! every message. An instance can also live in a library the caller loads
//! itself (unload.rs dlcloses it after every run).

#![allow(dead_code)]

use std::ffi::{c_char, c_int, c_void, CStr, CString};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use libloading::Library;

pub const OK: c_int = 0;
pub const WARNING: c_int = 1;
pub const DISCARD: c_int = 2;
pub const ERROR: c_int = 3;
pub const FATAL: c_int = 4;

pub type Comp = *mut c_void;

/// variables.tsv: (vr, name, type).
pub type Vars = Vec<(u32, String, String)>;

#[repr(C)]
struct Callbacks {
    logger: Option<unsafe extern "C" fn()>,
    allocate: *const c_void,
    free: *const c_void,
    step_finished: *const c_void,
    env: *mut c_void,
}

/// Messages logged by the FMU, as "[status category] text" (the
/// environment pointer is the instance's Mutex<Vec>).
unsafe extern "C" fn logger(
    env: *mut c_void,
    _name: *const c_char,
    status: c_int,
    cat: *const c_char,
    fmt: *const c_char,
    msg: *const c_char,
) {
    let log = unsafe { &*(env as *const Mutex<Vec<String>>) };
    let fmt = unsafe { CStr::from_ptr(fmt) }.to_string_lossy();
    assert_eq!(fmt, "%s", "the FMU passes its message as a %s argument");
    let m = unsafe { CStr::from_ptr(msg) }.to_string_lossy().to_string();
    let c = unsafe { CStr::from_ptr(cat) }.to_string_lossy().to_string();
    log.lock().unwrap().push(format!("[{status} {c}] {m}"));
}

pub struct Fmu {
    pub lib: Library,
    pub dir: PathBuf,
    pub guid: String,
    pub vars: Vars,
}

/// The variables of the FMU unpacked in `dir`.
pub fn variables(dir: &Path) -> Vars {
    let text = std::fs::read_to_string(dir.join("resources/variables.tsv")).unwrap();
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            (f[0].parse().unwrap(), f[1].to_string(), f[2].to_string())
        })
        .collect()
}

/// The value reference of `name` in `vars`.
pub fn vr_in(vars: &Vars, name: &str) -> u32 {
    vars.iter()
        .find(|v| v.1 == name)
        .unwrap_or_else(|| panic!("no variable {name}"))
        .0
}

/// The FMU packed from the cdylib of this build for this test binary.
pub fn fmu() -> &'static Fmu {
    static F: OnceLock<Fmu> = OnceLock::new();
    F.get_or_init(|| {
        let tag = format!("fmu-{}", env!("CARGO_CRATE_NAME"));
        let p = super::packed(&tag);
        let lib = unsafe { Library::new(p.dir.join("binaries/linux64/tkr.so")) }.unwrap();
        let vars = variables(&p.dir);
        Fmu {
            lib,
            dir: p.dir,
            guid: p.guid,
            vars,
        }
    })
}

/// The value reference of `name`.
pub fn vr(name: &str) -> u32 {
    vr_in(&fmu().vars, name)
}

/// The resource location of the packed FMU, as a host passes it.
pub fn resources_uri() -> String {
    format!("file://{}", fmu().dir.join("resources").display())
}

/// A symbol of tkr.so.
pub fn sym<T: Copy>(name: &str) -> T {
    sym_in(&fmu().lib, name)
}

fn sym_in<T: Copy>(lib: &Library, name: &str) -> T {
    let s: libloading::Symbol<T> =
        unsafe { lib.get(name.as_bytes()) }.unwrap_or_else(|e| panic!("{name}: {e}"));
    *s
}

type Instantiate = unsafe extern "C" fn(
    *const c_char,
    c_int,
    *const c_char,
    *const c_char,
    *const Callbacks,
    c_int,
    c_int,
) -> Comp;
type Plain = unsafe extern "C" fn(Comp) -> c_int;

/// An instance of tkr.so as loaded in `lib`; the borrow keeps the library
/// mapped for as long as the instance may call into it.
pub struct Instance<'l> {
    pub c: Comp,
    lib: &'l Library,
    log: Box<Mutex<Vec<String>>>,
    _cb: Box<Callbacks>,
}

/// An instance of the once-loaded FMU.
pub type Inst = Instance<'static>;

impl Inst {
    /// fmi2Instantiate of this FMU (the instance may be NULL: see the log).
    pub fn new() -> Inst {
        Inst::at(&resources_uri(), Some(&fmu().guid))
    }

    /// fmi2Instantiate with this resource location and GUID (NULL when
    /// None).
    pub fn at(resources: &str, guid: Option<&str>) -> Inst {
        Instance::in_lib(&fmu().lib, resources, guid)
    }

    /// The value of the Real `name`, asserted fmi2OK.
    pub fn real(&self, name: &str) -> f64 {
        let (s, v) = self.get_real(vr(name));
        assert_eq!(s, OK, "{:?}", self.log());
        v
    }
}

impl<'l> Instance<'l> {
    /// fmi2Instantiate of the tkr.so loaded in `lib`.
    pub fn in_lib(lib: &'l Library, resources: &str, guid: Option<&str>) -> Instance<'l> {
        let log = Box::new(Mutex::new(Vec::new()));
        // The FMI logger is variadic; on x86-64 System V a variadic call
        // passes these six pointer/integer arguments as a plain call does,
        // so a plain function serves (stable Rust cannot define a variadic
        // one).
        type Fixed = unsafe extern "C" fn(
            *mut c_void,
            *const c_char,
            c_int,
            *const c_char,
            *const c_char,
            *const c_char,
        );
        let f: Fixed = logger;
        let cb = Box::new(Callbacks {
            logger: Some(unsafe { std::mem::transmute::<Fixed, unsafe extern "C" fn()>(f) }),
            allocate: std::ptr::null(),
            free: std::ptr::null(),
            step_finished: std::ptr::null(),
            env: &*log as *const Mutex<Vec<String>> as *mut c_void,
        });
        let name = CString::new("host").unwrap();
        let g = guid.map(|g| CString::new(g).unwrap());
        let gp = g.as_ref().map_or(std::ptr::null(), |g| g.as_ptr());
        let r = CString::new(resources).unwrap();
        let inst = sym_in::<Instantiate>(lib, "fmi2Instantiate");
        let c = unsafe { inst(name.as_ptr(), 1, gp, r.as_ptr(), &*cb, 0, 0) };
        Instance {
            c,
            lib,
            log,
            _cb: cb,
        }
    }

    fn sym<T: Copy>(&self, name: &str) -> T {
        sym_in(self.lib, name)
    }

    /// fmi2FreeInstance now (instead of at drop); the log, with what the
    /// call itself logged.
    pub fn free(mut self) -> Vec<String> {
        let f = self.sym::<unsafe extern "C" fn(Comp)>("fmi2FreeInstance");
        unsafe { f(self.c) };
        self.c = std::ptr::null_mut();
        self.log()
    }

    /// A call with the instance as its only argument.
    pub fn call(&self, name: &str) -> c_int {
        unsafe { self.sym::<Plain>(name)(self.c) }
    }

    pub fn setup(&self, start: f64) -> c_int {
        let f = self.sym::<unsafe extern "C" fn(Comp, c_int, f64, f64, c_int, f64) -> c_int>(
            "fmi2SetupExperiment",
        );
        unsafe { f(self.c, 0, 0.0, start, 0, 0.0) }
    }

    /// Setup at 0, enter and exit initialisation mode.
    pub fn init(&self) -> c_int {
        let s = self.setup(0.0);
        if s != OK {
            return s;
        }
        let s = self.call("fmi2EnterInitializationMode");
        if s != OK {
            return s;
        }
        self.call("fmi2ExitInitializationMode")
    }

    /// Setup at 0 and enter initialisation mode, both asserted fmi2OK; the
    /// status of fmi2ExitInitializationMode, where the script loads and the
    /// parameters are checked, so a test expecting an error there cannot
    /// pass on an earlier one.
    pub fn init_to_exit(&self) -> c_int {
        assert_eq!(self.setup(0.0), OK, "{:?}", self.log());
        assert_eq!(
            self.call("fmi2EnterInitializationMode"),
            OK,
            "{:?}",
            self.log()
        );
        self.call("fmi2ExitInitializationMode")
    }

    pub fn step(&self, t: f64, h: f64) -> c_int {
        let f = self.sym::<unsafe extern "C" fn(Comp, f64, f64, c_int) -> c_int>("fmi2DoStep");
        unsafe { f(self.c, t, h, 1) }
    }

    pub fn set_real(&self, vr: u32, v: f64) -> c_int {
        let f = self.sym::<unsafe extern "C" fn(Comp, *const u32, usize, *const f64) -> c_int>(
            "fmi2SetReal",
        );
        unsafe { f(self.c, &vr, 1, &v) }
    }

    pub fn set_int(&self, vr: u32, v: c_int) -> c_int {
        let f = self.sym::<unsafe extern "C" fn(Comp, *const u32, usize, *const c_int) -> c_int>(
            "fmi2SetInteger",
        );
        unsafe { f(self.c, &vr, 1, &v) }
    }

    pub fn set_bool(&self, vr: u32, v: bool) -> c_int {
        let f = self.sym::<unsafe extern "C" fn(Comp, *const u32, usize, *const c_int) -> c_int>(
            "fmi2SetBoolean",
        );
        unsafe { f(self.c, &vr, 1, &(v as c_int)) }
    }

    pub fn set_string(&self, vr: u32, v: &str) -> c_int {
        let f = self
            .sym::<unsafe extern "C" fn(Comp, *const u32, usize, *const *const c_char) -> c_int>(
                "fmi2SetString",
            );
        let s = CString::new(v).unwrap();
        unsafe { f(self.c, &vr, 1, &s.as_ptr()) }
    }

    pub fn get_real(&self, vr: u32) -> (c_int, f64) {
        let f = self
            .sym::<unsafe extern "C" fn(Comp, *const u32, usize, *mut f64) -> c_int>("fmi2GetReal");
        let mut v = f64::NAN;
        let s = unsafe { f(self.c, &vr, 1, &mut v) };
        (s, v)
    }

    pub fn get_int(&self, vr: u32) -> (c_int, c_int) {
        let f = self.sym::<unsafe extern "C" fn(Comp, *const u32, usize, *mut c_int) -> c_int>(
            "fmi2GetInteger",
        );
        let mut v = -1;
        let s = unsafe { f(self.c, &vr, 1, &mut v) };
        (s, v)
    }

    pub fn get_bool(&self, vr: u32) -> (c_int, c_int) {
        let f = self.sym::<unsafe extern "C" fn(Comp, *const u32, usize, *mut c_int) -> c_int>(
            "fmi2GetBoolean",
        );
        let mut v = -1;
        let s = unsafe { f(self.c, &vr, 1, &mut v) };
        (s, v)
    }

    pub fn get_string(&self, vr: u32) -> (c_int, Option<String>) {
        let f = self
            .sym::<unsafe extern "C" fn(Comp, *const u32, usize, *mut *const c_char) -> c_int>(
                "fmi2GetString",
            );
        let mut p: *const c_char = std::ptr::null();
        let s = unsafe { f(self.c, &vr, 1, &mut p) };
        let v = (!p.is_null()).then(|| unsafe { CStr::from_ptr(p) }.to_string_lossy().to_string());
        (s, v)
    }

    /// fmi2GetRealStatus(fmi2LastSuccessfulTime).
    pub fn last_successful_time(&self) -> (c_int, f64) {
        let f =
            self.sym::<unsafe extern "C" fn(Comp, c_int, *mut f64) -> c_int>("fmi2GetRealStatus");
        let mut v = f64::NAN;
        let s = unsafe { f(self.c, 2, &mut v) };
        (s, v)
    }

    pub fn set_debug_logging(&self, on: bool) -> c_int {
        let f = self
            .sym::<unsafe extern "C" fn(Comp, c_int, usize, *const *const c_char) -> c_int>(
                "fmi2SetDebugLogging",
            );
        unsafe { f(self.c, on as c_int, 0, std::ptr::null()) }
    }

    /// fmi2GetFMUstate into a new handle.
    pub fn get_state(&self) -> (c_int, *mut c_void) {
        let f =
            self.sym::<unsafe extern "C" fn(Comp, *mut *mut c_void) -> c_int>("fmi2GetFMUstate");
        let mut st: *mut c_void = std::ptr::null_mut();
        let s = unsafe { f(self.c, &mut st) };
        (s, st)
    }

    pub fn set_state(&self, st: *mut c_void) -> c_int {
        let f = self.sym::<unsafe extern "C" fn(Comp, *mut c_void) -> c_int>("fmi2SetFMUstate");
        unsafe { f(self.c, st) }
    }

    pub fn free_state(&self, st: &mut *mut c_void) -> c_int {
        let f =
            self.sym::<unsafe extern "C" fn(Comp, *mut *mut c_void) -> c_int>("fmi2FreeFMUstate");
        unsafe { f(self.c, st) }
    }

    /// fmi2SerializedFMUstateSize and fmi2SerializeFMUstate.
    pub fn serialize(&self, st: *mut c_void) -> (c_int, Vec<u8>) {
        let size = self.sym::<unsafe extern "C" fn(Comp, *mut c_void, *mut usize) -> c_int>(
            "fmi2SerializedFMUstateSize",
        );
        let ser = self.sym::<unsafe extern "C" fn(Comp, *mut c_void, *mut c_char, usize) -> c_int>(
            "fmi2SerializeFMUstate",
        );
        let mut n = 0usize;
        let s = unsafe { size(self.c, st, &mut n) };
        if s != OK {
            return (s, Vec::new());
        }
        let mut bytes = vec![0u8; n];
        let s = unsafe { ser(self.c, st, bytes.as_mut_ptr() as *mut c_char, n) };
        (s, bytes)
    }

    /// fmi2DeSerializeFMUstate into a new handle.
    pub fn deserialize(&self, bytes: &[u8]) -> (c_int, *mut c_void) {
        let de = self
            .sym::<unsafe extern "C" fn(Comp, *const c_char, usize, *mut *mut c_void) -> c_int>(
                "fmi2DeSerializeFMUstate",
            );
        let mut st: *mut c_void = std::ptr::null_mut();
        let s = unsafe {
            de(
                self.c,
                bytes.as_ptr() as *const c_char,
                bytes.len(),
                &mut st,
            )
        };
        (s, st)
    }

    pub fn log(&self) -> Vec<String> {
        self.log.lock().unwrap().clone()
    }

    pub fn log_len(&self) -> usize {
        self.log.lock().unwrap().len()
    }

    pub fn last_log(&self) -> String {
        self.log().last().cloned().unwrap_or_default()
    }
}

impl Drop for Instance<'_> {
    fn drop(&mut self) {
        if !self.c.is_null() {
            let f = self.sym::<unsafe extern "C" fn(Comp)>("fmi2FreeInstance");
            unsafe { f(self.c) };
        }
    }
}
