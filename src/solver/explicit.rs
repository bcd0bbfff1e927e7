//! Embedded explicit Runge-Kutta pairs with adaptive step size.
//!
//! A step of an `s`-stage method from `(t, y)` with size `h`:
//! `k_i = f(t + c_i h, y + h sum_j a_ij k_j)`, `y_new = y + h sum_i b_i k_i`,
//! local error estimate `err = h sum_i e_i k_i` with `e = b - b_hat`.
//!
//! - Dormand-Prince 5(4) (`dopri5`): 7 stages, first-same-as-last, 5th-order
//!   solution with a 4th-order embedded one (Dormand & Prince, *J. Comput.
//!   Appl. Math.* 6, 1980; coefficients as in Hairer, Norsett & Wanner,
//!   *Solving ODE I*, Table II.5.2).
//! - Runge-Kutta-Merson 4(5) (`merson`): 5 stages, 4th-order solution and
//!   Merson's error estimate `h/30 (2 k1 - 9 k3 + 8 k4 - k5)` (exact to 5th
//!   order for linear constant-coefficient systems); the method of the
//!   original study (Merson 1957; Lambert, *Computational Methods in ODEs*,
//!   1973, 5.10).
//!
//! Step control: PI controller (Gustafsson; Hairer & Wanner's `dopri5`):
//! `h_new = h * clamp(0.9 err^-alpha err_prev^beta, 0.2, 10)` with
//! `beta = 0.04`, `alpha = 1/5 - 0.75 beta`; after a rejection the step may
//! not grow. A step is accepted when `err <= 1` in the weighted RMS norm.

use nalgebra::DVector;

use super::{
    check_state, check_t_out, error_norm, eval_rhs, first_non_finite, h_floor, initial_step,
    max_steps_error, non_finite_rhs_error, underflow_error, Advance, Control, OdeSystem, Solver,
    SolverOptions, SolverStats,
};
use crate::error::{Error, Result};

/// The explicit pairs available.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RkMethod {
    /// Dormand-Prince 5(4), 7 stages with FSAL.
    Dopri5,
    /// Runge-Kutta-Merson 4(5), 5 stages.
    Merson,
}

/// A Butcher tableau with an embedded error estimate.
struct Tableau {
    name: &'static str,
    c: &'static [f64],
    /// Row `i` holds `a_i0 .. a_i(i-1)`.
    a: &'static [&'static [f64]],
    b: &'static [f64],
    /// Error weights `b - b_hat`.
    e: &'static [f64],
    /// The last stage is `f(t + h, y_new)` (first same as last).
    fsal: bool,
    /// Order of the propagated solution (fixed-step convergence order).
    order: u32,
}

const DOPRI5: Tableau = Tableau {
    name: "dopri5",
    c: &[0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0],
    a: &[
        &[],
        &[1.0 / 5.0],
        &[3.0 / 40.0, 9.0 / 40.0],
        &[44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0],
        &[
            19372.0 / 6561.0,
            -25360.0 / 2187.0,
            64448.0 / 6561.0,
            -212.0 / 729.0,
        ],
        &[
            9017.0 / 3168.0,
            -355.0 / 33.0,
            46732.0 / 5247.0,
            49.0 / 176.0,
            -5103.0 / 18656.0,
        ],
        &[
            35.0 / 384.0,
            0.0,
            500.0 / 1113.0,
            125.0 / 192.0,
            -2187.0 / 6784.0,
            11.0 / 84.0,
        ],
    ],
    b: &[
        35.0 / 384.0,
        0.0,
        500.0 / 1113.0,
        125.0 / 192.0,
        -2187.0 / 6784.0,
        11.0 / 84.0,
        0.0,
    ],
    e: &[
        71.0 / 57600.0,
        0.0,
        -71.0 / 16695.0,
        71.0 / 1920.0,
        -17253.0 / 339200.0,
        22.0 / 525.0,
        -1.0 / 40.0,
    ],
    fsal: true,
    order: 5,
};

const MERSON: Tableau = Tableau {
    name: "merson",
    c: &[0.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 2.0, 1.0],
    a: &[
        &[],
        &[1.0 / 3.0],
        &[1.0 / 6.0, 1.0 / 6.0],
        &[1.0 / 8.0, 0.0, 3.0 / 8.0],
        &[1.0 / 2.0, 0.0, -3.0 / 2.0, 2.0],
    ],
    b: &[1.0 / 6.0, 0.0, 0.0, 4.0 / 6.0, 1.0 / 6.0],
    e: &[2.0 / 30.0, 0.0, -9.0 / 30.0, 8.0 / 30.0, -1.0 / 30.0],
    fsal: false,
    order: 4,
};

