//! The channel registry of the test frame: every channel a frame run
//! records, each one entry of name, unit, description, kind and the
//! extractor that reads its value from a sample. The CSV header, the rows,
//! the `tkr run` summaries, the Lua hooks' `ch` table, the FMU's output
//! variables and the viewer's plot all come from this one list, so adding a
//! channel is adding an entry.

pub use crate::output::Kind;
use crate::output::Registry;
use crate::testframe::test_spec::Neutral;
use crate::testframe::{Sample, TestFrame};

/// A recorded channel: name, unit, description and kind (what the CSV
/// header, the FMU and the viewer take).
pub type ChannelDef = crate::output::Channel;

/// Every channel of a run on `frame` with displacements from `n`: time,
/// the drivable coordinates and their actuators, the axial load and
/// contact force, each insert region's engaged springs and force, and the
/// ligament's element, bundle and total tensions when it has one.
pub fn registry(frame: &TestFrame, n: Neutral) -> Registry<'static, Sample> {
    let c = frame.c;
    let mut r: Registry<'static, Sample> = Registry::new();
    r.real("time", "s", "simulation time", |s| s.t);
    let ap = c.ap.index();
    r.real(
        "ap",
        "m",
        "insert AP displacement from neutral (+ anterior)",
        move |s| s.q[ap] - n.ap,
    );
    r.real(
        "ap_force",
        "N",
        "AP actuator force on the insert carriage (+ anterior): the contact's AP reaction plus the frame's AP bearing damper (its damping times the drive's velocity, also in quasi-static runs)",
        move |s| s.actuator[ap],
    );
    let ie = c.ie.index();
    r.real("ie", "rad", "femoral IE rotation (+ about +Y)", move |s| {
        s.q[ie]
    });
    r.real(
        "ie_torque",
        "N m",
        "IE actuator torque on the femoral yoke",
        move |s| s.actuator[ie],
    );
    let ml = c.ml.index();
    r.real(
        "ml",
        "m",
        "insert ML displacement from neutral (+ lateral)",
        move |s| s.q[ml] - n.ml,
    );
    let si = c.si.index();
    r.real(
        "si",
        "m",
        "femoral SI displacement from the neutral seat (+ superior)",
        move |s| s.q[si] - n.si,
    );
    let vv = c.vv.index();
    r.real(
        "vv",
        "rad",
        "femoral varus-valgus rotation (+ about +X)",
        move |s| s.q[vv],
    );
    let arm = c.arm.index();
    r.real(
        "arm_deflection",
        "rad",
        "fixture-compliance hinge rotation",
        move |s| s.q[arm],
    );
    r.real("axial_load", "N", "applied axial compression", |s| s.axial);
    for (k, axis) in ["X", "Y", "Z"].iter().enumerate() {
        r.real(
            format!("contact_force_{}", axis.to_lowercase()),
            "N",
            format!("contact force on the femoral component, {axis}"),
            move |s| s.contact_force[k],
        );
    }
    for (k, region) in regions(frame) {
        r.add(
            format!("engaged_springs_{region}"),
            "1",
            format!("springs in compression on the insert's {region} region"),
            Kind::Integer,
            move |s| s.engaged[k] as f64,
        );
        r.real(
            format!("contact_force_{region}"),
            "N",
            format!("sum of the spring normal-force magnitudes on the insert's {region} region (not its axial share: contact_fy_{region})"),
            move |s| s.region_force[k],
        );
    }
    ligament_channels(&mut r, frame);
    // Last, so that the columns before it keep their places.
    r.real(
        "ap_implant",
        "m",
        "insert AP position relative to the femoral component (+ anterior): the insert's implant-frame origin along the tibial AP axis, zero where the implant sits as assembled (a fixed frame, unlike `ap`, which is from each run's neutral)",
        move |s| s.q[ap],
    );
    for (k, region) in regions(frame) {
        r.real(
            format!("contact_fy_{region}"),
            "N",
            format!("axial (+Y) share of the contact force on the femoral component from the insert's {region} region"),
            move |s| s.region_fy[k],
        );
    }
    r
}

/// The insert's regions with their index in a sample's per-region lists.
fn regions(frame: &TestFrame) -> impl Iterator<Item = (usize, &String)> {
    frame
        .implant
        .tibiofemoral
        .layer()
        .region_names
        .iter()
        .enumerate()
}

/// The ligament's channels, when the frame has one: each element's tension
/// and strain, each bundle's and the whole ligament's tension.
fn ligament_channels(r: &mut Registry<'static, Sample>, frame: &TestFrame) {
    if let Some(fl) = &frame.ligament {
        let l = &fl.ligament;
        let n = &l.name;
        for (k, e) in l.elements.iter().enumerate() {
            r.real(
                format!("{n}_{}_force", e.name),
                "N",
                format!("tension of {n} element {}", e.name),
                move |s| s.ligament_tension[k],
            );
            r.real(
                format!("{n}_{}_strain", e.name),
                "1",
                format!(
                    "strain (l - l0) / l0 of {n} element {} (negative: slack)",
                    e.name
                ),
                move |s| s.ligament_strain[k],
            );
        }
        for b in l.bundles() {
            let members: Vec<bool> = l.elements.iter().map(|e| e.bundle == b).collect();
            r.real(
                format!("{n}_{b}_force"),
                "N",
                format!("sum of the {n} {b} element tensions"),
                move |s| {
                    members
                        .iter()
                        .zip(&s.ligament_tension)
                        .filter(|(m, _)| **m)
                        .map(|(_, f)| f)
                        .sum()
                },
            );
        }
        r.real(
            format!("{n}_force"),
            "N",
            format!("sum of all {n} element tensions"),
            |s| s.ligament_tension.iter().sum(),
        );
    }
}

/// The channels of a frame run, in row order (their names and units do
/// not depend on the neutral position).
pub fn channels(frame: &TestFrame) -> Vec<ChannelDef> {
    registry(frame, Neutral::default()).defs()
}

/// One channel row from a sample (for a front end that keeps no registry;
/// the stepper keeps one per run).
pub fn row(frame: &TestFrame, n: &Neutral, s: &Sample) -> Vec<f64> {
    registry(frame, *n).row(s)
}
