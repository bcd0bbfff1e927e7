//! Running a [`Protocol`] on the test frame: settle to the neutral position,
//! then phase by phase set the coordinate drivers and the axial load, advance
//! with the protocol's method at its sample interval, check the stop rules at
//! every sample and call the phase's hook; and running a [`Sweep`] of
//! protocols in parallel to one CSV per run plus a summary table. This is the
//! one engine path behind `tkr run <script.lua>`, the Rust API and the FMU.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use crate::error::{Error, Result};
use crate::model::implant::{resolve_implant, Implant};
use crate::multibody::{CoordId, CoordMode};
use crate::output::{ChannelSet, CsvSink};
use crate::protocol::profile::Profile;
use crate::protocol::spec::{unknown, Compare, Driver, Plan, Protocol, StopAction, DRIVABLE};
use crate::testframe::protocols::{channels, row, ChannelDef, Neutral};
use crate::testframe::run::{find_neutral, prescribed, run_until, sample_times, Flow};
use crate::testframe::{FrameSim, TestFrame};

/// A per-sample callback of a phase (e.g. a force controller written in
/// Lua): gets the full channel row after each recorded sample and returns new
/// values for the phase's [`Driver::Controlled`] coordinates.
pub trait Hook {
    fn call(
        &mut self,
        hook: usize,
        phase: &str,
        names: &[String],
        row: &[f64],
    ) -> Result<Vec<(String, f64)>>;
}

/// The channels of a protocol run: every channel of the frame plus `phase`,
/// and which of them are recorded (indices into `all`, time first).
#[derive(Clone, Debug)]
pub struct Channels {
    pub all: Vec<ChannelDef>,
    pub recorded: Vec<usize>,
}

impl Channels {
    pub fn names(&self) -> Vec<String> {
        self.all.iter().map(|c| c.0.clone()).collect()
    }

    /// The recorded channels as a [`ChannelSet`] (CSV header, FMU outputs).
    pub fn recorded_set(&self) -> Result<ChannelSet> {
        let mut set = ChannelSet::new();
        for &i in &self.recorded {
            let (n, u, d) = &self.all[i];
            set.add(n, u, d)?;
        }
        Ok(set)
    }

    /// Index of `name` in `all`, or an error with the closest valid name.
    pub fn index(&self, context: &str, name: &str) -> Result<usize> {
        self.all.iter().position(|c| c.0 == name).ok_or_else(|| {
            let names: Vec<&str> = self.all.iter().map(|c| c.0.as_str()).collect();
            unknown(context, "channel", name, &names)
        })
    }
}

/// How a protocol run ended.
#[derive(Clone, Debug, PartialEq)]
pub struct Outcome {
    pub samples: usize,
    /// Why it ended before its last phase finished, if something went
    /// wrong (dislocation, lift-off).
    pub stopped: Option<String>,
    /// The stop rule with `End` that ended it as designed, if one did.
    pub ended: Option<String>,
    /// Solver work per phase.
    pub work: Vec<String>,
    pub neutral: Neutral,
}