const SAFETY: f64 = 0.9;
const FAC_MIN: f64 = 0.2;
const FAC_MAX: f64 = 10.0;
const BETA: f64 = 0.04;
/// The error estimates of both pairs scale as `h^5`.
const ERR_EXPONENT: f64 = 1.0 / 5.0;

/// An explicit adaptive Runge-Kutta solver (see the module header).
pub struct ExplicitRk {
    tab: &'static Tableau,
    opt: SolverOptions,
    dim: usize,
    /// First velocity component ([`OdeSystem::velocities_from`]; `dim`: none).
    vel_from: usize,
    t: f64,
    y: DVector<f64>,
    /// Proposed next step size (0: not yet estimated).
    h: f64,
    /// Previous accepted error norm (PI controller memory).
    err_prev: f64,
    stats: SolverStats,
    k: Vec<DVector<f64>>,
    y_stage: DVector<f64>,
    y_new: DVector<f64>,
    err_vec: DVector<f64>,
    f_tmp: DVector<f64>,
}

impl ExplicitRk {
    /// Builds a solver for systems of dimension `dim`; the state starts at
    /// `t = 0`, `y = 0` until [`Solver::set_state`].
    pub fn new(method: RkMethod, dim: usize, options: SolverOptions) -> Result<Self> {
        options.validate()?;
        let tab = match method {
            RkMethod::Dopri5 => &DOPRI5,
            RkMethod::Merson => &MERSON,
        };
        Ok(ExplicitRk {
            tab,
            opt: options,
            dim,
            vel_from: dim,
            t: 0.0,
            y: DVector::zeros(dim),
            h: 0.0,
            err_prev: 1e-4,
            stats: SolverStats::default(),
            k: (0..tab.c.len()).map(|_| DVector::zeros(dim)).collect(),
            y_stage: DVector::zeros(dim),
            y_new: DVector::zeros(dim),
            err_vec: DVector::zeros(dim),
            f_tmp: DVector::zeros(dim),
        })
    }

    /// Order of the propagated solution (5 for Dormand-Prince, 4 for Merson).
    pub fn order(&self) -> u32 {
        self.tab.order
    }

    /// One trial step of size `h` from `(t, y)` with `k[0] = f(t, y)`:
    /// fills `y_new`, the last stage (FSAL) and returns the error norm
    /// (`INFINITY` when a stage or the result is not finite).
    fn trial(&mut self, sys: &mut dyn OdeSystem, h: f64) -> Result<f64> {
        let tab = self.tab;
        let s = tab.c.len();
        for i in 1..s {
            self.y_stage.copy_from(&self.y);
            for (j, &aij) in tab.a[i].iter().enumerate() {
                if aij != 0.0 {
                    self.y_stage.axpy(h * aij, &self.k[j], 1.0);
                }
            }
            eval_rhs(
                sys,
                &mut self.stats,
                self.t + tab.c[i] * h,
                &self.y_stage,
                &mut self.f_tmp,
            )?;
            std::mem::swap(&mut self.k[i], &mut self.f_tmp);
            if first_non_finite(&self.k[i]).is_some() {
                return Ok(f64::INFINITY);
            }
        }
        if tab.fsal {
            // The last stage was evaluated at y_new.
            self.y_new.copy_from(&self.y_stage);
        } else {
            self.y_new.copy_from(&self.y);
            for (i, &bi) in tab.b.iter().enumerate() {
                if bi != 0.0 {
                    self.y_new.axpy(h * bi, &self.k[i], 1.0);
                }
            }
        }
        self.err_vec.fill(0.0);
        for (i, &ei) in tab.e.iter().enumerate() {
            if ei != 0.0 {
                self.err_vec.axpy(h * ei, &self.k[i], 1.0);
            }
        }
        if first_non_finite(&self.y_new).is_some() {
            return Ok(f64::INFINITY);
        }
        Ok(error_norm(
            &self.err_vec,
            &self.y,
            &self.y_new,
            &self.opt,
            self.vel_from,
        ))
    }

    fn stage_name(&self) -> String {
        format!("solver {}", self.tab.name)
    }
}

