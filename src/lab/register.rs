//! Implant registration: iterative closest point from digitised surface
//! points to the implant mesh (Besl and McKay 1992) with Horn's closed-form
//! quaternion step (Horn 1987), Levenberg-Marquardt refinement on fiducial
//! points, fit errors, comparison of two registrations, and the digitising
//! wand (tip from three collinear markers).
//!
//! Poses: a registration is `mesh_to_lab`, mapping implant-frame (mesh)
//! coordinates to lab (or cluster) coordinates, `x_lab = T x_mesh`.
//!
//! Horn's step: for point pairs `(p_i, q_i)` centred on their centroids, with
//! `S = sum p_i q_i^T`, the unit quaternion of the best rotation is the
//! eigenvector of the largest eigenvalue of the symmetric 4x4 matrix
//! `N = [[tr S, d^T], [d, S + S^T - tr(S) I]]`, `d = (S23 - S32, S31 - S13,
//! S12 - S21)`; it is always a proper rotation (no reflection case).
//!
//! ICP: transform the points by the current estimate, project each onto the
//! mesh (exact closest point, BVH), solve Horn's step for the pairs and
//! compose; stop when the RMS distance changes by less than `tol`. Point to
//! point ICP converges monotonically but only to the nearest local minimum:
//! a start far from the answer is reported by the acceptance RMS, never
//! returned as a success.
//!
//! Levenberg-Marquardt: residuals `r_i = R m_i + t - q_i` over the increment
//! `(dtheta, dt)` with `T <- (exp(dtheta), dt) T` (rotation about the lab
//! origin); Jacobian rows `[-[T m_i]x, I]`;
//! damping `lambda` multiplied by 10 on a rejected step, divided by 10 on an
//! accepted one.

use nalgebra::{Matrix4, Matrix6, UnitQuaternion, Vector6};

use crate::contact::TargetMesh;
use crate::error::{Error, Result};
use crate::math::{Pose, Pt3, Vec3};

/// Closed-form best rigid transform `q ~ T p` (Horn's quaternion method).
pub fn horn(p: &[Pt3], q: &[Pt3]) -> Result<Pose> {
    if p.len() != q.len() || p.len() < 3 {
        return Err(Error::parameter(
            "Horn quaternion fit",
            "points",
            format!("{} and {}", p.len(), q.len()),
            "the same number of points in both sets, at least three",
        ));
    }
    let n = p.len() as f64;
    let pc = p.iter().fold(Vec3::zeros(), |a, x| a + x.coords) / n;
    let qc = q.iter().fold(Vec3::zeros(), |a, x| a + x.coords) / n;
    let mut s = nalgebra::Matrix3::zeros();
    for (a, b) in p.iter().zip(q) {
        s += (a.coords - pc) * (b.coords - qc).transpose();
    }
    let tr = s.trace();
    let d = Vec3::new(
        s[(1, 2)] - s[(2, 1)],
        s[(2, 0)] - s[(0, 2)],
        s[(0, 1)] - s[(1, 0)],
    );
    let mut m = Matrix4::zeros();
    m[(0, 0)] = tr;
    for i in 0..3 {
        m[(0, i + 1)] = d[i];
        m[(i + 1, 0)] = d[i];
        for j in 0..3 {
            m[(i + 1, j + 1)] = s[(i, j)] + s[(j, i)] - if i == j { tr } else { 0.0 };
        }
    }
    let eig = m.symmetric_eigen();
    let k = (0..4)
        .max_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
        .unwrap_or(0);
    let v = eig.eigenvectors.column(k);
    let quat = nalgebra::Quaternion::new(v[0], v[1], v[2], v[3]);
    if !quat.coords.iter().all(|x| x.is_finite()) || quat.norm() < 1e-12 {
        return Err(Error::numerical(
            "Horn quaternion fit",
            "degenerate point sets",
        ));
    }
    let rot = UnitQuaternion::from_quaternion(quat);
    Ok(Pose::from_parts((qc - rot * pc).into(), rot))
}

/// ICP settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IcpOptions {
    pub max_iterations: usize,
    /// Stop when the RMS distance changes by less than this, m.
    pub tol: f64,
    /// Reject the result if the final RMS distance exceeds this, m.
    pub accept_rms: f64,
}

