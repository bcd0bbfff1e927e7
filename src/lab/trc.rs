//! Motion-data files: `.trc` marker trajectories (Motion Analysis / OpenSim
//! text format), OpenSim `.mot` / `.sto` motion files, and CSV tables of
//! analog channels.
//!
//! `.trc` layout (tab separated; line numbers are 1-based):
//!
//! ```text
//! 1 PathFileType  4  (X/Y/Z)  <file name>
//! 2 DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
//! 3 <values of line 2>
//! 4 Frame#  Time  <marker 1>  <empty>  <empty>  <marker 2> ...
//! 5 <empty> <empty> X1  Y1  Z1  X2  Y2  Z2 ...
//! 6 (optional blank line), then one data row per frame
//! ```
//!
//! A missing marker is three empty fields (or `NaN`); it is read as `None`,
//! never as zero. A marker with only some coordinates present is an error,
//! and so is an infinite coordinate, a non-finite time or rate, and a
//! fractional count. In `.mot` files every value must be finite; in analog
//! CSV tables an empty cell (or `NaN`) is a missing sample and an infinite
//! one an error.
//! Coordinates are converted to metres on read (Units `mm`, `cm` or `m`) and
//! written back in the units asked for. Every error names the file, the line
//! and, for fields, the column (1-based, counting tab-separated fields).

use std::fmt::Write as _;
use std::path::Path;

use crate::error::{Error, Result};
use crate::math::Pt3;

/// Marker trajectories in metres, one row per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerData {
    /// Sample rate of the data, Hz (`DataRate`).
    pub rate: f64,
    /// Camera rate, Hz (`CameraRate`; written back unchanged).
    pub camera_rate: f64,
    /// Marker names in file order.
    pub names: Vec<String>,
    /// Frame numbers as in the file (`Frame#`).
    pub frames: Vec<u64>,
    /// Time of each frame, s.
    pub time: Vec<f64>,
    /// `positions[frame][marker]`, m; `None` where the marker is missing.
    pub positions: Vec<Vec<Option<Pt3>>>,
}

/// Factor from a `.trc` unit name to metres.
pub fn unit_scale(units: &str) -> Option<f64> {
    match units.trim() {
        "mm" => Some(1e-3),
        "cm" => Some(1e-2),
        "m" => Some(1.0),
        _ => None,
    }
}

impl MarkerData {
    pub fn num_frames(&self) -> usize {
        self.time.len()
    }

    pub fn num_markers(&self) -> usize {
        self.names.len()
    }

