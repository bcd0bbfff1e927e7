//! Time integrators behind one interface (the quasi-static solver joins later).
//!
//! This module owns the contract between a dynamic model and the integrator:
//!
//! - [`OdeSystem`]: a first-order system `y' = f(t, y)` whose right-hand side
//!   and (optionally) Jacobian `J = df/dy` come from our own code. A system
//!   that does not provide `J` gets forward finite differences.
//! - [`Solver`]: an integrator that owns the state `(t, y)` and advances it
//!   exactly to a requested output time `t_out` ([`Solver::advance_to`]), so
//!   a caller can sample at a fixed interval and a co-simulation master can
//!   step to its communication points. Steps are clipped to land on `t_out`;
//!   the step-size history survives across calls.
//! - Events: after every accepted step the solver calls
//!   [`OdeSystem::accepted_step`]; a system that returns [`Control::Stop`]
//!   (dislocation, a stop condition) ends the integration cleanly at that
//!   accepted state with [`Advance::Stopped`].
//! - Failures are [`Error::Numerical`] naming the solver, the time, the step
//!   size and the likely cause (step-size underflow, too many steps,
//!   non-finite derivative, Newton failure). A solver never returns NaN state:
//!   trial stages that produce non-finite values are rejected and retried with
//!   a smaller step, and an accepted state is always finite.
//!
//! Implementations:
//! - [`ExplicitRk`]: embedded explicit Runge-Kutta pairs, Dormand-Prince 5(4)
//!   with a PI step controller (Hairer, Norsett & Wanner, *Solving ODE I*,
//!   2nd ed., II.4 and II.5, 1993) and Runge-Kutta-Merson 4(5) (Merson 1957;
//!   the method of the original study), in `explicit.rs`.
//! - [`TrBdf2`]: the L-stable, stiffly accurate TR-BDF2 one-step method
//!   written as a three-stage ESDIRK with an embedded third-order error
//!   estimate (Hosea & Shampine, *Appl. Numer. Math.* 20, 1996; MATLAB
//!   `ode23tb`), simplified Newton with the Jacobian and LU factors reused
//!   across steps, in `implicit.rs`.
//!
//! Norms: every error and Newton increment is measured in the weighted RMS
//! norm `sqrt(mean((e_i / (atol + rtol |y_i|))^2))`, so `1.0` means "exactly
//! at tolerance".

use std::fmt;

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result};

mod explicit;
mod implicit;

pub use explicit::{ExplicitRk, RkMethod};
pub use implicit::TrBdf2;

/// What a system asks the solver to do after an accepted step.
#[derive(Clone, Debug, PartialEq)]
pub enum Control {
    /// Keep integrating.
    Continue,
    /// Stop at this accepted state; `reason` is reported to the caller
    /// (e.g. "dislocation: tibial post over the cam").
    Stop { reason: String },
}

/// A first-order ODE system `y' = f(t, y)` of fixed dimension.
///
/// `rhs` and `jacobian` take `&mut self` so a model can reuse its scratch
/// data; the solver calls them at trial states, so after
/// [`Solver::advance_to`] a model's scratch does not necessarily match
/// [`Solver::y`]: evaluate outputs on the solver's state.
pub trait OdeSystem {
    /// Number of state components.
    fn dim(&self) -> usize;

