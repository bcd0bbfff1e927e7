//! Parametric tibial insert: one dish per condyle (sagittal arcs anterior and
//! posterior of the dish bottom, a coronal arc), a flat intercondylar strip,
//! a built-in posterior slope, and for PS designs a central spine (posterior
//! face, rounded top, inclined anterior face, flat sides).
//!
//! Construction frame (before the slope): the dish surface is the height field
//! `y = s(x) + c(d)`, `s(x) = R - sqrt(R^2 - x^2)` with `R` the anterior
//! radius for x > 0 and the posterior radius for x < 0, `c(d) = r - sqrt(r^2 -
//! d^2)` with `d = |z| - condyle_spacing / 2` the ML distance from the dish
//! centreline (on the strip `|z| < eminence_width / 2`, `d` is frozen at the
//! strip edge, so the surface is continuous). The whole insert is then
//! rotated about +Z by the posterior slope (posterior points descend) and
//! translated so the dish bottoms sit at x = 0, y = 0, z = -+ spacing / 2: the
//! tkr implant frame shared with the femoral component at 0 deg.

use serde::Deserialize;

use super::build::{
    check_source, require_dimension, require_element_size, require_range, spaced, Segment,
    SegmentChain, SurfaceBuilder, P2, UNLABELLED,
};
use crate::error::{Error, Result};
use crate::geometry::Component;
use crate::math::{rot_z, Pt3, Vec3};

/// Region labels of a CR insert, in order.
pub const INSERT_REGIONS_CR: [&str; 2] = ["medial", "lateral"];
/// Region labels of a PS insert, in order.
pub const INSERT_REGIONS_PS: [&str; 3] = ["medial", "lateral", "spine"];

/// Tibial insert parameters (medium condylar design by default). Lengths in
/// metres, angles in degrees. Sources: docs/implants.md.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InsertParams {
    /// Geometry source tag; `"parametric"` (or absent) for this generator.
    pub source: Option<String>,
    /// ML distance between the dish centrelines, m. Default 0.044 (matches
    /// the femoral condyle spacing).
    pub condyle_spacing: f64,
    /// Sagittal radius of the dish anterior of its bottom, m. Default 0.070
    /// (condylar); smaller (e.g. 0.044) for an ultra-congruent insert.
    pub anterior_sagittal_radius: f64,
    /// Sagittal radius of the dish posterior of its bottom, m. Default 0.070.
    pub posterior_sagittal_radius: f64,
    /// Coronal radius of the dish, m. Default 0.024 (2 mm above the femoral
    /// coronal radius 22 mm).
    pub coronal_radius: f64,
    /// Built-in posterior slope, deg (positive: the surface descends
    /// posteriorly). Default 2 (MODEL_SPEC 3.2).
    pub posterior_slope_deg: f64,
    /// Posterior extent of the surface from the dish arcs' junction, m
    /// (construction frame). Default 0.024.
    pub ap_posterior: f64,
    /// Anterior extent, m. Default 0.024 (48 mm AP in all).
    pub ap_anterior: f64,
    /// Total ML width, m. Default 0.072.
    pub ml_width: f64,
    /// ML width of the central strip between the dishes, m. Default 0.018
    /// (the femoral intercondylar notch width).
    pub eminence_width: f64,
    /// Target edge length of the mesh, m. Default 0.0005.
    pub element_size: f64,
    /// Spine of a posterior-stabilised design; `None` for CR / UC.
    pub spine: Option<SpineParams>,
}

/// Central tibial spine (PS designs); positions in the construction frame.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SpineParams {
    /// AP position of the (vertical) posterior face, m. Default -0.008.
    pub posterior_x: f64,
    /// Height of the top above the dish junction level, m. Default 0.023.
    pub height: f64,
    /// Radius of the rounded top, m. Default 0.005.
    pub top_radius: f64,
    /// Inclination of the anterior face from vertical, deg. Default 25.
    pub anterior_angle_deg: f64,
    /// ML width, m. Default 0.015.
    pub width: f64,
}

