//! Multibody engine: mass matrix, energies, bias forces, Jacobians, locked /
//! prescribed coordinates and model validation, checked against independent
//! finite differences and closed forms.

use std::path::Path;
use std::sync::Arc;

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6xX};
use tkr::error::Error;
use tkr::math::{Pt3, Vec3, Wrench};
use tkr::multibody::{self as mb, frame_f1223, *};

/// Deterministic pseudo-random numbers in [-1, 1).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    }
}

fn astm() -> MultibodyModel {
    MultibodyModel::load(&frame_f1223::default_path()).expect("frame model loads")
}

fn randomise(model: &MultibodyModel, data: &mut MultibodyData, rng: &mut Lcg) {
    for i in 0..model.n_coords() {
        let scale = if model.coord_is_rotational(CoordId(i as u32)) {
            0.6
        } else {
            0.05
        };
        data.q[i] = scale * rng.next();
        data.u[i] = 2.0 * scale * rng.next();
    }
}

fn sym_inertia(i: f64) -> Matrix3<f64> {
    Matrix3::from_diagonal_element(i)
}

/// Pendulum chain: `n` links of length `l`, point-like masses `m` (small
/// inertia) at their ends, pins about +Z, hanging along -Y at q = 0.
fn pendulum(n: usize, l: f64, m: f64, damping: f64) -> MultibodyModel {
    let mut b = MultibodyBuilder::new("pendulum");
    let mut parent = GROUND.to_string();
    for k in 0..n {
        let name = format!("link{k}");
        b.add_body(BodySpec {
            name: name.clone(),
            mass: m,
            com: Vec3::new(0.0, -l, 0.0),
            inertia: sym_inertia(1e-3),
        });
        let mut j = JointSpec::new(
            format!("pin{k}"),
            JointKind::Pin,
            parent.clone(),
            name.clone(),
            vec![CoordSpec::new(format!("q{k}"), Vec3::z()).damping(damping)],
        );
        if k > 0 {
            j.parent_frame.translation.vector = Vec3::new(0.0, -l, 0.0);
        }
        b.add_joint(j);
        parent = name;
    }
    b.compile().expect("pendulum compiles")
}

fn energy(model: &MultibodyModel, data: &mut MultibodyData) -> f64 {
    fwd_position(model, data);
    fwd_velocity(model, data);
    kinetic_energy(model, data) + potential_energy(model, data)
}

fn accel(
    model: &MultibodyModel,
    data: &mut MultibodyData,
    q: &DVector<f64>,
    u: &DVector<f64>,
) -> DVector<f64> {
    data.q.copy_from(q);
    data.u.copy_from(u);
    let tau = DVector::zeros(model.n_coords());
    forward_dynamics(model, data, &tau)
        .expect("dynamics")
        .clone()
}

/// Classic fixed-step RK4 on (q, u) from the state in `data`.
fn rk4(model: &MultibodyModel, data: &mut MultibodyData, h: f64, steps: usize) {
    let mut q = data.q.clone();
    let mut u = data.u.clone();
    for _ in 0..steps {
        let a1 = accel(model, data, &q, &u);
        let (q2, u2) = (&q + &u * (h / 2.0), &u + &a1 * (h / 2.0));
        let a2 = accel(model, data, &q2, &u2);
        let (q3, u3) = (&q + &u2 * (h / 2.0), &u + &a2 * (h / 2.0));
        let a3 = accel(model, data, &q3, &u3);
        let (q4, u4) = (&q + &u3 * h, &u + &a3 * h);
        let a4 = accel(model, data, &q4, &u4);
        q += (&u + &u2 * 2.0 + &u3 * 2.0 + &u4) * (h / 6.0);
        u += (&a1 + &a2 * 2.0 + &a3 * 2.0 + &a4) * (h / 6.0);
    }
    data.q.copy_from(&q);
    data.u.copy_from(&u);
}

