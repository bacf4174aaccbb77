//! Cyclic coordinate refinement of a TTGO candidate on exact TT values.
//!
//! The beam ranks prefixes by a norm, a proxy; a point it returns can sit one coordinate
//! move away from a better one. Refinement tries every value of each variable in turn
//! with the others held fixed, using left and right partial contractions so that one
//! variable costs O(n_k r^2) instead of a full evaluation per candidate value.

use crate::tensor_train::{dot, Core};

/// Reusable buffers of the refinement.
#[derive(Clone, Debug, Default)]
pub(crate) struct Refine {
    /// Right partial contractions `G_k[i_k] ... G_L[i_L]`, one per site (+ the unit end).
    right: Vec<f64>,
    left: Vec<f64>,
    next_left: Vec<f64>,
    tmp: Vec<f64>,
}

impl Refine {
    /// Improves `idx` (indices of `cores`, starting from the row vector `v0`) to a point
    /// whose value `v0 G_1[i_1] ... G_L[i_L]` no single coordinate change increases, for at
    /// most `passes` sweeps. Returns the final value. O(passes sum_k n_k r_{k-1} r_k).
    pub fn maximize(&mut self, cores: &[Core], v0: &[f64], idx: &mut [usize], passes: usize) -> f64 {
        let len = cores.len();
        let rmax = cores.iter().map(|c| c.r0.max(c.r1)).max().unwrap_or(1);
        let stride = rmax;
        let need = (len + 1) * stride;
        if self.right.len() < need {
            self.right.resize(need, 0.0);
        }
        for v in [&mut self.left, &mut self.next_left, &mut self.tmp] {
            if v.len() < rmax {
                v.resize(rmax, 0.0);
            }
        }
        for _ in 0..passes {
            // right[k] = G_k[i_k] ... G_L[i_L] (length r_{k-1}); right[len] = 1.
            self.right[len * stride] = 1.0;
            for k in (0..len).rev() {
                let c = &cores[k];
                let (head, tail) = self.right.split_at_mut((k + 1) * stride);
                c.slice_times_col(idx[k], &tail[..c.r1], &mut head[k * stride..k * stride + c.r0]);
            }
            let r0 = cores[0].r0;
            self.left[..r0].copy_from_slice(&v0[..r0]);
            let mut changed = false;
            for (k, c) in cores.iter().enumerate() {
                let rc = &self.right[(k + 1) * stride..(k + 1) * stride + c.r1];
                // All n candidate values at once, scanning the core once in storage order
                // (left index fastest): vals[i] = sum_b rc[b] (left . G[:, i, b]).
                if self.tmp.len() < c.n {
                    self.tmp.resize(c.n, 0.0);
                }
                let vals = &mut self.tmp[..c.n];
                vals.fill(0.0);
                let left = &self.left[..c.r0];
                for (b, &w) in rc.iter().enumerate() {
                    let block = &c.data[c.r0 * c.n * b..c.r0 * c.n * (b + 1)];
                    for (v, col) in vals.iter_mut().zip(block.chunks_exact(c.r0)) {
                        *v += w * dot(left, col);
                    }
                }
                // Move only on a strict gain over the current index, so passes terminate.
                let mut best = (idx[k], vals[idx[k]]);
                for (i, &v) in vals.iter().enumerate() {
                    if v > best.1 {
                        best = (i, v);
                    }
                }
                if best.0 != idx[k] {
                    idx[k] = best.0;
                    changed = true;
                }
                c.row_times_slice(&self.left[..c.r0], idx[k], &mut self.next_left[..c.r1]);
                std::mem::swap(&mut self.left, &mut self.next_left);
            }
            if !changed {
                break;
            }
        }
        self.value(cores, v0, idx)
    }

    fn value(&mut self, cores: &[Core], v0: &[f64], idx: &[usize]) -> f64 {
        let r0 = cores[0].r0;
        self.left[..r0].copy_from_slice(&v0[..r0]);
        for (c, &i) in cores.iter().zip(idx) {
            c.row_times_slice(&self.left[..c.r0], i, &mut self.next_left[..c.r1]);
            std::mem::swap(&mut self.left, &mut self.next_left);
        }
        self.left[0]
    }
}
