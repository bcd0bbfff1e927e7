//! STL reading (binary and ASCII) and writing.
//!
//! Binary STL: an 80-byte header, a little-endian `u32` facet count `n`, then
//! `n` records of 50 bytes (normal and three vertices as 12 `f32`, then a
//! 2-byte attribute field), so a binary file is exactly `84 + 50 n` bytes.
//! ASCII STL: `solid [name]`, then per facet `facet normal nx ny nz`,
//! `outer loop`, three `vertex x y z` lines, `endloop`, `endfacet`, and a
//! closing `endsolid [name]` (several solids may follow one another).
//!
//! Binary files may begin with the word "solid" (some exporters write it in
//! the header), so the format is decided by the size first: a file whose size
//! is `84 + 50 n` for the count `n` stored at byte 80 is binary; otherwise a
//! file that begins with `solid` and holds text (no NUL byte) is ASCII; any
//! other file is reported as a binary file of the wrong size.
//!
//! Stored normals and attribute bytes are ignored: [`Mesh`] computes normals
//! from the vertex winding (right-hand rule). Vertices are welded with
//! [`WELD_TOL`].

use std::io::Write;
use std::path::Path;

use crate::error::{Error, Result};
use crate::geometry::Mesh;
use crate::math::Pt3;

/// Weld tolerance, in the file's length unit (metres for tkr meshes): corners
/// closer than this become one vertex. STL repeats every shared corner with
/// bit-identical coordinates, and `f32` resolution on a 0.1 m part is about
/// 1e-8 m, so 1e-9 merges exact duplicates only and never two distinct
/// vertices of a realistic mesh (in metres or in millimetres).
pub const WELD_TOL: f64 = 1e-9;

const HEADER_LEN: usize = 80;
const RECORD_LEN: usize = 50;

/// Read an STL file (binary or ASCII) into a welded, validated mesh named
/// after the path.
pub fn read_stl(path: &Path) -> Result<Mesh> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_stl(&bytes, &path.display().to_string())
}

/// Parse STL content (binary or ASCII, detected as described in the module
/// header). `name` names the source in errors and becomes the mesh name.
pub fn parse_stl(bytes: &[u8], name: &str) -> Result<Mesh> {
    let soup = if is_binary(bytes) {
        parse_binary(bytes, name)?
    } else {
        let text = String::from_utf8_lossy(bytes);
        parse_ascii(&text, name)?
    };
    Mesh::from_soup(name, &soup, WELD_TOL)
}

