//! The TT format: cores of shape `(r_{k-1}, n_k, r_k)` and evaluation at multi-indices.
//!
//! A core is one column-major buffer, `data[a + r0 * (i + n * b)]` for element `(a, i, b)`.
//! This one layout gives both unfoldings without a copy: the left unfolding
//! `(r0 * n) x r1` and the right unfolding `r0 x (n * r1)` are column-major views of it.

use serde::{Deserialize, Serialize};

use crate::error::{ensure_arg, ensure_shape, Result};

/// One TT core, a three-way array `(r0, n, r1)` stored column-major.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Core {
    pub r0: usize,
    pub n: usize,
    pub r1: usize,
    pub data: Vec<f64>,
}

impl Core {
    /// A core of zeros.
    pub fn zeros(r0: usize, n: usize, r1: usize) -> Self {
        Core {
            r0,
            n,
            r1,
            data: vec![0.0; r0 * n * r1],
        }
    }

    /// A core from its column-major buffer; errors unless the length is `r0 * n * r1`.
    pub fn from_data(r0: usize, n: usize, r1: usize, data: Vec<f64>) -> Result<Self> {
        ensure_shape!(
            data.len() == r0 * n * r1,
            "core ({r0}, {n}, {r1}) needs {} values, got {}",
            r0 * n * r1,
            data.len()
        );
        Ok(Core { r0, n, r1, data })
    }

    /// A core whose element `(a, i, b)` is `f(a, i, b)`.
    pub fn from_fn(r0: usize, n: usize, r1: usize, mut f: impl FnMut(usize, usize, usize) -> f64) -> Self {
        let mut c = Core::zeros(r0, n, r1);
        for b in 0..r1 {
            for i in 0..n {
                for a in 0..r0 {
                    c.data[a + r0 * (i + n * b)] = f(a, i, b);
                }
            }
        }
        c
    }

    /// Element `(a, i, b)`.
    #[inline]
    pub fn at(&self, a: usize, i: usize, b: usize) -> f64 {
        self.data[a + self.r0 * (i + self.n * b)]
    }

    /// Mutable element `(a, i, b)`.
    #[inline]
    pub fn at_mut(&mut self, a: usize, i: usize, b: usize) -> &mut f64 {
        &mut self.data[a + self.r0 * (i + self.n * b)]
    }

    /// `out[b] = sum_a v[a] * G[a, i, b]`: a row vector times slice `i`. O(r0 r1).
    #[inline]
    pub fn row_times_slice(&self, v: &[f64], i: usize, out: &mut [f64]) {
        let r1 = self.r1.min(out.len());
        self.slice_dots(v, i, r1, |b, d| out[b] = d);
    }

    /// `out[b] += w * sum_a v[a] * G[a, i, b]`.
    #[inline(always)]
    pub fn row_times_slice_acc(&self, v: &[f64], i: usize, w: f64, out: &mut [f64]) {
        let r1 = self.r1.min(out.len());
        self.slice_dots(v, i, r1, |b, d| out[b] += w * d);
    }

    /// `f(b, dot(v, G[:, i, b]))` for `b < r1`: written-out dots for `r0 <= 3`
    /// ([`Self::short_dots`]), four at a time ([`for_each_dot`]) otherwise.
    #[inline(always)]
    fn slice_dots(&self, v: &[f64], i: usize, r1: usize, f: impl FnMut(usize, f64)) {
        let (r0, n) = (self.r0, self.n);
        match r0 {
            1 => self.short_dots::<1>(v, i, r1, f),
            2 => self.short_dots::<2>(v, i, r1, f),
            3 => self.short_dots::<3>(v, i, r1, f),
            _ => {
                let col = |b: usize| &self.data[r0 * (i + n * b)..r0 * (i + n * b) + r0];
                for_each_dot(v, r1, col, f);
            }
        }
    }

