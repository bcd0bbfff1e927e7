//! Shared pieces of the fuzz tests (tests/fuzz_*.rs): a hang detector, the
//! checks every reader's answer must pass, and structure-aware mutations of
//! text and TOML inputs driven by proptest-chosen integers (so proptest can
//! shrink a failing case to a few small numbers).

#![allow(dead_code)]

use std::sync::mpsc;
use std::time::Duration;

/// The proptest configuration of every fuzz test: `cases` cases (times
/// `TKR_FUZZ_SCALE` when set, for a deeper search), no failure files, and a
/// fixed seed (25, or `TKR_FUZZ_SEED`) so a run is reproducible and CI sees
/// the same inputs every time.
pub fn config(cases: u32) -> proptest::test_runner::Config {
    let env = |k: &str| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.trim().parse::<u64>().ok())
    };
    let scale = env("TKR_FUZZ_SCALE").unwrap_or(1).max(1) as u32;
    proptest::test_runner::Config {
        cases: cases.saturating_mul(scale),
        failure_persistence: None,
        rng_seed: proptest::test_runner::RngSeed::Fixed(env("TKR_FUZZ_SEED").unwrap_or(25)),
        ..proptest::test_runner::Config::default()
    }
}

/// The case count a test runs for a stated `config.cases` (see [`config`]).
pub fn scaled(cases: u32) -> usize {
    config(cases).cases as usize
}

/// Longest a single reader call may take before the case counts as a hang.
/// Generous (the slowest readers compile an implant model, well under a
/// second): this detects endless loops, it does not time anything.
pub const HANG_LIMIT: Duration = Duration::from_secs(60);

/// Run `f` on its own thread and return its result; a panic inside is
/// re-raised here with its message, and a call still running after
/// [`HANG_LIMIT`] fails the case as a hang (naming `label`).
pub fn within<T: Send + 'static>(label: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::Builder::new()
        .stack_size(16 << 20)
        .spawn(move || {
            let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
            let _ = tx.send(r);
        })
        .expect("spawn the reader thread");
    match rx.recv_timeout(HANG_LIMIT) {
        Ok(Ok(v)) => v,
        Ok(Err(p)) => {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "(non-string panic)".into());
            panic!("{label}: reader panicked: {msg}")
        }
        Err(_) => panic!("{label}: reader still running after {HANG_LIMIT:?} (hang)"),
    }
}

/// Tokens of `text` (a Debug rendering) outside double-quoted strings that
/// are non-finite floats: `NaN`, `inf`, `-inf`. Empty when every number
/// is finite.
pub fn non_finite_tokens(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut in_str = false;
    let mut escaped = false;
    let mut word = String::new();
    let flush = |word: &mut String, out: &mut Vec<String>| {
        if word == "NaN" || word == "inf" {
            out.push(word.clone());
        }
        word.clear();
    };
    for c in text.chars() {
        if in_str {
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_str = false;
            }
            continue;
        }
        if c == '"' {
            flush(&mut word, &mut out);
            in_str = true;
        } else if c.is_ascii_alphanumeric() || c == '_' {
            word.push(c);
        } else {
            flush(&mut word, &mut out);
        }
    }
    flush(&mut word, &mut out);
    out
}

/// Panic unless the Debug text of a reader's result holds finite numbers only.
pub fn assert_all_finite(label: &str, debug: &str) {
    let bad = non_finite_tokens(debug);
    assert!(
        bad.is_empty(),
        "{label}: result holds {} non-finite numbers ({:?}...): {}",
        bad.len(),
        &bad[..bad.len().min(3)],
        &debug[..debug.len().min(2000)]
    );
}

/// Panic unless `message` names `file` and one of the `locations` words
/// (e.g. "line ", "byte ", "facet ").
pub fn assert_names(label: &str, message: &str, file: &str, locations: &[&str]) {
    assert!(
        message.contains(file),
        "{label}: error does not name the file `{file}`: {message}"
    );
    assert!(
        locations.is_empty() || locations.iter().any(|l| message.contains(l)),
        "{label}: error names none of {locations:?}: {message}"
    );
    assert!(
        !message.trim().is_empty() && !message.contains("panicked"),
        "{label}: unclear error: {message}"
    );
}

