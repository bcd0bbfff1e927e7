//! Parametric femoral component: two condyles with a J-curve sagittal profile
//! (a distal arc blending tangentially into a smaller posterior arc), a
//! coronal radius, an anterior flange with a trochlear groove, and for
//! posterior-stabilised (PS) designs a transverse cam between the posterior
//! condyles.
//!
//! Frame (tkr implant frame, metres, 0 deg flexion, neutral seat): +X
//! anterior, +Y superior, +Z lateral (right knee). The condyles' distal-most
//! points lie at y = 0, x = 0, z = -+ `condyle_spacing` / 2 (medial, lateral).
//!
//! Condylar surface (a surface of revolution of a coronal arc swept along the
//! sagittal J-curve): with the sagittal centreline point `c(theta)` and its
//! outward normal `n(theta) = (-sin theta, -cos theta, 0)`,
//! `p(theta, phi) = c(theta) - r_c (1 - cos phi) n(theta) + r_c sin phi z`,
//! outward normal `cos phi n + sin phi z`. `theta` is the flexion angle at
//! which the point faces straight down; flexion is a positive rotation about
//! +Z through [`FemoralParams::flexion_axis`] (the centre of the posterior
//! arcs), see docs/implants.md.

use serde::Deserialize;

use super::build::{
    arc_normal, check_source, require_dimension, require_element_size, require_range, spaced,
    Segment, SegmentChain, SurfaceBuilder, P2,
};
use crate::error::{require_non_negative, Error, Result};
use crate::geometry::Component;
use crate::math::{Pt3, Vec3};

/// Region labels of the femoral component, in order.
pub const FEMORAL_REGIONS_CR: [&str; 3] = ["medial", "lateral", "trochlea"];
/// Region labels of a PS femoral component, in order.
pub const FEMORAL_REGIONS_PS: [&str; 4] = ["medial", "lateral", "trochlea", "cam"];

/// Femoral component parameters (medium size by default). Lengths in metres,
/// angles in degrees. Sources of every default: docs/implants.md.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FemoralParams {
    /// Geometry source tag; `"parametric"` (or absent) for this generator.
    pub source: Option<String>,
    /// Sagittal radius of the distal condylar arc, m. Default 0.042
    /// (medium J-curve designs: 40-45 mm distal radius).
    pub distal_radius: f64,
    /// Sagittal radius of the posterior condylar arc, m. Default 0.020
    /// (medium designs: 18-22 mm).
    pub posterior_radius: f64,
    /// Flexion angle where the distal arc blends into the posterior arc, deg.
    /// Default 25 (design choice).
    pub posterior_arc_start_deg: f64,
    /// Flexion angle where the posterior arc ends (top of the posterior
    /// condyle), deg. Default 145 (deep-flexion designs: 140-150).
    pub posterior_arc_end_deg: f64,
    /// Anterior end of the condylar surfaces and start of the trochlear arc,
    /// as a (negative) angle on the distal arc, deg. Default -40.
    pub condyle_anterior_end_deg: f64,
    /// Coronal radius of each condyle, m. Default 0.022 (medium: 20-25 mm).
    pub coronal_radius: f64,
    /// Mediolateral width of each condylar articular surface, m. Default 0.026.
    pub condyle_width: f64,
    /// Mediolateral distance between the condyle centrelines, m. Default
    /// 0.044 (medium: 40-46 mm).
    pub condyle_spacing: f64,
    /// Sagittal radius of the trochlear arc joining the distal arc to the
    /// anterior flange, m. Default 0.020.
    pub trochlear_radius: f64,
    /// Distal start of the trochlear surface, as an angle on the distal arc
    /// (between `condyle_anterior_end_deg` and 0), deg. Default -30.
    pub trochlea_start_deg: f64,
    /// Length of the straight (vertical) anterior flange above the trochlear
    /// arc, m. Default 0.018.
    pub flange_length: f64,
    /// Mediolateral width of the trochlea / anterior flange, m. Default 0.040.
    pub trochlea_width: f64,
    /// ML position of the trochlear groove floor, m (+ lateral). Default 0.
    pub groove_z: f64,
    /// Coronal radius of the rounded groove floor, m. Default 0.015.
    pub groove_radius: f64,
    /// Inclination of the lateral trochlear facet from the groove tangent
    /// plane, deg. Default 20.
    pub lateral_facet_deg: f64,
    /// Inclination of the medial trochlear facet, deg. Default 16 (lower
    /// medial facet: the lateral facet ends higher).
    pub medial_facet_deg: f64,
    /// Radius of the rounded inner (notch-side) edges of the condyles, m:
    /// each condyle's coronal arc ends in a fillet that turns down to the
    /// notch wall at the sharp edge's ML position (the notch keeps its
    /// width). Default 0 (sharp edges, no fillet).
    pub notch_edge_radius: f64,
    /// Sagittal radius of the rounded distal end of the trochlear groove,
    /// m: between the condyles' notch edges the groove runs over a fillet
    /// into the notch's anterior wall. Default 0 (the groove ends in an
    /// open edge).
    pub groove_end_radius: f64,
    /// Target edge length of the mesh, m. Default 0.0006.
    pub element_size: f64,
    /// Cam of a posterior-stabilised design; `None` for cruciate-retaining.
    pub cam: Option<CamParams>,
}

