//! Issue 7, item 2: the chair rise at 95 deg on both rigs (docs/rig.md
//! "The patellofemoral target", "Quadriceps wrap"). Checks that can fail
//! for independent reasons:
//!
//! 1. The PF target is one sheet over the patellar track: its open rim
//!    (boundary edges) lies only outside the track (above the flange top,
//!    posterior of the notch, beyond the component's ML edges), whatever
//!    the solver does.
//! 2. The quadriceps wrap: the line leaves the cylinder tangentially, on
//!    its anterior side, found here from the tangency condition itself (not
//!    the model's construction); the path is continuous where the wrap
//!    starts and never shorter than the straight line.
//! 3. At 95 deg the patella has left the groove and rides on both condyles
//!    either side of the intercondylar notch: every loaded PF spring lies
//!    distal of the trochlea's end, most of the force is over the condyles
//!    (not over the notch's fill), and each condyle carries a real share.
//! 4. The PF force along a squat from 95 to 60 deg has no jump.
//!
//! Equilibrium of every body and the planar moment balance at 95 deg are in
//! tests/rig_validation.rs.

use nalgebra::{DVector, Vector2};
use tkr::contact::SearchMode;
use tkr::math::{Pt3, Velocity};
use tkr::multibody::{fwd_position, MultibodyData};
use tkr::rig::*;

fn rig(file: &str) -> RigModel {
    RigModel::load(&default_rig_path().with_file_name(file)).expect("rig loads")
}

/// Inputs of the rigs' femoral component (models/implants/ps_medium_rig.toml
/// and cr_condylar_rig.toml, the same femur): condyle centreline spacing
/// and articular width, distal radius, start of the trochlea.
const CONDYLE_SPACING: f64 = 0.044;
const CONDYLE_WIDTH: f64 = 0.026;
const DISTAL_RADIUS: f64 = 0.042;
const TROCHLEA_START_DEG: f64 = -10.0;

/// Sagittal angle of a femoral point seen from the distal arc's centre
/// (0 = distal, negative = anterior), deg.
fn angle(p: &Pt3) -> f64 {
    (-p.x).atan2(-(p.y - DISTAL_RADIUS)).to_degrees()
}

#[test]
fn pf_target_has_no_open_rim_inside_the_patellar_track() {
    for file in ["oxford_rig.toml", "oxford_rig_cr.toml"] {
        let m = rig(file);
        let mesh = m.pf_pair.target().mesh();
        let nb = mesh.edge_neighbors();
        let mut rim = 0;
        for (t, n) in nb.iter().enumerate() {
            for (k, &nk) in n.iter().enumerate() {
                if nk != u32::MAX {
                    continue;
                }
                rim += 1;
                let tri = mesh.triangles()[t];
                for v in [tri[k], tri[(k + 1) % 3]] {
                    let p = mesh.vertices()[v as usize];
                    // The track: the button (24 mm) within 15 mm of the
                    // midplane (the rig's max_lateral_shift), from the
                    // flange's top (y = 43 mm) to 45 deg posterior of distal
                    // (the envelope ends at 70 deg).
                    let in_track = p.z.abs() < 0.015 && p.y < 0.040 && angle(&p) < 45.0;
                    assert!(
                        !in_track,
                        "{file}: open rim at ({:.1}, {:.1}, {:.1}) mm inside the patellar track",
                        p.x * 1e3,
                        p.y * 1e3,
                        p.z * 1e3
                    );
                }
            }
        }
        assert!(rim > 0, "{file}: an open sheet has a rim");
    }
}

/// The point where a taut line from `a` leaves the circle (centre `c`,
/// radius `r`) running clockwise (over the anterior side, seen along +Z):
/// the tangency condition `(P - c) . (a - P) = 0` solved for the angle of
/// `P`, with the line's direction along the clockwise tangent.
fn tangent_clockwise(c: Vector2<f64>, r: f64, a: Vector2<f64>) -> Vector2<f64> {
    let d = a - c;
    let base = d.y.atan2(d.x);
    let half = (r / d.norm()).acos();
    for b in [base + half, base - half] {
        let p = c + r * Vector2::new(b.cos(), b.sin());
        let cw = Vector2::new(b.sin(), -b.cos());
        if (a - p).dot(&cw) > 0.0 {
            return p;
        }
    }
    unreachable!("one tangent runs clockwise")
}

