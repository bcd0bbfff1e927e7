//! Ligament elements (src/ligament.rs): force laws against their closed
//! forms, zero force below slack, stiffness and energy consistency, the
//! Blankevoort transition, the PCL data file, releases and bad input.

use std::path::Path;

use tkr::error::Error;
use tkr::geometry::implant::FemoralParams;
use tkr::ligament::{pose_about_axis, Element, ForceLaw, LigamentData, Slack};
use tkr::math::{Pose, Pt3, Vec3, Velocity};

const QUAD: ForceLaw = ForceLaw::Quadratic { stiffness: 1.71e6 };
const BLANK: ForceLaw = ForceLaw::Blankevoort {
    stiffness: 2000.0,
    transition_strain: 0.06,
    damping: 0.0,
};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * (1.0 + a.abs().max(b.abs()))
}

#[test]
fn quadratic_force_and_stiffness_match_the_formula() {
    let l0 = 0.030;
    // l = 32 mm: d = 2 mm, f = 1.71e6 * 4e-6 = 6.84 N, df/dl = 2*1.71e6*0.002 = 6840 N/m.
    let l = 0.032;
    assert!(close(QUAD.elastic_tension(l, l0), 6.84, 1e-12));
    assert!(close(QUAD.stiffness(l, l0), 6840.0, 1e-12));
    // E = k d^3 / 3 = 1.71e6 * 8e-9 / 3 = 4.56e-3 J
    assert!(close(QUAD.energy(l, l0), 4.56e-3, 1e-12));
    // The tension does not depend on the rate for the quadratic law.
    assert_eq!(QUAD.tension(l, l0, 5.0), QUAD.elastic_tension(l, l0));
}

#[test]
fn blankevoort_force_and_stiffness_match_the_formula() {
    let l0 = 0.030;
    // Toe region: e = 0.03, f = k e^2 / (2 e_t) = 2000 * 9e-4 / 0.12 = 15 N,
    // df/dl = k e / (e_t l0) = 2000 * 0.03 / (0.06 * 0.03) = 33333.3 N/m.
    let l = l0 * 1.03;
    assert!(close(BLANK.elastic_tension(l, l0), 15.0, 1e-9));
    assert!(close(
        BLANK.stiffness(l, l0),
        2000.0 * 0.03 / (0.06 * 0.03),
        1e-9
    ));
    // Linear region: e = 0.10, f = k (e - e_t/2) = 2000 * 0.07 = 140 N, df/dl = k / l0.
    let l = l0 * 1.10;
    assert!(close(BLANK.elastic_tension(l, l0), 140.0, 1e-9));
    assert!(close(BLANK.stiffness(l, l0), 2000.0 / 0.03, 1e-9));
    // Damping adds c dl/dt while stretched, and the total never pushes.
    let damped = ForceLaw::Blankevoort {
        stiffness: 2000.0,
        transition_strain: 0.06,
        damping: 50.0,
    };
    assert!(close(damped.tension(l, l0, 0.1), 145.0, 1e-9));
    assert_eq!(damped.tension(l, l0, -10.0), 0.0);
    assert_eq!(damped.tension(0.029, l0, 1.0), 0.0);
}

#[test]
fn zero_force_below_and_at_slack() {
    let l0 = 0.030;
    for law in [QUAD, BLANK] {
        for l in [0.0, 0.01, 0.0299, 0.030] {
            assert_eq!(law.elastic_tension(l, l0), 0.0);
            assert_eq!(law.tension(l, l0, 1.0), 0.0);
            assert_eq!(law.stiffness(l, l0), 0.0);
            assert_eq!(law.energy(l, l0), 0.0);
        }
    }
}

