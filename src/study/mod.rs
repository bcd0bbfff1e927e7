//! Studies: many runs of a protocol over varied settings, in parallel
//! (rayon; each run is independent, so results do not depend on the thread
//! count), with one CSV per run and a summary table.

pub mod laxity;
pub mod pcl;
pub mod secondary_dof;
