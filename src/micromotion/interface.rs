//! The compliant bone-implant interface: a bonded elastic foundation of
//! springs on every cut plane and along the pegs, its 6x6 stiffness about the
//! component origin, and the small rigid motion of the component under a
//! load.
//!
//! Spring constants (docs/micromotion.md):
//! * a cut plane of area `A` has the translational stiffness of a rigid flat
//!   punch of the same area on an elastic half-space, normal
//!   `K_n = 2 E* a` (Boussinesq) and tangential `K_t = 8 G a / (2 - nu)`
//!   (Mindlin), with `a = sqrt(A / pi)`, `E* = E / (1 - nu^2)`,
//!   `G = E / (2 (1 + nu))`; spread evenly over the plane's grid of springs,
//!   whose lever arms then give the rotational stiffness;
//! * a peg is a rigid pile in the bone: lateral subgrade modulus per length
//!   `0.65 (E d^4 / (E_p I_p))^(1/12) E*` (Vesic 1961) with `E_p` of CoCr,
//!   axial shaft stiffness per length `2 pi G / ln(2 r_m / d)` with
//!   `r_m = 2.5 L (1 - nu)` (Randolph and Wroth 1978).
//!
//! Small displacements: a point `p` of the component moves by
//! `u + theta x p`; the component's pose is `(u, exp(theta))`.

use nalgebra::{Matrix3, Matrix6, Vector6};

use crate::error::{Error, Result};
use crate::math::{Pose, Pt3, Vec3, Wrench};
use crate::micromotion::design::FixationDesign;

/// Young's modulus of the pegs (CoCr), Pa, for Vesic's relative-stiffness term.
pub const PEG_MODULUS: f64 = 210e9;

/// One interface spring: a point on the component with a 3x3 stiffness
/// `kn n n^T + kt (I - n n^T)` (N/m), `n` the normal (or the peg axis).
#[derive(Clone, Debug, PartialEq)]
pub struct InterfaceSpring {
    pub point: Pt3,
    pub normal: Vec3,
    pub kn: f64,
    pub kt: f64,
    /// Area (planes, m^2) or length (pegs, m) the spring stands for.
    pub measure: f64,
    /// Index into [`Interface::planes`], or `None` for a peg.
    pub plane: Option<usize>,
}

impl InterfaceSpring {
    pub fn matrix(&self) -> Matrix3<f64> {
        let nn = self.normal * self.normal.transpose();
        nn * self.kn + (Matrix3::identity() - nn) * self.kt
    }
}

/// A cut plane of the interface with its sample points.
#[derive(Clone, Debug, PartialEq)]
pub struct InterfacePlane {
    pub name: String,
    pub area: f64,
    pub normal: Vec3,
    /// Translational stiffness of the plane: normal and tangential, N/m.
    pub kn: f64,
    pub kt: f64,
    /// Points where micromotion is reported (the lab's digitised points).
    pub samples: Vec<Pt3>,
}

/// The assembled interface of a design.
#[derive(Clone, Debug)]
pub struct Interface {
    pub planes: Vec<InterfacePlane>,
    pub springs: Vec<InterfaceSpring>,
    /// Stiffness about the component origin for the twist `[u; theta]`
    /// against the wrench `[F; M]` (N/m, N, N m/rad).
    pub stiffness: Matrix6<f64>,
    factor: nalgebra::Cholesky<f64, nalgebra::U6>,
}

/// `J` of a point: displacement `u + theta x p = [I, -[p]x] [u; theta]`.
fn point_jacobian(p: &Pt3) -> nalgebra::Matrix3x6<f64> {
    let mut j = nalgebra::Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&Matrix3::identity());
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(-p.coords.cross_matrix()));
    j
}

impl Interface {
    /// Build the springs of every plane and peg of `design` at its grid
    /// spacing.
    pub fn build(design: &FixationDesign) -> Result<Interface> {
        Interface::build_with_spacing(design, design.spacing)
    }

