//! CLI glue of the lab toolkit: the `tkr lab ...` subcommands as a
//! `clap::Subcommand` enum and [`run`], which reads the inputs, calls the
//! library and writes the outputs (every CSV column with its unit), printing
//! where it wrote. No processing lives here.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::contact::TargetMesh;
use crate::error::{Error, Result};
use crate::geometry::Mesh;
use crate::implants::{resolve_implant, Implant};
use crate::lab::contact::{
    calibrate_threshold, contact_from_pose, seat_offset, vertex_areas, CalibrationCase,
    PoseContact, DEFAULT_THRESHOLD,
};
use crate::lab::filter::{
    filter_markers, filter_with_gaps, find_gaps, Butterworth, GapOptions, Interpolation,
};
use crate::lab::jcs::Side;
use crate::lab::micromotion::{micromotion, CutPlane, SensorSetup};
use crate::lab::register::{compare_registrations, icp, refine_fiducials, IcpOptions};
use crate::lab::rigid::{euler_zyx, fit_rigid};
use crate::lab::synthetic::{marker_set_toml, sample_surface, synthetic_trial};
use crate::lab::trc::{
    read_analog_csv, read_trc, unit_scale, write_mot, write_trc, AnalogData, MotionTable,
};
use crate::lab::trial::{joint_angles, MarkerSet};
use crate::math::{Pose, Pt3, Vec3};

/// Implant part for registration and contact.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    Femoral,
    Insert,
    Patella,
}

/// `tkr lab ...`: processing of measured bench data.
#[derive(Debug, clap::Subcommand)]
pub enum LabCommand {
    /// Write a synthetic worked example: a marker trial with known knee
    /// kinematics (trial.trc, markerset.toml, truth.csv) and digitised points
    /// on the Grand Challenge femoral component in a known pose.
    Example {
        #[arg(long, value_enum, default_value = "right")]
        side: Side,
        /// Marker noise, mm (standard deviation per coordinate).
        #[arg(long, default_value_t = 0.2)]
        noise_mm: f64,
        #[arg(long, default_value_t = 201)]
        frames: usize,
        #[arg(long, default_value = "results/lab/example")]
        out: PathBuf,
    },
    /// Summary of a .trc file: rate, frames, markers and their gaps.
    Info { trc: PathBuf },
    /// Zero-phase Butterworth low-pass of every marker of a .trc (gaps
    /// reported, short ones interpolated); writes the filtered .trc and gaps.csv.
    Filter {
        trc: PathBuf,
        #[arg(long, default_value_t = 4)]
        order: usize,
        /// Cutoff, Hz.
        #[arg(long, default_value_t = 10.0)]
        cutoff: f64,
        /// Longest gap interpolated, samples.
        #[arg(long, default_value_t = 10)]
        max_gap: usize,
        #[arg(long, value_enum, default_value = "cubic")]
        interpolation: Interpolation,
        /// Units of the written .trc (mm, cm, m).
        #[arg(long, default_value = "mm")]
        units: String,
        #[arg(long, default_value = "results/lab/filter")]
        out: PathBuf,
    },
    /// Grood-Suntay joint angles and translations of a trial: CSV and OpenSim .mot.
    Angles {
        trc: PathBuf,
        /// Marker-set TOML (clusters and landmarks; see docs/toolkit.md).
        #[arg(long)]
        markers: PathBuf,
        /// Low-pass the markers first (lab default 4th order; cutoff in Hz).
        #[arg(long)]
        cutoff: Option<f64>,
        #[arg(long, default_value = "results/lab/angles")]
        out: PathBuf,
    },
    /// Register an implant mesh to digitised surface points (ICP), optionally
    /// starting from and refined on fiducials (Levenberg-Marquardt).
    Register(RegisterArgs),
    /// Digitising-wand tips from a marker trial: per frame, or one static
    /// point (every frame must pass the 0.5 mm collinearity check).
    Wand {
        trc: PathBuf,
        /// The three wand markers, far end first (`W1,W2,W3`).
        #[arg(long, value_delimiter = ',', num_args = 3)]
        markers: Vec<String>,
        /// Tip offset beyond the third marker along the wand axis, mm.
        #[arg(long)]
        offset_mm: f64,
        /// Treat the trial as one static digitisation: write the mean tip.
        #[arg(long = "static")]
        static_trial: bool,
        #[arg(long, default_value = "results/lab/wand")]
        out: PathBuf,
    },
    /// Contact from a measured pose: signed distances of the insert vertices
    /// to the femoral component, contact by threshold, area per region.
    Contact(ContactArgs),
    /// Micromotion per cut plane from three displacement sensors.
    Micromotion {
        /// Sensor setup TOML (sensors, cut planes, channel names; docs/toolkit.md).
        #[arg(long)]
        setup: PathBuf,
        /// CSV of the sensor channels and the quadriceps force.
        #[arg(long)]
        readings: PathBuf,
        /// Skip the lab-default low-pass (4th order 10 Hz, zero phase).
        #[arg(long)]
        no_filter: bool,
        #[arg(long, default_value = "results/lab/micromotion")]
        out: PathBuf,
    },
    /// Replay measured tibiofemoral kinematics (a CSV as written by `angles`)
    /// on the simulated implant: contact force, area, peak pressure and
    /// centre of pressure per region and frame, seated once at the first frame.
    Replay {
        angles: PathBuf,
        #[arg(long, default_value = "grand_challenge_dm")]
        implant: String,
        /// Axial load the first frame is seated under, N.
        #[arg(long, default_value_t = 700.0)]
        seat_load: f64,
        #[arg(long, default_value = "results/lab/replay")]
        out: PathBuf,
    },
    /// Convert a tkr results CSV (`name [unit]` headers, time first) to an
    /// OpenSim .mot (rad columns written in degrees).
    ExportMot {
        csv: PathBuf,
        #[arg(long, default_value = "results/lab/export")]
        out: PathBuf,
    },
}

