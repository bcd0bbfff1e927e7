//! The range-of-constraint frame with the PS implant: neutral position by
//! symmetry, force balance of the AP actuator, and agreement of the
//! quasi-static, implicit (TR-BDF2) and explicit (Dormand-Prince) solvers
//! on a slow AP drawer (issue 3, item 2: within 2 % of the peak force).

use tkr::implants::{resolve_implant, Implant};
use tkr::multibody::CoordMode;
use tkr::solver::{SolverKind, SolverOptions};
use tkr::testframe::run::{constant_load, find_neutral, prescribed, run, sample_times, Method};
use tkr::testframe::{FrameOptions, FrameSim, Sample, TestFrame};

fn frame() -> TestFrame {
    let imp = Implant::load(&resolve_implant("ps_medium").unwrap()).unwrap();
    TestFrame::new(imp, FrameOptions::default()).unwrap()
}

/// Neutral under 50 N, ML locked there, AP prescribed as a slow sine of
/// `amp` metres at `freq` Hz about neutral, 300 N axial, IE locked.
fn drawer(frame: &TestFrame, amp: f64, freq: f64) -> FrameSim<'_> {
    let c = frame.c;
    let mut sim = FrameSim::new(frame);
    sim.set_mode(c.ie, CoordMode::Locked(0.0));
    let (ap0, ml0) = find_neutral(&mut sim, 50.0, 1e-6).unwrap();
    sim.set_mode(c.ml, CoordMode::Locked(ml0));
    let w = 2.0 * std::f64::consts::PI * freq;
    sim.set_mode(
        c.ap,
        prescribed(move |t| {
            (
                ap0 + amp * (w * t).sin(),
                amp * w * (w * t).cos(),
                -amp * w * w * (w * t).sin(),
            )
        }),
    );
    sim.axial = constant_load(300.0);
    sim
}

fn collect(sim: &mut FrameSim, times: &[f64], method: &Method) -> Vec<Sample> {
    let mut v = Vec::new();
    let o = run(sim, times, method, &mut |s| {
        v.push(s.clone());
        Ok(())
    })
    .unwrap();
    assert!(o.stopped.is_none(), "{o:?}");
    v
}

#[test]
fn neutral_position_of_the_symmetric_ps_design_is_centred() {
    let f = frame();
    let mut sim = FrameSim::new(&f);
    sim.set_mode(f.c.ie, CoordMode::Locked(0.0));
    let (ap, ml) = find_neutral(&mut sim, 50.0, 1e-6).unwrap();
    // The PS design is mirror-symmetric in ML: neutral ML is zero up to the
    // spring lattice; AP sits near the dish bottoms.
    assert!(ml.abs() < 5e-5, "ML {ml} m");
    assert!(ap.abs() < 5e-4, "AP {ap} m");
    let s = sim.sample(0.0, false).unwrap();
    assert!(
        (s.contact_force[1] - 50.0).abs() < 1e-4,
        "settling load carried: {:?}",
        s.contact_force
    );
}

#[test]
fn three_solvers_agree_on_a_slow_ap_drawer() {
    let f = frame();
    let c = f.c;
    let times = sample_times(2.0, 0.125).unwrap();
    let opts = SolverOptions::with_tolerances(1e-4, 1e-7);
    let qs = collect(
        &mut drawer(&f, 0.004, 0.25),
        &times,
        &Method::QuasiStatic { tol: 1e-6 },
    );
    let im = collect(
        &mut drawer(&f, 0.004, 0.25),
        &times,
        &Method::Dynamic {
            kind: SolverKind::TrBdf2,
            options: opts.clone(),
        },
    );
    let ex = collect(
        &mut drawer(&f, 0.004, 0.25),
        &times,
        &Method::Dynamic {
            kind: SolverKind::Dopri5,
            options: opts,
        },
    );
    let ap = c.ap.index();
    let peak = qs.iter().map(|s| s.actuator[ap].abs()).fold(0.0, f64::max);
    assert!(
        peak > 20.0,
        "the drawer must load the implant: peak {peak} N"
    );
    for (name, other) in [("trbdf2", &im), ("dopri5", &ex)] {
        assert_eq!(other.len(), qs.len());
        for (a, b) in qs.iter().zip(other.iter()) {
            assert_eq!(a.t, b.t);
            assert!((a.q[ap] - b.q[ap]).abs() < 1e-12, "same prescribed AP");
            let d = (a.actuator[ap] - b.actuator[ap]).abs();
            assert!(
                d < 0.02 * peak,
                "{name} at t = {}: {} vs quasi-static {} N (peak {peak})",
                a.t,
                b.actuator[ap],
                a.actuator[ap]
            );
        }
    }
    // Force balance (quasi-static): the AP actuator holds the insert against
    // the contact and drives the carriage's bearing damper.
    let damping = f.mb.coord_spec(c.ap).damping;
    let w = 2.0 * std::f64::consts::PI * 0.25;
    for s in &qs {
        let damper = damping * 0.004 * w * (w * s.t).cos();
        let expect = s.contact_force[0] + damper;
        assert!(
            (s.actuator[ap] - expect).abs() < 1e-6 * peak,
            "{} vs {expect}",
            s.actuator[ap]
        );
        assert!(
            (s.contact_force[1] - 300.0).abs() < 1e-3,
            "axial load carried by the contact"
        );
    }
}

