//! The library's layers, checked on its source: every `crate::` path in
//! the code of `src/` (comments aside) names a top-level module, and no
//! module may name one of a higher layer; the top-level modules form no
//! import cycle; clap (the command line) appears only in the binary and in
//! `src/cli` (the `cli` feature, which tkr.fmu builds without), beside a
//! library type's `cfg_attr(feature = "cli", derive(clap::ValueEnum))`.
//! The order (docs/testing.md "Layers"): base utilities, geometry,
//! contact, multibody, solver, implant models, ligament; the engines
//! (test frame, knee rig, micromotion, lab toolkit, contact report); the
//! protocol layer (plans, the stepper, sweeps); lua (script to plan); the
//! front ends (cosim/FMU, viewer, studies, the command line's subcommands).
//!
//! `KNOWN` lists the crossings that remain, each with the file it is in:
//! a new crossing fails, and so does a listed one that is gone (so the
//! list only shrinks).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

const LAYERS: &[&[&str]] = &[
    &[
        "error",
        "math",
        "hash",
        "provenance",
        "output",
        "plot",
        "profile",
        "codec",
    ],
    &["geometry"],
    &["contact"],
    &["multibody"],
    &["solver"],
    &["implants"],
    &["ligament"],
    &["testframe", "rig", "micromotion", "lab", "report"],
    &["protocol"],
    &["lua"],
    &["cosim", "view", "study", "cli"],
];

/// Upward imports still in the code: (file under src/, module it names).
const KNOWN: &[(&str, &str)] = &[];

/// Library files that still use clap outside the command line (src/bin,
/// and src/cli behind the `cli` feature).
const KNOWN_CLAP: &[&str] = &[];

fn rank(module: &str) -> Option<usize> {
    LAYERS.iter().position(|l| l.contains(&module))
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs") {
            out.push(p);
        }
    }
}

/// The code of a file with its comments (line, doc and block comments)
/// and the contents of its string and char literals blanked, so that doc
/// links and messages do not count as imports.
fn code_of(text: &str) -> String {
    let b = text.as_bytes();
    let mut out = vec![b' '; b.len()];
    let mut i = 0;
    while i < b.len() {
        let rest = &b[i..];
        if rest.starts_with(b"//") {
            while i < b.len() && b[i] != b'\n' {
                i += 1;
            }
        } else if rest.starts_with(b"/*") {
            while i < b.len() && !b[i..].starts_with(b"*/") {
                i += 1;
            }
            i += 2;
        } else if rest.starts_with(b"r#\"") || rest.starts_with(b"r\"") {
            // A raw string: up to the quote followed by as many hashes.
            let hashes = rest[1..].iter().take_while(|&&c| c == b'#').count();
            let mut close = vec![b'"'];
            close.extend(std::iter::repeat_n(b'#', hashes));
            i += 2 + hashes;
            while i < b.len() && !b[i..].starts_with(&close) {
                i += 1;
            }
            i += close.len();
        } else if b[i] == b'"' {
            i += 1;
            while i < b.len() && b[i] != b'"' {
                i += if b[i] == b'\\' { 2 } else { 1 };
            }
            i += 1;
        } else if rest.starts_with(b"'\\") {
            // An escaped char literal ('\'', '\\', '\n', '\u{..}').
            i += 2;
            while i < b.len() && b[i] != b'\'' {
                i += 1;
            }
            i += 1;
        } else if rest.len() > 2 && b[i] == b'\'' && rest[2] == b'\'' {
            i += 3; // a plain char literal such as '"'
        } else {
            out[i] = if b[i].is_ascii() { b[i] } else { b' ' };
            i += 1;
        }
    }
    String::from_utf8(out).unwrap_or_default()
}

/// The top-level modules a piece of code names through `crate::`.
fn named_modules(code: &str) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    let mut rest = code;
    while let Some(k) = rest.find("crate::") {
        let before = rest[..k].chars().last();
        rest = &rest[k + 7..];
        if before.is_some_and(|c| c.is_alphanumeric() || c == '_') {
            continue; // e.g. `tkr_crate::`
        }
        if let Some(group) = rest.strip_prefix('{') {
            let end = group.find('}').unwrap_or(group.len());
            for item in group[..end].split(',') {
                let m = item.trim().split("::").next().unwrap_or("").trim();
                if !m.is_empty() {
                    found.insert(m.to_string());
                }
            }
        } else {
            let m: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if !m.is_empty() {
                found.insert(m);
            }
        }
    }
    found
}