/// A small deterministic generator (SplitMix64) seeded by proptest values,
/// so one `u64` drives the choices inside a mutation.
pub struct Pick(u64);

impl Pick {
    pub fn new(seed: u64) -> Pick {
        Pick(seed)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// A value in `0..n` (0 when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next() % n as u64) as usize
        }
    }
    pub fn choose<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len())]
    }
}

/// Replacement texts for a number: the non-finite ones, extremes, signs,
/// zero, fractions where a count is expected, and non-numbers.
pub const BAD_NUMBERS: &[&str] = &[
    "NaN",
    "nan",
    "inf",
    "-inf",
    "Infinity",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "0",
    "-0",
    "-1",
    "-0.5",
    "0.5",
    "1.5",
    "4294967296",
    "18446744073709551616",
    "-9223372036854775809",
    "1e30",
    "-1e30",
    "",
    "x",
    "1,5",
    "0x10",
    "+",
    "1e",
    "--1",
];

/// Replacement TOML values: the same spirit in TOML's own syntax.
pub const BAD_TOML_VALUES: &[&str] = &[
    "nan",
    "-nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "1e-320",
    "0",
    "-0.0",
    "-1",
    "-1.0",
    "0.5",
    "1.5",
    "9223372036854775807",
    "-9223372036854775808",
    "1e30",
    "-1e30",
    "\"\"",
    "\"x\"",
    "\"../no/such/file.stl\"",
    "true",
    "[]",
    "[1.0]",
    "[nan, nan, nan]",
    "[1e308, 1e308, 1e308]",
    "[0.0, 0.0, 0.0]",
    "{}",
    "1979-05-27",
    "[[1.0]]",
    "[\"a\", \"b\"]",
];

/// Is `tok` a number as the text formats write them?
pub fn is_number(tok: &str) -> bool {
    !tok.is_empty() && tok.parse::<f64>().is_ok()
}

/// Split `text` into maximal runs of characters that belong to a number
/// token (digits, sign, point, exponent) and the rest; returns byte ranges
/// of the number-like tokens.
pub fn number_spans(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut spans = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let c = b[i];
        let starts = c.is_ascii_digit()
            || ((c == b'-' || c == b'+' || c == b'.')
                && i + 1 < b.len()
                && (b[i + 1].is_ascii_digit() || b[i + 1] == b'.'));
        let word_before = i > 0 && (b[i - 1].is_ascii_alphabetic() || b[i - 1] == b'_');
        if starts && !word_before {
            let s = i;
            i += 1;
            while i < b.len()
                && (b[i].is_ascii_digit()
                    || b[i] == b'.'
                    || b[i] == b'e'
                    || b[i] == b'E'
                    || ((b[i] == b'-' || b[i] == b'+') && (b[i - 1] == b'e' || b[i - 1] == b'E')))
            {
                i += 1;
            }
            spans.push((s, i));
        } else {
            i += 1;
        }
    }
    spans
}

