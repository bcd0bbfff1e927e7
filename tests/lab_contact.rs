//! Contact from kinematics (issue 8 item 5): analytic sphere/plane areas,
//! exact threshold calibration, and the real Grand Challenge meshes against
//! brute-force distances.
//!
//! Sphere of radius R resting on a plane (touching at one point): a sphere
//! point at polar angle t from the contact point is at height
//! d = R (1 - cos t) above the plane, so the vertices within a threshold h
//! form the cap of height h, whose area is (Archimedes) 2 pi R h exactly.
//! Seen from the plane instead, a plane point at radius r from the contact
//! point is at distance sqrt(r^2 + R^2) - R from the sphere, so the plane
//! points within h form the disc r^2 < 2 R h + h^2, area pi (2 R h + h^2).

use std::f64::consts::PI;
use std::path::{Path, PathBuf};

use tkr::contact::TargetMesh;
use tkr::geometry::closest::closest_on_triangle;
use tkr::geometry::shapes::{plate, sphere_cap};
use tkr::geometry::source::MeshSource;
use tkr::geometry::{Component, RegionMap};
use tkr::lab::contact::{
    area_at, calibrate_threshold, contact_from_pose, seat_offset, vertex_areas, vertex_distances,
    CalibrationCase, DEFAULT_THRESHOLD,
};
use tkr::math::Pose;

/// Sphere cap (radius r, lowest point at the origin) as the insert, a large
/// plate as the target: distances and vertex areas.
fn cap_on_plate(r: f64) -> (Vec<f64>, Vec<f64>) {
    let cap = sphere_cap(r, 0.6, 300).unwrap();
    let plane = TargetMesh::new(plate(0.2, 0.2, 2, 2).unwrap()).unwrap();
    let lift = Pose::translation(0.0, r, 0.0);
    let d = vertex_distances(&cap, &lift, &plane, &Pose::identity());
    (d, vertex_areas(&cap))
}

#[test]
fn sphere_on_plane_cap_area_is_2_pi_r_h() {
    let r = 0.02;
    let (d, a) = cap_on_plate(r);
    let total: f64 = a.iter().sum();
    assert!((total - sphere_cap(r, 0.6, 300).unwrap().total_area()).abs() < 1e-15);
    for h in [0.3e-3, DEFAULT_THRESHOLD, 2e-3] {
        let got = area_at(&d, &a, h);
        let want = 2.0 * PI * r * h;
        assert!((got / want - 1.0).abs() < 0.01, "h={h}: {got} vs {want}");
    }
}

#[test]
fn plane_under_sphere_disc_area_is_pi_2rh_plus_h2() {
    let r = 0.02;
    let insert = plate(0.02, 0.02, 200, 200).unwrap();
    let regions = RegionMap::single("plate", insert.num_triangles());
    let sphere = TargetMesh::new(sphere_cap(r, 0.6, 120).unwrap()).unwrap();
    // Sphere centre at (0, r, 0): its lowest point touches the plate.
    let femoral = Pose::translation(0.0, r, 0.0);
    for h in [0.5e-3, DEFAULT_THRESHOLD] {
        let c =
            contact_from_pose(&insert, &regions, &Pose::identity(), &sphere, &femoral, h).unwrap();
        let want = PI * (2.0 * r * h + h * h);
        assert!(
            (c.area / want - 1.0).abs() < 0.02,
            "h={h}: {} vs {want}",
            c.area
        );
        assert!(
            c.distances.iter().all(|d| *d > -1e-5),
            "plate is outside the sphere"
        );
    }
}

