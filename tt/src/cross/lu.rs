//! Rank-revealing LU with full pivoting, and right solves with the factors of a pivot block.
//!
//! TCI picks its pivots by Gaussian elimination with full pivoting on a candidate block:
//! the pivot of step `k` is the largest entry of the Schur complement, so the elimination
//! stops exactly when the remaining residual (the interpolation error on the block) drops
//! below the tolerance. The same kernel, untruncated, factors the square pivot blocks
//! `P_k` of the final TT, which are then applied through triangular solves: no explicit
//! inverse is ever formed (it would square the conditioning of `T_k P_k^{-1}`).

use crate::error::Result;
use crate::linalg;

/// The outcome of a truncated full-pivoting LU of an `m x n` block.
#[derive(Clone, Debug)]
pub(crate) struct RrLu {
    /// Pivot rows (block coordinates), in elimination order.
    pub rows: Vec<usize>,
    /// Pivot columns, paired with `rows`.
    pub cols: Vec<usize>,
    /// Largest residual left in the Schur complement when the elimination stopped (0 when
    /// the block was exhausted): the pivot error on this block.
    pub error: f64,
    /// True when the elimination stopped at `max_rank` with a residual above `abstol`.
    pub capped: bool,
}

/// Full-pivoting Gaussian elimination of the column-major `m x n` block `a`, in place,
/// stopping when the largest remaining entry is `<= abstol` (after at least one pivot) or
/// after `max_rank` pivots. On return `a` holds `L` (unit, strictly below the diagonal) and
/// `U` of the row- and column-permuted block in its leading `k x k` part. At least one
/// pivot is always returned (an all-zero block yields the zero pivot at (0, 0), error 0).
/// O(m n k) for `k` pivots.
pub(crate) fn rrlu(a: &mut [f64], m: usize, n: usize, abstol: f64, max_rank: usize) -> RrLu {
    debug_assert_eq!(a.len(), m * n);
    let mut rp: Vec<usize> = (0..m).collect();
    let mut cp: Vec<usize> = (0..n).collect();
    let kmax = m.min(n);
    let mut k = 0;
    let mut lcol = vec![0.0; m];
    // The pivot search of step k scans the Schur complement the update of step k - 1 just
    // wrote, so each column is scanned right after its update, while it is in L1 (one pass
    // over the block per step instead of two); only the winning column is then scanned
    // for the pivot's row. Ties go to the first entry in column-major order, as a plain
    // scan would.
    let (mut bj, mut best) = (0, -1.0f64);
    for j in 0..n {
        let v = abs_max(&a[j * m..(j + 1) * m]);
        if v > best {
            (bj, best) = (j, v);
        }
    }
    let (error, capped) = loop {
        if k == kmax {
            break (0.0, false);
        }
        if k >= max_rank.max(1) {
            break (best, best > abstol);
        }
        if k > 0 && best <= abstol {
            break (best, false);
        }
        let bi = k + abs_position(&a[bj * m + k..(bj + 1) * m], best);
        if bi != k {
            for j in 0..n {
                a.swap(bi + j * m, k + j * m);
            }
            rp.swap(bi, k);
        }
        if bj != k {
            for i in 0..m {
                a.swap(i + bj * m, i + k * m);
            }
            cp.swap(bj, k);
        }
        k += 1;
        let p = a[(k - 1) + (k - 1) * m];
        if p == 0.0 {
            // Only reachable at k = 1 on an all-zero block: nothing left to eliminate.
            break (0.0, false);
        }
        for i in k..m {
            a[i + (k - 1) * m] /= p;
            lcol[i] = a[i + (k - 1) * m];
        }
        (bj, best) = (k, -1.0);
        for j in k..n {
            let ukj = a[(k - 1) + j * m];
            let col = &mut a[j * m..(j + 1) * m];
            if ukj != 0.0 {
                for i in k..m {
                    col[i] -= lcol[i] * ukj;
                }
            }
            let v = abs_max(&col[k..]);
            if v > best {
                (bj, best) = (j, v);
            }
        }
    };
    RrLu {
        rows: rp[..k].to_vec(),
        cols: cp[..k].to_vec(),
        error,
        capped,
    }
}

/// The largest `|v|` of a slice (-1 when it is empty or all NaN, which a `>` scan skips
/// too). Four independent maxima, so that it vectorises (`x > a ? x : a` is `maxpd`).
#[inline]
fn abs_max(v: &[f64]) -> f64 {
    let mut acc = [-1.0f64; 4];
    let mut chunks = v.chunks_exact(4);
    for c in &mut chunks {
        for l in 0..4 {
            let x = c[l].abs();
            acc[l] = if x > acc[l] { x } else { acc[l] };
        }
    }
    for &x in chunks.remainder() {
        let x = x.abs();
        acc[0] = if x > acc[0] { x } else { acc[0] };
    }
    let (a, b) = (acc[0].max(acc[1]), acc[2].max(acc[3]));
    a.max(b)
}

