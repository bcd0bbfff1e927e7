//! The elastic-foundation contact evaluation: spring law, friction, net
//! wrenches, per-region summaries and the analytic contact stiffness.
//!
//! Contact stiffness. Perturb the target by a small twist dq = (dt, dtheta)
//! (world frame, about the target origin o_t). The distance field moves with
//! the target, so for a spring at world point P with distance gradient g,
//! dx = -g . (dt + dtheta x r), r = P - o_t, exactly to first order. With
//! lambda = -(k x + b xdot) the wrench on the target changes by
//! dW = k a b^T dq,  a = [n; r x n], b = [g; r x g].
//! We report K = -dW/dq = -sum k a b^T (positive semi-definite when g = -n)
//! and the damping matrix C = -dW/du = -sum b_i a b^T for the target's twist
//! velocity u. Friction is not linearised.

use std::sync::Arc;

use serde::Deserialize;

use crate::contact::search::{Lattice, SearchMode, SearchState, SearchStats, NO_SEED};
use crate::contact::summary::RegionSummary;
use crate::contact::target::{Closest, Reach, TargetMesh, PLANE_REACH};
use crate::error::{require_non_negative, require_positive, Error, Result};
use crate::geometry::springs::SpringLayer;
use crate::math::{Mat6, Pose, Pt3, Vec3, Velocity};

/// Articular surface parameters of a contact pair.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// Coulomb friction coefficient (0 = frictionless, as in the original study).
    #[serde(default)]
    pub friction: f64,
    /// Slip velocity at which regularised friction reaches ~70 % of mu lambda, m/s.
    #[serde(default = "default_friction_velocity")]
    pub friction_velocity: f64,
    /// Deepest penetration that counts as contact, m (like the maximum
    /// proximity of OpenSim-JAM's contact): a spring deeper than this is
    /// behind the surface, not pressed by it. Default 1 mm, far beyond any
    /// physical penetration (1 mm of a 4.4e5 N/m spring is 440 N).
    #[serde(default = "default_max_penetration")]
    pub max_penetration: f64,
}

fn default_max_penetration() -> f64 {
    1e-3
}

fn default_friction_velocity() -> f64 {
    1e-3
}

impl Default for ContactParams {
    fn default() -> Self {
        ContactParams {
            friction: 0.0,
            friction_velocity: default_friction_velocity(),
            max_penetration: default_max_penetration(),
        }
    }
}

impl ContactParams {
    pub fn validate(&self, context: &str) -> Result<()> {
        require_non_negative(context, "friction", self.friction)?;
        require_positive(context, "friction_velocity", self.friction_velocity)?;
        require_positive(context, "max_penetration", self.max_penetration)?;
        Ok(())
    }
}

/// A spring layer on the base body against a rigid target mesh. Immutable.
pub struct ContactPair {
    layer: SpringLayer,
    target: Arc<TargetMesh>,
    params: ContactParams,
}

/// Output of one contact evaluation. Allocate once with
/// [`ContactPair::new_result`] and reuse.
#[derive(Clone, Debug)]
pub struct ContactResult {
    /// Force on the target, world frame, N.
    pub force_on_target: Vec3,
    /// Moment on the target about its origin, world frame, N m.
    pub moment_on_target: Vec3,
    /// Force on the base (= -force_on_target), world frame, N.
    pub force_on_base: Vec3,
    /// Moment on the base about its origin, world frame, N m.
    pub moment_on_base: Vec3,
    /// K = -dW_target/dq_target (world frame, about the target origin; rows
    /// force then moment, columns translation then rotation), N/m, N, N m.
    pub stiffness: Mat6,
    /// C = -dW_target/du_target, same layout, N s/m ... (zero from an
    /// evaluation that did not ask for it, [`ContactPair::evaluate_with`]).
    pub damping: Mat6,
    /// Per region of the layer.
    pub regions: Vec<RegionSummary>,
    /// Springs in compression.
    pub engaged: usize,
    /// Normal force of each spring, N (0 when not in contact).
    pub spring_force: Vec<f64>,
    /// Penetration of each spring, m (0 when not in contact).
    pub spring_penetration: Vec<f64>,
    /// Springs whose entries in the two vectors above the last evaluation
    /// set: the next one clears only those (clearing both vectors every call
    /// was 9 % of a quasi-static drawer).
    touched: Vec<u32>,
    pub stats: SearchStats,
}