/// Transverse cam bar between the posterior condyles (PS designs).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CamParams {
    /// Cam cylinder radius, m. Default 0.006.
    pub radius: f64,
    /// AP position of the cam axis in the femoral frame at 0 deg, m.
    /// Default -0.0215 (posterior), see docs/implants.md for the engagement.
    pub centre_x: f64,
    /// SI position of the cam axis, m. Default 0.0215.
    pub centre_y: f64,
    /// ML length of the cam (the intercondylar notch width), m. Default 0.018.
    pub width: f64,
}

impl Default for CamParams {
    fn default() -> Self {
        CamParams {
            radius: 0.006,
            centre_x: -0.0215,
            centre_y: 0.0215,
            width: 0.018,
        }
    }
}

impl Default for FemoralParams {
    fn default() -> Self {
        FemoralParams {
            source: None,
            distal_radius: 0.042,
            posterior_radius: 0.020,
            posterior_arc_start_deg: 25.0,
            posterior_arc_end_deg: 145.0,
            condyle_anterior_end_deg: -40.0,
            coronal_radius: 0.022,
            condyle_width: 0.026,
            condyle_spacing: 0.044,
            trochlear_radius: 0.020,
            trochlea_start_deg: -30.0,
            flange_length: 0.018,
            trochlea_width: 0.040,
            groove_z: 0.0,
            groove_radius: 0.015,
            lateral_facet_deg: 20.0,
            medial_facet_deg: 16.0,
            notch_edge_radius: 0.0,
            groove_end_radius: 0.0,
            element_size: 0.0006,
            cam: None,
        }
    }
}

/// Rise of a trochlear facet above the groove floor at ML distance `d` from
/// the groove: circular floor of radius `r` continued by a tangent line at
/// `angle` (radians).
fn facet_rise(d: f64, r: f64, angle: f64) -> f64 {
    let d = d.abs();
    let d0 = r * angle.sin();
    if d <= d0 {
        r - (r * r - d * d).sqrt()
    } else {
        r * (1.0 - angle.cos()) + (d - d0) * angle.tan()
    }
}

impl FemoralParams {
    /// Centre of the distal arc in the sagittal plane, m.
    fn distal_centre(&self) -> P2 {
        P2::new(0.0, self.distal_radius)
    }

    /// Centre of the posterior arc (the flexion axis point), m.
    fn posterior_centre(&self) -> P2 {
        let t = self.posterior_arc_start_deg.to_radians();
        self.distal_centre() + (self.distal_radius - self.posterior_radius) * arc_normal(t)
    }

    /// Flexion axis: the centre of the posterior condylar arcs (on the
    /// midline, z = 0) and its direction +Z. Flexion is a positive rotation
    /// of the femur about this axis.
    pub fn flexion_axis(&self) -> (Pt3, Vec3) {
        let c = self.posterior_centre();
        (Pt3::new(c.x, c.y, 0.0), Vec3::z())
    }

