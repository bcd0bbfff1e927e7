//! A protocol advanced one communication step at a time, for co-simulation
//! (the FMU): settle to neutral on creation, then `step_to(t)` runs the
//! phases up to `t` (switching phases at their ends and on stop rules) with
//! outside inputs that can take a coordinate over from the script. The whole
//! state that determines the continuation is a plain value ([`StepState`]):
//! it can be saved, restored and serialised, and a restored state continues
//! bit for bit (the warm contact search only changes speed, never values).
//!
//! Each step starts the time integrator afresh from the current state (the
//! communication point is where inputs may jump); the quasi-static Newton
//! continues within a phase with the same linear predictor as one long run
//! (`QsCarry`), so a quasi-static protocol stepped at its sample interval
//! gives `tkr run`'s numbers bit for bit; a dynamic one matches to the
//! integrator's tolerance.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::multibody::CoordMode;
use crate::protocol::exec::{channels_of, coord_of, offset_of, settle, Channels, Hook};
use crate::protocol::profile::Profile;
use crate::protocol::spec::{Compare, Driver, Protocol, StopAction, DRIVABLE};
use crate::testframe::protocols::{row, Neutral};
use crate::testframe::run::{prescribed, run_until_carry, Flow, QsCarry};
use crate::testframe::{FrameSim, TestFrame};

/// How an outside input drives a coordinate.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum InputMode {
    /// The script's driver.
    #[default]
    Script,
    /// Held at this value from neutral (m or rad).
    Position(f64),
    /// Free, with this applied force or torque (N or N m).
    Force(f64),
}

/// Outside inputs (FMU inputs), applied from the next step on.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Inputs {
    pub ap: InputMode,
    pub ie: InputMode,
    /// Axial compression replacing the script's, N.
    pub axial: Option<f64>,
    /// Flexion angle replacing the frame's, rad.
    pub flexion: Option<f64>,
}

/// A coordinate's driver as applied, by reference to the protocol (so the
/// state is plain numbers).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Act {
    Free,
    Lock(f64),
    /// The prescribed profile of phase `phase`'s driver for this coordinate,
    /// from time `t0`, offset `off`.
    Prescribe {
        phase: usize,
        t0: f64,
        off: f64,
    },
    Load {
        phase: usize,
        t0: f64,
    },
    Controlled(f64),
}

/// Everything that determines how a stepped protocol continues.
#[derive(Clone, Debug, PartialEq)]
pub struct StepState {
    pub t: f64,
    q: Vec<f64>,
    u: Vec<f64>,
    act: Vec<Act>,
    /// Phase whose axial profile applies, and its start time.
    axial: (usize, f64),
    phase: usize,
    phase_start: f64,
    /// Set when the protocol has ended (why).
    pub finished: Option<String>,
    pub inputs: Inputs,
    /// The channel row at `t` (all channels).
    row: Vec<f64>,
    /// The quasi-static continuation within the current phase.
    carry: QsCarry,
}

/// A protocol being stepped on a frame.
pub struct Stepper<'f> {
    p: Protocol,
    frame: &'f TestFrame,
    sim: FrameSim<'f>,
    channels: Channels,
    resolved: Resolved,
    neutral: Neutral,
    state: StepState,
}

/// What the step loop looks up, resolved once: each phase's driver profiles
/// by coordinate (shared, not cloned per step), its axial profile, the stop
/// rules' channel indices and the channel names for hooks.
struct Resolved {
    profiles: Vec<Vec<Option<Arc<Profile>>>>,
    axial: Vec<Option<Arc<Profile>>>,
    stop_idx: Vec<Vec<usize>>,
    names: Vec<String>,
}

