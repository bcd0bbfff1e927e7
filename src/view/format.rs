//! The replay format (docs/viewer.md): a TOML header `<name>.replay.toml`
//! naming the bodies and where their meshes come from, the contact layers,
//! the force lines, the channels and units, beside a little-endian `f32`
//! array `<name>.replay.bin`:
//!
//! ```text
//! static:  per contact layer, springs x [x, y, z]   (base body frame, m)
//! frames:  frames x [t, bodies x [px py pz qx qy qz qw],
//!                    contacts x springs x pressure (Pa),
//!                    lines x [ax ay az bx by bz force (N)],
//!                    channels x value]
//! ```
//!
//! Positions in m (world), orientations unit quaternions body to world.
//! The header is written last, after the data is complete, so a header
//! always describes a whole data file; a data file of another length is
//! reported as truncated.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::math::{Pose, Pt3};

/// Value of the header's `format` key.
pub const FORMAT: &str = "tkr-replay";
/// Version of the layout this module writes and reads.
pub const VERSION: u32 = 1;
/// File name suffixes of the two files of a replay.
pub const HEADER_SUFFIX: &str = ".replay.toml";
pub const DATA_SUFFIX: &str = ".replay.bin";

/// Where a body's display mesh comes from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum MeshRef {
    /// A part of the replay's implant model (`femoral`, `insert`,
    /// `patella`) or, for a rig replay, of the rig's implant (`button`:
    /// the rig's patellar button design).
    Implant { part: String },
    /// A schematic box (fixture parts), body frame, m.
    Box { center: [f64; 3], size: [f64; 3] },
    /// A schematic cylinder between two body-frame points (bones), m.
    Segment {
        from: [f64; 3],
        to: [f64; 3],
        radius: f64,
    },
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodySpec {
    pub name: String,
    pub mesh: MeshRef,
}

/// A spring layer whose per-spring pressure is recorded.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactSpec {
    pub name: String,
    /// The body carrying the springs (a name in `body`).
    pub body: String,
    pub springs: usize,
}

/// A force line (ligament element, tendon, muscle, cable) between two
/// world points each frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LineSpec {
    pub name: String,
    /// `ligament`, `tendon`, `muscle` or `cable`.
    pub kind: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelSpec {
    pub name: String,
    pub unit: String,
}

/// The run's main plot: two channels by name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlotSpec {
    pub x: String,
    pub y: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Units {
    pub length: String,
    pub time: String,
    pub pressure: String,
    pub force: String,
    pub orientation: String,
}

impl Default for Units {
    fn default() -> Self {
        Units {
            length: "m".into(),
            time: "s".into(),
            pressure: "Pa".into(),
            force: "N".into(),
            orientation: "unit quaternion [x, y, z, w], body to world".into(),
        }
    }
}

/// The model the meshes come from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSpec {
    /// Implant model name and file (frame runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub implant: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub implant_file: Option<String>,
    /// Rig model file and patellar button design (rig runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rig_file: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub button: Option<String>,
}

/// The header file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    pub format: String,
    pub version: u32,
    /// `frame` (test-frame run) or `rig` (knee-rig squat).
    pub kind: String,
    pub title: String,
    /// The data file, relative to the header's folder.
    pub data: String,
    pub frames: usize,
    pub units: Units,
    pub source: SourceSpec,
    pub plot: PlotSpec,
    #[serde(default, rename = "body")]
    pub bodies: Vec<BodySpec>,
    #[serde(default, rename = "contact")]
    pub contacts: Vec<ContactSpec>,
    #[serde(default, rename = "line")]
    pub lines: Vec<LineSpec>,
    #[serde(default, rename = "channel")]
    pub channels: Vec<ChannelSpec>,
}

impl Header {
    /// Floats per frame.
    pub fn frame_len(&self) -> usize {
        1 + 7 * self.bodies.len()
            + self.contacts.iter().map(|c| c.springs).sum::<usize>()
            + 7 * self.lines.len()
            + self.channels.len()
    }

