//! TT rounding (Oseledets 2011, Alg. 2): recompress a TT to a relative accuracy and/or a
//! maximum rank without ever forming the dense tensor.
//!
//! First right-orthogonalise, so that the whole norm sits in core 1 and every truncation
//! of a left unfolding is a truncation of the full tensor's unfolding; then sweep left to
//! right with truncated SVDs, each dropping at most `rel_tol / sqrt(d - 1) * ||A||`. The
//! errors are orthogonal, so the total is at most `rel_tol * ||A||` (unless `max_rank`
//! cuts deeper). Typical use: after `+` or a Hadamard product (ranks add or multiply).

use crate::error::{ensure_arg, Result};
use crate::linalg::{mul, svd_thin, to_vec, truncation_rank, view};
use crate::ortho::right_orthogonalize;
use crate::tensor_train::{Core, TensorTrain};

/// `tt` recompressed so that `||tt - out||_F <= rel_tol * ||tt||_F`, with every rank at
/// most `max_rank` (the cap wins over the tolerance when both cannot hold).
///
/// Cost O(d n r^3) for ranks r: one QR sweep and one SVD sweep of `(r n) x r` matrices.
/// Errors on a negative or non-finite tolerance, `max_rank == 0`, or an SVD failure.
pub fn round(tt: &TensorTrain, rel_tol: f64, max_rank: usize) -> Result<TensorTrain> {
    ensure_arg!(
        rel_tol.is_finite() && rel_tol >= 0.0,
        "relative tolerance {rel_tol} must be finite and >= 0"
    );
    ensure_arg!(max_rank >= 1, "max_rank must be at least 1");
    let d = tt.dim();
    if d == 1 {
        return Ok(tt.clone());
    }
    let mut t = tt.clone();
    right_orthogonalize(&mut t);
    let norm = t.cores()[0].data.iter().map(|v| v * v).sum::<f64>().sqrt();
    if !norm.is_finite() {
        return Err(crate::error::TtError::NonFinite(format!(
            "norm of the tensor train is {norm}"
        )));
    }
    let delta = rel_tol / ((d - 1) as f64).sqrt() * norm;

    let mut cores: Vec<Core> = t.into_cores();
    for k in 0..d - 1 {
        let (r0, n, r1) = (cores[k].r0, cores[k].n, cores[k].r1);
        let (u, s, v) = svd_thin(view(&cores[k].data, r0 * n, r1))?;
        let rk = truncation_rank(&s, delta, max_rank).min(s.len());
        // diag(s) V^T (rk x r1) moves into the next core; the truncated part, orthogonal to
        // what is kept, is the error of this step.
        let mut sv = faer::Mat::<f64>::zeros(rk, r1);
        for j in 0..r1 {
            for (a, &sa) in s.iter().enumerate().take(rk) {
                sv[(a, j)] = sa * v[(j, a)];
            }
        }
        let next = &cores[k + 1];
        let (nn, nr1) = (next.n, next.r1);
        let nd = mul(sv.as_ref(), view(&next.data, next.r0, nn * nr1));
        cores[k] = Core::from_data(r0, n, rk, to_vec(u.as_ref().subcols(0, rk)))?;
        cores[k + 1] = Core::from_data(rk, nn, nr1, to_vec(nd.as_ref()))?;
    }
    TensorTrain::new(cores)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algebra::{add, axpby};
    use crate::tensor_train::tests::{random_tt, rel_err};

    #[test]
    fn rounding_a_sum_of_equal_terms_gives_back_the_ranks() {
        let a = random_tt(&[3, 4, 4, 3], &[3, 4, 3], 21);
        let s = add(&a, &a).unwrap();
        assert_eq!(s.ranks(), vec![1, 6, 8, 6, 1]);
        let r = round(&s, 1e-10, 100).unwrap();
        assert_eq!(r.ranks(), a.ranks());
        let want: Vec<f64> = a.to_dense().iter().map(|v| 2.0 * v).collect();
        assert!(rel_err(&r.to_dense(), &want) < 1e-10);
    }

    #[test]
    fn error_bound_and_rank_cap() {
        // A sum with a small perturbation: rounding may drop it, within the tolerance.
        let a = random_tt(&[4, 4, 4, 4], &[3, 4, 3], 1);
        let b = random_tt(&[4, 4, 4, 4], &[2, 3, 2], 2);
        let s = axpby(1.0, &a, 1e-3, &b).unwrap();
        let dense = s.to_dense();
        for tol in [0.3, 1e-2, 1e-4, 1e-9] {
            let r = round(&s, tol, 100).unwrap();
            let e = rel_err(&r.to_dense(), &dense);
            assert!(e <= tol * (1.0 + 1e-9), "tol {tol}: error {e}");
            assert!(r.max_rank() <= s.max_rank());
        }
        let loose = round(&s, 1e-2, 100).unwrap();
        assert_eq!(loose.ranks(), a.ranks(), "the 1e-3 term is below 1e-2");
        for cap in [1, 2, 3] {
            let r = round(&s, 0.0, cap).unwrap();
            assert!(r.max_rank() <= cap);
        }
        assert!(round(&s, -1.0, 3).is_err());
        assert!(round(&s, 0.1, 0).is_err());
    }

    #[test]
    fn rounds_zero_and_one_dimensional_trains() {
        // Exactly zero (a zero first core): every singular value is 0, ranks collapse to 1.
        let mut z = random_tt(&[3, 3, 3], &[2, 2], 5);
        z.cores_mut()[0].data.fill(0.0);
        let r = round(&z, 1e-8, 10).unwrap();
        assert_eq!(r.max_rank(), 1);
        assert!(r.to_dense().iter().all(|v| v.abs() < 1e-12));
        let one = random_tt(&[5], &[], 3);
        assert_eq!(round(&one, 0.5, 1).unwrap(), one);
    }
}