/// One text mutation chosen by `op`, parameterised by `p`: replace a number
/// by a bad one, delete / duplicate / swap lines, truncate, flip a byte,
/// insert a separator or a carriage return, delete a character. `sep` is the
/// field separator of the format (tab, comma, space).
pub fn mutate_text(text: &str, op: u8, p: &mut Pick, sep: char) -> String {
    let lines: Vec<&str> = text.split_inclusive('\n').collect();
    match op % 10 {
        0 | 1 => {
            let spans = number_spans(text);
            if spans.is_empty() {
                return text.to_string();
            }
            let (s, e) = *p.choose(&spans);
            format!("{}{}{}", &text[..s], p.choose(BAD_NUMBERS), &text[e..])
        }
        2 => {
            // Delete a line.
            let k = p.below(lines.len());
            lines
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != k)
                .map(|(_, l)| *l)
                .collect()
        }
        3 => {
            // Duplicate a line.
            let k = p.below(lines.len());
            let mut out = String::new();
            for (i, l) in lines.iter().enumerate() {
                out.push_str(l);
                if i == k {
                    if !l.ends_with('\n') {
                        out.push('\n');
                    }
                    out.push_str(l);
                }
            }
            out
        }
        4 => {
            // Swap two lines.
            let mut v: Vec<String> = lines
                .iter()
                .map(|l| l.trim_end_matches('\n').to_string())
                .collect();
            if v.len() > 1 {
                let (a, b) = (p.below(v.len()), p.below(v.len()));
                v.swap(a, b);
            }
            v.join("\n") + "\n"
        }
        5 => {
            // Truncate at a character boundary.
            let mut k = p.below(text.len() + 1);
            while !text.is_char_boundary(k) {
                k -= 1;
            }
            text[..k].to_string()
        }
        6 => {
            // Flip bits of one byte (the result read lossily, as files are).
            let mut b = text.as_bytes().to_vec();
            if !b.is_empty() {
                let k = p.below(b.len());
                b[k] ^= 1 << p.below(8);
            }
            String::from_utf8_lossy(&b).into_owned()
        }
        7 => {
            // Insert a field separator (shifts the columns of one row).
            let mut k = p.below(text.len() + 1);
            while !text.is_char_boundary(k) {
                k -= 1;
            }
            format!("{}{sep}{}", &text[..k], &text[k..])
        }
        8 => {
            // Delete one field separator.
            let seps: Vec<usize> = text.match_indices(sep).map(|(i, _)| i).collect();
            if seps.is_empty() {
                return text.to_string();
            }
            let k = *p.choose(&seps);
            format!("{}{}", &text[..k], &text[k + sep.len_utf8()..])
        }
        _ => {
            // Carriage returns, blank lines or a stray quote.
            let mut k = p.below(text.len() + 1);
            while !text.is_char_boundary(k) {
                k -= 1;
            }
            let ins = *p.choose(&["\r", "\n", "\r\n", "\"", "#", "\u{feff}", "\0"]);
            format!("{}{ins}{}", &text[..k], &text[k..])
        }
    }
}

/// Paths to every value in a TOML table (keys and array indices).
#[derive(Clone, Debug)]
pub enum Step {
    Key(String),
    Index(usize),
}

