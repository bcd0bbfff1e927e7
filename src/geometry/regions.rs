//! Named regions of a mesh (medial / lateral condyle, cam, spine, ...):
//! a per-triangle label, assigned by generators directly or by rules given
//! in a model file (coordinate sign or range, bounding box, connected
//! component, normal direction).

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::geometry::Mesh;
use crate::math::{Pt3, Vec3};

/// Label of a triangle that belongs to no region.
pub const NO_REGION: u16 = u16::MAX;

/// Per-triangle region labels plus the region names.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionMap {
    names: Vec<String>,
    face_region: Vec<u16>,
}

impl RegionMap {
    /// Build from names and per-face labels (each label indexes `names` or is
    /// [`NO_REGION`]). Every named region must own at least one triangle.
    pub fn new(mesh_name: &str, names: Vec<String>, face_region: Vec<u16>) -> Result<RegionMap> {
        for (f, &r) in face_region.iter().enumerate() {
            if r != NO_REGION && r as usize >= names.len() {
                return Err(Error::mesh(
                    mesh_name,
                    format!("triangle {f}"),
                    format!(
                        "region label {r} out of range; expected one of {} regions",
                        names.len()
                    ),
                ));
            }
        }
        for (i, n) in names.iter().enumerate() {
            if !face_region.iter().any(|&r| r as usize == i) {
                return Err(Error::mesh(
                    mesh_name,
                    format!("region `{n}`"),
                    "is empty; expected its rule to select at least one triangle",
                ));
            }
        }
        Ok(RegionMap { names, face_region })
    }

    /// Every triangle in one region.
    pub fn single(name: &str, num_faces: usize) -> RegionMap {
        RegionMap {
            names: vec![name.to_string()],
            face_region: vec![0; num_faces],
        }
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }
    pub fn face_region(&self) -> &[u16] {
        &self.face_region
    }
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
    /// Triangles of region `r`.
    pub fn faces(&self, r: usize) -> Vec<usize> {
        self.face_region
            .iter()
            .enumerate()
            .filter(|(_, &l)| l as usize == r)
            .map(|(f, _)| f)
            .collect()
    }

    /// Apply region specs to a mesh: a triangle joins the first spec all of
    /// whose rules hold for it (a spec with no rules takes every triangle
    /// still unassigned); triangles no spec takes get [`NO_REGION`].
    /// `source` names the model file in errors. Rule parameters are
    /// validated first; a region that selects no triangle is an error.
    pub fn from_rules(mesh: &Mesh, specs: &[RegionSpec], source: &str) -> Result<RegionMap> {
        if specs.len() >= NO_REGION as usize {
            return Err(Error::Model {
                file: source.to_string(),
                message: format!(
                    "{} regions given; expected fewer than {}",
                    specs.len(),
                    NO_REGION
                ),
            });
        }
        let needs_components = specs
            .iter()
            .flat_map(|s| &s.rules)
            .any(|r| matches!(r, RegionRule::Component { .. }));
        let components = if needs_components {
            Some(ranked_components(mesh))
        } else {
            None
        };
        let num_components = components.as_ref().map_or(0, |c| c.1);
        let mut compiled = Vec::with_capacity(specs.len());
        for (i, spec) in specs.iter().enumerate() {
            if spec.name.trim().is_empty() {
                return Err(Error::Model {
                    file: source.to_string(),
                    message: format!("region {i} has an empty name; expected a non-empty name"),
                });
            }
            if let Some(j) = specs[..i].iter().position(|s| s.name == spec.name) {
                return Err(Error::Model {
                    file: source.to_string(),
                    message: format!(
                        "region `{}` is defined twice (regions {j} and {i}); expected unique region names",
                        spec.name
                    ),
                });
            }
            let rules = spec
                .rules
                .iter()
                .enumerate()
                .map(|(k, r)| {
                    Test::compile(
                        r,
                        &format!("{source}: region `{}`, rule {k}", spec.name),
                        num_components,
                    )
                })
                .collect::<Result<Vec<_>>>()?;
            compiled.push(rules);
        }
        let comp_of = components.as_ref().map(|c| c.0.as_slice());
        let normals = mesh.face_normals();
        let face_region: Vec<u16> = (0..mesh.num_triangles())
            .map(|f| {
                let c = mesh.centroid(f);
                compiled
                    .iter()
                    .position(|rules| {
                        rules
                            .iter()
                            .all(|t| t.holds(&c, &normals[f], comp_of.map(|r| r[f])))
                    })
                    .map_or(NO_REGION, |r| r as u16)
            })
            .collect();
        let names: Vec<String> = specs.iter().map(|s| s.name.clone()).collect();
        for (i, n) in names.iter().enumerate() {
            if !face_region.iter().any(|&r| r as usize == i) {
                return Err(Error::mesh(
                    source,
                    format!("region `{n}`"),
                    format!(
                        "is empty: its rules select none of the {} triangles of {} (earlier regions take precedence); \
                         expected its rules to select at least one triangle",
                        mesh.num_triangles(),
                        mesh.name()
                    ),
                ));
            }
        }
        RegionMap::new(source, names, face_region)
    }
}

