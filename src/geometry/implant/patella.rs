//! Parametric polyethylene patellar button: symmetric spherical dome or
//! anatomic (asymmetric: a median crest offset medially, a larger lateral
//! facet), on a short cylindrical skirt.
//!
//! Button frame (metres): origin at the centre of the button's flat base
//! (the cemented face), articular surface facing -X (towards the femur when
//! the patella sits anterior to it), +Y superior, +Z lateral (right knee), so
//! medial is -Z. A surface point at (y, z) stands `t(y, z)` proud of the base:
//! x = -t. Dome: `t = skirt + sqrt(R^2 - r^2) - (R - h)`, h = thickness -
//! skirt, R = (a^2 + h^2) / (2 h), a = diameter / 2, r^2 = y^2 + z^2.
//! Anatomic: `t = skirt + H(y) f(u)` with the crest height `H(y)` following
//! the dome's meridian, the crest at `z_c(y) = -offset sqrt(1 - y^2/a^2)`,
//! `u` the normalised ML distance from the crest to the rim on that side and
//! `f(u) = 1 - u/2 - u^2/2` (a ridge: finite, opposite slopes either side).

use serde::Deserialize;

use super::build::{check_source, require_dimension, require_element_size, SurfaceBuilder};
use crate::error::{Error, Result};
use crate::geometry::Component;
use crate::math::{Pt3, Vec3};

/// Shape of the button's articular surface.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq, Default)]
#[serde(rename_all = "lowercase")]
pub enum PatellaShape {
    /// Symmetric spherical dome.
    #[default]
    Dome,
    /// Asymmetric: median crest medial of the midline, larger lateral facet.
    Anatomic,
}

/// Patellar button parameters. Lengths in metres. Sources: docs/implants.md.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PatellaParams {
    /// Geometry source tag; `"parametric"` (or absent) for this generator.
    pub source: Option<String>,
    /// `dome` or `anatomic`. Default dome.
    pub shape: PatellaShape,
    /// Diameter of the button, m. Default 0.024 (the patella width in
    /// MODEL_SPEC section 4: a button cannot be wider than the patella).
    pub diameter: f64,
    /// Total polyethylene thickness (base to apex), m. Default 0.011
    /// (MODEL_SPEC section 4).
    pub thickness: f64,
    /// Height of the cylindrical skirt below the articular dome, m.
    /// Default 0.003 (design choice).
    pub skirt_height: f64,
    /// Medial offset of the anatomic button's median crest from the
    /// midline, m. Default 0.0055 (MODEL_SPEC section 4). Ignored for dome.
    pub crest_offset: f64,
    /// Target edge length of the mesh, m. Default 0.0005.
    pub element_size: f64,
}

impl Default for PatellaParams {
    fn default() -> Self {
        PatellaParams {
            source: None,
            shape: PatellaShape::Dome,
            diameter: 0.024,
            thickness: 0.011,
            skirt_height: 0.003,
            crest_offset: 0.0055,
            element_size: 0.0005,
        }
    }
}

impl PatellaParams {
    /// ML position of the crest (apex ridge) at the button's equator, m
    /// (negative = medial): 0 for a dome.
    pub fn crest_z(&self) -> f64 {
        match self.shape {
            PatellaShape::Dome => 0.0,
            PatellaShape::Anatomic => -self.crest_offset,
        }
    }

    /// Sphere radius of the dome (and of the anatomic crest's meridian), m.
    pub fn dome_radius(&self) -> f64 {
        let a = 0.5 * self.diameter;
        let h = self.thickness - self.skirt_height;
        (a * a + h * h) / (2.0 * h)
    }

