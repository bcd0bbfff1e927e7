//! Fixation design of a cementless femoral component: the bone cuts (a
//! five-cut box with a tilted anterior cut, split medial/lateral where the
//! component has two condyles), the pegs, the bone substitute and the sample
//! points of each cut plane, read from `models/fixation/<name>.toml`.
//!
//! Frame: the tkr femoral implant frame (+X anterior, +Y superior, +Z
//! lateral of a right knee, joint line at y = 0), metres. The box is given in
//! the sagittal plane by its cut lines; the ML extent of each plane by z
//! ranges. See docs/micromotion.md for the values and their sources.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::{require_positive, Error, Result};
use crate::implants::{list_models_in, models_dir, resolve_model_in};
use crate::lab::micromotion::SensorSetup;
use crate::math::{Pt3, Vec3};

/// Bone substitute: the study's polyurethane foam, or the osteoporotic distal
/// femur of MODEL_SPEC 5 (mean values).
#[derive(Clone, Copy, Debug, PartialEq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BonePreset {
    Foam,
    Osteoporotic,
}

impl BonePreset {
    /// Young's modulus (Pa) and ultimate stress (Pa), MODEL_SPEC 5.
    pub fn values(self) -> (f64, f64) {
        match self {
            BonePreset::Foam => (106.1e6, 3.4e6),
            BonePreset::Osteoporotic => (247e6, 2.5e6),
        }
    }
}

/// Elastic constants of the bone at the cuts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bone {
    /// Young's modulus, Pa.
    pub modulus: f64,
    /// Poisson's ratio (MODEL_SPEC is silent: 0.3, a choice).
    pub poisson: f64,
    /// Ultimate compressive stress, Pa (reported, not used by the linear model).
    pub ultimate_stress: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoneSpec {
    #[serde(default)]
    preset: Option<BonePreset>,
    #[serde(default)]
    modulus: Option<f64>,
    #[serde(default = "default_poisson")]
    poisson: f64,
    #[serde(default)]
    ultimate_stress: Option<f64>,
}

fn default_poisson() -> f64 {
    0.3
}

/// The box cuts in the sagittal plane (m, deg).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// Height of the distal cut above the joint line.
    pub distal_y: f64,
    /// AP position of the anterior cut at its distal end (where it meets the
    /// anterior chamfer) and the heights of its two ends.
    pub anterior_x: f64,
    pub anterior_bottom_y: f64,
    pub anterior_top_y: f64,
    /// Angle of the anterior cut from the femoral long axis (+Y), opening
    /// anteriorly towards proximal (the design variable: 5 or 7 deg).
    pub anterior_cut_deg: f64,
    /// AP position of the posterior cut and the heights of its two ends.
    pub posterior_x: f64,
    pub posterior_bottom_y: f64,
    pub posterior_top_y: f64,
    /// ML half-width of the anterior cut and of the anterior chamfer.
    pub anterior_half_width: f64,
    pub chamfer_half_width: f64,
    /// Condylar cuts (distal, posterior chamfer, posterior) span
    /// `notch_half_width <= |z| <= condyle_half_width` on each side.
    pub notch_half_width: f64,
    pub condyle_half_width: f64,
}

/// A tapered peg on the distal cut, along +Y into the bone.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PegSpec {
    /// AP and ML position of the peg axis, m.
    pub x: f64,
    pub z: f64,
    pub length: f64,
    pub base_diameter: f64,
    pub tip_diameter: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct InterfaceSpec {
    /// Grid spacing of the interface springs on each plane, m.
    spacing: f64,
    /// Sample points per plane: an `n x n` grid (MODEL_SPEC 5: 5-10 points).
    #[serde(default = "default_samples")]
    samples_per_side: usize,
}

