//! Multibody dynamics in reduced coordinates: a tree of rigid bodies joined by
//! slider, pin, universal, ball and fixed joints (`model`), the scratch
//! `MultibodyData` (`data`), MuJoCo-style stages `f(&model, &mut data)`
//! (`kinematics`, `dynamics`) and the model-file schema (`file`).
//!
//! Stages, in order: `fwd_position` (body poses) -> `fwd_velocity` (body
//! velocities) -> `mass_matrix` (composite rigid body algorithm) and
//! `bias_forces` (recursive Newton-Euler, `qdd = 0`) -> `forward_dynamics`
//! (`M qdd = tau - bias`, Cholesky) or `constrained_dynamics` (locked /
//! prescribed coordinates and their reactions). See `docs/multibody.md`.

pub mod data;
pub mod dynamics;
pub mod file;
pub mod frame_f1223;
pub mod kinematics;
pub mod model;

pub use data::{MultibodyData, SpatialVec};
pub use dynamics::{
    apply_modes, bias_forces, constrained_dynamics, forward_dynamics, mass_matrix,
    point_bias_acceleration,
};
pub use file::MultibodyFile;
pub use kinematics::{
    body_com, body_jacobian, fwd_position, fwd_velocity, generalised_force_of_wrench,
    kinetic_energy, potential_energy,
};
pub use model::{
    BodyId, BodySpec, CoordId, CoordMode, CoordModes, CoordSpec, JointId, JointKind, JointSpec,
    Motion, MotionFn, MultibodyBuilder, MultibodyModel, GROUND,
};