struct Graph {
    /// (file under src/, module it names) for every cross-module name.
    uses: Vec<(String, String, String)>,
}

fn graph() -> Graph {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    files.sort();
    let mut uses = Vec::new();
    for f in files {
        let rel = f
            .strip_prefix(&src)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        if rel.starts_with("bin/") || rel == "lib.rs" {
            continue;
        }
        let top = rel
            .split('/')
            .next()
            .unwrap()
            .trim_end_matches(".rs")
            .to_string();
        let code = code_of(&std::fs::read_to_string(&f).unwrap());
        for m in named_modules(&code) {
            let m = match m.as_str() {
                "build_id" => "provenance".to_string(),
                _ => m,
            };
            if m != top && m != "self" && m != "super" {
                uses.push((rel.clone(), top.clone(), m));
            }
        }
    }
    Graph { uses }
}

#[test]
fn every_module_is_in_a_layer() {
    let g = graph();
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut missing = BTreeSet::new();
    for e in std::fs::read_dir(&src).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().to_string();
        let m = name.trim_end_matches(".rs");
        if m != "bin" && m != "lib" && rank(m).is_none() {
            missing.insert(m.to_string());
        }
    }
    for (file, _, m) in &g.uses {
        if rank(m).is_none() {
            missing.insert(format!("{m} (named in src/{file})"));
        }
    }
    assert!(
        missing.is_empty(),
        "top-level modules in no layer of tests/layers.rs: {missing:?}"
    );
}

#[test]
fn no_module_imports_a_layer_above_it() {
    let g = graph();
    let mut up = BTreeSet::new();
    for (file, top, m) in &g.uses {
        if let (Some(a), Some(b)) = (rank(top), rank(m)) {
            if b > a {
                up.insert((file.clone(), m.clone()));
            }
        }
    }
    let known: BTreeSet<(String, String)> = KNOWN
        .iter()
        .map(|(f, m)| (f.to_string(), m.to_string()))
        .collect();
    let new: Vec<_> = up.difference(&known).collect();
    assert!(
        new.is_empty(),
        "upward imports (file under src/, the higher module it names): {new:?}; \
         move the code to the layer it belongs in"
    );
    let gone: Vec<_> = known.difference(&up).collect();
    assert!(
        gone.is_empty(),
        "{gone:?} no longer import upwards: take them off KNOWN in tests/layers.rs"
    );
}

#[test]
fn the_top_level_modules_form_no_cycle() {
    let g = graph();
    let mut edges: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    let known: BTreeSet<(&str, &str)> = KNOWN.iter().copied().collect();
    for (file, top, m) in &g.uses {
        if known.contains(&(file.as_str(), m.as_str())) {
            continue; // already reported as an upward import
        }
        edges.entry(top).or_default().insert(m);
    }
    // Depth-first search for a back edge, reporting the cycle's path.
    fn visit<'a>(
        n: &'a str,
        edges: &BTreeMap<&'a str, BTreeSet<&'a str>>,
        path: &mut Vec<&'a str>,
        done: &mut BTreeSet<&'a str>,
    ) -> Option<Vec<&'a str>> {
        if let Some(i) = path.iter().position(|p| *p == n) {
            let mut c = path[i..].to_vec();
            c.push(n);
            return Some(c);
        }
        if done.contains(n) {
            return None;
        }
        path.push(n);
        for m in edges.get(n).into_iter().flatten() {
            if let Some(c) = visit(m, edges, path, done) {
                return Some(c);
            }
        }
        path.pop();
        done.insert(n);
        None
    }
    let mut done = BTreeSet::new();
    for n in edges.keys() {
        let mut path = Vec::new();
        if let Some(c) = visit(n, &edges, &mut path, &mut done) {
            let via: Vec<String> = c
                .windows(2)
                .map(|w| {
                    let files: Vec<&str> = g
                        .uses
                        .iter()
                        .filter(|(_, t, m)| t == w[0] && m == w[1])
                        .map(|(f, _, _)| f.as_str())
                        .collect();
                    format!("{} -> {} ({})", w[0], w[1], files.join(", "))
                })
                .collect();
            panic!("an import cycle: {}", via.join("; "));
        }
    }
}

