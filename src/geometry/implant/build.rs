//! Building blocks shared by the implant generators: planar profiles made of
//! tangent circular arcs and straight lines (sampled by arc length), and a
//! surface builder that triangulates parameter grids and ring discs with a
//! winding chosen so that triangle normals point along a stated outward
//! direction.
//!
//! Arc convention (used for every profile): a point on an arc of centre `c`
//! and radius `r` at angle `theta` is `c + r n(theta)` with outward normal
//! `n(theta) = (-sin theta, -cos theta)` in the (x, y) plane. For the femoral
//! condyles `theta` is then the flexion angle at which that point faces
//! straight down (-Y) when the femur is rotated by `theta` about +Z.

use crate::error::{Error, Result};
use crate::geometry::regions::{RegionMap, NO_REGION};
use crate::geometry::{Component, Mesh};
use crate::math::{Pt3, Vec3};

/// A 2D point or vector in the sagittal (x, y) plane.
pub type P2 = nalgebra::Vector2<f64>;

/// Outward normal of an arc at angle `theta` (radians).
pub fn arc_normal(theta: f64) -> P2 {
    P2::new(-theta.sin(), -theta.cos())
}

/// One piece of a planar profile.
#[derive(Clone, Copy, Debug)]
pub enum Segment {
    /// Circular arc: points `centre + radius n(theta)`, theta from `from` to
    /// `to` (radians, either direction).
    Arc {
        centre: P2,
        radius: f64,
        from: f64,
        to: f64,
    },
    /// Straight line from `start` along unit `dir` for `length`, outward
    /// normal `normal`.
    Line {
        start: P2,
        dir: P2,
        length: f64,
        normal: P2,
    },
}

impl Segment {
    pub fn length(&self) -> f64 {
        match *self {
            Segment::Arc {
                radius, from, to, ..
            } => radius * (to - from).abs(),
            Segment::Line { length, .. } => length,
        }
    }

    /// Point and outward normal at fraction `t` in [0, 1] of the segment.
    pub fn eval(&self, t: f64) -> (P2, P2) {
        match *self {
            Segment::Arc {
                centre,
                radius,
                from,
                to,
            } => {
                let n = arc_normal(from + t * (to - from));
                (centre + radius * n, n)
            }
            Segment::Line {
                start,
                dir,
                length,
                normal,
            } => (start + t * length * dir, normal),
        }
    }
}

/// A chain of segments sampled by arc length.
#[derive(Clone, Debug)]
pub struct SegmentChain {
    pub segments: Vec<Segment>,
}

impl SegmentChain {
    pub fn length(&self) -> f64 {
        self.segments.iter().map(Segment::length).sum()
    }

    /// Arc-length positions of the segment joints, starting with 0 and ending
    /// with the total length.
    pub fn breakpoints(&self) -> Vec<f64> {
        let mut out = vec![0.0];
        let mut s = 0.0;
        for seg in &self.segments {
            s += seg.length();
            out.push(s);
        }
        out
    }

    /// Point and outward normal at arc length `s` (clamped to the profile).
    pub fn eval(&self, s: f64) -> (P2, P2) {
        let mut rest = s.max(0.0);
        for (i, seg) in self.segments.iter().enumerate() {
            let l = seg.length();
            if rest <= l || i + 1 == self.segments.len() {
                return seg.eval((rest / l).clamp(0.0, 1.0));
            }
            rest -= l;
        }
        unreachable!("a profile has at least one segment")
    }
}

/// Samples covering `[breaks[0], breaks[last]]` with spacing at most `h`,
/// hitting every breakpoint exactly (so creases fall on grid lines).
pub fn spaced(breaks: &[f64], h: f64) -> Vec<f64> {
    let mut out = vec![breaks[0]];
    for w in breaks.windows(2) {
        let (a, b) = (w[0], w[1]);
        if b - a <= 1e-12 {
            continue;
        }
        let n = ((b - a) / h).ceil().max(1.0) as usize;
        for k in 1..=n {
            out.push(a + (b - a) * k as f64 / n as f64);
        }
    }
    out
}

/// Accumulates vertices, triangles and per-triangle region labels.
#[derive(Default)]
pub struct SurfaceBuilder {
    pub vertices: Vec<Pt3>,
    pub triangles: Vec<[u32; 3]>,
    pub labels: Vec<u16>,
}

impl SurfaceBuilder {
    fn push_tris(&mut self, mut tris: Vec<[u32; 3]>, label: u16, outward: Vec3) {
        // Orient the whole patch by its area-weighted normal against the
        // stated outward direction (patches are consistently wound by
        // construction, so one decision per patch suffices).
        let mut sum = Vec3::zeros();
        for t in &tris {
            let [a, b, c] = t.map(|i| self.vertices[i as usize]);
            sum += (b - a).cross(&(c - a));
        }
        if sum.dot(&outward) < 0.0 {
            for t in &mut tris {
                t.swap(1, 2);
            }
        }
        self.labels.extend(std::iter::repeat_n(label, tris.len()));
        self.triangles.extend(tris);
    }

