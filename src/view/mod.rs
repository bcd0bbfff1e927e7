//! Replays of runs (issue 10, docs/viewer.md): recording body poses and
//! per-spring contact pressures (`record`, opt-in), their file format
//! (`format`), the display scene built from a replay (`scene`: meshes
//! decimated to a triangle budget, pressures carried to display vertices,
//! frames subsampled to a size budget), and what is made of it: one
//! self-contained HTML viewer (`html`), an animated glTF binary (`glb`) and
//! a VTK PolyData time series (`vtk`).

pub mod decimate;
pub mod format;
pub mod glb;
pub mod html;
pub mod json;
pub mod record;
pub mod scene;
pub mod vtk;

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::view::format::Replay;
use crate::view::scene::{Budget, Scene};

/// What `tkr view` writes.
#[derive(Clone, Debug, Default)]
pub struct ViewOptions {
    /// The replay's name when the folder holds several.
    pub run: Option<String>,
    /// The HTML viewer (default `<run folder>/viewer.html` when no other
    /// output is asked for).
    pub html: Option<PathBuf>,
    /// An animated glTF binary.
    pub glb: Option<PathBuf>,
    /// A folder for the VTK series (`frame_NNNN.vtp`, `replay.pvd`).
    pub vtk: Option<PathBuf>,
    pub budget: Budget,
}

/// Budget of the VTK series: ASCII files, one per frame, so fewer frames
/// and triangles than the viewer.
pub const VTK_BUDGET: Budget = Budget {
    triangles_per_mesh: 10_000,
    max_frames: 100,
    motion_bytes: 4 << 20,
};

/// Read the replay of `run` (a run folder or a `.replay.toml`) and write
/// what `opts` asks for; returns the files written.
pub fn view(run: &Path, opts: &ViewOptions) -> Result<Vec<PathBuf>> {
    let header = Replay::find(run, opts.run.as_deref())?;
    let replay = Replay::read(&header)?;
    let mut wrote = Vec::new();
    let html = match (&opts.html, &opts.glb, &opts.vtk) {
        (Some(h), _, _) => Some(h.clone()),
        (None, None, None) => Some(
            header
                .parent()
                .unwrap_or(Path::new("."))
                .join("viewer.html"),
        ),
        _ => None,
    };
    if html.is_some() || opts.glb.is_some() {
        let scene = Scene::build(replay.clone(), opts.budget)?;
        if let Some(path) = &html {
            let page = html::viewer_html(&scene)?;
            write_atomic(path, page.as_bytes())?;
            wrote.push(path.clone());
        }
        if let Some(path) = &opts.glb {
            write_atomic(path, &glb::scene_glb(&scene)?)?;
            wrote.push(path.clone());
        }
    }
    if let Some(dir) = &opts.vtk {
        let scene = Scene::build(replay, VTK_BUDGET)?;
        wrote.push(vtk::write_series(&scene, dir)?);
    }
    Ok(wrote)
}

/// Write `bytes` to `path` through a temporary file in the same folder and a
/// rename, so a failure never leaves a half-written file under `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_else(|| "out".into());
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let r = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })();
    if let Err(e) = r {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(&tmp, e));
    }
    std::fs::rename(&tmp, path).map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        Error::io(path, e)
    })
}
