//! The cementless-fixation model (src/micromotion): the interface stiffness
//! against its closed-form translational part, equilibrium of the spring
//! forces, convergence under grid refinement, the two designs' anterior
//! cuts, the three-sensor reconstruction against the actual motion, and bad
//! design files.

use std::path::Path;

use nalgebra::Vector6;
use tkr::lab::micromotion::ThreeDof;
use tkr::math::{Vec3, Wrench};
use tkr::micromotion::design::CutPlaneGeom;
use tkr::micromotion::{analyse, FixationDesign, FrameLoad, Interface};

fn design(name: &str) -> FixationDesign {
    FixationDesign::load(name).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn wrench(f: [f64; 3], m: [f64; 3]) -> Wrench {
    Wrench {
        force: Vec3::from(f),
        moment: Vec3::from(m),
    }
}

#[test]
fn eight_planes_and_the_anterior_cut_angle() {
    for (name, deg) in [("cr_5deg", 5.0f64), ("cr_7deg", 7.0)] {
        let d = design(name);
        let names: Vec<&str> = d.planes.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "anterior",
                "anterior_chamfer",
                "distal_medial",
                "distal_lateral",
                "posterior_chamfer_medial",
                "posterior_chamfer_lateral",
                "posterior_medial",
                "posterior_lateral"
            ]
        );
        let a = d.planes[0].along();
        let angle = a.x.atan2(a.y).to_degrees();
        assert!((angle - deg).abs() < 1e-9, "{name}: {angle} deg");
        // Adjacent cuts meet: the box is closed in the sagittal plane.
        let p = |n: &str| d.planes.iter().find(|p| p.name == n).unwrap().clone();
        let meet = |a: &CutPlaneGeom, b: &CutPlaneGeom| {
            let (x, y) = (a.to[0] - b.from[0], a.to[1] - b.from[1]);
            (x * x + y * y).sqrt()
        };
        assert!(meet(&p("anterior_chamfer"), &p("anterior")) < 1e-12);
        assert!(meet(&p("distal_medial"), &p("anterior_chamfer")) < 1e-12);
        assert!(meet(&p("posterior_chamfer_medial"), &p("distal_medial")) < 1e-12);
        assert!(meet(&p("posterior_medial"), &p("posterior_chamfer_medial")) < 1e-12);
        for pl in &d.planes {
            assert_eq!(pl.sample_points(3).len(), 9);
        }
    }
}

/// The translational block of the 6x6 stiffness is the sum of the planes'
/// punch stiffnesses `K_n n n^T + K_t (I - n n^T)` plus the pegs' line
/// stiffness, whatever the grid (each plane's springs share its totals).
#[test]
fn translational_stiffness_is_the_sum_of_the_punch_stiffnesses() {
    let d = design("cr_5deg");
    let e = d.bone.modulus;
    let nu = d.bone.poisson;
    for spacing in [0.002, 0.001] {
        let i = Interface::build_with_spacing(&d, spacing).unwrap();
        let mut k = nalgebra::Matrix3::<f64>::zeros();
        for p in &d.planes {
            let a = (p.area() / std::f64::consts::PI).sqrt();
            let kn = 2.0 * e / (1.0 - nu * nu) * a;
            let kt = 8.0 * e / (2.0 * (1.0 + nu)) * a / (2.0 - nu);
            let n = p.normal();
            let nn = n * n.transpose();
            k += nn * kn + (nalgebra::Matrix3::identity() - nn) * kt;
        }
        for s in i.springs.iter().filter(|s| s.plane.is_none()) {
            k += s.matrix();
        }
        let block = i.stiffness.fixed_view::<3, 3>(0, 0).into_owned();
        let err = (block - k).norm() / k.norm();
        assert!(err < 1e-12, "spacing {spacing}: relative error {err:e}");
        // Symmetric positive definite.
        assert!((i.stiffness - i.stiffness.transpose()).norm() < 1e-9 * i.stiffness.norm());
        assert!(i.stiffness.symmetric_eigenvalues().min() > 0.0);
    }
}

/// The springs' forces balance the applied wrench (force and moment about
/// the origin): the solve is the equilibrium of the component.
#[test]
fn spring_forces_balance_the_load() {
    let d = design("cr_7deg");
    let i = Interface::build(&d).unwrap();
    let w = wrench([120.0, -800.0, 45.0], [3.0, -1.5, 9.0]);
    let x = i.displacement(&w);
    let f = i.spring_forces(&x);
    let mut sf = Vec3::zeros();
    let mut sm = Vec3::zeros();
    for (s, fi) in i.springs.iter().zip(&f) {
        sf += fi;
        sm += s.point.coords.cross(fi);
    }
    assert!(
        (sf + w.force).norm() < 1e-9 * w.force.norm(),
        "{sf} vs {}",
        w.force
    );
    assert!(
        (sm + w.moment).norm() < 1e-9 * w.force.norm(),
        "{sm} vs {}",
        w.moment
    );
    // Tens of micrometres under body-weight loads (foam, 106 MPa).
    let u = Vec3::new(x[0], x[1], x[2]).norm();
    assert!(u > 1e-6 && u < 1e-3, "translation {u} m");
}

