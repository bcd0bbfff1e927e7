//! The plane certificate of the contact search (docs/contact.md, "Plane
//! certificate"): a spring whose closest point lay inside a face of a patch
//! facing that face's normal is out of contact wherever it goes within the
//! certificate's ball above the lifted plane. Checked against the cold
//! search at random points about the real femoral component of `ps_medium`
//! (condyles, trochlear groove, notch and open rim), where many of the
//! sampled points are in contact: none of those may be certified.

use tkr::contact::target::{Feature, PLANE_REACH};
use tkr::math::{Pt3, Rng, Vec3};
use tkr::model::implant::{resolve_implant, Implant};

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
    for _ in 0..4000 {
        let t = (rng.uniform() * mesh.num_triangles() as f64) as usize;
        let [a, b, c] = mesh.triangle(t);
        let (u, v) = (rng.uniform(), rng.uniform());
        let (u, v) = if u + v > 1.0 {
            (1.0 - u, 1.0 - v)
        } else {
            (u, v)
        };
        let on = a + (b - a) * u + (c - a) * v;
        let q = on + target.normal(t as u32) * (5e-5 + 2e-3 * rng.uniform());
        let at = target.closest_cold(&q);
        let f = match at.feature {
            Feature::Face(f) if at.distance > 0.0 => f,
            _ => continue,
        };
        let slack = target.plane_slack(f);
        if !slack.is_finite() {
            unusable += 1;
            continue;
        }
        anchors += 1;
        let n = target.normal(f);
        let foot: Pt3 = q - n * at.distance;
        for _ in 0..25 {
            let p = foot + unit(&mut rng) * (reach * rng.uniform().cbrt());
            let d = target.closest_cold(&p).distance;
            let contact = d < 0.0 && d > -max_pen;
            if n.dot(&(p - foot)) > slack && (p - foot).norm() < reach {
                certified += 1;
                assert!(
                    !contact,
                    "certified point {p:?} is in contact (distance {d}), anchor {q:?} on face {f}"
                );
            } else if contact {
                in_contact += 1;
            }
        }
    }
    eprintln!("{anchors} anchors ({unusable} without a certificate), {certified} certified, {in_contact} in contact");
    // Not vacuous: many certified, many in contact just below the plane,
    // and the groove and notch refuse some faces.
    assert!(anchors > 1000 && certified > 10000, "{anchors} {certified}");
    assert!(in_contact > 1000, "{in_contact}");
    assert!(unusable > 0, "{unusable}");
}