#[test]
fn a_run_with_nothing_free_is_rejected_and_a_bad_drive_names_its_parameter() {
    let f = frame();
    let c = f.c;
    let mut sim = FrameSim::new(&f);
    for id in [c.si, c.ie, c.vv, c.ap, c.ml] {
        sim.set_mode(id, CoordMode::Locked(0.0));
    }
    sim.axial = constant_load(300.0);
    let e = run(
        &mut sim,
        &[0.0, 0.1],
        &Method::QuasiStatic { tol: 1e-6 },
        &mut |_| Ok(()),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("free coordinate") && e.contains("axial load"),
        "{e}"
    );
    let mut spec = tkr::testframe::test_spec::TestSpec::ap_drawer(-0.005, 0.005, 300.0);
    let e = tkr::testframe::test_spec::prepare(&f, &spec)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("anterior") && e.contains("positive"), "{e}");
    spec = tkr::testframe::test_spec::TestSpec::ap_drawer(0.005, 0.005, 300.0);
    spec.cycles = 0.3;
    let e = tkr::testframe::test_spec::prepare(&f, &spec)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("cycles"), "{e}");
}

#[test]
fn ap_limits_are_detected_at_cam_spine_engagement_or_dislocation() {
    use tkr::testframe::test_spec::{detect_ap_limits, prepare, TestSpec};
    let f = frame();
    let c = f.c;
    let spec = TestSpec::ap_drawer(0.015, 0.015, 300.0);
    let step = 2.5e-4;
    let (ant, post) = detect_ap_limits(&f, &spec, step, 0.015).unwrap();
    assert!(ant.limit > 0.002 && ant.limit < 0.015, "{ant:?}");
    assert!(post.limit > 0.002 && post.limit < 0.015, "{post:?}");
    // Check the posterior limit independently: the spine is clear one step
    // before it and engaged at it.
    let spine = f
        .implant
        .tibiofemoral
        .layer()
        .region_names
        .iter()
        .position(|r| r == "spine")
        .unwrap();
    if post.reason.contains("cam-spine") {
        let (mut sim, n) = prepare(&f, &spec).unwrap();
        sim.axial = constant_load(300.0);
        let engaged_at = |x: f64, sim: &mut FrameSim| {
            sim.set_mode(c.ap, CoordMode::Locked(n.ap - x));
            sim.equilibrium(0.0, 1e-6).unwrap();
            sim.sample_current(0.0, false).engaged[spine]
        };
        for k in 1..(post.limit / step).round() as usize {
            assert_eq!(
                engaged_at(k as f64 * step, &mut sim),
                0,
                "spine clear at {} mm",
                k as f64 * step * 1e3
            );
        }
        assert!(engaged_at(post.limit, &mut sim) > 0);
    }
}

#[test]
fn the_neutral_search_settles_only_ap_and_ml() {
    // MODEL_SPEC 1.3: "let AP and ML settle". VV stays at 0 during the
    // search, so a drawer with VV and ML locked starts in equilibrium: the
    // AP force holding the insert at neutral is 0 (to the search's 1e-6
    // tolerance) at t = 0, on the asymmetric DM implant too.
    use tkr::lua::frame_tests::run_test;
    use tkr::testframe::test_spec::{Secondary, TestSpec};
    for name in ["ps_medium", "grand_challenge_dm"] {
        let implant = Implant::load(&resolve_implant(name).unwrap()).unwrap();
        let frame = TestFrame::new(
            implant,
            FrameOptions {
                flexion: 30f64.to_radians(),
                ..FrameOptions::default()
            },
        )
        .unwrap();
        let mut spec = TestSpec::ap_drawer(0.002, 0.002, 300.0);
        spec.settle_load = 300.0;
        spec.cycles = 0.5;
        spec.sample_interval = 0.5;
        spec.secondary = Secondary {
            ml: false,
            vv: false,
            third: false,
        };
        let mut first = None;
        run_test(
            &frame,
            &spec,
            &Method::QuasiStatic { tol: 1e-6 },
            &mut |r| {
                first.get_or_insert(r[2]);
                Ok(())
            },
        )
        .unwrap();
        let f = first.unwrap();
        assert!(f.abs() < 1e-3, "{name}: AP force {f} N at neutral");
    }
}
