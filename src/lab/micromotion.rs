//! Micromotion of a cementless femoral component from three displacement
//! sensors (DVRT), MODEL_SPEC section 5: per frame, rebuild the component's
//! rigid motion relative to the bone from the three readings, move the
//! digitised cut-plane points with it, and take the largest point
//! displacement per plane; the trial value is the largest over frames, and
//! motion is measured from the pose at peak quadriceps force.
//!
//! Frames and unknowns: everything in the component frame at the sensors'
//! zero (tkr implant frame: +X anterior, +Y superior, +Z lateral). Three
//! sensors resolve three DOF only: SI translation `ty`, flexion-extension
//! rotation `fe` (about +Z) and varus-valgus rotation `vv` (about +X); AP, ML
//! and IE motion are taken as zero (they are not observed). The component
//! pose is `T = (Rz(fe) Rx(vv), (0, ty, 0))`.
//!
//! Measurement model (solved exactly, not linearised): sensor i is fixed to
//! the bone along the line `c_i + l a_i` (`c_i` the contact point at zero,
//! `a_i` its unit axis) and touches a flat wing on the component that at
//! zero passes through `c_i` perpendicular to `a_i`. After the motion the
//! wing passes through `T c_i` with normal `R a_i`; the reading is where the
//! sensor line meets it: `s_i = (T c_i - c_i) . (R a_i) / (a_i . R a_i)`.
//! For small motions this is `s_i = a_i . (t + theta x c_i)` (linear in
//! `ty, vv, fe`); that solution starts a Newton iteration on the exact model,
//! which converges in a few steps for micromotion (um, mrad).
//!
//! Baseline: with `T_f` per frame and `f0` the frame of peak quadriceps
//! force, the micromotion of a cut-plane point `p` is `|T_f p - T_f0 p|`
//! (the baseline is taken on the poses, which is exact; subtracting
//! readings instead agrees to first order).

use nalgebra::{Matrix3, Vector3};

use crate::error::{Error, Result};
use crate::math::{rot_x, rot_z, Pose, Pt3, Vec3};

/// The three sensors at their zero: contact points and unit axes in the
/// component frame, m.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorSetup {
    pub contacts: [Pt3; 3],
    pub axes: [Vec3; 3],
}

/// The three resolved DOF of the component relative to the bone.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ThreeDof {
    /// SI translation, m (+ superior).
    pub ty: f64,
    /// Varus-valgus rotation about +X, rad.
    pub vv: f64,
    /// Flexion-extension rotation about +Z, rad.
    pub fe: f64,
}

impl ThreeDof {
    pub fn pose(&self) -> Pose {
        Pose::from_parts(
            Vec3::new(0.0, self.ty, 0.0).into(),
            rot_z(self.fe) * rot_x(self.vv),
        )
    }
}

/// Smallest reciprocal condition number of the linear sensor matrix accepted.
const MIN_CONDITION: f64 = 1e-6;

impl SensorSetup {
    /// Validate: unit-normalisable axes and a layout that resolves all three
    /// DOF (the linear sensor matrix is well conditioned).
    pub fn new(contacts: [Pt3; 3], axes: [Vec3; 3]) -> Result<SensorSetup> {
        let ctx = "three-sensor setup";
        let mut unit = [Vec3::zeros(); 3];
        for k in 0..3 {
            let n = axes[k].norm();
            if !(n.is_finite() && n > 0.0 && contacts[k].coords.iter().all(|v| v.is_finite())) {
                return Err(Error::parameter(
                    ctx,
                    format!("sensor {k}"),
                    format!("{} along {}", contacts[k], axes[k]),
                    "a finite contact point and a non-zero axis",
                ));
            }
            unit[k] = axes[k] / n;
        }
        let s = SensorSetup {
            contacts,
            axes: unit,
        };
        // Rotation columns carry a lever arm (m): scale them by the largest
        // contact radius so the conditioning test does not depend on units.
        let lever = contacts
            .iter()
            .map(|c| c.coords.norm())
            .fold(0.0, f64::max)
            .max(1e-9);
        let mut m = s.linear_matrix();
        m.column_mut(1).unscale_mut(lever);
        m.column_mut(2).unscale_mut(lever);
        let sv = m.singular_values();
        let (mx, mn) = (sv.max(), sv.min());
        if mn.is_nan() || mn <= MIN_CONDITION * mx {
            return Err(Error::parameter(
                ctx,
                "layout",
                format!("condition {:.1e}", mn / mx),
                "contact points and axes that resolve SI translation, VV and FE rotation (e.g. three SI-axis sensors not on one line in the transverse plane)",
            ));
        }
        Ok(s)
    }

