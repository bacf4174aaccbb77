//! The rook search that updates the pivots of a bond, one bond at a time or several at once.
//!
//! The 2-site update of bond `b` looks for good pivots in the matrix
//! `Pi_b = f((I_b x n_b) , (n_{b+1} x J_{b+1}))` without forming it: rook search
//! alternates between evaluating whole columns of a few rows and whole rows of a few
//! columns, each time re-running a truncated full-pivoting LU ([`super::lu::rrlu`]).
//!
//! A search is a state machine ([`BondSearch`]): it asks for one block per pass and
//! digests it. That lets [`update_bonds`] run the searches of bonds that share no pivot
//! set (no two adjacent) in lockstep, with one call of `f` per pass for all of them: a
//! remote `f` then pays one round trip per pass instead of one per pass and bond.

use super::cache::{Cache, KeyMap, Keys};
use super::lu::rrlu;
use super::memo::{LineMemo, TBlock};
use super::pivots::Pivots;
use crate::error::Result;
use crate::rng::Rng;
use crate::tensor_train::Core;

/// What one bond update found.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BondUpdate {
    /// Largest residual left on the last searched block (absolute).
    pub error: f64,
    /// The rank was cut by `max_rank` while the residual was above the tolerance.
    pub capped: bool,
}

/// Candidate multi-index halves (prefixes or suffixes) of one side of `Pi_b`.
struct Side {
    width: usize,
    idx: Vec<u32>,
    keys: Vec<u128>,
    pos: KeyMap<usize>,
}

impl Side {
    fn new(width: usize) -> Self {
        Side {
            width,
            idx: Vec::new(),
            keys: Vec::new(),
            pos: KeyMap::default(),
        }
    }
    fn len(&self) -> usize {
        self.keys.len()
    }
    fn get(&self, p: usize) -> &[u32] {
        &self.idx[p * self.width..(p + 1) * self.width]
    }
    /// Adds a candidate unless present; returns its position.
    fn push(&mut self, key: u128, idx: impl IntoIterator<Item = u32>) -> usize {
        let n = self.keys.len();
        let p = *self.pos.entry(key).or_insert(n);
        if p == n {
            self.keys.push(key);
            self.idx.extend(idx);
        }
        p
    }
}

/// Rook-search tuning and truncation for one bond.
pub(crate) struct BondParams {
    pub abstol: f64,
    pub max_rank: usize,
    pub rook_passes: usize,
    /// [`super::CrossOptions::growth_divisor`].
    pub growth_divisor: usize,
}

/// Each rook pass adds `max(1, r / EXTRAS_DIVISOR)` random extra lines to the side held
/// fixed ([`BondSearch::request`]); [`super::CrossOptions::growth_divisor`] equal to it
/// turns the faster growth off.
pub(crate) const EXTRAS_DIVISOR: usize = 4;

/// The smallest fixed side (pivots) that gets [`BondParams::growth_divisor`]'s extras while
/// its rank grows. Below it `r/4` and `r/2` differ by at most one line, and the smooth
/// benchmark functions (ranks 2-5) that reach their rank there kept their counts only
/// without the faster growth (gmm10 +3 % with it from rank 1).
pub(crate) const GROWTH_MIN_RANK: usize = 6;

/// The rook search of one bond: candidates `I_b x n_b` plus the current `I_{b+1}` (pivot
/// history: non-strict nesting) and `n_{b+1} x J_{b+1}` plus the current `J_b`. Each pass
/// evaluates either all rows of the current pivot columns or all columns of the current
/// pivot rows, O(n r^2) entries, then re-pivots by rrLU; `max(1, r/4)` random extra
/// columns (forward sweeps) or rows (backward) are added first, and again whenever the
/// block did not reveal a rank below the cap (`r / growth_divisor` while the last pass
/// kept every line of its block, from rank [`GROWTH_MIN_RANK`]). O(passes n r^3) arithmetic.
///
/// It reads the pivot sets of bonds `b - 1`, `b` and `b + 1` and writes only bond `b`'s
/// ([`BondSearch::finish`]), so searches of non-adjacent bonds are independent.
pub(crate) struct BondSearch {
    b: usize,
    forward: bool,
    rows: Side,
    cols: Side,
    /// Current pivot rows and columns (positions in `rows` / `cols`).
    i0: Vec<usize>,
    j0: Vec<usize>,
    /// The pivots before the pass in flight.
    prev_i: Vec<usize>,
    prev_j: Vec<usize>,
    /// The block of the pass in flight: its rows and columns.
    rs: Vec<usize>,
    cs: Vec<usize>,
    cap: usize,
    pass: usize,
    last: BondUpdate,
    /// Whole lines of `Pi_b` fetched by earlier passes (see [`LineMemo`]): columns over
    /// every row, rows over every column.
    col_memo: LineMemo,
    row_memo: LineMemo,
    /// The pass in flight searches rows (all rows of the columns `cs`), else columns.
    searching_rows: bool,
    /// Positions in `cs` (searching rows) or `rs` (searching columns) of the lines the
    /// pass fetches; the others come from the memo.
    need: Vec<usize>,
    /// The assembled block of the pass (column-major `rs x cs`), overwritten by the LU.
    block: Vec<f64>,
    /// The last pass kept every row and column of its block (the rank is still growing).
    growing: bool,
}

