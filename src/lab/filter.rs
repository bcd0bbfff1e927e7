//! Zero-phase Butterworth low-pass filtering of measured channels and
//! explicit handling of gaps (missing samples).
//!
//! Design: the analogue Butterworth prototype of order N,
//! `|H(jW)|^2 = 1 / (1 + (W/Wc)^(2N))`, with the cutoff prewarped,
//! `Wc = 2 fs tan(pi fc / fs)`, mapped to the z-plane by the bilinear
//! transform `s = 2 fs (z - 1)/(z + 1)`. The digital response is then exactly
//! `|H(f)|^2 = 1 / (1 + (tan(pi f/fs) / tan(pi fc/fs))^(2N))`, -3 dB at fc.
//! The filter is kept as second-order sections (one per conjugate pole pair
//! `s^2 + 2 sin(pi (2k+1)/(2N)) Wc s + Wc^2`, plus `s + Wc` for odd N):
//! with `w = tan(pi fc/fs)` and `c = 2 sin(.)` a section is
//! `b = w^2 [1, 2, 1]`, `a = [1 + c w + w^2, 2 (w^2 - 1), 1 - c w + w^2]`.
//!
//! Zero phase: [`Butterworth::filtfilt`] runs the filter forward and then
//! backward (Gustafsson's forward-backward scheme as in scipy's
//! `sosfiltfilt`), so the phase cancels and the magnitude is `|H|^2`
//! (-6 dB at fc). Edges: the signal is extended at each end by an odd
//! reflection about the end sample (`2 x0 - x[k]`), and each pass starts
//! from the steady state of a constant input equal to its first sample, so a
//! constant signal comes out unchanged and ramps do not ring at the ends.
//!
//! Gaps: NaN runs are found and reported ([`find_gaps`]); runs no longer
//! than a limit between two valid samples may be interpolated (linear or
//! cubic); longer ones stay missing, and the filter runs separately on each
//! valid segment. Nothing is ever set to zero.

use nalgebra::Complex;

use crate::error::{Error, Result};
use crate::lab::trc::MarkerData;

/// One second-order section, `H(z) = (b0 + b1 z^-1 + b2 z^-2) / (1 + a1 z^-1 + a2 z^-2)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Biquad {
    pub b: [f64; 3],
    /// `a[0]` is 1.
    pub a: [f64; 3],
}

impl Biquad {
    /// Gain at z = 1 (DC).
    pub fn dc_gain(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (self.a[0] + self.a[1] + self.a[2])
    }

    /// Frequency response at normalised angular frequency `omega` (rad per sample).
    pub fn response(&self, omega: f64) -> Complex<f64> {
        let z1 = Complex::from_polar(1.0, -omega);
        let z2 = z1 * z1;
        let num = self.b[0] + z1 * self.b[1] + z2 * self.b[2];
        let den = self.a[0] + z1 * self.a[1] + z2 * self.a[2];
        num / den
    }

    /// Transposed direct-form-II state at steady state for a unit constant input.
    fn unit_steady_state(&self) -> [f64; 2] {
        let g = self.dc_gain();
        let z2 = self.b[2] - self.a[2] * g;
        let z1 = self.b[1] - self.a[1] * g + z2;
        [z1, z2]
    }
}

/// A digital Butterworth low-pass as second-order sections.
#[derive(Clone, Debug, PartialEq)]
pub struct Butterworth {
    pub order: usize,
    /// Cutoff (-3 dB of one pass), Hz.
    pub cutoff: f64,
    /// Sample rate, Hz.
    pub rate: f64,
    sections: Vec<Biquad>,
}

/// Highest order accepted: beyond it the sections lose precision at lab
/// cutoffs and nothing in the lab needs it.
pub const MAX_ORDER: usize = 16;

impl Butterworth {
    /// Design an order-`order` low-pass with cutoff `cutoff` Hz at `rate` Hz.
    pub fn lowpass(order: usize, cutoff: f64, rate: f64) -> Result<Butterworth> {
        let ctx = "Butterworth low-pass";
        if order == 0 || order > MAX_ORDER {
            return Err(Error::parameter(
                ctx,
                "order",
                order,
                format!("an order from 1 to {MAX_ORDER}"),
            ));
        }
        if !(rate.is_finite() && rate > 0.0) {
            return Err(Error::parameter(
                ctx,
                "rate",
                rate,
                "a positive sample rate in Hz",
            ));
        }
        if !(cutoff.is_finite() && cutoff > 0.0 && cutoff < 0.5 * rate) {
            return Err(Error::parameter(
                ctx,
                "cutoff",
                cutoff,
                format!(
                    "a cutoff in Hz between 0 and the Nyquist frequency {}",
                    0.5 * rate
                ),
            ));
        }
        let w = (std::f64::consts::PI * cutoff / rate).tan();
        let mut sections = Vec::with_capacity(order.div_ceil(2));
        for k in 0..order / 2 {
            let c = 2.0 * (std::f64::consts::PI * (2 * k + 1) as f64 / (2 * order) as f64).sin();
            let a0 = 1.0 + c * w + w * w;
            sections.push(Biquad {
                b: [w * w / a0, 2.0 * w * w / a0, w * w / a0],
                a: [1.0, 2.0 * (w * w - 1.0) / a0, (1.0 - c * w + w * w) / a0],
            });
        }
        if order % 2 == 1 {
            let a0 = 1.0 + w;
            sections.push(Biquad {
                b: [w / a0, w / a0, 0.0],
                a: [1.0, (w - 1.0) / a0, 0.0],
            });
        }
        Ok(Butterworth {
            order,
            cutoff,
            rate,
            sections,
        })
    }

