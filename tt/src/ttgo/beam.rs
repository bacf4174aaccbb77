//! The deterministic beam of TTGO (paper Algorithm 4, one sweep) over a right-orthogonal
//! run of cores, for a batch of starting row vectors at once.
//!
//! With cores `k+1..d` right-orthogonal, the squared norm of a partial contraction
//! `phi = v0 G_m[i_m] ... G_k[i_k]` equals the sum of squares of the tensor over every
//! completion of the prefix, so ranking prefixes by `|phi|^2` keeps the heavy ones. The
//! last site has right rank 1: its candidates are exact (signed) tensor values, so every
//! candidate of the final beam is scored exactly instead of by norm.
//!
//! The beams of a batch of states advance site by site together: the beam rows of every
//! state form one matrix, so each core is read once per batch instead of once per state
//! (a core of rank 40 with 100 nodes is 1.3 MB: per state, the policy query was bound by
//! reading the cores). The products use [`super::kernel::gemm`], whose rounding does not
//! depend on the batch, so each state's result is the same alone or in any batch.
//!
//! Two ways to score the children at a site:
//! - direct: `prod = Phi G` (`rows x (n r1)`), `score[b, i] = sum_j prod[b, i + n j]^2`:
//!   `rows n r0 r1` multiply-adds; the kept children's rows are columns of `prod`;
//! - Gram ([`Gram`]): `|phi G_i|^2 = phi M_i phi^T` with `M_i = G_i G_i^T`, a product of
//!   the rows' `vech(phi^T phi)` with a table of the `vech(M_i)`: `rows n r0 (r0 + 1) / 2`,
//!   about half when `r1 ~ r0`; the kept children's rows are then computed one by one
//!   (`r0 r1` each). [`gram_tables`] picks it where it is cheaper.

use super::kernel::{gemm, row_times_matrix};
use super::refine::FirstProduct;
use super::VarKind;
use crate::tensor_train::Core;

/// `vech(M_i)` for every node of a core: `w[q + kdim i]` with `q` running over the pairs
/// `k <= l` of the left rank (`k` outer), off-diagonal entries doubled, so that
/// `sum_q z_q w_q = phi M_i phi^T` for `z_q = phi_k phi_l`.
#[derive(Clone, Debug)]
pub(crate) struct Gram {
    kdim: usize,
    w: Vec<f64>,
    /// The core as `n` row-major `r0 x r1` slices (`t[r0 r1 i + r1 k + j]`), for the kept
    /// children's rows.
    t: Vec<f64>,
}

impl Gram {
    /// The table of core `c`. O(n r0^2 r1 / 2).
    fn of(c: &Core) -> Gram {
        let (r0, n, r1) = (c.r0, c.n, c.r1);
        let kdim = r0 * (r0 + 1) / 2;
        let mut w = vec![0.0; kdim * n];
        let mut m = vec![0.0; r0 * r0];
        for i in 0..n {
            m.fill(0.0);
            for j in 0..r1 {
                let col = &c.data[r0 * (i + n * j)..r0 * (i + n * j) + r0];
                for k in 0..r0 {
                    let x = col[k];
                    for l in k..r0 {
                        m[k * r0 + l] += x * col[l];
                    }
                }
            }
            let mut q = kdim * i;
            for k in 0..r0 {
                w[q] = m[k * r0 + k];
                q += 1;
                for l in k + 1..r0 {
                    w[q] = 2.0 * m[k * r0 + l];
                    q += 1;
                }
            }
        }
        let mut t = vec![0.0; r0 * n * r1];
        for i in 0..n {
            for k in 0..r0 {
                for j in 0..r1 {
                    t[r0 * r1 * i + r1 * k + j] = c.at(k, i, j);
                }
            }
        }
        Gram { kdim, w, t }
    }
}

/// Per site, the Gram table where scoring by it costs less than the direct product
/// (never at the first site, whose product the refinement reuses, nor the last, whose
/// values are exact). O(sum n r0^2 r1) for the tables built.
pub(crate) fn gram_tables(cores: &[Core]) -> Vec<Option<Gram>> {
    let len = cores.len();
    cores
        .iter()
        .enumerate()
        .map(|(s, c)| {
            let (r0, n, r1) = (c.r0, c.n, c.r1);
            let kdim = r0 * (r0 + 1) / 2;
            // The kept rows cost about r0 r1 each.
            let gram = kdim * (n + 1) + r0 * r1;
            (s > 0 && s + 1 < len && 10 * gram < 9 * r0 * n * r1).then(|| Gram::of(c))
        })
        .collect()
}