/// Edge-connected components of `mesh` ranked by area, largest first (ties
/// keep the order of each component's lowest triangle index, so the ranking
/// is deterministic). Returns the rank of each triangle and the number of
/// components.
pub fn ranked_components(mesh: &Mesh) -> (Vec<usize>, usize) {
    let nbrs = mesh.edge_neighbors();
    let areas = mesh.face_areas();
    let n = mesh.num_triangles();
    let mut comp = vec![usize::MAX; n];
    let mut comp_area: Vec<f64> = Vec::new();
    let mut stack = Vec::new();
    for seed in 0..n {
        if comp[seed] != usize::MAX {
            continue;
        }
        let id = comp_area.len();
        let mut area = 0.0;
        comp[seed] = id;
        stack.push(seed);
        while let Some(f) = stack.pop() {
            area += areas[f];
            for &g in &nbrs[f] {
                if g != crate::geometry::mesh::NONE && comp[g as usize] == usize::MAX {
                    comp[g as usize] = id;
                    stack.push(g as usize);
                }
            }
        }
        comp_area.push(area);
    }
    let mut order: Vec<usize> = (0..comp_area.len()).collect();
    // Stable sort: equal areas keep discovery order.
    order.sort_by(|&a, &b| comp_area[b].total_cmp(&comp_area[a]));
    let mut rank_of = vec![0; order.len()];
    for (rank, &c) in order.iter().enumerate() {
        rank_of[c] = rank;
    }
    (comp.iter().map(|&c| rank_of[c]).collect(), order.len())
}

/// A validated rule, ready to evaluate on a triangle.
enum Test {
    Range { axis: usize, min: f64, max: f64 },
    Box { min: Vec3, max: Vec3 },
    Component { rank: usize },
    Normal { direction: Vec3, min_cos: f64 },
}

