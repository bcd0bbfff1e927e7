//! Geometry: triangle meshes, their file formats, named regions, parametric
//! implant generators and the spring layer placed on articular surfaces.
//!
//! tkr implant frame (every mesh is placed in it at load time): origin at the
//! implant's reference point, +X anterior, +Y superior (proximal), +Z lateral
//! for a right knee (so the frame is right-handed). Units are metres.

pub mod implant;
pub mod mesh;
pub mod obj;
pub mod regions;
pub mod springs;
pub mod stl;

pub use mesh::Mesh;
pub use regions::{RegionMap, RegionRule};

/// One implant part ready for simulation: its mesh in the tkr implant frame
/// and the named regions its triangles belong to.
#[derive(Clone, Debug)]
pub struct Component {
    pub mesh: Mesh,
    pub regions: RegionMap,
}