    /// Floats of the static block (spring anchors).
    pub fn static_len(&self) -> usize {
        3 * self.contacts.iter().map(|c| c.springs).sum::<usize>()
    }

    /// The data file's length in bytes (None: the header's counts
    /// overflow, i.e. they are nonsense).
    pub fn data_bytes(&self) -> Option<usize> {
        let springs = self
            .contacts
            .iter()
            .try_fold(0usize, |a, c| a.checked_add(c.springs))?;
        let frame = springs
            .checked_add(1 + self.channels.len())?
            .checked_add(7usize.checked_mul(self.bodies.len() + self.lines.len())?)?;
        3usize
            .checked_mul(springs)?
            .checked_add(self.frames.checked_mul(frame)?)?
            .checked_mul(4)
    }

    fn check(&self, file: &str) -> Result<()> {
        if self.format != FORMAT {
            return Err(Error::format(
                file,
                "key `format`",
                format!("'{}': expected '{FORMAT}'", self.format),
            ));
        }
        if self.version != VERSION {
            return Err(Error::format(
                file,
                "key `version`",
                format!(
                    "{}: this tkr reads version {VERSION}; record the run again",
                    self.version
                ),
            ));
        }
        for c in &self.contacts {
            if !self.bodies.iter().any(|b| b.name == c.body) {
                return Err(Error::format(
                    file,
                    format!("contact '{}'", c.name),
                    format!("body '{}' is not one of the [[body]] tables", c.body),
                ));
            }
        }
        for (axis, name) in [("x", &self.plot.x), ("y", &self.plot.y)] {
            if !self.channels.iter().any(|c| &c.name == name) {
                return Err(Error::format(
                    file,
                    format!("plot.{axis}"),
                    format!("channel '{name}' is not one of the [[channel]] tables"),
                ));
            }
        }
        Ok(())
    }
}

/// One frame, SI units.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    pub t: f64,
    /// Body poses, in header order.
    pub poses: Vec<Pose>,
    /// Per contact layer, per spring pressure (Pa).
    pub pressures: Vec<Vec<f64>>,
    /// Per line: world end points and force (N).
    pub lines: Vec<(Pt3, Pt3, f64)>,
    pub channels: Vec<f64>,
}

/// A whole replay in memory (as `f32` read back into `f64`).
#[derive(Clone, Debug)]
pub struct Replay {
    pub header: Header,
    /// The header file it was read from.
    pub path: PathBuf,
    /// Per contact layer, the spring anchors (base body frame, m).
    pub springs: Vec<Vec<Pt3>>,
    pub frames: Vec<Frame>,
}

impl Replay {
    /// Values of channel `name` over the frames.
    pub fn channel(&self, name: &str) -> Option<Vec<f64>> {
        let i = self.header.channels.iter().position(|c| c.name == name)?;
        Some(self.frames.iter().map(|f| f.channels[i]).collect())
    }