/// Buffers of the batched beam, reused across calls so that repeated searches allocate
/// nothing once they have grown.
#[derive(Clone, Debug, Default)]
pub(crate) struct Beam {
    /// Beam rows of the whole batch, `lda x r` column-major (state `p`'s item `b` is row
    /// `p ks + b`; rows padded with zeros to a multiple of 4).
    phi: Vec<f64>,
    next_phi: Vec<f64>,
    /// The product of `phi` (or of `z`) with the current core (or Gram table).
    prod: Vec<f64>,
    /// `vech(phi^T phi)` of every row (`lda x kdim`), for Gram sites.
    z: Vec<f64>,
    /// Squared norms of every row's children (`lda x n`), at direct sites.
    sq: Vec<f64>,
    /// One state's peak-weighted squared norms of every child, `ks x n` column-major.
    weight: Vec<f64>,
    /// Heaviest child of each parent (selection threshold).
    parent_max: Vec<f64>,
    /// (weighted score, child id `b + ks * i`) of the candidates.
    cand: Vec<(f64, u32)>,
    /// Per state, site and beam slot: the parent slot and the chosen index.
    parent: Vec<u32>,
    choice: Vec<u32>,
    /// One row of `phi` and a kept child's row (Gram sites).
    row: Vec<f64>,
    child: Vec<f64>,
    /// The first site's product of the last run (`first_lda x (n_1 r_1)` column-major:
    /// state `p`'s `v0_p G_1` is row `p`), kept for the refinement's first site.
    first: Vec<f64>,
    first_lda: usize,
    /// Per state, the final (best, worst) child.
    ends: Vec<(usize, usize)>,
}

/// Best and worst exact values among the final candidates of one search.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BeamOutcome {
    pub best: f64,
    pub worst: f64,
}

fn grow(v: &mut Vec<f64>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    }
}