#[test]
fn calibration_recovers_the_threshold_of_measured_areas() {
    let h_true = 0.86e-3;
    let cases: Vec<CalibrationCase> = [0.02, 0.03]
        .iter()
        .map(|&r| {
            let (distances, areas) = cap_on_plate(r);
            CalibrationCase {
                distances,
                areas,
                measured_area: 2.0 * PI * r * h_true,
            }
        })
        .collect();
    let cal = calibrate_threshold(&cases, 3e-3).unwrap();
    assert!((cal.threshold / h_true - 1.0).abs() < 0.01, "{cal:?}");
    assert!(cal.interval.0 < cal.threshold && cal.threshold <= cal.interval.1);
    // One case, its own modelled area as the measurement: zero error, and the
    // interval brackets the threshold that produced it (exactly).
    let mut one = cases[0].clone();
    one.measured_area = area_at(&one.distances, &one.areas, 0.7e-3);
    let one_area = one.measured_area;
    let cal = calibrate_threshold(&[one], 3e-3).unwrap();
    assert!(
        cal.rms_area_error < 1e-12 * one_area
            && cal.interval.0 < 0.7e-3
            && 0.7e-3 <= cal.interval.1,
        "{cal:?}"
    );
    assert!(calibrate_threshold(&[], 1e-3).is_err());
}

fn implants_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("models/implants")
}

fn part(table: &str) -> Component {
    let text = std::fs::read_to_string(implants_dir().join("grand_challenge_dm.toml")).unwrap();
    let mut doc: toml::Table = toml::from_str(&text).unwrap();
    let mut t = doc.remove(table).unwrap().as_table().unwrap().clone();
    t.remove("source");
    let src: MeshSource = t.try_into().unwrap();
    src.build(&implants_dir(), table).unwrap()
}

