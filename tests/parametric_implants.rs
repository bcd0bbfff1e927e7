//! Parametric implant geometry measured from the generated meshes and compared
//! with the parameters in models/implants/*.toml: radii by circle fits, ML
//! spacing, slope, lip height, crest offset, normals, zero-gap seating without
//! interpenetration, mesh density, region areas for the spring counts of
//! MODEL_SPEC 2, and cam-spine clearance / engagement about the flexion axis.

use tkr::geometry::implant::{FemoralParams, InsertParams, PatellaParams, PatellaShape};
use tkr::geometry::Component;
use tkr::math::{rot_z, Pt3, Vec3};

const MM: f64 = 1e-3;

struct Implant {
    femoral: FemoralParams,
    insert: InsertParams,
    patella: PatellaParams,
}

fn load(file: &str) -> Implant {
    let path = format!("{}/models/implants/{file}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap();
    let table: toml::Table = toml::from_str(&text).unwrap();
    let part = |k: &str| toml::to_string(&table[k]).unwrap();
    Implant {
        femoral: toml::from_str(&part("femoral")).unwrap(),
        insert: toml::from_str(&part("insert")).unwrap(),
        patella: toml::from_str(&part("patella")).unwrap(),
    }
}

fn region_faces(c: &Component, name: &str) -> Vec<usize> {
    c.regions.faces(
        c.regions
            .index(name)
            .unwrap_or_else(|| panic!("no region {name}")),
    )
}

fn region_area(c: &Component, name: &str) -> f64 {
    region_faces(c, name)
        .iter()
        .map(|&f| c.mesh.face_areas()[f])
        .sum()
}

fn region_vertices(c: &Component, name: &str) -> Vec<Pt3> {
    let mut used = vec![false; c.mesh.vertices().len()];
    for f in region_faces(c, name) {
        for &v in &c.mesh.triangles()[f] {
            used[v as usize] = true;
        }
    }
    c.mesh
        .vertices()
        .iter()
        .zip(used)
        .filter(|(_, u)| *u)
        .map(|(v, _)| *v)
        .collect()
}

fn region_mean_normal(c: &Component, name: &str) -> Vec3 {
    let n: Vec3 = region_faces(c, name)
        .iter()
        .map(|&f| c.mesh.face_normals()[f] * c.mesh.face_areas()[f])
        .sum();
    n.normalize()
}

/// Algebraic (Kasa) circle fit through 2D points: (centre, radius).
fn fit_circle(pts: &[(f64, f64)]) -> ((f64, f64), f64) {
    assert!(
        pts.len() >= 10,
        "too few points for a circle fit: {}",
        pts.len()
    );
    // Solve [x y 1] [a b c]^T = -(x^2 + y^2) in least squares.
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = nalgebra::Vector3::<f64>::zeros();
    for &(x, y) in pts {
        let row = nalgebra::Vector3::new(x, y, 1.0);
        ata += row * row.transpose();
        atb += row * (-(x * x + y * y));
    }
    let s = ata.lu().solve(&atb).unwrap();
    let (cx, cy) = (-s[0] / 2.0, -s[1] / 2.0);
    ((cx, cy), (cx * cx + cy * cy - s[2]).sqrt())
}

/// Lowest point of the downward-facing femoral triangles above (x, z):
/// a vertical ray cast on a bucket grid.
struct HeightMap<'a> {
    c: &'a Component,
    cell: f64,
    buckets: std::collections::HashMap<(i64, i64), Vec<usize>>,
}

