//! Model files (TOML under `models/`) compiled into ready-to-use models.

pub mod implant;