#[test]
fn astm_frame_bodies_joints_and_coordinates() {
    let m = astm();
    assert_eq!(m.n_bodies(), 8);
    let coords: Vec<&str> = m.coord_names().collect();
    assert_eq!(
        coords,
        [
            "si",
            "ie",
            "vv",
            "arm_deflection",
            "fe",
            "placement_x",
            "placement_y",
            "placement_z",
            "ap",
            "ml",
            "insert_si"
        ]
    );
    let spec = m.coord_spec(m.coord("ap").unwrap());
    assert_eq!(spec.damping, 320.0);
    assert_eq!(m.coord_spec(m.coord("si").unwrap()).damping, 28.0);
    assert!((m.total_mass() - 35.8919).abs() < 1e-9);
    let modes = m.default_modes();
    for name in [
        "fe",
        "placement_x",
        "placement_y",
        "placement_z",
        "insert_si",
    ] {
        assert!(modes.get(m.coord(name).unwrap()).is_constrained(), "{name}");
    }
    for name in ["si", "ie", "vv", "arm_deflection", "ap", "ml"] {
        assert!(
            !modes.get(m.coord(name).unwrap()).is_constrained(),
            "{name}"
        );
    }
    // At q = 0 every body frame is the world frame.
    let mut d = MultibodyData::new(&m);
    fwd_position(&m, &mut d);
    for p in &d.body_pose {
        assert!((p.to_homogeneous() - nalgebra::Matrix4::identity()).norm() < 1e-12);
    }
}

#[test]
fn mass_matrix_symmetric_positive_definite_on_astm_frame() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let mut rng = Lcg(7);
    for _ in 0..200 {
        randomise(&m, &mut d, &mut rng);
        fwd_position(&m, &mut d);
        mass_matrix(&m, &mut d);
        let mm = &d.mass;
        assert!((mm - mm.transpose()).norm() <= 1e-12 * mm.norm());
        let eig = mm.clone().symmetric_eigenvalues();
        assert!(eig.min() > 0.0, "eigenvalues {eig}");
    }
}

#[test]
fn pendulum_conserves_energy_with_rk4() {
    let m = pendulum(1, 0.5, 2.0, 0.0);
    let mut d = MultibodyData::new(&m);
    d.q[0] = 1.2;
    let e0 = energy(&m, &mut d);
    rk4(&m, &mut d, 1e-3, 3000);
    let e1 = energy(&m, &mut d);
    assert!((e1 - e0).abs() < 1e-8 * e0.abs().max(1.0), "{e0} -> {e1}");
    // The pendulum did swing.
    assert!(d.q[0] < 1.19 || d.u[0].abs() > 0.1);
}

#[test]
fn double_pendulum_conserves_energy_with_rk4() {
    let m = pendulum(2, 0.4, 1.5, 0.0);
    let mut d = MultibodyData::new(&m);
    d.q[0] = 1.0;
    d.q[1] = -0.7;
    d.u[1] = 2.0;
    let e0 = energy(&m, &mut d);
    rk4(&m, &mut d, 5e-4, 6000);
    let e1 = energy(&m, &mut d);
    assert!((e1 - e0).abs() < 1e-7 * e0.abs().max(1.0), "{e0} -> {e1}");
}

#[test]
fn damping_dissipates_energy() {
    let m = pendulum(1, 0.5, 2.0, 0.5);
    let mut d = MultibodyData::new(&m);
    d.q[0] = 1.0;
    let e0 = energy(&m, &mut d);
    rk4(&m, &mut d, 1e-3, 2000);
    assert!(energy(&m, &mut d) < e0 - 0.1);
}

#[test]
fn static_bias_is_gradient_of_potential_energy() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let mut rng = Lcg(11);
    for _ in 0..20 {
        randomise(&m, &mut d, &mut rng);
        d.u.fill(0.0);
        fwd_position(&m, &mut d);
        fwd_velocity(&m, &mut d);
        bias_forces(&m, &mut d);
        let bias = d.bias.clone();
        let q0 = d.q.clone();
        for k in 0..m.n_coords() {
            let h = 1e-6;
            d.q.copy_from(&q0);
            d.q[k] += h;
            fwd_position(&m, &mut d);
            let vp = potential_energy(&m, &d);
            d.q[k] -= 2.0 * h;
            fwd_position(&m, &mut d);
            let vm = potential_energy(&m, &d);
            let grad = (vp - vm) / (2.0 * h);
            assert!(
                (grad - bias[k]).abs() < 1e-5 * (1.0 + grad.abs()),
                "coord {k}: dV/dq = {grad}, bias = {}",
                bias[k]
            );
        }
        d.q.copy_from(&q0);
    }
}

