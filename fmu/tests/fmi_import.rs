//! tkr.fmu through a third-party Rust importer, the `fmi` crate (FMI 2.0
//! import side): it parses our modelDescription.xml, unpacks the archive,
//! binds tkr.so and runs the default drawer to its end, where fmi2DoStep
//! reports Discard and the terminated status is set.

use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common};
use fmi::fmi2::{Fmi2Error, Fmi2Res};
use fmi::traits::FmiImport;

mod common;

#[test]
fn the_fmi_crate_imports_and_runs_tkr_fmu() {
    let file = common::packed("fmi-import").fmu;

    let import: Fmi2Import = fmi::import::from_path(&file).unwrap();
    let md = import.model_description();
    assert_eq!(md.model_name, "tkr");
    let vr = |name: &str| {
        md.get_model_variables()
            .find(|v| v.name == name)
            .unwrap_or_else(|| panic!("{name} in the model description"))
            .value_reference
    };
    let ex = md.default_experiment.as_ref().expect("DefaultExperiment");
    let h = ex.step_size.expect("stepSize");
    let mut inst = import.instantiate_cs("fmi-crate", false, true).unwrap();
    inst.set_real(&[vr("cycles"), vr("dt")], &[0.5, 0.2])
        .unwrap();
    inst.setup_experiment(None, 0.0, None).unwrap();
    inst.enter_initialization_mode().unwrap();
    inst.exit_initialization_mode().unwrap();
    let (ap, force) = (vr("ap"), vr("ap_force"));
    let mut t = 0.0;
    let mut peak: f64 = 0.0;
    let mut steps = 0;
    loop {
        match inst.do_step(t, 0.2, true) {
            Ok(Fmi2Res::OK) => {}
            Err(Fmi2Error::Discard) => break,
            other => panic!("doStep at {t}: {other:?}"),
        }
        t += 0.2;
        steps += 1;
        let mut v = [0.0; 2];
        inst.get_real(&[ap, force], &mut v).unwrap();
        assert!(v.iter().all(|x| x.is_finite()));
        peak = peak.max(v[1].abs());
        assert!(steps < 100);
    }
    assert_eq!(steps, 40, "8 s at 0.2 s");
    assert!(peak > 10.0, "{peak}");
    assert!(inst.terminated().unwrap());
    assert!((inst.last_successful_time().unwrap() - 8.0).abs() < 1e-9);
    assert!(h > 0.0);
}
