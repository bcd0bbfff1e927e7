//! The frame's test protocols (MODEL_SPEC 1.3-1.4): AP drawer (insert AP
//! displacement-controlled from neutral between its limits) and IE rotation
//! (femoral IE angle-controlled, insert locked at neutral), each with its
//! secondary degrees of freedom locked or free, an axial load profile and a
//! fixed sample interval. A [`TestSpec`] is the typed parameter set of the
//! packaged scripts `lua/ap_drawer.lua` and `lua/ie_rotation.lua`, which
//! define the protocol (`crate::lua::frame_tests` runs them); [`prepare`]
//! sets the frame up the same way for the AP limit search, which steps
//! outside a protocol. The channels every frame run records are in
//! [`crate::testframe::channels`].

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::multibody::CoordMode;
use crate::profile::Profile;
use crate::testframe::run::{prescribed, settle_to_neutral};
use crate::testframe::{FrameSim, TestFrame};

/// Which test.
#[derive(Clone, Debug, PartialEq)]
pub enum Test {
    /// Insert AP displacement: `anterior` and `posterior` limits (m, both
    /// positive), cycled from neutral.
    ApDrawer { anterior: f64, posterior: f64 },
    /// Femoral IE rotation: +-`amplitude` (rad) about neutral.
    IeRotation { amplitude: f64 },
}

/// Secondary degrees of freedom: free (true) or locked at neutral (false).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Secondary {
    pub ml: bool,
    pub vv: bool,
    /// AP drawer: femoral IE; IE rotation: insert AP.
    pub third: bool,
}

/// A complete test: what is driven, how, under what load.
#[derive(Clone, Debug, PartialEq)]
pub struct TestSpec {
    pub test: Test,
    /// Cycle frequency, Hz (MODEL_SPEC 1.3: 0.125).
    pub freq: f64,
    /// Full cycles (multiple of 0.5).
    pub cycles: f64,
    /// Axial compression, N, as a function of time.
    pub axial: Profile,
    /// Load for the neutral position, N (MODEL_SPEC 1.3: 50).
    pub settle_load: f64,
    pub secondary: Secondary,
    /// Output sample interval, s.
    pub sample_interval: f64,
}

impl TestSpec {
    /// MODEL_SPEC 1.3 validation AP drawer: VV and SI free, ML and IE locked.
    pub fn ap_drawer(anterior: f64, posterior: f64, axial: f64) -> TestSpec {
        TestSpec {
            test: Test::ApDrawer {
                anterior,
                posterior,
            },
            freq: 0.125,
            cycles: 3.0,
            axial: Profile::Constant(axial),
            settle_load: 50.0,
            secondary: Secondary {
                ml: false,
                vv: true,
                third: false,
            },
            sample_interval: 0.04,
        }
    }

    /// MODEL_SPEC 1.3 IE rotation: insert locked at neutral, VV and SI free.
    pub fn ie_rotation(amplitude: f64, axial: f64) -> TestSpec {
        TestSpec {
            test: Test::IeRotation { amplitude },
            secondary: Secondary {
                ml: false,
                vv: true,
                third: false,
            },
            ..TestSpec::ap_drawer(0.0, 0.0, axial)
        }
    }

    pub fn validate(&self) -> Result<()> {
        let ctx = "test protocol";
        match self.test {
            Test::ApDrawer {
                anterior,
                posterior,
            } => {
                for (n, v) in [("anterior", anterior), ("posterior", posterior)] {
                    if !(v.is_finite() && v > 0.0) {
                        return Err(Error::parameter(ctx, n, v, "a positive AP limit in metres"));
                    }
                }
            }
            Test::IeRotation { amplitude } => {
                if !(amplitude.is_finite() && amplitude > 0.0) {
                    return Err(Error::parameter(
                        ctx,
                        "amplitude",
                        amplitude,
                        "a positive IE amplitude in radians",
                    ));
                }
            }
        }
        crate::error::require_positive(ctx, "settle_load", self.settle_load)?;
        self.axial.validate(&format!("{ctx}: axial load"))?;
        self.motion().validate(ctx)?;
        Ok(())
    }

    /// The drive from neutral (m or rad against time).
    pub fn motion(&self) -> Profile {
        match self.test {
            Test::ApDrawer {
                anterior,
                posterior,
            } => Profile::cycle(-posterior, anterior, self.freq, self.cycles),
            Test::IeRotation { amplitude } => {
                Profile::cycle(-amplitude, amplitude, self.freq, self.cycles)
            }
        }
    }

    /// Length of the test, s.
    pub fn duration(&self) -> f64 {
        self.motion().duration().unwrap_or(self.cycles / self.freq)
    }
}

/// Neutral position the drive is measured from, in the frame's
/// coordinates: the insert's AP and ML slider positions and the femur's SI,
/// m. Zero on each is the implant as assembled (the insert's and the
/// femoral component's meshes in their common implant frame), so these
/// are the insert's position relative to the femoral component there.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Neutral {
    pub ap: f64,
    pub ml: f64,
    pub si: f64,
}

impl Neutral {
    /// One line for a run's summary.
    pub fn describe(&self, settle_load: f64) -> String {
        format!(
            "neutral under {settle_load} N: insert AP {:+.4} mm, ML {:+.4} mm, femur SI {:+.4} mm (from the implant as assembled)",
            self.ap * 1e3,
            self.ml * 1e3,
            self.si * 1e3
        )
    }