    /// Index of a marker by name.
    pub fn marker(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Index of a marker by name, or an error listing the known names.
    pub fn require_marker(&self, name: &str, context: &str) -> Result<usize> {
        self.marker(name).ok_or_else(|| {
            Error::parameter(
                context,
                "marker",
                name,
                format!("one of the markers in the file {:?}", self.names),
            )
        })
    }

    /// Trajectory of one marker as three coordinate series (m), NaN where
    /// missing: the form the filters work on.
    pub fn coordinate_series(&self, marker: usize) -> [Vec<f64>; 3] {
        let mut out = [Vec::new(), Vec::new(), Vec::new()];
        for row in &self.positions {
            for (k, s) in out.iter_mut().enumerate() {
                s.push(row[marker].map_or(f64::NAN, |p| p[k]));
            }
        }
        out
    }

    /// Replace a marker's trajectory from three coordinate series; a frame
    /// with any non-finite coordinate becomes missing.
    pub fn set_coordinate_series(&mut self, marker: usize, xyz: &[Vec<f64>; 3]) {
        for (f, row) in self.positions.iter_mut().enumerate() {
            let p = Pt3::new(xyz[0][f], xyz[1][f], xyz[2][f]);
            row[marker] = if p.coords.iter().all(|v| v.is_finite()) {
                Some(p)
            } else {
                None
            };
        }
    }

    /// Check the shapes (every row one entry per marker, time increasing).
    pub fn validate(&self, context: &str) -> Result<()> {
        if !(self.rate.is_finite() && self.rate > 0.0) {
            return Err(Error::parameter(
                context,
                "rate",
                self.rate,
                "a positive rate in Hz",
            ));
        }
        if self.frames.len() != self.time.len() || self.positions.len() != self.time.len() {
            return Err(Error::parameter(
                context,
                "frames",
                format!(
                    "{} frame numbers, {} times, {} rows",
                    self.frames.len(),
                    self.time.len(),
                    self.positions.len()
                ),
                "the same count of frame numbers, times and rows",
            ));
        }
        for (f, row) in self.positions.iter().enumerate() {
            if row.len() != self.names.len() {
                return Err(Error::parameter(
                    context,
                    format!("frame {f}"),
                    format!("{} markers", row.len()),
                    format!("{} markers, one per name", self.names.len()),
                ));
            }
        }
        Ok(())
    }
}

fn fmt_err(file: &str, line: usize, col: Option<usize>, msg: impl Into<String>) -> Error {
    let loc = match col {
        Some(c) => format!("line {line}, column {c}"),
        None => format!("line {line}"),
    };
    Error::format(file, loc, msg)
}

fn parse_num(file: &str, line: usize, col: usize, what: &str, s: &str) -> Result<f64> {
    s.trim().parse::<f64>().map_err(|_| {
        fmt_err(
            file,
            line,
            Some(col),
            format!("{what} `{}` is not a number", s.trim()),
        )
    })
}

/// Read a `.trc` file; coordinates in metres.
pub fn read_trc(path: &Path) -> Result<MarkerData> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_trc(&text, &path.display().to_string())
}

/// Parse `.trc` text; `file` names it in errors.
pub fn parse_trc(text: &str, file: &str) -> Result<MarkerData> {
    let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
    let header = parse_trc_header(&lines, file)?;
    let names = parse_marker_names(&lines, file, header.num_markers)?;
    let mut frames = Vec::new();
    let mut time = Vec::new();
    let mut positions = Vec::new();
    // Line 5 holds the X1 Y1 Z1 labels; data starts after it.
    line_at(&lines, 4, "coordinate labels (`X1 Y1 Z1 ...`)", file)?;
    for (i, line) in lines.iter().enumerate().skip(5) {
        if line.trim().is_empty() {
            continue;
        }
        let (fr, t, row) = parse_trc_row(file, i + 1, line, &names, header.scale, time.last())?;
        frames.push(fr);
        time.push(t);
        positions.push(row);
    }
    if time.is_empty() {
        return Err(fmt_err(file, lines.len().max(5), None, "no data rows"));
    }
    if header.num_frames as usize != time.len() {
        return Err(fmt_err(
            file,
            3,
            Some(header.num_frames_col),
            format!(
                "NumFrames is {} but the file has {} data rows",
                header.num_frames,
                time.len()
            ),
        ));
    }
    Ok(MarkerData {
        rate: header.rate,
        camera_rate: header.camera_rate,
        names,
        frames,
        time,
        positions,
    })
}

/// Line `i` (0-based) of a `.trc` file, or an error naming the `what` line
/// expected there.
fn line_at<'a>(lines: &[&'a str], i: usize, what: &str, file: &str) -> Result<&'a str> {
    lines.get(i).copied().ok_or_else(|| {
        fmt_err(
            file,
            i + 1,
            None,
            format!("file ends early; expected the {what} line"),
        )
    })
}

/// What lines 1 to 3 of a `.trc` file declare.
struct TrcHeader {
    /// `DataRate`, Hz.
    rate: f64,
    /// `CameraRate`, Hz (`DataRate` when absent).
    camera_rate: f64,
    /// `NumFrames` as read (a whole number).
    num_frames: f64,
    /// 1-based column of the `NumFrames` value on line 3.
    num_frames_col: usize,
    num_markers: usize,
    /// Factor from the file's `Units` to metres.
    scale: f64,
}

