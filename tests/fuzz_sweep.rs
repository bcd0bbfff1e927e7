//! Fuzzed sweep files (issue 25, "Fuzzed inputs"): `tkr sweep FILE.toml`
//! definitions (src/lua/grid.rs) mutated structure-aware from a real
//! grid over lua/pcl_laxity.lua — values swapped for NaN, infinities, huge
//! numbers or the wrong type, keys dropped, unknown or duplicated, lists
//! emptied or lengthened, the text truncated or a byte flipped — and grids
//! of random shape (up to 8 keys of up to 9 values, products far beyond
//! [`MAX_RUNS`]). Every file ends in an error naming it, or a run list whose
//! summary numbers are finite and whose size is within [`MAX_RUNS`]; small
//! run lists are then built into sweeps with the script (each run's Lua
//! interpreter), which must give a sweep or a clear error. No panic, no
//! hang. Case counts are printed (`cargo test --test fuzz_sweep --
//! --nocapture`) and listed in docs/testing.md.

mod fuzz_support;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use tkr::lua::grid::{Grid, MAX_RUNS};

use fuzz_support::{assert_names, config, mutate_toml_text, scaled, within};

const CASES_MUTATED: u32 = 300;
const CASES_SHAPES: u32 = 200;
/// Run lists up to this size are also built into sweeps (one Lua load each).
const BUILD_UP_TO: usize = 8;

const SEED: &str = r#"# PCL laxity grid (as in tests/pcl.rs)
name = "lax"
script = "../lua/pcl_laxity.lua"

[set]
threshold_n = 40
dt = 0.1
travel_mm = 8

[grid]
pcl = ["none", "normal", "tight"]
flexion_deg = [0, 45.5]

[[run]]
pcl = "normal"
flexion_deg = 90
slope_deg = 2.5

[[summary]]
title = "posterior laxity [mm]"
channel = ["ap", "ap_force"]
reduce = "laxity_posterior"
level = 40
scale = 1000

[[summary]]
channel = "ap_force"
reduce = "maxabs"
"#;

/// The grid file's notional path: in a folder beside lua/, so the script
/// resolves to the real lua/pcl_laxity.lua. The file itself is never written.
fn grid_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sweeps")
        .join("fuzz_grid.toml")
}

/// Parse (and for small run lists build) one sweep file; true if it parsed.
/// `built` counts the files built into sweeps.
fn run(label: &str, text: String, built: &'static AtomicUsize) -> bool {
    let l = label.to_string();
    let r = within(label, move || {
        let g = Grid::from_toml(&text, &grid_path())?;
        assert!(
            !g.runs.is_empty() && g.runs.len() <= MAX_RUNS,
            "{l}: {} runs",
            g.runs.len()
        );
        for (name, _) in &g.runs {
            assert!(!name.is_empty(), "{l}: a run without a name");
        }
        for c in &g.summary {
            assert!(
                c.scale.is_finite() && c.level.is_finite(),
                "{l}: summary {c:?}"
            );
        }
        if g.runs.len() <= BUILD_UP_TO {
            built.fetch_add(1, Ordering::Relaxed);
            match g.to_sweep() {
                Ok(s) => assert_eq!(s.runs.len(), g.runs.len(), "{l}"),
                Err(e) => {
                    let m = e.to_string();
                    assert!(
                        m.contains("sweep") && !m.contains("panicked"),
                        "{l}: unclear sweep error: {m}"
                    );
                }
            }
        }
        Ok::<_, tkr::error::Error>(())
    });
    match r {
        Ok(()) => true,
        Err(e) => {
            assert_names(label, &e.to_string(), "fuzz_grid.toml", &[]);
            false
        }
    }
}

static MUTATED: AtomicUsize = AtomicUsize::new(0);
static MUTATED_BUILT: AtomicUsize = AtomicUsize::new(0);
static SHAPES_BUILT: AtomicUsize = AtomicUsize::new(0);

