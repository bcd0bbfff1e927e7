//! Joint angles of a marker trial: a marker set (clusters and landmarks per
//! segment, read from TOML), anatomical frames defined in a static frame,
//! cluster tracking through the trial and Grood-Suntay coordinates of the
//! tibiofemoral and (optionally) patellofemoral joints per frame.
//!
//! Method: in the static frame, each segment's anatomical frame A0 is built
//! from its landmarks ([`crate::lab::jcs::segment_frame`]) and its cluster
//! markers are stored in that frame (`p_local = A0^-1 q`). In every frame the
//! cluster fit ([`crate::lab::rigid::fit_rigid`]) then gives the anatomical
//! frame directly. Landmark markers need only be visible in the static
//! frame; a frame with fewer than three cluster markers of a segment gives
//! NaN coordinates for the joints that segment belongs to.
//!
//! Marker-set file (names are marker names in the .trc):
//!
//! ```toml
//! side = "right"          # or "left"
//! static_frame = 0        # 0-based row of the .trc used as the static trial
//! [femur]
//! cluster = ["F1", "F2", "F3", "F4"]
//! medial = "FME"          # medial epicondyle
//! lateral = "FLE"         # lateral epicondyle
//! proximal = "FSH"        # proximal shaft point; distal omitted = the epicondylar midpoint
//! [tibia]
//! cluster = ["T1", "T2", "T3", "T4"]
//! medial = "TMC"
//! lateral = "TLC"
//! distal = "TSH"          # distal shaft point; proximal omitted = the plateau midpoint
//! [patella]               # optional
//! cluster = ["P1", "P2", "P3"]
//! medial = "PMB"
//! lateral = "PLB"
//! proximal = "PBASE"
//! distal = "PAPEX"
//! ```

use std::path::Path;

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::lab::jcs::{patellofemoral, segment_frame, tibiofemoral, Landmarks, Side};
use crate::lab::rigid::{track_cluster, Cluster, ClusterTrack};
use crate::lab::trc::{MarkerData, MotionTable};
use crate::math::{Pose, Pt3};

/// One segment of a marker set.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SegmentSpec {
    /// Technical cluster markers (at least three, not collinear).
    pub cluster: Vec<String>,
    pub medial: String,
    pub lateral: String,
    /// Proximal landmark; omitted = midpoint of medial and lateral.
    #[serde(default)]
    pub proximal: Option<String>,
    /// Distal landmark; omitted = midpoint of medial and lateral.
    #[serde(default)]
    pub distal: Option<String>,
}

fn side_default() -> Side {
    Side::Right
}

/// A marker set: which markers make each segment.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MarkerSet {
    #[serde(default = "side_default", deserialize_with = "de_side")]
    pub side: Side,
    #[serde(default)]
    pub static_frame: usize,
    pub femur: SegmentSpec,
    pub tibia: SegmentSpec,
    #[serde(default)]
    pub patella: Option<SegmentSpec>,
}

fn de_side<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Side, D::Error> {
    let s = String::deserialize(d)?;
    match s.as_str() {
        "right" => Ok(Side::Right),
        "left" => Ok(Side::Left),
        other => Err(serde::de::Error::custom(format!(
            "side `{other}`: expected \"right\" or \"left\""
        ))),
    }
}

impl MarkerSet {
    /// Parse a marker-set TOML; `file` names it in errors.
    pub fn from_toml(text: &str, file: &str) -> Result<MarkerSet> {
        toml::from_str(text).map_err(|e| Error::Model {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })
    }

    pub fn load(path: &Path) -> Result<MarkerSet> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        MarkerSet::from_toml(&text, &path.display().to_string())
    }
}

/// Anatomical frame of a segment in the static frame and its cluster in that frame.
fn anatomical_cluster(
    data: &MarkerData,
    spec: &SegmentSpec,
    name: &str,
    side: Side,
    frame: usize,
) -> Result<Cluster> {
    let ctx = format!("segment `{name}` in the static frame {frame}");
    if frame >= data.num_frames() {
        return Err(Error::parameter(
            &ctx,
            "static_frame",
            frame,
            format!("a row below {}", data.num_frames()),
        ));
    }
    let at = |m: &str| -> Result<Pt3> {
        let i = data.require_marker(m, &ctx)?;
        data.positions[frame][i].ok_or_else(|| {
            Error::parameter(
                &ctx,
                format!("marker `{m}`"),
                "missing",
                "visible in the static frame",
            )
        })
    };
    let medial = at(&spec.medial)?;
    let lateral = at(&spec.lateral)?;
    let mid = Pt3::from((medial.coords + lateral.coords) * 0.5);
    let (proximal, distal) = match (&spec.proximal, &spec.distal) {
        (Some(p), Some(d)) => (at(p)?, at(d)?),
        (Some(p), None) => (at(p)?, mid),
        (None, Some(d)) => (mid, at(d)?),
        (None, None) => {
            return Err(Error::parameter(
                &ctx,
                "proximal/distal",
                "both omitted",
                "a proximal or a distal landmark (or both) for the long axis",
            ))
        }
    };
    let frame0 = segment_frame(
        &Landmarks {
            medial,
            lateral,
            distal,
            proximal,
        },
        side,
    )
    .map_err(|e| e.context(ctx.clone()))?;
    let inv = frame0.inverse();
    let mut local = Vec::with_capacity(spec.cluster.len());
    for m in &spec.cluster {
        local.push(inv * at(m)?);
    }
    let c = Cluster {
        name: name.to_string(),
        markers: spec.cluster.clone(),
        local,
    };
    // Fit once to reject degenerate clusters here, with the segment named.
    crate::lab::rigid::fit_rigid(&c.local, &c.local, None)
        .map_err(|e| e.context(format!("cluster of segment `{name}`")))?;
    Ok(c)
}

