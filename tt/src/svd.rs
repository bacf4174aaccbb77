//! TT-SVD (Oseledets 2011, Alg. 1): the TT of a small dense tensor by a left-to-right
//! sweep of truncated SVDs of its unfoldings.
//!
//! Each of the `d - 1` truncations drops at most `delta = rel_tol / sqrt(d - 1) * ||A||`
//! in Frobenius norm; the errors of successive truncations are orthogonal, so the total
//! error is at most `rel_tol * ||A||` (unless `max_rank` forces a larger one). Ranks come
//! out minimal for the tolerance: an exactly low-rank tensor gives back its TT ranks.

use crate::error::{ensure_arg, ensure_shape, Result, TtError};
use crate::linalg::{svd_thin, to_vec, truncation_rank, view};
use crate::tensor_train::{Core, TensorTrain};

/// The TT of a dense tensor `dense` (row-major over `sizes`, last index fastest, as
/// [`TensorTrain::to_dense`] writes it) with `||A - TT||_F <= rel_tol * ||A||_F` and ranks
/// at most `max_rank` (the cap wins over the tolerance when both cannot hold).
///
/// Cost: dominated by the first SVD, of an `n_1 x N / n_1` matrix, O(N n_1) flops with
/// `N = prod n_k`; the later SVDs are of `(r n_k) x N / (n_1 ... n_k)` matrices, O(N r n) in
/// all. Memory O(N). Errors on a size mismatch, an empty size, a negative or non-finite
/// tolerance, `max_rank == 0` or non-finite entries.
pub fn tt_svd(dense: &[f64], sizes: &[usize], rel_tol: f64, max_rank: usize) -> Result<TensorTrain> {
    ensure_arg!(
        !sizes.is_empty() && sizes.iter().all(|&n| n >= 1),
        "sizes {sizes:?} must be non-empty and positive"
    );
    let total = sizes
        .iter()
        .try_fold(1usize, |p, &n| p.checked_mul(n))
        .ok_or_else(|| TtError::InvalidArgument(format!("sizes {sizes:?} overflow usize")))?;
    ensure_shape!(
        dense.len() == total,
        "dense tensor has {} values, sizes {sizes:?} need {total}",
        dense.len()
    );
    ensure_arg!(
        rel_tol.is_finite() && rel_tol >= 0.0,
        "relative tolerance {rel_tol} must be finite and >= 0"
    );
    ensure_arg!(max_rank >= 1, "max_rank must be at least 1");
    if let Some(p) = dense.iter().position(|v| !v.is_finite()) {
        return Err(TtError::NonFinite(format!("dense entry {p} is {}", dense[p])));
    }
    let d = sizes.len();
    if d == 1 {
        return TensorTrain::new(vec![Core::from_data(1, sizes[0], 1, dense.to_vec())?]);
    }
    let norm = dense.iter().map(|v| v * v).sum::<f64>().sqrt();
    let delta = rel_tol / ((d - 1) as f64).sqrt() * norm;

    // Reorder to first-index-fastest: then every unfolding `(r_{k-1} n_k) x rest` is a
    // column-major view of the remainder buffer, matching the core layout, with no copy.
    let mut cur = vec![0.0; total];
    let mut idx = vec![0usize; d];
    for &v in dense {
        let mut lin = 0;
        for k in (0..d).rev() {
            lin = lin * sizes[k] + idx[k];
        }
        cur[lin] = v;
        // Advance the row-major multi-index (last index fastest).
        for k in (0..d).rev() {
            idx[k] += 1;
            if idx[k] < sizes[k] {
                break;
            }
            idx[k] = 0;
        }
    }

    let mut cores = Vec::with_capacity(d);
    let mut r0 = 1;
    let mut rest = total;
    for &n in &sizes[..d - 1] {
        rest /= n;
        let (u, s, v) = svd_thin(view(&cur, r0 * n, rest))?;
        let r1 = truncation_rank(&s, delta, max_rank).min(s.len());
        cores.push(Core::from_data(r0, n, r1, to_vec(u.as_ref().subcols(0, r1)))?);
        // Remainder diag(s) V^T, r1 x rest, column-major: its columns are indexed by the
        // remaining modes with the next one fastest, ready for the next unfolding.
        let mut next = vec![0.0; r1 * rest];
        for j in 0..rest {
            for (a, &sa) in s.iter().enumerate().take(r1) {
                next[a + r1 * j] = sa * v[(j, a)];
            }
        }
        cur = next;
        r0 = r1;
    }
    cores.push(Core::from_data(r0, sizes[d - 1], 1, cur)?);
    TensorTrain::new(cores)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_train::tests::{random_tt, rel_err};

    #[test]
    fn recovers_exactly_low_rank_tensors_and_their_ranks() {
        let sizes = [3, 4, 5, 3];
        let tt = random_tt(&sizes, &[2, 3, 2], 4);
        let dense = tt.to_dense();
        let back = tt_svd(&dense, &sizes, 1e-12, 100).unwrap();
        assert_eq!(back.ranks(), vec![1, 2, 3, 2, 1]);
        assert!(rel_err(&back.to_dense(), &dense) < 1e-12);
        // One variable: the tensor itself.
        let one = tt_svd(&[1.0, 2.0, 3.0], &[3], 0.1, 1).unwrap();
        assert_eq!(one.to_dense(), vec![1.0, 2.0, 3.0]);
    }

    #[test]
    fn error_bound_holds_on_full_rank_tensor_and_cap_is_honoured() {
        let sizes = [4, 5, 4, 3];
        let total: usize = sizes.iter().product();
        // A smooth-plus-noise tensor: decaying singular values, no exact low rank.
        let dense: Vec<f64> = (0..total)
            .map(|l| {
                let x = l as f64;
                (1.0 + 0.1 * x).recip() + 0.01 * (x * 12.9898).sin()
            })
            .collect();
        let mut prev_params = usize::MAX;
        for tol in [1e-1, 1e-2, 1e-3, 1e-8] {
            let t = tt_svd(&dense, &sizes, tol, 100).unwrap();
            let e = rel_err(&t.to_dense(), &dense);
            assert!(e <= tol * (1.0 + 1e-10), "tol {tol}: error {e}");
            // Tighter tolerances never give fewer parameters.
            if prev_params != usize::MAX {
                assert!(t.num_params() >= prev_params);
            }
            prev_params = t.num_params();
        }
        let capped = tt_svd(&dense, &sizes, 0.0, 2).unwrap();
        assert!(capped.max_rank() <= 2);
        assert_eq!(capped.sizes(), sizes.to_vec());
    }

    #[test]
    fn rejects_bad_input() {
        assert!(tt_svd(&[1.0; 5], &[2, 3], 0.1, 3).is_err());
        assert!(tt_svd(&[1.0; 6], &[2, 3], -0.1, 3).is_err());
        assert!(tt_svd(&[1.0; 6], &[2, 3], 0.1, 0).is_err());
        assert!(tt_svd(&[1.0; 6], &[2, 0, 3], 0.1, 3).is_err());
        assert!(matches!(
            tt_svd(&[1.0, f64::NAN, 1.0, 1.0], &[2, 2], 0.1, 3),
            Err(TtError::NonFinite(_))
        ));
        // The zero tensor is representable (rank 1, all zeros).
        let z = tt_svd(&[0.0; 6], &[2, 3], 0.1, 3).unwrap();
        assert!(z.to_dense().iter().all(|&v| v == 0.0));
    }
}