impl<'a> HeightMap<'a> {
    fn new(c: &'a Component) -> Self {
        let cell = 1.0 * MM;
        let mut buckets: std::collections::HashMap<(i64, i64), Vec<usize>> = Default::default();
        for f in 0..c.mesh.num_triangles() {
            if c.mesh.face_normals()[f].y >= 0.0 {
                continue;
            }
            let t = c.mesh.triangle(f);
            let (x0, x1) = (
                t.iter().map(|p| p.x).fold(f64::INFINITY, f64::min),
                t.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max),
            );
            let (z0, z1) = (
                t.iter().map(|p| p.z).fold(f64::INFINITY, f64::min),
                t.iter().map(|p| p.z).fold(f64::NEG_INFINITY, f64::max),
            );
            for i in (x0 / cell).floor() as i64..=(x1 / cell).floor() as i64 {
                for k in (z0 / cell).floor() as i64..=(z1 / cell).floor() as i64 {
                    buckets.entry((i, k)).or_default().push(f);
                }
            }
        }
        HeightMap { c, cell, buckets }
    }

    fn height(&self, x: f64, z: f64) -> Option<f64> {
        let key = (
            (x / self.cell).floor() as i64,
            (z / self.cell).floor() as i64,
        );
        let mut best: Option<f64> = None;
        for &f in self.buckets.get(&key)? {
            let [a, b, c] = self.c.mesh.triangle(f);
            let det = (b.x - a.x) * (c.z - a.z) - (c.x - a.x) * (b.z - a.z);
            if det.abs() < 1e-18 {
                continue;
            }
            let u = ((x - a.x) * (c.z - a.z) - (c.x - a.x) * (z - a.z)) / det;
            let v = ((b.x - a.x) * (z - a.z) - (x - a.x) * (b.z - a.z)) / det;
            if u >= -1e-9 && v >= -1e-9 && u + v <= 1.0 + 1e-9 {
                let y = a.y + u * (b.y - a.y) + v * (c.y - a.y);
                best = Some(best.map_or(y, |h: f64| h.min(y)));
            }
        }
        best
    }
}

fn generate(imp: &Implant) -> (Component, Component, Component) {
    (
        imp.femoral.generate("femoral").unwrap(),
        imp.insert.generate("insert").unwrap(),
        imp.patella.generate("patella").unwrap(),
    )
}

const MODELS: [&str; 3] = [
    "ps_medium.toml",
    "cr_condylar.toml",
    "cr_ultra_congruent.toml",
];

#[test]
fn model_tables_parse_and_pick_the_right_parts() {
    let ps = load("ps_medium.toml");
    let cr = load("cr_condylar.toml");
    let uc = load("cr_ultra_congruent.toml");
    assert!(ps.femoral.cam.is_some() && ps.insert.spine.is_some());
    assert!(cr.femoral.cam.is_none() && cr.insert.spine.is_none());
    assert!(uc.femoral.cam.is_none() && uc.insert.spine.is_none());
    assert_eq!(ps.patella.shape, PatellaShape::Dome);
    assert!(uc.insert.anterior_sagittal_radius < cr.insert.anterior_sagittal_radius);
    let (f, i, _) = generate(&ps);
    assert!(f.regions.index("cam").is_some() && i.regions.index("spine").is_some());
    let (f, i, _) = generate(&cr);
    assert!(f.regions.index("cam").is_none() && i.regions.index("spine").is_none());
    // Unknown fields are rejected with their name.
    let err = toml::from_str::<InsertParams>("source = \"parametric\"\nslope_deg = 3.0\n")
        .unwrap_err()
        .to_string();
    assert!(err.contains("slope_deg"), "{err}");
}

