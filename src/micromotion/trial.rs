//! Micromotion of one trial: the component's motion relative to the bone per
//! frame from the loads on it, the largest displacement of each cut plane's
//! sample points from the baseline (the frame of peak quadriceps force), and
//! the same quantity as the lab measured it, through three displacement
//! sensors that see only SI translation, FE and VV rotation.

use nalgebra::Vector6;

use crate::error::{Error, Result};
use crate::lab::micromotion::{micromotion, plane_maxima, CutPlane, FIBROUS_THRESHOLD};
use crate::math::{Pose, Wrench};
use crate::micromotion::design::FixationDesign;
use crate::micromotion::interface::Interface;

/// The load on the femoral component in one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameLoad {
    /// Time, s.
    pub time: f64,
    /// Knee flexion, rad (for the tables).
    pub flexion: f64,
    /// Quadriceps tension, N (selects the baseline frame).
    pub quadriceps: f64,
    /// Sum of the articular loads on the component (tibiofemoral and
    /// patellofemoral contact), force in N and moment about the component
    /// origin in N m, component frame.
    pub wrench: Wrench,
}

/// Micromotion of a trial, per plane and frame.
#[derive(Clone, Debug)]
pub struct Trial {
    pub planes: Vec<String>,
    /// Frame of peak quadriceps force (the baseline).
    pub baseline: usize,
    /// Six-DOF motion of the component relative to the bone per frame, from
    /// the unloaded interface: `[AP, SI, ML]` (m), then rotations about
    /// `[X (VV), Y (IE), Z (FE)]` (rad).
    pub motion: Vec<Vector6<f64>>,
    /// `actual[f][plane]`: largest sample-point displacement from the
    /// baseline pose, m.
    pub actual: Vec<Vec<f64>>,
    /// The same from the three sensors' reconstruction, m.
    pub sensed: Vec<Vec<f64>>,
    /// Largest normal interface stress per frame and plane, Pa.
    pub stress: Vec<Vec<f64>>,
    /// Trial maxima per plane: (value, frame).
    pub actual_max: Vec<(f64, usize)>,
    pub sensed_max: Vec<(f64, usize)>,
}

impl Trial {
    /// Whether the actual trial maximum of plane `k` exceeds the 150 um
    /// fibrous-tissue threshold.
    pub fn exceeds(&self, k: usize) -> bool {
        self.actual_max[k].0 > FIBROUS_THRESHOLD
    }
}

/// Analyse a trial of `frames` on `design` with its `interface`.
pub fn analyse(
    design: &FixationDesign,
    interface: &Interface,
    frames: &[FrameLoad],
) -> Result<Trial> {
    let ctx = format!("micromotion of `{}`", design.name);
    if frames.is_empty() {
        return Err(Error::parameter(ctx, "frames", 0, "at least one frame"));
    }
    for (f, fr) in frames.iter().enumerate() {
        let w = &fr.wrench;
        let finite = w.force.iter().chain(w.moment.iter()).all(|v| v.is_finite())
            && fr.quadriceps.is_finite()
            && fr.time.is_finite();
        if !finite {
            return Err(Error::parameter(
                &ctx,
                format!("frame {f} (t = {} s)", fr.time),
                format!("force {:?}, moment {:?}", w.force, w.moment),
                "finite loads and quadriceps force",
            ));
        }
    }
    let motion: Vec<Vector6<f64>> = frames
        .iter()
        .map(|f| interface.displacement(&f.wrench))
        .collect();
    let poses: Vec<Pose> = motion.iter().map(Interface::pose).collect();
    let quad: Vec<f64> = frames.iter().map(|f| f.quadriceps).collect();
    let planes: Vec<CutPlane> = interface
        .planes
        .iter()
        .map(|p| CutPlane {
            name: p.name.clone(),
            points: p.samples.clone(),
        })
        .collect();
    let readings: Vec<[f64; 3]> = poses
        .iter()
        .map(|t| design.sensors.readings_of_pose(t))
        .collect();
    let sensed = micromotion(&design.sensors, &planes, &readings, &quad)
        .map_err(|e| e.context(ctx.clone()))?;
    let baseline = sensed.baseline_frame;
    let (actual, actual_max) = plane_maxima(&planes, &poses, baseline);
    let stress = motion
        .iter()
        .map(|x| interface.peak_normal_stress(x))
        .collect();
    Ok(Trial {
        planes: planes.into_iter().map(|p| p.name).collect(),
        baseline,
        motion,
        actual,
        sensed: sensed.per_frame,
        stress,
        actual_max,
        sensed_max: sensed.trial_max,
    })
}
