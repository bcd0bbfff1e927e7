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
//!
//! A third, the plane certificate of a patch of triangles ([`PlaneCert`]),
//! lets the warm search skip a spring that slides along a convex sheet.
//!
//! `sep[t]` and the plane certificates are computed on
//! first use and kept (pure functions of the mesh, so the order of use
//! cannot change an answer): a run touches a few thousand of the femoral
//! component's 42k triangles, and building them all up front cost several
//! times the AP drawer itself.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::OnceLock;

use parry3d_f64::math::Vector as PVec;
use parry3d_f64::query::PointQuery;
use parry3d_f64::shape::{CompositeShapeRef, Polyline, TriMesh};

use crate::error::{Error, Result};
use crate::geometry::closest::{closest_on_triangle, TriangleRegion};
use crate::geometry::Mesh;
use crate::hash::{FastMap, FastSet};
use crate::math::{Pt3, Vec3};

/// Search radius (beyond max_penetration) of the face-plane clearance bound, m.
const FRONT_SEARCH: f64 = 1e-3;

/// Radius about a patch's origin within which [`PlaneCert`] checks the
/// surface, m: the certificate holds for points within `PLANE_REACH -
/// max_penetration` of the origin. Chosen by measurement with
/// [`PATCH_CELL`] (docs/benchmarks.md): a larger ball lets a spring slide
/// farther on one certificate but meets more grooves and higher vertices.
pub const PLANE_REACH: f64 = 9e-3;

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

/// The plane certificate of a patch: every contact point x (signed distance
/// in (-max_pen, 0)) within `PLANE_REACH - max_pen` of `origin` lies below
/// the patch plane lifted by `slack`: `normal . (x - origin) <= slack`.
/// `slack` is infinite where the surface near the patch is not a sheet
/// facing `normal` (a groove, a notch, the back of a fold).
///
/// Why it holds: x's closest point y lies within `PLANE_REACH` of the
/// origin, on a triangle s whose bounding sphere comes that close, and
/// `x - y` is along `-n_s` (face), in the cone of the two faces' `-n` (a
/// concave edge; a convex edge has no contact points in its region) or
/// inside the star of a vertex (the angle-weighted pseudo-normal gives the
/// side exactly, Baerentzen and Aanaes 2005). So when every such s has
/// `normal . n_s >= 0.1` and its vertices at most `slack` above the plane,
/// `normal . (x - origin) <= normal . (y - origin) <= slack`. For a vertex
/// y the star lies below the plane through y normal to `x - y` (x is in
/// the vertex's Voronoi region), and with every star normal facing
/// `normal` a point above y along `normal` with that property is above
/// the star, outside. A point whose closest feature is on the rim is
/// outside by definition. Then a spring point q with
/// `normal . (q - origin) > slack` and `|q - origin| < PLANE_REACH -
/// max_pen` is out of contact, however far it slid along the patch: the
/// bound the 1-Lipschitz clearance cannot give (a spring 0.3 mm above a
/// condyle slides millimetres in a drawer while its height changes by a
/// tenth of that).
#[derive(Clone, Copy, Debug)]
pub struct PlaneCert {
    /// The area-weighted mean of the patch's triangle centres.
    pub origin: Pt3,
    /// The area-weighted mean of their normals (unit).
    pub normal: Vec3,
    /// m, >= 0, or infinite.
    pub slack: f64,
}

/// The cap of a separation certificate ([`TargetMesh::separation`]): a
/// larger one certifies a point farther from the surface but is built from
/// more candidates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reach {
    /// Half a median triangle radius: for points near the surface (springs
    /// out of contact, clearance lattice nodes).
    Near = 0,
    /// Two median triangle radii: for springs last found behind the
    /// surface, whose penetration may be deep under a high load.
    Deep = 1,
}

/// Edge of the cells whose triangles form one patch of the plane
/// certificate, m: springs whose closest points fall in one cell share it.
pub const PATCH_CELL: f64 = 3e-3;

