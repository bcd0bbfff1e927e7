//! The co-simulation face of the engine (FMI 2.0 Co-Simulation): the
//! variable table and the files generated from it ([`variables`]), the
//! instance state machine in safe Rust ([`instance`]), the layouts of its
//! saved states ([`state`]) and the packaging of `tkr.fmu` ([`package`]). The C ABI in `fmu/` is glue over these.

pub mod instance;
pub mod package;
pub mod state;
pub mod variables;
