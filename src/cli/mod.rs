//! The command line's subcommands that carry more than argument parsing
//! (`tkr rig ...`, `tkr lab ...`): their clap definitions and the glue that
//! reads inputs, calls the engines and writes results. A front end: built
//! only with the `cli` feature (the `tkr` binary turns it on; tkr.fmu
//! links the library without it, so without clap).

pub mod lab;
pub mod rig;
