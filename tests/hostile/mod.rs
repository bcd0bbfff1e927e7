//! The hostile protocol scripts both sandbox suites run: tests/lua_sandbox.rs
//! (loading, hooks, `tkr run`, `tkr sweep`) and fmu/tests/sandbox.rs (the
//! FMU). One list, so the FMU meets every attack the command line does.

#![allow(dead_code)]

pub const BUDGET: &str = "instruction budget";
pub const PATTERN: &str = "matching steps";
pub const FINALIZER: &str = "finalizers (__gc) are not allowed";
pub const MEMORY: &str = "memory limit";
pub const TIME: &str = "time limit";

/// The attacks: (what, script body, the limit its error must name).
pub fn attacks() -> Vec<(&'static str, &'static str, &'static str)> {
    vec![
        ("bare loop", "while true do end", BUDGET),
        (
            "pcall loop",
            "while true do pcall(function() while true do end end) end",
            BUDGET,
        ),
        (
            "xpcall loop",
            "while true do xpcall(function() while true do end end, function(e) return e end) end",
            BUDGET,
        ),
        (
            "xpcall handler that never returns",
            "while true do xpcall(function() error('x') end, function() while true do end end) end",
            BUDGET,
        ),
        (
            "pcall of pcall",
            "local function f() while true do pcall(f) end end while true do pcall(f) end",
            BUDGET,
        ),
        (
            "finalizer",
            "setmetatable({}, { __gc = function() while true do end end })",
            FINALIZER,
        ),
        (
            "finalizer behind pcall",
            "pcall(setmetatable, {}, { __gc = function() while true do end end }) while true do end",
            BUDGET,
        ),
        (
            "backtracking pattern",
            r#"return string.find(string.rep("a", 300), string.rep(".-", 10) .. "b")"#,
            PATTERN,
        ),
        (
            "backtracking pattern as a method, in gsub",
            r#"return (("a"):rep(300)):gsub(("(.-)"):rep(8) .. "b", "")"#,
            PATTERN,
        ),
        (
            "string.rep of the empty string",
            r#"return string.rep("", 1e15)"#,
            BUDGET,
        ),
        (
            "string.rep doubling",
            r#"local s = "x" for i = 1, 60 do s = s .. s end"#,
            MEMORY,
        ),
        ("table.move bomb", "table.move({}, 1, 1e12, 2)", BUDGET),
        (
            "table.insert shifts",
            "local t = {} for i = 1, 1e6 do t[i] = i end while true do table.insert(t, 1, 0) table.remove(t, 1) end",
            BUDGET,
        ),
        (
            "__index loop",
            "local t = setmetatable({}, { __index = function(t, k) return t[k] end }) return t.x",
            "stack overflow",
        ),
        (
            "error object whose __tostring never returns",
            "error(setmetatable({}, { __tostring = function() while true do end end }))",
            BUDGET,
        ),
        (
            "tostring loop caught by pcall",
            "local e = setmetatable({}, { __tostring = function() while true do end end }) while true do pcall(tostring, e) end",
            BUDGET,
        ),
    ]
}

/// A protocol whose per-sample hook runs the attack: the load succeeds, the
/// first hook call fails with the limit named, and the run stops there.
pub fn hook_protocol(body: &str) -> String {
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
    )
}