impl ContactPair {
    pub fn new(
        layer: SpringLayer,
        target: Arc<TargetMesh>,
        params: ContactParams,
    ) -> Result<ContactPair> {
        params.validate("contact")?;
        if layer.is_empty() {
            return Err(Error::parameter(
                "contact",
                "springs",
                0,
                "a spring layer with at least one spring",
            ));
        }
        Ok(ContactPair {
            layer,
            target,
            params,
        })
    }

    pub fn layer(&self) -> &SpringLayer {
        &self.layer
    }
    pub fn target(&self) -> &TargetMesh {
        &self.target
    }
    pub fn params(&self) -> &ContactParams {
        &self.params
    }

    pub fn new_state(&self) -> SearchState {
        SearchState::new(self.layer.len())
    }

    pub fn new_result(&self) -> ContactResult {
        ContactResult {
            force_on_target: Vec3::zeros(),
            moment_on_target: Vec3::zeros(),
            force_on_base: Vec3::zeros(),
            moment_on_base: Vec3::zeros(),
            stiffness: Mat6::zeros(),
            damping: Mat6::zeros(),
            regions: self
                .layer
                .region_names
                .iter()
                .map(|n| RegionSummary::new(n))
                .collect(),
            engaged: 0,
            spring_force: vec![0.0; self.layer.len()],
            spring_penetration: vec![0.0; self.layer.len()],
            touched: Vec::new(),
            stats: SearchStats::default(),
        }
    }

    /// Evaluate the contact for the given poses and world-frame velocities.
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate(
        &self,
        state: &mut SearchState,
        out: &mut ContactResult,
        target_pose: &Pose,
        target_vel: &Velocity,
        base_pose: &Pose,
        base_vel: &Velocity,
        mode: SearchMode,
    ) -> Result<()> {
        self.evaluate_with(
            state,
            out,
            target_pose,
            target_vel,
            base_pose,
            base_vel,
            mode,
            true,
        )
    }

    /// [`Self::evaluate`], filling the damping matrix only when
    /// `damping_matrix`: a caller that holds the bodies at rest and never
    /// uses C (a quasi-static equilibrium) saves its 36 products per
    /// engaged spring, 2 % of a quasi-static drawer.
    #[allow(clippy::too_many_arguments)]
    pub fn evaluate_with(
        &self,
        state: &mut SearchState,
        out: &mut ContactResult,
        target_pose: &Pose,
        target_vel: &Velocity,
        base_pose: &Pose,
        base_vel: &Velocity,
        mode: SearchMode,
        damping_matrix: bool,
    ) -> Result<()> {
        self.check_inputs(state, target_pose, target_vel, base_pose, base_vel)?;
        let BaseView {
            rel,
            to_target_rot,
            to_target_t,
            rb,
            o_t,
            v_b,
            w_b,
            v_t,
            w_t,
        } = BaseView::new(target_pose, target_vel, base_pose, base_vel);
        let r_max = self.target.max_radius();
        state.advance(&rel, r_max);

        let mut f_sum = Vec3::zeros();
        let mut m_sum = Vec3::zeros(); // about the base origin, base frame
        let mut k_acc = Mat6::zeros();
        let mut c_acc = Mat6::zeros();
        let mut stats = SearchStats::default();
        let mut engaged = 0;
        self.reset_result(out)?;
        let want_c = damping_matrix;
        let mu = self.params.friction;
        let max_pen = self.params.max_penetration;
        let v_eps2 = self.params.friction_velocity * self.params.friction_velocity;

        let layer = &self.layer;
        let nodes_before = state.lattice.len();
        let warm_mode = mode == SearchMode::Warm;
        for b in 0..state.block_expiry.len() {
            if warm_mode && state.skip_block(b) {
                stats.skipped += state.block(b).len();
                continue;
            }
            for i in state.block(b) {
                if warm_mode && state.skip_by_acc(i) {
                    stats.skipped += 1;
                    continue;
                }
                let p = layer.points[i];
                let q = to_target_rot * p + to_target_t;
                if let Some(shortcut) = self.warm_skip(state, i, &q, r_max, max_pen, warm_mode) {
                    match shortcut {
                        Shortcut::Anchor => stats.skipped += 1,
                        Shortcut::Plane => stats.plane += 1,
                        Shortcut::Lattice => stats.lattice += 1,
                    }
                    continue;
                }
                let (closest, search) = self.closest(state, i, &q, warm_mode);
                match search {
                    Search::Kept => stats.kept += 1,
                    Search::Warm => stats.warm += 1,
                    Search::Cold => stats.cold += 1,
                }
                self.note_closest(state, i, &q, &closest, r_max, max_pen);
                let d = closest.distance;
                if d >= 0.0 || d <= -max_pen {
                    continue;
                }
                engaged += 1;
                // Near the open rim the depth is limited by the rim (a wall
                // normal to the surface), so the force fades to zero there.
                let (d, grad) = self.target.rim_limited(&q, &closest);
                let n = layer.normals[i];
                let g = rel.rotation * grad;
                // Material velocities at p: base point minus target point.
                let v_base_p = v_b + w_b.cross(&p.coords);
                let v_targ_p = v_t + w_t.cross(&(p.coords - o_t));
                let v_rel = v_base_p - v_targ_p;
                let k = layer.stiffness[i];
                let b = layer.damping[i];
                let xdot = g.dot(&v_rel);
                let lambda = -(k * d + b * xdot);
                let area = layer.areas[i];
                out.spring_penetration[i] = -d;
                out.touched.push(i as u32);
                if lambda <= 0.0 {
                    // Separating faster than the spring recovers: no tension.
                    out.regions[layer.region[i] as usize].add(&p, 0.0, &Vec3::zeros(), area);
                    continue;
                }
                let mut f = n * lambda;
                if mu > 0.0 {
                    let slip = -v_rel;
                    let slip_t = slip - n * n.dot(&slip);
                    f -= slip_t * (mu * lambda / (slip_t.norm_squared() + v_eps2).sqrt());
                }
                out.spring_force[i] = lambda;
                out.regions[layer.region[i] as usize].add(&p, lambda, &f, area);
                f_sum += f;
                m_sum += p.coords.cross(&f);

                let r = p.coords - o_t;
                let rn = r.cross(&n);
                let rg = r.cross(&g);
                let a6 = nalgebra::Vector6::new(n.x, n.y, n.z, rn.x, rn.y, rn.z);
                let b6 = nalgebra::Vector6::new(g.x, g.y, g.z, rg.x, rg.y, rg.z);
                let ab = a6 * b6.transpose();
                k_acc -= ab * k;
                if want_c {
                    c_acc -= ab * b;
                }
            }
            state.close_block(b);
        }
        for r in &mut out.regions {
            r.finish();
        }
        stats.nodes = state.lattice.len() - nodes_before;
        state.stats = stats;
        let sums = Sums {
            rb,
            force: f_sum,
            moment: m_sum,
            stiffness: k_acc,
            damping: want_c.then_some(c_acc),
            engaged,
            stats,
        };
        Self::finish(out, &sums, base_pose, target_pose)
    }

