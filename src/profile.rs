//! Time profiles that drive a protocol: prescribed displacements and angles,
//! axial loads. Each profile is evaluated analytically with its first and
//! second time derivative (a prescribed coordinate needs q, q' and q'').
//! SI units throughout; the unit of the value is that of the driven quantity.
//!
//! Variants and the equations they implement:
//!
//! - `Constant(c)`: v = c.
//! - `Polynomial(c)`: v = sum_k c_k t^k (Horner with derivatives). The original
//!   fitted the AP-drawer axial load with a 25th-order polynomial in time
//!   (MODEL_SPEC 1.3).
//! - `Fourier`: v = offset + slope t + sum_k (a_k cos(k w t) + b_k sin(k w t)),
//!   w = 2 pi / period, k = 1..=n (the IE-rotation axial load: linear + 10-term
//!   Fourier series, MODEL_SPEC 1.3).
//! - `Table`: piecewise-linear interpolation of measured samples (a replayed
//!   load, [`Profile::from_csv`]); held at the first/last value outside the
//!   table. The derivative is the slope of the segment containing t (the right
//!   one at a knot), 0 outside; the second derivative is 0 (the kinks carry
//!   impulses that a piecewise-linear table cannot express).
//! - `Cycle`: start at neutral, then cycle between the limits (MODEL_SPEC 1.3:
//!   "the original blended a 4th-order polynomial ramp into a cosine"). See
//!   [`Profile::Cycle`] for the construction.
//! - `Ramp`: v = rate t for t >= 0 (e.g. a 3.4 mm/s AP laxity test).
//! - `Blend`: a C2 smoothstep from one profile to another over [t0, t1].
//!
//! For t < 0 `Cycle` and `Ramp` are 0, `Table` holds its first value and the
//! others follow their formula.

use std::f64::consts::PI;
use std::path::Path;

use crate::error::{Error, Result};

/// Largest dimensionless end curvature kappa = |x''(T)| T^2 / |x(T)| for which
/// the quintic start ramp of a [`Profile::Cycle`] rises monotonically (see
/// [`Profile::Cycle`]).
const MAX_RAMP_CURVATURE: f64 = 20.0;

/// A function of time with analytic first and second derivatives.
#[derive(Clone, Debug, PartialEq)]
pub enum Profile {
    /// v = c.
    Constant(f64),
    /// v = sum_k c_k t^k (c_0 first).
    Polynomial(Vec<f64>),
    /// v = offset + slope t + sum_k (a_k cos(k w t) + b_k sin(k w t)),
    /// w = 2 pi / period, k = 1..=a.len(); `a` and `b` have equal length.
    Fourier {
        offset: f64,
        slope: f64,
        period: f64,
        a: Vec<f64>,
        b: Vec<f64>,
    },
    /// Piecewise-linear table (strictly increasing times `t`, values `v`),
    /// held constant outside.
    Table { t: Vec<f64>, v: Vec<f64> },
    /// A displacement cycle between `lo` (< 0) and `hi` (> 0) about 0.
    ///
    /// Construction (period P = 1/freq, w = 2 pi freq, ramp time T):
    ///
    /// 1. Start ramp, 0 <= t <= T: x = hi q(t/T) with the quintic
    ///    q(s) = a s^3 + b s^4 + c s^5 chosen so that x, x', x'' are 0 at
    ///    t = 0 and equal the cycle's at its first peak (x = hi, x' = 0,
    ///    x'' = -kappa hi / T^2) at t = T: a = 10 - kappa/2, b = kappa - 15,
    ///    c = 6 - kappa/2. The ramp rises monotonically iff
    ///    0 <= kappa <= 20, which `validate` checks (a quarter period,
    ///    [`Profile::cycle`]'s default, gives kappa ~ 2.5 for symmetric limits).
    /// 2. Cycle, T <= t <= T + cycles P: x = m(cos(w (t - T))), a cosine
    ///    starting at the anterior peak. Asymmetric limits use the smooth,
    ///    monotone map m(u) = hi expm1(k u) / expm1(k), k = ln(hi / -lo), so
    ///    that m(1) = hi, m(-1) = lo, m(0) = 0: positive half-waves reach
    ///    `hi`, negative ones `lo`, the zero crossings stay a half period
    ///    apart and the motion is C-infinity (m(u) = hi u when hi = -lo).
    /// 3. Return, T + cycles P <= t <= 2T + cycles P: the time mirror of the
    ///    start ramp from the last peak (`hi` after whole cycles, `lo` after
    ///    a half cycle more) back to 0; then held at 0.
    ///
    /// x is C2 everywhere (C-infinity inside each piece). `cycles` must be a
    /// non-negative multiple of 0.5 so that the cycle ends at a peak, where
    /// the velocity is 0.
    Cycle {
        lo: f64,
        hi: f64,
        freq: f64,
        cycles: f64,
        ramp: f64,
    },
    /// Constant rate from 0: v = rate t for t >= 0, 0 before. Unbounded: the
    /// limits that end it (a displacement, dislocation, cam-spine
    /// engagement) are the protocol's stop conditions.
    Ramp { rate: f64 },
    /// Smooth switch from `from` to `to` over `[t0, t1]`:
    /// v = (1 - s) from + s to with the C2 smoothstep
    /// s = 10 r^3 - 15 r^4 + 6 r^5, r = (t - t0) / (t1 - t0) clamped to [0, 1]
    /// (e.g. settle at a small load, then blend into the test load).
    Blend {
        from: Box<Profile>,
        to: Box<Profile>,
        t0: f64,
        t1: f64,
    },
}

