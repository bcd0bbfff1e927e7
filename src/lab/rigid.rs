//! Least-squares rigid transform of a marker cluster (Challis 1995; Kabsch
//! 1976; Arun, Huang and Blostein 1987) and Euler ZYX angles.
//!
//! Given local marker coordinates `p_i` (the cluster's definition, e.g. from
//! a static trial) and measured positions `q_i`, find the rotation `R` and
//! translation `t` minimising `sum w_i |R p_i + t - q_i|^2`:
//! centre both sets on their weighted centroids, form the cross-covariance
//! `H = sum w_i (p_i - p0)(q_i - q0)^T = U S V^T`, and take
//! `R = V diag(1, 1, d) U^T` with `d = sign det(V U^T)`. The `d` factor is
//! the reflection case: without it a planar or noisy cluster can give an
//! improper "rotation" (det -1, a mirror image); with it the result is the
//! best proper rotation (Umeyama 1991). `t = q0 - R p0`.
//!
//! A cluster needs three non-collinear visible markers; a frame with fewer is
//! reported as missing, never filled in.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use crate::error::{Error, Result};
use crate::lab::trc::MarkerData;
use crate::math::{Pose, Pt3, Vec3};

/// Result of one rigid fit.
#[derive(Clone, Debug, PartialEq)]
pub struct RigidFit {
    /// Maps local coordinates to measured ones: `q = pose * p`.
    pub pose: Pose,
    /// Distance of each fitted point from its measurement, m.
    pub residuals: Vec<f64>,
    /// Root mean square of the residuals, m.
    pub rms: f64,
    /// Whether the unconstrained solution was a reflection and was corrected
    /// to the nearest proper rotation.
    pub reflection_corrected: bool,
}

/// Relative size of the second singular value of the local cluster's spread
/// below which the markers count as collinear (no orientation about the line).
pub const COLLINEAR_TOL: f64 = 1e-6;

/// Least-squares rigid transform from `local` to `measured` points with
/// optional weights (equal when `None`).
pub fn fit_rigid(local: &[Pt3], measured: &[Pt3], weights: Option<&[f64]>) -> Result<RigidFit> {
    let ctx = "rigid fit";
    if local.len() != measured.len() {
        return Err(Error::parameter(
            ctx,
            "measured points",
            measured.len(),
            format!("one per local point ({})", local.len()),
        ));
    }
    if local.len() < 3 {
        return Err(Error::parameter(
            ctx,
            "points",
            local.len(),
            "at least three non-collinear points",
        ));
    }
    let w: Vec<f64> = match weights {
        Some(w) => {
            if w.len() != local.len() || w.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(Error::parameter(
                    ctx,
                    "weights",
                    format!("{w:?}"),
                    "one finite non-negative weight per point",
                ));
            }
            w.to_vec()
        }
        None => vec![1.0; local.len()],
    };
    for (i, (p, q)) in local.iter().zip(measured).enumerate() {
        if !(p
            .coords
            .iter()
            .chain(q.coords.iter())
            .all(|v| v.is_finite()))
        {
            return Err(Error::parameter(
                ctx,
                format!("point {i}"),
                format!("{p} -> {q}"),
                "finite coordinates",
            ));
        }
    }
    let wsum: f64 = w.iter().sum();
    if wsum <= 0.0 {
        return Err(Error::parameter(
            ctx,
            "weights",
            "all zero",
            "a positive total weight",
        ));
    }
    let p0 = local
        .iter()
        .zip(&w)
        .fold(Vec3::zeros(), |a, (p, wi)| a + p.coords * *wi)
        / wsum;
    let q0 = measured
        .iter()
        .zip(&w)
        .fold(Vec3::zeros(), |a, (q, wi)| a + q.coords * *wi)
        / wsum;
    let mut h = Matrix3::zeros();
    let mut spread = Matrix3::zeros();
    for ((p, q), wi) in local.iter().zip(measured).zip(&w) {
        let dp = p.coords - p0;
        h += *wi * dp * (q.coords - q0).transpose();
        spread += *wi * dp * dp.transpose();
    }
    // Collinearity is a property of the cluster definition: check its spread.
    let sv = spread.symmetric_eigen().eigenvalues;
    let mut s = [sv[0].max(0.0), sv[1].max(0.0), sv[2].max(0.0)];
    s.sort_by(|a, b| b.total_cmp(a));
    if s[0] <= 0.0 || s[1].sqrt() < COLLINEAR_TOL * s[0].sqrt() {
        return Err(Error::parameter(
            ctx,
            "points",
            format!("{} points", local.len()),
            "points that are not collinear (the cluster has no orientation about their line)",
        ));
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
    let v = vt.transpose();
    let d = (v * u.transpose()).determinant();
    let reflection_corrected = d < 0.0;
    // The sign flip goes on the singular direction of the smallest singular
    // value (found explicitly: the order of nalgebra's values is not relied on).
    let sig = svd.singular_values;
    let kmin = (0..3)
        .min_by(|&a, &b| sig[a].total_cmp(&sig[b]))
        .unwrap_or(2);
    let mut corr = Matrix3::identity();
    if reflection_corrected {
        corr[(kmin, kmin)] = -1.0;
    }
    let r = v * corr * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = q0 - rot * p0;
    let pose = Pose::from_parts(t.into(), rot);
    let residuals: Vec<f64> = local
        .iter()
        .zip(measured)
        .map(|(p, q)| (pose * p - q).norm())
        .collect();
    let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
    Ok(RigidFit {
        pose,
        residuals,
        rms,
        reflection_corrected,
    })
}

