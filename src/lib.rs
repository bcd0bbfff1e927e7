//! tkr: a simulator of total-knee-replacement bench tests.
//!
//! The library owns all physics; the CLI (`src/bin/tkr.rs`), the Lua layer and
//! the FMU are thin front ends over it. SI units throughout (m, kg, s, N, rad).

#[cfg(feature = "cli")]
pub mod cli;
pub mod codec;
pub mod contact;
pub mod cosim;
pub mod error;
pub mod geometry;
pub mod hash;
pub mod implants;
pub mod lab;
pub mod ligament;
pub mod lua;
pub mod math;
pub mod micromotion;
pub mod multibody;
pub mod output;
pub mod plot;
pub mod profile;
pub mod protocol;
pub mod provenance;
pub mod report;
pub mod rig;
pub mod solver;
pub mod study;
pub mod testframe;
// Replays and the 3D viewer (issue 10).
pub mod view;

pub use provenance::build_id;