/// Refining the grid converges the rotational stiffness at second order
/// (midpoint rule on each rectangle): the change from 2 to 1 mm is about
/// four times the change from 1 to 0.5 mm.
#[test]
fn rotational_stiffness_converges_under_refinement() {
    let d = design("cr_5deg");
    let k = |h: f64| Interface::build_with_spacing(&d, h).unwrap().stiffness;
    let (k4, k2, k1) = (k(0.004), k(0.002), k(0.001));
    let d1 = (k4 - k2).norm();
    let d2 = (k2 - k1).norm();
    assert!(d2 < 0.5 * d1, "changes {d1:e} then {d2:e}");
    assert!(d2 < 1e-3 * k1.norm(), "change {d2:e} of {:e}", k1.norm());
}

/// Sensors that see SI, VV and FE recover a motion made only of those
/// exactly; with AP translation and IE rotation as well they misreport it,
/// by no more than the motion they cannot see.
#[test]
fn three_sensors_against_the_actual_motion() {
    let d = design("cr_5deg");
    let i = Interface::build(&d).unwrap();
    let s = &d.sensors;
    let only = ThreeDof {
        ty: 40e-6,
        vv: -0.5e-3,
        fe: 0.8e-3,
    };
    let back = s.reconstruct(s.readings_of_pose(&only.pose())).unwrap();
    assert!((back.ty - only.ty).abs() < 1e-15);
    assert!((back.vv - only.vv).abs() < 1e-13);
    assert!((back.fe - only.fe).abs() < 1e-13);
    // A trial: the frame of peak quadriceps force is the baseline; the
    // second frame adds a load whose motion is mostly AP and IE.
    let base = wrench([0.0, -600.0, 0.0], [0.0, 0.0, 2.0]);
    let shear = wrench([400.0, -600.0, 0.0], [0.0, 6.0, 2.0]);
    let frames = [
        FrameLoad {
            time: 0.0,
            flexion: 0.0,
            quadriceps: 900.0,
            wrench: base,
        },
        FrameLoad {
            time: 0.1,
            flexion: 0.1,
            quadriceps: 400.0,
            wrench: shear,
        },
    ];
    let t = analyse(&d, &i, &frames).unwrap();
    assert_eq!(t.baseline, 0);
    for k in 0..t.planes.len() {
        assert_eq!(t.actual[0][k], 0.0);
        assert!(t.sensed[0][k].abs() < 1e-15);
    }
    // The unseen part, independently: the actual motion's AP, ML and IE
    // components. Per point the actual and sensed displacements differ by
    // exactly that (to second order in the motion), so the plane maxima
    // differ by at most its largest point displacement.
    let x1 = t.motion[1] - t.motion[0];
    let unseen = Vector6::new(x1[0], 0.0, x1[2], 0.0, x1[4], 0.0);
    let tu = Interface::pose(&unseen);
    let mut differs = 0;
    for (k, pl) in i.planes.iter().enumerate() {
        let m = pl
            .samples
            .iter()
            .map(|p| (tu * p - p).norm())
            .fold(0.0, f64::max);
        let gap = (t.actual[1][k] - t.sensed[1][k]).abs();
        assert!(gap <= m + 1e-9, "{}: gap {gap} > unseen {m}", pl.name);
        if gap > 0.1 * t.actual[1][k] {
            differs += 1;
        }
    }
    // AP and IE matter here: the sensors misreport most planes.
    assert!(differs >= 4, "{differs} planes differ by more than 10 %");
}

/// A 7 deg anterior cut tilts its plane's normal towards SI, so an AP load
/// is shared differently: the two designs give different motions.
#[test]
fn the_two_designs_differ() {
    let w = wrench([300.0, -700.0, 0.0], [0.0, 0.0, 5.0]);
    let x5 = Interface::build(&design("cr_5deg"))
        .unwrap()
        .displacement(&w);
    let x7 = Interface::build(&design("cr_7deg"))
        .unwrap()
        .displacement(&w);
    assert!((x5 - x7).norm() > 1e-3 * x5.norm());
}

fn bad(text: &str) -> String {
    let base = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("models/fixation/cr_5deg.toml"),
    )
    .unwrap();
    let (from, to) = text.split_once("=>").unwrap();
    assert!(base.contains(from.trim()), "{from}");
    let t = base.replace(from.trim(), to.trim());
    match FixationDesign::from_toml(&t, Path::new("bad_design.toml")) {
        Ok(_) => panic!("accepted: {text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn bad_design_files_are_named() {
    let e = bad("poisson = 0.3 => poisson = 0.5");
    assert!(
        e.contains("bad_design.toml") && e.contains("poisson"),
        "{e}"
    );
    let e = bad("preset = \"foam\" => preset = \"cork\"");
    assert!(e.contains("bad_design.toml") && e.contains("cork"), "{e}");
    let e = bad("anterior_cut_deg = 5.0 => anterior_cut_deg = 45.0");
    assert!(e.contains("anterior_cut_deg"), "{e}");
    let e = bad("x = 0.002 => x = 0.015");
    assert!(e.contains("[[peg]] 1") && e.contains("distal cut"), "{e}");
    let e = bad("spacing = 0.001 => spacing = 0.02");
    assert!(e.contains("spacing"), "{e}");
    let e = bad("posterior_x = -0.021 => posterior_x = 0.010");
    assert!(e.contains("posterior_x") && e.contains("distal cut"), "{e}");
    let e = bad("contact = [0.045, 0.030, 0.0] => contact = [-0.040, 0.030, 0.0]");
    assert!(e.contains("[[sensor]]"), "{e}");
    let e = FixationDesign::load("no_such_design")
        .unwrap_err()
        .to_string();
    assert!(e.contains("cr_5deg"), "{e}");
}
