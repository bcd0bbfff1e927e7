//! Cost of the Lua per-sample hook (`cargo bench --bench protocol`): the same
//! short AP drawer (half a cycle, 201 samples, quasi-static, PS implant) run
//! without a hook, with a hook that returns nothing, and with a hook that
//! reads channels and sets a controlled load; plus the bare cost of one hook
//! call on a full channel row. Prints a table with the ratios to the run
//! without a hook.

use std::path::Path;
use std::time::Instant;

use tkr::lua::{Limits, Script};
use tkr::protocol::exec::{build_frame, channels_of, load_implant, run_on, Hook};
use tkr::protocol::spec::Plan;

fn script(hook: &str) -> String {
    format!(
        r#"
        local m = tkr.cycle{{lo = -0.005, hi = 0.005, freq = 0.125, cycles = 0.5}}
        return tkr.protocol{{
          name = "bench", axial = 300, sample_interval = 0.04,
          phases = {{{{ duration = tkr.duration(m),
            drive = {{ ap = tkr.prescribe(m), vv = "free", ml = tkr.controlled(0) }},
            {hook} }}}},
        }}"#
    )
}

fn main() {
    let variants = [
        ("no hook", String::new()),
        (
            "hook returning nil",
            "hook = function(t, ch, phase) return nil end".to_string(),
        ),
        (
            "hook setting a load",
            "hook = function(t, ch, phase) return { ml = -1e3 * ch.ml + 0 * ch.ap_force } end"
                .to_string(),
        ),
    ];
    let mut base = None;
    println!("| variant | run [ms] (median of 5) | ratio | samples |");
    println!("|---|---|---|---|");
    let mut frame_and_row = None;
    for (name, hook) in &variants {
        let (mut s, plan) = Script::from_source(
            &script(hook),
            Path::new("bench.lua"),
            &[],
            Limits::default(),
        )
        .unwrap();
        let Plan::Single(p) = plan else {
            unreachable!()
        };
        let frame = build_frame(&p, load_implant(&p).unwrap()).unwrap();
        let mut times = Vec::new();
        let mut n = 0;
        for _ in 0..5 {
            n = 0;
            let t0 = Instant::now();
            let h: Option<&mut dyn Hook> = if p.has_hooks() { Some(&mut s) } else { None };
            run_on(&p, &frame, h, &mut |_| {
                n += 1;
                Ok(())
            })
            .unwrap();
            times.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        let med = times[2];
        let b = *base.get_or_insert(med);
        println!("| {name} | {med:.1} | {:.3} | {n} |", med / b);
        if p.has_hooks() && frame_and_row.is_none() {
            let ch = channels_of(&p, &frame).unwrap();
            frame_and_row = Some((s, ch.names(), p.phases[0].hook.unwrap()));
        }
    }
    let (mut s, names, hook) = frame_and_row.unwrap();
    let row: Vec<f64> = (0..names.len()).map(|i| i as f64 * 0.1).collect();
    let calls = 20_000;
    let t0 = Instant::now();
    for _ in 0..calls {
        std::hint::black_box(s.call(hook, "phase 1", &names, &row).unwrap());
    }
    let per = t0.elapsed().as_secs_f64() / calls as f64 * 1e6;
    println!();
    println!(
        "one hook call with a {}-channel row: {per:.2} us ({calls} calls)",
        names.len()
    );
}