#[test]
fn femoral_radii_measured_by_circle_fits_match_parameters() {
    let imp = load("ps_medium.toml");
    let p = &imp.femoral;
    let f = p.generate("femoral").unwrap();
    for (region, zc) in [
        ("medial", -0.5 * p.condyle_spacing),
        ("lateral", 0.5 * p.condyle_spacing),
    ] {
        let verts = region_vertices(&f, region);
        let centre: Vec<&Pt3> = verts.iter().filter(|v| (v.z - zc).abs() < 1e-9).collect();
        // Distal arc: the centreline near the distal-most point.
        let distal: Vec<(f64, f64)> = centre
            .iter()
            .filter(|v| v.y < 3.0 * MM && v.x.abs() < 12.0 * MM)
            .map(|v| (v.x, v.y))
            .collect();
        let ((_, cy), r) = fit_circle(&distal);
        assert!(
            (r - p.distal_radius).abs() < 0.2 * MM,
            "{region} distal radius {r}"
        );
        assert!(
            (cy - p.distal_radius).abs() < 0.2 * MM,
            "{region} distal centre height {cy}"
        );
        // Posterior arc: the centreline's posterior bulge.
        let post: Vec<(f64, f64)> = centre
            .iter()
            .filter(|v| v.x < -24.0 * MM)
            .map(|v| (v.x, v.y))
            .collect();
        let ((cx, cy), r) = fit_circle(&post);
        assert!(
            (r - p.posterior_radius).abs() < 0.2 * MM,
            "{region} posterior radius {r}"
        );
        let (axis, dir) = p.flexion_axis();
        assert!(
            (cx - axis.x).abs() < 0.2 * MM && (cy - axis.y).abs() < 0.2 * MM,
            "posterior arc centre ({cx}, {cy}) vs flexion axis {axis}"
        );
        assert!((dir - Vec3::z()).norm() < 1e-12);
        // Coronal radius: the section through the distal-most region.
        let cor: Vec<(f64, f64)> = verts
            .iter()
            .filter(|v| v.x.abs() < 0.35 * MM && v.y < 6.0 * MM)
            .map(|v| (v.z, v.y))
            .collect();
        let ((cz, _), r) = fit_circle(&cor);
        assert!(
            (r - p.coronal_radius).abs() < 0.3 * MM,
            "{region} coronal radius {r}"
        );
        assert!((cz - zc).abs() < 0.1 * MM, "{region} coronal centre z {cz}");
    }
}

#[test]
fn distal_points_are_spaced_like_the_parameters_and_face_down() {
    for file in MODELS {
        let imp = load(file);
        let f = imp.femoral.generate("femoral").unwrap();
        let lowest = |region: &str| {
            *region_vertices(&f, region)
                .iter()
                .min_by(|a, b| a.y.total_cmp(&b.y))
                .unwrap()
        };
        let (m, l) = (lowest("medial"), lowest("lateral"));
        assert!(
            m.y.abs() < 1e-6 && l.y.abs() < 1e-6,
            "{file}: distal points at y = {} / {}",
            m.y,
            l.y
        );
        assert!(m.x.abs() < 0.5 * MM && l.x.abs() < 0.5 * MM);
        assert!(
            ((l.z - m.z) - imp.femoral.condyle_spacing).abs() < 0.1 * MM,
            "{file}: spacing {}",
            l.z - m.z
        );
        assert!(m.z < 0.0 && l.z > 0.0, "medial is -Z, lateral +Z");
        for region in ["medial", "lateral"] {
            let n = region_mean_normal(&f, region);
            assert!(n.y < -0.8, "{file} {region} mean normal {n}");
            // Faces near the distal-most point face straight down; posterior
            // faces face posteriorly.
            for t in region_faces(&f, region) {
                let c = f.mesh.centroid(t);
                let nf = f.mesh.face_normals()[t];
                if c.y < 0.1 * MM {
                    assert!(nf.y < -0.99, "{file} {region} distal face normal {nf}");
                }
                if c.x < -25.0 * MM {
                    assert!(nf.x < 0.0, "{file} {region} posterior face normal {nf}");
                }
            }
        }
        assert!(
            region_mean_normal(&f, "trochlea").x > 0.7,
            "trochlea faces anteriorly"
        );
    }
}

#[test]
fn femoral_mesh_is_fine_and_well_shaped() {
    for file in MODELS {
        let imp = load(file);
        let f = imp.femoral.generate("femoral").unwrap();
        assert!(
            f.mesh.num_triangles() >= 20_000,
            "{file}: {} femoral triangles",
            f.mesh.num_triangles()
        );
        let mut worst: f64 = 0.0;
        for region in ["medial", "lateral"] {
            for t in region_faces(&f, region) {
                let [a, b, c] = f.mesh.triangle(t);
                let l = (a - b).norm().max((b - c).norm()).max((c - a).norm());
                worst = worst.max(l * l / (2.0 * f.mesh.face_areas()[t]));
            }
        }
        assert!(worst < 4.0, "{file}: condylar triangle aspect {worst}");
        let coarse = FemoralParams {
            element_size: 0.0012,
            ..imp.femoral.clone()
        }
        .generate("coarse")
        .unwrap();
        assert!(
            coarse.mesh.num_triangles() * 3 < f.mesh.num_triangles(),
            "resolution parameter controls density"
        );
    }
}

