//! The knee rig in time (`tkr::rig::dynamic`, docs/rig.md "The dynamic
//! rig"): at squat speed the dynamic run must follow the quasi-static
//! poses (two solvers of one model), the ankle must carry the rig's weight
//! on average (momentum balance), the loop must stay closed, and the
//! stability analysis must find the patella's tilt unstable for the reason
//! the docs give (tendons attached anterior of the dome's centre) and
//! stable when that reason is removed.

use nalgebra::DVector;
use tkr::multibody::{fwd_position, MultibodyData};
use tkr::rig::dynamic::{
    run_dynamic_squat, unstable_modes, DynamicOptions, MotorProfile, PatellaModel,
};
use tkr::rig::*;

fn segment() -> SquatOptions {
    SquatOptions {
        start_flexion_deg: 40.0,
        end_flexion_deg: 30.0,
        button: ButtonDesign::Dome,
        lower_start: false,
        ..Default::default()
    }
}

/// Linear interpolation of the quasi-static tension at flexion `f` (rad).
fn qs_tension_at(qs: &SquatResult, f: f64) -> Option<f64> {
    qs.samples.windows(2).find_map(|w| {
        let (a, b) = (&w[0].pose, &w[1].pose);
        if (a.knee_flexion - f) * (b.knee_flexion - f) <= 0.0 && a.knee_flexion != b.knee_flexion {
            let x = (f - a.knee_flexion) / (b.knee_flexion - a.knee_flexion);
            Some(a.quadriceps_tension + x * (b.quadriceps_tension - a.quadriceps_tension))
        } else {
            None
        }
    })
}

#[test]
fn slow_dynamic_squat_follows_the_quasi_static_poses_and_the_ankle_carries_the_weight() {
    let model = RigModel::load_with(&default_rig_path(), ButtonDesign::Dome).unwrap();
    let opts = segment();
    let dopts = DynamicOptions::default();
    let d = run_dynamic_squat(&model, &opts, &dopts).unwrap();
    assert!(d.failure.is_none(), "{:?}", d.failure);
    let qs = &d.quasi_static;
    let s = &d.result.samples;
    assert!(s.len() > 30, "{} samples", s.len());
    // The motor moved the quasi-static squat's whole excursion, at most
    // at the rig's limit.
    let total = qs.samples[0].pose.quadriceps_unstretched
        - qs.samples.last().unwrap().pose.quadriceps_unstretched;
    let last = s.last().unwrap();
    assert!(
        (last.excursion - total).abs() < 1e-9,
        "{} vs {total}",
        last.excursion
    );
    assert!(d.motor_rate <= model.quad_max_rate + 1e-12);
    // The knee ends where the quasi-static squat ended (the same actuator
    // position is the same equilibrium), within a tenth of a degree.
    let end_qs = qs.samples.last().unwrap().pose.knee_flexion;
    assert!(
        (last.pose.knee_flexion - end_qs).abs() < 0.1f64.to_radians(),
        "end {:.3} deg vs quasi-static {:.3}",
        last.pose.knee_flexion.to_degrees(),
        end_qs.to_degrees()
    );
    // Tension against flexion: within 3 % of the segment's peak tension of
    // the quasi-static curve once the motor is up to speed.
    let peak = qs
        .samples
        .iter()
        .map(|x| x.pose.quadriceps_tension)
        .fold(0.0, f64::max);
    let mut compared = 0;
    for x in s.iter().filter(|x| x.t > dopts.ramp) {
        if let Some(tq) = qs_tension_at(qs, x.pose.knee_flexion) {
            let dt = x.pose.quadriceps_tension - tq;
            assert!(
                dt.abs() < 0.03 * peak,
                "t = {:.2} s, {:.2} deg: dynamic {:.1} N, quasi-static {tq:.1} N",
                x.t,
                x.pose.knee_flexion.to_degrees(),
                x.pose.quadriceps_tension
            );
            compared += 1;
        }
    }
    assert!(compared > 20, "{compared} samples compared");
    // Momentum: over the run the mean vertical ankle force is the rig's
    // weight (every body plus the load on the carriage), to 1 %.
    let g = model.mb.gravity.norm();
    let weight = (model.mb.total_mass() + opts.body_mass) * g;
    let mean = s.iter().map(|x| x.pose.ankle_force[1]).sum::<f64>() / s.len() as f64;
    assert!(
        (mean - weight).abs() < 0.01 * weight,
        "mean ankle force {mean:.2} N, weight {weight:.2} N"
    );
    // The loop is closed at every sample.
    let mut data = MultibodyData::new(&model.mb);
    for x in s {
        data.q.copy_from(&DVector::from_vec(x.pose.q.clone()));
        fwd_position(&model.mb, &mut data);
        let p = data.body_pose[model.b.tibia.index()] * model.ankle_on_tibia;
        assert!(
            (p - model.ankle).norm() < 1e-9,
            "t = {}: {:?}",
            x.t,
            p - model.ankle
        );
    }
    // Refining the tolerances tenfold moves the tension by less than 1 N.
    let fine = DynamicOptions {
        rtol: 1e-4,
        atol: 1e-6,
        ..dopts.clone()
    };
    let f = run_dynamic_squat(&model, &opts, &fine).unwrap();
    for (a, b) in s.iter().zip(&f.result.samples) {
        assert_eq!(a.t, b.t);
        assert!(
            (a.pose.quadriceps_tension - b.pose.quadriceps_tension).abs() < 1.0,
            "t = {}: {} vs {}",
            a.t,
            a.pose.quadriceps_tension,
            b.pose.quadriceps_tension
        );
    }
}