impl Beam {
    /// Runs the beam over `cores` (the first may have any left rank `r0`; its successors
    /// must be right-orthogonal; the last has `r1 = 1`) for `nb` states at once, from the
    /// row vectors `v0` (`nb x r0`, row-major). `grams` is empty or [`gram_tables`] of
    /// `cores`. Writes each state's best (largest signed value) completion to `best`
    /// (`nb x cores.len()`, row-major) and, when given, the worst to `worst`; pushes one
    /// outcome per state to `outs` (cleared first).
    ///
    /// At every site but the last, `K_s = min(beam, candidates)` children survive per
    /// state, ranked by `q * |phi|^2` where `q = eps` for a child that is not a local peak
    /// of its parent's scores along a continuous variable (paper Algorithm 4, line 8) and
    /// 1 otherwise. Cost per state O(K sum_k n_k r_{k-1} r_k) multiply-adds (about half
    /// at Gram sites) plus O(K n_k) for the selection.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        cores: &[Core],
        grams: &[Option<Gram>],
        kinds: &[VarKind],
        v0: &[f64],
        nb: usize,
        beam: usize,
        eps: f64,
        best: &mut [usize],
        mut worst: Option<&mut [usize]>,
        outs: &mut Vec<BeamOutcome>,
    ) {
        let len = cores.len();
        let beam = beam.max(1);
        let r0 = cores[0].r0;
        let need = nb * len * beam;
        if self.parent.len() < need {
            self.parent.resize(need, 0);
            self.choice.resize(need, 0);
        }
        let mut ks = 1usize;
        let mut lda = nb.next_multiple_of(4);
        self.phi.clear();
        self.phi.resize(lda * r0, 0.0);
        for p in 0..nb {
            for k in 0..r0 {
                self.phi[p + lda * k] = v0[p * r0 + k];
            }
        }
        outs.clear();
        self.ends.clear();
        self.first_lda = 0;
        for (s, c) in cores.iter().enumerate() {
            let (r0, n, r1) = (c.r0, c.n, c.r1);
            if s + 1 == len {
                // Exact values: prod[row + lda i] (r1 = 1). Ties keep the first child.
                grow(&mut self.prod, lda * n);
                gemm(&self.phi, lda, r0, &c.data, 0, r0, n, &mut self.prod, lda);
                let want_worst = worst.is_some();
                for p in 0..nb {
                    let vals = |i: usize| &self.prod[p * ks + lda * i..p * ks + lda * i + ks];
                    // The largest value, then its first child in child order (b + ks i):
                    // two branch-free passes instead of one with a compare-and-move chain.
                    let (best, bc) = first_extreme(n, vals, f64::NEG_INFINITY, larger);
                    let (worst, wc) = if want_worst {
                        first_extreme(n, vals, f64::INFINITY, smaller)
                    } else {
                        (f64::INFINITY, 0)
                    };
                    outs.push(BeamOutcome { best, worst });
                    self.ends.push((bc, wc));
                }
                if s == 0 {
                    std::mem::swap(&mut self.prod, &mut self.first);
                    self.first_lda = lda;
                }
                break;
            }
            let gram = grams.get(s).and_then(|g| g.as_ref());
            match gram {
                Some(g) => {
                    grow(&mut self.z, lda * g.kdim);
                    let mut q = 0;
                    for k in 0..r0 {
                        let xk = &self.phi[lda * k..lda * (k + 1)];
                        for l in k..r0 {
                            let xl = &self.phi[lda * l..lda * (l + 1)];
                            // lda is a multiple of 4: fixed-width chunks vectorise.
                            let z = &mut self.z[lda * q..lda * (q + 1)];
                            for ((z, a), b) in z
                                .chunks_exact_mut(4)
                                .zip(xk.chunks_exact(4))
                                .zip(xl.chunks_exact(4))
                            {
                                for j in 0..4 {
                                    z[j] = a[j] * b[j];
                                }
                            }
                            q += 1;
                        }
                    }
                    grow(&mut self.prod, lda * n);
                    gemm(&self.z, lda, g.kdim, &g.w, 0, g.kdim, n, &mut self.prod, lda);
                }
                None => {
                    grow(&mut self.prod, lda * n * r1);
                    gemm(&self.phi, lda, r0, &c.data, 0, r0, n * r1, &mut self.prod, lda);
                }
            }
            let keep = beam.min(ks * n);
            let lda_next = (nb * keep).next_multiple_of(4);
            self.next_phi.clear();
            self.next_phi.resize(lda_next * r1, 0.0);
            grow(&mut self.weight, ks * n);
            grow(&mut self.row, r0);
            grow(&mut self.child, r1);
            // Squared norms of every row's children, `lda x n` column-major: the Gram
            // product itself, or sums of squares over the right index (all rows at once,
            // so that the inner loop runs along a column).
            if gram.is_none() {
                grow(&mut self.sq, lda * n);
                let sq = &mut self.sq[..lda * n];
                sq.fill(0.0);
                for j in 0..r1 {
                    let block = &self.prod[lda * n * j..lda * n * (j + 1)];
                    for (q, &x) in sq.iter_mut().zip(block) {
                        *q += x * x;
                    }
                }
            }
            for p in 0..nb {
                let sq = if gram.is_some() { &self.prod } else { &self.sq };
                // State p's scores are rows p ks .. (p + 1) ks of every column of `sq`.
                let scores = Strided {
                    data: sq,
                    offset: p * ks,
                    stride: lda,
                };
                peak_weights(&scores, ks, n, kinds[s], eps, &mut self.weight[..ks * n]);
                self.select(ks, n, keep);
                let slots = (p * len + s) * beam;
                for j in 0..keep {
                    let child = self.cand[j].1 as usize;
                    let (b, i) = (child % ks, child / ks);
                    self.parent[slots + j] = b as u32;
                    self.choice[slots + j] = i as u32;
                    let (from, to) = (p * ks + b, p * keep + j);
                    match gram {
                        Some(g) => {
                            for k in 0..r0 {
                                self.row[k] = self.phi[from + lda * k];
                            }
                            let slice = &g.t[r0 * r1 * i..r0 * r1 * (i + 1)];
                            row_times_matrix(&self.row[..r0], slice, r1, &mut self.child[..r1]);
                            for col in 0..r1 {
                                self.next_phi[to + lda_next * col] = self.child[col];
                            }
                        }
                        None => {
                            for col in 0..r1 {
                                self.next_phi[to + lda_next * col] = self.prod[from + lda * (i + n * col)];
                            }
                        }
                    }
                }
            }
            std::mem::swap(&mut self.phi, &mut self.next_phi);
            if s == 0 {
                // Keep the first product for the refinement (no copy).
                std::mem::swap(&mut self.prod, &mut self.first);
                self.first_lda = lda;
            }
            ks = keep;
            lda = lda_next;
        }
        for p in 0..nb {
            let (bc, wc) = self.ends[p];
            self.backtrack(p, len, ks, beam, bc, &mut best[p * len..(p + 1) * len]);
            if let Some(w) = worst.as_deref_mut() {
                self.backtrack(p, len, ks, beam, wc, &mut w[p * len..(p + 1) * len]);
            }
        }
    }

    /// Leaves the `keep` heaviest children of `weight[..ks n]` in `cand[..keep]`.
    fn select(&mut self, ks: usize, n: usize, keep: usize) {
        // When the beam is full (keep == ks), each of the ks parents has a child at
        // least as heavy as t = min over parents of its heaviest child, so the kept set
        // lies in {w >= t}: filtering first shrinks the selection without changing it.
        let weight = &self.weight[..ks * n];
        let t = if keep == ks {
            // Parents four at a time (one vector per column), the rest one by one, by
            // `larger`: one `maxpd` (NaN never wins, so a parent whose children are all
            // NaN keeps -inf and filters nothing out); `f64::max`'s NaN rule cost four
            // instructions per child and was 18 % of `Beam::run` in one-state queries.
            // Exact either way, so the kept set is the same.
            let pm = &mut self.parent_max;
            pm.clear();
            pm.resize(ks, f64::NEG_INFINITY);
            let quads = ks / 4 * 4;
            for g in (0..quads).step_by(4) {
                let mut acc = [f64::NEG_INFINITY; 4];
                for col in weight.chunks_exact(ks) {
                    let w = &col[g..g + 4];
                    for j in 0..4 {
                        acc[j] = larger(acc[j], w[j]);
                    }
                }
                pm[g..g + 4].copy_from_slice(&acc);
            }
            for col in weight.chunks_exact(ks) {
                for (m, &w) in pm[quads..].iter_mut().zip(&col[quads..]) {
                    *m = larger(*m, w);
                }
            }
            pm.iter().copied().fold(f64::INFINITY, f64::min)
        } else {
            f64::NEG_INFINITY
        };
        // The filter in ascending child order, as blocks of 8: one vectorised test per
        // block, and only a block holding a kept child is scanned (a full beam keeps a
        // few of its `ks n` children; the child-by-child filter was 16 % of `Beam::run`).
        self.cand.clear();
        let mut blocks = weight.chunks_exact(8);
        let mut base = 0u32;
        for b in &mut blocks {
            if b.iter().fold(false, |any, &w| any | (w >= t)) {
                for (j, &w) in b.iter().enumerate() {
                    if w >= t {
                        self.cand.push((w, base + j as u32));
                    }
                }
            }
            base += 8;
        }
        for (j, &w) in blocks.remainder().iter().enumerate() {
            if w >= t {
                self.cand.push((w, base + j as u32));
            }
        }
        // Descending weight, ties by child id: a total order, so the kept set is
        // deterministic.
        let order = |x: &(f64, u32), y: &(f64, u32)| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1));
        if keep < self.cand.len() {
            self.cand.select_nth_unstable_by(keep - 1, order);
        }
    }

    /// State `p`'s `v0 G_1` of the last [`Self::run`]. O(1).
    pub fn first_product(&self, p: usize) -> FirstProduct<'_> {
        FirstProduct {
            data: &self.first,
            offset: p,
            stride: self.first_lda,
        }
    }

    /// Writes the indices of state `p`'s final child `child` (of a beam of `ks` items)
    /// into `idx`.
    fn backtrack(&self, p: usize, len: usize, ks: usize, beam: usize, child: usize, idx: &mut [usize]) {
        idx[len - 1] = child / ks;
        let mut slot = child % ks;
        for s in (0..len - 1).rev() {
            let at = (p * len + s) * beam + slot;
            idx[s] = self.choice[at] as usize;
            slot = self.parent[at] as usize;
        }
    }
}