#[test]
fn stiffness_is_the_derivative_of_the_force_and_force_of_the_energy() {
    let l0 = 0.030;
    for law in [QUAD, BLANK] {
        for i in 1..60 {
            let l = l0 * (1.0 + 0.0025 * i as f64);
            let h = 1e-9; // small: the transition strain is one of the samples
            let df = (law.elastic_tension(l + h, l0) - law.elastic_tension(l - h, l0)) / (2.0 * h);
            assert!(close(law.stiffness(l, l0), df, 1e-5), "{law:?} l={l}");
            let de = (law.energy(l + h, l0) - law.energy(l - h, l0)) / (2.0 * h);
            assert!(
                close(law.elastic_tension(l, l0), de, 1e-5),
                "{law:?} l={l}: f={} dE/dl={de}",
                law.elastic_tension(l, l0)
            );
        }
        // Energy is the integral of the force (Simpson, from slack to l).
        let l1 = l0 * 1.15;
        let n = 2000;
        let h = (l1 - l0) / n as f64;
        let mut s = law.elastic_tension(l0, l0) + law.elastic_tension(l1, l0);
        for i in 1..n {
            let w = if i % 2 == 1 { 4.0 } else { 2.0 };
            s += w * law.elastic_tension(l0 + i as f64 * h, l0);
        }
        let integral = s * h / 3.0;
        assert!(close(law.energy(l1, l0), integral, 1e-6), "{law:?}");
    }
}

#[test]
fn blankevoort_is_continuous_at_the_transition_strain() {
    let l0 = 0.030;
    let lt = l0 * 1.06;
    let eps = 1e-12;
    let (fb, fa) = (
        BLANK.elastic_tension(lt - eps, l0),
        BLANK.elastic_tension(lt + eps, l0),
    );
    assert!(close(fb, fa, 1e-8), "{fb} {fa}");
    // Both sides equal k e_t / 2 = 60 N.
    assert!(close(BLANK.elastic_tension(lt, l0), 60.0, 1e-9));
    let (kb, ka) = (BLANK.stiffness(lt - eps, l0), BLANK.stiffness(lt + eps, l0));
    assert!(close(kb, ka, 1e-8), "{kb} {ka}");
    assert!(close(ka, 2000.0 / l0, 1e-8));
    let (eb, ea) = (BLANK.energy(lt - eps, l0), BLANK.energy(lt + eps, l0));
    assert!(close(eb, ea, 1e-8));
}

#[test]
fn element_forces_are_minus_the_energy_gradient_at_each_insertion() {
    let law = QUAD;
    let e = Element::new(
        "X",
        "AL",
        Pt3::new(0.001, 0.01, 0.002),
        Pt3::new(-0.002, -0.005, -0.004),
        law,
        0.012,
    )
    .unwrap();
    let pa = pose_about_axis(&Pt3::new(-0.009, 0.022, 0.0), &Vec3::z(), 0.4);
    let pb = Pose::translation(0.001, -0.002, 0.0005);
    let st = e.calc_state(&pa, &pb, &Velocity::ZERO, &Velocity::ZERO);
    assert!(st.tension > 0.0);
    assert!(close(st.length, e.calc_length(&pa, &pb), 1e-15));
    assert!(close(st.strain, (st.length - 0.012) / 0.012, 1e-12));
    // Finite difference of the energy with respect to a translation of body A.
    let h = 1e-8;
    for k in 0..3 {
        let mut d = Vec3::zeros();
        d[k] = h;
        let ep = e.calc_energy(&(Pose::translation(d.x, d.y, d.z) * pa), &pb);
        let em = e.calc_energy(&(Pose::translation(-d.x, -d.y, -d.z) * pa), &pb);
        let g = (ep - em) / (2.0 * h);
        assert!(
            close(st.force_a[k], -g, 1e-5),
            "k={k}: {} vs {}",
            st.force_a[k],
            -g
        );
        let ep = e.calc_energy(&pa, &(Pose::translation(d.x, d.y, d.z) * pb));
        let em = e.calc_energy(&pa, &(Pose::translation(-d.x, -d.y, -d.z) * pb));
        let g = (ep - em) / (2.0 * h);
        assert!(close(st.force_b()[k], -g, 1e-5));
    }
    // Lengthening rate from the body velocities: B moving along u at 0.1 m/s.
    let u = (st.point_b - st.point_a) / st.length;
    let vb = Velocity {
        v: 0.1 * u,
        w: Vec3::zeros(),
    };
    let st2 = e.calc_state(&pa, &pb, &Velocity::ZERO, &vb);
    assert!(close(st2.rate, 0.1, 1e-12));
}