pub fn value_paths(v: &toml::Value, prefix: &mut Vec<Step>, out: &mut Vec<Vec<Step>>) {
    match v {
        toml::Value::Table(t) => {
            for (k, c) in t {
                prefix.push(Step::Key(k.clone()));
                out.push(prefix.clone());
                value_paths(c, prefix, out);
                prefix.pop();
            }
        }
        toml::Value::Array(a) => {
            for (i, c) in a.iter().enumerate() {
                prefix.push(Step::Index(i));
                out.push(prefix.clone());
                value_paths(c, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

fn get_mut<'a>(v: &'a mut toml::Value, path: &[Step]) -> Option<&'a mut toml::Value> {
    let mut cur = v;
    for s in path {
        cur = match (s, cur) {
            (Step::Key(k), toml::Value::Table(t)) => t.get_mut(k)?,
            (Step::Index(i), toml::Value::Array(a)) => a.get_mut(*i)?,
            _ => return None,
        };
    }
    Some(cur)
}

fn parse_value(text: &str) -> toml::Value {
    let t: toml::Table = toml::from_str(&format!("v = {text}")).expect("a TOML value");
    t["v"].clone()
}

/// One structure-aware TOML mutation of `doc`, chosen by `op`: a value
/// replaced by a bad number or a value of the wrong type, a key deleted, an
/// unknown key added, an array element duplicated or removed, a value
/// copied from elsewhere in the file, a number scaled or negated.
pub fn mutate_toml(doc: &mut toml::Value, op: u8, p: &mut Pick) {
    let mut paths = Vec::new();
    value_paths(doc, &mut Vec::new(), &mut paths);
    if paths.is_empty() {
        return;
    }
    // Numbers are the most interesting targets: prefer them for op 0.
    let numeric: Vec<&Vec<Step>> = paths
        .iter()
        .filter(|path| {
            let mut d = doc.clone();
            matches!(
                get_mut(&mut d, path),
                Some(toml::Value::Float(_) | toml::Value::Integer(_))
            )
        })
        .collect();
    match op % 8 {
        0 | 1 if !numeric.is_empty() => {
            let path = (*p.choose(&numeric)).clone();
            let bad = parse_value(p.choose::<&str>(BAD_TOML_VALUES));
            if let Some(v) = get_mut(doc, &path) {
                *v = bad;
            }
        }
        0..=2 => {
            let path = p.choose(&paths).clone();
            let bad = parse_value(p.choose::<&str>(BAD_TOML_VALUES));
            if let Some(v) = get_mut(doc, &path) {
                *v = bad;
            }
        }
        3 => {
            // Delete a key or an array element.
            let path = p.choose(&paths).clone();
            let (last, parent) = path.split_last().expect("non-empty path");
            if let Some(parent) = get_mut(doc, parent) {
                match (last, parent) {
                    (Step::Key(k), toml::Value::Table(t)) => {
                        t.remove(k);
                    }
                    (Step::Index(i), toml::Value::Array(a)) => {
                        a.remove(*i);
                    }
                    _ => {}
                }
            }
        }
        4 => {
            // An unknown key in some table.
            let tables: Vec<&Vec<Step>> = paths
                .iter()
                .filter(|path| {
                    let mut d = doc.clone();
                    matches!(get_mut(&mut d, path), Some(toml::Value::Table(_)))
                })
                .collect();
            let target = if tables.is_empty() || p.below(3) == 0 {
                Vec::new()
            } else {
                (*p.choose(&tables)).clone()
            };
            if let Some(toml::Value::Table(t)) = get_mut(doc, &target) {
                t.insert("unexpected_key".into(), toml::Value::Float(1.0));
            }
        }
        5 => {
            // Duplicate an array element (e.g. a [[body]] or [[element]]).
            let arrays: Vec<&Vec<Step>> = paths
                .iter()
                .filter(|path| {
                    let mut d = doc.clone();
                    matches!(get_mut(&mut d, path), Some(toml::Value::Array(a)) if !a.is_empty())
                })
                .collect();
            if arrays.is_empty() {
                return;
            }
            let path = (*p.choose(&arrays)).clone();
            if let Some(toml::Value::Array(a)) = get_mut(doc, &path) {
                let k = p.below(a.len());
                let e = a[k].clone();
                let times = 1 + p.below(3);
                for _ in 0..times {
                    a.push(e.clone());
                }
            }
        }
        6 => {
            // A value copied from another place in the file.
            let from = p.choose(&paths).clone();
            let to = p.choose(&paths).clone();
            let v = get_mut(doc, &from).cloned();
            if let (Some(v), Some(slot)) = (v, get_mut(doc, &to)) {
                *slot = v;
            }
        }
        _ => {
            // A number scaled by a large factor or negated.
            if numeric.is_empty() {
                return;
            }
            let path = (*p.choose(&numeric)).clone();
            let f = *p.choose(&[-1.0, 1e3, 1e-3, 1e6, -1e6, 0.0]);
            if let Some(v) = get_mut(doc, &path) {
                let new = match &*v {
                    toml::Value::Float(x) => toml::Value::Float(*x * f),
                    toml::Value::Integer(i) => toml::Value::Integer(i.saturating_mul(f as i64)),
                    other => other.clone(),
                };
                *v = new;
            }
        }
    }
}

/// A TOML model file mutated: `ops` structure-aware edits of its value tree
/// (re-serialised), or, for text ops, edits of the original text (comments
/// and layout kept). Each op is `(kind, seed)`.
pub fn mutate_toml_text(text: &str, ops: &[(u8, u64)]) -> String {
    let mut doc: toml::Value =
        toml::Value::Table(toml::from_str(text).expect("a valid model file"));
    let mut tree_ops = 0;
    let mut text_ops: Vec<(u8, u64)> = Vec::new();
    for &(op, seed) in ops {
        if op < 16 {
            mutate_toml(&mut doc, op, &mut Pick::new(seed));
            tree_ops += 1;
        } else {
            text_ops.push((op, seed));
        }
    }
    let mut out = if tree_ops > 0 {
        toml::to_string(&doc).unwrap_or_else(|_| text.to_string())
    } else {
        text.to_string()
    };
    for (op, seed) in text_ops {
        out = mutate_text(&out, op, &mut Pick::new(seed), ' ');
    }
    out
}
