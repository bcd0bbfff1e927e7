//! The FMU reports what its results depend on (issue 25, the Dask sweep's
//! record key): `engine_build`, the running library's build, and
//! `resources_digest`, a SHA-256 over the packed binary, scripts and
//! models, both constant String outputs. Packed here with a stand-in binary
//! (its bytes only enter the digest; the instance is this process's
//! library, as `fmu/` is glue over it).

use std::path::{Path, PathBuf};

use tkr::cosim::instance::{Instance, Value};
use tkr::cosim::package::{extract, package};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tkr-fmu-identity-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            copy_tree(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

/// Pack `root` with `binary` as the shared library, unpack it and read the
/// two outputs of a fresh instance (in initialization mode, where FMI 2.0
/// allows fmi2Get).
fn identity(dir: &Path, root: &Path, binary: &[u8]) -> (String, String, String) {
    let so = dir.join("tkr.so");
    std::fs::write(&so, binary).unwrap();
    let fmu = package(&so, root, &dir.join("tkr.fmu")).unwrap();
    let un = dir.join("unpacked");
    let _ = std::fs::remove_dir_all(&un);
    extract(&fmu, &un).unwrap();
    let md = std::fs::read_to_string(un.join("modelDescription.xml")).unwrap();
    let mut inst = Instance::new("identity", &un.join("resources")).unwrap();
    inst.enter_initialization_mode().unwrap();
    let get = |inst: &mut Instance, name: &str| -> String {
        let vr = inst
            .variables()
            .iter()
            .find(|v| v.name == name)
            .unwrap_or_else(|| panic!("no variable {name}"))
            .vr;
        match inst.get(vr).unwrap() {
            Value::String(s) => s,
            v => panic!("{name}: {v:?}"),
        }
    };
    let build = get(&mut inst, "engine_build");
    let digest = get(&mut inst, "resources_digest");
    (build, digest, md)
}

#[test]
fn the_fmu_reports_its_build_and_a_digest_of_what_it_packs() {
    let dir = tmp("pack");
    let (build, digest, md) = identity(&dir, &root(), b"binary one");
    assert_eq!(build, tkr::build_id());
    assert_eq!(digest.len(), 64);
    assert!(digest.bytes().all(|b| b.is_ascii_hexdigit()), "{digest}");
    // Constant outputs: initial="exact" with their start, and not initial
    // unknowns (FMI 2.0 section 2.2.7).
    for (name, vr, start) in [
        ("engine_build", 21, build.as_str()),
        ("resources_digest", 22, &digest),
    ] {
        let line = md
            .lines()
            .find(|l| l.contains(&format!("name=\"{name}\"")))
            .unwrap_or_else(|| panic!("{name} not in modelDescription.xml"));
        assert!(
            line.contains(&format!("valueReference=\"{vr}\""))
                && line.contains("causality=\"output\" variability=\"constant\" initial=\"exact\""),
            "{line}"
        );
        assert!(
            md.contains(&format!("<String start=\"{start}\"/>")),
            "{name}"
        );
    }
    let count = |section: &str| {
        let s = md.split(&format!("<{section}>")).nth(1).unwrap();
        s.split(&format!("</{section}>"))
            .next()
            .unwrap()
            .matches("<Unknown")
            .count()
    };
    assert_eq!(count("Outputs"), count("InitialUnknowns") + 2);

    // Another binary, or another model file: another digest, same build.
    let (b2, d2, _) = identity(&dir, &root(), b"binary two");
    assert_eq!(b2, build);
    assert_ne!(d2, digest, "the binary is in the digest");
    let tree = dir.join("tree");
    copy_tree(&root().join("lua"), &tree.join("lua"));
    copy_tree(&root().join("models"), &tree.join("models"));
    let (_, d3, _) = identity(&dir, &tree, b"binary one");
    assert_eq!(d3, digest, "same content, other folder: same digest");
    let ps = tree.join("models/ligaments/pcl.toml");
    let text = std::fs::read_to_string(&ps).unwrap();
    std::fs::write(&ps, text + "# edited\n").unwrap();
    let (_, d4, _) = identity(&dir, &tree, b"binary one");
    assert_ne!(d4, digest, "a model file is in the digest");

    // The build reported is the running library's, not the packed text.
    let un = dir.join("unpacked");
    let tsv = un.join("resources/variables.tsv");
    let t = std::fs::read_to_string(&tsv).unwrap();
    let packed = format!("={}\t", tkr::build_id());
    assert!(t.contains(&packed));
    std::fs::write(&tsv, t.replace(&packed, "=0.0.1+forged\t")).unwrap();
    let mut inst = Instance::new("forged", &un.join("resources")).unwrap();
    inst.enter_initialization_mode().unwrap();
    assert_eq!(inst.get(21).unwrap(), Value::String(tkr::build_id().into()));
    std::fs::remove_dir_all(&dir).ok();
}