    /// Rejects non-finite poses or velocities and a search state of another
    /// layer.
    fn check_inputs(
        &self,
        state: &SearchState,
        target_pose: &Pose,
        target_vel: &Velocity,
        base_pose: &Pose,
        base_vel: &Velocity,
    ) -> Result<()> {
        check_finite("target pose", target_pose, target_vel)?;
        check_finite("base pose", base_pose, base_vel)?;
        if state.seed.len() != self.layer.len() {
            return Err(Error::numerical(
                "contact",
                "search state belongs to another spring layer",
            ));
        }
        Ok(())
    }

    /// Clears `out` for a new evaluation: the region summaries and the
    /// spring entries the last one set. An error when `out` belongs to
    /// another layer.
    fn reset_result(&self, out: &mut ContactResult) -> Result<()> {
        for r in &mut out.regions {
            r.clear();
        }
        let n = self.layer.len();
        if out.spring_force.len() != n || out.spring_penetration.len() != n {
            return Err(Error::numerical(
                "contact",
                "contact result belongs to another spring layer",
            ));
        }
        for &i in &out.touched {
            out.spring_force[i as usize] = 0.0;
            out.spring_penetration[i as usize] = 0.0;
        }
        out.touched.clear();
        Ok(())
    }

    /// Warm-mode skips of spring `i` at `q` (target frame), none unless
    /// `warm_mode`: the anchor's bound, then its plane certificate, then its
    /// lattice bound. The one that proves it clear (recorded in `state`).
    #[inline]
    fn warm_skip(
        &self,
        state: &mut SearchState,
        i: usize,
        q: &Pt3,
        r_max: f64,
        max_pen: f64,
        warm_mode: bool,
    ) -> Option<Shortcut> {
        if warm_mode && state.skip_by_anchor(i, q, r_max) {
            return Some(Shortcut::Anchor);
        }
        if warm_mode && state.plane_patch[i] != NO_SEED {
            let c = self.plane_clearance(state, i, q, max_pen);
            if c > 0.0 {
                state.record(i, q, c, r_max);
                return Some(Shortcut::Plane);
            }
        }
        if warm_mode && state.clearance[i] > 0.0 {
            let c = self.lattice_clearance(state, i, q, max_pen);
            if c > 0.0 {
                state.record(i, q, c, r_max);
                return Some(Shortcut::Lattice);
            }
        }
        None
    }