#[test]
fn arm_spring_in_potential_energy_and_bias() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let k = m.coord("arm_deflection").unwrap();
    let s0 = {
        fwd_position(&m, &mut d);
        potential_energy(&m, &d)
    };
    d.q[k.index()] = 0.01;
    fwd_position(&m, &mut d);
    fwd_velocity(&m, &mut d);
    bias_forces(&m, &mut d);
    // Spring torque k * 0.01 dominates the small gravity torque.
    let stiffness = m.coord_spec(k).stiffness;
    assert_eq!(stiffness, 4500.0);
    assert!(
        (d.bias[k.index()] - 45.0).abs() < 0.5,
        "{}",
        d.bias[k.index()]
    );
    assert!(potential_energy(&m, &d) - s0 > 0.5 * stiffness * 1e-4 - 0.05);
}

#[test]
fn mass_matrix_is_hessian_of_kinetic_energy() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let mut rng = Lcg(3);
    randomise(&m, &mut d, &mut rng);
    fwd_position(&m, &mut d);
    mass_matrix(&m, &mut d);
    let mm = d.mass.clone();
    let n = m.n_coords();
    let t = |d: &mut MultibodyData, u: &DVector<f64>| {
        d.u.copy_from(u);
        fwd_velocity(&m, d);
        kinetic_energy(&m, d)
    };
    let h = 1e-3;
    let u0 = DVector::zeros(n);
    for i in 0..n {
        for j in 0..n {
            let mut upp = u0.clone();
            upp[i] += h;
            upp[j] += h;
            let mut upm = u0.clone();
            upm[i] += h;
            upm[j] -= h;
            let mut ump = u0.clone();
            ump[i] -= h;
            ump[j] += h;
            let mut umm = u0.clone();
            umm[i] -= h;
            umm[j] -= h;
            let hess = (t(&mut d, &upp) - t(&mut d, &upm) - t(&mut d, &ump) + t(&mut d, &umm))
                / (4.0 * h * h);
            assert!(
                (hess - mm[(i, j)]).abs() < 1e-6 * (1.0 + mm[(i, j)].abs()),
                "M[{i},{j}] = {}, Hessian = {hess}",
                mm[(i, j)]
            );
        }
    }
}

/// Velocity-dependent bias (without dampers) equals `dM/dt u - dT/dq`,
/// i.e. `sum_k dM/dq_k u_k u - 1/2 u^T dM/dq u`, by finite differences.
#[test]
fn coriolis_bias_matches_lagrangian_finite_differences() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let n = m.n_coords();
    let mut rng = Lcg(5);
    for _ in 0..5 {
        randomise(&m, &mut d, &mut rng);
        let q0 = d.q.clone();
        let u = d.u.clone();
        fwd_position(&m, &mut d);
        fwd_velocity(&m, &mut d);
        bias_forces(&m, &mut d);
        let with_u = d.bias.clone();
        d.u.fill(0.0);
        fwd_velocity(&m, &mut d);
        bias_forces(&m, &mut d);
        let mut coriolis = with_u - &d.bias;
        for c in 0..n {
            coriolis[c] -= m.coord_spec(CoordId(c as u32)).damping * u[c];
        }
        // dM/dq_k by central differences.
        let h = 1e-6;
        let mut dm: Vec<DMatrix<f64>> = Vec::new();
        for k in 0..n {
            d.q.copy_from(&q0);
            d.q[k] += h;
            fwd_position(&m, &mut d);
            mass_matrix(&m, &mut d);
            let mp = d.mass.clone();
            d.q[k] -= 2.0 * h;
            fwd_position(&m, &mut d);
            mass_matrix(&m, &mut d);
            dm.push((mp - &d.mass) / (2.0 * h));
        }
        d.q.copy_from(&q0);
        let mut expected = DVector::zeros(n);
        for k in 0..n {
            expected += &dm[k] * &u * u[k];
        }
        for i in 0..n {
            expected[i] -= 0.5 * u.dot(&(&dm[i] * &u));
        }
        let scale = 1.0 + expected.amax();
        assert!(
            (&coriolis - &expected).amax() < 1e-5 * scale,
            "coriolis {coriolis} expected {expected}"
        );
    }
}

