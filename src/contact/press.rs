//! Seating: press the femoral component onto the insert at a flexion angle
//! under an axial load, the one-degree-of-freedom (superior-inferior)
//! equilibrium F_contact,y(y) = W, solved by safeguarded Newton iterations
//! with the analytic contact stiffness (K_yy) inside a bisection bracket.

use crate::contact::{ContactPair, ContactResult, SearchMode, SearchState};
use crate::error::{require_non_negative, Error, Result};
use crate::math::{Pose, Pt3, Vec3, Velocity};

/// How far below the first touch (m) the seating starts, and its first step
/// down when that finds no contact yet: a light contact, well inside the
/// elastic foundation's range.
const TOUCH_PROBE: f64 = 2e-5;

/// The femur's pose at `flexion` (rad) about the axis (point, unit direction
/// in the femoral frame), lifted by `y` along +Y.
pub fn femur_pose(axis: &(Pt3, Vec3), flexion: f64, y: f64) -> Pose {
    let (p, d) = axis;
    let rot =
        nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(*d), flexion);
    // Rotate about the axis point, then translate.
    let about = Pose::from_parts(nalgebra::Translation3::from(p.coords - rot * p.coords), rot);
    Pose::translation(0.0, y, 0.0) * about
}

/// Result of [`press`].
#[derive(Clone, Debug)]
pub struct Seated {
    /// SI position of the femur (its frame's y offset), m.
    pub y: f64,
    /// Femur pose at equilibrium.
    pub pose: Pose,
    pub contact: ContactResult,
    pub iterations: usize,
}

/// Find the femur's SI position at which the contact carries `load` newtons
/// (compressive, along +Y on the femur) at flexion angle `flexion` (rad).
pub fn press(pair: &ContactPair, axis: &(Pt3, Vec3), flexion: f64, load: f64) -> Result<Seated> {
    press_with(pair, axis, flexion, load, &mut pair.new_state())
}

/// [`press`] with the caller's warm search state (a simulation that goes on
/// from the seat keeps its warm start; the state stays exact for any
/// sequence of poses).
pub fn press_with(
    pair: &ContactPair,
    axis: &(Pt3, Vec3),
    flexion: f64,
    load: f64,
    state: &mut SearchState,
) -> Result<Seated> {
    if !flexion.is_finite() {
        return Err(Error::parameter(
            "press",
            "flexion",
            flexion,
            "a finite angle",
        ));
    }
    press_lifted(pair, &|y| femur_pose(axis, flexion, y), load, state)
}