#[test]
fn trochlear_groove_has_a_higher_lateral_facet() {
    let imp = load("ps_medium.toml");
    let f = imp.femoral.generate("femoral").unwrap();
    // On the flange (anterior-facing, above the trochlear arc) compare the
    // anterior prominence of the facet edges and the groove.
    let verts = region_vertices(&f, "trochlea");
    let y_ref = verts.iter().map(|v| v.y).fold(f64::NEG_INFINITY, f64::max) - 2.0 * MM;
    let band: Vec<&Pt3> = verts
        .iter()
        .filter(|v| (v.y - y_ref).abs() < 0.5 * MM)
        .collect();
    let x_at = |z: f64| {
        band.iter()
            .min_by(|a, b| (a.z - z).abs().total_cmp(&(b.z - z).abs()))
            .unwrap()
            .x
    };
    let half = 0.5 * imp.femoral.trochlea_width;
    let (lat, med, groove) = (x_at(half), x_at(-half), x_at(imp.femoral.groove_z));
    assert!(lat > med + 0.5 * MM, "lateral facet {lat} vs medial {med}");
    assert!(
        med > groove + 2.0 * MM,
        "groove {groove} below the medial facet {med}"
    );
    let deepest = band.iter().min_by(|a, b| a.x.total_cmp(&b.x)).unwrap();
    assert!(
        (deepest.z - imp.femoral.groove_z).abs() < 1.0 * MM,
        "groove floor at z = {}",
        deepest.z
    );
}

#[test]
fn insert_dishes_face_up_sit_at_the_origin_and_follow_the_parameters() {
    for file in MODELS {
        let imp = load(file);
        let p = &imp.insert;
        let i = p.generate("insert").unwrap();
        for (region, zc) in [
            ("medial", -0.5 * p.condyle_spacing),
            ("lateral", 0.5 * p.condyle_spacing),
        ] {
            let n = region_mean_normal(&i, region);
            assert!(n.y > 0.9, "{file} {region} mean normal {n}");
            let verts = region_vertices(&i, region);
            let low = verts.iter().min_by(|a, b| a.y.total_cmp(&b.y)).unwrap();
            assert!(
                low.y.abs() < 0.01 * MM && low.x.abs() < 0.5 * MM && (low.z - zc).abs() < 0.5 * MM,
                "{file} {region} dish bottom {low}"
            );
            // Coronal radius from the section through the bottom.
            let cor: Vec<(f64, f64)> = verts
                .iter()
                .filter(|v| (v.x - low.x).abs() < 0.3 * MM && (v.z - zc).abs() < 10.0 * MM)
                .map(|v| (v.z, v.y))
                .collect();
            let (_, r) = fit_circle(&cor);
            assert!(
                (r - p.coronal_radius).abs() < 0.5 * MM,
                "{file} {region} coronal radius {r}"
            );
        }
        let max_area = i.mesh.face_areas().iter().cloned().fold(0.0, f64::max);
        assert!(
            max_area < 0.5e-6,
            "{file}: largest insert triangle {max_area} m^2"
        );
        assert!(
            i.mesh.num_triangles() >= 20_000,
            "{file}: {} insert triangles",
            i.mesh.num_triangles()
        );
        let condyles = region_area(&i, "medial") + region_area(&i, "lateral");
        assert!(
            condyles > 1100.0 * 1.7e-6,
            "{file}: condylar area {condyles} m^2 for > 1100 springs at 1.7 mm^2"
        );
    }
}