/// `J^T f` equals the virtual work of the wrench along each coordinate:
/// the finite-difference motion of a body-fixed point (force) and of the
/// body's orientation (moment).
#[test]
fn generalised_force_of_wrench_matches_virtual_work() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let n = m.n_coords();
    let mut rng = Lcg(9);
    for body_name in ["femoral_component", "tibial_insert", "vv_yoke"] {
        let body = m.body(body_name).unwrap();
        randomise(&m, &mut d, &mut rng);
        let q0 = d.q.clone();
        fwd_position(&m, &mut d);
        let local = Pt3::new(0.02, -0.01, 0.015);
        let point = d.body_pose[body.index()] * local;
        let wrench = Wrench {
            force: Vec3::new(120.0, -300.0, 45.0),
            moment: Vec3::new(2.0, -1.5, 4.0),
        };
        let mut tau = DVector::zeros(n);
        generalised_force_of_wrench(&m, &d, body, &point, &wrench, &mut tau);
        let mut jac = Matrix6xX::zeros(n);
        body_jacobian(&m, &d, body, &point, &mut jac);
        for k in 0..n {
            let h = 1e-6;
            d.q.copy_from(&q0);
            d.q[k] += h;
            fwd_position(&m, &mut d);
            let pp = d.body_pose[body.index()] * local;
            let rp = d.body_pose[body.index()].rotation;
            d.q[k] -= 2.0 * h;
            fwd_position(&m, &mut d);
            let pm = d.body_pose[body.index()] * local;
            let rm = d.body_pose[body.index()].rotation;
            let dp = (pp - pm) / (2.0 * h);
            let dtheta = (rp * rm.inverse()).scaled_axis() / (2.0 * h);
            let work = wrench.force.dot(&dp) + wrench.moment.dot(&dtheta);
            assert!(
                (work - tau[k]).abs() < 1e-5 * (1.0 + work.abs()),
                "{body_name} coord {k}: virtual work {work}, J^T f {}",
                tau[k]
            );
            let jv = jac.fixed_view::<3, 1>(0, k).into_owned();
            let jw = jac.fixed_view::<3, 1>(3, k).into_owned();
            assert!((jv - dp).norm() < 1e-6 && (jw - dtheta).norm() < 1e-6);
        }
        d.q.copy_from(&q0);
    }
}

/// A vertical slider carrying a body of mass `m`.
fn vertical_slider(mass: f64, damping: f64) -> MultibodyModel {
    let mut b = MultibodyBuilder::new("slider");
    b.add_body(BodySpec {
        name: "carriage".into(),
        mass,
        com: Vec3::new(0.1, 0.0, 0.0),
        inertia: sym_inertia(0.01),
    });
    b.add_joint(JointSpec::new(
        "slide",
        JointKind::Slider,
        GROUND,
        "carriage",
        vec![CoordSpec::new("y", Vec3::y()).damping(damping)],
    ));
    b.compile().unwrap()
}

#[test]
fn locked_slider_under_gravity_holds_m_g_and_never_moves() {
    let m = vertical_slider(3.0, 10.0);
    let mut d = MultibodyData::new(&m);
    let y = m.coord("y").unwrap();
    let mut modes = CoordModes::all_free(&m);
    modes.set(y, CoordMode::Locked(0.25));
    let tau = DVector::from_element(1, 5.0); // an applied upward push of 5 N
    d.u[0] = 1.0; // overwritten by the lock
    for step in 0..100 {
        d.time = step as f64 * 0.01;
        let (qdd, r) = constrained_dynamics(&m, &modes, &mut d, &tau).unwrap();
        assert_eq!(qdd[0], 0.0);
        assert!((r[0] - (3.0 * 9.81 - 5.0)).abs() < 1e-12, "{}", r[0]);
        // Explicit Euler step of a would-be integrator.
        let (q, u) = (d.q[0], d.u[0]);
        d.q[0] = q + 0.01 * u;
        d.u[0] = u + 0.01 * d.qdd[0];
        assert_eq!(d.q[0], 0.25);
        assert_eq!(d.u[0], 0.0);
    }
}