#[test]
fn motor_profile_reaches_its_travel_smoothly_at_its_rate() {
    let p = MotorProfile::new(0.012, 0.005, 0.25);
    let tt = p.duration();
    assert!((tt - (0.012 / 0.005 + 0.25)).abs() < 1e-12);
    assert_eq!(p.position(0.0), 0.0);
    assert!((p.position(tt) - 0.012).abs() < 1e-15);
    assert!((p.position(tt + 1.0) - 0.012).abs() < 1e-15);
    assert_eq!(p.rate(0.0), 0.0);
    assert!((p.rate(0.5 * tt) - 0.005).abs() < 1e-15);
    // The rate is the derivative of the position, and continuous: it
    // changes by at most its largest slope, v pi / (2 t_ramp), per step.
    let slope = 0.005 * std::f64::consts::PI / (2.0 * 0.25);
    let mut prev = 0.0;
    for k in 1..400 {
        let t = tt * k as f64 / 400.0;
        let h = 1e-7;
        let d = (p.position(t + h) - p.position(t - h)) / (2.0 * h);
        assert!(
            (d - p.rate(t)).abs() < 1e-8,
            "t = {t}: {d} vs {}",
            p.rate(t)
        );
        assert!(
            (p.rate(t) - prev).abs() <= 1.001 * slope * tt / 400.0,
            "jump at {t}"
        );
        assert!(p.rate(t) <= 0.005 + 1e-15);
        prev = p.rate(t);
    }
    // A travel too short for the ramps: they shrink, the end is still met.
    let s = MotorProfile::new(-0.0005, 0.005, 0.25);
    assert!((s.position(s.duration()) + 0.0005).abs() < 1e-15);
}

/// A solved pose of `model` at `deg` degrees (9.1 kg, no hamstrings).
fn pose(model: &RigModel, deg: f64) -> RigSim<'_> {
    let setup = TendonSetup::of_rig(model);
    let loads = RigLoads {
        body_mass: 9.1,
        hamstring_mass: 0.0,
    };
    let s = solve_pose(model, &setup, &loads, deg, 1e-6).unwrap();
    RigSim::at_sample(model, &setup, &loads, &s, 1e-6).unwrap()
}