impl BondSearch {
    /// The search of bond `b` from the current pivots. O((n r)(b + d)) to list candidates.
    pub fn new(piv: &Pivots, keys: &Keys, b: usize, forward: bool, max_rank: usize) -> Self {
        let d = piv.dim();
        let (nb, nb1) = (piv.sizes[b], piv.sizes[b + 1]);
        let mut rows = Side::new(b + 1);
        for a in 0..piv.left_count(b) {
            let pre = piv.left(b, a);
            let base = keys.key(0, pre);
            for i in 0..nb {
                let k = base.wrapping_add(keys.single(b, i));
                rows.push(k, pre.iter().copied().chain([i as u32]));
            }
        }
        let mut cols = Side::new(d - 1 - b);
        for i in 0..nb1 {
            let ki = keys.single(b + 1, i);
            for j in 0..piv.right_count(b + 1) {
                let suf = piv.right(b + 1, j);
                let k = ki.wrapping_add(keys.key(b + 2, suf));
                cols.push(k, [i as u32].into_iter().chain(suf.iter().copied()));
            }
        }
        let r_old = piv.rows[b].len() / (b + 1);
        let mut i0: Vec<usize> = Vec::with_capacity(r_old);
        let mut j0: Vec<usize> = Vec::with_capacity(r_old);
        for p in 0..r_old {
            let pre = &piv.rows[b][p * (b + 1)..(p + 1) * (b + 1)];
            i0.push(rows.push(keys.key(0, pre), pre.iter().copied()));
            let suf = &piv.cols[b][p * (d - 1 - b)..(p + 1) * (d - 1 - b)];
            j0.push(cols.push(keys.key(b + 1, suf), suf.iter().copied()));
        }
        dedup(&mut i0);
        dedup(&mut j0);
        let cap = max_rank.min(rows.len()).min(cols.len()).max(1);
        let (col_memo, row_memo) = (
            LineMemo::new(cols.len(), rows.len()),
            LineMemo::new(rows.len(), cols.len()),
        );
        BondSearch {
            b,
            forward,
            rows,
            cols,
            i0,
            j0,
            prev_i: Vec::new(),
            prev_j: Vec::new(),
            rs: Vec::new(),
            cs: Vec::new(),
            cap,
            pass: 0,
            last: BondUpdate {
                error: f64::INFINITY,
                capped: false,
            },
            col_memo,
            row_memo,
            searching_rows: false,
            need: Vec::new(),
            block: Vec::new(),
            growing: false,
        }
    }

    /// Starts the next pass: adds the random extras to the side held fixed and appends to
    /// `keys` the keys of the block's lines the memo lacks, column-major over the needed
    /// rows or columns (so the fresh entries reach `f` in the order of the whole block).
    /// O(n r^2).
    pub fn request(&mut self, keys: &mut Vec<u128>, rng: &mut Rng, prm: &BondParams) {
        // Each pass searches one side in full and holds the other at the current pivots
        // plus max(1, r/4) random extras, so its residual is a real error estimate and the
        // rank can grow by up to r/4 per pass (TT-NOTES: r/4 extras beat r by 2.7x). While
        // the last pass kept every line (the rank is not yet revealed) and the rank is at
        // least GROWTH_MIN_RANK, r / growth_divisor: the passes that only grow the rank each
        // cost O(n r^2), so reaching rank R at growth factor g costs about
        // n R^2 / (1 - 1/g^2): 2.8 n R^2 at g = 1.25, 1.8 n R^2 at g = 1.5.
        let search_rows = self.pass.is_multiple_of(2) == self.forward;
        self.prev_i.clone_from(&self.i0);
        self.prev_j.clone_from(&self.j0);
        let (fixed, total) = if search_rows {
            (&mut self.j0, self.cols.len())
        } else {
            (&mut self.i0, self.rows.len())
        };
        let divisor = if self.growing && fixed.len() >= GROWTH_MIN_RANK {
            prm.growth_divisor
        } else {
            EXTRAS_DIVISOR
        };
        let extra = (fixed.len() / divisor).max(1).min(total - fixed.len());
        add_random(fixed, extra, total, rng);
        self.rs.clear();
        self.cs.clear();
        if search_rows {
            self.rs.extend(0..self.rows.len());
            self.cs.extend_from_slice(&self.j0);
        } else {
            self.rs.extend_from_slice(&self.i0);
            self.cs.extend(0..self.cols.len());
        }
        self.searching_rows = search_rows;
        self.need.clear();
        if search_rows {
            let memo = &self.col_memo;
            self.need
                .extend((0..self.cs.len()).filter(|&t| !memo.has(self.cs[t])));
            for &t in &self.need {
                let kc = self.cols.keys[self.cs[t]];
                keys.extend(self.rs.iter().map(|&r| self.rows.keys[r].wrapping_add(kc)));
            }
        } else {
            let memo = &self.row_memo;
            self.need
                .extend((0..self.rs.len()).filter(|&t| !memo.has(self.rs[t])));
            for &c in &self.cs {
                let kc = self.cols.keys[c];
                keys.extend(
                    self.need
                        .iter()
                        .map(|&t| self.rows.keys[self.rs[t]].wrapping_add(kc)),
                );
            }
        }
    }

