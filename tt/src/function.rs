//! A TT over grids: the continuous approximation of a function (paper 2.6, eqs. 6-8).
//!
//! Each continuous variable's core is interpolated between its slices (linear or cubic,
//! see [`Interp`]); discrete variables are indexed. Values outside a non-periodic interval
//! are clamped to it (constant extrapolation); periodic variables wrap.

use serde::{Deserialize, Serialize};

use crate::error::{ensure_shape, Result, TtError};
use crate::grid::{Grid, Interp};
use crate::tensor_train::TensorTrain;

/// A tensor train together with the grid and interpolation of each variable.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TtFunction {
    pub tt: TensorTrain,
    pub grids: Vec<Grid>,
    pub interp: Vec<Interp>,
}

/// Reusable buffers for continuous evaluation, so batched calls allocate nothing per point.
#[derive(Clone, Debug, Default)]
pub struct EvalScratch {
    v: Vec<f64>,
    w: Vec<f64>,
}

/// The partial row vectors of the last point a [`TtFunction::prefix_cached`] evaluated,
/// so that a point whose first values equal (bit for bit) the last one's starts from the
/// row after them. Batches of grid points mostly differ in one variable (a cross's
/// fibers, the states of one fiber's policy queries), so most of the contraction is
/// shared. Use one cache per function: it does not know which function filled it.
#[derive(Clone, Debug, Default)]
pub struct PrefixCache {
    /// The values of the last point.
    x: Vec<f64>,
    /// Row after `k` variables at `k * stride` (row 0 is `[1]`).
    rows: Vec<f64>,
    stride: usize,
}

impl PrefixCache {
    /// Forgets the last point, so that the next lookup computes every row (before a
    /// cache moves to another function). O(1).
    pub fn forget(&mut self) {
        self.x.clear();
    }
}

impl TtFunction {
    /// Pairs a TT with one grid and one interpolation per variable; errors unless the
    /// counts agree and each grid has as many nodes as its core.
    pub fn new(tt: TensorTrain, grids: Vec<Grid>, interp: Vec<Interp>) -> Result<Self> {
        ensure_shape!(
            grids.len() == tt.dim(),
            "{} grids for a TT of dimension {}",
            grids.len(),
            tt.dim()
        );
        ensure_shape!(
            interp.len() == tt.dim(),
            "{} interpolation kinds for a TT of dimension {}",
            interp.len(),
            tt.dim()
        );
        for (k, (g, n)) in grids.iter().zip(tt.sizes()).enumerate() {
            g.validate()?;
            ensure_shape!(g.len() == n, "grid {k} has {} nodes, core {k} has {n}", g.len());
        }
        Ok(TtFunction { tt, grids, interp })
    }

    /// Same interpolation for every variable.
    pub fn with_interp(tt: TensorTrain, grids: Vec<Grid>, interp: Interp) -> Result<Self> {
        let d = grids.len();
        TtFunction::new(tt, grids, vec![interp; d])
    }

    /// Checks the invariants (after deserialization).
    pub fn validate(&self) -> Result<()> {
        self.tt.validate()?;
        TtFunction::new(self.tt.clone(), self.grids.clone(), self.interp.clone()).map(|_| ())
    }

    /// Number of variables.
    pub fn dim(&self) -> usize {
        self.tt.dim()
    }

    /// Value at a continuous point `x` (length `d`).
    pub fn eval(&self, x: &[f64]) -> Result<f64> {
        ensure_shape!(
            x.len() == self.dim(),
            "point of length {} for a function of {} variables",
            x.len(),
            self.dim()
        );
        let mut s = EvalScratch::default();
        Ok(self.eval_with(x, &mut s))
    }

    /// Values at `out.len()` points stored row-major in `xs`. O(N d r^2 s) with stencil
    /// size s <= 4; nothing allocated per point.
    pub fn eval_batch(&self, xs: &[f64], out: &mut [f64]) -> Result<()> {
        let d = self.dim();
        ensure_shape!(
            xs.len() == out.len() * d,
            "{} coordinates for {} points of dimension {d}",
            xs.len(),
            out.len()
        );
        let mut s = EvalScratch::default();
        for (o, x) in out.iter_mut().zip(xs.chunks_exact(d)) {
            *o = self.eval_with(x, &mut s);
        }
        Ok(())
    }

