//! Synthetic marker trials with known kinematics: the worked example of
//! `docs/toolkit.md` and the truth the end-to-end tests compare against.
//!
//! The femur is fixed in the lab (a bench rig) at a tilted pose; the tibia
//! and patella move by prescribed Grood-Suntay coordinates
//! ([`crate::lab::jcs::tibiofemoral_compose`]). Each segment carries a
//! 4-marker technical cluster (3 on the patella) and anatomical landmarks,
//! all given in the segment's anatomical frame (tkr implant frame for a
//! right knee: +X anterior, +Y superior, +Z lateral; mirrored in Z for a
//! left knee). The landmarks lie on the frame axes (symmetric medial and
//! lateral points, shaft points on the long axis), so the landmark frames are
//! exactly the frames the kinematics move. Optional Gaussian marker noise (deterministic xorshift
//! generator) is added to every marker, landmarks included.

use crate::lab::jcs::{
    patellofemoral_compose, tibiofemoral_compose, PatellofemoralAngles, Side, TibiofemoralAngles,
};
use crate::lab::trc::MarkerData;
use crate::lab::trial::{MarkerSet, SegmentSpec};
use crate::math::{rot_x, rot_y, Pose, Pt3, Rng, Vec3};

/// Known coordinates of one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TruthFrame {
    pub time: f64,
    pub tibiofemoral: TibiofemoralAngles,
    pub patellofemoral: PatellofemoralAngles,
}

/// A synthetic trial: the marker data, its marker set and the truth.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticTrial {
    pub data: MarkerData,
    pub markers: MarkerSet,
    pub truth: Vec<TruthFrame>,
    /// Femur pose in the lab (anatomical to lab).
    pub femur: Pose,
}

/// Knee coordinates at normalised time `s` in [0, 1]: flexion 0 to 90 deg,
/// coupled internal rotation, small varus oscillation, femoral rollback.
pub fn example_kinematics(s: f64) -> (TibiofemoralAngles, PatellofemoralAngles) {
    let d = f64::to_radians;
    let flex = d(90.0) * 0.5 * (1.0 - (std::f64::consts::PI * s).cos());
    let tf = TibiofemoralAngles {
        flexion: flex,
        adduction: d(2.0) * (2.0 * std::f64::consts::PI * s).sin(),
        internal_rotation: d(10.0) * flex / d(90.0),
        lateral: 0.001 * s,
        anterior: -0.006 * flex / d(90.0),
        superior: -0.032,
    };
    let pf = PatellofemoralAngles {
        flexion: 0.7 * flex,
        medial_spin: d(3.0) * flex / d(90.0),
        lateral_tilt: d(5.0) * flex / d(90.0),
        lateral: 0.002 * flex / d(90.0),
        anterior: 0.025 - 0.01 * flex / d(90.0),
        superior: 0.02 - 0.035 * flex / d(90.0),
    };
    (tf, pf)
}