/// A marker cluster: marker names and their coordinates in the segment's
/// local frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Cluster {
    pub name: String,
    pub markers: Vec<String>,
    pub local: Vec<Pt3>,
}

impl Cluster {
    /// Define a cluster from one frame of a (static) trial: local
    /// coordinates are the lab coordinates of that frame, so the fitted pose
    /// of a later frame is its motion from the static pose.
    pub fn from_frame(
        name: &str,
        data: &MarkerData,
        markers: &[String],
        frame: usize,
    ) -> Result<Cluster> {
        let ctx = format!("cluster `{name}`");
        if frame >= data.num_frames() {
            return Err(Error::parameter(
                &ctx,
                "frame",
                frame,
                format!("a frame index below {}", data.num_frames()),
            ));
        }
        let mut local = Vec::with_capacity(markers.len());
        for m in markers {
            let i = data.require_marker(m, &ctx)?;
            local.push(data.positions[frame][i].ok_or_else(|| {
                Error::parameter(
                    &ctx,
                    format!("marker `{m}`"),
                    "missing",
                    format!("visible in the reference frame {frame}"),
                )
            })?);
        }
        Ok(Cluster {
            name: name.to_string(),
            markers: markers.to_vec(),
            local,
        })
    }
}

/// Per-frame poses of a cluster through a trial.
#[derive(Clone, Debug, PartialEq)]
pub struct ClusterTrack {
    /// Pose of the cluster's local frame in the lab; `None` where fewer than
    /// three markers were visible.
    pub poses: Vec<Option<Pose>>,
    /// RMS residual per frame, m (NaN where the pose is missing).
    pub rms: Vec<f64>,
    /// Frames with too few visible markers.
    pub missing_frames: Vec<usize>,
}

/// Fit the cluster in every frame of a trial with the visible markers.
pub fn track_cluster(data: &MarkerData, cluster: &Cluster) -> Result<ClusterTrack> {
    let ctx = format!("cluster `{}`", cluster.name);
    let idx: Vec<usize> = cluster
        .markers
        .iter()
        .map(|m| data.require_marker(m, &ctx))
        .collect::<Result<_>>()?;
    let mut track = ClusterTrack {
        poses: Vec::with_capacity(data.num_frames()),
        rms: Vec::with_capacity(data.num_frames()),
        missing_frames: Vec::new(),
    };
    for (f, row) in data.positions.iter().enumerate() {
        let (mut p, mut q) = (Vec::new(), Vec::new());
        for (k, &i) in idx.iter().enumerate() {
            if let Some(m) = row[i] {
                p.push(cluster.local[k]);
                q.push(m);
            }
        }
        if p.len() < 3 {
            track.poses.push(None);
            track.rms.push(f64::NAN);
            track.missing_frames.push(f);
            continue;
        }
        let fit = fit_rigid(&p, &q, None).map_err(|e| e.context(format!("{ctx}, frame {f}")))?;
        track.poses.push(Some(fit.pose));
        track.rms.push(fit.rms);
    }
    Ok(track)
}

/// Rotation `Rz(z) Ry(y) Rx(x)` (rotations about the body z, then the new y,
/// then the new x axis; equivalently fixed x, y, z).
pub fn from_euler_zyx(z: f64, y: f64, x: f64) -> UnitQuaternion<f64> {
    crate::math::rot_z(z) * crate::math::rot_y(y) * crate::math::rot_x(x)
}

/// Angles `(z, y, x)` with `R = Rz(z) Ry(y) Rx(x)`, `y` in [-pi/2, pi/2].
/// At gimbal lock (`|y| = pi/2`) only `z - x` (or `z + x`) is defined; `x`
/// is then set to 0.
pub fn euler_zyx(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let r = q.to_rotation_matrix();
    let m = r.matrix();
    // R = [cz cy, ., .; sz cy, ., .; -sy, cy sx, cy cx]
    let sy = (-m[(2, 0)]).clamp(-1.0, 1.0);
    let y = sy.asin();
    let cy = (m[(0, 0)].powi(2) + m[(1, 0)].powi(2)).sqrt();
    if cy > 1e-12 {
        let z = m[(1, 0)].atan2(m[(0, 0)]);
        let x = m[(2, 1)].atan2(m[(2, 2)]);
        (z, y, x)
    } else {
        // Gimbal lock: R = Rz(z) Ry(+-pi/2) with x = 0; read z from the second column.
        let z = (-m[(0, 1)]).atan2(m[(1, 1)]);
        (z, y, 0.0)
    }
}
