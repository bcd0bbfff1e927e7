//! The engine's build identity, embedded at compile time (`tkr::build_id`,
//! `tkr --version`, the FMU's `engine_build` output, sweep run records):
//!
//! - `TKR_SOURCE_DIGEST`: SHA-256 over every file the library is compiled
//!   from: `src/`, `build.rs`, `Cargo.toml`, `Cargo.lock` (the dependency
//!   versions) and the files `src/` includes (`models/frames/`,
//!   `assets/viewer/`, the Lua modules `lua/tkr/`, the packaged frame
//!   tests `lua/ap_drawer.lua` and `lua/ie_rotation.lua`), each as its path
//!   relative to the crate, its length and its bytes, in path order. A build from a tarball or from a dirty
//!   tree gets an id of its own; two checkouts of the same sources get the
//!   same one whatever their commit or path.
//! - `TKR_GIT_COMMIT`: `git rev-parse HEAD` (plus `-dirty` when tracked
//!   engine sources differ from it), empty without git: provenance for
//!   people, not part of the id (a documentation-only commit leaves results
//!   valid).

use std::path::{Path, PathBuf};
use std::process::Command;

use sha2::{Digest, Sha256};

/// Inputs of the build, relative to the crate root.
const SOURCES: [&str; 9] = [
    "src",
    "build.rs",
    "Cargo.toml",
    "Cargo.lock",
    "models/frames",
    "assets/viewer",
    "lua/tkr",
    "lua/ap_drawer.lua",
    "lua/ie_rotation.lua",
];

fn files_under(p: &Path, out: &mut Vec<PathBuf>) {
    if p.is_dir() {
        let Ok(rd) = std::fs::read_dir(p) else {
            return;
        };
        for e in rd.flatten() {
            files_under(&e.path(), out);
        }
    } else if p.is_file() {
        out.push(p.to_path_buf());
    }
}

fn git(root: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("-C")
        .arg(root)
        .args(args)
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let root = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").expect("set by cargo"));
    let mut files = Vec::new();
    for s in SOURCES {
        println!("cargo:rerun-if-changed={s}");
        files_under(&root.join(s), &mut files);
    }
    let mut rel: Vec<(String, PathBuf)> = files
        .into_iter()
        .map(|f| {
            let r = f
                .strip_prefix(&root)
                .unwrap_or(&f)
                .components()
                .map(|c| c.as_os_str().to_string_lossy().into_owned())
                .collect::<Vec<_>>()
                .join("/");
            (r, f)
        })
        .collect();
    rel.sort();
    let mut h = Sha256::new();
    for (name, path) in &rel {
        let bytes = std::fs::read(path).unwrap_or_default();
        h.update(name.as_bytes());
        h.update([0]);
        h.update((bytes.len() as u64).to_le_bytes());
        h.update(&bytes);
    }
    let digest: String = h.finalize().iter().map(|b| format!("{b:02x}")).collect();
    println!("cargo:rustc-env=TKR_SOURCE_DIGEST={digest}");

    let mut commit = git(&root, &["rev-parse", "HEAD"]).unwrap_or_default();
    if !commit.is_empty() {
        let mut args = vec!["status", "--porcelain", "--untracked-files=no", "--"];
        args.extend(SOURCES);
        if git(&root, &args).is_some_and(|s| !s.is_empty()) {
            commit.push_str("-dirty");
        }
        // A new commit or checkout moves HEAD's log (in a worktree, its own).
        if let Some(dir) = git(&root, &["rev-parse", "--git-dir"]) {
            let dir = root.join(dir);
            for f in ["HEAD", "logs/HEAD"] {
                if dir.join(f).exists() {
                    println!("cargo:rerun-if-changed={}", dir.join(f).display());
                }
            }
        }
    }
    println!("cargo:rustc-env=TKR_GIT_COMMIT={commit}");
}
