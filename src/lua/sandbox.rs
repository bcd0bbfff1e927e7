//! The Lua sandbox a protocol script runs in: which libraries it gets, and
//! the limits no script can escape.
//!
//! Scripts are user input (a sweep file, an FMU `protocol` parameter), so
//! the sandbox assumes a hostile one:
//! - Only `table`, `string`, `math`, `utf8` and a safe part of the base
//!   library are loaded: no `os`, `io`, `debug`, `package`, `coroutine`,
//!   `load`, `dofile`, `loadfile` or `collectgarbage`. `require` reaches
//!   only the modules built into the binary (`require "tkr.frame_test"`,
//!   [`MODULES`]), never the file system.
//! - A [`Guard`] holds one instruction budget and one wall-clock deadline per
//!   entry into Lua (running the script, one hook call). Once either runs
//!   out the guard is tripped for good: every further check fails, and
//!   `pcall` / `xpcall` re-raise the limit's error instead of returning it,
//!   so no script can catch its way past the limit. Nested
//!   `tkr.load_protocol` calls share their parent's guard.
//! - Work done inside C library functions is charged to the same budget
//!   (`string.rep` by its count, table shifts and sorts by their sizes,
//!   pattern functions by their subject), and the pattern functions refuse a
//!   pattern whose worst-case backtracking on the subject exceeds
//!   [`PATTERN_STEPS`] matching steps, since C code cannot be interrupted.
//! - `setmetatable` refuses `__gc`: Lua runs finalizers with hooks off when
//!   the interpreter closes, out of any budget's reach.
//! - `print` formats values as Lua's own `tostring` does and writes to
//!   stderr, tagged with the script's name; `math.random` starts from a fixed
//!   seed, so a script gives the same protocol at every run.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use mlua::{HookTriggers, Lua, LuaOptions, MultiValue, StdLib, Table, Value, VmState};

/// Resource limits of a script.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limits {
    /// Bytes the interpreter may allocate.
    pub memory: usize,
    /// Lua VM instructions (and charged C work) per entry: running the
    /// script with its nested loads, or one hook call.
    pub instructions: u64,
    /// Wall-clock time per entry.
    pub time: Duration,
}

/// Environment variable that sets the per-entry wall-clock limit, in
/// seconds (`tkr --lua-time-limit S` sets it too); the FMU reads it as well.
pub const TIME_LIMIT_ENV: &str = "TKR_LUA_TIME_LIMIT";

/// The default per-entry wall-clock limit.
pub const DEFAULT_TIME: Duration = Duration::from_secs(5);

impl Default for Limits {
    fn default() -> Self {
        Limits {
            memory: 64 << 20,
            instructions: 50_000_000,
            time: time_limit_from_env().unwrap_or(DEFAULT_TIME),
        }
    }
}

/// The wall-clock limit set in [`TIME_LIMIT_ENV`], if it is a positive
/// number of seconds; anything else keeps the default (the CLI checks its
/// option before setting the variable).
fn time_limit_from_env() -> Option<Duration> {
    let s = std::env::var(TIME_LIMIT_ENV).ok()?;
    parse_time_limit(&s).ok()
}

/// A wall-clock limit in seconds, as typed: a positive, finite number.
pub fn parse_time_limit(s: &str) -> std::result::Result<Duration, String> {
    match s.trim().parse::<f64>() {
        Ok(x) if x.is_finite() && x > 0.0 && x < 1e9 => Ok(Duration::from_secs_f64(x)),
        _ => Err(format!(
            "expected a positive number of seconds for the Lua time limit, got '{s}'"
        )),
    }
}

/// Granularity of the instruction budget check: the count hook runs every
/// this many VM instructions.
const BUDGET_STEP: u32 = 10_000;

/// Budget units a `pcall` / `xpcall` costs, and one that catches an error:
/// about their run time in VM instructions (measured on the hostile suite's
/// nested-pcall loop, tests/lua_sandbox.rs).
const PCALL_COST: u64 = 100;
const CAUGHT_ERROR_COST: u64 = 2_000;

/// Most worst-case matching steps a pattern function may take (a bound on
/// the backtracking of Lua's matcher; see [`pattern_steps`]). About a tenth
/// of a second of C code.
pub const PATTERN_STEPS: f64 = 1e8;

