//! Shared by the FMU tests and the bench: the cdylib of this build, packed
//! into an FMU (and unpacked, as a host would) under a per-process folder.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

/// The repository root (the engine crate).
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("fmu/ has a parent")
        .to_path_buf()
}

/// `libtkr_fmu.so` of this build. The test or bench binary lives in
/// `target/<profile>/deps/`; cargo writes the cdylib there when it builds it
/// for the tests (no hash in a cdylib's name) and copies it up to
/// `target/<profile>/` only when it is built as a root (`cargo build -p`).
pub fn cdylib() -> PathBuf {
    let exe = std::env::current_exe().expect("path of the test binary");
    let deps = exe.parent().expect("target/<profile>/deps");
    let candidates = [
        deps.join("libtkr_fmu.so"),
        deps.parent()
            .map(|p| p.join("libtkr_fmu.so"))
            .unwrap_or_default(),
    ];
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .unwrap_or_else(|| {
            panic!(
                "libtkr_fmu.so not found in {} or its parent (cargo builds it with the tests of tkr-fmu)",
                deps.display()
            )
        })
}

/// An FMU packed from [`cdylib`] and unpacked.
pub struct Packed {
    pub fmu: PathBuf,
    pub dir: PathBuf,
    pub guid: String,
}

/// Pack and unpack into `target/tmp/tkr-<tag>` (cargo's scratch folder for
/// tests: a rerun replaces it, nothing piles up in the system's temp).
pub fn packed(tag: &str) -> Packed {
    let base = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("tkr-{tag}"));
    let _ = std::fs::remove_dir_all(&base);
    let fmu = base.join("tkr.fmu");
    tkr::cosim::package::package(&cdylib(), &repo_root(), &fmu).expect("pack tkr.fmu");
    let dir = base.join("unpacked");
    tkr::cosim::package::extract(&fmu, &dir).expect("unpack tkr.fmu");
    let md =
        std::fs::read_to_string(dir.join("modelDescription.xml")).expect("modelDescription.xml");
    let guid = md
        .split("guid=\"")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .expect("a guid attribute")
        .to_string();
    Packed { fmu, dir, guid }
}

/// A minimal host over the packed FMU (faults.rs, fuzz.rs).
pub mod host;