    /// Closest target point to spring `i` at `q` (target frame), and how it
    /// was found: on its kept triangle while that provably stays the
    /// closest, else by a warm search from its seed, else by a cold one.
    #[inline]
    fn closest(
        &self,
        state: &mut SearchState,
        i: usize,
        q: &Pt3,
        warm_mode: bool,
    ) -> (Closest, Search) {
        let seed = state.seed[i];
        let kept =
            warm_mode && seed != NO_SEED && (q - state.keep_point[i]).norm() < state.keep_radius[i];
        if kept {
            (self.target.closest_on(seed, q), Search::Kept)
        } else if warm_mode && seed != NO_SEED {
            // A spring last found behind the surface (no plane
            // patch) may be deep in it: the wider certificate.
            let reach = if state.plane_patch[i] == NO_SEED {
                Reach::Deep
            } else {
                Reach::Near
            };
            let (c, warm, keep) = self.target.closest_warm_kept(q, seed, reach);
            // A spring in contact is queried again at the next Newton
            // iterate, micrometres away: keep its triangle while it is
            // provably still the closest.
            state.keep_radius[i] = keep;
            state.keep_point[i] = *q;
            (c, if warm { Search::Warm } else { Search::Cold })
        } else {
            state.keep_radius[i] = 0.0;
            (self.target.closest_cold(q), Search::Cold)
        }
    }

    /// Keeps the closest point of spring `i` at `q` for the next search: its
    /// triangle as the seed, the plane patch when outside, and its clearance.
    #[inline]
    fn note_closest(
        &self,
        state: &mut SearchState,
        i: usize,
        q: &Pt3,
        closest: &Closest,
        r_max: f64,
        max_pen: f64,
    ) {
        state.seed[i] = closest.triangle;
        state.plane_patch[i] = if closest.distance > 0.0 {
            self.target.patch_of(closest.triangle)
        } else {
            NO_SEED
        };
        state.record(i, q, self.clearance_of(q, closest, max_pen), r_max);
    }

    /// Writes the sums of an evaluation to `out`, in the world frame; an
    /// error when the net force or moment is not finite.
    fn finish(
        out: &mut ContactResult,
        sums: &Sums,
        base_pose: &Pose,
        target_pose: &Pose,
    ) -> Result<()> {
        let Sums {
            rb,
            force: f_sum,
            moment: m_sum,
            stiffness: k_acc,
            damping: c_acc,
            engaged,
            stats,
        } = *sums;
        // Back to the world frame.
        let f_w = rb * f_sum;
        let m_base_w = rb * m_sum;
        let o_b_w = base_pose.translation.vector;
        let o_t_w = target_pose.translation.vector;
        out.force_on_target = f_w;
        out.moment_on_target = m_base_w + (o_b_w - o_t_w).cross(&f_w);
        out.force_on_base = -f_w;
        out.moment_on_base = -m_base_w;
        let rot6 = block_rotation(&rb.to_rotation_matrix().into_inner());
        out.stiffness = rot6 * k_acc * rot6.transpose();
        out.damping = match c_acc {
            Some(c_acc) => rot6 * c_acc * rot6.transpose(),
            None => Mat6::zeros(),
        };
        out.engaged = engaged;
        out.stats = stats;
        if !(out
            .force_on_target
            .iter()
            .chain(out.moment_on_target.iter())
            .all(|x| x.is_finite()))
        {
            return Err(Error::numerical(
                "contact",
                "non-finite contact force; check spring stiffness, damping and body velocities",
            ));
        }
        Ok(())
    }
}

impl ContactPair {
    /// Clearance of a point whose exact closest point is `closest`: the
    /// target's bound when outside, the depth beyond `max_pen` when behind.
    #[inline]
    fn clearance_of(&self, q: &Pt3, closest: &Closest, max_pen: f64) -> f64 {
        let d = closest.distance;
        if d > 0.0 {
            self.target.clearance(q, d, closest.triangle, max_pen)
        } else {
            -d - max_pen
        }
    }