/// The extreme (by `pick`: [`larger`] or [`smaller`], which skip NaN) of the values
/// `vals(i)[b]` over `i < n`, and the first child `b + ks i` holding it (0 if none does:
/// all NaN), as a scan with `v > best` (or `<`) from `init` would find.
fn first_extreme<'a>(
    n: usize,
    vals: impl Fn(usize) -> &'a [f64],
    init: f64,
    pick: fn(f64, f64) -> f64,
) -> (f64, usize) {
    // Per column (node i) its extreme, four lanes at a time; the first column whose
    // extreme beats all before it holds the first child with the overall extreme.
    let (mut e, mut at) = (init, None);
    for i in 0..n {
        let col = vals(i);
        let mut acc = [init; 4];
        let mut quads = col.chunks_exact(4);
        for q in &mut quads {
            for (a, &v) in acc.iter_mut().zip(q) {
                *a = pick(*a, v);
            }
        }
        for (a, &v) in acc.iter_mut().zip(quads.remainder()) {
            *a = pick(*a, v);
        }
        let m = pick(pick(acc[0], acc[1]), pick(acc[2], acc[3]));
        if pick(e, m) != e {
            (e, at) = (m, Some(i));
        }
    }
    match at {
        Some(i) => {
            let col = vals(i);
            let b = col.iter().position(|&v| v == e).unwrap_or(0);
            (e, b + col.len() * i)
        }
        None => (e, 0),
    }
}

