//! The quadriceps wrap over the trochlea: the femoral surface the tendon
//! runs over in deep flexion, as a convex sagittal profile, and the taut
//! (frictionless) path of the tendon over it (docs/rig.md "Quadriceps
//! wrap").
//!
//! The profile is the section of the femoral mesh's trochlea by the plane
//! `z = z0` of the femoral frame (the groove floor), its convex hull pushed
//! out by the tendon's half thickness, and treated as extruded along the
//! femoral ML axis. Over an extruded convex surface the shortest path from
//! the mount to the patella projects onto the shortest planar path around
//! the profile, with z linear in the projected length (the surface
//! develops flat), so the 3D length is `hypot(L_xy, dz)`.

use nalgebra::Vector2;

use crate::error::{Error, Result};
use crate::geometry::Mesh;
use crate::math::Pt3;

type V2 = Vector2<f64>;

fn cross(a: V2, b: V2) -> f64 {
    a.x * b.y - a.y * b.x
}

/// The wrap surface: a convex polygon in the femoral sagittal (x, y) plane,
/// counter-clockwise seen along +Z.
#[derive(Clone, Debug)]
pub struct WrapProfile {
    hull: Vec<V2>,
}

/// The quadriceps path in the femoral frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QuadPath {
    /// Where the line from the mount first meets the profile (the mount
    /// when straight).
    pub first: Pt3,
    /// The last point on the femur: the patella is pulled from its
    /// attachment towards it, and the femur takes the opposite force here
    /// (the resultant of the mount force and the wrap's pressure, for a
    /// frictionless wrap; docs/rig.md).
    pub via: Pt3,
    /// Path length mount to attachment, m.
    pub length: f64,
    /// Angle the line turns through on the profile, rad (0: straight).
    pub wrap_angle: f64,
}

impl QuadPath {
    /// The straight line from `mount` to `att`.
    pub fn straight(mount: &Pt3, att: &Pt3) -> QuadPath {
        QuadPath {
            first: *mount,
            via: *mount,
            length: (att - mount).norm(),
            wrap_angle: 0.0,
        }
    }
}

impl WrapProfile {
    /// The section of `faces` of `mesh` by the plane `z = z0`, its convex
    /// hull offset outwards by `half_thickness`. `ctx` names the rig file's
    /// table in errors.
    pub fn from_mesh(
        mesh: &Mesh,
        faces: &[usize],
        z0: f64,
        half_thickness: f64,
        ctx: &str,
    ) -> Result<WrapProfile> {
        if !(half_thickness.is_finite() && half_thickness >= 0.0) {
            return Err(Error::parameter(
                ctx,
                "half_thickness",
                half_thickness,
                "a finite thickness >= 0 (m)",
            ));
        }
        let v = mesh.vertices();
        let mut pts = Vec::new();
        for &t in faces {
            let tri = mesh.triangles()[t];
            for k in 0..3 {
                let (a, b) = (v[tri[k] as usize], v[tri[(k + 1) % 3] as usize]);
                let (da, db) = (a.z - z0, b.z - z0);
                if da == 0.0 {
                    pts.push(V2::new(a.x, a.y));
                } else if da * db < 0.0 {
                    let s = da / (da - db);
                    let p = a + (b - a) * s;
                    pts.push(V2::new(p.x, p.y));
                }
            }
        }
        let hull = convex_hull(pts);
        if hull.len() < 3 {
            return Err(Error::parameter(
                ctx,
                "z",
                z0,
                "a plane that cuts the femoral trochlea (the wrap profile is its section)",
            ));
        }
        Ok(WrapProfile {
            hull: offset(&hull, half_thickness),
        })
    }

    /// The profile's vertices (femoral x, y; counter-clockwise), m.
    pub fn vertices(&self) -> &[V2] {
        &self.hull
    }

    /// Whether the planar point lies strictly inside the profile.
    pub fn contains(&self, p: V2) -> bool {
        let n = self.hull.len();
        (0..n).all(|i| cross(self.hull[(i + 1) % n] - self.hull[i], p - self.hull[i]) > 0.0)
    }

    /// The taut path from `mount` to `att` (femoral frame) over the
    /// anterior side of the profile: straight while the segment clears the
    /// profile, else tangent, along the profile clockwise (seen along +Z)
    /// and tangent again. An attachment inside the profile gives the
    /// straight line (the route check then reports it).
    pub fn path(&self, mount: &Pt3, att: &Pt3) -> QuadPath {
        let Some((ia, ib)) = self.tangents(mount, att) else {
            return QuadPath::straight(mount, att);
        };
        let h = &self.hull;
        let n = h.len();
        let (a, b) = (V2::new(mount.x, mount.y), V2::new(att.x, att.y));
        // Clockwise along the counter-clockwise hull: falling indices.
        let mut on = 0.0;
        let mut i = ia;
        while i != ib {
            let j = (i + n - 1) % n;
            on += (h[j] - h[i]).norm();
            i = j;
        }
        let (d1, d3) = (h[ia] - a, b - h[ib]);
        let (l1, l3) = (d1.norm(), d3.norm());
        let lxy = l1 + on + l3;
        let dz = att.z - mount.z;
        QuadPath {
            first: Pt3::new(h[ia].x, h[ia].y, mount.z + dz * l1 / lxy),
            via: Pt3::new(h[ib].x, h[ib].y, mount.z + dz * (lxy - l3) / lxy),
            length: lxy.hypot(dz),
            wrap_angle: (-cross(d1, d3)).atan2(d1.dot(&d3)).max(0.0),
        }
    }

