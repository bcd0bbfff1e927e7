//! The plane certificate of the contact search (docs/contact.md, "Plane
//! certificate"): a spring whose closest point lay on a patch of the
//! surface that faces the patch's normal is out of contact wherever it goes
//! within the certificate's ball above the lifted plane. Checked against the cold
//! search at random points about the real femoral component of `ps_medium`
//! (condyles, trochlear groove, notch and open rim), where many of the
//! sampled points are in contact: none of those may be certified.

use tkr::contact::target::{TargetMesh, PLANE_REACH};
use tkr::geometry::Mesh;
use tkr::implants::{resolve_implant, Implant};
use tkr::math::{Pt3, Rng, Vec3};

/// A uniformly random unit vector (rejection from the cube).
fn unit(rng: &mut Rng) -> Vec3 {
    loop {
        let v = Vec3::new(rng.uniform(), rng.uniform(), rng.uniform()) * 2.0 - Vec3::repeat(1.0);
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

/// A uniformly random point of triangle `t`.
fn point_on(mesh: &Mesh, t: usize, rng: &mut Rng) -> Pt3 {
    let [a, b, c] = mesh.triangle(t);
    let (u, v) = (rng.uniform(), rng.uniform());
    let (u, v) = if u + v > 1.0 {
        (1.0 - u, 1.0 - v)
    } else {
        (u, v)
    };
    a + (b - a) * u + (c - a) * v
}

#[test]
fn plane_certified_points_are_out_of_contact_by_the_cold_search() {
    let path = resolve_implant("ps_medium").unwrap();
    let implant = Implant::from_toml(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    let pair = &implant.tibiofemoral;
    let target = pair.target();
    let max_pen = pair.params().max_penetration;
    let reach = PLANE_REACH - max_pen;
    let mesh = target.mesh();
    let mut rng = Rng::new(0x9E37_79B9_7F4A_7C15);
    let (mut anchors, mut unusable, mut certified, mut in_contact) = (0, 0, 0, 0);
    // Triangles by centre, in cells of the certificate's reach, to sample
    // the contact shell (just behind the surface) about each patch.
    let cell = |p: &Pt3| {
        (
            (p.x / PLANE_REACH).floor() as i64,
            (p.y / PLANE_REACH).floor() as i64,
            (p.z / PLANE_REACH).floor() as i64,
        )
    };
    let mut grid: std::collections::HashMap<(i64, i64, i64), Vec<usize>> = Default::default();
    for t in 0..mesh.num_triangles() {
        let [a, b, c] = mesh.triangle(t);
        grid.entry(cell(&Pt3::from((a.coords + b.coords + c.coords) / 3.0)))
            .or_default()
            .push(t);
    }
    let mut shell = 0;
    for _ in 0..4000 {
        let t = (rng.uniform() * mesh.num_triangles() as f64) as usize;
        let on = point_on(mesh, t, &mut rng);
        let q = on + target.normal(t as u32) * (5e-5 + 2e-3 * rng.uniform());
        let at = target.closest_cold(&q);
        if at.distance <= 0.0 {
            continue;
        }
        let cert = target.plane_cert(target.patch_of(at.triangle));
        if !cert.slack.is_finite() {
            unusable += 1;
            continue;
        }
        anchors += 1;
        for _ in 0..25 {
            let p = cert.origin + unit(&mut rng) * (reach * rng.uniform().cbrt());
            let d = target.closest_cold(&p).distance;
            let contact = d < 0.0 && d > -max_pen;
            let r = p - cert.origin;
            if cert.normal.dot(&r) > cert.slack && r.norm() < reach {
                certified += 1;
                assert!(
                    !contact,
                    "certified point {p:?} is in contact (distance {d}), anchor {q:?}, patch origin {:?}",
                    cert.origin
                );
            } else if contact {
                in_contact += 1;
            }
        }
        // Points of the contact shell within the ball: none may be above
        // the lifted plane.
        let k = cell(&cert.origin);
        let mut near = Vec::new();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = grid.get(&(k.0 + dx, k.1 + dy, k.2 + dz)) {
                        near.extend_from_slice(v);
                    }
                }
            }
        }
        for _ in 0..25 {
            let s = near[(rng.uniform() * near.len() as f64) as usize];
            let x =
                point_on(mesh, s, &mut rng) - target.normal(s as u32) * (max_pen * rng.uniform());
            let r = x - cert.origin;
            let d = target.closest_cold(&x).distance;
            if r.norm() < reach && d < 0.0 && d > -max_pen {
                shell += 1;
                assert!(
                    cert.normal.dot(&r) <= cert.slack,
                    "contact point {x:?} (distance {d}) is above the lifted plane of the patch at {:?}",
                    cert.origin
                );
            }
        }
    }
    eprintln!("{anchors} anchors ({unusable} without a certificate), {certified} certified, {in_contact} in contact, {shell} shell points checked");
    // Not vacuous: many certified, many in contact just below the plane,
    // and the groove and notch refuse some faces.
    assert!(anchors > 1000 && certified > 10000, "{anchors} {certified}");
    assert!(in_contact > 1000 && shell > 10000, "{in_contact} {shell}");
    assert!(unusable > 0, "{unusable}");
}

