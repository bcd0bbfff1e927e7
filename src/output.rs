//! Output channels: what a run records (name, unit, description), the one
//! list that the CSV header, the FMU's variables and modelDescription.xml,
//! the viewer and the Lua hooks' `ch` table all take, so they never
//! disagree.
//!
//! - [`Registry`]: each channel with its kind and the extractor that reads
//!   its value from an engine's sample; an engine's channels are one
//!   registry (`testframe::channels`, `rig::squat`), so adding a channel is
//!   adding one entry.
//! - [`ChannelSet`]: ordered channels with unique names, looked up by name
//!   with a "did you mean" hint (closest by Levenshtein edit distance).
//! - [`CsvSink`]: streaming CSV, header `name [unit]`, each row flushed as it
//!   is written so that a failed run keeps its rows; rejects non-finite
//!   values (naming the channel and the time).
//! - [`Recording`]: samples in memory (plots, summaries).
//! - [`markdown_table`]: a Markdown table (study summaries, channel docs).

use std::collections::HashMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// What a channel's values are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A physical quantity.
    Real,
    /// A count (springs engaged), a whole number.
    Integer,
}

type Extract<'a, T> = Box<dyn Fn(&T) -> f64 + Send + Sync + 'a>;

/// One channel of a [`Registry`]: what it is and how to read it.
pub struct Entry<'a, T> {
    pub name: String,
    pub unit: &'static str,
    pub description: String,
    pub kind: Kind,
    extract: Extract<'a, T>,
}

/// An engine's channels in row order, each read from a sample `T` (its
/// extractors may borrow data that lives `'a`: a report's trial).
pub struct Registry<'a, T> {
    entries: Vec<Entry<'a, T>>,
}

impl<T> Default for Registry<'_, T> {
    fn default() -> Self {
        Registry {
            entries: Vec::new(),
        }
    }
}

impl<'a, T> Registry<'a, T> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Add a channel of `kind`.
    pub fn add(
        &mut self,
        name: impl Into<String>,
        unit: &'static str,
        description: impl Into<String>,
        kind: Kind,
        extract: impl Fn(&T) -> f64 + Send + Sync + 'a,
    ) {
        self.entries.push(Entry {
            name: name.into(),
            unit,
            description: description.into(),
            kind,
            extract: Box::new(extract),
        });
    }

    /// Add a physical quantity.
    pub fn real(
        &mut self,
        name: impl Into<String>,
        unit: &'static str,
        description: impl Into<String>,
        extract: impl Fn(&T) -> f64 + Send + Sync + 'a,
    ) {
        self.add(name, unit, description, Kind::Real, extract);
    }

    pub fn entries(&self) -> &[Entry<'a, T>] {
        &self.entries
    }

    /// Name, unit, description and kind of each channel, in row order.
    pub fn defs(&self) -> Vec<Channel> {
        self.entries
            .iter()
            .map(|c| Channel {
                name: c.name.clone(),
                unit: c.unit.to_string(),
                description: c.description.clone(),
                kind: c.kind,
            })
            .collect()
    }

    /// The channels as a [`ChannelSet`] (a CSV header, FMU outputs).
    pub fn set(&self) -> Result<ChannelSet> {
        ChannelSet::of(&self.defs())
    }

    /// The row of a sample: each channel's value, in order.
    pub fn row(&self, x: &T) -> Vec<f64> {
        self.entries.iter().map(|c| (c.extract)(x)).collect()
    }
}

/// One recorded quantity.
#[derive(Clone, Debug, PartialEq)]
pub struct Channel {
    /// Unique identifier, e.g. `ap_force`, `engaged_springs_medial`.
    pub name: String,
    /// SI unit, `1` for dimensionless counts.
    pub unit: String,
    pub description: String,
    /// A physical quantity or a count (an FMU Integer output).
    pub kind: Kind,
}

/// Index of a channel in its [`ChannelSet`] (and column of a row).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ChannelId(pub usize);

/// Ordered channels with unique names. By convention the first channel is
/// the time (the CSV writer names it in its error messages).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChannelSet {
    channels: Vec<Channel>,
    index: HashMap<String, usize>,
}

impl ChannelSet {
    pub fn new() -> Self {
        Self::default()
    }

    /// Register a channel; its id is its column. Errors on an empty name, a
    /// name with whitespace, `,`, `"`, `[` or `]` (it must survive a CSV
    /// header `name [unit]`), or a name already registered.
    pub fn add(&mut self, name: &str, unit: &str, description: &str) -> Result<ChannelId> {
        self.add_kind(name, unit, description, Kind::Real)
    }

