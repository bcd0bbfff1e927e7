//! TR-BDF2: an L-stable implicit one-step method with adaptive step size,
//! for stiff systems such as the elastic-foundation contact.
//!
//! With `g = 2 - sqrt(2)`, `d = g / 2`, `w = sqrt(2) / 4`, a step of size `h`
//! from `(t, y)` with `k1 = f(t, y)` is a trapezoidal stage to `t + g h`
//! followed by a BDF2 stage to `t + h`, written as a stiffly accurate ESDIRK
//! (Hosea & Shampine, "Analysis and implementation of TR-BDF2", *Appl.
//! Numer. Math.* 20, 1996; MATLAB `ode23tb`):
//!
//! ```text
//! z2 = y + h (d k1 + d k2),          k2 = f(t + g h, z2)
//! z3 = y + h (w k1 + w k2 + d k3),   k3 = f(t + h,   z3),   y_new = z3
//! ```
//!
//! Second order, L-stable, with the third-order embedded weights
//! `b_hat = ((1 - w) / 3, (3 w + 1) / 3, d / 3)`. The local error estimate
//! `h sum (b_hat_i - b_i) k_i` is filtered through `(I - d h J)^-1` (as in
//! Hairer & Wanner's `radau5`, *Solving ODE II*, IV.8) so that stiff,
//! well-damped components do not force tiny steps; the step size follows
//! `h_new = 0.9 h err^(-1/3)`.
//!
//! Both implicit stages share the iteration matrix `M = I - d h J`. They are
//! solved by simplified Newton: the Jacobian `J` (analytic from the system,
//! or finite differences) is kept across steps and recomputed only when
//! Newton converges slowly or fails; the LU factors of `M` (nalgebra's
//! partial-pivoting LU) are kept while `h` does not change, and `h` is held
//! when the controller would grow it by less than 20 %. Newton stops when
//! `theta / (1 - theta) |dz| <= 0.03` in the weighted norm (`theta`: the
//! observed contraction rate), and fails on `theta >= 0.99` or after 8
//! iterations; a failure with a stale Jacobian recomputes it, a failure with
//! a fresh one quarters the step.

use nalgebra::{linalg::LU, DMatrix, DVector, Dyn};

use super::{
    check_state, check_t_out, error_norm, eval_rhs, fd_jacobian, first_non_finite, h_floor,
    initial_step, max_steps_error, non_finite_rhs_error, underflow_error, Advance, Control,
    OdeSystem, Solver, SolverOptions, SolverStats,
};
use crate::error::{Error, Result};

pub(crate) const NAME: &str = "trbdf2";
const SQRT2: f64 = std::f64::consts::SQRT_2;
/// Trapezoidal stage fraction `g = 2 - sqrt(2)`.
const G: f64 = 2.0 - SQRT2;
/// Diagonal coefficient `d = g / 2`.
const D: f64 = G / 2.0;
/// BDF2 stage weights `w = sqrt(2) / 4`.
const W: f64 = SQRT2 / 4.0;
/// Error weights `b_hat - b`.
const E1: f64 = (1.0 - W) / 3.0 - W;
const E2: f64 = (3.0 * W + 1.0) / 3.0 - W;
const E3: f64 = D / 3.0 - D;

const SAFETY: f64 = 0.9;
const FAC_MIN: f64 = 0.2;
const FAC_MAX: f64 = 5.0;
const NEWTON_MAX_ITER: usize = 8;
const NEWTON_KAPPA: f64 = 0.03;
/// Contraction rate above which the Jacobian is refreshed for the next step.
const THETA_REFRESH: f64 = 0.3;

