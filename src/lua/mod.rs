//! Lua protocol scripts: a sandboxed Lua 5.4 interpreter (vendored) with the
//! `tkr` API that builds a [`Protocol`] or a [`Sweep`] declaratively, script
//! parameters overridable from the command line (`--set key=value`), and the
//! per-sample hooks a script may attach to a phase. The script only builds
//! data; the engine ([`crate::protocol::exec`]) runs it, so the time loop
//! never calls into Lua except for an explicit hook. API reference:
//! `docs/protocol-api.md`.
//!
//! Safety: scripts are user input; [`sandbox`] says what they get and the
//! limits (memory, an instruction budget and a wall-clock limit per entry
//! into Lua) that stop a runaway or hostile script with a clear message.

mod api;
pub mod frame_tests;
pub mod grid;
pub mod sandbox;

use std::path::{Path, PathBuf};
use std::sync::Arc;

use mlua::{Function, Lua, Table, Value};

use crate::error::{Error, Result};
use crate::protocol::exec::Hook;
use crate::protocol::spec::Plan;

/// A script parameter's default (as declared by `tkr.params`).
#[derive(Clone, Debug, PartialEq)]
pub enum ParamValue {
    Number(f64),
    Bool(bool),
    Text(String),
}

use sandbox::Guard;
pub use sandbox::Limits;

/// A loaded script: its interpreter (kept for the hooks) and what it built.
pub struct Script {
    lua: Lua,
    name: String,
    guard: Arc<Guard>,
    hooks: Vec<Function>,
    params: Vec<(String, ParamValue)>,
    /// The reusable channel table handed to hooks.
    channels: Option<Table>,
}

/// A parameter override for `tkr.params`: text as typed on the command
/// line (parsed to the parameter's type), or a value that already has one
/// (an FMU parameter, a `tkr.load_protocol` argument).
#[derive(Clone, Debug, PartialEq)]
pub enum Setting {
    Text(String),
    Number(f64),
    Bool(bool),
}

impl std::fmt::Display for Setting {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Setting::Text(t) => f.write_str(t),
            Setting::Number(x) => write!(f, "{x}"),
            Setting::Bool(b) => write!(f, "{b}"),
        }
    }
}

/// Command-line settings (text) as [`Setting`]s.
fn as_text(sets: &[(String, String)]) -> Vec<(String, Setting)> {
    sets.iter()
        .map(|(k, v)| (k.clone(), Setting::Text(v.clone())))
        .collect()
}

impl Script {
    /// Run the script at `path` with parameter overrides `sets` (key, value
    /// as typed on the command line) and return what it built.
    pub fn load(path: &Path, sets: &[(String, String)], limits: Limits) -> Result<(Script, Plan)> {
        let source = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Script::from_source(&source, path, sets, limits)
    }

    /// [`Script::load`] from source text; `path` names it in messages and
    /// anchors relative paths (CSV tables) at its directory.
    pub fn from_source(
        source: &str,
        path: &Path,
        sets: &[(String, String)],
        limits: Limits,
    ) -> Result<(Script, Plan)> {
        let (script, built) = Script::built_from_source(source, path, sets, limits)?;
        match built {
            Built::Frame(plan) => Ok((script, plan)),
            Built::Rig(_) => Err(Error::script(
                &script.name,
                format!(
                    "{}: returns a knee-rig protocol (tkr.rig / tkr.rig_study): run it with `tkr run` or as the FMU's protocol; sweep files take test-frame protocols",
                    script.name
                ),
            )),
        }
    }

    /// Run the script at `path` and return what it built: a test-frame plan
    /// or a knee-rig plan.
    pub fn load_built(
        path: &Path,
        sets: &[(String, String)],
        limits: Limits,
    ) -> Result<(Script, Built)> {
        Script::load_built_in(path, sets, limits, &crate::implants::models_dir())
    }

    /// [`Script::load_built`] with rig names (`model.rig`) resolved in the
    /// models folder `models` (the FMU's `resources/models`) instead of
    /// the built-in one.
    pub fn load_built_in(
        path: &Path,
        sets: &[(String, String)],
        limits: Limits,
        models: &Path,
    ) -> Result<(Script, Built)> {
        let source = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Script::built_from_source_in(&source, path, sets, limits, models.to_path_buf())
    }

    /// [`Script::load_built`] from source text.
    pub fn built_from_source(
        source: &str,
        path: &Path,
        sets: &[(String, String)],
        limits: Limits,
    ) -> Result<(Script, Built)> {
        Script::built_from_source_in(source, path, sets, limits, crate::implants::models_dir())
    }