    /// The hull indices where the wrapped path meets and leaves the
    /// profile, `None` when the path is straight.
    fn tangents(&self, mount: &Pt3, att: &Pt3) -> Option<(usize, usize)> {
        let (a, b) = (V2::new(mount.x, mount.y), V2::new(att.x, att.y));
        if !self.segment_enters(a, b) || self.contains(b) {
            return None;
        }
        let h = &self.hull;
        // From the mount, the most counter-clockwise vertex: every other
        // vertex lies right of the line towards it. From the attachment,
        // the most clockwise one.
        let (mut ia, mut ib) = (0, 0);
        for i in 1..h.len() {
            if cross(h[ia] - a, h[i] - a) > 0.0 {
                ia = i;
            }
            if cross(h[ib] - b, h[i] - b) < 0.0 {
                ib = i;
            }
        }
        Some((ia, ib))
    }

    /// Whether the open segment a-b passes through the profile's interior
    /// (Cyrus-Beck clipping against the edges' half-planes).
    fn segment_enters(&self, a: V2, b: V2) -> bool {
        let h = &self.hull;
        let n = h.len();
        let (mut t0, mut t1) = (0.0f64, 1.0f64);
        let d = b - a;
        for i in 0..n {
            let e = h[(i + 1) % n] - h[i];
            // Outward normal of a counter-clockwise edge.
            let nrm = V2::new(e.y, -e.x);
            let num = nrm.dot(&(h[i] - a));
            let den = nrm.dot(&d);
            if den == 0.0 {
                if num <= 0.0 {
                    return false;
                }
            } else if den > 0.0 {
                t1 = t1.min(num / den);
            } else {
                t0 = t0.max(num / den);
            }
            if t0 >= t1 {
                return false;
            }
        }
        t1 - t0 > 1e-12
    }
}

/// Convex hull, counter-clockwise, without collinear points (monotone
/// chain).
fn convex_hull(mut pts: Vec<V2>) -> Vec<V2> {
    pts.sort_by(|p, q| p.x.total_cmp(&q.x).then(p.y.total_cmp(&q.y)));
    pts.dedup_by(|p, q| (*p - *q).norm() < 1e-12);
    if pts.len() < 3 {
        return pts;
    }
    let mut lower = half_hull(pts.iter());
    let mut upper = half_hull(pts.iter().rev());
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// One chain of the monotone-chain hull: the points in the given order,
/// keeping only left turns.
fn half_hull<'a>(pts: impl Iterator<Item = &'a V2>) -> Vec<V2> {
    let mut h: Vec<V2> = Vec::new();
    for &p in pts {
        while h.len() >= 2 && cross(h[h.len() - 1] - h[h.len() - 2], p - h[h.len() - 2]) <= 0.0 {
            h.pop();
        }
        h.push(p);
    }
    h
}

/// Each vertex of a convex counter-clockwise polygon moved out so that
/// every edge moves out by `d` (parallel offset; the corners are not
/// rounded, which on a profile sampled at the mesh size is within a
/// fraction of a micrometre of the rounded offset).
fn offset(hull: &[V2], d: f64) -> Vec<V2> {
    let n = hull.len();
    let out_normal = |i: usize| {
        let e = hull[(i + 1) % n] - hull[i];
        V2::new(e.y, -e.x).normalize()
    };
    (0..n)
        .map(|i| {
            let (n0, n1) = (out_normal((i + n - 1) % n), out_normal(i));
            let nv = (n0 + n1).normalize();
            hull[i] + nv * (d / nv.dot(&n1))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A regular 400-gon of radius r about c approximates a cylinder.
    fn circle(c: V2, r: f64) -> WrapProfile {
        let hull = (0..400)
            .map(|k| {
                let t = std::f64::consts::TAU * k as f64 / 400.0;
                c + r * V2::new(t.cos(), t.sin())
            })
            .collect();
        WrapProfile { hull }
    }

    #[test]
    fn wrap_over_a_circle_has_the_tangent_arc_length() {
        let w = circle(V2::zeros(), 0.01);
        // From (0.03, 0.05) down to (0.0, -0.03): the straight line passes
        // inside; the taut path is tangent + arc + tangent.
        let a = V2::new(0.03, 0.05);
        let b = V2::new(-0.01, -0.03);
        let p = w.path(&Pt3::new(a.x, a.y, 0.0), &Pt3::new(b.x, b.y, 0.0));
        let r = 0.01;
        let tan = |q: V2| (q.norm_squared() - r * r).sqrt();
        // Clockwise from a's tangent point to b's: the angle between the
        // tangent points seen from the centre.
        let ang = |q: V2, s: f64| q.y.atan2(q.x) + s * (r / q.norm()).acos();
        let ta = ang(a, -1.0);
        let tb = ang(b, 1.0);
        let arc = (ta - tb).rem_euclid(std::f64::consts::TAU);
        let expect = tan(a) + r * arc + tan(b);
        assert!((p.length - expect).abs() < 2e-6, "{} vs {expect}", p.length);
        assert!(p.length > (b - a).norm());
        // A line that clears the circle stays straight.
        let q = w.path(&Pt3::new(0.03, 0.05, 0.0), &Pt3::new(0.03, -0.03, 0.0));
        assert_eq!(q.wrap_angle, 0.0);
        assert!((q.length - 0.08).abs() < 1e-15);
    }

    #[test]
    fn offset_moves_every_edge_by_the_distance() {
        let sq = vec![
            V2::new(0.0, 0.0),
            V2::new(1.0, 0.0),
            V2::new(1.0, 1.0),
            V2::new(0.0, 1.0),
        ];
        let o = offset(&convex_hull(sq), 0.1);
        for v in &o {
            assert!((v.x.abs().max((v.x - 1.0).abs()) - 1.1).abs() < 1e-12);
        }
    }
}