#[test]
fn prescribed_slider_reaction_is_m_a_plus_damping_plus_weight() {
    let (mass, c) = (2.5, 40.0);
    let m = vertical_slider(mass, c);
    let mut d = MultibodyData::new(&m);
    let (amp, w) = (0.01, 2.0 * std::f64::consts::PI * 0.125);
    let profile: MotionFn = Arc::new(move |t: f64| Motion {
        q: amp * (w * t).sin(),
        u: amp * w * (w * t).cos(),
        qdd: -amp * w * w * (w * t).sin(),
    });
    let mut modes = CoordModes::all_free(&m);
    modes.set(CoordId(0), CoordMode::Prescribed(profile.clone()));
    let tau = DVector::zeros(1);
    for k in 0..40 {
        d.time = 0.2 * k as f64;
        let mo = profile(d.time);
        let (_, r) = constrained_dynamics(&m, &modes, &mut d, &tau).unwrap();
        let expected = mass * mo.qdd + c * mo.u + mass * 9.81;
        assert!((r[0] - expected).abs() < 1e-10, "{} vs {expected}", r[0]);
        assert_eq!(d.q[0], mo.q);
    }
}

/// Cart (prescribed) carrying a free pendulum: applying the reported
/// reaction as a generalised force in unconstrained forward dynamics
/// reproduces both accelerations.
#[test]
fn prescribed_reaction_reproduces_motion_in_forward_dynamics() {
    let mut b = MultibodyBuilder::new("cart_pendulum");
    b.add_body(BodySpec {
        name: "cart".into(),
        mass: 5.0,
        com: Vec3::zeros(),
        inertia: sym_inertia(0.1),
    });
    b.add_body(BodySpec {
        name: "bob".into(),
        mass: 1.0,
        com: Vec3::new(0.0, -0.3, 0.0),
        inertia: sym_inertia(0.002),
    });
    b.add_joint(JointSpec::new(
        "rail",
        JointKind::Slider,
        GROUND,
        "cart",
        vec![CoordSpec::new("x", Vec3::x()).damping(15.0)],
    ));
    b.add_joint(JointSpec::new(
        "hinge",
        JointKind::Pin,
        "cart",
        "bob",
        vec![CoordSpec::new("theta", Vec3::z()).damping(0.05)],
    ));
    let m = b.compile().unwrap();
    let mut d = MultibodyData::new(&m);
    let profile: MotionFn = Arc::new(|t: f64| Motion {
        q: 0.02 * t * t,
        u: 0.04 * t,
        qdd: 0.04,
    });
    let mut modes = CoordModes::all_free(&m);
    modes.set(m.coord("x").unwrap(), CoordMode::Prescribed(profile));
    d.time = 0.7;
    d.q[1] = 0.4;
    d.u[1] = -1.1;
    let tau = DVector::from_vec(vec![0.0, 0.3]);
    let (qdd, r) = constrained_dynamics(&m, &modes, &mut d, &tau).unwrap();
    let (qdd, r) = (qdd.clone(), r.clone());
    assert_eq!(qdd[0], 0.04);
    assert_eq!(r[1], 0.0);
    let tau_total = &tau + &r;
    let qdd_free = forward_dynamics(&m, &mut d, &tau_total).unwrap().clone();
    assert!((qdd_free - qdd).amax() < 1e-10);
}

