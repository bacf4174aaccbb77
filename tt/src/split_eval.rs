//! Evaluation of a TT function through two node tables: split at one bond `k`, each half
//! contracted at every combination of its nodes once.
//!
//! `f(x) = sum_{a, b} w_a w_b L[a] . R[b]` where `a` runs over the stencil nodes of the
//! first `k` variables, `b` over those of the others, `L[a] = G_1[a_1] ... G_k[a_k]` and
//! `R[b] = G_{k+1}[b_{k+1}] ... G_d[b_d]` (each a vector of the bond rank `r_k`). With the
//! tables stored, a point costs `(s^k + s^(d-k) + 1) r_k` multiply-adds (stencil size
//! `s`: 2 linear, 4 cubic, 1 discrete) against `sum_j s r_{j-1} r_j` for the row-vector
//! contraction of [`TtFunction::prefix_into`]. Cart-pole's V (4 variables of 100 nodes,
//! ranks 10/35/40): 315 against about 7,200, read from two tables of 10^4 rows of 35.
//!
//! The tables exist only where they are small: a split is taken when both hold at most
//! `max_entries` numbers ([`SplitEval::new`]), the one with the fewest in all. The sums
//! run in another order than the row-vector contraction's, so the values agree to
//! rounding, not bit for bit; a caller that wants the same bits whatever it evaluates on
//! must make the choice from the function alone (as `worker`'s kernels do).

use crate::function::TtFunction;
use crate::grid::Stencil;
use crate::tensor_train::{dot, Core};

/// A TT function with the node tables of one split (see the module doc).
#[derive(Clone, Debug)]
pub struct SplitEval {
    function: TtFunction,
    /// Variables `0..split` are on the left.
    split: usize,
    /// The bond rank `r_split` (1 at either end).
    rank: usize,
    /// `L` row-major: row `sum_j a_j left_strides[j]`, `rank` numbers each.
    left: Vec<f64>,
    left_strides: Vec<usize>,
    /// `R` likewise over variables `split..d`.
    right: Vec<f64>,
    right_strides: Vec<usize>,
}

/// Reusable buffers of [`SplitEval::eval_with`].
#[derive(Clone, Debug, Default)]
pub struct SplitScratch {
    stencils: Vec<Stencil>,
    l: Vec<f64>,
    r: Vec<f64>,
}

impl SplitEval {
    /// The tables of `f` at the split with the fewest entries among those where both
    /// tables hold at most `max_entries` numbers; `None` when there is none. Cost of the
    /// build: O(sum over the tables' partial rows of `r_{j-1} r_j`), at most about
    /// `2 max_entries r`; memory `8 (|L| + |R|)` bytes.
    pub fn new(f: &TtFunction, max_entries: usize) -> Option<Self> {
        let cores = f.tt.cores();
        let d = cores.len();
        let mut best: Option<(usize, usize)> = None;
        for k in 0..=d {
            let rank = if k == 0 { 1 } else { cores[k - 1].r1 };
            let rows = |range: std::ops::Range<usize>| {
                cores[range].iter().try_fold(rank, |acc, c| acc.checked_mul(c.n))
            };
            let (Some(l), Some(r)) = (rows(0..k), rows(k..d)) else {
                continue;
            };
            if l <= max_entries && r <= max_entries && best.is_none_or(|(_, t)| l + r < t) {
                best = Some((k, l + r));
            }
        }
        best.map(|(split, _)| SplitEval::at_split(f, split))
    }

    /// The tables of `f` split after its first `split <= d` variables.
    fn at_split(f: &TtFunction, split: usize) -> Self {
        let cores = f.tt.cores();
        let rank = if split == 0 { 1 } else { cores[split - 1].r1 };
        let (left, left_strides) = left_table(&cores[..split]);
        let (right, right_strides) = right_table(&cores[split..]);
        SplitEval {
            function: f.clone(),
            split,
            rank,
            left,
            left_strides,
            right,
            right_strides,
        }
    }

