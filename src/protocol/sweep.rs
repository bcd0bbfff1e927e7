//! The sweep engine: many independent protocol runs on a rayon pool (one
//! run per task, results in run order whatever the thread count), each to
//! `<dir>/<name>.csv`, with a summary table (`summary.csv`, `summary.md`)
//! reduced from every run's channels. A failed run is a row with its error
//! and the sweep goes on. Every finished run leaves a record in
//! `<dir>/.runs/<name>.toml` (its protocol's fingerprint and summary row),
//! written after its CSV is complete, so a sweep that was stopped half way
//! resumes from its folder: runs whose record matches their protocol are
//! not run again. Used by `tkr run <sweep script>`, `tkr sweep` and the
//! studies.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::model::implant::Implant;
use crate::output::markdown_table;
use crate::protocol::exec::{load_implant, run_to_csv, Channels};
use crate::protocol::spec::{Protocol, Reduce, SummaryColumn, Sweep};
use crate::study::laxity::{laxity, CubicSpline, Laxity};

/// One row of a sweep's summary.
#[derive(Clone, Debug, PartialEq)]
pub struct RunSummary {
    pub name: String,
    /// The script parameters of the run (from its protocol).
    pub params: Vec<(String, String)>,
    pub samples: usize,
    /// One value per summary column; NaN where there is none (see `notes`).
    pub values: Vec<f64>,
    /// Per column: why there is no value (e.g. a laxity threshold the run
    /// never reached), or empty.
    pub notes: Vec<String>,
    pub stopped: Option<String>,
    pub error: Option<String>,
    /// Taken from the folder's record of an earlier run of the same protocol.
    pub reused: bool,
}

impl RunSummary {
    /// The value of script parameter `key` of the run, if it has one.
    pub fn param(&self, key: &str) -> Option<&str> {
        self.params
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }
}

/// How a sweep runs.
#[derive(Clone, Copy, Debug)]
pub struct SweepOptions {
    /// Worker threads (None: all cores).
    pub threads: Option<usize>,
    /// Reuse the records of runs already finished in the output folder.
    pub resume: bool,
}

impl Default for SweepOptions {
    fn default() -> Self {
        SweepOptions {
            threads: None,
            resume: true,
        }
    }
}

/// Where a sweep is, for progress displays.
#[derive(Clone, Copy, Debug)]
pub struct SweepProgress<'a> {
    /// The run that just finished.
    pub name: &'a str,
    /// Runs finished (including reused ones) of `total`.
    pub done: usize,
    pub total: usize,
    /// Of `done`: taken from records, and failed.
    pub reused: usize,
    pub failed: usize,
}

/// The record of one finished run.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct Record {
    fingerprint: String,
    samples: usize,
    values: Vec<f64>,
    notes: Vec<String>,
    stopped: Option<String>,
    error: Option<String>,
}

/// A stable 64-bit FNV-1a hash of the run's protocol and the summary it is
/// reduced to (and the tkr version): what a record must match to be reused.
fn fingerprint(p: &Protocol, summary: &[SummaryColumn]) -> String {
    let text = format!("{}\n{p:?}\n{summary:?}", env!("CARGO_PKG_VERSION"));
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in text.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

fn record_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(".runs").join(format!("{name}.toml"))
}

fn read_record(dir: &Path, name: &str, fp: &str, columns: usize) -> Option<Record> {
    let text = std::fs::read_to_string(record_path(dir, name)).ok()?;
    let r: Record = toml::from_str(&text).ok()?;
    (r.fingerprint == fp && r.values.len() == columns && r.notes.len() == columns).then_some(r)
}

fn write_record(dir: &Path, name: &str, r: &Record) -> Result<()> {
    let path = record_path(dir, name);
    let text = toml::to_string(r)
        .map_err(|e| Error::format(path.display().to_string(), "record", e.to_string()))?;
    // Write then rename: a sweep killed mid-write leaves no half record.
    let tmp = path.with_extension("toml.tmp");
    std::fs::write(&tmp, text).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| Error::io(&path, e))
}