    /// `d s / d (ty, vv, fe)` at zero: row i is
    /// `[a_i . e_y, (c_i x a_i) . e_x, (c_i x a_i) . e_z]`.
    fn linear_matrix(&self) -> Matrix3<f64> {
        let mut m = Matrix3::zeros();
        for k in 0..3 {
            let a = self.axes[k];
            let ca = self.contacts[k].coords.cross(&a);
            m[(k, 0)] = a.y;
            m[(k, 1)] = ca.x;
            m[(k, 2)] = ca.z;
        }
        m
    }

    /// Readings of the exact model for a motion (m).
    pub fn readings(&self, dof: &ThreeDof) -> [f64; 3] {
        self.readings_of_pose(&dof.pose())
    }

    /// Readings of the exact model for any rigid motion of the component
    /// (m): what the sensors show of a six-DOF motion, of which they resolve
    /// only three.
    pub fn readings_of_pose(&self, t: &Pose) -> [f64; 3] {
        std::array::from_fn(|k| {
            let (c, a) = (self.contacts[k], self.axes[k]);
            let n = t.rotation * a;
            (t * c - c).dot(&n) / a.dot(&n)
        })
    }

    /// Solve the exact model for the motion from three readings (m).
    pub fn reconstruct(&self, readings: [f64; 3]) -> Result<ThreeDof> {
        let stage = "three-sensor reconstruction";
        if readings.iter().any(|r| !r.is_finite()) {
            return Err(Error::parameter(
                stage,
                "readings",
                format!("{readings:?}"),
                "finite readings in m",
            ));
        }
        let lin = self.linear_matrix().lu();
        let r = Vector3::from(readings);
        let x0 = lin
            .solve(&r)
            .ok_or_else(|| Error::numerical(stage, "singular sensor layout"))?;
        let mut x = x0;
        let f = |x: &Vector3<f64>| -> Vector3<f64> {
            Vector3::from(self.readings(&ThreeDof {
                ty: x[0],
                vv: x[1],
                fe: x[2],
            })) - r
        };
        let scale = r.norm().max(1e-9);
        for _ in 0..50 {
            let fx = f(&x);
            if fx.norm() <= 1e-14 * scale {
                return Ok(ThreeDof {
                    ty: x[0],
                    vv: x[1],
                    fe: x[2],
                });
            }
            // Central-difference Jacobian: the model is smooth and 3x3.
            let mut j = Matrix3::zeros();
            for c in 0..3 {
                let h = 1e-7 * (1.0 + x[c].abs());
                let mut xp = x;
                let mut xm = x;
                xp[c] += h;
                xm[c] -= h;
                j.set_column(c, &((f(&xp) - f(&xm)) / (2.0 * h)));
            }
            let dx = j.lu().solve(&(-fx)).ok_or_else(|| {
                Error::numerical(
                    stage,
                    "singular Jacobian (motion too large for the sensor layout)",
                )
            })?;
            x += dx;
            if dx.norm() < 1e-15 {
                return Ok(ThreeDof {
                    ty: x[0],
                    vv: x[1],
                    fe: x[2],
                });
            }
        }
        Err(Error::numerical(
            stage,
            format!("no solution for readings {readings:?} m (too large for the sensor geometry?)"),
        ))
    }
}