    /// Writes `f(t, y)` into `dy` (length [`OdeSystem::dim`]). A non-finite
    /// value in `dy` is not an error here: the solver rejects the trial step.
    fn rhs(&mut self, t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()>;

    /// Writes `J = df/dy` at `(t, y)` into `jac` (`dim x dim`) and returns
    /// `true`, or returns `false` without touching `jac` to let the solver
    /// use finite differences (the default).
    fn jacobian(&mut self, _t: f64, _y: &DVector<f64>, _jac: &mut DMatrix<f64>) -> Result<bool> {
        Ok(false)
    }

    /// Called after every accepted step with the new state; return
    /// [`Control::Stop`] to end the integration there (events, stop
    /// conditions). The default never stops.
    fn accepted_step(&mut self, _t: f64, _y: &DVector<f64>) -> Result<Control> {
        Ok(Control::Continue)
    }

    /// For a mechanical state `(q, u)`: the index of the first velocity
    /// component (every component from it on is a velocity), so that
    /// [`SolverOptions::velocity_atol`] applies to them. The default, `None`,
    /// treats every component alike.
    fn velocities_from(&self) -> Option<usize> {
        None
    }
}

/// Options shared by every solver. Validated by [`SolverOptions::validate`]
/// when a solver is built.
#[derive(Clone, Debug, PartialEq)]
pub struct SolverOptions {
    /// Relative tolerance (default 1e-6).
    pub rtol: f64,
    /// Absolute tolerance, in the units of each state component (default 1e-9).
    pub atol: f64,
    /// Absolute tolerance of the velocity components of a mechanical system
    /// (those from [`OdeSystem::velocities_from`] on), m/s or rad/s. `None`
    /// (default): `atol`. Why a separate one: a spring of the elastic
    /// foundation that engages or leaves kicks the velocities by far more
    /// than an `atol` chosen for positions, while the positions (and the
    /// forces) hardly change; the test frame uses `atol / sample interval`
    /// when it is `None` (docs/solvers.md, "Velocity tolerance").
    pub velocity_atol: Option<f64>,
    /// First step size; `None` estimates it from the derivative (Hairer's
    /// algorithm, *Solving ODE I*, II.4).
    pub h_init: Option<f64>,
    /// Largest step size (default infinite).
    pub h_max: f64,
    /// Smallest step size before the solver gives up with "step size
    /// underflow" (default 0: the floor is then `16 eps |t|`).
    pub h_min: f64,
    /// Most steps (accepted + rejected) in one call of
    /// [`Solver::advance_to`] (default 1,000,000).
    pub max_steps: usize,
    /// Fixed step size with no error control (the last step of an interval
    /// is shortened to land on `t_out`). For convergence studies and
    /// comparisons; `None` (default) is adaptive.
    pub fixed_step: Option<f64>,
}

impl Default for SolverOptions {
    fn default() -> Self {
        SolverOptions {
            rtol: 1e-6,
            atol: 1e-9,
            velocity_atol: None,
            h_init: None,
            h_max: f64::INFINITY,
            h_min: 0.0,
            max_steps: 1_000_000,
            fixed_step: None,
        }
    }
}

impl SolverOptions {
    /// Options with the given tolerances and defaults elsewhere.
    pub fn with_tolerances(rtol: f64, atol: f64) -> Self {
        SolverOptions {
            rtol,
            atol,
            ..Default::default()
        }
    }

    /// Checks every field; the error names the offending option.
    pub fn validate(&self) -> Result<()> {
        const CTX: &str = "solver options";
        let positive = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::parameter(CTX, name, v, "a finite value > 0"))
            }
        };
        positive("rtol", self.rtol)?;
        if self.rtol < 1e-14 {
            return Err(Error::parameter(
                CTX,
                "rtol",
                self.rtol,
                "a value >= 1e-14 (below that the tolerance is lost in rounding)",
            ));
        }
        if !(self.atol.is_finite() && self.atol >= 0.0) {
            return Err(Error::parameter(
                CTX,
                "atol",
                self.atol,
                "a finite value >= 0",
            ));
        }
        if let Some(v) = self.velocity_atol {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::parameter(
                    CTX,
                    "velocity_atol",
                    v,
                    "a finite value >= 0 (m/s or rad/s)",
                ));
            }
        }
        if let Some(h) = self.h_init {
            positive("h_init", h)?;
        }
        if self.h_max.is_nan() || self.h_max <= 0.0 {
            return Err(Error::parameter(
                CTX,
                "h_max",
                self.h_max,
                "a value > 0 (may be infinite)",
            ));
        }
        if !(self.h_min.is_finite() && self.h_min >= 0.0 && self.h_min < self.h_max) {
            return Err(Error::parameter(
                CTX,
                "h_min",
                self.h_min,
                "a finite value >= 0 and < h_max",
            ));
        }
        if self.max_steps == 0 {
            return Err(Error::parameter(CTX, "max_steps", 0, "at least 1"));
        }
        if let Some(h) = self.fixed_step {
            positive("fixed_step", h)?;
        }
        Ok(())
    }
}

/// Work counters, accumulated over a solver's life (across
/// [`Solver::set_state`] calls).
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SolverStats {
    /// Accepted steps.
    pub steps: u64,
    /// Rejected steps (error too large, non-finite trial, Newton failure).
    pub rejected_steps: u64,
    /// Right-hand-side evaluations, including those of finite-difference
    /// Jacobians.
    pub rhs_evals: u64,
    /// Jacobian evaluations (analytic or finite-difference).
    pub jacobian_evals: u64,
    /// Jacobians that came from finite differences.
    pub fd_jacobians: u64,
    /// LU factorisations of the Newton iteration matrix.
    pub lu_decompositions: u64,
    /// Newton iterations (implicit solvers).
    pub newton_iterations: u64,
    /// Newton solves that failed to converge (each leads to a retry).
    pub newton_failures: u64,
}

