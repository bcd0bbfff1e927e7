//! Spring layer: the compressive Kelvin-Voigt springs of the elastic
//! foundation, spread over articular regions of a surface mesh at a target
//! area per spring.
//!
//! Placement clusters the region's triangles into cubic cells of edge `s`
//! (cell of each triangle's centroid); one spring per cell carries the cell's
//! area, its area-weighted normal and a point on the surface (the
//! area-weighted centroid projected onto the cell's triangles). Cells far
//! smaller than the target are merged into a neighbour. `s` is found by
//! bisection so that the mean area per spring equals the target.
//!
//! Stiffness per spring is either given directly (N/m) or derived from the
//! layer material with the elastic-foundation law (Bei and Fregly 2004;
//! MODEL_SPEC section 2):
//!   p = (1 - nu) E d / ((1 + nu)(1 - 2 nu) h),  so  k = (1 - nu) E A / ((1 + nu)(1 - 2 nu) h).

use serde::Deserialize;

use crate::error::{require_non_negative, require_positive, Error, Result};
use crate::geometry::closest::closest_on_triangle;
use crate::geometry::{Component, Mesh};
use crate::hash::FastMap;
use crate::math::{Pt3, Vec3};

/// Elastic layer material for the elastic-foundation stiffness.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Material {
    /// Young's modulus, Pa.
    pub modulus: f64,
    /// Poisson ratio, dimensionless, in (-1, 0.5).
    pub poisson: f64,
    /// Layer thickness, m.
    pub thickness: f64,
}

impl Material {
    /// Pressure per unit deflection (foundation modulus), Pa/m = N/m^3.
    pub fn pressure_stiffness(&self) -> f64 {
        let (e, nu, h) = (self.modulus, self.poisson, self.thickness);
        (1.0 - nu) * e / ((1.0 + nu) * (1.0 - 2.0 * nu) * h)
    }

    pub fn validate(&self, context: &str) -> Result<()> {
        require_positive(context, "modulus", self.modulus)?;
        require_positive(context, "thickness", self.thickness)?;
        if !(self.poisson.is_finite() && self.poisson > -1.0 && self.poisson < 0.5) {
            return Err(Error::parameter(
                context,
                "poisson",
                self.poisson,
                "a Poisson ratio in (-1, 0.5): at 0.5 the foundation is incompressible and its stiffness infinite",
            ));
        }
        Ok(())
    }
}

/// How one region of the layer gets its springs and their stiffness.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RegionLayerSpec {
    /// Region name on the component's mesh.
    pub region: String,
    /// Target mean area per spring, m^2.
    pub target_area: f64,
    /// Stiffness per spring, N/m (exclusive with `material` and `pressure_stiffness`).
    pub stiffness: Option<f64>,
    /// Foundation modulus k_p, N/m^3 (stiffness per spring = k_p * area).
    pub pressure_stiffness: Option<f64>,
    /// Layer material (stiffness per spring from the elastic-foundation law).
    pub material: Option<Material>,
    /// Damping per spring, N s/m (exclusive with `pressure_damping`).
    pub damping: Option<f64>,
    /// Damping per unit area, N s/m^3 (damping per spring = c_p * area).
    pub pressure_damping: Option<f64>,
}

impl RegionLayerSpec {
    /// Springs of a given stiffness (N/m) and damping (N s/m) each.
    pub fn per_spring(
        region: &str,
        target_area: f64,
        stiffness: f64,
        damping: f64,
    ) -> RegionLayerSpec {
        RegionLayerSpec {
            region: region.to_string(),
            target_area,
            stiffness: Some(stiffness),
            pressure_stiffness: None,
            material: None,
            damping: Some(damping),
            pressure_damping: None,
        }
    }

    /// A foundation of modulus `k_p` (N/m^3) and optional damping per area
    /// `c_p` (N s/m^3): each spring gets them times its area.
    pub fn foundation(
        region: &str,
        target_area: f64,
        k_p: f64,
        c_p: Option<f64>,
    ) -> RegionLayerSpec {
        RegionLayerSpec {
            region: region.to_string(),
            target_area,
            stiffness: None,
            pressure_stiffness: Some(k_p),
            material: None,
            damping: None,
            pressure_damping: c_p,
        }
    }
}

/// The springs of one surface, stored as parallel arrays (component frame).
#[derive(Clone, Debug, Default)]
pub struct SpringLayer {
    /// Spring anchor points on the surface, m.
    pub points: Vec<Pt3>,
    /// Outward unit normals (towards the opposing body).
    pub normals: Vec<Vec3>,
    /// Surface area each spring represents, m^2.
    pub areas: Vec<f64>,
    /// Stiffness, N/m.
    pub stiffness: Vec<f64>,
    /// Damping, N s/m.
    pub damping: Vec<f64>,
    /// Index into `region_names`.
    pub region: Vec<u16>,
    pub region_names: Vec<String>,
}

