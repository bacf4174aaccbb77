//! Pivot index sets and the rook search that updates them at one bond.
//!
//! For bond `b` (between sites `b` and `b + 1`) the pivots are a set `I_{b+1}` of prefixes
//! (values of variables `0..=b`) and an equally large set `J_b` of suffixes (variables
//! `b+1..d`). The 2-site update looks for good pivots in the matrix
//! `Pi_b = f((I_b x n_b) , (n_{b+1} x J_{b+1}))` without forming it: rook search
//! alternates between evaluating whole columns of a few rows and whole rows of a few
//! columns, each time re-running a truncated full-pivoting LU ([`super::lu::rrlu`]).

use serde::{Deserialize, Serialize};

use super::cache::{Cache, KeyMap};
use super::lu::rrlu;
use crate::error::{ensure_arg, Result};
use crate::rng::Rng;

/// Pivots of a cross approximation: for each bond `b = 0..d-1`, the left set `I_{b+1}`
/// (`rows[b]`, row-major `rank_b x (b + 1)` prefixes) and the right set `J_b` (`cols[b]`,
/// row-major `rank_b x (d - 1 - b)` suffixes). Feeding them back as
/// `CrossOptions::initial_pivots` warm-starts a cross of a similar function.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pivots {
    pub sizes: Vec<usize>,
    pub rows: Vec<Vec<u32>>,
    pub cols: Vec<Vec<u32>>,
}

impl Pivots {
    /// The rank-1 pivots through one multi-index `x`. O(d^2).
    pub fn from_point(sizes: &[usize], x: &[u32]) -> Self {
        let d = sizes.len();
        let bonds = d.saturating_sub(1);
        Pivots {
            sizes: sizes.to_vec(),
            rows: (0..bonds).map(|b| x[..=b].to_vec()).collect(),
            cols: (0..bonds).map(|b| x[b + 1..].to_vec()).collect(),
        }
    }

    /// The pivot points: for each bond, each pivot's prefix followed by its suffix (a full
    /// multi-index where the rrLU found `|f|` or its residual large). Deduplicated, in bond
    /// order. O(d^2 r).
    pub fn points(&self) -> Vec<Vec<usize>> {
        let d = self.dim();
        let mut out: Vec<Vec<usize>> = Vec::new();
        for (b, (rows, cols)) in self.rows.iter().zip(&self.cols).enumerate() {
            let (lw, rw) = (b + 1, d - 1 - b);
            // rw >= 1: bond b < d - 1 leaves at least one variable to its right.
            for (p, s) in rows.chunks_exact(lw).zip(cols.chunks_exact(rw)) {
                let x: Vec<usize> = p.iter().chain(s).map(|&i| i as usize).collect();
                if !out.contains(&x) {
                    out.push(x);
                }
            }
        }
        out
    }

    /// Number of variables.
    pub fn dim(&self) -> usize {
        self.sizes.len()
    }

    /// Bond ranks `r_1 .. r_{d-1}` (length `d - 1`).
    pub fn ranks(&self) -> Vec<usize> {
        (0..self.rows.len())
            .map(|b| self.rows[b].len() / (b + 1))
            .collect()
    }

    /// Checks the pivots against `sizes`: one row and one column set per bond, equally
    /// many prefixes and suffixes, at least one each, every index in range. O(d^2 r).
    pub fn validate(&self, sizes: &[usize]) -> Result<()> {
        let d = sizes.len();
        ensure_arg!(
            self.sizes == sizes,
            "pivots for sizes {:?}, not {sizes:?}",
            self.sizes
        );
        let bonds = d.saturating_sub(1);
        ensure_arg!(
            self.rows.len() == bonds && self.cols.len() == bonds,
            "pivots need {bonds} row and column sets, got {} and {}",
            self.rows.len(),
            self.cols.len()
        );
        for b in 0..bonds {
            let (lw, rw) = (b + 1, d - 1 - b);
            let (r, c) = (&self.rows[b], &self.cols[b]);
            ensure_arg!(
                !r.is_empty() && r.len() % lw == 0 && c.len() % rw == 0 && r.len() / lw == c.len() / rw,
                "bond {b}: {} prefix values and {} suffix values do not make equal, non-empty sets",
                r.len(),
                c.len()
            );
            for (t, &i) in r.iter().enumerate() {
                ensure_arg!(
                    (i as usize) < sizes[t % lw],
                    "bond {b}: prefix index {i} out of range"
                );
            }
            for (t, &i) in c.iter().enumerate() {
                ensure_arg!(
                    (i as usize) < sizes[b + 1 + t % rw],
                    "bond {b}: suffix index {i} out of range"
                );
            }
        }
        Ok(())
    }

    /// Number of prefixes feeding site `k` (`|I_k|`, 1 for the empty prefix of site 0).
    pub(crate) fn left_count(&self, k: usize) -> usize {
        k.checked_sub(1).map_or(1, |s| self.rows[s].len() / k)
    }

    /// Prefix `a` of `I_k` (length `k`).
    pub(crate) fn left(&self, k: usize, a: usize) -> &[u32] {
        if k == 0 {
            &[]
        } else {
            &self.rows[k - 1][a * k..(a + 1) * k]
        }
    }

    /// Number of suffixes leaving site `k` (`|J_k|`, 1 for the empty suffix of site d-1).
    pub(crate) fn right_count(&self, k: usize) -> usize {
        // cols[k] exists exactly for k < d - 1, where the suffix width is positive.
        self.cols.get(k).map_or(1, |c| c.len() / (self.dim() - 1 - k))
    }

    /// Suffix `b` of `J_k` (length `d - 1 - k`).
    pub(crate) fn right(&self, k: usize, b: usize) -> &[u32] {
        let w = self.dim() - 1 - k;
        if w == 0 {
            &[]
        } else {
            &self.cols[k][b * w..(b + 1) * w]
        }
    }
}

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
}

