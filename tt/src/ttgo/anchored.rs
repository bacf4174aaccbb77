//! Anchored dynamic programming: a move of TTGO that may change every variable at once.
//!
//! Coordinate refinement ([`super::refine`]) stops at points that no single change
//! improves; on a curved, narrow valley (rosen10) every such point is far from the optimum.
//! This move holds the rest of an incumbent point `x*` fixed only to *rank* prefixes:
//! site by site it extends every kept prefix by every value `i` of the next variable and,
//! for each `i`, keeps the `width` prefixes `p` with the best anchored value
//! `T(p, i, x*_{k+1..d})`. At the last site the anchored values are exact values of whole
//! points, and the best one is the result.
//!
//! Why this is exact on chain sums `f = sum_k h_k(x_k, x_{k+1})` (rosenbrock) with
//! `width = 1`: two prefixes ending in the same `i` have the same future, whatever suffix
//! anchors them, so ranking them by the anchored value ranks them by their partial sums:
//! this is Viterbi's recursion. On other functions it is a large-neighbourhood local move:
//! never worse than the incumbent, and at least as good as every single-coordinate change
//! of it (the prefix of `x*` with one changed value is a candidate of its group, and each
//! later group keeps something at least as good).
//!
//! Cost per pass: O(sum_k n_k (r_{k-1} r_k + m_k r_{k-1} + width r_{k-1} r_k)) with
//! `m_k <= width n_{k-1}` kept prefixes; no allocation once the buffers have grown.

use crate::tensor_train::{dot, Core};

/// Reusable buffers of [`Anchored::maximize`].
#[derive(Clone, Debug, Default)]
pub(crate) struct Anchored {
    /// `right[k]` = `G_k[x*_k] ... G_L[x*_L]` (length `r_{k-1}`), at `k * stride`.
    right: Vec<f64>,
    /// Kept prefixes' left vectors, row after row (`r_{k-1}` each), and the next site's.
    left: Vec<f64>,
    next_left: Vec<f64>,
    /// `G_k[:, i, :] right[k + 1]` for every node `i` (`n_k x r_{k-1}`).
    anchor: Vec<f64>,
    /// Per site, each kept prefix's (parent prefix, node).
    trail: Vec<Vec<(u32, u32)>>,
    /// Per node of the current site: the best `width` (anchored value, parent) pairs.
    best: Vec<(f64, u32)>,
    /// The candidate point of a repeated pass, kept apart until it proves better.
    next: Vec<usize>,
}

impl Anchored {
    /// Replaces `idx` (a point of `cores`, started from the row vector `v0` of length
    /// `r_0`; `r_L = 1`) by the best point the anchored recursion finds with `width`
    /// prefixes per node, repeated with the new point as anchor while it improves, at
    /// most `passes` times. Returns the value `v0 G_1[i_1] ... G_L[i_L]` there.
    pub fn maximize(
        &mut self,
        cores: &[Core],
        v0: &[f64],
        idx: &mut [usize],
        width: usize,
        passes: usize,
    ) -> f64 {
        let mut value = self.pass(cores, v0, idx, width.max(1));
        let mut next = std::mem::take(&mut self.next);
        for _ in 1..passes {
            next.clear();
            next.extend_from_slice(idx);
            let v = self.pass(cores, v0, &mut next, width.max(1));
            if v > value {
                value = v;
                idx.copy_from_slice(&next);
            } else {
                break;
            }
        }
        self.next = next;
        value
    }

