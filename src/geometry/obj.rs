//! Wavefront OBJ reading (geometry only).
//!
//! Understood statements: `v x y z [w]` (the optional weight `w` is ignored)
//! and `f v1 v2 v3 ...` whose corners are `i`, `i/t`, `i//n` or `i/t/n`.
//! Indices are 1-based; a negative index counts back from the last vertex
//! defined so far (`-1` is the latest). Polygons with more than three corners
//! are fan-triangulated around their first corner (exact for the convex
//! polygons exporters write). Every other statement (`vn`, `vt`, `g`, `o`,
//! `s`, `usemtl`, `mtllib`, `l`, comments after `#`, ...) is ignored. The
//! file is already indexed, so vertices are not welded. Errors name the line.

use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::Mesh;
use crate::math::Pt3;

/// Read an OBJ file into a validated mesh named after the path.
pub fn read_obj(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_obj(
        &String::from_utf8_lossy(&bytes),
        &path.display().to_string(),
    )
}

/// Parse OBJ text. `name` names the source in errors and becomes the mesh
/// name.
pub fn parse_obj(text: &str, name: &str) -> Result<Mesh> {
    let mut verts: Vec<Pt3> = Vec::new();
    let mut tris: Vec<[u32; 3]> = Vec::new();
    // Source line of each triangle, to name it in geometric errors.
    let mut tri_line: Vec<usize> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let loc = format!("line {line_no}");
        let content = raw.split('#').next().unwrap_or("");
        let mut tok = content.split_whitespace();
        match tok.next() {
            Some("v") => {
                let mut c = [0.0; 3];
                for (j, axis) in ["x", "y", "z"].iter().enumerate() {
                    let Some(t) = tok.next() else {
                        return Err(Error::format(
                            name,
                            &loc,
                            format!(
                                "vertex {}: missing {axis} coordinate; expected `v x y z [w]`",
                                verts.len() + 1
                            ),
                        ));
                    };
                    let v: f64 = t.parse().map_err(|_| {
                        Error::format(
                            name,
                            &loc,
                            format!(
                                "vertex {}: {axis} coordinate `{t}` is not a number; expected a decimal number",
                                verts.len() + 1
                            ),
                        )
                    })?;
                    if !v.is_finite() {
                        return Err(Error::format(
                            name,
                            &loc,
                            format!(
                                "vertex {}: {axis} coordinate `{t}` is not finite; expected a finite number",
                                verts.len() + 1
                            ),
                        ));
                    }
                    c[j] = v;
                }
                if let Some(w) = tok.next() {
                    if w.parse::<f64>().is_err() {
                        return Err(Error::format(
                            name,
                            &loc,
                            format!(
                                "vertex {}: weight `{w}` is not a number; expected `v x y z [w]`",
                                verts.len() + 1
                            ),
                        ));
                    }
                }
                if let Some(extra) = tok.next() {
                    return Err(Error::format(
                        name,
                        &loc,
                        format!(
                            "vertex {}: unexpected `{extra}`; expected `v x y z [w]`",
                            verts.len() + 1
                        ),
                    ));
                }
                verts.push(Pt3::new(c[0], c[1], c[2]));
            }
            Some("f") => {
                let mut corners = Vec::with_capacity(4);
                for t in tok {
                    corners.push(face_index(t, verts.len(), name, &loc)?);
                }
                if corners.len() < 3 {
                    return Err(Error::format(
                        name,
                        &loc,
                        format!("face has {} corners; expected at least 3", corners.len()),
                    ));
                }
                for k in 1..corners.len() - 1 {
                    tris.push([corners[0], corners[k], corners[k + 1]]);
                    tri_line.push(line_no);
                }
            }
            _ => {}
        }
    }
    Mesh::new(name, verts, tris).map_err(|e| with_line(e, &tri_line))
}

/// Resolve one face corner (`i`, `i/t`, `i//n`, `i/t/n`) to a 0-based vertex
/// index, given `n` vertices defined so far.
fn face_index(token: &str, n: usize, name: &str, loc: &str) -> Result<u32> {
    let mut parts = token.split('/');
    let first = parts.next().unwrap_or("");
    let rest: Vec<&str> = parts.collect();
    let bad_form = || {
        Error::format(
            name,
            loc,
            format!("face corner `{token}` is malformed; expected `i`, `i/t`, `i//n` or `i/t/n` with integer indices"),
        )
    };
    if rest.len() > 2
        || rest
            .iter()
            .any(|p| !p.is_empty() && p.parse::<i64>().is_err())
    {
        return Err(bad_form());
    }
    if rest.len() == 1 && rest[0].is_empty() {
        return Err(bad_form()); // `i/`
    }
    let i: i64 = first.parse().map_err(|_| bad_form())?;
    let resolved = if i > 0 {
        i - 1
    } else if i < 0 {
        n as i64 + i
    } else {
        -1
    };
    if resolved < 0 || resolved >= n as i64 || resolved > u32::MAX as i64 {
        return Err(Error::format(
            name,
            loc,
            format!(
                "face corner `{token}`: vertex index {i} is out of range; expected 1..={n} or -{n}..=-1 \
                 ({n} vertices defined so far)"
            ),
        ));
    }
    Ok(resolved as u32)
}

/// Add the source line to a mesh error that names a triangle.
fn with_line(e: Error, tri_line: &[usize]) -> Error {
    match e {
        Error::Mesh {
            mesh,
            element,
            message,
        } => {
            let line = element
                .strip_prefix("triangle ")
                .and_then(|t| t.parse::<usize>().ok())
                .and_then(|t| tri_line.get(t));
            let element = match line {
                Some(l) => format!("{element} (face on line {l})"),
                None => element,
            };
            Error::Mesh {
                mesh,
                element,
                message,
            }
        }
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quad_with_all_corner_forms() {
        let text = "# quad\nv 0 0 0\nv 1 0 0 1.0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\ng a\nf 1/1/1 2//1 3/1 -1\n";
        let m = parse_obj(text, "q.obj").unwrap();
        assert_eq!(m.num_triangles(), 2);
        assert!((m.total_area() - 1.0).abs() < 1e-15);
        assert!(m.mean_normal().z > 0.99);
    }

    #[test]
    fn bad_corners_name_the_line() {
        for (f, want) in [
            ("f 1 2 0", "out of range"),
            ("f 1 2 9", "out of range"),
            ("f 1 2 x", "malformed"),
            ("f 1 2", "at least 3"),
            ("f 1/2/3/4 2 3", "malformed"),
        ] {
            let text = format!("v 0 0 0\nv 1 0 0\nv 0 1 0\n{f}\n");
            let e = parse_obj(&text, "b.obj").unwrap_err().to_string();
            assert!(
                e.contains("b.obj") && e.contains("line 4") && e.contains(want),
                "{f}: {e}"
            );
        }
    }

    #[test]
    fn zero_area_face_names_triangle_and_line() {
        let text = "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 0 1 0\nf 1 2 4\nf 1 2 3\n";
        let e = parse_obj(text, "z.obj").unwrap_err().to_string();
        assert!(
            e.contains("triangle 1 (face on line 6)") && e.contains("zero area"),
            "{e}"
        );
    }
}