impl Solver for ExplicitRk {
    fn name(&self) -> &'static str {
        self.tab.name
    }

    fn options(&self) -> &SolverOptions {
        &self.opt
    }

    fn set_state(&mut self, t: f64, y: &DVector<f64>) -> Result<()> {
        check_state(self.tab.name, self.dim, t, y)?;
        self.t = t;
        self.y.copy_from(y);
        self.h = 0.0;
        self.err_prev = 1e-4;
        Ok(())
    }

    fn advance_to(&mut self, sys: &mut dyn OdeSystem, t_out: f64) -> Result<Advance> {
        let name = self.tab.name;
        check_t_out(name, self.t, t_out, sys.dim(), self.dim)?;
        self.vel_from = sys.velocities_from().unwrap_or(self.dim).min(self.dim);
        if t_out == self.t {
            return Ok(Advance::Reached);
        }
        // The derivative at the current state is evaluated afresh on every
        // call: the caller may have changed the system's inputs since.
        eval_rhs(sys, &mut self.stats, self.t, &self.y, &mut self.k[0])?;
        if first_non_finite(&self.k[0]).is_some() {
            return Err(non_finite_rhs_error(name, self.t, &self.k[0]));
        }
        if let Some(h) = self.opt.fixed_step {
            self.h = h;
        } else if self.h == 0.0 {
            self.h = match self.opt.h_init {
                Some(h) => h.min(self.opt.h_max),
                None => {
                    let (y0, f0) = (self.y.clone(), self.k[0].clone());
                    initial_step(
                        sys,
                        &mut self.stats,
                        &self.opt,
                        self.t,
                        &y0,
                        &f0,
                        4.0,
                        t_out - self.t,
                        &mut self.y_stage,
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
                    name,
                    self.t,
                    self.h,
                    t_out,
                    self.opt.max_steps,
                ));
            }
            let remaining = t_out - self.t;
            let h_want = self.h.min(self.opt.h_max);
            // Land exactly on t_out; stretch by up to 10 % rather than leave
            // a sliver.
            let last = remaining <= 1.1 * h_want;
            let h = if last { remaining } else { h_want };
            let err = self.trial(sys, h)?;

            if let Some(_h_fixed) = self.opt.fixed_step {
                if !err.is_finite() {
                    return Err(Error::numerical(
                        self.stage_name(),
                        format!(
                            "at t = {}: fixed step h = {h:e} produced a non-finite state: the step is too large for the system's stability, or the solution blows up",
                            self.t
                        ),
                    ));
                }
            } else if err > 1.0 {
                self.stats.rejected_steps += 1;
                let fac = if err.is_finite() {
                    (SAFETY * err.powf(-ERR_EXPONENT)).max(FAC_MIN)
                } else {
                    0.1
                };
                self.h = h * fac;
                rejected_last = true;
                let floor = h_floor(&self.opt, self.t);
                if self.h < floor {
                    let cause = if err.is_finite() {
                        format!("error estimate {err:.3e} times the tolerance")
                    } else {
                        "non-finite trial state or derivative".to_string()
                    };
                    return Err(underflow_error(name, self.t, self.h, floor, &cause));
                }
                continue;
            }

            // Accept.
            self.stats.steps += 1;
            self.t = if last { t_out } else { self.t + h };
            std::mem::swap(&mut self.y, &mut self.y_new);
            if self.tab.fsal {
                let s = self.tab.c.len();
                self.k.swap(0, s - 1);
            } else {
                eval_rhs(sys, &mut self.stats, self.t, &self.y, &mut self.k[0])?;
            }
            if first_non_finite(&self.k[0]).is_some() {
                return Err(non_finite_rhs_error(name, self.t, &self.k[0]));
            }
            if self.opt.fixed_step.is_none() {
                let err = err.max(1e-10);
                let alpha = ERR_EXPONENT - 0.75 * BETA;
                let fac_max = if rejected_last { 1.0 } else { FAC_MAX };
                let fac =
                    (SAFETY * err.powf(-alpha) * self.err_prev.powf(BETA)).clamp(FAC_MIN, fac_max);
                let h_new = h * fac;
                // A step shortened to land on t_out says little about the
                // step size the solution allows.
                self.h = if last && h < h_want {
                    h_new.max(h_want)
                } else {
                    h_new
                };
                self.err_prev = err.max(1e-4);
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