    /// `f(b, dot(v, G[:, i, b]))` for `b < r1` when `r0 = R < 4`: [`dot`]'s four
    /// accumulators then all stay +0.0, so its sum is `0 + v0 g0 + v1 g1 + ...` in that
    /// order, written out here without its chunk bookkeeping (the same bits; V's ranks
    /// are 1-3 for most systems, and these calls are the hot loop of its evaluation).
    #[inline(always)]
    fn short_dots<const R: usize>(&self, v: &[f64], i: usize, r1: usize, mut f: impl FnMut(usize, f64)) {
        let v: &[f64; R] = v[..R].try_into().expect("R values");
        let n = self.n;
        for b in 0..r1 {
            let at = R * (i + n * b);
            let g: &[f64; R] = self.data[at..at + R].try_into().expect("R values");
            let mut t = 0.0;
            for j in 0..R {
                t += v[j] * g[j];
            }
            f(b, t);
        }
    }

    /// `out[a] = sum_b G[a, i, b] * v[b]`: slice `i` times a column vector. O(r0 r1).
    #[inline]
    pub fn slice_times_col(&self, i: usize, v: &[f64], out: &mut [f64]) {
        let (r0, n) = (self.r0, self.n);
        out[..r0].fill(0.0);
        for (b, &vb) in v.iter().enumerate().take(self.r1) {
            let col = &self.data[r0 * (i + n * b)..r0 * (i + n * b) + r0];
            for (o, &c) in out.iter_mut().zip(col) {
                *o += c * vb;
            }
        }
    }
}

/// Four [`dot`]s of `a` with four equal-length slices at once, each with `dot`'s own
/// order of operations (so the same bits): one dot's additions form a chain of
/// dependent steps, and four independent chains keep the adder busy. The hot loop of V
/// evaluations and of TTGO's refinement.
#[inline(always)]
pub(crate) fn dot4(a: &[f64], b: [&[f64]; 4]) -> [f64; 4] {
    let len = a.len();
    let b = b.map(|x| &x[..len]);
    let mut s = [[0.0f64; 4]; 4];
    let chunks = len / 4;
    for c in 0..chunks {
        let x = &a[4 * c..4 * c + 4];
        for (sd, bd) in s.iter_mut().zip(&b) {
            let y = &bd[4 * c..4 * c + 4];
            for l in 0..4 {
                sd[l] += x[l] * y[l];
            }
        }
    }
    let mut t = s.map(|sd| (sd[0] + sd[1]) + (sd[2] + sd[3]));
    for j in 4 * chunks..len {
        for (td, bd) in t.iter_mut().zip(&b) {
            *td += a[j] * bd[j];
        }
    }
    t
}

/// `f(j, dot(a, col(j)))` for `j` in `0..n`, four dots at a time through [`dot4`] (so
/// the same bits as one [`dot`] each). O(n |a|).
#[inline(always)]
pub(crate) fn for_each_dot<'c>(
    a: &[f64],
    n: usize,
    col: impl Fn(usize) -> &'c [f64],
    mut f: impl FnMut(usize, f64),
) {
    let mut j = 0;
    while j + 4 <= n {
        let d = dot4(a, [col(j), col(j + 1), col(j + 2), col(j + 3)]);
        for (k, x) in d.into_iter().enumerate() {
            f(j + k, x);
        }
        j += 4;
    }
    for j in j..n {
        f(j, dot(a, col(j)));
    }
}

/// Dot product of two equal-length slices.
#[inline(always)]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    // Four accumulators let the compiler vectorise without reassociation flags.
    let mut s = [0.0f64; 4];
    let chunks = a.len() / 4;
    for c in 0..chunks {
        for l in 0..4 {
            s[l] += a[4 * c + l] * b[4 * c + l];
        }
    }
    let mut t = (s[0] + s[1]) + (s[2] + s[3]);
    for j in 4 * chunks..a.len() {
        t += a[j] * b[j];
    }
    t
}

/// A tensor train: `d` cores with `r_0 = r_d = 1`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TensorTrain {
    cores: Vec<Core>,
}