    /// Read the replay in `dir`: the one `*.replay.toml` there, or the one
    /// named `name`. A folder without one says how to record it.
    pub fn find(dir: &Path, name: Option<&str>) -> Result<PathBuf> {
        if dir.is_file() {
            return Ok(dir.to_path_buf());
        }
        if !dir.is_dir() {
            return Err(Error::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such run folder"),
            ));
        }
        if let Some(n) = name {
            let p = dir.join(format!("{n}{HEADER_SUFFIX}"));
            if p.is_file() {
                return Ok(p);
            }
        }
        let mut found: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| Error::io(dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.ends_with(HEADER_SUFFIX))
            })
            .collect();
        found.sort();
        match (found.len(), name) {
            (1, None) => Ok(found.remove(0)),
            (0, _) => Err(Error::format(
                dir.display().to_string(),
                "run folder",
                format!(
                    "no recorded poses (no *{HEADER_SUFFIX} file): rerun with recording on, e.g. \
                     `tkr run ap-drawer --record --out {0}`, `tkr run lua/<script>.lua --record --out {0}` \
                     or `tkr rig squat --record --out {0}`",
                    dir.display()
                ),
            )),
            _ => Err(Error::format(
                dir.display().to_string(),
                "run folder",
                format!(
                    "{} replays{}: choose one with --run NAME ({})",
                    found.len(),
                    name.map(|n| format!(", none named '{n}'")).unwrap_or_default(),
                    found
                        .iter()
                        .filter_map(|p| p.file_name()?.to_str()?.strip_suffix(HEADER_SUFFIX))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )),
        }
    }

    /// Read a replay from its header file.
    pub fn read(header_path: &Path) -> Result<Replay> {
        let file = header_path.display().to_string();
        let text = std::fs::read_to_string(header_path).map_err(|e| Error::io(header_path, e))?;
        let header: Header = toml::from_str(&text)
            .map_err(|e| Error::format(&file, "TOML", e.message().to_string()))?;
        header.check(&file)?;
        let data_path = header_path
            .parent()
            .unwrap_or(Path::new("."))
            .join(&header.data);
        let bytes = std::fs::read(&data_path).map_err(|e| Error::io(&data_path, e))?;
        let want = header.data_bytes().ok_or_else(|| {
            Error::format(
                &file,
                "keys `frames`, `springs`",
                "counts too large for any data file; record the run again",
            )
        })?;
        if bytes.len() != want {
            let got_frames =
                (bytes.len() / 4).saturating_sub(header.static_len()) / header.frame_len().max(1);
            return Err(Error::format(
                data_path.display().to_string(),
                format!("byte {}", bytes.len()),
                format!(
                    "truncated or altered pose file: {} bytes, expected {want} ({} frames of {} f32 \
                     after {} f32 of spring anchors, as {} says); it holds {got_frames} whole frames. \
                     Record the run again",
                    bytes.len(),
                    header.frames,
                    header.frame_len(),
                    header.static_len(),
                    file
                ),
            ));
        }
        let f: Vec<f64> = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64)
            .collect();
        if let Some(i) = f.iter().position(|v| !v.is_finite()) {
            return Err(Error::format(
                data_path.display().to_string(),
                format!("byte {}", 4 * i),
                "a value is not finite (NaN or infinite)",
            ));
        }
        let mut at = 0;
        let mut springs = Vec::new();
        for c in &header.contacts {
            springs.push(
                (0..c.springs)
                    .map(|k| Pt3::new(f[at + 3 * k], f[at + 3 * k + 1], f[at + 3 * k + 2]))
                    .collect(),
            );
            at += 3 * c.springs;
        }
        let mut frames = Vec::with_capacity(header.frames);
        for _ in 0..header.frames {
            let t = f[at];
            at += 1;
            let mut poses = Vec::new();
            for b in &header.bodies {
                let p = &f[at..at + 7];
                let q = nalgebra::Quaternion::new(p[6], p[3], p[4], p[5]);
                // f32 storage keeps unit quaternions within 1e-6 of norm 1.
                if (q.norm() - 1.0).abs() > 1e-3 {
                    return Err(Error::format(
                        data_path.display().to_string(),
                        format!(
                            "byte {}, frame {}, body '{}'",
                            4 * (at + 3),
                            frames.len(),
                            b.name
                        ),
                        format!("orientation is not a unit quaternion (norm {})", q.norm()),
                    ));
                }
                poses.push(Pose::from_parts(
                    nalgebra::Translation3::new(p[0], p[1], p[2]),
                    nalgebra::UnitQuaternion::from_quaternion(q),
                ));
                at += 7;
            }
            let mut pressures = Vec::new();
            for c in &header.contacts {
                pressures.push(f[at..at + c.springs].to_vec());
                at += c.springs;
            }
            let mut lines = Vec::new();
            for _ in &header.lines {
                let p = &f[at..at + 7];
                lines.push((Pt3::new(p[0], p[1], p[2]), Pt3::new(p[3], p[4], p[5]), p[6]));
                at += 7;
            }
            let channels = f[at..at + header.channels.len()].to_vec();
            at += header.channels.len();
            frames.push(Frame {
                t,
                poses,
                pressures,
                lines,
                channels,
            });
        }
        Ok(Replay {
            header,
            path: header_path.to_path_buf(),
            springs,
            frames,
        })
    }
}