    /// Value at `x` with caller-owned buffers (no allocation once they have grown).
    /// `x.len()` must equal `d`.
    pub fn eval_with(&self, x: &[f64], s: &mut EvalScratch) -> f64 {
        let v = self.prefix_into(x, s);
        v[0]
    }

    /// The row vector of the first `m = x.len()` cores interpolated at `x` (conditioning
    /// on continuous values, paper A.7). Errors if `x` is longer than `d`.
    pub fn prefix_vector(&self, x: &[f64]) -> Result<Vec<f64>> {
        ensure_shape!(
            x.len() <= self.dim(),
            "prefix of {} values for a function of {} variables",
            x.len(),
            self.dim()
        );
        let mut s = EvalScratch::default();
        Ok(self.prefix_into(x, &mut s).to_vec())
    }

    /// Writes the prefix row vector into the scratch and returns it.
    pub fn prefix_into<'s>(&self, x: &[f64], s: &'s mut EvalScratch) -> &'s [f64] {
        let r = self.tt.max_rank();
        if s.v.len() < r {
            s.v.resize(r, 0.0);
            s.w.resize(r, 0.0);
        }
        s.v[0] = 1.0;
        let mut len = 1;
        for (k, &xk) in x.iter().enumerate() {
            let c = &self.tt.cores()[k];
            let st = self.grids[k].stencil(xk, self.interp[k]);
            s.w[..c.r1].fill(0.0);
            for (i, w) in st.pairs() {
                if w != 0.0 {
                    c.row_times_slice_acc(&s.v[..c.r0], i, w, &mut s.w[..c.r1]);
                }
            }
            std::mem::swap(&mut s.v, &mut s.w);
            len = c.r1;
        }
        &s.v[..len]
    }

    /// [`Self::prefix_into`] through `cache`: only the variables from the first one where
    /// `x` differs from the cache's last point on are contracted. The same arithmetic in
    /// the same order, so the same bits. Cost O(sum over the changed variables of
    /// `s r^2`). Compiled for AVX2 where the CPU has it: the four accumulators of each row
    /// dot are then one 4-lane register, the same IEEE operations (no fused
    /// multiply-add), so the same bits; these contractions were 28 % of catch-point's and
    /// point-mass-acc's training (`perf`, session 17).
    pub fn prefix_cached<'c>(&self, x: &[f64], cache: &'c mut PrefixCache) -> &'c [f64] {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.prefix_cached_avx2(x, cache) };
        }
        self.prefix_cached_body(x, cache)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn prefix_cached_avx2<'c>(&self, x: &[f64], cache: &'c mut PrefixCache) -> &'c [f64] {
        self.prefix_cached_body(x, cache)
    }

    #[inline(always)]
    fn prefix_cached_body<'c>(&self, x: &[f64], cache: &'c mut PrefixCache) -> &'c [f64] {
        let r = self.tt.max_rank();
        let m = x.len();
        if cache.stride != r || cache.rows.len() < (m + 1) * r {
            cache.stride = r;
            cache.rows.clear();
            cache.rows.resize((m + 1) * r, 0.0);
            cache.x.clear();
        }
        cache.rows[0] = 1.0;
        let same = x
            .iter()
            .zip(&cache.x)
            .take_while(|(a, b)| a.to_bits() == b.to_bits())
            .count();
        cache.x.truncate(same);
        for (k, &xk) in x.iter().enumerate().skip(same) {
            let c = &self.tt.cores()[k];
            let st = self.grids[k].stencil(xk, self.interp[k]);
            let (done, next) = cache.rows.split_at_mut((k + 1) * r);
            let v = &done[k * r..k * r + c.r0];
            let w = &mut next[..c.r1];
            w.fill(0.0);
            for (i, wt) in st.pairs() {
                if wt != 0.0 {
                    c.row_times_slice_acc(v, i, wt, w);
                }
            }
            cache.x.push(xk);
        }
        let len = if m == 0 { 1 } else { self.tt.cores()[m - 1].r1 };
        &cache.rows[m * r..m * r + len]
    }

    /// [`Self::eval_with`] through a [`PrefixCache`] (`x.len()` must equal `d`).
    pub fn eval_cached(&self, x: &[f64], cache: &mut PrefixCache) -> f64 {
        self.prefix_cached(x, cache)[0]
    }

    /// Grid node values of a multi-index.
    pub fn point_of(&self, idx: &[usize]) -> Vec<f64> {
        idx.iter().zip(&self.grids).map(|(&i, g)| g.node(i)).collect()
    }
}