impl TensorTrain {
    /// A TT from its cores; errors unless there is at least one core, the ranks chain
    /// (`r1` of core k equals `r0` of core k+1), the end ranks are 1, and buffers fit.
    pub fn new(cores: Vec<Core>) -> Result<Self> {
        ensure_arg!(!cores.is_empty(), "a tensor train needs at least one core");
        ensure_shape!(
            cores[0].r0 == 1,
            "first core has left rank {}, expected 1",
            cores[0].r0
        );
        ensure_shape!(
            cores[cores.len() - 1].r1 == 1,
            "last core has right rank {}, expected 1",
            cores[cores.len() - 1].r1
        );
        for (k, c) in cores.iter().enumerate() {
            ensure_shape!(
                c.data.len() == c.r0 * c.n * c.r1,
                "core {k} ({}, {}, {}) holds {} values",
                c.r0,
                c.n,
                c.r1,
                c.data.len()
            );
            ensure_shape!(
                c.n >= 1 && c.r0 >= 1 && c.r1 >= 1,
                "core {k} has an empty dimension"
            );
            if k + 1 < cores.len() {
                ensure_shape!(
                    c.r1 == cores[k + 1].r0,
                    "core {k} right rank {} != core {} left rank {}",
                    c.r1,
                    k + 1,
                    cores[k + 1].r0
                );
            }
        }
        Ok(TensorTrain { cores })
    }

    /// Checks the invariants again (after deserialization).
    pub fn validate(&self) -> Result<()> {
        TensorTrain::new(self.cores.clone()).map(|_| ())
    }

    /// The TT of the constant tensor `c` with the given mode sizes (all ranks 1).
    pub fn constant(sizes: &[usize], c: f64) -> Result<Self> {
        ensure_arg!(
            !sizes.is_empty() && sizes.iter().all(|&n| n >= 1),
            "sizes {sizes:?} must be non-empty and positive"
        );
        let mut cores: Vec<Core> = sizes
            .iter()
            .map(|&n| Core::from_data(1, n, 1, vec![1.0; n]).unwrap())
            .collect();
        cores[0].data.iter_mut().for_each(|x| *x = c);
        TensorTrain::new(cores)
    }

    /// The cores.
    pub fn cores(&self) -> &[Core] {
        &self.cores
    }

    /// Mutable cores. Callers keep the rank chain intact (checked by [`Self::validate`]).
    pub fn cores_mut(&mut self) -> &mut [Core] {
        &mut self.cores
    }

    /// Takes the cores out.
    pub fn into_cores(self) -> Vec<Core> {
        self.cores
    }

    /// Number of variables `d`.
    pub fn dim(&self) -> usize {
        self.cores.len()
    }

    /// Mode sizes `n_k`.
    pub fn sizes(&self) -> Vec<usize> {
        self.cores.iter().map(|c| c.n).collect()
    }

    /// Ranks `r_0 = 1, r_1, ..., r_d = 1` (length `d + 1`).
    pub fn ranks(&self) -> Vec<usize> {
        let mut r = vec![1];
        r.extend(self.cores.iter().map(|c| c.r1));
        r
    }

    /// Largest rank.
    pub fn max_rank(&self) -> usize {
        self.cores.iter().map(|c| c.r1.max(c.r0)).max().unwrap_or(1)
    }

    /// Number of stored values.
    pub fn num_params(&self) -> usize {
        self.cores.iter().map(|c| c.data.len()).sum()
    }

    /// Value at one multi-index. O(d r^2); allocates two rank-sized vectors.
    pub fn eval(&self, idx: &[usize]) -> Result<f64> {
        self.check_index(idx)?;
        let r = self.max_rank();
        let (mut v, mut w) = (vec![0.0; r], vec![0.0; r]);
        Ok(self.eval_with(idx.iter().copied(), &mut v, &mut w))
    }

    /// Values at `out.len()` multi-indices stored row-major in `idx` (`d` entries each).
    /// Allocates two rank-sized buffers per call, nothing per point. O(N d r^2).
    pub fn eval_batch(&self, idx: &[u32], out: &mut [f64]) -> Result<()> {
        let d = self.dim();
        ensure_shape!(
            idx.len() == out.len() * d,
            "{} indices for {} points of dimension {d}",
            idx.len(),
            out.len()
        );
        let sizes = self.sizes();
        for (p, chunk) in idx.chunks_exact(d).enumerate() {
            for (k, (&i, &n)) in chunk.iter().zip(&sizes).enumerate() {
                ensure_shape!(
                    (i as usize) < n,
                    "point {p}: index {i} out of range 0..{n} in variable {k}"
                );
            }
        }
        let r = self.max_rank();
        let (mut v, mut w) = (vec![0.0; r], vec![0.0; r]);
        for (o, chunk) in out.iter_mut().zip(idx.chunks_exact(d)) {
            *o = self.eval_with(chunk.iter().map(|&i| i as usize), &mut v, &mut w);
        }
        Ok(())
    }