/// Triangles grouped by the `PATCH_CELL` cell of their centres, patches
/// numbered in order of their first triangle: (patch of each triangle,
/// compressed rows of each patch's triangles).
fn patches(tris: &[Tri]) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    let mut id: FastMap<(i64, i64, i64), u32> = FastMap::default();
    let tri_patch: Vec<u32> = tris
        .iter()
        .map(|t| {
            let n = id.len() as u32;
            *id.entry(cell_of(&t.centre, PATCH_CELL)).or_insert(n)
        })
        .collect();
    let mut start = vec![0u32; id.len() + 1];
    for &p in &tri_patch {
        start[p as usize + 1] += 1;
    }
    for k in 1..start.len() {
        start[k] += start[k - 1];
    }
    let mut fill = start.clone();
    let mut list = vec![0u32; tris.len()];
    for (t, &p) in tri_patch.iter().enumerate() {
        list[fill[p as usize] as usize] = t as u32;
        fill[p as usize] += 1;
    }
    (tri_patch, start, list)
}

/// What the plane certificate needs of each patch.
#[derive(Clone, Copy, Debug)]
struct PatchInfo {
    /// Area-weighted mean of the triangle centres, and of the normals (unit).
    origin: Pt3,
    normal: Vec3,
    /// Every triangle's bounding sphere lies within this of `origin`.
    radius: f64,
    /// The least `normal . n_s` over the patch's triangles; not positive
    /// when the patch folds (its normals cancel, or one faces away).
    cos_half: f64,
    /// Its vertices' extent about `origin`: the largest distance across
    /// `normal`, and the lowest and highest height along it.
    across: f64,
    below: f64,
    above: f64,
}

/// Per patch its [`PatchInfo`] and its vertices (compressed rows, each
/// vertex once per patch).
fn patch_summaries(
    tris: &[Tri],
    vertices: &[Pt3],
    idx: &[[u32; 3]],
    start: &[u32],
    list: &[u32],
) -> (Vec<PatchInfo>, Vec<u32>, Vec<u32>) {
    let mut info = Vec::with_capacity(start.len() - 1);
    let mut vstart = vec![0u32];
    let mut verts: Vec<u32> = Vec::new();
    for p in 0..start.len() - 1 {
        let own = &list[start[p] as usize..start[p + 1] as usize];
        let (mut n, mut o, mut area) = (Vec3::zeros(), Vec3::zeros(), 0.0);
        for &t in own {
            let tri = &tris[t as usize];
            let a = 0.5 * tri.ab.cross(&tri.ac).norm();
            n += tri.n * a;
            o += tri.centre * a;
            area += a;
        }
        let len = n.norm();
        let folded = !(area > 0.0 && len > 0.5 * area);
        let (n, o) = if folded {
            (tris[own[0] as usize].n, tris[own[0] as usize].centre)
        } else {
            (n / len, o / area)
        };
        let mut radius = 0.0f64;
        let mut cos_half = if folded { -1.0 } else { 1.0f64 };
        for &t in own {
            let tri = &tris[t as usize];
            radius = radius.max((tri.centre - o).norm() + tri.radius);
            cos_half = cos_half.min(n.dot(&tri.n));
        }
        let mut own_verts: Vec<u32> = own.iter().flat_map(|&t| idx[t as usize]).collect();
        own_verts.sort_unstable();
        own_verts.dedup();
        let (mut across, mut below, mut above) = (0.0f64, 0.0f64, 0.0f64);
        for &v in &own_verts {
            let r = vertices[v as usize].coords - o;
            let h = n.dot(&r);
            across = across.max((r - n * h).norm());
            below = below.min(h);
            above = above.max(h);
        }
        info.push(PatchInfo {
            origin: Pt3::from(o),
            normal: n,
            // Margin for rounding in the distances.
            radius: radius * (1.0 + 1e-9) + 1e-12,
            cos_half,
            across,
            below,
            above,
        });
        verts.extend_from_slice(&own_verts);
        vstart.push(verts.len() as u32);
    }
    (info, vstart, verts)
}