#[test]
fn load_driven_equals_forward_dynamics_with_that_force() {
    let m = pendulum(2, 0.3, 1.0, 0.1);
    let mut d = MultibodyData::new(&m);
    d.q[0] = 0.3;
    d.u[1] = 0.5;
    let mut modes = CoordModes::all_free(&m);
    modes.set(CoordId(1), CoordMode::LoadDriven(0.8));
    let zero = DVector::zeros(2);
    let a = constrained_dynamics(&m, &modes, &mut d, &zero)
        .unwrap()
        .0
        .clone();
    let b = forward_dynamics(&m, &mut d, &DVector::from_vec(vec![0.0, 0.8]))
        .unwrap()
        .clone();
    assert!((a - b).amax() < 1e-12);
}

/// Fixture compliance: 300 N AP at the knee deflects the arm by ~1.5 mm.
#[test]
fn arm_compliance_deflects_one_to_two_mm_under_300_n() {
    let m = astm();
    let mut d = MultibodyData::new(&m);
    fwd_position(&m, &mut d);
    let fem = m.body(frame_f1223::BODY_FEMORAL).unwrap();
    let k = m.coord(frame_f1223::COORD_ARM_DEFLECTION).unwrap();
    let mut tau = DVector::zeros(m.n_coords());
    let wrench = Wrench {
        force: Vec3::new(300.0, 0.0, 0.0),
        moment: Vec3::zeros(),
    };
    generalised_force_of_wrench(&m, &d, fem, &Pt3::new(0.0, 0.0, 0.0), &wrench, &mut tau);
    let theta = tau[k.index()] / m.coord_spec(k).stiffness;
    let deflection = theta.abs() * 0.15006;
    assert!((1.0e-3..2.0e-3).contains(&deflection), "{deflection}");
}

#[test]
fn vv_axis_height_is_a_parameter() {
    let mut b = MultibodyBuilder::load(&frame_f1223::default_path()).unwrap();
    frame_f1223::set_vv_axis_height(&mut b, 0.178).unwrap();
    let m = b.compile().unwrap();
    let j = m.joint_spec(m.joint(frame_f1223::JOINT_VV).unwrap());
    let fe = m.joint_spec(m.joint(frame_f1223::JOINT_FE).unwrap());
    let dy = j.parent_frame.translation.y - fe.parent_frame.translation.y;
    assert!((dy - 0.178).abs() < 1e-12);
    let e = frame_f1223::set_vv_axis_height(&mut b, -1.0)
        .unwrap_err()
        .to_string();
    assert!(e.contains("vv_axis_height") && e.contains(">= 0"), "{e}");
}

#[test]
fn a_vv_axis_through_the_fe_axis_runs_a_drawer() {
    // Height 0: the universal joint's centre on the FE axis. The frame
    // still settles and drives, and with VV locked the joint's position
    // cannot matter: the AP force equals that of the standard height.
    use tkr::implants::{resolve_implant, Implant};
    use tkr::lua::frame_tests::run_test;
    use tkr::testframe::run::Method;
    use tkr::testframe::test_spec::{Secondary, TestSpec};
    use tkr::testframe::{FrameOptions, TestFrame};
    let implant =
        std::sync::Arc::new(Implant::load(&resolve_implant("cr_condylar").unwrap()).unwrap());
    let peak = |height: f64, vv: bool| {
        let frame = TestFrame::new(
            implant.clone(),
            FrameOptions {
                vv_axis_height: height,
                ..FrameOptions::default()
            },
        )
        .unwrap();
        let mut spec = TestSpec::ap_drawer(0.003, 0.003, 300.0);
        spec.cycles = 0.5;
        spec.sample_interval = 0.2;
        spec.secondary = Secondary {
            ml: false,
            vv,
            third: false,
        };
        let mut f: f64 = 0.0;
        let ap_force = 2;
        run_test(
            &frame,
            &spec,
            &Method::QuasiStatic { tol: 1e-6 },
            &mut |r| {
                assert!(r.iter().all(|x| x.is_finite()));
                f = f.max(r[ap_force].abs());
                Ok(())
            },
        )
        .unwrap();
        f
    };
    let (locked0, locked) = (peak(0.0, false), peak(0.128, false));
    assert!(locked0 > 10.0, "{locked0}");
    assert!(
        (locked0 - locked).abs() < 1e-5 * locked,
        "{locked0} {locked}"
    );
    assert!(peak(0.0, true).is_finite());
}