    /// The set of `channels`, in order.
    pub fn of<'c>(channels: impl IntoIterator<Item = &'c Channel>) -> Result<ChannelSet> {
        let mut set = ChannelSet::new();
        for c in channels {
            set.add_kind(&c.name, &c.unit, &c.description, c.kind)?;
        }
        Ok(set)
    }

    /// [`ChannelSet::add`] of a channel of `kind`.
    pub fn add_kind(
        &mut self,
        name: &str,
        unit: &str,
        description: &str,
        kind: Kind,
    ) -> Result<ChannelId> {
        let bad = |c: char| c.is_whitespace() || matches!(c, ',' | '"' | '[' | ']');
        if name.is_empty() || name.chars().any(bad) {
            return Err(Error::parameter(
                "channels",
                "name",
                format!("`{name}`"),
                "a non-empty name without spaces, commas, quotes or brackets",
            ));
        }
        if unit
            .chars()
            .any(|c| matches!(c, ',' | '"' | '[' | ']' | '\n' | '\r'))
        {
            return Err(Error::parameter(
                "channels",
                format!("unit of `{name}`"),
                format!("`{unit}`"),
                "a unit without commas, quotes, brackets or line breaks",
            ));
        }
        if self.index.contains_key(name) {
            return Err(Error::parameter(
                "channels",
                "name",
                format!("`{name}`"),
                "a name not registered yet (channel names are unique)",
            ));
        }
        let id = self.channels.len();
        self.index.insert(name.to_string(), id);
        self.channels.push(Channel {
            name: name.to_string(),
            unit: unit.to_string(),
            description: description.to_string(),
            kind,
        });
        Ok(ChannelId(id))
    }

    /// The id of `name`; an unknown name gives an error with the closest
    /// registered name ("did you mean").
    pub fn id(&self, name: &str) -> Result<ChannelId> {
        if let Some(&i) = self.index.get(name) {
            return Ok(ChannelId(i));
        }
        let expected = match closest(name, self.channels.iter().map(|c| c.name.as_str())) {
            Some(s) => format!("a registered channel (did you mean '{s}'?)"),
            None => format!(
                "a registered channel (one of: {})",
                self.channels
                    .iter()
                    .map(|c| format!("`{}`", c.name))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        };
        Err(Error::parameter(
            "channels",
            "channel",
            format!("`{name}`"),
            expected,
        ))
    }

    /// The channel of `id` (None if out of range).
    pub fn get(&self, id: ChannelId) -> Option<&Channel> {
        self.channels.get(id.0)
    }

    /// The channel called `name` (with "did you mean" on unknown names).
    pub fn find(&self, name: &str) -> Result<&Channel> {
        self.id(name).map(|id| &self.channels[id.0])
    }

    pub fn len(&self) -> usize {
        self.channels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.channels.is_empty()
    }

    pub fn iter(&self) -> std::slice::Iter<'_, Channel> {
        self.channels.iter()
    }

    /// CSV column headers: `name [unit]`.
    pub fn header(&self) -> Vec<String> {
        self.channels
            .iter()
            .map(|c| format!("{} [{}]", c.name, c.unit))
            .collect()
    }

    /// The channel list as a Markdown table (name, unit, description).
    pub fn markdown(&self) -> String {
        let header = ["channel", "unit", "description"].map(String::from);
        let rows: Vec<Vec<String>> = self
            .channels
            .iter()
            .map(|c| {
                vec![
                    format!("`{}`", c.name),
                    c.unit.clone(),
                    c.description.clone(),
                ]
            })
            .collect();
        markdown_table(&header, &rows)
    }
}

impl<'a> IntoIterator for &'a ChannelSet {
    type Item = &'a Channel;
    type IntoIter = std::slice::Iter<'a, Channel>;
    fn into_iter(self) -> Self::IntoIter {
        self.channels.iter()
    }
}

/// The candidate closest to `name` by Levenshtein edit distance (ties: the
/// first) if it is a plausible typo (at most max(2, len / 3) edits);
/// otherwise the first candidate that `name` abbreviates (a prefix of at
/// least 3 characters).
pub fn closest<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> Option<&'a str> {
    let candidates: Vec<&'a str> = candidates.into_iter().collect();
    let limit = 2.max(name.chars().count() / 3);
    let best = candidates
        .iter()
        .map(|c| (edit_distance(name, c), *c))
        .min_by_key(|(d, _)| *d);
    match best {
        Some((d, c)) if d <= limit => Some(c),
        _ if name.chars().count() >= 3 => candidates.into_iter().find(|c| c.starts_with(name)),
        _ => None,
    }
}

/// "unknown `what` 'name' (did you mean 'x'?); expected one of ...".
pub fn unknown(context: &str, what: &str, name: &str, valid: &[&str]) -> crate::error::Error {
    let hint = did_you_mean(name, valid.iter().copied());
    crate::error::Error::parameter(
        context,
        what,
        format!("'{name}'"),
        format!("{}{hint}", one_of(valid)),
    )
}