    fn eval_with(&self, idx: impl Iterator<Item = usize>, v: &mut [f64], w: &mut [f64]) -> f64 {
        let (mut cur, mut next) = (v, w);
        cur[0] = 1.0;
        for (c, i) in self.cores.iter().zip(idx) {
            c.row_times_slice(&cur[..c.r0], i, &mut next[..c.r1]);
            std::mem::swap(&mut cur, &mut next);
        }
        cur[0]
    }

    /// The row vector `G_1[:, i_1, :] ... G_m[:, i_m, :]` for a prefix of `m <= d` indices
    /// (length `r_m`). This is conditioning on the prefix (paper A.7): folding it into core
    /// `m + 1` gives the TT of the remaining variables.
    pub fn prefix_vector(&self, prefix: &[usize]) -> Result<Vec<f64>> {
        ensure_shape!(
            prefix.len() <= self.dim(),
            "prefix of {} indices for a TT of dimension {}",
            prefix.len(),
            self.dim()
        );
        for (k, &i) in prefix.iter().enumerate() {
            ensure_shape!(
                i < self.cores[k].n,
                "prefix index {i} out of range 0..{} in variable {k}",
                self.cores[k].n
            );
        }
        let mut v = vec![1.0];
        for (c, &i) in self.cores.iter().zip(prefix) {
            let mut w = vec![0.0; c.r1];
            c.row_times_slice(&v, i, &mut w);
            v = w;
        }
        Ok(v)
    }

    /// The full tensor, row-major over `(i_1, ..., i_d)` with `i_d` fastest. For tests and
    /// small tensors only: O(prod n_k) memory.
    pub fn to_dense(&self) -> Vec<f64> {
        // Left-to-right: rows = prefixes (row-major, last index fastest), columns = rank.
        let mut cur = vec![1.0];
        let mut rows = 1usize;
        for c in &self.cores {
            let mut next = vec![0.0; rows * c.n * c.r1];
            for p in 0..rows {
                for i in 0..c.n {
                    let row = &cur[p * c.r0..(p + 1) * c.r0];
                    let dst = &mut next[(p * c.n + i) * c.r1..(p * c.n + i + 1) * c.r1];
                    c.row_times_slice(row, i, dst);
                }
            }
            rows *= c.n;
            cur = next;
        }
        cur
    }

    fn check_index(&self, idx: &[usize]) -> Result<()> {
        ensure_shape!(
            idx.len() == self.dim(),
            "multi-index of length {} for a TT of dimension {}",
            idx.len(),
            self.dim()
        );
        for (k, (&i, c)) in idx.iter().zip(&self.cores).enumerate() {
            ensure_shape!(i < c.n, "index {i} out of range 0..{} in variable {k}", c.n);
        }
        Ok(())
    }
}

