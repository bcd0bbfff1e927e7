//! One full tibiofemoral contact evaluation (`ContactPair::evaluate`): the
//! default PS model at 0 and 60 deg flexion and the Grand Challenge DM mesh
//! pair, each seated at ~700 N axial load, on the cold path (a BVH query for
//! every spring) and on the warm path (seeds + conservative skip) alternating
//! between two poses a typical solver step apart (2 um AP, 1e-4 rad flexion).
//!
//! `cargo bench --bench contact`. After criterion's runs a side-by-side table
//! (own `Instant` loops in the same process) checks the targets:
//! warm evaluation of the PS model <= 50 us on one core and >= 20x faster
//! than cold. Reported, not asserted. See docs/benchmarks.md.

use std::hint::black_box;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use criterion::{criterion_group, BenchmarkId, Criterion, Throughput};
use nalgebra::{Translation3, Unit, UnitQuaternion};

use tkr::contact::{ContactPair, ContactResult, SearchMode, SearchState};
use tkr::implants::{resolve_implant, Implant};
use tkr::math::{Pose, Velocity};

/// Axial load at which the femur is seated, N.
const SEAT_LOAD: f64 = 700.0;
/// The perturbation between the two warm poses: a typical solver step.
const STEP_AP: f64 = 2e-6;
const STEP_FLEX: f64 = 1e-4;
/// Targets of the issue (PS model).
const TARGET_WARM_NS: f64 = 50_000.0;
const TARGET_SPEEDUP: f64 = 20.0;

struct Case {
    name: String,
    model: &'static Implant,
    /// The seated pose and the same pose one solver step away.
    poses: [Pose; 2],
    springs: usize,
    femoral_triangles: usize,
    engaged: usize,
    load: f64,
    is_ps: bool,
}

impl Case {
    fn pair(&self) -> &ContactPair {
        &self.model.tibiofemoral
    }
}

fn eval(
    pair: &ContactPair,
    state: &mut SearchState,
    out: &mut ContactResult,
    pose: &Pose,
    mode: SearchMode,
) {
    pair.evaluate(
        state,
        out,
        pose,
        &Velocity::ZERO,
        &Pose::identity(),
        &Velocity::ZERO,
        mode,
    )
    .expect("contact evaluation");
}

/// Femur pose: rotated by `flex` (rad) about the flexion axis, then moved by
/// `y` superiorly (and `x` anteriorly).
fn femur_pose(model: &Implant, flex: f64, x: f64, y: f64) -> Pose {
    let (c, d) = model.flexion_axis;
    let rot = UnitQuaternion::from_axis_angle(&Unit::new_normalize(d), flex);
    Translation3::new(x, y, 0.0) * Pose::rotation_wrt_point(rot, c)
}

/// Axial load carried by the insert (cold evaluation), N.
fn axial_load(pair: &ContactPair, pose: &Pose) -> (f64, ContactResult) {
    let mut st = pair.new_state();
    let mut out = pair.new_result();
    eval(pair, &mut st, &mut out, pose, SearchMode::Cold);
    (-out.force_on_base.y, out)
}

/// Find the SI offset at which the femur carries `SEAT_LOAD`: step down from
/// a height where nothing touches until the load exceeds it, then bisect.
fn seat(model: &Implant, flex: f64) -> Result<(f64, ContactResult), String> {
    let pair = &model.tibiofemoral;
    let rot = femur_pose(model, flex, 0.0, 0.0);
    let insert_top = model
        .insert
        .mesh
        .vertices()
        .iter()
        .map(|p| p.y)
        .fold(f64::NEG_INFINITY, f64::max);
    let femur_bottom = model
        .femoral
        .mesh
        .vertices()
        .iter()
        .map(|p| (rot * p).y)
        .fold(f64::INFINITY, f64::min);
    let start = insert_top - femur_bottom + 1e-3;
    let load = |y: f64| axial_load(pair, &femur_pose(model, flex, 0.0, y)).0;
    let l0 = load(start);
    if l0 != 0.0 {
        return Err(format!("load {l0} N at the start height {start} m"));
    }
    let (mut hi, mut lo) = (start, start);
    let step = 0.25e-3;
    loop {
        lo -= step;
        if start - lo > 0.06 {
            return Err("no seat within 60 mm".into());
        }
        if load(lo) >= SEAT_LOAD {
            break;
        }
        hi = lo;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if load(mid) >= SEAT_LOAD {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo < 1e-10 {
            break;
        }
    }
    let y = 0.5 * (lo + hi);
    let (_, out) = axial_load(pair, &femur_pose(model, flex, 0.0, y));
    Ok((y, out))
}

fn load_model(name: &str) -> Option<&'static Implant> {
    let t0 = Instant::now();
    match resolve_implant(name).and_then(|p| Implant::load(&p)) {
        Ok(m) => {
            println!("loaded {name} in {:.2?}", t0.elapsed());
            Some(Box::leak(Box::new(m)))
        }
        Err(e) => {
            println!("SKIP {name}: cannot load the model: {e}");
            None
        }
    }
}

