//! Position and velocity stages, Jacobians, energies.
//!
//! Everything is computed in the world frame. Link `i` has pose
//! `X_i = X_parent * X_tree_i * M(q_i)` with `M` a translation `q a` or a
//! rotation by `q` about `a`. Its motion subspace in world coordinates is
//! `S_i = (a_w; o_w x a_w)` for a revolute link (axis `a_w` through the world
//! point `o_w`) and `S_i = (0; a_w)` for a prismatic one, so the spatial
//! velocity is `V_i = V_parent + S_i u_i` (Featherstone, *Rigid Body Dynamics
//! Algorithms*, 2008, ch. 2-3, written in world coordinates).

use nalgebra::{DVector, Matrix3, Matrix6, Matrix6xX, Translation3, UnitQuaternion};

use crate::math::{Pt3, Vec3, Velocity, Wrench};

use super::data::{MultibodyData, SpatialVec};
use super::model::{BodyId, LinkMotion, MultibodyModel};

#[inline]
pub(crate) fn ang(s: &SpatialVec) -> Vec3 {
    Vec3::new(s[0], s[1], s[2])
}
#[inline]
pub(crate) fn lin(s: &SpatialVec) -> Vec3 {
    Vec3::new(s[3], s[4], s[5])
}
#[inline]
pub(crate) fn spatial(a: Vec3, l: Vec3) -> SpatialVec {
    SpatialVec::new(a.x, a.y, a.z, l.x, l.y, l.z)
}

fn skew(c: &Vec3) -> Matrix3<f64> {
    Matrix3::new(0.0, -c.z, c.y, c.z, 0.0, -c.x, -c.y, c.x, 0.0)
}

/// Spatial inertia about the world origin of mass `m` at world point `c`
/// with inertia `ic` about the COM in world axes.
fn spatial_inertia(m: f64, c: &Vec3, ic: &Matrix3<f64>) -> Matrix6<f64> {
    let cx = skew(c);
    let mut out = Matrix6::zeros();
    out.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(ic - m * cx * cx));
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&(m * cx));
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&(-m * cx));
    out.fixed_view_mut::<3, 3>(3, 3)
        .copy_from(&(m * Matrix3::identity()));
    out
}

/// Body world poses (`data.body_pose`) and the per-link quantities the later
/// stages need. Reads `data.q`.
pub fn fwd_position(model: &MultibodyModel, data: &mut MultibodyData) {
    for (i, link) in model.links.iter().enumerate() {
        let base = match link.parent {
            Some(p) => data.link_pose[p] * link.x_tree,
            None => link.x_tree,
        };
        let (pose, s) = match link.motion {
            LinkMotion::None => (base, SpatialVec::zeros()),
            LinkMotion::Prismatic(a) => {
                let q = data.q[link.coord.expect("prismatic link has a coordinate")];
                let aw = base.rotation * a;
                (base * Translation3::from(a * q), spatial(Vec3::zeros(), aw))
            }
            LinkMotion::Revolute(a) => {
                let q = data.q[link.coord.expect("revolute link has a coordinate")];
                let aw = base.rotation * a.into_inner();
                let o = base.translation.vector;
                (
                    base * UnitQuaternion::from_axis_angle(&a, q),
                    spatial(aw, o.cross(&aw)),
                )
            }
        };
        data.link_pose[i] = pose;
        data.link_s[i] = s;
        data.link_inertia[i] = if link.mass > 0.0 {
            let c = pose * Pt3::from(link.com);
            let r = pose.rotation.to_rotation_matrix();
            let r = r.matrix();
            spatial_inertia(link.mass, &c.coords, &(r * link.inertia * r.transpose()))
        } else {
            Matrix6::zeros()
        };
    }
    for (b, info) in model.bodies.iter().enumerate() {
        data.body_pose[b] = data.link_pose[info.link] * info.offset;
    }
}

