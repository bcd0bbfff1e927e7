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
//! Each dynamic row also reports how far its AP force is from a TR-BDF2 run
//! at tight tolerances (rtol 1e-6, atol 1e-9) and from the quasi-static run
//! (the agreement criterion, 2 % of peak): the largest difference
//! over the samples as a percentage of the peak AP force. The target is read
//! at the loosest tolerances whose answer is that close to the tight one.
//!
//! `cargo bench --bench frame` (prints a table; it does not assert).

use std::time::Instant;

use tkr::implants::{resolve_implant, Implant};
use tkr::lua::frame_tests::run_test;
use tkr::solver::{SolverKind, SolverOptions};
use tkr::testframe::run::Method;
use tkr::testframe::test_spec::{channels, TestSpec};
use tkr::testframe::{FrameOptions, TestFrame};

/// Wall time, the AP force at every sample (N) and the work counters.
fn time_run(frame: &TestFrame, method: &Method) -> (f64, Vec<f64>, String) {
    let spec = TestSpec::ap_drawer(0.005, 0.005, 300.0);
    let col = channels(frame)
        .iter()
        .position(|c| c.name == "ap_force")
        .expect("an ap_force channel");
    let mut force = Vec::with_capacity(701);
    let t0 = Instant::now();
    let r = run_test(frame, &spec, method, &mut |row| {
        force.push(row[col]);
        Ok(())
    });
    let secs = t0.elapsed().as_secs_f64();
    match r {
        Ok((o, _)) => (secs, force, o.work),
        Err(e) => (secs, force, format!("failed: {e}")),
    }
}

/// Largest difference between two AP force series, % of `b`'s peak.
fn deviation(a: &[f64], b: &[f64]) -> String {
    let peak = b.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if a.len() != b.len() || peak == 0.0 {
        return "-".into();
    }
    let d = a
        .iter()
        .zip(b)
        .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
    format!("{:.3} %", 100.0 * d / peak)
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
    let dynamic = |kind: SolverKind, rtol: f64, atol: f64| Method::Dynamic {
        kind,
        options: SolverOptions::with_tolerances(rtol, atol),
    };
    // The baseline: velocities held to `atol` like the positions (what every
    // run did before the frame's velocity tolerance, docs/solvers.md).
    let same_atol = |kind: SolverKind, rtol: f64, atol: f64| Method::Dynamic {
        kind,
        options: SolverOptions {
            velocity_atol: Some(atol),
            ..SolverOptions::with_tolerances(rtol, atol)
        },
    };
    let tol_of = |m: &Method| match m {
        Method::QuasiStatic { tol } => format!("tol {tol:e} N"),
        Method::Dynamic { options, .. } => format!(
            "rtol {:e}, atol {:e}, velocity atol {}",
            options.rtol,
            options.atol,
            match options.velocity_atol {
                Some(v) => format!("{v:e}"),
                None => "atol / sample interval".into(),
            }
        ),
    };
    // The tight reference first (not timed against a target).
    let reference = if wanted("trbdf2") || wanted("dopri5") {
        let (frame, _) = load(&text);
        let (secs, f, _) = time_run(&frame, &dynamic(SolverKind::TrBdf2, 1e-6, 1e-9));
        println!("reference: trbdf2 at rtol 1e-6, atol 1e-9, {secs:.3} s");
        println!();
        Some(f)
    } else {
        None
    };
    println!("AP drawer, ps_medium, 300 N, +-5 mm, 3 cycles at 0.125 Hz");
    println!("| method | tolerances | run s | set-up s | total s | samples | target (run) | AP force vs reference | vs quasi-static | work |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let methods = [
        (Method::QuasiStatic { tol: 1e-6 }, Some(0.1)),
        // The CLI's default tolerances, then looser; each beside its baseline.
        (same_atol(SolverKind::TrBdf2, 1e-4, 1e-7), None),
        (dynamic(SolverKind::TrBdf2, 1e-4, 1e-7), None),
        (dynamic(SolverKind::TrBdf2, 1e-4, 1e-6), None),
        (same_atol(SolverKind::TrBdf2, 1e-4, 1e-5), None),
        (dynamic(SolverKind::TrBdf2, 1e-4, 1e-5), Some(1.0)),
        (dynamic(SolverKind::Dopri5, 1e-4, 1e-7), None),
    ];
    let mut qs_time = 0.0;
    let mut qs_force: Vec<f64> = Vec::new();
    let mut springs = 0;
    for (m, target) in &methods {
        if !wanted(&m.name()) {
            continue;
        }
        let (frame, setup) = load(&text);
        let (secs, force, work) = time_run(&frame, m);
        if matches!(m, Method::QuasiStatic { .. }) {
            qs_time = secs;
            qs_force = force.clone();
            springs = frame.implant.tibiofemoral.layer().len();
        }
        let t = match target {
            Some(t) => format!("<= {t} s: {}", if secs <= *t { "PASS" } else { "FAIL" }),
            None => "-".into(),
        };
        let vs_ref = reference
            .as_ref()
            .map(|r| deviation(&force, r))
            .unwrap_or_else(|| "-".into());
        let vs_qs = if qs_force.is_empty() || matches!(m, Method::QuasiStatic { .. }) {
            "-".into()
        } else {
            deviation(&force, &qs_force)
        };
        println!(
            "| {} | {} | {secs:.3} | {setup:.3} | {:.3} | {} | {t} | {vs_ref} | {vs_qs} | {work} |",
            m.name(),
            tol_of(m),
            secs + setup,
            force.len()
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
