//! Lab toolkit: the processing a lab runs on measured bench data next to tkr
//! (MODEL_SPEC section 6, issue 8). It owns motion-capture file I/O
//! ([`trc`]), zero-phase filtering and gap handling ([`filter`]), rigid
//! marker-cluster fits ([`rigid`]), joint coordinate systems and
//! Grood-Suntay angles ([`jcs`]), implant registration ([`register`]),
//! contact from measured kinematics ([`contact`]), micromotion from three
//! displacement sensors ([`micromotion`]) and the CLI glue ([`cli`]).
//!
//! Everything inside is SI (m, s, rad); files in mm are converted on read.
//! Formats and conventions: `docs/lab.md`.

pub mod cli;
pub mod contact;
pub mod filter;
pub mod jcs;
pub mod micromotion;
pub mod register;
pub mod replay;
pub mod rigid;
pub mod synthetic;
pub mod trc;
pub mod trial;