/// One summary value of a run, or why there is none.
fn reduce_column(
    sweep: &Sweep,
    col: &SummaryColumn,
    ch: &Channels,
    rows: &[Vec<f64>],
    stopped: Option<&str>,
) -> Result<std::result::Result<f64, String>> {
    let ctx = format!("sweep '{}': summary '{}'", sweep.name, col.title);
    let mut cols = Vec::new();
    for name in &col.channels {
        let i = ch.index(&ctx, name)?;
        let Some(j) = ch.recorded.iter().position(|&r| r == i) else {
            return Err(Error::parameter(
                &ctx,
                "channel",
                name,
                "a recorded channel (add it to `record`)",
            ));
        };
        cols.push(j);
    }
    if rows.is_empty() {
        return Ok(Err("no samples".into()));
    }
    let column = |j: usize| -> Vec<f64> { rows.iter().map(|r| r[j]).collect() };
    let v = match col.reduce {
        Reduce::Max | Reduce::Min | Reduce::MaxAbs | Reduce::Last => {
            let mut acc: Option<f64> = None;
            for &j in &cols {
                for r in rows {
                    let v = r[j];
                    acc = Some(match (col.reduce, acc) {
                        (Reduce::MaxAbs, a) => a.unwrap_or(0.0).max(v.abs()),
                        (_, None) => v,
                        (Reduce::Max, Some(a)) => a.max(v),
                        (Reduce::Min, Some(a)) => a.min(v),
                        (_, Some(_)) => v,
                    });
                }
            }
            match acc {
                Some(a) => a,
                None => return Ok(Err("no channel".into())),
            }
        }
        Reduce::Anterior | Reduce::Posterior | Reduce::Neutral => {
            let t = column(0);
            let rep = laxity(&t, &column(cols[0]), &column(cols[1]), col.level, stopped)
                .map_err(|e| e.context(&ctx))?;
            let l = match col.reduce {
                Reduce::Anterior => rep.anterior,
                Reduce::Posterior => rep.posterior,
                _ => rep.neutral,
            };
            match l {
                Laxity::At { displacement, .. } => displacement,
                Laxity::NotReached(why) => return Ok(Err(why)),
            }
        }
        Reduce::At => {
            let t = column(0);
            let x = CubicSpline::new(&t, &column(cols[0])).map_err(|e| e.context(&ctx))?;
            let f = column(cols[1]);
            let dir = if col.level < f[0] { -1 } else { 1 };
            let fs = CubicSpline::new(&t, &f).map_err(|e| e.context(&ctx))?;
            match fs.first_crossing(col.level, dir, t[0]) {
                Some(tc) => x.eval(tc),
                None => {
                    return Ok(Err(format!(
                        "{} never reaches {}{}",
                        col.channels[1],
                        col.level,
                        stopped
                            .map(|s| format!(" before the run stopped: {s}"))
                            .unwrap_or_default()
                    )))
                }
            }
        }
    };
    Ok(Ok(v * col.scale))
}

fn summarise(
    sweep: &Sweep,
    ch: &Channels,
    rows: &[Vec<f64>],
    stopped: Option<&str>,
) -> Result<(Vec<f64>, Vec<String>)> {
    let mut values = Vec::new();
    let mut notes = Vec::new();
    for col in &sweep.summary {
        match reduce_column(sweep, col, ch, rows, stopped)? {
            Ok(v) => {
                values.push(v);
                notes.push(String::new());
            }
            Err(why) => {
                values.push(f64::NAN);
                notes.push(why);
            }
        }
    }
    Ok((values, notes))
}