impl Resolved {
    fn new(p: &Protocol, ch: &Channels) -> Result<Resolved> {
        let profiles = p
            .phases
            .iter()
            .map(|ph| {
                DRIVABLE
                    .iter()
                    .map(|coord| {
                        ph.drivers.iter().find_map(|(c, d)| match d {
                            Driver::Prescribe(pr)
                            | Driver::PrescribeFromHere(pr)
                            | Driver::Load(pr)
                                if c == coord =>
                            {
                                Some(Arc::new(pr.clone()))
                            }
                            _ => None,
                        })
                    })
                    .collect()
            })
            .collect();
        let axial = p
            .phases
            .iter()
            .map(|ph| ph.axial.clone().map(Arc::new))
            .collect();
        let stop_idx = p
            .phases
            .iter()
            .map(|ph| {
                ph.stops
                    .iter()
                    .map(|r| ch.index(&format!("protocol '{}': stop", p.name), &r.channel))
                    .collect::<Result<Vec<_>>>()
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Resolved {
            profiles,
            axial,
            stop_idx,
            names: ch.names(),
        })
    }
}

impl<'f> Stepper<'f> {
    /// Check the protocol, settle to neutral and enter the first phase; the
    /// state is then the equilibrium at t = 0.
    pub fn new(p: Protocol, frame: &'f TestFrame) -> Result<Stepper<'f>> {
        p.validate()?;
        let channels = channels_of(&p, frame)?;
        let ctx = format!("protocol '{}' ({})", p.name, p.origin);
        let mut sim = FrameSim::new(frame);
        let neutral = settle(&p, &mut sim)?;
        let act = DRIVABLE
            .iter()
            .map(|n| match *n {
                "si" => Act::Free,
                "arm_deflection" if frame.options.compliance => Act::Free,
                n => Act::Lock(offset_of(&neutral, n)),
            })
            .collect();
        let state = StepState {
            t: 0.0,
            q: sim.data.q.iter().copied().collect(),
            u: vec![0.0; sim.data.u.len()],
            act,
            axial: (0, 0.0),
            phase: 0,
            phase_start: 0.0,
            finished: None,
            inputs: Inputs::default(),
            row: Vec::new(),
            carry: QsCarry::default(),
        };
        let resolved = Resolved::new(&p, &channels)?;
        let mut s = Stepper {
            p,
            frame,
            sim,
            channels,
            resolved,
            neutral,
            state,
        };
        s.enter_phase(0, 0.0);
        s.apply();
        let method = s.p.method.clone();
        let mut first = None;
        let mut carry = QsCarry::default();
        run_until_carry(&mut s.sim, &[0.0], &method, &mut carry, &mut |smp| {
            first = Some(smp.clone());
            Ok(Flow::Continue)
        })
        .map_err(|e| e.context(format!("{ctx}, phase 1 ('{}')", s.p.phases[0].name)))?;
        s.state.carry = carry;
        let smp = first.ok_or_else(|| Error::numerical(&ctx, "no initial sample"))?;
        s.state.row = s.make_row(&smp);
        s.save_q();
        Ok(s)
    }

    pub fn protocol(&self) -> &Protocol {
        &self.p
    }

    pub fn channels(&self) -> &Channels {
        &self.channels
    }

    pub fn neutral(&self) -> Neutral {
        self.neutral
    }

    /// The channel row (all channels) at the current time.
    pub fn row(&self) -> &[f64] {
        &self.state.row
    }

    pub fn time(&self) -> f64 {
        self.state.t
    }

    pub fn finished(&self) -> Option<&str> {
        self.state.finished.as_deref()
    }

    pub fn inputs_mut(&mut self) -> &mut Inputs {
        &mut self.state.inputs
    }

    pub fn state(&self) -> &StepState {
        &self.state
    }

    /// Continue from a saved state (of this protocol on this frame).
    pub fn restore(&mut self, s: &StepState) -> Result<()> {
        if s.q.len() != self.state.q.len()
            || s.u.len() != self.state.u.len()
            || s.row.len() != self.state.row.len()
            || s.act.len() != self.state.act.len()
        {
            return Err(Error::parameter(
                "FMU state",
                "state",
                "from another model",
                "a state saved from this protocol and model",
            ));
        }
        // A state image read back from bytes (fmi2DeSerializeFMUstate) may
        // be corrupt: phase numbers index the protocol's phases, and the
        // coordinates feed the solver.
        let phases = self.p.phases.len();
        let phase_ok = |k: usize| k < phases;
        let acts_ok = s.act.iter().all(|a| match *a {
            Act::Free => true,
            Act::Lock(v) | Act::Controlled(v) => v.is_finite(),
            Act::Prescribe { phase, t0, off } => {
                phase_ok(phase) && t0.is_finite() && off.is_finite()
            }
            Act::Load { phase, t0 } => phase_ok(phase) && t0.is_finite(),
        });
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !(phase_ok(s.phase)
            && phase_ok(s.axial.0)
            && acts_ok
            && s.t.is_finite()
            && s.phase_start.is_finite()
            && s.axial.1.is_finite()
            && finite(&s.q)
            && finite(&s.u))
        {
            return Err(Error::parameter(
                "FMU state",
                "state",
                "with a phase number out of range or a non-finite time or coordinate",
                format!("a state saved from this protocol ({phases} phases)"),
            ));
        }
        self.state = s.clone();
        Ok(())
    }

    fn make_row(&self, smp: &crate::testframe::Sample) -> Vec<f64> {
        let mut r = row(self.frame, &self.neutral, smp);
        r.push((self.state.phase + 1) as f64);
        r
    }

    fn save_q(&mut self) {
        self.state.q = self.sim.data.q.iter().copied().collect();
        self.state.u = self.sim.data.u.iter().copied().collect();
    }

    fn enter_phase(&mut self, k: usize, t0: f64) {
        self.state.phase = k;
        self.state.phase_start = t0;
        // New drivers: the next step starts with an equilibrium under them.
        self.state.carry = QsCarry::default();
        let ph = &self.p.phases[k];
        if ph.axial.is_some() {
            self.state.axial = (k, t0);
        }
        for (name, d) in &ph.drivers {
            let i = DRIVABLE.iter().position(|n| n == name).unwrap_or(0);
            let off = offset_of(&self.neutral, name);
            let c = coord_of(self.frame, name);
            self.state.act[i] = match d {
                Driver::Free => Act::Free,
                Driver::Lock(None) => Act::Lock(self.state.q[c.index()]),
                Driver::Lock(Some(v)) => Act::Lock(off + v),
                Driver::Prescribe(_) => Act::Prescribe { phase: k, t0, off },
                Driver::PrescribeFromHere(_) => Act::Prescribe {
                    phase: k,
                    t0,
                    off: self.state.q[c.index()],
                },
                Driver::Load(_) => Act::Load { phase: k, t0 },
                Driver::Controlled(v) => Act::Controlled(*v),
            };
        }
    }

    /// Modes, loads and the axial load from the drivers and the inputs;
    /// the state's q and u into the simulation.
    fn apply(&mut self) {
        let frame = self.frame;
        for (i, v) in self.state.q.iter().enumerate() {
            self.sim.data.q[i] = *v;
        }
        for (i, v) in self.state.u.iter().enumerate() {
            self.sim.data.u[i] = *v;
        }
        self.sim.loads.clear();
        let inputs = self.state.inputs;
        for (i, name) in DRIVABLE.iter().enumerate() {
            let c = coord_of(frame, name);
            let off = offset_of(&self.neutral, name);
            let input = match *name {
                "ap" => inputs.ap,
                "ie" => inputs.ie,
                _ => InputMode::Script,
            };
            let mode = match (input, self.state.act[i]) {
                (InputMode::Position(v), _) => CoordMode::Locked(off + v),
                (InputMode::Force(f), _) => {
                    self.sim.loads.push((c, Arc::new(move |_| f)));
                    CoordMode::Free
                }
                (InputMode::Script, Act::Free) => CoordMode::Free,
                (InputMode::Script, Act::Lock(v)) => CoordMode::Locked(v),
                (InputMode::Script, Act::Prescribe { phase, t0, off }) => {
                    let pr = self.profile(phase, i);
                    prescribed(move |t| {
                        let (x, v, a) = pr.eval(t - t0);
                        (off + x, v, a)
                    })
                }
                (InputMode::Script, Act::Load { phase, t0 }) => {
                    let pr = self.profile(phase, i);
                    self.sim
                        .loads
                        .push((c, Arc::new(move |t| pr.eval(t - t0).0)));
                    CoordMode::Free
                }
                (InputMode::Script, Act::Controlled(f)) => {
                    self.sim.loads.push((c, Arc::new(move |_| f)));
                    CoordMode::Free
                }
            };
            self.sim.set_mode(c, mode);
        }
        let fe = inputs.flexion.unwrap_or(frame.options.flexion);
        self.sim.set_mode(frame.c.fe, CoordMode::Locked(fe));
        self.sim.axial = match inputs.axial {
            Some(w) => Arc::new(move |_| w),
            None => {
                let (k, t0) = self.state.axial;
                let pr = self.resolved.axial[k]
                    .clone()
                    .unwrap_or_else(|| Arc::new(Profile::Constant(0.0)));
                Arc::new(move |t| pr.eval(t - t0).0)
            }
        };
    }

    /// The profile phase `phase` set for drivable coordinate `i` (a state
    /// restored from bytes refers to it by number; absent reads as 0).
    fn profile(&self, phase: usize, i: usize) -> Arc<Profile> {
        self.resolved
            .profiles
            .get(phase)
            .and_then(|v| v.get(i).cloned().flatten())
            .unwrap_or_else(|| Arc::new(Profile::Constant(0.0)))
    }

    /// Enter the phase after the current one at `t`; false (and finished)
    /// after the last.
    fn next_phase(&mut self, t: f64) -> bool {
        let k = self.state.phase;
        if k + 1 >= self.p.phases.len() {
            self.state.finished = Some("protocol complete".into());
            false
        } else {
            self.enter_phase(k + 1, t);
            true
        }
    }

    /// Advance to `t1` (> the current time). Phases switch at their ends
    /// and on stop rules; `hook` is called after the step if the phase has
    /// one. Returns false (and leaves the state) when the protocol has
    /// already ended; after a step that ends it, [`Stepper::finished`] says
    /// why. On error the state stays at the last good step.
    pub fn step_to(&mut self, t1: f64, mut hook: Option<&mut dyn Hook>) -> Result<bool> {
        if self.state.finished.is_some() {
            return Ok(false);
        }
        if !(t1.is_finite() && t1 > self.state.t) {
            return Err(Error::parameter(
                "step",
                "end time",
                t1,
                format!("a finite time after the current {} s", self.state.t),
            ));
        }
        let saved = self.state.clone();
        let r = self.step_inner(t1, &mut hook);
        if r.is_err() {
            self.state = saved;
        }
        r.map(|_| true)
    }

    fn step_inner(&mut self, t1: f64, hook: &mut Option<&mut dyn Hook>) -> Result<()> {
        let eps = 1e-9 * t1.abs().max(1.0);
        loop {
            let k = self.state.phase;
            let ph_end = self.state.phase_start + self.p.phases[k].duration;
            let target = if t1 > ph_end + eps { ph_end } else { t1 };
            let pctx = format!(
                "protocol '{}' ({}), phase {} ('{}')",
                self.p.name,
                self.p.origin,
                k + 1,
                self.p.phases[k].name
            );
            self.apply();
            let method = self.p.method.clone();
            let t0 = self.state.t;
            let mut last = None;
            let mut carry = std::mem::take(&mut self.state.carry);
            let ran = run_until_carry(
                &mut self.sim,
                &[t0, target],
                &method,
                &mut carry,
                &mut |smp| {
                    last = Some(smp.clone());
                    Ok(Flow::Continue)
                },
            );
            self.state.carry = carry;
            let out = ran.map_err(|e| e.context(pctx.clone()))?;
            let smp = last.ok_or_else(|| Error::numerical(&pctx, "no sample"))?;
            if let Some(reason) = out.stopped {
                if smp.t < target {
                    // Lost equilibrium: the protocol ends where it last held.
                    self.state.finished = Some(format!(
                        "phase {} ('{}'): {reason}",
                        k + 1,
                        self.p.phases[k].name
                    ));
                    return Ok(());
                }
            }
            self.state.t = smp.t;
            self.state.row = self.make_row(&smp);
            self.save_q();
            if let (Some(h), Some(hid)) = (hook.as_deref_mut(), self.p.phases[k].hook) {
                let updates = h.call(
                    hid,
                    &self.p.phases[k].name,
                    &self.resolved.names,
                    &self.state.row,
                )?;
                for (name, v) in updates {
                    let i = DRIVABLE.iter().position(|n| *n == name);
                    match i.map(|i| (i, self.state.act[i])) {
                        Some((i, Act::Controlled(_))) if v.is_finite() => {
                            self.state.act[i] = Act::Controlled(v)
                        }
                        _ => {
                            return Err(Error::parameter(
                                format!("{pctx}: hook result"),
                                name,
                                v,
                                "a finite load for a tkr.controlled coordinate",
                            ))
                        }
                    }
                }
            }
            let mut next = None;
            for (rule, &i) in self.p.phases[k]
                .stops
                .iter()
                .zip(&self.resolved.stop_idx[k])
            {
                let v = self.state.row[i];
                let hit = match rule.compare {
                    Compare::Above => v > rule.value,
                    Compare::Below => v < rule.value,
                };
                if hit {
                    next = Some((
                        rule.action,
                        format!(
                            "phase {} ('{}') stopped at t = {} s: {} = {v}",
                            k + 1,
                            self.p.phases[k].name,
                            smp.t,
                            rule.channel
                        ),
                    ));
                    break;
                }
            }
            let at_end = (smp.t - ph_end).abs() <= eps;
            match next {
                Some((StopAction::End, reason)) => {
                    self.state.finished = Some(reason);
                    return Ok(());
                }
                Some((StopAction::NextPhase, _)) if !self.next_phase(smp.t) => return Ok(()),
                Some((StopAction::NextPhase, _)) => {}
                None if at_end && !self.next_phase(smp.t) => return Ok(()),
                None => {}
            }
            if self.state.t >= t1 - eps {
                return Ok(());
            }
        }
    }
}

impl StepState {
    /// A self-describing byte image (FMU state serialisation).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut w = Writer::new(b"TKRS1");
        w.f(self.t);
        for v in [&self.q, &self.u, &self.row] {
            w.floats(v);
        }
        w.n(self.act.len());
        for a in &self.act {
            match *a {
                Act::Free => w.u8(0),
                Act::Lock(v) => {
                    w.u8(1);
                    w.f(v)
                }
                Act::Prescribe { phase, t0, off } => {
                    w.u8(2);
                    w.n(phase);
                    w.f(t0);
                    w.f(off)
                }
                Act::Load { phase, t0 } => {
                    w.u8(3);
                    w.n(phase);
                    w.f(t0)
                }
                Act::Controlled(v) => {
                    w.u8(4);
                    w.f(v)
                }
            }
        }
        w.n(self.axial.0);
        w.f(self.axial.1);
        w.n(self.phase);
        w.f(self.phase_start);
        w.text(self.finished.as_deref());
        for m in [self.inputs.ap, self.inputs.ie] {
            match m {
                InputMode::Script => w.u8(0),
                InputMode::Position(v) => {
                    w.u8(1);
                    w.f(v)
                }
                InputMode::Force(v) => {
                    w.u8(2);
                    w.f(v)
                }
            }
        }
        for o in [self.inputs.axial, self.inputs.flexion] {
            match o {
                None => w.u8(0),
                Some(v) => {
                    w.u8(1);
                    w.f(v)
                }
            }
        }
        w.u8(self.carry.settled as u8);
        match &self.carry.prev {
            None => w.u8(0),
            Some(p) => {
                w.u8(1);
                w.floats(p);
            }
        }
        w.0
    }

