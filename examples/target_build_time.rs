//! Prints how long the contact preparation steps take for a real mesh pair.
fn main() {
    let dir = tkr::model::implant::models_dir().join("implants/meshes/grand_challenge_dm");
    let t0 = std::time::Instant::now();
    let fem = tkr::geometry::stl::read_stl(&dir.join("femoral_component_contact.stl")).unwrap();
    let ins = tkr::geometry::stl::read_stl(&dir.join("tibial_insert_contact.stl")).unwrap();
    println!("read: {:?}", t0.elapsed());
    let t0 = std::time::Instant::now();
    let _t = tkr::contact::TargetMesh::new(fem).unwrap();
    println!("target: {:?}", t0.elapsed());
    let t0 = std::time::Instant::now();
    let n = ins.num_triangles();
    let comp = tkr::geometry::Component {
        mesh: ins,
        regions: tkr::geometry::RegionMap::single("all", n),
    };
    let spec = tkr::geometry::springs::RegionLayerSpec {
        region: "all".into(),
        target_area: 1.7e-6,
        stiffness: Some(4.4e5),
        pressure_stiffness: None,
        material: None,
        damping: None,
        pressure_damping: None,
    };
    let l = tkr::geometry::springs::SpringLayer::build(&comp, &[spec], "x").unwrap();
    println!("layer ({} springs): {:?}", l.len(), t0.elapsed());
}
