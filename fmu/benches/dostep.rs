//! FMU overhead (`cargo bench -p tkr-fmu --bench dostep`): the same AP
//! drawer (half a cycle at 0.125 Hz, 8 s, quasi-static, PS implant) stepped
//! at a 10 ms communication step (a) by the engine's own stepper, reading
//! its channel row, and (b) through tkr.so's C ABI, fmi2DoStep plus
//! fmi2GetReal of every output per step. Both timed from the initialised
//! state (after the neutral position; model loading excluded from both).
//! Prints both and the ratio; target for (b)/(a) - 1: under 5 %.

use std::ffi::{c_char, c_int, c_void, CString};
use std::time::Instant;

use libloading::Library;
use tkr::lua::{Limits, Script};
use tkr::protocol::exec::{build_frame, load_implant};
use tkr::protocol::spec::Plan;
use tkr::protocol::stepper::Stepper;

#[path = "../tests/common/mod.rs"]
mod common;

const H: f64 = 0.01;

fn main() {
    let packed = common::packed("fmu-bench");
    let dir = packed.dir.clone();
    let res = dir.join("resources");
    let sets = vec![("cycles".to_string(), "0.5".to_string())];

    // (a) the engine.
    let (_, plan) = Script::load(&res.join("lua/ap_drawer.lua"), &sets, Limits::default()).unwrap();
    let Plan::Single(mut p) = plan else {
        unreachable!()
    };
    p.model.implant = tkr::implants::resolve_implant_in(&res.join("models"), &p.model.implant)
        .unwrap()
        .display()
        .to_string();
    let frame = build_frame(&p, load_implant(&p).unwrap()).unwrap();
    let mut engine = Vec::new();
    let mut steps = 0;
    for _ in 0..5 {
        let mut st = Stepper::new(p.clone(), &frame).unwrap();
        let t0 = Instant::now();
        let mut k = 0;
        let mut sum = 0.0;
        while st.finished().is_none() {
            k += 1;
            st.step_to(k as f64 * H, None).unwrap();
            sum += st.row().iter().sum::<f64>();
        }
        std::hint::black_box(sum);
        steps = k;
        engine.push(t0.elapsed().as_secs_f64());
    }

    // (b) the FMU.
    let lib = unsafe { Library::new(dir.join("binaries/linux64/tkr.so")) }.unwrap();
    let table = std::fs::read_to_string(res.join("variables.tsv")).unwrap();
    let vr_of = |n: &str| -> u32 {
        table
            .lines()
            .find(|l| l.split('\t').nth(1) == Some(n))
            .unwrap()
            .split('\t')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let outputs: Vec<u32> = table
        .lines()
        .filter(|l| l.split('\t').nth(2) == Some("Real") && l.split('\t').nth(3) == Some("output"))
        .map(|l| l.split('\t').next().unwrap().parse().unwrap())
        .collect();
    type Comp = *mut c_void;
    unsafe {
        let inst: libloading::Symbol<
            unsafe extern "C" fn(
                *const c_char,
                c_int,
                *const c_char,
                *const c_char,
                *const c_void,
                c_int,
                c_int,
            ) -> Comp,
        > = lib.get(b"fmi2Instantiate").unwrap();
        let setup: libloading::Symbol<
            unsafe extern "C" fn(Comp, c_int, f64, f64, c_int, f64) -> c_int,
        > = lib.get(b"fmi2SetupExperiment").unwrap();
        let enter: libloading::Symbol<unsafe extern "C" fn(Comp) -> c_int> =
            lib.get(b"fmi2EnterInitializationMode").unwrap();
        let exit: libloading::Symbol<unsafe extern "C" fn(Comp) -> c_int> =
            lib.get(b"fmi2ExitInitializationMode").unwrap();
        let step: libloading::Symbol<unsafe extern "C" fn(Comp, f64, f64, c_int) -> c_int> =
            lib.get(b"fmi2DoStep").unwrap();
        let get: libloading::Symbol<
            unsafe extern "C" fn(Comp, *const u32, usize, *mut f64) -> c_int,
        > = lib.get(b"fmi2GetReal").unwrap();
        let set: libloading::Symbol<
            unsafe extern "C" fn(Comp, *const u32, usize, *const f64) -> c_int,
        > = lib.get(b"fmi2SetReal").unwrap();
        let free: libloading::Symbol<unsafe extern "C" fn(Comp)> =
            lib.get(b"fmi2FreeInstance").unwrap();
        let name = CString::new("bench").unwrap();
        let g = CString::new(packed.guid.as_str()).unwrap();
        let uri = CString::new(format!("file://{}", res.display())).unwrap();
        let mut fmu_t = Vec::new();
        let mut vals = vec![0.0; outputs.len()];
        for _ in 0..5 {
            let c = inst(
                name.as_ptr(),
                1,
                g.as_ptr(),
                uri.as_ptr(),
                std::ptr::null(),
                0,
                0,
            );
            assert!(!c.is_null());
            assert_eq!(set(c, &vr_of("cycles"), 1, &0.5), 0);
            assert_eq!(setup(c, 0, 0.0, 0.0, 0, 0.0), 0);
            assert_eq!(enter(c), 0);
            assert_eq!(exit(c), 0);
            let t0 = Instant::now();
            let mut k = 0;
            let mut sum = 0.0;
            loop {
                let s = step(c, k as f64 * H, H, 1);
                if s != 0 {
                    break;
                }
                k += 1;
                assert_eq!(
                    get(c, outputs.as_ptr(), outputs.len(), vals.as_mut_ptr()),
                    0
                );
                sum += vals.iter().sum::<f64>();
            }
            std::hint::black_box(sum);
            fmu_t.push(t0.elapsed().as_secs_f64());
            free(c);
        }
        let med = |v: &mut Vec<f64>| {
            v.sort_by(f64::total_cmp);
            v[2]
        };
        let (a, b) = (med(&mut engine), med(&mut fmu_t));
        println!("| path | wall [s] (median of 5) | steps |");
        println!("|---|---|---|");
        println!("| engine stepper, row per step | {a:.3} | {steps} |");
        println!(
            "| FMU: fmi2DoStep + fmi2GetReal of {} outputs | {b:.3} | {steps} |",
            outputs.len()
        );
        println!();
        println!(
            "FMU / engine = {:.4} (overhead {:+.2} %; target < 5 %) at a {} ms communication step",
            b / a,
            (b / a - 1.0) * 100.0,
            H * 1e3
        );
    }
}
