//! The warm contact search (seeds + conservative skip) must give the same
//! result as the cold search (a BVH query for every spring), over random
//! small and large motions, on convex, wavy and real implant surfaces.

use std::sync::Arc;

use proptest::prelude::*;
use tkr::contact::{
    ContactPair, ContactParams, ContactResult, SearchMode, SearchState, TargetMesh,
};
use tkr::geometry::shapes::{plate, sphere_cap};
use tkr::geometry::springs::{RegionLayerSpec, SpringLayer};
use tkr::geometry::{Component, Mesh, RegionMap};
use tkr::math::{Pose, Pt3, Velocity};

fn layer() -> SpringLayer {
    let mesh = plate(0.03, 0.03, 90, 90).unwrap();
    let regions = RegionMap::single("plate", mesh.num_triangles());
    let spec = RegionLayerSpec::per_spring("plate", 1.7e-6, 4.4e5, 200.0);
    SpringLayer::build(&Component { mesh, regions }, &[spec], "test").unwrap()
}

/// A downward-facing wavy sheet: y = a sin(x/w) cos(z/w), normals -Y.
fn wavy() -> Mesh {
    let n = 120;
    let l = 0.04;
    let mut v = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let x = -0.5 * l + l * i as f64 / n as f64;
            let z = -0.5 * l + l * j as f64 / n as f64;
            v.push(Pt3::new(
                x,
                0.0015 * (x / 0.004).sin() * (z / 0.005).cos(),
                z,
            ));
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut t = Vec::new();
    for j in 0..n {
        for i in 0..n {
            t.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
            t.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh::new("wavy", v, t).unwrap()
}

fn same(a: &ContactResult, b: &ContactResult) -> Result<(), TestCaseError> {
    prop_assert_eq!(a.engaged, b.engaged);
    prop_assert_eq!(a.force_on_target, b.force_on_target);
    prop_assert_eq!(a.moment_on_target, b.moment_on_target);
    prop_assert_eq!(a.stiffness, b.stiffness);
    prop_assert_eq!(&a.spring_force, &b.spring_force);
    prop_assert_eq!(&a.regions, &b.regions);
    Ok(())
}

#[derive(Clone, Debug)]
struct Step {
    t: [f64; 3],
    r: [f64; 3],
}

fn step(scale: f64, rot: f64) -> impl Strategy<Value = Step> {
    (
        prop::array::uniform3(-scale..scale),
        prop::array::uniform3(-rot..rot),
    )
        .prop_map(|(t, r)| Step { t, r })
}

fn steps() -> impl Strategy<Value = Vec<Step>> {
    prop::collection::vec(
        prop_oneof![
            6 => step(2e-6, 1e-4),   // a solver step
            3 => step(1e-4, 3e-3),   // a large step
            1 => step(6e-3, 0.3),    // a jump
        ],
        1..40,
    )
}

fn run(pair: &ContactPair, start: Pose, steps: &[Step]) -> Result<(), TestCaseError> {
    let mut warm = pair.new_state();
    let mut out_w = pair.new_result();
    let mut out_c = pair.new_result();
    let mut pose = start;
    let vel = Velocity {
        v: nalgebra::Vector3::new(0.01, -0.02, 0.003),
        w: nalgebra::Vector3::new(0.1, 0.0, -0.2),
    };
    for s in steps {
        let d = Pose::new(nalgebra::Vector3::from(s.t), nalgebra::Vector3::from(s.r));
        pose = d * pose;
        // Keep the target near the layer so contact keeps changing.
        if pose.translation.y.abs() > 0.05 {
            pose = start;
        }
        let base = Pose::identity();
        pair.evaluate(
            &mut warm,
            &mut out_w,
            &pose,
            &vel,
            &base,
            &Velocity::ZERO,
            SearchMode::Warm,
        )
        .unwrap();
        let mut cold = pair.new_state();
        pair.evaluate(
            &mut cold,
            &mut out_c,
            &pose,
            &vel,
            &base,
            &Velocity::ZERO,
            SearchMode::Cold,
        )
        .unwrap();
        same(&out_w, &out_c)?;
    }
    Ok(())
}

fn sphere_pair() -> ContactPair {
    let target = TargetMesh::new(sphere_cap(0.03, 0.6, 150).unwrap()).unwrap();
    ContactPair::new(layer(), Arc::new(target), ContactParams::default()).unwrap()
}

fn wavy_pair() -> ContactPair {
    ContactPair::new(
        layer(),
        Arc::new(TargetMesh::new(wavy()).unwrap()),
        ContactParams::default(),
    )
    .unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn warm_equals_cold_on_a_sphere(s in steps()) {
        thread_local!(static PAIR: ContactPair = sphere_pair());
        PAIR.with(|p| run(p, Pose::translation(0.0, 0.03 - 3e-5, 0.0), &s))?;
    }

    #[test]
    fn warm_equals_cold_on_a_wavy_surface(s in steps()) {
        thread_local!(static PAIR: ContactPair = wavy_pair());
        PAIR.with(|p| run(p, Pose::translation(0.0, 0.0013, 0.0), &s))?;
    }
}

/// Evaluate `pair` at rest with the target at `pose`: warm with `state` into
/// `out_w`, cold with a fresh state into `out_c`.
fn at_rest_warm_and_cold(
    pair: &ContactPair,
    state: &mut SearchState,
    out_w: &mut ContactResult,
    out_c: &mut ContactResult,
    pose: &Pose,
) {
    for (st, out, mode) in [
        (state, out_w, SearchMode::Warm),
        (&mut pair.new_state(), out_c, SearchMode::Cold),
    ] {
        pair.evaluate(
            st,
            out,
            pose,
            &Velocity::ZERO,
            &Pose::identity(),
            &Velocity::ZERO,
            mode,
        )
        .unwrap();
    }
}

#[test]
fn warm_path_is_used_and_skips_far_springs_on_a_fixed_trajectory() {
    let pair = sphere_pair();
    let mut st = pair.new_state();
    let mut out = pair.new_result();
    let mut out_c = pair.new_result();
    let (mut warm, mut skipped, mut cold_n) = (0, 0, 0);
    for k in 0..200 {
        let x = 2e-4 * (k as f64 * 0.01).sin();
        let pose = Pose::translation(x, 0.03 - 3e-4, 0.0);
        at_rest_warm_and_cold(&pair, &mut st, &mut out, &mut out_c, &pose);
        assert!(out.engaged > 10);
        assert_eq!(out.force_on_target, out_c.force_on_target);
        if k > 0 {
            warm += out.stats.warm + out.stats.kept;
            skipped += out.stats.skipped;
            cold_n += out.stats.cold;
        }
    }
    eprintln!("warm {warm}, skipped {skipped}, cold {cold_n}");
    // Most springs are far from contact and skipped; the BVH fallback serves
    // springs near the cap's open rim (where the sign of the distance may
    // jump) and springs too far from the surface for the ring certificate.
    assert!(
        skipped > 10 * (warm + cold_n),
        "warm {warm}, skipped {skipped}, cold {cold_n}"
    );
    assert!(
        warm >= 199 * 8,
        "engaged springs answered warm or on their kept triangle: {warm}"
    );
    assert!(
        cold_n < (warm + cold_n + skipped) / 20,
        "warm {warm}, skipped {skipped}, cold {cold_n}"
    );
}

/// Point queries off the femoral surface of the default PS implant, 0-3 mm
/// on either side (box walls, condyles, cam and rim), from seeds near the
/// answer or anywhere: the warm query (ring walk, then the BVH within the
/// distance the walk attained) must return the cold query's canonical
/// feature, distance and gradient bit for bit.
#[test]
fn warm_point_query_equals_cold_query_off_the_surface() {
    let path = tkr::implants::resolve_implant("ps_medium").unwrap();
    let implant = tkr::implants::Implant::load(&path).unwrap();
    let target = implant.tibiofemoral.target();
    let mesh = target.mesh();
    let n = mesh.num_triangles();
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut near_ring, mut far) = (0, 0);
    for _ in 0..6000 {
        let t = ((next() * n as f64) as usize).min(n - 1);
        let [a, b, c] = mesh.triangle(t);
        let centre = (a.coords + b.coords + c.coords) / 3.0;
        let normal = (b - a).cross(&(c - a)).normalize();
        let jitter = tkr::math::Vec3::new(next() - 0.5, next() - 0.5, next() - 0.5) * 0.001;
        let h = (next() - 0.5) * 0.006;
        let q = Pt3::from(centre + normal * h + jitter);
        let cold = target.closest_cold(&q);
        let seed = if next() < 0.7 {
            t as u32
        } else {
            ((next() * n as f64) as u32).min(n as u32 - 1)
        };
        let (warm, _) = target.closest_warm(&q, seed);
        assert_eq!(warm.feature, cold.feature, "q = {q:?}, seed {seed}");
        assert_eq!(
            warm.distance.to_bits(),
            cold.distance.to_bits(),
            "q = {q:?}"
        );
        assert_eq!(warm.gradient, cold.gradient, "q = {q:?}");
        if cold.distance.abs() < 0.001 {
            near_ring += 1;
        } else {
            far += 1;
        }
    }
    assert!(
        near_ring > 1000 && far > 1000,
        "{near_ring} near, {far} far"
    );
}

/// A slow drawer in miniature: the wavy sheet slides +-2 mm over the plate
/// for three cycles, so every spring sweeps the same path six times. The
/// clearance lattice (nodes in the target frame, docs/contact.md) must
/// certify springs on the later passes, and the result must equal the cold
/// search at every step: a node bound that forgot the spring's offset from
/// its node, or a stale node, would report a spring in contact as clear.
#[test]
fn lattice_certificates_on_a_repeated_path_equal_the_cold_search() {
    let pair = wavy_pair();
    let mut warm = pair.new_state();
    let mut out_w = pair.new_result();
    let mut out_c = pair.new_result();
    let per_cycle = 120;
    let mut exact = [0usize; 3];
    let mut certified = [0usize; 3];
    for k in 0..3 * per_cycle {
        let phase = std::f64::consts::TAU * k as f64 / per_cycle as f64;
        let pose = Pose::new(
            nalgebra::Vector3::new(2e-3 * phase.sin(), 0.0011 + 2e-5 * phase.cos(), 0.0),
            nalgebra::Vector3::new(0.0, 0.0, 2e-3 * phase.sin()),
        );
        at_rest_warm_and_cold(&pair, &mut warm, &mut out_w, &mut out_c, &pose);
        assert!(
            out_w.engaged > 20,
            "step {k}: {} springs engaged",
            out_w.engaged
        );
        same(&out_w, &out_c).unwrap_or_else(|e| panic!("step {k}: {e}"));
        let c = k / per_cycle;
        exact[c] += out_w.stats.warm + out_w.stats.cold + out_w.stats.nodes;
        certified[c] += out_w.stats.lattice;
    }
    eprintln!("exact queries per cycle {exact:?}, lattice-certified {certified:?}");
    assert!(certified[1] > 0 && certified[2] > 0, "{certified:?}");
    // The later cycles revisit the first cycle's nodes.
    assert!(exact[2] < exact[0], "{exact:?}");
}
