//! Ligaments: bundles of elastic line elements between an insertion point on
//! body A (the femoral component) and one on body B (the tibial insert), and
//! the loader of the ligament data files (`models/ligaments/*.toml`).
//!
//! Each element j runs from `a_j` (body-A frame) to `b_j` (body-B frame),
//! lengths in metres. Its length is `l = |X_B b - X_A a|` for the body poses
//! `X_A`, `X_B`, its strain `e = (l - l0) / l0` with the slack length `l0`.
//! Force laws (tension `f >= 0`, zero when `l <= l0`), chosen per element:
//!
//! - quadratic (MODEL_SPEC 3.2): `f = k (l - l0)^2`, `k` in N/m^2;
//!   energy `E = k (l - l0)^3 / 3`.
//! - Blankevoort (Blankevoort & Huiskes 1991, J Biomech Eng 113:263): with
//!   the transition strain `e_t` (= 2 eps_l in the paper) and `k` in N per
//!   unit strain, `f = k e^2 / (2 e_t)` for `0 < e <= e_t` and
//!   `f = k (e - e_t / 2)` for `e > e_t`; value and slope are continuous at
//!   `e_t`. Energy `E = l0 k e^3 / (6 e_t)` in the toe region, then
//!   `E = l0 k (e_t^2 / 6 + (e^2 - e_t^2) / 2 - e_t (e - e_t) / 2)`.
//!   Optional damping `c` (N s/m) adds `c dl/dt` while the element is
//!   stretched; the total is clamped at zero (a ligament cannot push).
//! - linear (tendons and webbing of the knee rig): `f = k (l - l0)`, `k` in
//!   N/m; energy `E = k (l - l0)^2 / 2`.
//!
//! In every law `f = dE/dl` (elastic part). The force on body A is
//! `f u` at the world insertion point, with `u` the unit vector from A's
//! insertion to B's; body B gets `-f u`. So the force on each body is minus
//! the gradient of `E` with respect to its insertion point.
//!
//! The slack length is given directly, or as the element's length in a
//! reference pose (30 deg flexion for the normal PCL), times an optional
//! factor (tight PCL: AL 0.90, PM 0.95). Docs: docs/ligaments.md.

use std::path::Path;

use serde::Deserialize;

use crate::error::{require_non_negative, require_positive, Error, Result};
use crate::math::{Pose, Pt3, Vec3, Velocity, Wrench};

/// Force law of one element.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ForceLaw {
    /// `f = k (l - l0)^2`; `stiffness` k in N/m^2.
    Quadratic { stiffness: f64 },
    /// Blankevoort 1991; `stiffness` k in N (per unit strain),
    /// `transition_strain` e_t (end of the toe region), `damping` c in N s/m.
    Blankevoort {
        stiffness: f64,
        transition_strain: f64,
        damping: f64,
    },
    /// `f = k (l - l0)`; `stiffness` k in N/m (tendons and webbing of the
    /// knee rig, docs/rig.md). Energy `E = k (l - l0)^2 / 2`.
    Linear { stiffness: f64 },
}

impl ForceLaw {
    /// Check the parameters; `ctx` names the element in errors.
    pub fn validate(&self, ctx: &str) -> Result<()> {
        match *self {
            ForceLaw::Quadratic { stiffness } | ForceLaw::Linear { stiffness } => {
                require_positive(ctx, "stiffness", stiffness)?;
            }
            ForceLaw::Blankevoort {
                stiffness,
                transition_strain,
                damping,
            } => {
                require_positive(ctx, "stiffness", stiffness)?;
                require_positive(ctx, "transition_strain", transition_strain)?;
                require_non_negative(ctx, "damping", damping)?;
            }
        }
        Ok(())
    }

    /// Elastic tension (N) at length `l` for slack length `l0` (m).
    pub fn elastic_tension(&self, l: f64, l0: f64) -> f64 {
        let d = l - l0;
        if d <= 0.0 {
            return 0.0;
        }
        match *self {
            ForceLaw::Quadratic { stiffness } => stiffness * d * d,
            ForceLaw::Linear { stiffness } => stiffness * d,
            ForceLaw::Blankevoort {
                stiffness,
                transition_strain: et,
                ..
            } => {
                let e = d / l0;
                if e <= et {
                    stiffness * e * e / (2.0 * et)
                } else {
                    stiffness * (e - 0.5 * et)
                }
            }
        }
    }