    /// The sagittal centreline of each condyle (distal then posterior arc),
    /// from the anterior end to the top of the posterior condyle.
    pub fn condyle_profile(&self) -> SegmentChain {
        let t = self.posterior_arc_start_deg.to_radians();
        SegmentChain {
            segments: vec![
                Segment::Arc {
                    centre: self.distal_centre(),
                    radius: self.distal_radius,
                    from: self.condyle_anterior_end_deg.to_radians(),
                    to: t,
                },
                Segment::Arc {
                    centre: self.posterior_centre(),
                    radius: self.posterior_radius,
                    from: t,
                    to: self.posterior_arc_end_deg.to_radians(),
                },
            ],
        }
    }

    /// The sagittal envelope of the trochlea (lateral facet edge): distal arc
    /// from `trochlea_start_deg`, trochlear arc to -90 deg, vertical flange.
    pub fn trochlea_profile(&self) -> SegmentChain {
        let a = self.condyle_anterior_end_deg.to_radians();
        let ctr =
            self.distal_centre() + (self.distal_radius - self.trochlear_radius) * arc_normal(a);
        let top = ctr + self.trochlear_radius * arc_normal(-std::f64::consts::FRAC_PI_2);
        SegmentChain {
            segments: vec![
                Segment::Arc {
                    centre: self.distal_centre(),
                    radius: self.distal_radius,
                    from: self.trochlea_start_deg.to_radians(),
                    to: a,
                },
                Segment::Arc {
                    centre: ctr,
                    radius: self.trochlear_radius,
                    from: a,
                    to: -std::f64::consts::FRAC_PI_2,
                },
                Segment::Line {
                    start: top,
                    dir: P2::new(0.0, 1.0),
                    length: self.flange_length,
                    normal: P2::new(1.0, 0.0),
                },
            ],
        }
    }

    /// Half-angle of the coronal arc spanning `condyle_width`, rad.
    fn coronal_half_angle(&self) -> f64 {
        (0.5 * self.condyle_width / self.coronal_radius).asin()
    }

    /// Depth of the trochlear groove below the lateral facet edge, m.
    pub fn groove_depth(&self) -> f64 {
        let half = 0.5 * self.trochlea_width;
        facet_rise(
            half - self.groove_z,
            self.groove_radius,
            self.lateral_facet_deg.to_radians(),
        )
    }

    /// Check every parameter; `context` names the model file and table.
    pub fn validate(&self, context: &str) -> Result<()> {
        self.validate_sizes(context)?;
        self.validate_sagittal(context)?;
        self.validate_coronal(context)?;
        self.validate_trochlea(context)?;
        if let Some(cam) = &self.cam {
            self.validate_cam(context, cam)?;
        }
        Ok(())
    }

    /// The source, the dimensions, the element size and the fillet radii.
    fn validate_sizes(&self, context: &str) -> Result<()> {
        check_source(context, &self.source)?;
        for (name, v) in [
            ("distal_radius", self.distal_radius),
            ("posterior_radius", self.posterior_radius),
            ("coronal_radius", self.coronal_radius),
            ("condyle_width", self.condyle_width),
            ("condyle_spacing", self.condyle_spacing),
            ("trochlear_radius", self.trochlear_radius),
            ("flange_length", self.flange_length),
            ("trochlea_width", self.trochlea_width),
            ("groove_radius", self.groove_radius),
        ] {
            require_dimension(context, name, v)?;
        }
        require_element_size(context, self.element_size)?;
        require_non_negative(context, "notch_edge_radius", self.notch_edge_radius)?;
        require_non_negative(context, "groove_end_radius", self.groove_end_radius)?;
        if self.groove_end_radius > 0.0 {
            require_dimension(context, "groove_end_radius", self.groove_end_radius)?;
        }
        if self.notch_edge_radius > 0.0 {
            let room = (0.5 * self.condyle_width).min(self.coronal_radius);
            if self.notch_edge_radius >= room {
                return Err(Error::parameter(
                    context,
                    "notch_edge_radius",
                    self.notch_edge_radius,
                    format!("less than half the condyle width and the coronal radius ({room} m)"),
                ));
            }
        }
        Ok(())
    }

