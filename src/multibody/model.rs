//! The compiled multibody tree (`MultibodyModel`) and its builder.
//!
//! Every joint is expanded into a chain of *links*, one per coordinate, each a
//! one-degree-of-freedom prismatic or revolute motion about a fixed axis of
//! the previous link frame (a fixed joint is one link with no coordinate). The
//! child body rides on the last link of its joint. This gives:
//!
//! - slider: translation `q` along `axis` of the joint frame;
//! - pin: rotation `q` about `axis`;
//! - universal: rotation `q1` about `axis1`, then `q2` about `axis2` of the
//!   frame already rotated by `q1` (the two axes must be perpendicular);
//! - ball: three successive rotations (intrinsic Cardan angles) about three
//!   mutually perpendicular axes, by default the joint frame's x, then the new
//!   y, then the new z (singular when the second angle is +-90 deg);
//! - fixed: no coordinate.
//!
//! A joint's pose chain is `X_parent_body * parent_frame * motion(q) *
//! child_frame^-1 = X_child_body`, so with `q = 0` the child frame coincides
//! with the parent frame.

use std::sync::Arc;

use nalgebra::{Matrix3, Unit};

use crate::error::{Error, Result};
use crate::math::{Pose, Vec3};

/// Handle of a body (ground is not a body).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct BodyId(pub u32);

/// Handle of a generalised coordinate (index into `q`, `u`, `qdd`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct CoordId(pub u32);

/// Handle of a joint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct JointId(pub u32);

impl BodyId {
    pub fn index(self) -> usize {
        self.0 as usize
    }
}
impl CoordId {
    pub fn index(self) -> usize {
        self.0 as usize
    }
}
impl JointId {
    pub fn index(self) -> usize {
        self.0 as usize
    }
}

/// Name of the fixed world body that roots the tree.
pub const GROUND: &str = "ground";

/// Joint types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointKind {
    Slider,
    Pin,
    Universal,
    Ball,
    Fixed,
}

impl JointKind {
    /// Number of coordinates the joint adds.
    pub fn dof(self) -> usize {
        match self {
            JointKind::Slider | JointKind::Pin => 1,
            JointKind::Universal => 2,
            JointKind::Ball => 3,
            JointKind::Fixed => 0,
        }
    }
    fn is_rotational(self) -> bool {
        !matches!(self, JointKind::Slider)
    }
    pub fn name(self) -> &'static str {
        match self {
            JointKind::Slider => "slider",
            JointKind::Pin => "pin",
            JointKind::Universal => "universal",
            JointKind::Ball => "ball",
            JointKind::Fixed => "fixed",
        }
    }
}

/// Value, velocity and acceleration of a prescribed coordinate at one time.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Motion {
    pub q: f64,
    pub u: f64,
    pub qdd: f64,
}

/// A prescribed motion: a function of time (s) returning value, velocity and
/// acceleration (m, m/s, m/s^2 or rad, rad/s, rad/s^2).
pub type MotionFn = Arc<dyn Fn(f64) -> Motion + Send + Sync>;

/// How the solvers treat one coordinate.
#[derive(Clone)]
pub enum CoordMode {
    /// Free: moves under the loads, no applied generalised force of its own.
    Free,
    /// Held at a value (u = qdd = 0); its reaction is reported.
    Locked(f64),
    /// Follows a function of time; the generalised force needed is reported.
    Prescribed(MotionFn),
    /// Free, with this applied generalised force (N or N m) added to `tau`.
    LoadDriven(f64),
}

impl CoordMode {
    /// Locked or prescribed: the coordinate's motion is known.
    pub fn is_constrained(&self) -> bool {
        matches!(self, CoordMode::Locked(_) | CoordMode::Prescribed(_))
    }
}

impl std::fmt::Debug for CoordMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CoordMode::Free => write!(f, "Free"),
            CoordMode::Locked(v) => write!(f, "Locked({v})"),
            CoordMode::Prescribed(_) => write!(f, "Prescribed(..)"),
            CoordMode::LoadDriven(v) => write!(f, "LoadDriven({v})"),
        }
    }
}