#[test]
fn patellar_tilt_is_unstable_because_the_tendons_attach_anterior_of_the_dome_centre() {
    // Dome: 24 mm wide, 11 mm with a 3 mm skirt -> a cap 8 mm high on a
    // 12 mm radius, sphere radius 13 mm, centre 2 mm anterior of the
    // button's base. The tendons attach 6.3 mm anterior of it.
    let text = std::fs::read_to_string(default_rig_path()).unwrap();
    let model = RigModel::from_toml(&text, &default_rig_path(), ButtonDesign::Dome).unwrap();
    let mut sim = pose(&model, 30.0);
    let q0 = sim.data.q.clone();
    let modes = unstable_modes(&mut sim, 9.1).unwrap();
    assert_eq!(sim.data.q, q0, "the analysis restores the pose");
    let tilt = modes
        .iter()
        .find(|m| m.shape.first().map(|s| s.0.as_str()) == Some("patella_tilt"))
        .unwrap_or_else(|| panic!("no tilt mode among {modes:?}"));
    assert!(tilt.growth_rate > 100.0, "{tilt:?}");
    // Attached at the button's base (posterior of the centre), the tendons
    // hang the patella like a pendulum: no unstable tilt mode.
    let moved = text
        .replacen(
            "quadriceps_attachment = [0.0063",
            "quadriceps_attachment = [0.0",
            1,
        )
        .replacen(
            "patellar_tendon_attachment = [0.0063",
            "patellar_tendon_attachment = [0.0",
            1,
        );
    assert_ne!(moved, text);
    let model = RigModel::from_toml(&moved, &default_rig_path(), ButtonDesign::Dome).unwrap();
    let mut sim = pose(&model, 30.0);
    let modes = unstable_modes(&mut sim, 9.1).unwrap();
    assert!(
        modes
            .iter()
            .all(|m| m.shape.first().map(|s| s.0.as_str()) != Some("patella_tilt")),
        "{modes:?}"
    );
}

#[test]
fn inertial_patella_tips_off_and_the_run_ends_cleanly() {
    let model = RigModel::load_with(&default_rig_path(), ButtonDesign::Dome).unwrap();
    let dopts = DynamicOptions {
        patella: PatellaModel::Inertial,
        sample_interval: 0.005,
        ..Default::default()
    };
    let d = run_dynamic_squat(&model, &segment(), &dopts).unwrap();
    let r = &d.result;
    assert!(r.end_reason.contains("patella"), "{}", r.end_reason);
    let t_end = r.samples.last().unwrap().t;
    assert!(t_end < 0.2, "ended at {t_end} s");
    for x in &r.samples {
        assert!(x.pose.q.iter().all(|v| v.is_finite()));
        assert!(x.pose.quadriceps_tension.is_finite());
    }
}

#[test]
fn bad_dynamic_options_are_errors_naming_them() {
    let model = RigModel::load_with(&default_rig_path(), ButtonDesign::Dome).unwrap();
    for (d, name) in [
        (
            DynamicOptions {
                motor_rate: Some(0.05),
                ..Default::default()
            },
            "motor_rate",
        ),
        (
            DynamicOptions {
                sample_interval: 0.0,
                ..Default::default()
            },
            "sample_interval",
        ),
        (
            DynamicOptions {
                ramp: f64::NAN,
                ..Default::default()
            },
            "ramp",
        ),
    ] {
        let e = run_dynamic_squat(&model, &segment(), &d)
            .unwrap_err()
            .to_string();
        assert!(e.contains(name), "{name}: {e}");
    }
}

/// Peak-to-peak of `y` about its least-squares line over the samples with
/// `t` in `[a, b)`: the oscillation left when the squat's trend is removed.
fn oscillation(s: &[SquatSample], a: f64, b: f64, y: impl Fn(&SquatSample) -> f64) -> f64 {
    let w: Vec<(f64, f64)> = s
        .iter()
        .filter(|x| x.t >= a && x.t < b)
        .map(|x| (x.t, y(x)))
        .collect();
    let n = w.len() as f64;
    assert!(n >= 5.0, "{n} samples in [{a}, {b})");
    let (mt, my) = (
        w.iter().map(|p| p.0).sum::<f64>() / n,
        w.iter().map(|p| p.1).sum::<f64>() / n,
    );
    let slope = w.iter().map(|p| (p.0 - mt) * (p.1 - my)).sum::<f64>()
        / w.iter().map(|p| (p.0 - mt).powi(2)).sum::<f64>();
    let res: Vec<f64> = w.iter().map(|p| p.1 - my - slope * (p.0 - mt)).collect();
    res.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - res.iter().cloned().fold(f64::INFINITY, f64::min)
}

