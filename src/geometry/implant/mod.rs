//! Parametric implant generators (femoral component, tibial inserts, patellar
//! buttons): meshes built at load time from the `[femoral]`, `[insert]` and
//! `[patella]` tables of a model file (`source = "parametric"`).
//!
//! Every generator works in the tkr implant frame (+X anterior, +Y superior,
//! +Z lateral for a right knee, metres). Femoral component and insert share
//! one frame at 0 deg flexion in the neutral seat: the insert's dish bottoms
//! lie at y = 0 under the femoral condyles' distal-most points (zero gap).
//! The patellar button has its own frame (see [`patella`]). Dimensions, their
//! sources and the region definitions: docs/implants.md.

pub mod build;
pub mod femoral;
pub mod insert;
pub mod patella;

pub use femoral::{CamParams, FemoralParams};
pub use insert::{InsertParams, SpineParams};
pub use patella::{PatellaParams, PatellaShape};