    /// The lab default: 4th order, 10 Hz on 100 Hz data (MODEL_SPEC 5).
    pub fn lab_default() -> Butterworth {
        Butterworth::lowpass(4, 10.0, 100.0).expect("valid constant design")
    }

    pub fn sections(&self) -> &[Biquad] {
        &self.sections
    }

    /// Complex response of one (causal) pass at `f` Hz.
    pub fn response(&self, f: f64) -> Complex<f64> {
        let omega = 2.0 * std::f64::consts::PI * f / self.rate;
        self.sections
            .iter()
            .fold(Complex::new(1.0, 0.0), |acc, s| acc * s.response(omega))
    }

    /// `|H(f)|` of one pass.
    pub fn magnitude(&self, f: f64) -> f64 {
        self.response(f).norm()
    }

    /// Samples of padding at each end used by [`Butterworth::filtfilt`] (as
    /// scipy's `sosfiltfilt`: three times the number of filter coefficients).
    pub fn default_padding(&self) -> usize {
        3 * (2 * self.sections.len() + 1)
    }

    /// One causal pass starting from the steady state of a constant input
    /// `x[0]` (so a constant signal passes unchanged).
    pub fn filter(&self, x: &[f64]) -> Vec<f64> {
        let mut y = x.to_vec();
        let Some(&x0) = x.first() else {
            return y;
        };
        let mut level = x0;
        for s in &self.sections {
            let [u1, u2] = s.unit_steady_state();
            let (mut z1, mut z2) = (u1 * level, u2 * level);
            for v in y.iter_mut() {
                let xin = *v;
                let out = s.b[0] * xin + z1;
                z1 = s.b[1] * xin - s.a[1] * out + z2;
                z2 = s.b[2] * xin - s.a[2] * out;
                *v = out;
            }
            level *= s.dc_gain();
        }
        y
    }

    /// Zero-phase forward-backward filtering with odd-reflection padding.
    /// Every sample must be finite (fill or split gaps first:
    /// [`filter_with_gaps`]).
    pub fn filtfilt(&self, x: &[f64]) -> Result<Vec<f64>> {
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(Error::parameter(
                "filtfilt",
                format!("sample {i}"),
                x[i],
                "finite samples; find and fill gaps first (filter_with_gaps)",
            ));
        }
        let n = x.len();
        if n < 2 {
            return Ok(x.to_vec());
        }
        let pad = self.default_padding().min(n - 1);
        let mut ext = Vec::with_capacity(n + 2 * pad);
        for k in (1..=pad).rev() {
            ext.push(2.0 * x[0] - x[k]);
        }
        ext.extend_from_slice(x);
        for k in 1..=pad {
            ext.push(2.0 * x[n - 1] - x[n - 1 - k]);
        }
        let mut y = self.filter(&ext);
        y.reverse();
        let mut y = self.filter(&y);
        y.reverse();
        Ok(y[pad..pad + n].to_vec())
    }
}

/// A run of missing (non-finite) samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Gap {
    /// First missing sample.
    pub start: usize,
    /// Number of missing samples.
    pub len: usize,
}

/// Every maximal run of non-finite samples.
pub fn find_gaps(x: &[f64]) -> Vec<Gap> {
    let mut gaps = Vec::new();
    let mut i = 0;
    while i < x.len() {
        if x[i].is_finite() {
            i += 1;
            continue;
        }
        let start = i;
        while i < x.len() && !x[i].is_finite() {
            i += 1;
        }
        gaps.push(Gap {
            start,
            len: i - start,
        });
    }
    gaps
}

/// How gaps are filled before filtering.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Interpolation {
    /// Leave every gap missing.
    None,
    /// Straight line between the valid samples on either side.
    Linear,
    /// Cubic through two valid samples on each side (Lagrange), linear when
    /// only one is available on a side.
    Cubic,
}

/// What happened to one gap.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GapReport {
    pub gap: Gap,
    /// Whether it was interpolated; otherwise it is still missing.
    pub filled: bool,
}