    /// The function the tables are of.
    pub fn function(&self) -> &TtFunction {
        &self.function
    }

    /// The split bond and the numbers both tables hold.
    pub fn split(&self) -> (usize, usize) {
        (self.split, self.left.len() + self.right.len())
    }

    /// True when `f` is, bit for bit, the function these tables were built from (cores
    /// compared by bits, grids and interpolation by value). O(parameters of `f`).
    pub fn is_for(&self, f: &TtFunction) -> bool {
        let (a, b) = (self.function.tt.cores(), f.tt.cores());
        self.function.grids == f.grids
            && self.function.interp == f.interp
            && a.len() == b.len()
            && a.iter().zip(b).all(|(x, y)| {
                (x.r0, x.n, x.r1) == (y.r0, y.n, y.r1)
                    && x.data
                        .iter()
                        .zip(&y.data)
                        .all(|(p, q)| p.to_bits() == q.to_bits())
            })
    }

    /// `f(x)` with caller-owned buffers (`x.len()` must equal `d`); nothing allocated
    /// once they have grown. O((s^k + s^(d-k) + 1) r) plus the stencils.
    pub fn eval_with(&self, x: &[f64], s: &mut SplitScratch) -> f64 {
        let f = &self.function;
        s.stencils.clear();
        s.stencils.extend(
            x.iter()
                .enumerate()
                .map(|(j, &xj)| f.grids[j].stencil(xj, f.interp[j])),
        );
        s.l.clear();
        s.l.resize(self.rank, 0.0);
        s.r.clear();
        s.r.resize(self.rank, 0.0);
        let (ls, rs) = s.stencils.split_at(self.split);
        gather(&self.left, &self.left_strides, ls, self.rank, 0, 1.0, &mut s.l);
        gather(&self.right, &self.right_strides, rs, self.rank, 0, 1.0, &mut s.r);
        dot(&s.l, &s.r)
    }
}

/// `out += w * sum over the stencils' node combinations of their weight times the row
/// of `table` at `base` plus their offsets` (depth-first over the variables); halves
/// of three or more variables recurse through [`gather_deep`].
#[inline(always)]
fn gather(
    table: &[f64],
    strides: &[usize],
    st: &[Stencil],
    rank: usize,
    base: usize,
    w: f64,
    out: &mut [f64],
) {
    match st.split_first() {
        None => axpy_row(table, rank, base, w, out),
        // One and two variables written out (the same products in the same order as the
        // recursion): the common halves, where the recursion's calls cost as much as the
        // rows (pivoting's V, 2 + 2 variables of rank 12).
        Some((first, [])) => {
            for (i, wi) in first.pairs() {
                if wi != 0.0 {
                    axpy_row(table, rank, base + i * strides[0], w * wi, out);
                }
            }
        }
        Some((first, [second])) => {
            for (i, wi) in first.pairs() {
                if wi == 0.0 {
                    continue;
                }
                let (wi, bi) = (w * wi, base + i * strides[0]);
                for (j, wj) in second.pairs() {
                    if wj != 0.0 {
                        axpy_row(table, rank, bi + j * strides[1], wi * wj, out);
                    }
                }
            }
        }
        Some(_) => gather_deep(table, strides, st, rank, base, w, out),
    }
}

/// [`gather`]'s recursion over the first variable, for halves of three or more.
fn gather_deep(
    table: &[f64],
    strides: &[usize],
    st: &[Stencil],
    rank: usize,
    base: usize,
    w: f64,
    out: &mut [f64],
) {
    let (first, rest) = st.split_first().expect("gather_deep: at least one variable");
    for (i, wi) in first.pairs() {
        if wi != 0.0 {
            gather(
                table,
                &strides[1..],
                rest,
                rank,
                base + i * strides[0],
                w * wi,
                out,
            );
        }
    }
}

/// `out += w * table[row]` for the row of `rank` numbers at `row`. O(rank).
#[inline(always)]
fn axpy_row(table: &[f64], rank: usize, row: usize, w: f64, out: &mut [f64]) {
    let row = &table[row * rank..(row + 1) * rank];
    for (o, &t) in out.iter_mut().zip(row) {
        *o += w * t;
    }
}

