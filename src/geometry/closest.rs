//! Closest point on a triangle (Ericson, Real-Time Collision Detection,
//! section 5.1.5): the one routine every exact distance query in tkr uses.

use crate::math::Vec3;

/// Voronoi region of the closest point: the face, edge k (corners k, k+1)
/// or corner k.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TriangleRegion {
    Face,
    Edge(usize),
    Vertex(usize),
}

/// Closest point to `p` on the triangle with corner `a` and edges `ab`, `ac`,
/// and the region it lies in. The face case returns `p` minus its offset
/// along `n` (the unit normal), which keeps the face distance exact.
#[inline]
pub fn closest_on_triangle(
    a: &Vec3,
    ab: &Vec3,
    ac: &Vec3,
    n: &Vec3,
    p: &Vec3,
) -> (TriangleRegion, Vec3) {
    let ap = p - a;
    let d1 = ab.dot(&ap);
    let d2 = ac.dot(&ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return (TriangleRegion::Vertex(0), *a);
    }
    let bp = ap - ab;
    let d3 = ab.dot(&bp);
    let d4 = ac.dot(&bp);
    if d3 >= 0.0 && d4 <= d3 {
        return (TriangleRegion::Vertex(1), a + ab);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return (TriangleRegion::Edge(0), a + ab * (d1 / (d1 - d3)));
    }
    let cp = ap - ac;
    let d5 = ab.dot(&cp);
    let d6 = ac.dot(&cp);
    if d6 >= 0.0 && d5 <= d6 {
        return (TriangleRegion::Vertex(2), a + ac);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return (TriangleRegion::Edge(2), a + ac * (d2 / (d2 - d6)));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return (TriangleRegion::Edge(1), a + ab + (ac - ab) * w);
    }
    (TriangleRegion::Face, p - n * ap.dot(n))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_of_a_unit_triangle() {
        let (a, ab, ac, n) = (Vec3::zeros(), Vec3::x(), Vec3::y(), Vec3::z());
        let q = |x, y, z| closest_on_triangle(&a, &ab, &ac, &n, &Vec3::new(x, y, z));
        assert_eq!(
            q(0.2, 0.2, 1.0),
            (TriangleRegion::Face, Vec3::new(0.2, 0.2, 0.0))
        );
        assert_eq!(q(-1.0, -1.0, 0.0).0, TriangleRegion::Vertex(0));
        assert_eq!(q(2.0, -0.1, 0.0).0, TriangleRegion::Vertex(1));
        assert_eq!(
            q(0.5, -1.0, 0.0),
            (TriangleRegion::Edge(0), Vec3::new(0.5, 0.0, 0.0))
        );
        assert_eq!(
            q(1.0, 1.0, 0.0),
            (TriangleRegion::Edge(1), Vec3::new(0.5, 0.5, 0.0))
        );
        assert_eq!(
            q(-1.0, 0.5, 0.0),
            (TriangleRegion::Edge(2), Vec3::new(0.0, 0.5, 0.0))
        );
    }
}