/// The arguments of `tkr lab contact`.
#[derive(Debug, clap::Args)]
pub struct ContactArgs {
    #[arg(long, default_value = "grand_challenge_dm")]
    pub implant: String,
    /// Femoral registration (registration.toml, mesh to lab); default identity.
    #[arg(long)]
    pub femoral_pose: Option<PathBuf>,
    /// Insert registration (registration.toml, mesh to lab); default identity.
    #[arg(long)]
    pub insert_pose: Option<PathBuf>,
    /// Extra femoral translation after the pose, mm (`x,y,z`).
    #[arg(long, value_delimiter = ',', num_args = 3, allow_hyphen_values = true)]
    pub femoral_offset_mm: Option<Vec<f64>>,
    /// Lower the femur along the lab -Y (after pose and offset) until the
    /// deepest insert vertex is this far inside, mm (a seated example pose).
    #[arg(long, allow_hyphen_values = true)]
    pub seat_depth_mm: Option<f64>,
    /// Detection threshold, mm.
    #[arg(long, default_value_t = DEFAULT_THRESHOLD * 1e3)]
    pub threshold_mm: f64,
    /// Measured contact area, mm^2: also calibrate the threshold to it.
    #[arg(long)]
    pub measured_area_mm2: Option<f64>,
    /// A marker trial: the poses are then registrations made in its
    /// static frame, carried by the femur and tibia clusters frame by
    /// frame (writes contact_trial.csv).
    #[arg(long, requires = "markers")]
    pub trc: Option<PathBuf>,
    /// Marker set of the trial (as for `angles`).
    #[arg(long, requires = "trc")]
    pub markers: Option<PathBuf>,
    #[arg(long, default_value = "results/lab/contact")]
    pub out: PathBuf,
}

/// The arguments of `tkr lab register`.
#[derive(Debug, clap::Args)]
pub struct RegisterArgs {
    /// CSV with columns `x, y, z` and a unit in the header (`x [mm]`).
    #[arg(long)]
    pub points: PathBuf,
    /// Implant model (name or .toml) whose part is registered.
    #[arg(long, default_value = "grand_challenge_dm")]
    pub implant: String,
    #[arg(long, value_enum, default_value = "femoral")]
    pub part: Part,
    /// A mesh file instead of the implant part (metres, implant frame).
    #[arg(long)]
    pub mesh: Option<PathBuf>,
    /// Fiducials on the model (CSV x, y, z in the mesh frame).
    #[arg(long, requires = "fiducials_measured")]
    pub fiducials_model: Option<PathBuf>,
    /// The same fiducials as digitised (CSV x, y, z in the lab).
    #[arg(long, requires = "fiducials_model")]
    pub fiducials_measured: Option<PathBuf>,
    /// A previous registration.toml to compare with.
    #[arg(long)]
    pub compare: Option<PathBuf>,
    /// Reject the ICP fit above this RMS distance, mm.
    #[arg(long, default_value_t = 1.0)]
    pub accept_rms_mm: f64,
    #[arg(long, default_value = "results/lab/register")]
    pub out: PathBuf,
}