    /// Tension (N) including damping, for the lengthening rate `rate` (m/s);
    /// never negative, zero at or below slack.
    pub fn tension(&self, l: f64, l0: f64, rate: f64) -> f64 {
        let f = self.elastic_tension(l, l0);
        if l <= l0 {
            return 0.0;
        }
        match *self {
            ForceLaw::Quadratic { .. } | ForceLaw::Linear { .. } => f,
            ForceLaw::Blankevoort { damping, .. } => (f + damping * rate).max(0.0),
        }
    }

    /// Stiffness `df/dl` (N/m) of the elastic tension.
    pub fn stiffness(&self, l: f64, l0: f64) -> f64 {
        let d = l - l0;
        if d <= 0.0 {
            return 0.0;
        }
        match *self {
            ForceLaw::Quadratic { stiffness } => 2.0 * stiffness * d,
            ForceLaw::Linear { stiffness } => stiffness,
            ForceLaw::Blankevoort {
                stiffness,
                transition_strain: et,
                ..
            } => {
                let e = d / l0;
                if e <= et {
                    stiffness * e / (et * l0)
                } else {
                    stiffness / l0
                }
            }
        }
    }

    /// Stored elastic energy (J); `dE/dl` is the elastic tension.
    pub fn energy(&self, l: f64, l0: f64) -> f64 {
        let d = l - l0;
        if d <= 0.0 {
            return 0.0;
        }
        match *self {
            ForceLaw::Quadratic { stiffness } => stiffness * d * d * d / 3.0,
            ForceLaw::Linear { stiffness } => 0.5 * stiffness * d * d,
            ForceLaw::Blankevoort {
                stiffness: k,
                transition_strain: et,
                ..
            } => {
                let e = d / l0;
                if e <= et {
                    l0 * k * e * e * e / (6.0 * et)
                } else {
                    l0 * k * (et * et / 6.0 + 0.5 * (e * e - et * et) - 0.5 * et * (e - et))
                }
            }
        }
    }

    /// This law with its stiffness multiplied by `s` (sensitivity runs).
    pub fn scaled(&self, s: f64) -> ForceLaw {
        match *self {
            ForceLaw::Quadratic { stiffness } => ForceLaw::Quadratic {
                stiffness: stiffness * s,
            },
            ForceLaw::Linear { stiffness } => ForceLaw::Linear {
                stiffness: stiffness * s,
            },
            ForceLaw::Blankevoort {
                stiffness,
                transition_strain,
                damping,
            } => ForceLaw::Blankevoort {
                stiffness: stiffness * s,
                transition_strain,
                damping,
            },
        }
    }
}

/// Pose of a body rotated by `angle` (rad) about the axis through `point`
/// with direction `dir` (both in the parent frame): `x -> R (x - p) + p`.
/// With the femoral flexion axis this is the femur at a flexion angle.
pub fn pose_about_axis(point: &Pt3, dir: &Vec3, angle: f64) -> Pose {
    let axis = nalgebra::Unit::new_normalize(*dir);
    let r = nalgebra::UnitQuaternion::from_axis_angle(&axis, angle);
    let t = point.coords - r * point.coords;
    Pose::from_parts(nalgebra::Translation3::from(t), r)
}

/// One elastic element.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    /// e.g. "AL-1".
    pub name: String,
    /// Bundle the element belongs to (e.g. "AL", "PM").
    pub bundle: String,
    /// Insertion on body A, in A's frame (m).
    pub a: Pt3,
    /// Insertion on body B, in B's frame (m).
    pub b: Pt3,
    pub law: ForceLaw,
    /// Slack length l0 (m).
    pub slack: f64,
    /// Released (cut): carries no force.
    pub released: bool,
}