fn cases() -> &'static [Case] {
    static CASES: OnceLock<Vec<Case>> = OnceLock::new();
    CASES.get_or_init(|| {
        let mut v = Vec::new();
        let plan: [(&str, &[f64], bool); 2] = [
            ("ps_medium", &[0.0, 60.0], true),
            ("grand_challenge_dm", &[0.0], false),
        ];
        for (model_name, angles, is_ps) in plan {
            let Some(model) = load_model(model_name) else {
                continue;
            };
            for &deg in angles {
                let name = format!("{model_name}_{deg:.0}deg");
                let flex = deg.to_radians();
                let (y, out) = match seat(model, flex) {
                    Ok(s) => s,
                    Err(e) => {
                        println!("SKIP {name}: cannot seat the femur: {e}");
                        continue;
                    }
                };
                let a = femur_pose(model, flex, 0.0, y);
                let b = femur_pose(model, flex + STEP_FLEX, STEP_AP, y);
                let regions: Vec<String> = out
                    .regions
                    .iter()
                    .map(|r| format!("{} {} springs {:.0} N", r.name, r.engaged, r.normal_force))
                    .collect();
                println!(
                    "{name}: seated at y = {:.4} mm, load {:.1} N, {} engaged ({})",
                    y * 1e3,
                    -out.force_on_base.y,
                    out.engaged,
                    regions.join(", ")
                );
                v.push(Case {
                    name,
                    model,
                    poses: [a, b],
                    springs: model.tibiofemoral.layer().len(),
                    femoral_triangles: model.femoral.mesh.num_triangles(),
                    engaged: out.engaged,
                    load: -out.force_on_base.y,
                    is_ps,
                });
            }
        }
        v
    })
}

fn bench_contact(c: &mut Criterion) {
    for case in cases() {
        let pair = case.pair();
        let mut group = c.benchmark_group(format!("contact/{}", case.name));
        group.throughput(Throughput::Elements(case.springs as u64));
        let mut out = pair.new_result();

        let mut state = pair.new_state();
        group.bench_function(BenchmarkId::from_parameter("cold"), |b| {
            b.iter(|| {
                state.reset();
                eval(
                    pair,
                    &mut state,
                    &mut out,
                    black_box(&case.poses[0]),
                    SearchMode::Cold,
                );
                black_box(out.force_on_base)
            })
        });

        let mut state = pair.new_state();
        let mut k = 0;
        group.bench_function(BenchmarkId::from_parameter("warm"), |b| {
            b.iter(|| {
                k ^= 1;
                eval(
                    pair,
                    &mut state,
                    &mut out,
                    black_box(&case.poses[k]),
                    SearchMode::Warm,
                );
                black_box(out.force_on_base)
            })
        });
        group.finish();
    }
}

struct Timing {
    warm_ns: f64,
    cold_ns: f64,
    /// Mean skipped / warm / cold springs per warm evaluation.
    stats: [f64; 3],
}

fn time_case(case: &Case, n_warm: usize, n_cold: usize) -> Timing {
    let pair = case.pair();
    let mut out = pair.new_result();

    let mut state = pair.new_state();
    let t0 = Instant::now();
    for _ in 0..n_cold {
        state.reset();
        eval(
            pair,
            &mut state,
            &mut out,
            black_box(&case.poses[0]),
            SearchMode::Cold,
        );
        black_box(out.force_on_base);
    }
    let cold_ns = t0.elapsed().as_nanos() as f64 / n_cold as f64;

    let mut state = pair.new_state();
    // First evaluation seeds every spring; a short warm-up then runs in.
    for k in 0..200 {
        eval(
            pair,
            &mut state,
            &mut out,
            &case.poses[k & 1],
            SearchMode::Warm,
        );
    }
    let mut sums = [0usize; 3];
    let t0 = Instant::now();
    for k in 0..n_warm {
        eval(
            pair,
            &mut state,
            &mut out,
            black_box(&case.poses[k & 1]),
            SearchMode::Warm,
        );
        sums[0] += out.stats.skipped;
        sums[1] += out.stats.warm;
        sums[2] += out.stats.cold;
    }
    let warm_ns = t0.elapsed().as_nanos() as f64 / n_warm as f64;
    Timing {
        warm_ns,
        cold_ns,
        stats: sums.map(|s| s as f64 / n_warm as f64),
    }
}

