//! Display decimation by vertex clustering (Rossignac and Borrel 1993): the
//! vertices are binned into a uniform grid of cell size `h`, each occupied
//! cell becomes one vertex at the mean of its members, and triangles whose
//! corners fall into fewer than three cells are dropped (as are duplicates).
//! The cell size is the smallest (found by bisection) that brings the
//! triangle count within the budget. Deterministic: clusters are numbered in
//! the order of their first vertex.

use std::collections::HashMap;

/// A display mesh: vertex positions and triangles (indices into them).
#[derive(Clone, Debug, PartialEq)]
pub struct DisplayMesh {
    pub positions: Vec<[f64; 3]>,
    pub triangles: Vec<[u32; 3]>,
    /// Grid cell size used (0: not decimated), m.
    pub cell: f64,
}

fn cluster(positions: &[[f64; 3]], triangles: &[[u32; 3]], h: f64) -> DisplayMesh {
    let mut cell_of: HashMap<[i64; 3], u32> = HashMap::new();
    let mut sums: Vec<([f64; 3], usize)> = Vec::new();
    let mut map = Vec::with_capacity(positions.len());
    for p in positions {
        let key = [
            (p[0] / h).floor() as i64,
            (p[1] / h).floor() as i64,
            (p[2] / h).floor() as i64,
        ];
        let id = *cell_of.entry(key).or_insert_with(|| {
            sums.push(([0.0; 3], 0));
            (sums.len() - 1) as u32
        });
        let s = &mut sums[id as usize];
        for (acc, x) in s.0.iter_mut().zip(p) {
            *acc += x;
        }
        s.1 += 1;
        map.push(id);
    }
    let mut seen = std::collections::HashSet::new();
    let mut tris = Vec::new();
    for t in triangles {
        let c = [map[t[0] as usize], map[t[1] as usize], map[t[2] as usize]];
        if c[0] == c[1] || c[1] == c[2] || c[0] == c[2] {
            continue;
        }
        let mut key = c;
        key.sort_unstable();
        if seen.insert(key) {
            tris.push(c);
        }
    }
    // Keep only clusters some triangle uses, renumbered in order of use.
    let mut renum = vec![u32::MAX; sums.len()];
    let mut out_pos = Vec::new();
    for t in &mut tris {
        for v in t.iter_mut() {
            if renum[*v as usize] == u32::MAX {
                renum[*v as usize] = out_pos.len() as u32;
                let (s, n) = sums[*v as usize];
                let n = n as f64;
                out_pos.push([s[0] / n, s[1] / n, s[2] / n]);
            }
            *v = renum[*v as usize];
        }
    }
    DisplayMesh {
        positions: out_pos,
        triangles: tris,
        cell: h,
    }
}

/// The mesh within `max_triangles` (returned unchanged when it already is).
pub fn decimate(
    positions: &[[f64; 3]],
    triangles: &[[u32; 3]],
    max_triangles: usize,
) -> DisplayMesh {
    if triangles.len() <= max_triangles || positions.is_empty() {
        return DisplayMesh {
            positions: positions.to_vec(),
            triangles: triangles.to_vec(),
            cell: 0.0,
        };
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let diag = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2))
        .sqrt()
        .max(1e-9);
    // Bisection on log(h): `a` too fine (over budget), `b` within budget.
    let (mut a, mut b) = (diag * 1e-6, diag);
    let mut best = cluster(positions, triangles, b);
    for _ in 0..40 {
        let m = (a * b).sqrt();
        let d = cluster(positions, triangles, m);
        if d.triangles.len() <= max_triangles {
            b = m;
            best = d;
        } else {
            a = m;
        }
        if b / a < 1.02 {
            break;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A UV sphere of `n` x `2n` quads.
    fn sphere(n: usize) -> (Vec<[f64; 3]>, Vec<[u32; 3]>) {
        let mut p = Vec::new();
        let m = 2 * n;
        for i in 0..=n {
            let th = std::f64::consts::PI * i as f64 / n as f64;
            for j in 0..m {
                let ph = 2.0 * std::f64::consts::PI * j as f64 / m as f64;
                p.push([th.sin() * ph.cos(), th.cos(), th.sin() * ph.sin()]);
            }
        }
        let mut t = Vec::new();
        for i in 0..n {
            for j in 0..m {
                let a = (i * m + j) as u32;
                let b = (i * m + (j + 1) % m) as u32;
                let c = a + m as u32;
                let d = b + m as u32;
                t.push([a, c, b]);
                t.push([b, c, d]);
            }
        }
        (p, t)
    }

    #[test]
    fn within_budget_and_deterministic() {
        let (p, t) = sphere(60);
        assert!(t.len() > 10_000);
        for budget in [5000, 1000, 200] {
            let d = decimate(&p, &t, budget);
            assert!(
                d.triangles.len() <= budget,
                "{} > {budget}",
                d.triangles.len()
            );
            // Not decimated far below the budget (the bisection's point).
            assert!(
                d.triangles.len() > budget / 3,
                "{} for {budget}",
                d.triangles.len()
            );
            assert!(d
                .triangles
                .iter()
                .flatten()
                .all(|&v| (v as usize) < d.positions.len()));
            // Vertices stay near the unit sphere (within a cell).
            for q in &d.positions {
                let r = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                assert!((r - 1.0).abs() < 2.0 * d.cell, "r = {r}, cell {}", d.cell);
            }
            assert_eq!(d, decimate(&p, &t, budget));
        }
    }

    #[test]
    fn small_meshes_unchanged() {
        let (p, t) = sphere(4);
        let d = decimate(&p, &t, 1000);
        assert_eq!(d.triangles, t);
        assert_eq!(d.cell, 0.0);
    }
}