/// Joint coordinates per frame (NaN where a segment is not tracked).
#[derive(Clone, Debug, PartialEq)]
pub struct JointAngles {
    pub time: Vec<f64>,
    /// Column labels without units (`tf_flexion`, ...).
    pub labels: Vec<String>,
    /// Unit of each label (`rad` or `m`).
    pub units: Vec<&'static str>,
    /// `rows[frame][column]`.
    pub rows: Vec<Vec<f64>>,
    /// Frames where each segment had fewer than three visible cluster markers.
    pub missing: Vec<(String, Vec<usize>)>,
}

impl JointAngles {
    /// As an OpenSim motion table (angles in degrees, translations in m).
    pub fn to_motion_table(&self, name: &str) -> MotionTable {
        let mut labels = vec!["time".to_string()];
        labels.extend(self.labels.iter().cloned());
        let rows = self
            .rows
            .iter()
            .zip(&self.time)
            .map(|(r, t)| {
                let mut row = vec![*t];
                row.extend(r.iter().zip(&self.units).map(|(v, u)| {
                    if *u == "rad" {
                        v.to_degrees()
                    } else {
                        *v
                    }
                }));
                row
            })
            .collect();
        MotionTable {
            name: name.to_string(),
            labels,
            rows,
            in_degrees: true,
        }
    }
}

/// Anatomical frame (anatomical to lab) of each segment per frame.
#[derive(Clone, Debug, PartialEq)]
pub struct SegmentTracks {
    pub femur: ClusterTrack,
    pub tibia: ClusterTrack,
    pub patella: Option<ClusterTrack>,
}

/// Track every segment of the marker set through the trial.
pub fn segment_tracks(data: &MarkerData, set: &MarkerSet) -> Result<SegmentTracks> {
    let fr = set.static_frame;
    let femur = anatomical_cluster(data, &set.femur, "femur", set.side, fr)?;
    let tibia = anatomical_cluster(data, &set.tibia, "tibia", set.side, fr)?;
    let patella = match &set.patella {
        Some(p) => Some(track_cluster(
            data,
            &anatomical_cluster(data, p, "patella", set.side, fr)?,
        )?),
        None => None,
    };
    Ok(SegmentTracks {
        femur: track_cluster(data, &femur)?,
        tibia: track_cluster(data, &tibia)?,
        patella,
    })
}

/// Grood-Suntay coordinates of the knee (and patella) through a trial.
pub fn joint_angles(data: &MarkerData, set: &MarkerSet) -> Result<JointAngles> {
    let SegmentTracks {
        femur: tf,
        tibia: tt,
        patella: tp,
    } = segment_tracks(data, set)?;
    let mut labels: Vec<String> = [
        "tf_flexion",
        "tf_adduction",
        "tf_internal_rotation",
        "tf_lateral",
        "tf_anterior",
        "tf_superior",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut units = vec!["rad", "rad", "rad", "m", "m", "m"];
    if tp.is_some() {
        labels.extend(
            [
                "pf_flexion",
                "pf_medial_spin",
                "pf_lateral_tilt",
                "pf_lateral",
                "pf_anterior",
                "pf_superior",
            ]
            .iter()
            .map(|s| s.to_string()),
        );
        units.extend(["rad", "rad", "rad", "m", "m", "m"]);
    }
    let nan6 = [f64::NAN; 6];
    let mut rows = Vec::with_capacity(data.num_frames());
    for f in 0..data.num_frames() {
        let pair = |a: &Option<Pose>, b: &Option<Pose>| a.zip(*b);
        let mut row = Vec::with_capacity(labels.len());
        match pair(&tf.poses[f], &tt.poses[f]) {
            Some((pf, pt)) => {
                let k = tibiofemoral(&pf, &pt, set.side)
                    .map_err(|e| e.context(format!("frame {f}")))?;
                row.extend([
                    k.flexion,
                    k.adduction,
                    k.internal_rotation,
                    k.lateral,
                    k.anterior,
                    k.superior,
                ]);
            }
            None => row.extend(nan6),
        }
        if let Some(tp) = &tp {
            match pair(&tf.poses[f], &tp.poses[f]) {
                Some((pf, pp)) => {
                    let k = patellofemoral(&pf, &pp, set.side)
                        .map_err(|e| e.context(format!("frame {f}")))?;
                    row.extend([
                        k.flexion,
                        k.medial_spin,
                        k.lateral_tilt,
                        k.lateral,
                        k.anterior,
                        k.superior,
                    ]);
                }
                None => row.extend(nan6),
            }
        }
        rows.push(row);
    }
    let mut missing = vec![
        ("femur".to_string(), tf.missing_frames),
        ("tibia".to_string(), tt.missing_frames),
    ];
    if let Some(tp) = tp {
        missing.push(("patella".to_string(), tp.missing_frames));
    }
    Ok(JointAngles {
        time: data.time.clone(),
        labels,
        units,
        rows,
        missing,
    })
}
