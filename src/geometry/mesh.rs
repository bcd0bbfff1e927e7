//! Triangle mesh: welded vertices, triangles, normals from the winding,
//! edge and vertex adjacency. Construction validates the input (finite
//! coordinates, valid indices, no zero-area triangles, consistent winding) and
//! names the offending element in the error.

use crate::error::{Error, Result};
use crate::hash::FastMap;
use crate::math::{Pose, Pt3, Vec3};

/// Sentinel for "no neighbour" in adjacency tables.
pub const NONE: u32 = u32::MAX;

/// An indexed triangle mesh in metres. Immutable once built.
#[derive(Clone, Debug)]
pub struct Mesh {
    name: String,
    vertices: Vec<Pt3>,
    triangles: Vec<[u32; 3]>,
    /// Unit normal of each triangle from its winding (right-hand rule).
    face_normals: Vec<Vec3>,
    /// Area of each triangle, m^2.
    face_areas: Vec<f64>,
}

impl Mesh {
    /// Build a mesh from vertices and triangles, validating everything.
    /// `name` identifies the source (file path or generator) in errors.
    pub fn new(
        name: impl Into<String>,
        vertices: Vec<Pt3>,
        triangles: Vec<[u32; 3]>,
    ) -> Result<Mesh> {
        let name = name.into();
        if triangles.is_empty() {
            return Err(Error::mesh(
                &name,
                "mesh",
                "has no triangles; expected at least one",
            ));
        }
        for (i, v) in vertices.iter().enumerate() {
            if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
                return Err(Error::mesh(
                    &name,
                    format!("vertex {i}"),
                    format!(
                        "coordinate ({}, {}, {}) is not finite; expected finite numbers",
                        v.x, v.y, v.z
                    ),
                ));
            }
        }
        let n = vertices.len() as u32;
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for v in &vertices {
            lo = lo.inf(&v.coords);
            hi = hi.sup(&v.coords);
        }
        let diag = (hi - lo).norm();
        if !vertices.is_empty() && !diag.is_finite() {
            return Err(Error::mesh(
                &name,
                "mesh",
                format!(
                    "bounding box ({:e}, {:e}, {:e}) to ({:e}, {:e}, {:e}) has a diagonal that \
                     overflows; expected coordinates well below 1e150 in magnitude",
                    lo.x, lo.y, lo.z, hi.x, hi.y, hi.z
                ),
            ));
        }
        // Relative threshold: a triangle this small carries no area a spring
        // or a closest-point query can use, and its normal is noise.
        let min_area = 1e-14 * diag * diag;
        let mut face_normals = Vec::with_capacity(triangles.len());
        let mut face_areas = Vec::with_capacity(triangles.len());
        for (t, tri) in triangles.iter().enumerate() {
            if tri.iter().any(|&i| i >= n) {
                return Err(Error::mesh(
                    &name,
                    format!("triangle {t}"),
                    format!(
                        "vertex index out of range {:?}; expected indices below {n}",
                        tri
                    ),
                ));
            }
            let [a, b, c] = tri.map(|i| vertices[i as usize]);
            let cr = (b - a).cross(&(c - a));
            let area = 0.5 * cr.norm();
            if !area.is_finite() {
                return Err(Error::mesh(
                    &name,
                    format!("triangle {t}"),
                    format!(
                        "area overflows ({area:e} m^2, vertices {:?}): coordinates too large; \
                         expected coordinates well below 1e75 in magnitude",
                        tri
                    ),
                ));
            }
            if area.is_nan()
                || area <= min_area
                || tri[0] == tri[1]
                || tri[1] == tri[2]
                || tri[0] == tri[2]
            {
                return Err(Error::mesh(
                    &name,
                    format!("triangle {t}"),
                    format!("has zero area ({area:e} m^2, vertices {:?}); expected a non-degenerate triangle", tri),
                ));
            }
            face_normals.push(cr / (2.0 * area));
            face_areas.push(area);
        }
        let mesh = Mesh {
            name,
            vertices,
            triangles,
            face_normals,
            face_areas,
        };
        mesh.check_winding()?;
        Ok(mesh)
    }

    /// Build a mesh from a triangle soup (as read from STL), welding vertices
    /// closer than `weld_tol` metres.
    pub fn from_soup(name: impl Into<String>, soup: &[[Pt3; 3]], weld_tol: f64) -> Result<Mesh> {
        let name = name.into();
        for (t, tri) in soup.iter().enumerate() {
            for (k, v) in tri.iter().enumerate() {
                if !(v.x.is_finite() && v.y.is_finite() && v.z.is_finite()) {
                    return Err(Error::mesh(
                        &name,
                        format!("facet {t}, vertex {k}"),
                        format!(
                            "coordinate ({}, {}, {}) is not finite; expected finite numbers",
                            v.x, v.y, v.z
                        ),
                    ));
                }
            }
        }
        let (vertices, triangles) = weld(soup, weld_tol);
        Mesh::new(name, vertices, triangles)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn vertices(&self) -> &[Pt3] {
        &self.vertices
    }
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }
    pub fn face_normals(&self) -> &[Vec3] {
        &self.face_normals
    }
    pub fn face_areas(&self) -> &[f64] {
        &self.face_areas
    }
    pub fn num_triangles(&self) -> usize {
        self.triangles.len()
    }

    /// Corner points of triangle `t`.
    #[inline]
    pub fn triangle(&self, t: usize) -> [Pt3; 3] {
        self.triangles[t].map(|i| self.vertices[i as usize])
    }

    /// Centroid of triangle `t`.
    pub fn centroid(&self, t: usize) -> Pt3 {
        let [a, b, c] = self.triangle(t);
        Pt3::from((a.coords + b.coords + c.coords) / 3.0)
    }

    pub fn total_area(&self) -> f64 {
        self.face_areas.iter().sum()
    }

    /// Axis-aligned bounds (min, max).
    pub fn bounds(&self) -> (Pt3, Pt3) {
        let mut lo = Vec3::repeat(f64::INFINITY);
        let mut hi = Vec3::repeat(f64::NEG_INFINITY);
        for v in &self.vertices {
            lo = lo.inf(&v.coords);
            hi = hi.sup(&v.coords);
        }
        (Pt3::from(lo), Pt3::from(hi))
    }

    /// Area-weighted sum of face normals (unit-free direction the surface faces).
    pub fn mean_normal(&self) -> Vec3 {
        self.face_normals
            .iter()
            .zip(&self.face_areas)
            .map(|(n, a)| n * *a)
            .sum()
    }

    /// The same mesh with every vertex mapped by `pose`.
    pub fn transformed(&self, pose: &Pose) -> Mesh {
        let mut m = self.clone();
        for v in &mut m.vertices {
            *v = pose * *v;
        }
        for n in &mut m.face_normals {
            *n = pose.rotation * *n;
        }
        m
    }

    /// The same mesh with every triangle's winding (and normal) reversed.
    pub fn flipped(&self) -> Mesh {
        let mut m = self.clone();
        for t in &mut m.triangles {
            t.swap(1, 2);
        }
        for n in &mut m.face_normals {
            *n = -*n;
        }
        m
    }

    /// A mesh holding only the listed triangles (vertices re-indexed).
    pub fn subset(&self, faces: &[usize], name: impl Into<String>) -> Result<Mesh> {
        let mut map = vec![NONE; self.vertices.len()];
        let mut verts = Vec::new();
        let mut tris = Vec::with_capacity(faces.len());
        for &f in faces {
            let t = self.triangles[f].map(|i| {
                let slot = &mut map[i as usize];
                if *slot == NONE {
                    *slot = verts.len() as u32;
                    verts.push(self.vertices[i as usize]);
                }
                *slot
            });
            tris.push(t);
        }
        Mesh::new(name, verts, tris)
    }

    /// Merge several meshes into one (no welding across them).
    pub fn concat(name: impl Into<String>, parts: &[&Mesh]) -> Result<Mesh> {
        let mut verts = Vec::new();
        let mut tris = Vec::new();
        for p in parts {
            let off = verts.len() as u32;
            verts.extend_from_slice(&p.vertices);
            tris.extend(p.triangles.iter().map(|t| t.map(|i| i + off)));
        }
        Mesh::new(name, verts, tris)
    }

    /// For each triangle, the triangle across each of its three edges
    /// (edge k joins corners k and k+1), or [`NONE`] on a boundary or
    /// non-manifold edge.
    pub fn edge_neighbors(&self) -> Vec<[u32; 3]> {
        let mut edges: FastMap<(u32, u32), Vec<(u32, u8)>> =
            FastMap::with_capacity_and_hasher(self.triangles.len() * 2, Default::default());
        for (t, tri) in self.triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                edges
                    .entry((a.min(b), a.max(b)))
                    .or_default()
                    .push((t as u32, k as u8));
            }
        }
        let mut out = vec![[NONE; 3]; self.triangles.len()];
        for users in edges.values() {
            if let [(t0, k0), (t1, k1)] = users[..] {
                out[t0 as usize][k0 as usize] = t1;
                out[t1 as usize][k1 as usize] = t0;
            }
        }
        out
    }

    /// Triangles around each vertex, as compressed rows (offsets, faces).
    pub fn vertex_faces(&self) -> (Vec<u32>, Vec<u32>) {
        let mut count = vec![0u32; self.vertices.len() + 1];
        for tri in &self.triangles {
            for &v in tri {
                count[v as usize + 1] += 1;
            }
        }
        for i in 1..count.len() {
            count[i] += count[i - 1];
        }
        let mut fill = count.clone();
        let mut faces = vec![0u32; count[self.vertices.len()] as usize];
        for (t, tri) in self.triangles.iter().enumerate() {
            for &v in tri {
                faces[fill[v as usize] as usize] = t as u32;
                fill[v as usize] += 1;
            }
        }
        (count, faces)
    }

    /// Number of boundary edges (edges used by exactly one triangle).
    pub fn boundary_edge_count(&self) -> usize {
        self.edge_neighbors()
            .iter()
            .flat_map(|n| n.iter())
            .filter(|&&n| n == NONE)
            .count()
    }

    /// Every manifold edge must be traversed in opposite directions by its two
    /// triangles; otherwise normals (and the inside/outside sign) disagree.
    fn check_winding(&self) -> Result<()> {
        let mut directed: FastMap<(u32, u32), u32> =
            FastMap::with_capacity_and_hasher(self.triangles.len() * 3, Default::default());
        for (t, tri) in self.triangles.iter().enumerate() {
            for k in 0..3 {
                let e = (tri[k], tri[(k + 1) % 3]);
                if let Some(&other) = directed.get(&e) {
                    return Err(Error::mesh(
                        &self.name,
                        format!("triangle {t}"),
                        format!(
                            "winding is inconsistent with triangle {other} (both traverse edge {}->{} in the same direction); expected neighbouring triangles to be wound the same way round",
                            e.0, e.1
                        ),
                    ));
                }
                directed.insert(e, t as u32);
            }
        }
        Ok(())
    }
}