    /// Inverse of [`StepState::to_bytes`]; an error for anything else.
    pub fn from_bytes(bytes: &[u8]) -> Result<StepState> {
        let bad = || {
            Error::parameter(
                "fmi2DeSerializeFMUstate",
                "serializedState",
                format!("{} bytes of its test-frame part", bytes.len()),
                "bytes written by fmi2SerializeFMUstate of this FMU (a test-frame state)",
            )
        };
        let mut r = Reader { b: bytes, i: 0 };
        if r.take(5).ok_or_else(bad)? != b"TKRS1" {
            return Err(bad());
        }
        let t = r.f().ok_or_else(bad)?;
        let mut vecs = Vec::new();
        for _ in 0..3 {
            vecs.push(r.floats().ok_or_else(bad)?);
        }
        let na = r.n().ok_or_else(bad)?;
        if na > bytes.len() {
            return Err(bad());
        }
        let mut act = Vec::with_capacity(na);
        for _ in 0..na {
            act.push(match r.u8().ok_or_else(bad)? {
                0 => Act::Free,
                1 => Act::Lock(r.f().ok_or_else(bad)?),
                2 => Act::Prescribe {
                    phase: r.n().ok_or_else(bad)?,
                    t0: r.f().ok_or_else(bad)?,
                    off: r.f().ok_or_else(bad)?,
                },
                3 => Act::Load {
                    phase: r.n().ok_or_else(bad)?,
                    t0: r.f().ok_or_else(bad)?,
                },
                4 => Act::Controlled(r.f().ok_or_else(bad)?),
                _ => return Err(bad()),
            });
        }
        let axial = (r.n().ok_or_else(bad)?, r.f().ok_or_else(bad)?);
        let phase = r.n().ok_or_else(bad)?;
        let phase_start = r.f().ok_or_else(bad)?;
        let finished = r.text().ok_or_else(bad)?;
        let mut modes = Vec::new();
        for _ in 0..2 {
            modes.push(match r.u8().ok_or_else(bad)? {
                0 => InputMode::Script,
                1 => InputMode::Position(r.f().ok_or_else(bad)?),
                2 => InputMode::Force(r.f().ok_or_else(bad)?),
                _ => return Err(bad()),
            });
        }
        let mut opts = Vec::new();
        for _ in 0..2 {
            opts.push(match r.u8().ok_or_else(bad)? {
                0 => None,
                1 => Some(r.f().ok_or_else(bad)?),
                _ => return Err(bad()),
            });
        }
        let settled = match r.u8().ok_or_else(bad)? {
            0 => false,
            1 => true,
            _ => return Err(bad()),
        };
        let prev = match r.u8().ok_or_else(bad)? {
            0 => None,
            1 => Some(r.floats().ok_or_else(bad)?),
            _ => return Err(bad()),
        };
        if r.i != bytes.len() {
            return Err(bad());
        }
        let row = vecs.pop().unwrap_or_default();
        let u = vecs.pop().unwrap_or_default();
        let q = vecs.pop().unwrap_or_default();
        Ok(StepState {
            t,
            q,
            u,
            act,
            axial,
            phase,
            phase_start,
            finished,
            inputs: Inputs {
                ap: modes[0],
                ie: modes[1],
                axial: opts[0],
                flexion: opts[1],
            },
            row,
            carry: QsCarry { settled, prev },
        })
    }
}

/// Little-endian reader over a state image.
pub(crate) struct Reader<'a> {
    pub(crate) b: &'a [u8],
    pub(crate) i: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.b.get(self.i..self.i.checked_add(n)?)?;
        self.i += n;
        Some(s)
    }
    pub(crate) fn u8(&mut self) -> Option<u8> {
        self.take(1).map(|s| s[0])
    }
    pub(crate) fn f(&mut self) -> Option<f64> {
        self.take(8)
            .map(|s| f64::from_le_bytes(s.try_into().unwrap_or([0; 8])))
    }
    pub(crate) fn n(&mut self) -> Option<usize> {
        self.take(8)
            .map(|s| u64::from_le_bytes(s.try_into().unwrap_or([0; 8])) as usize)
    }
    /// An optional text written by [`Writer::text`] (`None`: corrupt).
    pub(crate) fn text(&mut self) -> Option<Option<String>> {
        match self.u8()? {
            0 => Some(None),
            1 => {
                let len = self.n()?;
                let s = self.take(len)?;
                Some(Some(String::from_utf8_lossy(s).to_string()))
            }
            _ => None,
        }
    }
    /// A length-prefixed list of f64 (a length beyond the image is corrupt).
    pub(crate) fn floats(&mut self) -> Option<Vec<f64>> {
        let len = self.n()?;
        if len > self.b.len() {
            return None;
        }
        (0..len).map(|_| self.f()).collect()
    }
}