impl Profile {
    /// A [`Profile::Cycle`] whose start and return ramps last a quarter
    /// period (the time a cosine takes from its zero crossing to its peak).
    pub fn cycle(lo: f64, hi: f64, freq: f64, cycles: f64) -> Profile {
        Profile::Cycle {
            lo,
            hi,
            freq,
            cycles,
            ramp: 0.25 / freq,
        }
    }

    /// Value, first and second time derivative at `t` (analytic).
    /// Call [`Profile::validate`] first: an invalid profile gives
    /// meaningless (possibly non-finite) numbers, never a panic.
    pub fn eval(&self, t: f64) -> (f64, f64, f64) {
        match self {
            Profile::Constant(c) => (*c, 0.0, 0.0),
            Profile::Polynomial(c) => {
                let (mut p, mut d1, mut d2) = (0.0, 0.0, 0.0);
                for &ck in c.iter().rev() {
                    d2 = d2 * t + 2.0 * d1;
                    d1 = d1 * t + p;
                    p = p * t + ck;
                }
                (p, d1, d2)
            }
            Profile::Fourier {
                offset,
                slope,
                period,
                a,
                b,
            } => {
                let w = 2.0 * PI / period;
                let (mut v, mut d1, mut d2) = (offset + slope * t, *slope, 0.0);
                for (k, (ak, bk)) in a.iter().zip(b).enumerate() {
                    let kw = (k + 1) as f64 * w;
                    let (s, c) = (kw * t).sin_cos();
                    v += ak * c + bk * s;
                    d1 += kw * (bk * c - ak * s);
                    d2 -= kw * kw * (ak * c + bk * s);
                }
                (v, d1, d2)
            }
            Profile::Table { t: ts, v } => table_eval(ts, v, t),
            Profile::Cycle {
                lo,
                hi,
                freq,
                cycles,
                ramp,
            } => cycle_eval(*lo, *hi, *freq, *cycles, *ramp, t),
            Profile::Ramp { rate } => {
                if t >= 0.0 {
                    (rate * t, *rate, 0.0)
                } else {
                    (0.0, 0.0, 0.0)
                }
            }
            Profile::Blend { from, to, t0, t1 } => {
                let (a, da, dda) = from.eval(t);
                let (b, db, ddb) = to.eval(t);
                let h = t1 - t0;
                let r = ((t - t0) / h).clamp(0.0, 1.0);
                let inside = t > *t0 && t < *t1;
                let s = r * r * r * (10.0 - 15.0 * r + 6.0 * r * r);
                let (ds, dds) = if inside {
                    (
                        30.0 * r * r * (1.0 - r) * (1.0 - r) / h,
                        60.0 * r * (1.0 - r) * (1.0 - 2.0 * r) / (h * h),
                    )
                } else {
                    (0.0, 0.0)
                };
                (
                    (1.0 - s) * a + s * b,
                    (1.0 - s) * da + s * db + ds * (b - a),
                    (1.0 - s) * dda + s * ddb + 2.0 * ds * (db - da) + dds * (b - a),
                )
            }
        }
    }

