//! Grids: the nodes of one variable, and the map from a value to interpolation weights.
//!
//! Three kinds, as the systems need them:
//! - [`Grid::Uniform`]: a continuous interval with `n` nodes, both ends included.
//! - [`Grid::Periodic`]: an angle on `[lo, hi)` with `n` nodes; interpolation wraps.
//! - [`Grid::Discrete`]: a finite list of values, never interpolated.
//!
//! A value maps to a [`Stencil`] (at most four node indices and weights) in O(1) on
//! uniform and periodic grids. Outside a non-periodic interval the value is clamped to it
//! (constant extrapolation).

use serde::{Deserialize, Serialize};

use crate::error::{ensure_arg, Result};

/// How a continuous variable's core slices are interpolated between nodes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub enum Interp {
    /// Piecewise linear between the two neighbouring nodes (paper eq. 6). Exact on
    /// linear functions.
    #[default]
    Linear,
    /// Local cubic Lagrange interpolation on the four nearest nodes (one-sided stencils at
    /// the ends of an interval). Exact on cubic polynomials, which Catmull-Rom and the
    /// natural spline are not (they reproduce quadratics and have zero end curvature); a
    /// stencil of four keeps an evaluation O(r^2) per variable. Grids of fewer than four
    /// nodes fall back to linear.
    Cubic,
}

/// The nodes of one variable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Grid {
    /// `n >= 2` nodes `lo + (hi - lo) * i / (n - 1)`, both ends included.
    Uniform { lo: f64, hi: f64, n: usize },
    /// `n >= 2` nodes `lo + (hi - lo) * i / n` on `[lo, hi)`; `hi` is the same point as `lo`.
    Periodic { lo: f64, hi: f64, n: usize },
    /// A finite set of distinct values (e.g. a switch `{0, 1}` or a contact face).
    Discrete { values: Vec<f64> },
}

/// Up to four (node, weight) pairs whose weighted sum interpolates at one value.
/// Weights sum to one. Fixed-size so that batched evaluation allocates nothing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stencil {
    pub idx: [usize; 4],
    pub w: [f64; 4],
    pub len: usize,
}

impl Stencil {
    /// The stencil that picks node `i` alone.
    pub fn single(i: usize) -> Self {
        Stencil {
            idx: [i, 0, 0, 0],
            w: [1.0, 0.0, 0.0, 0.0],
            len: 1,
        }
    }
    /// The (node, weight) pairs.
    pub fn pairs(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        (0..self.len).map(|s| (self.idx[s], self.w[s]))
    }
}

impl Grid {
    /// A uniform grid; errors unless `lo < hi` are finite and `n >= 2`.
    pub fn uniform(lo: f64, hi: f64, n: usize) -> Result<Self> {
        ensure_arg!(
            lo.is_finite() && hi.is_finite() && lo < hi,
            "grid bounds [{lo}, {hi}] must be finite with lo < hi"
        );
        ensure_arg!(n >= 2, "a continuous grid needs at least 2 nodes, got {n}");
        Ok(Grid::Uniform { lo, hi, n })
    }

    /// A periodic grid on `[lo, hi)`; errors unless `lo < hi` are finite and `n >= 2`.
    pub fn periodic(lo: f64, hi: f64, n: usize) -> Result<Self> {
        ensure_arg!(
            lo.is_finite() && hi.is_finite() && lo < hi,
            "periodic grid bounds [{lo}, {hi}) must be finite with lo < hi"
        );
        ensure_arg!(n >= 2, "a periodic grid needs at least 2 nodes, got {n}");
        Ok(Grid::Periodic { lo, hi, n })
    }