impl Default for SpineParams {
    fn default() -> Self {
        SpineParams {
            posterior_x: -0.008,
            height: 0.023,
            top_radius: 0.005,
            anterior_angle_deg: 25.0,
            width: 0.015,
        }
    }
}

impl Default for InsertParams {
    fn default() -> Self {
        InsertParams {
            source: None,
            condyle_spacing: 0.044,
            anterior_sagittal_radius: 0.070,
            posterior_sagittal_radius: 0.070,
            coronal_radius: 0.024,
            posterior_slope_deg: 2.0,
            ap_posterior: 0.024,
            ap_anterior: 0.024,
            ml_width: 0.072,
            eminence_width: 0.018,
            element_size: 0.0005,
            spine: None,
        }
    }
}

impl InsertParams {
    /// Sagittal height of the dish at construction-frame x.
    fn sagittal(&self, x: f64) -> f64 {
        let r = if x >= 0.0 {
            self.anterior_sagittal_radius
        } else {
            self.posterior_sagittal_radius
        };
        r - (r * r - x * x).sqrt()
    }

    /// Surface height in the construction frame.
    pub fn construction_height(&self, x: f64, z: f64) -> f64 {
        let zc = 0.5 * self.condyle_spacing;
        let d = if z.abs() < 0.5 * self.eminence_width {
            zc - 0.5 * self.eminence_width
        } else {
            z.abs() - zc
        };
        let r = self.coronal_radius;
        self.sagittal(x) + r - (r * r - d * d).sqrt()
    }

    /// Map from the construction frame to the tkr frame (slope, then the
    /// translation that puts the dish bottoms at the origin's level).
    pub fn placement(&self) -> (nalgebra::UnitQuaternion<f64>, Vec3) {
        let s = self.posterior_slope_deg.to_radians();
        let rot = rot_z(s);
        let r = if s >= 0.0 {
            self.posterior_sagittal_radius
        } else {
            self.anterior_sagittal_radius
        };
        let bottom = Vec3::new(-r * s.sin(), r * (1.0 - s.cos()), 0.0);
        (rot, -(rot * bottom))
    }