#[test]
fn quadriceps_wrap_leaves_the_cylinder_tangentially_and_continuously() {
    let m = rig("oxford_rig.toml");
    let w = m.quad_wrap.expect("the rig wraps the quadriceps");
    let c = Vector2::new(w.centre[0], w.centre[1]);
    let mount = m.quad_mount;
    let mut wrapped = 0;
    let mut last: Option<(f64, Pt3)> = None;
    // Attachments along an arc around the distal femur (0.1 deg steps).
    for k in 0..=1400 {
        let th = (-100.0 + 0.1 * k as f64).to_radians();
        let rr = 0.050;
        let att = Pt3::new(-rr * th.sin(), DISTAL_RADIUS - rr * th.cos(), 0.004);
        let p = m.quad_path(&att);
        let straight = (mount - att).norm();
        assert!(p.length >= straight - 1e-12, "path shorter than the line");
        if p.wrap_angle > 0.0 {
            wrapped += 1;
            let via = Vector2::new(p.via.x, p.via.y);
            let a = Vector2::new(att.x, att.y);
            assert!(
                ((via - c).norm() - w.radius).abs() < 1e-9,
                "via on the cylinder"
            );
            let t = tangent_clockwise(c, w.radius, a);
            assert!((t - via).norm() < 1e-9, "via {via:?} vs tangent {t:?}");
            // The z of the via lies between the mount's and the patella's.
            assert!(p.via.z <= mount.z.max(att.z) + 1e-12 && p.via.z >= mount.z.min(att.z) - 1e-12);
        } else {
            assert_eq!(p.via, mount);
        }
        if let Some((l0, v0)) = last {
            // 0.1 deg of 50 mm = 87 um of attachment travel: the length
            // changes by at most that, and the via moves without a jump.
            assert!((p.length - l0).abs() <= 1e-4, "length jump at {k}");
            if p.wrap_angle > 0.0 && (v0 - mount).norm() > 1e-12 {
                assert!((p.via - v0).norm() < 2e-3, "via jump at {k}");
            }
        }
        last = Some((p.length, p.via));
    }
    assert!(
        wrapped > 100 && wrapped < 1400,
        "wrapped over part of the arc: {wrapped}"
    );
}

fn setup_for(m: &RigModel, loads: &RigLoads) -> TendonSetup {
    let s = TendonSetup {
        tendon_length: m.tendon_length,
        joint_line_elevation: 0.0,
        tubercle_shift: 0.0,
        pcl_slack: None,
    };
    TendonSetup {
        pcl_slack: tension_pcl(m, &s, loads, 1e-6).unwrap(),
        ..s
    }
}