impl fmt::Display for SolverStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} steps ({} rejected), {} rhs, {} jacobians ({} by finite differences), {} LU, {} Newton iterations ({} failures)",
            self.steps,
            self.rejected_steps,
            self.rhs_evals,
            self.jacobian_evals,
            self.fd_jacobians,
            self.lu_decompositions,
            self.newton_iterations,
            self.newton_failures
        )
    }
}

/// How a call of [`Solver::advance_to`] ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Advance {
    /// The state is at the requested `t_out`.
    Reached,
    /// The system asked to stop after an accepted step at `t` (< `t_out`).
    Stopped { t: f64, reason: String },
}

/// One interface for every time integrator.
///
/// Usage: build with options, [`Solver::set_state`] the initial condition,
/// then call [`Solver::advance_to`] with increasing output times and read
/// [`Solver::t`] and [`Solver::y`].
pub trait Solver {
    /// Short name used in messages and reports, e.g. "dopri5".
    fn name(&self) -> &'static str;

    /// The options the solver was built with.
    fn options(&self) -> &SolverOptions;

    /// Sets the state (initial condition, or a discontinuous change by the
    /// caller). Keeps the statistics; forgets cached derivatives, Jacobians
    /// and the step-size history. Errors if `y` has a non-finite component.
    fn set_state(&mut self, t: f64, y: &DVector<f64>) -> Result<()>;

    /// Advances the state to exactly `t_out >= t`. On
    /// [`Advance::Stopped`] the state is the accepted step at which the
    /// system asked to stop. On error the state is the last accepted one.
    fn advance_to(&mut self, sys: &mut dyn OdeSystem, t_out: f64) -> Result<Advance>;

    /// Current time.
    fn t(&self) -> f64;

    /// Current state (always finite).
    fn y(&self) -> &DVector<f64>;

    /// The step size the solver will try next (0 before the first step).
    fn h_next(&self) -> f64;

    /// Work counters accumulated over the solver's life.
    fn stats(&self) -> &SolverStats;
}

/// The integrators a caller (CLI, protocol, FMU) can choose by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverKind {
    /// Dormand-Prince 5(4), explicit adaptive.
    Dopri5,
    /// Runge-Kutta-Merson 4(5), explicit adaptive (the original study's).
    Merson,
    /// TR-BDF2, implicit adaptive, for stiff contact.
    TrBdf2,
}

impl SolverKind {
    /// Every kind, in the order they are documented.
    pub const ALL: [SolverKind; 3] = [SolverKind::Dopri5, SolverKind::Merson, SolverKind::TrBdf2];

    /// The name used on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            SolverKind::Dopri5 => "dopri5",
            SolverKind::Merson => "merson",
            SolverKind::TrBdf2 => "trbdf2",
        }
    }

    /// Parses a name as given by [`SolverKind::name`].
    pub fn from_name(name: &str) -> Result<Self> {
        SolverKind::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| {
                Error::parameter("solver", "kind", name, "one of dopri5, merson, trbdf2")
            })
    }

    /// Builds the solver for a system of dimension `dim`.
    pub fn build(self, dim: usize, options: SolverOptions) -> Result<Box<dyn Solver>> {
        Ok(match self {
            SolverKind::Dopri5 => Box::new(ExplicitRk::new(RkMethod::Dopri5, dim, options)?),
            SolverKind::Merson => Box::new(ExplicitRk::new(RkMethod::Merson, dim, options)?),
            SolverKind::TrBdf2 => Box::new(TrBdf2::new(dim, options)?),
        })
    }
}

// ---------------------------------------------------------------------------
// Shared machinery of the implementations.

/// Weighted RMS norm of `e` with weights `atol + rtol max(|a_i|, |b_i|)`,
/// where `atol` is [`SolverOptions::velocity_atol`] (when set) for the
/// components from `vel_from` on. Non-finite input gives `INFINITY` (never
/// NaN), so comparisons reject it.
pub(crate) fn error_norm(
    e: &DVector<f64>,
    a: &DVector<f64>,
    b: &DVector<f64>,
    opt: &SolverOptions,
    vel_from: usize,
) -> f64 {
    let n = e.len();
    if n == 0 {
        return 0.0;
    }
    let atol_v = opt.velocity_atol.unwrap_or(opt.atol);
    let mut sum = 0.0;
    for i in 0..n {
        let atol = if i < vel_from { opt.atol } else { atol_v };
        let sc = atol + opt.rtol * a[i].abs().max(b[i].abs());
        let r = e[i] / sc;
        sum += r * r;
    }
    let v = (sum / n as f64).sqrt();
    if v.is_finite() {
        v
    } else {
        f64::INFINITY
    }
}

