//! Serde schema of multibody model files (`models/frames/*.toml`), SI units.
//!
//! ```toml
//! name = "..."
//! gravity = [0.0, -9.81, 0.0]          # m/s^2, world frame (default)
//! [[body]]
//! name = "b1"
//! mass = 4.0                           # kg
//! com = [0.0, 0.2, 0.0]                # m, body frame (default origin)
//! inertia = [0.0166, 0.0021, 0.0166]   # Ixx, Iyy, Izz about the COM, kg m^2
//! inertia_products = [0, 0, 0]         # Ixy, Ixz, Iyz (default 0)
//! [[joint]]
//! name = "j1"
//! type = "slider"                      # slider | pin | universal | ball | fixed
//! parent = "ground"
//! child = "b1"
//! at = [0, 0.15, 0]                    # shorthand: both frames' position
//! parent_frame = { position = [..], rotation = [..] }  # rotation vector, rad
//! child_frame = { position = [..], rotation = [..] }
//! [[joint.coord]]
//! name = "si"
//! axis = [0, 1, 0]                     # unit; ball axes default to x, y, z
//! damping = 28.0                       # N s/m or N m s/rad
//! stiffness = 0.0                      # N/m or N m/rad
//! rest = 0.0                           # m or rad
//! initial = 0.0                        # m or rad
//! locked = false                       # default mode Locked(initial)
//! ```

use std::path::Path;

use nalgebra::{Matrix3, Translation3, UnitQuaternion};
use serde::Deserialize;

use crate::error::{Error, Result};
use crate::math::{Pose, Vec3};

use super::model::{BodySpec, CoordSpec, JointKind, JointSpec, MultibodyBuilder, MultibodyModel};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MultibodyFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default = "default_gravity")]
    pub gravity: [f64; 3],
    #[serde(default)]
    pub body: Vec<BodyFile>,
    #[serde(default)]
    pub joint: Vec<JointFile>,
}

fn default_gravity() -> [f64; 3] {
    [0.0, -9.81, 0.0]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyFile {
    pub name: String,
    pub mass: f64,
    #[serde(default)]
    pub com: [f64; 3],
    pub inertia: [f64; 3],
    #[serde(default)]
    pub inertia_products: [f64; 3],
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameFile {
    #[serde(default)]
    pub position: [f64; 3],
    /// Rotation vector (axis times angle), rad.
    #[serde(default)]
    pub rotation: [f64; 3],
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum JointKindFile {
    Slider,
    Pin,
    Universal,
    Ball,
    Fixed,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointFile {
    pub name: String,
    #[serde(rename = "type")]
    pub kind: JointKindFile,
    pub parent: String,
    pub child: String,
    /// Both frames at this position (added to `parent_frame` / `child_frame`
    /// positions).
    #[serde(default)]
    pub at: [f64; 3],
    #[serde(default)]
    pub parent_frame: FrameFile,
    #[serde(default)]
    pub child_frame: FrameFile,
    #[serde(default)]
    pub coord: Vec<CoordFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoordFile {
    pub name: String,
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
    #[serde(default)]
    pub damping: f64,
    #[serde(default)]
    pub stiffness: f64,
    #[serde(default)]
    pub rest: f64,
    #[serde(default)]
    pub initial: f64,
    #[serde(default)]
    pub locked: bool,
}

fn pose(f: &FrameFile, at: &[f64; 3]) -> Pose {
    let t = Vec3::from(f.position) + Vec3::from(*at);
    Pose::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_scaled_axis(Vec3::from(f.rotation)),
    )
}

impl MultibodyFile {
    /// Parse TOML text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<MultibodyFile> {
        toml::from_str(text).map_err(|e| Error::Model {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    /// The builder (not yet validated: call `compile`).
    pub fn to_builder(&self, file: &str) -> Result<MultibodyBuilder> {
        let mut b = MultibodyBuilder::new(if self.name.is_empty() {
            file
        } else {
            &self.name
        });
        b.gravity(Vec3::from(self.gravity));
        for body in &self.body {
            let [ixx, iyy, izz] = body.inertia;
            let [ixy, ixz, iyz] = body.inertia_products;
            b.add_body(BodySpec {
                name: body.name.clone(),
                mass: body.mass,
                com: Vec3::from(body.com),
                inertia: Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz),
            });
        }
        for j in &self.joint {
            let kind = match j.kind {
                JointKindFile::Slider => JointKind::Slider,
                JointKindFile::Pin => JointKind::Pin,
                JointKindFile::Universal => JointKind::Universal,
                JointKindFile::Ball => JointKind::Ball,
                JointKindFile::Fixed => JointKind::Fixed,
            };
            let mut coords = Vec::new();
            for (k, c) in j.coord.iter().enumerate() {
                let axis = match (c.axis, kind) {
                    (Some(a), _) => Vec3::from(a),
                    (None, JointKind::Ball) if k < 3 => {
                        let mut a = Vec3::zeros();
                        a[k] = 1.0;
                        a
                    }
                    (None, _) => {
                        return Err(Error::Model {
                            file: file.to_string(),
                            message: format!(
                                "joint `{}`: coordinate `{}`: missing `axis` (a unit vector in the \
                                 joint frame; only ball joints default to x, y, z)",
                                j.name, c.name
                            ),
                        })
                    }
                };
                coords.push(CoordSpec {
                    name: c.name.clone(),
                    axis,
                    damping: c.damping,
                    stiffness: c.stiffness,
                    rest: c.rest,
                    initial: c.initial,
                    locked: c.locked,
                });
            }
            b.add_joint(JointSpec {
                name: j.name.clone(),
                kind,
                parent: j.parent.clone(),
                child: j.child.clone(),
                parent_frame: pose(&j.parent_frame, &j.at),
                child_frame: pose(&j.child_frame, &j.at),
                coords,
            });
        }
        Ok(b)
    }
}

impl MultibodyBuilder {
    /// Builder from TOML text (`path` names it in errors).
    pub fn from_toml(text: &str, path: &Path) -> Result<MultibodyBuilder> {
        let file = path.display().to_string();
        MultibodyFile::parse(text, &file)?.to_builder(&file)
    }

    /// Builder from a model file, to adjust parameters before `compile`.
    pub fn load(path: &Path) -> Result<MultibodyBuilder> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        MultibodyBuilder::from_toml(&text, path)
    }
}

impl MultibodyModel {
    /// Load and compile a model file; validation errors name the file.
    pub fn load(path: &Path) -> Result<MultibodyModel> {
        let b = MultibodyBuilder::load(path)?;
        b.compile().map_err(|e| match e {
            Error::Parameter {
                context,
                name,
                value,
                expected,
            } => Error::Parameter {
                context: format!("{}: {context}", path.display()),
                name,
                value,
                expected,
            },
            other => other,
        })
    }
}