/// State of one element at given poses.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ElementState {
    /// Length (m).
    pub length: f64,
    /// Strain (l - l0) / l0.
    pub strain: f64,
    /// Lengthening rate (m/s).
    pub rate: f64,
    /// Tension (N), >= 0.
    pub tension: f64,
    /// Stiffness df/dl (N/m).
    pub stiffness: f64,
    /// World insertion points on A and B.
    pub point_a: Pt3,
    pub point_b: Pt3,
    /// Force on body A (N, world), applied at `point_a`; body B gets minus it.
    pub force_a: Vec3,
}

impl ElementState {
    /// Force on body B (N, world), applied at `point_b`.
    pub fn force_b(&self) -> Vec3 {
        -self.force_a
    }
}

impl Element {
    /// An element with a given slack length; checks every parameter.
    pub fn new(
        name: &str,
        bundle: &str,
        a: Pt3,
        b: Pt3,
        law: ForceLaw,
        slack: f64,
    ) -> Result<Element> {
        let ctx = format!("ligament element `{name}`");
        if a.coords
            .iter()
            .chain(b.coords.iter())
            .any(|x| !x.is_finite())
        {
            return Err(Error::parameter(
                &ctx,
                "insertion",
                format!("{a:?} / {b:?}"),
                "finite coordinates",
            ));
        }
        law.validate(&ctx)?;
        require_positive(&ctx, "slack_length", slack)?;
        Ok(Element {
            name: name.to_string(),
            bundle: bundle.to_string(),
            a,
            b,
            law,
            slack,
            released: false,
        })
    }

    /// An element whose slack length is `factor` times its length with body
    /// A at `pose_a` and body B at `pose_b` (the reference pose).
    #[allow(clippy::too_many_arguments)]
    pub fn with_reference_slack(
        name: &str,
        bundle: &str,
        a: Pt3,
        b: Pt3,
        law: ForceLaw,
        pose_a: &Pose,
        pose_b: &Pose,
        factor: f64,
    ) -> Result<Element> {
        let ctx = format!("ligament element `{name}`");
        require_positive(&ctx, "slack_factor", factor)?;
        let l = (pose_b * b - pose_a * a).norm();
        if !(l.is_finite() && l > 0.0) {
            return Err(Error::parameter(
                &ctx,
                "length in the reference pose",
                l,
                "a finite length > 0 (the insertions coincide)",
            ));
        }
        Element::new(name, bundle, a, b, law, l * factor)
    }

    /// Length (m) at the given poses.
    pub fn calc_length(&self, pose_a: &Pose, pose_b: &Pose) -> f64 {
        (pose_b * self.b - pose_a * self.a).norm()
    }

    /// Strain (l - l0) / l0 at the given poses.
    pub fn calc_strain(&self, pose_a: &Pose, pose_b: &Pose) -> f64 {
        (self.calc_length(pose_a, pose_b) - self.slack) / self.slack
    }

    /// Elastic tension (N) at the given poses (zero when released).
    pub fn calc_tension(&self, pose_a: &Pose, pose_b: &Pose) -> f64 {
        if self.released {
            return 0.0;
        }
        self.law
            .elastic_tension(self.calc_length(pose_a, pose_b), self.slack)
    }

    /// Stored energy (J) at the given poses (zero when released).
    pub fn calc_energy(&self, pose_a: &Pose, pose_b: &Pose) -> f64 {
        if self.released {
            return 0.0;
        }
        self.law
            .energy(self.calc_length(pose_a, pose_b), self.slack)
    }

