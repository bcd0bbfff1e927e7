//! Per-region contact summary: engaged springs, force, contact area, centre
//! of pressure and peak pressure.

use crate::math::{Pt3, Vec3};

/// Contact on one region of the spring layer, in the base body's frame.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RegionSummary {
    pub name: String,
    /// Springs in compression (negative signed distance).
    pub engaged: usize,
    /// Sum of the normal spring forces, N.
    pub normal_force: f64,
    /// Resultant force on the target from this region (base frame), N.
    pub force: Vec3,
    /// Area of the engaged springs, m^2.
    pub area: f64,
    /// Centre of pressure (normal-force-weighted spring point, base frame), m.
    /// At the origin when nothing is engaged.
    pub centre_of_pressure: Pt3,
    /// Largest spring pressure (normal force / area), Pa.
    pub peak_pressure: f64,
    cop_sum: Vec3,
}

impl RegionSummary {
    pub fn new(name: &str) -> RegionSummary {
        RegionSummary {
            name: name.to_string(),
            ..Default::default()
        }
    }

    pub(crate) fn clear(&mut self) {
        let name = std::mem::take(&mut self.name);
        *self = RegionSummary {
            name,
            ..Default::default()
        };
    }

    #[inline]
    pub(crate) fn add(&mut self, p: &Pt3, lambda: f64, force: &Vec3, area: f64) {
        self.engaged += 1;
        self.area += area;
        self.normal_force += lambda;
        self.force += force;
        self.cop_sum += p.coords * lambda;
        let pressure = lambda / area;
        if pressure > self.peak_pressure {
            self.peak_pressure = pressure;
        }
    }

    pub(crate) fn finish(&mut self) {
        self.centre_of_pressure = if self.normal_force > 0.0 {
            Pt3::from(self.cop_sum / self.normal_force)
        } else {
            Pt3::origin()
        };
    }
}