type MarkerDef = (&'static str, [f64; 3]);

/// Markers of each segment in its anatomical frame (right knee), m.
const FEMUR: [MarkerDef; 7] = [
    ("F1", [0.05, 0.12, 0.06]),
    ("F2", [0.05, 0.20, 0.07]),
    ("F3", [0.09, 0.16, 0.05]),
    ("F4", [0.04, 0.17, 0.11]),
    ("FME", [0.0, 0.0, -0.041]),
    ("FLE", [0.0, 0.0, 0.041]),
    ("FSH", [0.0, 0.25, 0.0]),
];
const TIBIA: [MarkerDef; 7] = [
    ("T1", [0.06, -0.10, 0.05]),
    ("T2", [0.06, -0.18, 0.06]),
    ("T3", [0.10, -0.14, 0.04]),
    ("T4", [0.05, -0.15, 0.10]),
    ("TMC", [0.0, 0.0, -0.035]),
    ("TLC", [0.0, 0.0, 0.035]),
    ("TSH", [0.0, -0.30, 0.0]),
];
const PATELLA: [MarkerDef; 7] = [
    ("P1", [0.04, 0.01, 0.02]),
    ("P2", [0.05, -0.02, -0.015]),
    ("P3", [0.045, 0.03, -0.02]),
    ("PMB", [0.0, 0.0, -0.021]),
    ("PLB", [0.0, 0.0, 0.021]),
    ("PBASE", [0.0, 0.022, 0.0]),
    ("PAPEX", [0.0, -0.02, 0.0]),
];

fn spec(
    defs: &[MarkerDef],
    cluster: usize,
    proximal: Option<usize>,
    distal: Option<usize>,
    ml: (usize, usize),
) -> SegmentSpec {
    SegmentSpec {
        cluster: defs[..cluster].iter().map(|d| d.0.to_string()).collect(),
        medial: defs[ml.0].0.to_string(),
        lateral: defs[ml.1].0.to_string(),
        proximal: proximal.map(|i| defs[i].0.to_string()),
        distal: distal.map(|i| defs[i].0.to_string()),
    }
}

/// A trial of `frames` frames at `rate` Hz with marker noise `noise` m
/// (standard deviation per coordinate; 0 for exact data), seeded.
pub fn synthetic_trial(
    side: Side,
    frames: usize,
    rate: f64,
    noise: f64,
    seed: u64,
) -> SyntheticTrial {
    let s = side.sign();
    let femur = Pose::from_parts(Vec3::new(0.4, 0.9, 0.2).into(), rot_y(0.3) * rot_x(0.1));
    let mut rng = Rng::new(seed);
    let local = |def: &MarkerDef| Pt3::new(def.1[0], def.1[1], def.1[2] * s);
    let mut names = Vec::new();
    for d in FEMUR.iter().chain(&TIBIA).chain(&PATELLA) {
        names.push(d.0.to_string());
    }
    let mut positions = Vec::with_capacity(frames);
    let mut truth = Vec::with_capacity(frames);
    let mut time = Vec::with_capacity(frames);
    for f in 0..frames {
        let t = f as f64 / rate;
        let (tf, pf) = example_kinematics(f as f64 / (frames.max(2) - 1) as f64);
        let tibia = tibiofemoral_compose(&femur, &tf, side);
        let patella = patellofemoral_compose(&femur, &pf, side);
        let mut row = Vec::with_capacity(names.len());
        for (pose, defs) in [(&femur, &FEMUR), (&tibia, &TIBIA), (&patella, &PATELLA)] {
            for d in defs.iter() {
                let n = Vec3::new(rng.normal(), rng.normal(), rng.normal()) * noise;
                row.push(Some(pose * local(d) + n));
            }
        }
        positions.push(row);
        truth.push(TruthFrame {
            time: t,
            tibiofemoral: tf,
            patellofemoral: pf,
        });
        time.push(t);
    }
    let markers = MarkerSet {
        side,
        static_frame: 0,
        femur: spec(&FEMUR, 4, Some(6), None, (4, 5)),
        tibia: spec(&TIBIA, 4, None, Some(6), (4, 5)),
        patella: Some(spec(&PATELLA, 3, Some(5), Some(6), (3, 4))),
    };
    SyntheticTrial {
        data: MarkerData {
            rate,
            camera_rate: rate,
            names,
            frames: (1..=frames as u64).collect(),
            time,
            positions,
        },
        markers,
        truth,
        femur,
    }
}

/// The marker set as TOML text (the file format of [`MarkerSet`]).
pub fn marker_set_toml(m: &MarkerSet) -> String {
    let mut s = format!(
        "side = \"{}\"\nstatic_frame = {}\n",
        match m.side {
            Side::Right => "right",
            Side::Left => "left",
        },
        m.static_frame
    );
    let seg = |name: &str, p: &SegmentSpec| {
        let mut t = format!(
            "\n[{name}]\ncluster = {:?}\nmedial = {:?}\nlateral = {:?}\n",
            p.cluster, p.medial, p.lateral
        );
        if let Some(x) = &p.proximal {
            t.push_str(&format!("proximal = {x:?}\n"));
        }
        if let Some(x) = &p.distal {
            t.push_str(&format!("distal = {x:?}\n"));
        }
        t
    };
    s.push_str(&seg("femur", &m.femur));
    s.push_str(&seg("tibia", &m.tibia));
    if let Some(p) = &m.patella {
        s.push_str(&seg("patella", p));
    }
    s
}

/// `n` points uniformly distributed over a mesh's surface (triangles chosen
/// by area, uniform barycentric coordinates), each moved by Gaussian noise of
/// standard deviation `noise` m per coordinate: a simulated wand digitisation.
pub fn sample_surface(mesh: &crate::geometry::Mesh, n: usize, noise: f64, seed: u64) -> Vec<Pt3> {
    let mut rng = Rng::new(seed);
    let areas = mesh.face_areas();
    let total: f64 = areas.iter().sum();
    let mut cum = Vec::with_capacity(areas.len());
    let mut s = 0.0;
    for a in areas {
        s += a / total;
        cum.push(s);
    }
    (0..n)
        .map(|_| {
            let u = rng.uniform();
            let t = cum.partition_point(|c| *c < u).min(areas.len() - 1);
            let [a, b, c] = mesh.triangle(t);
            let (mut r1, mut r2) = (rng.uniform(), rng.uniform());
            if r1 + r2 > 1.0 {
                r1 = 1.0 - r1;
                r2 = 1.0 - r2;
            }
            let e = Vec3::new(rng.normal(), rng.normal(), rng.normal()) * noise;
            a + (b - a) * r1 + (c - a) * r2 + e
        })
        .collect()
}
