//! Test protocols: what is driven, how, and for how long ([`spec`]), the
//! time profiles that drive it ([`profile`]) and the engine that runs it
//! ([`exec`]), one run at a time ([`stepper`]) or many ([`sweep`]).

pub mod exec;
pub use crate::profile;
pub mod spec;
pub mod stepper;
pub mod sweep;
