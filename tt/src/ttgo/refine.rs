//! Cyclic coordinate refinement of a TTGO candidate on exact TT values.
//!
//! The beam ranks prefixes by a norm, a proxy; a point it returns can sit one coordinate
//! move away from a better one. Refinement tries every value of each variable in turn
//! with the others held fixed, using left and right partial contractions so that one
//! variable costs O(n_k r^2) instead of a full evaluation per candidate value.

use crate::tensor_train::{for_each_dot, Core};

/// `v0 G_1` of one start, strided: element `(i, b)` (node `i`, right index `b`) at
/// `data[offset + stride (i + n_1 b)]` (the beam keeps a batch's products column-major).
#[derive(Clone, Copy, Debug)]
pub(crate) struct FirstProduct<'a> {
    pub data: &'a [f64],
    pub offset: usize,
    pub stride: usize,
}

impl FirstProduct<'_> {
    /// Whether it holds `len = n_1 r_1` elements.
    fn holds(&self, len: usize) -> bool {
        len > 0 && self.stride > 0 && self.data.len() > self.offset + self.stride * (len - 1)
    }
}

/// Reusable buffers of the refinement.
#[derive(Clone, Debug, Default)]
pub(crate) struct Refine {
    /// Right partial contractions `G_k[i_k] ... G_L[i_L]`, one per site (+ the unit end).
    right: Vec<f64>,
    left: Vec<f64>,
    next_left: Vec<f64>,
    tmp: Vec<f64>,
    /// Sites whose candidates the last [`Self::maximize`] computed (each a scan of one
    /// core), for tests of the early stop.
    sites_scanned: usize,
}

impl Refine {
    /// Improves `idx` (indices of `cores`, starting from the row vector `v0`) to a point
    /// whose value `v0 G_1[i_1] ... G_L[i_L]` no single coordinate change increases, for at
    /// most `passes` sweeps. Returns the final value. O(passes sum_k n_k r_{k-1} r_k) at
    /// most; a pass that only confirms the previous one stops at that pass's last move.
    ///
    /// `first`, when given, is `v0 G_1` (`n_1 x r_1`, e.g. the beam's
    /// [`super::beam::Beam::first_product`]): the first site's left vector is always `v0`,
    /// so its candidates cost O(n_1 r_1) instead of O(n_1 r_0 r_1), the largest term when
    /// the first free core carries the state's full rank (policy queries).
    ///
    /// `windows[k] = w > 0` restricts site `k`'s candidates to the `2 w + 1` nodes
    /// nearest its current index (clamped inside `0..n_k`), so a site costs
    /// O((2 w + 1) r_{k-1} r_k); a missing or zero entry tries every node. The result is
    /// then a maximum over single moves inside the windows only.
    pub fn maximize(
        &mut self,
        cores: &[Core],
        v0: &[f64],
        idx: &mut [usize],
        passes: usize,
        first: Option<FirstProduct>,
        windows: &[usize],
    ) -> f64 {
        self.maximize_impl(cores, v0, idx, passes, first, windows, true)
    }