/// Result of one Newton solve.
enum Newton {
    Converged,
    Failed(&'static str),
}

/// The TR-BDF2 solver (see the module header).
pub struct TrBdf2 {
    opt: SolverOptions,
    dim: usize,
    /// First velocity component ([`OdeSystem::velocities_from`]; `dim`: none).
    vel_from: usize,
    t: f64,
    y: DVector<f64>,
    h: f64,
    stats: SolverStats,
    /// `J` at the point `jac_t`; valid once computed.
    jac: DMatrix<f64>,
    jac_valid: bool,
    /// `J` was evaluated at the current step's start state.
    jac_fresh: bool,
    /// Refresh `J` before the next step (slow Newton convergence seen).
    jac_refresh: bool,
    /// LU factors of `I - d h_lu J`.
    lu: Option<LU<f64, Dyn, Dyn>>,
    h_lu: f64,
    /// Newton's convergence-rate memory.
    eta: f64,
    theta_max: f64,
    k1: DVector<f64>,
    k2: DVector<f64>,
    k3: DVector<f64>,
    z: DVector<f64>,
    psi: DVector<f64>,
    r: DVector<f64>,
    f_tmp: DVector<f64>,
    f_jac: DVector<f64>,
    y_tmp: DVector<f64>,
}

impl TrBdf2 {
    /// Builds a solver for systems of dimension `dim`; the state starts at
    /// `t = 0`, `y = 0` until [`Solver::set_state`].
    pub fn new(dim: usize, options: SolverOptions) -> Result<Self> {
        options.validate()?;
        Ok(TrBdf2 {
            opt: options,
            dim,
            vel_from: dim,
            t: 0.0,
            y: DVector::zeros(dim),
            h: 0.0,
            stats: SolverStats::default(),
            jac: DMatrix::zeros(dim, dim),
            jac_valid: false,
            jac_fresh: false,
            jac_refresh: false,
            lu: None,
            h_lu: 0.0,
            eta: 1.0,
            theta_max: 0.0,
            k1: DVector::zeros(dim),
            k2: DVector::zeros(dim),
            k3: DVector::zeros(dim),
            z: DVector::zeros(dim),
            psi: DVector::zeros(dim),
            r: DVector::zeros(dim),
            f_tmp: DVector::zeros(dim),
            f_jac: DVector::zeros(dim),
            y_tmp: DVector::zeros(dim),
        })
    }

    /// Order of the propagated solution.
    pub fn order(&self) -> u32 {
        2
    }

    /// Evaluates `J` at the current state.
    fn compute_jacobian(&mut self, sys: &mut dyn OdeSystem) -> Result<()> {
        self.stats.jacobian_evals += 1;
        if !sys.jacobian(self.t, &self.y, &mut self.jac)? {
            // A fresh f(t, y): k1 carried over from the last stage differs
            // from it by the Newton error over d h, which the small
            // difference increments would amplify.
            eval_rhs(sys, &mut self.stats, self.t, &self.y, &mut self.f_jac)?;
            fd_jacobian(
                NAME,
                sys,
                &mut self.stats,
                self.t,
                &self.y,
                &self.f_jac,
                &mut self.jac,
                &mut self.y_tmp,
                &mut self.f_tmp,
            )?;
        }
        if let Some(i) = self.jac.iter().position(|v| !v.is_finite()) {
            return Err(Error::numerical(
                format!("solver {NAME}"),
                format!(
                    "at t = {}: Jacobian entry ({}, {}) is not finite: the model's stiffness is not finite at this state",
                    self.t,
                    i % self.dim,
                    i / self.dim
                ),
            ));
        }
        self.jac_valid = true;
        self.jac_fresh = true;
        self.jac_refresh = false;
        self.lu = None;
        Ok(())
    }

    /// Makes the LU factors of `I - d h J` current; `false` if singular.
    fn ensure_lu(&mut self, h: f64) -> bool {
        if self.lu.is_none() || self.h_lu != h {
            let mut m = &self.jac * (-D * h);
            for i in 0..self.dim {
                m[(i, i)] += 1.0;
            }
            self.stats.lu_decompositions += 1;
            let lu = m.lu();
            self.h_lu = h;
            if !lu.is_invertible() {
                self.lu = None;
                return false;
            }
            self.lu = Some(lu);
        }
        true
    }