impl SpringLayer {
    pub fn len(&self) -> usize {
        self.points.len()
    }
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Number of springs in region `r`.
    pub fn count_in(&self, r: usize) -> usize {
        self.region.iter().filter(|&&x| x as usize == r).count()
    }

    /// Build a layer over the regions of `component` named in `specs`.
    /// `context` names the model file in errors.
    pub fn build(
        component: &Component,
        specs: &[RegionLayerSpec],
        context: &str,
    ) -> Result<SpringLayer> {
        let mut layer = SpringLayer::default();
        if specs.is_empty() {
            return Err(Error::parameter(
                context,
                "springs",
                "[]",
                "at least one region with springs",
            ));
        }
        for spec in specs {
            let ctx = format!("{context}: springs for region `{}`", spec.region);
            let r = component.regions.index(&spec.region).ok_or_else(|| {
                Error::parameter(
                    &ctx,
                    "region",
                    &spec.region,
                    format!("one of the mesh's regions {:?}", component.regions.names()),
                )
            })?;
            let faces = component.regions.faces(r);
            if faces.is_empty() {
                return Err(Error::mesh(
                    component.mesh.name(),
                    format!("region `{}`", spec.region),
                    "is empty; expected triangles to carry springs",
                ));
            }
            require_positive(&ctx, "target_area", spec.target_area)?;
            let law = StiffnessLaw::from_spec(spec, &ctx)?;
            let cells = cluster(&component.mesh, &faces, spec.target_area);
            let id = layer.region_names.len() as u16;
            layer.region_names.push(spec.region.clone());
            for c in cells {
                let (k, b) = law.for_area(c.area);
                layer.points.push(c.point);
                layer.normals.push(c.normal);
                layer.areas.push(c.area);
                layer.stiffness.push(k);
                layer.damping.push(b);
                layer.region.push(id);
            }
        }
        Ok(layer)
    }
}

/// Stiffness and damping per spring as a function of its area.
#[derive(Clone, Copy, Debug)]
struct StiffnessLaw {
    k_fixed: Option<f64>,
    k_p: f64,
    b_fixed: Option<f64>,
    c_p: f64,
}

impl StiffnessLaw {
    fn from_spec(spec: &RegionLayerSpec, ctx: &str) -> Result<StiffnessLaw> {
        let given = [
            spec.stiffness.is_some(),
            spec.pressure_stiffness.is_some(),
            spec.material.is_some(),
        ]
        .iter()
        .filter(|&&g| g)
        .count();
        if given != 1 {
            return Err(Error::parameter(
                ctx,
                "stiffness",
                format!("{given} of stiffness / pressure_stiffness / material"),
                "exactly one of `stiffness` (N/m per spring), `pressure_stiffness` (N/m^3) or `material`",
            ));
        }
        let mut law = StiffnessLaw {
            k_fixed: None,
            k_p: 0.0,
            b_fixed: None,
            c_p: 0.0,
        };
        if let Some(k) = spec.stiffness {
            law.k_fixed = Some(require_positive(ctx, "stiffness", k)?);
        }
        if let Some(kp) = spec.pressure_stiffness {
            law.k_p = require_positive(ctx, "pressure_stiffness", kp)?;
        }
        if let Some(m) = &spec.material {
            m.validate(&format!("{ctx}: material"))?;
            law.k_p = m.pressure_stiffness();
            // Each constant can be finite while E / h overflows (a huge
            // modulus over a thin layer).
            if !law.k_p.is_finite() {
                return Err(Error::parameter(
                    format!("{ctx}: material"),
                    "modulus / thickness",
                    format!("{:e} Pa / {:e} m", m.modulus, m.thickness),
                    "a foundation modulus (1 - nu) E / ((1 + nu)(1 - 2 nu) h) that is finite",
                ));
            }
        }
        match (spec.damping, spec.pressure_damping) {
            (Some(_), Some(_)) => {
                return Err(Error::parameter(
                    ctx,
                    "damping",
                    "both damping and pressure_damping",
                    "at most one of them",
                ))
            }
            (Some(b), None) => law.b_fixed = Some(require_non_negative(ctx, "damping", b)?),
            (None, Some(c)) => law.c_p = require_non_negative(ctx, "pressure_damping", c)?,
            (None, None) => law.b_fixed = Some(0.0),
        }
        Ok(law)
    }

    fn for_area(&self, area: f64) -> (f64, f64) {
        (
            self.k_fixed.unwrap_or(self.k_p * area),
            self.b_fixed.unwrap_or(self.c_p * area),
        )
    }
}

