//! Warm-start state of the contact search (one per simulation run).
//!
//! Two mechanisms make a warm evaluation cheap and still exact:
//! * seeds: each spring remembers the triangle that answered last time; the
//!   walk in [`crate::contact::TargetMesh::closest_warm`] starts there;
//! * conservative skip: between two evaluations every point of the target
//!   moves (relative to the base) by at most
//!   `delta = |dt| + 2 sin(theta/2) r_max`, so a signed distance cannot change
//!   by more than the sum of these bounds. A spring whose last distance `d > 0`
//!   exceeds the motion accumulated since then cannot be in contact and is
//!   skipped. When the accumulated sum runs out, the spring's own
//!   displacement in the target frame since its last exact evaluation is
//!   tried before re-evaluating: distance to a set is 1-Lipschitz, and
//!   that displacement neither grows with back-and-forth motion nor with
//!   the target's size under a rotation. Its clearance also keeps half the margin to the target's
//!   boundary (`(rim - 2d)/2`), where the sign of an open surface may jump;
//!   since a jump happens at the current distance, a spring farther than
//!   `max_penetration` may also be skipped for `d - max_penetration`.

use crate::hash::FastMap;
use crate::math::{Pose, Pt3};

/// Warm path (seeds + skip) or cold path (BVH query for every spring).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SearchMode {
    Warm,
    Cold,
}

/// Counters of the last evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SearchStats {
    /// Springs skipped by the motion bound.
    pub skipped: usize,
    /// Springs answered by the warm walk.
    pub warm: usize,
    /// Springs answered by a BVH query.
    pub cold: usize,
    /// Springs skipped by a lattice node's clearance (no query at the spring).
    pub lattice: usize,
    /// Lattice nodes evaluated (one exact query each).
    pub nodes: usize,
    /// Springs answered on their kept triangle
    /// ([`crate::contact::TargetMesh::closest_warm_kept`]): no search.
    pub kept: usize,
    /// Springs skipped by their plane certificate (sliding along a convex
    /// patch, no query).
    pub plane: usize,
}

/// Spacing of the clearance lattice, m. A node certifies points within
/// `h sqrt(3) / 2` of it; the springs that matter sit 0.1-1 mm from the
/// target, so the spacing is a fraction of that.
pub(crate) const LATTICE_SPACING: f64 = 1e-4;

/// Clearances cached at the nodes of a cubic lattice in the target frame.
///
/// A node's value is a lower bound on its distance to the contact set (the
/// points of signed distance in (-max_penetration, 0)), computed exactly the
/// first time a spring near it needs one. Distance to a set is 1-Lipschitz,
/// so for a spring point q nearest to node n, `C(n) - |q - n|` is a lower
/// bound on q's distance too: a positive value proves the spring is out of
/// contact without a query at q. Why: in a slow drawer the springs sweep the
/// same paths cycle after cycle, each pass re-evaluating those whose
/// clearance the slide has used up; their points come back to the same
/// nodes. Values are pure functions of the node and the mesh, so the cache
/// changes which springs are queried, never a result.
#[derive(Clone, Debug, Default)]
pub(crate) struct Lattice {
    nodes: FastMap<(i64, i64, i64), f64>,
}

impl Lattice {
    /// The node nearest to `q` and its position.
    #[inline]
    pub(crate) fn node_of(q: &Pt3) -> ((i64, i64, i64), Pt3) {
        let h = LATTICE_SPACING;
        let k = (
            (q.x / h).round() as i64,
            (q.y / h).round() as i64,
            (q.z / h).round() as i64,
        );
        (k, Pt3::new(k.0 as f64 * h, k.1 as f64 * h, k.2 as f64 * h))
    }

    #[inline]
    pub(crate) fn get(&self, k: &(i64, i64, i64)) -> Option<f64> {
        self.nodes.get(k).copied()
    }

    #[inline]
    pub(crate) fn insert(&mut self, k: (i64, i64, i64), c: f64) {
        self.nodes.insert(k, c);
    }

    pub(crate) fn len(&self) -> usize {
        self.nodes.len()
    }
}

/// Per-spring warm-start data; create one per run with [`SearchState::new`].
#[derive(Clone, Debug)]
pub struct SearchState {
    pub(crate) seed: Vec<u32>,
    /// Skip spring i while `acc < expiry[i]`.
    pub(crate) expiry: Vec<f64>,
    /// The smallest `expiry` of each block of `SKIP_BLOCK` consecutive
    /// springs, so a block wholly covered is skipped at once.
    pub(crate) block_expiry: Vec<f64>,
    /// Spring i's point in the target frame at its last exact evaluation,
    /// and the clearance found there: when the accumulated bound runs out,
    /// the point's own displacement in the target frame since then (which
    /// does not grow with back-and-forth motion, nor with the target's size
    /// under a small rotation) may still allow the skip.
    pub(crate) anchor: Vec<Pt3>,
    pub(crate) clearance: Vec<f64>,
    /// Plane certificate of spring i ([`crate::contact::target::PlaneCert`]):
    /// the patch that held its closest point at its last exact evaluation
    /// out of contact (`NO_SEED` when it was in contact or behind).
    pub(crate) plane_patch: Vec<u32>,
    /// Spring i's point (target frame) where its seed triangle was found
    /// strictly closest, and how far it may move from there with that
    /// triangle staying so (0: not kept).
    pub(crate) keep_point: Vec<Pt3>,
    pub(crate) keep_radius: Vec<f64>,
    /// Accumulated motion bound since the state was created, m.
    pub(crate) acc: f64,
    pub(crate) lattice: Lattice,
    last_rel: Option<Pose>,
    pub stats: SearchStats,
}

