//! tkr.so loaded, used and unloaded again and again, as fmpy does
//! (`simulate_fmu` dlopens the library, instantiates, runs, frees the
//! instance and dlcloses it): every cycle instantiates the default protocol
//! (ap_drawer.lua), initialises it (script, implant, settling to neutral),
//! takes a few steps and frees it, and the library is really unmapped
//! between cycles (checked in /proc/self/maps). The process's resident
//! memory must stay bounded: a library that keeps anything in a static
//! (never dropped, and a fresh copy after every dlopen) grows by an implant
//! per cycle. Its own test binary, so no other test holds the library open.

use std::path::Path;
use std::time::Instant;

use libloading::Library;

mod common;
use common::host::{variables, vr_in, Instance, Vars, OK};

/// Resident set size of this process in MiB (/proc/self/statm: pages).
fn rss_mib() -> f64 {
    let statm = std::fs::read_to_string("/proc/self/statm").expect("/proc/self/statm");
    let pages: f64 = statm
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .expect("resident pages in /proc/self/statm");
    // Linux x86-64 pages are 4 KiB.
    pages * 4096.0 / (1024.0 * 1024.0)
}

fn mapped(lib: &Path) -> bool {
    let maps = std::fs::read_to_string("/proc/self/maps").expect("/proc/self/maps");
    maps.contains(lib.to_str().expect("a UTF-8 path"))
}

/// One host cycle: dlopen, instantiate, initialise, `steps` steps of 0.2 s,
/// terminate, free, dlclose. Returns the last AP force (a sanity check that
/// the run really ran).
fn cycle(so: &Path, dir: &Path, guid: &str, vars: &Vars, steps: usize) -> f64 {
    // A library of its own, not the shared host's: that one is loaded once
    // for the whole process and never unloaded, and this test is about what
    // dlclose leaves behind.
    let lib = unsafe { Library::new(so) }.expect("dlopen tkr.so");
    let uri = format!("file://{}", dir.join("resources").display());
    let i = Instance::in_lib(&lib, &uri, Some(guid));
    assert!(!i.c.is_null(), "fmi2Instantiate: {:?}", i.log());
    for (n, v) in [("cycles", 0.5), ("dt", 0.2)] {
        assert_eq!(i.set_real(vr_in(vars, n), v), OK, "{n}");
    }
    assert_eq!(i.init_to_exit(), OK, "fmi2ExitInitializationMode");
    let mut t = 0.0;
    for _ in 0..steps {
        assert_eq!(i.step(t, 0.2), OK, "fmi2DoStep at {t}");
        t += 0.2;
    }
    let (s, f) = i.get_real(vr_in(vars, "ap_force"));
    assert_eq!(s, OK);
    assert_eq!(i.call("fmi2Terminate"), OK);
    i.free();
    f
}

#[test]
fn a_hundred_load_run_unload_cycles_keep_memory_bounded() {
    let p = common::packed("fmu-unload");
    let so = p.dir.join("binaries/linux64/tkr.so");
    let vars = variables(&p.dir);
    let cycles = 100;
    let warm = 3;
    let mut rss = vec![rss_mib()];
    let started = Instant::now();
    let mut force = Vec::new();
    for k in 0..cycles {
        force.push(cycle(&so, &p.dir, &p.guid, &vars, 3));
        assert!(
            !mapped(&so),
            "cycle {}: tkr.so is still mapped after dlclose (the test must really unload it)",
            k + 1
        );
        rss.push(rss_mib());
        eprintln!(
            "cycle {:3}: RSS {:7.1} MiB ({:.1} s)",
            k + 1,
            rss[k + 1],
            started.elapsed().as_secs_f64()
        );
    }
    // The same numbers every cycle: a fresh library computes what the first did.
    assert!(force[0].is_finite());
    assert!(
        force.iter().all(|f| f.to_bits() == force[0].to_bits()),
        "{force:?}"
    );
    let first = rss[1];
    let after_warm = rss[warm];
    let last = rss[cycles];
    let peak = rss.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "{cycles} cycles: RSS before {:.1} MiB, after cycle 1 {first:.1}, after cycle {warm} {after_warm:.1}, after cycle {cycles} {last:.1}, peak {peak:.1} MiB",
        rss[0]
    );
    // One cycle's implant and run are about 30 MiB (first - rss[0]); a
    // static implant cache, never freed and new after every dlopen, added
    // that at every cycle (29.7 MiB a cycle, measured). After the warm-up
    // the allocator's heap grows in a few steps (4.3 MiB over 97 cycles,
    // measured); a leak of more than about 170 KiB a cycle exceeds this.
    let bound = 16.0;
    assert!(
        peak - after_warm < bound,
        "RSS grew by {:.1} MiB from cycle {warm} to the peak over {cycles} load/run/unload cycles (bound {bound} MiB): something outlives dlclose",
        peak - after_warm
    );
}