/// Little-endian writer of a state image, the inverse of [`Reader`].
pub(crate) struct Writer(pub(crate) Vec<u8>);

impl Writer {
    /// An image starting with its `magic` bytes.
    pub(crate) fn new(magic: &[u8]) -> Writer {
        Writer(magic.to_vec())
    }
    pub(crate) fn u8(&mut self, x: u8) {
        self.0.push(x);
    }
    pub(crate) fn f(&mut self, x: f64) {
        self.0.extend_from_slice(&x.to_le_bytes());
    }
    pub(crate) fn n(&mut self, x: usize) {
        self.0.extend_from_slice(&(x as u64).to_le_bytes());
    }
    /// A length-prefixed list of f64.
    pub(crate) fn floats(&mut self, v: &[f64]) {
        self.n(v.len());
        for x in v {
            self.f(*x);
        }
    }
    /// An optional text: 0, or 1 and the length-prefixed UTF-8 bytes.
    pub(crate) fn text(&mut self, s: Option<&str>) {
        match s {
            None => self.u8(0),
            Some(s) => {
                self.u8(1);
                self.n(s.len());
                self.0.extend_from_slice(s.as_bytes());
            }
        }
    }
}

/// A stepper that owns its frame (for front ends such as the FMU whose
/// instances outlive any borrow).
pub struct OwnedStepper {
    // Declared before the frame: dropped first, while the frame still lives.
    stepper: Stepper<'static>,
    _frame: Box<TestFrame>,
}