/// `v` if it is larger than `m`, else `m` (NaN never wins): one `maxpd`.
#[inline]
fn larger(m: f64, v: f64) -> f64 {
    if v > m {
        v
    } else {
        m
    }
}

/// `v` if it is smaller than `m`, else `m`.
#[inline]
fn smaller(m: f64, v: f64) -> f64 {
    if v < m {
        v
    } else {
        m
    }
}

/// Columns `data[offset + stride i ..][..ks]`, `i < n`: one state's scores inside the
/// batch's `lda x n` table, read in place (copying them out, one short `memcpy` per
/// column, cost point-mass-acc's one-parent first site more than the weighting itself).
struct Strided<'a> {
    data: &'a [f64],
    offset: usize,
    stride: usize,
}

impl Strided<'_> {
    #[inline]
    fn col(&self, i: usize, ks: usize) -> &[f64] {
        let at = self.offset + self.stride * i;
        &self.data[at..at + ks]
    }
}

/// Weights `q * score` of every child (`ks x n` column-major, child `b + ks i`): `q = 1`
/// for a (weak) local maximum of its parent's scores along the variable, or for a discrete
/// variable, else `q = eps`. Plateaus count as peaks, so a flat profile is not penalised
/// as a whole; periodic variables wrap, interval ends have one neighbour. Written as
/// passes over whole columns (all parents at once) so that it vectorises. O(ks n).
fn peak_weights(score: &Strided, ks: usize, n: usize, kind: VarKind, eps: f64, out: &mut [f64]) {
    if kind == VarKind::Discrete || n == 1 {
        for i in 0..n {
            out[ks * i..ks * (i + 1)].copy_from_slice(score.col(i, ks));
        }
        return;
    }
    // A select, not a branch: `||` with a conditional store compiled to two
    // data-dependent branches per child (10 % of `Beam::run`'s samples on hard-move(8)'s
    // training); `|` on both compares lets the loop vectorise.
    let weigh = |v: f64, a: f64, b: f64| if (v < a) | (v < b) { eps * v } else { v };
    if ks == 1 {
        // One parent (a beam's first site): the columns are single numbers. The interior
        // in blocks of 8 children, each from 10 scores gathered into an array, so that
        // the weighing vectorises (the carried scalar loop was 11 % of `Beam::run` in
        // one-state queries).
        let at = |i: usize| score.data[score.offset + score.stride * i];
        let (first_prev, last_next) = match kind {
            VarKind::Periodic => (at(n - 1), at(0)),
            // At an end the missing neighbour is the point itself (never higher).
            _ => (at(0), at(n - 1)),
        };
        out[0] = weigh(at(0), first_prev, at(1));
        out[n - 1] = weigh(at(n - 1), at(n - 2), last_next);
        let mut i = 1;
        while i + 8 < n {
            let mut c = [0.0; 10];
            for (j, c) in c.iter_mut().enumerate() {
                *c = at(i - 1 + j);
            }
            for j in 0..8 {
                out[i + j] = weigh(c[j + 1], c[j], c[j + 2]);
            }
            i += 8;
        }
        for (j, o) in out[..n - 1].iter_mut().enumerate().skip(i) {
            *o = weigh(at(j), at(j - 1), at(j + 1));
        }
        return;
    }
    for i in 0..n {
        let (prev, next) = match kind {
            // Wrapped by compares, not `%`: with a few rows per parent, the integer
            // divisions were 6 % of `Beam::run`'s samples (catch-point's heading).
            VarKind::Periodic => (
                if i == 0 { n - 1 } else { i - 1 },
                if i + 1 == n { 0 } else { i + 1 },
            ),
            // At an end the missing neighbour is the point itself (never higher).
            _ => (i.saturating_sub(1), (i + 1).min(n - 1)),
        };
        let (c, p, q) = (score.col(i, ks), score.col(prev, ks), score.col(next, ks));
        for (((o, &v), &a), &b) in out[ks * i..ks * (i + 1)].iter_mut().zip(c).zip(p).zip(q) {
            *o = weigh(v, a, b);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Scoring by Gram tables keeps the children the direct product keeps (random cores,
    /// where near-ties are rare), and a batch gives each state its result alone.
    #[test]
    fn gram_scores_select_as_the_direct_product_and_batches_change_nothing() {
        let mut rng = Rng::new(9);
        for case in 0..10 {
            let sizes = [10, 12, 3, 11, 7];
            let ranks = [6, 8, 9, 8, 7, 1];
            let cores: Vec<Core> = (0..5)
                .map(|s| Core::from_fn(ranks[s], sizes[s], ranks[s + 1], |_, _, _| rng.normal()))
                .collect();
            let grams = gram_tables(&cores);
            assert!(
                grams[1].is_some() && grams[3].is_some(),
                "case {case}: no Gram site"
            );
            let kinds = [
                VarKind::Continuous,
                VarKind::Periodic,
                VarKind::Discrete,
                VarKind::Continuous,
                VarKind::Continuous,
            ];
            let nb = 7;
            let v0: Vec<f64> = (0..nb * 6).map(|_| rng.normal()).collect();
            let (mut fast, mut direct) = (vec![0; nb * 5], vec![0; nb * 5]);
            let (mut of, mut od) = (Vec::new(), Vec::new());
            let mut beam = Beam::default();
            beam.run(&cores, &grams, &kinds, &v0, nb, 4, 1e-3, &mut fast, None, &mut of);
            beam.run(&cores, &[], &kinds, &v0, nb, 4, 1e-3, &mut direct, None, &mut od);
            assert_eq!(fast, direct, "case {case}");
            for (a, b) in of.iter().zip(&od) {
                assert!(
                    (a.best - b.best).abs() <= 1e-9 * (1.0 + b.best.abs()),
                    "case {case}"
                );
            }
            for p in 0..nb {
                let (mut one, mut o1) = (vec![0; 5], Vec::new());
                beam.run(
                    &cores,
                    &grams,
                    &kinds,
                    &v0[6 * p..6 * (p + 1)],
                    1,
                    4,
                    1e-3,
                    &mut one,
                    None,
                    &mut o1,
                );
                assert_eq!(one, fast[5 * p..5 * (p + 1)], "case {case} state {p}");
                assert_eq!(
                    o1[0].best.to_bits(),
                    of[p].best.to_bits(),
                    "case {case} state {p}"
                );
            }
        }
    }

    #[test]
    fn peak_weights_penalise_non_peaks_only_along_continuous_variables() {
        // Two parents (ks = 2) interleaved: parent 0 = [1, 3, 2, 5, 4], parent 1 = [5, 1, 2, 1, 4],
        // read in place as rows 2 and 3 of a 7-row table (the other rows are noise).
        let p0 = [1.0, 3.0, 2.0, 5.0, 4.0];
        let p1 = [5.0, 1.0, 2.0, 1.0, 4.0];
        let lda = 7;
        let mut table = vec![9.0; lda * 5];
        for i in 0..5 {
            table[2 + lda * i] = p0[i];
            table[3 + lda * i] = p1[i];
        }
        let score: Vec<f64> = (0..5).flat_map(|i| [p0[i], p1[i]]).collect();
        let both = Strided {
            data: &table,
            offset: 2,
            stride: lda,
        };
        let mut w = vec![0.0; 10];
        let pick = |w: &[f64], b: usize| (0..5).map(|i| w[b + 2 * i]).collect::<Vec<_>>();
        peak_weights(&both, 2, 5, VarKind::Continuous, 0.5, &mut w);
        assert_eq!(pick(&w, 0), [0.5, 3.0, 1.0, 5.0, 2.0]);
        assert_eq!(pick(&w, 1), [5.0, 0.5, 2.0, 0.5, 4.0]);
        peak_weights(&both, 2, 5, VarKind::Periodic, 0.5, &mut w);
        // Wrapping: p0[0] = 1 now has neighbour 4, p1[4] = 4 has neighbour 5.
        assert_eq!(pick(&w, 0), [0.5, 3.0, 1.0, 5.0, 2.0]);
        assert_eq!(pick(&w, 1), [5.0, 0.5, 2.0, 0.5, 2.0]);
        // One parent at a time (the ks = 1 path) weighs as its column of the pair.
        for kind in [VarKind::Continuous, VarKind::Periodic] {
            peak_weights(&both, 2, 5, kind, 0.5, &mut w);
            for b in 0..2 {
                let one = Strided {
                    data: &table,
                    offset: 2 + b,
                    stride: lda,
                };
                let mut w1 = vec![0.0; 5];
                peak_weights(&one, 1, 5, kind, 0.5, &mut w1);
                assert_eq!(w1, pick(&w, b), "{kind:?} parent {b}");
            }
        }
        peak_weights(&both, 2, 5, VarKind::Discrete, 0.5, &mut w);
        assert_eq!(w, score);
    }

    /// A full beam's selection (threshold from each parent's heaviest child, four parents
    /// at a time and the rest one by one) keeps exactly the heaviest children a full
    /// sort keeps, ties by child id.
    #[test]
    fn the_selection_threshold_keeps_the_heaviest_children() {
        let mut rng = Rng::new(21);
        for case in 0..400 {
            let (ks, n) = (1 + rng.below(11), 1 + rng.below(20));
            let mut beam = Beam {
                weight: (0..ks * n).map(|_| rng.below(7) as f64 * 0.5).collect(),
                ..Default::default()
            };
            beam.select(ks, n, ks);
            // At least ks candidates pass the threshold (each parent's heaviest child).
            let mut got: Vec<u32> = beam.cand[..ks].iter().map(|c| c.1).collect();
            got.sort_unstable();
            let mut all: Vec<(f64, u32)> = beam
                .weight
                .iter()
                .enumerate()
                .map(|(i, &w)| (w, i as u32))
                .collect();
            all.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
            let mut want: Vec<u32> = all[..ks].iter().map(|c| c.1).collect();
            want.sort_unstable();
            assert_eq!(got, want, "case {case}: ks {ks}, n {n}");
        }
    }

    /// The one-parent path (blocks of 8 and a tail) weighs every child as the general
    /// path does, for every length from 2 to 40 and with ties (plateaus).
    #[test]
    fn one_parent_weights_match_the_general_path_at_every_length() {
        let mut rng = Rng::new(9);
        for n in 2..=40 {
            let lda = 4;
            // Values on a coarse lattice, so that neighbours tie now and then.
            let table: Vec<f64> = (0..lda * n).map(|_| rng.below(5) as f64).collect();
            for kind in [VarKind::Continuous, VarKind::Periodic] {
                let both = Strided {
                    data: &table,
                    offset: 1,
                    stride: lda,
                };
                let mut w = vec![0.0; 2 * n];
                peak_weights(&both, 2, n, kind, 0.25, &mut w);
                for b in 0..2 {
                    let one = Strided {
                        data: &table,
                        offset: 1 + b,
                        stride: lda,
                    };
                    let mut w1 = vec![0.0; n];
                    peak_weights(&one, 1, n, kind, 0.25, &mut w1);
                    let col: Vec<f64> = (0..n).map(|i| w[b + 2 * i]).collect();
                    assert_eq!(w1, col, "n {n}, {kind:?}, parent {b}");
                }
            }
        }
    }
}