#[test]
fn bad_parameters_are_clear_errors() {
    let a = Pt3::new(0.0, 0.01, 0.0);
    let b = Pt3::origin();
    let bad = [
        (ForceLaw::Quadratic { stiffness: -1.0 }, 0.01, "stiffness"),
        (ForceLaw::Quadratic { stiffness: 0.0 }, 0.01, "stiffness"),
        (QUAD, -0.01, "slack_length"),
        (QUAD, 0.0, "slack_length"),
        (
            ForceLaw::Blankevoort {
                stiffness: 1.0,
                transition_strain: 0.0,
                damping: 0.0,
            },
            0.01,
            "transition_strain",
        ),
        (
            ForceLaw::Blankevoort {
                stiffness: 1.0,
                transition_strain: 0.06,
                damping: -1.0,
            },
            0.01,
            "damping",
        ),
    ];
    for (law, slack, name) in bad {
        let err = Element::new("AL-9", "AL", a, b, law, slack).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, Error::Parameter { .. }), "{msg}");
        assert!(msg.contains("AL-9") && msg.contains(name), "{msg}");
    }
    // Zero-length element in the reference pose.
    let id = Pose::identity();
    let err = Element::with_reference_slack("Z", "AL", b, b, QUAD, &id, &id, 1.0).unwrap_err();
    assert!(err.to_string().contains("`Z`"), "{err}");
    // Slack from the reference pose, times a factor.
    let e = Element::with_reference_slack("R", "AL", a, b, QUAD, &id, &id, 0.9).unwrap();
    assert!(close(e.slack, 0.009, 1e-12));
}

fn pcl() -> LigamentData {
    LigamentData::load_pcl().unwrap()
}

#[test]
fn pcl_file_has_eleven_elements_and_the_tabulated_values() {
    let d = pcl();
    assert_eq!(d.elements.len(), 11);
    let al: Vec<_> = d.elements.iter().filter(|e| e.bundle == "AL").collect();
    let pm: Vec<_> = d.elements.iter().filter(|e| e.bundle == "PM").collect();
    assert_eq!((al.len(), pm.len()), (7, 4));
    for e in &al {
        assert_eq!(e.law, ForceLaw::Quadratic { stiffness: 1.71e6 });
    }
    for e in &pm {
        assert_eq!(e.law, ForceLaw::Quadratic { stiffness: 3.25e6 });
    }
    let al1 = &d.elements[0];
    assert_eq!(al1.name, "AL-1");
    assert!(close(al1.femur_source.x, -0.0198, 1e-12) && close(al1.tibia.z, -0.0064, 1e-12));
    assert!(close(al1.slack_normal, 0.027, 1e-12) && close(al1.slack_tight, 0.0245, 1e-12));
    // Missing PM-3/PM-4: inside the PM-1/PM-2 footprint (between them in every coordinate).
    let p1 = &d.elements[7];
    let p2 = &d.elements[8];
    for e in &d.elements[9..] {
        for k in 0..3 {
            let (lo, hi) = (p1.femur[k].min(p2.femur[k]), p1.femur[k].max(p2.femur[k]));
            assert!(e.femur[k] >= lo && e.femur[k] <= hi, "{} femur {k}", e.name);
            let (lo, hi) = (p1.tibia[k].min(p2.tibia[k]), p1.tibia[k].max(p2.tibia[k]));
            assert!(e.tibia[k] >= lo && e.tibia[k] <= hi, "{} tibia {k}", e.name);
        }
    }
    assert_eq!(d.tight_factor("AL"), 0.90);
    assert_eq!(d.tight_factor("PM"), 0.95);
    assert_eq!(d.reference_flexion_deg, 30.0);
}

