//! Small geometric types shared by the engine: poses, velocities, wrenches.
//!
//! A pose maps body-local coordinates to world coordinates:
//! `x_world = R x_local + t`. Velocities are given in the world frame: linear
//! velocity of the body origin and angular velocity.

use nalgebra::{Isometry3, Point3, Vector3};

pub type Vec3 = Vector3<f64>;
pub type Pt3 = Point3<f64>;
pub type Pose = Isometry3<f64>;
pub type Mat6 = nalgebra::Matrix6<f64>;

/// Rigid-body velocity in the world frame: `v` of the body origin, `w` angular.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Velocity {
    pub v: Vec3,
    pub w: Vec3,
}

impl Velocity {
    pub const ZERO: Velocity = Velocity {
        v: Vector3::new(0.0, 0.0, 0.0),
        w: Vector3::new(0.0, 0.0, 0.0),
    };

    /// Velocity of the body-fixed material point currently at world `p`,
    /// for a body whose origin is at world `origin`.
    #[inline]
    pub fn at(&self, origin: &Pt3, p: &Pt3) -> Vec3 {
        self.v + self.w.cross(&(p - origin))
    }
}

/// Force and moment, the moment taken about a stated point.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    pub force: Vec3,
    pub moment: Vec3,
}

/// Rotation about the body x/y/z axis by an angle in radians.
pub fn rot_x(a: f64) -> nalgebra::UnitQuaternion<f64> {
    nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)
}
pub fn rot_y(a: f64) -> nalgebra::UnitQuaternion<f64> {
    nalgebra::UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a)
}
pub fn rot_z(a: f64) -> nalgebra::UnitQuaternion<f64> {
    nalgebra::UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
}

/// A small deterministic generator (xorshift64*): the same sequence on every
/// machine and thread count, for synthetic lab data and tests. Not for
/// cryptography.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed` (0, which would stay 0, is taken as 1).
    pub fn new(seed: u64) -> Rng {
        Rng(seed.max(1))
    }

    /// Uniform in the open interval (0, 1).
    pub fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        ((self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
    }

    /// A vector of three independent normals times `s`.
    pub fn vec(&mut self, s: f64) -> Vec3 {
        Vec3::new(self.normal(), self.normal(), self.normal()) * s
    }
}