impl OwnedStepper {
    pub fn new(p: Protocol, frame: TestFrame) -> Result<OwnedStepper> {
        let frame = Box::new(frame);
        // SAFETY: the frame lives on the heap behind a Box that is never
        // moved out of, replaced or mutated while `stepper` exists, and
        // `stepper` (the only holder of this reference) is dropped before
        // it (field order). The 'static reference never leaves this type:
        // every method hands out borrows tied to `&self` / `&mut self`.
        let fr: &'static TestFrame = unsafe { &*(frame.as_ref() as *const TestFrame) };
        let stepper = Stepper::new(p, fr)?;
        Ok(OwnedStepper {
            stepper,
            _frame: frame,
        })
    }

    pub fn step_to(&mut self, t1: f64, hook: Option<&mut dyn Hook>) -> Result<bool> {
        self.stepper.step_to(t1, hook)
    }
    pub fn row(&self) -> &[f64] {
        self.stepper.row()
    }
    pub fn time(&self) -> f64 {
        self.stepper.time()
    }
    pub fn finished(&self) -> Option<&str> {
        self.stepper.finished()
    }
    pub fn inputs_mut(&mut self) -> &mut Inputs {
        self.stepper.inputs_mut()
    }
    pub fn state(&self) -> &StepState {
        self.stepper.state()
    }
    pub fn restore(&mut self, s: &StepState) -> Result<()> {
        self.stepper.restore(s)
    }
    pub fn channels(&self) -> &Channels {
        self.stepper.channels()
    }
    pub fn protocol(&self) -> &Protocol {
        self.stepper.protocol()
    }
}
