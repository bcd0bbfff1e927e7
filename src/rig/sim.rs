//! One rig simulation: the loads (body weight, tendons, hamstring cables,
//! the PCL rope of a CR rig, contact, gravity), the ankle loop closure and the quasi-static
//! equilibrium solve, and the measurements of a solved pose (Grood-Suntay
//! knee angles, patellar kinematics, contact forces, patellar height).
//!
//! Equilibrium (docs/rig.md "What is solved"). With `R(q, T, lambda) = tau -
//! b(q)` the generalised-force residual (`tau` the applied loads, `b` the
//! gravity part of the bias forces, velocities zero) on every coordinate
//! except the locked hip rotation, and `C(q) = p_ankle(q) - ankle` the loop
//! closure, the solver finds
//!
//! ```text
//! R(q, T, lambda) = tau_loads(q, T) + G(q)^T lambda - b(q) = 0,   C(q) = 0
//! ```
//!
//! with `G` the Jacobian of the tibia's ankle point and `lambda` the force of
//! the ground on the tibia at the ankle (its multiplier). The unknowns are the
//! free coordinates, `lambda` and, when the knee flexion is prescribed, the
//! quadriceps tension `T` (the square system: flexion row balanced by `T`).
//! Newton's matrix is the analytic contact stiffness `-J_rel^T K J_rel` of
//! both contact pairs (as the test frame, `testframe::sim`) plus central
//! differences of everything else with the contact wrenches frozen (tendons,
//! cables, gravity, body weight, the ankle multiplier and the geometric
//! terms `dJ^T/dq W` of the contact wrenches), which are cheap: no contact
//! evaluation.

use nalgebra::{DMatrix, DVector, Matrix6xX};

use crate::contact::{ContactResult, SearchMode, SearchState};
use crate::error::{Error, Result};
use crate::ligament::{Element, ForceLaw};
use crate::math::{Pose, Pt3, Vec3, Velocity, Wrench};
use crate::multibody::{
    bias_forces, body_jacobian, fwd_position, fwd_velocity, generalised_force_of_wrench, BodyId,
    MultibodyData,
};
use crate::rig::model::RigModel;

/// Stretch of the patellar tendon in the initial guess, m (0.3 mm: about
/// 100 N of the doubled webbing), so that the tendon holds the patella from
/// the first iteration.
const PT_PRESTRETCH: f64 = 3e-4;

/// Newton iterations of [`RigSim::solve`] before it gives up.
const MAX_ITER: usize = 300;

/// Newton iterations without halving the merit after which
/// [`RigSim::solve`] gives up (a stalled solve; measured on the
/// patellar-height study: solves that converge halve it at least every
/// 72 iterations but two near full extension, while most failing ones never
/// halve it in 300; docs/benchmarks.md "Knee rig").
const STALL_ITER: usize = 100;

/// Work counters of the rig's quasi-static solves, kept by the rig model
/// they ran on (`RigModel::work`; relaxed atomics, as runs on one model may
/// share it across threads: diagnostics for benches, never read by the
/// engine; totals do not depend on the thread count, as every run is
/// deterministic).
pub mod work {
    use std::sync::atomic::{AtomicU64, Ordering};

    /// A snapshot of the counters (differences of two give the work in
    /// between).
    #[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
    pub struct SolveWork {
        /// Calls of `RigSim::solve` and how many of them failed.
        pub solves: u64,
        pub failed_solves: u64,
        /// Newton iterations (matrix builds) of all solves, of the failed
        /// ones, and those whose matrix was a full central difference.
        pub iterations: u64,
        pub failed_iterations: u64,
        pub full_fd_iterations: u64,
        /// Contact-pair evaluations (tibiofemoral and patellofemoral).
        pub tf_evals: u64,
        pub pf_evals: u64,
    }

    impl SolveWork {
        fn zip(&self, o: &SolveWork, f: impl Fn(u64, u64) -> u64) -> SolveWork {
            SolveWork {
                solves: f(self.solves, o.solves),
                failed_solves: f(self.failed_solves, o.failed_solves),
                iterations: f(self.iterations, o.iterations),
                failed_iterations: f(self.failed_iterations, o.failed_iterations),
                full_fd_iterations: f(self.full_fd_iterations, o.full_fd_iterations),
                tf_evals: f(self.tf_evals, o.tf_evals),
                pf_evals: f(self.pf_evals, o.pf_evals),
            }
        }
        /// `self - earlier`, counter by counter.
        pub fn since(&self, earlier: &SolveWork) -> SolveWork {
            self.zip(earlier, |a, b| a - b)
        }
        /// `self + other`, counter by counter.
        pub fn plus(&self, other: &SolveWork) -> SolveWork {
            self.zip(other, |a, b| a + b)
        }
    }

    /// The counters of one rig model.
    #[derive(Debug, Default)]
    pub struct WorkCounters {
        pub(crate) solves: AtomicU64,
        pub(crate) failed_solves: AtomicU64,
        pub(crate) iterations: AtomicU64,
        pub(crate) failed_iterations: AtomicU64,
        pub(crate) full_fd_iterations: AtomicU64,
        pub(crate) tf_evals: AtomicU64,
        pub(crate) pf_evals: AtomicU64,
    }

    pub(crate) fn add(c: &AtomicU64, n: u64) {
        c.fetch_add(n, Ordering::Relaxed);
    }

    impl WorkCounters {
        /// The counters now.
        pub fn now(&self) -> SolveWork {
            let g = |c: &AtomicU64| c.load(Ordering::Relaxed);
            SolveWork {
                solves: g(&self.solves),
                failed_solves: g(&self.failed_solves),
                iterations: g(&self.iterations),
                failed_iterations: g(&self.failed_iterations),
                full_fd_iterations: g(&self.full_fd_iterations),
                tf_evals: g(&self.tf_evals),
                pf_evals: g(&self.pf_evals),
            }
        }
    }
}

/// How the knee is driven in a quasi-static solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Drive {
    /// Knee flexion (Grood-Suntay, rad) prescribed; the quadriceps tension
    /// that holds the pose is solved for.
    Flexion(f64),
    /// Quadriceps tension prescribed (N, >= 0); the knee flexion is solved.
    Force(f64),
    /// Quadriceps line's unstretched length prescribed (m; the actuator
    /// position: shorter = pulled in); tension `k max(0, l - l_u)`; the knee
    /// flexion is solved.
    Excursion(f64),
    /// Knee flexion (rad) held by the fixture and the quadriceps at a set
    /// tension (N): the set-up pose of the patellar-height measurement
    /// (the flexion moment is taken by the fixture, not balanced).
    Fixture { flexion: f64, tension: f64 },
}

/// Patellar-tendon, tubercle and PCL-rope set-up of one run (MODEL_SPEC
/// 4.1, 5).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TendonSetup {
    /// Slack length of the patellar tendon webbing, m.
    pub tendon_length: f64,
    /// Joint-line elevation, m: the tubercle moved distally by this much
    /// relative to the joint line (pseudo patella baja).
    pub joint_line_elevation: f64,
    /// Extra SI shift of the tubercle (tibia frame, m; + proximal), e.g. from
    /// a patellar-height calibration.
    pub tubercle_shift: f64,
    /// Slack length of the PCL rope (m) on a rig with one (CR); `None`:
    /// the rope pulls with its constant pretension (the tensioning pose,
    /// `rig::squat::tension_pcl`). Ignored on a rig without a rope.
    pub pcl_slack: Option<f64>,
}

