//! Seating: press the femoral component onto the insert at a flexion angle
//! under an axial load, the one-degree-of-freedom (superior-inferior)
//! equilibrium F_contact,y(y) = W, solved by safeguarded Newton iterations
//! with the analytic contact stiffness (K_yy) inside a bisection bracket.

use crate::contact::{ContactPair, ContactResult, SearchMode};
use crate::error::{require_non_negative, Error, Result};
use crate::math::{Pose, Pt3, Vec3, Velocity};

/// The femur's pose at `flexion` (rad) about the axis (point, unit direction
/// in the femoral frame), lifted by `y` along +Y.
pub fn femur_pose(axis: &(Pt3, Vec3), flexion: f64, y: f64) -> Pose {
    let (p, d) = axis;
    let rot = nalgebra::UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(*d), flexion);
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
    require_non_negative("press", "load", load)?;
    if !flexion.is_finite() {
        return Err(Error::parameter("press", "flexion", flexion, "a finite angle"));
    }
    let layer = pair.layer();
    let top = layer.points.iter().map(|p| p.y).fold(f64::NEG_INFINITY, f64::max);
    let bottom = layer.points.iter().map(|p| p.y).fold(f64::INFINITY, f64::min);
    let rotated = femur_pose(axis, flexion, 0.0);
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
    let mut state = pair.new_state();
    let mut out = pair.new_result();
    let base = Pose::identity();
    let mut eval = |y: f64, out: &mut ContactResult| -> Result<f64> {
        pair.evaluate(&mut state, out, &femur_pose(axis, flexion, y), &Velocity::ZERO, &base, &Velocity::ZERO, SearchMode::Warm)?;
        Ok(out.force_on_target.y - load)
    };
    if eval(lo, &mut out)? < 0.0 {
        return Err(Error::numerical(
            "press",
            format!("the contact cannot carry {load} N even with the femur {:.1} mm into the insert; check the spring stiffness and that the implant surfaces face each other", (top - bottom + 6e-3) * 1e3),
        ));
    }
    let mut y = hi;
    let tol_f = 1e-6 * load.max(1.0);
    for it in 0..200 {
        let r = eval(y, &mut out)?;
        if r.abs() <= tol_f || (hi - lo) < 1e-12 {
            let pose = femur_pose(axis, flexion, y);
            return Ok(Seated { y, pose, contact: out, iterations: it + 1 });
        }
        if r > 0.0 {
            lo = y;
        } else {
            hi = y;
        }
        // Newton step with the analytic stiffness: dF/dy = -K_yy.
        let kyy = out.stiffness[(1, 1)];
        let newton = if kyy > 0.0 { y + r / kyy } else { f64::NAN };
        y = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
    }
    Err(Error::numerical("press", format!("no equilibrium after 200 iterations (bracket {lo} .. {hi} m)")))
}