    /// A discrete grid; errors unless the values are finite, strictly ascending and
    /// non-empty.
    pub fn discrete(values: Vec<f64>) -> Result<Self> {
        ensure_arg!(!values.is_empty(), "a discrete grid needs at least one value");
        ensure_arg!(
            values.iter().all(|v| v.is_finite()),
            "discrete grid values must be finite"
        );
        // One order only: the same set in another order would be another grid (and
        // another model blob) with the same meaning.
        if let Some(w) = values.windows(2).find(|w| w[0] >= w[1]) {
            return Err(crate::error::TtError::InvalidArgument(format!(
                "discrete grid values must be strictly ascending: {} then {}",
                w[0], w[1]
            )));
        }
        Ok(Grid::Discrete { values })
    }

    /// Checks the invariants of a grid built without a constructor (e.g. deserialized).
    pub fn validate(&self) -> Result<()> {
        match self {
            Grid::Uniform { lo, hi, n } => Grid::uniform(*lo, *hi, *n).map(|_| ()),
            Grid::Periodic { lo, hi, n } => Grid::periodic(*lo, *hi, *n).map(|_| ()),
            Grid::Discrete { values } => Grid::discrete(values.clone()).map(|_| ()),
        }
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        match self {
            Grid::Uniform { n, .. } | Grid::Periodic { n, .. } => *n,
            Grid::Discrete { values } => values.len(),
        }
    }

    /// Never true: every grid has at least one node.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// True for discrete grids (indexed, never interpolated).
    pub fn is_discrete(&self) -> bool {
        matches!(self, Grid::Discrete { .. })
    }

    /// True for periodic grids.
    pub fn is_periodic(&self) -> bool {
        matches!(self, Grid::Periodic { .. })
    }

    /// The value of node `i`.
    pub fn node(&self, i: usize) -> f64 {
        match self {
            Grid::Uniform { lo, hi, n } => lo + (hi - lo) * i as f64 / (*n - 1) as f64,
            Grid::Periodic { lo, hi, n } => lo + (hi - lo) * i as f64 / *n as f64,
            Grid::Discrete { values } => values[i],
        }
    }

    /// All node values.
    pub fn nodes(&self) -> Vec<f64> {
        (0..self.len()).map(|i| self.node(i)).collect()
    }