/// `L` of `cores` (the first variables): rows `G_1[a_1] ... G_k[a_k]`, the first
/// variable slowest; and each variable's row stride.
fn left_table(cores: &[Core]) -> (Vec<f64>, Vec<usize>) {
    let mut rows = vec![1.0];
    let (mut count, mut width) = (1usize, 1usize);
    for c in cores {
        let mut next = vec![0.0; count * c.n * c.r1];
        for row in 0..count {
            let v = &rows[row * width..(row + 1) * width];
            for i in 0..c.n {
                let o = (row * c.n + i) * c.r1;
                c.row_times_slice(v, i, &mut next[o..o + c.r1]);
            }
        }
        (rows, count, width) = (next, count * c.n, c.r1);
    }
    let mut strides = vec![1; cores.len()];
    for j in (0..cores.len().saturating_sub(1)).rev() {
        strides[j] = strides[j + 1] * cores[j + 1].n;
    }
    (rows, strides)
}

/// `R` of `cores` (the last variables): rows `G_{k+1}[b_{k+1}] ... G_d[b_d]` as columns,
/// the first of these variables slowest; and each variable's row stride.
fn right_table(cores: &[Core]) -> (Vec<f64>, Vec<usize>) {
    let mut rows = vec![1.0];
    let (mut count, mut width) = (1usize, 1usize);
    let mut strides = vec![1; cores.len()];
    for (j, c) in cores.iter().enumerate().rev() {
        strides[j] = count;
        let mut next = vec![0.0; c.n * count * c.r0];
        for i in 0..c.n {
            for row in 0..count {
                let v = &rows[row * width..(row + 1) * width];
                let o = (i * count + row) * c.r0;
                c.slice_times_col(i, v, &mut next[o..o + c.r0]);
            }
        }
        (rows, count, width) = (next, count * c.n, c.r0);
    }
    (rows, strides)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{Grid, Interp};
    use crate::rng::Rng;
    use crate::tensor_train::tests::random_tt;

    /// Four variables (uniform, periodic, discrete, uniform) with their node counts.
    fn mixed_grids() -> ([usize; 4], Vec<Grid>) {
        let grids = vec![
            Grid::uniform(-1.0, 2.0, 5).unwrap(),
            Grid::periodic(-3.0, 3.0, 7).unwrap(),
            Grid::discrete(vec![0.0, 1.0, 2.5, 4.0]).unwrap(),
            Grid::uniform(0.0, 1.0, 6).unwrap(),
        ];
        ([5, 7, 4, 6], grids)
    }

    /// Every split of functions with uniform, periodic and discrete variables, linear and
    /// cubic, agrees with the row-vector evaluation to rounding, inside and outside the
    /// grids; the split chosen is the smallest under the bound.
    #[test]
    fn split_tables_match_the_row_vector_contraction() {
        let (sizes, grids) = mixed_grids();
        let mut rng = Rng::new(3);
        for interp in [Interp::Linear, Interp::Cubic] {
            let f =
                TtFunction::with_interp(random_tt(&sizes, &[3, 5, 2], 11), grids.clone(), interp).unwrap();
            // Splits 0..=4 hold 1 + 840, 15 + 504, 175 + 120, 280 + 12, 840 + 1 numbers.
            assert!(SplitEval::new(&f, 174).is_none());
            assert_eq!(SplitEval::new(&f, 200).unwrap().split(), (2, 295));
            assert_eq!(SplitEval::new(&f, 10_000).unwrap().split(), (3, 292));
            for k in 0..=4 {
                let t = SplitEval::at_split(&f, k);
                assert!(t.is_for(&f));
                let mut s = SplitScratch::default();
                for _ in 0..200 {
                    let x = [
                        rng.range(-1.5, 2.5),
                        rng.range(-7.0, 7.0),
                        rng.range(-0.5, 4.5),
                        rng.range(-0.2, 1.2),
                    ];
                    let want = f.eval(&x).unwrap();
                    let got = t.eval_with(&x, &mut s);
                    assert!(
                        (got - want).abs() <= 1e-12 * (1.0 + want.abs()),
                        "{got} vs {want} at split {k}"
                    );
                }
            }
        }
    }

    /// Small bounds pick the split with the fewest entries; another function is told apart
    /// bit for bit.
    #[test]
    fn the_smallest_split_is_chosen_and_identity_is_by_bits() {
        let grids: Vec<Grid> = (0..4).map(|_| Grid::uniform(0.0, 1.0, 10).unwrap()).collect();
        let f = TtFunction::with_interp(random_tt(&[10; 4], &[2, 6, 2], 5), grids, Interp::Linear).unwrap();
        // Splits 0..=4: 1 + 10^4, 20 + 2000, 600 + 600, 2000 + 20, 10^4 + 1.
        assert_eq!(SplitEval::new(&f, 10_000).unwrap().split(), (2, 1200));
        assert_eq!(SplitEval::new(&f, 599).map(|t| t.split()), None);
        let t = SplitEval::new(&f, 600).unwrap();
        let mut g = f.clone();
        g.tt.cores_mut()[1].data[3] = f64::from_bits(g.tt.cores()[1].data[3].to_bits() ^ 1);
        assert!(t.is_for(&f) && !t.is_for(&g));
    }

    /// The plain depth-first recursion `gather` had before its one- and two-variable
    /// cases were written out.
    fn gather_recursive(
        table: &[f64],
        strides: &[usize],
        st: &[Stencil],
        rank: usize,
        base: usize,
        w: f64,
        out: &mut [f64],
    ) {
        match st.split_first() {
            None => axpy_row(table, rank, base, w, out),
            Some((first, rest)) => {
                for (i, wi) in first.pairs() {
                    if wi != 0.0 {
                        gather_recursive(
                            table,
                            &strides[1..],
                            rest,
                            rank,
                            base + i * strides[0],
                            w * wi,
                            out,
                        );
                    }
                }
            }
        }
    }

    /// The written-out cases give the recursion's bits (policy files depend on them), for
    /// halves of 0 to 4 variables, linear and cubic stencils, zero weights on nodes.
    #[test]
    fn gather_gives_the_bits_of_the_plain_recursion() {
        let (sizes, grids) = mixed_grids();
        let mut rng = Rng::new(9);
        for interp in [Interp::Linear, Interp::Cubic] {
            let f = TtFunction::with_interp(random_tt(&sizes, &[3, 5, 2], 4), grids.clone(), interp).unwrap();
            for k in 0..=4 {
                let t = SplitEval::at_split(&f, k);
                for trial in 0..100 {
                    // Every 4th point on a node of each grid: weights 0 and 1 there.
                    let x: Vec<f64> = if trial % 4 == 0 {
                        vec![0.5, 0.0, 2.5, 0.2]
                    } else {
                        vec![
                            rng.range(-1.5, 2.5),
                            rng.range(-7.0, 7.0),
                            rng.range(-0.5, 4.5),
                            rng.range(-0.2, 1.2),
                        ]
                    };
                    let st: Vec<Stencil> = x
                        .iter()
                        .enumerate()
                        .map(|(j, &v)| grids[j].stencil(v, interp))
                        .collect();
                    let (ls, rs) = st.split_at(t.split);
                    for (table, strides, half) in
                        [(&t.left, &t.left_strides, ls), (&t.right, &t.right_strides, rs)]
                    {
                        let (mut got, mut want) = (vec![0.0; t.rank], vec![0.0; t.rank]);
                        gather(table, strides, half, t.rank, 0, 1.0, &mut got);
                        gather_recursive(table, strides, half, t.rank, 0, 1.0, &mut want);
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(&got), bits(&want), "split {k}, {} variables", half.len());
                    }
                }
            }
        }
    }
}