/// Why springs are evaluated on the warm path: classify every spring at the
/// seated pose by its clearance (the skip margin of docs/contact.md 8).
fn diagnose(case: &Case) {
    let pair = case.pair();
    let target = pair.target();
    let to_target = case.poses[0].inverse();
    let (mut engaged, mut rim_closest, mut rim_limited, mut free) = (0, 0, 0, 0);
    let mut rim_d = Vec::new();
    for p in &pair.layer().points {
        let q = to_target * p;
        let c = target.closest_cold(&q);
        if c.distance < 0.0 {
            engaged += 1;
            continue;
        }
        let cl = target.clearance(&q, c.distance, c.triangle, pair.params().max_penetration);
        if cl <= 0.0 {
            rim_closest += 1;
            rim_d.push(c.distance);
        } else if cl < c.distance {
            rim_limited += 1;
        } else {
            free += 1;
        }
    }
    rim_d.sort_by(f64::total_cmp);
    let med = rim_d.get(rim_d.len() / 2).copied().unwrap_or(0.0);
    println!(
        "{}: {} springs: {engaged} engaged, {free} with clearance = d, {rim_limited} with 0 < clearance < d, {rim_closest} with clearance <= 0 (evaluated every time; median distance {:.2} mm)",
        case.name,
        case.springs,
        med * 1e3
    );
}

fn pass(ok: bool) -> &'static str {
    if ok {
        "PASS"
    } else {
        "FAIL"
    }
}

fn summary() {
    let cases = cases();
    if cases.is_empty() {
        println!("no contact cases could be set up");
        return;
    }
    println!();
    println!("Contact evaluation, side by side (2000 warm / 200 cold evaluations, one thread):");
    println!(
        "| case | springs | femoral tris | engaged | load N | warm ns/eval | cold ns/eval | warm ns/spring | cold ns/spring | cold/warm | warm skipped/warm/cold per eval |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    let mut verdicts = Vec::new();
    for case in cases {
        let t = time_case(case, 2000, 200);
        let n = case.springs as f64;
        let ratio = t.cold_ns / t.warm_ns;
        println!(
            "| {} | {} | {} | {} | {:.0} | {:.0} | {:.0} | {:.2} | {:.1} | {:.1} | {:.1} / {:.1} / {:.1} |",
            case.name,
            case.springs,
            case.femoral_triangles,
            case.engaged,
            case.load,
            t.warm_ns,
            t.cold_ns,
            t.warm_ns / n,
            t.cold_ns / n,
            ratio,
            t.stats[0],
            t.stats[1],
            t.stats[2],
        );
        if case.is_ps {
            let size_ok = case.springs > 2600 && case.femoral_triangles >= 20_000;
            verdicts.push(format!(
                "{}: model size (> 2600 springs, >= 20k femoral triangles): {} ({} springs, {} triangles); warm <= {:.0} us: {} ({:.1} us); warm >= {:.0}x faster than cold: {} ({:.1}x)",
                case.name,
                pass(size_ok),
                case.springs,
                case.femoral_triangles,
                TARGET_WARM_NS * 1e-3,
                pass(t.warm_ns <= TARGET_WARM_NS),
                t.warm_ns * 1e-3,
                TARGET_SPEEDUP,
                pass(ratio >= TARGET_SPEEDUP),
                ratio
            ));
        }
    }
    println!();
    for case in cases {
        diagnose(case);
    }
    println!();
    if verdicts.is_empty() {
        println!("targets: not checked (the PS model could not be set up)");
    }
    for v in verdicts {
        println!("target {v}");
    }
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(20)
}

criterion_group! {
    name = benches;
    config = config();
    targets = bench_contact
}

fn main() {
    // Set up (load, seat) before criterion prints its first result.
    let _ = cases();
    benches();
    Criterion::default().configure_from_args().final_summary();
    summary();
}