struct Cell {
    point: Pt3,
    normal: Vec3,
    area: f64,
}

#[derive(Default, Clone)]
struct Acc {
    area: f64,
    moment: Vec3,
    normal: Vec3,
    faces: Vec<u32>,
}

/// Group faces into cubic cells of edge `s`; merge cells much smaller than
/// `min_area` into their largest neighbour. Sorted by cell key, so the
/// result does not depend on hash order.
fn cells_for(mesh: &Mesh, faces: &[usize], s: f64, min_area: f64) -> Vec<((i64, i64, i64), Acc)> {
    let mut map: FastMap<(i64, i64, i64), Acc> = FastMap::default();
    for &f in faces {
        let c = mesh.centroid(f);
        let key = (
            (c.x / s).floor() as i64,
            (c.y / s).floor() as i64,
            (c.z / s).floor() as i64,
        );
        let a = mesh.face_areas()[f];
        let e = map.entry(key).or_default();
        e.area += a;
        e.moment += c.coords * a;
        e.normal += mesh.face_normals()[f] * a;
        e.faces.push(f as u32);
    }
    let mut cells: Vec<_> = map.into_iter().collect();
    cells.sort_by_key(|(k, _)| *k);
    // Merge small cells (ascending area) into the largest adjacent cell that
    // survives; cells without a neighbour stay as they are.
    let index: FastMap<(i64, i64, i64), usize> = cells
        .iter()
        .enumerate()
        .map(|(i, (k, _))| (*k, i))
        .collect();
    let mut order: Vec<usize> = (0..cells.len()).collect();
    order.sort_by(|&a, &b| cells[a].1.area.total_cmp(&cells[b].1.area).then(a.cmp(&b)));
    let mut alive = vec![true; cells.len()];
    for &i in &order {
        if cells[i].1.area >= min_area {
            break;
        }
        let k = cells[i].0;
        let mut best: Option<usize> = None;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if (dx, dy, dz) == (0, 0, 0) {
                        continue;
                    }
                    if let Some(&j) = index.get(&(k.0 + dx, k.1 + dy, k.2 + dz)) {
                        if alive[j] && best.is_none_or(|b| cells[j].1.area > cells[b].1.area) {
                            best = Some(j);
                        }
                    }
                }
            }
        }
        if let Some(j) = best {
            let src = std::mem::take(&mut cells[i].1);
            let dst = &mut cells[j].1;
            dst.area += src.area;
            dst.moment += src.moment;
            dst.normal += src.normal;
            dst.faces.extend(src.faces);
            alive[i] = false;
        }
    }
    cells
        .into_iter()
        .zip(alive)
        .filter(|(_, a)| *a)
        .map(|(c, _)| c)
        .collect()
}

fn cluster(mesh: &Mesh, faces: &[usize], target: f64) -> Vec<Cell> {
    let total: f64 = faces.iter().map(|&f| mesh.face_areas()[f]).sum();
    let min_area = 0.35 * target;
    // Mean area per spring grows with the cell size; bisect on log(s).
    let (mut lo, mut hi) = (0.3 * target.sqrt(), 3.0 * target.sqrt());
    let mean = |s: f64| total / cells_for(mesh, faces, s, min_area).len() as f64;
    for _ in 0..40 {
        let mid = (lo * hi).sqrt();
        if mean(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi / lo < 1.0 + 1e-4 {
            break;
        }
    }
    let s = (lo * hi).sqrt();
    cells_for(mesh, faces, s, min_area)
        .into_iter()
        .map(|(_, acc)| {
            let centre = Pt3::from(acc.moment / acc.area);
            let n = acc.normal.norm();
            let normal = if n > 1e-3 * acc.area {
                acc.normal / n
            } else {
                // Normals cancel (a sharp ridge): use the largest triangle's.
                let f = *acc
                    .faces
                    .iter()
                    .max_by(|a, b| {
                        mesh.face_areas()[**a as usize].total_cmp(&mesh.face_areas()[**b as usize])
                    })
                    .unwrap();
                mesh.face_normals()[f as usize]
            };
            let point = acc
                .faces
                .iter()
                .map(|&f| {
                    let [a, b, c] = mesh.triangle(f as usize).map(|v| v.coords);
                    let n = mesh.face_normals()[f as usize];
                    Pt3::from(closest_on_triangle(&a, &(b - a), &(c - a), &n, &centre.coords).1)
                })
                .min_by(|a, b| {
                    (a - centre)
                        .norm_squared()
                        .total_cmp(&(b - centre).norm_squared())
                })
                .unwrap();
            Cell {
                point,
                normal,
                area: acc.area,
            }
        })
        .collect()
}