    /// Solves `z = psi + d h f(t_stage, z)` for `z` (initial guess in
    /// `self.z`); on success `k_out = (z - psi) / (d h)`.
    fn newton(
        &mut self,
        sys: &mut dyn OdeSystem,
        t_stage: f64,
        h: f64,
        stage: usize,
    ) -> Result<Newton> {
        let dh = D * h;
        let Some(lu) = self.lu.as_ref() else {
            return Ok(Newton::Failed("singular iteration matrix"));
        };
        let mut eta = self.eta.max(f64::EPSILON).powf(0.8);
        let mut prev_norm = 0.0;
        for it in 0..NEWTON_MAX_ITER {
            eval_rhs(sys, &mut self.stats, t_stage, &self.z, &mut self.f_tmp)?;
            if first_non_finite(&self.f_tmp).is_some() {
                return Ok(Newton::Failed("non-finite derivative at a Newton iterate"));
            }
            // r = psi + d h f(z) - z, then dz = M^-1 r.
            self.r.copy_from(&self.psi);
            self.r.axpy(dh, &self.f_tmp, 1.0);
            self.r.axpy(-1.0, &self.z, 1.0);
            if !lu.solve_mut(&mut self.r) {
                return Ok(Newton::Failed("singular iteration matrix"));
            }
            self.z.axpy(1.0, &self.r, 1.0);
            self.stats.newton_iterations += 1;
            let norm = error_norm(&self.r, &self.y, &self.y, &self.opt, self.vel_from);
            if !norm.is_finite() {
                return Ok(Newton::Failed("non-finite Newton increment"));
            }
            if it > 0 {
                let theta = norm / prev_norm;
                self.theta_max = self.theta_max.max(theta);
                if theta >= 0.99 {
                    return Ok(Newton::Failed("Newton iterations diverge"));
                }
                // Would the remaining iterations reach the tolerance?
                let left = (NEWTON_MAX_ITER - 1 - it) as i32;
                if theta.powi(left) / (1.0 - theta) * norm > NEWTON_KAPPA {
                    return Ok(Newton::Failed("Newton iterations converge too slowly"));
                }
                eta = theta / (1.0 - theta);
            }
            // On the first iteration the rate is not known yet: trust the
            // previous rate only for an increment within the tolerance.
            if (eta * norm <= NEWTON_KAPPA && (it > 0 || norm <= 1.0)) || norm == 0.0 {
                self.eta = eta;
                let k = if stage == 2 {
                    &mut self.k2
                } else {
                    &mut self.k3
                };
                k.copy_from(&self.z);
                k.axpy(-1.0, &self.psi, 1.0);
                *k /= dh;
                return Ok(Newton::Converged);
            }
            prev_norm = norm;
        }
        Ok(Newton::Failed("Newton iterations did not converge"))
    }

    /// One trial step; `Ok(Ok(err))` with the error norm and `y_new` in
    /// `self.z`, or `Ok(Err(cause))` when Newton failed.
    fn trial(
        &mut self,
        sys: &mut dyn OdeSystem,
        h: f64,
    ) -> Result<std::result::Result<f64, &'static str>> {
        if !self.ensure_lu(h) {
            return Ok(Err("singular iteration matrix I - d h J"));
        }
        self.theta_max = 0.0;
        // Stage 2 (trapezoidal rule to t + g h); predictor: explicit Euler.
        self.psi.copy_from(&self.y);
        self.psi.axpy(D * h, &self.k1, 1.0);
        self.z.copy_from(&self.y);
        self.z.axpy(G * h, &self.k1, 1.0);
        if let Newton::Failed(cause) = self.newton(sys, self.t + G * h, h, 2)? {
            return Ok(Err(cause));
        }
        // Stage 3 (BDF2 to t + h); predictor: k3 ~ k2.
        self.psi.copy_from(&self.y);
        self.psi.axpy(W * h, &self.k1, 1.0);
        self.psi.axpy(W * h, &self.k2, 1.0);
        self.z.copy_from(&self.psi);
        self.z.axpy(D * h, &self.k2, 1.0);
        if let Newton::Failed(cause) = self.newton(sys, self.t + h, h, 3)? {
            return Ok(Err(cause));
        }
        if first_non_finite(&self.z).is_some() {
            return Ok(Err("non-finite stage value"));
        }
        // Filtered error estimate M^-1 h sum e_i k_i.
        self.r.fill(0.0);
        self.r.axpy(h * E1, &self.k1, 1.0);
        self.r.axpy(h * E2, &self.k2, 1.0);
        self.r.axpy(h * E3, &self.k3, 1.0);
        if let Some(lu) = self.lu.as_ref() {
            lu.solve_mut(&mut self.r);
        }
        Ok(Ok(error_norm(
            &self.r,
            &self.y,
            &self.z,
            &self.opt,
            self.vel_from,
        )))
    }
}

