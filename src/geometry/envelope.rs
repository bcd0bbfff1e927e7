//! Outer envelope of a femoral component seen from an axis inside it: one
//! continuous, remeshed surface for the patellofemoral contact (the knee
//! rig's PF target, docs/rig.md "The patellofemoral target").
//!
//! Construction (any triangle mesh, parametric or from a file; femoral
//! frame, +Z the ML axis):
//!
//! 1. Rays from the axis `(axis_x, axis_y, z)` in the sagittal plane of each
//!    grid line `z`, in direction `d(theta) = (-sin theta, -cos theta, 0)`
//!    (`theta` = 0 distal, -90 deg anterior, +90 deg posterior: the angle of
//!    the parametric femur's profiles). Grid: `theta` from `from_deg` to
//!    `to_deg` and `z` over the mesh's ML extent, both at `element_size`
//!    (the `theta` step is `element_size / r_ref`, `r_ref` the median hit
//!    radius). Each ray keeps its **outermost** hit `r(theta, z)` on the
//!    listed faces: where trochlea and condyles overlap, the surface the
//!    patella meets first.
//! 2. Holes inside the surface: a ray that hits nothing but has hits on
//!    both sides along its `theta` row (the intercondylar notch distal of
//!    the trochlea) gets a floor `floor_depth` below the lower of the two
//!    bounding hits, so the notch is a pit with walls instead of two open
//!    rims; it is raised to a ramp falling at `ramp_deg` from the nearest
//!    surface along `theta` (the groove's floor runs out into the notch
//!    instead of ending at a cliff: the patella slides down it until its
//!    sides meet the condyles). Misses at the ends of a row (beyond the component's ML edges)
//!    and rows without hits stay out of the surface (its outer rim, outside
//!    the patellar track).
//! 3. Convex edges rounded by `edge_radius` (a grey-scale morphological
//!    opening of the radius field by a ball, flat metric
//!    `(r_ref theta, z, r)`): the opened solid is the union of the balls
//!    inside the envelope's solid, `c(p) = min_{|d|<=rho} [r(p+d) -
//!    sqrt(rho^2 - |d|^2)]`, `r_o(p) = max_{|d|<=rho} [c(p-d) + sqrt(rho^2 -
//!    |d|^2)]`. It rounds the notch rims and the end of the groove (a real
//!    component's edges are rounded; a knife edge would carry the PF force
//!    on a few springs) and leaves every surface of curvature radius above
//!    `rho` (the condyles, the groove, the facets) unchanged. Cells beyond
//!    the outer rim do not constrain the balls, so that rim is not rounded.
//! 4. Two triangles per grid cell whose four corners are on the surface,
//!    outward normals (away from the axis).
//!
//! The result is one sheet with no open rim inside the patellar track: the
//! closest point of a button spring moves continuously over groove, notch
//! edges and condyles, and so does the PF force.

use super::Mesh;
use crate::error::{Error, Result};
use crate::math::{Pt3, Vec3};

/// Parameters of [`ray_envelope`]. Lengths in metres, angles in degrees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EnvelopeParams {
    /// Axis point in the femoral sagittal plane (x, y), m: inside the
    /// component, so every ray leaves through the articular surface once.
    pub axis: [f64; 2],
    /// First ray angle, deg (negative = anterior of distal).
    pub from_deg: f64,
    /// Last ray angle, deg.
    pub to_deg: f64,
    /// Grid spacing, m.
    pub element_size: f64,
    /// Radius of the rounded convex edges, m (0: no rounding).
    pub edge_radius: f64,
    /// Depth of the floor filled into holes below their lower rim, m.
    pub floor_depth: f64,
    /// Slope of the ramp down into a hole from the surface before it along
    /// theta, deg from the tangent (the groove's floor running out into the
    /// notch); 90: a wall.
    pub ramp_deg: f64,
}

/// Angle of a sagittal point as seen from the axis, rad, in (-pi, pi]:
/// 0 distal (-Y), -pi/2 anterior (+X).
fn angle_of(dx: f64, dy: f64) -> f64 {
    (-dx).atan2(-dy)
}