/// The budget and deadline of one script (shared with its nested loads).
pub struct Guard {
    limits: Limits,
    used: AtomicU64,
    epoch: Instant,
    /// Nanoseconds after `epoch` at which the current entry runs out.
    deadline: AtomicU64,
    /// Why the guard tripped; set once, never cleared.
    tripped: OnceLock<String>,
}

impl Guard {
    pub fn new(limits: Limits) -> Arc<Guard> {
        let g = Guard {
            limits,
            used: AtomicU64::new(0),
            epoch: Instant::now(),
            deadline: AtomicU64::new(u64::MAX),
            tripped: OnceLock::new(),
        };
        g.begin();
        Arc::new(g)
    }

    pub fn limits(&self) -> Limits {
        self.limits
    }

    /// Start an entry into Lua: a fresh budget and deadline. A tripped guard
    /// stays tripped.
    pub fn begin(&self) {
        self.used.store(0, Ordering::Relaxed);
        let end = self.epoch.elapsed().saturating_add(self.limits.time);
        let ns = u64::try_from(end.as_nanos()).unwrap_or(u64::MAX);
        self.deadline.store(ns, Ordering::Relaxed);
    }

    /// Why the guard tripped, if it has.
    pub fn tripped(&self) -> Option<&str> {
        self.tripped.get().map(String::as_str)
    }

    fn trip(&self, why: String) -> mlua::Error {
        let _ = self.tripped.set(why);
        self.error()
    }

    fn error(&self) -> mlua::Error {
        mlua::Error::RuntimeError(self.tripped().unwrap_or("sandbox limit").to_string())
    }

    /// Charge `n` units of work (VM instructions, or C work counted in
    /// elements) and check the deadline.
    pub fn charge(&self, n: u64) -> mlua::Result<()> {
        if self.tripped().is_some() {
            return Err(self.error());
        }
        let used = self.used.fetch_add(n, Ordering::Relaxed).saturating_add(n);
        if used > self.limits.instructions {
            return Err(self.trip(format!(
                "instruction budget of {} per entry into Lua exceeded (an endless loop?); the limit cannot be caught by pcall",
                self.limits.instructions
            )));
        }
        let now = u64::try_from(self.epoch.elapsed().as_nanos()).unwrap_or(u64::MAX);
        if now > self.deadline.load(Ordering::Relaxed) {
            return Err(self.trip(format!(
                "time limit of {} s per entry into Lua exceeded (a runaway script?); set it with --lua-time-limit or {TIME_LIMIT_ENV}",
                self.limits.time.as_secs_f64()
            )));
        }
        Ok(())
    }
}

/// The modules a script can `require`: built into the binary (and so into
/// tkr.fmu), by name. Nothing else is reachable: a script cannot load a
/// file.
const MODULES: &[(&str, &str)] = &[(
    "tkr.frame_test",
    include_str!("../../lua/tkr/frame_test.lua"),
)];

/// Whether `name` is a built-in module (the chunk name its code runs as).
pub fn is_module(name: &str) -> bool {
    MODULES.iter().any(|(n, _)| *n == name)
}

/// `require(name)` of a built-in module: run once per interpreter (under
/// its budget, like the script), its value kept for later calls.
fn require_builtin(lua: &Lua, name: Value) -> mlua::Result<Value> {
    let names: Vec<&str> = MODULES.iter().map(|(n, _)| *n).collect();
    let Value::String(s) = &name else {
        return Err(mlua::Error::RuntimeError(format!(
            "require: expected a module name such as \"{}\", got {}",
            names[0],
            crate::output::with_article(name.type_name())
        )));
    };
    let name = s.to_string_lossy().to_string();
    let Some((_, source)) = MODULES.iter().find(|(n, _)| *n == name) else {
        return Err(mlua::Error::RuntimeError(format!(
            "require: no built-in module '{name}'{}; scripts can require {} (they cannot load files)",
            crate::output::did_you_mean(&name, names.iter().copied()),
            crate::output::one_of(&names)
        )));
    };
    const LOADED: &str = "tkr.loaded";
    let loaded: Table = match lua.named_registry_value::<Option<Table>>(LOADED)? {
        Some(t) => t,
        None => {
            let t = lua.create_table()?;
            lua.set_named_registry_value(LOADED, &t)?;
            t
        }
    };
    let kept: Value = loaded.raw_get(name.as_str())?;
    if !kept.is_nil() {
        return Ok(kept);
    }
    let v: Value = lua.load(*source).set_name(format!("={name}")).call(())?;
    let v = if v.is_nil() { Value::Boolean(true) } else { v };
    loaded.raw_set(name.as_str(), v.clone())?;
    Ok(v)
}