    /// One pass anchored at `idx`; writes the best point found into `idx` when it beats
    /// `idx` itself (else leaves it) and returns the value of `idx` afterwards.
    fn pass(&mut self, cores: &[Core], v0: &[f64], idx: &mut [usize], width: usize) -> f64 {
        let len = cores.len();
        let stride = cores.iter().map(|c| c.r0.max(c.r1)).max().unwrap_or(1);
        self.right.resize((len + 1) * stride, 0.0);
        self.right[len * stride] = 1.0;
        for k in (0..len).rev() {
            let c = &cores[k];
            let (head, tail) = self.right.split_at_mut((k + 1) * stride);
            c.slice_times_col(idx[k], &tail[..c.r1], &mut head[k * stride..k * stride + c.r0]);
        }
        let anchored = dot(&v0[..cores[0].r0], &self.right[..cores[0].r0]);
        self.trail.resize(len, Vec::new());
        self.left.clear();
        self.left.extend_from_slice(&v0[..cores[0].r0]);
        let mut kept = 1usize;
        for (k, c) in cores.iter().enumerate() {
            let (r0, n, r1) = (c.r0, c.n, c.r1);
            let rc = &self.right[(k + 1) * stride..(k + 1) * stride + r1];
            self.anchor.resize(n * r0, 0.0);
            for i in 0..n {
                c.slice_times_col(i, rc, &mut self.anchor[i * r0..(i + 1) * r0]);
            }
            // The `width` best parents of each node, best first (ties: the earlier parent).
            self.best.clear();
            self.best.resize(n * width, (f64::NEG_INFINITY, u32::MAX));
            for s in 0..kept {
                let l = &self.left[s * r0..(s + 1) * r0];
                for i in 0..n {
                    let v = dot(l, &self.anchor[i * r0..(i + 1) * r0]);
                    let slot = &mut self.best[i * width..(i + 1) * width];
                    if v > slot[width - 1].0 {
                        let mut p = width - 1;
                        while p > 0 && v > slot[p - 1].0 {
                            slot[p] = slot[p - 1];
                            p -= 1;
                        }
                        slot[p] = (v, s as u32);
                    }
                }
            }
            let trail = &mut self.trail[k];
            trail.clear();
            self.next_left.clear();
            for i in 0..n {
                for &(v, s) in &self.best[i * width..(i + 1) * width] {
                    if s == u32::MAX || !v.is_finite() {
                        continue;
                    }
                    trail.push((s, i as u32));
                    let at = self.next_left.len();
                    self.next_left.resize(at + r1, 0.0);
                    let l = &self.left[s as usize * r0..(s as usize + 1) * r0];
                    c.row_times_slice(l, i, &mut self.next_left[at..at + r1]);
                }
            }
            kept = trail.len();
            std::mem::swap(&mut self.left, &mut self.next_left);
        }
        // The last site's left vectors are the values of whole points.
        let Some((top, &v)) =
            self.left[..kept]
                .iter()
                .enumerate()
                .fold(None, |b: Option<(usize, &f64)>, (s, v)| match b {
                    Some((_, bv)) if *bv >= *v => b,
                    _ => Some((s, v)),
                })
        else {
            return anchored;
        };
        if v <= anchored {
            return anchored;
        }
        let mut s = top;
        for k in (0..len).rev() {
            let (parent, node) = self.trail[k][s];
            idx[k] = node as usize;
            s = parent as usize;
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::tensor_train::TensorTrain;

    /// A random chain sum `f = sum_k w_k(x_k) + sum_{k>0} u_{k-1}(x_{k-1}) v_k(x_k)` as a
    /// TT of rank 3: the left interface after site `k` is `(1, u_k(x_k), partial sum)`.
    fn chain_tt(n: usize, d: usize, rng: &mut Rng) -> TensorTrain {
        let table = |rng: &mut Rng| (0..n).map(|_| rng.range(-1.0, 1.0)).collect::<Vec<f64>>();
        let u: Vec<Vec<f64>> = (0..d).map(|_| table(rng)).collect();
        let v: Vec<Vec<f64>> = (0..d).map(|_| table(rng)).collect();
        let w: Vec<Vec<f64>> = (0..d).map(|_| table(rng)).collect();
        // Core k maps (1, u_prev, s) to (1, u_k, s + u_prev v_k + w_k).
        let mut cores = Vec::new();
        for k in 0..d {
            let (r0, r1) = (if k == 0 { 1 } else { 3 }, if k + 1 == d { 1 } else { 3 });
            let core = Core::from_fn(r0, n, r1, |a, i, b| {
                let vk = if k == 0 { 0.0 } else { v[k][i] };
                // Row a of the interface: 0 -> 1, 1 -> u_prev, 2 -> s.
                let gain = |a: usize| match a {
                    0 => w[k][i],
                    1 => vk,
                    _ => 1.0,
                };
                if r1 == 1 {
                    return gain(a);
                }
                match (a, b) {
                    (0, 0) => 1.0,
                    (0, 1) => u[k][i],
                    (_, 2) => gain(a),
                    _ => 0.0,
                }
            });
            cores.push(core);
        }
        TensorTrain::new(cores).unwrap()
    }

    /// Width 1 finds the brute-force maximum of random chain sums from any anchor, and on
    /// random TTs it never loses to the anchor or to any single-coordinate change of it.
    #[test]
    fn exact_on_chain_sums_and_never_worse_elsewhere() {
        let mut rng = Rng::new(5);
        let mut a = Anchored::default();
        for case in 0..20 {
            let (n, d) = (2 + rng.below(5), 2 + rng.below(4));
            let tt = chain_tt(n, d, &mut rng);
            let top = tt.to_dense().into_iter().fold(f64::NEG_INFINITY, f64::max);
            let sizes = tt.sizes();
            let mut idx: Vec<usize> = (0..d).map(|k| rng.below(sizes[k])).collect();
            let got = a.maximize(tt.cores(), &[1.0], &mut idx, 1, 1);
            assert!(
                (got - top).abs() <= 1e-12 * top.abs().max(1.0),
                "case {case}: {got} vs {top}"
            );
            assert!((tt.eval(&idx).unwrap() - got).abs() <= 1e-12 * got.abs().max(1.0));
        }
        for case in 0..40 {
            let d = 2 + rng.below(4);
            let sizes: Vec<usize> = (0..d).map(|_| 2 + rng.below(5)).collect();
            let ranks: Vec<usize> = (0..d - 1).map(|_| 1 + rng.below(4)).collect();
            let tt = crate::tensor_train::tests::random_tt(&sizes, &ranks, 100 + case);
            let start: Vec<usize> = sizes.iter().map(|&n| rng.below(n)).collect();
            let before = tt.eval(&start).unwrap();
            let mut idx = start.clone();
            let got = a.maximize(tt.cores(), &[1.0], &mut idx, 1 + (case as usize % 3), 3);
            assert!((tt.eval(&idx).unwrap() - got).abs() <= 1e-12 * got.abs().max(1.0));
            assert!(got >= before, "case {case}: {got} < anchor {before}");
            for k in 0..d {
                for i in 0..sizes[k] {
                    let mut c = start.clone();
                    c[k] = i;
                    let v = tt.eval(&c).unwrap();
                    assert!(
                        v <= got + 1e-12 * v.abs().max(1.0),
                        "case {case}: x_{k} = {i} gives {v} > {got}"
                    );
                }
            }
        }
    }

    /// A start row `v0` (a conditioned TT's state prefix) gives what the TT with `v0`
    /// folded into its first core gives.
    #[test]
    fn a_start_row_is_the_first_core_folded() {
        let mut rng = Rng::new(8);
        let mut a = Anchored::default();
        for case in 0..30 {
            let (r0, d) = (1 + rng.below(4), 2 + rng.below(3));
            let sizes: Vec<usize> = (0..d).map(|_| 2 + rng.below(5)).collect();
            let cores: Vec<Core> = sizes
                .iter()
                .enumerate()
                .map(|(k, &n)| {
                    let (a0, a1) = (if k == 0 { r0 } else { 3 }, if k + 1 == d { 1 } else { 3 });
                    Core::from_fn(a0, n, a1, |_, _, _| rng.range(-1.0, 1.0))
                })
                .collect();
            let v0: Vec<f64> = (0..r0).map(|_| rng.range(-1.0, 1.0)).collect();
            let c0 = &cores[0];
            let folded = Core::from_fn(1, c0.n, c0.r1, |_, i, b| {
                (0..r0).map(|q| v0[q] * c0.at(q, i, b)).sum()
            });
            let mut flat = vec![folded];
            flat.extend(cores[1..].iter().cloned());
            let start: Vec<usize> = sizes.iter().map(|&n| rng.below(n)).collect();
            let (mut x, mut y) = (start.clone(), start.clone());
            let vx = a.maximize(&cores, &v0, &mut x, 2, 3);
            let vy = a.maximize(&flat, &[1.0], &mut y, 2, 3);
            assert!(
                (vx - vy).abs() <= 1e-12 * vy.abs().max(1.0),
                "case {case}: {vx} vs {vy}"
            );
            let tt = TensorTrain::new(flat).unwrap();
            assert!(
                (tt.eval(&x).unwrap() - vx).abs() <= 1e-12 * vx.abs().max(1.0),
                "case {case}"
            );
        }
    }
}