    /// Entries the pass in flight fetches.
    pub fn block_len(&self) -> usize {
        if self.searching_rows {
            self.rs.len() * self.need.len()
        } else {
            self.need.len() * self.cs.len()
        }
    }

    /// Writes the multi-index of fetched entry `e` of the pass in flight into `buf`. O(d).
    #[inline]
    pub fn write_index(&self, e: usize, buf: &mut [u32]) {
        let (r, c) = if self.searching_rows {
            let m = self.rs.len();
            (self.rs[e % m], self.cs[self.need[e / m]])
        } else {
            let m = self.need.len();
            (self.rs[self.need[e % m]], self.cs[e / m])
        };
        let rw = self.rows.width;
        buf[..rw].copy_from_slice(self.rows.get(r));
        buf[rw..].copy_from_slice(self.cols.get(c));
    }

    /// Assembles the pass's block from the memo and the `fetched` entries (the layout of
    /// [`Self::request`]) and memoizes the fetched lines. O(m n).
    fn assemble(&mut self, fetched: &[f64]) {
        let (m, n) = (self.rs.len(), self.cs.len());
        self.block.clear();
        self.block.resize(m * n, 0.0);
        if self.searching_rows {
            // rs is every row: the lines are whole columns.
            let mut next = 0;
            for (t, &c) in self.cs.iter().enumerate() {
                let dst = &mut self.block[t * m..(t + 1) * m];
                match self.col_memo.get(c) {
                    Some(col) => dst.copy_from_slice(col),
                    None => {
                        debug_assert_eq!(self.need[next], t);
                        let src = &fetched[next * m..(next + 1) * m];
                        dst.copy_from_slice(src);
                        self.col_memo.insert(c).copy_from_slice(src);
                        next += 1;
                    }
                }
            }
        } else {
            // cs is every column: the lines are whole rows, stored along cs.
            let k = self.need.len();
            for (t, &r) in self.rs.iter().enumerate() {
                if let Some(row) = self.row_memo.get(r) {
                    for (j, &v) in row.iter().enumerate() {
                        self.block[t + j * m] = v;
                    }
                }
            }
            for (q, &t) in self.need.iter().enumerate() {
                let row = self.row_memo.insert(self.rs[t]);
                for j in 0..n {
                    let v = fetched[q + j * k];
                    row[j] = v;
                    self.block[t + j * m] = v;
                }
            }
        }
    }

    /// Re-pivots on the pass's block, assembled from the memo and the `fetched` entries,
    /// and says whether the search is done. O(n r^3).
    pub fn absorb(&mut self, fetched: &[f64], prm: &BondParams) -> bool {
        self.assemble(fetched);
        self.pivot(prm)
    }