/// An overhang: a small sheet facing away from the patch, 1 mm above it.
/// Its contact shell (just behind it) rises above every vertex near the
/// patch, so only the facing test keeps the certificate from covering it.
#[test]
fn a_sheet_facing_away_voids_the_certificate() {
    let (n, h) = (10u32, 2e-3);
    let mut v = Vec::new();
    let mut tris = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            v.push(Pt3::new(
                -10e-3 + f64::from(i) * h,
                -10e-3 + f64::from(j) * h,
                0.0,
            ));
        }
    }
    for j in 0..n {
        for i in 0..n {
            let a = j * (n + 1) + i;
            let (b, c) = (a + 1, a + n + 1);
            // Counter-clockwise seen from +z: normal +z.
            tris.push([a, b, c + 1]);
            tris.push([a, c + 1, c]);
        }
    }
    let o = v.len() as u32;
    for (x, y) in [(-2e-3, -2e-3), (2e-3, -2e-3), (2e-3, 2e-3), (-2e-3, 2e-3)] {
        v.push(Pt3::new(x, y, 1e-3));
    }
    // Clockwise seen from +z: normal -z.
    tris.push([o, o + 2, o + 1]);
    tris.push([o, o + 3, o + 2]);
    let target = TargetMesh::new(Mesh::new("overhang", v, tris).unwrap()).unwrap();
    let max_pen = 1e-3;
    // Behind the overhang: in contact.
    let x = Pt3::new(0.0, 0.0, 1.5e-3);
    let d = target.closest_cold(&x).distance;
    assert!(d < 0.0 && d > -max_pen, "{d}");
    // A spring 0.3 mm above the lower sheet, beside the overhang.
    let q = Pt3::new(-5e-3, 0.0, 0.3e-3);
    let at = target.closest_cold(&q);
    assert!((at.distance - 0.3e-3).abs() < 1e-12, "{}", at.distance);
    let cert = target.plane_cert(target.patch_of(at.triangle));
    let r = x - cert.origin;
    assert!(r.norm() < PLANE_REACH - max_pen, "{}", r.norm());
    assert!(
        cert.normal.dot(&r) <= cert.slack,
        "the contact point {x:?} is certified: height {} above the patch at {:?}, slack {}",
        cert.normal.dot(&r),
        cert.origin,
        cert.slack
    );
}

/// Every patch's slack is at least the height above its plane of every
/// vertex of the mesh within the certificate's ball: the brute-force scan
/// over all vertices that the built certificate skips most of (by a grid
/// of patches and a height bound per patch). A skip that dropped a higher
/// vertex fails here.
#[test]
fn plane_slack_covers_every_vertex_in_reach() {
    let path = resolve_implant("ps_medium").unwrap();
    let implant = Implant::from_toml(&std::fs::read_to_string(&path).unwrap(), &path).unwrap();
    let target = implant.tibiofemoral.target();
    let mesh = target.mesh();
    let mut patches: Vec<u32> = (0..mesh.num_triangles() as u32)
        .map(|t| target.patch_of(t))
        .collect();
    patches.sort_unstable();
    patches.dedup();
    let (mut finite, mut checked) = (0, 0);
    for &p in &patches {
        let cert = target.plane_cert(p);
        if !cert.slack.is_finite() {
            continue;
        }
        finite += 1;
        for v in mesh.vertices() {
            let r = v - cert.origin;
            if r.norm() < PLANE_REACH {
                checked += 1;
                let h = cert.normal.dot(&r);
                assert!(
                    h <= cert.slack,
                    "vertex {v:?} is {h} above the plane of the patch at {:?}, slack {}",
                    cert.origin,
                    cert.slack
                );
            }
        }
    }
    eprintln!(
        "{finite} of {} patches certified, {checked} vertex checks",
        patches.len()
    );
    // Non-vacuity: most patches face a sheet, each with many vertices near.
    assert!(
        finite > patches.len() / 2,
        "{finite} of {} patches certified",
        patches.len()
    );
    assert!(checked > 100 * finite, "{checked} vertex checks");
}