/// Write a mesh as binary STL; normals are written from the winding, the
/// attribute field is zero. Coordinates are stored as `f32`.
pub fn write_stl(path: &Path, mesh: &Mesh) -> Result<()> {
    let n = u32::try_from(mesh.num_triangles()).map_err(|_| {
        Error::format(
            path.display().to_string(),
            "facet count",
            format!(
                "mesh has {} triangles; expected at most {} for binary STL",
                mesh.num_triangles(),
                u32::MAX
            ),
        )
    })?;
    let mut out = Vec::with_capacity(HEADER_LEN + 4 + RECORD_LEN * mesh.num_triangles());
    // The header must not start with "solid" so that readers that sniff the
    // first bytes do not take the file for ASCII.
    let mut header = format!("tkr binary STL: {}", mesh.name()).into_bytes();
    header.resize(HEADER_LEN, b' ');
    out.extend_from_slice(&header);
    out.extend_from_slice(&n.to_le_bytes());
    for (t, normal) in mesh.face_normals().iter().enumerate() {
        for c in normal.iter() {
            out.extend_from_slice(&(*c as f32).to_le_bytes());
        }
        for p in mesh.triangle(t) {
            for c in p.coords.iter() {
                out.extend_from_slice(&(*c as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    std::fs::write(path, out).map_err(|e| Error::io(path, e))
}

/// Write a mesh as ASCII STL; normals from the winding, coordinates in the
/// shortest decimal form that reads back to the same `f64`.
pub fn write_stl_ascii(path: &Path, mesh: &Mesh) -> Result<()> {
    let mut out = Vec::with_capacity(256 * mesh.num_triangles() + 64);
    let solid: String = mesh
        .name()
        .chars()
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect();
    let io = |e| Error::io(path, e);
    writeln!(out, "solid {solid}").map_err(io)?;
    for (t, n) in mesh.face_normals().iter().enumerate() {
        writeln!(out, "  facet normal {:e} {:e} {:e}", n.x, n.y, n.z).map_err(io)?;
        writeln!(out, "    outer loop").map_err(io)?;
        for p in mesh.triangle(t) {
            writeln!(out, "      vertex {:e} {:e} {:e}", p.x, p.y, p.z).map_err(io)?;
        }
        writeln!(out, "    endloop").map_err(io)?;
        writeln!(out, "  endfacet").map_err(io)?;
    }
    writeln!(out, "endsolid {solid}").map_err(io)?;
    std::fs::write(path, out).map_err(io)
}

/// Binary if the size matches the stored count, or if the file does not look
/// like ASCII STL (does not begin with `solid`, or holds NUL bytes).
fn is_binary(bytes: &[u8]) -> bool {
    if let Some(n) = stored_count(bytes) {
        if expected_size(n) == Some(bytes.len()) {
            return true;
        }
    }
    let start = bytes
        .iter()
        .position(|b| !b.is_ascii_whitespace())
        .unwrap_or(bytes.len());
    let head = &bytes[start..];
    let looks_ascii = head.len() >= 5 && head[..5].eq_ignore_ascii_case(b"solid");
    !looks_ascii || bytes.contains(&0)
}

fn stored_count(bytes: &[u8]) -> Option<u32> {
    let b = bytes.get(HEADER_LEN..HEADER_LEN + 4)?;
    Some(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
}

fn expected_size(n: u32) -> Option<usize> {
    (n as usize)
        .checked_mul(RECORD_LEN)?
        .checked_add(HEADER_LEN + 4)
}

fn parse_binary(bytes: &[u8], name: &str) -> Result<Vec<[Pt3; 3]>> {
    let Some(n) = stored_count(bytes) else {
        return Err(Error::format(
            name,
            format!("byte {}", bytes.len()),
            format!(
                "file ends after {} bytes; expected a binary STL of at least 84 bytes \
                 (80-byte header + facet count) or an ASCII STL beginning with `solid`",
                bytes.len()
            ),
        ));
    };
    let n = n as usize;
    let body = bytes.len() - (HEADER_LEN + 4);
    let whole = body / RECORD_LEN;
    let expected = expected_size(n as u32)
        .map(|s| s.to_string())
        .unwrap_or_else(|| "more than addressable".into());
    if whole < n {
        return Err(Error::format(
            name,
            format!("facet {whole}"),
            format!(
                "file is truncated: it ends at byte {} inside or before facet {whole}, but the \
                 header (byte 80) declares {n} facets; expected {expected} bytes (84 + 50 x {n})",
                bytes.len()
            ),
        ));
    }
    if body != n * RECORD_LEN {
        return Err(Error::format(
            name,
            format!("byte {}", HEADER_LEN + 4 + n * RECORD_LEN),
            format!(
                "file has {} bytes after the {n} facets declared in the header (byte 80); \
                 expected exactly {expected} bytes (84 + 50 x {n})",
                body - n * RECORD_LEN
            ),
        ));
    }
    let mut soup = Vec::with_capacity(n);
    for rec in bytes[HEADER_LEN + 4..].chunks_exact(RECORD_LEN) {
        let f = |i: usize| {
            let o = 12 + 4 * i; // skip the stored normal
            f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]) as f64
        };
        soup.push([0, 1, 2].map(|k| Pt3::new(f(3 * k), f(3 * k + 1), f(3 * k + 2))));
    }
    Ok(soup)
}

/// Where the ASCII parser is inside the solid / facet structure.
#[derive(Clone, Copy, PartialEq, Eq)]
enum State {
    /// Before `solid` (start of file or after `endsolid`).
    Outside,
    /// Inside a solid, between facets.
    Solid,
    /// After `facet normal`, expecting `outer loop`.
    Facet,
    /// Inside `outer loop`, reading `vertex` lines.
    Loop,
    /// After `endloop`, expecting `endfacet`.
    EndLoop,
}

fn parse_ascii(text: &str, name: &str) -> Result<Vec<[Pt3; 3]>> {
    let mut soup = Vec::new();
    let mut state = State::Outside;
    let mut corners: Vec<Pt3> = Vec::with_capacity(3);
    let mut facet_line = 0;
    let mut last_line = 0;
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        last_line = line_no;
        let mut tok = raw.split_whitespace();
        let Some(first) = tok.next() else { continue };
        let key = first.to_ascii_lowercase();
        let loc = format!("line {line_no}");
        let facet = soup.len();
        let unexpected = |want: &str| {
            Error::format(
                name,
                &loc,
                format!("found `{}`; expected {want}", raw.trim()),
            )
        };
        match (state, key.as_str()) {
            (State::Outside, "solid") => state = State::Solid,
            (State::Outside, _) => return Err(unexpected("`solid`")),
            (State::Solid, "facet") => {
                if !tok.next().is_some_and(|t| t.eq_ignore_ascii_case("normal")) {
                    return Err(unexpected(&format!(
                        "`facet normal nx ny nz` (facet {facet})"
                    )));
                }
                // The stored normal is ignored (normals come from the winding).
                state = State::Facet;
                facet_line = line_no;
                corners.clear();
            }
            (State::Solid, "endsolid") => state = State::Outside,
            (State::Solid, _) => {
                return Err(unexpected(&format!(
                    "`facet normal` (start of facet {facet}) or `endsolid`"
                )))
            }
            (State::Facet, "outer") => {
                if !tok.next().is_some_and(|t| t.eq_ignore_ascii_case("loop")) {
                    return Err(unexpected(&format!("`outer loop` (facet {facet})")));
                }
                state = State::Loop;
            }
            (State::Facet, _) => return Err(unexpected(&format!("`outer loop` (facet {facet})"))),
            (State::Loop, "vertex") => {
                let k = corners.len();
                if k == 3 {
                    return Err(Error::format(
                        name,
                        &loc,
                        format!(
                            "facet {facet} (line {facet_line}) has a 4th `vertex`; expected exactly 3 \
                             vertices per facet, then `endloop`"
                        ),
                    ));
                }
                corners.push(parse_vertex(&mut tok, name, &loc, facet, k)?);
            }
            (State::Loop, "endloop") => {
                if corners.len() != 3 {
                    return Err(Error::format(
                        name,
                        &loc,
                        format!(
                            "facet {facet} (line {facet_line}) has {} `vertex` lines; expected \
                             exactly 3 vertices per facet",
                            corners.len()
                        ),
                    ));
                }
                state = State::EndLoop;
            }
            (State::Loop, _) => {
                return Err(unexpected(&format!(
                    "`vertex x y z` or `endloop` (facet {facet}, {} vertices so far)",
                    corners.len()
                )))
            }
            (State::EndLoop, "endfacet") => {
                soup.push([corners[0], corners[1], corners[2]]);
                state = State::Solid;
            }
            (State::EndLoop, _) => return Err(unexpected(&format!("`endfacet` (facet {facet})"))),
        }
    }
    check_complete(state, soup.len(), corners.len(), last_line, name)?;
    Ok(soup)
}

/// The `x y z` of a `vertex` line (vertex `k` of facet `facet`, at `loc`)
/// from the tokens after the keyword; nothing may follow them.
fn parse_vertex(
    tok: &mut std::str::SplitWhitespace,
    name: &str,
    loc: &str,
    facet: usize,
    k: usize,
) -> Result<Pt3> {
    let mut c = [0.0; 3];
    for (j, axis) in ["x", "y", "z"].iter().enumerate() {
        let Some(t) = tok.next() else {
            return Err(Error::format(
                name,
                loc,
                format!(
                    "facet {facet}, vertex {k}: missing {axis} coordinate; \
                     expected `vertex x y z`"
                ),
            ));
        };
        let v: f64 = t.parse().map_err(|_| {
            Error::format(
                name,
                loc,
                format!(
                    "facet {facet}, vertex {k}: {axis} coordinate `{t}` is not a number; \
                     expected a decimal number"
                ),
            )
        })?;
        if !v.is_finite() {
            return Err(Error::format(
                name,
                loc,
                format!(
                    "facet {facet}, vertex {k}: {axis} coordinate `{t}` is not finite; \
                     expected a finite number"
                ),
            ));
        }
        c[j] = v;
    }
    if let Some(extra) = tok.next() {
        return Err(Error::format(
            name,
            loc,
            format!(
                "facet {facet}, vertex {k}: unexpected `{extra}` after the coordinates; \
                 expected `vertex x y z`"
            ),
        ));
    }
    Ok(Pt3::new(c[0], c[1], c[2]))
}

/// An error unless the text was not empty (`last_line` is its last line, 0
/// for none) and ended outside any solid; `facet` is the index of the open
/// facet (the count of finished ones), `corners` its vertices so far.
fn check_complete(
    state: State,
    facet: usize,
    corners: usize,
    last_line: usize,
    name: &str,
) -> Result<()> {
    let missing = match state {
        State::Outside if facet == 0 && last_line == 0 => Some("`solid`".to_string()),
        State::Outside => None,
        State::Solid => Some("`endsolid`".to_string()),
        State::Facet => Some(format!("`outer loop` (facet {facet})")),
        State::Loop if corners < 3 => Some(format!(
            "`vertex x y z` (facet {facet} has {corners} of 3 vertices)"
        )),
        State::Loop => Some(format!("`endloop` (facet {facet})")),
        State::EndLoop => Some(format!("`endfacet` (facet {facet})")),
    };
    if let Some(want) = missing {
        return Err(Error::format(
            name,
            format!("line {}", last_line + 1),
            format!("file ends early; expected {want}"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const TRI: &str = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n";

    #[test]
    fn ascii_single_facet() {
        let m = parse_stl(TRI.as_bytes(), "t.stl").unwrap();
        assert_eq!(m.num_triangles(), 1);
        assert!((m.total_area() - 0.5).abs() < 1e-15);
        assert!(m.face_normals()[0].z > 0.99);
    }

    #[test]
    fn ascii_keywords_are_case_insensitive() {
        let m = parse_stl(TRI.to_uppercase().as_bytes(), "t.stl").unwrap();
        assert_eq!(m.num_triangles(), 1);
    }

    #[test]
    fn empty_and_tiny_inputs_do_not_panic() {
        for b in [
            &b""[..],
            b"s",
            b"solid",
            b"solid\n",
            &[0u8; 83][..],
            &[0u8; 84][..],
        ] {
            let e = parse_stl(b, "x.stl");
            assert!(e.is_err());
            assert!(e.unwrap_err().to_string().contains("x.stl"));
        }
    }

    #[test]
    fn huge_declared_count_is_a_clean_error() {
        let mut b = vec![b' '; 80];
        b.extend_from_slice(&u32::MAX.to_le_bytes());
        let e = parse_stl(&b, "h.stl").unwrap_err().to_string();
        assert!(e.contains("facet 0") && e.contains("truncated"), "{e}");
    }

    #[test]
    fn ascii_end_of_file_inside_facet() {
        let text = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\n";
        let e = parse_stl(text.as_bytes(), "t.stl").unwrap_err().to_string();
        assert!(e.contains("line 5") && e.contains("1 of 3"), "{e}");
    }
}
