//! Test protocols: what is driven, how, and for how long.

pub mod profile;