/// Fill gaps of at most `max_gap` samples that have a valid sample on both
/// sides; gaps at the ends or longer stay missing. Returns the filled series
/// and the fate of every gap.
pub fn fill_gaps(x: &[f64], max_gap: usize, method: Interpolation) -> (Vec<f64>, Vec<GapReport>) {
    let mut y = x.to_vec();
    let gaps = find_gaps(x);
    let mut reports = Vec::with_capacity(gaps.len());
    for g in gaps {
        let end = g.start + g.len;
        let inside = g.start > 0 && end < x.len();
        let filled = method != Interpolation::None && inside && g.len <= max_gap;
        if filled {
            let (i0, i1) = (g.start - 1, end);
            let (x0, x1) = (x[i0], x[i1]);
            // Outer support points for the cubic: valid samples next to the gap's neighbours.
            let outer = if method == Interpolation::Cubic
                && i0 >= 1
                && i1 + 1 < x.len()
                && x[i0 - 1].is_finite()
                && x[i1 + 1].is_finite()
            {
                Some((i0 - 1, i1 + 1))
            } else {
                None
            };
            for (k, v) in y.iter_mut().enumerate().take(end).skip(g.start) {
                *v = match outer {
                    Some((im, ip)) => {
                        let ts = [im as f64, i0 as f64, i1 as f64, ip as f64];
                        let vs = [x[im], x0, x1, x[ip]];
                        lagrange(&ts, &vs, k as f64)
                    }
                    None => {
                        let s = (k - i0) as f64 / (i1 - i0) as f64;
                        x0 + s * (x1 - x0)
                    }
                };
            }
        }
        reports.push(GapReport { gap: g, filled });
    }
    (y, reports)
}

fn lagrange(ts: &[f64; 4], vs: &[f64; 4], t: f64) -> f64 {
    let mut sum = 0.0;
    for i in 0..4 {
        let mut w = 1.0;
        for j in 0..4 {
            if i != j {
                w *= (t - ts[j]) / (ts[i] - ts[j]);
            }
        }
        sum += w * vs[i];
    }
    sum
}

/// Gap options for [`filter_with_gaps`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GapOptions {
    /// Longest gap filled, samples.
    pub max_gap: usize,
    pub method: Interpolation,
}

impl Default for GapOptions {
    /// Lab default: cubic fill of gaps up to 10 samples (0.1 s at 100 Hz).
    fn default() -> Self {
        GapOptions {
            max_gap: 10,
            method: Interpolation::Cubic,
        }
    }
}

/// Fill the short gaps, then filter each remaining run of valid samples on
/// its own (zero phase); samples still missing stay NaN.
pub fn filter_with_gaps(
    filter: &Butterworth,
    x: &[f64],
    gaps: GapOptions,
) -> Result<(Vec<f64>, Vec<GapReport>)> {
    let (filled, reports) = fill_gaps(x, gaps.max_gap, gaps.method);
    let mut out = filled.clone();
    let mut i = 0;
    while i < filled.len() {
        if !filled[i].is_finite() {
            i += 1;
            continue;
        }
        let start = i;
        while i < filled.len() && filled[i].is_finite() {
            i += 1;
        }
        let seg = filter.filtfilt(&filled[start..i])?;
        out[start..i].copy_from_slice(&seg);
    }
    Ok((out, reports))
}

/// Gaps of one marker after [`filter_markers`].
#[derive(Clone, Debug, PartialEq)]
pub struct MarkerGaps {
    pub marker: String,
    pub gaps: Vec<GapReport>,
}

/// Filter every marker trajectory of a trial (each coordinate zero-phase,
/// gaps handled per [`filter_with_gaps`]); the filter's rate must match the
/// data's. Returns the filtered data and, for markers with gaps, what was
/// done with each gap.
pub fn filter_markers(
    data: &MarkerData,
    filter: &Butterworth,
    gaps: GapOptions,
) -> Result<(MarkerData, Vec<MarkerGaps>)> {
    if (filter.rate - data.rate).abs() > 1e-9 * data.rate {
        return Err(Error::parameter(
            "filter_markers",
            "rate",
            filter.rate,
            format!("the data rate {} Hz of the trial", data.rate),
        ));
    }
    let mut out = data.clone();
    let mut report = Vec::new();
    for m in 0..data.num_markers() {
        let xyz = data.coordinate_series(m);
        let mut filtered: [Vec<f64>; 3] = Default::default();
        let mut marker_gaps = Vec::new();
        for k in 0..3 {
            let (y, r) = filter_with_gaps(filter, &xyz[k], gaps)
                .map_err(|e| e.context(format!("marker `{}`", data.names[m])))?;
            filtered[k] = y;
            if k == 0 {
                marker_gaps = r;
            }
        }
        out.set_coordinate_series(m, &filtered);
        if !marker_gaps.is_empty() {
            report.push(MarkerGaps {
                marker: data.names[m].clone(),
                gaps: marker_gaps,
            });
        }
    }
    Ok((out, report))
}