/// Run one lab command.
pub fn run(cmd: LabCommand) -> Result<()> {
    match cmd {
        LabCommand::Example {
            side,
            noise_mm,
            frames,
            out,
        } => example(side, noise_mm, frames, &out),
        LabCommand::Info { trc } => info(&trc),
        LabCommand::Filter {
            trc,
            order,
            cutoff,
            max_gap,
            interpolation,
            units,
            out,
        } => {
            let data = read_trc(&trc)?;
            let bw = Butterworth::lowpass(order, cutoff, data.rate)?;
            let (filtered, gaps) = filter_markers(
                &data,
                &bw,
                GapOptions {
                    max_gap,
                    method: interpolation,
                },
            )
            .map_err(|e| e.context(trc.display().to_string()))?;
            mkdir(&out)?;
            let path = out.join(format!("{}_filtered.trc", stem(&trc)));
            write_trc(&path, &filtered, &units)?;
            let mut s = String::from("marker,first_frame,first_time [s],samples,filled\n");
            for g in &gaps {
                for r in &g.gaps {
                    let _ = writeln!(
                        s,
                        "{},{},{},{},{}",
                        g.marker,
                        data.frames[r.gap.start],
                        data.time[r.gap.start],
                        r.gap.len,
                        r.filled
                    );
                }
            }
            let gpath = out.join("gaps.csv");
            write(&gpath, &s)?;
            println!(
                "filtered {} (order {order}, {cutoff} Hz, zero phase): wrote {} and {}",
                trc.display(),
                path.display(),
                gpath.display()
            );
            Ok(())
        }
        LabCommand::Angles {
            trc,
            markers,
            cutoff,
            out,
        } => {
            let mut data = read_trc(&trc)?;
            if let Some(fc) = cutoff {
                let bw = Butterworth::lowpass(4, fc, data.rate)?;
                data = filter_markers(&data, &bw, GapOptions::default())?.0;
            }
            let set = MarkerSet::load(&markers)?;
            let j = joint_angles(&data, &set).map_err(|e| e.context(trc.display().to_string()))?;
            mkdir(&out)?;
            let mut s = String::from("time [s]");
            for (l, u) in j.labels.iter().zip(&j.units) {
                let _ = write!(s, ",{l} [{}]", if *u == "rad" { "deg" } else { "m" });
            }
            s.push('\n');
            for (t, row) in j.time.iter().zip(&j.rows) {
                let _ = write!(s, "{t}");
                for (v, u) in row.iter().zip(&j.units) {
                    let v = if *u == "rad" { v.to_degrees() } else { *v };
                    if v.is_finite() {
                        let _ = write!(s, ",{v}");
                    } else {
                        s.push(',');
                    }
                }
                s.push('\n');
            }
            let csv = out.join(format!("{}_angles.csv", stem(&trc)));
            write(&csv, &s)?;
            let mot = out.join(format!("{}_angles.mot", stem(&trc)));
            write_mot(&mot, &j.to_motion_table(&stem(&trc)))?;
            for (seg, frames) in &j.missing {
                if !frames.is_empty() {
                    println!(
                        "{seg}: fewer than three cluster markers in {} frames (empty cells)",
                        frames.len()
                    );
                }
            }
            println!("wrote {} and {}", csv.display(), mot.display());
            Ok(())
        }
        LabCommand::Register(a) => register_cmd(a),
        LabCommand::Contact(a) => contact_cmd(a),
        LabCommand::Micromotion {
            setup,
            readings,
            no_filter,
            out,
        } => micromotion_cmd(&setup, &readings, no_filter, &out),
        LabCommand::Wand {
            trc,
            markers,
            offset_mm,
            static_trial,
            out,
        } => wand_cmd(&trc, &markers, offset_mm, static_trial, &out),
        LabCommand::Replay {
            angles,
            implant,
            seat_load,
            out,
        } => replay_cmd(&angles, &implant, seat_load, &out),
        LabCommand::ExportMot { csv, out } => {
            let a = read_analog_csv(&csv)?;
            let table =
                analog_to_mot(&a, &stem(&csv)).map_err(|e| e.context(csv.display().to_string()))?;
            mkdir(&out)?;
            let path = out.join(format!("{}.mot", stem(&csv)));
            write_mot(&path, &table)?;
            println!("wrote {}", path.display());
            Ok(())
        }
    }
}

/// `tkr lab contact`.
fn contact_cmd(a: ContactArgs) -> Result<()> {
    let ContactArgs {
        implant,
        femoral_pose,
        insert_pose,
        femoral_offset_mm,
        seat_depth_mm,
        threshold_mm,
        measured_area_mm2,
        trc,
        markers,
        out,
    } = a;
    let femoral = implant_part(&implant, Part::Femoral)?;
    let insert = implant_part(&implant, Part::Insert)?;
    let fpose = match femoral_pose {
        Some(p) => PoseFile::load(&p)?,
        None => Pose::identity(),
    };
    let fpose = match femoral_offset_mm {
        Some(v) => Pose::translation(v[0] * 1e-3, v[1] * 1e-3, v[2] * 1e-3) * fpose,
        None => fpose,
    };
    let ipose = match insert_pose {
        Some(p) => PoseFile::load(&p)?,
        None => Pose::identity(),
    };
    let target = TargetMesh::new(femoral.mesh)?;
    let fpose = match seat_depth_mm {
        Some(d) => {
            let dy = seat_offset(&insert.mesh, &ipose, &target, &fpose, d * 1e-3)?;
            println!(
                "seated: femur moved {:.4} mm along +Y to {d} mm depth",
                dy * 1e3
            );
            Pose::translation(0.0, dy, 0.0) * fpose
        }
        None => fpose,
    };
    let c = contact_from_pose(
        &insert.mesh,
        &insert.regions,
        &ipose,
        &target,
        &fpose,
        threshold_mm * 1e-3,
    )?;
    mkdir(&out)?;
    let path = out.join("contact.csv");
    write(&path, &contact_csv(&c))?;
    let dpath = out.join("distances.csv");
    write(&dpath, &distances_csv(&insert.mesh, &c))?;
    println!("contact at {threshold_mm} mm: {:.2} mm^2", c.area * 1e6);
    for r in &c.regions {
        println!(
            "  {}: {:.2} mm^2, deepest {:.3} mm",
            r.name,
            r.area * 1e6,
            r.min_distance * 1e3
        );
    }
    if let Some(m) = measured_area_mm2 {
        print_calibration(&insert.mesh, &c, m)?;
    }
    println!("wrote {} and {}", path.display(), dpath.display());
    if let (Some(trc), Some(markers)) = (trc, markers) {
        let data = read_trc(&trc)?;
        let set = MarkerSet::load(&markers)?;
        let tracks = crate::lab::trial::segment_tracks(&data, &set)
            .map_err(|e| e.context(trc.display().to_string()))?;
        let per = crate::lab::contact::contact_through_trial(
            &insert.mesh,
            &insert.regions,
            &target,
            &tracks.femur.poses,
            &tracks.tibia.poses,
            set.static_frame,
            &fpose,
            &ipose,
            threshold_mm * 1e-3,
        )
        .map_err(|e| e.context(trc.display().to_string()))?;
        let tpath = out.join("contact_trial.csv");
        write(
            &tpath,
            &contact_trial_csv(insert.regions.names(), &data.time, &per),
        )?;
        let lost = per.iter().filter(|c| c.is_none()).count();
        println!(
            "contact through {} frames ({lost} untracked): wrote {}",
            per.len(),
            tpath.display()
        );
    }
    Ok(())
}

