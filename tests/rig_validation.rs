//! Validation of the knee rig's quasi-static solve (issue 7 item 4) by
//! checks that can fail for independent reasons:
//!
//! 1. Static equilibrium of every body at a fixed flexion, from the loads
//!    recomputed here from the solved pose (contact re-evaluated cold,
//!    tendons and cables from their attachment points, weights from the
//!    body specs): patella and tibia (six components each: nothing else
//!    acts on them), femur (moments about the hip centre, which its ball
//!    joint cannot carry except about the locked vertical axis), pelvis
//!    (vertical: its slider carries no vertical force). Both rigs: the PS
//!    rig and the CR rig with its retained PCL rope (tension recomputed
//!    here from the rope's attachment points and slack length).
//! 2. The quadriceps tension that holds the pose against a planar
//!    (sagittal) moment balance computed independently: ankle force from
//!    the weights and their moments about the hip, the patellar tendon from
//!    the tibia's moments about the tibiofemoral centre of pressure, the
//!    quadriceps from the patella's moments about the patellofemoral
//!    centre of pressure. Tolerance 1 %: the planar model takes each
//!    distributed contact as a point force at its centre of pressure and
//!    drops the out-of-plane components (the 7 deg quadriceps angle, the
//!    knee's small adduction and rotation); measured agreement 0.03-0.1 %
//!    at 20 and 40 deg, so 1 % still catches a wrong lever or a missing
//!    load (the tibia's weight is a few per cent of the moment).

use nalgebra::{DVector, Vector3};
use tkr::contact::{ContactPair, ContactResult, SearchMode};
use tkr::math::{Pose, Pt3, Velocity};
use tkr::multibody::{fwd_position, MultibodyData};
use tkr::rig::*;

const G: f64 = 9.81;

fn model() -> RigModel {
    RigModel::load(&default_rig_path()).expect("built-in rig loads")
}

fn setup(m: &RigModel) -> TendonSetup {
    TendonSetup::of_rig(m)
}

struct Solved {
    s: RigSample,
    data: MultibodyData,
}

fn cr_model() -> RigModel {
    RigModel::load(&default_rig_path().with_file_name("oxford_rig_cr.toml")).expect("CR rig loads")
}

/// The set-up of a run: the rope (CR rig) tensioned as a run does it.
fn run_setup(m: &RigModel, loads: &RigLoads) -> TendonSetup {
    let mut s = setup(m);
    s.pcl_slack = tension_pcl(m, &s, loads, 1e-7).unwrap();
    assert_eq!(s.pcl_slack.is_some(), m.pcl.is_some());
    s
}

fn solve(m: &RigModel, loads: &RigLoads, deg: f64) -> Solved {
    let s = solve_pose(m, &run_setup(m, loads), loads, deg, 1e-7).unwrap();
    let mut data = MultibodyData::new(&m.mb);
    data.q.copy_from(&DVector::from_vec(s.q.clone()));
    fwd_position(&m.mb, &mut data);
    Solved { s, data }
}

fn contact(pair: &ContactPair, target: &Pose, base: &Pose) -> ContactResult {
    let mut st = pair.new_state();
    let mut res = pair.new_result();
    pair.evaluate(
        &mut st,
        &mut res,
        target,
        &Velocity::ZERO,
        base,
        &Velocity::ZERO,
        SearchMode::Cold,
    )
    .unwrap();
    res
}

/// Centre of pressure of a contact (world): the spring points (base frame)
/// weighted by their normal forces.
fn centre_of_pressure(pair: &ContactPair, res: &ContactResult, base: &Pose) -> Pt3 {
    let pts = &pair.layer().points;
    let mut sum = Vector3::zeros();
    let mut w = 0.0;
    for (i, f) in res.spring_force.iter().enumerate() {
        if *f > 0.0 {
            sum += *f * (base * pts[i]).coords;
            w += f;
        }
    }
    assert!(w > 0.0, "no engaged spring");
    Pt3::from(sum / w)
}

/// Every load of the rig at a solved pose, recomputed from positions.
struct Loads {
    fem: Pose,
    tib: Pose,
    pat: Pose,
    pel: Pose,
    tf: ContactResult,
    pf: ContactResult,
    /// Quadriceps force on the patella, at its attachment (and its reaction
    /// at the mount on the femur).
    fq: Vector3<f64>,
    att_q: Pt3,
    mount: Pt3,
    /// Patellar tendon force on the tibia at the tubercle.
    ft: Vector3<f64>,
    att_t: Pt3,
    tub: Pt3,
    /// Hamstring cable forces on the tibia (insertion, force), and the
    /// pulley point.
    ham: Vec<(Pt3, Vector3<f64>)>,
    pulley: Pt3,
    ham_t: f64,
    /// PCL rope (CR rig): femoral exit, tibial attachment (world) and its
    /// force on the tibia; zero force without a rope.
    rope_f: Pt3,
    rope_t: Pt3,
    fr: Vector3<f64>,
}

