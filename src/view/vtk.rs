//! VTK PolyData time series for ParaView (VTK XML file formats, "PolyData"
//! and the "Collection" of a `.pvd`): one `frame_NNNN.vtp` per kept frame
//! with one Piece per display mesh in world coordinates (m) and the point
//! array `pressure` (Pa, 0 off contact), one Piece of force lines with the
//! cell array `force` (N), and `replay.pvd` listing the frames with their
//! times (s). ASCII data: diffable and readable by any XML tool.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::view::scene::Scene;
use crate::view::write_atomic;

fn piece(
    out: &mut String,
    points: &[[f64; 3]],
    polys: &[[u32; 3]],
    lines: &[[u32; 2]],
    point_data: Option<(&str, &[f64])>,
    cell_data: Option<(&str, &[f64])>,
) {
    let _ = writeln!(
        out,
        "    <Piece NumberOfPoints=\"{}\" NumberOfVerts=\"0\" NumberOfLines=\"{}\" NumberOfStrips=\"0\" NumberOfPolys=\"{}\">",
        points.len(),
        lines.len(),
        polys.len()
    );
    let array = |out: &mut String,
                 ty: &str,
                 name: &str,
                 comps: usize,
                 vals: &mut dyn Iterator<Item = String>| {
        let _ = write!(
            out,
            "        <DataArray type=\"{ty}\" Name=\"{name}\" NumberOfComponents=\"{comps}\" format=\"ascii\">"
        );
        for (i, v) in vals.enumerate() {
            if i > 0 {
                out.push(' ');
            }
            out.push_str(&v);
        }
        out.push_str("</DataArray>\n");
    };
    if let Some((name, v)) = point_data {
        let _ = writeln!(out, "      <PointData Scalars=\"{name}\">");
        array(
            out,
            "Float32",
            name,
            1,
            &mut v.iter().map(|x| format!("{}", *x as f32)),
        );
        out.push_str("      </PointData>\n");
    }
    if let Some((name, v)) = cell_data {
        let _ = writeln!(out, "      <CellData Scalars=\"{name}\">");
        array(
            out,
            "Float32",
            name,
            1,
            &mut v.iter().map(|x| format!("{}", *x as f32)),
        );
        out.push_str("      </CellData>\n");
    }
    out.push_str("      <Points>\n");
    array(
        out,
        "Float32",
        "Points",
        3,
        &mut points.iter().flatten().map(|x| format!("{}", *x as f32)),
    );
    out.push_str("      </Points>\n");
    for (tag, cells, n) in [
        (
            "Lines",
            lines.iter().flat_map(|l| l.to_vec()).collect::<Vec<u32>>(),
            2,
        ),
        (
            "Polys",
            polys.iter().flat_map(|t| t.to_vec()).collect::<Vec<u32>>(),
            3,
        ),
    ] {
        let _ = writeln!(out, "      <{tag}>");
        array(
            out,
            "Int32",
            "connectivity",
            1,
            &mut cells.iter().map(|c| c.to_string()),
        );
        array(
            out,
            "Int32",
            "offsets",
            1,
            &mut (1..=cells.len() / n).map(|k| (k * n).to_string()),
        );
        let _ = writeln!(out, "      </{tag}>");
    }
    out.push_str("    </Piece>\n");
}

/// The `.vtp` text of kept frame `k`.
pub fn frame_vtp(scene: &Scene, k: usize) -> String {
    let mut out = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"PolyData\" version=\"1.0\" byte_order=\"LittleEndian\">\n  <PolyData>\n",
    );
    for m in &scene.meshes {
        let pose = scene.pose(m, k);
        let pts: Vec<[f64; 3]> = m
            .mesh
            .positions
            .iter()
            .map(|p| {
                let w = pose * crate::math::Pt3::new(p[0], p[1], p[2]);
                [w.x, w.y, w.z]
            })
            .collect();
        let mut pressure = scene.vertex_pressure(m, k);
        if pressure.is_empty() {
            pressure = vec![0.0; pts.len()];
        }
        piece(
            &mut out,
            &pts,
            &m.mesh.triangles,
            &[],
            Some(("pressure", &pressure)),
            None,
        );
    }
    let fr = &scene.replay.frames[scene.frames[k]];
    if !fr.lines.is_empty() {
        let pts: Vec<[f64; 3]> = fr
            .lines
            .iter()
            .flat_map(|(a, b, _)| [[a.x, a.y, a.z], [b.x, b.y, b.z]])
            .collect();
        let segs: Vec<[u32; 2]> = (0..fr.lines.len() as u32)
            .map(|i| [2 * i, 2 * i + 1])
            .collect();
        let force: Vec<f64> = fr.lines.iter().map(|l| l.2).collect();
        piece(&mut out, &pts, &[], &segs, None, Some(("force", &force)));
    }
    out.push_str("  </PolyData>\n</VTKFile>\n");
    out
}

/// Write the series into `dir`: `frame_NNNN.vtp` and `replay.pvd`
/// (returned). Each file through a temporary and a rename.
pub fn write_series(scene: &Scene, dir: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let mut pvd = String::from(
        "<?xml version=\"1.0\"?>\n<VTKFile type=\"Collection\" version=\"1.0\" byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for k in 0..scene.frames.len() {
        let name = format!("frame_{k:04}.vtp");
        write_atomic(&dir.join(&name), frame_vtp(scene, k).as_bytes())?;
        let t = scene.replay.frames[scene.frames[k]].t;
        let _ = writeln!(
            pvd,
            "    <DataSet timestep=\"{t}\" group=\"\" part=\"0\" file=\"{name}\"/>"
        );
    }
    pvd.push_str("  </Collection>\n</VTKFile>\n");
    let path = dir.join("replay.pvd");
    write_atomic(&path, pvd.as_bytes())?;
    Ok(path)
}
