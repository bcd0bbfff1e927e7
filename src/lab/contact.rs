//! Contact from measured kinematics: with the insert and the femoral
//! component registered and placed in a measured pose, the signed distance
//! of every insert vertex to the femoral surface, contact where it is below
//! a detection threshold, contact area per region, and least-squares
//! calibration of the threshold against measured contact areas (pressure
//! film).
//!
//! Area: each vertex carries one third of the area of every triangle around
//! it (the areas sum to the mesh area). The contact area of a region is
//! `sum over its triangles of A_t / 3 x (number of contacted corners)`, so
//! region areas add up to the total.
//!
//! Threshold calibration: the area `A(h) = sum_v a_v [d_v < h]` is a
//! non-decreasing step function of the threshold `h` that only changes at
//! the vertex distances. The least-squares threshold over cases k,
//! `min_h sum_k (A_k(h) - A_k,measured)^2`, is therefore found exactly by a
//! sweep over the sorted distances (the objective is constant between
//! them); the middle of the best interval is returned.

use crate::contact::TargetMesh;
use crate::error::{Error, Result};
use crate::geometry::{Mesh, RegionMap};
use crate::math::Pose;

/// Detection threshold of the original lab analysis (MODEL_SPEC 6), m.
pub const DEFAULT_THRESHOLD: f64 = 0.86e-3;

/// One third of the area of each triangle around each vertex, m^2.
pub fn vertex_areas(mesh: &Mesh) -> Vec<f64> {
    let mut a = vec![0.0; mesh.vertices().len()];
    for (tri, area) in mesh.triangles().iter().zip(mesh.face_areas()) {
        for &i in tri {
            a[i as usize] += area / 3.0;
        }
    }
    a
}

/// Signed distance (m, negative = inside the femoral component) of every
/// insert vertex to the femoral surface, both meshes placed in the lab by
/// their poses (mesh frame to lab).
pub fn vertex_distances(
    insert: &Mesh,
    insert_pose: &Pose,
    femoral: &TargetMesh,
    femoral_pose: &Pose,
) -> Vec<f64> {
    let to_femoral = femoral_pose.inverse() * insert_pose;
    insert
        .vertices()
        .iter()
        .map(|v| femoral.closest_cold(&(to_femoral * v)).distance)
        .collect()
}

/// [`vertex_distances`] warm-started from the closest triangles of the
/// previous call (`seeds`, one per vertex; empty = cold), which are updated.
/// The warm path is exact (its certificate falls back to the cold search),
/// so the result equals the cold one; it is faster through a trial.
pub fn vertex_distances_warm(
    insert: &Mesh,
    insert_pose: &Pose,
    femoral: &TargetMesh,
    femoral_pose: &Pose,
    seeds: &mut Vec<u32>,
) -> Vec<f64> {
    let to_femoral = femoral_pose.inverse() * insert_pose;
    let n = insert.vertices().len();
    let cold = seeds.len() != n;
    if cold {
        seeds.clear();
        seeds.resize(n, 0);
    }
    insert
        .vertices()
        .iter()
        .zip(seeds.iter_mut())
        .map(|(v, seed)| {
            let q = to_femoral * v;
            let c = if cold {
                femoral.closest_cold(&q)
            } else {
                femoral.closest_warm(&q, *seed).0
            };
            *seed = c.triangle;
            c.distance
        })
        .collect()
}

/// Contact in one region of the insert.
#[derive(Clone, Debug, PartialEq)]
pub struct RegionContact {
    pub name: String,
    /// Contact area, m^2.
    pub area: f64,
    /// Contacted vertices on the region's triangles.
    pub vertices: usize,
    /// Smallest signed distance on the region, m (the deepest point).
    pub min_distance: f64,
}

/// Contact of the insert in one pose.
#[derive(Clone, Debug, PartialEq)]
pub struct PoseContact {
    pub threshold: f64,
    /// Signed distance per insert vertex, m.
    pub distances: Vec<f64>,
    pub in_contact: Vec<bool>,
    /// Total contact area, m^2.
    pub area: f64,
    pub regions: Vec<RegionContact>,
}