fn loads_of(m: &RigModel, x: &Solved, ham_mass: f64, pcl_slack: Option<f64>) -> Loads {
    let pose = |b: tkr::multibody::BodyId| x.data.body_pose[b.index()];
    let (fem, tib, pat, pel) = (
        pose(m.b.femur),
        pose(m.b.tibia),
        pose(m.b.patella),
        pose(m.b.pelvis),
    );
    let ins = pose(m.b.insert);
    // The rig's tibiofemoral pair (the femoral mesh without its trochlea,
    // as the solver uses it).
    let tf = contact(&m.tf_pair, &fem, &ins);
    let pf = contact(&m.pf_pair, &fem, &pat);
    let att_q = pat * m.quad_on_patella;
    // Where the quadriceps leaves the femur: the mount, or (wrapped over
    // the trochlea in deep flexion) the tangent point on the wrap profile.
    let mount = fem * quad_via(m, &(fem.inverse() * att_q));
    let fq = x.s.quadriceps_tension * (mount - att_q).normalize();
    let att_t = pat * m.tendon_on_patella;
    let tub = tib * Pt3::new(m.tubercle_ap, m.tubercle_si, 0.0);
    let l = (tub - att_t).norm();
    // Tendon tension from its own law (not the solver's number).
    let ft = -m.tendon_stiffness * (l - m.tendon_length).max(0.0) * (tub - att_t) / l;
    let pulley = pel * m.hamstring_pulley;
    let ham_t = 0.5 * ham_mass * G;
    let ham = m
        .hamstring_insertions
        .iter()
        .map(|i| {
            let p = tib * i;
            (p, ham_t * (pulley - p).normalize())
        })
        .collect();
    // PCL rope from its own law: 996 N per unit strain of the free span.
    let (rope_f, rope_t, fr) = match (&m.pcl, pcl_slack) {
        (Some(r), Some(l0)) => {
            let (a, b) = (fem * r.on_femur, tib * r.on_tibia);
            let l = (a - b).norm();
            let t = (r.stiffness * (l - l0) / l0).max(0.0);
            (a, b, t * (a - b) / l)
        }
        _ => (Pt3::origin(), Pt3::origin(), Vector3::zeros()),
    };
    Loads {
        rope_f,
        rope_t,
        fr,
        fem,
        tib,
        pat,
        pel,
        tf,
        pf,
        fq,
        att_q,
        mount,
        ft,
        att_t,
        tub,
        ham,
        pulley,
        ham_t,
    }
}

/// The quadriceps' last point on the femur (femoral frame) for the
/// attachment `att`, checked here rather than trusted: a straight line
/// must stay outside the wrap profile; a wrapped one must leave the mount
/// and reach the attachment along lines tangent to the convex profile
/// (every profile vertex on the femur's side of both), and be no shorter
/// than the straight line.
fn quad_via(m: &RigModel, att: &Pt3) -> Pt3 {
    let path = m.quad_path(att);
    let Some(w) = &m.quad_wrap else {
        return path.via;
    };
    let v2 = |p: &Pt3| nalgebra::Vector2::new(p.x, p.y);
    let cross = |a: nalgebra::Vector2<f64>, b: nalgebra::Vector2<f64>| a.x * b.y - a.y * b.x;
    let (a, b) = (v2(&m.quad_mount), v2(att));
    if path.wrap_angle == 0.0 {
        assert_eq!(path.via, m.quad_mount);
        for k in 0..=400 {
            let p = a + (b - a) * (k as f64 / 400.0);
            assert!(
                !w.contains(p),
                "straight quadriceps through the wrap profile at {p:?}"
            );
        }
        return path.via;
    }
    let (first, via) = (v2(&path.first), v2(&path.via));
    for q in w.vertices() {
        assert!(cross(first - a, q - a) <= 1e-12, "mount line not tangent");
        assert!(cross(b - via, q - via) <= 1e-12, "patella line not tangent");
    }
    assert!(path.length >= (att - m.quad_mount).norm());
    path.via
}

fn weight(m: &RigModel, b: tkr::multibody::BodyId, pose: &Pose) -> (Pt3, Vector3<f64>) {
    let spec = m.mb.body_spec(b);
    (
        pose * Pt3::from(spec.com),
        Vector3::new(0.0, -spec.mass * G, 0.0),
    )
}

