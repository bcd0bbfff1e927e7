//! The opposing (target) surface of a contact pair, prepared for fast exact
//! closest-point queries: a BVH (parry3d-f64) for cold queries, per-triangle
//! data and vertex rings for the warm start, angle-weighted pseudo-normals for
//! the inside/outside sign (Baerentzen and Aanaes 2005), and two per-triangle
//! certificates that make the warm path exact:
//!
//! * `sep[t]`: a lower bound on the distance from triangle t to every triangle
//!   outside its vertex ring. If a point is at distance `a` from t and
//!   `2a < sep[t]`, no triangle outside the ring can be closer than `a`
//!   (triangle inequality), so the best triangle of the ring is the global one.
//! * `rim[t]`: a lower bound on the distance from t to the mesh boundary (open
//!   contact meshes), with the boundary polyline for exact queries. The sign
//!   of the distance can only jump where the closest point is on the
//!   boundary, so the skip of far springs also keeps a margin to the rim.
//!   A point whose closest feature is on the rim counts as outside: beyond the
//!   edge of a contact surface there is nothing to press against. So that the
//!   force does not jump there, [`TargetMesh::rim_limited`] limits the
//!   penetration of a point behind the surface to the distance of its closest
//!   point from the rim (the rim as a wall normal to the surface).

use std::collections::HashMap;

use rayon::prelude::*;

use parry3d_f64::math::Vector as PVec;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{CompositeShapeRef, Polyline, TriMesh};

use crate::error::{Error, Result};
use crate::geometry::closest::{closest_on_triangle, TriangleRegion};
use crate::geometry::Mesh;
use crate::math::{Pt3, Vec3};

/// Search radius (beyond max_penetration) of the face-plane clearance bound, m.
const FRONT_SEARCH: f64 = 1e-3;

/// Which feature of the mesh a closest point lies on, canonicalised so that
/// the same point found from two neighbouring triangles is the same feature.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Feature {
    Face(u32),
    /// Edge between two vertices, smaller index first.
    Edge(u32, u32),
    Vertex(u32),
}

/// Result of a closest-point query in the target's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Triangle that found the point (warm start seed).
    pub triangle: u32,
    pub feature: Feature,
    /// Signed distance, m: negative inside the target (behind its surface).
    pub distance: f64,
    /// Gradient of the signed distance at the query point (unit).
    pub gradient: Vec3,
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct Tri {
    a: Vec3,
    ab: Vec3,
    ac: Vec3,
    n: Vec3,
    centre: Vec3,
    radius: f64,
}

/// Target mesh with its acceleration structures. Immutable.
pub struct TargetMesh {
    mesh: Mesh,
    bvh: TriMesh,
    tris: Vec<Tri>,
    /// Vertex ring of each triangle (every triangle sharing a vertex, itself
    /// included), compressed rows.
    ring_start: Vec<u32>,
    ring: Vec<u32>,
    sep: Vec<f64>,
    /// Largest `sep`: beyond it from its seed a point goes to the BVH.
    sep_max: f64,
    /// Per triangle t, every triangle s whose bounding spheres come closer
    /// than `near_reach` to t's (compressed rows): a superset of the
    /// triangles within `near_reach` of t. A point at distance a from t has
    /// its closest triangle within 2a of t, so for 2a < near_reach that
    /// triangle is in t's list: an exact answer without the BVH for the
    /// points the ring cannot certify (springs 0.2-2 mm from the femur).
    near_start: Vec<u32>,
    near: Vec<u32>,
    near_reach: f64,
    rim: Vec<f64>,
    /// Boundary edges as a polyline with its own BVH (None for a closed mesh).
    rim_line: Option<Polyline>,
    vertex_normals: Vec<Vec3>,
    /// Pseudo-normal of edge k (vertices k, k+1) of each triangle, and
    /// whether that edge is on the open boundary (the rim): per triangle, so
    /// the evaluation needs no hash lookup.
    tri_edge_normal: Vec<[Vec3; 3]>,
    tri_edge_rim: Vec<[bool; 3]>,
    /// Vertices on the open boundary.
    rim_vertex: Vec<bool>,
    /// Largest distance of a vertex from the target's origin, m.
    max_radius: f64,
}

