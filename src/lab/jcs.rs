//! Anatomical segment frames from landmarks and the joint coordinate system
//! of Grood and Suntay (1983) for the tibiofemoral and patellofemoral joints.
//!
//! Segment frames (every segment, both sides): origin at the midpoint of the
//! medial and lateral landmarks; +Y along the long axis from the distal to
//! the proximal landmark; +Z towards the subject's right (from the medial to
//! the lateral landmark on a right knee, lateral to medial on a left knee);
//! +X = Y x Z, anterior; Z is re-orthogonalised as X x Y. This is the tkr
//! implant frame for a right knee (+X anterior, +Y superior, +Z lateral).
//!
//! * Femur: medial and lateral epicondyles; distal = epicondylar midpoint,
//!   proximal = a proximal shaft point (or the hip centre).
//! * Tibia: medial and lateral plateau (condyle) points; distal = a distal
//!   shaft point (or the ankle centre), proximal = the plateau midpoint.
//! * Patella: medial and lateral border points; distal = apex (inferior
//!   pole), proximal = base (superior pole); +X points out of the anterior
//!   surface.
//!
//! Joint coordinate system (distal segment D relative to proximal segment P,
//! the femur for both joints): `e1` = P's +Z (flexion axis, fixed in P),
//! `e3` = D's +Y (long axis, fixed in D), `e2 = e3 x e1 / |.|` (floating,
//! anterior). The relative rotation is the Cardan sequence
//! `R_P^T R_D = Rz(a) Rx(b) Ry(c)` (about e1, then e2, then e3). Reported,
//! with signs chosen so that they mean the same on both sides (s = +1 right,
//! -1 left):
//!
//! * tibiofemoral: flexion = -a (tibia's distal end moves posterior);
//!   adduction (varus) = s b (distal end moves medially);
//!   internal rotation = s c (tibia's anterior turns medially).
//! * patellofemoral: flexion = -a (apex moves posterior, with the knee);
//!   medial spin = s b (rotation about the floating AP axis, apex moving
//!   medially); lateral tilt = -s c (about the patellar long axis, the
//!   lateral border moving posterior).
//!
//! Translations: the origin offset `H = O_D - O_P` in the (non-orthogonal)
//! JCS basis, `H = q1 e1 + q2 e2 + q3 e3` (so composition is exact);
//! lateral = s q1 (D moves laterally), anterior = q2, superior = q3.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use crate::error::{Error, Result};
use crate::math::{rot_x, rot_y, rot_z, Pose, Pt3, Vec3};

/// Which knee: decides which way medial is and the signs of the
/// side-dependent coordinates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Side {
    Right,
    Left,
}

impl Side {
    /// +1 for a right knee, -1 for a left knee.
    pub fn sign(self) -> f64 {
        match self {
            Side::Right => 1.0,
            Side::Left => -1.0,
        }
    }
}

/// Landmarks of one segment in lab coordinates (m).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Landmarks {
    pub medial: Pt3,
    pub lateral: Pt3,
    pub distal: Pt3,
    pub proximal: Pt3,
}

/// Segment frame (anatomical to lab) from landmarks; see the module header.
pub fn segment_frame(l: &Landmarks, side: Side) -> Result<Pose> {
    let ctx = "anatomical frame";
    let origin = Pt3::from((l.medial.coords + l.lateral.coords) * 0.5);
    let long = l.proximal - l.distal;
    let ml = (l.lateral - l.medial) * side.sign();
    if long.norm() < 1e-6 || ml.norm() < 1e-6 {
        return Err(Error::parameter(
            ctx,
            "landmarks",
            format!(
                "long axis {:.3e} m, medial-lateral {:.3e} m",
                long.norm(),
                ml.norm()
            ),
            "distinct landmarks (at least 1 um apart)",
        ));
    }
    let y = long.normalize();
    let x = y.cross(&ml);
    if x.norm() < 1e-3 * ml.norm() {
        return Err(Error::parameter(
            ctx,
            "landmarks",
            "medial-lateral line parallel to the long axis",
            "a medial-lateral line across the long axis",
        ));
    }
    let x = x.normalize();
    let z = x.cross(&y);
    let r = Matrix3::from_columns(&[x, y, z]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Pose::from_parts(origin.into(), rot))
}

/// Raw JCS coordinates (angles in rad, translations in m) before the
/// side-dependent naming: `R_P^T R_D = Rz(a) Rx(b) Ry(c)`, `H = q e`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JcsRaw {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub q: Vec3,
}

