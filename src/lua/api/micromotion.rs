//! `tkr.micromotion_study{...}`: knee-rig activities and the fixation
//! designs analysed on each (crate::study::micromotion). Keys:
//! `name`, `designs` (list of fixation design names or paths), `bone`
//! (nil: each design's; "foam" or "osteoporotic"), `runs` (a list of
//! `tkr.rig{...}`), `patellar_height` (optional map run name -> m, set on
//! those runs). docs/micromotion.md.

use mlua::{Lua, Table, UserData, Value};

use super::rig::rig_runs;
use super::{check_keys, engine, err, num_value, string, table, type_of};
use crate::micromotion::BonePreset;
use crate::rig::MicromotionStudy;

#[derive(Clone)]
pub(in crate::lua) struct LMicromotion(pub MicromotionStudy);
impl UserData for LMicromotion {}

const KEYS: [&str; 5] = ["name", "designs", "bone", "runs", "patellar_height"];

/// Install `tkr.micromotion_study` into `tkr`.
pub(super) fn install(lua: &Lua, tkr: &Table) -> mlua::Result<()> {
    tkr.raw_set(
        "micromotion_study",
        lua.create_function(move |lua, t: Value| {
            let Value::Table(t) = t else {
                return Err(err(
                    lua,
                    format!(
                        "tkr.micromotion_study: expected a table, got {}",
                        type_of(&t)
                    ),
                ));
            };
            let s = study(lua, &t)?;
            lua.create_userdata(LMicromotion(s))
        })?,
    )
}

fn study(lua: &Lua, t: &Table) -> mlua::Result<MicromotionStudy> {
    let ctx = "tkr.micromotion_study";
    check_keys(lua, t, &KEYS, ctx)?;
    let name = string(lua, t, "name", ctx)?.unwrap_or_else(|| "micromotion".into());
    let bone = match string(lua, t, "bone", ctx)?.as_deref() {
        None => None,
        Some("foam") => Some(BonePreset::Foam),
        Some("osteoporotic") => Some(BonePreset::Osteoporotic),
        Some(other) => {
            return Err(err(
                lua,
                format!("{ctx}: bone = \"{other}\": expected \"foam\" or \"osteoporotic\" (or nil for each design's own)"),
            ))
        }
    };
    let list = |key: &str| -> mlua::Result<Table> {
        table(lua, t, key, ctx)?
            .ok_or_else(|| err(lua, format!("{ctx}: `{key}` is required (a list)")))
    };
    let mut designs = Vec::new();
    let dl = list("designs")?;
    for i in 1..=dl.raw_len() {
        match dl.raw_get::<Value>(i)? {
            Value::String(s) => designs.push(s.to_string_lossy().to_string()),
            other => {
                return Err(err(
                    lua,
                    format!(
                        "{ctx}: designs[{i}] must be a design name, got {}",
                        type_of(&other)
                    ),
                ))
            }
        }
    }
    let mut runs = rig_runs(lua, &list("runs")?, ctx)?;
    if let Some(h) = table(lua, t, "patellar_height", ctx)? {
        for pair in h.pairs::<String, Value>() {
            let (run, v) = pair?;
            let key = format!("patellar_height.{run}");
            let m = num_value(lua, &v, ctx, &key)?
                .ok_or_else(|| err(lua, format!("{ctx}: {key}: expected a height in m")))?;
            let Some(p) = runs.iter_mut().find(|p| p.name == run) else {
                return Err(err(
                    lua,
                    format!("{ctx}: {key}: no run named `{run}` in `runs`"),
                ));
            };
            p.patellar_height = Some(m);
        }
    }
    let s = MicromotionStudy {
        name,
        designs,
        bone,
        activities: runs,
    };
    s.validate().map_err(|e| engine(lua, e))?;
    Ok(s)
}
