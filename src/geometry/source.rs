//! Mesh-based implant parts in model files: where the mesh file is, how it
//! is placed in the tkr implant frame and how its regions are selected.
//!
//! Placement maps a file vertex `p` (file units) to
//! `x = R (scale p) + translate`, with `R = Rz(c) Ry(b) Rx(a)` for
//! `rotate_deg = [a, b, c]`: a rotation about the fixed X axis first, then
//! about the fixed Y axis, then about the fixed Z axis. The tkr implant
//! frame is +X anterior, +Y superior, +Z lateral (right knee), metres.
//! Region rules are evaluated on the placed mesh, i.e. in the tkr frame.

use std::path::Path;

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::geometry::regions::RegionSpec;
use crate::geometry::{load_mesh_traced, Component, Mesh, RegionMap};
use crate::math::{rot_x, rot_y, rot_z, Pose, Pt3, Vec3};

/// Region name given to every triangle when a part lists no regions and
/// [`MeshSource::build`] is used.
pub const DEFAULT_REGION: &str = "surface";

/// A mesh-based implant part as written in a model TOML table.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSource {
    /// Mesh file (`.stl` or `.obj`), relative to the model file's folder.
    pub mesh: String,
    /// Factor from file units to metres (1 for metres, 0.001 for mm).
    #[serde(default = "one")]
    pub scale: f64,
    /// Rotations about the fixed X, then Y, then Z axes, degrees.
    #[serde(default)]
    pub rotate_deg: [f64; 3],
    /// Translation in metres, applied after the rotation.
    #[serde(default)]
    pub translate: [f64; 3],
    /// Reverse every triangle's winding (and so its normal) after loading.
    #[serde(default)]
    pub flip_normals: bool,
    /// Region specs, evaluated in the tkr implant frame (after placement).
    #[serde(default)]
    pub regions: Vec<RegionSpec>,
}

fn one() -> f64 {
    1.0
}

impl MeshSource {
    /// Load and place the mesh; with no regions listed every triangle goes to
    /// one region named [`DEFAULT_REGION`]. `context` names the model file
    /// and table in errors.
    pub fn build(&self, base_dir: &Path, context: &str) -> Result<Component> {
        self.build_with_default(base_dir, context, DEFAULT_REGION)
    }

    /// As [`MeshSource::build`], naming the single region `default_region`
    /// when no regions are listed.
    pub fn build_with_default(
        &self,
        base_dir: &Path,
        context: &str,
        default_region: &str,
    ) -> Result<Component> {
        self.build_traced(base_dir, context, default_region, &mut Vec::new())
    }

    /// As [`MeshSource::build_with_default`], recording the mesh file read
    /// in `inputs`.
    pub fn build_traced(
        &self,
        base_dir: &Path,
        context: &str,
        default_region: &str,
        inputs: &mut Vec<crate::provenance::InputFile>,
    ) -> Result<Component> {
        let pose = self.placement(context)?;
        let path = base_dir.join(&self.mesh);
        // The model file and table in front: a bad mesh file is then traced
        // to the model that names it.
        let raw = load_mesh_traced(&path, inputs).map_err(|e| e.context(context))?;
        let mesh =
            place(&raw, self.scale, &pose, self.flip_normals).map_err(|e| e.context(context))?;
        let regions = if self.regions.is_empty() {
            RegionMap::single(default_region, mesh.num_triangles())
        } else {
            RegionMap::from_rules(&mesh, &self.regions, context)?
        };
        Ok(Component { mesh, regions })
    }

    /// The rigid part of the placement (rotation, then translation), after
    /// validating `scale`, `rotate_deg` and `translate`.
    pub fn placement(&self, context: &str) -> Result<Pose> {
        crate::error::require_positive(context, "scale", self.scale)?;
        for k in 0..3 {
            for (name, v) in [
                ("rotate_deg", self.rotate_deg[k]),
                ("translate", self.translate[k]),
            ] {
                if !v.is_finite() {
                    return Err(Error::parameter(
                        context,
                        format!("{name}[{k}]"),
                        v,
                        "a finite number",
                    ));
                }
            }
        }
        let [a, b, c] = self.rotate_deg.map(f64::to_radians);
        let rotation = rot_z(c) * rot_y(b) * rot_x(a);
        Ok(Pose::from_parts(
            Vec3::from(self.translate).into(),
            rotation,
        ))
    }
}

/// `x = pose (scale p)` for every vertex, optionally reversing the winding;
/// the result is validated again (scaling can only change the zero-area test
/// by rounding).
fn place(mesh: &Mesh, scale: f64, pose: &Pose, flip: bool) -> Result<Mesh> {
    let vertices: Vec<Pt3> = mesh
        .vertices()
        .iter()
        .map(|p| pose * Pt3::from(p.coords * scale))
        .collect();
    let mut triangles = mesh.triangles().to_vec();
    if flip {
        for t in &mut triangles {
            t.swap(1, 2);
        }
    }
    Mesh::new(mesh.name(), vertices, triangles)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn src(rotate_deg: [f64; 3]) -> MeshSource {
        MeshSource {
            mesh: String::new(),
            scale: 1.0,
            rotate_deg,
            translate: [0.0; 3],
            flip_normals: false,
            regions: Vec::new(),
        }
    }

    #[test]
    fn rotations_are_about_fixed_axes_x_then_y_then_z() {
        // X by 90 sends +Y to +Z; then Y by 90 sends +Z to +X.
        let pose = src([90.0, 90.0, 0.0]).placement("t").unwrap();
        let v = pose * Pt3::new(0.0, 1.0, 0.0);
        assert!((v - Pt3::new(1.0, 0.0, 0.0)).norm() < 1e-12, "{v}");
        // 180 about Y: +X (posterior, DM local) to -X (posterior, tkr).
        let pose = src([0.0, 180.0, 0.0]).placement("t").unwrap();
        let v = pose * Pt3::new(1.0, 2.0, 3.0);
        assert!((v - Pt3::new(-1.0, 2.0, -3.0)).norm() < 1e-12, "{v}");
    }

    #[test]
    fn bad_placement_parameters_are_named() {
        let mut s = src([0.0, f64::NAN, 0.0]);
        let e = s.placement("m.toml [femoral]").unwrap_err().to_string();
        assert!(
            e.contains("m.toml [femoral]") && e.contains("rotate_deg[1]"),
            "{e}"
        );
        s.rotate_deg = [0.0; 3];
        s.scale = 0.0;
        let e = s.placement("m.toml [femoral]").unwrap_err().to_string();
        assert!(e.contains("scale"), "{e}");
    }

    #[test]
    fn toml_schema_rejects_unknown_fields_and_fills_defaults() {
        let s: MeshSource = toml::from_str("mesh = \"a.stl\"").unwrap();
        assert_eq!(
            (s.scale, s.rotate_deg, s.flip_normals),
            (1.0, [0.0; 3], false)
        );
        assert!(toml::from_str::<MeshSource>("mesh = \"a.stl\"\nscael = 2.0").is_err());
    }
}
