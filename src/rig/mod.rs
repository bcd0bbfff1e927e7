//! The Oxford-type dynamic knee rig (MODEL_SPEC 4, issue 7): the rig model
//! (`model`: file schema, multibody tree, implant with its patellar button,
//! tendon and cable geometry), one rig simulation with its quasi-static
//! equilibrium and measurements (`sim`), and the squat (`squat`: a sequence
//! of equilibria at prescribed knee flexion, tubercle calibration to a
//! patellar height, output channels and CSV), the rig in time and the
//! stability of a pose (`dynamic`), and the command-line glue
//! (`cli`: a clap subcommand enum and its runner). See docs/rig.md.

pub mod cli;
pub mod dynamic;
pub mod model;
pub mod protocol;
pub mod sim;
pub mod squat;
pub mod stepper;
pub mod study;
pub mod wrap;

pub use model::{default_rig_path, ButtonDesign, PclRope, RigBodies, RigCoords, RigModel};
pub use protocol::{
    load_model, run_rig, run_rig_to_dir, Activity, PatellaReference, RigFiles, RigOutcome,
    RigProtocol,
};
pub use sim::{Drive, RigLoads, RigSample, RigSim, RigState, TendonSetup};
pub use squat::{
    calibrate_tubercle, measure_patellar_height, run_poses, run_squat, run_squat_default,
    solve_pose, squat_channels, squat_row, tension_pcl, write_squat_csv, SquatOptions, SquatResult,
    SquatSample,
};
pub use study::{run_rig_study, RigStudy, StudyReport, StudyRun};

/// What a rig script builds: one protocol or a study.
#[derive(Clone, Debug, PartialEq)]
pub enum RigPlan {
    Single(Box<RigProtocol>),
    Study(RigStudy),
    /// Rig activities with fixation designs analysed on each
    /// (`tkr.micromotion_study`, crate::micromotion::study).
    Micromotion(Box<crate::micromotion::study::MicromotionStudy>),
}