    /// [`Self::maximize`], with the early stop of confirming passes on or off (off: every
    /// pass scans every site, the reference the tests compare with).
    #[allow(clippy::too_many_arguments)]
    fn maximize_impl(
        &mut self,
        cores: &[Core],
        v0: &[f64],
        idx: &mut [usize],
        passes: usize,
        first: Option<FirstProduct>,
        windows: &[usize],
        early_stop: bool,
    ) -> f64 {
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
        // A pass stops where the previous one made its last move when it has moved
        // nothing before it: every later site saw, in the previous pass, the same left
        // and right vectors it would see now (no move came after it), so it would keep
        // its index again, and so would the site of that last move. The result is the
        // full passes' result, bit for bit; it saves most of the pass that only confirms.
        // With windows the site of the last move is scanned again: its window moved.
        let mut stop_at = len;
        self.sites_scanned = 0;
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
            // Where the next pass may stop: the site of this pass's last move, or the one
            // after it when that move also moved the site's window.
            let mut next_stop = None;
            for (k, c) in cores.iter().enumerate() {
                if k == stop_at && next_stop.is_none() {
                    break;
                }
                self.sites_scanned += 1;
                let rc = &self.right[(k + 1) * stride..(k + 1) * stride + c.r1];
                // All n candidate values at once, scanning the core once in storage order
                // (left index fastest): vals[i] = sum_b rc[b] (left . G[:, i, b]).
                // Candidates lo..lo + m: every node, or the window around the index.
                let (lo, m) = match windows.get(k) {
                    Some(&w) if w > 0 && 2 * w + 1 < c.n => {
                        let lo = idx[k].saturating_sub(w).min(c.n - (2 * w + 1));
                        (lo, 2 * w + 1)
                    }
                    _ => (0, c.n),
                };
                if self.tmp.len() < m {
                    self.tmp.resize(m, 0.0);
                }
                let vals = &mut self.tmp[..m];
                vals.fill(0.0);
                match first {
                    Some(p) if k == 0 && p.holds(c.n * c.r1) => {
                        for (b, &w) in rc.iter().enumerate() {
                            let at = p.offset + p.stride * (c.n * b + lo);
                            for (i, v) in vals.iter_mut().enumerate() {
                                *v += w * p.data[at + p.stride * i];
                            }
                        }
                    }
                    _ => {
                        let left = &self.left[..c.r0];
                        for (b, &w) in rc.iter().enumerate() {
                            let block = &c.data[c.r0 * (c.n * b + lo)..c.r0 * (c.n * b + lo + m)];
                            let col = |i: usize| &block[c.r0 * i..c.r0 * (i + 1)];
                            for_each_dot(left, m, col, |i, d| vals[i] += w * d);
                        }
                    }
                }
                // Move only on a strict gain over the current index, so passes terminate.
                let mut best = (idx[k], vals[idx[k] - lo]);
                for (i, &v) in vals.iter().enumerate() {
                    if v > best.1 {
                        best = (lo + i, v);
                    }
                }
                if best.0 != idx[k] {
                    idx[k] = best.0;
                    next_stop = Some(if m < c.n { k + 1 } else { k });
                }
                c.row_times_slice(&self.left[..c.r0], idx[k], &mut self.next_left[..c.r1]);
                std::mem::swap(&mut self.left, &mut self.next_left);
            }
            match next_stop {
                Some(k) if early_stop => stop_at = k,
                Some(_) => {}
                None => break,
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A random TT of `len` sites (left rank `r0` first, right rank 1 last) and a start.
    fn random_case(rng: &mut Rng) -> (Vec<Core>, Vec<f64>, Vec<usize>) {
        let len = 2 + rng.below(6);
        let mut ranks = vec![1 + rng.below(5)];
        for _ in 1..len {
            ranks.push(1 + rng.below(5));
        }
        ranks.push(1);
        let cores: Vec<Core> = (0..len)
            .map(|k| {
                let n = 2 + rng.below(7);
                Core::from_fn(ranks[k], n, ranks[k + 1], |_, _, _| rng.range(-1.0, 1.0))
            })
            .collect();
        let v0: Vec<f64> = (0..ranks[0]).map(|_| rng.range(-1.0, 1.0)).collect();
        let start = cores.iter().map(|c| rng.below(c.n)).collect();
        (cores, v0, start)
    }

    /// The early stop of confirming passes returns what full passes return, bit for bit
    /// (indices and value), for every pass limit; it scans fewer sites whenever a pass
    /// moved something (and not when the start already is a coordinatewise maximum).
    #[test]
    fn stopping_a_confirming_pass_early_changes_nothing() {
        let mut rng = Rng::new(5);
        let mut saved = 0;
        for case in 0..300 {
            let (cores, v0, start) = random_case(&mut rng);
            let len = cores.len();
            for passes in 1..=5 {
                let (mut a, mut b) = (start.clone(), start.clone());
                let mut full = Refine::default();
                let va = full.maximize_impl(&cores, &v0, &mut a, passes, None, &[], false);
                let mut early = Refine::default();
                let vb = early.maximize(&cores, &v0, &mut b, passes, None, &[]);
                assert_eq!(a, b, "case {case}, {passes} passes");
                assert_eq!(va.to_bits(), vb.to_bits(), "case {case}, {passes} passes");
                assert!(early.sites_scanned <= full.sites_scanned);
                if full.sites_scanned > len && full.sites_scanned < passes * len {
                    // Full passes ended on a pass that moved nothing after a pass that
                    // moved something: that confirming pass stops early.
                    assert!(early.sites_scanned < full.sites_scanned, "case {case}");
                    saved += full.sites_scanned - early.sites_scanned;
                }
                if full.sites_scanned == len {
                    assert_eq!(early.sites_scanned, len, "case {case}: nothing moved");
                }
            }
        }
        assert!(saved > 0, "no confirming pass was shortened");
    }

    /// With windows, the early stop still gives the full passes' result bit for bit, and
    /// when the passes end before their limit no node inside a site's window around the
    /// final index is better (brute force on the full product); windows leave the value
    /// no better than every node would.
    #[test]
    fn windowed_refinement_is_a_maximum_inside_its_windows() {
        let mut rng = Rng::new(17);
        for case in 0..300 {
            let (cores, v0, start) = random_case(&mut rng);
            let windows: Vec<usize> = cores.iter().map(|_| rng.below(3)).collect();
            let passes = 1 + rng.below(12);
            let (mut a, mut b) = (start.clone(), start.clone());
            let mut full = Refine::default();
            let va = full.maximize_impl(&cores, &v0, &mut a, passes, None, &windows, false);
            let mut early = Refine::default();
            let vb = early.maximize(&cores, &v0, &mut b, passes, None, &windows);
            assert_eq!(a, b, "case {case}");
            assert_eq!(va.to_bits(), vb.to_bits(), "case {case}");
            if full.sites_scanned < passes * cores.len() {
                let value = |idx: &[usize]| early.clone().value(&cores, &v0, idx);
                for (k, c) in cores.iter().enumerate() {
                    let w = windows[k];
                    let (lo, hi) = if w > 0 && 2 * w + 1 < c.n {
                        let lo = b[k].saturating_sub(w).min(c.n - (2 * w + 1));
                        (lo, lo + 2 * w)
                    } else {
                        (0, c.n - 1)
                    };
                    for i in lo..=hi {
                        let mut x = b.clone();
                        x[k] = i;
                        assert!(value(&x) <= vb + 1e-12, "case {case}: site {k} node {i}");
                    }
                }
            }
        }
    }

    /// The first site's candidates from a precomputed `v0 G_1` give the same refinement as
    /// contracting the core each pass, and the result is a coordinatewise maximum of the
    /// brute-force values.
    #[test]
    fn a_precomputed_first_product_changes_nothing() {
        let mut rng = Rng::new(11);
        for case in 0..20 {
            let (r0, r1, r2) = (1 + rng.below(5), 1 + rng.below(4), 1 + rng.below(3));
            let (n1, n2, n3) = (2 + rng.below(9), 2 + rng.below(6), 2 + rng.below(4));
            let mut core = |a, n, b| Core::from_fn(a, n, b, |_, _, _| rng.range(-1.0, 1.0));
            let cores = vec![core(r0, n1, r1), core(r1, n2, r2), core(r2, n3, 1)];
            let v0: Vec<f64> = (0..r0).map(|i| 0.3 + 0.1 * i as f64).collect();
            let mut first = vec![0.0; n1 * r1];
            let mut col = vec![0.0; r1];
            for i in 0..n1 {
                cores[0].row_times_slice(&v0, i, &mut col);
                for (b, &x) in col.iter().enumerate() {
                    first[i + n1 * b] = x;
                }
            }
            let start = vec![case % n1, 0, n3 - 1];
            let (mut a, mut b) = (start.clone(), start.clone());
            let mut r = Refine::default();
            let va = r.maximize(&cores, &v0, &mut a, 5, None, &[]);
            let first = FirstProduct {
                data: &first,
                offset: 0,
                stride: 1,
            };
            let vb = r.maximize(&cores, &v0, &mut b, 5, Some(first), &[]);
            assert_eq!(a, b, "case {case}");
            assert!(
                (va - vb).abs() <= 1e-12 * va.abs().max(1.0),
                "case {case}: {va} vs {vb}"
            );
            // No single coordinate change improves it (brute force on the full product).
            let value = |idx: &[usize]| r.clone().value(&cores, &v0, idx);
            for k in 0..3 {
                for i in 0..cores[k].n {
                    let mut c = b.clone();
                    c[k] = i;
                    assert!(
                        value(&c) <= vb + 1e-12,
                        "case {case}: coordinate {k} = {i} is better"
                    );
                }
            }
        }
    }
}