    /// How far the articular surface stands proud of the base at (y, z), m.
    pub fn protrusion(&self, y: f64, z: f64) -> f64 {
        let a = 0.5 * self.diameter;
        let h = self.thickness - self.skirt_height;
        let rs = self.dome_radius();
        let meridian = |r2: f64| ((rs * rs - r2).max(0.0)).sqrt() - (rs - h);
        match self.shape {
            PatellaShape::Dome => self.skirt_height + meridian(y * y + z * z).max(0.0),
            PatellaShape::Anatomic => {
                let zr = (a * a - y * y).max(0.0).sqrt();
                if zr < 1e-12 {
                    return self.skirt_height;
                }
                let zc = -self.crest_offset * zr / a;
                let u = if z >= zc {
                    (z - zc) / (zr - zc)
                } else {
                    (zc - z) / (zr + zc)
                };
                let u = u.clamp(0.0, 1.0);
                let f = 1.0 - 0.5 * u - 0.5 * u * u;
                self.skirt_height + meridian(y * y).max(0.0) * f
            }
        }
    }

    /// Check every parameter; `context` names the model file and table.
    pub fn validate(&self, context: &str) -> Result<()> {
        check_source(context, &self.source)?;
        require_dimension(context, "diameter", self.diameter)?;
        require_dimension(context, "thickness", self.thickness)?;
        crate::error::require_non_negative(context, "skirt_height", self.skirt_height)?;
        require_element_size(context, self.element_size)?;
        if self.skirt_height >= self.thickness {
            return Err(Error::parameter(
                context,
                "skirt_height",
                self.skirt_height,
                format!("less than thickness = {}", self.thickness),
            ));
        }
        if self.shape == PatellaShape::Anatomic {
            crate::error::require_non_negative(context, "crest_offset", self.crest_offset)?;
            if self.crest_offset >= 0.35 * self.diameter {
                return Err(Error::parameter(
                    context,
                    "crest_offset",
                    self.crest_offset,
                    format!(
                        "less than 0.35 * diameter = {} (the medial facet needs room)",
                        0.35 * self.diameter
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Generate the button mesh (articular dome plus skirt), region `button`.
    pub fn generate(&self, name: &str) -> Result<Component> {
        self.validate(name)?;
        let h = self.element_size;
        let a = 0.5 * self.diameter;
        let k = (a / h).ceil().max(2.0) as usize;
        let tau_pt = |r: f64, tau: f64| {
            let ang = 2.0 * std::f64::consts::PI * tau;
            let (y, z) = (r * ang.cos(), r * ang.sin());
            Pt3::new(-self.protrusion(y, z), y, z)
        };
        let mut rings = Vec::with_capacity(k + 8);
        for ring in 1..=k {
            let n = 6 * ring;
            let r = a * ring as f64 / k as f64;
            rings.push(
                (0..n)
                    .map(|i| (i as f64 / n as f64, tau_pt(r, i as f64 / n as f64)))
                    .collect::<Vec<_>>(),
            );
        }
        // Skirt: rings of the rim's size stepping down to the base plane.
        let n = 6 * k;
        let steps = (self.skirt_height / h).ceil() as usize;
        for s in (0..steps).rev() {
            let x = -self.skirt_height * s as f64 / steps as f64;
            rings.push(
                (0..n)
                    .map(|i| {
                        let tau = i as f64 / n as f64;
                        let ang = 2.0 * std::f64::consts::PI * tau;
                        (tau, Pt3::new(x, a * ang.cos(), a * ang.sin()))
                    })
                    .collect(),
            );
        }
        let mut b = SurfaceBuilder::default();
        b.rings(
            Pt3::new(-self.protrusion(0.0, 0.0), 0.0, 0.0),
            &rings,
            0,
            -Vec3::x(),
        );
        b.finish(name, &["button"])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thickness_and_crest() {
        let d = PatellaParams::default();
        assert!((d.protrusion(0.0, 0.0) - 0.011).abs() < 1e-12);
        let an = PatellaParams {
            shape: PatellaShape::Anatomic,
            ..Default::default()
        };
        assert!((an.protrusion(0.0, -0.0055) - 0.011).abs() < 1e-12);
        assert!(an.protrusion(0.0, 0.0) < 0.011);
        assert!((an.protrusion(0.0, 0.012) - 0.003).abs() < 1e-12);
    }

    #[test]
    fn bad_parameters_are_named() {
        let p = PatellaParams {
            skirt_height: 0.02,
            ..Default::default()
        };
        assert!(p
            .generate("t")
            .unwrap_err()
            .to_string()
            .contains("skirt_height"));
    }
}