    /// The sagittal J-curve: a posterior radius below the distal one and
    /// the arcs' angles in order.
    fn validate_sagittal(&self, context: &str) -> Result<()> {
        if self.posterior_radius >= self.distal_radius {
            return Err(Error::parameter(
                context,
                "posterior_radius",
                self.posterior_radius,
                format!(
                    "less than distal_radius = {} (a J-curve)",
                    self.distal_radius
                ),
            ));
        }
        require_range(
            context,
            "posterior_arc_start_deg",
            self.posterior_arc_start_deg,
            0.0,
            90.0,
        )?;
        require_range(
            context,
            "posterior_arc_end_deg",
            self.posterior_arc_end_deg,
            self.posterior_arc_start_deg,
            180.0,
        )?;
        require_range(
            context,
            "condyle_anterior_end_deg",
            self.condyle_anterior_end_deg,
            -90.0,
            0.0,
        )?;
        if !(self.trochlea_start_deg >= self.condyle_anterior_end_deg
            && self.trochlea_start_deg < 0.0)
        {
            return Err(Error::parameter(
                context,
                "trochlea_start_deg",
                self.trochlea_start_deg,
                format!(
                    "in [condyle_anterior_end_deg = {}, 0)",
                    self.condyle_anterior_end_deg
                ),
            ));
        }
        Ok(())
    }

    /// The coronal arc: it spans the condyle width without folding the
    /// surface, and the condyles do not overlap.
    fn validate_coronal(&self, context: &str) -> Result<()> {
        if self.condyle_width >= 2.0 * self.coronal_radius {
            return Err(Error::parameter(
                context,
                "condyle_width",
                self.condyle_width,
                format!(
                    "less than 2 * coronal_radius = {}",
                    2.0 * self.coronal_radius
                ),
            ));
        }
        // The coronal arc's edge must keep a positive sagittal radius on the
        // tightest (posterior) arc, else the surface folds over itself.
        let lift = self.coronal_radius * (1.0 - self.coronal_half_angle().cos());
        if self.posterior_radius - lift < 0.25 * self.posterior_radius {
            return Err(Error::parameter(
                context,
                "coronal_radius",
                self.coronal_radius,
                format!(
                    "a coronal arc whose edge lift ({lift} m over condyle_width) stays below 3/4 of posterior_radius = {}",
                    self.posterior_radius
                ),
            ));
        }
        if self.condyle_width >= self.condyle_spacing {
            return Err(Error::parameter(
                context,
                "condyle_width",
                self.condyle_width,
                format!(
                    "less than condyle_spacing = {} (condyles must not overlap)",
                    self.condyle_spacing
                ),
            ));
        }
        Ok(())
    }

    /// The trochlear groove: its position, facet angles and depth.
    fn validate_trochlea(&self, context: &str) -> Result<()> {
        let half = 0.5 * self.trochlea_width;
        if self.groove_z.abs() >= 0.5 * half || !self.groove_z.is_finite() {
            return Err(Error::parameter(
                context,
                "groove_z",
                self.groove_z,
                format!("|groove_z| < trochlea_width / 4 = {}", 0.5 * half),
            ));
        }
        require_range(
            context,
            "lateral_facet_deg",
            self.lateral_facet_deg,
            0.0,
            45.0,
        )?;
        require_range(
            context,
            "medial_facet_deg",
            self.medial_facet_deg,
            0.0,
            self.lateral_facet_deg + 1e-9,
        )?;
        if self.groove_depth() >= 0.8 * self.trochlear_radius {
            return Err(Error::parameter(
                context,
                "trochlea_width",
                self.trochlea_width,
                format!(
                    "a groove depth ({} m) below 0.8 * trochlear_radius = {}",
                    self.groove_depth(),
                    0.8 * self.trochlear_radius
                ),
            ));
        }
        Ok(())
    }

