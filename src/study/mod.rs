//! Studies: many runs of a protocol over varied settings, in parallel
//! (rayon; each run is independent, so results do not depend on the thread
//! count), with one CSV per run and a summary table.

pub use crate::testframe::laxity;
pub mod micromotion;
pub mod pcl;
pub mod script;
pub mod secondary_dof;