    /// Check the parameters; errors name `context` (e.g. "ap_drawer.lua:
    /// axial_load"), the parameter and what was expected.
    pub fn validate(&self, context: &str) -> Result<()> {
        let finite = |name: &str, x: f64| -> Result<()> {
            if x.is_finite() {
                Ok(())
            } else {
                Err(Error::parameter(context, name, x, "a finite number"))
            }
        };
        let all_finite = |name: &str, xs: &[f64]| -> Result<()> {
            for (i, &x) in xs.iter().enumerate() {
                finite(&format!("{name}[{i}]"), x)?;
            }
            Ok(())
        };
        match self {
            Profile::Constant(c) => finite("constant", *c),
            Profile::Polynomial(c) => {
                if c.is_empty() {
                    return Err(Error::parameter(
                        context,
                        "polynomial",
                        "[]",
                        "at least one coefficient (c_0 first)",
                    ));
                }
                all_finite("polynomial", c)
            }
            Profile::Fourier {
                offset,
                slope,
                period,
                a,
                b,
            } => {
                finite("offset", *offset)?;
                finite("slope", *slope)?;
                crate::error::require_positive(context, "period", *period)?;
                if a.len() != b.len() {
                    return Err(Error::parameter(
                        context,
                        "b",
                        format!("{} terms", b.len()),
                        format!("as many sine terms as cosine terms `a` ({})", a.len()),
                    ));
                }
                all_finite("a", a)?;
                all_finite("b", b)
            }
            Profile::Table { t, v } => validate_table(context, t, v),
            Profile::Cycle {
                lo,
                hi,
                freq,
                cycles,
                ramp,
            } => {
                if !(lo.is_finite() && *lo < 0.0) {
                    return Err(Error::parameter(
                        context,
                        "lo",
                        lo,
                        "a finite limit < 0 (the cycle runs about 0)",
                    ));
                }
                crate::error::require_positive(context, "hi", *hi)?;
                crate::error::require_positive(context, "freq", *freq)?;
                crate::error::require_positive(context, "ramp", *ramp)?;
                if !(cycles.is_finite() && *cycles >= 0.0 && is_half_integer(*cycles)) {
                    return Err(Error::parameter(
                        context,
                        "cycles",
                        cycles,
                        "a non-negative multiple of 0.5 (the cycle must end at a limit)",
                    ));
                }
                let shape = CycleShape::new(*lo, *hi, *freq, *ramp);
                for (limit, kappa) in [("hi", shape.kappa_hi), ("lo", shape.kappa_lo)] {
                    if !(kappa.is_finite() && kappa <= MAX_RAMP_CURVATURE) {
                        // kappa grows with ramp^2: the largest monotone ramp.
                        let max_ramp = ramp * (MAX_RAMP_CURVATURE / kappa).sqrt();
                        return Err(Error::parameter(
                            context,
                            "ramp",
                            ramp,
                            format!(
                                "at most {max_ramp:.4} s at {freq} Hz so that the ramp to/from \
                                 `{limit}` is monotone (a quarter period, {:.4} s, is a good choice)",
                                0.25 / freq
                            ),
                        ));
                    }
                }
                Ok(())
            }
            Profile::Ramp { rate } => finite("rate", *rate),
            Profile::Blend { from, to, t0, t1 } => {
                finite("t0", *t0)?;
                finite("t1", *t1)?;
                if t1 <= t0 {
                    return Err(Error::parameter(
                        context,
                        "t1",
                        t1,
                        format!("a blend end time after t0 = {t0} s"),
                    ));
                }
                from.validate(&format!("{context}: blend from"))?;
                to.validate(&format!("{context}: blend to"))
            }
        }
    }