// ---- bad input -------------------------------------------------------------

fn one_body(mass: f64, inertia: Matrix3<f64>, axis: Vec3, parent: &str) -> MultibodyBuilder {
    let mut b = MultibodyBuilder::new("bad");
    b.add_body(BodySpec {
        name: "carriage".into(),
        mass,
        com: Vec3::zeros(),
        inertia,
    });
    b.add_joint(JointSpec::new(
        "slide",
        JointKind::Slider,
        parent,
        "carriage",
        vec![CoordSpec::new("x", axis)],
    ));
    b
}

fn message(e: Error) -> String {
    e.to_string()
}

#[test]
fn non_positive_mass_names_the_body() {
    for mass in [0.0, -1.0, f64::NAN] {
        let e = message(
            one_body(mass, sym_inertia(0.1), Vec3::x(), GROUND)
                .compile()
                .unwrap_err(),
        );
        assert!(e.contains("body `carriage`") && e.contains("mass"), "{e}");
    }
}

#[test]
fn non_positive_definite_inertia_names_the_body() {
    let bad = [
        Matrix3::from_diagonal(&Vec3::new(0.1, -0.1, 0.1)),
        Matrix3::new(0.1, 0.2, 0.0, 0.2, 0.1, 0.0, 0.0, 0.0, 0.1),
        Matrix3::new(0.1, 0.01, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1), // asymmetric
        Matrix3::from_diagonal(&Vec3::new(0.1, 0.1, 0.5)),          // triangle
    ];
    for i in bad {
        let e = message(one_body(1.0, i, Vec3::x(), GROUND).compile().unwrap_err());
        assert!(
            e.contains("body `carriage`") && e.contains("inertia"),
            "{e}"
        );
    }
}

#[test]
fn unknown_parent_names_the_joint() {
    let e = message(
        one_body(1.0, sym_inertia(0.1), Vec3::x(), "grund")
            .compile()
            .unwrap_err(),
    );
    assert!(
        e.contains("joint `slide`") && e.contains("grund") && e.contains("ground"),
        "{e}"
    );
}

#[test]
fn zero_or_non_unit_axis_names_the_coordinate() {
    let e = message(
        one_body(1.0, sym_inertia(0.1), Vec3::zeros(), GROUND)
            .compile()
            .unwrap_err(),
    );
    assert!(
        e.contains("joint `slide`") && e.contains("`x`") && e.contains("axis"),
        "{e}"
    );
    let e = message(
        one_body(1.0, sym_inertia(0.1), Vec3::new(0.0, 2.0, 0.0), GROUND)
            .compile()
            .unwrap_err(),
    );
    assert!(e.contains("unit vector"), "{e}");
}

#[test]
fn duplicate_names_cycles_and_wrong_dof_are_rejected() {
    let mut b = one_body(1.0, sym_inertia(0.1), Vec3::x(), GROUND);
    b.add_body(b.bodies[0].clone());
    let e = message(b.compile().unwrap_err());
    assert!(e.contains("carriage") && e.contains("unique"), "{e}");

    // Two bodies that are each other's parent.
    let mut b = MultibodyBuilder::new("cycle");
    for (name, parent) in [("a", "b"), ("b", "a")] {
        b.add_body(BodySpec {
            name: name.into(),
            mass: 1.0,
            com: Vec3::zeros(),
            inertia: sym_inertia(0.1),
        });
        b.add_joint(JointSpec::new(
            format!("j_{name}"),
            JointKind::Fixed,
            parent,
            name,
            vec![],
        ));
    }
    let e = message(b.compile().unwrap_err());
    assert!(e.contains("cycle") && e.contains("joint `j_"), "{e}");

    let mut b = one_body(1.0, sym_inertia(0.1), Vec3::x(), GROUND);
    b.joints[0].kind = JointKind::Universal;
    let e = message(b.compile().unwrap_err());
    assert!(
        e.contains("joint `slide`") && e.contains("2 coordinate"),
        "{e}"
    );

    let mut b = one_body(1.0, sym_inertia(0.1), Vec3::x(), GROUND);
    b.joints[0].kind = JointKind::Universal;
    b.joints[0]
        .coords
        .push(CoordSpec::new("x2", Vec3::new(0.6, 0.8, 0.0)));
    let e = message(b.compile().unwrap_err());
    assert!(e.contains("perpendicular"), "{e}");
}

