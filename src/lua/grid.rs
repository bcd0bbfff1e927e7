//! Sweep definitions as data (`tkr sweep grid.toml`, and the Dask sweep of
//! `examples/dask_sweep.py`, which reads the same file): one protocol script,
//! fixed parameters, a grid of parameter values whose Cartesian product is
//! the run list (plus explicit runs), and the summary columns. Each run is
//! the script run with its parameters as `--set` overrides, so a grid run
//! and `tkr run <script> --set ...` are the same protocol.
//!
//! ```toml
//! name = "pcl_grid"
//! script = "../lua/pcl_laxity.lua"     # relative to this file
//! [set]                                # every run
//! axial_n = 200
//! [grid]                               # product, keys in alphabetical
//! flexion_deg = [0, 45, 90]            # order, the last varying fastest
//! pcl = ["normal", "tight"]
//! [[run]]                              # and/or explicit runs
//! flexion_deg = 30
//! pcl = "none"
//! [[summary]]
//! title = "anterior laxity [mm]"
//! channel = ["ap", "ap_force"]
//! reduce = "laxity_anterior"
//! scale = 1000
//! level = 70
//! ```
//!
//! Run names are `<key>-<value>` pairs joined by `_` (grid and run keys
//! only), e.g. `flexion_deg-45_pcl-tight`.
//!
//! A file is checked before any run is built: float values must be finite
//! (a script parameter is a finite number), the summary's `scale` and
//! `level` too, and the grid may hold at most [`MAX_RUNS`] runs (its
//! product is counted first, so a file of many long lists is an error, not
//! an endless build).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::lua::{Limits, Script};
use crate::protocol::spec::{Plan, Reduce, SummaryColumn, Sweep};

#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
enum GridValue {
    Int(i64),
    Float(f64),
    Bool(bool),
    Text(String),
}

/// Most runs a sweep file may define (grid product plus explicit runs). Each
/// run is a simulation of seconds or more: more than this is a mistake in
/// the file, and building their parameter lists would exhaust memory first.
pub const MAX_RUNS: usize = 100_000;

impl GridValue {
    /// A float must be finite: no script parameter takes NaN or infinity.
    fn check(&self, context: &str, key: &str) -> Result<()> {
        match self {
            GridValue::Float(x) if !x.is_finite() => Err(Error::parameter(
                context,
                key,
                x,
                "a finite number (script parameters are finite)",
            )),
            _ => Ok(()),
        }
    }