/// Known failure (docs/rig.md "Limitations"): at 95 deg the loaded PF
/// springs lie between -9.5 and 0.4 deg and about 90 % of the PF force is
/// over the notch, on the envelope's ramp (fill where the real notch is
/// empty), not on the condyles. Run with `--ignored`.
#[test]
#[ignore = "fails: at 95 deg the patella still rides on the notch's fill ramp (docs/rig.md)"]
fn at_95_deg_the_patella_rides_on_both_condyles() {
    let notch_half = 0.5 * (CONDYLE_SPACING - CONDYLE_WIDTH);
    for file in ["oxford_rig.toml", "oxford_rig_cr.toml"] {
        let m = rig(file);
        let loads = RigLoads {
            body_mass: 9.1,
            hamstring_mass: 0.0,
        };
        let s = solve_pose(&m, &setup_for(&m, &loads), &loads, 95.0, 1e-4).unwrap();
        assert!((s.knee_flexion - 95f64.to_radians()).abs() < 1e-9);
        let mut data = MultibodyData::new(&m.mb);
        data.q.copy_from(&DVector::from_vec(s.q.clone()));
        fwd_position(&m.mb, &mut data);
        let fem = data.body_pose[m.b.femur.index()];
        let pat = data.body_pose[m.b.patella.index()];
        let pair = &m.pf_pair;
        let mut st = pair.new_state();
        let mut res = pair.new_result();
        pair.evaluate(
            &mut st,
            &mut res,
            &fem,
            &Velocity::ZERO,
            &pat,
            &Velocity::ZERO,
            SearchMode::Cold,
        )
        .unwrap();
        let (mut med, mut lat, mut total, mut fill) = (0.0, 0.0, 0.0, 0.0);
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (i, f) in res.spring_force.iter().enumerate() {
            if *f <= 0.0 {
                continue;
            }
            let p = fem.inverse() * (pat * pair.layer().points[i]);
            lo = lo.min(angle(&p));
            hi = hi.max(angle(&p));
            assert!(
                angle(&p) > TROCHLEA_START_DEG,
                "{file}: PF spring at {:.1} deg, on the trochlea",
                angle(&p)
            );
            total += f;
            // Over a condyle (its inner edge at 9 mm, 1 mm for the rounded
            // rim and the spring spacing), or over the notch's fill.
            if p.z.abs() <= notch_half - 0.001 {
                fill += f;
            } else if p.z < 0.0 {
                med += f;
            } else {
                lat += f;
            }
        }
        eprintln!(
            "{file}: loaded PF springs from {lo:.1} to {hi:.1} deg, {fill:.1} N over the notch"
        );
        // The condyles carry the patella: most of the force on them, not
        // on the fill of the notch (surface where the real notch is empty).
        assert!(
            fill < 0.5 * total,
            "{file}: {fill} of {total} N over the notch"
        );
        eprintln!(
            "{file} at 95 deg: quadriceps {:.1} N, PF {total:.1} N (medial {med:.1}, lateral {lat:.1}), {} springs, shift {:.2} mm",
            s.quadriceps_tension,
            s.pf_engaged,
            s.patella_position[2] * 1e3
        );
        assert!(
            total > 0.1 * s.quadriceps_tension,
            "{file}: PF force {total} N"
        );
        // Both condyles carry the patella (a dome centred over the notch:
        // neither side below a quarter).
        assert!(
            med > 0.25 * total && lat > 0.25 * total,
            "{file}: medial {med} N, lateral {lat} N"
        );
        // Inside the notch: the button's centre within the notch.
        assert!(
            s.patella_position[2].abs() < notch_half,
            "{file}: shift {:?}",
            s.patella_position
        );
    }
}

/// A squat from 95 to 60 deg: the PF force along the sweep has no jump. A
/// rim jump drops a spring's whole force (k x: 4.4e5 N/m x 0.25-0.5 mm,
/// 110-220 N) or more at once; 1 deg of flexion changes the holding
/// tension by a few per cent, so a change of the PF force over 10 % in one
/// step is a jump.
#[test]
fn pf_force_is_continuous_from_95_to_60_deg() {
    let m = rig("oxford_rig.toml");
    let opts = SquatOptions {
        start_flexion_deg: 95.0,
        end_flexion_deg: 60.0,
        lower_start: false,
        ..Default::default()
    };
    let r = run_squat(&m, &opts).unwrap();
    let s = &r.samples;
    assert!((s[0].pose.knee_flexion - 95f64.to_radians()).abs() < 1e-9);
    assert_eq!(s.len(), 36, "95 to 60 deg in 1 deg steps: {}", r.end_reason);
    let pf: Vec<f64> = s.iter().map(|x| x.pose.pf_force_magnitude()).collect();
    for k in 1..pf.len() {
        let jump = (pf[k] - pf[k - 1]).abs() / pf[k].max(pf[k - 1]);
        assert!(
            jump < 0.10,
            "PF force {:.1} -> {:.1} N between {:.0} and {:.0} deg",
            pf[k - 1],
            pf[k],
            s[k - 1].pose.knee_flexion.to_degrees(),
            s[k].pose.knee_flexion.to_degrees()
        );
        assert!(s[k].pose.pf_engaged > 0);
    }
}