/// Index of the first non-finite component, if any.
pub(crate) fn first_non_finite(v: &DVector<f64>) -> Option<usize> {
    v.iter().position(|x| !x.is_finite())
}

/// Evaluates the right-hand side and counts it.
pub(crate) fn eval_rhs(
    sys: &mut dyn OdeSystem,
    stats: &mut SolverStats,
    t: f64,
    y: &DVector<f64>,
    dy: &mut DVector<f64>,
) -> Result<()> {
    stats.rhs_evals += 1;
    sys.rhs(t, y, dy)
}

/// Smallest usable step at time `t`.
pub(crate) fn h_floor(opt: &SolverOptions, t: f64) -> f64 {
    opt.h_min
        .max(16.0 * f64::EPSILON * t.abs())
        .max(f64::MIN_POSITIVE)
}

/// Initial step estimate (Hairer, Norsett & Wanner, *Solving ODE I*, II.4,
/// "Automatic step size control", starting step size). `f0 = f(t0, y0)`;
/// `order` is the order of the method's error estimate. Uses `scratch_y`
/// and `scratch_f` (length `dim`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn initial_step(
    sys: &mut dyn OdeSystem,
    stats: &mut SolverStats,
    opt: &SolverOptions,
    t0: f64,
    y0: &DVector<f64>,
    f0: &DVector<f64>,
    order: f64,
    span: f64,
    scratch_y: &mut DVector<f64>,
    scratch_f: &mut DVector<f64>,
) -> Result<f64> {
    let vf = sys.velocities_from().unwrap_or(y0.len());
    let d0 = error_norm(y0, y0, y0, opt, vf);
    let d1 = error_norm(f0, y0, y0, opt, vf);
    let h0 = if d0 < 1e-5 || d1 < 1e-5 {
        1e-6
    } else {
        0.01 * d0 / d1
    };
    let h0 = h0.min(span).min(opt.h_max);
    scratch_y.copy_from(y0);
    scratch_y.axpy(h0, f0, 1.0);
    eval_rhs(sys, stats, t0 + h0, scratch_y, scratch_f)?;
    scratch_f.axpy(-1.0, f0, 1.0);
    let d2 = error_norm(scratch_f, y0, y0, opt, vf) / h0;
    let dmax = d1.max(d2);
    let h1 = if !dmax.is_finite() {
        // The trial derivative was not finite: start tiny and let the
        // controller grow the step.
        h0 * 1e-3
    } else if dmax <= 1e-15 {
        (h0 * 1e-3).max(1e-6)
    } else {
        (0.01 / dmax).powf(1.0 / (order + 1.0))
    };
    Ok((100.0 * h0)
        .min(h1)
        .min(span)
        .min(opt.h_max)
        .max(h_floor(opt, t0)))
}

/// Forward-difference Jacobian `J[:, j] = (f(y + d_j e_j) - f0) / d_j` with
/// `d_j = sqrt(eps) max(|y_j|, 1e-5)`; the backward difference for a column
/// whose forward state the model rejects, and an error (naming `name`, the
/// solver) when it rejects both.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fd_jacobian(
    name: &str,
    sys: &mut dyn OdeSystem,
    stats: &mut SolverStats,
    t: f64,
    y: &DVector<f64>,
    f0: &DVector<f64>,
    jac: &mut DMatrix<f64>,
    scratch_y: &mut DVector<f64>,
    scratch_f: &mut DVector<f64>,
) -> Result<()> {
    let sqrt_eps = f64::EPSILON.sqrt();
    scratch_y.copy_from(y);
    for j in 0..y.len() {
        let yj = y[j];
        let d = sqrt_eps * yj.abs().max(1e-5);
        scratch_y[j] = yj + d;
        // The exact increment after rounding.
        let mut d = scratch_y[j] - yj;
        eval_rhs(sys, stats, t, scratch_y, scratch_f)?;
        if first_non_finite(scratch_f).is_some() {
            // The forward state is one the model rejects (a non-finite
            // right-hand side, e.g. a massless part with no equilibrium
            // there): the backward difference instead.
            scratch_y[j] = yj - d;
            d = scratch_y[j] - yj;
            eval_rhs(sys, stats, t, scratch_y, scratch_f)?;
            if let Some(i) = first_non_finite(scratch_f) {
                return Err(Error::numerical(
                    format!("solver {name}"),
                    format!(
                        "at t = {t}: the model rejects the state moved by +-{:e} in component {j} (right-hand side component {i} not finite both ways), so no finite-difference Jacobian exists here: the accepted state lies at the edge of where the model has a solution",
                        d.abs()
                    ),
                ));
            }
        }
        for i in 0..y.len() {
            jac[(i, j)] = (scratch_f[i] - f0[i]) / d;
        }
        scratch_y[j] = yj;
    }
    stats.fd_jacobians += 1;
    Ok(())
}