/// A fresh interpreter for the script `name` under `guard`: the libraries,
/// the memory limit, the count hook and the guarded base and library
/// functions. The guard is kept as the interpreter's app data, where nested
/// loads find it.
pub fn new_lua(name: &str, guard: Arc<Guard>) -> mlua::Result<Lua> {
    let lua = Lua::new_with(
        StdLib::TABLE | StdLib::STRING | StdLib::MATH | StdLib::UTF8,
        LuaOptions::default(),
    )?;
    lua.set_memory_limit(guard.limits.memory)?;
    let g = lua.globals();
    for f in ["dofile", "loadfile", "load", "require", "collectgarbage"] {
        g.raw_set(f, Value::Nil)?;
    }
    g.raw_set("require", lua.create_function(require_builtin)?)?;
    let hook_guard = guard.clone();
    lua.set_hook(
        HookTriggers::new().every_nth_instruction(BUDGET_STEP),
        move |_, _| {
            hook_guard.charge(BUDGET_STEP as u64)?;
            Ok(VmState::Continue)
        },
    )?;
    let charge = {
        let g = guard.clone();
        lua.create_function(move |_, n: Value| g.charge(work_units(&n)))?
    };
    let rethrow = {
        let g = guard.clone();
        lua.create_function(move |_, r: MultiValue| {
            // A protected call, and more so an error it catches, costs the
            // time of many VM instructions (C frames, the error value, the
            // unwinding): charged so, a loop of caught errors (a C stack
            // overflow retried at every level) runs out of budget as soon
            // as a plain loop would.
            let caught = matches!(r.front(), Some(Value::Boolean(false)));
            g.charge(if caught {
                CAUGHT_ERROR_COST
            } else {
                PCALL_COST
            })?;
            Ok(r)
        })?
    };
    let tripped = {
        let g = guard.clone();
        lua.create_function(move |_, ()| Ok(g.tripped().is_some()))?
    };
    let pattern = {
        let g = guard.clone();
        lua.create_function(
            move |_, (func, s, p, anchor): (String, Value, Value, bool)| {
                let (Some(s), Some(p)) = (as_bytes(&s), as_bytes(&p)) else {
                    // Not strings: the library function raises its own error.
                    return Ok(());
                };
                g.charge(s.len() as u64)?;
                let steps = pattern_steps(s.len(), &p, anchor);
                if steps > PATTERN_STEPS {
                    return Err(mlua::Error::RuntimeError(format!(
                        "string.{func}: the pattern '{}' on a {}-byte subject may take up to {steps:.1e} matching steps, over the limit of {PATTERN_STEPS:.0e} (Lua patterns backtrack: use a shorter subject or fewer repetition items such as '.-', '*', '+')",
                        String::from_utf8_lossy(&p),
                        s.len()
                    )));
                }
                Ok(())
            },
        )?
    };
    let script = name.to_string();
    let emit = lua.create_function(move |_, line: mlua::String| {
        eprintln!("[{script}] {}", line.to_string_lossy());
        Ok(())
    })?;
    lua.load(PRELUDE)
        .set_name("=sandbox")
        .call::<()>((charge, rethrow, tripped, pattern, emit))?;
    lua.set_app_data(guard);
    Ok(lua)
}

/// The guarded library: runs once per interpreter, before the script. Its
/// locals (the raw library functions and the Rust checks) are out of the
/// script's reach, as there is no `debug` library. Wrappers call the raw
/// functions through locals of the same name and not as tail calls, so
/// Lua's own argument errors still name the function ("bad argument #1 to
/// 'rep'").
const PRELUDE: &str = r##"
local charge, rethrow, tripped, pattern, emit = ...
local pcall, xpcall, setmetatable, rawget, rawlen = pcall, xpcall, setmetatable, rawget, rawlen
local type, tostring, tonumber, select, error = type, tostring, tonumber, select, error
local find, match, gmatch, gsub, rep = string.find, string.match, string.gmatch, string.gsub, string.rep
local insert, remove, sort, concat, move = table.insert, table.remove, table.sort, table.concat, table.move
local log = math.log
local function pass(...) return ... end

