//! `MultibodyData`: state and preallocated scratch for one model, so that
//! every evaluation stage allocates nothing.

use nalgebra::{DMatrix, DVector, Matrix6, Vector6};

use crate::math::{Pose, Velocity};

use super::model::MultibodyModel;

/// Spatial vector in the world frame, `(angular; linear)`: for a motion, the
/// angular velocity and the velocity of the body-fixed point at the world
/// origin; for a force, the moment about the world origin and the force.
pub type SpatialVec = Vector6<f64>;

/// State, stage outputs and scratch. Shapes: `n` = `model.n_coords()`,
/// `nb` = `model.n_bodies()`.
#[derive(Clone, Debug)]
pub struct MultibodyData {
    /// Time (s). Used by `Prescribed` coordinates.
    pub time: f64,
    /// Generalised coordinates (n; m or rad). Input.
    pub q: DVector<f64>,
    /// Generalised velocities (n; m/s or rad/s). Input.
    pub u: DVector<f64>,
    /// Generalised accelerations (n; m/s^2 or rad/s^2). Filled by
    /// `forward_dynamics` / `constrained_dynamics`.
    pub qdd: DVector<f64>,
    /// Generalised force (n; N or N m) each locked or prescribed coordinate
    /// needs on top of the applied `tau` to follow its motion; zero on free
    /// coordinates. Filled by `constrained_dynamics`.
    pub reaction: DVector<f64>,
    /// World pose of each body frame (nb). Filled by `fwd_position`.
    pub body_pose: Vec<Pose>,
    /// World-frame velocity of each body (nb): linear velocity of the body
    /// origin (m/s), angular velocity (rad/s). Filled by `fwd_velocity`.
    pub body_vel: Vec<Velocity>,
    /// Joint-space mass matrix (n x n; kg, kg m, kg m^2). Filled by
    /// `mass_matrix`.
    pub mass: DMatrix<f64>,
    /// Bias forces (n; N or N m): `M qdd + bias = tau`, i.e. Coriolis and
    /// centrifugal terms, gravity, joint springs and dampers. Filled by
    /// `bias_forces`.
    pub bias: DVector<f64>,

    // Per-link scratch (one link per coordinate, plus one per fixed joint).
    pub(crate) link_pose: Vec<Pose>,
    /// Motion subspace in world frame (zero for links without coordinate).
    pub(crate) link_s: Vec<SpatialVec>,
    pub(crate) link_vel: Vec<SpatialVec>,
    pub(crate) link_acc: Vec<SpatialVec>,
    pub(crate) link_force: Vec<SpatialVec>,
    /// Spatial inertia about the world origin, world axes.
    pub(crate) link_inertia: Vec<Matrix6<f64>>,
    pub(crate) composite: Vec<Matrix6<f64>>,
    // Solve scratch.
    pub(crate) chol: DMatrix<f64>,
    pub(crate) rhs: DVector<f64>,
    pub(crate) tau: DVector<f64>,
    pub(crate) free: Vec<usize>,
    pub(crate) fixed: Vec<usize>,
}

impl MultibodyData {
    /// Scratch for `model`, with `q` at the coordinates' initial values and
    /// `u = 0`.
    pub fn new(model: &MultibodyModel) -> MultibodyData {
        let n = model.n_coords();
        let nb = model.n_bodies();
        let nl = model.links.len();
        MultibodyData {
            time: 0.0,
            q: DVector::from_iterator(n, model.coords.iter().map(|c| c.spec.initial)),
            u: DVector::zeros(n),
            qdd: DVector::zeros(n),
            reaction: DVector::zeros(n),
            body_pose: vec![Pose::identity(); nb],
            body_vel: vec![Velocity::ZERO; nb],
            mass: DMatrix::zeros(n, n),
            bias: DVector::zeros(n),
            link_pose: vec![Pose::identity(); nl],
            link_s: vec![SpatialVec::zeros(); nl],
            link_vel: vec![SpatialVec::zeros(); nl],
            link_acc: vec![SpatialVec::zeros(); nl],
            link_force: vec![SpatialVec::zeros(); nl],
            link_inertia: vec![Matrix6::zeros(); nl],
            composite: vec![Matrix6::zeros(); nl],
            chol: DMatrix::zeros(n, n),
            rhs: DVector::zeros(n),
            tau: DVector::zeros(n),
            free: Vec::with_capacity(n),
            fixed: Vec::with_capacity(n),
        }
    }
}