#[test]
fn full_dynamic_squat_reaches_extension_and_the_carriage_damper_settles_it() {
    // The whole squat, 63 deg to extension, with the rig file's carriage
    // damper (28 N s/m).
    let path = default_rig_path();
    let model = RigModel::load_with(&path, ButtonDesign::Dome).unwrap();
    assert_eq!(model.mb.coord_spec(model.c.pelvis_y).damping, 28.0);
    let opts = SquatOptions {
        button: ButtonDesign::Dome,
        lower_start: false,
        ..Default::default()
    };
    let dopts = DynamicOptions::default();
    let d = run_dynamic_squat(&model, &opts, &dopts).unwrap();
    assert!(d.failure.is_none(), "{:?}", d.failure);
    let s = &d.result.samples;
    let qs = &d.quasi_static;
    let end_qs = qs.samples.last().unwrap().pose.knee_flexion;
    let last = s.last().unwrap();
    eprintln!(
        "{} samples, end {:.2} deg (quasi-static {:.2}): {}; {}",
        s.len(),
        last.pose.knee_flexion.to_degrees(),
        end_qs.to_degrees(),
        d.result.end_reason,
        d.stats
    );
    assert!(
        last.pose.knee_flexion < end_qs + 1f64.to_radians(),
        "ended at {:.2} deg",
        last.pose.knee_flexion.to_degrees()
    );
    // The quasi-static squat finds the patella's equilibrium down to full
    // extension, so the dynamic one must too: it runs through the motor's
    // stop and the settle instead of ending on an unsolved patella
    // (`extended_at`).
    assert!(
        d.result.end_reason.starts_with("motor stopped"),
        "{}",
        d.result.end_reason
    );
    // The start (from rest, through the motor's ramp) rings the carriage's
    // 4-5 Hz mode; the damper takes it out (an exponential decay), and the
    // tension then follows the quasi-static curve.
    let osc = |a: f64, b: f64| oscillation(s, a, b, |x| x.pose.quadriceps_tension);
    let (early, late) = (osc(0.0, 0.8), osc(3.0, 3.8));
    eprintln!("tension oscillation: {early:.1} N at 0-0.8 s, {late:.1} N at 3-3.8 s");
    assert!(late < 0.2 * early, "{late} N vs {early} N");
    let peak = qs
        .samples
        .iter()
        .map(|x| x.pose.quadriceps_tension)
        .fold(0.0, f64::max);
    let mut worst: f64 = 0.0;
    for x in s.iter().filter(|x| x.t > 3.0) {
        if let Some(tq) = qs_tension_at(qs, x.pose.knee_flexion) {
            worst = worst.max((x.pose.quadriceps_tension - tq).abs());
        }
    }
    eprintln!("after 3 s: largest tension difference {worst:.1} N (peak {peak:.1} N)");
    assert!(worst < 0.01 * peak, "{worst} N");

    // Without the damper (the same rig, `slider_damping = 0`) the ring does
    // not die out: over the first 2.4 s it is as large at the end as at
    // the start.
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("slider_damping = 28.0", "slider_damping = 0.0");
    let bare = RigModel::from_toml(&text, &path, ButtonDesign::Dome).unwrap();
    let short = SquatOptions {
        end_flexion_deg: 45.0,
        ..opts.clone()
    };
    let u = run_dynamic_squat(&bare, &short, &dopts).unwrap();
    let us = &u.result.samples;
    let osc0 = |a: f64, b: f64| oscillation(us, a, b, |x| x.pose.quadriceps_tension);
    let (e0, l0) = (osc0(0.0, 0.8), osc0(1.6, 2.4));
    eprintln!("undamped: {e0:.1} N at 0-0.8 s, {l0:.1} N at 1.6-2.4 s");
    assert!(l0 > 0.8 * e0, "{l0} N vs {e0} N");
}