#[test]
fn releases_cut_two_four_and_seven_al_elements_in_order() {
    let d = pcl();
    let lig = d.build(&Slack::TableNormal).unwrap();
    let cut = |n: usize| -> Vec<String> {
        let r = lig.release(n).unwrap();
        r.elements
            .iter()
            .filter(|e| e.released)
            .map(|e| e.name.clone())
            .collect()
    };
    assert!(cut(0).is_empty());
    assert_eq!(cut(1), ["AL-1", "AL-7"]);
    assert_eq!(cut(2), ["AL-1", "AL-2", "AL-6", "AL-7"]);
    let c3 = cut(3);
    assert_eq!(c3.len(), 7);
    assert!(c3.iter().all(|n| n.starts_with("AL-")));
    // The order is most anterior tibial insertion first.
    let x = |n: &str| d.elements.iter().find(|e| e.name == n).unwrap().tibia.x;
    let order = &lig.release_steps[2];
    for w in order.windows(2) {
        assert!(x(&w[0]) >= x(&w[1]), "{w:?}");
    }
    assert!(lig.release(4).is_err());
    let err = lig.released(&["AL-8"]).unwrap_err().to_string();
    assert!(err.contains("AL-8") && err.contains("AL-1"), "{err}");
    // A released element carries no force even when stretched.
    let r3 = lig.release(3).unwrap();
    let stretch = Pose::translation(0.0, -0.05, 0.0);
    let st = r3.calc_state(
        &Pose::identity(),
        &stretch,
        &Velocity::ZERO,
        &Velocity::ZERO,
    );
    assert_eq!(r3.bundle_tension(&st, Some("AL")), 0.0);
    assert!(r3.bundle_tension(&st, Some("PM")) > 0.0);
}

#[test]
fn tight_pcl_scales_the_reference_slack_by_bundle() {
    let d = pcl();
    let (p, dir) = FemoralParams::default().flexion_axis();
    let femur = pose_about_axis(&p, &dir, 30f64.to_radians());
    let tibia = Pose::identity();
    let normal = d
        .build(&Slack::Reference {
            femur,
            tibia,
            tight: false,
        })
        .unwrap();
    let tight = d
        .build(&Slack::Reference {
            femur,
            tibia,
            tight: true,
        })
        .unwrap();
    for (n, t) in normal.elements.iter().zip(&tight.elements) {
        let f = if n.bundle == "AL" { 0.90 } else { 0.95 };
        assert!(close(t.slack, f * n.slack, 1e-12));
        // Normal: slack = length at 30 deg, so zero force there.
        assert!(close(n.calc_length(&femur, &tibia), n.slack, 1e-12));
        assert_eq!(n.calc_tension(&femur, &tibia), 0.0);
        assert!(t.calc_tension(&femur, &tibia) > 0.0);
    }
    // Bundle totals add up to the whole, and the wrench is consistent.
    let st = tight.calc_state(&femur, &tibia, &Velocity::ZERO, &Velocity::ZERO);
    let total = tight.bundle_tension(&st, None);
    let parts = tight.bundle_tension(&st, Some("AL")) + tight.bundle_tension(&st, Some("PM"));
    assert!(close(total, parts, 1e-12));
    assert!((st.wrench_a.force + st.wrench_b.force).norm() < 1e-9);
    assert!(close(
        st.wrench_a.force.norm(),
        tight.bundle_force_a(&st, None).norm(),
        1e-12
    ));
    assert_eq!(tight.bundles(), ["AL", "PM"]);
}