/// Contact where the signed distance is below `threshold`, per region.
pub fn contact_from_distances(
    insert: &Mesh,
    regions: &RegionMap,
    distances: Vec<f64>,
    threshold: f64,
) -> Result<PoseContact> {
    if !threshold.is_finite() {
        return Err(Error::parameter(
            "contact from kinematics",
            "threshold",
            threshold,
            "a finite distance in m",
        ));
    }
    if distances.len() != insert.vertices().len() {
        return Err(Error::parameter(
            "contact from kinematics",
            "distances",
            distances.len(),
            format!("one per insert vertex ({})", insert.vertices().len()),
        ));
    }
    let in_contact: Vec<bool> = distances.iter().map(|d| *d < threshold).collect();
    let mut out: Vec<RegionContact> = regions
        .names()
        .iter()
        .map(|n| RegionContact {
            name: n.clone(),
            area: 0.0,
            vertices: 0,
            min_distance: f64::INFINITY,
        })
        .collect();
    let mut counted = vec![vec![false; insert.vertices().len()]; out.len()];
    for (t, tri) in insert.triangles().iter().enumerate() {
        let r = regions.face_region()[t] as usize;
        for &i in tri {
            let i = i as usize;
            out[r].min_distance = out[r].min_distance.min(distances[i]);
            if in_contact[i] {
                out[r].area += insert.face_areas()[t] / 3.0;
                if !counted[r][i] {
                    counted[r][i] = true;
                    out[r].vertices += 1;
                }
            }
        }
    }
    let area = out.iter().map(|r| r.area).sum();
    Ok(PoseContact {
        threshold,
        distances,
        in_contact,
        area,
        regions: out,
    })
}

/// Distances and contact of a registered insert against the femoral
/// component in a measured pose.
pub fn contact_from_pose(
    insert: &Mesh,
    regions: &RegionMap,
    insert_pose: &Pose,
    femoral: &TargetMesh,
    femoral_pose: &Pose,
    threshold: f64,
) -> Result<PoseContact> {
    let d = vertex_distances(insert, insert_pose, femoral, femoral_pose);
    contact_from_distances(insert, regions, d, threshold)
}

/// Mesh pose in frame `f` of a registration made in the static frame: the
/// mesh rides on its segment, `T_f = A_f A_static^-1 T_reg` (`A` the
/// segment's tracked frame, `T_reg` mesh to lab at the static frame).
pub fn carried_pose(
    track: &[Option<Pose>],
    static_frame: usize,
    registration: &Pose,
    f: usize,
) -> Option<Pose> {
    let a0 = track.get(static_frame).copied().flatten()?;
    let af = track.get(f).copied().flatten()?;
    Some(af * a0.inverse() * registration)
}

/// Contact in every frame of a trial: the femoral component and the insert
/// registered in the lab at `static_frame` and carried by the femur and
/// tibia tracks. `None` where either segment is not tracked.
#[allow(clippy::too_many_arguments)]
pub fn contact_through_trial(
    insert: &Mesh,
    regions: &RegionMap,
    femoral: &TargetMesh,
    femur_track: &[Option<Pose>],
    tibia_track: &[Option<Pose>],
    static_frame: usize,
    femoral_registration: &Pose,
    insert_registration: &Pose,
    threshold: f64,
) -> Result<Vec<Option<PoseContact>>> {
    if femur_track.len() != tibia_track.len() {
        return Err(Error::parameter(
            "contact through a trial",
            "tracks",
            format!(
                "{} femur, {} tibia frames",
                femur_track.len(),
                tibia_track.len()
            ),
            "the same number of frames",
        ));
    }
    for (name, track) in [("femur", femur_track), ("tibia", tibia_track)] {
        if track.get(static_frame).copied().flatten().is_none() {
            return Err(Error::parameter(
                "contact through a trial",
                format!("{name} in the static frame {static_frame}"),
                "not tracked",
                "a tracked segment in the frame the registrations were made in",
            ));
        }
    }
    (0..femur_track.len())
        .map(|f| {
            let fp = carried_pose(femur_track, static_frame, femoral_registration, f);
            let ip = carried_pose(tibia_track, static_frame, insert_registration, f);
            match (fp, ip) {
                (Some(fp), Some(ip)) => {
                    contact_from_pose(insert, regions, &ip, femoral, &fp, threshold)
                        .map(Some)
                        .map_err(|e| e.context(format!("frame {f}")))
                }
                _ => Ok(None),
            }
        })
        .collect()
}

/// Contact area at threshold `h` from vertex distances and areas, m^2.
pub fn area_at(distances: &[f64], areas: &[f64], h: f64) -> f64 {
    distances
        .iter()
        .zip(areas)
        .filter(|(d, _)| **d < h)
        .map(|(_, a)| a)
        .sum()
}

/// One pose with its measured contact area for [`calibrate_threshold`].
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationCase {
    pub distances: Vec<f64>,
    pub areas: Vec<f64>,
    /// Measured contact area, m^2.
    pub measured_area: f64,
}

/// Result of [`calibrate_threshold`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Calibration {
    /// The threshold returned (middle of `interval`), m.
    pub threshold: f64,
    /// Every threshold in `[lo, hi)` gives the same (least) squared error.
    pub interval: (f64, f64),
    /// RMS difference of modelled and measured areas at the answer, m^2.
    pub rms_area_error: f64,
}