/// contact.csv of `tkr lab contact`: area, vertices and deepest point per
/// region, then the totals.
fn contact_csv(c: &PoseContact) -> String {
    let mut s = String::from("region,area [mm^2],vertices,min_distance [mm]\n");
    for r in &c.regions {
        let _ = writeln!(
            s,
            "{},{},{},{}",
            r.name,
            r.area * 1e6,
            r.vertices,
            r.min_distance * 1e3
        );
    }
    let _ = writeln!(
        s,
        "total,{},{},",
        c.area * 1e6,
        c.in_contact.iter().filter(|b| **b).count()
    );
    s
}

/// distances.csv of `tkr lab contact`: each insert vertex, its signed
/// distance and whether it is in contact.
fn distances_csv(insert: &Mesh, c: &PoseContact) -> String {
    let mut d = String::from("vertex,x [m],y [m],z [m],distance [m],contact\n");
    for (i, (v, (dist, inc))) in insert
        .vertices()
        .iter()
        .zip(c.distances.iter().zip(&c.in_contact))
        .enumerate()
    {
        let _ = writeln!(d, "{i},{},{},{},{dist},{}", v.x, v.y, v.z, u8::from(*inc));
    }
    d
}

/// Print the threshold at which the contact `c` on `insert` has the
/// measured area `measured_mm2`.
fn print_calibration(insert: &Mesh, c: &PoseContact, measured_mm2: f64) -> Result<()> {
    let m = measured_mm2;
    let case = CalibrationCase {
        distances: c.distances.clone(),
        areas: vertex_areas(insert),
        measured_area: m * 1e-6,
    };
    let cal = calibrate_threshold(&[case], 5e-3)?;
    println!(
        "calibrated threshold for {m} mm^2: {:.4} mm (any in [{:.4}, {:.4}) mm), area error {:.3} mm^2",
        cal.threshold * 1e3,
        cal.interval.0 * 1e3,
        cal.interval.1 * 1e3,
        cal.rms_area_error * 1e6
    );
    Ok(())
}

/// contact_trial.csv: total and per-region (`names`) contact at each frame
/// time, empty cells where the trial lost a segment.
fn contact_trial_csv(names: &[String], time: &[f64], per: &[Option<PoseContact>]) -> String {
    let mut s = String::from("time [s],area [mm^2]");
    for n in names {
        let _ = write!(s, ",{n}_area [mm^2],{n}_min_distance [mm]");
    }
    s.push('\n');
    for (f, c) in per.iter().enumerate() {
        let _ = write!(s, "{}", time[f]);
        match c {
            Some(c) => {
                let _ = write!(s, ",{}", c.area * 1e6);
                for r in &c.regions {
                    let _ = write!(s, ",{},{}", r.area * 1e6, r.min_distance * 1e3);
                }
            }
            None => s.push_str(&",".repeat(1 + 2 * names.len())),
        }
        s.push('\n');
    }
    s
}

/// `tkr lab register`.
fn register_cmd(a: RegisterArgs) -> Result<()> {
    let RegisterArgs {
        points,
        implant,
        part,
        mesh,
        fiducials_model,
        fiducials_measured,
        compare,
        accept_rms_mm,
        out,
    } = a;
    let mesh = match mesh {
        Some(m) => crate::geometry::load_mesh(&m)?,
        None => implant_part(&implant, part)?.mesh,
    };
    let target = TargetMesh::new(mesh)?;
    let pts = read_points(&points)?;
    let fid = match (fiducials_model, fiducials_measured) {
        (Some(a), Some(b)) => Some((read_points(&a)?, read_points(&b)?)),
        _ => None,
    };
    let start = match &fid {
        Some((m, q)) => {
            fit_rigid(m, q, None)
                .map_err(|e| e.context("fiducials"))?
                .pose
        }
        None => Pose::identity(),
    };
    let opts = IcpOptions {
        accept_rms: accept_rms_mm * 1e-3,
        ..IcpOptions::default()
    };
    let r = icp(&pts, &target, &start, opts)?;
    let mut reg = PoseFile::new(&r.mesh_to_lab);
    reg.surface_mean_mm = Some(r.error.mean * 1e3);
    reg.surface_max_mm = Some(r.error.max * 1e3);
    reg.icp_iterations = Some(r.iterations);
    let mut pose = r.mesh_to_lab;
    if let Some((m, q)) = &fid {
        let lm = refine_fiducials(m, q, &r.mesh_to_lab, 100)?;
        pose = lm.mesh_to_lab;
        // Surface errors at the pose written (the refined one).
        let d = crate::lab::register::surface_distances(&pts, &target, &pose);
        let n = d.len().max(1) as f64;
        reg = PoseFile {
            surface_mean_mm: Some(d.iter().sum::<f64>() / n * 1e3),
            surface_max_mm: Some(d.iter().fold(0.0, |a: f64, b| a.max(*b)) * 1e3),
            icp_iterations: reg.icp_iterations,
            ..PoseFile::new(&pose)
        };
        println!(
            "surface at the refined pose: mean {:.3} mm, max {:.3} mm",
            reg.surface_mean_mm.unwrap_or(f64::NAN),
            reg.surface_max_mm.unwrap_or(f64::NAN)
        );
        reg.fiducial_mean_mm = Some(lm.error.mean * 1e3);
        reg.fiducial_max_mm = Some(lm.error.max * 1e3);
    }
    mkdir(&out)?;
    let path = out.join("registration.toml");
    write(
        &path,
        &toml::to_string(&reg).map_err(|e| Error::numerical("registration.toml", e.to_string()))?,
    )?;
    println!(
        "ICP: {} points, {} iterations, mean {:.3} mm, max {:.3} mm",
        pts.len(),
        r.iterations,
        r.error.mean * 1e3,
        r.error.max * 1e3
    );
    if let (Some(a), Some(b)) = (reg.fiducial_mean_mm, reg.fiducial_max_mm) {
        println!("fiducials (LM): mean {a:.3} mm, max {b:.3} mm");
    }
    if let Some(c) = compare {
        let other = PoseFile::load(&c)?;
        let d = compare_registrations(&pose, &other);
        println!(
            "against {}: origin offset {:.3} mm, axis angles X {:.3} Y {:.3} Z {:.3} deg",
            c.display(),
            d.origin_offset * 1e3,
            d.axis_angles[0].to_degrees(),
            d.axis_angles[1].to_degrees(),
            d.axis_angles[2].to_degrees()
        );
    }
    println!("wrote {}", path.display());
    Ok(())
}