/// [`press_with`] for any femoral pose: `lift(y)` is the femur lifted by
/// `y` along the insert's +Y (the pose to seat is `lift(0)` moved in SI).
/// Safeguarded Newton on y with the analytic stiffness `K_yy`, bisection
/// where Newton leaves the bracket.
pub fn press_lifted(
    pair: &ContactPair,
    lift: &dyn Fn(f64) -> Pose,
    load: f64,
    state: &mut SearchState,
) -> Result<Seated> {
    require_non_negative("press", "load", load)?;
    let layer = pair.layer();
    let top = layer
        .points
        .iter()
        .map(|p| p.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let bottom = layer
        .points
        .iter()
        .map(|p| p.y)
        .fold(f64::INFINITY, f64::min);
    let rotated = lift(0.0);
    let low = pair
        .target()
        .mesh()
        .vertices()
        .iter()
        .map(|v| (rotated * v).y)
        .fold(f64::INFINITY, f64::min);
    // Above `hi` nothing touches; below `lo` the femur is deep in the insert.
    let mut hi = top - low + 1e-3;
    let mut lo = bottom - low - 5e-3;
    let mut out = pair.new_result();
    let base = Pose::identity();
    let mut eval = |y: f64, out: &mut ContactResult| -> Result<f64> {
        pair.evaluate(
            state,
            out,
            &lift(y),
            &Velocity::ZERO,
            &base,
            &Velocity::ZERO,
            SearchMode::Warm,
        )?;
        Ok(out.force_on_target.y - load)
    };
    let cannot_carry = || {
        Error::numerical(
            "press",
            format!("the contact cannot carry {load} N even with the femur {:.1} mm into the insert; check the spring stiffness and that the implant surfaces face each other", (top - bottom + 6e-3) * 1e3),
        )
    };
    // The deep end of the bracket is checked only when the iterations come
    // near it (a full evaluation with every spring engaged is costly).
    let mut lo_checked = false;
    // Start just below first touch: how far the femur must come down from
    // `hi` before a spring reaches its surface, by a ray from every spring
    // along the lift in the femur's frame. Why: bisecting from `hi` lands
    // deep in the insert, where every spring engages and one evaluation
    // costs tens of light ones. Until contact is found the iterations then
    // step down from there by doubling steps (never bisecting into the
    // deep end).
    let touch = {
        let from = lift(hi).inverse();
        let up = from.rotation * Vec3::y();
        layer
            .points
            .iter()
            .filter_map(|p| pair.target().ray_hit(&(from * p), &up, hi - lo))
            .fold(f64::INFINITY, f64::min)
    };
    let mut probe = TOUCH_PROBE;
    let mut y = if touch.is_finite() {
        (hi - touch - probe).clamp(lo, hi)
    } else {
        hi
    };
    let tol_f = 1e-6 * load.max(1.0);
    for it in 0..200 {
        if !lo_checked && y - lo < 1e-4 {
            if eval(lo, &mut out)? < 0.0 {
                return Err(cannot_carry());
            }
            lo_checked = true;
        }
        let mut r = eval(y, &mut out)?;
        if r.abs() > tol_f && (hi - lo) < 1e-12 && !lo_checked {
            if eval(lo, &mut out)? < 0.0 {
                return Err(cannot_carry());
            }
            r = eval(y, &mut out)?;
        }
        if r.abs() <= tol_f || (hi - lo) < 1e-12 {
            let pose = lift(y);
            return Ok(Seated {
                y,
                pose,
                contact: out,
                iterations: it + 1,
            });
        }
        if r > 0.0 {
            lo = y;
            lo_checked = true;
        } else {
            hi = y;
        }
        // Newton step with the analytic stiffness: dF/dy = -K_yy.
        let kyy = out.stiffness[(1, 1)];
        let newton = if kyy > 0.0 {
            y + r / kyy
        } else if !lo_checked {
            // Nothing touches yet and nothing has been found to: on down.
            probe *= 2.0;
            y - probe
        } else {
            f64::NAN
        };
        y = if newton > lo && newton < hi {
            newton
        } else {
            0.5 * (lo + hi)
        };
    }
    Err(Error::numerical(
        "press",
        format!("no equilibrium after 200 iterations (bracket {lo} .. {hi} m)"),
    ))
}

/// Like [`press`], with the femur also free in varus-valgus (rotation about
/// the AP axis X through the femur's origin, where the load acts): the
/// two-DOF equilibrium F_y = load, M_x = 0, by Newton iterations on the 2x2
/// block of the analytic contact stiffness, started from the SI seat.
/// Returns the seat and the VV angle (rad) it settled at.
pub fn press_free_vv(
    pair: &ContactPair,
    axis: &(Pt3, Vec3),
    flexion: f64,
    load: f64,
) -> Result<(Seated, f64)> {
    let first = press(pair, axis, flexion, load)?;
    let mut pose = first.pose;
    let mut vv = 0.0;
    let mut state = pair.new_state();
    let mut out = pair.new_result();
    let base = Pose::identity();
    let tol_f = 1e-6 * load.max(1.0);
    let tol_m = tol_f * 1e-2;
    for it in 0..200 {
        pair.evaluate(
            &mut state,
            &mut out,
            &pose,
            &Velocity::ZERO,
            &base,
            &Velocity::ZERO,
            SearchMode::Warm,
        )?;
        let rf = out.force_on_target.y - load;
        let rm = out.moment_on_target.x;
        if rf.abs() <= tol_f && rm.abs() <= tol_m {
            let y = pose.translation.y;
            return Ok((
                Seated {
                    y,
                    pose,
                    contact: out,
                    iterations: first.iterations + it + 1,
                },
                vv,
            ));
        }
        let k = &out.stiffness;
        let (a, b, c, d) = (k[(1, 1)], k[(1, 3)], k[(3, 1)], k[(3, 3)]);
        let det = a * d - b * c;
        if !(det.is_finite() && det.abs() > 0.0) {
            return Err(Error::numerical(
                "press (SI + VV)",
                format!("contact has no varus-valgus stiffness at {:.2} deg flexion (one condyle or none in contact)", flexion.to_degrees()),
            ));
        }
        // -K dq = target - W  =>  dq = K^-1 r, limited to keep Newton inside
        // the contact's linear range.
        let mut dy = (d * rf - b * rm) / det;
        let mut dphi = (-c * rf + a * rm) / det;
        let scale = (2e-4 / dy.abs().max(1e-300))
            .min(0.01 / dphi.abs().max(1e-300))
            .min(1.0);
        dy *= scale;
        dphi *= scale;
        let o = pose.translation.vector;
        let rot = crate::math::rot_x(dphi);
        let about = Pose::from_parts(nalgebra::Translation3::from(o - rot * o), rot);
        pose = about * Pose::translation(0.0, dy, 0.0) * pose;
        vv += dphi;
    }
    Err(Error::numerical(
        "press (SI + VV)",
        "no equilibrium after 200 Newton iterations",
    ))
}