#[test]
fn mutated_sweep_files() {
    assert!(run("seed", SEED.to_string(), &MUTATED_BUILT));
    let ok = AtomicUsize::new(0);
    let ops = prop::collection::vec(
        (prop_oneof![3 => 0u8..16, 1 => 16u8..26], any::<u64>()),
        1..4,
    );
    proptest!(config(CASES_MUTATED), |(ops in ops)| {
        if run(&format!("sweep ops {ops:?}"), mutate_toml_text(SEED, &ops), &MUTATED_BUILT) {
            ok.fetch_add(1, Ordering::Relaxed);
        }
        MUTATED.fetch_add(1, Ordering::Relaxed);
    });
    let n = MUTATED.load(Ordering::Relaxed);
    println!(
        "fuzz_sweep mutated files: {n} cases (config.cases = {CASES_MUTATED}), {} parsed, {} built into sweeps",
        ok.load(Ordering::Relaxed),
        MUTATED_BUILT.load(Ordering::Relaxed) - 1
    );
    assert!(n >= scaled(CASES_MUTATED));
}

static SHAPES: AtomicUsize = AtomicUsize::new(0);

/// Grids of random shape: the run list is the product of the lists, so a
/// handful of keys can ask for billions of runs.
#[test]
fn grids_of_random_shape() {
    let refused = AtomicUsize::new(0);
    proptest!(config(CASES_SHAPES), |(sizes in prop::collection::vec(1usize..10, 0..9), runs in 0usize..3)| {
        let mut t = String::from("script = \"../lua/pcl_laxity.lua\"\n[grid]\n");
        for (k, n) in sizes.iter().enumerate() {
            let vals: Vec<String> = (0..*n).map(|v| format!("{}", v as f64 * 0.5)).collect();
            writeln!(t, "key{k} = [{}]", vals.join(", ")).unwrap();
        }
        for r in 0..runs {
            writeln!(t, "[[run]]\nkey0 = {r}").unwrap();
        }
        let product: u128 = sizes.iter().map(|&n| n as u128).product();
        let total = if sizes.is_empty() { 0 } else { product } + runs as u128;
        let parsed = run(&format!("grid shape {sizes:?} + {runs} runs"), t, &SHAPES_BUILT);
        assert_eq!(parsed, total >= 1 && total <= MAX_RUNS as u128, "shape {sizes:?} + {runs}: {total} runs");
        if total > MAX_RUNS as u128 {
            refused.fetch_add(1, Ordering::Relaxed);
        }
        SHAPES.fetch_add(1, Ordering::Relaxed);
    });
    let n = SHAPES.load(Ordering::Relaxed);
    println!("fuzz_sweep grid shapes: {n} cases (config.cases = {CASES_SHAPES}), {} over {MAX_RUNS} runs refused, {} built into sweeps", refused.load(Ordering::Relaxed), SHAPES_BUILT.load(Ordering::Relaxed));
    assert!(n >= scaled(CASES_SHAPES));
}

/// Cases the fuzzing found, kept as regressions.
#[test]
fn found_cases() {
    // 30 keys of 10 values: 1e30 runs. Before MAX_RUNS the product was
    // built in memory (an endless build); now it is refused at once.
    let mut t = String::from("script = \"../lua/pcl_laxity.lua\"\n[grid]\n");
    for k in 0..30 {
        writeln!(t, "k{k} = [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]").unwrap();
    }
    let e = within("1e30 runs", move || Grid::from_toml(&t, &grid_path()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("fuzz_grid.toml") && e.contains("runs") && e.contains("at most"),
        "{e}"
    );
    // NaN in a grid list or a summary scale: refused with the key named.
    for (text, key) in [
        (
            "script = \"s.lua\"\n[grid]\nflexion_deg = [0, nan]\n",
            "flexion_deg",
        ),
        (
            "script = \"s.lua\"\n[set]\naxial_n = inf\n[[run]]\n",
            "axial_n",
        ),
        (
            "script = \"s.lua\"\n[[run]]\n[[summary]]\nchannel = \"ap\"\nscale = nan\n",
            "scale",
        ),
        (
            "script = \"s.lua\"\n[[run]]\n[[summary]]\nchannel = \"ap\"\nlevel = -inf\n",
            "level",
        ),
    ] {
        let e = Grid::from_toml(text, &grid_path()).unwrap_err().to_string();
        assert!(
            e.contains("fuzz_grid.toml") && e.contains(key) && e.contains("finite"),
            "{e}"
        );
    }
}
