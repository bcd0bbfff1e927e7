//! Knee-rig benchmarks (issue 7 item 5): a full quasi-static squat (63 to
//! 0 deg at 7.5 deg/s, 1 deg steps, both contact pairs; the set-up pose
//! included, the rig model loaded once outside the timing) on one core,
//! target under 2 s; and the patellar-height study (10 runs,
//! `lua/patellar_height_study.lua`) on every core, model loading included,
//! target under 15 s. Prints wall times (and, for the study, the process
//! CPU time, the ratio to the target and the time before the set-up reuse
//! of docs/benchmarks.md "Knee rig") and the deterministic work of each
//! (`RigModel::work`: solves, Newton iterations, contact evaluations: the
//! figures to compare on a shared machine). After the squat, the dynamic
//! squat (no target; reported). `cargo bench --bench rig` (`-- --squat`
//! for the squats only, `-- --study` for the study only).

use std::time::Instant;

use tkr::rig::sim::work::SolveWork;
use tkr::rig::{default_rig_path, run_squat, ButtonDesign, RigModel, SquatOptions};

/// Issue 7 target for the patellar-height study, s.
const STUDY_TARGET_S: f64 = 15.0;
/// The study before the set-up reuse, the start from the set-up path and
/// the stall rule (docs/benchmarks.md, 2026-12-15, commit 4888e19, test
/// profile, 2 threads): wall s.
const STUDY_BEFORE_S: f64 = 56.6;

/// One line of solver work.
fn work_line(w: &SolveWork) -> String {
    format!(
        "{} solves ({} failed), {} Newton iterations ({} in failed solves, {} with a full central-difference matrix), {} + {} contact evaluations (TF + PF)",
        w.solves,
        w.failed_solves,
        w.iterations,
        w.failed_iterations,
        w.full_fd_iterations,
        w.tf_evals,
        w.pf_evals
    )
}

/// CPU time of this process so far (user + system, s; Linux /proc), if
/// readable.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn main() {
    let squat_only = std::env::args().any(|a| a == "--squat");
    let study_only = std::env::args().any(|a| a == "--study");
    if !study_only {
        squat();
    }
    if !squat_only {
        study();
    }
}

fn squat() {
    let t0 = Instant::now();
    let model = RigModel::load_with(&default_rig_path(), ButtonDesign::Dome).expect("rig loads");
    let load = t0.elapsed().as_secs_f64();
    println!("rig model load (dome button): {load:.2} s");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let mut best = f64::INFINITY;
    for i in 0..3 {
        let w0 = model.work.now();
        let t0 = Instant::now();
        let r = pool
            .install(|| run_squat(&model, &SquatOptions::default()))
            .unwrap_or_else(|e| panic!("squat: {e}"));
        let secs = t0.elapsed().as_secs_f64();
        best = best.min(secs);
        println!(
            "squat 63 -> 0 deg on 1 thread: {} poses in {secs:.2} s (peak quadriceps {:.1} N at {:.1} deg; {})",
            r.samples.len(),
            r.peak_quadriceps_tension,
            r.peak_flexion.to_degrees(),
            r.end_reason
        );
        if i == 0 {
            println!("squat work: {}", work_line(&model.work.now().since(&w0)));
        }
    }
    println!("squat: best of 3 {best:.2} s; target under 2 s");
    // The same squat stepped as tkr.fmu steps it (rig::stepper, the
    // communication step = the squat's 1 deg step at 7.5 deg/s): its start
    // (model load, set-up and start pose) and its steps, beside run_squat.
    let p = tkr::rig::RigProtocol::squat("bench", default_rig_path(), ButtonDesign::Dome);
    let t0 = Instant::now();
    let mut st = pool
        .install(|| tkr::rig::stepper::OwnedRigStepper::new(p))
        .unwrap_or_else(|e| panic!("stepper: {e}"));
    let t_new = t0.elapsed().as_secs_f64();
    let w0 = st.model().work.now();
    let t0 = Instant::now();
    let rows = pool
        .install(|| st.run_to(1.0 / 7.5, 1e3, &|_| tkr::rig::stepper::QuadInput::Script))
        .unwrap_or_else(|e| panic!("stepped squat: {e}"));
    let t_steps = t0.elapsed().as_secs_f64();
    println!(
        "stepped squat (the FMU's engine) on 1 thread: start {t_new:.2} s (rig load included) + {} steps {t_steps:.2} s = {:.2} s; {} ; ratio to run_squat's best {:.2}",
        rows.len() - 1,
        t_new + t_steps,
        st.finished().unwrap_or("not finished"),
        (t_new + t_steps - load) / best
    );
    println!(
        "stepped squat work (steps): {}",
        work_line(&st.model().work.now().since(&w0))
    );
    // The same squat in time (docs/rig.md "The dynamic rig"): no target,
    // reported beside the quasi-static one it starts from and follows.
    let opts = SquatOptions {
        button: ButtonDesign::Dome,
        lower_start: false,
        ..Default::default()
    };
    let t0 = Instant::now();
    let d = pool
        .install(|| {
            tkr::rig::dynamic::run_dynamic_squat(
                &model,
                &opts,
                &tkr::rig::dynamic::DynamicOptions::default(),
            )
        })
        .unwrap_or_else(|e| panic!("dynamic squat: {e}"));
    let secs = t0.elapsed().as_secs_f64();
    let last = d.result.samples.last().map(|s| s.t).unwrap_or(0.0);
    println!(
        "dynamic squat 63 deg -> extension on 1 thread (quasi-static squat included): {secs:.2} s for {last:.2} s simulated; {}; {}{}",
        d.stats,
        d.result.end_reason,
        d.failure.map(|f| format!("; FAILED: {f}")).unwrap_or_default()
    );
}

fn study() {
    let script = tkr::rig::study::patellar_height_script();
    let out = std::env::temp_dir().join(format!("tkr-bench-rig-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let t0 = Instant::now();
    let c0 = cpu_seconds();
    let ran = tkr::study::script::run_script(
        &script,
        &[],
        &out,
        tkr::protocol::sweep::SweepOptions::default(),
        &|_| {},
    )
    .unwrap_or_else(|e| panic!("patellar-height study: {e}"));
    let secs = t0.elapsed().as_secs_f64();
    let cpu = c0.zip(cpu_seconds()).map(|(a, b)| b - a);
    let tkr::study::script::ScriptRun::RigStudy(rep) = ran else {
        panic!("a rig study");
    };
    let failed = rep.runs.iter().filter(|r| r.outcome.is_err()).count();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "patellar-height study: {} runs ({failed} failed) on {cores} thread(s) in {secs:.1} s wall (model loads included){}; target under {STUDY_TARGET_S} s: {:.2} x the target ({}); before: {STUDY_BEFORE_S} s wall, now {:.1} x faster",
        rep.runs.len(),
        cpu.map(|c| format!(", {c:.1} s CPU")).unwrap_or_default(),
        secs / STUDY_TARGET_S,
        if secs < STUDY_TARGET_S { "met" } else { "not met" },
        STUDY_BEFORE_S / secs
    );
    println!("study work: {}", work_line(&rep.work));
    let _ = std::fs::remove_dir_all(&out);
}
