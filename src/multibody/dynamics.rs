//! Mass matrix (composite rigid body algorithm), bias forces (recursive
//! Newton-Euler with `qdd = 0`), forward dynamics and the partitioned solve
//! for locked / prescribed coordinates.
//!
//! Equations of motion: `M(q) qdd + b(q, u) = tau`, where
//! `b = C(q, u) u + g(q) + K (q - rest) + D u`. With the world-frame spatial
//! quantities of `kinematics`: composite inertias `Ic_i = I_i + sum Ic_child`,
//! `M_ij = S_j . (Ic_i S_i)` for `j` an ancestor of (or equal to) `i`
//! (Featherstone 2008, sec. 6.2). Bias: `A_0 = (0; -g)`,
//! `A_i = A_p + V_i x S_i u_i`, `f_i = I_i A_i + V_i x* I_i V_i`, forces
//! accumulated to the root, `b_i = S_i . f_i` (sec. 5.3).
//!
//! Partitioned solve: with `F` the free / load-driven coordinates and `C` the
//! locked / prescribed ones (whose `qdd_C` is known),
//! `M_FF qdd_F = tau_F - b_F - M_FC qdd_C` and the reaction the constraint
//! must supply is `r_C = M_CF qdd_F + M_CC qdd_C + b_C - tau_C`.
//!
//! The Cholesky factorisation is a short in-place routine on a preallocated
//! buffer (nalgebra's `Cholesky` takes an owned matrix of the exact size, which
//! would allocate for each partition).

use nalgebra::{DMatrix, DVector};

use crate::error::{Error, Result};

use super::data::{MultibodyData, SpatialVec};
use super::kinematics::{ang, fwd_position, fwd_velocity, lin, spatial};
use super::model::{BodyId, CoordMode, CoordModes, MultibodyModel};
use crate::math::{Pt3, Vec3};

#[inline]
fn cross_motion(v: &SpatialVec, m: &SpatialVec) -> SpatialVec {
    let (w, vo) = (ang(v), lin(v));
    let (mw, mv) = (ang(m), lin(m));
    spatial(w.cross(&mw), w.cross(&mv) + vo.cross(&mw))
}

#[inline]
fn cross_force(v: &SpatialVec, f: &SpatialVec) -> SpatialVec {
    let (w, vo) = (ang(v), lin(v));
    let (n, ff) = (ang(f), lin(f));
    spatial(w.cross(&n) + vo.cross(&ff), w.cross(&ff))
}

/// Joint-space mass matrix into `data.mass` (composite rigid body
/// algorithm). Needs `fwd_position`.
pub fn mass_matrix(model: &MultibodyModel, data: &mut MultibodyData) {
    let nl = model.links.len();
    for i in 0..nl {
        data.composite[i] = data.link_inertia[i];
    }
    for i in (0..nl).rev() {
        if let Some(p) = model.links[i].parent {
            let c = data.composite[i];
            data.composite[p] += c;
        }
    }
    data.mass.fill(0.0);
    for i in 0..nl {
        let Some(ci) = model.links[i].coord else {
            continue;
        };
        let f = data.composite[i] * data.link_s[i];
        data.mass[(ci, ci)] = data.link_s[i].dot(&f);
        let mut j = model.links[i].parent;
        while let Some(jl) = j {
            if let Some(cj) = model.links[jl].coord {
                let m = data.link_s[jl].dot(&f);
                data.mass[(ci, cj)] = m;
                data.mass[(cj, ci)] = m;
            }
            j = model.links[jl].parent;
        }
    }
}

/// Bias forces into `data.bias`: Coriolis/centrifugal, gravity, joint springs
/// and dampers. Needs `fwd_position` and `fwd_velocity`.
pub fn bias_forces(model: &MultibodyModel, data: &mut MultibodyData) {
    let a0 = spatial(nalgebra::Vector3::zeros(), -model.gravity);
    let nl = model.links.len();
    for i in 0..nl {
        let link = &model.links[i];
        let mut a = match link.parent {
            Some(p) => data.link_acc[p],
            None => a0,
        };
        let v = data.link_vel[i];
        if let Some(c) = link.coord {
            a += cross_motion(&v, &(data.link_s[i] * data.u[c]));
        }
        data.link_acc[i] = a;
        let iv = data.link_inertia[i] * v;
        data.link_force[i] = data.link_inertia[i] * a + cross_force(&v, &iv);
    }
    for i in (0..nl).rev() {
        let link = &model.links[i];
        if let Some(c) = link.coord {
            let spec = &model.coords[c].spec;
            data.bias[c] = data.link_s[i].dot(&data.link_force[i])
                + spec.damping * data.u[c]
                + spec.stiffness * (data.q[c] - spec.rest);
        }
        if let Some(p) = link.parent {
            let f = data.link_force[i];
            data.link_force[p] += f;
        }
    }
}