    /// Lower and upper end of the domain (for a periodic grid, `hi` is the wrap point).
    pub fn bounds(&self) -> (f64, f64) {
        match self {
            Grid::Uniform { lo, hi, .. } | Grid::Periodic { lo, hi, .. } => (*lo, *hi),
            Grid::Discrete { values } => values
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
                    (a.min(v), b.max(v))
                }),
        }
    }

    /// The same kind of grid over the same domain with `n` nodes (discrete grids are kept).
    pub fn with_len(&self, n: usize) -> Result<Self> {
        match self {
            Grid::Uniform { lo, hi, .. } => Grid::uniform(*lo, *hi, n),
            Grid::Periodic { lo, hi, .. } => Grid::periodic(*lo, *hi, n),
            Grid::Discrete { .. } => Ok(self.clone()),
        }
    }

    /// Wraps `x` into `[lo, hi)` for a periodic grid, clamps it into `[lo, hi]` otherwise.
    pub fn fold(&self, x: f64) -> f64 {
        match self {
            Grid::Uniform { lo, hi, .. } => x.clamp(*lo, *hi),
            Grid::Periodic { lo, hi, .. } => {
                let p = hi - lo;
                let off = x - lo;
                // Inside one period rem_euclid is the identity: skip its libm fmod.
                let y = lo
                    + if (0.0..p).contains(&off) {
                        off
                    } else {
                        off.rem_euclid(p)
                    };
                if y >= *hi {
                    *lo
                } else {
                    y
                }
            }
            Grid::Discrete { .. } => x,
        }
    }

    /// Index of the node nearest to `x` (after folding). O(1) on uniform and periodic
    /// grids, O(n) on a discrete list.
    pub fn nearest(&self, x: f64) -> usize {
        match self {
            Grid::Uniform { lo, hi, n } => {
                let t = (x.clamp(*lo, *hi) - lo) / (hi - lo) * (*n - 1) as f64;
                (t.round() as usize).min(*n - 1)
            }
            Grid::Periodic { lo, hi, n } => {
                let t = (self.fold(x) - lo) / (hi - lo) * *n as f64;
                (t.round() as usize) % *n
            }
            Grid::Discrete { values } => {
                let mut best = 0;
                for (i, v) in values.iter().enumerate() {
                    if (v - x).abs() < (values[best] - x).abs() {
                        best = i;
                    }
                }
                best
            }
        }
    }

    /// Interpolation weights at `x`. Discrete grids give the nearest value's index.
    /// Always inlined: it is called once per variable in every V evaluation, and as a
    /// call it returned its 72-byte result through memory.
    #[inline(always)]
    pub fn stencil(&self, x: f64, interp: Interp) -> Stencil {
        match self {
            Grid::Discrete { .. } => Stencil::single(self.nearest(x)),
            Grid::Uniform { lo, hi, n } => {
                let n = *n;
                let t = (x.clamp(*lo, *hi) - lo) / (hi - lo) * (n - 1) as f64;
                // t >= 0 (or NaN, which both give 0), so truncation is the floor; `floor`
                // is a libm call on the baseline x86-64 target, and this is the hot loop
                // of every V evaluation.
                let i = (t as usize).min(n - 2);
                if interp == Interp::Cubic && n >= 4 {
                    let b = i.saturating_sub(1).min(n - 4);
                    cubic_stencil(t - b as f64, |s| b + s)
                } else {
                    linear_stencil(i, i + 1, t - i as f64)
                }
            }
            Grid::Periodic { lo, hi, n } => {
                let n = *n;
                let t = (self.fold(x) - lo) / (hi - lo) * n as f64;
                let i = (t as usize).min(n - 1);
                let f = t - i as f64;
                // `i < n`, so "mod n" of the neighbours (below 2n + 2) is at most two
                // conditional subtractions: an integer division per node was costly in the
                // hot loop.
                let wrap = |k: usize| {
                    let k = if k >= n { k - n } else { k };
                    if k >= n {
                        k - n
                    } else {
                        k
                    }
                };
                if interp == Interp::Cubic && n >= 4 {
                    // Nodes i-1, i, i+1, i+2 (mod n); the local coordinate of x is 1 + f.
                    cubic_stencil(1.0 + f, |s| wrap(i + n + s - 1))
                } else {
                    linear_stencil(i, wrap(i + 1), f)
                }
            }
        }
    }
}

#[inline(always)]
fn linear_stencil(i0: usize, i1: usize, f: f64) -> Stencil {
    Stencil {
        idx: [i0, i1, 0, 0],
        w: [1.0 - f, f, 0.0, 0.0],
        len: 2,
    }
}

