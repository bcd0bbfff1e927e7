//! The test frame's channel registry (`tkr::testframe::channels`): one
//! entry per channel, read back from a real sample. Each extractor gives
//! the quantity its name and description say (the coordinate from neutral,
//! the region's counts as whole numbers, the ligament's bundle tensions
//! summing to its total), and the protocol's channels, the Lua `ch` names
//! and the CSV header are the registry's.

use std::sync::Arc;

use tkr::implants::{resolve_implant, Implant};
use tkr::protocol::exec::{build_frame, channels_of, load_implant};
use tkr::testframe::channels::{registry, Kind};
use tkr::testframe::run::find_neutral;
use tkr::testframe::test_spec::Neutral;
use tkr::testframe::{FrameOptions, FrameSim, LigamentSpec, TestFrame};

fn settled(frame: &TestFrame) -> (tkr::testframe::Sample, Neutral) {
    let mut sim = FrameSim::new(frame);
    sim.axial = Arc::new(|_| 300.0);
    let (ap, ml) = find_neutral(&mut sim, 300.0, 1e-6).unwrap();
    let si = sim.data.q[frame.c.si.index()];
    let s = sim.sample(0.0, false).unwrap();
    (s, Neutral { ap, ml, si })
}

#[test]
fn each_channel_reads_what_it_names() {
    let implant = Arc::new(Implant::load(&resolve_implant("cr_condylar").unwrap()).unwrap());
    let frame = TestFrame::new(
        implant,
        FrameOptions {
            ligament: Some(LigamentSpec::new("pcl")),
            ..FrameOptions::default()
        },
    )
    .unwrap();
    let (s, n) = settled(&frame);
    let reg = registry(&frame, n);
    // A neutral shifted from the settled one: the displacement channels
    // move by the shift, the forces do not.
    let shifted = Neutral {
        ap: n.ap - 0.001,
        ml: n.ml + 0.002,
        si: n.si,
    };
    let row = reg.row(&s);
    let moved = registry(&frame, shifted).row(&s);
    let at = |name: &str| reg.entries().iter().position(|c| c.name == name).unwrap();
    assert_eq!(row.len(), reg.entries().len());
    assert_eq!(row[at("time")], 0.0);
    assert!(row[at("ap")].abs() < 1e-12 && row[at("ml")].abs() < 1e-12);
    assert!((moved[at("ap")] - 0.001).abs() < 1e-15);
    assert!((moved[at("ml")] + 0.002).abs() < 1e-15);
    assert_eq!(moved[at("ap_force")], row[at("ap_force")]);
    assert_eq!(row[at("axial_load")], 300.0);
    // The contact carries the axial load and the PCL's pull, whose
    // vertical part is at most its tension (Y up in the frame).
    let (fy, pcl) = (row[at("contact_force_y")], row[at("pcl_force")]);
    assert!(fy > 299.0 && fy < 300.0 + pcl + 1.0, "{fy} N, PCL {pcl} N");
    let mut engaged = 0.0;
    for c in reg.entries() {
        assert!(
            !c.unit.is_empty() && !c.description.is_empty(),
            "{}",
            c.name
        );
        let v = row[at(&c.name)];
        if c.name.starts_with("engaged_springs_") {
            assert_eq!(c.kind, Kind::Integer, "{} is a count", c.name);
            assert_eq!(v.fract(), 0.0);
            engaged += v;
        } else {
            assert_eq!(c.kind, Kind::Real, "{}", c.name);
        }
    }
    assert_eq!(engaged, s.engaged.iter().sum::<usize>() as f64);
    assert!(engaged > 0.0, "seated on the insert");
    // The PCL: element tensions, bundle sums, the total.
    let l = &frame.ligament.as_ref().unwrap().ligament;
    let total = row[at("pcl_force")];
    let bundles: f64 = l
        .bundles()
        .iter()
        .map(|b| row[at(&format!("pcl_{b}_force"))])
        .sum();
    let elements: f64 = l
        .elements
        .iter()
        .map(|e| row[at(&format!("pcl_{}_force", e.name))])
        .sum();
    assert!(
        (bundles - total).abs() <= 1e-9 * total.abs().max(1.0),
        "{bundles} vs {total}"
    );
    assert!((elements - total).abs() <= 1e-9 * total.abs().max(1.0));
}

#[test]
fn a_protocol_records_the_registry_and_its_phase() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("lua/ap_drawer.lua");
    let sets = [("cycles", "0.5"), ("dt", "0.2")].map(|(k, v)| (k.to_string(), v.to_string()));
    let (_, plan) = tkr::lua::Script::load(&path, &sets, tkr::lua::Limits::default()).unwrap();
    let tkr::protocol::spec::Plan::Single(p) = plan else {
        panic!()
    };
    let frame = build_frame(&p, load_implant(&p).unwrap()).unwrap();
    let ch = channels_of(&p, &frame).unwrap();
    let reg = registry(&frame, Default::default());
    let names: Vec<&str> = ch.all.iter().map(|c| c.name.as_str()).collect();
    let from_registry: Vec<&str> = reg.entries().iter().map(|c| c.name.as_str()).collect();
    assert_eq!(&names[..names.len() - 1], &from_registry[..]);
    assert_eq!(names.last(), Some(&"phase"));
    let header = ch.recorded_set().unwrap();
    assert_eq!(header.len(), names.len());
    // The kinds reach the header: counts (springs, the phase number) are
    // Integer, and a run gives them as whole numbers; under the 300 N axial
    // load the medial condyle carries springs and the one phase is 1.
    let counts: Vec<usize> = (0..header.len())
        .filter(|&i| header.iter().nth(i).unwrap().kind == Kind::Integer)
        .collect();
    let count_names: Vec<&str> = counts.iter().map(|&i| names[i]).collect();
    assert_eq!(
        count_names,
        [
            "engaged_springs_medial",
            "engaged_springs_lateral",
            "engaged_springs_spine",
            "phase"
        ]
    );
    let mut rows = Vec::new();
    tkr::protocol::exec::run_on(&p, &frame, None, &mut |r: &[f64]| {
        rows.push(r.to_vec());
        Ok(())
    })
    .unwrap();
    assert!(rows.len() > 5);
    for r in &rows {
        for &i in &counts {
            assert!(
                r[i] >= 0.0 && r[i].fract() == 0.0,
                "{} = {}",
                names[i],
                r[i]
            );
        }
        assert!(
            r[counts[0]] > 0.0,
            "no medial springs engaged at t = {}",
            r[0]
        );
        assert_eq!(r[counts[3]], 1.0);
    }
    // The regions' axial shares carry the axial load (SI is free, so the
    // femur is in equilibrium along it: a force balance, not the sum the
    // extractor forms), and each is at most its normal-force sum.
    let col = |n: &str| names.iter().position(|c| *c == n).unwrap();
    for r in &rows {
        let fy: f64 = ["medial", "lateral", "spine"]
            .iter()
            .map(|g| r[col(&format!("contact_fy_{g}"))])
            .sum();
        let w = r[col("axial_load")];
        assert!((fy - w).abs() < 1e-3 * w, "t = {}: {fy} N vs {w} N", r[0]);
        for g in ["medial", "lateral", "spine"] {
            let (a, n) = (
                r[col(&format!("contact_fy_{g}"))],
                r[col(&format!("contact_force_{g}"))],
            );
            assert!(a <= n + 1e-9, "{g}: axial {a} > normal {n}");
        }
    }
}