impl Default for IcpOptions {
    fn default() -> Self {
        IcpOptions {
            max_iterations: 200,
            tol: 1e-9,
            accept_rms: 1e-3,
        }
    }
}

/// Fit errors of surface points against the mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitError {
    /// Mean distance, m.
    pub mean: f64,
    /// Largest distance, m.
    pub max: f64,
    /// Root mean square distance, m.
    pub rms: f64,
}

fn fit_error(d: &[f64]) -> FitError {
    let n = d.len().max(1) as f64;
    FitError {
        mean: d.iter().map(|x| x.abs()).sum::<f64>() / n,
        max: d.iter().fold(0.0, |a: f64, x| a.max(x.abs())),
        rms: (d.iter().map(|x| x * x).sum::<f64>() / n).sqrt(),
    }
}

/// Result of [`icp`].
#[derive(Clone, Debug, PartialEq)]
pub struct IcpResult {
    /// Implant (mesh) frame to lab frame.
    pub mesh_to_lab: Pose,
    pub iterations: usize,
    /// Distances of the points to the mesh at the answer.
    pub error: FitError,
}

/// Distance of each lab point to the mesh placed at `mesh_to_lab`.
pub fn surface_distances(points: &[Pt3], mesh: &TargetMesh, mesh_to_lab: &Pose) -> Vec<f64> {
    let inv = mesh_to_lab.inverse();
    points
        .iter()
        .map(|p| mesh.closest_cold(&(inv * p)).distance.abs())
        .collect()
}

/// Register lab `points` digitised on the implant surface to `mesh`,
/// starting from `initial` (mesh to lab).
pub fn icp(
    points: &[Pt3],
    mesh: &TargetMesh,
    initial: &Pose,
    opts: IcpOptions,
) -> Result<IcpResult> {
    let stage = "ICP registration";
    if points.len() < 3 {
        return Err(Error::parameter(
            stage,
            "points",
            points.len(),
            "at least three surface points",
        ));
    }
    if let Some(i) = points
        .iter()
        .position(|p| !p.coords.iter().all(|v| v.is_finite()))
    {
        return Err(Error::parameter(
            stage,
            format!("point {i}"),
            points[i],
            "finite coordinates",
        ));
    }
    // Estimate lab -> mesh (moves the points onto the fixed mesh).
    let mut lab_to_mesh = initial.inverse();
    let mut prev = f64::INFINITY;
    let mut moved: Vec<Pt3> = Vec::with_capacity(points.len());
    let mut closest: Vec<Pt3> = Vec::with_capacity(points.len());
    for it in 1..=opts.max_iterations {
        moved.clear();
        closest.clear();
        let mut sq = 0.0;
        for p in points {
            let x = lab_to_mesh * p;
            let c = mesh.closest_cold(&x);
            closest.push(x - c.gradient * c.distance);
            moved.push(x);
            sq += c.distance * c.distance;
        }
        let rms = (sq / points.len() as f64).sqrt();
        if (prev - rms).abs() < opts.tol {
            let mesh_to_lab = lab_to_mesh.inverse();
            let error = fit_error(&surface_distances(points, mesh, &mesh_to_lab));
            if error.rms > opts.accept_rms {
                return Err(Error::numerical(
                    stage,
                    format!(
                        "converged to a wrong fit after {it} iterations: RMS distance {:.3} mm exceeds the acceptance {:.3} mm (start closer to the answer, e.g. from fiducials)",
                        error.rms * 1e3,
                        opts.accept_rms * 1e3
                    ),
                ));
            }
            return Ok(IcpResult {
                mesh_to_lab,
                iterations: it,
                error,
            });
        }
        prev = rms;
        let step = horn(&moved, &closest)?;
        lab_to_mesh = step * lab_to_mesh;
    }
    Err(Error::numerical(
        stage,
        format!(
            "did not converge in {} iterations (RMS distance {:.4} mm still changing by more than {:.1e} m per step)",
            opts.max_iterations,
            prev * 1e3,
            opts.tol
        ),
    ))
}

