//! Named regions of a mesh (medial / lateral condyle, cam, spine, ...):
//! a per-triangle label, assigned by generators directly or by rules given
//! in a model file (coordinate sign or range, bounding box, connected
//! component, normal direction).

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::geometry::Mesh;

/// Label of a triangle that belongs to no region.
pub const NO_REGION: u16 = u16::MAX;

/// Per-triangle region labels plus the region names.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionMap {
    names: Vec<String>,
    face_region: Vec<u16>,
}

impl RegionMap {
    /// Build from names and per-face labels (each label indexes `names` or is
    /// [`NO_REGION`]). Every named region must own at least one triangle.
    pub fn new(mesh_name: &str, names: Vec<String>, face_region: Vec<u16>) -> Result<RegionMap> {
        for (f, &r) in face_region.iter().enumerate() {
            if r != NO_REGION && r as usize >= names.len() {
                return Err(Error::mesh(
                    mesh_name,
                    format!("triangle {f}"),
                    format!("region label {r} out of range; expected one of {} regions", names.len()),
                ));
            }
        }
        for (i, n) in names.iter().enumerate() {
            if !face_region.iter().any(|&r| r as usize == i) {
                return Err(Error::mesh(
                    mesh_name,
                    format!("region `{n}`"),
                    "is empty; expected its rule to select at least one triangle",
                ));
            }
        }
        Ok(RegionMap { names, face_region })
    }

    /// Every triangle in one region.
    pub fn single(name: &str, num_faces: usize) -> RegionMap {
        RegionMap {
            names: vec![name.to_string()],
            face_region: vec![0; num_faces],
        }
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }
    pub fn face_region(&self) -> &[u16] {
        &self.face_region
    }
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
    /// Triangles of region `r`.
    pub fn faces(&self, r: usize) -> Vec<usize> {
        self.face_region
            .iter()
            .enumerate()
            .filter(|(_, &l)| l as usize == r)
            .map(|(f, _)| f)
            .collect()
    }

    /// Apply region specs to a mesh: a triangle joins the first spec all of
    /// whose rules hold for it. `source` names the model file in errors.
    pub fn from_rules(mesh: &Mesh, specs: &[RegionSpec], source: &str) -> Result<RegionMap> {
        let _ = (mesh, specs, source);
        Err(Error::Model {
            file: source.to_string(),
            message: "region rules are not available yet".into(),
        })
    }
}

/// Coordinate axis of the implant frame.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

/// A named region and the rules (all must hold) that select its triangles.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    pub name: String,
    pub rules: Vec<RegionRule>,
}

/// One test on a triangle (evaluated on its centroid / normal).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "rule", rename_all = "snake_case", deny_unknown_fields)]
pub enum RegionRule {
    /// Centroid coordinate along `axis` within [min, max] (either may be absent).
    Coordinate {
        axis: Axis,
        min: Option<f64>,
        max: Option<f64>,
    },
    /// Centroid inside an axis-aligned box, metres.
    Box { min: [f64; 3], max: [f64; 3] },
    /// Triangle belongs to the `rank`-th largest (by area, 0 = largest)
    /// edge-connected component.
    Component { rank: usize },
    /// Face normal within `max_angle_deg` of `direction`.
    Normal { direction: [f64; 3], max_angle_deg: f64 },
}
