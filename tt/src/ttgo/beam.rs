//! The deterministic beam of TTGO (paper Algorithm 4, one sweep) over a right-orthogonal
//! run of cores.
//!
//! With cores `k+1..d` right-orthogonal, the squared norm of a partial contraction
//! `phi = v0 G_m[i_m] ... G_k[i_k]` equals the sum of squares of the tensor over every
//! completion of the prefix, so ranking prefixes by `|phi|^2` keeps the heavy ones. The
//! last site has right rank 1: its candidates are exact (signed) tensor values, so every
//! candidate of the final beam is scored exactly instead of by norm.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use super::VarKind;
use crate::tensor_train::Core;

/// Buffers of one beam search, reused across calls so that repeated searches (one per
/// state in the batched policy) allocate nothing once they have grown.
#[derive(Clone, Debug, Default)]
pub(crate) struct Beam {
    /// Beam row vectors as a `ks x r` column-major matrix (one row per beam item).
    phi: Vec<f64>,
    next_phi: Vec<f64>,
    /// `ks x (n r1)` product of the beam with the right unfolding of the current core.
    prod: Vec<f64>,
    /// Squared norms of every child, `ks x n` column-major.
    score: Vec<f64>,
    /// Peak-weighted scores, same layout.
    weight: Vec<f64>,
    /// Heaviest child of each parent (selection threshold).
    parent_max: Vec<f64>,
    /// (weighted score, child id `b + ks * i`) of the candidates.
    cand: Vec<(f64, u32)>,
    /// Per site and beam slot: the parent slot and the chosen index (backtracking).
    parent: Vec<u32>,
    choice: Vec<u32>,
    /// `v0 G_1` of the last run (`n_1 x r_1`, column-major: `[i + n_1 b]`), kept for the
    /// refinement's first site, whose left vector is always `v0`.
    first: Vec<f64>,
}

/// Best and worst exact values among the final candidates of one search.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BeamOutcome {
    pub best: f64,
    pub worst: f64,
}

impl Beam {
    /// Runs the beam over `cores` (the first may have any left rank `r0 = v0.len()`; its
    /// successors must be right-orthogonal; the last has `r1 = 1`) starting from the row
    /// vector `v0`. Writes the best (largest signed value) completion to `best` and, when
    /// given, the worst to `worst` (both of length `cores.len()`).
    ///
    /// At every site but the last, `K_s = min(beam, candidates)` children survive, ranked
    /// by `q * |phi|^2` where `q = eps` for a child that is not a local peak of its
    /// parent's scores along a continuous variable (paper Algorithm 4, line 8) and 1
    /// otherwise. Cost O(K sum_k n_k r_{k-1} r_k) flops plus O(K n_k) for the selection.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        cores: &[Core],
        kinds: &[VarKind],
        v0: &[f64],
        beam: usize,
        eps: f64,
        best: &mut [usize],
        worst: Option<&mut [usize]>,
    ) -> BeamOutcome {
        let len = cores.len();
        let beam = beam.max(1);
        let grow = |v: &mut Vec<f64>, n: usize| {
            if v.len() < n {
                v.resize(n, 0.0);
            }
        };
        if self.parent.len() < len * beam {
            self.parent.resize(len * beam, 0);
            self.choice.resize(len * beam, 0);
        }
        let r0 = cores[0].r0;
        grow(&mut self.phi, r0);
        self.phi[..r0].copy_from_slice(&v0[..r0]);
        let mut ks = 1usize;
        let mut out = BeamOutcome {
            best: f64::NEG_INFINITY,
            worst: f64::INFINITY,
        };
        let (mut best_child, mut worst_child) = (0usize, 0usize);
        for (s, c) in cores.iter().enumerate() {
            let (r0, n, r1) = (c.r0, c.n, c.r1);
            grow(&mut self.prod, ks * n * r1);
            {
                let lhs = MatRef::from_column_major_slice(&self.phi[..ks * r0], ks, r0);
                let rhs = MatRef::from_column_major_slice(&c.data, r0, n * r1);
                let dst = MatMut::from_column_major_slice_mut(&mut self.prod[..ks * n * r1], ks, n * r1);
                matmul(dst, Accum::Replace, lhs, rhs, 1.0, Par::Seq);
            }
            if s == 0 {
                self.first.clear();
                self.first.extend_from_slice(&self.prod[..n * r1]);
            }
            if s + 1 == len {
                // Exact values: prod[b + ks * i] (r1 = 1). Ties keep the first child.
                for (child, &v) in self.prod[..ks * n].iter().enumerate() {
                    if v > out.best {
                        out.best = v;
                        best_child = child;
                    }
                    if v < out.worst {
                        out.worst = v;
                        worst_child = child;
                    }
                }
                break;
            }
            // Squared norms of the children.
            grow(&mut self.score, ks * n);
            let score = &mut self.score[..ks * n];
            score.fill(0.0);
            for col in 0..r1 {
                let block = &self.prod[ks * n * col..ks * n * (col + 1)];
                for (sc, &p) in score.iter_mut().zip(block) {
                    *sc += p * p;
                }
            }
            grow(&mut self.weight, ks * n);
            peak_weights(score, ks, n, kinds[s], eps, &mut self.weight[..ks * n]);
            let keep = beam.min(ks * n);
            // When the beam is full (keep == ks), each of the ks parents has a child at
            // least as heavy as t = min over parents of its heaviest child, so the kept set
            // lies in {w >= t}: filtering first shrinks the selection without changing it.
            let weight = &self.weight[..ks * n];
            let t = if keep == ks {
                let pm = &mut self.parent_max;
                pm.clear();
                pm.extend_from_slice(&weight[..ks]);
                for col in weight.chunks_exact(ks).skip(1) {
                    for (m, &w) in pm.iter_mut().zip(col) {
                        *m = m.max(w);
                    }
                }
                pm.iter().copied().fold(f64::INFINITY, f64::min)
            } else {
                f64::NEG_INFINITY
            };
            self.cand.clear();
            self.cand.extend(
                weight
                    .iter()
                    .enumerate()
                    .filter(|(_, &w)| w >= t)
                    .map(|(child, &w)| (w, child as u32)),
            );
            // Descending weight, ties by child id: a total order, so the kept set is
            // deterministic.
            let order = |x: &(f64, u32), y: &(f64, u32)| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1));
            if keep < self.cand.len() {
                self.cand.select_nth_unstable_by(keep - 1, order);
            }
            grow(&mut self.next_phi, keep * r1);
            for (j, &(_, child)) in self.cand[..keep].iter().enumerate() {
                let child = child as usize;
                let (b, i) = (child % ks, child / ks);
                self.parent[s * beam + j] = b as u32;
                self.choice[s * beam + j] = i as u32;
                for col in 0..r1 {
                    self.next_phi[j + keep * col] = self.prod[child + ks * n * col];
                }
            }
            std::mem::swap(&mut self.phi, &mut self.next_phi);
            ks = keep;
        }
        self.backtrack(len, ks, beam, best_child, best);
        if let Some(w) = worst {
            self.backtrack(len, ks, beam, worst_child, w);
        }
        out
    }

    /// `v0 G_1` of the last [`Self::run`] (`n_1 x r_1`, `[i + n_1 b]`). O(1).
    pub fn first_product(&self) -> &[f64] {
        &self.first
    }

    /// Writes the indices of final child `child` (of a beam of `ks` items) into `idx`.
    fn backtrack(&self, len: usize, ks: usize, beam: usize, child: usize, idx: &mut [usize]) {
        idx[len - 1] = child / ks;
        let mut slot = child % ks;
        for s in (0..len - 1).rev() {
            idx[s] = self.choice[s * beam + slot] as usize;
            slot = self.parent[s * beam + slot] as usize;
        }
    }
}

