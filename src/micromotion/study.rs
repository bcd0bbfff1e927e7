//! The micromotion study (MODEL_SPEC 5): the rig's squat, gait-like loading
//! and chair rise with 9 kg hamstrings and the patellar height at 35 mm,
//! each run once (the coupling is one way, so the loads do not depend on
//! the fixation), then every fixation design analysed on every activity.
//! Tables: `micromotion.csv` / `micromotion.md`, one row per design,
//! activity and plane; the per-frame CSVs under `<design>/`.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::lab::micromotion::FIBROUS_THRESHOLD;
use crate::lua::{Built, Limits, Script};
use crate::micromotion::design::{Bone, BonePreset, FixationDesign};
use crate::micromotion::interface::Interface;
use crate::micromotion::report::{summary_table, write_loads, write_trial_csv};
use crate::micromotion::trial::{analyse, FrameLoad, Trial};
use crate::output::markdown_table;
use crate::rig::protocol::{load_model, run_rig, write_run, RigProtocol};
use crate::rig::RigPlan;

/// Patellar height of the micromotion set-up, m (MODEL_SPEC 5).
pub const PATELLAR_HEIGHT: f64 = 0.035;
/// Hamstring weight, kg (MODEL_SPEC 4, micromotion study).
pub const HAMSTRING_MASS: f64 = 9.0;

/// A micromotion study: fixation designs and rig activities.
#[derive(Clone, Debug)]
pub struct MicromotionStudy {
    pub designs: Vec<String>,
    /// Bone preset instead of each design file's bone.
    pub bone: Option<BonePreset>,
    pub activities: Vec<RigProtocol>,
}

fn lua_dir() -> PathBuf {
    crate::model::implant::models_dir()
        .parent()
        .map(|p| p.join("lua"))
        .unwrap_or_else(|| PathBuf::from("lua"))
}

/// A rig protocol from one of the `lua/` scripts with `--set` overrides.
pub fn rig_protocol(script: &str, sets: &[(&str, String)]) -> Result<RigProtocol> {
    let path = lua_dir().join(script);
    let sets: Vec<(String, String)> = sets
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    let (_, built) = Script::load_built(&path, &sets, Limits::default())?;
    match built {
        Built::Rig(RigPlan::Single(p)) => Ok(*p),
        _ => Err(Error::script(
            path.display().to_string(),
            "expected a single knee-rig protocol (tkr.rig)",
        )),
    }
}

impl MicromotionStudy {
    /// MODEL_SPEC 5 as far as the rig model reaches (docs/micromotion.md):
    /// squat under 16 kg from 60 deg to 4 deg (lua/squat.lua), gait-like
    /// loading under 63 kg from 25 deg to 4 deg (lua/gait.lua), both at
    /// 7.5 deg/s in `step_deg` steps, and chair rise as static poses at
    /// [`CHAIR_FLEXION_DEG`] and full extension with matched quadriceps
    /// tension (lua/chair_rise.lua); 9 kg hamstrings; patellar height 35 mm
    /// for the squat and the chair rise (under 63 kg the rig's set-up pose
    /// cannot reach 35 mm: the gait keeps the rig's own height); both CR
    /// designs.
    pub fn spec(step_deg: f64) -> Result<MicromotionStudy> {
        let step = format!("{step_deg}");
        let ham = format!("{HAMSTRING_MASS}");
        let mut squat = rig_protocol(
            "squat.lua",
            &[
                ("body_kg", "16".into()),
                ("start_deg", "60".into()),
                ("end_deg", "4".into()),
                ("step_deg", step.clone()),
                ("hamstrings_kg", ham.clone()),
            ],
        )?;
        let gait = rig_protocol(
            "gait.lua",
            &[
                ("step_deg", step),
                ("end_deg", "4".into()),
                ("hamstrings_kg", ham.clone()),
            ],
        )?;
        let mut chair = rig_protocol(
            "chair_rise.lua",
            &[
                ("flexed_deg", format!("{CHAIR_FLEXION_DEG}")),
                ("hamstrings_kg", ham),
            ],
        )?;
        for p in [&mut squat, &mut chair] {
            p.patellar_height = Some(PATELLAR_HEIGHT);
        }
        Ok(MicromotionStudy {
            designs: vec!["cr_5deg".into(), "cr_7deg".into()],
            bone: None,
            activities: vec![squat, gait, chair],
        })
    }
}

/// Flexed pose of the chair rise, deg: MODEL_SPEC 5 says about 95 deg; the
/// quasi-static rig model solves to about 60 deg with 9 kg hamstrings
/// (docs/rig.md), so the study's chair rise is 60 deg and full extension.
pub const CHAIR_FLEXION_DEG: f64 = 60.0;

/// One row of the study table.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRow {
    pub design: String,
    pub activity: String,
    pub plane: String,
    /// Trial maximum (m) and the knee flexion of its frame (rad).
    pub micromotion: f64,
    pub flexion: f64,
    /// The same from the three sensors, m.
    pub sensed: f64,
    pub exceeds: bool,
}

/// What a study produced.
#[derive(Clone, Debug)]
pub struct StudyReport {
    pub rows: Vec<StudyRow>,
    /// Activities that did not run: (name, error).
    pub failures: Vec<(String, String)>,
    pub table_csv: PathBuf,
    pub table_md: PathBuf,
}