/// Streams frames to `<dir>/<name>.replay.bin` and writes the header when
/// finished. A failed run still gets a readable replay of the frames it
/// produced (as its CSV keeps its rows).
pub struct ReplayWriter {
    header: Header,
    dir: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
    data_path: PathBuf,
    buf: Vec<u8>,
}

impl ReplayWriter {
    /// Start a replay of `header` (its `frames` and `data` are set here)
    /// with the spring anchors of each contact layer.
    pub fn create(dir: &Path, name: &str, mut header: Header, springs: &[&[Pt3]]) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        header.format = FORMAT.into();
        header.version = VERSION;
        header.frames = 0;
        header.data = format!("{name}{DATA_SUFFIX}");
        if springs.len() != header.contacts.len()
            || springs
                .iter()
                .zip(&header.contacts)
                .any(|(s, c)| s.len() != c.springs)
        {
            return Err(Error::numerical(
                "replay",
                "spring anchors do not match the header's contact layers",
            ));
        }
        let data_path = dir.join(&header.data);
        // A stale header of an earlier recording must not describe the new
        // data while it is written.
        let _ = std::fs::remove_file(dir.join(format!("{name}{HEADER_SUFFIX}")));
        let file = std::fs::File::create(&data_path).map_err(|e| Error::io(&data_path, e))?;
        let mut w = ReplayWriter {
            header,
            dir: dir.to_path_buf(),
            out: std::io::BufWriter::new(file),
            data_path,
            buf: Vec::new(),
        };
        for s in springs {
            for p in s.iter() {
                w.push(&[p.x, p.y, p.z]);
            }
        }
        w.flush_buf()?;
        Ok(w)
    }

    fn push(&mut self, v: &[f64]) {
        for x in v {
            self.buf.extend_from_slice(&(*x as f32).to_le_bytes());
        }
    }

    fn flush_buf(&mut self) -> Result<()> {
        self.out
            .write_all(&self.buf)
            .map_err(|e| Error::io(&self.data_path, e))?;
        self.buf.clear();
        Ok(())
    }

    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Append one frame; its shape must match the header.
    pub fn write(&mut self, f: &Frame) -> Result<()> {
        let h = &self.header;
        let shape_ok = f.poses.len() == h.bodies.len()
            && f.pressures.len() == h.contacts.len()
            && f.pressures
                .iter()
                .zip(&h.contacts)
                .all(|(p, c)| p.len() == c.springs)
            && f.lines.len() == h.lines.len()
            && f.channels.len() == h.channels.len();
        if !shape_ok {
            return Err(Error::numerical(
                "replay",
                format!("frame at t = {} s does not match the header's shape", f.t),
            ));
        }
        self.push(&[f.t]);
        for p in &f.poses {
            let t = p.translation.vector;
            let q = p.rotation.quaternion().coords; // x, y, z, w
            self.push(&[t.x, t.y, t.z, q.x, q.y, q.z, q.w]);
        }
        for p in &f.pressures {
            self.push(p);
        }
        for (a, b, force) in &f.lines {
            self.push(&[a.x, a.y, a.z, b.x, b.y, b.z, *force]);
        }
        self.push(&f.channels);
        self.flush_buf()?;
        self.header.frames += 1;
        Ok(())
    }

    /// Flush the data and write the header; returns the header path.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.out
            .flush()
            .map_err(|e| Error::io(&self.data_path, e))?;
        let name = self
            .header
            .data
            .strip_suffix(DATA_SUFFIX)
            .unwrap_or(&self.header.data)
            .to_string();
        let path = self.dir.join(format!("{name}{HEADER_SUFFIX}"));
        let text = toml::to_string(&self.header)
            .map_err(|e| Error::numerical("replay header", e.to_string()))?;
        let text = format!(
            "# tkr replay (docs/viewer.md): poses and contact pressures of one run.\n\
             # Data: {} (little-endian f32).\n{text}",
            self.header.data
        );
        super::write_atomic(&path, text.as_bytes())?;
        Ok(path)
    }
}
