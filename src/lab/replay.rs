//! Replay of measured knee kinematics on the simulated implant: the
//! tibiofemoral Grood-Suntay coordinates of a trial (e.g. from
//! [`crate::lab::trial::joint_angles`]) drive the femoral component against
//! the insert, and the elastic-foundation contact of the implant model
//! ([`crate::contact::ContactPair`]) gives the contact force, area, peak
//! pressure and centre of pressure per region and frame.
//!
//! Frames: the tibial anatomical frame is the insert frame; the femoral
//! anatomical frame is the femoral component's frame moved to its flexion
//! axis point (the JCS flexion axis e1 is the implant's flexion axis, which
//! must be the femoral +Z). The tibia's pose in the femur from the measured
//! coordinates is `P = compose(identity, k)` (right-knee convention: the
//! coordinates are anatomical, so a left-knee trial replays on the
//! right-knee implant model as its mirror image); the femoral component in
//! the insert frame is then `P^-1 (translation -axis_point)`.
//!
//! Measured and model origins differ by an unknown SI offset (the marker
//! landmarks are not the implant's origins), so the replay is seated once:
//! at the first frame the femur is lowered along the insert's +Y until the
//! contact carries `seat_load` (Newton on the analytic stiffness K_yy inside a
//! bisection bracket), and that offset is kept for the whole trial. The
//! contact force then follows the measured motion: a replay of kinematics,
//! not a simulation of the rig's loads.

use crate::contact::{ContactPair, RegionSummary, SearchMode, SearchState};
use crate::error::{Error, Result};
use crate::lab::jcs::{tibiofemoral_compose, Side, TibiofemoralAngles};
use crate::math::{Pose, Pt3, Vec3, Velocity};

/// Femoral component pose in the insert frame for measured coordinates `k`,
/// lifted by `si_offset` m along the insert's +Y.
pub fn femoral_pose(k: &TibiofemoralAngles, axis_point: &Pt3, si_offset: f64) -> Pose {
    let tibia_in_femur = tibiofemoral_compose(&Pose::identity(), k, Side::Right);
    Pose::translation(0.0, si_offset, 0.0)
        * tibia_in_femur.inverse()
        * Pose::translation(-axis_point.x, -axis_point.y, -axis_point.z)
}

/// SI offset at which the contact carries `load` N (upwards on the femur)
/// with the femur at `pose` lifted by the offset.
pub fn seat_under_load(
    pair: &ContactPair,
    pose: &Pose,
    load: f64,
    state: &mut SearchState,
) -> Result<f64> {
    let stage = "replay seating";
    if !(load.is_finite() && load > 0.0) {
        return Err(Error::parameter(
            stage,
            "seat_load",
            load,
            "a positive load in N",
        ));
    }
    crate::contact::press::press_lifted(
        pair,
        &|y| Pose::translation(0.0, y, 0.0) * pose,
        load,
        state,
    )
    .map(|seated| seated.y)
    .map_err(|e| e.context(stage))
}

/// Contact of one replayed frame.
#[derive(Clone, Debug)]
pub struct ReplayFrame {
    pub time: f64,
    /// Femoral component pose in the insert frame.
    pub femur: Pose,
    /// Contact force on the femoral component, insert frame, N.
    pub force: Vec3,
    pub engaged: usize,
    pub regions: Vec<RegionSummary>,
}

/// Replay of a trial.
#[derive(Clone, Debug)]
pub struct Replay {
    /// SI offset found at the first frame, m.
    pub si_offset: f64,
    pub frames: Vec<ReplayFrame>,
}

/// Replay measured tibiofemoral coordinates `(time, k)` on a contact pair
/// whose target is the femoral component with flexion axis `(point, dir)`.
/// Frames with non-finite coordinates (untracked) are skipped and listed by
/// the caller from the input; the first frame must be finite.
pub fn replay(
    pair: &ContactPair,
    axis: &(Pt3, Vec3),
    kinematics: &[(f64, TibiofemoralAngles)],
    seat_load: f64,
) -> Result<Replay> {
    let stage = "replay";
    let (p, d) = axis;
    if (d.normalize() - Vec3::z()).norm() > 1e-9 {
        return Err(Error::parameter(
            stage,
            "flexion axis",
            format!("{d:?}"),
            "the femoral +Z (the JCS flexion axis); other axes need a registration of the femoral frame",
        ));
    }
    let finite = |k: &TibiofemoralAngles| {
        [
            k.flexion,
            k.adduction,
            k.internal_rotation,
            k.lateral,
            k.anterior,
            k.superior,
        ]
        .iter()
        .all(|v| v.is_finite())
    };
    let first = kinematics
        .first()
        .ok_or_else(|| Error::parameter(stage, "frames", 0, "at least one frame"))?;
    if !finite(&first.1) {
        return Err(Error::parameter(
            stage,
            "frame 0",
            "not tracked (NaN)",
            "finite coordinates in the first frame (the seating frame)",
        ));
    }
    let mut state = pair.new_state();
    let si_offset = seat_under_load(pair, &femoral_pose(&first.1, p, 0.0), seat_load, &mut state)?;
    let mut out = pair.new_result();
    let mut frames = Vec::with_capacity(kinematics.len());
    for (f, (t, k)) in kinematics.iter().enumerate() {
        if !finite(k) {
            continue;
        }
        let femur = femoral_pose(k, p, si_offset);
        pair.evaluate(
            &mut state,
            &mut out,
            &femur,
            &Velocity::ZERO,
            &Pose::identity(),
            &Velocity::ZERO,
            SearchMode::Warm,
        )
        .map_err(|e| e.context(format!("{stage}, frame {f}")))?;
        frames.push(ReplayFrame {
            time: *t,
            femur,
            force: out.force_on_target,
            engaged: out.engaged,
            regions: out.regions.clone(),
        });
    }
    Ok(Replay { si_offset, frames })
}