/// The first position of `best` (a value [`abs_max`] returned) in `|v|`.
#[inline]
fn abs_position(v: &[f64], best: f64) -> usize {
    v.iter().position(|x| x.abs() == best).unwrap_or(0)
}

/// `t <- t * p^{-1}` for a column-major `m x r` matrix `t` and a square `r x r` block `p`,
/// through a full-pivoting LU of `p` and two triangular solves. Falls back to the
/// pseudo-inverse (SVD, singular values below `1e-14 * s_max` dropped) when `p` is
/// numerically singular. O(r^3 + m r^2).
pub(crate) fn solve_right(p: &[f64], r: usize, t: &mut [f64], m: usize) -> Result<()> {
    debug_assert_eq!(p.len(), r * r);
    debug_assert_eq!(t.len(), m * r);
    let mut lu = p.to_vec();
    let f = rrlu(&mut lu, r, r, 0.0, r);
    let u00 = lu[0].abs();
    let singular = f.rows.len() < r || (0..r).any(|j| lu[j + j * r].abs() <= 1e-15 * u00);
    if singular {
        return solve_right_pinv(p, r, t, m);
    }
    // p[rp[i], cp[j]] = (L U)[i, j], so  X p = T  <=>  (X Pr^T) L U = T Pc^T.
    let (rp, cp) = (&f.rows, &f.cols);
    let mut z = vec![0.0; m * r];
    // Z U = T Pc^T, column by column (U upper triangular).
    for j in 0..r {
        let (done, rest) = z.split_at_mut(j * m);
        let zj = &mut rest[..m];
        zj.copy_from_slice(&t[cp[j] * m..(cp[j] + 1) * m]);
        for i in 0..j {
            let uij = lu[i + j * r];
            if uij != 0.0 {
                for (o, &zi) in zj.iter_mut().zip(&done[i * m..(i + 1) * m]) {
                    *o -= zi * uij;
                }
            }
        }
        let ujj = lu[j + j * r];
        zj.iter_mut().for_each(|o| *o /= ujj);
    }
    // Y L = Z, backwards (L unit lower triangular); Y overwrites Z.
    for j in (0..r).rev() {
        let (head, tail) = z.split_at_mut((j + 1) * m);
        let yj = &mut head[j * m..];
        for i in j + 1..r {
            let lij = lu[i + j * r];
            if lij != 0.0 {
                for (o, &yi) in yj.iter_mut().zip(&tail[(i - j - 1) * m..(i - j) * m]) {
                    *o -= yi * lij;
                }
            }
        }
    }
    for i in 0..r {
        t[rp[i] * m..(rp[i] + 1) * m].copy_from_slice(&z[i * m..(i + 1) * m]);
    }
    Ok(())
}