/// Digitised points of one cut plane in the component frame, m.
#[derive(Clone, Debug, PartialEq)]
pub struct CutPlane {
    pub name: String,
    pub points: Vec<Pt3>,
}

/// Micromotion of a trial.
#[derive(Clone, Debug, PartialEq)]
pub struct Micromotion {
    /// Frame of peak quadriceps force (the baseline).
    pub baseline_frame: usize,
    /// Resolved motion per frame (from the sensors' zero).
    pub dof: Vec<ThreeDof>,
    /// `per_frame[f][plane]`: largest point displacement from the baseline, m.
    pub per_frame: Vec<Vec<f64>>,
    /// Trial maximum per plane, m, and the frame where it occurs.
    pub trial_max: Vec<(f64, usize)>,
}

/// Micromotion per plane and frame from the sensor readings `readings[f]`
/// (m) and the quadriceps force per frame (N).
pub fn micromotion(
    setup: &SensorSetup,
    planes: &[CutPlane],
    readings: &[[f64; 3]],
    quadriceps_force: &[f64],
) -> Result<Micromotion> {
    let ctx = "micromotion";
    if readings.is_empty() || readings.len() != quadriceps_force.len() {
        return Err(Error::parameter(
            ctx,
            "frames",
            format!(
                "{} readings, {} forces",
                readings.len(),
                quadriceps_force.len()
            ),
            "one quadriceps force per frame of readings, at least one frame",
        ));
    }
    if let Some(p) = planes.iter().find(|p| p.points.is_empty()) {
        return Err(Error::parameter(
            ctx,
            format!("plane `{}`", p.name),
            "no points",
            "at least one digitised point",
        ));
    }
    let baseline_frame = quadriceps_force
        .iter()
        .enumerate()
        .filter(|(_, f)| f.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, _)| i)
        .ok_or_else(|| {
            Error::parameter(ctx, "quadriceps force", "no finite value", "finite forces")
        })?;
    let dof: Vec<ThreeDof> = readings
        .iter()
        .enumerate()
        .map(|(f, r)| {
            setup
                .reconstruct(*r)
                .map_err(|e| e.context(format!("frame {f}")))
        })
        .collect::<Result<_>>()?;
    let poses: Vec<Pose> = dof.iter().map(ThreeDof::pose).collect();
    let (per_frame, trial_max) = plane_maxima(planes, &poses, baseline_frame);
    Ok(Micromotion {
        baseline_frame,
        dof,
        per_frame,
        trial_max,
    })
}

/// Per frame and plane, the largest displacement of the plane's points from
/// the pose of frame `baseline` (`per_frame[f][plane]`, m), and the largest
/// over frames per plane with its frame.
pub fn plane_maxima(
    planes: &[CutPlane],
    poses: &[Pose],
    baseline: usize,
) -> (Vec<Vec<f64>>, Vec<(f64, usize)>) {
    let base = poses[baseline];
    let mut trial_max = vec![(0.0, baseline); planes.len()];
    let per_frame = poses
        .iter()
        .enumerate()
        .map(|(f, t)| {
            let row: Vec<f64> = planes
                .iter()
                .map(|pl| {
                    pl.points
                        .iter()
                        .map(|p| (t * p - base * p).norm())
                        .fold(0.0, f64::max)
                })
                .collect();
            for (k, v) in row.iter().enumerate() {
                if *v > trial_max[k].0 {
                    trial_max[k] = (*v, f);
                }
            }
            row
        })
        .collect();
    (per_frame, trial_max)
}

/// Bone-ingrowth threshold of interest: fibrous tissue above it (MODEL_SPEC 5), m.
pub const FIBROUS_THRESHOLD: f64 = 150e-6;