impl TendonSetup {
    /// The rig file's own set-up: its patellar tendon, the joint line and
    /// tubercle where the file puts them, the rope (if any) at its
    /// pretension.
    pub fn of_rig(model: &RigModel) -> TendonSetup {
        TendonSetup {
            tendon_length: model.tendon_length,
            joint_line_elevation: 0.0,
            tubercle_shift: 0.0,
            pcl_slack: None,
        }
    }
}

/// Loads of one run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigLoads {
    /// Weights above the hip minus the counterweight, kg (may be 0).
    pub body_mass: f64,
    /// Hamstring weight, kg, shared by the two cables (0: no hamstrings).
    pub hamstring_mass: f64,
}

/// A solved pose, measured (SI units; angles in rad).
#[derive(Clone, Debug, PartialEq)]
pub struct RigSample {
    /// Grood-Suntay angles of the tibia relative to the femur: flexion,
    /// adduction (varus +), internal rotation (+).
    pub knee_flexion: f64,
    pub knee_adduction: f64,
    pub knee_internal: f64,
    /// Translation of the tibia's flexion-axis point along the femoral X
    /// (anterior), Y (superior), Z (lateral) axes from the neutral seat, m.
    pub tf_translation: [f64; 3],
    /// Hip centre height above the ankle centre, m.
    pub hip_height: f64,
    pub hip_flexion: f64,
    pub hip_adduction: f64,
    /// Quadriceps tension (N), path length mount-patella (m) and
    /// unstretched length `l - T/k` (m, the actuator's position).
    pub quadriceps_tension: f64,
    pub quadriceps_length: f64,
    pub quadriceps_unstretched: f64,
    pub patellar_tendon_tension: f64,
    pub patellar_tendon_length: f64,
    /// PCL rope tension (N) and length between its attachments (m); both 0
    /// on a rig without a rope.
    pub pcl_tension: f64,
    pub pcl_length: f64,
    /// Patellar button origin in the femoral frame (AP, SI, ML), m.
    pub patella_position: [f64; 3],
    /// Patellar Cardan angles relative to the femur: flexion (about femoral
    /// -Z, like knee flexion), spin (about the floating AP axis, right-handed
    /// about +X), tilt (about the patellar SI axis, right-handed about +Y).
    pub patella_flexion: f64,
    pub patella_spin: f64,
    pub patella_tilt: f64,
    /// Contact force on the tibia (insert) and on the patella, world, N.
    pub tf_force: [f64; 3],
    pub pf_force: [f64; 3],
    pub tf_engaged: usize,
    pub pf_engaged: usize,
    /// Force of the ground on the tibia at the ankle, world, N.
    pub ankle_force: [f64; 3],
    /// Patellar height (MODEL_SPEC 4), m.
    pub patellar_height: f64,
    /// Articular load on the femoral component (TF + PF contact on the
    /// femur), femoral frame, moment about the femoral origin: what the
    /// bone-implant interface carries (`crate::micromotion`). N, N m.
    pub femoral_load: Wrench,
    /// All coordinates (model order).
    pub q: Vec<f64>,
}

impl RigSample {
    pub fn tf_force_magnitude(&self) -> f64 {
        Vec3::from(self.tf_force).norm()
    }
    pub fn pf_force_magnitude(&self) -> f64 {
        Vec3::from(self.pf_force).norm()
    }
}

/// A solver state of a [`RigSim`]: coordinates, quadriceps tension (N) and
/// ankle force (world, N).
#[derive(Clone, Debug, PartialEq)]
pub struct RigState {
    pub q: DVector<f64>,
    pub quad_tension: f64,
    pub ankle_force: Vec3,
}

/// A rig simulation; create with [`RigSim::new`], place it with
/// [`RigSim::set_guess`], then [`RigSim::solve`] and [`RigSim::sample`].
pub struct RigSim<'m> {
    pub model: &'m RigModel,
    pub data: MultibodyData,
    pub tf: ContactResult,
    pub pf: ContactResult,
    tf_state: SearchState,
    pf_state: SearchState,
    /// Patellar tendon (body A = patella, body B = tibia).
    pub tendon: Element,
    /// Tubercle in the tibia frame, m.
    pub tubercle: Pt3,
    /// Body weight on the pelvis slider, N.
    pub body_weight: f64,
    /// Tension of each hamstring cable, N.
    pub hamstring_tension: f64,
    /// Quadriceps tension of the last evaluation, N.
    pub quad_tension: f64,
    /// PCL rope slack length (m; `None`: constant pretension) and its
    /// tension at the last evaluation (N).
    pub pcl_slack: Option<f64>,
    pub pcl_tension: f64,
    /// Fraction of the rope's tension applied (1; less while the rope is
    /// brought in gradually at an initial guess, `rig::squat`).
    pub pcl_scale: f64,
    /// Ankle force (ground on tibia, world), N.
    pub ankle_force: Vec3,
    drive: Drive,
    /// Contacts evaluated with the bodies' velocities (their Kelvin-Voigt
    /// damping acts): the dynamic rig (`rig::dynamic`); false for the
    /// quasi-static solves, whose bodies are at rest.
    pub(crate) dynamic: bool,
    pub(crate) tau: DVector<f64>,
    jac: Matrix6xX<f64>,
    jb: Matrix6xX<f64>,
    /// Coordinates whose residual is solved (all but the locked hip
    /// rotation).
    rows: Vec<usize>,
}

/// The tubercle (tibia frame) and patellar tendon of a set-up, checked.
fn tendon_for(model: &RigModel, setup: &TendonSetup) -> Result<(Pt3, Element)> {
    let ctx = "knee rig";
    if !setup.tubercle_shift.is_finite() {
        return Err(Error::parameter(
            ctx,
            "tubercle_shift",
            setup.tubercle_shift,
            "a finite shift (m)",
        ));
    }
    let tubercle = Pt3::new(
        model.tubercle_ap,
        model.tubercle_si - setup.joint_line_elevation + setup.tubercle_shift,
        0.0,
    );
    if tubercle.y >= -0.005 {
        return Err(Error::parameter(
            ctx,
            "tubercle",
            format!("{:.4} m", tubercle.y),
            "a tubercle at least 5 mm below the joint line (the tibia frame's y = 0)",
        ));
    }
    let l = setup.tendon_length;
    let tendon = Element::new(
        "patellar_tendon",
        "patellar_tendon",
        model.tendon_on_patella,
        tubercle,
        ForceLaw::Linear {
            stiffness: model.tendon_stiffness,
        },
        l,
    )
    .map_err(|e| e.context(ctx))?;
    // The patella's inferior attachment cannot reach below the joint
    // line (the insert is there): the tendon must at least span the
    // tubercle's depth below it.
    if l <= -tubercle.y {
        return Err(Error::parameter(
                ctx,
                "tendon_length",
                format!("{l} m"),
                format!(
                    "a patellar tendon longer than the tubercle's depth below the joint line ({:.4} m): a shorter one would pull the patella below the joint line",
                    -tubercle.y
                ),
            ));
    }
    Ok((tubercle, tendon))
}

/// Frozen contact wrenches: world force and moment about the body origin.
#[derive(Clone, Copy)]
pub(crate) struct Frozen {
    tf_target: Wrench,
    tf_base: Wrench,
    pf_target: Wrench,
    pf_base: Wrench,
}

/// The unknowns a Newton step starts from, to try steps from and to go back
/// to: coordinates, quadriceps tension and ankle force.
struct StepStart {
    q: DVector<f64>,
    tension: f64,
    ankle: Vec3,
}