#[test]
fn insert_slope_is_measured_from_the_rim_line() {
    let imp = load("cr_condylar.toml");
    let p = &imp.insert;
    assert!((p.posterior_slope_deg - 2.0).abs() < 1e-12);
    let i = p.generate("insert").unwrap();
    // Condylar dish: symmetric arcs and extents, so the line through the
    // anterior and posterior rim points on a centreline tilts by the slope.
    let zc = 0.5 * p.condyle_spacing;
    let line: Vec<&Pt3> = i
        .mesh
        .vertices()
        .iter()
        .filter(|v| (v.z - zc).abs() < 1e-9)
        .collect();
    let ant = line.iter().max_by(|a, b| a.x.total_cmp(&b.x)).unwrap();
    let post = line.iter().min_by(|a, b| a.x.total_cmp(&b.x)).unwrap();
    let slope = ((ant.y - post.y) / (ant.x - post.x)).atan().to_degrees();
    assert!((slope - 2.0).abs() < 0.05, "rim-line slope {slope} deg");
    assert!(post.y < ant.y, "the surface descends posteriorly");
    // A slope of 0 gives a level rim line.
    let flat = InsertParams {
        posterior_slope_deg: 0.0,
        ..p.clone()
    }
    .generate("flat")
    .unwrap();
    let line: Vec<&Pt3> = flat
        .mesh
        .vertices()
        .iter()
        .filter(|v| (v.z - zc).abs() < 1e-9)
        .collect();
    let ant = line.iter().max_by(|a, b| a.x.total_cmp(&b.x)).unwrap();
    let post = line.iter().min_by(|a, b| a.x.total_cmp(&b.x)).unwrap();
    assert!((ant.y - post.y).abs() < 1e-9);
}

#[test]
fn ultra_congruent_lip_is_higher_than_the_condylar_one() {
    let cr = load("cr_condylar.toml").insert.generate("cr").unwrap();
    let uc = load("cr_ultra_congruent.toml")
        .insert
        .generate("uc")
        .unwrap();
    let height_at = |c: &Component, x: f64, z: f64| {
        c.mesh
            .vertices()
            .iter()
            .min_by(|a, b| {
                ((a.x - x).powi(2) + (a.z - z).powi(2))
                    .total_cmp(&((b.x - x).powi(2) + (b.z - z).powi(2)))
            })
            .unwrap()
            .y
    };
    for z in [-0.022, 0.022] {
        let (hc, hu) = (height_at(&cr, 0.022, z), height_at(&uc, 0.022, z));
        assert!(
            hu > hc + 1.0 * MM,
            "anterior lip at x = 22 mm: UC {hu} vs condylar {hc}"
        );
        // Posteriorly only slightly different.
        let (pc, pu) = (height_at(&cr, -0.018, z), height_at(&uc, -0.018, z));
        assert!(
            (pu - pc).abs() < 0.6 * MM,
            "posterior at x = -18 mm: UC {pu} vs condylar {pc}"
        );
    }
}

#[test]
fn femur_seats_on_each_insert_with_zero_gap_and_no_interpenetration() {
    for file in MODELS {
        let imp = load(file);
        let (f, i, _) = generate(&imp);
        let hm = HeightMap::new(&f);
        let mut min_gap = f64::INFINITY;
        let mut checked = 0;
        for region in ["medial", "lateral"] {
            for v in region_vertices(&i, region) {
                if let Some(hf) = hm.height(v.x, v.z) {
                    let gap = hf - v.y;
                    assert!(
                        gap > -1e-7,
                        "{file}: insert vertex {v} is {gap} m inside the femur"
                    );
                    min_gap = min_gap.min(gap);
                    checked += 1;
                }
            }
        }
        assert!(
            checked > 5000,
            "{file}: only {checked} insert vertices under the condyles"
        );
        assert!(
            min_gap < 0.02 * MM,
            "{file}: the femur does not touch the insert (gap {min_gap})"
        );
        if i.regions.index("spine").is_some() {
            // The spine post and the strip, away from the dish edges where
            // the condyles' inner edges pass.
            let inner = 0.5 * imp.insert.eminence_width - 0.5 * MM;
            for v in region_vertices(&i, "spine")
                .into_iter()
                .filter(|v| v.z.abs() < inner)
            {
                if let Some(hf) = hm.height(v.x, v.z) {
                    assert!(
                        hf - v.y > 1.0 * MM,
                        "{file}: spine vertex {v} within 1 mm of the femur at 0 deg"
                    );
                }
            }
        }
    }
}