/// Header keys (line 2) and their values (line 3), split by tab.
struct HeaderFields<'a> {
    file: &'a str,
    keys: Vec<&'a str>,
    vals: Vec<&'a str>,
}

impl HeaderFields<'_> {
    /// 0-based column of header key `name`.
    fn key_col(&self, name: &str) -> Result<usize> {
        self.keys.iter().position(|k| *k == name).ok_or_else(|| {
            fmt_err(
                self.file,
                2,
                None,
                format!("header key `{name}` missing; found {:?}", self.keys),
            )
        })
    }

    /// 1-based column and text of the value of key `name`; empty is an error.
    fn val(&self, name: &str) -> Result<(usize, &str)> {
        let c = self.key_col(name)?;
        let v = self.vals.get(c).copied().unwrap_or("");
        if v.is_empty() {
            return Err(fmt_err(
                self.file,
                3,
                Some(c + 1),
                format!("no value for header key `{name}`"),
            ));
        }
        Ok((c + 1, v))
    }

    /// Value of key `name` as a finite, positive rate in Hz.
    fn rate(&self, name: &str) -> Result<f64> {
        let (c, v) = self.val(name)?;
        let r = parse_num(self.file, 3, c, name, v)?;
        if !(r.is_finite() && r > 0.0) {
            return Err(fmt_err(
                self.file,
                3,
                Some(c),
                format!("{name} {r} must be positive (Hz)"),
            ));
        }
        Ok(r)
    }
}

/// Check line 1 and read the header keys and values of lines 2 and 3.
fn parse_trc_header(lines: &[&str], file: &str) -> Result<TrcHeader> {
    let l1 = line_at(lines, 0, "`PathFileType`", file)?;
    if !l1.trim_start().starts_with("PathFileType") {
        return Err(fmt_err(
            file,
            1,
            None,
            format!(
                "expected a .trc header starting with `PathFileType`, found `{}`",
                l1.chars().take(40).collect::<String>()
            ),
        ));
    }
    let h = HeaderFields {
        file,
        keys: line_at(lines, 1, "header keys (`DataRate ...`)", file)?
            .split('\t')
            .map(str::trim)
            .collect(),
        vals: line_at(lines, 2, "header values", file)?
            .split('\t')
            .map(str::trim)
            .collect(),
    };
    let rate = h.rate("DataRate")?;
    let camera_rate = match h.key_col("CameraRate") {
        Ok(_) => h.rate("CameraRate")?,
        Err(_) => rate,
    };
    let (num_frames_col, v) = h.val("NumFrames")?;
    let num_frames = parse_num(file, 3, num_frames_col, "NumFrames", v)?;
    if !(num_frames.fract() == 0.0 && num_frames >= 0.0) {
        return Err(fmt_err(
            file,
            3,
            Some(num_frames_col),
            format!("NumFrames {num_frames} is not a count"),
        ));
    }
    let (c, v) = h.val("NumMarkers")?;
    let num_markers = parse_num(file, 3, c, "NumMarkers", v)?;
    let (cu, units) = h.val("Units")?;
    let scale = unit_scale(units).ok_or_else(|| {
        fmt_err(
            file,
            3,
            Some(cu),
            format!("Units `{units}` unknown; expected `mm`, `cm` or `m`"),
        )
    })?;
    if num_markers.fract() != 0.0 || num_markers < 0.0 {
        return Err(fmt_err(
            file,
            3,
            Some(c),
            format!("NumMarkers {num_markers} is not a count"),
        ));
    }
    Ok(TrcHeader {
        rate,
        camera_rate,
        num_frames,
        num_frames_col,
        num_markers: num_markers as usize,
        scale,
    })
}

