//! Running a [`Protocol`] to its end on the test frame through its
//! [`Stepper`] (the one engine, shared with the FMU): to a row callback,
//! to a CSV (and a replay), with implants built once per file content
//! ([`ImplantCache`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::implants::{resolve_implant, Implant};
use crate::output::CsvSink;
use crate::protocol::spec::{Plan, Protocol};
use crate::testframe::TestFrame;

use crate::protocol::stepper::Stepper;
pub use crate::protocol::stepper::{channels_of, Channels, Hook, Observer, Outcome};

/// Resolve the protocol's implant and ligament names against the models
/// folder `models` (the FMU's `resources/models`), as paths.
pub fn resolve_models_in(p: &mut Protocol, models: &std::path::Path) -> Result<()> {
    p.model.implant = crate::implants::resolve_implant_in(models, &p.model.implant)?
        .display()
        .to_string();
    if let Some(l) = p.model.frame.ligament.as_mut() {
        l.file = crate::testframe::ligament::resolve_ligament_in(models, &l.file)?
            .display()
            .to_string();
    }
    Ok(())
}

/// The frame a protocol runs on.
pub fn build_frame(p: &Protocol, implant: Arc<Implant>) -> Result<TestFrame> {
    TestFrame::new(implant, p.model.frame.clone())
        .map_err(|e| e.context(format!("protocol '{}' ({})", p.name, p.origin)))
}

/// Built implants, by model file and its modification time, owned by
/// whoever runs protocols one after another: an FMU instance (kept across
/// fmi2Reset, fmpy's and the Dask sweep's pattern), a study's sweeps. Each
/// implant is built once instead of at every run (seconds of mesh and
/// spring-layer work). Building is deterministic, so a kept implant is the
/// one a fresh build would give. Dropping the cache frees what it holds
/// (once no frame uses it): unlike a static, whose value is never dropped
/// and which a library unloaded and loaded again (fmpy dlcloses tkr.so
/// after fmi2FreeInstance) starts afresh, leaking the old one.
#[derive(Default)]
pub struct ImplantCache {
    entries: std::sync::Mutex<Vec<CachedImplant>>,
    /// Implants built (not found kept), for tests of the reuse.
    builds: AtomicU64,
}

struct CachedImplant {
    path: PathBuf,
    implant: Arc<Implant>,
}

impl ImplantCache {
    pub fn new() -> ImplantCache {
        ImplantCache::default()
    }

    /// The protocol's implant: the kept one if every file it was built
    /// from (the model file and its meshes) still has the content it had,
    /// otherwise built (and kept in place of an older build of that file).
    /// Content, not modification time: an edited mesh, or a file replaced
    /// within the clock's resolution, is seen.
    pub fn load(&self, p: &Protocol) -> Result<Arc<Implant>> {
        let path = resolve_implant(&p.model.implant)
            .map_err(|e| e.context(format!("protocol '{}' ({})", p.name, p.origin)))?;
        let kept = self
            .lock()
            .iter()
            .find(|c| c.path == path)
            .map(|c| c.implant.clone());
        if let Some(i) = kept {
            if crate::provenance::first_change(&i.inputs).is_none() {
                return Ok(i);
            }
        }
        // Built outside the lock: another thread may use the cache meanwhile.
        let implant = Arc::new(Implant::load(&path)?);
        self.builds.fetch_add(1, Ordering::Relaxed);
        let mut c = self.lock();
        c.retain(|c| c.path != path);
        c.push(CachedImplant {
            path,
            implant: implant.clone(),
        });
        Ok(implant)
    }

    /// How many implants this cache has built.
    pub fn builds(&self) -> u64 {
        self.builds.load(Ordering::Relaxed)
    }