/// Least-squares detection threshold in `(0, max_threshold]`.
pub fn calibrate_threshold(cases: &[CalibrationCase], max_threshold: f64) -> Result<Calibration> {
    let ctx = "threshold calibration";
    if cases.is_empty() {
        return Err(Error::parameter(
            ctx,
            "cases",
            0,
            "at least one pose with a measured area",
        ));
    }
    if !(max_threshold.is_finite() && max_threshold > 0.0) {
        return Err(Error::parameter(
            ctx,
            "max_threshold",
            max_threshold,
            "a positive distance in m",
        ));
    }
    // Events: (distance, case, area); the area of a vertex joins when h > d.
    let mut events: Vec<(f64, usize, f64)> = Vec::new();
    let mut current = vec![0.0; cases.len()];
    for (k, c) in cases.iter().enumerate() {
        if c.distances.len() != c.areas.len()
            || !(c.measured_area.is_finite() && c.measured_area >= 0.0)
        {
            return Err(Error::parameter(
                ctx,
                format!("case {k}"),
                format!(
                    "{} distances, {} areas, measured {}",
                    c.distances.len(),
                    c.areas.len(),
                    c.measured_area
                ),
                "one area per distance and a non-negative measured area",
            ));
        }
        for (d, a) in c.distances.iter().zip(&c.areas) {
            if *d <= 0.0 {
                // In contact at every positive threshold.
                current[k] += a;
            } else if *d < max_threshold {
                events.push((*d, k, *a));
            }
        }
    }
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let sse = |cur: &[f64]| -> f64 {
        cur.iter()
            .zip(cases)
            .map(|(a, c)| (a - c.measured_area).powi(2))
            .sum()
    };
    // Interval (lo, hi] of thresholds with the current areas: h in (lo, next event].
    let mut best = (
        sse(&current),
        0.0,
        events.first().map_or(max_threshold, |e| e.0),
    );
    let mut i = 0;
    while i < events.len() {
        let d = events[i].0;
        while i < events.len() && events[i].0 == d {
            current[events[i].1] += events[i].2;
            i += 1;
        }
        let hi = events.get(i).map_or(max_threshold, |e| e.0);
        let e = sse(&current);
        if e < best.0 && hi > d {
            best = (e, d, hi);
        }
    }
    let (e, lo, hi) = best;
    Ok(Calibration {
        threshold: 0.5 * (lo + hi),
        interval: (lo, hi),
        rms_area_error: (e / cases.len() as f64).sqrt(),
    })
}

/// SI seating for a worked example or a pose without a measured height:
/// the translation `dy` (m, along the lab +Y) to add to `femoral_pose` so
/// that the deepest insert vertex is `depth` m inside the femoral surface.
///
/// The search starts with the femur's lowest vertex 1 mm above the insert's
/// highest (clear of it) and marches down by the current excess
/// `deepest - (-depth)`: a distance changes by at most the translation, so a
/// step of that size cannot pass the target (sphere tracing). Where the
/// rim rule makes the signed distance jump, a step that does pass it is
/// undone by bisection. Converged to 1e-10 m in depth.
pub fn seat_offset(
    insert: &Mesh,
    insert_pose: &Pose,
    femoral: &TargetMesh,
    femoral_pose: &Pose,
    depth: f64,
) -> Result<f64> {
    let stage = "SI seating";
    if !depth.is_finite() {
        return Err(Error::parameter(
            stage,
            "depth",
            depth,
            "a finite distance in m",
        ));
    }
    let deepest = |dy: f64| {
        let p = Pose::translation(0.0, dy, 0.0) * femoral_pose;
        vertex_distances(insert, insert_pose, femoral, &p)
            .into_iter()
            .fold(f64::INFINITY, f64::min)
    };
    let top = insert
        .vertices()
        .iter()
        .map(|v| (insert_pose * v).y)
        .fold(f64::NEG_INFINITY, f64::max);
    let bottom = femoral
        .mesh()
        .vertices()
        .iter()
        .map(|v| (femoral_pose * v).y)
        .fold(f64::INFINITY, f64::min);
    let target = -depth;
    let mut dy = top - bottom + 1e-3;
    let mut excess = deepest(dy) - target;
    if excess <= 0.0 {
        return Err(Error::numerical(
            stage,
            format!(
                "already {:.3e} m deep with the femur clear of the insert's bounding box",
                -(excess + target)
            ),
        ));
    }
    for _ in 0..200 {
        if excess < 1e-10 {
            return Ok(dy);
        }
        let next = dy - excess;
        let e = deepest(next) - target;
        if e < 0.0 {
            // Passed the target (a sign jump at a rim): bisect the step.
            let (mut hi, mut lo) = (dy, next);
            while hi - lo > 1e-10 {
                let mid = 0.5 * (lo + hi);
                if deepest(mid) > target {
                    hi = mid;
                } else {
                    lo = mid;
                }
            }
            return Ok(hi);
        }
        if !e.is_finite() || dy - next > 0.2 {
            break;
        }
        dy = next;
        excess = e;
    }
    Err(Error::numerical(
        stage,
        "no contact reached: are the meshes placed facing each other?",
    ))
}