pub(crate) const NO_SEED: u32 = u32::MAX;

/// Springs per block of [`SearchState::block_expiry`]: 16 measured best on
/// the quasi-static drawer (docs/contact.md, "Conservative skip").
pub(crate) const SKIP_BLOCK: usize = 16;

/// Largest displacement of any target point within `r_max` of the target
/// origin between relative poses `a` and `b`: |dt| + 2 sin(theta/2) r_max,
/// rounded up so it stays conservative in floating point.
#[inline]
pub(crate) fn motion_bound(a: &Pose, b: &Pose, r_max: f64) -> f64 {
    let dt = (b.translation.vector - a.translation.vector).norm();
    let theta = (b.rotation * a.rotation.inverse()).angle();
    let delta = dt + 2.0 * (0.5 * theta).sin().abs() * r_max;
    delta * (1.0 + 1e-12) + 1e-18
}

/// The share of a clearance at target-frame point `q` that the accumulated
/// bound may spend: that bound holds for points within `r_max` of the target
/// origin, and a point farther out moves up to `|q| / r_max` times as far.
#[inline]
fn acc_share(q: &Pt3, r_max: f64) -> f64 {
    let r = q.coords.norm();
    if r > r_max {
        r_max / r
    } else {
        1.0
    }
}

impl SearchState {
    pub fn new(num_springs: usize) -> SearchState {
        SearchState {
            seed: vec![NO_SEED; num_springs],
            expiry: vec![f64::NEG_INFINITY; num_springs],
            block_expiry: vec![f64::NEG_INFINITY; num_springs.div_ceil(SKIP_BLOCK)],
            anchor: vec![Pt3::origin(); num_springs],
            clearance: vec![0.0; num_springs],
            plane_patch: vec![NO_SEED; num_springs],
            keep_point: vec![Pt3::origin(); num_springs],
            keep_radius: vec![0.0; num_springs],
            acc: 0.0,
            lattice: Lattice::default(),
            last_rel: None,
            stats: SearchStats::default(),
        }
    }

    /// Forget everything (next evaluation is cold).
    pub fn reset(&mut self) {
        let n = self.seed.len();
        *self = SearchState::new(n);
    }

    /// Account for the motion from the previous relative pose to `rel` (target
    /// in the base frame) of a target whose vertices lie within `r_max` of its
    /// origin.
    pub(crate) fn advance(&mut self, rel: &Pose, r_max: f64) {
        if let Some(prev) = &self.last_rel {
            self.acc += motion_bound(prev, rel, r_max);
        }
        self.last_rel = Some(*rel);
    }

    /// Spring `i` was evaluated exactly at target-frame point `q`, where a
    /// lower bound on its distance to the contact set is `c`.
    #[inline]
    pub(crate) fn record(&mut self, i: usize, q: &Pt3, c: f64, r_max: f64) {
        self.clearance[i] = c;
        self.anchor[i] = *q;
        self.expiry[i] = if c > 0.0 {
            self.acc + c * acc_share(q, r_max)
        } else {
            f64::NEG_INFINITY
        };
    }

    /// Whether spring `i` may be skipped by the cheap accumulated bound.
    #[inline]
    pub(crate) fn skip_by_acc(&self, i: usize) -> bool {
        self.acc < self.expiry[i]
    }

    /// The springs of block `b` (`SKIP_BLOCK` consecutive indices).
    #[inline]
    pub(crate) fn block(&self, b: usize) -> std::ops::Range<usize> {
        let lo = b * SKIP_BLOCK;
        lo..(lo + SKIP_BLOCK).min(self.expiry.len())
    }

    /// Whether every spring of block `b` may be skipped by the accumulated
    /// bound (`skip_by_acc` for each at once).
    #[inline]
    pub(crate) fn skip_block(&self, b: usize) -> bool {
        self.acc < self.block_expiry[b]
    }

    /// Block `b`'s springs have their expiries for this evaluation: its
    /// smallest becomes the block's.
    #[inline]
    pub(crate) fn close_block(&mut self, b: usize) {
        let r = self.block(b);
        self.block_expiry[b] = self.expiry[r].iter().copied().fold(f64::INFINITY, f64::min);
    }

    /// Whether spring `i`, now at target-frame point `q`, may be skipped by
    /// its displacement from its anchor (distance to a set is 1-Lipschitz),
    /// rebasing its expiry when it may.
    #[inline]
    pub(crate) fn skip_by_anchor(&mut self, i: usize, q: &Pt3, r_max: f64) -> bool {
        let c = self.clearance[i];
        if c <= 0.0 {
            return false;
        }
        let moved = (q - self.anchor[i]).norm() * (1.0 + 1e-12) + 1e-18;
        if moved < c {
            // Future motion adds to `moved` (triangle inequality).
            self.expiry[i] = self.acc + (c - moved) * acc_share(q, r_max);
            true
        } else {
            false
        }
    }
}
