//! Load an implant model and print its meshes and spring counts.
//! `cargo run --example load_implant -- ps_medium`
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let name = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "ps_medium".into());
    let t0 = std::time::Instant::now();
    let imp = tkr::implants::Implant::load(&tkr::implants::resolve_implant(&name)?)?;
    println!("{} loaded in {:?}", imp.name, t0.elapsed());
    for (what, c) in [("femoral", &imp.femoral), ("insert", &imp.insert)] {
        println!(
            "{what}: {} triangles, regions {:?}",
            c.mesh.num_triangles(),
            c.regions.names()
        );
    }
    let layer = imp.tibiofemoral.layer();
    for (r, n) in layer.region_names.iter().enumerate() {
        let a: f64 = (0..layer.len())
            .filter(|&i| layer.region[i] as usize == r)
            .map(|i| layer.areas[i])
            .sum();
        let c = layer.count_in(r);
        println!(
            "  springs {n}: {c}, mean area {:.3} mm^2",
            a / c as f64 * 1e6
        );
    }
    Ok(())
}
