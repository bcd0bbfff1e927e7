//! Elastic-foundation (rigid-body-spring) contact between a spring layer on
//! one body (the tibial insert or patellar button, the "base") and a rigid
//! triangle mesh on the other (the femoral component, the "target").
//!
//! Per spring i (point p_i, outward normal n_i, stiffness k_i, damping b_i):
//!   x_i   = signed distance from p_i to the target surface (negative = compression),
//!           limited near an open rim to max(x_i, -s_i), s_i the distance of the
//!           closest surface point to the rim, so the force fades to zero there
//!   xdot_i = d x_i / dt from the bodies' velocities: grad(x) . (v_base(p) - v_target(p))
//!   lambda_i = max(0, -(k_i x_i + b_i xdot_i))       (Kelvin-Voigt, compressive only)
//! The target receives +lambda_i n_i at p_i (plus optional regularised Coulomb
//! friction mu lambda_i against the slip velocity), the base the opposite.
//! See docs/contact.md for the derivation of the contact stiffness.

pub mod ef;
pub mod press;
pub mod search;
pub mod summary;
pub mod target;

pub use ef::{ContactPair, ContactParams, ContactResult};
pub use search::{SearchMode, SearchState};
pub use summary::RegionSummary;
pub use target::TargetMesh;