    /// Write it as a one-row CSV (columns with units) at `path`.
    pub fn write_csv(&self, path: &std::path::Path, settle_load: f64) -> Result<()> {
        let mut set = crate::output::ChannelSet::new();
        set.add("settle_load", "N", "axial load of the neutral search")?;
        set.add("ap", "m", "insert AP from the implant as assembled")?;
        set.add("ml", "m", "insert ML from the implant as assembled")?;
        set.add("si", "m", "femur SI from the implant as assembled")?;
        let mut sink = crate::output::CsvSink::create(path, &set)?;
        sink.write_row(&[settle_load, self.ap, self.ml, self.si])?;
        sink.finish().map(|_| ())
    }
}

/// Set up the simulation of `spec` on `frame`: settle to neutral, lock or
/// free the secondary DOFs, attach the drive and the axial load.
pub fn prepare<'f>(frame: &'f TestFrame, spec: &TestSpec) -> Result<(FrameSim<'f>, Neutral)> {
    spec.validate()?;
    let c = frame.c;
    let mut sim = FrameSim::new(frame);
    let (third, is_ap) = match spec.test {
        Test::ApDrawer { .. } => (c.ie, true),
        Test::IeRotation { .. } => (c.ap, false),
    };
    let neutral = settle_to_neutral(&mut sim, spec.settle_load)?;
    let (ap0, ml0) = (neutral.ap, neutral.ml);
    let lock = |free: bool, v: f64| {
        if free {
            CoordMode::Free
        } else {
            CoordMode::Locked(v)
        }
    };
    sim.set_mode(c.ml, lock(spec.secondary.ml, ml0));
    sim.set_mode(c.vv, lock(spec.secondary.vv, 0.0));
    sim.set_mode(
        third,
        lock(spec.secondary.third, if is_ap { 0.0 } else { ap0 }),
    );
    let m = spec.motion();
    let (drive, offset) = if is_ap { (c.ap, ap0) } else { (c.ie, 0.0) };
    sim.set_mode(
        drive,
        prescribed(move |t| {
            let (x, v, a) = m.eval(t);
            (offset + x, v, a)
        }),
    );
    let axial = spec.axial.clone();
    sim.axial = Arc::new(move |t| axial.eval(t).0);
    Ok((sim, neutral))
}

pub use crate::testframe::channels::{channels, row, ChannelDef};

/// How an AP limit was found.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectedLimit {
    /// Distance from neutral, m (positive).
    pub limit: f64,
    pub reason: String,
}

/// Find the AP drawer limits (MODEL_SPEC 1.3: "limits = dislocation or
/// cam-spine engagement"): push the insert quasi-statically from neutral in
/// `step` increments, anteriorly then posteriorly, with the secondary DOFs
/// and axial load of `spec` (at its start value), and stop at the first of:
/// springs engaged on a `spine` region (cam-spine engagement), the AP force
/// passing its peak (the femur riding over the rim: dislocation), lost
/// equilibrium, or `max`.
pub fn detect_ap_limits(
    frame: &TestFrame,
    spec: &TestSpec,
    step: f64,
    max: f64,
) -> Result<(DetectedLimit, DetectedLimit)> {
    crate::error::require_positive("limit detection", "step", step)?;
    crate::error::require_positive("limit detection", "max", max)?;
    let mut probe = spec.clone();
    probe.test = Test::ApDrawer {
        anterior: max,
        posterior: max,
    };
    let (mut sim, neutral) = prepare(frame, &probe)?;
    let c = frame.c;
    let w0 = probe.axial.eval(0.0).0;
    sim.axial = Arc::new(move |_| w0);
    let spine = frame
        .implant
        .tibiofemoral
        .layer()
        .region_names
        .iter()
        .position(|r| r == "spine");
    let start: Vec<f64> = sim.data.q.iter().copied().collect();
    let mut found = Vec::new();
    for dir in [1.0, -1.0] {
        for (i, v) in start.iter().enumerate() {
            sim.data.q[i] = *v;
        }
        let mut peak: f64 = 0.0;
        let mut limit = DetectedLimit {
            limit: max,
            reason: format!("no limit within {:.1} mm", max * 1e3),
        };
        let n = (max / step).ceil() as usize;
        for k in 1..=n {
            let x = (k as f64 * step).min(max);
            sim.set_mode(c.ap, CoordMode::Locked(neutral.ap + dir * x));
            if sim.equilibrium(0.0, 1e-6).is_err() {
                // The last position that still held.
                limit = DetectedLimit {
                    limit: (x - step).max(step),
                    reason: "equilibrium lost beyond it (dislocation)".into(),
                };
                break;
            }
            let s = sim.sample_current(0.0, false);
            if let Some(r) = spine {
                if s.engaged[r] > 0 {
                    limit = DetectedLimit {
                        limit: x,
                        reason: "cam-spine engagement".into(),
                    };
                    break;
                }
            }
            let f = dir * s.actuator[c.ap.index()];
            if f < peak - 1e-3 * peak.abs().max(1.0) {
                limit = DetectedLimit {
                    limit: x - step,
                    reason: format!("AP force past its peak ({peak:.1} N): dislocation"),
                };
                break;
            }
            peak = peak.max(f);
        }
        found.push(limit);
    }
    let post = found.pop().unwrap();
    let ant = found.pop().unwrap();
    Ok((ant, post))
}