#[test]
fn real_meshes_distances_regions_and_calibration() {
    let insert = part("insert");
    let femoral_mesh = part("femoral").mesh;
    let femoral = TargetMesh::new(femoral_mesh.clone()).unwrap();
    let min_at = |dy: f64| {
        vertex_distances(
            &insert.mesh,
            &Pose::identity(),
            &femoral,
            &Pose::translation(0.0, dy, 0.0),
        )
        .into_iter()
        .fold(f64::INFINITY, f64::min)
    };
    // Seat the femur so the closest insert vertex is 0.3 mm below the surface
    // (slight interpenetration, as measured poses are). Checked here without
    // a second search: at the answer the deepest vertex is at 0.3 mm, and
    // 1 um lower it is deeper (the first crossing from above).
    let hi = seat_offset(
        &insert.mesh,
        &Pose::identity(),
        &femoral,
        &Pose::identity(),
        0.3e-3,
    )
    .unwrap();
    let at = min_at(hi);
    assert!((-0.3e-3..-0.3e-3 + 1e-9).contains(&at), "{at}");
    assert!(min_at(hi - 1e-6) < -0.3e-3);
    let above = min_at(hi + 1e-3);
    assert!(above > -0.3e-3 && above < 1e-3, "{above}");
    let pose = Pose::translation(0.0, hi, 0.0);
    let c = contact_from_pose(
        &insert.mesh,
        &insert.regions,
        &Pose::identity(),
        &femoral,
        &pose,
        DEFAULT_THRESHOLD,
    )
    .unwrap();
    // Brute force over every femoral triangle for a sample of vertices: the
    // magnitude of the signed distance is the exact closest distance.
    let inv = pose.inverse();
    let n = insert.mesh.vertices().len();
    for i in (0..n).step_by(n / 40) {
        let q = (inv * insert.mesh.vertices()[i]).coords;
        let best = (0..femoral_mesh.num_triangles())
            .map(|t| {
                let [a, b, cc] = femoral_mesh.triangle(t);
                let (_, p) = closest_on_triangle(
                    &a.coords,
                    &(b - a),
                    &(cc - a),
                    &femoral_mesh.face_normals()[t],
                    &q,
                );
                (p - q).norm()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(
            (c.distances[i].abs() - best).abs() < 1e-12,
            "vertex {i}: {} vs {best}",
            c.distances[i]
        );
    }
    // Both condyles touch; regions add up; the deepest point is the seating depth.
    let names: Vec<&str> = c.regions.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, vec!["medial", "lateral"]);
    for r in &c.regions {
        assert!(r.area > 1e-6, "{}: {} m^2", r.name, r.area);
    }
    let sum: f64 = c.regions.iter().map(|r| r.area).sum();
    assert!((sum - c.area).abs() < 1e-15);
    let areas = vertex_areas(&insert.mesh);
    assert!(
        (area_at(&c.distances, &areas, DEFAULT_THRESHOLD) - c.area).abs()
            < 1e-12 * c.area.max(1e-12)
    );
    let deepest = c
        .regions
        .iter()
        .map(|r| r.min_distance)
        .fold(f64::INFINITY, f64::min);
    assert!((deepest + 0.3e-3).abs() < 1e-6, "{deepest}");
    // Monotone in the threshold, and calibration against the 0.86 mm area
    // brackets 0.86 mm.
    let mut prev = 0.0;
    for h in [0.2e-3, 0.5e-3, 0.86e-3, 1.5e-3] {
        let a = area_at(&c.distances, &areas, h);
        assert!(a > prev);
        prev = a;
    }
    let case = CalibrationCase {
        distances: c.distances.clone(),
        areas,
        measured_area: c.area,
    };
    let cal = calibrate_threshold(&[case], 3e-3).unwrap();
    assert!(
        cal.interval.0 < DEFAULT_THRESHOLD && DEFAULT_THRESHOLD <= cal.interval.1,
        "{cal:?}"
    );
}

#[test]
fn contact_through_a_tracked_trial_matches_the_known_poses() {
    use tkr::lab::contact::contact_through_trial;
    use tkr::lab::jcs::{tibiofemoral_compose, Side};
    use tkr::lab::synthetic::synthetic_trial;
    use tkr::lab::trial::segment_tracks;
    let insert = part("insert");
    let femoral = TargetMesh::new(part("femoral").mesh).unwrap();
    let t = synthetic_trial(Side::Right, 5, 100.0, 0.0, 1);
    let tracks = segment_tracks(&t.data, &t.markers).unwrap();
    let femur: Vec<_> = tracks.femur.poses.clone();
    let tibia: Vec<_> = tracks.tibia.poses.clone();
    // Registrations at the static frame: the femoral component in the femur's
    // anatomical frame, the insert 45 mm up in the tibia's (so the two touch).
    let lift = Pose::translation(0.0, 0.045, 0.0);
    let femur0 = t.femur;
    let tibia0 = tibiofemoral_compose(&femur0, &t.truth[0].tibiofemoral, Side::Right);
    let reg_f = femur0;
    let reg_i = tibia0 * lift;
    let c = contact_through_trial(
        &insert.mesh,
        &insert.regions,
        &femoral,
        &femur,
        &tibia,
        0,
        &reg_f,
        &reg_i,
        DEFAULT_THRESHOLD,
    )
    .unwrap();
    for (f, cf) in c.iter().enumerate() {
        // Truth: the meshes at the known segment poses of frame f.
        let tib = tibiofemoral_compose(&femur0, &t.truth[f].tibiofemoral, Side::Right);
        let want = vertex_distances(&insert.mesh, &(tib * lift), &femoral, &femur0);
        let got = &cf.as_ref().unwrap().distances;
        let err = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(err < 1e-9, "frame {f}: {err}");
    }
    // A lost tibia frame is None; a lost static frame is an error.
    let mut tib2 = tibia.clone();
    tib2[3] = None;
    let c = contact_through_trial(
        &insert.mesh,
        &insert.regions,
        &femoral,
        &femur,
        &tib2,
        0,
        &reg_f,
        &reg_i,
        DEFAULT_THRESHOLD,
    )
    .unwrap();
    assert!(c[3].is_none() && c[2].is_some());
    assert!(contact_through_trial(
        &insert.mesh,
        &insert.regions,
        &femoral,
        &femur,
        &tib2,
        3,
        &reg_f,
        &reg_i,
        DEFAULT_THRESHOLD
    )
    .is_err());
}
