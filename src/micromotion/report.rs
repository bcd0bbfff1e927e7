//! Files of a micromotion trial: the loads read from a CSV (a rig run's
//! component loads, or a lab's), the per-frame CSV and the Markdown summary
//! with the trial maximum per plane against the 150 um threshold.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::lab::micromotion::FIBROUS_THRESHOLD;
use crate::math::{Vec3, Wrench};
use crate::micromotion::design::FixationDesign;
use crate::micromotion::trial::{FrameLoad, Trial};
use crate::output::{markdown_table, ChannelSet, CsvSink, Recording, Registry};

/// Columns of a loads CSV (name, unit): the time, knee flexion, quadriceps
/// tension and the articular load on the component (component frame,
/// moment about its origin).
pub const LOAD_COLUMNS: [(&str, &str); 9] = [
    ("time", "s"),
    ("knee_flexion", "rad"),
    ("quadriceps_force", "N"),
    ("component_fx", "N"),
    ("component_fy", "N"),
    ("component_fz", "N"),
    ("component_mx", "N m"),
    ("component_my", "N m"),
    ("component_mz", "N m"),
];

/// Read the loads of a trial from a CSV with [`LOAD_COLUMNS`] (other
/// columns are ignored; a column in another unit is an error).
pub fn read_loads(path: &Path) -> Result<Vec<FrameLoad>> {
    let file = path.display().to_string();
    let rec = Recording::read_csv(path)?;
    let mut cols = Vec::with_capacity(LOAD_COLUMNS.len());
    for (name, unit) in LOAD_COLUMNS {
        let ch = rec.channels.find(name).map_err(|e| {
            Error::format(
                &file,
                "header",
                format!("{e} (a loads file needs the columns {})", load_header()),
            )
        })?;
        if ch.unit != unit {
            return Err(Error::format(
                &file,
                "header",
                format!("column `{name}` is in [{}], expected [{unit}]", ch.unit),
            ));
        }
        cols.push(rec.column(name)?);
    }
    if rec.rows.is_empty() {
        return Err(Error::format(&file, "line 2", "no frames"));
    }
    Ok((0..rec.rows.len())
        .map(|r| FrameLoad {
            time: cols[0][r],
            flexion: cols[1][r],
            quadriceps: cols[2][r],
            wrench: Wrench {
                force: Vec3::new(cols[3][r], cols[4][r], cols[5][r]),
                moment: Vec3::new(cols[6][r], cols[7][r], cols[8][r]),
            },
        })
        .collect())
}

fn load_header() -> String {
    LOAD_COLUMNS
        .iter()
        .map(|(n, u)| format!("`{n} [{u}]`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// Write loads in the [`read_loads`] format.
pub fn write_loads(path: &Path, frames: &[FrameLoad]) -> Result<PathBuf> {
    let mut set = ChannelSet::new();
    for (n, u) in LOAD_COLUMNS {
        set.add(n, u, "")?;
    }
    let mut sink = CsvSink::create(path, &set)?;
    for f in frames {
        let (w, m) = (f.wrench.force, f.wrench.moment);
        sink.write_row(&[
            f.time,
            f.flexion,
            f.quadriceps,
            w.x,
            w.y,
            w.z,
            m.x,
            m.y,
            m.z,
        ])?;
    }
    sink.finish()
}

/// Per-frame CSV: the loads, the six-DOF motion and, per plane, the actual
/// and sensed micromotion and the peak normal interface stress.
pub fn write_trial_csv(path: &Path, trial: &Trial, frames: &[FrameLoad]) -> Result<PathBuf> {
    let reg = trial_channels(trial, frames);
    let mut sink = CsvSink::create(path, &reg.set()?)?;
    for f in 0..frames.len() {
        sink.write_row(&reg.row(&f))?;
    }
    sink.finish()
}

/// The per-frame channels of a trial, each read at a frame index: one
/// entry per channel.
fn trial_channels<'a>(trial: &'a Trial, frames: &'a [FrameLoad]) -> Registry<'a, usize> {
    let mut r: Registry<'a, usize> = Registry::new();
    r.real("time", "s", "time", |&f| frames[f].time);
    r.real("knee_flexion", "rad", "Grood-Suntay knee flexion", |&f| {
        frames[f].flexion
    });
    r.real("quadriceps_force", "N", "quadriceps tension", |&f| {
        frames[f].quadriceps
    });
    for (k, (n, u, d)) in [
        (
            "motion_ap",
            "m",
            "component translation relative to the bone, +X anterior",
        ),
        ("motion_si", "m", "component translation, +Y superior"),
        ("motion_ml", "m", "component translation, +Z lateral"),
        ("motion_vv", "rad", "component rotation about +X"),
        ("motion_ie", "rad", "component rotation about +Y"),
        ("motion_fe", "rad", "component rotation about +Z"),
    ]
    .into_iter()
    .enumerate()
    {
        r.real(n, u, d, move |&f| trial.motion[f][k]);
    }
    for (k, p) in trial.planes.iter().enumerate() {
        r.real(
            format!("{p}_micromotion"),
            "m",
            "largest sample-point displacement from the baseline frame",
            move |&f| trial.actual[f][k],
        );
        r.real(
            format!("{p}_sensed"),
            "m",
            "the same from the three-sensor reconstruction",
            move |&f| trial.sensed[f][k],
        );
        r.real(
            format!("{p}_stress"),
            "Pa",
            "largest normal interface stress",
            move |&f| trial.stress[f][k],
        );
    }
    r
}

/// Markdown table of one trial: per plane the actual and sensed trial
/// maxima (um) with their frames' flexion, whether the actual one exceeds
/// 150 um, and the peak interface stress against the bone's ultimate stress.
pub fn summary_table(design: &FixationDesign, trial: &Trial, frames: &[FrameLoad]) -> String {
    let header: Vec<String> = [
        "plane",
        "micromotion (um)",
        "at flexion (deg)",
        "sensed (um)",
        "> 150 um",
        "peak stress (MPa)",
        "> ultimate",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let rows: Vec<Vec<String>> = trial
        .planes
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let (a, fa) = trial.actual_max[k];
            let s = trial.sensed_max[k].0;
            let stress = trial.stress.iter().map(|r| r[k]).fold(0.0, f64::max);
            vec![
                p.clone(),
                format!("{:.1}", a * 1e6),
                format!("{:.1}", frames[fa].flexion.to_degrees()),
                format!("{:.1}", s * 1e6),
                if a > FIBROUS_THRESHOLD { "yes" } else { "no" }.into(),
                format!("{:.3}", stress * 1e-6),
                if stress > design.bone.ultimate_stress {
                    "yes"
                } else {
                    "no"
                }
                .into(),
            ]
        })
        .collect();
    markdown_table(&header, &rows)
}
