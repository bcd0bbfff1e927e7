//! The channel registry of the test frame: every channel a frame run
//! records, each one entry of name, unit, description, kind and the
//! extractor that reads its value from a sample. The CSV header, the rows,
//! the `tkr run` summaries, the Lua hooks' `ch` table, the FMU's output
//! variables and the viewer's plot all come from this one list, so adding a
//! channel is adding an entry.

use crate::testframe::protocols::Neutral;
use crate::testframe::{Sample, TestFrame};

/// A recorded channel: name, unit, description (what the CSV header, the
/// FMU and the viewer take).
pub type ChannelDef = (String, &'static str, String);

/// What a channel's values are.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// A physical quantity.
    Real,
    /// A count (springs engaged), held as a whole number.
    Integer,
}

type Extract = Box<dyn Fn(&Neutral, &Sample) -> f64 + Send + Sync>;

/// One channel: what it is and how to read it.
pub struct Channel {
    pub name: String,
    pub unit: &'static str,
    pub description: String,
    pub kind: Kind,
    extract: Extract,
}

/// The channels of a frame, in row order.
pub struct Registry {
    channels: Vec<Channel>,
}

impl Registry {
    /// Every channel of a run on `frame`: time, the drivable coordinates
    /// and their actuators, the axial load and contact force, each insert
    /// region's engaged springs and force, and the ligament's element,
    /// bundle and total tensions when it has one.
    pub fn of(frame: &TestFrame) -> Registry {
        let c = frame.c;
        let mut r = Registry {
            channels: Vec::new(),
        };
        r.real("time", "s", "simulation time", |_, s| s.t);
        let ap = c.ap.index();
        r.real(
            "ap",
            "m",
            "insert AP displacement from neutral (+ anterior)",
            move |n, s| s.q[ap] - n.ap,
        );
        r.real(
            "ap_force",
            "N",
            "AP actuator force on the insert carriage (+ anterior)",
            move |_, s| s.actuator[ap],
        );
        let ie = c.ie.index();
        r.real(
            "ie",
            "rad",
            "femoral IE rotation (+ about +Y)",
            move |_, s| s.q[ie],
        );
        r.real(
            "ie_torque",
            "N m",
            "IE actuator torque on the femoral yoke",
            move |_, s| s.actuator[ie],
        );
        let ml = c.ml.index();
        r.real(
            "ml",
            "m",
            "insert ML displacement from neutral (+ lateral)",
            move |n, s| s.q[ml] - n.ml,
        );
        let si = c.si.index();
        r.real(
            "si",
            "m",
            "femoral SI displacement from the neutral seat (+ superior)",
            move |n, s| s.q[si] - n.si,
        );
        let vv = c.vv.index();
        r.real(
            "vv",
            "rad",
            "femoral varus-valgus rotation (+ about +X)",
            move |_, s| s.q[vv],
        );
        let arm = c.arm.index();
        r.real(
            "arm_deflection",
            "rad",
            "fixture-compliance hinge rotation",
            move |_, s| s.q[arm],
        );
        r.real("axial_load", "N", "applied axial compression", |_, s| {
            s.axial
        });
        for (k, axis) in ["X", "Y", "Z"].iter().enumerate() {
            r.real(
                format!("contact_force_{}", axis.to_lowercase()),
                "N",
                format!("contact force on the femoral component, {axis}"),
                move |_, s| s.contact_force[k],
            );
        }
        for (k, region) in frame
            .implant
            .tibiofemoral
            .layer()
            .region_names
            .iter()
            .enumerate()
        {
            r.push(
                format!("engaged_springs_{region}"),
                "1",
                format!("springs in compression on the insert's {region} region"),
                Kind::Integer,
                Box::new(move |_, s| s.engaged[k] as f64),
            );
            r.real(
                format!("contact_force_{region}"),
                "N",
                format!("normal contact force on the insert's {region} region"),
                move |_, s| s.region_force[k],
            );
        }
        if let Some(fl) = &frame.ligament {
            let l = &fl.ligament;
            let n = &l.name;
            for (k, e) in l.elements.iter().enumerate() {
                r.real(
                    format!("{n}_{}_force", e.name),
                    "N",
                    format!("tension of {n} element {}", e.name),
                    move |_, s| s.ligament_tension[k],
                );
                r.real(
                    format!("{n}_{}_strain", e.name),
                    "1",
                    format!(
                        "strain (l - l0) / l0 of {n} element {} (negative: slack)",
                        e.name
                    ),
                    move |_, s| s.ligament_strain[k],
                );
            }
            for b in l.bundles() {
                let members: Vec<bool> = l.elements.iter().map(|e| e.bundle == b).collect();
                r.real(
                    format!("{n}_{b}_force"),
                    "N",
                    format!("sum of the {n} {b} element tensions"),
                    move |_, s| {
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
                |_, s| s.ligament_tension.iter().sum(),
            );
        }
        r
    }

    fn push(
        &mut self,
        name: impl Into<String>,
        unit: &'static str,
        description: impl Into<String>,
        kind: Kind,
        extract: Extract,
    ) {
        self.channels.push(Channel {
            name: name.into(),
            unit,
            description: description.into(),
            kind,
            extract,
        });
    }

    fn real(
        &mut self,
        name: impl Into<String>,
        unit: &'static str,
        description: impl Into<String>,
        extract: impl Fn(&Neutral, &Sample) -> f64 + Send + Sync + 'static,
    ) {
        self.push(name, unit, description, Kind::Real, Box::new(extract));
    }

    pub fn channels(&self) -> &[Channel] {
        &self.channels
    }

    /// Name, unit and description of each channel, in row order.
    pub fn defs(&self) -> Vec<ChannelDef> {
        self.channels
            .iter()
            .map(|c| (c.name.clone(), c.unit, c.description.clone()))
            .collect()
    }

    /// The row of a sample: each channel's value, in order.
    pub fn row(&self, n: &Neutral, s: &Sample) -> Vec<f64> {
        self.channels.iter().map(|c| (c.extract)(n, s)).collect()
    }
}

/// The channels of a frame run, in row order.
pub fn channels(frame: &TestFrame) -> Vec<ChannelDef> {
    Registry::of(frame).defs()
}

/// One channel row from a sample (a front end that keeps no registry;
/// the stepper keeps one).
pub fn row(frame: &TestFrame, n: &Neutral, s: &Sample) -> Vec<f64> {
    Registry::of(frame).row(n, s)
}
