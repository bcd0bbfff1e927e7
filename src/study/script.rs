//! Running what a Lua script returns into a folder (`tkr run SCRIPT`): one
//! protocol to its CSV, a sweep to a CSV per run and its summary, a
//! knee-rig protocol or study, a micromotion study. The front end that
//! puts the script layer and every engine together.

use std::path::{Path, PathBuf};

use crate::error::Result;
use crate::lua::{Built, Limits, Script};
use crate::protocol::exec::Hook;
use crate::protocol::spec::Plan;
use crate::protocol::sweep::{SweepOptions, SweepProgress};

/// What [`run_script`] did.
#[derive(Debug)]
pub enum ScriptRun {
    /// One protocol: its CSV, the outcome, the recorded channel names.
    Single {
        protocol: Box<crate::protocol::spec::Protocol>,
        csv: PathBuf,
        outcome: crate::protocol::exec::Outcome,
        channels: Vec<String>,
    },
    /// A sweep: the summary and where it went.
    Sweep {
        summaries: Vec<crate::protocol::sweep::RunSummary>,
        summary: PathBuf,
    },
    /// A knee-rig protocol: its outcome and files.
    Rig {
        protocol: Box<crate::rig::RigProtocol>,
        outcome: Box<crate::rig::RigOutcome>,
        files: crate::rig::RigFiles,
    },
    /// A knee-rig study: every run and the tables.
    RigStudy(Box<crate::rig::StudyReport>),
    /// A micromotion study: the table of every design, activity and plane.
    Micromotion(Box<crate::study::micromotion::StudyReport>),
}

/// Load the script at `path` with `sets`, run what it returns into `out`
/// (one protocol: `<out>/<name>.csv`; a sweep: a CSV per run and
/// `summary.csv` / `summary.md`, as `opts` say), reporting progress (one
/// protocol: samples done of the most it can take; a sweep: runs). A run
/// that fails part-way keeps its CSV and returns the error.
pub fn run_script(
    path: &Path,
    sets: &[(String, String)],
    out: &Path,
    opts: SweepOptions,
    progress: &(dyn Fn(SweepProgress) + Sync),
) -> Result<ScriptRun> {
    let (mut script, built) = Script::load_built(path, sets, Limits::default())?;
    let plan = match built {
        Built::Frame(plan) => plan,
        Built::Rig(crate::rig::RigPlan::Single(p)) => {
            let (outcome, files) = crate::rig::run_rig_to_dir(&p, out)?;
            return Ok(ScriptRun::Rig {
                protocol: p,
                outcome: Box::new(outcome),
                files,
            });
        }
        Built::Rig(crate::rig::RigPlan::Study(s)) => {
            let report = crate::rig::run_rig_study(&s, out, opts.threads.unwrap_or(0))?;
            return Ok(ScriptRun::RigStudy(Box::new(report)));
        }
        Built::Rig(crate::rig::RigPlan::Micromotion(s)) => {
            let report = crate::study::micromotion::run_study(&s, out, opts.threads.unwrap_or(0))?;
            return Ok(ScriptRun::Micromotion(Box::new(report)));
        }
    };
    match plan {
        Plan::Single(p) => {
            let implant = crate::protocol::exec::load_implant(&p)?;
            let total = p.max_samples();
            let mut n = 0;
            let hook: Option<&mut dyn Hook> = if p.has_hooks() {
                Some(&mut script)
            } else {
                None
            };
            let (r, ch, csv) =
                crate::protocol::exec::run_to_csv(&p, implant, out, hook, &mut |_| {
                    n += 1;
                    progress(SweepProgress {
                        name: &p.name,
                        done: n,
                        total,
                        reused: 0,
                        failed: 0,
                    });
                })?;
            let outcome = r?;
            let names = ch
                .recorded
                .iter()
                .map(|&i| ch.all[i].name.clone())
                .collect();
            Ok(ScriptRun::Single {
                protocol: Box::new(p),
                csv,
                outcome,
                channels: names,
            })
        }
        Plan::Sweep(s) => {
            let (summaries, summary) = crate::protocol::sweep::run_sweep(&s, out, opts, progress)?;
            Ok(ScriptRun::Sweep { summaries, summary })
        }
    }
}