/// Lengths at 30 deg flexion (femur rotated about the CR flexion axis) against
/// the tabulated normal slack lengths: the frame-convention check reported in
/// docs/ligaments.md. Run with `--nocapture` to print the table.
#[test]
fn lengths_at_30_deg_against_tabulated_slack() {
    let d = pcl();
    let text =
        std::fs::read_to_string(tkr::implants::models_dir().join("implants/cr_condylar.toml"))
            .unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let fp: FemoralParams = v["femoral"].clone().try_into().unwrap();
    let (p, dir) = fp.flexion_axis();
    let femur = pose_about_axis(&p, &dir, 30f64.to_radians());
    let lig = d.build(&Slack::TableNormal).unwrap();
    println!("| element | tabulated slack (mm) | as given (mm) | ratio | corrected (mm) | ratio |");
    println!("|---|---|---|---|---|---|");
    let mut ratios = Vec::new();
    for (e, data) in lig.elements.iter().zip(&d.elements) {
        // As written in the source (no femoral frame correction).
        let raw = (femur * data.femur_source - e.b).norm();
        let r = raw / e.slack;
        ratios.push(r);
        let l = e.calc_length(&femur, &Pose::identity());
        println!(
            "| {} | {:.1} | {:.1} | {:.2} | {:.1} | {:.2} |",
            e.name,
            e.slack * 1e3,
            raw * 1e3,
            r,
            l * 1e3,
            l / e.slack
        );
        // With the file's correction (mirrored z, femoral origin offset),
        // every element of the source is within 5 % of its tabulated slack;
        // PM-3 and PM-4, placed by us, within 10 %.
        let tol = if e.name == "PM-3" || e.name == "PM-4" {
            0.10
        } else {
            0.05
        };
        assert!((l / e.slack - 1.0).abs() < tol, "{}: {l}", e.name);
    }
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    println!("mean ratio as given {mean:.3}");
    // Loose (docs/ligaments.md): as given, every element is 0.6-0.85 of its
    // tabulated slack, with a nearly uniform ratio.
    for r in &ratios {
        assert!(*r > 0.6 && *r < 0.85, "{ratios:?}");
    }
    assert!(mean > 0.68 && mean < 0.75, "{mean}");
    // The correction puts every femoral insertion medial of its tibial one,
    // by less than 6 mm: a PCL running nearly in the sagittal plane.
    for e in &lig.elements {
        let dz = e.a.z - e.b.z;
        assert!(dz < 0.0 && dz > -0.006, "{}: {dz}", e.name);
    }
    assert!(d.femur_frame.mirror_z);
}

#[test]
fn bad_data_files_name_the_file_and_element() {
    let good =
        std::fs::read_to_string(tkr::implants::models_dir().join("ligaments/pcl.toml")).unwrap();
    let path = Path::new("bad_pcl.toml");
    let neg = good.replacen("stiffness = 1.71e6", "stiffness = -1.71e6", 1);
    let err = LigamentData::from_toml(&neg, path).unwrap_err().to_string();
    assert!(
        err.contains("bad_pcl.toml") && err.contains("AL-1") && err.contains("stiffness"),
        "{err}"
    );
    let neg = good.replacen("slack_normal = 0.0270", "slack_normal = -0.027", 1);
    let err = LigamentData::from_toml(&neg, path).unwrap_err().to_string();
    assert!(
        err.contains("AL-1") && err.contains("slack_normal"),
        "{err}"
    );
    let unk = good.replacen("\"AL-7\", \"AL-2\"", "\"AL-77\", \"AL-2\"", 1);
    let err = LigamentData::from_toml(&unk, path).unwrap_err().to_string();
    assert!(
        err.contains("AL-77") && err.contains("release_order"),
        "{err}"
    );
    let typo = good.replacen(
        "law = \"quadratic\"",
        "law = \"quadratic\"\nstifness = 1.0",
        1,
    );
    let err = LigamentData::from_toml(&typo, path)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("bad_pcl.toml") && err.contains("stifness"),
        "{err}"
    );
    let bl = good.replacen("law = \"quadratic\"", "law = \"blankevoort\"", 1);
    let err = LigamentData::from_toml(&bl, path).unwrap_err().to_string();
    assert!(err.contains("transition_strain"), "{err}");
}
