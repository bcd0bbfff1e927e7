//! Prints how long the contact target preparation takes for a dense mesh.
fn main() {
    let mesh = tkr::geometry::shapes::sphere_cap(0.03, 0.6, 150).unwrap();
    let n = mesh.num_triangles();
    let t0 = std::time::Instant::now();
    let _t = tkr::contact::TargetMesh::new(mesh).unwrap();
    println!("{n} triangles: {:?}", t0.elapsed());
}