/// Result of [`refine_fiducials`].
#[derive(Clone, Debug, PartialEq)]
pub struct FiducialFit {
    pub mesh_to_lab: Pose,
    pub iterations: usize,
    /// Distance of each transformed model fiducial from its measurement, m.
    pub residuals: Vec<f64>,
    pub error: FitError,
}

/// Levenberg-Marquardt over 3 rotations + 3 translations: model fiducials
/// (mesh frame) to measured fiducials (lab), from `initial`.
pub fn refine_fiducials(
    model: &[Pt3],
    measured: &[Pt3],
    initial: &Pose,
    max_iterations: usize,
) -> Result<FiducialFit> {
    let stage = "fiducial refinement (Levenberg-Marquardt)";
    if model.len() != measured.len() || model.len() < 3 {
        return Err(Error::parameter(
            stage,
            "fiducials",
            format!("{} model, {} measured", model.len(), measured.len()),
            "the same number of model and measured fiducials, at least three",
        ));
    }
    let cost = |pose: &Pose| -> f64 {
        model
            .iter()
            .zip(measured)
            .map(|(m, q)| (pose * m - q).norm_squared())
            .sum()
    };
    let mut pose = *initial;
    let mut c = cost(&pose);
    let mut lambda = 1e-3;
    for it in 1..=max_iterations {
        let mut jtj = Matrix6::zeros();
        let mut jtr = Vector6::zeros();
        for (m, q) in model.iter().zip(measured) {
            let x = (pose * m).coords;
            let r = x - q.coords;
            // The increment rotates about the lab origin: d r / d dtheta = -[x]x, d r / d dt = I.
            let sk = x.cross_matrix();
            let mut j = nalgebra::Matrix3x6::zeros();
            j.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-sk));
            j.fixed_view_mut::<3, 3>(0, 3)
                .copy_from(&nalgebra::Matrix3::identity());
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let grad = jtr.norm();
        if grad < 1e-15 {
            return Ok(finish_fiducials(model, measured, pose, it));
        }
        let mut accepted = false;
        for _ in 0..30 {
            let mut a = jtj;
            for k in 0..6 {
                a[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(delta) = a.cholesky().map(|ch| ch.solve(&(-jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let dr = UnitQuaternion::from_scaled_axis(Vec3::new(delta[0], delta[1], delta[2]));
            let rot = dr * pose.rotation;
            // The rotation increment acts about the lab origin: t moves with it.
            let t = dr * pose.translation.vector + Vec3::new(delta[3], delta[4], delta[5]);
            let trial = Pose::from_parts(t.into(), rot);
            let ct = cost(&trial);
            if ct <= c {
                let small = delta.norm() < 1e-14 || (c - ct) <= 1e-15 * c.max(1e-30);
                pose = trial;
                c = ct;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                if small {
                    return Ok(finish_fiducials(model, measured, pose, it));
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            // No step lowers the cost: a (local) minimum to rounding.
            return Ok(finish_fiducials(model, measured, pose, it));
        }
    }
    Err(Error::numerical(
        stage,
        format!(
            "did not converge in {max_iterations} iterations (RMS residual {:.4} mm)",
            (c / model.len() as f64).sqrt() * 1e3
        ),
    ))
}

fn finish_fiducials(model: &[Pt3], measured: &[Pt3], pose: Pose, iterations: usize) -> FiducialFit {
    let residuals: Vec<f64> = model
        .iter()
        .zip(measured)
        .map(|(m, q)| (pose * m - q).norm())
        .collect();
    let error = fit_error(&residuals);
    FiducialFit {
        mesh_to_lab: pose,
        iterations,
        residuals,
        error,
    }
}

/// Differences between two registrations of the same implant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RegistrationDifference {
    /// Distance between the two placed origins, m.
    pub origin_offset: f64,
    /// Angle between the two placements of the implant's X, Y and Z axes, rad.
    pub axis_angles: [f64; 3],
    /// Angle of the relative rotation, rad.
    pub rotation_angle: f64,
}

/// Compare two registrations (both mesh to lab).
pub fn compare_registrations(a: &Pose, b: &Pose) -> RegistrationDifference {
    let axis = |k: usize| {
        let e = Vec3::ith(k, 1.0);
        let (u, v) = (a.rotation * e, b.rotation * e);
        u.cross(&v).norm().atan2(u.dot(&v))
    };
    RegistrationDifference {
        origin_offset: (a.translation.vector - b.translation.vector).norm(),
        axis_angles: [axis(0), axis(1), axis(2)],
        rotation_angle: a.rotation.angle_to(&b.rotation),
    }
}

/// Collinearity tolerance of the wand's middle marker (MODEL_SPEC 6), m.
pub const WAND_COLLINEAR_TOL: f64 = 0.5e-3;

/// Tip of a digitising wand: three markers on the wand's axis (`m1` far from
/// the tip, `m3` nearest), tip `offset` m beyond `m3` along `m1 -> m3`.
/// The frame is rejected unless `m2` is within `tol` of the line m1-m3.
pub fn wand_tip(m: [Pt3; 3], offset: f64, tol: f64) -> Result<Pt3> {
    let stage = "digitising wand";
    let axis = m[2] - m[0];
    if axis.norm() < 1e-6 {
        return Err(Error::parameter(
            stage,
            "markers",
            "first and third coincide",
            "distinct markers",
        ));
    }
    let u = axis.normalize();
    let w = m[1] - m[0];
    let off_line = (w - u * w.dot(&u)).norm();
    if off_line > tol {
        return Err(Error::numerical(
            stage,
            format!(
                "middle marker {:.3} mm off the line through the others (acceptance {:.3} mm): markers moved or misidentified",
                off_line * 1e3,
                tol * 1e3
            ),
        ));
    }
    Ok(m[2] + u * offset)
}

/// Tip of a static wand trial: every frame must pass the collinearity check;
/// returns the mean tip and the largest distance of a frame's tip from it.
pub fn wand_static(frames: &[[Pt3; 3]], offset: f64, tol: f64) -> Result<(Pt3, f64)> {
    if frames.is_empty() {
        return Err(Error::parameter(
            "digitising wand",
            "frames",
            0,
            "at least one frame",
        ));
    }
    let tips: Vec<Pt3> = frames
        .iter()
        .enumerate()
        .map(|(f, m)| wand_tip(*m, offset, tol).map_err(|e| e.context(format!("frame {f}"))))
        .collect::<Result<_>>()?;
    let mean = Pt3::from(tips.iter().fold(Vec3::zeros(), |a, t| a + t.coords) / tips.len() as f64);
    let spread = tips.iter().map(|t| (t - mean).norm()).fold(0.0, f64::max);
    Ok((mean, spread))
}

/// Wand tips through a marker trial.
#[derive(Clone, Debug, PartialEq)]
pub struct WandTrial {
    /// Tip per frame; `None` where a marker is missing or the frame failed
    /// the collinearity check.
    pub tips: Vec<Option<Pt3>>,
    /// Frames without a tip and why.
    pub rejected: Vec<(usize, String)>,
}

/// Tip of the wand (markers `names`, `m1` far from the tip, `m3` nearest)
/// in every frame of a trial; frames that cannot give a tip are listed.
pub fn wand_trial(
    data: &crate::lab::trc::MarkerData,
    names: &[String; 3],
    offset: f64,
    tol: f64,
) -> Result<WandTrial> {
    let ctx = "digitising wand";
    let idx: Vec<usize> = names
        .iter()
        .map(|n| data.require_marker(n, ctx))
        .collect::<Result<_>>()?;
    let mut out = WandTrial {
        tips: Vec::with_capacity(data.num_frames()),
        rejected: Vec::new(),
    };
    for (f, row) in data.positions.iter().enumerate() {
        match (row[idx[0]], row[idx[1]], row[idx[2]]) {
            (Some(a), Some(b), Some(c)) => match wand_tip([a, b, c], offset, tol) {
                Ok(t) => out.tips.push(Some(t)),
                Err(e) => {
                    out.tips.push(None);
                    out.rejected.push((f, e.to_string()));
                }
            },
            _ => {
                out.tips.push(None);
                out.rejected
                    .push((f, "a wand marker is missing".to_string()));
            }
        }
    }
    Ok(out)
}