    fn built_from_source_in(
        source: &str,
        path: &Path,
        sets: &[(String, String)],
        limits: Limits,
        models: PathBuf,
    ) -> Result<(Script, Built)> {
        Script::built_under(source, path, &as_text(sets), Guard::new(limits), models, 0)
    }

    /// [`Script::load_built_typed`] of the source text of the script at
    /// `path` (a script built into the binary).
    pub fn built_typed_from_source(
        source: &str,
        path: &Path,
        sets: &[(String, Setting)],
        limits: Limits,
    ) -> Result<(Script, Built)> {
        let models = crate::implants::models_dir();
        Script::built_under(source, path, sets, Guard::new(limits), models, 0)
    }

    /// [`Script::load_built_in`] with typed settings (the FMU's parameters:
    /// a Real stays the number it is, never text parsed again).
    pub fn load_built_typed(
        path: &Path,
        sets: &[(String, Setting)],
        limits: Limits,
        models: &Path,
    ) -> Result<(Script, Built)> {
        let source = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Script::built_under(
            &source,
            path,
            sets,
            Guard::new(limits),
            models.to_path_buf(),
            0,
        )
    }

    /// Load the script at `path` as a nested `tkr.load_protocol` of a
    /// script running under `guard`: the same budget and deadline, so a
    /// chain of loads cannot multiply its parent's limits.
    pub(crate) fn load_nested(
        path: &Path,
        sets: &[(String, Setting)],
        guard: Arc<Guard>,
        models: &Path,
        depth: usize,
    ) -> Result<(Script, Built)> {
        let source = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Script::built_under(&source, path, sets, guard, models.to_path_buf(), depth)
    }

    fn built_under(
        source: &str,
        path: &Path,
        sets: &[(String, Setting)],
        guard: Arc<Guard>,
        models: PathBuf,
        depth: usize,
    ) -> Result<(Script, Built)> {
        let name = path.display().to_string();
        let lua = sandbox::new_lua(&name, guard.clone())
            .map_err(|e| Error::script(&name, e.to_string()))?;
        lua.set_app_data(api::LoadDepth(depth));
        let base_dir = path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from("."));
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| "protocol".into());
        let state = api::install(&lua, &name, &stem, base_dir, models, sets)
            .map_err(|e| Error::script(&name, e.to_string()))?;
        let value: Value = lua
            .load(source)
            .set_name(format!("@{name}"))
            .set_mode(mlua::ChunkMode::Text)
            .eval()
            .map_err(|e| script_error(&name, &e, &guard))?;
        let plan = api::finish(&lua, &state, value).map_err(|e| script_error(&name, &e, &guard))?;
        if guard.tripped().is_some() {
            let e = mlua::Error::RuntimeError(String::new());
            return Err(script_error(&name, &e, &guard));
        }
        let hooks = state.borrow().hooks.clone();
        let params = state.borrow().declared.clone();
        Ok((
            Script {
                lua,
                name,
                guard,
                hooks,
                params,
                channels: None,
            },
            plan,
        ))
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// The parameters the script declared (sorted by name), with their
    /// defaults (before `--set`).
    pub fn params(&self) -> &[(String, ParamValue)] {
        &self.params
    }

    /// Number of hooks the script registered.
    pub fn hook_count(&self) -> usize {
        self.hooks.len()
    }
}

impl Script {
    /// The `ch` table a hook reads: every channel by name; reading any other
    /// name is an error naming the closest channel (a misspelt name would
    /// otherwise read as nil and fail later, or silently, in arithmetic).
    fn channel_table(&self, names: &[String]) -> mlua::Result<mlua::Table> {
        let t = self.lua.create_table()?;
        let valid = names.to_vec();
        let index = self.lua.create_function(
            move |_, (_, key): (Value, Value)| -> mlua::Result<Value> {
                let key = match &key {
                    Value::String(s) => format!("'{}'", s.to_string_lossy()),
                    other => crate::output::with_article(other.type_name()),
                };
                let names: Vec<&str> = valid.iter().map(String::as_str).collect();
                let bare = key.trim_matches('\'');
                Err(mlua::Error::RuntimeError(format!(
                    "unknown channel {key}{}",
                    crate::output::did_you_mean(bare, names.iter().copied())
                )))
            },
        )?;
        let meta = self.lua.create_table()?;
        meta.raw_set("__index", index)?;
        t.set_metatable(Some(meta))?;
        Ok(t)
    }
}