#[test]
fn clap_is_used_only_by_the_command_line() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut files = Vec::new();
    rust_files(&src, &mut files);
    let mut with: BTreeSet<String> = BTreeSet::new();
    for f in files {
        let rel = f
            .strip_prefix(&src)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        if rel.starts_with("bin/") || rel.starts_with("cli/") {
            continue;
        }
        let text = std::fs::read_to_string(&f).unwrap();
        // A value type the command line parses may derive clap's trait
        // behind the feature; nothing else of clap belongs here.
        let text: String = text
            .lines()
            .filter(|l| {
                !l.trim_start()
                    .starts_with("#[cfg_attr(feature = \"cli\", derive(clap::")
            })
            .collect::<Vec<_>>()
            .join("\n");
        let code = code_of(&text);
        if code.contains("clap::") || code.contains("use clap") {
            with.insert(rel);
        }
    }
    let known: BTreeSet<String> = KNOWN_CLAP.iter().map(|s| s.to_string()).collect();
    let new: Vec<_> = with.difference(&known).collect();
    assert!(
        new.is_empty(),
        "clap in the library: {new:?}; it belongs in src/bin or src/cli"
    );
    let gone: Vec<_> = known.difference(&with).collect();
    assert!(
        gone.is_empty(),
        "{gone:?} no longer use clap: take them off KNOWN_CLAP in tests/layers.rs"
    );
}

/// The `cli` module is compiled only with the `cli` feature, and tkr.fmu
/// depends on the library without it.
#[test]
fn the_fmu_links_the_library_without_the_command_line() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let lib = std::fs::read_to_string(root.join("src/lib.rs")).unwrap();
    assert!(
        lib.contains("#[cfg(feature = \"cli\")]\npub mod cli;"),
        "src/lib.rs"
    );
    let fmu = std::fs::read_to_string(root.join("fmu/Cargo.toml")).unwrap();
    let dep = fmu.lines().find(|l| l.starts_with("tkr =")).unwrap();
    assert!(
        dep.contains("default-features = false"),
        "fmu/Cargo.toml: {dep}"
    );
}

/// The checker finds what it is meant to: doc links, comments and strings
/// are not imports; grouped imports count each module.
#[test]
fn the_checker_reads_imports_and_skips_comments() {
    let code = code_of(
        "/// [`crate::view::x`]\nuse crate::{math::A, geometry};\n/* crate::lua */\nlet s = \"crate::study\"; crate::rig::f();",
    );
    let m = named_modules(&code);
    let want: BTreeSet<String> = ["math", "geometry", "rig"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    assert_eq!(m, want);
}

/// Every file the library compiles in (`include_str!`, `include_bytes!`)
/// is among the inputs of the build id (build.rs `SOURCES`): otherwise an
/// edit to it would change results without changing `tkr --version`, and
/// sweep records would not see it.
#[test]
fn every_included_file_is_in_the_build_id() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let build = std::fs::read_to_string(root.join("build.rs")).unwrap();
    let list = &build[build.find("const SOURCES").unwrap()..];
    let list = &list[list.find('[').unwrap() + 1..];
    let list = &list[list.find('[').unwrap() + 1..list.find("];").unwrap()];
    let sources: Vec<PathBuf> = list
        .split(',')
        .map(|s| s.trim().trim_matches('"'))
        .filter(|s| !s.is_empty())
        .map(|s| root.join(s))
        .collect();
    let mut files = Vec::new();
    rust_files(&root.join("src"), &mut files);
    let mut checked = 0;
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        for mac in ["include_str!(\"", "include_bytes!(\""] {
            for (k, _) in text.match_indices(mac) {
                let rest = &text[k + mac.len()..];
                let rel = &rest[..rest.find('"').unwrap()];
                let path = f.parent().unwrap().join(rel);
                let path = path.canonicalize().unwrap_or(path);
                assert!(
                    sources
                        .iter()
                        .any(|s| path.starts_with(s.canonicalize().unwrap_or(s.clone()))),
                    "{} includes {rel}, which is not under build.rs SOURCES",
                    f.display()
                );
                checked += 1;
            }
        }
    }
    assert!(checked >= 6, "found {checked} includes");
}