/// Frame loads of a solved rig activity.
pub fn frame_loads(r: &crate::rig::squat::SquatResult) -> Vec<FrameLoad> {
    r.samples
        .iter()
        .map(|s| FrameLoad {
            time: s.t,
            flexion: s.pose.knee_flexion,
            quadriceps: s.pose.quadriceps_tension,
            wrench: s.pose.femoral_load,
        })
        .collect()
}

/// Run the study into `out` on `threads` workers (0: all cores).
pub fn run_study(study: &MicromotionStudy, out: &Path, threads: usize) -> Result<StudyReport> {
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let designs: Vec<(FixationDesign, Interface)> = study
        .designs
        .iter()
        .map(|n| {
            let mut d = FixationDesign::load(n)?;
            if let Some(b) = study.bone {
                d = d.with_bone(Bone::preset(b));
            }
            let i = Interface::build(&d)?;
            Ok((d, i))
        })
        .collect::<Result<_>>()?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| Error::numerical("micromotion study", e.to_string()))?;
    // Activities in parallel; each loads its rig (the meshes are cached by
    // the implant loader).
    let solved: Vec<std::result::Result<Vec<FrameLoad>, String>> = pool.install(|| {
        study
            .activities
            .par_iter()
            .map(|p| {
                let model = load_model(p).map_err(|e| e.to_string())?;
                let o = run_rig(&model, p).map_err(|e| e.to_string())?;
                write_run(&out.join("runs"), p, &o.result, None).map_err(|e| e.to_string())?;
                Ok(frame_loads(&o.result))
            })
            .collect()
    });
    let mut rows = Vec::new();
    let mut failures = Vec::new();
    let mut md = String::from("# Femoral micromotion (MODEL_SPEC 5)\n\n");
    md.push_str(&format!(
        "Trial maximum per cut plane from the baseline at peak quadriceps force; \
         actual (six-DOF motion) and sensed (three-sensor reconstruction); \
         threshold {:.0} um. docs/micromotion.md.\n\n",
        FIBROUS_THRESHOLD * 1e6
    ));
    for (p, s) in study.activities.iter().zip(&solved) {
        match s {
            Err(e) => failures.push((p.name.clone(), e.clone())),
            Ok(frames) => {
                write_loads(&out.join(format!("{}_loads.csv", p.name)), frames)?;
            }
        }
    }
    for (d, i) in &designs {
        for (p, s) in study.activities.iter().zip(&solved) {
            let Ok(frames) = s else { continue };
            let t: Trial = analyse(d, i, frames).map_err(|e| e.context(p.name.clone()))?;
            write_trial_csv(
                &out.join(&d.name)
                    .join(format!("{}_micromotion.csv", p.name)),
                &t,
                frames,
            )?;
            md.push_str(&format!(
                "## {} / {} ({} frames, baseline at {:.1} deg, {:.0} N)\n\n{}\n",
                d.name,
                p.name,
                frames.len(),
                frames[t.baseline].flexion.to_degrees(),
                frames[t.baseline].quadriceps,
                summary_table(d, &t, frames)
            ));
            for (k, plane) in t.planes.iter().enumerate() {
                let (m, f) = t.actual_max[k];
                rows.push(StudyRow {
                    design: d.name.clone(),
                    activity: p.name.clone(),
                    plane: plane.clone(),
                    micromotion: m,
                    flexion: frames[f].flexion,
                    sensed: t.sensed_max[k].0,
                    exceeds: t.exceeds(k),
                });
            }
        }
    }
    if !failures.is_empty() {
        md.push_str("## Activities that did not run\n\n");
        let header = vec!["activity".to_string(), "error".to_string()];
        let r: Vec<Vec<String>> = failures
            .iter()
            .map(|(a, e)| vec![a.clone(), e.clone()])
            .collect();
        md.push_str(&markdown_table(&header, &r));
    }
    let table_csv = out.join("micromotion.csv");
    write_rows(&table_csv, &rows)?;
    let table_md = out.join("micromotion.md");
    std::fs::write(&table_md, md).map_err(|e| Error::io(&table_md, e))?;
    Ok(StudyReport {
        rows,
        failures,
        table_csv,
        table_md,
    })
}

fn write_rows(path: &Path, rows: &[StudyRow]) -> Result<()> {
    let io = |e: csv::Error| Error::format(path.display().to_string(), "", e.to_string());
    let mut w = csv::Writer::from_path(path).map_err(io)?;
    w.write_record([
        "design",
        "activity",
        "plane",
        "micromotion [m]",
        "flexion_at_max [deg]",
        "sensed [m]",
        "exceeds_150um",
    ])
    .map_err(io)?;
    for r in rows {
        w.write_record([
            r.design.clone(),
            r.activity.clone(),
            r.plane.clone(),
            format!("{:e}", r.micromotion),
            format!("{:.3}", r.flexion.to_degrees()),
            format!("{:e}", r.sensed),
            (if r.exceeds { "yes" } else { "no" }).to_string(),
        ])
        .map_err(io)?;
    }
    w.flush().map_err(|e| Error::io(path, e))
}