    /// The rrLU of the assembled block and the stopping rule of [`Self::absorb`].
    fn pivot(&mut self, prm: &BondParams) -> bool {
        let (m, n) = (self.rs.len(), self.cs.len());
        let lu = rrlu(&mut self.block, m, n, prm.abstol, self.cap);
        let low_rank = lu.rows.len() < m.min(n) && !lu.capped;
        self.growing = !low_rank && !lu.capped;
        let ni: Vec<usize> = lu.rows.iter().map(|&p| self.rs[p]).collect();
        let nj: Vec<usize> = lu.cols.iter().map(|&p| self.cs[p]).collect();
        self.last = BondUpdate {
            error: lu.error,
            capped: lu.capped,
        };
        let same = same_set(&ni, &self.prev_i) && same_set(&nj, &self.prev_j);
        (self.i0, self.j0) = (ni, nj);
        self.pass += 1;
        // Stop when a pass confirms the pivots (no extra chosen, nothing swapped), or after
        // the requested passes once the rank is revealed (stopped by the tolerance or the
        // cap); a still-growing rank earns more passes, within a safety bound.
        let revealed = low_rank || self.i0.len() >= self.cap;
        // Ending on an odd count leaves the block the TT form needs for this site in the
        // cache: all rows of the pivot columns (forward), all columns of the pivot rows
        // (backward).
        let ends_well = self.pass % 2 == 1;
        (same && revealed)
            || (self.pass >= prm.rook_passes && revealed && ends_well)
            || self.pass >= 8 * prm.rook_passes
    }

    /// The TT assembly's block `T` of the site this search leaves complete in its memo
    /// ([`TBlock`]): after a forward search that ended on a row pass, site `b`'s
    /// `f(I_b, n_b, J_b)` (every row of the pivot columns); after a backward one that
    /// ended on a column pass, site `b + 1`'s (the pivot rows over every column). `None`
    /// when the last pass searched the other side. Call before [`Self::finish`].
    /// O(r0 n r1).
    pub fn t_block(&self, piv: &Pivots) -> Option<TBlock> {
        let b = self.b;
        if self.forward {
            let (n, r0, r1) = (piv.sizes[b], piv.left_count(b), self.j0.len());
            let cols: Vec<&[f64]> = self
                .j0
                .iter()
                .map(|&c| self.col_memo.get(c))
                .collect::<Option<_>>()?;
            Some(TBlock {
                site: b,
                left: piv.left_set(b).to_vec(),
                right: self
                    .j0
                    .iter()
                    .flat_map(|&p| self.cols.get(p).iter().copied())
                    .collect(),
                // Rows a * n + i of the search are prefix a of I_b followed by node i.
                data: Core::from_fn(r0, n, r1, |a, i, q| cols[q][a * n + i]).data,
            })
        } else {
            let s = b + 1;
            let (n, r0, r1) = (piv.sizes[s], self.i0.len(), piv.right_count(s));
            let rows: Vec<&[f64]> = self
                .i0
                .iter()
                .map(|&r| self.row_memo.get(r))
                .collect::<Option<_>>()?;
            Some(TBlock {
                site: s,
                left: self
                    .i0
                    .iter()
                    .flat_map(|&p| self.rows.get(p).iter().copied())
                    .collect(),
                right: piv.right_set(s).to_vec(),
                // Columns i * r1 + j of the search are node i followed by suffix j of J_s.
                data: Core::from_fn(r0, n, r1, |a, i, j| rows[a][i * r1 + j]).data,
            })
        }
    }

    /// Writes the found pivots into bond `b`'s sets.
    pub fn finish(self, piv: &mut Pivots) -> BondUpdate {
        let b = self.b;
        piv.rows[b] = self
            .i0
            .iter()
            .flat_map(|&p| self.rows.get(p).iter().copied())
            .collect();
        piv.cols[b] = self
            .j0
            .iter()
            .flat_map(|&p| self.cols.get(p).iter().copied())
            .collect();
        self.last
    }
}