/// Time first, rad columns to degrees; the unit leaves the label.
pub fn analog_to_mot(a: &AnalogData, name: &str) -> Result<MotionTable> {
    if a.names.first().map(String::as_str) != Some("time") {
        return Err(Error::parameter(
            "export mot",
            "first column",
            a.names.first().cloned().unwrap_or_default(),
            "`time [s]`",
        ));
    }
    let deg: Vec<bool> = a
        .units
        .iter()
        .map(|u| u.as_deref() == Some("rad"))
        .collect();
    let rows = (0..a.num_rows())
        .map(|r| {
            a.columns
                .iter()
                .zip(&deg)
                .map(|(c, d)| if *d { c[r].to_degrees() } else { c[r] })
                .collect()
        })
        .collect();
    Ok(MotionTable {
        name: name.to_string(),
        labels: a.names.clone(),
        rows,
        in_degrees: true,
    })
}

/// A pose as written by `tkr lab register` (mesh frame to lab).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct PoseFile {
    /// Translation, m.
    pub translation: [f64; 3],
    /// Unit quaternion `[w, x, y, z]` (the rotation read back).
    pub quaternion: [f64; 4],
    /// The same rotation as Euler ZYX angles `[z, y, x]`, degrees (information).
    pub rotation_zyx_deg: [f64; 3],
    /// Distances of the digitised surface points to the mesh at this pose, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface_mean_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub surface_max_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub icp_iterations: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fiducial_mean_mm: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fiducial_max_mm: Option<f64>,
}

impl PoseFile {
    pub fn new(p: &Pose) -> PoseFile {
        let q = p.rotation.quaternion();
        let (z, y, x) = euler_zyx(&p.rotation);
        PoseFile {
            translation: p.translation.vector.into(),
            quaternion: [q.w, q.i, q.j, q.k],
            rotation_zyx_deg: [z.to_degrees(), y.to_degrees(), x.to_degrees()],
            surface_mean_mm: None,
            surface_max_mm: None,
            icp_iterations: None,
            fiducial_mean_mm: None,
            fiducial_max_mm: None,
        }
    }

    pub fn pose(&self) -> Pose {
        let [w, i, j, k] = self.quaternion;
        let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, i, j, k));
        Pose::from_parts(Vec3::from(self.translation).into(), q)
    }

    /// Read a registration file's pose.
    pub fn load(path: &Path) -> Result<Pose> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let f: PoseFile = toml::from_str(&text).map_err(|e| Error::Model {
            file: path.display().to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let n = f.quaternion.iter().map(|v| v * v).sum::<f64>().sqrt();
        if !(n.is_finite() && (n - 1.0).abs() < 1e-6 && f.translation.iter().all(|v| v.is_finite()))
        {
            return Err(Error::parameter(
                path.display().to_string(),
                "quaternion",
                format!("{:?} (norm {n})", f.quaternion),
                "a unit quaternion [w, x, y, z] and a finite translation",
            ));
        }
        Ok(f.pose())
    }
}

/// Points from a CSV with columns `x`, `y`, `z` (units `m`, `cm` or `mm` in
/// the header; none = m), in metres.
pub fn read_points(path: &Path) -> Result<Vec<Pt3>> {
    let a = read_analog_csv(path)?;
    let file = path.display().to_string();
    let mut cols = [0usize; 3];
    let mut scale = [1.0; 3];
    for (k, n) in ["x", "y", "z"].iter().enumerate() {
        cols[k] = a.channel(n).ok_or_else(|| {
            Error::format(
                &file,
                "line 1",
                format!("no column `{n}`; expected x, y, z (with a unit, e.g. `x [mm]`)"),
            )
        })?;
        if let Some(u) = &a.units[cols[k]] {
            scale[k] = unit_scale(u).ok_or_else(|| {
                Error::format(
                    &file,
                    "line 1",
                    format!("unit `{u}` of `{n}`: expected mm, cm or m"),
                )
            })?;
        }
    }
    (0..a.num_rows())
        .map(|r| {
            let p = Pt3::new(
                a.columns[cols[0]][r] * scale[0],
                a.columns[cols[1]][r] * scale[1],
                a.columns[cols[2]][r] * scale[2],
            );
            if p.coords.iter().all(|v| v.is_finite()) {
                Ok(p)
            } else {
                Err(Error::format(
                    &file,
                    format!("line {}", r + 2),
                    "empty coordinate: every point needs x, y and z",
                ))
            }
        })
        .collect()
}

