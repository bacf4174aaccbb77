//! Pivot index sets of a cross: for bond `b` (between sites `b` and `b + 1`) a set
//! `I_{b+1}` of prefixes (values of variables `0..=b`) and an equally large set `J_b` of
//! suffixes (variables `b+1..d`). The rook search that updates them is in [`super::rook`].

use serde::{Deserialize, Serialize};

use crate::error::{ensure_arg, Result};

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

    /// All prefixes of `I_k`, row-major (`piv.rows[k - 1]`; empty for `k = 0`).
    pub(crate) fn left_set(&self, k: usize) -> &[u32] {
        k.checked_sub(1).map_or(&[], |s| &self.rows[s])
    }

    /// All suffixes of `J_k`, row-major (`piv.cols[k]`; empty for the last site).
    pub(crate) fn right_set(&self, k: usize) -> &[u32] {
        self.cols.get(k).map_or(&[], |c| c)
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
