//! Test protocols: what is driven, how, and for how long ([`spec`]), the
//! time profiles that drive it ([`profile`]) and the engine that runs it
//! ([`exec`]).

pub mod exec;
pub mod profile;
pub mod spec;
pub mod stepper;