    /// Full state: length, strain, rate, tension (with damping), stiffness
    /// and the force vector, for body poses and world-frame velocities.
    pub fn calc_state(
        &self,
        pose_a: &Pose,
        pose_b: &Pose,
        vel_a: &Velocity,
        vel_b: &Velocity,
    ) -> ElementState {
        let pa = pose_a * self.a;
        let pb = pose_b * self.b;
        let d = pb - pa;
        let length = d.norm();
        let u = if length > 0.0 {
            d / length
        } else {
            Vec3::zeros()
        };
        let oa = Pt3::from(pose_a.translation.vector);
        let ob = Pt3::from(pose_b.translation.vector);
        let rate = u.dot(&(vel_b.at(&ob, &pb) - vel_a.at(&oa, &pa)));
        let (tension, stiffness) = if self.released {
            (0.0, 0.0)
        } else {
            (
                self.law.tension(length, self.slack, rate),
                self.law.stiffness(length, self.slack),
            )
        };
        ElementState {
            length,
            strain: (length - self.slack) / self.slack,
            rate,
            tension,
            stiffness,
            point_a: pa,
            point_b: pb,
            force_a: tension * u,
        }
    }
}

/// A ligament: named elements between body A and body B.
#[derive(Clone, Debug, PartialEq)]
pub struct Ligament {
    pub name: String,
    pub elements: Vec<Element>,
    /// Cumulative release steps: `release_steps[n - 1]` lists the elements
    /// cut by release n.
    pub release_steps: Vec<Vec<String>>,
}

/// State of a whole ligament.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LigamentState {
    /// Per element, in the ligament's order.
    pub elements: Vec<ElementState>,
    /// Resultant on body A: force and moment about A's origin (world frame).
    pub wrench_a: Wrench,
    /// Resultant on body B: force and moment about B's origin (world frame).
    pub wrench_b: Wrench,
}

impl Ligament {
    /// Index of an element by name.
    pub fn find_element(&self, name: &str) -> Option<usize> {
        self.elements.iter().position(|e| e.name == name)
    }

    /// Names of the bundles, in order of first appearance.
    pub fn bundles(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for e in &self.elements {
            if !v.contains(&e.bundle) {
                v.push(e.bundle.clone());
            }
        }
        v
    }

    /// This ligament with the named elements released (no force); an
    /// unknown name is an error that lists the known ones.
    pub fn released(&self, names: &[&str]) -> Result<Ligament> {
        let mut out = self.clone();
        for n in names {
            match out.find_element(n) {
                Some(i) => out.elements[i].released = true,
                None => {
                    let known: Vec<&str> = self.elements.iter().map(|e| e.name.as_str()).collect();
                    return Err(Error::parameter(
                        format!("ligament `{}`: release", self.name),
                        "element",
                        n,
                        format!("one of {known:?}"),
                    ));
                }
            }
        }
        Ok(out)
    }

    /// This ligament after surgical release `n` (0 = intact; n cuts the
    /// elements of the data file's n-th release step).
    pub fn release(&self, n: usize) -> Result<Ligament> {
        if n == 0 {
            return Ok(self.clone());
        }
        let Some(step) = self.release_steps.get(n - 1) else {
            return Err(Error::parameter(
                format!("ligament `{}`", self.name),
                "release",
                n,
                format!("0..={}", self.release_steps.len()),
            ));
        };
        let names: Vec<&str> = step.iter().map(String::as_str).collect();
        self.released(&names)
    }

    /// Total stored energy (J).
    pub fn calc_energy(&self, pose_a: &Pose, pose_b: &Pose) -> f64 {
        self.elements
            .iter()
            .map(|e| e.calc_energy(pose_a, pose_b))
            .sum()
    }

    /// Every element's state and the resultant wrenches on both bodies.
    pub fn calc_state(
        &self,
        pose_a: &Pose,
        pose_b: &Pose,
        vel_a: &Velocity,
        vel_b: &Velocity,
    ) -> LigamentState {
        let oa = Pt3::from(pose_a.translation.vector);
        let ob = Pt3::from(pose_b.translation.vector);
        let mut st = LigamentState::default();
        for e in &self.elements {
            let s = e.calc_state(pose_a, pose_b, vel_a, vel_b);
            st.wrench_a.force += s.force_a;
            st.wrench_a.moment += (s.point_a - oa).cross(&s.force_a);
            st.wrench_b.force += s.force_b();
            st.wrench_b.moment += (s.point_b - ob).cross(&s.force_b());
            st.elements.push(s);
        }
        st
    }