/// `t <- t * pinv(p)` by the thin SVD `p = U S V^T`: `t V S^+ U^T`. O(r^3 + m r^2).
fn solve_right_pinv(p: &[f64], r: usize, t: &mut [f64], m: usize) -> Result<()> {
    let (u, s, v) = linalg::svd_thin(linalg::view(p, r, r))?;
    let smax = s.first().copied().unwrap_or(0.0);
    let mut tv = linalg::mul(linalg::view(t, m, r), v.as_ref());
    for (j, &sj) in s.iter().enumerate() {
        let inv = if sj > 1e-14 * smax { 1.0 / sj } else { 0.0 };
        for i in 0..m {
            tv[(i, j)] *= inv;
        }
    }
    let x = linalg::mul(tv.as_ref(), u.as_ref().transpose());
    t.copy_from_slice(&linalg::to_vec(x.as_ref()));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn random(m: usize, n: usize, rng: &mut Rng) -> Vec<f64> {
        (0..m * n).map(|_| rng.normal()).collect()
    }

    /// Column-major product of an `m x k` and a `k x n` matrix.
    fn matmul(a: &[f64], b: &[f64], m: usize, k: usize, n: usize) -> Vec<f64> {
        let mut c = vec![0.0; m * n];
        for j in 0..n {
            for l in 0..k {
                for i in 0..m {
                    c[i + j * m] += a[i + l * m] * b[l + j * k];
                }
            }
        }
        c
    }

    #[test]
    fn rrlu_reveals_rank_and_error() {
        let mut rng = Rng::new(5);
        let (m, n, r) = (9, 7, 3);
        let a = matmul(&random(m, r, &mut rng), &random(r, n, &mut rng), m, r, n);
        let mut w = a.clone();
        let f = rrlu(&mut w, m, n, 1e-10, 10);
        assert_eq!(f.rows.len(), 3);
        assert!(!f.capped && f.error < 1e-10, "{f:?}");
        // The first pivot is the largest entry of the block.
        let amax = a.iter().fold(0.0f64, |s, x| s.max(x.abs()));
        assert_eq!(a[f.rows[0] + f.cols[0] * m].abs(), amax);
        let mut w = a.clone();
        let f = rrlu(&mut w, m, n, 1e-10, 2);
        assert!(f.capped && f.error > 1e-6 && f.rows.len() == 2);
        let mut z = vec![0.0; 12];
        let f = rrlu(&mut z, 3, 4, 0.0, 3);
        assert_eq!((f.rows.len(), f.error), (1, 0.0));
    }

    /// The textbook elimination: a full scan for each pivot, then the update.
    fn rrlu_plain(a: &mut [f64], m: usize, n: usize, abstol: f64, max_rank: usize) -> RrLu {
        let (mut rp, mut cp): (Vec<usize>, Vec<usize>) = ((0..m).collect(), (0..n).collect());
        let (kmax, mut k) = (m.min(n), 0);
        let (error, capped) = loop {
            if k == kmax {
                break (0.0, false);
            }
            let (mut bi, mut bj, mut best) = (k, k, -1.0f64);
            for j in k..n {
                for i in k..m {
                    if a[i + j * m].abs() > best {
                        (bi, bj, best) = (i, j, a[i + j * m].abs());
                    }
                }
            }
            if k >= max_rank.max(1) {
                break (best, best > abstol);
            }
            if k > 0 && best <= abstol {
                break (best, false);
            }
            for j in 0..n {
                a.swap(bi + j * m, k + j * m);
            }
            rp.swap(bi, k);
            for i in 0..m {
                a.swap(i + bj * m, i + k * m);
            }
            cp.swap(bj, k);
            k += 1;
            let p = a[(k - 1) + (k - 1) * m];
            if p == 0.0 {
                break (0.0, false);
            }
            for i in k..m {
                a[i + (k - 1) * m] /= p;
            }
            for j in k..n {
                let ukj = a[(k - 1) + j * m];
                if ukj != 0.0 {
                    for i in k..m {
                        a[i + j * m] -= a[i + (k - 1) * m] * ukj;
                    }
                }
            }
        };
        RrLu {
            rows: rp[..k].to_vec(),
            cols: cp[..k].to_vec(),
            error,
            capped,
        }
    }

    #[test]
    fn fused_search_gives_the_plain_elimination_bit_for_bit() {
        // Random blocks, low-rank ones, and small integers (many ties and exact zeros in
        // the Schur complement), truncated by the tolerance and by the rank.
        let mut rng = Rng::new(11);
        for case in 0..300 {
            let (m, n) = (1 + rng.below(12), 1 + rng.below(12));
            let a: Vec<f64> = match case % 3 {
                0 => random(m, n, &mut rng),
                1 => {
                    let r = 1 + rng.below(4);
                    matmul(&random(m, r, &mut rng), &random(r, n, &mut rng), m, r, n)
                }
                _ => (0..m * n).map(|_| rng.below(3) as f64 - 1.0).collect(),
            };
            let (tol, cap) = ([0.0, 1e-8, 0.5][case % 3], 1 + rng.below(12));
            let (mut x, mut y) = (a.clone(), a.clone());
            let (f, g) = (rrlu(&mut x, m, n, tol, cap), rrlu_plain(&mut y, m, n, tol, cap));
            assert_eq!(
                (&f.rows, &f.cols, f.capped),
                (&g.rows, &g.cols, g.capped),
                "case {case}"
            );
            assert_eq!(f.error.to_bits(), g.error.to_bits(), "case {case}");
            assert!(
                x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()),
                "case {case}"
            );
        }
    }

    #[test]
    fn solve_right_matches_and_handles_singular() {
        let mut rng = Rng::new(9);
        let (m, r) = (6, 4);
        let p = random(r, r, &mut rng);
        let x = random(m, r, &mut rng);
        let mut t = matmul(&x, &p, m, r, r);
        solve_right(&p, r, &mut t, m).unwrap();
        for (a, b) in t.iter().zip(&x) {
            assert!((a - b).abs() < 1e-10, "{a} vs {b}");
        }
        // Singular p (rank 1): the pseudo-inverse solution still reproduces t = x p.
        let u = random(r, 1, &mut rng);
        let v = random(1, r, &mut rng);
        let p1 = matmul(&u, &v, r, 1, r);
        let t0 = matmul(&x, &p1, m, r, r);
        let mut t = t0.clone();
        solve_right(&p1, r, &mut t, m).unwrap();
        let back = matmul(&t, &p1, m, r, r);
        for (a, b) in back.iter().zip(&t0) {
            assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        }
    }
}