/// Updates the pivots of bond `b` by rook search on `Pi_b`, its candidates being
/// `I_b x n_b` plus the current `I_{b+1}` (pivot history: non-strict nesting), and
/// `n_{b+1} x J_{b+1}` plus the current `J_b`. Each pass evaluates (through the cache)
/// either all rows of the current pivot columns or all columns of the current pivot rows,
/// O(n r^2) evaluations, then re-pivots by rrLU; `max(1, r/4)` random extra columns
/// (forward sweeps) or rows (backward) are added first, and again whenever the block did
/// not reveal a rank below the cap. O(passes n r^3) arithmetic.
pub(crate) fn update_bond<F>(
    piv: &mut Pivots,
    cache: &mut Cache<F>,
    b: usize,
    forward: bool,
    prm: &BondParams,
    rng: &mut Rng,
) -> Result<BondUpdate>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let d = piv.dim();
    let (nb, nb1) = (piv.sizes[b], piv.sizes[b + 1]);
    let mut rows = Side::new(b + 1);
    for a in 0..piv.left_count(b) {
        let pre = piv.left(b, a);
        let base = cache.keys.key(0, pre);
        for i in 0..nb {
            let k = base.wrapping_add(cache.keys.single(b, i));
            rows.push(k, pre.iter().copied().chain([i as u32]));
        }
    }
    let mut cols = Side::new(d - 1 - b);
    for i in 0..nb1 {
        let ki = cache.keys.single(b + 1, i);
        for j in 0..piv.right_count(b + 1) {
            let suf = piv.right(b + 1, j);
            let k = ki.wrapping_add(cache.keys.key(b + 2, suf));
            cols.push(k, [i as u32].into_iter().chain(suf.iter().copied()));
        }
    }
    let r_old = piv.rows[b].len() / (b + 1);
    let mut i0: Vec<usize> = Vec::with_capacity(r_old);
    let mut j0: Vec<usize> = Vec::with_capacity(r_old);
    for p in 0..r_old {
        let pre = &piv.rows[b][p * (b + 1)..(p + 1) * (b + 1)];
        i0.push(rows.push(cache.keys.key(0, pre), pre.iter().copied()));
        let suf = &piv.cols[b][p * (d - 1 - b)..(p + 1) * (d - 1 - b)];
        j0.push(cols.push(cache.keys.key(b + 1, suf), suf.iter().copied()));
    }
    dedup(&mut i0);
    dedup(&mut j0);
    let cap = prm.max_rank.min(rows.len()).min(cols.len()).max(1);
    let all_rows: Vec<usize> = (0..rows.len()).collect();
    let all_cols: Vec<usize> = (0..cols.len()).collect();
    let (mut keys, mut block) = (Vec::new(), Vec::new());
    let mut last;
    let mut pass = 0;
    loop {
        // Each pass searches one side in full and holds the other at the current pivots
        // plus max(1, r/4) random extras, so its residual is a real error estimate and the
        // rank can grow by up to r/4 per pass (TT-NOTES: r/4 extras beat r by 2.7x).
        let search_rows = (pass % 2 == 0) == forward;
        let (prev_i, prev_j) = (i0.clone(), j0.clone());
        let (fixed, total) = if search_rows {
            (&mut j0, cols.len())
        } else {
            (&mut i0, rows.len())
        };
        let extra = (fixed.len() / 4).max(1).min(total - fixed.len());
        add_random(fixed, extra, total, rng);
        let (rs, cs): (&[usize], &[usize]) = if search_rows {
            (&all_rows, &j0)
        } else {
            (&i0, &all_cols)
        };
        let (m, n) = (rs.len(), cs.len());
        keys.clear();
        for &c in cs {
            keys.extend(rs.iter().map(|&r| rows.keys[r].wrapping_add(cols.keys[c])));
        }
        block.resize(m * n, 0.0);
        let (rw, cw) = (rows.width, cols.width);
        cache.fetch(
            &keys,
            |e, buf| {
                buf[..rw].copy_from_slice(rows.get(rs[e % m]));
                buf[rw..rw + cw].copy_from_slice(cols.get(cs[e / m]));
            },
            &mut block,
        )?;
        let lu = rrlu(&mut block, m, n, prm.abstol, cap);
        let low_rank = lu.rows.len() < m.min(n) && !lu.capped;
        let ni: Vec<usize> = lu.rows.iter().map(|&p| rs[p]).collect();
        let nj: Vec<usize> = lu.cols.iter().map(|&p| cs[p]).collect();
        last = BondUpdate {
            error: lu.error,
            capped: lu.capped,
        };
        let same = same_set(&ni, &prev_i) && same_set(&nj, &prev_j);
        (i0, j0) = (ni, nj);
        pass += 1;
        // Stop when a pass confirms the pivots (no extra chosen, nothing swapped), or after
        // the requested passes once the rank is revealed (stopped by the tolerance or the
        // cap); a still-growing rank earns more passes, within a safety bound.
        let revealed = low_rank || i0.len() >= cap;
        // Ending on an odd count leaves the block the TT form needs for this site in the
        // cache: all rows of the pivot columns (forward), all columns of the pivot rows
        // (backward).
        let ends_well = pass % 2 == 1;
        if (same && revealed)
            || (pass >= prm.rook_passes && revealed && ends_well)
            || pass >= 8 * prm.rook_passes
        {
            break;
        }
    }
    piv.rows[b] = i0.iter().flat_map(|&p| rows.get(p).iter().copied()).collect();
    piv.cols[b] = j0.iter().flat_map(|&p| cols.get(p).iter().copied()).collect();
    Ok(last)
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