/// One part of an implant model. Mesh parts are built from their table
/// alone (no spring layer: registration and contact need only the surface);
/// parametric parts go through the full model compile.
fn implant_part(implant: &str, part: Part) -> Result<crate::geometry::Component> {
    let path = resolve_implant(implant)?;
    let file = path.display().to_string();
    let table = match part {
        Part::Femoral => "femoral",
        Part::Insert => "insert",
        Part::Patella => "patella",
    };
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let doc: toml::Table = toml::from_str(&text).map_err(|e| Error::Model {
        file: file.clone(),
        message: e.to_string().trim_end().to_string(),
    })?;
    if let Some(toml::Value::Table(t)) = doc.get(table) {
        if t.get("source").and_then(|v| v.as_str()) == Some("mesh") {
            let mut t = t.clone();
            t.remove("source");
            let src: crate::geometry::source::MeshSource =
                t.try_into().map_err(|e: toml::de::Error| Error::Model {
                    file: format!("{file} [{table}]"),
                    message: e.to_string().trim_end().to_string(),
                })?;
            let base = path.parent().unwrap_or(Path::new("."));
            return src.build(base, &format!("{file}: [{table}]"));
        }
    }
    let imp = Implant::load(&path)?;
    match part {
        Part::Femoral => Ok(imp.femoral),
        Part::Insert => Ok(imp.insert),
        Part::Patella => imp.patella.ok_or_else(|| {
            Error::parameter(
                implant,
                "part",
                "patella",
                "an implant with a patellar button",
            )
        }),
    }
}

fn info(trc: &Path) -> Result<()> {
    let d = read_trc(trc)?;
    let n = d.num_frames();
    println!(
        "{}: {} markers, {n} frames at {} Hz ({:.3} s to {:.3} s)",
        trc.display(),
        d.num_markers(),
        d.rate,
        d.time[0],
        d.time[n - 1]
    );
    for m in 0..d.num_markers() {
        let x = &d.coordinate_series(m)[0];
        let gaps = find_gaps(x);
        let missing: usize = gaps.iter().map(|g| g.len).sum();
        let longest = gaps.iter().map(|g| g.len).max().unwrap_or(0);
        println!(
            "  {:<12} missing {missing:>5} frames in {:>3} gaps (longest {longest})",
            d.names[m],
            gaps.len()
        );
    }
    Ok(())
}

/// Micromotion setup file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MicromotionSetup {
    /// Units of contacts and plane points (`mm` or `m`).
    #[serde(default = "mm")]
    pub units: String,
    /// Units of the sensor readings in the CSV (`mm`, `m`).
    #[serde(default = "mm")]
    pub reading_units: String,
    /// Sensor channel names (three, CSV headers without units).
    pub channels: Vec<String>,
    /// Quadriceps force channel (N).
    pub quadriceps: String,
    pub sensor: Vec<SensorSpec>,
    pub plane: Vec<PlaneSpec>,
}

fn mm() -> String {
    "mm".to_string()
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    pub contact: [f64; 3],
    pub axis: [f64; 3],
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    pub name: String,
    pub points: Vec<[f64; 3]>,
}

fn micromotion_cmd(setup: &Path, readings: &Path, no_filter: bool, out: &Path) -> Result<()> {
    let file = setup.display().to_string();
    let text = std::fs::read_to_string(setup).map_err(|e| Error::io(setup, e))?;
    let s: MicromotionSetup = toml::from_str(&text).map_err(|e| Error::Model {
        file: file.clone(),
        message: e.to_string().trim_end().to_string(),
    })?;
    let unit = |u: &str, name: &str| {
        unit_scale(u).ok_or_else(|| Error::parameter(&file, name, u, "mm, cm or m"))
    };
    let (ls, rs) = (
        unit(&s.units, "units")?,
        unit(&s.reading_units, "reading_units")?,
    );
    if s.sensor.len() != 3 || s.channels.len() != 3 {
        return Err(Error::parameter(
            &file,
            "sensor/channels",
            format!("{} sensors, {} channels", s.sensor.len(), s.channels.len()),
            "exactly three of each",
        ));
    }
    let p = |v: [f64; 3]| Pt3::new(v[0] * ls, v[1] * ls, v[2] * ls);
    let setup3 = SensorSetup::new(
        std::array::from_fn(|k| p(s.sensor[k].contact)),
        std::array::from_fn(|k| Vec3::from(s.sensor[k].axis)),
    )
    .map_err(|e| e.context(file.clone()))?;
    let planes: Vec<CutPlane> = s
        .plane
        .iter()
        .map(|pl| CutPlane {
            name: pl.name.clone(),
            points: pl.points.iter().map(|v| p(*v)).collect(),
        })
        .collect();
    let a = read_analog_csv(readings)?;
    let rfile = readings.display().to_string();
    let col = |n: &str| {
        a.channel(n).ok_or_else(|| {
            Error::format(
                &rfile,
                "line 1",
                format!("no column `{n}`; found {:?}", a.names),
            )
        })
    };
    let mut chans: Vec<Vec<f64>> = Vec::new();
    for c in &s.channels {
        chans.push(a.columns[col(c)?].iter().map(|v| v * rs).collect());
    }
    let quad = a.columns[col(&s.quadriceps)?].clone();
    let time = match a.channel("time") {
        Some(i) => a.columns[i].clone(),
        None => (0..a.num_rows()).map(|i| i as f64).collect(),
    };
    if !no_filter {
        let rate = if time.len() > 1 {
            (time.len() - 1) as f64 / (time[time.len() - 1] - time[0])
        } else {
            100.0
        };
        let bw = Butterworth::lowpass(4, 10.0, rate)
            .map_err(|e| e.context(format!("{rfile}: sample rate from the time column")))?;
        for c in chans.iter_mut() {
            let (y, gaps) = filter_with_gaps(&bw, c, GapOptions::default())?;
            if gaps.iter().any(|g| !g.filled) {
                return Err(Error::format(
                    &rfile,
                    "data",
                    "a sensor channel has gaps too long to fill; cut the trial or fill them",
                ));
            }
            *c = y;
        }
    }
    let r: Vec<[f64; 3]> = (0..a.num_rows())
        .map(|i| [chans[0][i], chans[1][i], chans[2][i]])
        .collect();
    let m = micromotion(&setup3, &planes, &r, &quad).map_err(|e| e.context(rfile.clone()))?;
    mkdir(out)?;
    let mut csv = String::from("time [s],si_translation [m],vv_rotation [rad],fe_rotation [rad]");
    for pl in &planes {
        let _ = write!(csv, ",{} [m]", pl.name);
    }
    csv.push('\n');
    for (i, row) in m.per_frame.iter().enumerate() {
        let d = m.dof[i];
        let _ = write!(csv, "{},{},{},{}", time[i], d.ty, d.vv, d.fe);
        for v in row {
            let _ = write!(csv, ",{v}");
        }
        csv.push('\n');
    }
    let path = out.join("micromotion.csv");
    write(&path, &csv)?;
    println!(
        "baseline (peak quadriceps force): t = {} s",
        time[m.baseline_frame]
    );
    for (pl, (v, f)) in planes.iter().zip(&m.trial_max) {
        println!("  {}: max {:.1} um at t = {} s", pl.name, v * 1e6, time[*f]);
    }
    println!("wrote {}", path.display());
    Ok(())
}