    /// The PS cam: finite, and no wider than the notch.
    fn validate_cam(&self, context: &str, cam: &CamParams) -> Result<()> {
        require_dimension(context, "cam.radius", cam.radius)?;
        require_dimension(context, "cam.width", cam.width)?;
        if !(cam.centre_x.is_finite() && cam.centre_y.is_finite()) {
            return Err(Error::parameter(
                context,
                "cam.centre_x/centre_y",
                format!("({}, {})", cam.centre_x, cam.centre_y),
                "finite coordinates",
            ));
        }
        let notch = self.condyle_spacing - self.condyle_width;
        if cam.width > notch + 1e-12 {
            return Err(Error::parameter(
                context,
                "cam.width",
                cam.width,
                format!("at most the notch width condyle_spacing - condyle_width = {notch}"),
            ));
        }
        Ok(())
    }

    /// Generate the femoral component mesh with regions `medial`, `lateral`,
    /// `trochlea` and (PS) `cam`. `name` labels the mesh in errors.
    pub fn generate(&self, name: &str) -> Result<Component> {
        self.validate(name)?;
        let mut b = SurfaceBuilder::default();
        self.condyles(&mut b);
        self.trochlea(&mut b);
        if let Some(cam) = &self.cam {
            add_cam(&mut b, cam, self.element_size);
            b.finish(name, &FEMORAL_REGIONS_PS)
        } else {
            b.finish(name, &FEMORAL_REGIONS_CR)
        }
    }

    /// The condyles' surfaces, label 0 medial (z < 0) and 1 lateral
    /// (z > 0), with their rounded notch edges.
    fn condyles(&self, b: &mut SurfaceBuilder) {
        let h = self.element_size;
        let prof = self.condyle_profile();
        let ss = spaced(&prof.breakpoints(), h);
        let rc = self.coronal_radius;
        let phi_max = self.coronal_half_angle();
        // Even, so the centreline (phi = 0) is a grid line.
        let nphi = (((2.0 * phi_max * rc) / h / 2.0).ceil().max(1.0) as usize) * 2;
        let phis: Vec<f64> = (0..=nphi)
            .map(|j| -phi_max + 2.0 * phi_max * j as f64 / nphi as f64)
            .collect();
        // With rounded notch edges the coronal arc stops short of its inner
        // edge, at phi_f, where a fillet of radius rn tangent to it reaches
        // the notch wall (vertical) at the sharp edge's z: the notch keeps
        // its width and the fillet takes material off the condyle.
        let rn = self.notch_edge_radius;
        let phi_f = (((0.5 * self.condyle_width - rn) / (rc - rn)).asin()).min(phi_max);
        for (label, zc) in [
            (0u16, -0.5 * self.condyle_spacing),
            (1u16, 0.5 * self.condyle_spacing),
        ] {
            let phis = if rn > 0.0 {
                // The inner side is +phi on the medial condyle, -phi on the
                // lateral one.
                let (lo, hi) = if zc < 0.0 {
                    (-phi_max, phi_f)
                } else {
                    (-phi_f, phi_max)
                };
                spaced(&[lo * rc, 0.0, hi * rc], h)
                    .into_iter()
                    .map(|x| x / rc)
                    .collect()
            } else {
                phis.clone()
            };
            b.grid(
                &ss,
                &phis,
                false,
                |s, phi| {
                    let (c, n) = prof.eval(s);
                    let k = -rc * (1.0 - phi.cos());
                    Pt3::new(c.x + k * n.x, c.y + k * n.y, zc + rc * phi.sin())
                },
                label,
                -Vec3::y(),
            );
        }
        if rn > 0.0 {
            self.notch_edges(b, &prof, &ss, phi_f);
        }
    }