/// Updates the pivots of the bonds `group` (in this order; no two adjacent) by their rook
/// searches in lockstep: each pass, the blocks of every search still running go to `f` in
/// one cache fetch. Random extras are drawn search by search in `group` order, so the
/// result depends on the group and its order only. A group of one bond is the classic
/// sequential update. Returns one [`BondUpdate`] per bond of `group`, and puts the `T`
/// blocks the searches leave complete into `blocks` (indexed by site).
pub(crate) fn update_bonds<F>(
    piv: &mut Pivots,
    cache: &mut Cache<F>,
    group: &[usize],
    forward: bool,
    prm: &BondParams,
    rng: &mut Rng,
    blocks: &mut [Option<TBlock>],
) -> Result<Vec<BondUpdate>>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    debug_assert!(group.windows(2).all(|w| w[0].abs_diff(w[1]) >= 2));
    let mut searches: Vec<BondSearch> = group
        .iter()
        .map(|&b| BondSearch::new(piv, &cache.keys, b, forward, prm.max_rank))
        .collect();
    let mut active: Vec<usize> = (0..searches.len()).collect();
    let (mut keys, mut block, mut ends) = (Vec::new(), Vec::new(), Vec::new());
    while !active.is_empty() {
        keys.clear();
        ends.clear();
        for &a in &active {
            searches[a].request(&mut keys, rng, prm);
            ends.push(keys.len());
        }
        block.resize(keys.len(), 0.0);
        {
            let (searches, active, ends) = (&searches, &active, &ends);
            cache.fetch(
                &keys,
                |e, buf| {
                    // Only fresh entries come here; a binary search per entry is cheap.
                    let t = ends.partition_point(|&end| end <= e);
                    let start = if t == 0 { 0 } else { ends[t - 1] };
                    searches[active[t]].write_index(e - start, buf);
                },
                &mut block,
            )?;
        }
        let mut start = 0;
        let mut running = Vec::with_capacity(active.len());
        for (t, &a) in active.iter().enumerate() {
            debug_assert_eq!(ends[t] - start, searches[a].block_len());
            if !searches[a].absorb(&block[start..ends[t]], prm) {
                running.push(a);
            }
            start = ends[t];
        }
        active = running;
    }
    let mut updates = Vec::with_capacity(searches.len());
    for s in searches {
        if let Some(t) = s.t_block(piv) {
            let site = t.site;
            blocks[site] = Some(t);
        }
        updates.push(s.finish(piv));
    }
    Ok(updates)
}

fn dedup(v: &mut Vec<usize>) {
    let mut seen = std::collections::HashSet::new();
    v.retain(|x| seen.insert(*x));
}

fn same_set(a: &[usize], b: &[usize]) -> bool {
    let (mut a, mut b) = (a.to_vec(), b.to_vec());
    a.sort_unstable();
    b.sort_unstable();
    a == b
}

/// Appends `extra` distinct random positions of `0..total` not already in `set`.
fn add_random(set: &mut Vec<usize>, extra: usize, total: usize, rng: &mut Rng) {
    let mut taken = vec![false; total];
    set.iter().for_each(|&p| taken[p] = true);
    let mut added = 0;
    while added < extra {
        let p = rng.below(total);
        if !taken[p] {
            taken[p] = true;
            set.push(p);
            added += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A rank-3 function of four variables.
    fn value(x: &[u32]) -> f64 {
        let v: Vec<f64> = x.iter().map(|&i| i as f64).collect();
        (0.3 * v[0] + 0.7 * v[1]).sin() * (0.2 * v[2] - v[3]).cos()
            + 0.1 * v[0] * v[3]
            + 1.0 / (1.0 + v[1] + v[2])
    }

    #[test]
    fn blocks_from_memoized_lines_are_the_function_and_save_lookups() {
        let sizes = [3usize, 4, 5, 3];
        let mut cache = Cache::new(&sizes, 0, |idx: &[u32], out: &mut [f64]| {
            for (o, x) in out.iter_mut().zip(idx.chunks_exact(4)) {
                *o = value(x);
            }
            Ok(())
        });
        let mut piv = Pivots::from_point(&sizes, &[1, 2, 3, 1]);
        let mut rng = Rng::new(3);
        let prm = BondParams {
            abstol: 1e-12,
            max_rank: 4,
            rook_passes: 3,
            growth_divisor: EXTRAS_DIVISOR,
        };
        let (mut fetched, mut entries) = (0, 0);
        for (b, forward) in [
            (0, true),
            (1, true),
            (2, true),
            (2, false),
            (1, false),
            (0, false),
        ] {
            let mut s = BondSearch::new(&piv, &cache.keys, b, forward, prm.max_rank);
            loop {
                let mut keys = Vec::new();
                s.request(&mut keys, &mut rng, &prm);
                assert_eq!(keys.len(), s.block_len());
                let mut got = vec![0.0; keys.len()];
                cache
                    .fetch(&keys, |e, buf| s.write_index(e, buf), &mut got)
                    .unwrap();
                s.assemble(&got);
                let m = s.rs.len();
                for (t, &c) in s.cs.iter().enumerate() {
                    for (u, &r) in s.rs.iter().enumerate() {
                        let x: Vec<u32> = s.rows.get(r).iter().chain(s.cols.get(c)).copied().collect();
                        assert_eq!(
                            s.block[u + t * m].to_bits(),
                            value(&x).to_bits(),
                            "bond {b} at {x:?}"
                        );
                    }
                }
                fetched += keys.len();
                entries += s.block.len();
                if s.pivot(&prm) {
                    break;
                }
            }
            s.finish(&mut piv);
        }
        // Lines that a later pass shares were copied, not looked up again.
        assert!(fetched < entries, "fetched {fetched} of {entries}");
    }
}