    /// Sum of the element tensions of `bundle` (all elements for `None`).
    pub fn bundle_tension(&self, state: &LigamentState, bundle: Option<&str>) -> f64 {
        self.elements
            .iter()
            .zip(&state.elements)
            .filter(|(e, _)| bundle.is_none_or(|b| e.bundle == b))
            .map(|(_, s)| s.tension)
            .sum()
    }

    /// Resultant force vector on body A of `bundle` (all for `None`).
    pub fn bundle_force_a(&self, state: &LigamentState, bundle: Option<&str>) -> Vec3 {
        self.elements
            .iter()
            .zip(&state.elements)
            .filter(|(e, _)| bundle.is_none_or(|b| e.bundle == b))
            .map(|(_, s)| s.force_a)
            .sum()
    }
}

// ---------------------------------------------------------------------------
// Data files

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
enum LawTag {
    Quadratic,
    Blankevoort,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ElementSpec {
    name: String,
    bundle: String,
    /// Insertion on body A (femoral component frame), m.
    femur: [f64; 3],
    /// Insertion on body B (tibial insert frame), m.
    tibia: [f64; 3],
    law: LawTag,
    stiffness: f64,
    #[serde(default)]
    transition_strain: Option<f64>,
    #[serde(default)]
    damping: Option<f64>,
    /// Tabulated slack lengths (m).
    slack_normal: f64,
    slack_tight: f64,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LigamentFile {
    #[serde(default)]
    name: String,
    #[serde(default)]
    description: String,
    reference_flexion_deg: f64,
    /// Slack factor per bundle for the tight condition.
    tight_factor: std::collections::BTreeMap<String, f64>,
    /// Release order of elements and the cumulative counts per release.
    release_order: Vec<String>,
    release_counts: Vec<usize>,
    /// Correction of the source's femoral frame, applied to every femoral
    /// insertion (docs/ligaments.md, "Frame convention").
    #[serde(default)]
    femur_frame: Option<FemurFrameSpec>,
    element: Vec<ElementSpec>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FemurFrameSpec {
    #[serde(default)]
    mirror_z: bool,
    #[serde(default)]
    offset: [f64; 3],
}

/// How the femoral insertions of a data file map into the femoral-component
/// frame: `p = (x, y, z mirrored when mirror_z) + offset` (m).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FemurFrame {
    pub mirror_z: bool,
    pub offset: Vec3,
}

impl FemurFrame {
    pub fn apply(&self, p: &Pt3) -> Pt3 {
        let z = if self.mirror_z { -p.z } else { p.z };
        Pt3::new(p.x, p.y, z) + self.offset
    }
}

/// The file's correction of its femoral insertions (none when absent).
fn femur_frame(spec: Option<&FemurFrameSpec>, file: &str) -> Result<FemurFrame> {
    match spec {
        None => Ok(FemurFrame::default()),
        Some(f) => {
            if f.offset.iter().any(|x| !x.is_finite()) {
                return Err(Error::parameter(
                    format!("{file}: femur_frame"),
                    "offset",
                    format!("{:?}", f.offset),
                    "finite offsets in metres",
                ));
            }
            Ok(FemurFrame {
                mirror_z: f.mirror_z,
                offset: Vec3::from(f.offset),
            })
        }
    }
}

/// Element `i` of the file, checked; `earlier` are the elements before it
/// (its name must differ from theirs).
fn element_data(
    i: usize,
    e: &ElementSpec,
    earlier: &[ElementSpec],
    femur_frame: &FemurFrame,
    file: &str,
) -> Result<ElementData> {
    let ctx = format!("{file}: element {} `{}`", i + 1, e.name);
    if earlier.iter().any(|o| o.name == e.name) {
        return Err(Error::parameter(
            &ctx,
            "name",
            &e.name,
            "a unique element name",
        ));
    }
    let law = element_law(e, &ctx)?;
    law.validate(&ctx)?;
    require_positive(&ctx, "slack_normal", e.slack_normal)?;
    require_positive(&ctx, "slack_tight", e.slack_tight)?;
    let femur = Pt3::from(e.femur);
    let tibia = Pt3::from(e.tibia);
    if femur
        .coords
        .iter()
        .chain(tibia.coords.iter())
        .any(|x| !x.is_finite())
    {
        return Err(Error::parameter(
            &ctx,
            "femur/tibia",
            "non-finite",
            "finite coordinates",
        ));
    }
    Ok(ElementData {
        name: e.name.clone(),
        bundle: e.bundle.clone(),
        femur: femur_frame.apply(&femur),
        femur_source: femur,
        tibia,
        law,
        slack_normal: e.slack_normal,
        slack_tight: e.slack_tight,
    })
}

/// The force law of element `e`: its parameters must match the law.
fn element_law(e: &ElementSpec, ctx: &str) -> Result<ForceLaw> {
    match e.law {
        LawTag::Quadratic => {
            if e.transition_strain.is_some() || e.damping.is_some() {
                return Err(Error::parameter(
                    ctx,
                    "transition_strain/damping",
                    "given",
                    "no toe or damping parameters for the quadratic law",
                ));
            }
            Ok(ForceLaw::Quadratic {
                stiffness: e.stiffness,
            })
        }
        LawTag::Blankevoort => Ok(ForceLaw::Blankevoort {
            stiffness: e.stiffness,
            transition_strain: e.transition_strain.ok_or_else(|| {
                Error::parameter(ctx, "transition_strain", "missing", "a strain > 0")
            })?,
            damping: e.damping.unwrap_or(0.0),
        }),
    }
}

/// The tight slack factor of each bundle, checked; every element's bundle
/// must have one.
fn tight_factors(
    spec: &std::collections::BTreeMap<String, f64>,
    elements: &[ElementData],
    file: &str,
) -> Result<Vec<(String, f64)>> {
    let mut tight_factor = Vec::new();
    for (b, f) in spec {
        require_positive(&format!("{file}: tight_factor"), b, *f)?;
        tight_factor.push((b.clone(), *f));
    }
    for e in elements {
        if !tight_factor.iter().any(|(b, _)| *b == e.bundle) {
            return Err(Error::parameter(
                format!("{file}: element `{}`", e.name),
                "bundle",
                &e.bundle,
                "a bundle listed in tight_factor",
            ));
        }
    }
    Ok(tight_factor)
}

/// The cumulative release steps: the first `release_counts[k]` elements of
/// `release_order`, each a known element and the counts increasing.
fn release_steps(
    release_order: &[String],
    release_counts: &[usize],
    elements: &[ElementData],
    file: &str,
) -> Result<Vec<Vec<String>>> {
    for n in release_order {
        if !elements.iter().any(|e| e.name == *n) {
            let known: Vec<&str> = elements.iter().map(|e| e.name.as_str()).collect();
            return Err(Error::parameter(
                format!("{file}: release_order"),
                "element",
                n,
                format!("one of {known:?}"),
            ));
        }
    }
    let mut release_steps = Vec::new();
    let mut prev = 0;
    for &c in release_counts {
        if c <= prev || c > release_order.len() {
            return Err(Error::parameter(
                format!("{file}: release_counts"),
                "count",
                c,
                format!(
                    "increasing counts up to {} (the length of release_order)",
                    release_order.len()
                ),
            ));
        }
        release_steps.push(release_order[..c].to_vec());
        prev = c;
    }
    Ok(release_steps)
}

/// One element as read from a data file, before a slack length is chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementData {
    pub name: String,
    pub bundle: String,
    /// Femoral insertion in the femoral-component frame (after the file's
    /// `femur_frame` correction).
    pub femur: Pt3,
    /// As written in the file (before the correction).
    pub femur_source: Pt3,
    pub tibia: Pt3,
    pub law: ForceLaw,
    /// Tabulated normal and tight slack lengths (m).
    pub slack_normal: f64,
    pub slack_tight: f64,
}

/// How the slack lengths of a ligament are set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Slack {
    /// The tabulated normal slack lengths.
    TableNormal,
    /// The tabulated tight slack lengths.
    TableTight,
    /// Length in the given reference pose (femur, tibia) times a factor per
    /// element: 1 for the normal PCL, the file's `tight_factor` when `tight`.
    Reference {
        femur: Pose,
        tibia: Pose,
        tight: bool,
    },
}