/// Acceleration (world, m/s^2) of the body-fixed point at world `point`
/// when every `qdd` is zero, gravity left out: the velocity-product term
/// `Jdot u` of the point, which a loop-closure constraint needs at the
/// acceleration level. From the spatial acceleration `A` of the body's link
/// (`bias_forces` runs with `qdd = 0` from `A_0 = (0; -g)`): `a_p = a_o + g
/// + alpha x p + omega x v_p`. Needs `bias_forces` at the current `u`.
pub fn point_bias_acceleration(
    model: &MultibodyModel,
    data: &MultibodyData,
    body: BodyId,
    point: &Pt3,
) -> Vec3 {
    let l = model.bodies[body.index()].link;
    let a = data.link_acc[l];
    let v = data.link_vel[l];
    let w = ang(&v);
    let vp = lin(&v) + w.cross(&point.coords);
    lin(&a) + model.gravity + ang(&a).cross(&point.coords) + w.cross(&vp)
}

/// Cholesky-solve the leading `n x n` block of `a` (overwritten by its
/// factor) against `b[..n]` in place. False if the block is not positive
/// definite.
fn cholesky_solve(a: &mut DMatrix<f64>, n: usize, b: &mut DVector<f64>) -> bool {
    for j in 0..n {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= a[(j, k)] * a[(j, k)];
        }
        if !d.is_finite() || d <= 0.0 || d.is_nan() {
            return false;
        }
        let d = d.sqrt();
        a[(j, j)] = d;
        for i in j + 1..n {
            let mut s = a[(i, j)];
            for k in 0..j {
                s -= a[(i, k)] * a[(j, k)];
            }
            a[(i, j)] = s / d;
        }
    }
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= a[(i, k)] * b[k];
        }
        b[i] = s / a[(i, i)];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= a[(k, i)] * b[k];
        }
        b[i] = s / a[(i, i)];
    }
    true
}

fn check_finite(stage: &str, what: &str, v: &DVector<f64>, data: &MultibodyData) -> Result<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::numerical(
            stage,
            format!(
                "non-finite {what} at coordinate {i} (t = {} s, q = {:?}, u = {:?})",
                data.time,
                data.q.as_slice(),
                data.u.as_slice()
            ),
        ));
    }
    Ok(())
}

/// Run every stage and solve `M qdd = tau - bias` for all coordinates free;
/// the result is in `data.qdd` (and returned). `tau` has n entries.
pub fn forward_dynamics<'a>(
    model: &MultibodyModel,
    data: &'a mut MultibodyData,
    tau: &DVector<f64>,
) -> Result<&'a DVector<f64>> {
    let n = model.n_coords();
    assert_eq!(tau.len(), n, "tau must have one entry per coordinate");
    check_finite("forward dynamics", "state q", &data.q, data)?;
    check_finite("forward dynamics", "state u", &data.u, data)?;
    check_finite("forward dynamics", "applied force tau", tau, data)?;
    fwd_position(model, data);
    fwd_velocity(model, data);
    mass_matrix(model, data);
    bias_forces(model, data);
    data.chol.copy_from(&data.mass);
    data.rhs.copy_from(tau);
    data.rhs -= &data.bias;
    if !cholesky_solve(&mut data.chol, n, &mut data.rhs) {
        return Err(Error::numerical(
            "forward dynamics",
            format!(
                "mass matrix not positive definite at q = {:?} (a ball joint at gimbal lock?)",
                data.q.as_slice()
            ),
        ));
    }
    data.qdd.copy_from(&data.rhs);
    check_finite("forward dynamics", "acceleration", &data.qdd, data)?;
    Ok(&data.qdd)
}

/// Write `q` and `u` of locked and prescribed coordinates (prescribed ones at
/// `data.time`). `modes` has n entries.
pub fn apply_modes(model: &MultibodyModel, modes: &CoordModes, data: &mut MultibodyData) {
    assert_eq!(modes.len(), model.n_coords(), "one mode per coordinate");
    for (i, m) in modes.0.iter().enumerate() {
        match m {
            CoordMode::Locked(v) => {
                data.q[i] = *v;
                data.u[i] = 0.0;
            }
            CoordMode::Prescribed(p) => {
                let mo = p(data.time);
                data.q[i] = mo.q;
                data.u[i] = mo.u;
            }
            CoordMode::Free | CoordMode::LoadDriven(_) => {}
        }
    }
}

