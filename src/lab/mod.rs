//! Lab toolkit: the processing a lab runs on measured bench data next to tkr
//! (MODEL_SPEC section 6, issue 8). It owns motion-capture file I/O
//! ([`trc`]), zero-phase filtering and gap handling ([`filter`]), rigid
//! marker-cluster fits and Euler ZYX ([`rigid`]), anatomical frames and
//! Grood-Suntay joint coordinates ([`jcs`]), joint angles of a whole marker
//! trial ([`trial`]), implant registration and the digitising wand
//! ([`register`]), contact from measured kinematics ([`contact`]),
//! micromotion from three displacement sensors ([`micromotion`]), replay of
//! measured kinematics on the simulated implant ([`replay`]), synthetic
//! trials with known answers ([`synthetic`]) and the CLI glue ([`cli`]).
//!
//! Everything inside is SI (m, s, rad); files in mm are converted on read.
//! Formats and conventions: `docs/toolkit.md`.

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