impl Solver for TrBdf2 {
    fn name(&self) -> &'static str {
        NAME
    }

    fn options(&self) -> &SolverOptions {
        &self.opt
    }

    fn set_state(&mut self, t: f64, y: &DVector<f64>) -> Result<()> {
        check_state(NAME, self.dim, t, y)?;
        self.t = t;
        self.y.copy_from(y);
        self.h = 0.0;
        self.jac_valid = false;
        self.jac_fresh = false;
        self.lu = None;
        self.eta = 1.0;
        Ok(())
    }

    fn advance_to(&mut self, sys: &mut dyn OdeSystem, t_out: f64) -> Result<Advance> {
        check_t_out(NAME, self.t, t_out, sys.dim(), self.dim)?;
        self.vel_from = sys.velocities_from().unwrap_or(self.dim).min(self.dim);
        if t_out == self.t {
            return Ok(Advance::Reached);
        }
        // Fresh derivative on every call: inputs may have changed.
        eval_rhs(sys, &mut self.stats, self.t, &self.y, &mut self.k1)?;
        if first_non_finite(&self.k1).is_some() {
            return Err(non_finite_rhs_error(NAME, self.t, &self.k1));
        }
        if let Some(h) = self.opt.fixed_step {
            self.h = h;
        } else if self.h == 0.0 {
            self.h = match self.opt.h_init {
                Some(h) => h.min(self.opt.h_max),
                None => {
                    let (y0, f0) = (self.y.clone(), self.k1.clone());
                    initial_step(
                        sys,
                        &mut self.stats,
                        &self.opt,
                        self.t,
                        &y0,
                        &f0,
                        2.0,
                        t_out - self.t,
                        &mut self.y_tmp,
                        &mut self.f_tmp,
                    )?
                }
            };
        }
        let mut rejected_last = false;
        let mut n_steps = 0usize;
        while self.t < t_out {
            n_steps += 1;
            if n_steps > self.opt.max_steps {
                return Err(max_steps_error(
                    NAME,
                    self.t,
                    self.h,
                    t_out,
                    self.opt.max_steps,
                ));
            }
            if !self.jac_valid || self.jac_refresh {
                self.compute_jacobian(sys)?;
            }
            let remaining = t_out - self.t;
            let h_want = self.h.min(self.opt.h_max);
            let last = remaining <= 1.1 * h_want;
            let h = if last { remaining } else { h_want };

            let err = match self.trial(sys, h)? {
                Ok(err) => err,
                Err(cause) => {
                    self.stats.newton_failures += 1;
                    self.stats.rejected_steps += 1;
                    rejected_last = true;
                    if !self.jac_fresh {
                        self.compute_jacobian(sys)?;
                        continue;
                    }
                    if self.opt.fixed_step.is_some() {
                        return Err(Error::numerical(
                            format!("solver {NAME}"),
                            format!(
                                "at t = {}: fixed step h = {h:e}: {cause} even with a fresh Jacobian: use a smaller fixed step or the adaptive mode",
                                self.t
                            ),
                        ));
                    }
                    self.h = 0.25 * h;
                    let floor = h_floor(&self.opt, self.t);
                    if self.h < floor {
                        return Err(underflow_error(NAME, self.t, self.h, floor, cause));
                    }
                    continue;
                }
            };

            if self.opt.fixed_step.is_none() && err > 1.0 {
                self.stats.rejected_steps += 1;
                let fac = if err.is_finite() {
                    (SAFETY * err.powf(-1.0 / 3.0)).max(FAC_MIN)
                } else {
                    0.1
                };
                self.h = h * fac;
                rejected_last = true;
                let floor = h_floor(&self.opt, self.t);
                if self.h < floor {
                    let cause = format!("error estimate {err:.3e} times the tolerance");
                    return Err(underflow_error(NAME, self.t, self.h, floor, &cause));
                }
                continue;
            }

            // Accept: y_new = z3, and k3 = f(t + h, y_new) is the next k1.
            self.stats.steps += 1;
            self.t = if last { t_out } else { self.t + h };
            std::mem::swap(&mut self.y, &mut self.z);
            std::mem::swap(&mut self.k1, &mut self.k3);
            self.jac_fresh = false;
            if self.theta_max > THETA_REFRESH {
                self.jac_refresh = true;
            }
            if self.opt.fixed_step.is_none() {
                let fac_max = if rejected_last { 1.0 } else { FAC_MAX };
                let fac = (SAFETY * err.max(1e-10).powf(-1.0 / 3.0)).clamp(FAC_MIN, fac_max);
                // Hold the step (and the LU factors) for small growth.
                let h_new = if (1.0..=1.2).contains(&fac) {
                    h
                } else {
                    h * fac
                };
                self.h = if last && h < h_want {
                    h_new.max(h_want)
                } else {
                    h_new
                };
                rejected_last = false;
            }
            if let Control::Stop { reason } = sys.accepted_step(self.t, &self.y)? {
                return Ok(Advance::Stopped { t: self.t, reason });
            }
        }
        Ok(Advance::Reached)
    }

    fn t(&self) -> f64 {
        self.t
    }

    fn y(&self) -> &DVector<f64> {
        &self.y
    }

    fn h_next(&self) -> f64 {
        self.h
    }

    fn stats(&self) -> &SolverStats {
        &self.stats
    }
}
