//! The stepped protocol (what the FMU runs): quasi-static, stepped at the
//! sample interval, bit for bit the one-shot engine; continues bit for bit
//! from a restored or
//! deserialised state, hands coordinates to outside inputs, and ends with a
//! reason.

use std::path::Path;

use tkr::lua::{Limits, Script};
use tkr::protocol::exec::{build_frame, load_implant, run_on};
use tkr::protocol::spec::{Plan, Protocol};
use tkr::protocol::stepper::{InputMode, StepState, Stepper};

fn drawer(extra: &[(&str, &str)]) -> Protocol {
    let mut s = vec![
        ("cycles".to_string(), "0.5".to_string()),
        ("dt".into(), "0.2".into()),
    ];
    s.extend(extra.iter().map(|(k, v)| (k.to_string(), v.to_string())));
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("lua/ap_drawer.lua");
    let (_, plan) = Script::load(&path, &s, Limits::default()).unwrap();
    let Plan::Single(p) = plan else { panic!() };
    p
}

#[test]
fn stepping_at_the_sample_interval_matches_the_engine_and_restores_bit_for_bit() {
    let p = drawer(&[]);
    let frame = build_frame(&p, load_implant(&p).unwrap()).unwrap();
    let mut rows = Vec::new();
    run_on(&p, &frame, None, &mut |r| {
        rows.push(r.to_vec());
        Ok(())
    })
    .unwrap();
    let mut st = Stepper::new(p.clone(), &frame).unwrap();
    let mut stepped = vec![st.row().to_vec()];
    let mut saved: Option<(StepState, usize)> = None;
    let mut k = 1;
    while st.finished().is_none() {
        let t = k as f64 * p.sample_interval;
        assert!(st.step_to(t.min(p.duration()), None).unwrap());
        stepped.push(st.row().to_vec());
        if k == 7 {
            saved = Some((st.state().clone(), stepped.len()));
        }
        k += 1;
    }
    assert_eq!(st.finished(), Some("protocol complete"));
    assert!(
        !st.step_to(p.duration() + 1.0, None).unwrap(),
        "no steps after the end"
    );
    assert_eq!(stepped.len(), rows.len());
    // Quasi-static: the same Newton iterations (same predictor) as one long
    // run, so every channel is bit for bit the engine's.
    for (a, b) in stepped.iter().zip(&rows) {
        assert_eq!(a.len(), b.len());
        for (k, (x, y)) in a.iter().zip(b).enumerate() {
            assert_eq!(
                x.to_bits(),
                y.to_bits(),
                "t = {}, column {k}: {x} vs {y}",
                a[0]
            );
        }
    }
    // Roll back to step 7 (also through bytes) and continue: bit-identical.
    let (s7, n7) = saved.unwrap();
    let back = StepState::from_bytes(&s7.to_bytes()).unwrap();
    assert_eq!(back, s7);
    st.restore(&back).unwrap();
    let mut k = 8;
    let mut again = Vec::new();
    while st.finished().is_none() {
        st.step_to((k as f64 * p.sample_interval).min(p.duration()), None)
            .unwrap();
        again.push(st.row().to_vec());
        k += 1;
    }
    for (a, b) in again.iter().zip(&stepped[n7..]) {
        for (x, y) in a.iter().zip(b) {
            assert_eq!(x.to_bits(), y.to_bits());
        }
    }
    assert!(StepState::from_bytes(&[1, 2, 3]).is_err());
}

#[test]
fn an_input_takes_a_coordinate_over_from_the_script() {
    let p = drawer(&[]);
    let frame = build_frame(&p, load_implant(&p).unwrap()).unwrap();
    let mut st = Stepper::new(p, &frame).unwrap();
    st.inputs_mut().ap = InputMode::Position(0.002);
    st.step_to(0.2, None).unwrap();
    assert!((st.row()[1] - 0.002).abs() < 1e-12, "AP {}", st.row()[1]);
    let held = st.row()[2];
    assert!(held > 1.0, "holding 2 mm anterior takes a force: {held}");
    // Now push with that force instead: the insert stays there.
    st.inputs_mut().ap = InputMode::Force(held);
    st.step_to(0.4, None).unwrap();
    assert!((st.row()[1] - 0.002).abs() < 2e-6, "AP {}", st.row()[1]);
    st.inputs_mut().axial = Some(500.0);
    st.step_to(0.6, None).unwrap();
    assert_eq!(st.row()[9], 500.0);
}