/// Marker names of line 4, checked against `NumMarkers` and for repeats.
fn parse_marker_names(lines: &[&str], file: &str, num_markers: usize) -> Result<Vec<String>> {
    // Line 4: Frame#, Time, then each name followed by two empty fields.
    let l4: Vec<&str> = line_at(lines, 3, "marker names (`Frame#  Time ...`)", file)?
        .split('\t')
        .collect();
    if l4.len() < 2 || l4[0].trim() != "Frame#" || l4[1].trim() != "Time" {
        return Err(fmt_err(
            file,
            4,
            None,
            "expected `Frame#` and `Time` as the first two fields of the marker-name line",
        ));
    }
    let names: Vec<String> = l4[2..]
        .iter()
        .map(|s| s.trim())
        .filter(|s| !s.is_empty())
        .map(str::to_string)
        .collect();
    if names.len() != num_markers {
        return Err(fmt_err(
            file,
            4,
            None,
            format!(
                "{} marker names but NumMarkers (line 3) is {num_markers}",
                names.len()
            ),
        ));
    }
    for (k, n) in names.iter().enumerate() {
        if names[..k].contains(n) {
            return Err(fmt_err(
                file,
                4,
                None,
                format!("marker name `{n}` appears twice"),
            ));
        }
    }
    Ok(names)
}

/// One data row (line `ln`): frame number, time (after `prev`, if any) and
/// each marker's position in metres.
fn parse_trc_row(
    file: &str,
    ln: usize,
    line: &str,
    names: &[String],
    scale: f64,
    prev: Option<&f64>,
) -> Result<(u64, f64, Vec<Option<Pt3>>)> {
    let num_markers = names.len();
    let ncol = 2 + 3 * num_markers;
    let fields: Vec<&str> = line.split('\t').collect();
    // Writers often leave trailing tabs; only non-empty extra fields count.
    let used = fields
        .iter()
        .rposition(|f| !f.trim().is_empty())
        .map_or(0, |p| p + 1);
    if used > ncol {
        return Err(fmt_err(
            file,
            ln,
            Some(used),
            format!(
                "{used} fields but the header declares {num_markers} markers ({ncol} fields: frame, time, X/Y/Z per marker)"
            ),
        ));
    }
    if fields.len() < ncol {
        return Err(fmt_err(
            file,
            ln,
            None,
            format!(
                "{} fields but the header declares {num_markers} markers ({ncol} fields: frame, time, X/Y/Z per marker); a missing marker must keep its three (empty) fields",
                fields.len()
            ),
        ));
    }
    let fr = parse_num(file, ln, 1, "frame number", fields[0])?;
    if fr.fract() != 0.0 || fr < 0.0 {
        return Err(fmt_err(
            file,
            ln,
            Some(1),
            format!(
                "frame number `{}` is not a non-negative integer",
                fields[0].trim()
            ),
        ));
    }
    let t = parse_num(file, ln, 2, "time", fields[1])?;
    if !t.is_finite() {
        return Err(fmt_err(
            file,
            ln,
            Some(2),
            format!("time {t} s is not a finite number"),
        ));
    }
    if let Some(&prev) = prev {
        if t <= prev {
            return Err(fmt_err(
                file,
                ln,
                Some(2),
                format!("time {t} s does not increase (previous row {prev} s)"),
            ));
        }
    }
    let mut row = Vec::with_capacity(num_markers);
    for (m, name) in names.iter().enumerate() {
        row.push(parse_marker(file, ln, &fields, m, name, scale)?);
    }
    Ok((fr as u64, t, row))
}