    /// A measured signal replayed as a [`Profile::Table`]: columns
    /// `time_column` and `value_column` of a CSV file with a header row.
    /// A header matches with or without a trailing unit in brackets
    /// (`axial_force [N]` matches `axial_force`); values are taken as they
    /// are (SI expected). Lines starting with `#` are comments.
    ///
    /// Errors name the file and line: a missing column (listing the available
    /// ones), an empty or missing cell (a gap) or a non-numeric one, a
    /// non-finite number, time not strictly increasing, fewer than 2 rows.
    pub fn from_csv(path: &Path, time_column: &str, value_column: &str) -> Result<Profile> {
        let file = path.display().to_string();
        let mut reader = csv::ReaderBuilder::new()
            .flexible(true)
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .from_path(path)
            .map_err(|e| csv_error(&file, e))?;
        let headers = reader.headers().map_err(|e| csv_error(&file, e))?.clone();
        let header_line = headers.position().map_or(1, |p| p.line());
        let find = |want: &str| -> Result<usize> {
            let strip = |h: &str| h.split('[').next().unwrap_or("").trim().to_string();
            headers
                .iter()
                .position(|h| h == want)
                .or_else(|| headers.iter().position(|h| strip(h) == want))
                .ok_or_else(|| {
                    let available: Vec<String> = headers.iter().map(|h| format!("`{h}`")).collect();
                    Error::format(
                        &file,
                        format!("line {header_line}"),
                        format!(
                            "no column `{want}`; available columns: {}",
                            available.join(", ")
                        ),
                    )
                })
        };
        let (ti, vi) = (find(time_column)?, find(value_column)?);
        let (mut t, mut v) = (Vec::new(), Vec::new());
        let mut last_line = header_line;
        for record in reader.records() {
            let record = record.map_err(|e| csv_error(&file, e))?;
            let line = record.position().map_or(last_line + 1, |p| p.line());
            last_line = line;
            let cell = |i: usize, name: &str| -> Result<f64> {
                let text = record.get(i).unwrap_or("");
                if text.is_empty() {
                    return Err(Error::format(
                        &file,
                        format!("line {line}"),
                        format!("gap: column `{name}` is empty; every row needs a number"),
                    ));
                }
                match text.parse::<f64>() {
                    Ok(x) if x.is_finite() => Ok(x),
                    _ => Err(Error::format(
                        &file,
                        format!("line {line}"),
                        format!("column `{name}`: `{text}` is not a finite number"),
                    )),
                }
            };
            let (tk, vk) = (cell(ti, time_column)?, cell(vi, value_column)?);
            if let Some(&prev) = t.last() {
                if tk <= prev {
                    return Err(Error::format(
                        &file,
                        format!("line {line}"),
                        format!(
                            "time `{time_column}` = {tk} does not increase \
                             (previous row: {prev}); times must be strictly increasing"
                        ),
                    ));
                }
            }
            t.push(tk);
            v.push(vk);
        }
        if t.len() < 2 {
            return Err(Error::format(
                &file,
                format!("line {last_line}"),
                format!(
                    "{} data row(s); a table needs at least 2 (columns `{time_column}`, `{value_column}`)",
                    t.len()
                ),
            ));
        }
        Ok(Profile::Table { t, v })
    }

    /// Natural end time: `Table` its last time, `Cycle` 2 ramp + cycles /
    /// freq (start ramp, cycles, return ramp; held at 0 afterwards); None
    /// for the unbounded profiles (`Constant`, `Polynomial`, `Fourier`,
    /// `Ramp`).
    pub fn duration(&self) -> Option<f64> {
        match self {
            Profile::Table { t, .. } => t.last().copied(),
            Profile::Cycle {
                freq, cycles, ramp, ..
            } => Some(2.0 * ramp + cycles / freq),
            Profile::Blend { to, t1, .. } => to.duration().map(|d| d.max(*t1)),
            _ => None,
        }
    }
}

fn csv_error(file: &str, e: csv::Error) -> Error {
    let location = e
        .position()
        .map_or_else(|| "header".to_string(), |p| format!("line {}", p.line()));
    let message = e.to_string();
    match e.into_kind() {
        csv::ErrorKind::Io(io) => Error::io(file, io),
        _ => Error::format(file, location, message),
    }
}

fn is_half_integer(x: f64) -> bool {
    let twice = 2.0 * x;
    (twice - twice.round()).abs() <= 1e-9 * twice.abs().max(1.0)
}

fn validate_table(context: &str, t: &[f64], v: &[f64]) -> Result<()> {
    if t.len() != v.len() {
        return Err(Error::parameter(
            context,
            "v",
            format!("{} values", v.len()),
            format!("one value per time ({} times)", t.len()),
        ));
    }
    if t.len() < 2 {
        return Err(Error::parameter(
            context,
            "t",
            format!("{} points", t.len()),
            "a table of at least 2 points",
        ));
    }
    for (i, (&ti, &vi)) in t.iter().zip(v).enumerate() {
        if !ti.is_finite() {
            return Err(Error::parameter(
                context,
                format!("t[{i}]"),
                ti,
                "a finite time",
            ));
        }
        if !vi.is_finite() {
            return Err(Error::parameter(
                context,
                format!("v[{i}]"),
                vi,
                "a finite value",
            ));
        }
        if i > 0 && ti <= t[i - 1] {
            return Err(Error::parameter(
                context,
                format!("t[{i}]"),
                ti,
                format!("a time > t[{}] = {} (strictly increasing)", i - 1, t[i - 1]),
            ));
        }
    }
    Ok(())
}