/// A ligament data file (e.g. `models/ligaments/pcl.toml`).
#[derive(Clone, Debug, PartialEq)]
pub struct LigamentData {
    pub name: String,
    pub description: String,
    pub source: std::path::PathBuf,
    /// Flexion angle (deg) of the reference pose of the normal slack lengths.
    pub reference_flexion_deg: f64,
    /// Slack factor per bundle for the tight condition.
    pub tight_factor: Vec<(String, f64)>,
    /// The correction applied to the file's femoral insertions.
    pub femur_frame: FemurFrame,
    pub elements: Vec<ElementData>,
    /// Cumulative release steps (element names).
    pub release_steps: Vec<Vec<String>>,
}

impl LigamentData {
    /// Read a data file.
    pub fn load(path: &Path) -> Result<LigamentData> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        LigamentData::from_toml(&text, path)
    }

    /// The built-in PCL (`models/ligaments/pcl.toml`).
    pub fn load_pcl() -> Result<LigamentData> {
        LigamentData::load(&crate::implants::models_dir().join("ligaments/pcl.toml"))
    }

    /// Parse and check TOML text; `path` names the file in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<LigamentData> {
        let file = path.display().to_string();
        let spec: LigamentFile = toml::from_str(text).map_err(|e| Error::Model {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let name = if spec.name.is_empty() {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        } else {
            spec.name
        };
        if spec.element.is_empty() {
            return Err(Error::parameter(
                &file,
                "element",
                0,
                "at least one [[element]]",
            ));
        }
        let femur_frame = femur_frame(spec.femur_frame.as_ref(), &file)?;
        let mut elements = Vec::with_capacity(spec.element.len());
        for (i, e) in spec.element.iter().enumerate() {
            elements.push(element_data(i, e, &spec.element[..i], &femur_frame, &file)?);
        }
        let tight_factor = tight_factors(&spec.tight_factor, &elements, &file)?;
        let release_steps =
            release_steps(&spec.release_order, &spec.release_counts, &elements, &file)?;
        if !spec.reference_flexion_deg.is_finite() {
            return Err(Error::parameter(
                &file,
                "reference_flexion_deg",
                spec.reference_flexion_deg,
                "a finite angle",
            ));
        }
        Ok(LigamentData {
            name,
            description: spec.description,
            source: path.to_path_buf(),
            reference_flexion_deg: spec.reference_flexion_deg,
            tight_factor,
            femur_frame,
            elements,
            release_steps,
        })
    }

    /// Slack factor of a bundle in the tight condition.
    pub fn tight_factor(&self, bundle: &str) -> f64 {
        self.tight_factor
            .iter()
            .find(|(b, _)| b == bundle)
            .map(|(_, f)| *f)
            .unwrap_or(1.0)
    }

    /// Build the ligament (body A = femoral component, body B = tibial
    /// insert) with the chosen slack lengths.
    pub fn build(&self, slack: &Slack) -> Result<Ligament> {
        let file = self.source.display().to_string();
        let mut elements = Vec::with_capacity(self.elements.len());
        for e in &self.elements {
            let el = match slack {
                Slack::TableNormal => {
                    Element::new(&e.name, &e.bundle, e.femur, e.tibia, e.law, e.slack_normal)
                }
                Slack::TableTight => {
                    Element::new(&e.name, &e.bundle, e.femur, e.tibia, e.law, e.slack_tight)
                }
                Slack::Reference {
                    femur,
                    tibia,
                    tight,
                } => {
                    let factor = if *tight {
                        self.tight_factor(&e.bundle)
                    } else {
                        1.0
                    };
                    Element::with_reference_slack(
                        &e.name, &e.bundle, e.femur, e.tibia, e.law, femur, tibia, factor,
                    )
                }
            }
            .map_err(|err| err.context(&file))?;
            elements.push(el);
        }
        Ok(Ligament {
            name: self.name.clone(),
            elements,
            release_steps: self.release_steps.clone(),
        })
    }
}