/// One mode per coordinate, indexed by `CoordId`.
#[derive(Clone, Debug)]
pub struct CoordModes(pub Vec<CoordMode>);

impl CoordModes {
    /// Every coordinate free.
    pub fn all_free(model: &MultibodyModel) -> CoordModes {
        CoordModes(vec![CoordMode::Free; model.n_coords()])
    }
    pub fn get(&self, c: CoordId) -> &CoordMode {
        &self.0[c.index()]
    }
    pub fn set(&mut self, c: CoordId, mode: CoordMode) {
        self.0[c.index()] = mode;
    }
    pub fn len(&self) -> usize {
        self.0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// A body's mass properties, in its own frame.
#[derive(Clone, Debug)]
pub struct BodySpec {
    pub name: String,
    /// kg, > 0.
    pub mass: f64,
    /// Centre of mass in the body frame (m).
    pub com: Vec3,
    /// Inertia about the centre of mass, body axes (kg m^2), symmetric
    /// positive definite.
    pub inertia: Matrix3<f64>,
}

/// One coordinate of a joint.
#[derive(Clone, Debug)]
pub struct CoordSpec {
    pub name: String,
    /// Unit axis in the joint frame (after the previous coordinates of the
    /// same joint). Ignored for nothing: every coordinate needs one.
    pub axis: Vec3,
    /// Linear damping: N s/m (slider) or N m s/rad (rotations), >= 0.
    pub damping: f64,
    /// Linear spring: N/m or N m/rad, >= 0 (0 = none).
    pub stiffness: f64,
    /// Spring rest value (m or rad).
    pub rest: f64,
    /// Initial value in `MultibodyData::new` (m or rad).
    pub initial: f64,
    /// Default mode is `Locked(initial)` instead of `Free`.
    pub locked: bool,
}

impl CoordSpec {
    /// A free coordinate with no damping or spring.
    pub fn new(name: impl Into<String>, axis: Vec3) -> CoordSpec {
        CoordSpec {
            name: name.into(),
            axis,
            damping: 0.0,
            stiffness: 0.0,
            rest: 0.0,
            initial: 0.0,
            locked: false,
        }
    }
    pub fn damping(mut self, c: f64) -> Self {
        self.damping = c;
        self
    }
    pub fn spring(mut self, k: f64, rest: f64) -> Self {
        self.stiffness = k;
        self.rest = rest;
        self
    }
    pub fn initial(mut self, q: f64) -> Self {
        self.initial = q;
        self
    }
    pub fn locked(mut self, locked: bool) -> Self {
        self.locked = locked;
        self
    }
}

/// A joint between a parent body (or ground) and a child body.
#[derive(Clone, Debug)]
pub struct JointSpec {
    pub name: String,
    pub kind: JointKind,
    /// Parent body name, or `"ground"`.
    pub parent: String,
    pub child: String,
    /// Joint frame in the parent body frame.
    pub parent_frame: Pose,
    /// Joint frame in the child body frame.
    pub child_frame: Pose,
    /// `kind.dof()` coordinates, in order.
    pub coords: Vec<CoordSpec>,
}

impl JointSpec {
    /// A joint with identity frames.
    pub fn new(
        name: impl Into<String>,
        kind: JointKind,
        parent: impl Into<String>,
        child: impl Into<String>,
        coords: Vec<CoordSpec>,
    ) -> JointSpec {
        JointSpec {
            name: name.into(),
            kind,
            parent: parent.into(),
            child: child.into(),
            parent_frame: Pose::identity(),
            child_frame: Pose::identity(),
            coords,
        }
    }
    /// Put both joint frames at `p` (translation only, rotations kept): the
    /// joint centre, for models whose body frames coincide at `q = 0`.
    pub fn at(mut self, p: Vec3) -> Self {
        self.parent_frame.translation.vector = p;
        self.child_frame.translation.vector = p;
        self
    }
}

/// Collects bodies and joints; `compile` validates them into a model.
#[derive(Clone, Debug)]
pub struct MultibodyBuilder {
    pub name: String,
    /// m/s^2, world frame.
    pub gravity: Vec3,
    pub bodies: Vec<BodySpec>,
    pub joints: Vec<JointSpec>,
}

#[derive(Clone, Copy, Debug)]
pub(crate) enum LinkMotion {
    None,
    Prismatic(Vec3),
    Revolute(Unit<Vec3>),
}

/// One elementary link (see the module header).
#[derive(Clone, Debug)]
pub(crate) struct Link {
    pub parent: Option<usize>,
    /// Parent link frame (or world) -> this link's frame before its motion.
    pub x_tree: Pose,
    pub motion: LinkMotion,
    pub coord: Option<usize>,
    /// Mass properties in this link frame (zero on intermediate links).
    pub mass: f64,
    pub com: Vec3,
    pub inertia: Matrix3<f64>,
}

#[derive(Clone, Debug)]
pub(crate) struct BodyInfo {
    pub spec: BodySpec,
    /// The link the body rides on and the body frame in that link frame.
    pub link: usize,
    pub offset: Pose,
    pub joint: usize,
}

#[derive(Clone, Debug)]
pub(crate) struct CoordInfo {
    pub spec: CoordSpec,
    pub joint: usize,
    pub rotational: bool,
}

/// Immutable compiled multibody tree. Bodies are numbered in topological
/// order (a parent before its children), coordinates likewise.
#[derive(Clone, Debug)]
pub struct MultibodyModel {
    pub name: String,
    /// m/s^2, world frame.
    pub gravity: Vec3,
    pub(crate) bodies: Vec<BodyInfo>,
    pub(crate) joints: Vec<JointSpec>,
    pub(crate) coords: Vec<CoordInfo>,
    pub(crate) links: Vec<Link>,
}

impl MultibodyBuilder {
    pub fn new(name: impl Into<String>) -> MultibodyBuilder {
        MultibodyBuilder {
            name: name.into(),
            gravity: Vec3::new(0.0, -9.81, 0.0),
            bodies: Vec::new(),
            joints: Vec::new(),
        }
    }
    pub fn gravity(&mut self, g: Vec3) -> &mut Self {
        self.gravity = g;
        self
    }
    pub fn add_body(&mut self, body: BodySpec) -> &mut Self {
        self.bodies.push(body);
        self
    }
    pub fn add_joint(&mut self, joint: JointSpec) -> &mut Self {
        self.joints.push(joint);
        self
    }
    pub fn joint_mut(&mut self, name: &str) -> Option<&mut JointSpec> {
        self.joints.iter_mut().find(|j| j.name == name)
    }
    pub fn body_mut(&mut self, name: &str) -> Option<&mut BodySpec> {
        self.bodies.iter_mut().find(|b| b.name == name)
    }
    pub fn coord_mut(&mut self, name: &str) -> Option<&mut CoordSpec> {
        self.joints
            .iter_mut()
            .flat_map(|j| j.coords.iter_mut())
            .find(|c| c.name == name)
    }

    /// Validate and build the model.
    pub fn compile(&self) -> Result<MultibodyModel> {
        let model_ctx = format!("multibody model `{}`", self.name);
        if !self.gravity.iter().all(|g| g.is_finite()) {
            return Err(Error::parameter(
                &model_ctx,
                "gravity",
                format!("{:?}", self.gravity.as_slice()),
                "finite components (m/s^2)",
            ));
        }
        self.check_bodies(&model_ctx)?;
        let mut coord_names: Vec<&str> = Vec::new();
        for (i, j) in self.joints.iter().enumerate() {
            let ctx = format!("{model_ctx}: joint `{}`", j.name);
            self.check_joint(i, &ctx)?;
            Self::check_coords(j, &ctx, &mut coord_names)?;
        }
        // Every body needs a parent joint.
        for b in &self.bodies {
            if !self.joints.iter().any(|j| j.child == b.name) {
                return Err(Error::parameter(
                    format!("{model_ctx}: body `{}`", b.name),
                    "parent joint",
                    "none",
                    "a joint with this body as child (use a fixed joint to weld it)",
                ));
            }
        }
        let order = self.topological_order(&model_ctx)?;
        Ok(self.expand(&order))
    }

    /// Checks each body's name (non-empty, not `ground`, unique) and mass
    /// properties.
    fn check_bodies(&self, model_ctx: &str) -> Result<()> {
        for (i, b) in self.bodies.iter().enumerate() {
            let ctx = format!("{model_ctx}: body `{}`", b.name);
            if b.name.is_empty() || b.name == GROUND {
                return Err(Error::parameter(
                    &ctx,
                    "name",
                    format!("\"{}\"", b.name),
                    "a non-empty name other than `ground`",
                ));
            }
            if self.bodies[..i].iter().any(|o| o.name == b.name) {
                return Err(Error::parameter(
                    &ctx,
                    "name",
                    format!("\"{}\"", b.name),
                    "a unique body name (it is used twice)",
                ));
            }
            crate::error::require_positive(&ctx, "mass", b.mass)?;
            if !b.com.iter().all(|x| x.is_finite()) {
                return Err(Error::parameter(
                    &ctx,
                    "com",
                    format!("{:?}", b.com.as_slice()),
                    "finite coordinates (m)",
                ));
            }
            check_inertia(&ctx, &b.inertia)?;
        }
        Ok(())
    }

    /// Checks joint `i` (error context `ctx`): a unique name, a parent and a
    /// child that exist and differ, a child with no other parent joint,
    /// finite frames and as many coordinates as the kind has degrees of
    /// freedom.
    fn check_joint(&self, i: usize, ctx: &str) -> Result<()> {
        let j = &self.joints[i];
        if j.name.is_empty() || self.joints[..i].iter().any(|o| o.name == j.name) {
            return Err(Error::parameter(
                ctx,
                "name",
                format!("\"{}\"", j.name),
                "a unique, non-empty joint name",
            ));
        }
        if j.parent != GROUND && !self.bodies.iter().any(|b| b.name == j.parent) {
            return Err(Error::parameter(
                ctx,
                "parent",
                format!("\"{}\"", j.parent),
                format!("`ground` or one of the bodies {}", self.body_list()),
            ));
        }
        if !self.bodies.iter().any(|b| b.name == j.child) {
            return Err(Error::parameter(
                ctx,
                "child",
                format!("\"{}\"", j.child),
                format!("one of the bodies {}", self.body_list()),
            ));
        }
        if j.parent == j.child {
            return Err(Error::parameter(
                ctx,
                "child",
                format!("\"{}\"", j.child),
                "a body other than the parent",
            ));
        }
        if let Some(o) = self.joints[..i].iter().find(|o| o.child == j.child) {
            return Err(Error::parameter(
                ctx,
                "child",
                format!("\"{}\"", j.child),
                format!(
                    "a body with no other parent joint (joint `{}` already has it as child; \
                     the bodies must form a tree)",
                    o.name
                ),
            ));
        }
        for (which, f) in [
            ("parent_frame", &j.parent_frame),
            ("child_frame", &j.child_frame),
        ] {
            let ok = f.translation.vector.iter().all(|x| x.is_finite())
                && f.rotation.coords.iter().all(|x| x.is_finite());
            if !ok {
                return Err(Error::parameter(ctx, which, "non-finite", "a finite pose"));
            }
        }
        if j.coords.len() != j.kind.dof() {
            return Err(Error::parameter(
                ctx,
                "coords",
                j.coords.len(),
                format!(
                    "{} coordinate(s) for a {} joint",
                    j.kind.dof(),
                    j.kind.name()
                ),
            ));
        }
        Ok(())
    }

    /// Checks the coordinates of joint `j` (error context `ctx`): names
    /// unique across the model (`coord_names`, the names seen so far, which
    /// this extends), mutually perpendicular axes, non-negative damping and
    /// stiffness, finite rest and initial values.
    fn check_coords<'a>(j: &'a JointSpec, ctx: &str, coord_names: &mut Vec<&'a str>) -> Result<()> {
        for (k, c) in j.coords.iter().enumerate() {
            let cctx = format!("{ctx}: coordinate `{}`", c.name);
            if c.name.is_empty() || coord_names.contains(&c.name.as_str()) {
                return Err(Error::parameter(
                    &cctx,
                    "name",
                    format!("\"{}\"", c.name),
                    "a unique, non-empty coordinate name",
                ));
            }
            coord_names.push(&c.name);
            check_axis(&cctx, &c.axis)?;
            for prev in &j.coords[..k] {
                if c.axis.dot(&prev.axis).abs() > 1e-6 {
                    return Err(Error::parameter(
                        &cctx,
                        "axis",
                        format!("{:?}", c.axis.as_slice()),
                        format!(
                            "an axis perpendicular to the axis of `{}` (a {} joint's axes \
                             are mutually perpendicular)",
                            prev.name,
                            j.kind.name()
                        ),
                    ));
                }
            }
            crate::error::require_non_negative(&cctx, "damping", c.damping)?;
            crate::error::require_non_negative(&cctx, "stiffness", c.stiffness)?;
            for (n, v) in [("rest", c.rest), ("initial", c.initial)] {
                if !v.is_finite() {
                    return Err(Error::parameter(&cctx, n, v, "a finite value"));
                }
            }
        }
        Ok(())
    }

    /// Joint indices in topological order from ground (a parent body's joint
    /// before its children's); what is not reached is on a cycle, an error.
    fn topological_order(&self, model_ctx: &str) -> Result<Vec<usize>> {
        let mut order: Vec<usize> = Vec::new(); // joint indices
        let mut placed = vec![false; self.bodies.len()];
        let body_index = |name: &str| self.bodies.iter().position(|b| b.name == name);
        loop {
            let mut progress = false;
            for (ji, j) in self.joints.iter().enumerate() {
                let child = body_index(&j.child).expect("checked");
                if placed[child] {
                    continue;
                }
                let parent_ready =
                    j.parent == GROUND || placed[body_index(&j.parent).expect("checked")];
                if parent_ready {
                    placed[child] = true;
                    order.push(ji);
                    progress = true;
                }
            }
            if !progress {
                break;
            }
        }
        if let Some(bi) = placed.iter().position(|p| !p) {
            let j = self
                .joints
                .iter()
                .find(|j| j.child == self.bodies[bi].name)
                .expect("checked");
            return Err(Error::parameter(
                format!("{model_ctx}: joint `{}`", j.name),
                "parent",
                format!("\"{}\"", j.parent),
                format!(
                    "a chain of parents that reaches `ground` (body `{}` is on a cycle)",
                    self.bodies[bi].name
                ),
            ));
        }
        Ok(order)
    }

    /// Expands the joints, in `order`, into elementary links (one per
    /// coordinate, or one fixed link), with each body's mass properties on
    /// the last link of its joint.
    fn expand(&self, order: &[usize]) -> MultibodyModel {
        let body_index = |name: &str| self.bodies.iter().position(|b| b.name == name);
        let mut bodies: Vec<BodyInfo> = Vec::new();
        let mut joints: Vec<JointSpec> = Vec::new();
        let mut coords: Vec<CoordInfo> = Vec::new();
        let mut links: Vec<Link> = Vec::new();
        for &ji in order {
            let j = &self.joints[ji];
            let jid = joints.len();
            let (mut parent_link, mut x_tree) = if j.parent == GROUND {
                (None, j.parent_frame)
            } else {
                let pb = bodies
                    .iter()
                    .find(|b| b.spec.name == j.parent)
                    .expect("ordered");
                (Some(pb.link), pb.offset * j.parent_frame)
            };
            let spec_b = &self.bodies[body_index(&j.child).expect("checked")];
            let mut push =
                |motion: LinkMotion, coord: Option<usize>, x_tree: Pose, parent: Option<usize>| {
                    links.push(Link {
                        parent,
                        x_tree,
                        motion,
                        coord,
                        mass: 0.0,
                        com: Vec3::zeros(),
                        inertia: Matrix3::zeros(),
                    });
                    links.len() - 1
                };
            let mut last = 0;
            if j.coords.is_empty() {
                last = push(LinkMotion::None, None, x_tree, parent_link);
            }
            for c in &j.coords {
                let axis = c.axis.normalize();
                let motion = if j.kind.is_rotational() {
                    LinkMotion::Revolute(Unit::new_unchecked(axis))
                } else {
                    LinkMotion::Prismatic(axis)
                };
                let ci = coords.len();
                last = push(motion, Some(ci), x_tree, parent_link);
                coords.push(CoordInfo {
                    spec: c.clone(),
                    joint: jid,
                    rotational: j.kind.is_rotational(),
                });
                parent_link = Some(last);
                x_tree = Pose::identity();
            }
            let offset = j.child_frame.inverse();
            let l = &mut links[last];
            l.mass = spec_b.mass;
            l.com = (offset * crate::math::Pt3::from(spec_b.com)).coords;
            let r = offset.rotation.to_rotation_matrix();
            let r = r.matrix();
            l.inertia = r * spec_b.inertia * r.transpose();
            bodies.push(BodyInfo {
                spec: spec_b.clone(),
                link: last,
                offset,
                joint: jid,
            });
            joints.push(j.clone());
        }
        MultibodyModel {
            name: self.name.clone(),
            gravity: self.gravity,
            bodies,
            joints,
            coords,
            links,
        }
    }

    fn body_list(&self) -> String {
        let names: Vec<String> = self
            .bodies
            .iter()
            .map(|b| format!("`{}`", b.name))
            .collect();
        format!("[{}]", names.join(", "))
    }
}

fn check_axis(ctx: &str, axis: &Vec3) -> Result<()> {
    let n = axis.norm();
    let shown = format!("{:?}", axis.as_slice());
    if !n.is_finite() || n == 0.0 {
        return Err(Error::parameter(
            ctx,
            "axis",
            shown,
            "a non-zero, finite unit vector",
        ));
    }
    if (n - 1.0).abs() > 1e-6 {
        return Err(Error::parameter(
            ctx,
            "axis",
            shown,
            format!("a unit vector (its length is {n})"),
        ));
    }
    Ok(())
}

fn check_inertia(ctx: &str, i: &Matrix3<f64>) -> Result<()> {
    let shown = format!(
        "[[{}, {}, {}], [{}, {}, {}], [{}, {}, {}]]",
        i[(0, 0)],
        i[(0, 1)],
        i[(0, 2)],
        i[(1, 0)],
        i[(1, 1)],
        i[(1, 2)],
        i[(2, 0)],
        i[(2, 1)],
        i[(2, 2)]
    );
    if !i.iter().all(|x| x.is_finite()) {
        return Err(Error::parameter(
            ctx,
            "inertia",
            shown,
            "finite entries (kg m^2)",
        ));
    }
    let scale = i.norm().max(f64::MIN_POSITIVE);
    if (i - i.transpose()).norm() > 1e-9 * scale {
        return Err(Error::parameter(
            ctx,
            "inertia",
            shown,
            "a symmetric matrix",
        ));
    }
    let eig = i.symmetric_eigenvalues();
    if eig.iter().any(|&e| e <= 0.0) {
        return Err(Error::parameter(
            ctx,
            "inertia",
            shown,
            "a positive-definite matrix (all principal moments > 0)",
        ));
    }
    let sum = eig.sum();
    if eig.iter().any(|&e| e > sum - e + 1e-9 * scale) {
        return Err(Error::parameter(
            ctx,
            "inertia",
            shown,
            "a physically possible inertia (each principal moment <= the sum of the other two)",
        ));
    }
    Ok(())
}

impl MultibodyModel {
    pub fn n_bodies(&self) -> usize {
        self.bodies.len()
    }
    pub fn n_coords(&self) -> usize {
        self.coords.len()
    }
    pub fn n_joints(&self) -> usize {
        self.joints.len()
    }
    pub fn body(&self, name: &str) -> Option<BodyId> {
        self.bodies
            .iter()
            .position(|b| b.spec.name == name)
            .map(|i| BodyId(i as u32))
    }
    pub fn coord(&self, name: &str) -> Option<CoordId> {
        self.coords
            .iter()
            .position(|c| c.spec.name == name)
            .map(|i| CoordId(i as u32))
    }
    pub fn joint(&self, name: &str) -> Option<JointId> {
        self.joints
            .iter()
            .position(|j| j.name == name)
            .map(|i| JointId(i as u32))
    }
    /// Like `body`, but an error naming the model and the known bodies.
    pub fn find_body(&self, name: &str) -> Result<BodyId> {
        self.body(name).ok_or_else(|| {
            let names: Vec<&str> = self.bodies.iter().map(|b| b.spec.name.as_str()).collect();
            Error::parameter(
                format!("multibody model `{}`", self.name),
                "body",
                format!("\"{name}\""),
                format!("one of {names:?}"),
            )
        })
    }
    /// Like `coord`, but an error naming the model and the known coordinates.
    pub fn find_coord(&self, name: &str) -> Result<CoordId> {
        self.coord(name).ok_or_else(|| {
            let names: Vec<&str> = self.coords.iter().map(|c| c.spec.name.as_str()).collect();
            Error::parameter(
                format!("multibody model `{}`", self.name),
                "coordinate",
                format!("\"{name}\""),
                format!("one of {names:?}"),
            )
        })
    }
    pub fn body_spec(&self, b: BodyId) -> &BodySpec {
        &self.bodies[b.index()].spec
    }
    pub fn coord_spec(&self, c: CoordId) -> &CoordSpec {
        &self.coords[c.index()].spec
    }
    pub fn joint_spec(&self, j: JointId) -> &JointSpec {
        &self.joints[j.index()]
    }
    /// The joint a coordinate belongs to.
    pub fn coord_joint(&self, c: CoordId) -> JointId {
        JointId(self.coords[c.index()].joint as u32)
    }
    /// The joint whose child is this body.
    pub fn body_joint(&self, b: BodyId) -> JointId {
        JointId(self.bodies[b.index()].joint as u32)
    }
    /// True for rotational coordinates (rad), false for translations (m).
    pub fn coord_is_rotational(&self, c: CoordId) -> bool {
        self.coords[c.index()].rotational
    }
    pub fn body_names(&self) -> impl Iterator<Item = &str> {
        self.bodies.iter().map(|b| b.spec.name.as_str())
    }
    pub fn coord_names(&self) -> impl Iterator<Item = &str> {
        self.coords.iter().map(|c| c.spec.name.as_str())
    }
    /// The modes the model file asks for: `Locked(initial)` where `locked`,
    /// otherwise `Free`.
    pub fn default_modes(&self) -> CoordModes {
        CoordModes(
            self.coords
                .iter()
                .map(|c| {
                    if c.spec.locked {
                        CoordMode::Locked(c.spec.initial)
                    } else {
                        CoordMode::Free
                    }
                })
                .collect(),
        )
    }
    /// Total mass (kg).
    pub fn total_mass(&self) -> f64 {
        self.bodies.iter().map(|b| b.spec.mass).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inertia_checks() {
        let ok = Matrix3::from_diagonal(&Vec3::new(0.0166, 0.0021, 0.0166));
        assert!(check_inertia("b", &ok).is_ok());
        let flat = Matrix3::from_diagonal(&Vec3::new(0.1, 0.1, 0.0));
        assert!(check_inertia("b", &flat).is_err());
        assert!(check_axis("c", &Vec3::new(0.0, 0.0, 1.0)).is_ok());
        assert!(check_axis("c", &Vec3::new(0.0, 0.0, 0.0)).is_err());
        assert!(check_axis("c", &Vec3::new(f64::NAN, 0.0, 1.0)).is_err());
    }

    #[test]
    fn body_offsets_put_com_at_world_point() {
        // A body whose joint frame sits at (0, 1, 0) in it: at q = 0 its
        // frame is 1 m below the ground joint frame, its COM link-local too.
        let mut b = MultibodyBuilder::new("t");
        b.add_body(BodySpec {
            name: "a".into(),
            mass: 1.0,
            com: Vec3::new(0.5, 0.0, 0.0),
            inertia: Matrix3::identity(),
        });
        let mut j = JointSpec::new("j", JointKind::Fixed, GROUND, "a", vec![]);
        j.child_frame.translation.vector = Vec3::new(0.0, 1.0, 0.0);
        b.add_joint(j);
        let m = b.compile().unwrap();
        assert!((m.links[0].com - Vec3::new(0.5, -1.0, 0.0)).norm() < 1e-15);
        assert_eq!(m.n_coords(), 0);
    }
}