fn origin(p: &Pose) -> Pt3 {
    Pt3::from(p.translation.vector)
}

#[test]
fn every_body_is_in_static_equilibrium() {
    check_equilibrium(&model(), 40.0, 9.1, 9.0);
}

/// The chair rise's flexed pose (issue 7 item 2; the chair-rise load, no
/// hamstring weight): the quadriceps wrapped over the trochlea, the patella
/// over the groove's rounded end; both rigs.
#[test]
fn every_body_is_in_static_equilibrium_at_95_deg() {
    check_equilibrium(&model(), 95.0, 9.1, 0.0);
    let t = check_equilibrium(&cr_model(), 95.0, 9.1, 0.0);
    assert!(t > 50.0, "rope at 95 deg: {t} N (taut expected)");
}

/// The CR rig with the PCL rope taut: squat load and 9 kg hamstrings at
/// 40 deg, and the micromotion study's 16 kg at 50 deg.
#[test]
fn every_body_of_the_cr_rig_is_in_static_equilibrium_with_the_rope() {
    let m = cr_model();
    for (deg, body) in [(40.0, 9.1), (50.0, 16.0)] {
        let t = check_equilibrium(&m, deg, body, 9.0);
        assert!(t > 50.0, "rope at {deg} deg: {t} N (taut expected)");
    }
}

/// Checks every body at `deg` with `ham_mass` kg hamstrings; returns the
/// rope tension (N, 0 without a rope).
fn check_equilibrium(m: &RigModel, deg: f64, body_mass: f64, ham_mass: f64) -> f64 {
    let rl = RigLoads {
        body_mass,
        hamstring_mass: ham_mass,
    };
    let slack = run_setup(m, &rl).pcl_slack;
    let x = solve(m, &rl, deg);
    let l = loads_of(m, &x, ham_mass, slack);
    // The solver's rope tension against the one recomputed from the pose.
    assert!(
        (x.s.pcl_tension - l.fr.norm()).abs() < 1e-9 * l.fr.norm().max(1.0),
        "rope: solver {} N, recomputed {} N",
        x.s.pcl_tension,
        l.fr.norm()
    );
    let t = x.s.quadriceps_tension;
    assert!(t > 100.0, "quadriceps {t}");
    // Patella: contact, both tendons, weight. Moments about its origin.
    let o = origin(&l.pat);
    let (wc, ww) = weight(m, m.b.patella, &l.pat);
    let f = l.pf.force_on_base + l.fq - l.ft + ww;
    let mo = l.pf.moment_on_base
        + (l.att_q - o).cross(&l.fq)
        + (l.att_t - o).cross(&-l.ft)
        + (wc - o).cross(&ww);
    assert!(f.norm() < 1e-4 * t, "patella force {f:?}");
    assert!(mo.norm() < 1e-5 * t, "patella moment {mo:?}");
    // Tibia with its insert: TF contact (on the insert), patellar tendon,
    // hamstring cables, ankle reaction (the solved multiplier), weights.
    let o = origin(&l.tib);
    let ankle = l.tib * m.ankle_on_tibia;
    let fa = Vector3::from(x.s.ankle_force);
    let ins = x.data.body_pose[m.b.insert.index()];
    let (wt, gt) = weight(m, m.b.tibia, &l.tib);
    let (wi, gi) = weight(m, m.b.insert, &ins);
    let mut f = l.tf.force_on_base + l.ft + fa + gt + gi + l.fr;
    let mut mo = (l.rope_t - o).cross(&l.fr)
        + l.tf.moment_on_base
        + (origin(&ins) - o).cross(&l.tf.force_on_base)
        + (l.tub - o).cross(&l.ft)
        + (ankle - o).cross(&fa)
        + (wt - o).cross(&gt)
        + (wi - o).cross(&gi);
    for (p, h) in &l.ham {
        f += h;
        mo += (p - o).cross(h);
    }
    let scale = l.tf.force_on_base.norm();
    assert!(f.norm() < 1e-4 * scale, "tibia force {f:?}");
    assert!(mo.norm() < 1e-5 * scale, "tibia moment {mo:?}");
    // Femur: reactions of both contacts and of the quadriceps at its mount,
    // its weight, and the hip force (unknown) through the hip centre. The
    // ball carries no moment but about the locked vertical axis.
    let hip = l.fem * m.hip_on_femur;
    let o = origin(&l.fem);
    let (wf, gf) = weight(m, m.b.femur, &l.fem);
    let f_fem = l.tf.force_on_target + l.pf.force_on_target - l.fq + gf - l.fr;
    let mo = (l.rope_f - hip).cross(&-l.fr)
        + l.tf.moment_on_target
        + (o - hip).cross(&l.tf.force_on_target)
        + l.pf.moment_on_target
        + (o - hip).cross(&l.pf.force_on_target)
        + (l.mount - hip).cross(&-l.fq)
        + (wf - hip).cross(&gf);
    // Free hip axes: flexion about the world Z (hip_rot locked at 0) and
    // adduction about the femoral X after the flexion rotation.
    let phi = x.s.hip_flexion;
    let add_axis = Vector3::new(phi.cos(), phi.sin(), 0.0);
    assert!(
        mo.dot(&add_axis).abs() < 1e-5 * scale && mo.z.abs() < 1e-5 * scale,
        "femur moment about the hip {mo:?} (adduction axis {add_axis:?})"
    );
    // Pelvis: body weight, its weight, the hip force (minus the femur's
    // other loads), the pulley (both cable runs to the tibia and the run
    // down to the weight). Vertical only: the slider takes the rest.
    let hip_on_femur = -f_fem;
    let mut fy = -hip_on_femur.y - rl.body_mass * G - m.mb.body_spec(m.b.pelvis).mass * G;
    for (_, h) in &l.ham {
        fy += -h.y - l.ham_t;
    }
    assert!(fy.abs() < 1e-4 * scale, "pelvis vertical {fy}");
    let _ = (l.pel, l.pulley);
    l.fr.norm()
}

