//! AP laxity from a drawer run (MODEL_SPEC 3.3, issue 6 item 4): the
//! displacement and force histories are each interpolated by a natural
//! cubic spline in time; the anterior laxity is the displacement where the
//! force first rises through +threshold, the posterior laxity where it first
//! falls through -threshold, and the neutral point the displacement where the
//! force crosses 0 between the two (or, when only one is reached, its first
//! crossing of 0 after the start), counting only stable crossings (the force
//! rising with the displacement). A threshold the run never reaches is
//! reported with the reason (dislocation, or the insert's edge / travel
//! limit) instead of a number.

use crate::error::{Error, Result};

/// A natural cubic spline through (t_i, y_i), t strictly increasing.
#[derive(Clone, Debug)]
pub struct CubicSpline {
    t: Vec<f64>,
    y: Vec<f64>,
    /// Second derivatives at the knots (0 at both ends).
    m: Vec<f64>,
}

impl CubicSpline {
    pub fn new(t: &[f64], y: &[f64]) -> Result<CubicSpline> {
        let ctx = "cubic spline";
        if t.len() != y.len() || t.len() < 2 {
            return Err(Error::parameter(
                ctx,
                "samples",
                format!("{} times, {} values", t.len(), y.len()),
                "as many values as times, at least 2",
            ));
        }
        for (i, w) in t.windows(2).enumerate() {
            if w[1] <= w[0] || w[1].is_nan() {
                return Err(Error::parameter(
                    ctx,
                    format!("t[{}]", i + 1),
                    w[1],
                    format!("a time after t[{i}] = {}", w[0]),
                ));
            }
        }
        if let Some(i) = t.iter().chain(y).position(|v| !v.is_finite()) {
            return Err(Error::parameter(
                ctx,
                "sample",
                i,
                "finite times and values",
            ));
        }
        let n = t.len();
        let mut m = vec![0.0; n];
        if n > 2 {
            // Tridiagonal system for the interior second derivatives (Thomas).
            let mut c = vec![0.0; n];
            let mut d = vec![0.0; n];
            for i in 1..n - 1 {
                let h0 = t[i] - t[i - 1];
                let h1 = t[i + 1] - t[i];
                let a = h0 / 6.0;
                let b = (h0 + h1) / 3.0;
                let cc = h1 / 6.0;
                let r = (y[i + 1] - y[i]) / h1 - (y[i] - y[i - 1]) / h0;
                let den = b - a * c[i - 1];
                c[i] = cc / den;
                d[i] = (r - a * d[i - 1]) / den;
            }
            for i in (1..n - 1).rev() {
                m[i] = d[i] - c[i] * m[i + 1];
            }
        }
        Ok(CubicSpline {
            t: t.to_vec(),
            y: y.to_vec(),
            m,
        })
    }

    fn segment(&self, x: f64) -> usize {
        match self.t.binary_search_by(|v| v.total_cmp(&x)) {
            Ok(i) => i.min(self.t.len() - 2),
            Err(i) => i.clamp(1, self.t.len() - 1) - 1,
        }
    }

    /// Value at `x` (the end cubics extend outside the knots).
    pub fn eval(&self, x: f64) -> f64 {
        let i = self.segment(x);
        let (t0, t1) = (self.t[i], self.t[i + 1]);
        let h = t1 - t0;
        let a = (t1 - x) / h;
        let b = (x - t0) / h;
        a * self.y[i]
            + b * self.y[i + 1]
            + ((a * a * a - a) * self.m[i] + (b * b * b - b) * self.m[i + 1]) * h * h / 6.0
    }

    /// First time after `from` at which the spline crosses `level` in the
    /// given direction (+1 rising, -1 falling, 0 either), found between knots
    /// where the knot values bracket it, then by bisection.
    pub fn first_crossing(&self, level: f64, direction: i8, from: f64) -> Option<f64> {
        let n = self.t.len();
        for i in 0..n - 1 {
            if self.t[i + 1] <= from {
                continue;
            }
            let lo_t = self.t[i].max(from);
            let (f0, f1) = (self.eval(lo_t) - level, self.y[i + 1] - level);
            let hit = match direction {
                1 => f0 < 0.0 && f1 >= 0.0,
                -1 => f0 > 0.0 && f1 <= 0.0,
                _ => (f0 < 0.0 && f1 >= 0.0) || (f0 > 0.0 && f1 <= 0.0),
            };
            if !hit {
                continue;
            }
            let (mut a, mut b) = (lo_t, self.t[i + 1]);
            let sa = f0.signum();
            for _ in 0..200 {
                let mid = 0.5 * (a + b);
                if (self.eval(mid) - level).signum() == sa {
                    a = mid;
                } else {
                    b = mid;
                }
                if b - a <= 1e-14 * b.abs().max(1.0) {
                    break;
                }
            }
            return Some(0.5 * (a + b));
        }
        None
    }
}