/// Decompose the pose of D relative to P into JCS coordinates.
pub fn jcs_decompose(prox: &Pose, dist: &Pose) -> Result<JcsRaw> {
    let rel = prox.rotation.inverse() * dist.rotation;
    let m = rel.to_rotation_matrix().into_inner();
    // Rz(a) Rx(b) Ry(c) = [., -sa cb, .; ., ca cb, .; -cb sc, sb, cb cc]
    let sb = m[(2, 1)].clamp(-1.0, 1.0);
    let b = sb.asin();
    if b.cos() < 1e-9 {
        return Err(Error::numerical(
            "Grood-Suntay",
            "the flexion axis and the distal long axis are parallel (ab/adduction of 90 deg): the floating axis is undefined",
        ));
    }
    let a = (-m[(0, 1)]).atan2(m[(1, 1)]);
    let c = (-m[(2, 0)]).atan2(m[(2, 2)]);
    let e1 = prox.rotation * Vec3::z();
    let e3 = dist.rotation * Vec3::y();
    let e2 = e3.cross(&e1).normalize();
    let basis = Matrix3::from_columns(&[e1, e2, e3]);
    let h = dist.translation.vector - prox.translation.vector;
    let q = basis.lu().solve(&h).ok_or_else(|| {
        Error::numerical("Grood-Suntay", "singular JCS basis for the translations")
    })?;
    Ok(JcsRaw { a, b, c, q })
}

/// Pose of D from the pose of P and raw JCS coordinates (inverse of
/// [`jcs_decompose`]).
pub fn jcs_compose(prox: &Pose, raw: &JcsRaw) -> Pose {
    let rot = prox.rotation * rot_z(raw.a) * rot_x(raw.b) * rot_y(raw.c);
    let e1 = prox.rotation * Vec3::z();
    let e3 = rot * Vec3::y();
    let e2 = e3.cross(&e1).normalize();
    let t = prox.translation.vector + e1 * raw.q.x + e2 * raw.q.y + e3 * raw.q.z;
    Pose::from_parts(t.into(), rot)
}

/// Tibiofemoral coordinates (rad, m); signs as in the module header.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TibiofemoralAngles {
    pub flexion: f64,
    pub adduction: f64,
    pub internal_rotation: f64,
    pub lateral: f64,
    pub anterior: f64,
    pub superior: f64,
}

/// Patellofemoral coordinates (rad, m); signs as in the module header.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatellofemoralAngles {
    pub flexion: f64,
    pub medial_spin: f64,
    pub lateral_tilt: f64,
    pub lateral: f64,
    pub anterior: f64,
    pub superior: f64,
}

/// Grood-Suntay angles and translations of the tibia relative to the femur.
pub fn tibiofemoral(femur: &Pose, tibia: &Pose, side: Side) -> Result<TibiofemoralAngles> {
    let r = jcs_decompose(femur, tibia)?;
    let s = side.sign();
    Ok(TibiofemoralAngles {
        flexion: -r.a,
        adduction: s * r.b,
        internal_rotation: s * r.c,
        lateral: s * r.q.x,
        anterior: r.q.y,
        superior: r.q.z,
    })
}

/// Tibia pose from the femur pose and tibiofemoral coordinates.
pub fn tibiofemoral_compose(femur: &Pose, k: &TibiofemoralAngles, side: Side) -> Pose {
    let s = side.sign();
    jcs_compose(
        femur,
        &JcsRaw {
            a: -k.flexion,
            b: s * k.adduction,
            c: s * k.internal_rotation,
            q: Vec3::new(s * k.lateral, k.anterior, k.superior),
        },
    )
}

/// Grood-Suntay angles and translations of the patella relative to the femur.
pub fn patellofemoral(femur: &Pose, patella: &Pose, side: Side) -> Result<PatellofemoralAngles> {
    let r = jcs_decompose(femur, patella)?;
    let s = side.sign();
    Ok(PatellofemoralAngles {
        flexion: -r.a,
        medial_spin: s * r.b,
        lateral_tilt: -s * r.c,
        lateral: s * r.q.x,
        anterior: r.q.y,
        superior: r.q.z,
    })
}

/// Patella pose from the femur pose and patellofemoral coordinates.
pub fn patellofemoral_compose(femur: &Pose, k: &PatellofemoralAngles, side: Side) -> Pose {
    let s = side.sign();
    jcs_compose(
        femur,
        &JcsRaw {
            a: -k.flexion,
            b: s * k.medial_spin,
            c: -s * k.lateral_tilt,
            q: Vec3::new(s * k.lateral, k.anterior, k.superior),
        },
    )
}