#[test]
fn quadriceps_tension_matches_a_planar_moment_balance() {
    let m = &model();
    let rl = RigLoads {
        body_mass: 9.1,
        hamstring_mass: 0.0,
    };
    for deg in [20.0, 40.0] {
        let x = solve(m, &rl, deg);
        let l = loads_of(m, &x, 0.0, None);
        let mz = |p: &Pt3, about: &Pt3, f: &Vector3<f64>| {
            let r = p - about;
            r.x * f.y - r.y * f.x
        };
        // Ankle force from the weights alone: vertical = everything above
        // the ground; horizontal from the leg's moments about the hip
        // (which sits straight above the ankle).
        let hip = l.fem * m.hip_on_femur;
        let ankle = l.tib * m.ankle_on_tibia;
        let total = (rl.body_mass + m.total_mass) * G;
        let mut mg = 0.0;
        for b in [m.b.femur, m.b.tibia, m.b.insert, m.b.patella] {
            let p = x.data.body_pose[b.index()];
            let (c, w) = weight(m, b, &p);
            mg += mz(&c, &hip, &w);
        }
        // mz(ankle, hip, (fx, fy)) = (ankle-hip).x fy - (ankle-hip).y fx
        let r = ankle - hip;
        let fx = (mg + r.x * total) / r.y;
        let fa = Vector3::new(fx, total, 0.0);
        // Tibia about the TF centre of pressure: ankle, weights, patellar
        // tendon along its line (unknown magnitude).
        let ins = x.data.body_pose[m.b.insert.index()];
        let cop = centre_of_pressure(&m.tf_pair, &l.tf, &ins);
        let mut m_known = mz(&ankle, &cop, &fa);
        for (b, p) in [(m.b.tibia, l.tib), (m.b.insert, ins)] {
            let (c, w) = weight(m, b, &p);
            m_known += mz(&c, &cop, &w);
        }
        let u_t = (l.att_t - l.tub).normalize();
        let f_pt = -m_known / mz(&l.tub, &cop, &u_t);
        // Patella about the PF centre of pressure: quadriceps and tendon.
        let cop_p = centre_of_pressure(&m.pf_pair, &l.pf, &l.pat);
        let u_q = (l.mount - l.att_q).normalize();
        let t_planar = -f_pt * mz(&l.att_t, &cop_p, &-u_t) / mz(&l.att_q, &cop_p, &u_q);
        let t = x.s.quadriceps_tension;
        let err = (t_planar - t).abs() / t;
        eprintln!(
            "{deg} deg: solved {t:.1} N, planar {t_planar:.1} N ({:.2} %), tendon planar {f_pt:.1} N vs {:.1} N",
            err * 100.0,
            l.ft.norm()
        );
        assert!(
            err < 0.01,
            "at {deg} deg: solved {t} N vs planar {t_planar} N"
        );
        assert!(
            (f_pt - l.ft.norm()).abs() < 0.01 * l.ft.norm(),
            "patellar tendon at {deg} deg: planar {f_pt} N vs {}",
            l.ft.norm()
        );
    }
}
