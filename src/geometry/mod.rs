//! Geometry: triangle meshes, their file formats, named regions, parametric
//! implant generators and the spring layer placed on articular surfaces.
//!
//! tkr implant frame (every mesh is placed in it at load time): origin at the
//! implant's reference point, +X anterior, +Y superior (proximal), +Z lateral
//! for a right knee (so the frame is right-handed). Units are metres.

pub mod closest;
pub mod implant;
pub mod mesh;
pub mod obj;
pub mod regions;
pub mod shapes;
pub mod source;
pub mod springs;
pub mod stl;

pub use mesh::Mesh;
pub use regions::{RegionMap, RegionRule};

use std::path::Path;

use crate::error::{Error, Result};

/// Load a mesh file, choosing the reader by extension (`.stl` binary or
/// ASCII, `.obj`; case-insensitive).
pub fn load_mesh(path: &Path) -> Result<Mesh> {
    load_mesh_traced(path, &mut Vec::new())
}

/// [`load_mesh`], recording the file read in `inputs`.
pub fn load_mesh_traced(
    path: &Path,
    inputs: &mut Vec<crate::provenance::InputFile>,
) -> Result<Mesh> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let name = path.display().to_string();
    match ext.as_deref() {
        Some("stl") => stl::parse_stl(&crate::provenance::read_input(path, inputs)?, &name),
        Some("obj") => obj::parse_obj(
            &String::from_utf8_lossy(&crate::provenance::read_input(path, inputs)?),
            &name,
        ),
        other => Err(Error::format(
            name,
            "file name",
            format!(
                "unknown mesh file extension {}; expected `.stl` or `.obj`",
                other.map_or("(none)".to_string(), |e| format!("`.{e}`"))
            ),
        )),
    }
}

/// One implant part ready for simulation: its mesh in the tkr implant frame
/// and the named regions its triangles belong to.
#[derive(Clone, Debug)]
pub struct Component {
    pub mesh: Mesh,
    pub regions: RegionMap,
}
