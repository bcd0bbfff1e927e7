//! Diagnose which springs of the seated PS model need BVH fallbacks.
use tkr::contact::press::press;
fn main() {
    let imp = tkr::model::implant::Implant::load(
        &tkr::model::implant::resolve_implant("ps_medium").unwrap(),
    )
    .unwrap();
    let pair = &imp.tibiofemoral;
    let t = pair.target();
    let seat = press(pair, &imp.flexion_axis, 0.0, 700.0).unwrap();
    let inv = seat.pose.inverse();
    let fem_regions = imp.femoral.regions.face_region();
    let mut n = 0;
    for (i, p) in pair.layer().points.iter().enumerate() {
        let q = inv * p;
        let c = t.closest_cold(&q);
        let d = c.distance;
        let (_, ok) = t.closest_warm(&q, c.triangle);
        let clr = if d > 0.0 {
            t.clearance(&q, d, c.triangle, 1e-3)
        } else {
            0.0
        };
        if !ok && clr < 2e-5 {
            n += 1;
            if n < 30 {
                println!("spring {i} region {} d {:.4} mm sep {:.3} mm feature {:?} femoral region {} clearance {:.4} mm",
                    pair.layer().region[i], d * 1e3, t.separation(c.triangle) * 1e3, c.feature, fem_regions[c.triangle as usize], clr * 1e3);
            }
        }
    }
    println!("{n} springs not certified with clearance < 20 um");
}
