//! Simple analytic shapes as meshes: flat plates and spherical caps, used by
//! the closed-form contact checks (tests, benches, `tkr` self-checks).

use crate::error::Result;
use crate::geometry::Mesh;
use crate::math::Pt3;

/// A flat rectangular plate in the plane y = 0, centred on the origin,
/// `lx` by `lz` metres, split into `nx` by `nz` squares of two triangles,
/// normals +Y.
pub fn plate(lx: f64, lz: f64, nx: usize, nz: usize) -> Result<Mesh> {
    let mut v = Vec::with_capacity((nx + 1) * (nz + 1));
    for j in 0..=nz {
        for i in 0..=nx {
            v.push(Pt3::new(
                -0.5 * lx + lx * i as f64 / nx as f64,
                0.0,
                -0.5 * lz + lz * j as f64 / nz as f64,
            ));
        }
    }
    let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut t = Vec::with_capacity(2 * nx * nz);
    for j in 0..nz {
        for i in 0..nx {
            // (x, z) counter-clockwise seen from +Y is x -> -z; wind for +Y normals.
            t.push([id(i, j), id(i, j + 1), id(i + 1, j)]);
            t.push([id(i + 1, j), id(i, j + 1), id(i + 1, j + 1)]);
        }
    }
    Mesh::new(format!("plate {lx} x {lz} m"), v, t)
}

/// The lower cap of a sphere of radius `r` centred on the origin, up to the
/// polar half-angle `half_angle` (< 50 deg) from the -Y pole, as a cube-sphere
/// grid of `n` by `n` squares; normals point away from the centre.
pub fn sphere_cap(r: f64, half_angle: f64, n: usize) -> Result<Mesh> {
    let h = half_angle.tan();
    let mut v = Vec::with_capacity((n + 1) * (n + 1));
    for j in 0..=n {
        for i in 0..=n {
            let u = h * (2.0 * i as f64 / n as f64 - 1.0);
            let w = h * (2.0 * j as f64 / n as f64 - 1.0);
            let d = nalgebra::Vector3::new(u, -1.0, w).normalize();
            v.push(Pt3::from(d * r));
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut t = Vec::with_capacity(2 * n * n);
    for j in 0..n {
        for i in 0..n {
            t.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
            t.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    Mesh::new(format!("sphere cap r = {r} m"), v, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plate_faces_up_and_cap_faces_out() {
        let p = plate(0.01, 0.02, 4, 8).unwrap();
        assert!((p.total_area() - 2e-4).abs() < 1e-15);
        assert!(p.mean_normal().y > 0.0);
        let c = sphere_cap(0.02, 0.5, 20).unwrap();
        assert!(c.mean_normal().y < 0.0);
        for (t, n) in c.face_normals().iter().enumerate() {
            assert!(n.dot(&c.centroid(t).coords) > 0.0, "outward normal");
        }
    }
}