impl Test {
    /// Validate `rule`; `ctx` names the model file, region and rule.
    fn compile(rule: &RegionRule, ctx: &str, num_components: usize) -> Result<Test> {
        let finite = |name: &str, v: f64, ctx: &str| -> Result<f64> {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Error::parameter(ctx, name, v, "a finite number"))
            }
        };
        match rule {
            RegionRule::Coordinate { axis, min, max } => {
                let ctx = format!("{ctx} (coordinate)");
                let lo = min.map(|v| finite("min", v, &ctx)).transpose()?;
                let hi = max.map(|v| finite("max", v, &ctx)).transpose()?;
                if let (Some(lo), Some(hi)) = (lo, hi) {
                    if lo > hi {
                        return Err(Error::parameter(
                            &ctx,
                            "min",
                            lo,
                            format!("min <= max (max = {hi})"),
                        ));
                    }
                }
                Ok(Test::Range {
                    axis: *axis as usize,
                    min: lo.unwrap_or(f64::NEG_INFINITY),
                    max: hi.unwrap_or(f64::INFINITY),
                })
            }
            RegionRule::Box { min, max } => {
                let ctx = format!("{ctx} (box)");
                for k in 0..3 {
                    finite(&format!("min[{k}]"), min[k], &ctx)?;
                    finite(&format!("max[{k}]"), max[k], &ctx)?;
                    if min[k] > max[k] {
                        return Err(Error::parameter(
                            &ctx,
                            format!("min[{k}]"),
                            min[k],
                            format!("min[{k}] <= max[{k}] (max[{k}] = {})", max[k]),
                        ));
                    }
                }
                Ok(Test::Box {
                    min: Vec3::from(*min),
                    max: Vec3::from(*max),
                })
            }
            RegionRule::Component { rank } => {
                if *rank >= num_components {
                    return Err(Error::parameter(
                        format!("{ctx} (component)"),
                        "rank",
                        rank,
                        format!("a rank below {num_components} (the mesh has {num_components} edge-connected components)"),
                    ));
                }
                Ok(Test::Component { rank: *rank })
            }
            RegionRule::Normal {
                direction,
                max_angle_deg,
            } => {
                let ctx = format!("{ctx} (normal)");
                for (k, d) in direction.iter().enumerate() {
                    finite(&format!("direction[{k}]"), *d, &ctx)?;
                }
                let d = Vec3::from(*direction);
                let len = d.norm();
                if len <= 0.0 || !len.is_finite() {
                    return Err(Error::parameter(
                        &ctx,
                        "direction",
                        format!("{direction:?}"),
                        "a non-zero vector",
                    ));
                }
                let a = finite("max_angle_deg", *max_angle_deg, &ctx)?;
                if !(0.0..=180.0).contains(&a) {
                    return Err(Error::parameter(
                        &ctx,
                        "max_angle_deg",
                        a,
                        "an angle in [0, 180] degrees",
                    ));
                }
                Ok(Test::Normal {
                    direction: d / len,
                    min_cos: a.to_radians().cos(),
                })
            }
        }
    }

    fn holds(&self, centroid: &Pt3, normal: &Vec3, component: Option<usize>) -> bool {
        match self {
            Test::Range { axis, min, max } => {
                let v = centroid[*axis];
                *min <= v && v <= *max
            }
            Test::Box { min, max } => {
                (0..3).all(|k| min[k] <= centroid[k] && centroid[k] <= max[k])
            }
            Test::Component { rank } => component == Some(*rank),
            Test::Normal { direction, min_cos } => normal.dot(direction) >= *min_cos,
        }
    }
}

/// Coordinate axis of the implant frame.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    X,
    Y,
    Z,
}

/// A named region and the rules (all must hold) that select its triangles.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RegionSpec {
    pub name: String,
    pub rules: Vec<RegionRule>,
}

