//! What a result was made from: the engine build ([`build_id`], embedded by
//! `build.rs`) and the files a run read, each with the SHA-256 of the bytes
//! read ([`InputFile`]). The loaders that read model files (the implant
//! loader and its meshes, the ligament loader) record each file as they
//! read it, through [`read_input`], so a run's list is what it actually read
//! and cannot miss a file; sweep records (`crate::protocol::sweep`) are keyed
//! on it.
//!
//! SHA-256 rather than a 64-bit hash: a record is reused only when every
//! digest matches, so a collision would silently keep a stale result; at
//! 256 bits that is out of reach even for files crafted to collide.

use std::path::Path;
use std::sync::OnceLock;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::error::{Error, Result};

/// Hex SHA-256 of `bytes`.
pub fn digest(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Hex SHA-256 of a sequence of parts, each length-prefixed so that no two
/// different sequences hash alike (`["ab", "c"]` vs `["a", "bc"]`).
pub fn digest_parts<'a>(parts: impl IntoIterator<Item = &'a [u8]>) -> String {
    let mut h = Sha256::new();
    for p in parts {
        h.update((p.len() as u64).to_le_bytes());
        h.update(p);
    }
    hex(&h.finalize())
}

/// The engine build: `<version>+<first 20 hex digits of the SHA-256 of the
/// library's sources>` (see build.rs: `src/`, `Cargo.lock`, the embedded
/// frame model and viewer). Builds from the same sources share it whatever
/// their commit, path or profile (results do not depend on the
/// optimisation level); any change to the sources gives another. 80 bits:
/// the id tells builds apart, it does not guard against forgery.
pub fn build_id() -> &'static str {
    static ID: OnceLock<String> = OnceLock::new();
    ID.get_or_init(|| {
        format!(
            "{}+{}",
            env!("CARGO_PKG_VERSION"),
            &env!("TKR_SOURCE_DIGEST")[..20]
        )
    })
}

/// The git commit the library was built from (`-dirty` when its engine
/// sources differ from it), if it was built in a git checkout.
pub fn build_commit() -> Option<&'static str> {
    Some(env!("TKR_GIT_COMMIT")).filter(|c| !c.is_empty())
}

/// `tkr --version`'s text after the program name.
pub fn version_text() -> &'static str {
    static TEXT: OnceLock<String> = OnceLock::new();
    TEXT.get_or_init(|| {
        format!(
            "{} (build {}, commit {})",
            env!("CARGO_PKG_VERSION"),
            build_id(),
            build_commit().unwrap_or("unknown: built outside git")
        )
    })
}

/// One file a run read, with the SHA-256 of its content as read.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputFile {
    /// As the loader named it (relative paths are relative to the working
    /// folder).
    pub path: String,
    pub sha256: String,
}

impl InputFile {
    pub fn of(path: &Path, bytes: &[u8]) -> InputFile {
        InputFile {
            path: path.display().to_string(),
            sha256: digest(bytes),
        }
    }

    /// The digest of the file as it is now; None if it cannot be read.
    pub fn current(&self) -> Option<String> {
        std::fs::read(&self.path).ok().map(|b| digest(&b))
    }

    /// Why the file no longer matches (`"<path> changed"`, `"<path> is
    /// gone"`), or None if it is as read.
    pub fn changed(&self) -> Option<String> {
        match self.current() {
            None => Some(format!("{} is gone", self.path)),
            Some(d) if d != self.sha256 => Some(format!("{} changed", self.path)),
            Some(_) => None,
        }
    }
}

/// Read `path` for a loader and record it in `inputs`.
pub fn read_input(path: &Path, inputs: &mut Vec<InputFile>) -> Result<Vec<u8>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    push(inputs, InputFile::of(path, &bytes));
    Ok(bytes)
}

/// [`read_input`] for text files (an error if the file is not UTF-8, as
/// `std::fs::read_to_string`).
pub fn read_input_text(path: &Path, inputs: &mut Vec<InputFile>) -> Result<String> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    push(inputs, InputFile::of(path, text.as_bytes()));
    Ok(text)
}

/// Add `f` to `inputs` unless the same path is already there.
pub fn push(inputs: &mut Vec<InputFile>, f: InputFile) {
    if !inputs.iter().any(|g| g.path == f.path) {
        inputs.push(f);
    }
}

/// The first file of `inputs` that no longer matches, and why.
pub fn first_change(inputs: &[InputFile]) -> Option<String> {
    inputs.iter().find_map(InputFile::changed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digests_are_sha256() {
        // FIPS 180-2 test vector.
        assert_eq!(
            digest(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
        assert_ne!(
            digest_parts([b"ab".as_slice(), b"c"]),
            digest_parts([b"a".as_slice(), b"bc"])
        );
    }

    #[test]
    fn the_build_id_names_the_version_and_the_sources() {
        let id = build_id();
        let (v, d) = id.split_once('+').unwrap();
        assert_eq!(v, env!("CARGO_PKG_VERSION"));
        assert_eq!(d.len(), 20);
        assert!(d.bytes().all(|b| b.is_ascii_hexdigit()));
        assert!(env!("TKR_SOURCE_DIGEST").starts_with(d));
    }

    #[test]
    fn a_changed_or_removed_input_is_named() {
        let dir = std::env::temp_dir().join(format!("tkr-prov-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("a.toml");
        std::fs::write(&f, "x = 1\n").unwrap();
        let mut inputs = Vec::new();
        read_input_text(&f, &mut inputs).unwrap();
        read_input(&f, &mut inputs).unwrap();
        assert_eq!(inputs.len(), 1, "one entry per path");
        assert_eq!(first_change(&inputs), None);
        std::fs::write(&f, "x = 2\n").unwrap();
        assert_eq!(
            first_change(&inputs),
            Some(format!("{} changed", f.display()))
        );
        std::fs::remove_file(&f).unwrap();
        assert_eq!(
            first_change(&inputs),
            Some(format!("{} is gone", f.display()))
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