/// Contact wrenches of a residual evaluation.
#[derive(Clone, Copy)]
pub(crate) enum Contacts {
    /// Both frozen.
    Frozen(Frozen),
    /// Both evaluated at the current positions.
    Fresh,
    /// Tibiofemoral evaluated, patellofemoral frozen: for a change of
    /// coordinates that moves neither the femur nor the patella (the
    /// tibiofemoral translations and the knee angles), where a fresh
    /// patellofemoral evaluation would give back the frozen wrenches bit
    /// for bit.
    Tf(Frozen),
    /// Patellofemoral evaluated, tibiofemoral frozen: for the patellar
    /// coordinates, which move neither the femur nor the tibia.
    Pf(Frozen),
}

impl<'m> RigSim<'m> {
    pub fn new(model: &'m RigModel, setup: &TendonSetup, loads: &RigLoads) -> Result<RigSim<'m>> {
        let ctx = "knee rig";
        for (name, v) in [
            ("body_mass", loads.body_mass),
            ("hamstring_mass", loads.hamstring_mass),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::parameter(ctx, name, v, "a finite mass >= 0 (kg)"));
            }
        }
        let e = setup.joint_line_elevation;
        if !(e.is_finite() && e.abs() < 0.03) {
            return Err(Error::parameter(
                ctx,
                "joint_line_elevation",
                e,
                "a finite elevation within +-0.03 m",
            ));
        }
        if !setup.tubercle_shift.is_finite() {
            return Err(Error::parameter(
                ctx,
                "tubercle_shift",
                setup.tubercle_shift,
                "a finite shift (m)",
            ));
        }
        if let Some(l0) = setup.pcl_slack {
            if !(l0.is_finite() && l0 > 0.0) {
                return Err(Error::parameter(
                    ctx,
                    "pcl_slack",
                    l0,
                    "a PCL rope slack length > 0 (m)",
                ));
            }
        }
        let (tubercle, tendon) = tendon_for(model, setup)?;
        let g = model.mb.gravity.norm();
        let n = model.mb.n_coords();
        let rows = (0..n).filter(|&i| i != model.c.hip[0].index()).collect();
        let tfp = &model.tf_pair;
        let pfp = &model.pf_pair;
        Ok(RigSim {
            model,
            data: MultibodyData::new(&model.mb),
            tf: tfp.new_result(),
            pf: pfp.new_result(),
            tf_state: tfp.new_state(),
            pf_state: pfp.new_state(),
            tendon,
            tubercle,
            body_weight: loads.body_mass * g,
            hamstring_tension: 0.5 * loads.hamstring_mass * g,
            quad_tension: 0.0,
            pcl_slack: setup.pcl_slack,
            pcl_tension: 0.0,
            pcl_scale: 1.0,
            ankle_force: Vec3::zeros(),
            drive: Drive::Force(0.0),
            dynamic: false,
            tau: DVector::zeros(n),
            jac: Matrix6xX::zeros(n),
            jb: Matrix6xX::zeros(n),
            rows,
        })
    }

    /// A simulation placed at a solved sample of this model and set-up
    /// (coordinates, tension, ankle force), re-solved there at the sample's
    /// flexion to `tol` (no iteration when the sample is within it), at
    /// rest: the start of a dynamic run or of a stability analysis.
    pub fn at_sample(
        model: &'m RigModel,
        setup: &TendonSetup,
        loads: &RigLoads,
        sample: &RigSample,
        tol: f64,
    ) -> Result<RigSim<'m>> {
        let mut sim = RigSim::new(model, setup, loads)?;
        sim.restore(&RigState {
            q: DVector::from_column_slice(&sample.q),
            quad_tension: sample.quadriceps_tension,
            ankle_force: Vec3::from(sample.ankle_force),
        });
        sim.solve(Drive::Flexion(sample.knee_flexion), tol)?;
        sim.data.u.fill(0.0);
        Ok(sim)
    }

    /// Change the tendon set-up (tendon length, elevation, tubercle shift)
    /// of this simulation, keeping its state (calibration re-solves from
    /// the last equilibrium).
    pub fn set_tendon(&mut self, setup: &TendonSetup) -> Result<()> {
        let (tubercle, tendon) = tendon_for(self.model, setup)?;
        self.tubercle = tubercle;
        self.tendon = tendon;
        self.pcl_slack = setup.pcl_slack;
        Ok(())
    }

    /// An initial guess at knee flexion `flexion` (rad): femur and tibia
    /// tilted by half the flexion each (hip above the ankle), neutral seat,
    /// patella rotated about the flexion axis by 0.7 of the flexion, then
    /// both contacts opened (the solver closes them).
    pub fn set_guess(&mut self, flexion: f64) -> Result<()> {
        let m = self.model;
        let c = &m.c;
        self.data.q.fill(0.0);
        self.data.u.fill(0.0);
        let half = 0.5 * flexion;
        let lf = (m.hip_on_femur - m.flexion_point).norm();
        let lt = (m.ankle_on_tibia.coords - m.flexion_point.coords).norm();
        self.data.q[c.pelvis_y.index()] = (lf + lt) * half.cos();
        self.data.q[c.hip[1].index()] = half;
        self.data.q[c.knee[0].index()] = flexion;
        let gamma = 0.7 * flexion;
        let p = m.patella_reference - m.flexion_point;
        let rot = crate::math::rot_z(-gamma);
        let moved = rot * p - p;
        for k in 0..3 {
            self.data.q[c.patella_translation[k].index()] = moved[k];
        }
        self.data.q[c.patella_rotation[0].index()] = gamma;
        // Patella along the femoral SI axis until the patellar tendon is at
        // its slack length (the tendon runs roughly along that axis).
        for _ in 0..5 {
            fwd_position(&m.mb, &mut self.data);
            let l = self
                .tendon
                .calc_length(self.pose(m.b.patella), self.pose(m.b.tibia));
            self.data.q[c.patella_translation[1].index()] += self.tendon.slack + PT_PRESTRETCH - l;
        }
        // Close the loop kinematically first (the ankle constraint only).
        self.close_loop()?;
        self.check_quadriceps_route()?;
        self.open_contacts()?;
        self.close_contacts()?;
        self.quad_tension = PT_PRESTRETCH * m.tendon_stiffness;
        self.ankle_force = Vec3::zeros();
        Ok(())
    }

    /// Newton on the ankle closure alone, moving pelvis height and hip
    /// angles (minimum-norm steps).
    pub(crate) fn close_loop(&mut self) -> Result<()> {
        let m = self.model;
        let cols = [m.c.pelvis_y.index(), m.c.hip[1].index(), m.c.hip[2].index()];
        for _ in 0..50 {
            fwd_position(&m.mb, &mut self.data);
            let cst = self.constraint();
            if cst.norm() < 1e-12 {
                return Ok(());
            }
            let p = self.data.body_pose[m.b.tibia.index()] * m.ankle_on_tibia;
            body_jacobian(&m.mb, &self.data, m.b.tibia, &p, &mut self.jac);
            let g = DMatrix::from_fn(3, 3, |i, j| self.jac[(i, cols[j])]);
            let dq = g
                .lu()
                .solve(&(-cst))
                .ok_or_else(|| Error::numerical("knee rig", "the ankle loop cannot be closed: the hip, knee and ankle are aligned (singular)"))?;
            for (k, &ci) in cols.iter().enumerate() {
                self.data.q[ci] += dq[k];
            }
        }
        Err(Error::numerical(
            "knee rig",
            "the ankle loop did not close in 50 Newton steps: the segment lengths cannot reach the ankle at this flexion",
        ))
    }

    /// Move the patella away from the flexion axis and the tibia distally
    /// until no spring is engaged, so that the solve starts from an open
    /// contact (a guess deeper than `max_penetration` would not be seen).
    fn open_contacts(&mut self) -> Result<()> {
        let m = self.model;
        for _ in 0..200 {
            self.eval_contacts()?;
            if self.tf.engaged == 0 && self.pf.engaged == 0 {
                return Ok(());
            }
            if self.pf.engaged > 0 {
                let ip = m.c.patella_translation;
                let cur = m.patella_reference
                    + Vec3::new(self.data.q[ip[0].index()], self.data.q[ip[1].index()], 0.0);
                let mut d = cur - m.flexion_point;
                d.z = 0.0;
                let d = d.normalize() * 2e-4;
                self.data.q[ip[0].index()] += d.x;
                self.data.q[ip[1].index()] += d.y;
            }
            if self.tf.engaged > 0 {
                self.data.q[m.c.tf_translation[1].index()] -= 2e-4;
                self.close_loop()?;
            }
        }
        Err(Error::numerical(
            "knee rig",
            "could not open the contacts of the initial guess (40 mm of separation)",
        ))
    }

    /// From open contacts, bring the tibia up and the patella towards the
    /// flexion axis in 20 um steps until a spring of each pair engages, so
    /// that Newton starts with some contact stiffness in both joints.
    fn close_contacts(&mut self) -> Result<()> {
        let m = self.model;
        for _ in 0..500 {
            self.eval_contacts()?;
            if self.tf.engaged > 0 && self.pf.engaged > 0 {
                return Ok(());
            }
            if self.pf.engaged == 0 {
                let ip = m.c.patella_translation;
                let cur = m.patella_reference
                    + Vec3::new(self.data.q[ip[0].index()], self.data.q[ip[1].index()], 0.0);
                let mut d = cur - m.flexion_point;
                d.z = 0.0;
                let d = d.normalize() * 2e-5;
                self.data.q[ip[0].index()] -= d.x;
                self.data.q[ip[1].index()] -= d.y;
            }
            if self.tf.engaged == 0 {
                self.data.q[m.c.tf_translation[1].index()] += 2e-5;
                self.close_loop()?;
            }
        }
        Err(Error::numerical(
            "knee rig",
            "the initial guess does not bring the femur onto the insert and the patella onto the trochlea within 10 mm (patella out of its groove?)",
        ))
    }

    /// Contact evaluation at the current `data.q` (positions stage run
    /// here), bodies at rest.
    fn eval_contacts(&mut self) -> Result<()> {
        fwd_position(&self.model.mb, &mut self.data);
        self.eval_tf()?;
        self.eval_pf()
    }

    /// Tibiofemoral contact evaluation at the current positions (stage
    /// run by the caller).
    pub(crate) fn eval_tf(&mut self) -> Result<()> {
        let m = self.model;
        work::add(&self.model.work.tf_evals, 1);
        let fem = self.data.body_pose[m.b.femur.index()];
        let ins = self.data.body_pose[m.b.insert.index()];
        let (vf, vi) = self.velocities(m.b.femur, m.b.insert);
        m.tf_pair.evaluate(
            &mut self.tf_state,
            &mut self.tf,
            &fem,
            &vf,
            &ins,
            &vi,
            SearchMode::Warm,
        )
    }

    /// Patellofemoral contact evaluation at the current positions (stage
    /// run by the caller).
    fn eval_pf(&mut self) -> Result<()> {
        let m = self.model;
        work::add(&self.model.work.pf_evals, 1);
        let fem = self.data.body_pose[m.b.femur.index()];
        let pat = self.data.body_pose[m.b.patella.index()];
        let (vf, vp) = self.velocities(m.b.femur, m.b.patella);
        m.pf_pair.evaluate(
            &mut self.pf_state,
            &mut self.pf,
            &fem,
            &vf,
            &pat,
            &vp,
            SearchMode::Warm,
        )
    }

    /// World velocities of two bodies for a contact evaluation: zero in
    /// the quasi-static solves, `data.body_vel` (from `fwd_velocity`, run
    /// by the caller) in the dynamic rig.
    fn velocities(&self, a: BodyId, b: BodyId) -> (Velocity, Velocity) {
        if self.dynamic {
            (self.data.body_vel[a.index()], self.data.body_vel[b.index()])
        } else {
            (Velocity::ZERO, Velocity::ZERO)
        }
    }

    /// Set the drive without solving (the dynamic rig's motor position).
    pub(crate) fn set_drive(&mut self, drive: Drive) {
        self.drive = drive;
    }

    pub(crate) fn frozen(&self) -> Frozen {
        Frozen {
            tf_target: Wrench {
                force: self.tf.force_on_target,
                moment: self.tf.moment_on_target,
            },
            tf_base: Wrench {
                force: self.tf.force_on_base,
                moment: self.tf.moment_on_base,
            },
            pf_target: Wrench {
                force: self.pf.force_on_target,
                moment: self.pf.moment_on_target,
            },
            pf_base: Wrench {
                force: self.pf.force_on_base,
                moment: self.pf.moment_on_base,
            },
        }
    }

    /// World point of a body-fixed point.
    pub fn world(&self, body: BodyId, p: &Pt3) -> Pt3 {
        self.data.body_pose[body.index()] * p
    }

    pub fn pose(&self, body: BodyId) -> &Pose {
        &self.data.body_pose[body.index()]
    }

    /// The quadriceps path (femoral frame) and the world attachment.
    pub fn quad_path(&self) -> (crate::rig::wrap::QuadPath, Pt3) {
        let m = self.model;
        let att = self.world(m.b.patella, &m.quad_on_patella);
        (m.quad_path(&(self.pose(m.b.femur).inverse() * att)), att)
    }

    /// PCL rope at the current positions: world femoral exit, world tibial
    /// attachment and tension (N); `None` without a rope. Needs positions.
    pub fn pcl_state(&self) -> Option<(Pt3, Pt3, f64)> {
        let m = self.model;
        let rope = m.pcl.as_ref()?;
        let pf = self.world(m.b.femur, &rope.on_femur);
        let pt = self.world(m.b.tibia, &rope.on_tibia);
        let t = match self.pcl_slack {
            Some(l0) => rope.tension((pf - pt).norm(), l0),
            None => rope.pretension,
        };
        Some((pf, pt, t * self.pcl_scale))
    }

    /// PCL rope length between its attachments (m; 0 without a rope).
    /// Needs positions.
    pub fn pcl_length(&self) -> f64 {
        self.pcl_state().map_or(0.0, |(a, b, _)| (a - b).norm())
    }

    /// Quadriceps path length at the current positions, m.
    pub fn quad_length(&self) -> f64 {
        self.quad_path().0.length
    }

    /// Ankle closure `p_ankle - ankle` (world), m. Needs positions.
    pub(crate) fn constraint(&self) -> Vec3 {
        let m = self.model;
        self.world(m.b.tibia, &m.ankle_on_tibia) - m.ankle
    }

    fn add_force(&mut self, body: BodyId, point: &Pt3, force: Vec3) {
        let w = Wrench {
            force,
            moment: Vec3::zeros(),
        };
        generalised_force_of_wrench(&self.model.mb, &self.data, body, point, &w, &mut self.tau);
    }

    fn add_wrench_at_origin(&mut self, body: BodyId, w: &Wrench) {
        let o = Pt3::from(self.data.body_pose[body.index()].translation.vector);
        generalised_force_of_wrench(&self.model.mb, &self.data, body, &o, w, &mut self.tau);
    }

    /// Every load at the current positions, with the contact wrenches of
    /// `frozen` (or freshly evaluated when `None`); residual rows and the
    /// closure. Quadriceps tension from the drive (or `t_quad` when the
    /// flexion is prescribed).
    fn residual(&mut self, frozen: Option<Frozen>) -> Result<(DVector<f64>, Vec3)> {
        match frozen {
            Some(w) => self.residual_with(Contacts::Frozen(w)),
            None => self.residual_with(Contacts::Fresh),
        }
    }

    /// [`RigSim::residual`] with the contact wrenches of `contacts`.
    pub(crate) fn residual_with(&mut self, contacts: Contacts) -> Result<(DVector<f64>, Vec3)> {
        let m = self.model;
        let w = match contacts {
            Contacts::Frozen(w) => {
                fwd_position(&m.mb, &mut self.data);
                w
            }
            Contacts::Fresh => {
                self.eval_contacts()?;
                self.frozen()
            }
            Contacts::Tf(w) => {
                fwd_position(&m.mb, &mut self.data);
                self.eval_tf()?;
                Frozen {
                    pf_target: w.pf_target,
                    pf_base: w.pf_base,
                    ..self.frozen()
                }
            }
            Contacts::Pf(w) => {
                fwd_position(&m.mb, &mut self.data);
                self.eval_pf()?;
                Frozen {
                    tf_target: w.tf_target,
                    tf_base: w.tf_base,
                    ..self.frozen()
                }
            }
        };
        fwd_velocity(&m.mb, &mut self.data);
        bias_forces(&m.mb, &mut self.data);
        self.tau.fill(0.0);
        self.tau[m.c.pelvis_y.index()] -= self.body_weight;
        let (bf, bi, bp, bt) = (m.b.femur, m.b.insert, m.b.patella, m.b.tibia);
        self.add_wrench_at_origin(bf, &w.tf_target);
        self.add_wrench_at_origin(bi, &w.tf_base);
        self.add_wrench_at_origin(bf, &w.pf_target);
        self.add_wrench_at_origin(bp, &w.pf_base);
        // Patellar tendon.
        let pat_pose = *self.pose(bp);
        let tib_pose = *self.pose(bt);
        let st = self
            .tendon
            .calc_state(&pat_pose, &tib_pose, &Velocity::ZERO, &Velocity::ZERO);
        self.add_force(bp, &st.point_a, st.force_a);
        self.add_force(bt, &st.point_b, -st.force_a);
        // Quadriceps: tension along mount <- patella.
        let (path, att) = self.quad_path();
        let mount = self.world(bf, &path.via);
        let d = mount - att;
        let u = d / d.norm();
        let l = path.length;
        let t = match self.drive {
            Drive::Flexion(_) | Drive::Force(_) | Drive::Fixture { .. } => self.quad_tension,
            Drive::Excursion(lu) => m.quad_stiffness * (l - lu).max(0.0),
        };
        self.quad_tension = t;
        self.add_force(bp, &att, t * u);
        self.add_force(bf, &mount, -t * u);
        // Hamstrings: each cable pulls its tibial insertion towards the
        // pulley; the pulley carries both cable runs (towards the tibia and
        // down to the weight).
        let ft = self.hamstring_tension;
        if ft > 0.0 {
            let pulley = self.world(m.b.pelvis, &m.hamstring_pulley);
            for ins in m.hamstring_insertions {
                let p = self.world(bt, &ins);
                let u = (pulley - p).normalize();
                self.add_force(bt, &p, ft * u);
                self.add_force(m.b.pelvis, &pulley, -ft * u - ft * Vec3::y());
            }
        }
        // PCL rope (CR rigs): pulls its tibial attachment towards its femoral
        // exit, tension from its strain (or the pretension while it is set).
        if let Some((pf, pt, t)) = self.pcl_state() {
            let u = (pf - pt) / (pf - pt).norm();
            self.pcl_tension = t;
            self.add_force(bt, &pt, t * u);
            self.add_force(bf, &pf, -t * u);
        }
        // Ankle multiplier.
        let pa = self.world(bt, &m.ankle_on_tibia);
        let lam = self.ankle_force;
        self.add_force(bt, &pa, lam);
        let r = DVector::from_iterator(
            self.rows.len(),
            self.rows.iter().map(|&i| self.tau[i] - self.data.bias[i]),
        );
        for x in r.iter() {
            if !x.is_finite() {
                return Err(Error::numerical(
                    "knee rig",
                    "non-finite generalised force (a tendon of zero length?)",
                ));
            }
        }
        Ok((r, self.constraint()))
    }

    /// `J_rel^T K J_rel` of one pair (target femur, base `base`), all
    /// coordinates. Needs positions and that pair's evaluation.
    pub(crate) fn contact_matrix(&mut self, base: BodyId, pf: bool) -> DMatrix<f64> {
        let m = self.model;
        let ot = Pt3::from(self.data.body_pose[m.b.femur.index()].translation.vector);
        body_jacobian(&m.mb, &self.data, m.b.femur, &ot, &mut self.jac);
        body_jacobian(&m.mb, &self.data, base, &ot, &mut self.jb);
        let jrel = &self.jac - &self.jb;
        let k = if pf {
            &self.pf.stiffness
        } else {
            &self.tf.stiffness
        };
        jrel.transpose() * (k * &jrel)
    }

    /// Free coordinates for a drive.
    fn free(&self) -> Vec<usize> {
        let flex = self.model.c.knee[0].index();
        self.rows
            .iter()
            .copied()
            .filter(|&i| !(matches!(self.drive, Drive::Flexion(_)) && i == flex))
            .collect()
    }

    /// Residual rows for a drive: every coordinate but the locked hip
    /// rotation, and but the knee flexion when the fixture holds it.
    fn set_rows(&mut self) {
        let c = &self.model.c;
        let (hip, flex) = (c.hip[0].index(), c.knee[0].index());
        let fixture = matches!(self.drive, Drive::Fixture { .. });
        self.rows = (0..self.model.mb.n_coords())
            .filter(|&i| i != hip && !(fixture && i == flex))
            .collect();
    }

    pub(crate) fn step_limit(&self, i: usize) -> f64 {
        let c = &self.model.c;
        if i == c.pelvis_y.index() {
            0.02
        } else if i == c.hip[1].index() || i == c.hip[2].index() {
            0.05
        } else if self
            .model
            .mb
            .coord_is_rotational(crate::multibody::CoordId(i as u32))
        {
            0.01
        } else {
            3e-4
        }
    }

    /// Fall-through guard: every spring of both pairs less than half the
    /// pair's `max_penetration` deep. A spring deeper than `max_penetration`
    /// stops pushing (docs/contact.md), so a Newton step that drove a
    /// condyle or the button that deep would find a false equilibrium with
    /// the body inside the other; the rig's loads press springs a few tenths
    /// of a millimetre at most.
    fn penetration_ok(&self) -> bool {
        let m = self.model;
        let deepest = |r: &ContactResult| r.spring_penetration.iter().copied().fold(0.0, f64::max);
        deepest(&self.tf) < 0.5 * m.tf_pair.params().max_penetration
            && deepest(&self.pf) < 0.5 * m.pf_pair.params().max_penetration
    }

    fn merit(r: &DVector<f64>, c: &Vec3) -> f64 {
        r.norm() + 1e5 * c.norm()
    }

    /// Quasi-static equilibrium under `drive` from the current state, to a
    /// residual of `tol` (N, N m) and a closure error below 1e-9 m. Returns
    /// the Newton iterations used.
    pub fn solve(&mut self, drive: Drive, tol: f64) -> Result<usize> {
        let mut iters = 0;
        let res = self.solve_counted(drive, tol, &mut iters);
        work::add(&self.model.work.solves, 1);
        work::add(&self.model.work.iterations, iters as u64);
        if res.is_err() {
            work::add(&self.model.work.failed_solves, 1);
            work::add(&self.model.work.failed_iterations, iters as u64);
        }
        res
    }

    /// [`RigSim::solve`], counting its Newton iterations (matrix builds) in
    /// `iters`.
    fn solve_counted(&mut self, drive: Drive, tol: f64, iters: &mut usize) -> Result<usize> {
        let m = self.model;
        Self::check_drive(drive)?;
        self.prescribe(drive);
        // The new prescribed flexion (or a predicted state) opens the ankle
        // loop: close it kinematically first, with the pelvis and hip.
        fwd_position(&m.mb, &mut self.data);
        if self.constraint().norm() > 1e-9 {
            self.close_loop()?;
        }
        let free = self.free();
        let moved = self.moved_contacts(&free);
        let has_t = matches!(drive, Drive::Flexion(_));
        let nf = free.len();
        let nu = nf + usize::from(has_t) + 3;
        let nr = self.rows.len() + 3;
        debug_assert_eq!(nu, nr);
        let (mut r, mut c) = self.residual(None)?;
        // After a step that found no decrease, the next matrix is a full
        // central difference (contact included): at a change of the engaged
        // set the analytic stiffness of one side can point the wrong way.
        let mut full_fd = false;
        let mut mu: f64 = 0.0;
        // Merit at the last halving and its iteration (stall detection).
        let mut best = Self::merit(&r, &c);
        let mut best_it = 0;
        for it in 0..MAX_ITER {
            if it - best_it >= STALL_ITER {
                break;
            }
            if r.amax() <= tol && c.amax() <= 1e-9 {
                return Ok(it);
            }
            *iters += 1;
            if full_fd {
                work::add(&self.model.work.full_fd_iterations, 1);
            }
            let (mut a, scale) = self.newton_matrix(&free, &moved, has_t, full_fd)?;
            let rhs = self.newton_rhs(&r, &c);
            if mu > 0.0 {
                self.damp(&mut a, &free, has_t, mu, scale);
            }
            let dz = self.limited_step(a, &rhs, &free)?;
            let m0 = Self::merit(&r, &c);
            let start = self.step_start();
            let accepted = self.backtrack(&free, has_t, &dz, m0, &start)?;
            full_fd = full_fd || accepted.is_none();
            let (r1, c1) = match accepted {
                Some(x) => {
                    mu = if mu > 1e-3 { mu / 10.0 } else { 0.0 };
                    x
                }
                None => {
                    // No decrease along the Newton direction (a kink of the
                    // contact law, where springs engage): back to the last
                    // point with more damping.
                    self.restart_from(&start);
                    mu = (mu * 10.0).max(1e-3);
                    if mu > 1e8 {
                        break;
                    }
                    self.residual(None)?
                }
            };
            r = r1;
            c = c1;
            let now = Self::merit(&r, &c);
            if now < 0.5 * best {
                best = now;
                best_it = it + 1;
            }
        }
        Err(self.stall_error(&r, &c))
    }

    /// Rejects a drive with a non-finite or out-of-range value.
    fn check_drive(drive: Drive) -> Result<()> {
        match drive {
            Drive::Flexion(f) if !f.is_finite() => Err(Error::parameter(
                "knee rig",
                "flexion",
                f,
                "a finite angle (rad)",
            )),
            Drive::Force(t) if !(t.is_finite() && t >= 0.0) => Err(Error::parameter(
                "knee rig",
                "quadriceps force",
                t,
                "a finite tension >= 0 (N)",
            )),
            Drive::Excursion(l) if !(l.is_finite() && l > 0.0) => Err(Error::parameter(
                "knee rig",
                "quadriceps unstretched length",
                l,
                "a finite length > 0 (m)",
            )),
            Drive::Fixture { flexion, tension }
                if !(flexion.is_finite() && tension.is_finite() && tension >= 0.0) =>
            {
                Err(Error::parameter(
                    "knee rig",
                    "fixture",
                    format!("flexion {flexion} rad, tension {tension} N"),
                    "a finite flexion and a finite quadriceps tension >= 0",
                ))
            }
            _ => Ok(()),
        }
    }

    /// Makes `drive` current: its residual rows and its prescribed flexion
    /// or quadriceps tension.
    fn prescribe(&mut self, drive: Drive) {
        let m = self.model;
        self.drive = drive;
        self.set_rows();
        match drive {
            Drive::Flexion(f) => self.data.q[m.c.knee[0].index()] = f,
            Drive::Force(t) => self.quad_tension = t,
            Drive::Excursion(_) => {}
            Drive::Fixture { flexion, tension } => {
                self.data.q[m.c.knee[0].index()] = flexion;
                self.quad_tension = tension;
            }
        }
    }

    /// For each free coordinate, which contact pairs a change of it moves
    /// (the femur is the target of both; the tibiofemoral and patellar
    /// coordinates sit below it, in separate branches).
    fn moved_contacts(&self, free: &[usize]) -> Vec<fn(Frozen) -> Contacts> {
        let c = &self.model.c;
        free.iter()
            .map(|&j| {
                let is = |ids: &[crate::multibody::CoordId]| ids.iter().any(|x| x.index() == j);
                if is(&c.tf_translation) || is(&c.knee) {
                    Contacts::Tf as fn(Frozen) -> Contacts
                } else if is(&c.patella_translation) || is(&c.patella_rotation) {
                    Contacts::Pf
                } else {
                    |_| Contacts::Fresh
                }
            })
            .collect()
    }

    /// Newton matrix at the current point, regularised, and the scale of
    /// its diagonal (for the damping). `full_fd`: central differences of
    /// the contact too instead of its analytic stiffness.
    fn newton_matrix(
        &mut self,
        free: &[usize],
        moved: &[fn(Frozen) -> Contacts],
        has_t: bool,
        full_fd: bool,
    ) -> Result<(DMatrix<f64>, f64)> {
        let m = self.model;
        let nf = free.len();
        let nu = nf + usize::from(has_t) + 3;
        let nr = self.rows.len() + 3;
        let mut a = DMatrix::zeros(nr, nu);
        let frozen = self.frozen();
        let kc = {
            let k1 = self.contact_matrix(m.b.insert, false);
            let k2 = self.contact_matrix(m.b.patella, true);
            k1 + k2
        };
        let saved = full_fd.then(|| (self.tf.clone(), self.pf.clone()));
        self.coordinate_columns(&mut a, free, moved, frozen, &kc, full_fd)?;
        if let Some((tf, pf)) = saved {
            // Back to the contact evaluation of the current point (a
            // fresh one would give the same bits).
            self.tf = tf;
            self.pf = pf;
            fwd_position(&m.mb, &mut self.data);
        }
        self.linear_columns(&mut a, nf, has_t, frozen)?;
        // Regularise coordinates nothing holds yet (open contact).
        let scale = (0..nf).map(|i| a[(i, i)].abs()).fold(1.0, f64::max);
        for (k, &j) in free.iter().enumerate() {
            a[(self.row_of(j), k)] -= 1e-9 * scale;
        }
        Ok((a, scale))
    }

    /// Columns of the free coordinates: central differences of the residual
    /// with the contact wrenches frozen, less the analytic contact stiffness
    /// `kc` (or, with `full_fd`, with the contact pairs each coordinate moves
    /// evaluated).
    fn coordinate_columns(
        &mut self,
        a: &mut DMatrix<f64>,
        free: &[usize],
        moved: &[fn(Frozen) -> Contacts],
        frozen: Frozen,
        kc: &DMatrix<f64>,
        full_fd: bool,
    ) -> Result<()> {
        let m = self.model;
        for (col, &j) in free.iter().enumerate() {
            let h = if m
                .mb
                .coord_is_rotational(crate::multibody::CoordId(j as u32))
            {
                1e-7
            } else {
                1e-8
            };
            let q0 = self.data.q[j];
            let fz = if full_fd {
                moved[col](frozen)
            } else {
                Contacts::Frozen(frozen)
            };
            self.data.q[j] = q0 + h;
            let (rp, cp) = self.residual_with(fz)?;
            self.data.q[j] = q0 - h;
            let (rm, cm) = self.residual_with(fz)?;
            self.data.q[j] = q0;
            for (row, &i) in self.rows.iter().enumerate() {
                let kij = if full_fd { 0.0 } else { kc[(i, j)] };
                a[(row, col)] = (rp[row] - rm[row]) / (2.0 * h) - kij;
            }
            for k in 0..3 {
                a[(self.rows.len() + k, col)] = (cp[k] - cm[k]) / (2.0 * h);
            }
        }
        Ok(())
    }

    /// Columns linear in their unknown (the quadriceps tension when the
    /// flexion is prescribed, then the ankle force), from column `nf`: unit
    /// increments, exact.
    fn linear_columns(
        &mut self,
        a: &mut DMatrix<f64>,
        nf: usize,
        has_t: bool,
        frozen: Frozen,
    ) -> Result<()> {
        let (r0, _) = self.residual(Some(frozen))?;
        let mut col = nf;
        if has_t {
            let t0 = self.quad_tension;
            self.quad_tension = t0 + 1.0;
            let (rt, _) = self.residual(Some(frozen))?;
            self.quad_tension = t0;
            for row in 0..self.rows.len() {
                a[(row, col)] = rt[row] - r0[row];
            }
            col += 1;
        }
        for k in 0..3 {
            let l0 = self.ankle_force;
            self.ankle_force[k] += 1.0;
            let (rl, _) = self.residual(Some(frozen))?;
            self.ankle_force = l0;
            for row in 0..self.rows.len() {
                a[(row, col + k)] = rl[row] - r0[row];
            }
        }
        Ok(())
    }

    /// Right-hand side of the Newton system: minus the residual, then minus
    /// the closure error.
    fn newton_rhs(&self, r: &DVector<f64>, c: &Vec3) -> DVector<f64> {
        let mut rhs = DVector::zeros(self.rows.len() + 3);
        for i in 0..self.rows.len() {
            rhs[i] = -r[i];
        }
        for k in 0..3 {
            rhs[self.rows.len() + k] = -c[k];
        }
        rhs
    }

    /// The residual row of coordinate `j` (every free coordinate and the
    /// knee flexion have one).
    fn row_of(&self, j: usize) -> usize {
        self.rows
            .iter()
            .position(|&i| i == j)
            .expect("a free coordinate or the flexion is a row")
    }

    /// Levenberg-Marquardt damping `mu` of the free coordinates and of the
    /// quadriceps tension (against the flexion row it balances, as if through
    /// a 5 cm lever): the patella held by a few springs has nearly free tilt
    /// and spin, along which plain Newton overshoots.
    fn damp(&self, a: &mut DMatrix<f64>, free: &[usize], has_t: bool, mu: f64, scale: f64) {
        for (k, &j) in free.iter().enumerate() {
            let row = self.row_of(j);
            let d = a[(row, k)].abs().max(1e-4 * scale);
            a[(row, k)] -= mu * d;
        }
        if has_t {
            let row = self.row_of(self.model.c.knee[0].index());
            a[(row, free.len())] -= mu * 0.05 * 1e-4 * scale;
        }
    }

    /// Newton step, scaled down uniformly to the step limits (coordinates as
    /// in the test frame; tension and ankle force 200 N).
    fn limited_step(
        &self,
        a: DMatrix<f64>,
        rhs: &DVector<f64>,
        free: &[usize],
    ) -> Result<DVector<f64>> {
        let dz = a.lu().solve(rhs).ok_or_else(|| {
            Error::numerical(
                "knee rig",
                "singular equilibrium matrix: a coordinate is held by nothing (patella out of its groove or a slack tendon?)",
            )
        })?;
        let nf = free.len();
        let mut f: f64 = 1.0;
        for (k, &j) in free.iter().enumerate() {
            f = f.min(self.step_limit(j) / dz[k].abs().max(1e-300));
        }
        for k in nf..dz.len() {
            f = f.min(200.0 / dz[k].abs().max(1e-300));
        }
        Ok(dz * f.min(1.0))
    }

    /// The unknowns a Newton step starts from.
    fn step_start(&self) -> StepStart {
        StepStart {
            q: self.data.q.clone(),
            tension: self.quad_tension,
            ankle: self.ankle_force,
        }
    }

    /// Back to the unknowns of `start`.
    fn restart_from(&mut self, start: &StepStart) {
        self.data.q.copy_from(&start.q);
        self.quad_tension = start.tension;
        self.ankle_force = start.ankle;
    }

    /// Backtracking along `dz` from `start` on the merit |R| + 1e5 |C|, at
    /// most 12 halvings: the residual of the first trial below `m0` that
    /// passes the fall-through guard, or `None` (the state left at the last
    /// trial).
    fn backtrack(
        &mut self,
        free: &[usize],
        has_t: bool,
        dz: &DVector<f64>,
        m0: f64,
        start: &StepStart,
    ) -> Result<Option<(DVector<f64>, Vec3)>> {
        let mut s = 1.0;
        for _ in 0..12 {
            self.apply(free, has_t, dz, s, &start.q, start.tension, start.ankle);
            let (r1, c1) = self.residual(None)?;
            if Self::merit(&r1, &c1) < m0 && self.penetration_ok() {
                return Ok(Some((r1, c1)));
            }
            s *= 0.5;
        }
        Ok(None)
    }

    /// The error of a Newton solve that stalled at residual `r` and closure
    /// error `c`.
    fn stall_error(&self, r: &DVector<f64>, c: &Vec3) -> Error {
        let flex = self.data.q[self.model.c.knee[0].index()].to_degrees();
        Error::numerical(
            "knee rig",
            format!(
                "no equilibrium (Newton stalled: no halving of the residual in {STALL_ITER} iterations, or {MAX_ITER} iterations) at {flex:.2} deg knee flexion (residual {:.3e}, closure {:.3e} m, TF springs {}, PF springs {}): the patella may be out of its groove or the knee dislocated",
                r.amax(),
                c.amax(),
                self.tf.engaged,
                self.pf.engaged
            ),
        )
    }

    #[allow(clippy::too_many_arguments)]
    fn apply(
        &mut self,
        free: &[usize],
        has_t: bool,
        dz: &DVector<f64>,
        s: f64,
        q0: &DVector<f64>,
        t0: f64,
        l0: Vec3,
    ) {
        self.data.q.copy_from(q0);
        for (k, &j) in free.iter().enumerate() {
            self.data.q[j] += s * dz[k];
        }
        let mut col = free.len();
        self.quad_tension = t0;
        if has_t {
            self.quad_tension = t0 + s * dz[col];
            col += 1;
        }
        self.ankle_force = l0 + s * Vec3::new(dz[col], dz[col + 1], dz[col + 2]);
    }

    /// Patellar height (MODEL_SPEC 4): distance from the most inferior point
    /// of the button to the joint-line plane (through the lowest points of
    /// the medial and lateral dishes, containing the tibial AP axis), along
    /// the plane's normal. Needs positions. m.
    pub fn patellar_height(&self) -> f64 {
        let m = self.model;
        let tib = self.pose(m.b.tibia);
        let [pm, pl] = m.joint_line_points;
        let ml = pl - pm;
        let n_local = Vec3::x().cross(&ml).normalize();
        let n_local = if n_local.y < 0.0 { -n_local } else { n_local };
        let n = tib.rotation * n_local;
        let o = tib * pm;
        let pat = self.pose(m.b.patella);
        m.button_mesh()
            .vertices()
            .iter()
            .map(|v| (pat * v - o).dot(&n))
            .fold(f64::INFINITY, f64::min)
    }

    /// The quadriceps line must run outside the femoral component: points
    /// along it (mount to patella) less than 20 mm behind the femoral
    /// surface (signed distance in (-0.02, 0) m; farther behind, the sign of
    /// an open mesh is not meaningful) mean it is routed through the
    /// femur: an error naming the place. Needs positions.
    pub fn check_quadriceps_route(&self) -> Result<()> {
        let m = self.model;
        let fem = self.pose(m.b.femur);
        let (path, att) = self.quad_path();
        let b = fem.inverse() * att;
        let target = m.implant.tibiofemoral.target();
        // The straight parts: mount to the profile (none when the line
        // does not wrap), profile to patella.
        let line = |p: Pt3, q: Pt3, n: usize| (0..=n).map(move |k| p + (q - p) * (k as f64 / 40.0));
        let first = if path.first == m.quad_mount { 0 } else { 40 };
        for p in line(m.quad_mount, path.first, first).chain(line(path.via, b, 40)) {
            let d = target.closest_cold(&p).distance;
            if d < 0.0 && d > -0.02 {
                return Err(Error::parameter(
                    "knee rig",
                    "quadriceps route",
                    format!(
                        "{:.1} mm inside the femoral component at femoral ({:.1}, {:.1}, {:.1}) mm, knee flexion {:.1} deg",
                        -d * 1e3,
                        p.x * 1e3,
                        p.y * 1e3,
                        p.z * 1e3,
                        self.data.q[m.c.knee[0].index()].to_degrees()
                    ),
                    "a quadriceps mount from which the line to the patella clears the femoral component (move [quadriceps] mount_ap anterior)",
                ));
            }
        }
        Ok(())
    }

    /// The patella must sit in its groove: touching the femoral component
    /// (a PF spring engaged) and, when the rig file sets
    /// `[patella] max_lateral_shift`, its button origin no farther than
    /// that from the femoral midplane. Needs positions and contact.
    pub fn check_groove(&self) -> Result<()> {
        let m = self.model;
        let z = self.patella_lateral_shift();
        let flex = self.data.q[m.c.knee[0].index()].to_degrees();
        let out = self.pf.engaged == 0 || m.patella_max_shift.is_some_and(|s| z.abs() > s);
        if out {
            return Err(Error::numerical(
                "knee rig",
                format!(
                    "patella out of its groove at {flex:.1} deg knee flexion: lateral shift {:.1} mm (limit {}), {} patellofemoral springs engaged; check [patella] reference and the quadriceps mount ({})",
                    z * 1e3,
                    m.patella_max_shift
                        .map(|s| format!("{:.1} mm", s * 1e3))
                        .unwrap_or_else(|| "none".into()),
                    self.pf.engaged,
                    m.source.display()
                ),
            ));
        }
        Ok(())
    }

    /// The button origin's distance from the femoral midplane (m, + lateral):
    /// what [`Self::check_groove`] limits.
    pub fn patella_lateral_shift(&self) -> f64 {
        let m = self.model;
        self.data.q[m.c.patella_translation[2].index()] + m.patella_reference.z
    }

    /// Measure the current (solved) state; evaluates the stages once.
    /// Errors when the quadriceps is routed through the femur.
    pub fn sample(&mut self) -> Result<RigSample> {
        let (_, _) = self.residual(None)?;
        self.check_quadriceps_route()?;
        self.check_groove()?;
        let m = self.model;
        let q = |c: crate::multibody::CoordId| self.data.q[c.index()];
        let c = &m.c;
        let pat_pose = *self.pose(m.b.patella);
        let tib_pose = *self.pose(m.b.tibia);
        let st = self
            .tendon
            .calc_state(&pat_pose, &tib_pose, &Velocity::ZERO, &Velocity::ZERO);
        let ql = self.quad_length();
        let pp = m.patella_reference.coords
            + Vec3::new(
                q(c.patella_translation[0]),
                q(c.patella_translation[1]),
                q(c.patella_translation[2]),
            );
        let hip = self.world(m.b.femur, &m.hip_on_femur);
        let v3 = |v: Vec3| [v.x, v.y, v.z];
        Ok(RigSample {
            knee_flexion: q(c.knee[0]),
            knee_adduction: q(c.knee[1]),
            knee_internal: q(c.knee[2]),
            tf_translation: [
                q(c.tf_translation[0]),
                q(c.tf_translation[1]),
                q(c.tf_translation[2]),
            ],
            hip_height: hip.y - m.ankle.y,
            hip_flexion: q(c.hip[1]),
            hip_adduction: q(c.hip[2]),
            quadriceps_tension: self.quad_tension,
            quadriceps_length: ql,
            quadriceps_unstretched: ql - self.quad_tension / m.quad_stiffness,
            patellar_tendon_tension: st.tension,
            patellar_tendon_length: st.length,
            pcl_tension: self.pcl_state().map_or(0.0, |(_, _, t)| t),
            pcl_length: self.pcl_length(),
            patella_position: v3(pp),
            patella_flexion: q(c.patella_rotation[0]),
            patella_spin: q(c.patella_rotation[1]),
            patella_tilt: q(c.patella_rotation[2]),
            tf_force: v3(self.tf.force_on_base),
            pf_force: v3(self.pf.force_on_base),
            tf_engaged: self.tf.engaged,
            pf_engaged: self.pf.engaged,
            ankle_force: v3(self.ankle_force),
            patellar_height: self.patellar_height(),
            femoral_load: self.femoral_load(),
            q: self.data.q.iter().copied().collect(),
        })
    }

    /// Contact wrenches of the last evaluation (target femur): TF on the
    /// insert and PF on the patella, world force and moment about the
    /// body origin. For equilibrium checks.
    pub fn contact_wrenches(&self) -> (Wrench, Wrench) {
        let f = self.frozen();
        (f.tf_base, f.pf_base)
    }

    /// Sum of the contact wrenches on the femur (target of both pairs) of
    /// the last evaluation, in the femoral frame about its origin.
    pub fn femoral_load(&self) -> Wrench {
        let inv = self.pose(self.model.b.femur).rotation.inverse();
        Wrench {
            force: inv * (self.tf.force_on_target + self.pf.force_on_target),
            moment: inv * (self.tf.moment_on_target + self.pf.moment_on_target),
        }
    }

    /// Unstretched length of the quadriceps line at the current pose and
    /// tension, `l - T/k` (m): the actuator's position.
    pub fn quadriceps_unstretched(&self) -> f64 {
        self.quad_length() - self.quad_tension / self.model.quad_stiffness
    }

    /// Current drive.
    pub fn drive(&self) -> Drive {
        self.drive
    }

    /// The solver state (coordinates, quadriceps tension, ankle force), to
    /// come back to with [`RigSim::restore`].
    pub fn snapshot(&self) -> RigState {
        RigState {
            q: self.data.q.clone(),
            quad_tension: self.quad_tension,
            ankle_force: self.ankle_force,
        }
    }

    /// Back to a state of [`RigSim::snapshot`] (of this simulation or of
    /// one with the same model and set-up).
    pub fn restore(&mut self, s: &RigState) {
        self.data.q.copy_from(&s.q);
        self.quad_tension = s.quad_tension;
        self.ankle_force = s.ankle_force;
    }
}