local G = _G
G.pcall = function(...) return rethrow(pcall(...)) end
-- A limit's error comes from the count hook, and Lua runs the message
-- handler of such an error with hooks off: once tripped, the script's
-- handler is not run at all (it could loop out of any budget's reach).
G.xpcall = function(f, handler, ...)
  local function guarded(...)
    if tripped() then return ... end
    return handler(...)
  end
  return rethrow(xpcall(f, guarded, ...))
end

G.setmetatable = function(t, mt)
  if type(mt) == "table" and rawget(mt, "__gc") ~= nil then
    error("setmetatable: finalizers (__gc) are not allowed in protocol scripts", 2)
  end
  return (setmetatable(t, mt))
end

G.print = function(...)
  local n = select("#", ...)
  local parts = {}
  for i = 1, n do parts[i] = tostring((select(i, ...))) end
  emit(concat(parts, "\t"))
end

string.find = function(s, p, init, plain)
  if not plain then pattern("find", s, p, true) end
  return pass(find(s, p, init, plain))
end
string.match = function(s, p, init)
  pattern("match", s, p, true)
  return pass(match(s, p, init))
end
string.gmatch = function(s, p, init)
  pattern("gmatch", s, p, false)
  return (gmatch(s, p, init))
end
string.gsub = function(s, p, repl, n)
  pattern("gsub", s, p, true)
  return pass(gsub(s, p, repl, n))
end
string.rep = function(s, n, sep)
  charge(tonumber(n))
  return (rep(s, n, sep))
end

local function len(t) if type(t) == "table" then return rawlen(t) end return 0 end
-- Sizes as the library reads them (numeric strings too); nil when not a number.
local function span(a, b)
  a, b = tonumber(a), tonumber(b)
  if a and b then charge(b - a + 1) end
end
-- A shifted element costs about two VM instructions' time.
table.insert = function(t, ...)
  if select("#", ...) >= 2 then span((...), len(t)) span((...), len(t)) end
  insert(t, ...)
end
table.remove = function(t, ...)
  if select("#", ...) >= 1 then span((...), len(t)) span((...), len(t)) end
  return (remove(t, ...))
end
table.sort = function(t, cmp)
  local n = len(t)
  if n > 1 then charge(n * log(n, 2)) end
  sort(t, cmp)
end
table.concat = function(t, sep, i, j)
  span(i or 1, j or len(t))
  return (concat(t, sep, i, j))
end
table.move = function(a1, f, e, t, a2)
  span(f, e)
  return (move(a1, f, e, t, a2))
end

math.randomseed(0)
"##;

/// Units of work a library call's size argument stands for: non-numbers and
/// non-positive sizes cost nothing (the library raises its own errors),
/// huge or non-finite ones saturate.
fn work_units(v: &Value) -> u64 {
    let x = match v {
        Value::Integer(i) => *i as f64,
        Value::Number(x) => *x,
        _ => 0.0,
    };
    if x.is_nan() || x <= 0.0 {
        0
    } else if x >= u64::MAX as f64 {
        u64::MAX
    } else {
        x as u64
    }
}

/// The bytes a string argument of a pattern function stands for (numbers
/// are coerced as Lua does, lengths close enough for a bound).
fn as_bytes(v: &Value) -> Option<Vec<u8>> {
    match v {
        Value::String(s) => Some(s.as_bytes().to_vec()),
        Value::Integer(i) => Some(i.to_string().into_bytes()),
        Value::Number(x) => Some(format!("{x:.14}").into_bytes()),
        _ => None,
    }
}

/// An upper bound on the matching steps of Lua's backtracking matcher for
/// `pat` on a subject of `n` bytes. Each repetition item (`*`, `+`, `-`),
/// balance `%b` and back-reference can end at any of the n + 1 positions
/// after those before it, so q of them try at most C(n + q, q) splits; each
/// `?` doubles the tries; and an unanchored search starts at each of the
/// n + 1 positions. `anchor` says whether a leading `^` anchors (not in
/// `gmatch`).
pub fn pattern_steps(n: usize, pat: &[u8], anchor: bool) -> f64 {
    let mut i = 0;
    let anchored = anchor && pat.first() == Some(&b'^');
    if anchored {
        i = 1;
    }
    let (mut q, mut opt) = (0u32, 0u32);
    while i < pat.len() {
        match pat[i] {
            b'(' | b')' => {
                i += 1;
                continue;
            }
            b'$' if i + 1 == pat.len() => {
                i += 1;
                continue;
            }
            b'%' => match pat.get(i + 1) {
                Some(b'b') => {
                    q += 1;
                    i += 4;
                    continue;
                }
                Some(b'f') => {
                    i = skip_set(pat, i + 2);
                    continue;
                }
                Some(d) if d.is_ascii_digit() => {
                    q += 1;
                    i += 2;
                    continue;
                }
                _ => i += 2,
            },
            b'[' => i = skip_set(pat, i),
            _ => i += 1,
        }
        match pat.get(i) {
            Some(b'*' | b'+' | b'-') => {
                q += 1;
                i += 1;
            }
            Some(b'?') => {
                opt += 1;
                i += 1;
            }
            _ => {}
        }
    }
    let n = n as f64;
    let mut splits = 1.0;
    for k in 1..=q {
        splits *= (n + k as f64) / k as f64;
    }
    let starts = if anchored { 1.0 } else { n + 1.0 };
    starts * splits * 2f64.powi(opt.min(1000) as i32)
}

/// The index just past the set `[...]` that starts at `i` (or the end).
fn skip_set(pat: &[u8], i: usize) -> usize {
    if pat.get(i) != Some(&b'[') {
        return i;
    }
    let mut j = i + 1;
    if pat.get(j) == Some(&b'^') {
        j += 1;
    }
    // A ']' first in the set is a literal.
    if pat.get(j) == Some(&b']') {
        j += 1;
    }
    while j < pat.len() {
        match pat[j] {
            b'%' => j += 2,
            b']' => return j + 1,
            _ => j += 1,
        }
    }
    pat.len()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_bound_counts_repetitions() {
        // A plain literal: one try per start.
        assert_eq!(pattern_steps(10, b"abc", true), 11.0);
        // Anchored, no repetition: one try.
        assert_eq!(pattern_steps(10, b"^abc", true), 1.0);
        // One repetition item: (n + 1) starts times (n + 1) ends.
        assert_eq!(pattern_steps(10, b"[^,%s]+", false), 121.0);
        // In gmatch a leading '^' does not anchor.
        assert_eq!(pattern_steps(10, b"^a*", false), 121.0);
        // '%b()' and a back-reference count as repetitions; '%f[%w]' does not.
        assert_eq!(pattern_steps(4, b"^%b()", true), 5.0);
        assert_eq!(pattern_steps(4, b"^(a)%1", true), 5.0);
        assert_eq!(pattern_steps(4, b"^%f[%w]a", true), 1.0);
        // The hostile case: ten '.-' on 300 bytes is far over the limit,
        // while the usual splitting and trimming idioms are far under it.
        let bomb = ".-".repeat(10) + "b";
        assert!(pattern_steps(300, bomb.as_bytes(), true) > 1e20);
        assert!(pattern_steps(200, b"^%s*(.-)%s*$", true) < PATTERN_STEPS);
        assert!(pattern_steps(2000, b"[^,%s]+", false) < PATTERN_STEPS);
    }

    #[test]
    fn work_units_saturate() {
        assert_eq!(work_units(&Value::Integer(-5)), 0);
        assert_eq!(work_units(&Value::Number(f64::NAN)), 0);
        assert_eq!(work_units(&Value::Number(1e300)), u64::MAX);
        assert_eq!(work_units(&Value::Number(2.5)), 2);
    }

    #[test]
    fn time_limits_parse() {
        assert_eq!(parse_time_limit("2.5"), Ok(Duration::from_millis(2500)));
        for bad in ["0", "-1", "nan", "inf", "x", ""] {
            assert!(parse_time_limit(bad).is_err(), "{bad}");
        }
    }
}