/// Cubic Lagrange weights for nodes at local coordinates 0, 1, 2, 3 evaluated at `u`.
#[inline(always)]
fn cubic_stencil(u: f64, node: impl Fn(usize) -> usize) -> Stencil {
    let (a, b, c, d) = (u, u - 1.0, u - 2.0, u - 3.0);
    Stencil {
        idx: [node(0), node(1), node(2), node(3)],
        w: [
            -b * c * d / 6.0,
            a * c * d / 2.0,
            -a * b * d / 2.0,
            a * b * c / 6.0,
        ],
        len: 4,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn interp_values(g: &Grid, f: impl Fn(f64) -> f64, x: f64, m: Interp) -> f64 {
        g.stencil(x, m).pairs().map(|(i, w)| w * f(g.node(i))).sum()
    }

    #[test]
    fn nodes_and_bounds() {
        let g = Grid::uniform(-1.0, 1.0, 5).unwrap();
        assert_eq!(g.nodes(), vec![-1.0, -0.5, 0.0, 0.5, 1.0]);
        let p = Grid::periodic(0.0, 4.0, 4).unwrap();
        assert_eq!(p.nodes(), vec![0.0, 1.0, 2.0, 3.0]);
        assert_eq!(p.fold(5.5), 1.5);
        assert_eq!(p.fold(-0.5), 3.5);
        assert_eq!(p.nearest(3.9), 0);
        assert!(Grid::uniform(1.0, 1.0, 3).is_err());
        assert!(Grid::uniform(0.0, 1.0, 1).is_err());
        assert!(Grid::discrete(vec![0.0, 0.0]).is_err());
        assert!(Grid::discrete(vec![1.0, 0.0]).is_err());
        assert!(Grid::discrete(vec![0.0, 2.0, 1.0]).is_err());
        assert!(Grid::Discrete {
            values: vec![1.0, 0.0]
        }
        .validate()
        .is_err());
        assert!(Grid::discrete(vec![]).is_err());
    }

    #[test]
    fn linear_exact_on_linear_and_clamped_outside() {
        let g = Grid::uniform(-2.0, 3.0, 7).unwrap();
        let f = |x: f64| 3.0 * x - 1.0;
        for k in 0..=100 {
            let x = -2.0 + 5.0 * k as f64 / 100.0;
            assert!((interp_values(&g, f, x, Interp::Linear) - f(x)).abs() < 1e-12);
        }
        assert!((interp_values(&g, f, 10.0, Interp::Linear) - f(3.0)).abs() < 1e-12);
        assert!((interp_values(&g, f, -10.0, Interp::Cubic) - f(-2.0)).abs() < 1e-12);
    }

    #[test]
    fn cubic_exact_on_cubic_everywhere_including_ends() {
        let g = Grid::uniform(-1.0, 2.0, 9).unwrap();
        let f = |x: f64| 0.5 * x * x * x - x * x + 2.0 * x - 0.25;
        for k in 0..=300 {
            let x = -1.0 + 3.0 * k as f64 / 300.0;
            let v = interp_values(&g, f, x, Interp::Cubic);
            assert!((v - f(x)).abs() < 1e-11, "x={x} v={v} f={}", f(x));
        }
    }

    #[test]
    fn periodic_wraps_and_cubic_beats_linear_on_sine() {
        let n = 16;
        let g = Grid::periodic(-std::f64::consts::PI, std::f64::consts::PI, n).unwrap();
        let (mut el, mut ec) = (0.0f64, 0.0f64);
        for k in 0..1000 {
            let x = -4.0 + 8.0 * k as f64 / 1000.0; // beyond one period on both sides
            el = el.max((interp_values(&g, f64::sin, x, Interp::Linear) - x.sin()).abs());
            ec = ec.max((interp_values(&g, f64::sin, x, Interp::Cubic) - x.sin()).abs());
        }
        assert!(el < 0.02 && ec < 1e-3 && ec < el / 5.0, "linear {el} cubic {ec}");
        // Between the last node and the wrap point, the weights use node n-1 and node 0.
        let s = g.stencil(std::f64::consts::PI - 0.1, Interp::Linear);
        assert_eq!(&s.idx[..2], &[n - 1, 0]);
    }

    /// The conditional subtractions give the stencil nodes "mod n" gives, in every cell
    /// of periodic grids as small as the cubic stencil allows.
    #[test]
    fn periodic_stencil_nodes_are_the_neighbours_mod_n() {
        for n in [2usize, 3, 4, 5, 9] {
            let g = Grid::periodic(0.0, n as f64, n).unwrap();
            for i in 0..n {
                let x = i as f64 + 0.25;
                let lin = g.stencil(x, Interp::Linear);
                assert_eq!(&lin.idx[..2], &[i, (i + 1) % n], "n {n} cell {i}");
                if n >= 4 {
                    let cub = g.stencil(x, Interp::Cubic);
                    let want: Vec<usize> = (0..4).map(|s| (i + n + s - 1) % n).collect();
                    assert_eq!(&cub.idx[..], &want[..], "n {n} cell {i}");
                }
            }
        }
    }

    #[test]
    fn discrete_picks_nearest_value() {
        let g = Grid::discrete(vec![0.0, 1.0, 3.0]).unwrap();
        assert_eq!(g.stencil(2.2, Interp::Cubic), Stencil::single(2));
        assert_eq!(g.nearest(0.4), 0);
    }
}