    /// Rounded notch edges: from each condyle's inner edge (phi_e, where
    /// the coronal arc stops at `phi_f`) the section continues on a circle
    /// of radius `notch_edge_radius` tangent to the coronal arc, its normal
    /// turning on to the notch wall (psi = +-90 deg).
    fn notch_edges(&self, b: &mut SurfaceBuilder, prof: &SegmentChain, ss: &[f64], phi_f: f64) {
        let h = self.element_size;
        let rc = self.coronal_radius;
        let rn = self.notch_edge_radius;
        let turn = std::f64::consts::FRAC_PI_2 - phi_f;
        let npsi = ((turn * rn / h).ceil() as usize).max(2);
        for (label, zc, sgn) in [
            (0u16, -0.5 * self.condyle_spacing, 1.0),
            (1u16, 0.5 * self.condyle_spacing, -1.0),
        ] {
            let phi_e = sgn * phi_f;
            let psis: Vec<f64> = (0..=npsi)
                .map(|j| sgn * (phi_f + turn * j as f64 / npsi as f64))
                .collect();
            b.grid(
                ss,
                &psis,
                false,
                |s, psi| {
                    let (c, n) = prof.eval(s);
                    let k = -rc * (1.0 - phi_e.cos()) + rn * (psi.cos() - phi_e.cos());
                    let z = zc + rc * phi_e.sin() + rn * (psi.sin() - phi_e.sin());
                    Pt3::new(c.x + k * n.x, c.y + k * n.y, z)
                },
                label,
                Vec3::z() * sgn,
            );
        }
    }

    /// The trochlea (label 2): the envelope offset inward by the groove
    /// recess g(z), and the rounded groove end.
    fn trochlea(&self, b: &mut SurfaceBuilder) {
        let h = self.element_size;
        let tp = self.trochlea_profile();
        let ts = spaced(&tp.breakpoints(), h);
        let half = 0.5 * self.trochlea_width;
        let zg = self.groove_z;
        let depth = self.groove_depth();
        let (al, am) = (
            self.lateral_facet_deg.to_radians(),
            self.medial_facet_deg.to_radians(),
        );
        let rg = self.groove_radius;
        let recess = |z: f64| {
            let d = z - zg;
            depth
                - if d >= 0.0 {
                    facet_rise(d, rg, al)
                } else {
                    facet_rise(d, rg, am)
                }
        };
        let zs = spaced(&[-half, zg, half], h);
        b.grid(
            &ts,
            &zs,
            false,
            |s, z| {
                let (e, n) = tp.eval(s);
                let g = recess(z);
                Pt3::new(e.x - g * n.x, e.y - g * n.y, z)
            },
            2,
            Vec3::x(),
        );
        if self.groove_end_radius > 0.0 {
            self.groove_end(b, &tp, recess);
        }
    }

    /// Rounded groove end: between the notch walls the groove's section at
    /// its distal start runs on over a sagittal circle of radius
    /// `groove_end_radius` tangent to the distal arc, its normal turning 90
    /// deg distally (the notch's anterior wall faces posteriorly). `recess`
    /// is the groove recess g(z).
    fn groove_end(&self, b: &mut SurfaceBuilder, tp: &SegmentChain, recess: impl Fn(f64) -> f64) {
        let h = self.element_size;
        let zg = self.groove_z;
        let rg_end = self.groove_end_radius;
        let t0 = self.trochlea_start_deg.to_radians();
        // The notch is centred on the midline, the groove floor at zg.
        let wall = 0.5 * (self.condyle_spacing - self.condyle_width);
        let zs_end = if zg.abs() < wall {
            spaced(&[-wall, zg, wall], h)
        } else {
            spaced(&[-wall, wall], h)
        };
        let npsi = ((std::f64::consts::FRAC_PI_2 * rg_end / h).ceil() as usize).max(2);
        let alphas: Vec<f64> = (0..=npsi)
            .map(|j| t0 + std::f64::consts::FRAC_PI_2 * j as f64 / npsi as f64)
            .collect();
        let (e0, n0) = tp.eval(0.0);
        b.grid(
            &alphas,
            &zs_end,
            false,
            |a, z| {
                let g = recess(z);
                let n = arc_normal(a);
                Pt3::new(
                    e0.x - g * n0.x + rg_end * (n.x - n0.x),
                    e0.y - g * n0.y + rg_end * (n.y - n0.y),
                    z,
                )
            },
            2,
            -Vec3::y(),
        );
    }
}