#[test]
fn model_file_rejects_unknown_fields_and_names_the_file() {
    let text = "name = \"x\"\n[[body]]\nname = \"a\"\nmass = 1.0\ninertia = [1, 1, 1]\nmas = 2\n";
    let e = message(MultibodyBuilder::from_toml(text, Path::new("frame.toml")).unwrap_err());
    assert!(e.contains("frame.toml") && e.contains("mas"), "{e}");
}

#[test]
fn forward_dynamics_rejects_non_finite_state() {
    let m = pendulum(1, 0.5, 1.0, 0.0);
    let mut d = MultibodyData::new(&m);
    d.q[0] = f64::NAN;
    let e = message(forward_dynamics(&m, &mut d, &DVector::zeros(1)).unwrap_err());
    assert!(e.contains("non-finite"), "{e}");
}

#[test]
fn ball_joint_cardan_angles_compose_x_then_y_then_z() {
    let mut b = MultibodyBuilder::new("ball");
    b.add_body(BodySpec {
        name: "b".into(),
        mass: 1.0,
        com: Vec3::zeros(),
        inertia: sym_inertia(0.1),
    });
    b.add_joint(JointSpec::new(
        "ball",
        JointKind::Ball,
        GROUND,
        "b",
        vec![
            CoordSpec::new("rx", Vec3::x()),
            CoordSpec::new("ry", Vec3::y()),
            CoordSpec::new("rz", Vec3::z()),
        ],
    ));
    let m = b.compile().unwrap();
    let mut d = MultibodyData::new(&m);
    d.q.copy_from_slice(&[0.3, -0.2, 0.5]);
    mb::fwd_position(&m, &mut d);
    let expected = tkr::math::rot_x(0.3) * tkr::math::rot_y(-0.2) * tkr::math::rot_z(0.5);
    assert!(d.body_pose[0].rotation.angle_to(&expected) < 1e-12);
}

#[test]
fn point_bias_acceleration_is_the_derivative_of_the_point_velocity() {
    // d/dt (J(q) u) along q' = u with u' = 0, by central differences in
    // time of the velocity of a body-fixed point.
    let m = astm();
    let mut d = MultibodyData::new(&m);
    let n = m.n_coords();
    let mut rng = Lcg(17);
    for body_name in ["femoral_component", "tibial_insert", "vv_yoke"] {
        let body = m.body(body_name).unwrap();
        randomise(&m, &mut d, &mut rng);
        let (q0, u0) = (d.q.clone(), d.u.clone());
        fwd_position(&m, &mut d);
        fwd_velocity(&m, &mut d);
        bias_forces(&m, &mut d);
        let local = Pt3::new(0.02, -0.01, 0.015);
        let point = d.body_pose[body.index()] * local;
        let a = point_bias_acceleration(&m, &d, body, &point);
        let mut jac = Matrix6xX::zeros(n);
        let mut vel = |dq: f64, d: &mut MultibodyData| {
            d.q = &q0 + &u0 * dq;
            fwd_position(&m, d);
            let p = d.body_pose[body.index()] * local;
            body_jacobian(&m, d, body, &p, &mut jac);
            (jac.fixed_rows::<3>(0) * &u0).into_owned()
        };
        let h = 1e-6;
        let fd = (vel(h, &mut d) - vel(-h, &mut d)) / (2.0 * h);
        assert!(
            (fd - a).norm() < 1e-5 * (1.0 + a.norm()),
            "{body_name}: bias acceleration {a:?}, finite differences {fd:?}"
        );
        d.q.copy_from(&q0);
    }
}