/// Dynamics with coordinate modes. Applies the modes (`apply_modes`), runs
/// every stage, then solves the partitioned system (module header):
/// `data.qdd` gets the free accelerations and the known accelerations of
/// locked (0) and prescribed coordinates; `data.reaction` the generalised
/// force each locked / prescribed coordinate needs beyond `tau_applied`
/// (zero on free ones). `LoadDriven(f)` adds `f` to `tau_applied`. Returns
/// `(qdd, reaction)`. An implicit integrator can call this per stage: the
/// mass matrix and bias in `data` stay valid after the call.
pub fn constrained_dynamics<'a>(
    model: &MultibodyModel,
    modes: &CoordModes,
    data: &'a mut MultibodyData,
    tau_applied: &DVector<f64>,
) -> Result<(&'a DVector<f64>, &'a DVector<f64>)> {
    let n = model.n_coords();
    assert_eq!(
        tau_applied.len(),
        n,
        "tau must have one entry per coordinate"
    );
    apply_modes(model, modes, data);
    check_finite("constrained dynamics", "state q", &data.q, data)?;
    check_finite("constrained dynamics", "state u", &data.u, data)?;
    check_finite(
        "constrained dynamics",
        "applied force tau",
        tau_applied,
        data,
    )?;
    fwd_position(model, data);
    fwd_velocity(model, data);
    mass_matrix(model, data);
    bias_forces(model, data);

    data.free.clear();
    data.fixed.clear();
    data.tau.copy_from(tau_applied);
    for (i, m) in modes.0.iter().enumerate() {
        match m {
            CoordMode::Free => data.free.push(i),
            CoordMode::LoadDriven(f) => {
                data.tau[i] += f;
                data.free.push(i);
            }
            CoordMode::Locked(_) => {
                data.qdd[i] = 0.0;
                data.fixed.push(i);
            }
            CoordMode::Prescribed(p) => {
                data.qdd[i] = p(data.time).qdd;
                data.fixed.push(i);
            }
        }
    }
    let nf = data.free.len();
    for (a, &i) in data.free.iter().enumerate() {
        let mut r = data.tau[i] - data.bias[i];
        for &k in &data.fixed {
            r -= data.mass[(i, k)] * data.qdd[k];
        }
        data.rhs[a] = r;
        for (b, &j) in data.free.iter().enumerate() {
            data.chol[(a, b)] = data.mass[(i, j)];
        }
    }
    if !cholesky_solve(&mut data.chol, nf, &mut data.rhs) {
        return Err(Error::numerical(
            "constrained dynamics",
            format!(
                "free-coordinate mass matrix not positive definite at q = {:?}",
                data.q.as_slice()
            ),
        ));
    }
    for (a, &i) in data.free.iter().enumerate() {
        data.qdd[i] = data.rhs[a];
    }
    data.reaction.fill(0.0);
    for &k in &data.fixed {
        let mut r = data.bias[k] - data.tau[k];
        for j in 0..n {
            r += data.mass[(k, j)] * data.qdd[j];
        }
        data.reaction[k] = r;
    }
    check_finite("constrained dynamics", "acceleration", &data.qdd, data)?;
    check_finite("constrained dynamics", "reaction", &data.reaction, data)?;
    Ok((&data.qdd, &data.reaction))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_leading_block_and_rejects_indefinite() {
        let mut a = DMatrix::from_row_slice(3, 3, &[4.0, 2.0, 9.0, 2.0, 3.0, 9.0, 9.0, 9.0, 9.0]);
        let mut b = DVector::from_vec(vec![2.0, 5.0, 7.0]);
        assert!(cholesky_solve(&mut a, 2, &mut b));
        // [4 2; 2 3] x = [2 5] -> x = [-0.5, 2]
        assert!((b[0] + 0.5).abs() < 1e-14 && (b[1] - 2.0).abs() < 1e-14);
        assert_eq!(b[2], 7.0);
        let mut a = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let mut b = DVector::from_vec(vec![1.0, 1.0]);
        assert!(!cholesky_solve(&mut a, 2, &mut b));
    }

    #[test]
    fn spatial_cross_products_are_dual() {
        // (v x m) . f = -m . (v x* f) for any v, m, f.
        let v = SpatialVec::new(0.3, -1.0, 0.2, 0.5, 0.1, -0.7);
        let m = SpatialVec::new(-0.2, 0.4, 0.9, 1.1, -0.3, 0.6);
        let f = SpatialVec::new(2.0, 0.5, -1.0, -0.4, 0.8, 0.3);
        let lhs = cross_motion(&v, &m).dot(&f);
        let rhs = -m.dot(&cross_force(&v, &f));
        assert!((lhs - rhs).abs() < 1e-14);
    }
}
