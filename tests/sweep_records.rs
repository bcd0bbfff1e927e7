//! Sweep records that cannot go stale (issue 25): a run is taken from its
//! record only while the engine build, its protocol and every file it read
//! are unchanged. Each kind of input file (implant model file, mesh,
//! ligament file, the script, a CSV load table) is changed between sweeps:
//! exactly the runs that read it run again, say why, and give the numbers a
//! fresh sweep gives; the others are reused. And a sweep killed with
//! SIGKILL part-way, then resumed, writes the same tables and CSVs byte for
//! byte as one that was not interrupted.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use tkr::implants::Implant;
use tkr::protocol::sweep::{RunSummary, SweepOptions, SweepProgress};
use tkr::study::script::{run_script, ScriptRun};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tkr-sweep-records-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn quiet(_: SweepProgress) {}

fn edit(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{} has no '{from}'", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

/// A folder with its own copies of every input: a parametric CR implant, a
/// PS implant whose femoral component is a mesh file, the PCL data file,
/// an AP-drawer script, the same script with its axial load from a CSV
/// table, and the PCL laxity script pointed at the copied ligament; and a
/// sweep script running five runs over them.
fn setup(dir: &Path) -> PathBuf {
    let models = root().join("models");
    std::fs::copy(
        models.join("implants/cr_condylar.toml"),
        dir.join("cond.toml"),
    )
    .unwrap();
    std::fs::copy(models.join("ligaments/pcl.toml"), dir.join("pcl.toml")).unwrap();
    // The PS femur as a mesh file, the rest of ps_medium as it is.
    let ps = Implant::load(&models.join("implants/ps_medium.toml")).unwrap();
    tkr::geometry::stl::write_stl(&dir.join("femur.stl"), &ps.femoral.mesh).unwrap();
    let text = std::fs::read_to_string(models.join("implants/ps_medium.toml")).unwrap();
    let mut table: toml::Table = toml::from_str(&text).unwrap();
    let (p, d) = ps.flexion_axis;
    table.insert(
        "femoral".into(),
        toml::from_str::<toml::Value>("source = \"mesh\"\nmesh = \"femur.stl\"\n").unwrap(),
    );
    table.insert(
        "flexion_axis".into(),
        toml::from_str::<toml::Value>(&format!(
            "point = [{}, {}, {}]\ndirection = [{}, {}, {}]\n",
            p.x, p.y, p.z, d.x, d.y, d.z
        ))
        .unwrap(),
    );
    std::fs::write(dir.join("mesh.toml"), toml::to_string(&table).unwrap()).unwrap();
    std::fs::copy(root().join("lua/ap_drawer.lua"), dir.join("ap.lua")).unwrap();
    std::fs::copy(root().join("lua/ap_drawer.lua"), dir.join("ap_csv.lua")).unwrap();
    // Its axial load from a table (tkr.frame_test passes p.axial_n on as
    // the protocol's axial load).
    edit(
        &dir.join("ap_csv.lua"),
        "local protocol = frame_test.protocol(",
        "p.axial_n = tkr.csv(\"axial.csv\", \"t\", \"f\")\nlocal protocol = frame_test.protocol(",
    );
    std::fs::write(dir.join("axial.csv"), "t,f\n0,300\n4,300\n").unwrap();
    std::fs::copy(root().join("lua/pcl_laxity.lua"), dir.join("lig.lua")).unwrap();
    edit(
        &dir.join("lig.lua"),
        "file = \"pcl\",",
        &format!("file = \"{}\",", dir.join("pcl.toml").display()),
    );
    let cond = dir.join("cond.toml").display().to_string();
    let mesh = dir.join("mesh.toml").display().to_string();
    let ps_path = models.join("implants/ps_medium.toml").display().to_string();
    let ap = "cycles = 0.5, dt = 0.2";
    let script = format!(
        r#"
return tkr.sweep {{ name = "records", runs = {{
  tkr.load_protocol("ap.lua", {{ implant = "{cond}", {ap} }}, "ap_cond"),
  tkr.load_protocol("ap.lua", {{ implant = "{mesh}", {ap} }}, "ap_mesh"),
  tkr.load_protocol("lig.lua", {{ implant = "{cond}", dt = 0.2, travel_mm = 3, threshold_n = 20 }}, "pcl_cond"),
  tkr.load_protocol("ap.lua", {{ implant = "{ps_path}", {ap} }}, "ap_ps"),
  tkr.load_protocol("ap_csv.lua", {{ implant = "{ps_path}", {ap} }}, "ap_csv"),
}}, summary = {{
  {{ title = "peak AP force [N]", channel = "ap_force", reduce = "max" }},
  {{ title = "least AP force [N]", channel = "ap_force", reduce = "min" }},
  {{ title = "peak axial load [N]", channel = "axial_load", reduce = "max" }},
}} }}
"#
    );
    let path = dir.join("sweep.lua");
    std::fs::write(&path, script).unwrap();
    path
}

fn sweep(script: &Path, out: &Path, resume: bool) -> Vec<RunSummary> {
    let opts = SweepOptions {
        threads: Some(2),
        resume,
    };
    match run_script(script, &[], out, opts, &quiet).unwrap() {
        ScriptRun::Sweep { summaries, .. } => summaries,
        _ => panic!("a sweep"),
    }
}

/// The run names that ran again, with why.
fn reruns(rows: &[RunSummary]) -> Vec<(String, String)> {
    rows.iter()
        .filter(|r| !r.reused)
        .map(|r| (r.name.clone(), r.rerun.clone().unwrap_or_default()))
        .collect()
}

/// A file changed between sweeps: its name, the change, the runs that must
/// run again, and the run whose numbers it must change.
type Step<'a> = (&'a str, Box<dyn Fn() + 'a>, Vec<&'a str>, Option<&'a str>);

fn values(rows: &[RunSummary], name: &str) -> Vec<u64> {
    let r = rows.iter().find(|r| r.name == name).unwrap();
    assert!(r.error.is_none(), "{name}: {:?}", r.error);
    r.values.iter().map(|v| v.to_bits()).collect()
}

#[test]
fn a_changed_input_file_reruns_exactly_the_runs_that_read_it() {
    let dir = tmp("inputs");
    let script = setup(&dir);
    let out = dir.join("out");
    let first = sweep(&script, &out, true);
    assert_eq!(first.len(), 5);
    for r in &first {
        assert!(!r.reused && r.rerun.is_none() && r.error.is_none(), "{r:?}");
    }
    let table = std::fs::read(out.join("summary.csv")).unwrap();
    let again = sweep(&script, &out, true);
    assert!(again.iter().all(|r| r.reused), "{:?}", reruns(&again));
    assert_eq!(std::fs::read(out.join("summary.csv")).unwrap(), table);

    // Each change, the runs it must rerun, and the run whose numbers it
    // must change (checked against a fresh sweep: a rerun on a stale, kept
    // implant would give the old numbers).
    let d = |f: &str| dir.join(f).display().to_string();
    let steps: Vec<Step> = vec![
        (
            "cond.toml",
            Box::new(|| {
                edit(
                    &dir.join("cond.toml"),
                    "stiffness = 4.4e5",
                    "stiffness = 5.5e5",
                )
            }),
            vec!["ap_cond", "pcl_cond"],
            Some("ap_cond"),
        ),
        (
            "femur.stl",
            Box::new(|| {
                let m = Implant::load(&dir.join("mesh.toml")).unwrap();
                let moved: toml::Value =
                    toml::from_str("mesh = \"femur.stl\"\ntranslate = [0.0, -0.0002, 0.0]\n")
                        .unwrap();
                let src: tkr::geometry::source::MeshSource = moved.try_into().unwrap();
                let c = src.build(&dir, "test").unwrap();
                assert_eq!(c.mesh.num_triangles(), m.femoral.mesh.num_triangles());
                tkr::geometry::stl::write_stl(&dir.join("femur.stl"), &c.mesh).unwrap();
            }),
            vec!["ap_mesh"],
            Some("ap_mesh"),
        ),
        (
            "pcl.toml",
            Box::new(|| {
                // Every PM element (the bundle taut near extension).
                let f = dir.join("pcl.toml");
                let text = std::fs::read_to_string(&f).unwrap();
                assert!(text.contains("stiffness = 3.25e6"));
                std::fs::write(&f, text.replace("stiffness = 3.25e6", "stiffness = 4.5e6"))
                    .unwrap();
            }),
            vec!["pcl_cond"],
            Some("pcl_cond"),
        ),
        (
            "axial.csv",
            Box::new(|| std::fs::write(dir.join("axial.csv"), "t,f\n0,300\n4,360\n").unwrap()),
            vec!["ap_csv"],
            Some("ap_csv"),
        ),
        (
            "ap.lua",
            Box::new(|| {
                let f = dir.join("ap.lua");
                let text = std::fs::read_to_string(&f).unwrap();
                std::fs::write(&f, text + "-- a comment changes no number\n").unwrap();
            }),
            vec!["ap_cond", "ap_mesh", "ap_ps"],
            None,
        ),
    ];
    let mut before = again;
    for (k, (file, change, expect, differs)) in steps.iter().enumerate() {
        change();
        let rows = sweep(&script, &out, true);
        let ran = reruns(&rows);
        let names: Vec<&str> = ran.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(&names, expect, "after changing {file}: {ran:?}");
        for (name, why) in &ran {
            // A CSV table's values are part of the protocol its script
            // built; a file the loaders read is named.
            let said = if *file == "axial.csv" {
                "its protocol, settings or summary columns changed".to_string()
            } else {
                format!("{} changed", d(file))
            };
            assert_eq!(why, &said, "{name} after changing {file}");
        }
        let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
        for (name, why) in &ran {
            assert!(md.contains(&format!("- {name}: {why}")), "{md}");
        }
        let fresh = sweep(&script, &dir.join(format!("fresh{k}")), false);
        for r in &rows {
            assert_eq!(
                values(&rows, &r.name),
                values(&fresh, &r.name),
                "{} after changing {file}: resumed vs fresh",
                r.name
            );
        }
        if let Some(name) = differs {
            assert_ne!(
                values(&rows, name),
                values(&before, name),
                "{name}: changing {file} changes its numbers"
            );
        }
        before = rows;
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_record_from_another_engine_build_is_not_reused() {
    let dir = tmp("build");
    let script = setup(&dir);
    let out = dir.join("out");
    sweep(&script, &out, true);
    let rec = out.join(".runs/ap_ps.toml");
    let text = std::fs::read_to_string(&rec).unwrap();
    let old = format!("build = \"{}\"", tkr::build_id());
    assert!(text.contains(&old), "{text}");
    std::fs::write(
        &rec,
        text.replace(&old, "build = \"0.1.0+0123456789abcdef0123\""),
    )
    .unwrap();
    let rows = sweep(&script, &out, true);
    assert_eq!(
        reruns(&rows),
        [(
            "ap_ps".to_string(),
            format!(
                "engine build changed (0.1.0+0123456789abcdef0123 -> {})",
                tkr::build_id()
            )
        )]
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// `tkr sweep` on a 12-run grid, one thread.
fn tkr_sweep(grid: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_tkr"));
    c.arg("sweep")
        .arg(grid)
        .arg("--out")
        .arg(out)
        .args(["--threads", "1"]);
    c
}

fn records(out: &Path) -> usize {
    std::fs::read_dir(out.join(".runs"))
        .map(|rd| {
            rd.flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "toml"))
                .count()
        })
        .unwrap_or(0)
}

#[test]
fn a_sweep_killed_part_way_resumes_to_the_same_tables() {
    let dir = tmp("kill");
    let grid = dir.join("grid.toml");
    std::fs::write(
        &grid,
        format!(
            r#"name = "kill"
script = "{}"
[set]
cycles = 0.5
dt = 0.2
[grid]
axial_n = [150, 200, 250, 300]
flexion_deg = [0, 15, 30]
[[summary]]
title = "peak AP force [N]"
channel = "ap_force"
reduce = "max"
[[summary]]
title = "least AP force [N]"
channel = "ap_force"
reduce = "min"
"#,
            root().join("lua/ap_drawer.lua").display()
        ),
    )
    .unwrap();
    let full = dir.join("full");
    let st = tkr_sweep(&grid, &full).output().unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    assert_eq!(records(&full), 12);

    let part = dir.join("part");
    let mut child = tkr_sweep(&grid, &part)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let started = Instant::now();
    while records(&part) == 0 {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no record within 120 s"
        );
        if let Some(s) = child.try_wait().unwrap() {
            panic!("the sweep ended ({s}) before its first record was seen");
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(status.signal(), Some(9), "killed, not finished: {status}");
    let kept = records(&part);
    assert!(
        (1..12).contains(&kept),
        "{kept} records: the kill came too late to test a resume"
    );

    let st = tkr_sweep(&grid, &part).output().unwrap();
    assert!(
        st.status.success(),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let said = String::from_utf8_lossy(&st.stdout);
    assert!(
        said.contains(&format!("{kept} taken from earlier runs")),
        "{said}"
    );
    assert_eq!(
        std::fs::read(part.join("summary.csv")).unwrap(),
        std::fs::read(full.join("summary.csv")).unwrap(),
        "summary.csv after the resume"
    );
    let mut csvs = 0;
    for e in std::fs::read_dir(&full).unwrap().flatten() {
        let name = e.file_name();
        if e.path().extension().is_some_and(|x| x == "csv") {
            assert_eq!(
                std::fs::read(part.join(&name)).unwrap(),
                std::fs::read(e.path()).unwrap(),
                "{name:?}"
            );
            csvs += 1;
        }
    }
    assert_eq!(csvs, 13, "12 runs and the summary");
    std::fs::remove_dir_all(&dir).ok();
}
