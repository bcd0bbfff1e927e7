//! Time integrators against closed forms and published reference values:
//! accuracy vs tolerance, fixed-step convergence order, stiff problems
//! (Robertson, Van der Pol mu = 1000, a contact-like spring-damper), failure
//! reports, events and determinism.

use nalgebra::{DMatrix, DVector};
use tkr::error::{Error, Result};
use tkr::solver::{
    Advance, Control, ExplicitRk, OdeSystem, RkMethod, Solver, SolverKind, SolverOptions, TrBdf2,
};

/// A system from a closure (finite-difference Jacobian).
struct Sys<F: FnMut(f64, &DVector<f64>, &mut DVector<f64>)> {
    dim: usize,
    f: F,
}

impl<F: FnMut(f64, &DVector<f64>, &mut DVector<f64>)> OdeSystem for Sys<F> {
    fn dim(&self) -> usize {
        self.dim
    }
    fn rhs(&mut self, t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()> {
        (self.f)(t, y, dy);
        Ok(())
    }
}

fn sys<F: FnMut(f64, &DVector<f64>, &mut DVector<f64>)>(dim: usize, f: F) -> Sys<F> {
    Sys { dim, f }
}

fn build(kind: SolverKind, dim: usize, opt: SolverOptions) -> Box<dyn Solver> {
    kind.build(dim, opt).unwrap()
}

/// Integrates with samples every `dt` up to `t_end`, calling `check(t, y)`
/// at each sample; returns the solver.
fn run(
    kind: SolverKind,
    opt: SolverOptions,
    s: &mut dyn OdeSystem,
    y0: &[f64],
    dt: f64,
    t_end: f64,
    mut check: impl FnMut(f64, &DVector<f64>),
) -> Box<dyn Solver> {
    let mut solver = build(kind, y0.len(), opt);
    solver
        .set_state(0.0, &DVector::from_column_slice(y0))
        .unwrap();
    let n = (t_end / dt).round() as usize;
    for i in 1..=n {
        let t_out = i as f64 * dt;
        let r = solver.advance_to(s, t_out).unwrap();
        assert_eq!(r, Advance::Reached);
        assert_eq!(
            solver.t(),
            t_out,
            "{}: lands exactly on t_out",
            solver.name()
        );
        check(t_out, solver.y());
    }
    solver
}

/// The time named in a solver error ("at t = <value>:").
fn error_time(e: &Error) -> f64 {
    let msg = e.to_string();
    let i = msg
        .find("at t = ")
        .unwrap_or_else(|| panic!("no time in: {msg}"))
        + 7;
    let rest = &msg[i..];
    let j = rest.find(':').unwrap();
    rest[..j]
        .parse()
        .unwrap_or_else(|_| panic!("bad time in: {msg}"))
}

#[test]
fn decay_and_oscillator_error_scales_with_tolerance() {
    for kind in SolverKind::ALL {
        let mut errs = Vec::new();
        for rtol in [1e-4, 1e-6, 1e-8] {
            let opt = SolverOptions::with_tolerances(rtol, rtol * 1e-3);
            // y1' = -y1 (decay), y2'' = -y2 written as (y2, y3).
            let mut s = sys(3, |_, y, dy| {
                dy[0] = -y[0];
                dy[1] = y[2];
                dy[2] = -y[1];
            });
            let mut err: f64 = 0.0;
            run(kind, opt, &mut s, &[1.0, 0.0, 1.0], 0.5, 10.0, |t, y| {
                err = err
                    .max((y[0] - (-t).exp()).abs())
                    .max((y[1] - t.sin()).abs())
                    .max((y[2] - t.cos()).abs());
            });
            // Global error over 10 time units stays within a multiple of the
            // tolerance: per-step control, so the multiple grows with the
            // step count, largest for the second-order TR-BDF2.
            let factor = if kind == SolverKind::TrBdf2 {
                2000.0
            } else {
                200.0
            };
            assert!(
                err < factor * rtol,
                "{}: rtol {rtol}: max error {err:e}",
                kind.name()
            );
            errs.push(err);
        }
        assert!(
            errs[1] < errs[0] / 10.0 && errs[2] < errs[1] / 10.0,
            "{}: error must fall with the tolerance: {errs:?}",
            kind.name()
        );
    }
}

#[test]
fn fixed_step_convergence_order() {
    // y1' = y1 (1 - y1) (logistic), y2' = y2 cos t: nonlinear and
    // non-autonomous, closed forms 1 / (1 + 9 e^-t) and exp(sin t).
    let exact = |t: f64| [1.0 / (1.0 + 9.0 * (-t).exp()), t.sin().exp()];
    let cases: [(SolverKind, f64, [f64; 3]); 3] = [
        (SolverKind::Dopri5, 5.0, [0.2, 0.1, 0.05]),
        (SolverKind::Merson, 4.0, [0.2, 0.1, 0.05]),
        (SolverKind::TrBdf2, 2.0, [0.1, 0.05, 0.025]),
    ];
    for (kind, p, hs) in cases {
        let mut errs = Vec::new();
        for h in hs {
            let opt = SolverOptions {
                fixed_step: Some(h),
                ..SolverOptions::with_tolerances(1e-12, 1e-14)
            };
            let mut s = sys(2, |t, y, dy| {
                dy[0] = y[0] * (1.0 - y[0]);
                dy[1] = y[1] * t.cos();
            });
            let mut solver = build(kind, 2, opt);
            solver
                .set_state(0.0, &DVector::from_column_slice(&[0.1, 1.0]))
                .unwrap();
            solver.advance_to(&mut s, 2.0).unwrap();
            let e = exact(2.0);
            let y = solver.y();
            errs.push((y[0] - e[0]).abs().max((y[1] - e[1]).abs()));
            if kind != SolverKind::TrBdf2 {
                // (TR-BDF2 may retry a step once to refresh its Jacobian.)
                assert_eq!(solver.stats().rejected_steps, 0);
            }
        }
        for w in errs.windows(2) {
            let observed = (w[0] / w[1]).log2();
            assert!(
                (observed - p).abs() < 0.35,
                "{}: observed order {observed:.2}, expected {p} (errors {errs:?})",
                kind.name()
            );
        }
    }
}

fn robertson() -> Sys<impl FnMut(f64, &DVector<f64>, &mut DVector<f64>)> {
    sys(3, |_, y, dy| {
        dy[0] = -0.04 * y[0] + 1e4 * y[1] * y[2];
        dy[2] = 3e7 * y[1] * y[1];
        dy[1] = -dy[0] - dy[2];
    })
}

#[test]
fn robertson_matches_reference_and_implicit_is_far_cheaper() {
    // Reference at t = 40 (Robertson 1966; Hairer & Wanner, Solving ODE II, IV.1).
    let reference = [0.7158, 9.185e-6, 0.2842];
    let opt = SolverOptions::with_tolerances(1e-6, 1e-10);
    let mut steps = Vec::new();
    for kind in [SolverKind::TrBdf2, SolverKind::Dopri5] {
        let mut s = robertson();
        let mut solver = build(kind, 3, opt.clone());
        solver
            .set_state(0.0, &DVector::from_column_slice(&[1.0, 0.0, 0.0]))
            .unwrap();
        assert_eq!(solver.advance_to(&mut s, 40.0).unwrap(), Advance::Reached);
        let y = solver.y();
        assert!(
            (y[0] - reference[0]).abs() < 1e-4,
            "{}: y1 = {}",
            kind.name(),
            y[0]
        );
        assert!(
            (y[1] - reference[1]).abs() < 1e-9,
            "{}: y2 = {:e}",
            kind.name(),
            y[1]
        );
        assert!(
            (y[2] - reference[2]).abs() < 1e-4,
            "{}: y3 = {}",
            kind.name(),
            y[2]
        );
        assert!((y.sum() - 1.0).abs() < 1e-8, "mass conservation");
        eprintln!("robertson {}: {}", kind.name(), solver.stats());
        if kind == SolverKind::TrBdf2 {
            assert!(
                solver.stats().fd_jacobians > 0,
                "no analytic Jacobian: finite differences"
            );
        }
        steps.push(solver.stats().steps + solver.stats().rejected_steps);
    }
    assert!(
        steps[1] > 50 * steps[0],
        "implicit {} steps vs explicit {}: expected a ratio > 50",
        steps[0],
        steps[1]
    );
}

#[test]
fn van_der_pol_mu_1000_period() {
    // y1' = y2, y2' = mu (1 - y1^2) y2 - y1. Relaxation period
    // T = (3 - 2 ln 2) mu + 3 a mu^(-1/3), a = 2.338 (first zero of Ai(-x))
    // (Grasman, Asymptotic Methods for Relaxation Oscillations, 1987).
    let mu = 1000.0;
    let period = (3.0 - 2.0 * 2f64.ln()) * mu + 3.0 * 2.338 * mu.powf(-1.0 / 3.0);
    let mut s = sys(2, move |_, y, dy| {
        dy[0] = y[1];
        dy[1] = mu * (1.0 - y[0] * y[0]) * y[1] - y[0];
    });
    let opt = SolverOptions::with_tolerances(1e-6, 1e-6);
    let mut crossings = Vec::new();
    let mut prev = (0.0, 2.0);
    let solver = run(
        SolverKind::TrBdf2,
        opt,
        &mut s,
        &[2.0, 0.0],
        1.0,
        2600.0,
        |t, y| {
            assert!(
                y[0].abs() < 2.1,
                "bounded limit cycle: y1 = {} at t = {t}",
                y[0]
            );
            if prev.1 > 0.0 && y[0] <= 0.0 {
                crossings.push(prev.0 + (t - prev.0) * prev.1 / (prev.1 - y[0]));
            }
            prev = (t, y[0]);
        },
    );
    eprintln!("van der pol: {}; crossings {crossings:?}", solver.stats());
    assert_eq!(
        crossings.len(),
        2,
        "two downward zero crossings in [0, 2600]"
    );
    let measured = crossings[1] - crossings[0];
    assert!(
        (measured - period).abs() < 0.01 * period,
        "period {measured} vs asymptotic {period}"
    );
    assert!(solver.stats().steps < 20_000, "{}", solver.stats());
}

/// A 0.2 kg body on a contact spring k = 4e5 N/m with damping 200 N s/m
/// under a preload and a slow sinusoidal load; state (x, v).
struct SpringDamper {
    analytic_jacobian: bool,
}

const M: f64 = 0.2;
const K: f64 = 4e5;
const C: f64 = 200.0;
const F_PRE: f64 = 700.0;
const F_AMP: f64 = 100.0;
const OMEGA: f64 = 2.0 * std::f64::consts::PI * 0.125;

impl SpringDamper {
    /// Closed-form steady state (x, v): static preload plus the forced
    /// response `X sin(w t - phi)`.
    fn exact(t: f64) -> (f64, f64) {
        let re = K - M * OMEGA * OMEGA;
        let im = C * OMEGA;
        let amp = F_AMP / (re * re + im * im).sqrt();
        let phi = im.atan2(re);
        (
            F_PRE / K + amp * (OMEGA * t - phi).sin(),
            amp * OMEGA * (OMEGA * t - phi).cos(),
        )
    }
}

impl OdeSystem for SpringDamper {
    fn dim(&self) -> usize {
        2
    }
    fn rhs(&mut self, t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()> {
        dy[0] = y[1];
        dy[1] = (F_PRE + F_AMP * (OMEGA * t).sin() - K * y[0] - C * y[1]) / M;
        Ok(())
    }
    fn jacobian(&mut self, _t: f64, _y: &DVector<f64>, jac: &mut DMatrix<f64>) -> Result<bool> {
        if !self.analytic_jacobian {
            return Ok(false);
        }
        jac[(0, 0)] = 0.0;
        jac[(0, 1)] = 1.0;
        jac[(1, 0)] = -K / M;
        jac[(1, 1)] = -C / M;
        Ok(true)
    }
}

fn spring_damper_run(kind: SolverKind, analytic: bool) -> Box<dyn Solver> {
    let opt = SolverOptions::with_tolerances(1e-4, 1e-8);
    let (x0, v0) = SpringDamper::exact(0.0);
    let amp = F_AMP / K;
    let mut s = SpringDamper {
        analytic_jacobian: analytic,
    };
    run(kind, opt, &mut s, &[x0, v0], 0.1, 8.0, |t, y| {
        let (x, _) = SpringDamper::exact(t);
        assert!(
            (y[0] - x).abs() < 0.01 * amp,
            "{}: x({t}) = {} vs {x}",
            kind.name(),
            y[0]
        );
    })
}

#[test]
fn stiff_spring_damper_implicit_takes_far_fewer_steps() {
    let implicit = spring_damper_run(SolverKind::TrBdf2, true);
    let implicit_fd = spring_damper_run(SolverKind::TrBdf2, false);
    let explicit = spring_damper_run(SolverKind::Dopri5, false);
    let merson = spring_damper_run(SolverKind::Merson, false);
    for s in [&implicit, &implicit_fd, &explicit, &merson] {
        eprintln!("spring-damper {}: {}", s.name(), s.stats());
    }
    let (si, se) = (implicit.stats(), explicit.stats());
    assert_eq!(si.fd_jacobians, 0, "analytic Jacobian used");
    assert!(implicit_fd.stats().fd_jacobians > 0);
    // A linear system: the Jacobian is computed once and kept.
    assert!(si.jacobian_evals <= 3, "{si}");
    assert!(si.lu_decompositions <= si.steps + si.rejected_steps, "{si}");
    assert!(
        se.steps + se.rejected_steps > 10 * (si.steps + si.rejected_steps),
        "explicit {se} vs implicit {si}"
    );
}

#[test]
fn non_finite_rhs_is_an_error_naming_the_time_never_nan() {
    for kind in SolverKind::ALL {
        // A model that produces NaN beyond t = 0.5.
        let mut s = sys(1, |t, y, dy| dy[0] = if t > 0.5 { f64::NAN } else { -y[0] });
        let mut solver = build(kind, 1, SolverOptions::default());
        solver
            .set_state(0.0, &DVector::from_element(1, 1.0))
            .unwrap();
        let e = solver.advance_to(&mut s, 1.0).unwrap_err();
        let t = error_time(&e);
        assert!((0.49..=0.5).contains(&t), "{}: {e}", kind.name());
        assert!(e.to_string().contains("h = "), "{e}");
        assert!(solver.y()[0].is_finite() && solver.t() <= 0.5);

        // NaN at the initial state: reported at once.
        let mut s = sys(1, |_, _, dy| dy[0] = f64::NAN);
        let mut solver = build(kind, 1, SolverOptions::default());
        solver
            .set_state(0.0, &DVector::from_element(1, 1.0))
            .unwrap();
        let e = solver.advance_to(&mut s, 1.0).unwrap_err().to_string();
        assert!(e.contains("at t = 0") && e.contains("non-finite"), "{e}");
    }
}

#[test]
fn blow_up_is_an_error_near_the_singularity() {
    for kind in SolverKind::ALL {
        // y' = y^2, y(0) = 1: y = 1 / (1 - t) blows up at t = 1.
        let mut s = sys(1, |_, y, dy| dy[0] = y[0] * y[0]);
        let mut solver = build(kind, 1, SolverOptions::default());
        solver
            .set_state(0.0, &DVector::from_element(1, 1.0))
            .unwrap();
        let e = solver.advance_to(&mut s, 2.0).unwrap_err();
        let t = error_time(&e);
        assert!((0.99..1.001).contains(&t), "{}: {e}", kind.name());
        assert!(solver.y()[0].is_finite());
    }
}

#[test]
fn max_steps_exceeded_is_an_error() {
    for kind in SolverKind::ALL {
        let opt = SolverOptions {
            max_steps: 20,
            ..SolverOptions::with_tolerances(1e-10, 1e-12)
        };
        let mut s = sys(2, |_, y, dy| {
            dy[0] = y[1];
            dy[1] = -y[0];
        });
        let mut solver = build(kind, 2, opt);
        solver
            .set_state(0.0, &DVector::from_column_slice(&[0.0, 1.0]))
            .unwrap();
        let e = solver.advance_to(&mut s, 100.0).unwrap_err().to_string();
        assert!(e.contains("max_steps = 20") && e.contains("at t = "), "{e}");
    }
}

#[test]
fn event_stops_cleanly_at_an_accepted_step() {
    struct Decay;
    impl OdeSystem for Decay {
        fn dim(&self) -> usize {
            1
        }
        fn rhs(&mut self, _: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()> {
            dy[0] = -y[0];
            Ok(())
        }
        fn accepted_step(&mut self, _: f64, y: &DVector<f64>) -> Result<Control> {
            Ok(if y[0] < 0.5 {
                Control::Stop {
                    reason: "dislocation".into(),
                }
            } else {
                Control::Continue
            })
        }
    }
    for kind in SolverKind::ALL {
        let opt = SolverOptions {
            h_max: 0.01,
            ..SolverOptions::default()
        };
        let mut solver = build(kind, 1, opt);
        solver
            .set_state(0.0, &DVector::from_element(1, 1.0))
            .unwrap();
        match solver.advance_to(&mut Decay, 5.0).unwrap() {
            Advance::Stopped { t, reason } => {
                assert_eq!(reason, "dislocation");
                assert_eq!(t, solver.t());
                assert!(
                    t > 2f64.ln() && t < 2f64.ln() + 0.011,
                    "{}: t = {t}",
                    kind.name()
                );
                assert!((solver.y()[0] - (-t).exp()).abs() < 1e-5);
            }
            r => panic!("{}: expected a stop, got {r:?}", kind.name()),
        }
    }
}

#[test]
fn two_runs_are_bit_identical() {
    for kind in SolverKind::ALL {
        let go = || {
            let mut s = robertson();
            let opt = SolverOptions::with_tolerances(1e-5, 1e-10);
            let mut out = Vec::new();
            let solver = run(kind, opt, &mut s, &[1.0, 0.0, 0.0], 0.25, 2.0, |_, y| {
                out.extend(y.iter().map(|v| v.to_bits()));
            });
            (out, solver.stats().clone())
        };
        assert_eq!(go(), go(), "{}", kind.name());
    }
}

#[test]
fn options_and_state_are_validated() {
    let bad = [
        SolverOptions::with_tolerances(-1.0, 1e-9),
        SolverOptions::with_tolerances(1e-6, f64::NAN),
        SolverOptions {
            max_steps: 0,
            ..Default::default()
        },
        SolverOptions {
            h_min: 1.0,
            h_max: 0.5,
            ..Default::default()
        },
        SolverOptions {
            fixed_step: Some(0.0),
            ..Default::default()
        },
    ];
    for opt in bad {
        assert!(
            matches!(TrBdf2::new(1, opt.clone()), Err(Error::Parameter { .. })),
            "{opt:?}"
        );
        assert!(ExplicitRk::new(RkMethod::Dopri5, 1, opt).is_err());
    }
    let mut solver = build(SolverKind::Dopri5, 2, SolverOptions::default());
    assert!(solver
        .set_state(0.0, &DVector::from_column_slice(&[1.0, f64::NAN]))
        .is_err());
    assert!(solver
        .set_state(0.0, &DVector::from_element(3, 1.0))
        .is_err());
    solver
        .set_state(1.0, &DVector::from_element(2, 1.0))
        .unwrap();
    let mut s = sys(2, |_, _, dy| dy.fill(0.0));
    assert!(
        solver.advance_to(&mut s, 0.5).is_err(),
        "cannot go backwards"
    );
    assert_eq!(SolverKind::from_name("trbdf2").unwrap(), SolverKind::TrBdf2);
    assert!(SolverKind::from_name("rk45").is_err());
}

#[test]
fn h_max_is_honoured() {
    let opt = SolverOptions {
        h_max: 0.01,
        ..SolverOptions::default()
    };
    for kind in SolverKind::ALL {
        let mut s = sys(1, |_, _, dy| dy[0] = 1.0);
        let solver = run(kind, opt.clone(), &mut s, &[0.0], 1.0, 1.0, |_, y| {
            assert!((y[0] - 1.0).abs() < 1e-12)
        });
        assert!(
            solver.stats().steps >= 90,
            "{}: {}",
            kind.name(),
            solver.stats()
        );
    }
}

/// The contact-like spring-damper of [`SpringDamper`] with small force jumps
/// (a square wave, as springs of the elastic foundation engage and leave),
/// declaring its state as `(x, v)`: `velocities_from` = 1 when `declare`.
struct KickedSpring {
    declare: bool,
}

const KICK: f64 = 0.5;

impl KickedSpring {
    fn force(t: f64) -> f64 {
        // 0.5 N jumps every 0.05 s.
        if ((t / 0.05).floor() as i64) % 2 == 0 {
            0.0
        } else {
            KICK
        }
    }
}

impl OdeSystem for KickedSpring {
    fn dim(&self) -> usize {
        2
    }
    fn rhs(&mut self, t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()> {
        dy[0] = y[1];
        dy[1] = (F_PRE + F_AMP * (OMEGA * t).sin() + Self::force(t) - K * y[0] - C * y[1]) / M;
        Ok(())
    }
    fn velocities_from(&self) -> Option<usize> {
        self.declare.then_some(1)
    }
}

fn kicked_run(kind: SolverKind, declare: bool, velocity_atol: Option<f64>) -> (Vec<f64>, u64) {
    let opt = SolverOptions {
        velocity_atol,
        ..SolverOptions::with_tolerances(1e-4, 1e-8)
    };
    let (x0, v0) = SpringDamper::exact(0.0);
    let mut xs = Vec::new();
    let solver = run(
        kind,
        opt,
        &mut KickedSpring { declare },
        &[x0, v0],
        0.04,
        2.0,
        |_, y| xs.push(y[0]),
    );
    let work = solver.stats().rhs_evals;
    (xs, work)
}

#[test]
fn velocity_atol_weighs_only_the_declared_velocities() {
    for kind in [SolverKind::TrBdf2, SolverKind::Dopri5] {
        let name = kind.name();
        // Same tolerance for both halves: bit for bit the plain run.
        let (base, base_work) = kicked_run(kind, true, None);
        assert_eq!(
            kicked_run(kind, true, Some(1e-8)),
            (base.clone(), base_work)
        );
        // Undeclared velocities: the option does nothing.
        assert_eq!(
            kicked_run(kind, false, Some(1e-3)),
            (base.clone(), base_work)
        );
        // Declared and loosened: less work (measured 0.58x trbdf2, 0.69x dopri5),
        // positions as accurate. The
        // kicks move x by KICK / K = 1.25 um; the answers must agree far
        // better than that.
        let (loose, loose_work) = kicked_run(kind, true, Some(1e-8 / 0.04));
        eprintln!("{name}: {loose_work} rhs with velocity_atol, {base_work} without");
        assert!(
            loose_work * 4 < base_work * 3,
            "{name}: {loose_work} rhs with velocity_atol vs {base_work} without"
        );
        let dx = base
            .iter()
            .zip(&loose)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(dx < 0.01 * KICK / K, "{name}: positions differ by {dx:e} m");
    }
    let bad = SolverOptions {
        velocity_atol: Some(-1.0),
        ..Default::default()
    };
    match TrBdf2::new(2, bad) {
        Err(e) => assert!(e.to_string().contains("velocity_atol"), "{e}"),
        Ok(_) => panic!("a negative velocity_atol must be refused"),
    }
}

/// y' = -y, whose model rejects (a non-finite right-hand side, as the rig's
/// massless patella does where it finds no equilibrium) every state above
/// the last accepted one. The finite-difference Jacobian is taken at the
/// accepted state, so its forward difference always lands in the rejected
/// region: it must fall back to the backward difference, and the solution
/// must still match e^-t.
struct RejectsAbove {
    last: f64,
    rejected: usize,
}

impl OdeSystem for RejectsAbove {
    fn dim(&self) -> usize {
        1
    }
    fn rhs(&mut self, _t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()> {
        if y[0] > self.last {
            self.rejected += 1;
            dy[0] = f64::NAN;
        } else {
            dy[0] = -y[0];
        }
        Ok(())
    }
    fn accepted_step(&mut self, _t: f64, y: &DVector<f64>) -> Result<Control> {
        self.last = y[0];
        Ok(Control::Continue)
    }
}

#[test]
fn fd_jacobian_falls_back_to_the_backward_difference_where_the_model_rejects_the_forward_state() {
    let mut s = RejectsAbove {
        last: 1.0,
        rejected: 0,
    };
    let opt = SolverOptions::with_tolerances(1e-6, 1e-9);
    let solver = run(SolverKind::TrBdf2, opt, &mut s, &[1.0], 0.1, 2.0, |t, y| {
        assert!(
            (y[0] - (-t).exp()).abs() < 1e-5,
            "t = {t}: {} against {}",
            y[0],
            (-t).exp()
        );
    });
    assert!(solver.stats().fd_jacobians > 0);
    assert!(
        s.rejected > 0,
        "the forward differences met the rejected region"
    );
}

/// A model that rejects every state but the one it last accepted: no
/// finite-difference column exists at the start, forward or backward. The
/// solver must stop with an error that says so (the component and that
/// the model rejects both sides), not report a non-finite stiffness.
struct RejectsAllButLast {
    last: f64,
}

impl OdeSystem for RejectsAllButLast {
    fn dim(&self) -> usize {
        1
    }
    fn rhs(&mut self, _t: f64, y: &DVector<f64>, dy: &mut DVector<f64>) -> Result<()> {
        dy[0] = if y[0] == self.last { -y[0] } else { f64::NAN };
        Ok(())
    }
    fn accepted_step(&mut self, _t: f64, y: &DVector<f64>) -> Result<Control> {
        self.last = y[0];
        Ok(Control::Continue)
    }
}

#[test]
fn fd_jacobian_rejected_on_both_sides_is_an_error_naming_the_component() {
    let mut s = RejectsAllButLast { last: 1.0 };
    let mut solver = build(
        SolverKind::TrBdf2,
        1,
        SolverOptions::with_tolerances(1e-6, 1e-9),
    );
    solver
        .set_state(0.0, &DVector::from_column_slice(&[1.0]))
        .unwrap();
    let e = solver
        .advance_to(&mut s, 0.1)
        .expect_err("no step can be taken")
        .to_string();
    assert!(
        e.contains("trbdf2") && e.contains("component 0") && e.contains("rejects"),
        "{e}"
    );
}