/// Row-major multi-index of flat position `lin` in a tensor of the given sizes.
pub fn unravel(mut lin: usize, sizes: &[usize], out: &mut [usize]) {
    for k in (0..sizes.len()).rev() {
        out[k] = lin % sizes[k];
        lin /= sizes[k];
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Four dots at once give `dot`'s bits, for every length (chunks and tails), and the
    /// slice products built on them match the single-dot loop.
    #[test]
    fn dot4_is_four_dots_bit_for_bit() {
        let mut rng = Rng::new(8);
        for len in 0..40 {
            let a: Vec<f64> = (0..len).map(|_| rng.normal()).collect();
            let b: Vec<Vec<f64>> = (0..4)
                .map(|_| (0..len + 3).map(|_| rng.normal()).collect())
                .collect();
            let d = dot4(&a, [&b[0], &b[1], &b[2], &b[3]]);
            for k in 0..4 {
                assert_eq!(d[k].to_bits(), dot(&a, &b[k][..len]).to_bits(), "len {len}");
            }
        }
        // r0 = 1..3 take the written-out short dots, r0 >= 4 the four-at-a-time ones; zero
        // entries check the sign of zero sums too.
        for r0 in 1..8 {
            let c = Core::from_fn(
                r0,
                3,
                11,
                |a, _, b| if (a + b) % 5 == 0 { -0.0 } else { rng.normal() },
            );
            let v: Vec<f64> = (0..r0).map(|a| if a == 1 { 0.0 } else { rng.normal() }).collect();
            let (mut acc, mut set) = (vec![0.5; 11], vec![0.0; 11]);
            c.row_times_slice_acc(&v, 2, 0.25, &mut acc);
            c.row_times_slice(&v, 2, &mut set);
            for b in 0..11 {
                let col: Vec<f64> = (0..r0).map(|a| c.at(a, 2, b)).collect();
                assert_eq!(
                    acc[b].to_bits(),
                    (0.5 + 0.25 * dot(&v, &col)).to_bits(),
                    "r0 {r0}"
                );
                assert_eq!(set[b].to_bits(), dot(&v, &col).to_bits(), "r0 {r0}");
            }
        }
    }

    /// A random TT with the given sizes and inner ranks (standard normal entries).
    pub fn random_tt(sizes: &[usize], ranks: &[usize], seed: u64) -> TensorTrain {
        let mut rng = Rng::new(seed);
        let d = sizes.len();
        let mut r = vec![1];
        r.extend_from_slice(ranks);
        r.push(1);
        assert_eq!(r.len(), d + 1);
        let cores = (0..d)
            .map(|k| Core::from_fn(r[k], sizes[k], r[k + 1], |_, _, _| rng.normal()))
            .collect();
        TensorTrain::new(cores).unwrap()
    }

    /// Relative Frobenius error of `a` against the reference `b`.
    pub fn rel_err(a: &[f64], b: &[f64]) -> f64 {
        let e: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        let n: f64 = b.iter().map(|y| y * y).sum();
        (e / n).sqrt()
    }

    /// Brute-force value: explicit product of the slices.
    fn brute(tt: &TensorTrain, idx: &[usize]) -> f64 {
        let mut v = vec![1.0];
        for (c, &i) in tt.cores().iter().zip(idx) {
            v = (0..c.r1)
                .map(|b| (0..c.r0).map(|a| v[a] * c.at(a, i, b)).sum())
                .collect();
        }
        v[0]
    }

    #[test]
    fn eval_batch_and_dense_match_brute_force() {
        let sizes = [3, 4, 2, 5];
        let tt = random_tt(&sizes, &[2, 3, 2], 3);
        let dense = tt.to_dense();
        assert_eq!(dense.len(), 120);
        let mut idx = [0usize; 4];
        let mut flat = Vec::new();
        for (lin, &dl) in dense.iter().enumerate() {
            unravel(lin, &sizes, &mut idx);
            let b = brute(&tt, &idx);
            assert!((dl - b).abs() < 1e-12);
            assert!((tt.eval(&idx).unwrap() - b).abs() < 1e-12);
            flat.extend(idx.iter().map(|&i| i as u32));
        }
        let mut out = vec![0.0; 120];
        tt.eval_batch(&flat, &mut out).unwrap();
        for (a, b) in out.iter().zip(&dense) {
            assert!((a - b).abs() < 1e-12);
        }
        let pv = tt.prefix_vector(&[1, 2]).unwrap();
        assert_eq!(pv.len(), 3);
    }

    #[test]
    fn rejects_bad_shapes_and_indices() {
        assert!(TensorTrain::new(vec![]).is_err());
        assert!(TensorTrain::new(vec![Core::zeros(1, 3, 2), Core::zeros(3, 3, 1)]).is_err());
        assert!(TensorTrain::new(vec![Core::zeros(2, 3, 1)]).is_err());
        let tt = TensorTrain::constant(&[2, 3], 1.5).unwrap();
        assert!(tt.eval(&[2, 0]).is_err());
        assert!(tt.eval(&[1]).is_err());
        assert_eq!(tt.eval(&[1, 2]).unwrap(), 1.5);
        let mut out = [0.0; 1];
        assert!(tt.eval_batch(&[0, 3], &mut out).is_err());
    }
}