/// The spine's posterior face as a plane (point, outward normal) and its
/// vertical and ML extent.
fn spine_posterior_face(i: &Component, slope_deg: f64) -> (Pt3, Vec3, (f64, f64), (f64, f64)) {
    let s = slope_deg.to_radians();
    let expect = Vec3::new(-s.cos(), -s.sin(), 0.0);
    let faces: Vec<usize> = region_faces(i, "spine")
        .into_iter()
        .filter(|&f| i.mesh.face_normals()[f].dot(&expect) > 0.9999)
        .collect();
    assert!(
        faces.len() > 50,
        "spine posterior face has {} triangles",
        faces.len()
    );
    let n: Vec3 = faces
        .iter()
        .map(|&f| i.mesh.face_normals()[f])
        .sum::<Vec3>()
        .normalize();
    let c: Vec3 = faces
        .iter()
        .map(|&f| i.mesh.centroid(f).coords)
        .sum::<Vec3>()
        / faces.len() as f64;
    let ys = faces.iter().map(|&f| i.mesh.centroid(f).y);
    let zs = faces.iter().map(|&f| i.mesh.centroid(f).z);
    let yr = (
        ys.clone().fold(f64::INFINITY, f64::min),
        ys.fold(f64::NEG_INFINITY, f64::max),
    );
    let zr = (
        zs.clone().fold(f64::INFINITY, f64::min),
        zs.fold(f64::NEG_INFINITY, f64::max),
    );
    (Pt3::from(c), n, yr, zr)
}

#[test]
fn spine_face_tilts_with_the_slope() {
    let imp = load("ps_medium.toml");
    let i = imp.insert.generate("insert").unwrap();
    let (_, n, _, _) = spine_posterior_face(&i, imp.insert.posterior_slope_deg);
    let tilt = (-n.y).atan2(-n.x).to_degrees();
    assert!(
        (tilt - imp.insert.posterior_slope_deg).abs() < 0.01,
        "posterior face tilt {tilt} deg"
    );
}

/// First flexion angle (deg, 0.25 deg steps) at which a cam vertex crosses
/// the spine's posterior face plane within the face's extent.
fn cam_engagement_deg(imp: &Implant) -> f64 {
    let (f, i, _) = generate(imp);
    let (p0, n, (y0, y1), (z0, z1)) = spine_posterior_face(&i, imp.insert.posterior_slope_deg);
    let (axis, _) = imp.femoral.flexion_axis();
    let cam = region_vertices(&f, "cam");
    for k in 0..=480 {
        let deg = k as f64 * 0.25;
        let q = rot_z(deg.to_radians());
        let hit = cam.iter().any(|v| {
            let w = axis + q * (v - axis);
            let d = (w - p0).dot(&n);
            d <= 0.0 && w.y >= y0 && w.y <= y1 && w.z >= z0 && w.z <= z1
        });
        if hit {
            return deg;
        }
    }
    f64::INFINITY
}

#[test]
fn cam_clears_the_spine_at_0_deg_and_engages_its_posterior_face_in_flexion() {
    let imp = load("ps_medium.toml");
    let (f, i, _) = generate(&imp);
    let (p0, n, _, _) = spine_posterior_face(&i, imp.insert.posterior_slope_deg);
    let cam = region_vertices(&f, "cam");
    let clearance = cam
        .iter()
        .map(|v| (v - p0).dot(&n))
        .fold(f64::INFINITY, f64::min);
    assert!(
        clearance > 5.0 * MM,
        "cam to spine face plane at 0 deg: {clearance} m"
    );
    // Cam normals point away from its axis.
    let cp = imp.femoral.cam.clone().unwrap();
    for t in region_faces(&f, "cam") {
        let c = f.mesh.centroid(t);
        let radial = Vec3::new(c.x - cp.centre_x, c.y - cp.centre_y, 0.0);
        assert!(f.mesh.face_normals()[t].dot(&radial) > 0.0);
    }
    let deg = cam_engagement_deg(&imp);
    assert!(
        (60.0..=90.0).contains(&deg),
        "cam reaches the spine's posterior face at {deg} deg"
    );
}

#[test]
fn region_areas_carry_the_spring_counts() {
    let imp = load("ps_medium.toml");
    let i = imp.insert.generate("insert").unwrap();
    let spine = region_area(&i, "spine");
    assert!(
        spine > 1500.0 * 1.1e-6,
        "spine area {spine} m^2 for > 1500 springs at 1.1 mm^2"
    );
    let condyles = region_area(&i, "medial") + region_area(&i, "lateral");
    assert!(condyles > 1100.0 * 1.7e-6, "condylar area {condyles} m^2");
    let max_area = region_faces(&i, "spine")
        .iter()
        .map(|&f| i.mesh.face_areas()[f])
        .fold(0.0, f64::max);
    assert!(max_area < 0.5e-6, "largest spine triangle {max_area} m^2");
}

