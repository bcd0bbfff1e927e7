//! The built-in frame tests ([`TestSpec`]: the AP drawer and IE rotation
//! of `tkr run ap-drawer|ie-rotation` and the secondary-DOF study) as
//! protocols, run by the protocol engine like any script.

use crate::error::Result;
use crate::protocol::spec::Protocol;
use crate::testframe::run::{Method, RunOutcome};
use crate::testframe::test_spec::{channels, Neutral, Test, TestSpec};
use crate::testframe::TestFrame;

/// Run `spec` on `frame` with `method`, handing each sample as a channel row
/// (see [`channels`]) to `out`. Runs through the protocol engine
/// ([`crate::protocol::exec`]) as [`protocol_of`].
pub fn run_test(
    frame: &TestFrame,
    spec: &TestSpec,
    method: &Method,
    out: &mut dyn FnMut(&[f64]) -> Result<()>,
) -> Result<(RunOutcome, Neutral)> {
    spec.validate()?;
    let p = protocol_of(spec, frame, method);
    let n = channels(frame).len();
    let o = crate::protocol::exec::run_on(&p, frame, None, &mut |r| out(&r[..n]))?;
    Ok((
        RunOutcome {
            samples: o.samples,
            stopped: o.stopped,
            work: o.work.join("; "),
        },
        o.neutral,
    ))
}

/// `spec` as a one-phase protocol on `frame`: the drive prescribed from
/// neutral, the secondary DOFs locked at neutral or free, SI free under the
/// axial load.
pub fn protocol_of(spec: &TestSpec, frame: &TestFrame, method: &Method) -> Protocol {
    use crate::protocol::spec::{Driver, ModelSpec, Phase};
    let (drive, third, name) = match spec.test {
        Test::ApDrawer { .. } => ("ap", "ie", "ap_drawer"),
        Test::IeRotation { .. } => ("ie", "ap", "ie_rotation"),
    };
    let lock = |free: bool| {
        if free {
            Driver::Free
        } else {
            Driver::Lock(Some(0.0))
        }
    };
    Protocol {
        name: name.into(),
        origin: "Rust API (TestSpec)".into(),
        model: ModelSpec {
            implant: frame.implant.name.clone(),
            frame: frame.options.clone(),
        },
        settle_load: spec.settle_load,
        sample_interval: spec.sample_interval,
        method: method.clone(),
        phases: vec![Phase {
            name: "test".into(),
            duration: spec.duration(),
            axial: Some(spec.axial.clone()),
            drivers: vec![
                (drive.into(), Driver::Prescribe(spec.motion())),
                ("ml".into(), lock(spec.secondary.ml)),
                ("vv".into(), lock(spec.secondary.vv)),
                (third.into(), lock(spec.secondary.third)),
            ],
            stops: vec![],
            hook: None,
        }],
        record: None,
        params: Vec::new(),
    }
}