/// Weights `q * score` of every child (`ks x n` column-major, child `b + ks i`): `q = 1`
/// for a (weak) local maximum of its parent's scores along the variable, or for a discrete
/// variable, else `q = eps`. Plateaus count as peaks, so a flat profile is not penalised
/// as a whole; periodic variables wrap, interval ends have one neighbour. Written as
/// passes over whole columns (all parents at once) so that it vectorises.
fn peak_weights(score: &[f64], ks: usize, n: usize, kind: VarKind, eps: f64, out: &mut [f64]) {
    out.copy_from_slice(score);
    if kind == VarKind::Discrete || n == 1 {
        return;
    }
    let col = |i: usize| &score[ks * i..ks * (i + 1)];
    for i in 0..n {
        let (prev, next) = match kind {
            VarKind::Periodic => ((i + n - 1) % n, (i + 1) % n),
            // At an end the missing neighbour is the point itself (never higher).
            _ => (i.saturating_sub(1), (i + 1).min(n - 1)),
        };
        let (c, p, q) = (col(i), col(prev), col(next));
        for (((o, &v), &a), &b) in out[ks * i..ks * (i + 1)].iter_mut().zip(c).zip(p).zip(q) {
            if v < a || v < b {
                *o = eps * v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_weights_penalise_non_peaks_only_along_continuous_variables() {
        // Two parents (ks = 2) interleaved: parent 0 = [1, 3, 2, 5, 4], parent 1 = [5, 1, 2, 1, 4].
        let p0 = [1.0, 3.0, 2.0, 5.0, 4.0];
        let p1 = [5.0, 1.0, 2.0, 1.0, 4.0];
        let score: Vec<f64> = (0..5).flat_map(|i| [p0[i], p1[i]]).collect();
        let mut w = vec![0.0; 10];
        let pick = |w: &[f64], b: usize| (0..5).map(|i| w[b + 2 * i]).collect::<Vec<_>>();
        peak_weights(&score, 2, 5, VarKind::Continuous, 0.5, &mut w);
        assert_eq!(pick(&w, 0), [0.5, 3.0, 1.0, 5.0, 2.0]);
        assert_eq!(pick(&w, 1), [5.0, 0.5, 2.0, 0.5, 4.0]);
        peak_weights(&score, 2, 5, VarKind::Periodic, 0.5, &mut w);
        // Wrapping: p0[0] = 1 now has neighbour 4, p1[4] = 4 has neighbour 5.
        assert_eq!(pick(&w, 0), [0.5, 3.0, 1.0, 5.0, 2.0]);
        assert_eq!(pick(&w, 1), [5.0, 0.5, 2.0, 0.5, 2.0]);
        peak_weights(&score, 2, 5, VarKind::Discrete, 0.5, &mut w);
        assert_eq!(w, score);
    }
}