/// Checks an initial state and time given to [`Solver::set_state`].
pub(crate) fn check_state(name: &str, dim: usize, t: f64, y: &DVector<f64>) -> Result<()> {
    if y.len() != dim {
        return Err(Error::numerical(
            format!("solver {name}"),
            format!(
                "state has {} components, the solver was built for {dim}",
                y.len()
            ),
        ));
    }
    if !t.is_finite() {
        return Err(Error::numerical(
            format!("solver {name}"),
            format!("initial time {t} is not finite"),
        ));
    }
    if let Some(i) = first_non_finite(y) {
        return Err(Error::numerical(
            format!("solver {name}"),
            format!(
                "at t = {t}: initial state component {i} is {}: expected a finite value",
                y[i]
            ),
        ));
    }
    Ok(())
}

/// Checks the requested output time of [`Solver::advance_to`].
pub(crate) fn check_t_out(
    name: &str,
    t: f64,
    t_out: f64,
    sys_dim: usize,
    dim: usize,
) -> Result<()> {
    if sys_dim != dim {
        return Err(Error::numerical(
            format!("solver {name}"),
            format!("system has dimension {sys_dim}, the solver was built for {dim}"),
        ));
    }
    if !t_out.is_finite() || t_out < t {
        return Err(Error::numerical(
            format!("solver {name}"),
            format!("output time {t_out} is before the current time {t} or not finite: solvers only advance"),
        ));
    }
    Ok(())
}

/// The error for a derivative that is not finite at an accepted state (there
/// is no smaller step that could avoid it).
pub(crate) fn non_finite_rhs_error(name: &str, t: f64, dy: &DVector<f64>) -> Error {
    let i = first_non_finite(dy).unwrap_or(0);
    Error::numerical(
        format!("solver {name}"),
        format!(
            "at t = {t}: the right-hand side component {i} is {} at an accepted state: the model produced a non-finite force or acceleration (check masses, stiffnesses and inputs at this time)",
            dy[i]
        ),
    )
}

/// The remedy a step-size failure suggests: the implicit solver for a
/// stiff system, unless it is the one that failed.
fn stiff_hint(name: &str) -> &'static str {
    if name == implicit::NAME {
        "the implicit solver is already in use, so stiffness is not the cause"
    } else {
        "if the system is stiff use the implicit solver (trbdf2)"
    }
}

/// The error for a step size that fell below the floor.
pub(crate) fn underflow_error(name: &str, t: f64, h: f64, floor: f64, cause: &str) -> Error {
    Error::numerical(
        format!("solver {name}"),
        format!(
            "at t = {t}: step size h = {h:e} fell below the minimum {floor:e} ({cause}): the solution may blow up or have a singularity or discontinuity here; {}; otherwise loosen rtol/atol or check the model near this time",
            stiff_hint(name)
        ),
    )
}

/// The error for too many steps in one call.
pub(crate) fn max_steps_error(name: &str, t: f64, h: f64, t_out: f64, max_steps: usize) -> Error {
    Error::numerical(
        format!("solver {name}"),
        format!(
            "at t = {t}: more than max_steps = {max_steps} steps on the way to t_out = {t_out} (last step size h = {h:e}): the tolerance may be too tight ({}); raise max_steps if this is expected",
            stiff_hint(name)
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_never_suggests_the_solver_that_failed() {
        let implicit = underflow_error(implicit::NAME, 1.0, 1e-14, 1e-13, "Newton").to_string();
        assert!(!implicit.contains("use the implicit solver"), "{implicit}");
        assert!(implicit.contains("already in use"), "{implicit}");
        let steps = max_steps_error(implicit::NAME, 1.0, 1e-3, 2.0, 10).to_string();
        assert!(!steps.contains("use the implicit solver"), "{steps}");
        let explicit = underflow_error("dopri5", 1.0, 1e-14, 1e-13, "error").to_string();
        assert!(
            explicit.contains("use the implicit solver (trbdf2)"),
            "{explicit}"
        );
    }
}