impl Hook for Script {
    fn call(
        &mut self,
        hook: usize,
        phase: &str,
        names: &[String],
        row: &[f64],
    ) -> Result<Vec<(String, f64)>> {
        let name = self.name.clone();
        let guard = self.guard.clone();
        let ctx = move |e: mlua::Error| {
            let m = lua_message(&e, &guard);
            Error::script(&name, format!("{name}: phase '{phase}' hook: {m}"))
        };
        let f = self.hooks.get(hook).cloned().ok_or_else(|| {
            Error::script(
                &self.name,
                format!("{}: phase '{phase}': no hook number {hook}", self.name),
            )
        })?;
        if self.channels.is_none() {
            self.channels = Some(self.channel_table(names).map_err(&ctx)?);
        }
        let t = self.channels.clone().expect("created above");
        for (n, v) in names.iter().zip(row) {
            t.raw_set(n.as_str(), *v).map_err(&ctx)?;
        }
        self.guard.begin();
        let time = row.first().copied().unwrap_or(0.0);
        let r: Value = f.call((time, t, phase)).map_err(&ctx)?;
        if self.guard.tripped().is_some() {
            return Err(ctx(mlua::Error::RuntimeError(String::new())));
        }
        let mut out = Vec::new();
        match r {
            Value::Nil => {}
            Value::Table(tab) => {
                for pair in tab.pairs::<Value, Value>() {
                    let (k, v) = pair.map_err(&ctx)?;
                    let key = match k {
                        Value::String(s) => s.to_string_lossy().to_string(),
                        other => {
                            return Err(Error::script(
                                &self.name,
                                format!(
                                    "{}: phase '{phase}' hook: returned a table with {} key; expected coordinate names",
                                    self.name,
                                    crate::output::with_article(other.type_name())
                                ),
                            ))
                        }
                    };
                    let val = match v {
                        Value::Number(x) => x,
                        Value::Integer(i) => i as f64,
                        other => {
                            return Err(Error::script(
                                &self.name,
                                format!(
                                    "{}: phase '{phase}' hook: value for '{key}' is {}; expected a number (N or N m)",
                                    self.name,
                                    crate::output::with_article(other.type_name())
                                ),
                            ))
                        }
                    };
                    out.push((key, val));
                }
                // Deterministic order regardless of Lua's table iteration.
                out.sort_by(|a, b| a.0.cmp(&b.0));
            }
            other => {
                return Err(Error::script(
                    &self.name,
                    format!(
                        "{}: phase '{phase}' hook: returned {}; expected nil or a table {{coordinate = load}}",
                        self.name,
                        crate::output::with_article(other.type_name())
                    ),
                ))
            }
        }
        Ok(out)
    }
}

/// The message of a Lua error, without mlua's wrapping and tracebacks.
fn lua_message(e: &mlua::Error, guard: &Guard) -> String {
    // A tripped limit is the error, whatever the script made of it on the
    // way out (an error object, an error in its error handler).
    if let Some(why) = guard.tripped() {
        return why.to_string();
    }
    let limits = guard.limits();
    match e {
        mlua::Error::SyntaxError { message, .. } => format!("syntax error: {message}"),
        // Lua's traceback after the message repeats what the message says
        // (script and line) for every level of a deep recursion.
        mlua::Error::RuntimeError(m) => m
            .split_once("\nstack traceback:")
            .map_or(m.as_str(), |(head, _)| head)
            .to_string(),
        mlua::Error::MemoryError(_) => format!(
            "memory limit of {} MiB exceeded (a runaway allocation?)",
            limits.memory >> 20
        ),
        mlua::Error::CallbackError { cause, .. } => lua_message(cause, guard),
        mlua::Error::WithContext { context, cause } => {
            format!("{context}: {}", lua_message(cause, guard))
        }
        mlua::Error::ExternalError(x) => x.to_string(),
        other => other.to_string(),
    }
}

fn script_error(name: &str, e: &mlua::Error, guard: &Guard) -> Error {
    let m = lua_message(e, guard);
    if m.starts_with(name) {
        Error::script(name, m)
    } else {
        Error::script(name, format!("{name}: {m}"))
    }
}

/// What a script built: a test-frame plan (protocol or sweep) or a
/// knee-rig plan (`tkr.rig` / `tkr.rig_study`).
// Built once per script load and matched at once: boxing the plan would buy
// nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum Built {
    Frame(Plan),
    Rig(crate::rig::RigPlan),
}

/// Parse `key=value` command-line settings.
pub fn parse_sets(items: &[String]) -> Result<Vec<(String, String)>> {
    items
        .iter()
        .map(|s| {
            s.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.to_string()))
                .filter(|(k, _)| !k.is_empty())
                .ok_or_else(|| Error::parameter("--set", "setting", s, "key=value"))
        })
        .collect()
}