#[test]
fn patellar_buttons_have_the_thickness_and_crest_of_their_shape() {
    for shape in [PatellaShape::Dome, PatellaShape::Anatomic] {
        let p = PatellaParams {
            shape,
            ..load("ps_medium.toml").patella
        };
        let b = p.generate("button").unwrap();
        let (lo, hi) = b.mesh.bounds();
        assert!(
            (-lo.x - p.thickness).abs() < 0.02 * MM && hi.x.abs() < 1e-12,
            "{shape:?}: thickness {}",
            -lo.x
        );
        assert!(((hi.z - lo.z) - p.diameter).abs() < 0.1 * MM);
        assert!(
            b.mesh.mean_normal().normalize().x < -0.9,
            "{shape:?}: articular surface faces -X"
        );
        // Crest: the most proud vertex near the equator.
        let h = p.element_size;
        let apex = b
            .mesh
            .vertices()
            .iter()
            .filter(|v| v.y.abs() < h)
            .min_by(|a, b| a.x.total_cmp(&b.x))
            .unwrap();
        let expect = if shape == PatellaShape::Dome {
            0.0
        } else {
            -5.5 * MM
        };
        assert!(
            (apex.z - expect).abs() < 0.6 * MM,
            "{shape:?}: crest at z = {}",
            apex.z
        );
        // Facet areas either side of the crest (proud part only).
        let (mut med, mut lat) = (0.0, 0.0);
        for t in 0..b.mesh.num_triangles() {
            let c = b.mesh.centroid(t);
            if -c.x > p.skirt_height + 1e-6 {
                if c.z < expect {
                    med += b.mesh.face_areas()[t];
                } else {
                    lat += b.mesh.face_areas()[t];
                }
            }
        }
        if shape == PatellaShape::Anatomic {
            assert!(lat > 1.5 * med, "lateral facet {lat} vs medial {med}");
        } else {
            assert!(
                (lat - med).abs() < 0.02 * (lat + med),
                "dome symmetric: {lat} vs {med}"
            );
        }
    }
}

#[test]
#[ignore = "prints the statistics quoted in docs/implants.md"]
fn print_statistics() {
    for file in MODELS {
        let imp = load(file);
        let (f, i, p) = generate(&imp);
        println!("{file}:");
        for (label, c) in [("femoral", &f), ("insert", &i), ("patella", &p)] {
            let areas: Vec<String> = c
                .regions
                .names()
                .iter()
                .map(|n| format!("{n} {:.0} mm^2", region_area(c, n) * 1e6))
                .collect();
            println!(
                "  {label}: {} triangles, {}",
                c.mesh.num_triangles(),
                areas.join(", ")
            );
        }
        println!("  flexion axis {:?}", imp.femoral.flexion_axis().0);
        if imp.femoral.cam.is_some() {
            println!("  cam engagement {} deg", cam_engagement_deg(&imp));
        }
    }
}

#[test]
fn serde_defaults_are_the_ps_medium_design() {
    use tkr::geometry::implant::{CamParams, SpineParams};
    let ps = load("ps_medium.toml");
    let f = FemoralParams {
        source: None,
        ..ps.femoral
    };
    let f_default = FemoralParams {
        cam: Some(CamParams::default()),
        ..Default::default()
    };
    assert_eq!(format!("{f:?}"), format!("{f_default:?}"));
    let i = InsertParams {
        source: None,
        ..ps.insert
    };
    let i_default = InsertParams {
        spine: Some(SpineParams::default()),
        ..Default::default()
    };
    assert_eq!(format!("{i:?}"), format!("{i_default:?}"));
    let p = PatellaParams {
        source: None,
        ..ps.patella
    };
    assert_eq!(format!("{p:?}"), format!("{:?}", PatellaParams::default()));
    // An empty table gives the defaults too.
    let empty: FemoralParams = toml::from_str("").unwrap();
    assert_eq!(
        format!("{empty:?}"),
        format!("{:?}", FemoralParams::default())
    );
}