/// Position of marker `m` (named `name`) in a data row's `fields`, metres;
/// `None` when all three coordinates are missing.
fn parse_marker(
    file: &str,
    ln: usize,
    fields: &[&str],
    m: usize,
    name: &str,
    scale: f64,
) -> Result<Option<Pt3>> {
    let mut xyz = [0.0; 3];
    let mut present = 0;
    for k in 0..3 {
        let col = 3 + 3 * m + k;
        let s = fields[col - 1].trim();
        if s.is_empty() {
            xyz[k] = f64::NAN;
            continue;
        }
        let v = parse_num(
            file,
            ln,
            col,
            &format!("{} {}", name, ["X", "Y", "Z"][k]),
            s,
        )?;
        if v.is_infinite() {
            return Err(fmt_err(
                file,
                ln,
                Some(col),
                format!(
                    "{} {} `{s}` is infinite; expected a number, or an empty field or \
                     NaN for a missing marker",
                    name,
                    ["X", "Y", "Z"][k]
                ),
            ));
        }
        xyz[k] = v;
        if v.is_finite() {
            present += 1;
        }
    }
    match present {
        3 => Ok(Some(Pt3::new(xyz[0], xyz[1], xyz[2]) * scale)),
        0 => Ok(None),
        _ => Err(fmt_err(
            file,
            ln,
            Some(3 + 3 * m),
            format!(
                "marker `{}` has only {present} of its 3 coordinates; expected all three or none (missing)",
                name
            ),
        )),
    }
}

/// `.trc` text of `data`, coordinates written in `units` (`mm`, `cm`, `m`).
pub fn format_trc(data: &MarkerData, file_name: &str, units: &str) -> Result<String> {
    data.validate(file_name)?;
    let scale = unit_scale(units)
        .ok_or_else(|| Error::parameter(file_name, "units", units, "`mm`, `cm` or `m`"))?;
    let n = data.num_frames();
    let m = data.num_markers();
    let mut s = String::new();
    let _ = writeln!(s, "PathFileType\t4\t(X/Y/Z)\t{file_name}");
    s.push_str("DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames\n");
    let first = data.frames.first().copied().unwrap_or(1);
    let _ = writeln!(
        s,
        "{}\t{}\t{n}\t{m}\t{units}\t{}\t{first}\t{n}",
        data.rate, data.camera_rate, data.rate
    );
    s.push_str("Frame#\tTime");
    for name in &data.names {
        let _ = write!(s, "\t{name}\t\t");
    }
    s.push_str("\n\t");
    for k in 1..=m {
        let _ = write!(s, "\tX{k}\tY{k}\tZ{k}");
    }
    s.push_str("\n\n");
    for f in 0..n {
        let _ = write!(s, "{}\t{}", data.frames[f], data.time[f]);
        for p in &data.positions[f] {
            match p {
                // Shortest round-trip representation: reading back gives the same bits
                // up to the unit conversion.
                Some(p) => {
                    let _ = write!(s, "\t{}\t{}\t{}", p.x / scale, p.y / scale, p.z / scale);
                }
                None => s.push_str("\t\t\t"),
            }
        }
        s.push('\n');
    }
    Ok(s)
}

/// Write a `.trc` file, coordinates in `units`.
pub fn write_trc(path: &Path, data: &MarkerData, units: &str) -> Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let text = format_trc(data, &name, units)?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// A table of time series for an OpenSim `.mot` / `.sto` file: the first
/// column is time in s.
#[derive(Clone, Debug, PartialEq)]
pub struct MotionTable {
    /// Name written on the first header line.
    pub name: String,
    /// Column labels, `time` first.
    pub labels: Vec<String>,
    /// Rows, one value per label.
    pub rows: Vec<Vec<f64>>,
    /// Whether angles in the table are in degrees (`inDegrees=yes`).
    pub in_degrees: bool,
}