/// Merge vertices closer than `tol` (first occurrence wins, so the result is
/// deterministic). Uses a hash grid with cell size `tol`.
fn weld(soup: &[[Pt3; 3]], tol: f64) -> (Vec<Pt3>, Vec<[u32; 3]>) {
    let tol = if tol > 0.0 { tol } else { 0.0 };
    let cell = if tol > 0.0 { tol } else { 1.0 };
    let key = |p: &Pt3| -> (i64, i64, i64) {
        if tol > 0.0 {
            (
                (p.x / cell).floor() as i64,
                (p.y / cell).floor() as i64,
                (p.z / cell).floor() as i64,
            )
        } else {
            (
                p.x.to_bits() as i64,
                p.y.to_bits() as i64,
                p.z.to_bits() as i64,
            )
        }
    };
    let mut grid: FastMap<(i64, i64, i64), Vec<u32>> =
        FastMap::with_capacity_and_hasher(soup.len() * 2, Default::default());
    let mut verts: Vec<Pt3> = Vec::with_capacity(soup.len() / 2 + 3);
    let mut tris = Vec::with_capacity(soup.len());
    for tri in soup {
        let idx = tri.map(|p| {
            let k = key(&p);
            if tol > 0.0 {
                for dx in -1..=1 {
                    for dy in -1..=1 {
                        for dz in -1..=1 {
                            // Wrapping: a coordinate beyond i64::MAX cells
                            // saturates the key, and its neighbour keys must
                            // not overflow (the distance test below decides).
                            let n = (
                                k.0.wrapping_add(dx),
                                k.1.wrapping_add(dy),
                                k.2.wrapping_add(dz),
                            );
                            if let Some(list) = grid.get(&n) {
                                for &i in list {
                                    if (verts[i as usize] - p).norm() <= tol {
                                        return i;
                                    }
                                }
                            }
                        }
                    }
                }
            } else if let Some(list) = grid.get(&k) {
                return list[0];
            }
            let i = verts.len() as u32;
            verts.push(p);
            grid.entry(k).or_default().push(i);
            i
        });
        tris.push(idx);
    }
    (verts, tris)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetra() -> Mesh {
        let v = vec![
            Pt3::new(0.0, 0.0, 0.0),
            Pt3::new(1.0, 0.0, 0.0),
            Pt3::new(0.0, 1.0, 0.0),
            Pt3::new(0.0, 0.0, 1.0),
        ];
        Mesh::new("tetra", v, vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]).unwrap()
    }

    #[test]
    fn closed_tetra_has_outward_normals_and_full_adjacency() {
        let m = tetra();
        assert_eq!(m.boundary_edge_count(), 0);
        assert!(m.face_normals()[0].z < 0.0);
        assert!(
            m.mean_normal().norm() < 1e-12,
            "closed surface normals cancel"
        );
    }

    #[test]
    fn inconsistent_winding_is_rejected_with_triangle_names() {
        let m = tetra();
        let mut tris = m.triangles().to_vec();
        tris[3].swap(1, 2);
        let err = Mesh::new("bad", m.vertices().to_vec(), tris)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bad") && err.contains("triangle 3") && err.contains("winding"),
            "{err}"
        );
    }

    #[test]
    fn weld_merges_duplicates() {
        let a = Pt3::new(0.0, 0.0, 0.0);
        let b = Pt3::new(1.0, 0.0, 0.0);
        let c = Pt3::new(0.0, 1.0, 0.0);
        let d = Pt3::new(1.0, 1.0, 1e-12);
        let m = Mesh::from_soup("soup", &[[a, b, c], [c, b, d]], 1e-9).unwrap();
        assert_eq!(m.vertices().len(), 4);
        assert_eq!(m.edge_neighbors()[0][1], 1);
    }
}