fn default_samples() -> usize {
    3
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DesignFile {
    #[serde(default)]
    name: String,
    #[serde(default)]
    description: String,
    /// Implant model whose femoral component this fixation belongs to.
    implant: String,
    bone: BoneSpec,
    #[serde(rename = "box")]
    cuts: BoxSpec,
    #[serde(default)]
    peg: Vec<PegSpec>,
    interface: InterfaceSpec,
    /// The three displacement sensors of the lab (MODEL_SPEC 5).
    sensor: Vec<SensorSpec>,
}

/// A displacement sensor fixed to the bone block, touching a wing on the
/// component: its contact point at zero and its axis (component frame, m).
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SensorSpec {
    contact: [f64; 3],
    axis: [f64; 3],
}

/// One cut plane: a rectangle spanned by a sagittal segment and a z range.
#[derive(Clone, Debug, PartialEq)]
pub struct CutPlaneGeom {
    pub name: String,
    /// Sagittal end points (x, y) of the cut line.
    pub from: [f64; 2],
    pub to: [f64; 2],
    /// ML extent.
    pub z: [f64; 2],
}

impl CutPlaneGeom {
    /// Unit direction of the cut line in the sagittal plane.
    pub fn along(&self) -> Vec3 {
        Vec3::new(self.to[0] - self.from[0], self.to[1] - self.from[1], 0.0).normalize()
    }

    /// Unit normal of the plane (in the sagittal plane, sign arbitrary: the
    /// bonded interface model does not depend on it).
    pub fn normal(&self) -> Vec3 {
        let a = self.along();
        Vec3::new(-a.y, a.x, 0.0)
    }

    /// Length of the cut line, ML width and area.
    pub fn length(&self) -> f64 {
        ((self.to[0] - self.from[0]).powi(2) + (self.to[1] - self.from[1]).powi(2)).sqrt()
    }
    pub fn width(&self) -> f64 {
        self.z[1] - self.z[0]
    }
    pub fn area(&self) -> f64 {
        self.length() * self.width()
    }

    /// Point at fractions `(s, w)` in `[0, 1]^2` along the line and across.
    pub fn point(&self, s: f64, w: f64) -> Pt3 {
        Pt3::new(
            self.from[0] + s * (self.to[0] - self.from[0]),
            self.from[1] + s * (self.to[1] - self.from[1]),
            self.z[0] + w * self.width(),
        )
    }

    /// The `n x n` sample points at the centres of an even grid (inset from
    /// the edges by half a cell: points the lab could reach and digitise).
    pub fn sample_points(&self, n: usize) -> Vec<Pt3> {
        let f = |i: usize| (i as f64 + 0.5) / n as f64;
        (0..n)
            .flat_map(|i| (0..n).map(move |j| (i, j)))
            .map(|(i, j)| self.point(f(i), f(j)))
            .collect()
    }
}

/// A compiled fixation design.
#[derive(Clone, Debug)]
pub struct FixationDesign {
    pub name: String,
    pub description: String,
    pub source: PathBuf,
    /// Implant model (name or path) of the femoral component.
    pub implant: String,
    pub bone: Bone,
    pub cuts: BoxSpec,
    pub planes: Vec<CutPlaneGeom>,
    pub pegs: Vec<PegSpec>,
    pub spacing: f64,
    pub samples_per_side: usize,
    pub sensors: SensorSetup,
}

/// Resolve a fixation design name (`cr_5deg`) or a path to its file.
pub fn resolve_design(name_or_path: &str) -> Result<PathBuf> {
    resolve_model_in(&models_dir(), "fixation", "fixation design", name_or_path)
}

/// The built-in fixation designs.
pub fn list_designs() -> Vec<String> {
    list_models_in(&models_dir(), "fixation")
}

impl FixationDesign {
    /// Load a design by name or path.
    pub fn load(name_or_path: &str) -> Result<FixationDesign> {
        let path = resolve_design(name_or_path)?;
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        FixationDesign::from_toml(&text, &path)
    }

    /// Compile a design from TOML text; `path` names it in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<FixationDesign> {
        let file = path.display().to_string();
        let f: DesignFile = toml::from_str(text).map_err(|e| Error::Model {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let bone = bone_of(&f.bone, &format!("{file}: [bone]"))?;
        let planes = box_planes(&f.cuts, &format!("{file}: [box]"))?;
        for (k, p) in f.peg.iter().enumerate() {
            check_peg(p, &f.cuts, &format!("{file}: [[peg]] {}", k + 1))?;
        }
        let ictx = format!("{file}: [interface]");
        let spacing = require_positive(&ictx, "spacing", f.interface.spacing)?;
        let smallest = planes
            .iter()
            .map(|p| p.length().min(p.width()))
            .fold(f64::INFINITY, f64::min);
        if spacing > 0.5 * smallest {
            return Err(Error::parameter(
                ictx,
                "spacing",
                spacing,
                format!("at most half the smallest plane dimension ({smallest} m)"),
            ));
        }
        if !(1..=10).contains(&f.interface.samples_per_side) {
            return Err(Error::parameter(
                ictx,
                "samples_per_side",
                f.interface.samples_per_side,
                "1 to 10 (an n x n grid of sample points per plane)",
            ));
        }
        if f.sensor.len() != 3 {
            return Err(Error::parameter(
                format!("{file}: [[sensor]]"),
                "sensor",
                format!("{} sensors", f.sensor.len()),
                "exactly three [[sensor]] tables",
            ));
        }
        let sensors = SensorSetup::new(
            std::array::from_fn(|k| Pt3::from(f.sensor[k].contact)),
            std::array::from_fn(|k| Vec3::from(f.sensor[k].axis)),
        )
        .map_err(|e| e.context(format!("{file}: [[sensor]]")))?;
        let name = if f.name.is_empty() {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        } else {
            f.name
        };
        Ok(FixationDesign {
            name,
            description: f.description,
            source: path.to_path_buf(),
            implant: f.implant,
            bone,
            cuts: f.cuts,
            planes,
            pegs: f.peg,
            spacing,
            samples_per_side: f.interface.samples_per_side,
            sensors,
        })
    }

    /// This design on another bone (e.g. the osteoporotic preset).
    pub fn with_bone(mut self, bone: Bone) -> FixationDesign {
        self.bone = bone;
        self
    }
}

impl Bone {
    /// The values of a preset with Poisson's ratio 0.3.
    pub fn preset(p: BonePreset) -> Bone {
        let (modulus, ultimate_stress) = p.values();
        Bone {
            modulus,
            poisson: default_poisson(),
            ultimate_stress,
        }
    }
}

fn bone_of(b: &BoneSpec, ctx: &str) -> Result<Bone> {
    let (pm, pu) = match b.preset {
        Some(p) => {
            let (m, u) = p.values();
            (Some(m), Some(u))
        }
        None => (None, None),
    };
    let modulus = b.modulus.or(pm).ok_or_else(|| {
        Error::parameter(
            ctx,
            "modulus",
            "missing",
            "a modulus in Pa or preset = \"foam\" / \"osteoporotic\"",
        )
    })?;
    let modulus = require_positive(ctx, "modulus", modulus)?;
    if !(b.poisson.is_finite() && b.poisson > -1.0 && b.poisson < 0.5) {
        return Err(Error::parameter(
            ctx,
            "poisson",
            b.poisson,
            "a Poisson's ratio in (-1, 0.5)",
        ));
    }
    // Absent (or infinite): no limit, stored as 1e12 Pa. NaN is checked
    // first because `min` would turn it into the cap.
    let ultimate = b.ultimate_stress.or(pu).unwrap_or(f64::INFINITY);
    if ultimate.is_nan() {
        return Err(Error::parameter(
            ctx,
            "ultimate_stress",
            ultimate,
            "a stress > 0 in Pa",
        ));
    }
    let ultimate_stress = require_positive(ctx, "ultimate_stress", ultimate.min(1e12))?;
    Ok(Bone {
        modulus,
        poisson: b.poisson,
        ultimate_stress,
    })
}

/// The eight cut planes of the box: anterior and anterior chamfer across the
/// component, distal, posterior chamfer and posterior split medial (-Z) and
/// lateral (+Z) about the intercondylar notch. Chamfers are the straight
/// lines between the neighbouring cuts' ends.
fn box_planes(c: &BoxSpec, ctx: &str) -> Result<Vec<CutPlaneGeom>> {
    let finite = [
        ("distal_y", c.distal_y),
        ("anterior_x", c.anterior_x),
        ("anterior_bottom_y", c.anterior_bottom_y),
        ("anterior_top_y", c.anterior_top_y),
        ("anterior_cut_deg", c.anterior_cut_deg),
        ("posterior_x", c.posterior_x),
        ("posterior_bottom_y", c.posterior_bottom_y),
        ("posterior_top_y", c.posterior_top_y),
    ];
    if let Some((n, v)) = finite.iter().find(|(_, v)| !v.is_finite()) {
        return Err(Error::parameter(ctx, *n, v, "a finite number"));
    }
    for (n, v) in [
        ("anterior_half_width", c.anterior_half_width),
        ("chamfer_half_width", c.chamfer_half_width),
        ("condyle_half_width", c.condyle_half_width),
    ] {
        require_positive(ctx, n, v)?;
    }
    let need = |ok: bool, name: &str, value: f64, expected: &str| {
        if ok {
            Ok(())
        } else {
            Err(Error::parameter(ctx, name, value, expected))
        }
    };
    need(
        (0.0..30.0).contains(&c.anterior_cut_deg),
        "anterior_cut_deg",
        c.anterior_cut_deg,
        "0 to 30 deg",
    )?;
    need(
        c.distal_y > 0.0,
        "distal_y",
        c.distal_y,
        "above the joint line (> 0)",
    )?;
    need(
        c.anterior_bottom_y > c.distal_y && c.anterior_top_y > c.anterior_bottom_y,
        "anterior_bottom_y",
        c.anterior_bottom_y,
        "distal_y < anterior_bottom_y < anterior_top_y",
    )?;
    need(
        c.posterior_bottom_y > c.distal_y && c.posterior_top_y > c.posterior_bottom_y,
        "posterior_bottom_y",
        c.posterior_bottom_y,
        "distal_y < posterior_bottom_y < posterior_top_y",
    )?;
    need(
        c.posterior_x < c.anterior_x,
        "posterior_x",
        c.posterior_x,
        "posterior of anterior_x",
    )?;
    need(
        c.notch_half_width >= 0.0 && c.notch_half_width < c.condyle_half_width,
        "notch_half_width",
        c.notch_half_width,
        "0 <= notch_half_width < condyle_half_width",
    )?;
    // The chamfers run at 45 deg from the anterior and posterior cuts' distal
    // ends down to the distal cut.
    let ant_chamfer_x = c.anterior_x - (c.anterior_bottom_y - c.distal_y);
    let post_chamfer_x = c.posterior_x + (c.posterior_bottom_y - c.distal_y);
    need(
        post_chamfer_x < ant_chamfer_x,
        "posterior_x",
        c.posterior_x,
        "chamfers that leave a distal cut (the 45 deg chamfers meet before the distal cut)",
    )?;
    let tan = c.anterior_cut_deg.to_radians().tan();
    let ant_top_x = c.anterior_x + (c.anterior_top_y - c.anterior_bottom_y) * tan;
    let (nw, cw) = (c.notch_half_width, c.condyle_half_width);
    let mut planes = vec![
        CutPlaneGeom {
            name: "anterior".into(),
            from: [c.anterior_x, c.anterior_bottom_y],
            to: [ant_top_x, c.anterior_top_y],
            z: [-c.anterior_half_width, c.anterior_half_width],
        },
        CutPlaneGeom {
            name: "anterior_chamfer".into(),
            from: [ant_chamfer_x, c.distal_y],
            to: [c.anterior_x, c.anterior_bottom_y],
            z: [-c.chamfer_half_width, c.chamfer_half_width],
        },
    ];
    let condylar = [
        (
            "distal",
            [post_chamfer_x, c.distal_y],
            [ant_chamfer_x, c.distal_y],
        ),
        (
            "posterior_chamfer",
            [c.posterior_x, c.posterior_bottom_y],
            [post_chamfer_x, c.distal_y],
        ),
        (
            "posterior",
            [c.posterior_x, c.posterior_top_y],
            [c.posterior_x, c.posterior_bottom_y],
        ),
    ];
    for (name, from, to) in condylar {
        planes.push(CutPlaneGeom {
            name: format!("{name}_medial"),
            from,
            to,
            z: [-cw, -nw],
        });
        planes.push(CutPlaneGeom {
            name: format!("{name}_lateral"),
            from,
            to,
            z: [nw, cw],
        });
    }
    // Each value can be finite and in order while the planes they span are
    // not (a length of 1e308 m squares to infinity): the spring grid and
    // the interface stiffness need finite areas.
    for p in &planes {
        if !(p.area().is_finite() && p.area() > 0.0) {
            return Err(Error::parameter(
                ctx,
                format!("{} plane", p.name),
                format!("{} m x {} m", p.length(), p.width()),
                "a cut plane of finite, non-zero area (box positions in metres)",
            ));
        }
    }
    Ok(planes)
}

fn check_peg(p: &PegSpec, c: &BoxSpec, ctx: &str) -> Result<()> {
    for (n, v) in [
        ("length", p.length),
        ("base_diameter", p.base_diameter),
        ("tip_diameter", p.tip_diameter),
    ] {
        require_positive(ctx, n, v)?;
    }
    if !(p.x.is_finite() && p.z.is_finite()) {
        return Err(Error::parameter(ctx, "x/z", p.x, "finite positions"));
    }
    let ant_chamfer_x = c.anterior_x - (c.anterior_bottom_y - c.distal_y);
    let post_chamfer_x = c.posterior_x + (c.posterior_bottom_y - c.distal_y);
    let r = 0.5 * p.base_diameter;
    let on_condyle = p.z.abs() - r >= c.notch_half_width && p.z.abs() + r <= c.condyle_half_width;
    if !(p.x - r >= post_chamfer_x && p.x + r <= ant_chamfer_x && on_condyle) {
        return Err(Error::parameter(
            ctx,
            "x/z",
            format!("({}, {})", p.x, p.z),
            "a peg whose base lies inside a distal cut plane",
        ));
    }
    Ok(())
}