/// Adds the PS cam (label 3) to `b`: a cylinder across the notch, wound
/// outward, of element size `h`.
fn add_cam(b: &mut SurfaceBuilder, cam: &CamParams, h: f64) {
    let circ = 2.0 * std::f64::consts::PI * cam.radius;
    let npsi = (circ / h).ceil().max(8.0) as usize;
    let psis: Vec<f64> = (0..npsi)
        .map(|i| 2.0 * std::f64::consts::PI * i as f64 / npsi as f64)
        .collect();
    let zs = spaced(&[-0.5 * cam.width, 0.5 * cam.width], h);
    // A cylinder: orient each half separately by its own outward side
    // would be ambiguous, so orient by a sample: the grid's summed
    // normal cancels; use the explicit per-vertex construction below.
    let mut cb = SurfaceBuilder::default();
    cb.grid(
        &psis,
        &zs,
        true,
        |psi, z| {
            Pt3::new(
                cam.centre_x + cam.radius * psi.cos(),
                cam.centre_y + cam.radius * psi.sin(),
                z,
            )
        },
        3,
        Vec3::zeros(),
    );
    // Fix the winding from the first triangle against the radial
    // direction at its centroid.
    let [a, bb, c] = cb.triangles[0].map(|i| cb.vertices[i as usize]);
    let nrm = (bb - a).cross(&(c - a));
    let radial = Vec3::new(
        (a.x + bb.x + c.x) / 3.0 - cam.centre_x,
        (a.y + bb.y + c.y) / 3.0 - cam.centre_y,
        0.0,
    );
    let flip = nrm.dot(&radial) < 0.0;
    let off = b.vertices.len() as u32;
    b.vertices.extend(cb.vertices);
    for mut t in cb.triangles {
        if flip {
            t.swap(1, 2);
        }
        b.triangles.push(t.map(|i| i + off));
        b.labels.push(3);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn profile_is_tangent_continuous_and_distal_point_at_origin() {
        let p = FemoralParams::default();
        let prof = p.condyle_profile();
        let br = prof.breakpoints();
        let (a, na) = prof.segments[0].eval(1.0);
        let (b, nb) = prof.segments[1].eval(0.0);
        assert!((a - b).norm() < 1e-12 && (na - nb).norm() < 1e-12);
        // theta = 0 on the distal arc is the distal-most point.
        let s0 = -p.condyle_anterior_end_deg.to_radians() * p.distal_radius;
        let (c, n) = prof.eval(s0);
        assert!(
            c.norm() < 1e-12 && (n - P2::new(0.0, -1.0)).norm() < 1e-12,
            "{c:?} {n:?}"
        );
        assert!(br.len() == 3);
    }

    #[test]
    fn bad_parameters_are_named() {
        let p = FemoralParams {
            posterior_radius: 0.05,
            ..Default::default()
        };
        let e = p.generate("t").unwrap_err().to_string();
        assert!(e.contains("posterior_radius"), "{e}");
        let p = FemoralParams {
            coronal_radius: -1.0,
            ..Default::default()
        };
        assert!(p
            .generate("t")
            .unwrap_err()
            .to_string()
            .contains("coronal_radius"));
        let p = FemoralParams {
            condyle_width: 0.05,
            ..Default::default()
        };
        assert!(p
            .generate("t")
            .unwrap_err()
            .to_string()
            .contains("condyle_width"));
    }

    #[test]
    fn trochlear_lateral_facet_is_higher() {
        let p = FemoralParams::default();
        let half = 0.5 * p.trochlea_width;
        let lat = facet_rise(half, p.groove_radius, p.lateral_facet_deg.to_radians());
        let med = facet_rise(half, p.groove_radius, p.medial_facet_deg.to_radians());
        assert!(lat > med + 0.001, "{lat} {med}");
    }
}