/// An upper bound on `n . (v - o)` over the vertices v of patch `other`,
/// from their extent about its origin (across its normal, along it), with
/// a margin for rounding: below the running maximum, the patch cannot
/// raise it.
fn height_bound(n: &Vec3, o: &Pt3, other: &PatchInfo) -> f64 {
    let c = n.dot(&other.normal);
    let sin = (1.0 - c * c).max(0.0).sqrt();
    let along = (other.below * c).max(other.above * c);
    n.dot(&(other.origin - o)) + sin * other.across + along + 1e-12
}

/// Whether every normal of patch `other` is sure to have `n . n_s >= 0.1`
/// by its normal cone: the angle from `n` to any of them is at most the
/// angle to the cone's axis plus the cone's half-angle.
fn cone_faces(n: &Vec3, other: &PatchInfo) -> bool {
    let (ca, cb) = (n.dot(&other.normal), other.cos_half);
    if ca <= 0.0 || cb <= 0.0 {
        return false;
    }
    let (sa, sb) = (
        (1.0 - ca * ca).max(0.0).sqrt(),
        (1.0 - cb * cb).max(0.0).sqrt(),
    );
    // cos(a + b), with a margin for rounding.
    ca * cb - sa * sb >= 0.1 + 1e-9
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
    /// f64 bits of `sep[t]`, or `NOT_YET` before its first use, at two
    /// caps ([`Reach`]).
    sep: [Vec<AtomicU64>; 2],
    /// The caps of `sep` (half and two median triangle radii, measured in
    /// docs/contact.md): every `sep[t]` is below its cap, so beyond it from
    /// its seed a point goes straight to the BVH.
    sep_reach: [f64; 2],
    /// Triangles by the cell (four median radii) of their centres.
    sep_grid: CellGrid,
    /// The triangles grouped by the cell (`PATCH_CELL`) of their centres:
    /// triangle t belongs to patch `tri_patch[t]`, whose triangles are
    /// `patch_tris[patch_start[p]..patch_start[p + 1]]`, and whose plane
    /// certificate is built on first use.
    tri_patch: Vec<u32>,
    patch_start: Vec<u32>,
    patch_tris: Vec<u32>,
    /// Each patch's plane, bounding sphere and normal cone, and its
    /// vertices (`patch_verts[patch_vstart[p]..patch_vstart[p + 1]]`).
    patch_info: Vec<PatchInfo>,
    /// Patches by the cell (`PLANE_REACH`) of their origins, and the
    /// largest patch radius.
    patch_grid: CellGrid,
    patch_radius_max: f64,
    patch_vstart: Vec<u32>,
    patch_verts: Vec<u32>,
    patch_cert: Vec<OnceLock<PlaneCert>>,
    /// Largest triangle radius, m.
    tri_radius_max: f64,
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
        let tris = triangles(&mesh);

        let (ring_start, ring) = triangle_rings(&mesh);

        let (vertex_normals, edge_normals) = pseudo_normals(&mesh);

        let max_radius = mesh
            .vertices()
            .iter()
            .map(|p| p.coords.norm())
            .fold(0.0, f64::max);
        let mut radii: Vec<f64> = tris.iter().map(|t| t.radius).collect();
        radii.sort_by(f64::total_cmp);
        let median = radii[radii.len() / 2];
        let tri_radius_max = radii[radii.len() - 1];
        let sep_grid = CellGrid::by_centre(&tris, 4.0 * median);
        let n_tris = tris.len();
        let rim_line = rim_polyline(&mesh);
        let (tri_patch, patch_start, patch_tris) = patches(&tris);
        let (patch_info, patch_vstart, patch_verts) = patch_summaries(
            &tris,
            mesh.vertices(),
            mesh.triangles(),
            &patch_start,
            &patch_tris,
        );
        let patch_radius_max = patch_info.iter().map(|p| p.radius).fold(0.0, f64::max);
        let patch_grid =
            CellGrid::of_points(patch_info.iter().map(|p| p.origin.coords), PLANE_REACH);
        let (rim_vertex, rim_edge) = rim_edges(&mesh);
        let rim = rim_clearances(&tris, rim_line.as_ref());
        let (tri_edge_normal, tri_edge_rim) = triangle_edges(&mesh, &edge_normals, &rim_edge);
        Ok(TargetMesh {
            mesh,
            bvh,
            tris,
            ring_start,
            ring,
            sep: std::array::from_fn(|_| (0..n_tris).map(|_| AtomicU64::new(NOT_YET)).collect()),
            sep_reach: [0.5 * median, 2.0 * median],
            sep_grid,
            patch_cert: (0..patch_start.len() - 1)
                .map(|_| OnceLock::new())
                .collect(),
            tri_patch,
            patch_start,
            patch_tris,
            patch_info,
            patch_grid,
            patch_radius_max,
            patch_vstart,
            patch_verts,
            tri_radius_max,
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

    /// Separation certificate of triangle `t` (see the module header) at
    /// the cap `reach`, m.
    pub fn separation(&self, t: u32, reach: Reach) -> f64 {
        cached(&self.sep[reach as usize][t as usize], || {
            self.compute_separation(t as usize, self.sep_reach[reach as usize])
        })
    }

    /// The value of a `sep` at cap `reach` that reached it (the cap, shrunk
    /// as every value is).
    #[inline]
    fn sep_capped(&self, reach: Reach) -> f64 {
        shrink_sep(self.sep_reach[reach as usize])
    }

    /// `sep[t]` = min over triangles s outside ring(t) of the exact distance
    /// between the two triangles, capped at `reach`: any triangle not in
    /// the cells near t is farther than that from it.
    fn compute_separation(&self, t: usize, reach: f64) -> f64 {
        let tri = &self.tris[t];
        let own = &self.ring[self.ring_start[t] as usize..self.ring_start[t + 1] as usize];
        // Triangles by centre: one within reach has its centre within
        // this box.
        let half = Vec3::repeat(tri.radius + reach + self.tri_radius_max);
        let mut cand: Vec<u64> = Vec::new();
        self.sep_grid
            .for_each_near(&(tri.centre - half), &(tri.centre + half), |s| {
                let o = &self.tris[s as usize];
                let lb = (tri.centre - o.centre).norm() - tri.radius - o.radius;
                if lb < reach && own.binary_search(&s).is_err() {
                    cand.push(sort_key(key_below(lb), s));
                }
            });
        // Nearest first, so the bound prunes the rest.
        cand.sort_unstable();
        let mut best = reach;
        let axes = separating_axes(tri);
        for &c in &cand {
            let (lb, s) = from_sort_key(c);
            if f64::from(lb) >= best {
                break;
            }
            let o = &self.tris[s as usize];
            // The exact distance only where the cheap bound leaves room.
            if axis_gap(&axes, o) < best {
                best = best.min(tri_tri_distance(tri, o));
            }
        }
        shrink_sep(best)
    }

    /// Unit normal of triangle `t` (the gradient of the distance to a point
    /// whose closest feature is t's interior).
    #[inline]
    pub fn normal(&self, t: u32) -> Vec3 {
        self.tris[t as usize].n
    }

    /// The patch (group of triangles) that triangle `t` belongs to.
    #[inline]
    pub fn patch_of(&self, t: u32) -> u32 {
        self.tri_patch[t as usize]
    }

    /// The plane certificate of patch `p` ([`PlaneCert`]), built on first use.
    pub fn plane_cert(&self, p: u32) -> &PlaneCert {
        self.patch_cert[p as usize].get_or_init(|| self.compute_plane_cert(p as usize))
    }

    fn compute_plane_cert(&self, p: usize) -> PlaneCert {
        let info = &self.patch_info[p];
        let (n, o) = (info.normal, info.origin);
        if info.cos_half <= 0.0 {
            // The patch folds over itself (a sharp edge inside the cell).
            return PlaneCert {
                origin: o,
                normal: n,
                slack: f64::INFINITY,
            };
        }
        let reach = PLANE_REACH;
        // Every vertex of a triangle within reach is within this of o.
        let vreach = reach + 2.0 * self.tri_radius_max;
        let verts = self.mesh.vertices();
        // The patches that can come within reach, this one first: its
        // vertices are the highest in most places, and set the bound that
        // lets the others' be skipped.
        let mut near = vec![p as u32];
        let half = Vec3::repeat(reach + self.patch_radius_max);
        self.patch_grid
            .for_each_near(&(o.coords - half), &(o.coords + half), |q| {
                if q as usize != p {
                    near.push(q);
                }
            });
        let mut delta = 0.0f64;
        for &q in &near {
            let q = q as usize;
            let other = &self.patch_info[q];
            // No triangle (nor vertex) of patch q comes closer to o than this.
            let gap = (other.origin - o).norm() - other.radius;
            if gap >= reach {
                continue;
            }
            // Well inside the hemisphere: the star of every vertex is then
            // a graph over the patch plane. Patch q's normal cone settles
            // it for all of its triangles at once when it can.
            if !cone_faces(&n, other) {
                for &s in
                    &self.patch_tris[self.patch_start[q] as usize..self.patch_start[q + 1] as usize]
                {
                    let tri = &self.tris[s as usize];
                    let far = reach + tri.radius;
                    if (o.coords - tri.centre).norm_squared() < far * far && n.dot(&tri.n) < 0.1 {
                        return PlaneCert {
                            origin: o,
                            normal: n,
                            slack: f64::INFINITY,
                        };
                    }
                }
            }
            if gap < vreach && height_bound(&n, &o, other) >= delta {
                let vs = &self.patch_verts
                    [self.patch_vstart[q] as usize..self.patch_vstart[q + 1] as usize];
                for &v in vs {
                    let r = verts[v as usize] - o;
                    if r.norm_squared() < vreach * vreach {
                        delta = delta.max(n.dot(&r));
                    }
                }
            }
        }
        PlaneCert {
            origin: o,
            normal: n,
            // Margin for rounding in the heights.
            slack: delta * (1.0 + 1e-9) + 1e-12,
        }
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
    /// A distance in the target frame: how much of it a rigid motion of the
    /// target uses up is the search state's business.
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
            let reach2 = reach * reach;
            for f in self
                .bvh
                .bvh()
                .leaves(|node| box_gap2(node.mins(), node.maxs(), pq) <= reach2)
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
        c
    }

    /// Distance along the unit direction `dir` from `q` to the first
    /// crossing of the surface within `max`, if any (either side counts).
    pub fn ray_hit(&self, q: &Pt3, dir: &Vec3, max: f64) -> Option<f64> {
        use parry3d_f64::query::{Ray, RayCast};
        let ray = Ray::new(PVec::new(q.x, q.y, q.z), PVec::new(dir.x, dir.y, dir.z));
        self.bvh.cast_local_ray(&ray, max, false)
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

    /// The exact closest point for a point at distance `a` from some
    /// triangle (the warm walk's best): the BVH query within `a`.
    #[inline]
    fn closest_attained(&self, q: &Pt3, a: f64) -> Closest {
        self.closest_within(q, a * (1.0 + 1e-9) + 1e-15)
    }

    /// A closest triangle within `max` of `p`, by a best-first search of
    /// parry3d's BVH on squared distances: the boxes' and our triangles'
    /// own (parry's point projection would also locate the point on each
    /// triangle it visits, which the canonical `finish` does once).
    fn project(&self, p: PVec, max: f64) -> Option<u32> {
        let q = Vec3::new(p.x, p.y, p.z);
        // f64::MAX squared is infinite: no bound.
        self.bvh
            .bvh()
            .find_best(
                max * max,
                |node, _| box_gap2(node.mins(), node.maxs(), p),
                |s, _| Some(sq_dist(&self.tris[s as usize], &q)),
            )
            .map(|(id, _)| id)
    }

    /// Warm query from a seed triangle: walk over vertex rings to a local
    /// minimum and accept it only with the separation certificate; otherwise
    /// fall back to the cold query. Returns the result and whether the warm
    /// path answered.
    #[inline]
    pub fn closest_warm(&self, q: &Pt3, seed: u32) -> (Closest, bool) {
        let (c, warm, _) = self.closest_warm_kept(q, seed, Reach::Near);
        (c, warm)
    }

    /// [`Self::closest_warm`], and how far `q` may move with the answer's
    /// triangle staying strictly the closest (0 when the walk cannot show
    /// it): half the gap between its distance `a` and a lower bound on
    /// every other triangle's, from the ring's distances and `sep - a`
    /// beyond the ring. Distances are 1-Lipschitz, so within half the gap
    /// the triangle's distance stays below every other's, and every search
    /// would answer with it.
    #[inline]
    pub fn closest_warm_kept(&self, q: &Pt3, seed: u32, reach: Reach) -> (Closest, bool, f64) {
        let mut t = seed;
        // A point this far from its seed triangle cannot be certified by the
        // ring (that needs 2a < sep); go straight to the bounded query, whose
        // bound the seed's distance already gives.
        let a0 = sq_dist(&self.tris[t as usize], &q.coords).sqrt();
        if a0 > self.sep_reach[reach as usize] {
            return (self.closest_attained(q, a0), false, 0.0);
        }
        let mut a = f64::MAX;
        for _ in 0..6 {
            let (best, d2, runner) = self.best_in_ring_runner(t, q);
            a = d2.sqrt();
            if best == t {
                // Margin for rounding in the bound itself.
                let need = 2.0 * a * (1.0 + 1e-9) + 1e-15;
                let mut sep = self.separation(t, Reach::Near);
                // The near certificate falls short only by its cap: the
                // wider one, when asked for.
                if need >= sep && reach == Reach::Deep && sep >= self.sep_capped(Reach::Near) {
                    sep = self.separation(t, Reach::Deep);
                }
                if need < sep {
                    let gap = runner.min(sep - a) - a;
                    // Shrunk so rounding in the distances cannot overstate it.
                    let keep = (0.5 * gap * (1.0 - 1e-9) - 1e-15).max(0.0);
                    return (self.finish(t, q), true, keep);
                }
                break;
            }
            t = best;
        }
        // The walk attained distance a (at t): the global answer lies within it.
        (self.closest_attained(q, a), false, 0.0)
    }

    /// The closest point of `q` when triangle `t` is known to be the
    /// closest triangle (the answer every search would give then).
    #[inline]
    pub fn closest_on(&self, t: u32, q: &Pt3) -> Closest {
        self.finish(t, q)
    }

    /// Best triangle (smallest distance; ties to the lower index) among the
    /// ring of `t`, with its squared distance.
    #[inline]
    fn best_in_ring(&self, t: u32, q: &Pt3) -> (u32, f64) {
        self.ring_best(t, q, None)
    }

    /// [`Self::best_in_ring`], with a lower bound on the distance of every
    /// other triangle of the ring (infinite when there is none).
    #[inline]
    fn best_in_ring_runner(&self, t: u32, q: &Pt3) -> (u32, f64, f64) {
        let mut runner = f64::INFINITY;
        let (best, d2) = self.ring_best(t, q, Some(&mut runner));
        (best, d2, runner)
    }

    #[inline]
    fn ring_best(&self, t: u32, q: &Pt3, mut runner: Option<&mut f64>) -> (u32, f64) {
        let ring = &self.ring
            [self.ring_start[t as usize] as usize..self.ring_start[t as usize + 1] as usize];
        let mut best = (t, sq_dist(&self.tris[t as usize], &q.coords));
        let mut b = best.1.sqrt();
        for &s in ring {
            self.improve(&mut best, &mut b, s, q, runner.as_deref_mut());
        }
        best
    }

    /// Replace `best` (triangle, squared distance; `b` its distance) by
    /// triangle `s` if `s` is closer to `q`, or as close with a lower index.
    #[inline]
    fn improve(
        &self,
        best: &mut (u32, f64),
        b: &mut f64,
        s: u32,
        q: &Pt3,
        runner: Option<&mut f64>,
    ) {
        if s == best.0 {
            return;
        }
        let tri = &self.tris[s as usize];
        // Bounding-sphere prune, squared: |q - c| > r + b.
        let reach = tri.radius + *b;
        let c2 = (q.coords - tri.centre).norm_squared();
        if c2 > reach * reach {
            if let Some(r) = runner {
                *r = r.min(c2.sqrt() - tri.radius);
            }
            return;
        }
        let d2 = sq_dist(tri, &q.coords);
        let loser = if d2 < best.1 || (d2 == best.1 && s < best.0) {
            let old = *b;
            *best = (s, d2);
            *b = d2.sqrt();
            old
        } else {
            d2.sqrt()
        };
        if let Some(r) = runner {
            *r = r.min(loser);
        }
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

/// Squared distance from `p` to the box `[mins, maxs]` (0 inside).
#[inline]
fn box_gap2(mins: PVec, maxs: PVec, p: PVec) -> f64 {
    (mins - p).max(p - maxs).max(PVec::ZERO).length_squared()
}

/// A separation distance shrunk slightly so that rounding in the distances
/// cannot overstate it.
fn shrink_sep(d: f64) -> f64 {
    (d * (1.0 - 1e-9)).max(0.0)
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

/// `sep[t]` before its first use (no f64 has these bits: a NaN payload).
const NOT_YET: u64 = u64::MAX;

/// A per-triangle value computed on first use: a pure function of the
/// triangle, so two threads computing it at once store the same bits.
#[inline]
fn cached(cell: &AtomicU64, compute: impl FnOnce() -> f64) -> f64 {
    let bits = cell.load(Ordering::Relaxed);
    if bits != NOT_YET {
        return f64::from_bits(bits);
    }
    let v = compute();
    cell.store(v.to_bits(), Ordering::Relaxed);
    v
}

/// `x` as an f32 no larger than `x`, so a key is a lower bound.
fn key_below(x: f64) -> f32 {
    let k = x as f32;
    if f64::from(k) <= x {
        k
    } else if k > 0.0 {
        f32::from_bits(k.to_bits() - 1)
    } else if k == 0.0 {
        -f32::from_bits(1)
    } else {
        f32::from_bits(k.to_bits() + 1)
    }
}

/// `(key, s)` as one integer that sorts by key (IEEE total order), then s.
fn sort_key(key: f32, s: u32) -> u64 {
    let b = key.to_bits();
    let ordered = if b >> 31 == 1 { !b } else { b | 0x8000_0000 };
    (u64::from(ordered) << 32) | u64::from(s)
}

fn from_sort_key(k: u64) -> (f32, u32) {
    let ordered = (k >> 32) as u32;
    let b = if ordered >> 31 == 1 {
        ordered & 0x7fff_ffff
    } else {
        !ordered
    };
    (f32::from_bits(b), k as u32)
}

type Cells = FastMap<(i64, i64, i64), Vec<u32>>;

/// Triangles hashed into cubic cells.
struct CellGrid {
    cell: f64,
    cells: Cells,
}

impl CellGrid {
    /// Each triangle in the cell of its centre.
    fn by_centre(tris: &[Tri], cell: f64) -> CellGrid {
        CellGrid::of_points(tris.iter().map(|t| t.centre), cell)
    }

    /// Each point (by its index) in its cell.
    fn of_points(points: impl Iterator<Item = Vec3>, cell: f64) -> CellGrid {
        let mut cells = Cells::default();
        for (i, p) in points.enumerate() {
            cells.entry(cell_of(&p, cell)).or_default().push(i as u32);
        }
        CellGrid { cell, cells }
    }

    /// Every entry of the cells that the box [lo, hi] touches (an entry may
    /// come more than once).
    fn for_each_near(&self, lo: &Vec3, hi: &Vec3, mut f: impl FnMut(u32)) {
        let (a, b) = (cell_of(lo, self.cell), cell_of(hi, self.cell));
        for x in a.0..=b.0 {
            for y in a.1..=b.1 {
                for z in a.2..=b.2 {
                    if let Some(list) = self.cells.get(&(x, y, z)) {
                        list.iter().for_each(|&s| f(s));
                    }
                }
            }
        }
    }
}

fn corners(t: &Tri) -> [Vec3; 3] {
    [t.a, t.a + t.ab, t.a + t.ac]
}

/// Unit directions with the largest extent of triangle `t` along each:
/// its normal both ways and its three in-plane edge normals (outward).
fn separating_axes(t: &Tri) -> [(Vec3, f64); 5] {
    let c = corners(t);
    let mut axes = [(t.n, 0.0), (-t.n, 0.0), (t.n, 0.0), (t.n, 0.0), (t.n, 0.0)];
    for k in 0..3 {
        let (a, b, opp) = (c[k], c[(k + 1) % 3], c[(k + 2) % 3]);
        let mut m = t.n.cross(&(b - a));
        let len = m.norm();
        if len > 0.0 {
            m /= len;
        }
        if m.dot(&(opp - a)) > 0.0 {
            m = -m;
        }
        axes[2 + k].0 = m;
    }
    for ax in &mut axes {
        ax.1 = c
            .iter()
            .map(|p| ax.0.dot(p))
            .fold(f64::NEG_INFINITY, f64::max);
    }
    axes
}

/// A lower bound on the distance between the triangle of `axes`
/// ([`separating_axes`]) and `s`: the widest gap between their extents
/// along one of the axes (projection onto a unit direction is 1-Lipschitz).
/// Rounded down so it never exceeds the exact distance.
fn axis_gap(axes: &[(Vec3, f64); 5], s: &Tri) -> f64 {
    let c = corners(s);
    let mut gap = f64::NEG_INFINITY;
    for (u, t_max) in axes {
        let s_min = c.iter().map(|p| u.dot(p)).fold(f64::INFINITY, f64::min);
        gap = gap.max(s_min - t_max);
    }
    gap * (1.0 - 1e-9) - 1e-15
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

/// The triangles of `mesh` with their edges, normals, centres and radii.
fn triangles(mesh: &Mesh) -> Vec<Tri> {
    (0..mesh.num_triangles())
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
        .collect()
}

/// Each triangle's one-ring (the triangles sharing a vertex with it, itself
/// included), sorted: triangle t's is `ring[ring_start[t]..ring_start[t + 1]]`.
fn triangle_rings(mesh: &Mesh) -> (Vec<u32>, Vec<u32>) {
    let (vstart, vfaces) = mesh.vertex_faces();
    let mut ring_start = Vec::with_capacity(mesh.num_triangles() + 1);
    let mut ring = Vec::with_capacity(mesh.num_triangles() * 13);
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
    (ring_start, ring)
}

/// Angle-weighted vertex pseudo-normals, and edge pseudo-normals (keyed by
/// the sorted vertex pair) as the sum of the two face normals (a boundary
/// edge keeps its one face normal), all normalised.
fn pseudo_normals(mesh: &Mesh) -> (Vec<Vec3>, FastMap<(u32, u32), Vec3>) {
    let mut vertex_normals = vec![Vec3::zeros(); mesh.vertices().len()];
    let mut edge_normals: FastMap<(u32, u32), Vec3> = FastMap::default();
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
    (vertex_normals, edge_normals)
}

/// The open boundary of `mesh`: which vertices are on it, and its edges as
/// sorted vertex pairs.
fn rim_edges(mesh: &Mesh) -> (Vec<bool>, FastSet<(u32, u32)>) {
    let mut rim_vertex = vec![false; mesh.vertices().len()];
    let mut rim_edge = FastSet::default();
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
    (rim_vertex, rim_edge)
}

/// Per triangle, a lower bound on the distance of its points to the rim
/// (infinite for a closed mesh).
fn rim_clearances(tris: &[Tri], rim_line: Option<&Polyline>) -> Vec<f64> {
    match rim_line {
        Some(line) => tris
            .iter()
            .map(|tri| {
                let c = PVec::new(tri.centre.x, tri.centre.y, tri.centre.z);
                (line.distance_to_local_point(c, false) - tri.radius).max(0.0)
            })
            .collect(),
        None => vec![f64::INFINITY; tris.len()],
    }
}

/// Per triangle and edge, the edge pseudo-normal and whether the edge is on
/// the rim.
#[allow(clippy::type_complexity)]
fn triangle_edges(
    mesh: &Mesh,
    edge_normals: &FastMap<(u32, u32), Vec3>,
    rim_edge: &FastSet<(u32, u32)>,
) -> (Vec<[Vec3; 3]>, Vec<[bool; 3]>) {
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
    (tri_edge_normal, tri_edge_rim)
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