    /// [`Interface::build`] at another grid spacing (refinement studies).
    pub fn build_with_spacing(design: &FixationDesign, spacing: f64) -> Result<Interface> {
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::parameter(
                &design.name,
                "spacing",
                spacing,
                "a positive grid spacing in m",
            ));
        }
        let b = design.bone;
        let nu = b.poisson;
        let e_star = b.modulus / (1.0 - nu * nu);
        let g = b.modulus / (2.0 * (1.0 + nu));
        let mut planes = Vec::with_capacity(design.planes.len());
        let mut springs = Vec::new();
        for (k, p) in design.planes.iter().enumerate() {
            let area = p.area();
            let a = (area / std::f64::consts::PI).sqrt();
            let kn = 2.0 * e_star * a;
            let kt = 8.0 * g * a / (2.0 - nu);
            let nl = (p.length() / spacing).ceil().max(1.0) as usize;
            let nw = (p.width() / spacing).ceil().max(1.0) as usize;
            let n = (nl * nw) as f64;
            let normal = p.normal();
            for i in 0..nl {
                for j in 0..nw {
                    springs.push(InterfaceSpring {
                        point: p.point((i as f64 + 0.5) / nl as f64, (j as f64 + 0.5) / nw as f64),
                        normal,
                        kn: kn / n,
                        kt: kt / n,
                        measure: area / n,
                        plane: Some(k),
                    });
                }
            }
            planes.push(InterfacePlane {
                name: p.name.clone(),
                area,
                normal,
                kn,
                kt,
                samples: p.sample_points(design.samples_per_side),
            });
        }
        for peg in &design.pegs {
            let m = (peg.length / spacing).ceil().max(1.0) as usize;
            let dl = peg.length / m as f64;
            let r_m = 2.5 * peg.length * (1.0 - nu);
            for i in 0..m {
                let s = (i as f64 + 0.5) / m as f64;
                let d = peg.base_diameter + s * (peg.tip_diameter - peg.base_diameter);
                let inertia = std::f64::consts::PI * d.powi(4) / 64.0;
                let lateral = 0.65
                    * (b.modulus * d.powi(4) / (PEG_MODULUS * inertia)).powf(1.0 / 12.0)
                    * e_star;
                let zeta = (2.0 * r_m / d).ln().max(1.0);
                let axial = 2.0 * std::f64::consts::PI * g / zeta;
                springs.push(InterfaceSpring {
                    point: Pt3::new(peg.x, design.cuts.distal_y + s * peg.length, peg.z),
                    normal: Vec3::y(),
                    kn: axial * dl,
                    kt: lateral * dl,
                    measure: dl,
                    plane: None,
                });
            }
        }
        let mut stiffness = Matrix6::zeros();
        for s in &springs {
            let j = point_jacobian(&s.point);
            stiffness += j.transpose() * s.matrix() * j;
        }
        let factor = stiffness.cholesky().ok_or_else(|| {
            Error::numerical(
                format!("fixation design `{}`", design.name),
                "the interface stiffness is not positive definite (cut planes that do not constrain all six motions)",
            )
        })?;
        Ok(Interface {
            planes,
            springs,
            stiffness,
            factor,
        })
    }

    /// The twist `[u; theta]` (m, rad) of the component under the wrench on
    /// it (force, and moment about the component origin, component frame).
    pub fn displacement(&self, w: &Wrench) -> Vector6<f64> {
        let rhs = Vector6::new(
            w.force.x, w.force.y, w.force.z, w.moment.x, w.moment.y, w.moment.z,
        );
        self.factor.solve(&rhs)
    }

    /// The component pose relative to the bone for a twist.
    pub fn pose(x: &Vector6<f64>) -> Pose {
        Pose::from_parts(
            Vec3::new(x[0], x[1], x[2]).into(),
            nalgebra::UnitQuaternion::from_scaled_axis(Vec3::new(x[3], x[4], x[5])),
        )
    }

    /// Force of every spring on the component (N) for a twist: `-K_i J_i x`.
    pub fn spring_forces(&self, x: &Vector6<f64>) -> Vec<Vec3> {
        self.springs
            .iter()
            .map(|s| -(s.matrix() * (point_jacobian(&s.point) * x)))
            .collect()
    }

    /// Largest normal stress (Pa, compressive or tensile) per plane for a
    /// twist: the normal spring force over the area it stands for.
    pub fn peak_normal_stress(&self, x: &Vector6<f64>) -> Vec<f64> {
        let mut out = vec![0.0f64; self.planes.len()];
        for s in &self.springs {
            if let Some(k) = s.plane {
                let d = point_jacobian(&s.point) * x;
                let sigma = (s.kn * d.dot(&s.normal)).abs() / s.measure;
                out[k] = out[k].max(sigma);
            }
        }
        out
    }
}