    /// A grid patch: vertex (i, j) at `f(us[i], vs[j])`. With `periodic_u`
    /// the last column joins the first (`us` then lists distinct values).
    /// `outward` is the direction the patch as a whole faces.
    pub fn grid(
        &mut self,
        us: &[f64],
        vs: &[f64],
        periodic_u: bool,
        f: impl Fn(f64, f64) -> Pt3,
        label: u16,
        outward: Vec3,
    ) {
        let base = self.vertices.len() as u32;
        let nv = vs.len();
        for &u in us {
            for &v in vs {
                self.vertices.push(f(u, v));
            }
        }
        let nu_cells = if periodic_u { us.len() } else { us.len() - 1 };
        let idx = |i: usize, j: usize| base + ((i % us.len()) * nv + j) as u32;
        let mut tris = Vec::with_capacity(nu_cells * (nv - 1) * 2);
        for i in 0..nu_cells {
            for j in 0..nv - 1 {
                let (a, b, c, d) = (idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1));
                // Split each quad along its shorter diagonal.
                let p = |k: u32| self.vertices[k as usize];
                if (p(a) - p(c)).norm() <= (p(b) - p(d)).norm() {
                    tris.push([a, b, c]);
                    tris.push([a, c, d]);
                } else {
                    tris.push([a, b, d]);
                    tris.push([b, c, d]);
                }
            }
        }
        self.push_tris(tris, label, outward);
    }

    /// A disc-like patch: a centre vertex and closed rings around it, each
    /// ring given as (tau, point) with tau in [0, 1) increasing (the angular
    /// position). Consecutive rings are stitched by merging their tau lists.
    pub fn rings(&mut self, centre: Pt3, rings: &[Vec<(f64, Pt3)>], label: u16, outward: Vec3) {
        let c = self.vertices.len() as u32;
        self.vertices.push(centre);
        let mut tris = Vec::new();
        let mut prev: Option<(u32, Vec<f64>)> = None;
        for ring in rings {
            let start = self.vertices.len() as u32;
            let taus: Vec<f64> = ring.iter().map(|r| r.0).collect();
            self.vertices.extend(ring.iter().map(|r| r.1));
            let n = ring.len();
            match &prev {
                None => {
                    for j in 0..n {
                        tris.push([c, start + j as u32, start + ((j + 1) % n) as u32]);
                    }
                }
                Some((pstart, ptaus)) => {
                    let m = ptaus.len();
                    let (mut i, mut j) = (0usize, 0usize);
                    while i < m || j < n {
                        let next_in = if i + 1 < m {
                            ptaus[i + 1]
                        } else {
                            1.0 + ptaus[0]
                        };
                        let next_out = if j + 1 < n {
                            taus[j + 1]
                        } else {
                            1.0 + taus[0]
                        };
                        let inner = pstart + (i % m) as u32;
                        let outer = start + (j % n) as u32;
                        if j < n && (i >= m || next_out <= next_in) {
                            tris.push([inner, outer, start + ((j + 1) % n) as u32]);
                            j += 1;
                        } else {
                            tris.push([inner, outer, pstart + ((i + 1) % m) as u32]);
                            i += 1;
                        }
                    }
                }
            }
            prev = Some((start, taus));
        }
        self.push_tris(tris, label, outward);
    }

    /// Validate and package as a component with the given region names.
    pub fn finish(self, name: &str, region_names: &[&str]) -> Result<Component> {
        let mesh = Mesh::new(name, self.vertices, self.triangles)?;
        let names = region_names.iter().map(|s| s.to_string()).collect();
        let regions = RegionMap::new(name, names, self.labels)?;
        Ok(Component { mesh, regions })
    }
}

/// Label for triangles outside every region.
pub const UNLABELLED: u16 = NO_REGION;

/// Check a `source` field: absent or "parametric".
pub fn check_source(context: &str, source: &Option<String>) -> Result<()> {
    match source.as_deref() {
        None | Some("parametric") => Ok(()),
        Some(other) => Err(Error::parameter(
            context,
            "source",
            other,
            "\"parametric\" for a generated implant",
        )),
    }
}

/// Check a finite value strictly inside (lo, hi).
pub fn require_range(context: &str, name: &str, value: f64, lo: f64, hi: f64) -> Result<f64> {
    if value.is_finite() && value > lo && value < hi {
        Ok(value)
    } else {
        Err(Error::parameter(
            context,
            name,
            value,
            format!("a finite value in ({lo}, {hi})"),
        ))
    }
}

/// Largest length a parametric part may have, m. A knee component fits in
/// a 0.2 m box; the cap is there because the mesh has about
/// `(length / element_size)^2` vertices, so a length given in mm as if in
/// metres (0.006 -> 6) or a huge one would exhaust memory instead of failing.
pub const MAX_DIMENSION: f64 = 0.5;

/// Check a length parameter (metres): finite, positive, at most
/// [`MAX_DIMENSION`].
pub fn require_dimension(context: &str, name: &str, value: f64) -> Result<f64> {
    if value.is_finite() && value > 0.0 && value <= MAX_DIMENSION {
        Ok(value)
    } else {
        Err(Error::parameter(
            context,
            name,
            value,
            format!("a length in (0, {MAX_DIMENSION}] m"),
        ))
    }
}

/// Check a mesh resolution (metres): between 0.05 mm and 5 mm.
pub fn require_element_size(context: &str, value: f64) -> Result<f64> {
    if value.is_finite() && (5e-5..=5e-3).contains(&value) {
        Ok(value)
    } else {
        Err(Error::parameter(
            context,
            "element_size",
            value,
            "an edge length in [5e-5, 5e-3] m (0.05-5 mm)",
        ))
    }
}