/// OpenSim motion-file text (version 1 header, tab separated).
pub fn format_mot(table: &MotionTable) -> Result<String> {
    let ctx = format!("motion table `{}`", table.name);
    if table.labels.first().map(String::as_str) != Some("time") {
        return Err(Error::parameter(
            &ctx,
            "labels[0]",
            table.labels.first().cloned().unwrap_or_default(),
            "`time` as the first column",
        ));
    }
    for (r, row) in table.rows.iter().enumerate() {
        if row.len() != table.labels.len() {
            return Err(Error::parameter(
                &ctx,
                format!("row {r}"),
                format!("{} values", row.len()),
                format!("{} values, one per label", table.labels.len()),
            ));
        }
    }
    let mut s = String::new();
    let _ = writeln!(s, "{}", table.name);
    s.push_str("version=1\n");
    let _ = writeln!(s, "nRows={}", table.rows.len());
    let _ = writeln!(s, "nColumns={}", table.labels.len());
    let _ = writeln!(
        s,
        "inDegrees={}",
        if table.in_degrees { "yes" } else { "no" }
    );
    s.push_str("endheader\n");
    s.push_str(&table.labels.join("\t"));
    s.push('\n');
    for row in &table.rows {
        let cells: Vec<String> = row.iter().map(|v| format!("{v}")).collect();
        s.push_str(&cells.join("\t"));
        s.push('\n');
    }
    Ok(s)
}

/// Write an OpenSim `.mot` / `.sto` file.
pub fn write_mot(path: &Path, table: &MotionTable) -> Result<()> {
    let text = format_mot(table)?;
    std::fs::write(path, text).map_err(|e| Error::io(path, e))
}

/// Parse OpenSim motion-file text (header up to `endheader`, then labels and
/// rows; whitespace separated). `nRows` / `nColumns` are checked when given.
pub fn parse_mot(text: &str, file: &str) -> Result<MotionTable> {
    let lines: Vec<&str> = text.lines().map(|l| l.trim_end_matches('\r')).collect();
    let end = lines
        .iter()
        .position(|l| l.trim() == "endheader")
        .ok_or_else(|| fmt_err(file, lines.len().max(1), None, "no `endheader` line"))?;
    let name = lines.first().map_or("", |l| l.trim()).to_string();
    let mut n_rows = None;
    let mut n_cols = None;
    let mut in_degrees = false;
    for (i, l) in lines[..end].iter().enumerate() {
        if let Some((k, v)) = l.split_once('=') {
            let (k, v) = (k.trim(), v.trim());
            match k {
                "nRows" | "datarows" => n_rows = Some(parse_count(file, i + 1, k, v)?),
                "nColumns" | "datacolumns" => n_cols = Some(parse_count(file, i + 1, k, v)?),
                "inDegrees" => in_degrees = v == "yes",
                _ => {}
            }
        }
    }
    let label_line = end + 1;
    let labels: Vec<String> = lines
        .get(label_line)
        .ok_or_else(|| fmt_err(file, label_line + 1, None, "no column-label line"))?
        .split_whitespace()
        .map(str::to_string)
        .collect();
    if let Some(c) = n_cols {
        if c != labels.len() {
            return Err(fmt_err(
                file,
                label_line + 1,
                None,
                format!("{} labels but nColumns is {c}", labels.len()),
            ));
        }
    }
    let mut rows = Vec::new();
    for (i, l) in lines.iter().enumerate().skip(label_line + 1) {
        if l.trim().is_empty() {
            continue;
        }
        let mut row = Vec::with_capacity(labels.len());
        for (c, f) in l.split_whitespace().enumerate() {
            let v = parse_num(file, i + 1, c + 1, "value", f)?;
            if !v.is_finite() {
                return Err(fmt_err(
                    file,
                    i + 1,
                    Some(c + 1),
                    format!("value `{f}` is not a finite number"),
                ));
            }
            row.push(v);
        }
        if row.len() != labels.len() {
            return Err(fmt_err(
                file,
                i + 1,
                None,
                format!("{} values but {} column labels", row.len(), labels.len()),
            ));
        }
        rows.push(row);
    }
    if let Some(r) = n_rows {
        if r != rows.len() {
            return Err(fmt_err(
                file,
                1,
                None,
                format!("nRows is {r} but the file has {} rows", rows.len()),
            ));
        }
    }
    Ok(MotionTable {
        name,
        labels,
        rows,
        in_degrees,
    })
}