fn table_eval(ts: &[f64], v: &[f64], t: f64) -> (f64, f64, f64) {
    let n = ts.len().min(v.len());
    if n == 0 {
        return (0.0, 0.0, 0.0);
    }
    if t <= ts[0] || n == 1 {
        return (v[0], 0.0, 0.0);
    }
    if t >= ts[n - 1] {
        return (v[n - 1], 0.0, 0.0);
    }
    // Segment k with ts[k] <= t < ts[k + 1].
    let k = ts[..n].partition_point(|&x| x <= t) - 1;
    let slope = (v[k + 1] - v[k]) / (ts[k + 1] - ts[k]);
    (v[k] + slope * (t - ts[k]), slope, 0.0)
}

/// Derived constants of a `Cycle`.
struct CycleShape {
    hi: f64,
    lo: f64,
    w: f64,
    /// k = ln(hi / -lo) of the map m(u) = hi expm1(k u) / expm1(k).
    k: f64,
    /// End curvature of the ramps to `hi` and from `lo`.
    kappa_hi: f64,
    kappa_lo: f64,
}

impl CycleShape {
    fn new(lo: f64, hi: f64, freq: f64, ramp: f64) -> Self {
        let w = 2.0 * PI * freq;
        let k = (hi / -lo).ln();
        let mut s = CycleShape {
            hi,
            lo,
            w,
            k,
            kappa_hi: 0.0,
            kappa_lo: 0.0,
        };
        // At a peak x'' = -m'(u) w^2 cos(phase) with u = +-1.
        let wt2 = (w * ramp).powi(2);
        s.kappa_hi = s.map(1.0).1 * wt2 / hi;
        s.kappa_lo = s.map(-1.0).1 * wt2 / -lo;
        s
    }

    /// m(u), m'(u), m''(u).
    fn map(&self, u: f64) -> (f64, f64, f64) {
        if self.k == 0.0 {
            return (self.hi * u, self.hi, 0.0);
        }
        let scale = self.hi / self.k.exp_m1();
        let e = (self.k * u).exp();
        (
            scale * (self.k * u).exp_m1(),
            scale * self.k * e,
            scale * self.k * self.k * e,
        )
    }
}

/// Quintic ramp q(s) = a s^3 + b s^4 + c s^5 with q(0) = q'(0) = q''(0) = 0,
/// q(1) = 1, q'(1) = 0, q''(1) = -kappa: (q, q', q'').
fn ramp_quintic(kappa: f64, s: f64) -> (f64, f64, f64) {
    let a = 10.0 - 0.5 * kappa;
    let b = kappa - 15.0;
    let c = 6.0 - 0.5 * kappa;
    let s2 = s * s;
    (
        s2 * s * (a + s * (b + s * c)),
        s2 * (3.0 * a + s * (4.0 * b + s * 5.0 * c)),
        s * (6.0 * a + s * (12.0 * b + s * 20.0 * c)),
    )
}

fn cycle_eval(lo: f64, hi: f64, freq: f64, cycles: f64, ramp: f64, t: f64) -> (f64, f64, f64) {
    if t <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let shape = CycleShape::new(lo, hi, freq, ramp);
    let cycle_end = ramp + cycles / freq;
    if t < ramp {
        let (q, q1, q2) = ramp_quintic(shape.kappa_hi, t / ramp);
        return (hi * q, hi * q1 / ramp, hi * q2 / (ramp * ramp));
    }
    if t <= cycle_end {
        let phase = shape.w * (t - ramp);
        let (sin, cos) = phase.sin_cos();
        let (m, m1, m2) = shape.map(cos);
        let (u1, u2) = (-shape.w * sin, -shape.w * shape.w * cos);
        return (m, m1 * u1, m2 * u1 * u1 + m1 * u2);
    }
    if t < cycle_end + ramp {
        // Whole cycles end at `hi`, an extra half cycle at `lo`.
        let ends_high = ((2.0 * cycles).round() as i64) % 2 == 0;
        let (peak, kappa) = if ends_high {
            (hi, shape.kappa_hi)
        } else {
            (shape.lo, shape.kappa_lo)
        };
        let s = (cycle_end + ramp - t) / ramp;
        let (q, q1, q2) = ramp_quintic(kappa, s);
        return (peak * q, -peak * q1 / ramp, peak * q2 / (ramp * ramp));
    }
    (0.0, 0.0, 0.0)
}