/// Resolve the protocol's implant and ligament names against the models
/// folder `models` (the FMU's `resources/models`), as paths.
pub fn resolve_models_in(p: &mut Protocol, models: &std::path::Path) -> Result<()> {
    p.model.implant = crate::model::implant::resolve_implant_in(models, &p.model.implant)?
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

/// Load the protocol's implant through the cache of the process
/// ([`ImplantCache`] in a static): for the command line, a process that
/// runs and exits. It is never freed, so code in a library that may be
/// unloaded (the FMU) owns an [`ImplantCache`] instead.
pub fn load_implant(p: &Protocol) -> Result<Arc<Implant>> {
    static PROCESS: std::sync::OnceLock<ImplantCache> = std::sync::OnceLock::new();
    PROCESS.get_or_init(ImplantCache::new).load(p)
}

/// The channels of `p` on `frame`; unknown names in `record` or in stop
/// rules are errors naming the phase and the closest valid channel.
pub fn channels_of(p: &Protocol, frame: &TestFrame) -> Result<Channels> {
    let mut all = channels(frame);
    all.push((
        "phase".to_string(),
        "1",
        "protocol phase number (1 = first)".to_string(),
    ));
    let mut ch = Channels {
        all,
        recorded: Vec::new(),
    };
    let ctx = format!("protocol '{}' ({})", p.name, p.origin);
    ch.recorded = match &p.record {
        None => (0..ch.all.len()).collect(),
        Some(names) => {
            let mut v = vec![0];
            for n in names {
                let i = ch.index(&format!("{ctx}: record"), n)?;
                if !v.contains(&i) {
                    v.push(i);
                }
            }
            v
        }
    };
    for (k, ph) in p.phases.iter().enumerate() {
        for s in &ph.stops {
            ch.index(
                &format!("{ctx}, phase {} ('{}'): stop", k + 1, ph.name),
                &s.channel,
            )?;
        }
    }
    Ok(ch)
}

/// Settle a fresh `sim` to the neutral position under the protocol's
/// settling load, IE held at 0 (MODEL_SPEC 1.3).
pub(crate) fn settle(p: &Protocol, sim: &mut FrameSim) -> Result<Neutral> {
    let frame = sim.frame;
    sim.set_mode(frame.c.ie, CoordMode::Locked(0.0));
    let (ap, ml) = find_neutral(sim, p.settle_load, 1e-6).map_err(|e| {
        e.context(format!(
            "protocol '{}' ({}), settling to neutral",
            p.name, p.origin
        ))
    })?;
    Ok(Neutral {
        ap,
        ml,
        si: sim.data.q[frame.c.si.index()],
    })
}

/// A coordinate's driver as applied: locks resolved to absolute values,
/// profiles with the time their phase started.
#[derive(Clone)]
enum Active {
    Free,
    Lock(f64),
    Prescribe(Profile, f64, f64),
    Load(Profile, f64),
    Controlled(Arc<AtomicU64>),
}

pub(crate) fn coord_of(frame: &TestFrame, name: &str) -> CoordId {
    let c = frame.c;
    match name {
        "ap" => c.ap,
        "ml" => c.ml,
        "si" => c.si,
        "ie" => c.ie,
        "vv" => c.vv,
        _ => c.arm,
    }
}

pub(crate) fn offset_of(n: &Neutral, name: &str) -> f64 {
    match name {
        "ap" => n.ap,
        "ml" => n.ml,
        "si" => n.si,
        _ => 0.0,
    }
}

fn apply(sim: &mut FrameSim, active: &[Active]) {
    let frame = sim.frame;
    sim.loads.clear();
    for (name, a) in DRIVABLE.iter().zip(active) {
        let c = coord_of(frame, name);
        let mode = match a {
            Active::Free => CoordMode::Free,
            Active::Lock(v) => CoordMode::Locked(*v),
            Active::Prescribe(p, t0, off) => {
                let (p, t0, off) = (p.clone(), *t0, *off);
                prescribed(move |t| {
                    let (x, v, a) = p.eval(t - t0);
                    (off + x, v, a)
                })
            }
            Active::Load(p, t0) => {
                let (p, t0) = (p.clone(), *t0);
                sim.loads.push((c, Arc::new(move |t| p.eval(t - t0).0)));
                CoordMode::Free
            }
            Active::Controlled(cell) => {
                let cell = cell.clone();
                sim.loads.push((
                    c,
                    Arc::new(move |_| f64::from_bits(cell.load(Ordering::Relaxed))),
                ));
                CoordMode::Free
            }
        };
        sim.set_mode(c, mode);
    }
}

/// Every profile driving the phase must be finite at its sample times (a
/// polynomial that overflows, a Fourier series with huge terms): otherwise
/// the state would silently turn NaN.
fn check_finite(
    ctx: &str,
    times: &[f64],
    active: &[Active],
    axial: Option<&(Profile, f64)>,
) -> Result<()> {
    let mut profiles: Vec<(&str, &Profile, f64)> = Vec::new();
    if let Some((p, t0)) = axial {
        profiles.push(("axial", p, *t0));
    }
    for (name, a) in DRIVABLE.iter().zip(active) {
        match a {
            Active::Prescribe(p, t0, _) | Active::Load(p, t0) => profiles.push((name, p, *t0)),
            _ => {}
        }
    }
    for (name, p, t0) in profiles {
        for &t in times {
            let (v, d, dd) = p.eval(t - t0);
            if !(v.is_finite() && d.is_finite() && dd.is_finite()) {
                return Err(Error::numerical(
                    ctx,
                    format!(
                        "the {name} profile is not finite at t = {t} s (value {v}, rate {d}, second derivative {dd}); check its coefficients"
                    ),
                ));
            }
        }
    }
    Ok(())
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

/// A callback that sees every recorded sample with its full channel row
/// (every channel of [`channels_of`]`.all`, not only the recorded ones):
/// the replay recorder (`crate::view::record`).
pub type Observer<'a> = &'a mut dyn FnMut(&crate::testframe::Sample, &[f64]) -> Result<()>;

/// [`run_on`], with `observe` called after `out` at each recorded sample.
pub fn run_on_observed(
    p: &Protocol,
    frame: &TestFrame,
    mut hook: Option<&mut dyn Hook>,
    out: &mut dyn FnMut(&[f64]) -> Result<()>,
    mut observe: Option<Observer>,
) -> Result<Outcome> {
    p.validate()?;
    let ch = channels_of(p, frame)?;
    let names = ch.names();
    let stop_idx: Vec<Vec<usize>> = p
        .phases
        .iter()
        .map(|ph| {
            ph.stops
                .iter()
                .map(|s| ch.index("stop", &s.channel).unwrap_or(0))
                .collect()
        })
        .collect();
    let ctx = format!("protocol '{}' ({})", p.name, p.origin);
    let mut sim = FrameSim::new(frame);
    let neutral = settle(p, &mut sim)?;
    // Before the first phase: SI carries the axial load, the arm hinge is as
    // the frame options say, every other drivable coordinate is held at
    // neutral.
    let mut active: Vec<Active> = DRIVABLE
        .iter()
        .map(|n| match *n {
            "si" => Active::Free,
            "arm_deflection" if frame.options.compliance => Active::Free,
            n => Active::Lock(offset_of(&neutral, n)),
        })
        .collect();
    let mut axial: Option<(Profile, f64)> = None;
    let mut written = 0usize;
    let mut stopped = None;
    let mut ended = None;
    let mut work = Vec::new();
    let mut t_start = 0.0;
    for (k, ph) in p.phases.iter().enumerate() {
        let pctx = format!("{ctx}, phase {} ('{}')", k + 1, ph.name);
        let mut cells: Vec<(String, Arc<AtomicU64>)> = Vec::new();
        for (name, d) in &ph.drivers {
            let i = DRIVABLE.iter().position(|n| n == name).unwrap_or(0);
            let c = coord_of(frame, name);
            let off = offset_of(&neutral, name);
            active[i] = match d {
                Driver::Free => Active::Free,
                Driver::Lock(None) => Active::Lock(sim.data.q[c.index()]),
                Driver::Lock(Some(v)) => Active::Lock(off + v),
                Driver::Prescribe(pr) => Active::Prescribe(pr.clone(), t_start, off),
                Driver::PrescribeFromHere(pr) => {
                    Active::Prescribe(pr.clone(), t_start, sim.data.q[c.index()])
                }
                Driver::Load(pr) => Active::Load(pr.clone(), t_start),
                Driver::Controlled(v) => {
                    let cell = Arc::new(AtomicU64::new(v.to_bits()));
                    cells.push((name.clone(), cell.clone()));
                    Active::Controlled(cell)
                }
            };
        }
        // Controlled coordinates carried over from earlier phases stay
        // settable by this phase's hook.
        for (name, a) in DRIVABLE.iter().zip(&active) {
            if let Active::Controlled(cell) = a {
                if !cells.iter().any(|(n, _)| n == name) {
                    cells.push((name.to_string(), cell.clone()));
                }
            }
        }
        apply(&mut sim, &active);
        if let Some(a) = &ph.axial {
            axial = Some((a.clone(), t_start));
        }
        if let Some((a, t0)) = axial.clone() {
            sim.axial = Arc::new(move |t| a.eval(t - t0).0);
        }
        let times: Vec<f64> = sample_times(ph.duration, p.sample_interval)?
            .into_iter()
            .map(|t| t_start + t)
            .collect();
        check_finite(&pctx, &times, &active, axial.as_ref())?;
        let mut first = k > 0;
        let mut fired: Option<(StopAction, String)> = None;
        let mut last_t = t_start;
        let phase_no = (k + 1) as f64;
        let mut failure: Option<Error> = None;
        let result = run_until(&mut sim, &times, &p.method, &mut |s| {
            // The first sample of a later phase is the last of the one
            // before: skip it so time increases strictly.
            if first {
                first = false;
                return Ok(Flow::Continue);
            }
            let mut r = row(frame, &neutral, s);
            r.push(phase_no);
            let rec: Vec<f64> = ch.recorded.iter().map(|&i| r[i]).collect();
            out(&rec)?;
            if let Some(obs) = observe.as_deref_mut() {
                obs(s, &r)?;
            }
            written += 1;
            last_t = s.t;
            if let (Some(h), Some(hid)) = (hook.as_deref_mut(), ph.hook) {
                let updates = h.call(hid, &ph.name, &names, &r)?;
                for (name, v) in updates {
                    let Some((_, cell)) = cells.iter().find(|(n, _)| *n == name) else {
                        let valid: Vec<&str> = cells.iter().map(|(n, _)| n.as_str()).collect();
                        failure = Some(unknown(
                            &format!("{pctx}: hook result"),
                            "controlled coordinate",
                            &name,
                            &valid,
                        ));
                        return Ok(Flow::Stop("hook error".into()));
                    };
                    if !v.is_finite() {
                        failure = Some(Error::parameter(
                            format!("{pctx}: hook result at t = {} s", s.t),
                            &name,
                            v,
                            "a finite load",
                        ));
                        return Ok(Flow::Stop("hook error".into()));
                    }
                    cell.store(v.to_bits(), Ordering::Relaxed);
                }
            }
            for (rule, &i) in ph.stops.iter().zip(&stop_idx[k]) {
                let v = r[i];
                let hit = match rule.compare {
                    Compare::Above => v > rule.value,
                    Compare::Below => v < rule.value,
                };
                if hit {
                    let reason = format!(
                        "phase {} ('{}') stopped at t = {} s: {} = {} is {} {}",
                        k + 1,
                        ph.name,
                        s.t,
                        rule.channel,
                        v,
                        if rule.compare == Compare::Above {
                            "above"
                        } else {
                            "below"
                        },
                        rule.value
                    );
                    fired = Some((rule.action, reason.clone()));
                    return Ok(Flow::Stop(reason));
                }
            }
            Ok(Flow::Continue)
        });
        if let Some(e) = failure {
            return Err(e);
        }
        let outcome = result.map_err(|e| e.context(pctx.clone()))?;
        work.push(format!("{}: {}", ph.name, outcome.work));
        match fired {
            Some((StopAction::NextPhase, _)) => t_start = last_t,
            Some((StopAction::End, reason)) => {
                ended = Some(reason);
                break;
            }
            None => {
                if let Some(reason) = outcome.stopped {
                    stopped = Some(format!("phase {} ('{}'): {reason}", k + 1, ph.name));
                    break;
                }
                t_start = times.last().copied().unwrap_or(t_start);
            }
        }
    }
    Ok(Outcome {
        samples: written,
        stopped,
        ended,
        work,
        neutral,
    })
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
    run_to_csv_with(p, implant, dir, hook, progress, false)
}

/// [`run_to_csv`]; with `record` the run also writes its replay (body
/// poses and per-spring pressures at every sample,
/// `<dir>/<name>.replay.toml` + `.replay.bin`, docs/viewer.md), kept for
/// the samples done when the run fails part-way.
pub fn run_to_csv_with(
    p: &Protocol,
    implant: Arc<Implant>,
    dir: &Path,
    hook: Option<&mut dyn Hook>,
    progress: &mut dyn FnMut(&[f64]),
    record: bool,
) -> Result<(Result<Outcome>, Channels, PathBuf)> {
    let frame = build_frame(p, implant)?;
    run_frame_to_csv(p, &frame, dir, hook, progress, record)
}

/// [`run_to_csv_with`] on a frame already built (the sweep keeps it to
/// record the files it was built from).
pub fn run_frame_to_csv(
    p: &Protocol,
    frame: &TestFrame,
    dir: &Path,
    hook: Option<&mut dyn Hook>,
    progress: &mut dyn FnMut(&[f64]),
    record: bool,
) -> Result<(Result<Outcome>, Channels, PathBuf)> {
    let ch = channels_of(p, frame)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut sink = CsvSink::create(&dir.join(format!("{}.csv", p.name)), &ch.recorded_set()?)?;
    let mut recorder = if record {
        Some(crate::view::record::FrameRecorder::for_protocol(
            p, frame, &ch, dir,
        )?)
    } else {
        None
    };
    let mut observe = |s: &crate::testframe::Sample, r: &[f64]| match recorder.as_mut() {
        Some(rec) => rec.record(s, r),
        None => Ok(()),
    };
    let r = run_on_observed(
        p,
        frame,
        hook,
        &mut |row| {
            sink.write_row(row)?;
            progress(row);
            Ok(())
        },
        Some(&mut observe),
    );
    let path = sink.finish()?;
    if let Some(rec) = recorder {
        rec.finish()?;
    }
    Ok((r, ch, path))
}

/// The runs of a plan, for front ends that treat both kinds alike.
pub fn plan_runs(plan: &Plan) -> Vec<&Protocol> {
    match plan {
        Plan::Single(p) => vec![p],
        Plan::Sweep(s) => s.runs.iter().collect(),
    }
}