/// One test on a triangle (evaluated on its centroid / normal).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(tag = "rule", rename_all = "snake_case", deny_unknown_fields)]
pub enum RegionRule {
    /// Centroid coordinate along `axis` within [min, max] (either may be absent).
    Coordinate {
        axis: Axis,
        min: Option<f64>,
        max: Option<f64>,
    },
    /// Centroid inside an axis-aligned box, metres.
    Box { min: [f64; 3], max: [f64; 3] },
    /// Triangle belongs to the `rank`-th largest (by area, 0 = largest)
    /// edge-connected component.
    Component { rank: usize },
    /// Face normal within `max_angle_deg` of `direction`.
    Normal {
        direction: [f64; 3],
        max_angle_deg: f64,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two separate unit squares in z = 0: one at x in [0, 1] (area 1), one
    /// at x in [2, 4] (area 2), both facing +Z.
    fn two_squares() -> Mesh {
        let v = vec![
            Pt3::new(0.0, 0.0, 0.0),
            Pt3::new(1.0, 0.0, 0.0),
            Pt3::new(1.0, 1.0, 0.0),
            Pt3::new(0.0, 1.0, 0.0),
            Pt3::new(2.0, 0.0, 0.0),
            Pt3::new(4.0, 0.0, 0.0),
            Pt3::new(4.0, 1.0, 0.0),
            Pt3::new(2.0, 1.0, 0.0),
        ];
        Mesh::new("sq", v, vec![[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]).unwrap()
    }

    fn spec(name: &str, rules: Vec<RegionRule>) -> RegionSpec {
        RegionSpec {
            name: name.into(),
            rules,
        }
    }

    #[test]
    fn first_matching_spec_wins_and_rest_is_unassigned() {
        let m = two_squares();
        let specs = [
            spec(
                "left",
                vec![RegionRule::Coordinate {
                    axis: Axis::X,
                    min: None,
                    max: Some(1.5),
                }],
            ),
            spec(
                "also_left",
                vec![RegionRule::Coordinate {
                    axis: Axis::X,
                    min: None,
                    max: Some(3.5),
                }],
            ),
        ];
        let r = RegionMap::from_rules(&m, &specs, "m.toml").unwrap();
        // Triangle 3's centroid is at x = 2.67 < 3.5, triangle 2's at 3.33.
        assert_eq!(r.face_region(), &[0, 0, 1, 1]);
        let specs = [spec(
            "left",
            vec![RegionRule::Box {
                min: [-1.0; 3],
                max: [1.5, 2.0, 1.0],
            }],
        )];
        let r = RegionMap::from_rules(&m, &specs, "m.toml").unwrap();
        assert_eq!(r.face_region(), &[0, 0, NO_REGION, NO_REGION]);
    }

    #[test]
    fn components_rank_by_area() {
        let m = two_squares();
        let specs = [
            spec("big", vec![RegionRule::Component { rank: 0 }]),
            spec("small", vec![RegionRule::Component { rank: 1 }]),
        ];
        let r = RegionMap::from_rules(&m, &specs, "m.toml").unwrap();
        assert_eq!(r.face_region(), &[1, 1, 0, 0]);
        let e = RegionMap::from_rules(
            &m,
            &[spec("x", vec![RegionRule::Component { rank: 2 }])],
            "m.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("m.toml") && e.contains("region `x`") && e.contains("rank"),
            "{e}"
        );
    }

    #[test]
    fn normal_rule_normalises_direction() {
        let m = two_squares();
        let up = [spec(
            "up",
            vec![RegionRule::Normal {
                direction: [0.0, 0.0, 5.0],
                max_angle_deg: 1.0,
            }],
        )];
        assert_eq!(
            RegionMap::from_rules(&m, &up, "m").unwrap().faces(0).len(),
            4
        );
        let side = [spec(
            "side",
            vec![RegionRule::Normal {
                direction: [1.0, 0.0, 0.0],
                max_angle_deg: 89.0,
            }],
        )];
        let e = RegionMap::from_rules(&m, &side, "m.toml")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("m.toml") && e.contains("region `side`") && e.contains("empty"),
            "{e}"
        );
    }

    #[test]
    fn bad_parameters_name_region_and_rule() {
        let m = two_squares();
        let cases = [
            (
                RegionRule::Coordinate {
                    axis: Axis::Y,
                    min: Some(1.0),
                    max: Some(0.0),
                },
                "min <= max",
            ),
            (
                RegionRule::Coordinate {
                    axis: Axis::Y,
                    min: Some(f64::NAN),
                    max: None,
                },
                "finite",
            ),
            (
                RegionRule::Box {
                    min: [0.0, 2.0, 0.0],
                    max: [1.0; 3],
                },
                "min[1] <= max[1]",
            ),
            (
                RegionRule::Normal {
                    direction: [0.0; 3],
                    max_angle_deg: 10.0,
                },
                "non-zero",
            ),
            (
                RegionRule::Normal {
                    direction: [0.0, 0.0, 1.0],
                    max_angle_deg: f64::INFINITY,
                },
                "finite",
            ),
        ];
        for (rule, want) in cases {
            let e = RegionMap::from_rules(&m, &[spec("r", vec![rule])], "m.toml")
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("m.toml: region `r`, rule 0") && e.contains(want),
                "{e}"
            );
        }
    }
}