/// Name and version written with every serialized TT, so a reader can refuse what it
/// does not understand instead of misreading it.
pub const FORMAT_NAME: &str = "ttpi-tt";
/// Current serialization version of [`SavedTt`].
pub const FORMAT_VERSION: u32 = 1;

/// A versioned, serde-serializable TT function.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedTt {
    pub format: String,
    pub version: u32,
    pub function: TtFunction,
}

impl SavedTt {
    /// Wraps a function with the current format name and version.
    pub fn new(function: TtFunction) -> Self {
        SavedTt {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            function,
        }
    }

    /// Checks name, version and every invariant; returns the function.
    pub fn into_function(self) -> Result<TtFunction> {
        if self.format != FORMAT_NAME {
            return Err(TtError::Format(format!(
                "format is {:?}, expected {FORMAT_NAME:?}",
                self.format
            )));
        }
        if self.version != FORMAT_VERSION {
            return Err(TtError::Format(format!(
                "version {} is not supported (this build reads version {FORMAT_VERSION})",
                self.version
            )));
        }
        self.function.validate()?;
        Ok(self.function)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_train::tests::random_tt;
    use crate::tensor_train::Core;

    /// f(x, y, z) = a(x) + b(y) + c(z) as a rank-2 TT on grids, each part affine in its
    /// variable (discrete z indexes).
    fn affine_sum(grids: &[Grid], coef: [f64; 3]) -> TtFunction {
        let d = grids.len();
        let mut cores = Vec::new();
        for (k, g) in grids.iter().enumerate() {
            let (r0, r1) = (if k == 0 { 1 } else { 2 }, if k == d - 1 { 1 } else { 2 });
            let f = |i: usize| coef[k] * g.node(i) + 0.5;
            cores.push(Core::from_fn(r0, g.len(), r1, |a, i, b| {
                // [1, f] accumulates: [[1, f], [0, 1]] in the middle.
                match (r0, r1, a, b) {
                    (1, _, _, 0) => 1.0,
                    (1, _, _, _) => f(i),
                    (_, 1, 0, _) => f(i),
                    (_, 1, _, _) => 1.0,
                    (_, _, 0, 0) | (_, _, 1, 1) => 1.0,
                    (_, _, 0, 1) => f(i),
                    _ => 0.0,
                }
            }));
        }
        TtFunction::with_interp(TensorTrain::new(cores).unwrap(), grids.to_vec(), Interp::Linear).unwrap()
    }

    #[test]
    fn linear_interpolation_exact_on_affine_functions() {
        let grids = vec![
            Grid::uniform(-1.0, 1.0, 5).unwrap(),
            Grid::uniform(0.0, 2.0, 7).unwrap(),
            Grid::discrete(vec![0.0, 1.0, 2.0]).unwrap(),
        ];
        let coef = [2.0, -1.5, 3.0];
        let truth = |x: &[f64]| (0..3).map(|k| coef[k] * x[k] + 0.5).sum::<f64>();
        for mut f in [affine_sum(&grids, coef), {
            let mut f = affine_sum(&grids, coef);
            f.interp = vec![Interp::Cubic; 3];
            f
        }] {
            for p in 0..50 {
                let x = [
                    -1.0 + 2.0 * (p as f64 / 49.0),
                    2.0 * ((p * 7 % 50) as f64 / 49.0),
                    (p % 3) as f64,
                ];
                assert!((f.eval(&x).unwrap() - truth(&x)).abs() < 1e-12);
            }
            // Outside the box: clamped to the box.
            assert!((f.eval(&[3.0, -1.0, 2.0]).unwrap() - truth(&[1.0, 0.0, 2.0])).abs() < 1e-12);
            f.interp[0] = Interp::Linear;
        }
    }

    #[test]
    fn prefix_cache_gives_the_uncached_bits_for_any_sequence_of_points() {
        // Small ranks take the written-out short dots, the larger ones four dots at a time
        // with remainders (and, where the CPU has it, the AVX2 build against the
        // portable `prefix_into`).
        for ranks in [[3, 4, 2], [9, 13, 6]] {
            prefix_cache_case(&ranks);
        }
    }

    fn prefix_cache_case(ranks: &[usize]) {
        let tt = random_tt(&[6, 5, 7, 4], ranks, 12);
        let grids = vec![
            Grid::uniform(0.0, 1.0, 6).unwrap(),
            Grid::periodic(0.0, 1.0, 5).unwrap(),
            Grid::uniform(-1.0, 1.0, 7).unwrap(),
            Grid::discrete(vec![0.0, 1.0, 2.0, 3.0]).unwrap(),
        ];
        let f = TtFunction::with_interp(tt, grids, Interp::Cubic).unwrap();
        let mut rng = crate::rng::Rng::new(3);
        let (mut cache, mut scratch) = (PrefixCache::default(), EvalScratch::default());
        let mut x = [0.5, 0.5, 0.0, 1.0];
        for step in 0..300 {
            // Change the values from a random variable on (most steps share a prefix);
            // sometimes ask for a shorter prefix.
            let from = rng.below(4);
            for v in &mut x[from..] {
                *v = rng.range(-0.2, 1.2);
            }
            let m = if step % 7 == 0 { rng.below(4) } else { 4 };
            let want = f.prefix_into(&x[..m], &mut scratch).to_vec();
            let got = f.prefix_cached(&x[..m], &mut cache);
            let bits = |v: &[f64]| v.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(got), bits(&want), "step {step}, ranks {ranks:?}");
        }
    }