    /// Check every parameter; `context` names the model file and table.
    pub fn validate(&self, context: &str) -> Result<()> {
        check_source(context, &self.source)?;
        for (name, v) in [
            ("condyle_spacing", self.condyle_spacing),
            ("anterior_sagittal_radius", self.anterior_sagittal_radius),
            ("posterior_sagittal_radius", self.posterior_sagittal_radius),
            ("coronal_radius", self.coronal_radius),
            ("ap_posterior", self.ap_posterior),
            ("ap_anterior", self.ap_anterior),
            ("ml_width", self.ml_width),
            ("eminence_width", self.eminence_width),
        ] {
            require_dimension(context, name, v)?;
        }
        require_element_size(context, self.element_size)?;
        require_range(
            context,
            "posterior_slope_deg",
            self.posterior_slope_deg,
            -15.0,
            15.0,
        )?;
        if self.anterior_sagittal_radius < 1.2 * self.ap_anterior {
            return Err(Error::parameter(
                context,
                "anterior_sagittal_radius",
                self.anterior_sagittal_radius,
                format!(
                    "at least 1.2 * ap_anterior = {} (the dish arc must span the surface)",
                    1.2 * self.ap_anterior
                ),
            ));
        }
        if self.posterior_sagittal_radius < 1.2 * self.ap_posterior {
            return Err(Error::parameter(
                context,
                "posterior_sagittal_radius",
                self.posterior_sagittal_radius,
                format!("at least 1.2 * ap_posterior = {}", 1.2 * self.ap_posterior),
            ));
        }
        let zc = 0.5 * self.condyle_spacing;
        if self.eminence_width >= self.condyle_spacing {
            return Err(Error::parameter(
                context,
                "eminence_width",
                self.eminence_width,
                format!("less than condyle_spacing = {}", self.condyle_spacing),
            ));
        }
        if 0.5 * self.ml_width <= zc {
            return Err(Error::parameter(
                context,
                "ml_width",
                self.ml_width,
                format!("more than condyle_spacing = {}", self.condyle_spacing),
            ));
        }
        let dmax = (0.5 * self.ml_width - zc).max(zc - 0.5 * self.eminence_width);
        if dmax >= 0.9 * self.coronal_radius {
            return Err(Error::parameter(
                context,
                "coronal_radius",
                self.coronal_radius,
                format!("more than {} (the dish's coronal arc must span {dmax} m either side of its centreline)", dmax / 0.9),
            ));
        }
        if let Some(sp) = &self.spine {
            require_dimension(context, "spine.height", sp.height)?;
            require_dimension(context, "spine.top_radius", sp.top_radius)?;
            require_dimension(context, "spine.width", sp.width)?;
            require_range(
                context,
                "spine.anterior_angle_deg",
                sp.anterior_angle_deg,
                -1e-9,
                60.0,
            )?;
            if sp.width >= self.eminence_width {
                return Err(Error::parameter(
                    context,
                    "spine.width",
                    sp.width,
                    format!("less than eminence_width = {}", self.eminence_width),
                ));
            }
            if !(sp.posterior_x > -self.ap_posterior + 0.002
                && sp.posterior_x < self.ap_anterior - 0.01)
            {
                return Err(Error::parameter(context, "spine.posterior_x", sp.posterior_x, "inside the insert, 2 mm from the posterior edge and 10 mm from the anterior edge"));
            }
            let base = self.construction_height(sp.posterior_x, 0.0);
            if sp.height - sp.top_radius <= base + 0.001 {
                return Err(Error::parameter(
                    context,
                    "spine.height",
                    sp.height,
                    format!(
                        "more than top_radius + the strip height at the posterior face + 1 mm = {}",
                        sp.top_radius + base + 0.001
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The spine's sagittal profile (construction frame): posterior face up,
    /// over the rounded top, down the anterior face to the strip. Also
    /// returns the AP position where the anterior face meets the strip.
    fn spine_profile(&self, sp: &SpineParams) -> Result<(SegmentChain, f64)> {
        let strip = |x: f64| self.construction_height(x, 0.0);
        let r = sp.top_radius;
        let c = P2::new(sp.posterior_x + r, sp.height - r);
        let beta = sp.anterior_angle_deg.to_radians();
        let na = P2::new(beta.cos(), beta.sin());
        let tangent = c + r * na;
        let dir = P2::new(beta.sin(), -beta.cos());
        // Bisection for where the anterior face meets the strip.
        let f = |t: f64| {
            let p = tangent + t * dir;
            p.y - strip(p.x)
        };
        let (mut lo, mut hi) = (0.0, 0.1);
        if f(lo) <= 0.0 || f(hi) >= 0.0 {
            return Err(Error::parameter(
                "insert spine",
                "spine.anterior_angle_deg",
                sp.anterior_angle_deg,
                "an anterior face that meets the strip inside the insert",
            ));
        }
        for _ in 0..80 {
            let m = 0.5 * (lo + hi);
            if f(m) > 0.0 {
                lo = m
            } else {
                hi = m
            }
        }
        let length = 0.5 * (lo + hi);
        let base_x = (tangent + length * dir).x;
        if base_x >= self.ap_anterior - 0.002 {
            return Err(Error::parameter(
                "insert spine",
                "spine.anterior_angle_deg",
                sp.anterior_angle_deg,
                format!("a spine ending 2 mm before the anterior edge (it ends at x = {base_x})"),
            ));
        }
        let yb = strip(sp.posterior_x);
        // Arc angles: normal angle a maps to theta = -(a + 90 deg).
        let th = |a: f64| -(a + std::f64::consts::FRAC_PI_2);
        let prof = SegmentChain {
            segments: vec![
                Segment::Line {
                    start: P2::new(sp.posterior_x, yb),
                    dir: P2::new(0.0, 1.0),
                    length: c.y - yb,
                    normal: P2::new(-1.0, 0.0),
                },
                Segment::Arc {
                    centre: c,
                    radius: r,
                    from: th(std::f64::consts::PI),
                    to: th(beta),
                },
                Segment::Line {
                    start: tangent,
                    dir,
                    length,
                    normal: na,
                },
            ],
        };
        Ok((prof, base_x))
    }

    /// Generate the insert mesh with regions `medial`, `lateral` and (PS)
    /// `spine` (the post plus the central strip around it). `name` labels
    /// the mesh in errors.
    pub fn generate(&self, name: &str) -> Result<Component> {
        self.validate(name)?;
        let h = self.element_size;
        let zc = 0.5 * self.condyle_spacing;
        let he = 0.5 * self.eminence_width;
        let hw = 0.5 * self.ml_width;
        let spine = match &self.spine {
            Some(sp) => Some((sp, self.spine_profile(sp)?)),
            None => None,
        };
        let mut xb = vec![-self.ap_posterior, 0.0, self.ap_anterior];
        let mut zb = vec![-hw, -zc, -he, he, zc, hw];
        if let Some((sp, (_, base_x))) = &spine {
            xb.extend([sp.posterior_x, *base_x]);
            zb.extend([-0.5 * sp.width, 0.5 * sp.width]);
        }
        xb.sort_by(f64::total_cmp);
        zb.sort_by(f64::total_cmp);
        let xs = spaced(&xb, h);
        let zs = spaced(&zb, h);
        let mut b = SurfaceBuilder::default();
        let strip_label = if spine.is_some() { 2 } else { UNLABELLED };
        // Height field, labelled per cell by its centre.
        let nz = zs.len();
        for &x in &xs {
            for &z in &zs {
                b.vertices
                    .push(Pt3::new(x, self.construction_height(x, z), z));
            }
        }
        let idx = |i: usize, j: usize| (i * nz + j) as u32;
        for i in 0..xs.len() - 1 {
            for j in 0..nz - 1 {
                let (xm, zm) = (0.5 * (xs[i] + xs[i + 1]), 0.5 * (zs[j] + zs[j + 1]));
                if let Some((sp, (_, base_x))) = &spine {
                    if xm > sp.posterior_x && xm < *base_x && zm.abs() < 0.5 * sp.width {
                        continue;
                    }
                }
                let label = if zm <= -he {
                    0
                } else if zm >= he {
                    1
                } else {
                    strip_label
                };
                // (x, z) grid with +Y up: (i,j) -> (i,j+1) -> (i+1,j+1) is
                // counter-clockwise seen from +Y.
                let (a, bq, c, d) = (idx(i, j), idx(i, j + 1), idx(i + 1, j + 1), idx(i + 1, j));
                b.triangles.push([a, bq, c]);
                b.triangles.push([a, c, d]);
                b.labels.push(label);
                b.labels.push(label);
            }
        }
        // Make sure the height field faces +Y (checked on the first cell).
        {
            let [p, q, r] = b.triangles[0].map(|i| b.vertices[i as usize]);
            if (q - p).cross(&(r - p)).y < 0.0 {
                for t in &mut b.triangles {
                    t.swap(1, 2);
                }
            }
        }
        let regions: &[&str] = if spine.is_some() {
            &INSERT_REGIONS_PS
        } else {
            &INSERT_REGIONS_CR
        };
        if let Some((sp, (prof, base_x))) = &spine {
            let ss = spaced(&prof.breakpoints(), h);
            let hws = 0.5 * sp.width;
            let zsp = spaced(&[-hws, hws], h);
            // Posterior face, top and anterior face: the profile extruded in z.
            let mut pb = SurfaceBuilder::default();
            pb.grid(
                &ss,
                &zsp,
                false,
                |s, z| {
                    let (p, _) = prof.eval(s);
                    Pt3::new(p.x, p.y, z)
                },
                2,
                Vec3::y(),
            );
            append(&mut b, pb);
            // Side faces: the profile closed by the strip line beneath it.
            let mut boundary: Vec<P2> = ss.iter().map(|&s| prof.eval(s).0).collect();
            for &x in xs.iter().rev() {
                if x > sp.posterior_x + 1e-12 && x < *base_x - 1e-12 {
                    boundary.push(P2::new(x, self.construction_height(x, 0.0)));
                }
            }
            let (c2, taus) = polygon_centre_and_taus(&boundary);
            for side in [-1.0, 1.0] {
                let z = side * hws;
                let mut rings = Vec::new();
                let maxr = boundary.iter().map(|p| (p - c2).norm()).fold(0.0, f64::max);
                let k = (maxr / h).ceil().max(1.0) as usize;
                for ring in 1..=k {
                    let f = ring as f64 / k as f64;
                    let pts: Vec<(f64, Pt3)> = if ring == k {
                        boundary
                            .iter()
                            .zip(&taus)
                            .map(|(p, &t)| (t, Pt3::new(p.x, p.y, z)))
                            .collect()
                    } else {
                        let n = ((boundary.len() as f64) * f).ceil().max(6.0) as usize;
                        (0..n)
                            .map(|i| {
                                let t = i as f64 / n as f64;
                                let p = c2 + f * (polygon_at(&boundary, &taus, t) - c2);
                                (t, Pt3::new(p.x, p.y, z))
                            })
                            .collect()
                    };
                    rings.push(pts);
                }
                b.rings(Pt3::new(c2.x, c2.y, z), &rings, 2, Vec3::z() * side);
            }
        }
        // Place in the tkr frame.
        let (rot, t) = self.placement();
        for v in &mut b.vertices {
            *v = Pt3::from(rot * v.coords + t);
        }
        b.finish(name, regions)
    }
}

/// Append another builder's patches (orientation already fixed).
fn append(b: &mut SurfaceBuilder, other: SurfaceBuilder) {
    let off = b.vertices.len() as u32;
    b.vertices.extend(other.vertices);
    b.triangles
        .extend(other.triangles.into_iter().map(|t| t.map(|i| i + off)));
    b.labels.extend(other.labels);
}

/// Area centroid of a closed polygon and the arc-length fraction of each
/// vertex along its boundary.
fn polygon_centre_and_taus(poly: &[P2]) -> (P2, Vec<f64>) {
    let n = poly.len();
    let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
    let mut lens = vec![0.0];
    for i in 0..n {
        let (p, q) = (poly[i], poly[(i + 1) % n]);
        let cr = p.x * q.y - q.x * p.y;
        a += cr;
        cx += (p.x + q.x) * cr;
        cy += (p.y + q.y) * cr;
        lens.push(lens[i] + (q - p).norm());
    }
    let total = lens[n];
    (
        P2::new(cx / (3.0 * a), cy / (3.0 * a)),
        lens[..n].iter().map(|l| l / total).collect(),
    )
}

/// Point on the closed polygon at boundary fraction `t`.
fn polygon_at(poly: &[P2], taus: &[f64], t: f64) -> P2 {
    let n = poly.len();
    let i = taus.partition_point(|&x| x <= t).saturating_sub(1);
    let t0 = taus[i];
    let t1 = if i + 1 < n { taus[i + 1] } else { 1.0 };
    let f = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
    poly[i] + f * (poly[(i + 1) % n] - poly[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dish_bottom_lands_at_origin() {
        for slope in [0.0, 2.0, 5.0] {
            let p = InsertParams {
                posterior_slope_deg: slope,
                ..Default::default()
            };
            let (rot, t) = p.placement();
            // The lowest construction point on the centreline maps to y = 0.
            let mut best = (f64::INFINITY, 0.0);
            for k in -2000..=2000 {
                let x = k as f64 * 1e-5;
                let v = rot * Vec3::new(x, p.construction_height(x, 0.022), 0.022) + t;
                if v.y < best.0 {
                    best = (v.y, v.x);
                }
            }
            assert!(
                best.0.abs() < 1e-8 && best.1.abs() < 2e-5,
                "{slope}: {best:?}"
            );
        }
    }

    #[test]
    fn bad_parameters_are_named() {
        let p = InsertParams {
            coronal_radius: 0.01,
            ..Default::default()
        };
        assert!(p
            .generate("t")
            .unwrap_err()
            .to_string()
            .contains("coronal_radius"));
        let p = InsertParams {
            spine: Some(SpineParams {
                width: 0.03,
                ..Default::default()
            }),
            ..Default::default()
        };
        assert!(p
            .generate("t")
            .unwrap_err()
            .to_string()
            .contains("spine.width"));
    }
}