/// Body world velocities (`data.body_vel`). Reads `data.u`; needs
/// `fwd_position`.
pub fn fwd_velocity(model: &MultibodyModel, data: &mut MultibodyData) {
    for (i, link) in model.links.iter().enumerate() {
        let mut v = match link.parent {
            Some(p) => data.link_vel[p],
            None => SpatialVec::zeros(),
        };
        if let Some(c) = link.coord {
            v += data.link_s[i] * data.u[c];
        }
        data.link_vel[i] = v;
    }
    for (b, info) in model.bodies.iter().enumerate() {
        let v = &data.link_vel[info.link];
        let w = ang(v);
        let o = data.body_pose[b].translation.vector;
        data.body_vel[b] = Velocity {
            v: lin(v) + w.cross(&o),
            w,
        };
    }
}

/// The 6 x n Jacobian of the body-fixed point at world `point` on `body`:
/// rows 0-2 map `u` to the point's linear velocity (m/s), rows 3-5 to the
/// body's angular velocity (rad/s). `jac` must be 6 x n. Needs
/// `fwd_position`.
pub fn body_jacobian(
    model: &MultibodyModel,
    data: &MultibodyData,
    body: BodyId,
    point: &Pt3,
    jac: &mut Matrix6xX<f64>,
) {
    assert_eq!(jac.ncols(), model.n_coords(), "jacobian must be 6 x n");
    jac.fill(0.0);
    let mut link = Some(model.bodies[body.index()].link);
    while let Some(i) = link {
        if let Some(c) = model.links[i].coord {
            let s = &data.link_s[i];
            let w = ang(s);
            let v = lin(s) + w.cross(&point.coords);
            jac.fixed_view_mut::<3, 1>(0, c).copy_from(&v);
            jac.fixed_view_mut::<3, 1>(3, c).copy_from(&w);
        }
        link = model.links[i].parent;
    }
}

/// Add to `tau` (n) the generalised force `J^T f` of a wrench applied to
/// `body`: the force acts at world `point` and the moment is about it.
/// Needs `fwd_position`. Allocation-free.
pub fn generalised_force_of_wrench(
    model: &MultibodyModel,
    data: &MultibodyData,
    body: BodyId,
    point: &Pt3,
    wrench: &Wrench,
    tau: &mut DVector<f64>,
) {
    let mut link = Some(model.bodies[body.index()].link);
    while let Some(i) = link {
        if let Some(c) = model.links[i].coord {
            let s = &data.link_s[i];
            let w = ang(s);
            let v = lin(s) + w.cross(&point.coords);
            tau[c] += v.dot(&wrench.force) + w.dot(&wrench.moment);
        }
        link = model.links[i].parent;
    }
}

/// Kinetic energy (J). Needs `fwd_position` and `fwd_velocity`.
pub fn kinetic_energy(model: &MultibodyModel, data: &MultibodyData) -> f64 {
    (0..model.links.len())
        .map(|i| 0.5 * data.link_vel[i].dot(&(data.link_inertia[i] * data.link_vel[i])))
        .sum()
}

/// Potential energy (J): gravity (zero at the world origin) plus the joint
/// springs `k (q - rest)^2 / 2`. Needs `fwd_position`.
pub fn potential_energy(model: &MultibodyModel, data: &MultibodyData) -> f64 {
    let gravity: f64 = model
        .bodies
        .iter()
        .enumerate()
        .map(|(b, info)| {
            let c = data.body_pose[b] * Pt3::from(info.spec.com);
            -info.spec.mass * model.gravity.dot(&c.coords)
        })
        .sum();
    let springs: f64 = model
        .coords
        .iter()
        .enumerate()
        .map(|(i, c)| 0.5 * c.spec.stiffness * (data.q[i] - c.spec.rest).powi(2))
        .sum();
    gravity + springs
}

/// World position of a body's centre of mass. Needs `fwd_position`.
pub fn body_com(model: &MultibodyModel, data: &MultibodyData, body: BodyId) -> Pt3 {
    data.body_pose[body.index()] * Pt3::from(model.bodies[body.index()].spec.com)
}