/// A header count (`nRows=12`): a non-negative integer.
fn parse_count(file: &str, line: usize, key: &str, s: &str) -> Result<usize> {
    let v = parse_num(file, line, 1, key, s)?;
    if v.fract() == 0.0 && (0.0..=u32::MAX as f64).contains(&v) {
        Ok(v as usize)
    } else {
        Err(fmt_err(
            file,
            line,
            Some(1),
            format!("{key} `{}` is not a count", s.trim()),
        ))
    }
}

/// Read an OpenSim `.mot` / `.sto` file.
pub fn read_mot(path: &Path) -> Result<MotionTable> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_mot(&text, &path.display().to_string())
}

/// Analog channels read from a CSV: one header row of names (optionally with
/// a unit in brackets, `force [N]`), then numeric rows.
#[derive(Clone, Debug, PartialEq)]
pub struct AnalogData {
    /// Channel names without the unit.
    pub names: Vec<String>,
    /// Unit of each channel as written in the header (`None` if absent).
    pub units: Vec<Option<String>>,
    /// `columns[channel][row]`; an empty (or `NaN`) cell is NaN (missing),
    /// never zero; every other value is finite.
    pub columns: Vec<Vec<f64>>,
}

impl AnalogData {
    /// Column index of a channel by name (without the unit).
    pub fn channel(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    pub fn num_rows(&self) -> usize {
        self.columns.first().map_or(0, Vec::len)
    }
}

/// Split `name [unit]` into its name and unit.
pub fn split_unit(header: &str) -> (String, Option<String>) {
    let h = header.trim();
    if let (Some(a), true) = (h.rfind('['), h.ends_with(']')) {
        let name = h[..a].trim().to_string();
        let unit = h[a + 1..h.len() - 1].trim().to_string();
        return (name, Some(unit));
    }
    (h.to_string(), None)
}

/// Read a CSV of analog channels (comma separated, header row first).
pub fn read_analog_csv(path: &Path) -> Result<AnalogData> {
    let file = path.display().to_string();
    let reader = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    parse_analog_csv(reader, &file)
}

/// Parse CSV analog channels from a reader; `file` names it in errors.
pub fn parse_analog_csv(reader: impl std::io::Read, file: &str) -> Result<AnalogData> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(true)
        .trim(csv::Trim::All)
        .from_reader(reader);
    let csv_err = |e: csv::Error| {
        let line = e.position().map_or(0, |p| p.line() as usize);
        fmt_err(file, line, None, e.to_string())
    };
    let headers = rdr.headers().map_err(csv_err)?.clone();
    if headers.is_empty() {
        return Err(fmt_err(file, 1, None, "no header row"));
    }
    let (names, units): (Vec<String>, Vec<Option<String>>) = headers.iter().map(split_unit).unzip();
    for (c, n) in names.iter().enumerate() {
        if n.is_empty() {
            return Err(fmt_err(file, 1, Some(c + 1), "empty column name"));
        }
    }
    let mut columns = vec![Vec::new(); names.len()];
    for rec in rdr.records() {
        let rec = rec.map_err(csv_err)?;
        let line = rec.position().map_or(0, |p| p.line() as usize);
        for (c, cell) in rec.iter().enumerate() {
            let v = if cell.is_empty() {
                f64::NAN
            } else {
                parse_num(file, line, c + 1, &format!("`{}`", names[c]), cell)?
            };
            if v.is_infinite() {
                return Err(fmt_err(
                    file,
                    line,
                    Some(c + 1),
                    format!(
                        "`{}` value `{cell}` is infinite; expected a number, or an empty cell \
                         for a missing sample",
                        names[c]
                    ),
                ));
            }
            columns[c].push(v);
        }
    }
    Ok(AnalogData {
        names,
        units,
        columns,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn split_unit_forms() {
        assert_eq!(split_unit("time [s]"), ("time".into(), Some("s".into())));
        assert_eq!(split_unit("dvrt1"), ("dvrt1".into(), None));
    }
}