/// The rig implants' rounded notch edges and groove end (docs/rig.md "Deep
/// flexion"): the fillets keep the notch as wide as the sharp edges did
/// (so the PS spine keeps its clearance), meet the surfaces they round
/// vertex to vertex with the same normal (tangent), end on the notch wall
/// (normal along the ML axis), and the groove's end turns into a wall
/// facing posteriorly.
#[test]
fn rounded_notch_edges_keep_the_notch_and_are_tangent() {
    for file in ["ps_medium_rig.toml", "cr_condylar_rig.toml"] {
        let imp = load(file);
        let p = &imp.femoral;
        assert!(
            p.notch_edge_radius > 0.0 && p.groove_end_radius > 0.0,
            "{file}"
        );
        let c = p.generate(file).unwrap();
        let m = &c.mesh;
        let half_notch = 0.5 * (p.condyle_spacing - p.condyle_width);
        // Notch width: no condylar vertex inside the sharp edges' planes,
        // and some on them (the fillets' last row).
        let mut on_wall = 0;
        for name in ["medial", "lateral"] {
            for v in region_vertices(&c, name) {
                assert!(
                    v.z.abs() >= half_notch - 1e-12,
                    "{file}: {name} vertex at z = {}",
                    v.z
                );
                if (v.z.abs() - half_notch).abs() < 1e-12 {
                    on_wall += 1;
                }
            }
        }
        assert!(
            on_wall > 100,
            "{file}: {on_wall} vertices on the notch walls"
        );
        // Vertex normals (area-weighted face normals) per vertex index.
        let mut vn = vec![Vec3::zeros(); m.vertices().len()];
        for (f, t) in m.triangles().iter().enumerate() {
            for &v in t {
                vn[v as usize] += m.face_normals()[f] * m.face_areas()[f];
            }
        }
        // Coincident vertices of different patches: the seams.
        let key = |p: &Pt3| {
            (
                (p.x * 1e9).round() as i64,
                (p.y * 1e9).round() as i64,
                (p.z * 1e9).round() as i64,
            )
        };
        let mut seen: std::collections::HashMap<_, usize> = Default::default();
        let (mut seams, mut worst) = (0, 0.0f64);
        for (i, v) in m.vertices().iter().enumerate() {
            if let Some(&j) = seen.get(&key(v)) {
                // Only seams between rounded and rounded-off surfaces:
                // skip open rims (zero normals cannot occur) and the
                // trochlea-condyle overlap (not coincident).
                let a = vn[i]
                    .normalize()
                    .dot(&vn[j].normalize())
                    .clamp(-1.0, 1.0)
                    .acos();
                worst = worst.max(a);
                seams += 1;
            } else {
                seen.insert(key(v), i);
            }
        }
        // Seams: condyle and fillet share a vertex row along each
        // condyle's whole sagittal profile, sampled at least every
        // element_size. (The groove end meets the groove on the same
        // curve but with its own ML samples: few shared vertices there.)
        let profile = *p.condyle_profile().breakpoints().last().unwrap();
        let rows = (profile / p.element_size).floor() as usize;
        assert!(
            seams >= 2 * rows,
            "{file}: {seams} seam vertices, profile rows {rows}"
        );
        // One-sided vertex normals on a 3 mm fillet meshed at 0.6 mm lean
        // by up to half a facet (about 6 deg); a kink would be tens of deg.
        assert!(
            worst.to_degrees() < 12.0,
            "{file}: seam kink {:.1} deg",
            worst.to_degrees()
        );
        // The groove end turns into a wall facing posteriorly.
        let t0 = p.trochlea_start_deg.to_radians();
        let wall = Vec3::new(-t0.cos(), t0.sin(), 0.0);
        let best = region_faces(&c, "trochlea")
            .iter()
            .map(|&f| m.face_normals()[f].dot(&wall))
            .fold(f64::MIN, f64::max);
        assert!(
            best > 0.99,
            "{file}: groove end faces {best:.3} of posterior"
        );
    }
}