/// The "did you mean" hint for `name` among `candidates`, in the one form
/// every message uses: " (did you mean 'x'?)", or "" when nothing is close.
pub fn did_you_mean<'a>(name: &str, candidates: impl IntoIterator<Item = &'a str>) -> String {
    closest(name, candidates)
        .map(|c| format!(" (did you mean '{c}'?)"))
        .unwrap_or_default()
}

/// "one of a, b, c", or "'a'" when there is only one, or "nothing" when
/// there is none: what an unknown name should have been.
pub fn one_of(valid: &[&str]) -> String {
    match valid {
        [] => "nothing (none is defined)".to_string(),
        [only] => format!("'{only}'"),
        _ => format!("one of {}", valid.join(", ")),
    }
}

/// A type or thing's name with its article, for messages: "an integer",
/// "a table"; "nil" stands alone.
pub fn with_article(word: &str) -> String {
    match word {
        "nil" => "nil".to_string(),
        w if w.starts_with(['a', 'e', 'i', 'o', 'u']) => format!("an {w}"),
        w => format!("a {w}"),
    }
}

/// A number for a message: rounded to 10 significant digits and written
/// shortest, so 29.999999999999996 (a degree value back from radians) reads
/// 30.
pub fn short(x: f64) -> String {
    if !x.is_finite() {
        return x.to_string();
    }
    format!("{x:.9e}").parse::<f64>().unwrap_or(x).to_string()
}

/// Levenshtein distance (insertions, deletions, substitutions) over chars.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    let mut cur = vec![0; b.len() + 1];
    for (i, ca) in a.chars().enumerate() {
        cur[0] = i + 1;
        for (j, &cb) in b.iter().enumerate() {
            let sub = prev[j] + usize::from(ca != cb);
            cur[j + 1] = sub.min(prev[j + 1] + 1).min(cur[j] + 1);
        }
        std::mem::swap(&mut prev, &mut cur);
    }
    prev[b.len()]
}

