//! The secondary-DOF study: its run list, and bit-identical results on one
//! thread and on several.

use tkr::study::secondary_dof::{cases, run_study};
use tkr::testframe::run::Method;

#[test]
fn study_lists_every_lock_combination_and_the_vv_and_compliance_runs() {
    let c = cases(0.005, 0.35, 3.0, &["cr_condylar".to_string()]);
    assert_eq!(c.len(), 8 * 2 + 4 + 4);
    let names: std::collections::HashSet<_> = c.iter().map(|c| c.name.clone()).collect();
    assert_eq!(names.len(), c.len(), "unique run names");
    assert!(c
        .iter()
        .filter(|c| c.implant == "cr_condylar")
        .all(|c| c.spec.axial == tkr::protocol::profile::Profile::Constant(712.0)));
    assert!(
        names.contains("cr_ap_free-ml-vv-ie")
            && names.contains("ps_ie_compliant")
            && names.contains("cr_ie_vv_axis_plus5cm")
    );
}

#[test]
fn study_is_bit_identical_on_one_and_two_threads() {
    let mut c: Vec<_> = cases(0.003, 0.1, 0.5, &["cr_condylar".to_string()])
        .into_iter()
        .filter(|c| c.name == "cr_ap_locked" || c.name == "cr_ie_free-vv")
        .collect();
    for case in &mut c {
        case.spec.sample_interval = 0.25;
    }
    assert_eq!(c.len(), 2);
    let dir = |n: &str| {
        std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("tkr-study-{}-{n}", std::process::id()))
    };
    let run_on = |threads: usize, d: &std::path::Path| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| run_study(&c, &Method::QuasiStatic { tol: 1e-6 }, d).unwrap())
    };
    let (s1, _) = run_on(1, &dir("one"));
    let (s2, _) = run_on(2, &dir("two"));
    assert_eq!(s1, s2);
    for case in &c {
        let a = std::fs::read(dir("one").join(format!("{}.csv", case.name))).unwrap();
        let b = std::fs::read(dir("two").join(format!("{}.csv", case.name))).unwrap();
        assert_eq!(a, b, "{}", case.name);
    }
    let ap = &s1[0];
    assert!(ap.error.is_none(), "{ap:?}");
    assert!(
        ap.peak_anterior_force > 10.0 && ap.peak_posterior_force > 10.0,
        "{ap:?}"
    );
    assert!(!ap.lift_off);
    assert!(std::fs::read_to_string(dir("one").join("summary.md"))
        .unwrap()
        .contains("cr_ap_locked"));
}

#[test]
fn on_the_dm_the_lock_combinations_differ() {
    // The parametric CR is mirror-symmetric and loaded on its midline, so
    // under a pure AP drive nothing drives ML, VV or IE and every lock
    // combination gives the same AP force. The real DM design is not
    // symmetric: freeing the secondary DOFs changes the force and lets
    // them move.
    let dm = ["grand_challenge_dm".to_string()];
    let c: Vec<_> = cases(0.005, 0.35, 0.5, &dm)
        .into_iter()
        .filter(|c| {
            c.name == "grand_challenge_dm_ap_locked"
                || c.name == "grand_challenge_dm_ap_free-ml-vv-ie"
        })
        .collect();
    assert_eq!(c.len(), 2);
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-study-dm-{}", std::process::id()));
    let (s, _) = run_study(&c, &Method::QuasiStatic { tol: 1e-6 }, &d).unwrap();
    let (locked, free) = (&s[0], &s[1]);
    assert!(locked.error.is_none() && free.error.is_none(), "{s:?}");
    let rel = |a: f64, b: f64| (a - b).abs() / a.abs().max(b.abs());
    assert!(
        rel(locked.peak_posterior_force, free.peak_posterior_force) > 0.02,
        "{s:?}"
    );
    assert!(
        free.max_secondary_displacement > locked.max_secondary_displacement + 0.5e-3,
        "{s:?}"
    );
    assert!(free.max_secondary_rotation > 0.5f64.to_radians(), "{s:?}");
    // And the symmetric CR's do not (to 5 digits).
    let cr: Vec<_> = cases(0.005, 0.35, 0.5, &["cr_condylar".to_string()])
        .into_iter()
        .filter(|c| c.name == "cr_ap_locked" || c.name == "cr_ap_free-ml-vv-ie")
        .collect();
    let (s, _) = run_study(&cr, &Method::QuasiStatic { tol: 1e-6 }, &d.join("cr")).unwrap();
    assert!(
        rel(s[0].peak_anterior_force, s[1].peak_anterior_force) < 1e-4,
        "{s:?}"
    );
}

#[test]
fn the_ps_compliance_pair_engages_the_spine_and_the_arm_deflects() {
    // MODEL_SPEC 1.3: the drawer goes to its limits, "dislocation or
    // cam-spine engagement"; at a fixed +-5 mm the spine never touched, so
    // the compliant arm had nothing to bend against.
    let mut c: Vec<_> = cases(0.005, 0.35, 0.5, &[])
        .into_iter()
        .filter(|c| c.name.starts_with("ps_ap_"))
        .collect();
    for case in &mut c {
        case.spec.sample_interval = 0.2;
    }
    let d = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join(format!("tkr-study-ps-{}", std::process::id()));
    let (s, _) = run_study(&c, &Method::QuasiStatic { tol: 1e-6 }, &d).unwrap();
    let arm = |name: &str| {
        let rec = tkr::output::Recording::read_csv(&d.join(format!("{name}.csv"))).unwrap();
        rec.column("arm_deflection")
            .unwrap()
            .iter()
            .fold(0.0f64, |m, x| m.max(x.abs()))
    };
    for r in &s {
        assert!(r.error.is_none(), "{r:?}");
        let l = r.ap_limits.clone().unwrap();
        let why = l.detected.as_deref().unwrap_or("");
        assert!(why.matches("cam-spine engagement").count() == 2, "{l:?}");
        assert!(l.anterior > 0.005 && l.posterior > 0.005, "{r:?}");
        assert!(
            r.max_engaged_spine > 0,
            "{}: no spine springs engaged",
            r.name
        );
    }
    assert_eq!(
        s[0].ap_limits, s[1].ap_limits,
        "the same drive with and without compliance"
    );
    assert_eq!(arm("ps_ap_rigid"), 0.0);
    assert!(
        arm("ps_ap_compliant") > 1e-4,
        "{} rad",
        arm("ps_ap_compliant")
    );
    // The rigid arm carries the cam-spine load without giving: more force.
    assert!(
        s[0].peak_anterior_force > 1.5 * s[1].peak_anterior_force,
        "{s:?}"
    );
}