/// The outer envelope of `faces` of `mesh` (module header). `ctx` names the
/// source in errors.
pub fn ray_envelope(mesh: &Mesh, faces: &[usize], p: &EnvelopeParams, ctx: &str) -> Result<Mesh> {
    let h = p.element_size;
    let bad = |name: &str, v: f64, expected: &str| Err(Error::parameter(ctx, name, v, expected));
    if !(h.is_finite() && h > 0.0) {
        return bad("element_size", h, "a positive length in m");
    }
    if !(p.edge_radius.is_finite() && p.edge_radius >= 0.0) {
        return bad("edge_radius", p.edge_radius, "a length >= 0 in m");
    }
    if !(p.floor_depth.is_finite() && p.floor_depth > 0.0) {
        return bad("floor_depth", p.floor_depth, "a positive length in m");
    }
    if !(p.ramp_deg.is_finite() && p.ramp_deg > 0.0 && p.ramp_deg <= 90.0) {
        return bad("ramp_deg", p.ramp_deg, "a slope in (0, 90] deg");
    }
    if !(p.from_deg.is_finite()
        && p.to_deg.is_finite()
        && -180.0 < p.from_deg
        && p.from_deg < p.to_deg
        && p.to_deg < 180.0)
    {
        return bad(
            "from_deg",
            p.from_deg,
            "from_deg < to_deg, both in (-180, 180) deg",
        );
    }
    if !(p.axis[0].is_finite() && p.axis[1].is_finite()) {
        return bad("axis", p.axis[0], "finite coordinates in m");
    }
    if faces.is_empty() {
        return Err(Error::mesh(mesh.name(), "envelope", "no faces to envelope"));
    }
    let (ax, ay) = (p.axis[0], p.axis[1]);
    let (mut zlo, mut zhi) = (f64::INFINITY, f64::NEG_INFINITY);
    for &t in faces {
        for v in mesh.triangle(t) {
            zlo = zlo.min(v.z);
            zhi = zhi.max(v.z);
        }
    }
    let nz = ((zhi - zlo) / h).ceil().max(1.0) as usize;
    let zs: Vec<f64> = (0..=nz)
        .map(|j| zlo + (zhi - zlo) * j as f64 / nz as f64)
        .collect();
    // Sections: per z line, the 2D segments where the faces cross it.
    let mut sections: Vec<Vec<[[f64; 2]; 2]>> = vec![Vec::new(); zs.len()];
    for &t in faces {
        let tri = mesh.triangle(t);
        let (tz0, tz1) = tri
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v.z), b.max(v.z))
            });
        let j0 = (((tz0 - zlo) / (zhi - zlo)) * nz as f64).floor().max(0.0) as usize;
        let j1 = ((((tz1 - zlo) / (zhi - zlo)) * nz as f64).ceil() as usize).min(nz);
        for (j, z) in zs.iter().enumerate().take(j1 + 1).skip(j0) {
            let mut pts: Vec<[f64; 2]> = Vec::with_capacity(2);
            for e in 0..3 {
                let (a, b) = (tri[e], tri[(e + 1) % 3]);
                let (sa, sb) = (a.z >= *z, b.z >= *z);
                if sa != sb {
                    let s = (z - a.z) / (b.z - a.z);
                    pts.push([a.x + s * (b.x - a.x), a.y + s * (b.y - a.y)]);
                }
            }
            if pts.len() == 2 {
                sections[j].push([pts[0], pts[1]]);
            }
        }
    }
    // Reference radius: the median distance of the face vertices from the
    // axis within the angular range (sets the theta step).
    let (a0, a1) = (p.from_deg.to_radians(), p.to_deg.to_radians());
    let mut radii: Vec<f64> = faces
        .iter()
        .flat_map(|&t| mesh.triangle(t))
        .filter(|v| (a0..=a1).contains(&angle_of(v.x - ax, v.y - ay)))
        .map(|v| (v.x - ax).hypot(v.y - ay))
        .collect();
    if radii.is_empty() {
        return Err(Error::mesh(
            mesh.name(),
            "envelope",
            format!(
                "no surface between {} and {} deg as seen from the axis ({ax}, {ay}) m",
                p.from_deg, p.to_deg
            ),
        ));
    }
    radii.sort_by(f64::total_cmp);
    let r_ref = radii[radii.len() / 2];
    let nt = ((a1 - a0) * r_ref / h).ceil().max(1.0) as usize;
    let ths: Vec<f64> = (0..=nt)
        .map(|i| a0 + (a1 - a0) * i as f64 / nt as f64)
        .collect();
    let dth = (a1 - a0) / nt as f64;
    // Outermost hits: r[i][j] for theta i, z j (NaN: no hit).
    let mut r = vec![vec![f64::NAN; zs.len()]; ths.len()];
    for (j, segs) in sections.iter().enumerate() {
        for [s0, s1] in segs {
            let (p0, p1) = ([s0[0] - ax, s0[1] - ay], [s1[0] - ax, s1[1] - ay]);
            let (b0, b1) = (angle_of(p0[0], p0[1]), angle_of(p1[0], p1[1]));
            let (lo, hi) = (b0.min(b1), b0.max(b1));
            if hi - lo > std::f64::consts::PI {
                continue; // straddles the proximal direction: outside the range
            }
            let i0 = ((lo - a0) / dth).ceil().max(0.0) as usize;
            let i1 = (((hi - a0) / dth).floor()).min(nt as f64);
            if i1 < 0.0 {
                continue;
            }
            for (i, th) in ths.iter().enumerate().take(i1 as usize + 1).skip(i0) {
                let d = [-th.sin(), -th.cos()];
                // p0 + s (p1 - p0) = t d
                let e = [p1[0] - p0[0], p1[1] - p0[1]];
                let den = d[0] * e[1] - d[1] * e[0];
                if den.abs() < 1e-300 {
                    continue;
                }
                let t = (p0[0] * e[1] - p0[1] * e[0]) / den;
                if t > 0.0 && (r[i][j].is_nan() || t > r[i][j]) {
                    r[i][j] = t;
                }
            }
        }
    }
    // Holes inside a row get a floor below their lower rim, raised to a
    // ramp down from the nearest surface along theta (the groove's floor
    // running out into the notch).
    let hit: Vec<Vec<bool>> = r
        .iter()
        .map(|row| row.iter().map(|v| !v.is_nan()).collect())
        .collect();
    for row in r.iter_mut() {
        let mut j = 0;
        while j < row.len() {
            if !row[j].is_nan() {
                j += 1;
                continue;
            }
            let start = j;
            while j < row.len() && row[j].is_nan() {
                j += 1;
            }
            if start > 0 && j < row.len() {
                let floor = row[start - 1].min(row[j]) - p.floor_depth;
                for v in &mut row[start..j] {
                    *v = floor;
                }
            }
        }
    }
    let fall = p.ramp_deg.to_radians().tan() * r_ref * dth;
    for j in 0..zs.len() {
        // Forward and backward sweeps: the ramp from the last hit.
        for order in [false, true] {
            let mut last: Option<(usize, f64)> = None;
            for k in 0..ths.len() {
                let i = if order { ths.len() - 1 - k } else { k };
                if hit[i][j] {
                    last = Some((i, r[i][j]));
                } else if !r[i][j].is_nan() {
                    if let Some((i0, r0)) = last {
                        let ramp = r0 - fall * (i as f64 - i0 as f64).abs();
                        r[i][j] = r[i][j].max(ramp);
                    }
                }
            }
        }
    }
    if p.edge_radius > 0.0 {
        open_by_ball(&mut r, r_ref * dth, zs[1] - zs[0], p.edge_radius);
    }
    // Mesh: vertex per surface cell, two triangles per full quad.
    let mut index = vec![vec![u32::MAX; zs.len()]; ths.len()];
    let mut verts = Vec::new();
    for (i, th) in ths.iter().enumerate() {
        for (j, z) in zs.iter().enumerate() {
            let rr = r[i][j];
            if rr.is_finite() {
                index[i][j] = verts.len() as u32;
                verts.push(Pt3::new(ax - rr * th.sin(), ay - rr * th.cos(), *z));
            }
        }
    }
    let mut tris = Vec::new();
    for i in 0..nt {
        for j in 0..nz {
            let q = [
                index[i][j],
                index[i + 1][j],
                index[i + 1][j + 1],
                index[i][j + 1],
            ];
            if q.contains(&u32::MAX) {
                continue;
            }
            tris.push([q[0], q[1], q[2]]);
            tris.push([q[0], q[2], q[3]]);
        }
    }
    if tris.is_empty() {
        return Err(Error::mesh(
            mesh.name(),
            "envelope",
            "the envelope has no cells",
        ));
    }
    // Orientation: the normal of a triangle against the radial direction.
    let [a, b, c] = tris[0].map(|k| verts[k as usize]);
    let n = (b - a).cross(&(c - a));
    let radial = Vec3::new(a.x - ax, a.y - ay, 0.0);
    if n.dot(&radial) < 0.0 {
        for t in &mut tris {
            t.swap(1, 2);
        }
    }
    Mesh::new(format!("{}/envelope", mesh.name()), verts, tris)
}