impl TargetMesh {
    pub fn new(mesh: Mesh) -> Result<TargetMesh> {
        let verts: Vec<PVec> = mesh
            .vertices()
            .iter()
            .map(|p| PVec::new(p.x, p.y, p.z))
            .collect();
        let bvh = TriMesh::new(verts, mesh.triangles().to_vec())
            .map_err(|e| Error::mesh(mesh.name(), "mesh", format!("cannot build the BVH: {e}")))?;
        let tris: Vec<Tri> = (0..mesh.num_triangles())
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                let centre = (a.coords + b.coords + c.coords) / 3.0;
                let radius = [a, b, c]
                    .iter()
                    .map(|p| (p.coords - centre).norm())
                    .fold(0.0, f64::max);
                Tri {
                    a: a.coords,
                    ab: b - a,
                    ac: c - a,
                    n: mesh.face_normals()[t],
                    centre,
                    radius,
                }
            })
            .collect();

        let (vstart, vfaces) = mesh.vertex_faces();
        let mut ring_start = Vec::with_capacity(tris.len() + 1);
        let mut ring = Vec::with_capacity(tris.len() * 13);
        ring_start.push(0u32);
        for tri in mesh.triangles() {
            let first = ring.len();
            for &v in tri {
                for &f in &vfaces[vstart[v as usize] as usize..vstart[v as usize + 1] as usize] {
                    if !ring[first..].contains(&f) {
                        ring.push(f);
                    }
                }
            }
            ring[first..].sort_unstable();
            ring_start.push(ring.len() as u32);
        }

        // Angle-weighted vertex pseudo-normals; edge pseudo-normals as the sum of
        // the two face normals (a boundary edge keeps its one face normal).
        let mut vertex_normals = vec![Vec3::zeros(); mesh.vertices().len()];
        let mut edge_normals: HashMap<(u32, u32), Vec3> = HashMap::new();
        for (t, tri) in mesh.triangles().iter().enumerate() {
            let n = mesh.face_normals()[t];
            for k in 0..3 {
                let (i, j, l) = (tri[k], tri[(k + 1) % 3], tri[(k + 2) % 3]);
                let p = mesh.vertices()[i as usize];
                let e1 = (mesh.vertices()[j as usize] - p).normalize();
                let e2 = (mesh.vertices()[l as usize] - p).normalize();
                let angle = e1.dot(&e2).clamp(-1.0, 1.0).acos();
                vertex_normals[i as usize] += n * angle;
                *edge_normals
                    .entry((i.min(j), i.max(j)))
                    .or_insert_with(Vec3::zeros) += n;
            }
        }
        for n in vertex_normals.iter_mut().chain(edge_normals.values_mut()) {
            let len = n.norm();
            if len > 0.0 {
                *n /= len;
            }
        }

        let max_radius = mesh
            .vertices()
            .iter()
            .map(|p| p.coords.norm())
            .fold(0.0, f64::max);
        let sep = separation_bounds(&tris, &ring_start, &ring);
        let (near_reach, near_start, near) = near_lists(&tris);
        let rim_line = rim_polyline(&mesh);
        let mut rim_vertex = vec![false; mesh.vertices().len()];
        let mut rim_edge = std::collections::HashSet::new();
        let nb = mesh.edge_neighbors();
        for (t, tri) in mesh.triangles().iter().enumerate() {
            for k in 0..3 {
                if nb[t][k] == crate::geometry::mesh::NONE {
                    let (i, j) = (tri[k], tri[(k + 1) % 3]);
                    rim_vertex[i as usize] = true;
                    rim_vertex[j as usize] = true;
                    rim_edge.insert((i.min(j), i.max(j)));
                }
            }
        }
        let rim = match &rim_line {
            Some(line) => tris
                .iter()
                .map(|tri| {
                    let c = PVec::new(tri.centre.x, tri.centre.y, tri.centre.z);
                    (line.distance_to_local_point(c, false) - tri.radius).max(0.0)
                })
                .collect(),
            None => vec![f64::INFINITY; tris.len()],
        };
        let tri_edge_normal = mesh
            .triangles()
            .iter()
            .map(|tri| {
                std::array::from_fn(|k| {
                    let (i, j) = (tri[k], tri[(k + 1) % 3]);
                    edge_normals[&(i.min(j), i.max(j))]
                })
            })
            .collect();
        let tri_edge_rim = mesh
            .triangles()
            .iter()
            .map(|tri| {
                std::array::from_fn(|k| {
                    let (i, j) = (tri[k], tri[(k + 1) % 3]);
                    rim_edge.contains(&(i.min(j), i.max(j)))
                })
            })
            .collect();
        Ok(TargetMesh {
            mesh,
            bvh,
            tris,
            ring_start,
            ring,
            sep_max: sep.iter().copied().fold(0.0, f64::max),
            sep,
            near_start,
            near,
            near_reach,
            rim,
            rim_line,
            rim_vertex,
            tri_edge_normal,
            tri_edge_rim,
            vertex_normals,
            max_radius,
        })
    }

    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// Separation certificate of triangle `t` (see the module header), m.
    pub fn separation(&self, t: u32) -> f64 {
        self.sep[t as usize]
    }

    pub fn max_radius(&self) -> f64 {
        self.max_radius
    }

    /// How far `q` (at positive distance `d`, closest point on triangle `t`)
    /// can move relative to the target before it may come into contact
    /// (signed distance in (-max_pen, 0)). The largest of three lower bounds
    /// on the distance from `q` to that contact set:
    /// * `d - max_pen`: contact points lie within max_pen of the surface;
    /// * `min(d, (u_rim - d)/2)`: while the closest point cannot reach the
    ///   rim the signed distance is continuous and must pass through zero;
    /// * `min(d, min_F max(front_F, dist(q, F) - max_pen))` over faces F near
    ///   q: a contact point lies behind the plane of a face within max_pen of
    ///   it (a pseudo-normal is a positive blend of face normals), so reaching
    ///   it means crossing that plane (`front_F` is q's height above it) or
    ///   coming within max_pen of F. This one keeps springs beside the rim of
    ///   an open surface from being re-evaluated at every call.
    ///
    /// Motion is bounded for target points within `max_radius` of the origin;
    /// for a point farther out the bound is scaled down accordingly.
    pub fn clearance(&self, q: &Pt3, d: f64, t: u32, max_pen: f64) -> f64 {
        let pq = PVec::new(q.x, q.y, q.z);
        // rim[t] - d bounds the point's distance to the boundary from below.
        let quick = self.rim[t as usize] - d;
        let mut c = if 0.5 * (quick - d) >= d {
            d
        } else {
            // Only a boundary closer than 3d shortens this bound below d.
            let u_rim = match &self.rim_line {
                Some(line) => CompositeShapeRef(line)
                    .project_local_point(pq, 3.0 * d, false)
                    .map(|(_, proj)| (proj.point - pq).length())
                    .unwrap_or(f64::INFINITY),
                None => f64::INFINITY,
            };
            d.min(0.5 * (u_rim - d))
        };
        c = c.max(d - max_pen);
        if c < 0.5 * d {
            // Faces farther than `reach` give at least `lim`.
            let lim = d.min(FRONT_SEARCH);
            let reach = lim + max_pen;
            let mut best = lim;
            for f in self
                .bvh
                .bvh()
                .leaves(|node| node.aabb().distance_to_local_point(pq, true) <= reach)
            {
                let tri = &self.tris[f as usize];
                let front = (q.coords - tri.a).dot(&tri.n);
                if front >= best {
                    continue;
                }
                let term = front.max(sq_dist(tri, &q.coords).sqrt() - max_pen);
                best = best.min(term);
            }
            c = c.max(best);
        }
        let r = q.coords.norm();
        if r > self.max_radius {
            c *= self.max_radius / r;
        }
        c
    }

    /// Cold query: BVH search for the closest triangle, then the exact
    /// canonical evaluation over that triangle's ring.
    pub fn closest_cold(&self, q: &Pt3) -> Closest {
        self.closest_within(q, f64::MAX)
    }

    /// BVH query restricted to triangles within `bound` of `q` (a distance
    /// already attained, so the search never comes back empty-handed unless
    /// rounding bites; then it searches everything).
    fn closest_within(&self, q: &Pt3, bound: f64) -> Closest {
        let p = PVec::new(q.x, q.y, q.z);
        let t = self
            .project(p, bound)
            .or_else(|| self.project(p, f64::MAX))
            .unwrap_or(0);
        let (best, _) = self.best_in_ring(t, q);
        self.finish(best, q)
    }

    /// The exact closest point for a point at distance `a` from triangle
    /// `t` (the warm walk's best): from t's near list when `2a` is inside its
    /// reach, else from the BVH within `a`.
    #[inline]
    fn closest_near(&self, q: &Pt3, t: u32, a: f64) -> (Closest, bool) {
        if 2.0 * a * (1.0 + 1e-9) + 1e-15 >= self.near_reach {
            return (self.closest_within(q, a * (1.0 + 1e-9) + 1e-15), false);
        }
        let list = &self.near
            [self.near_start[t as usize] as usize..self.near_start[t as usize + 1] as usize];
        let best = self.best_among(t, list, q);
        // The same canonical choice among ties as the BVH path.
        let (best, _) = self.best_in_ring(best.0, q);
        (self.finish(best, q), true)
    }

    /// parry3d's closest-triangle query within `max` of `p`.
    fn project(&self, p: PVec, max: f64) -> Option<u32> {
        CompositeShapeRef(&self.bvh)
            .project_local_point_and_get_location(p, max, false)
            .map(|(id, _, _)| id)
    }

    /// Warm query from a seed triangle: walk over vertex rings to a local
    /// minimum and accept it only with the separation certificate; otherwise
    /// fall back to the cold query. Returns the result and whether the warm
    /// path answered.
    #[inline]
    pub fn closest_warm(&self, q: &Pt3, seed: u32) -> (Closest, bool) {
        let mut t = seed;
        // A point this far from its seed triangle cannot be certified by the
        // ring (that needs 2a < sep); go straight to the bounded query, whose
        // bound the seed's distance already gives.
        let a0 = sq_dist(&self.tris[t as usize], &q.coords).sqrt();
        if a0 > self.sep_max {
            return self.closest_near(q, t, a0);
        }
        let mut a = f64::MAX;
        for _ in 0..6 {
            let (best, d2) = self.best_in_ring(t, q);
            a = d2.sqrt();
            if best == t {
                // Margin for rounding in the bound itself.
                if 2.0 * a * (1.0 + 1e-9) + 1e-15 < self.sep[t as usize] {
                    return (self.finish(t, q), true);
                }
                break;
            }
            t = best;
        }
        // The walk attained distance a (at t): the global answer lies within it.
        self.closest_near(q, t, a)
    }

    /// Best triangle (smallest distance; ties to the lower index) among the
    /// ring of `t`, with its squared distance.
    #[inline]
    fn best_in_ring(&self, t: u32, q: &Pt3) -> (u32, f64) {
        let ring = &self.ring
            [self.ring_start[t as usize] as usize..self.ring_start[t as usize + 1] as usize];
        self.best_among(t, ring, q)
    }

    /// Best triangle among `t` and `list` (smallest distance; ties to the
    /// lower index), with its squared distance.
    #[inline]
    fn best_among(&self, t: u32, list: &[u32], q: &Pt3) -> (u32, f64) {
        let mut best = (t, sq_dist(&self.tris[t as usize], &q.coords));
        let mut b = best.1.sqrt();
        for &s in list {
            if s == t {
                continue;
            }
            let tri = &self.tris[s as usize];
            // Bounding-sphere prune, squared: |q - c| > r + b.
            let reach = tri.radius + b;
            if (q.coords - tri.centre).norm_squared() > reach * reach {
                continue;
            }
            let d2 = sq_dist(tri, &q.coords);
            if d2 < best.1 || (d2 == best.1 && s < best.0) {
                best = (s, d2);
                b = d2.sqrt();
            }
        }
        best
    }

    /// Canonical closest point on triangle `t`: classify the feature, then
    /// compute the distance from the feature itself so neighbouring triangles
    /// agree bit for bit.
    fn finish(&self, t: u32, q: &Pt3) -> Closest {
        let tri = &self.tris[t as usize];
        let idx = self.mesh.triangles()[t as usize];
        let v = |i: u32| self.mesh.vertices()[i as usize].coords;
        let (feature, distance, gradient) =
            match closest_on_triangle(&tri.a, &tri.ab, &tri.ac, &tri.n, &q.coords).0 {
                TriangleRegion::Face => (Feature::Face(t), (q.coords - tri.a).dot(&tri.n), tri.n),
                TriangleRegion::Edge(k) => {
                    let (i, j) = (idx[k], idx[(k + 1) % 3]);
                    let (i, j) = (i.min(j), i.max(j));
                    let (a, b) = (v(i), v(j));
                    let ab = b - a;
                    let s = ((q.coords - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                    let c = a + ab * s;
                    let (d, g) = signed(
                        q.coords - c,
                        self.tri_edge_normal[t as usize][k],
                        self.tri_edge_rim[t as usize][k],
                    );
                    (Feature::Edge(i, j), d, g)
                }
                TriangleRegion::Vertex(k) => {
                    let i = idx[k];
                    let (d, g) = signed(
                        q.coords - v(i),
                        self.vertex_normals[i as usize],
                        self.rim_vertex[i as usize],
                    );
                    (Feature::Vertex(i), d, g)
                }
            };
        Closest {
            triangle: t,
            feature,
            distance,
            gradient,
        }
    }
}

impl TargetMesh {
    /// Contact distance of a point `q` behind the surface (`closest.distance
    /// < 0`): the signed distance `x`, limited by the rim treated as a wall
    /// normal to the surface, `max(x, -s)`, where `s` is the distance from
    /// the closest surface point to the boundary polyline. Returns it with
    /// its gradient in the target frame. Penetration `min(-x, s)` goes to zero
    /// as the closest point reaches the rim, where a point beyond counts as
    /// outside (section 3 of docs/contact.md), so the spring force is
    /// continuous across the rim. On a closed mesh, for a point in front of
    /// the surface, or far from the rim, it is `(x, gradient)` unchanged.
    ///
    /// Depends only on the canonical feature, not on the triangle that found
    /// it, so warm and cold searches agree bit for bit.
    pub fn rim_limited(&self, q: &Pt3, closest: &Closest) -> (f64, Vec3) {
        let x = closest.distance;
        let unchanged = (x, closest.gradient);
        let Some(line) = &self.rim_line else {
            return unchanged;
        };
        // rim[t] bounds the distance from the closest point (on triangle t)
        // to the boundary from below; a margin keeps rounding on its safe side.
        if !x.is_finite()
            || x >= 0.0
            || self.rim[closest.triangle as usize] > -x * (1.0 + 1e-9) + 1e-15
        {
            return unchanged;
        }
        let v = |i: u32| self.mesh.vertices()[i as usize].coords;
        // Closest point c and the transpose of dc/dq applied to a vector.
        enum Jac {
            Plane(Vec3),
            Line(Vec3),
            Fixed,
        }
        let (c, jac) = match closest.feature {
            Feature::Face(t) => {
                let n = self.tris[t as usize].n;
                (q.coords - n * x, Jac::Plane(n))
            }
            Feature::Edge(i, j) => {
                let (a, b) = (v(i), v(j));
                let ab = b - a;
                let s = ((q.coords - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
                let jac = if s > 0.0 && s < 1.0 {
                    Jac::Line(ab.normalize())
                } else {
                    Jac::Fixed
                };
                (a + ab * s, jac)
            }
            Feature::Vertex(i) => (v(i), Jac::Fixed),
        };
        let pc = PVec::new(c.x, c.y, c.z);
        let Some((_, proj)) = CompositeShapeRef(line).project_local_point(pc, -x, false) else {
            return unchanged;
        };
        let r = c - Vec3::new(proj.point.x, proj.point.y, proj.point.z);
        let s = r.norm();
        if s >= -x {
            return unchanged;
        }
        let u = if s > 1e-14 { r / s } else { Vec3::zeros() };
        let ds = match jac {
            Jac::Plane(n) => u - n * n.dot(&u),
            Jac::Line(e) => e * e.dot(&u),
            Jac::Fixed => Vec3::zeros(),
        };
        (-s, -ds)
    }
}

/// Signed distance and gradient from the offset `r` to a vertex or edge
/// feature. Beyond the rim of an open surface there is no material to press
/// against: a point whose closest feature is on the rim is outside.
#[inline]
fn signed(r: Vec3, pseudo: Vec3, on_rim: bool) -> (f64, Vec3) {
    let len = r.norm();
    let sign = if !on_rim && r.dot(&pseudo) < 0.0 {
        -1.0
    } else {
        1.0
    };
    if len > 1e-14 {
        (sign * len, r * (sign / len))
    } else {
        (sign * len, pseudo)
    }
}

/// Squared distance from `p` to the triangle.
#[inline]
fn sq_dist(t: &Tri, p: &Vec3) -> f64 {
    (p - closest_on_triangle(&t.a, &t.ab, &t.ac, &t.n, p).1).norm_squared()
}

fn cell_of(p: &Vec3, cell: f64) -> (i64, i64, i64) {
    (
        (p.x / cell).floor() as i64,
        (p.y / cell).floor() as i64,
        (p.z / cell).floor() as i64,
    )
}

/// `sep[t]` = min over triangles s outside ring(t) of the exact distance
/// between the two triangles, capped at a query radius `reach` (three
/// median triangle radii): triangles are hashed into every grid cell their
/// bounding box touches, so any triangle not found near t is farther than
/// `reach` from it.
/// The near lists of [`TargetMesh`]: reach 8 median triangle radii.
fn near_lists(tris: &[Tri]) -> (f64, Vec<u32>, Vec<u32>) {
    let mut radii: Vec<f64> = tris.iter().map(|t| t.radius).collect();
    radii.sort_by(f64::total_cmp);
    let median = radii[radii.len() / 2];
    let r_max = radii[radii.len() - 1];
    let reach = 8.0 * median;
    let cell = reach;
    let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
    for (i, t) in tris.iter().enumerate() {
        grid.entry(cell_of(&t.centre, cell))
            .or_default()
            .push(i as u32);
    }
    let lists: Vec<Vec<u32>> = (0..tris.len())
        .into_par_iter()
        .map(|t| {
            let tri = &tris[t];
            let half = Vec3::repeat(tri.radius + reach + r_max);
            let (a, b) = (
                cell_of(&(tri.centre - half), cell),
                cell_of(&(tri.centre + half), cell),
            );
            let mut v = Vec::new();
            for x in a.0..=b.0 {
                for y in a.1..=b.1 {
                    for z in a.2..=b.2 {
                        if let Some(list) = grid.get(&(x, y, z)) {
                            for &s in list {
                                let o = &tris[s as usize];
                                if (tri.centre - o.centre).norm() - tri.radius - o.radius < reach {
                                    v.push(s);
                                }
                            }
                        }
                    }
                }
            }
            v.sort_unstable();
            v
        })
        .collect();
    let mut start = Vec::with_capacity(tris.len() + 1);
    let mut flat = Vec::with_capacity(lists.iter().map(Vec::len).sum());
    start.push(0u32);
    for l in lists {
        flat.extend_from_slice(&l);
        start.push(flat.len() as u32);
    }
    (reach, start, flat)
}

fn separation_bounds(tris: &[Tri], ring_start: &[u32], ring: &[u32]) -> Vec<f64> {
    let mut radii: Vec<f64> = tris.iter().map(|t| t.radius).collect();
    radii.sort_by(f64::total_cmp);
    let median = radii[radii.len() / 2];
    let reach = 3.0 * median;
    let cell = 2.0 * median;
    let mut grid: HashMap<(i64, i64, i64), Vec<u32>> = HashMap::new();
    for (i, t) in tris.iter().enumerate() {
        let c = corners(t);
        let lo = c[0].inf(&c[1]).inf(&c[2]);
        let hi = c[0].sup(&c[1]).sup(&c[2]);
        let (a, b) = (cell_of(&lo, cell), cell_of(&hi, cell));
        for x in a.0..=b.0 {
            for y in a.1..=b.1 {
                for z in a.2..=b.2 {
                    grid.entry((x, y, z)).or_default().push(i as u32);
                }
            }
        }
    }
    (0..tris.len())
        .into_par_iter()
        .map_init(
            || (vec![u32::MAX; tris.len()], Vec::<(f64, u32)>::new()),
            |(stamp, cand), t| {
                let tri = &tris[t];
                let own = &ring[ring_start[t] as usize..ring_start[t + 1] as usize];
                let half = Vec3::repeat(tri.radius + reach);
                let (a, b) = (
                    cell_of(&(tri.centre - half), cell),
                    cell_of(&(tri.centre + half), cell),
                );
                cand.clear();
                for x in a.0..=b.0 {
                    for y in a.1..=b.1 {
                        for z in a.2..=b.2 {
                            if let Some(list) = grid.get(&(x, y, z)) {
                                for &s in list {
                                    if stamp[s as usize] == t as u32
                                        || own.binary_search(&s).is_ok()
                                    {
                                        continue;
                                    }
                                    stamp[s as usize] = t as u32;
                                    let o = &tris[s as usize];
                                    cand.push((
                                        (tri.centre - o.centre).norm() - tri.radius - o.radius,
                                        s,
                                    ));
                                }
                            }
                        }
                    }
                }
                cand.sort_by(|a, b| a.0.total_cmp(&b.0));
                let mut best = reach;
                for &(lb, s) in cand.iter() {
                    if lb >= best {
                        break;
                    }
                    best = best.min(tri_tri_distance(tri, &tris[s as usize]));
                }
                // Shrink slightly so rounding in the distances cannot overstate it.
                (best * (1.0 - 1e-9)).max(0.0)
            },
        )
        .collect()
}

fn corners(t: &Tri) -> [Vec3; 3] {
    [t.a, t.a + t.ab, t.a + t.ac]
}

/// Exact distance between two triangles: 0 if they intersect, otherwise the
/// least of the vertex-triangle and edge-edge distances.
fn tri_tri_distance(s: &Tri, t: &Tri) -> f64 {
    let (cs, ct) = (corners(s), corners(t));
    let mut d2 = f64::INFINITY;
    for k in 0..3 {
        d2 = d2.min(sq_dist(t, &cs[k])).min(sq_dist(s, &ct[k]));
        for l in 0..3 {
            d2 = d2.min(seg_seg_sq(
                &cs[k],
                &cs[(k + 1) % 3],
                &ct[l],
                &ct[(l + 1) % 3],
            ));
        }
    }
    // Only intersecting triangles can be closer than the feature distances say.
    for k in 0..3 {
        if segment_hits_triangle(&cs[k], &cs[(k + 1) % 3], &ct)
            || segment_hits_triangle(&ct[k], &ct[(k + 1) % 3], &cs)
        {
            return 0.0;
        }
    }
    d2.sqrt()
}

/// Does segment pq cross triangle `tri` (Moller-Trumbore, closed)?
fn segment_hits_triangle(p: &Vec3, q: &Vec3, tri: &[Vec3; 3]) -> bool {
    let dir = q - p;
    let e1 = tri[1] - tri[0];
    let e2 = tri[2] - tri[0];
    let h = dir.cross(&e2);
    let a = e1.dot(&h);
    if a.abs() < 1e-300 {
        return false;
    }
    let f = 1.0 / a;
    let s = p - tri[0];
    let u = f * s.dot(&h);
    if !(0.0..=1.0).contains(&u) {
        return false;
    }
    let qv = s.cross(&e1);
    let v = f * dir.dot(&qv);
    if v < 0.0 || u + v > 1.0 {
        return false;
    }
    let t = f * e2.dot(&qv);
    (0.0..=1.0).contains(&t)
}

/// Squared distance between segments p1q1 and p2q2 (Ericson 5.1.9).
fn seg_seg_sq(p1: &Vec3, q1: &Vec3, p2: &Vec3, q2: &Vec3) -> f64 {
    let d1 = q1 - p1;
    let d2 = q2 - p2;
    let r = p1 - p2;
    let a = d1.norm_squared();
    let e = d2.norm_squared();
    let f = d2.dot(&r);
    let (s, t);
    if a <= 1e-300 && e <= 1e-300 {
        return r.norm_squared();
    }
    if a <= 1e-300 {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= 1e-300 {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s0 = if denom > 0.0 {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let mut t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t0 = 0.0;
                s0 = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t0 = 1.0;
                s0 = ((b - c) / a).clamp(0.0, 1.0);
            }
            s = s0;
            t = t0;
        }
    }
    ((p1 + d1 * s) - (p2 + d2 * t)).norm_squared()
}

/// The boundary edges of an open mesh as a polyline (None if closed).
fn rim_polyline(mesh: &Mesh) -> Option<Polyline> {
    let nb = mesh.edge_neighbors();
    let mut edges: Vec<[u32; 2]> = Vec::new();
    for (t, tri) in mesh.triangles().iter().enumerate() {
        for k in 0..3 {
            if nb[t][k] == crate::geometry::mesh::NONE {
                edges.push([tri[k], tri[(k + 1) % 3]]);
            }
        }
    }
    if edges.is_empty() {
        return None;
    }
    let verts: Vec<PVec> = mesh
        .vertices()
        .iter()
        .map(|p| PVec::new(p.x, p.y, p.z))
        .collect();
    Some(Polyline::new(verts, Some(edges)))
}
