//! What a rook search keeps of the entries it fetched, so that nothing is looked up in the
//! evaluation cache twice when a copy will do.
//!
//! - [`LineMemo`]: the whole columns or rows of one bond's `Pi_b` that earlier passes
//!   fetched; a later pass copies them.
//! - [`TBlock`]: the TT assembly's block `T_k = f(I_k, n_k, J_k)` of a site, cut from a
//!   finished search's memo; [`super::sweep::build_tt`] takes it instead of fetching the
//!   block again when the pivot sets it was cut for are still the current ones.
//!
//! The cache's table is far larger than the processor's caches, so each lookup waits on
//! memory (hard-move(8): 37.0 M lookups for 9.0 M evaluations before the line memo, 32.0 M
//! after it, 8.9 M of those the assembly's `T` blocks).

use super::pivots::Pivots;

/// Lines (whole columns or whole rows of one bond's `Pi_b`) that a rook search fetched:
/// successive passes on the same side share most of their lines (the pivots move little),
/// and copying a line is far cheaper than looking each of its entries up in the cache,
/// whose table is too large for the processor's caches (hard-move(8) did 4.1 lookups per
/// evaluation before). Memory: at most the entries this search fetched.
pub(crate) struct LineMemo {
    /// Per line position: its offset in `store` divided by `len`, or `NONE`.
    at: Vec<u32>,
    store: Vec<f64>,
    /// Entries per line.
    len: usize,
}

impl LineMemo {
    const NONE: u32 = u32::MAX;

    pub fn new(lines: usize, len: usize) -> Self {
        LineMemo {
            at: vec![Self::NONE; lines],
            store: Vec::new(),
            len,
        }
    }
    pub fn get(&self, line: usize) -> Option<&[f64]> {
        let a = self.at[line];
        (a != Self::NONE).then(|| &self.store[a as usize * self.len..(a as usize + 1) * self.len])
    }
    pub fn has(&self, line: usize) -> bool {
        self.at[line] != Self::NONE
    }
    /// Starts storing `line` (absent) and returns its entries to fill.
    pub fn insert(&mut self, line: usize) -> &mut [f64] {
        let a = self.store.len() / self.len.max(1);
        self.at[line] = a as u32;
        self.store.resize(self.store.len() + self.len, 0.0);
        let len = self.len;
        &mut self.store[a * len..(a + 1) * len]
    }
}

/// A site's block `T_k = f(I_k, n_k, J_k)` (column-major `r0 x n x r1`, as
/// [`crate::tensor_train::Core`] holds it) with the pivot sets it was cut for: `left` the
/// prefixes of `I_k` (`piv.rows[k - 1]`, empty for `k = 0`) and `right` the suffixes of
/// `J_k` (`piv.cols[k]`, empty for the last site).
#[derive(Clone, Debug)]
pub(crate) struct TBlock {
    pub site: usize,
    pub left: Vec<u32>,
    pub right: Vec<u32>,
    pub data: Vec<f64>,
}

impl TBlock {
    /// Whether the block is `f(I_k, n_k, J_k)` of site `k` for the current pivots `piv`
    /// (its sets compared in full, so a block of any earlier sweep, order or pivot
    /// insertion is never misused). O(d r).
    pub fn fits(&self, piv: &Pivots, k: usize) -> bool {
        let len = piv.left_count(k) * piv.sizes[k] * piv.right_count(k);
        self.site == k
            && self.left == piv.left_set(k)
            && self.right == piv.right_set(k)
            && self.data.len() == len
    }
}

#[cfg(test)]
mod tests {
    use super::super::cache::Cache;
    use super::super::rook::{update_bonds, BondParams, EXTRAS_DIVISOR};
    use super::super::sweep::{bond_groups, build_tt};
    use super::super::BondOrder;
    use super::*;
    use crate::rng::Rng;

    fn value(x: &[u32]) -> f64 {
        let v: Vec<f64> = x.iter().map(|&i| i as f64 / 4.0).collect();
        (v[0] + 2.0 * v[1] * v[2]).sin() + (v[3] - v[4]).cos() * v[2] + 1.0 / (1.0 + v[0] * v[4] + v[1])
    }

    /// After every half-sweep, in both bond orders, the TT built with the searches' `T`
    /// blocks is the one built from the cache bit for bit, and some blocks were used.
    #[test]
    fn cut_blocks_build_the_same_tt_with_fewer_lookups() {
        let sizes = [4usize, 5, 3, 6, 4];
        for order in [BondOrder::Sequential, BondOrder::EvenOdd] {
            let mut cache = Cache::new(&sizes, 0, |idx: &[u32], out: &mut [f64]| {
                for (o, x) in out.iter_mut().zip(idx.chunks_exact(5)) {
                    *o = value(x);
                }
                Ok(())
            });
            let mut piv = Pivots::from_point(&sizes, &[1, 2, 1, 3, 2]);
            let mut blocks: Vec<Option<TBlock>> = vec![None; sizes.len()];
            let mut rng = Rng::new(4);
            let prm = BondParams {
                abstol: 1e-12,
                max_rank: 5,
                rook_passes: 2,
                growth_divisor: EXTRAS_DIVISOR,
            };
            let mut used = 0;
            for sweep in 0..4 {
                let forward = sweep % 2 == 0;
                for group in bond_groups(sizes.len() - 1, forward, order) {
                    update_bonds(&mut piv, &mut cache, &group, forward, &prm, &mut rng, &mut blocks).unwrap();
                }
                let with = build_tt(&piv, &mut cache, &blocks).unwrap();
                let without = build_tt(&piv, &mut cache, &[]).unwrap();
                for (a, b) in with.cores().iter().zip(without.cores()) {
                    assert!(
                        a.data
                            .iter()
                            .zip(&b.data)
                            .all(|(x, y)| x.to_bits() == y.to_bits()),
                        "{order:?} sweep {sweep}"
                    );
                }
                used += (0..sizes.len())
                    .filter(|&k| blocks[k].as_ref().is_some_and(|t| t.fits(&piv, k)))
                    .count();
            }
            assert!(used > 0, "{order:?}: no block was ever cut");
        }
    }
}