/// Format a sample so that it parses back to the same f64: plain decimal in
/// [1e-4, 1e7) (readable), shortest exponent form otherwise.
fn format_value(x: f64) -> String {
    let a = x.abs();
    if x == 0.0 || (1e-4..1e7).contains(&a) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Streaming CSV writer: header `name [unit]` per column, then one row per
/// sample, each flushed to the file as it is written (a failed or killed
/// run keeps the rows written so far).
pub struct CsvSink {
    path: PathBuf,
    writer: csv::Writer<File>,
    channels: Vec<(String, String)>,
    rows: usize,
}

impl CsvSink {
    /// Create (truncate) `path`, creating its directory, and write the header.
    pub fn create(path: &Path, set: &ChannelSet) -> Result<Self> {
        if set.is_empty() {
            return Err(Error::parameter(
                path.display().to_string(),
                "channels",
                "none",
                "at least one channel (the time first)",
            ));
        }
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        let mut sink = CsvSink {
            path: path.to_path_buf(),
            writer: csv::Writer::from_writer(file),
            channels: set
                .iter()
                .map(|c| (c.name.clone(), c.unit.clone()))
                .collect(),
            rows: 0,
        };
        let header = set.header();
        sink.writer
            .write_record(&header)
            .map_err(|e| sink.csv_error(e))?;
        sink.flush()?;
        Ok(sink)
    }

    /// Append one row (one value per channel, in order). A row of the wrong
    /// length or with a non-finite value is rejected (nothing written) with
    /// an error naming the channel and the time (first column).
    pub fn write_row(&mut self, row: &[f64]) -> Result<()> {
        if row.len() != self.channels.len() {
            return Err(Error::numerical(
                format!("output {}", self.path.display()),
                format!(
                    "row {} has {} values, expected one per channel ({})",
                    self.rows + 1,
                    row.len(),
                    self.channels.len()
                ),
            ));
        }
        if let Some(i) = row.iter().position(|x| !x.is_finite()) {
            let (time, unit) = &self.channels[0];
            return Err(Error::numerical(
                format!("output {}", self.path.display()),
                format!(
                    "channel `{}` is {} at {time} = {} {unit} (row {}); \
                     the run produced a non-finite result",
                    self.channels[i].0,
                    row[i],
                    row[0],
                    self.rows + 1
                ),
            ));
        }
        let cells: Vec<String> = row.iter().map(|&x| format_value(x)).collect();
        self.writer
            .write_record(&cells)
            .map_err(|e| self.csv_error(e))?;
        self.flush()?;
        self.rows += 1;
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flush and close; returns the file's path.
    pub fn finish(mut self) -> Result<PathBuf> {
        self.flush()?;
        Ok(self.path)
    }

    /// Write the csv buffer through to the file (csv's flush also flushes
    /// the file handle).
    fn flush(&mut self) -> Result<()> {
        self.writer.flush().map_err(|e| Error::io(&self.path, e))
    }

    fn csv_error(&self, e: csv::Error) -> Error {
        match e.into_kind() {
            csv::ErrorKind::Io(io) => Error::io(&self.path, io),
            other => Error::format(
                self.path.display().to_string(),
                format!("row {}", self.rows + 1),
                format!("{other:?}"),
            ),
        }
    }
}

/// Samples in memory: `rows[k][channel]`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recording {
    pub channels: ChannelSet,
    pub rows: Vec<Vec<f64>>,
}

impl Recording {
    pub fn new(channels: ChannelSet) -> Self {
        Recording {
            channels,
            rows: Vec::new(),
        }
    }

    /// Append a row; errors if its length is not the channel count.
    pub fn push(&mut self, row: Vec<f64>) -> Result<()> {
        if row.len() != self.channels.len() {
            return Err(Error::numerical(
                "recording",
                format!(
                    "row {} has {} values, expected one per channel ({})",
                    self.rows.len() + 1,
                    row.len(),
                    self.channels.len()
                ),
            ));
        }
        self.rows.push(row);
        Ok(())
    }

    /// All samples of channel `name` (with "did you mean" on unknown names).
    pub fn column(&self, name: &str) -> Result<Vec<f64>> {
        let ChannelId(i) = self.channels.id(name)?;
        Ok(self
            .rows
            .iter()
            .map(|r| r.get(i).copied().unwrap_or(f64::NAN))
            .collect())
    }

    /// Read a CSV written by [`CsvSink`] (headers `name [unit]`; the
    /// descriptions are not stored in the file and come back empty). Errors
    /// name the file and line.
    pub fn read_csv(path: &Path) -> Result<Recording> {
        let file = path.display().to_string();
        let fail = |e: csv::Error| {
            let location = e
                .position()
                .map_or_else(|| "header".to_string(), |p| format!("line {}", p.line()));
            let message = e.to_string();
            match e.into_kind() {
                csv::ErrorKind::Io(io) => Error::io(path, io),
                _ => Error::format(&file, location, message),
            }
        };
        let mut reader = csv::Reader::from_path(path).map_err(fail)?;
        let mut channels = ChannelSet::new();
        for h in reader.headers().map_err(fail)?.iter() {
            let (name, unit) = match h.split_once(" [") {
                Some((n, u)) => (n, u.trim_end_matches(']')),
                None => (h, ""),
            };
            channels
                .add(name, unit, "")
                .map_err(|e| Error::format(&file, "line 1", e.to_string()))?;
        }
        let mut rec = Recording::new(channels);
        for record in reader.records() {
            let record = record.map_err(fail)?;
            let line = record.position().map_or(0, |p| p.line());
            let row = record
                .iter()
                .map(|c| {
                    c.trim().parse::<f64>().map_err(|_| {
                        Error::format(
                            &file,
                            format!("line {line}"),
                            format!("`{c}` is not a number"),
                        )
                    })
                })
                .collect::<Result<Vec<f64>>>()?;
            rec.rows.push(row);
        }
        Ok(rec)
    }
}

/// A Markdown (GitHub) table with columns padded to equal width; `|` in
/// cells is escaped and line breaks become spaces. Rows shorter than the
/// header are padded with empty cells.
pub fn markdown_table(header: &[String], rows: &[Vec<String>]) -> String {
    let clean = |s: &str| s.replace('|', "\\|").replace(['\n', '\r'], " ");
    let ncol = rows.iter().map(Vec::len).fold(header.len(), usize::max);
    let cell = |r: &[String], j: usize| r.get(j).map(|s| clean(s)).unwrap_or_default();
    let head: Vec<String> = (0..ncol).map(|j| cell(header, j)).collect();
    let body: Vec<Vec<String>> = rows
        .iter()
        .map(|r| (0..ncol).map(|j| cell(r, j)).collect())
        .collect();
    let width: Vec<usize> = (0..ncol)
        .map(|j| {
            body.iter()
                .map(|r| r[j].chars().count())
                .fold(head[j].chars().count(), usize::max)
                .max(3)
        })
        .collect();
    let line = |cells: &[String]| {
        let mut s = String::from("|");
        for (c, w) in cells.iter().zip(&width) {
            let pad = w - c.chars().count();
            s.push(' ');
            s.push_str(c);
            s.push_str(&" ".repeat(pad));
            s.push_str(" |");
        }
        s.push('\n');
        s
    };
    let mut out = line(&head);
    out.push('|');
    for w in &width {
        out.push_str(&format!(" {} |", "-".repeat(*w)));
    }
    out.push('\n');
    for r in &body {
        out.push_str(&line(r));
    }
    out
}