fn run_one(sweep: &Sweep, p: &Protocol, implant: Arc<Implant>, dir: &Path) -> (RunSummary, Record) {
    let n = sweep.summary.len();
    let mut rows: Vec<Vec<f64>> = Vec::new();
    let mut s = RunSummary {
        name: p.name.clone(),
        params: p.params.clone(),
        samples: 0,
        values: vec![f64::NAN; n],
        notes: vec![String::new(); n],
        stopped: None,
        error: None,
        reused: false,
    };
    match run_to_csv(p, implant, dir, None, &mut |r| rows.push(r.to_vec())) {
        Ok((r, ch, _)) => {
            s.samples = rows.len();
            match r {
                Ok(o) => s.stopped = o.stopped,
                Err(e) => s.error = Some(e.to_string()),
            }
            let why = s.stopped.clone().or_else(|| s.error.clone());
            match summarise(sweep, &ch, &rows, why.as_deref()) {
                Ok((v, notes)) => {
                    s.values = v;
                    s.notes = notes;
                }
                Err(e) => s.error = Some(e.to_string()),
            }
        }
        Err(e) => s.error = Some(e.to_string()),
    }
    let rec = Record {
        fingerprint: fingerprint(p, &sweep.summary),
        samples: s.samples,
        values: s.values.clone(),
        notes: s.notes.clone(),
        stopped: s.stopped.clone(),
        error: s.error.clone(),
    };
    (s, rec)
}

/// Run every protocol of `sweep` (see the module header) and write
/// `summary.csv` and `summary.md` in `dir`. Returns the summary rows (run
/// order) and the Markdown path.
pub fn run_sweep(
    sweep: &Sweep,
    dir: &Path,
    opts: SweepOptions,
    progress: &(dyn Fn(SweepProgress) + Sync),
) -> Result<(Vec<RunSummary>, PathBuf)> {
    sweep.validate()?;
    if sweep.runs.iter().any(Protocol::has_hooks) {
        return Err(Error::parameter(
            format!("sweep '{}'", sweep.name),
            "hook",
            "a phase with a hook",
            "no hooks in a sweep (hooks run in the script's single interpreter; run such protocols one at a time)",
        ));
    }
    std::fs::create_dir_all(dir.join(".runs")).map_err(|e| Error::io(dir, e))?;
    let n = sweep.summary.len();
    // Reuse what an earlier, interrupted or finished, sweep left.
    let prior: Vec<Option<Record>> = sweep
        .runs
        .iter()
        .map(|p| {
            (opts.resume && dir.join(format!("{}.csv", p.name)).exists())
                .then(|| read_record(dir, &p.name, &fingerprint(p, &sweep.summary), n))
                .flatten()
        })
        .collect();
    // Each implant once (in parallel: building one is seconds of work).
    let mut needed: Vec<&Protocol> = Vec::new();
    for (r, prior) in sweep.runs.iter().zip(&prior) {
        if prior.is_none() && !needed.iter().any(|n| n.model.implant == r.model.implant) {
            needed.push(r);
        }
    }
    let load = || -> Result<Vec<(String, Arc<Implant>)>> {
        needed
            .par_iter()
            .map(|r| Ok((r.model.implant.clone(), load_implant(r)?)))
            .collect()
    };
    let pool = match opts.threads {
        None => None,
        Some(t) => Some(
            rayon::ThreadPoolBuilder::new()
                .num_threads(t)
                .build()
                .map_err(|e| Error::parameter("sweep", "threads", t, e.to_string()))?,
        ),
    };
    let implants = match &pool {
        None => load()?,
        Some(p) => p.install(load)?,
    };
    let total = sweep.runs.len();
    let counts = Mutex::new((0usize, 0usize, 0usize));
    let record_error: Mutex<Option<Error>> = Mutex::new(None);
    let report = |s: &RunSummary| {
        let mut c = counts.lock().unwrap_or_else(|e| e.into_inner());
        c.0 += 1;
        c.1 += s.reused as usize;
        c.2 += s.error.is_some() as usize;
        progress(SweepProgress {
            name: &s.name,
            done: c.0,
            total,
            reused: c.1,
            failed: c.2,
        });
    };
    let work = || -> Vec<RunSummary> {
        sweep
            .runs
            .par_iter()
            .zip(prior.par_iter())
            .map(|(p, prior)| {
                if let Some(r) = prior {
                    let s = RunSummary {
                        name: p.name.clone(),
                        params: p.params.clone(),
                        samples: r.samples,
                        values: r.values.clone(),
                        notes: r.notes.clone(),
                        stopped: r.stopped.clone(),
                        error: r.error.clone(),
                        reused: true,
                    };
                    report(&s);
                    return s;
                }
                let implant = implants
                    .iter()
                    .find(|(n, _)| n == &p.model.implant)
                    .map(|(_, i)| i.clone())
                    .expect("implant loaded above");
                let (s, rec) = run_one(sweep, p, implant, dir);
                if let Err(e) = write_record(dir, &p.name, &rec) {
                    record_error
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .get_or_insert(e);
                }
                report(&s);
                s
            })
            .collect()
    };
    let summaries = match &pool {
        None => work(),
        Some(p) => p.install(work),
    };
    let md = write_summary(sweep, dir, &summaries)?;
    if let Some(e) = record_error.into_inner().unwrap_or_else(|e| e.into_inner()) {
        return Err(e);
    }
    Ok((summaries, md))
}