    fn text(&self) -> String {
        match self {
            GridValue::Int(i) => i.to_string(),
            GridValue::Float(x) => format!("{x}"),
            GridValue::Bool(b) => b.to_string(),
            GridValue::Text(s) => s.clone(),
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ColumnSpec {
    title: Option<String>,
    channel: ChannelList,
    #[serde(default)]
    reduce: Option<String>,
    #[serde(default)]
    scale: Option<f64>,
    #[serde(default)]
    level: Option<f64>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(untagged)]
enum ChannelList {
    One(String),
    Many(Vec<String>),
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    name: Option<String>,
    script: String,
    #[serde(default)]
    set: BTreeMap<String, GridValue>,
    #[serde(default)]
    grid: BTreeMap<String, Vec<GridValue>>,
    #[serde(default)]
    run: Vec<BTreeMap<String, GridValue>>,
    #[serde(default)]
    summary: Vec<ColumnSpec>,
}

/// A parsed sweep definition.
#[derive(Clone, Debug)]
pub struct Grid {
    pub name: String,
    /// The protocol script, resolved against the grid file's folder.
    pub script: PathBuf,
    /// Per run: its name and every `--set` override (fixed ones first).
    pub runs: Vec<(String, Vec<(String, String)>)>,
    pub summary: Vec<SummaryColumn>,
}

fn safe(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-.".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect()
}

impl Grid {
    pub fn load(path: &Path) -> Result<Grid> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Grid::from_toml(&text, path)
    }

    pub fn from_toml(text: &str, path: &Path) -> Result<Grid> {
        let file = path.display().to_string();
        let g: GridFile = toml::from_str(text).map_err(|e| Error::Model {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        for (k, v) in &g.set {
            v.check(&format!("{file}: set"), k)?;
        }
        let mut product: usize = 1;
        for (k, values) in &g.grid {
            for v in values {
                v.check(&format!("{file}: grid"), k)?;
            }
            product = product.saturating_mul(values.len());
        }
        for (i, r) in g.run.iter().enumerate() {
            for (k, v) in r {
                v.check(&format!("{file}: run[{}]", i + 1), k)?;
            }
        }
        let total = if g.grid.is_empty() { 0 } else { product }.saturating_add(g.run.len());
        if total > MAX_RUNS {
            return Err(Error::parameter(
                format!("{file}: grid"),
                "runs",
                if total == usize::MAX {
                    "more than addressable".to_string()
                } else {
                    total.to_string()
                },
                format!("at most {MAX_RUNS} runs (the product of the [grid] lists plus the [[run]] tables)"),
            ));
        }
        let fixed: Vec<(String, String)> =
            g.set.iter().map(|(k, v)| (k.clone(), v.text())).collect();
        let mut combos: Vec<Vec<(String, String)>> = Vec::new();
        if !g.grid.is_empty() {
            combos.push(Vec::new());
            for (k, values) in &g.grid {
                if values.is_empty() {
                    return Err(Error::parameter(
                        format!("{file}: grid"),
                        k,
                        "[]",
                        "at least one value",
                    ));
                }
                if g.set.contains_key(k) {
                    return Err(Error::parameter(
                        format!("{file}: grid"),
                        k,
                        "also in [set]",
                        "each parameter either fixed in [set] or varied in [grid]",
                    ));
                }
                combos = combos
                    .into_iter()
                    .flat_map(|c| {
                        values.iter().map(move |v| {
                            let mut c = c.clone();
                            c.push((k.clone(), v.text()));
                            c
                        })
                    })
                    .collect();
            }
        }
        for r in &g.run {
            combos.push(r.iter().map(|(k, v)| (k.clone(), v.text())).collect());
        }
        if combos.is_empty() {
            return Err(Error::parameter(
                &file,
                "grid / run",
                "none",
                "a [grid] of parameter values or at least one [[run]]",
            ));
        }
        let mut runs = Vec::new();
        for c in combos {
            let name = if c.is_empty() {
                "run".to_string()
            } else {
                c.iter()
                    .map(|(k, v)| format!("{}-{}", safe(k), safe(v)))
                    .collect::<Vec<_>>()
                    .join("_")
            };
            let mut sets = fixed.clone();
            for (k, v) in c {
                match sets.iter_mut().find(|(n, _)| *n == k) {
                    Some(slot) => slot.1 = v,
                    None => sets.push((k, v)),
                }
            }
            runs.push((name, sets));
        }
        let mut summary = Vec::new();
        for (i, c) in g.summary.iter().enumerate() {
            let ctx = format!("{file}: summary[{}]", i + 1);
            let channels = match &c.channel {
                ChannelList::One(s) => vec![s.clone()],
                ChannelList::Many(v) => v.clone(),
            };
            let reduce = c.reduce.clone().unwrap_or_else(|| "max".into());
            for (name, v) in [("scale", c.scale), ("level", c.level)] {
                if let Some(x) = v.filter(|x| !x.is_finite()) {
                    return Err(Error::parameter(&ctx, name, x, "a finite number"));
                }
            }
            summary.push(SummaryColumn {
                title: c
                    .title
                    .clone()
                    .unwrap_or_else(|| format!("{reduce} {}", channels.join("/"))),
                channels,
                reduce: Reduce::from_name(&ctx, &reduce)?,
                scale: c.scale.unwrap_or(1.0),
                level: c.level.unwrap_or(70.0),
            });
        }
        Ok(Grid {
            name: g.name.unwrap_or_else(|| {
                path.file_stem()
                    .map(|s| s.to_string_lossy().into_owned())
                    .unwrap_or_else(|| "sweep".into())
            }),
            script: base.join(&g.script),
            runs,
            summary,
        })
    }

    /// Build every run's protocol with the script (each in its own
    /// interpreter) into one sweep. A parameter the script does not declare
    /// is an error before anything runs.
    pub fn to_sweep(&self) -> Result<Sweep> {
        let mut runs = Vec::with_capacity(self.runs.len());
        for (name, sets) in &self.runs {
            let (script, plan) = Script::load(&self.script, sets, Limits::default())
                .map_err(|e| e.context(format!("sweep '{}', run '{name}'", self.name)))?;
            let Plan::Single(mut p) = plan else {
                return Err(Error::parameter(
                    format!("sweep '{}'", self.name),
                    "script",
                    self.script.display(),
                    "a script that returns one tkr.protocol{...}",
                ));
            };
            if script.hook_count() > 0 {
                return Err(Error::parameter(
                    format!("sweep '{}'", self.name),
                    "script",
                    self.script.display(),
                    "a protocol without hooks (hooks cannot run in a sweep)",
                ));
            }
            p.name = name.clone();
            runs.push(p);
        }
        let s = Sweep {
            name: self.name.clone(),
            runs,
            summary: self.summary.clone(),
        };
        s.validate()?;
        Ok(s)
    }
}
