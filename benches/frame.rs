//! Full AP drawer on the default PS model (3 cycles at 0.125 Hz, about 26 s
//! simulated with the start and return ramps, samples every 0.04 s), timed
//! per method on one thread, beside the issue-3 targets (implicit <= 1 s,
//! quasi-static <= 0.1 s, explicit reported), and the cost of the quasi-static
//! run as the spring count grows (1x, 2x, 4x the default density).
//!
//! Each method gets a freshly loaded model, timed as "set-up" (implant and
//! frame construction); the contact target builds its per-triangle search
//! certificates on first use, so part of what used to be set-up is now paid
//! inside the run, and "total" is what a user of `tkr run ap-drawer` waits.
//!
//! `cargo bench --bench frame` (prints a table; it does not assert).

use std::time::Instant;

use tkr::model::implant::{resolve_implant, Implant};
use tkr::solver::{SolverKind, SolverOptions};
use tkr::testframe::protocols::{run_test, TestSpec};
use tkr::testframe::run::Method;
use tkr::testframe::{FrameOptions, TestFrame};

fn time_run(frame: &TestFrame, method: &Method) -> (f64, usize, String) {
    let spec = TestSpec::ap_drawer(0.005, 0.005, 300.0);
    let t0 = Instant::now();
    let mut n = 0;
    let r = run_test(frame, &spec, method, &mut |_| {
        n += 1;
        Ok(())
    });
    let secs = t0.elapsed().as_secs_f64();
    match r {
        Ok((o, _)) => (secs, n, o.work),
        Err(e) => (secs, n, format!("failed: {e}")),
    }
}

fn main() {
    // Optional filter: `cargo bench --bench frame -- quasi` runs only the
    // methods whose name contains one of the words (and the density table
    // only with `density`).
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let wanted = |name: &str| filter.is_empty() || filter.iter().any(|f| name.contains(f.as_str()));
    let path = resolve_implant("ps_medium").unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    let load = |text: &str| {
        let t0 = Instant::now();
        let imp = Implant::from_toml(text, &path).unwrap();
        let frame = TestFrame::new(imp, FrameOptions::default()).unwrap();
        (frame, t0.elapsed().as_secs_f64())
    };
    let opts = SolverOptions::with_tolerances(1e-4, 1e-7);
    println!("AP drawer, ps_medium, 300 N, +-5 mm, 3 cycles at 0.125 Hz");
    println!("| method | run s | set-up s | total s | samples | target (run) | work |");
    println!("|---|---|---|---|---|---|---|");
    let methods = [
        (Method::QuasiStatic { tol: 1e-6 }, Some(0.1)),
        (
            Method::Dynamic {
                kind: SolverKind::TrBdf2,
                options: opts.clone(),
            },
            Some(1.0),
        ),
        (
            Method::Dynamic {
                kind: SolverKind::Dopri5,
                options: opts.clone(),
            },
            None,
        ),
    ];
    let mut qs_time = 0.0;
    let mut springs = 0;
    for (m, target) in &methods {
        if !wanted(&m.name()) {
            continue;
        }
        let (frame, setup) = load(&text);
        let (secs, n, work) = time_run(&frame, m);
        if matches!(m, Method::QuasiStatic { .. }) {
            qs_time = secs;
            springs = frame.implant.tibiofemoral.layer().len();
        }
        let t = match target {
            Some(t) => format!("<= {t} s: {}", if secs <= *t { "PASS" } else { "FAIL" }),
            None => "reference".into(),
        };
        println!(
            "| {} | {secs:.3} | {setup:.3} | {:.3} | {n} | {t} | {work} |",
            m.name(),
            secs + setup
        );
    }
    if !wanted("density") {
        return;
    }
    println!();
    println!("Quasi-static cost against spring count:");
    println!("| density | springs | run s | ratio to 1x |");
    println!("|---|---|---|---|");
    println!("| 1x | {springs} | {qs_time:.3} | 1.00 |");
    for factor in [2.0, 4.0] {
        let scaled = text
            .replace(
                "target_area = 1.7e-6",
                &format!("target_area = {:e}", 1.7e-6 / factor),
            )
            .replace(
                "target_area = 1.1e-6",
                &format!("target_area = {:e}", 1.1e-6 / factor),
            );
        let (f, _) = load(&scaled);
        let n = f.implant.tibiofemoral.layer().len();
        let (secs, _, _) = time_run(&f, &Method::QuasiStatic { tol: 1e-6 });
        println!("| {factor}x | {n} | {secs:.3} | {:.2} |", secs / qs_time);
    }
}