/// One laxity figure: a displacement, or why there is none.
#[derive(Clone, Debug, PartialEq)]
pub enum Laxity {
    /// Displacement, m, and the time it was reached, s.
    At {
        displacement: f64,
        time: f64,
    },
    NotReached(String),
}

impl Laxity {
    pub fn value(&self) -> Option<f64> {
        match self {
            Laxity::At { displacement, .. } => Some(*displacement),
            Laxity::NotReached(_) => None,
        }
    }
}

/// Anterior and posterior laxity and the neutral point of one drawer run.
#[derive(Clone, Debug, PartialEq)]
pub struct LaxityReport {
    pub anterior: Laxity,
    pub posterior: Laxity,
    pub neutral: Laxity,
}

/// Laxity of a drawer run with samples `time`, `displacement` (m) and
/// `force` (N), at `threshold` N (MODEL_SPEC 3.3: 70). `stopped` is why the
/// run ended early, if it did (a threshold not reached is then reported as
/// that, e.g. dislocation).
pub fn laxity(
    time: &[f64],
    displacement: &[f64],
    force: &[f64],
    threshold: f64,
    stopped: Option<&str>,
) -> Result<LaxityReport> {
    crate::error::require_positive("laxity", "threshold", threshold)?;
    let x = CubicSpline::new(time, displacement)?;
    let f = CubicSpline::new(time, force)?;
    let t0 = time[0];
    let fmax = force.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let fmin = force.iter().cloned().fold(f64::INFINITY, f64::min);
    let missing = |side: &str, reached: f64| -> Laxity {
        Laxity::NotReached(match stopped {
            Some(why) => format!("{side} {threshold} N not reached before the run stopped: {why}"),
            None => format!(
                "{side} {threshold} N not reached (force peaks at {reached:.2} N): the insert's edge or the drive's travel limit comes first"
            ),
        })
    };
    let at = |tt: f64| Laxity::At {
        displacement: x.eval(tt),
        time: tt,
    };
    let ta = f.first_crossing(threshold, 1, t0);
    let tp = f.first_crossing(-threshold, -1, t0);
    let anterior = ta.map_or_else(|| missing("anterior", fmax), at);
    let posterior = tp.map_or_else(|| missing("posterior", fmin), at);
    // The neutral point is a stable zero of the force: one where the force
    // rises with the displacement (a restoring drawer stiffness). Where the
    // femur rides over the insert's edge the force also returns through
    // zero, falling with displacement: an unstable equilibrium, not the
    // neutral point.
    let stable = |tz: f64| -> bool {
        let h = 1e-6 * (time[time.len() - 1] - t0).max(1e-9);
        let df = f.eval(tz + h) - f.eval(tz - h);
        let dx = x.eval(tz + h) - x.eval(tz - h);
        df * dx > 0.0
    };
    let stable_zero = |from: f64, to: f64| -> Option<f64> {
        let mut t = from;
        while let Some(tz) = f.first_crossing(0.0, 0, t) {
            if tz > to {
                return None;
            }
            if stable(tz) {
                return Some(tz);
            }
            t = tz + 1e-9 * (1.0 + tz.abs());
        }
        None
    };
    let t_end = time[time.len() - 1];
    let neutral = match (ta, tp) {
        (Some(a), Some(p)) => {
            let (lo, hi) = if a < p { (a, p) } else { (p, a) };
            match stable_zero(lo, hi) {
                Some(tz) => at(tz),
                None => Laxity::NotReached(
                    "no stable zero-force crossing between the two thresholds".into(),
                ),
            }
        }
        _ => match stable_zero(t0, t_end) {
            Some(tz) => at(tz),
            None if force[0] == 0.0 => at(t0),
            None => Laxity::NotReached(
                "the force never crosses 0 rising with the displacement (no stable neutral point)"
                    .into(),
            ),
        },
    };
    Ok(LaxityReport {
        anterior,
        posterior,
        neutral,
    })
}