    /// How many implants are kept.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<CachedImplant>> {
        // A panic while building leaves the list as it was: usable.
        self.entries.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Build the protocol's implant (one run's; runs that follow one another
/// share an [`ImplantCache`] owned by whoever runs them: a sweep, an FMU
/// instance). There is no process-wide cache: nothing outlives its owner.
pub fn load_implant(p: &Protocol) -> Result<Arc<Implant>> {
    let path = resolve_implant(&p.model.implant)
        .map_err(|e| e.context(format!("protocol '{}' ({})", p.name, p.origin)))?;
    Ok(Arc::new(Implant::load(&path)?))
}

/// Run `p` on `frame`, handing each recorded row (in `channels_of` order of
/// `recorded`) to `out`. Rows already handed out stay written when a phase
/// fails; the error names the protocol and phase.
pub fn run_on(
    p: &Protocol,
    frame: &TestFrame,
    hook: Option<&mut dyn Hook>,
    out: &mut dyn FnMut(&[f64]) -> Result<()>,
) -> Result<Outcome> {
    run_on_observed(p, frame, hook, out, None)
}

/// [`run_on`], with `observe` called after `out` at each recorded sample
/// with the full channel row (every channel of [`channels_of`]`.all`): the
/// replay recorder (`crate::view::record`). The protocol's [`Stepper`]
/// runs it, as it runs the FMU's steps.
pub fn run_on_observed(
    p: &Protocol,
    frame: &TestFrame,
    hook: Option<&mut dyn Hook>,
    out: &mut dyn FnMut(&[f64]) -> Result<()>,
    mut observe: Option<Observer>,
) -> Result<Outcome> {
    let mut stepper = Stepper::new(p.clone(), frame)?;
    let recorded = stepper.channels().recorded.clone();
    let mut rec = Vec::with_capacity(recorded.len());
    let mut sink = |s: &crate::testframe::Sample, r: &[f64]| -> Result<()> {
        rec.clear();
        rec.extend(recorded.iter().map(|&i| r[i]));
        out(&rec)?;
        match observe.as_deref_mut() {
            Some(obs) => obs(s, r),
            None => Ok(()),
        }
    };
    stepper.run(hook, Some(&mut sink))
}

/// Load the implant, build the frame and run `p` (see [`run_on`]).
pub fn run_protocol(
    p: &Protocol,
    hook: Option<&mut dyn Hook>,
    out: &mut dyn FnMut(&[f64]) -> Result<()>,
) -> Result<Outcome> {
    let frame = build_frame(p, load_implant(p)?)?;
    run_on(p, &frame, hook, out)
}

/// Run `p` to `<dir>/<name>.csv` (streamed: a failed run keeps its rows);
/// `progress` sees each row. Returns the outcome, the channels and the path.
pub fn run_to_csv(
    p: &Protocol,
    implant: Arc<Implant>,
    dir: &Path,
    hook: Option<&mut dyn Hook>,
    progress: &mut dyn FnMut(&[f64]),
) -> Result<(Result<Outcome>, Channels, PathBuf)> {
    let frame = build_frame(p, implant)?;
    run_frame_to_csv(p, &frame, dir, hook, progress, None)
}

/// [`run_to_csv`] on a frame already built (the sweep keeps it to record
/// the files it was built from; the replay recorder needs it), with
/// `observe` seeing every sample after its row is written.
pub fn run_frame_to_csv(
    p: &Protocol,
    frame: &TestFrame,
    dir: &Path,
    hook: Option<&mut dyn Hook>,
    progress: &mut dyn FnMut(&[f64]),
    observe: Option<Observer>,
) -> Result<(Result<Outcome>, Channels, PathBuf)> {
    let ch = channels_of(p, frame)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut sink = CsvSink::create(&dir.join(format!("{}.csv", p.name)), &ch.recorded_set()?)?;
    let r = run_on_observed(
        p,
        frame,
        hook,
        &mut |row| {
            sink.write_row(row)?;
            progress(row);
            Ok(())
        },
        observe,
    );
    let path = sink.finish()?;
    Ok((r, ch, path))
}

/// The runs of a plan, for front ends that treat both kinds alike.
pub fn plan_runs(plan: &Plan) -> Vec<&Protocol> {
    match plan {
        Plan::Single(p) => vec![p],
        Plan::Sweep(s) => s.runs.iter().collect(),
    }
}