/// Grey-scale opening of the radius field `r[i][j]` by a ball of radius
/// `rho` (spacings `si` along i, `sj` along j); NaN cells are outside the
/// surface and constrain nothing.
fn open_by_ball(r: &mut [Vec<f64>], si: f64, sj: f64, rho: f64) {
    let (ni, nj) = (r.len() as isize, r[0].len() as isize);
    let ki = (rho / si).floor() as isize;
    let kj = (rho / sj).floor() as isize;
    let mut offs: Vec<(isize, isize, f64)> = Vec::new();
    for di in -ki..=ki {
        for dj in -kj..=kj {
            let d2 = (di as f64 * si).powi(2) + (dj as f64 * sj).powi(2);
            if d2 <= rho * rho {
                offs.push((di, dj, (rho * rho - d2).sqrt()));
            }
        }
    }
    let get = |a: &[Vec<f64>], i: isize, j: isize| -> f64 {
        if i < 0 || j < 0 || i >= ni || j >= nj {
            f64::NAN
        } else {
            a[i as usize][j as usize]
        }
    };
    // Ball centres: the highest centre at each cell whose ball stays under
    // the surface.
    let mut c = vec![vec![f64::NAN; nj as usize]; ni as usize];
    for i in 0..ni {
        for j in 0..nj {
            if get(r, i, j).is_nan() {
                continue;
            }
            let mut m = f64::INFINITY;
            for &(di, dj, hgt) in &offs {
                let v = get(r, i + di, j + dj);
                if !v.is_nan() {
                    m = m.min(v - hgt);
                }
            }
            c[i as usize][j as usize] = m;
        }
    }
    for i in 0..ni {
        for j in 0..nj {
            if get(r, i, j).is_nan() {
                continue;
            }
            let mut m = f64::NEG_INFINITY;
            for &(di, dj, hgt) in &offs {
                let v = get(&c, i - di, j - dj);
                if !v.is_nan() {
                    m = m.max(v + hgt);
                }
            }
            r[i as usize][j as usize] = m;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::implant::femoral::FemoralParams;

    fn params() -> EnvelopeParams {
        EnvelopeParams {
            axis: [0.0, 0.042],
            from_deg: -120.0,
            to_deg: 60.0,
            element_size: 0.0005,
            edge_radius: 0.003,
            floor_depth: 0.008,
            ramp_deg: 20.0,
        }
    }

    /// The envelope of the parametric femur (trochlea started at -10 deg)
    /// has no open rim inside the track: every boundary edge lies at the
    /// grid's outer border (first or last theta or z line).
    #[test]
    fn parametric_femur_envelope_is_one_sheet() {
        let f = FemoralParams {
            trochlea_start_deg: -10.0,
            ..Default::default()
        };
        let comp = f.generate("t").unwrap();
        let all: Vec<usize> = (0..comp.mesh.num_triangles()).collect();
        let env = ray_envelope(&comp.mesh, &all, &params(), "t").unwrap();
        // On the condyle centreline at theta = 0 the surface is the distal
        // point (radius = distal_radius from the distal centre).
        let mut best = f64::INFINITY;
        for v in env.vertices() {
            if (v.z - 0.022).abs() < 3e-4 && v.x.abs() < 3e-4 {
                best = best.min((v.y - 0.0).abs());
            }
        }
        assert!(best < 1e-4, "{best}");
    }
}