    #[test]
    fn nodes_reproduce_tensor_and_batch_matches_single() {
        let tt = random_tt(&[4, 5, 3], &[2, 3], 11);
        let grids = vec![
            Grid::uniform(0.0, 1.0, 4).unwrap(),
            Grid::periodic(0.0, 1.0, 5).unwrap(),
            Grid::discrete(vec![-1.0, 0.0, 1.0]).unwrap(),
        ];
        let f = TtFunction::with_interp(tt.clone(), grids, Interp::Cubic).unwrap();
        let mut xs = Vec::new();
        let mut want = Vec::new();
        for (i, j, k) in [(0, 0, 0), (3, 4, 2), (1, 2, 1)] {
            xs.extend(f.point_of(&[i, j, k]));
            want.push(tt.eval(&[i, j, k]).unwrap());
        }
        let mut out = vec![0.0; 3];
        f.eval_batch(&xs, &mut out).unwrap();
        for (a, b) in out.iter().zip(&want) {
            assert!((a - b).abs() < 1e-12);
        }
        // Periodic wrap: one period later is the same value.
        let a = f.eval(&[0.3, 0.95, 0.0]).unwrap();
        let b = f.eval(&[0.3, -0.05, 0.0]).unwrap();
        assert!((a - b).abs() < 1e-12);
    }

    #[test]
    fn saved_round_trip_and_version_check() {
        let tt = random_tt(&[3, 3], &[2], 5);
        let f = TtFunction::with_interp(tt, vec![Grid::uniform(0.0, 1.0, 3).unwrap(); 2], Interp::Linear)
            .unwrap();
        let json = serde_json::to_string(&SavedTt::new(f.clone())).unwrap();
        let back: SavedTt = serde_json::from_str(&json).unwrap();
        assert_eq!(back.clone().into_function().unwrap(), f);
        let mut bad = back.clone();
        bad.version = 99;
        assert!(matches!(bad.into_function(), Err(TtError::Format(_))));
        let mut bad = back;
        bad.function.grids[0] = Grid::Uniform {
            lo: 0.0,
            hi: 1.0,
            n: 4,
        };
        assert!(bad.into_function().is_err());
    }
}