    /// A lower bound on the distance of `q` (target frame) to the contact set
    /// from spring `i`'s plane certificate: the smaller of q's height above
    /// the lifted plane and its distance to the edge of the ball where the
    /// certificate holds (both 1-Lipschitz in q, so the usual skip carries
    /// it on). Not positive when the certificate does not cover q.
    fn plane_clearance(&self, state: &SearchState, i: usize, q: &Pt3, max_pen: f64) -> f64 {
        let cert = self.target.plane_cert(state.plane_patch[i]);
        let r = q - cert.origin;
        let height = cert.normal.dot(&r) - cert.slack;
        let room = (PLANE_REACH - max_pen) - r.norm();
        // Shrunk slightly so rounding cannot overstate it.
        height.min(room) * (1.0 - 1e-9) - 1e-15
    }

    /// A lower bound on the distance of `q` (target frame) to the contact
    /// set from the nearest node of the state's clearance lattice, the node
    /// evaluated exactly on first use (warm from spring `i`'s seed).
    fn lattice_clearance(&self, state: &mut SearchState, i: usize, q: &Pt3, max_pen: f64) -> f64 {
        let (key, node) = Lattice::node_of(q);
        let c_node = match state.lattice.get(&key) {
            Some(c) => c,
            None => {
                let seed = state.seed[i];
                let closest = if seed != NO_SEED {
                    self.target.closest_warm(&node, seed).0
                } else {
                    self.target.closest_cold(&node)
                };
                let c = self.clearance_of(&node, &closest, max_pen);
                state.lattice.insert(key, c);
                c
            }
        };
        c_node - (q - node).norm()
    }
}

/// The warm-mode bound that proved a spring clear of the target.
#[derive(Clone, Copy)]
enum Shortcut {
    /// Its anchor's motion bound.
    Anchor,
    /// Its plane certificate.
    Plane,
    /// A lattice node's clearance.
    Lattice,
}

/// How a spring's closest point was found.
#[derive(Clone, Copy)]
enum Search {
    /// On its kept triangle, no search.
    Kept,
    /// By the warm walk from its seed.
    Warm,
    /// By a BVH query.
    Cold,
}

/// The base-frame view of one evaluation, where the springs are fixed: the
/// target pose relative to the base, its inverse that maps spring points
/// into the target frame, and both bodies' velocities about the base origin.
struct BaseView {
    rel: Pose,
    /// A rotation matrix applies in fewer operations than the quaternion
    /// (15 against about 30 per spring).
    to_target_rot: nalgebra::Rotation3<f64>,
    to_target_t: Vec3,
    /// Base orientation in the world.
    rb: nalgebra::UnitQuaternion<f64>,
    /// Target origin in the base frame.
    o_t: Vec3,
    v_b: Vec3,
    w_b: Vec3,
    v_t: Vec3,
    w_t: Vec3,
}

impl BaseView {
    /// The view for the given world poses and velocities.
    fn new(
        target_pose: &Pose,
        target_vel: &Velocity,
        base_pose: &Pose,
        base_vel: &Velocity,
    ) -> BaseView {
        let rel = base_pose.inverse() * target_pose;
        let to_target = rel.inverse();
        let rb = base_pose.rotation;
        let rb_t = rb.inverse();
        BaseView {
            rel,
            to_target_rot: to_target.rotation.to_rotation_matrix(),
            to_target_t: to_target.translation.vector,
            rb,
            o_t: rel.translation.vector,
            v_b: rb_t * base_vel.v,
            w_b: rb_t * base_vel.w,
            v_t: rb_t * target_vel.v,
            w_t: rb_t * target_vel.w,
        }
    }
}

/// What the spring loop of an evaluation sums, in the base frame (moment
/// about the base origin), with the base orientation to take it to the world.
#[derive(Clone, Copy)]
struct Sums {
    rb: nalgebra::UnitQuaternion<f64>,
    force: Vec3,
    moment: Vec3,
    stiffness: Mat6,
    /// `None` when the damping matrix was not asked for.
    damping: Option<Mat6>,
    engaged: usize,
    stats: SearchStats,
}

fn block_rotation(r: &nalgebra::Matrix3<f64>) -> Mat6 {
    let mut m = Mat6::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(r);
    m
}

fn check_finite(what: &str, pose: &Pose, vel: &Velocity) -> Result<()> {
    let ok = pose.translation.vector.iter().all(|x| x.is_finite())
        && pose.rotation.coords.iter().all(|x| x.is_finite())
        && vel.v.iter().chain(vel.w.iter()).all(|x| x.is_finite());
    if ok {
        Ok(())
    } else {
        Err(Error::numerical(
            "contact",
            format!("{what} or velocity is not finite"),
        ))
    }
}
