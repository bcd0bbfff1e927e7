//! Names and parameters of the ASTM F1223-style test frame
//! (`models/frames/astm_f1223.toml`, MODEL_SPEC 1.1-1.2).
//!
//! Two chains from ground. Femur side: `axial_carriage` (slider `si`),
//! `ie_yoke` (pin `ie`), `vv_yoke` (universal `vv`, `arm_deflection`),
//! `fe_block` (pin `fe`), `femoral_component` (ball `placement_x/y/z`).
//! Tibia side: `ap_carriage` (slider `ap`), `ml_carriage` (slider `ml`),
//! `tibial_insert` (slider `insert_si`).

use std::path::{Path, PathBuf};

use crate::error::{require_non_negative, Error, Result};
use crate::math::Vec3;

use super::model::MultibodyBuilder;

/// The frame model file, built in: a distributed binary (the FMU) carries no
/// source tree. Edit `models/frames/astm_f1223.toml` and rebuild.
pub const BUILTIN: &str = include_str!("../../models/frames/astm_f1223.toml");

/// Path of the frame model file inside the source tree (names it in messages).
pub fn default_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/frames/astm_f1223.toml")
}

pub const COORD_SI: &str = "si";
pub const COORD_IE: &str = "ie";
pub const COORD_VV: &str = "vv";
pub const COORD_ARM_DEFLECTION: &str = "arm_deflection";
pub const COORD_FE: &str = "fe";
pub const COORD_AP: &str = "ap";
pub const COORD_ML: &str = "ml";
pub const COORD_INSERT_SI: &str = "insert_si";
pub const COORD_PLACEMENT: [&str; 3] = ["placement_x", "placement_y", "placement_z"];
pub const BODY_FEMORAL: &str = "femoral_component";
pub const BODY_INSERT: &str = "tibial_insert";
pub const JOINT_VV: &str = "vv_universal";
pub const JOINT_FE: &str = "fe_pin";

fn missing(what: &str) -> Error {
    Error::parameter(
        "astm_f1223 frame",
        what,
        "missing",
        "the joint / coordinate of models/frames/astm_f1223.toml",
    )
}

/// Put the VV axis (centre of the universal joint) `height` metres proximal
/// (+Y) to the FE axis centre. MODEL_SPEC 1.2: 0.128 m; the secondary-DOF
/// study moves it +-0.05 m. Zero puts the universal joint's centre on the
/// FE axis (the two joints stay distinct in the chain, so nothing becomes
/// singular); a negative height would put it distal to the FE axis, where
/// no F1223 fixture has it.
pub fn set_vv_axis_height(b: &mut MultibodyBuilder, height: f64) -> Result<()> {
    require_non_negative("astm_f1223 frame", "vv_axis_height", height)?;
    let fe = b
        .joint_mut(JOINT_FE)
        .ok_or_else(|| missing(JOINT_FE))?
        .parent_frame
        .translation
        .vector;
    let j = b.joint_mut(JOINT_VV).ok_or_else(|| missing(JOINT_VV))?;
    let p = fe + Vec3::new(0.0, height, 0.0);
    j.parent_frame.translation.vector = p;
    j.child_frame.translation.vector = p;
    Ok(())
}

/// Torsional stiffness of the fixture-compliance hinge (N m/rad); 0 makes
/// it free, use `Locked(0)` for a rigid arm.
pub fn set_arm_stiffness(b: &mut MultibodyBuilder, k: f64) -> Result<()> {
    require_non_negative("astm_f1223 frame", "arm_stiffness", k)?;
    b.coord_mut(COORD_ARM_DEFLECTION)
        .ok_or_else(|| missing(COORD_ARM_DEFLECTION))?
        .stiffness = k;
    Ok(())
}