fn wand_cmd(
    trc: &Path,
    markers: &[String],
    offset_mm: f64,
    static_trial: bool,
    out: &Path,
) -> Result<()> {
    let names: [String; 3] = markers.to_vec().try_into().map_err(|_| {
        Error::parameter(
            "wand",
            "markers",
            markers.len(),
            "three marker names, far end first",
        )
    })?;
    if !offset_mm.is_finite() {
        return Err(Error::parameter(
            "wand",
            "offset_mm",
            offset_mm,
            "a finite offset in mm",
        ));
    }
    let data = read_trc(trc)?;
    let file = trc.display().to_string();
    let w = crate::lab::register::wand_trial(
        &data,
        &names,
        offset_mm * 1e-3,
        crate::lab::register::WAND_COLLINEAR_TOL,
    )
    .map_err(|e| e.context(file.clone()))?;
    mkdir(out)?;
    let mut s = String::from("frame,time [s],x [m],y [m],z [m]\n");
    if static_trial {
        if let Some((f, why)) = w.rejected.first() {
            return Err(Error::numerical(
                format!("{file}: static wand trial"),
                format!(
                    "rejected: frame {} ({} of {} frames fail): {why}",
                    data.frames[*f],
                    w.rejected.len(),
                    data.num_frames()
                ),
            ));
        }
        let tips: Vec<Pt3> = w.tips.iter().flatten().copied().collect();
        let mean =
            Pt3::from(tips.iter().fold(Vec3::zeros(), |a, t| a + t.coords) / tips.len() as f64);
        let spread = tips.iter().map(|t| (t - mean).norm()).fold(0.0, f64::max);
        let _ = writeln!(
            s,
            "{},{},{},{},{}",
            data.frames[0], data.time[0], mean.x, mean.y, mean.z
        );
        println!(
            "static tip from {} frames, largest frame deviation {:.3} mm",
            tips.len(),
            spread * 1e3
        );
    } else {
        for (f, t) in w.tips.iter().enumerate() {
            if let Some(t) = t {
                let _ = writeln!(
                    s,
                    "{},{},{},{},{}",
                    data.frames[f], data.time[f], t.x, t.y, t.z
                );
            }
        }
        println!(
            "{} tips, {} frames rejected",
            w.tips.len() - w.rejected.len(),
            w.rejected.len()
        );
        for (f, why) in w.rejected.iter().take(5) {
            println!("  frame {}: {why}", data.frames[*f]);
        }
    }
    let path = out.join("tips.csv");
    write(&path, &s)?;
    println!("wrote {}", path.display());
    Ok(())
}