/// A summary value as written in the tables: "n/a" where there is none.
pub fn format_summary_value(v: f64, precision: Option<usize>) -> String {
    if !v.is_finite() {
        "n/a".to_string()
    } else if let Some(p) = precision {
        format!("{v:.p$}")
    } else {
        format!("{v}")
    }
}

/// The parameters whose value differs between runs (in first-seen order):
/// the summary's parameter columns.
pub fn varying_params(summaries: &[RunSummary]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for s in summaries {
        for (k, _) in &s.params {
            if !names.contains(k) {
                names.push(k.clone());
            }
        }
    }
    names.retain(|k| {
        let first = summaries.first().and_then(|s| s.param(k));
        summaries.iter().any(|s| s.param(k) != first)
    });
    names
}

fn write_summary(sweep: &Sweep, dir: &Path, summaries: &[RunSummary]) -> Result<PathBuf> {
    let params = varying_params(summaries);
    let mut header = vec!["run".to_string()];
    header.extend(params.iter().cloned());
    header.push("samples".to_string());
    header.extend(sweep.summary.iter().map(|c| c.title.clone()));
    header.extend(["notes".to_string(), "stopped".into(), "error".into()]);
    let row = |s: &RunSummary, precision: Option<usize>| -> Vec<String> {
        let mut r = vec![s.name.clone()];
        for k in &params {
            r.push(s.param(k).unwrap_or_default().to_string());
        }
        r.push(s.samples.to_string());
        r.extend(s.values.iter().map(|v| format_summary_value(*v, precision)));
        let notes: Vec<String> = sweep
            .summary
            .iter()
            .zip(&s.notes)
            .filter(|(_, n)| !n.is_empty())
            .map(|(c, n)| format!("{}: {n}", c.title))
            .collect();
        r.push(notes.join("; "));
        r.push(s.stopped.clone().unwrap_or_default());
        r.push(s.error.clone().unwrap_or_default());
        r
    };
    let md = dir.join("summary.md");
    let pretty: Vec<Vec<String>> = summaries.iter().map(|s| row(s, Some(4))).collect();
    std::fs::write(
        &md,
        format!(
            "# Sweep {}\n\n{}",
            sweep.name,
            markdown_table(&header, &pretty)
        ),
    )
    .map_err(|e| Error::io(&md, e))?;
    let sp = dir.join("summary.csv");
    let io = |e: csv::Error| Error::format(sp.display().to_string(), "summary", e.to_string());
    let mut w = csv::Writer::from_path(&sp).map_err(io)?;
    w.write_record(&header).map_err(io)?;
    for s in summaries {
        w.write_record(row(s, None)).map_err(io)?;
    }
    w.flush().map_err(|e| Error::io(&sp, e))?;
    Ok(md)
}