fn replay_cmd(angles: &Path, implant: &str, seat_load: f64, out: &Path) -> Result<()> {
    let a = read_analog_csv(angles)?;
    let file = angles.display().to_string();
    let col = |n: &str, units: &[(&str, f64)]| -> Result<Vec<f64>> {
        let i = a.channel(n).ok_or_else(|| {
            Error::format(
                &file,
                "line 1",
                format!("no column `{n}` (expected the CSV of `tkr lab angles`)"),
            )
        })?;
        let u = a.units[i].clone().unwrap_or_default();
        let f = units
            .iter()
            .find(|(name, _)| *name == u)
            .map(|(_, f)| *f)
            .ok_or_else(|| {
                Error::format(
                    &file,
                    "line 1",
                    format!(
                        "unit `{u}` of `{n}`: expected one of {:?}",
                        units.iter().map(|x| x.0).collect::<Vec<_>>()
                    ),
                )
            })?;
        Ok(a.columns[i].iter().map(|v| v * f).collect())
    };
    let ang = [("deg", std::f64::consts::PI / 180.0), ("rad", 1.0)];
    let len = [("m", 1.0), ("mm", 1e-3)];
    let time = col("time", &[("s", 1.0)])?;
    let c = [
        col("tf_flexion", &ang)?,
        col("tf_adduction", &ang)?,
        col("tf_internal_rotation", &ang)?,
        col("tf_lateral", &len)?,
        col("tf_anterior", &len)?,
        col("tf_superior", &len)?,
    ];
    let kin: Vec<(f64, crate::lab::jcs::TibiofemoralAngles)> = (0..time.len())
        .map(|i| {
            (
                time[i],
                crate::lab::jcs::TibiofemoralAngles {
                    flexion: c[0][i],
                    adduction: c[1][i],
                    internal_rotation: c[2][i],
                    lateral: c[3][i],
                    anterior: c[4][i],
                    superior: c[5][i],
                },
            )
        })
        .collect();
    let imp = Implant::load(&resolve_implant(implant)?)?;
    let r = crate::lab::replay::replay(&imp.tibiofemoral, &imp.flexion_axis, &kin, seat_load)
        .map_err(|e| e.context(file.clone()))?;
    mkdir(out)?;
    let names: Vec<String> = r.frames.first().map_or(Vec::new(), |f| {
        f.regions.iter().map(|g| g.name.clone()).collect()
    });
    let mut s = String::from("time [s],force_x [N],force_y [N],force_z [N],engaged_springs [1]");
    for n in &names {
        let _ = write!(s, ",{n}_area [m^2],{n}_normal_force [N],{n}_peak_pressure [Pa],{n}_cop_x [m],{n}_cop_z [m]");
    }
    s.push('\n');
    for f in &r.frames {
        let _ = write!(
            s,
            "{},{},{},{},{}",
            f.time, f.force.x, f.force.y, f.force.z, f.engaged
        );
        for g in &f.regions {
            let _ = write!(
                s,
                ",{},{},{},{},{}",
                g.area,
                g.normal_force,
                g.peak_pressure,
                g.centre_of_pressure.x,
                g.centre_of_pressure.z
            );
        }
        s.push('\n');
    }
    let path = out.join("replay.csv");
    write(&path, &s)?;
    let skipped = kin.len() - r.frames.len();
    if skipped > 0 {
        println!("{skipped} frames without tracked kinematics skipped");
    }
    let peak = r
        .frames
        .iter()
        .map(|f| f.force.y)
        .fold(f64::NEG_INFINITY, f64::max);
    println!(
        "replayed {} frames on {} (seated at {seat_load} N, SI offset {:.3} mm); peak axial contact force {:.1} N",
        r.frames.len(),
        imp.name,
        r.si_offset * 1e3,
        peak
    );
    println!("wrote {}", path.display());
    Ok(())
}

fn example(side: Side, noise_mm: f64, frames: usize, out: &Path) -> Result<()> {
    if !(noise_mm.is_finite() && noise_mm >= 0.0) || frames < 2 {
        return Err(Error::parameter(
            "lab example",
            "noise_mm/frames",
            format!("{noise_mm}/{frames}"),
            "noise >= 0 mm and at least 2 frames",
        ));
    }
    let t = synthetic_trial(side, frames, 100.0, noise_mm * 1e-3, 2024);
    mkdir(out)?;
    let trc = out.join("trial.trc");
    write_trc(&trc, &t.data, "mm")?;
    let set = out.join("markerset.toml");
    write(&set, &marker_set_toml(&t.markers))?;
    let mut s = String::from("time [s],tf_flexion [deg],tf_adduction [deg],tf_internal_rotation [deg],tf_lateral [m],tf_anterior [m],tf_superior [m]\n");
    for f in &t.truth {
        let k = f.tibiofemoral;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{}",
            f.time,
            k.flexion.to_degrees(),
            k.adduction.to_degrees(),
            k.internal_rotation.to_degrees(),
            k.lateral,
            k.anterior,
            k.superior
        );
    }
    let truth = out.join("truth.csv");
    write(&truth, &s)?;
    // Digitised femoral surface in a known pose, 0.1 mm wand noise.
    let mesh = implant_part("grand_challenge_dm", Part::Femoral)?.mesh;
    let pose = Pose::from_parts(
        Vec3::new(0.02, 0.85, 0.1).into(),
        crate::lab::rigid::from_euler_zyx(0.3, -0.1, 0.2),
    );
    let pts = sample_surface(&mesh, 300, 0.1e-3, 7);
    let mut p = String::from("x [mm],y [mm],z [mm]\n");
    for q in &pts {
        let q = pose * q;
        let _ = writeln!(p, "{},{},{}", q.x * 1e3, q.y * 1e3, q.z * 1e3);
    }
    let points = out.join("femoral_points.csv");
    write(&points, &p)?;
    let reg = out.join("femoral_truth.toml");
    write(
        &reg,
        &toml::to_string(&PoseFile::new(&pose))
            .map_err(|e| Error::numerical("toml", e.to_string()))?,
    )?;
    println!(
        "wrote {}, {}, {}, {} and {}",
        trc.display(),
        set.display(),
        truth.display(),
        points.display(),
        reg.display()
    );
    Ok(())
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map_or_else(|| "out".to_string(), |s| s.to_string_lossy().into_owned())
}

fn mkdir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
}

fn write(p: &Path, s: &str) -> Result<()> {
    std::fs::write(p, s).map_err(|e| Error::io(p, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_file_round_trip() {
        let p = Pose::from_parts(
            Vec3::new(0.1, -0.2, 0.3).into(),
            crate::lab::rigid::from_euler_zyx(0.4, 0.2, -0.1),
        );
        let f = PoseFile::new(&p);
        let back: PoseFile = toml::from_str(&toml::to_string(&f).unwrap()).unwrap();
        assert!(back.pose().rotation.angle_to(&p.rotation) < 1e-14);
    }
}
