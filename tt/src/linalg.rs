//! Thin wrappers over faer for the small dense kernels of TT code (QR, SVD, products).
//!
//! Everything runs with `Par::Seq`: TT matrices are small and skinny, and parallelism is
//! spent on batches of function evaluations instead (measured: faer's rayon path was
//! slower than sequential for 512 x 512 products on 2 cores).

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

use crate::error::{Result, TtError};

/// A column-major view of `data` as an `nrows x ncols` matrix.
pub fn view(data: &[f64], nrows: usize, ncols: usize) -> MatRef<'_, f64> {
    MatRef::from_column_major_slice(data, nrows, ncols)
}

/// The column-major buffer of a matrix.
pub fn to_vec(m: MatRef<'_, f64>) -> Vec<f64> {
    let mut out = Vec::with_capacity(m.nrows() * m.ncols());
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            out.push(m[(i, j)]);
        }
    }
    out
}

/// `a * b`.
pub fn mul(a: MatRef<'_, f64>, b: MatRef<'_, f64>) -> Mat<f64> {
    let mut c = Mat::zeros(a.nrows(), b.ncols());
    matmul(c.as_mut(), Accum::Replace, a, b, 1.0, Par::Seq);
    c
}

/// Thin QR: `a = q r` with `q` of orthonormal columns, `k = min(m, n)` of them.
pub fn qr_thin(a: MatRef<'_, f64>) -> (Mat<f64>, Mat<f64>) {
    let qr = a.qr();
    (qr.compute_thin_Q(), qr.thin_R().to_owned())
}

/// Thin SVD `a = u diag(s) v^T`, singular values non-increasing.
pub fn svd_thin(a: MatRef<'_, f64>) -> Result<(Mat<f64>, Vec<f64>, Mat<f64>)> {
    if a.nrows() == 0 || a.ncols() == 0 {
        return Ok((Mat::zeros(a.nrows(), 0), vec![], Mat::zeros(a.ncols(), 0)));
    }
    let svd = a.thin_svd().map_err(|e| {
        TtError::LinearAlgebra(format!("SVD of a {} x {} matrix: {e:?}", a.nrows(), a.ncols()))
    })?;
    let s: Vec<f64> = (0..svd.S().dim()).map(|i| svd.S()[i]).collect();
    Ok((svd.U().to_owned(), s, svd.V().to_owned()))
}

/// Smallest rank `r` such that dropping singular values beyond `r` leaves a Frobenius
/// error at most `abs_tol` (`sum_{i >= r} s_i^2 <= abs_tol^2`), at least 1, at most `max_rank`.
pub fn truncation_rank(s: &[f64], abs_tol: f64, max_rank: usize) -> usize {
    let mut tail = 0.0;
    let mut r = s.len();
    while r > 1 && tail + s[r - 1] * s[r - 1] <= abs_tol * abs_tol {
        tail += s[r - 1] * s[r - 1];
        r -= 1;
    }
    r.min(max_rank.max(1)).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qr_and_svd_reconstruct() {
        let data: Vec<f64> = (0..12).map(|i| ((i * 7 % 5) as f64) - 1.5).collect();
        let a = view(&data, 4, 3);
        let (q, r) = qr_thin(a);
        let back = mul(q.as_ref(), r.as_ref());
        let (u, s, v) = svd_thin(a).unwrap();
        let mut us = u.clone();
        for j in 0..s.len() {
            for i in 0..us.nrows() {
                us[(i, j)] *= s[j];
            }
        }
        let back2 = mul(us.as_ref(), v.as_ref().transpose());
        for i in 0..4 {
            for j in 0..3 {
                assert!((back[(i, j)] - a[(i, j)]).abs() < 1e-12);
                assert!((back2[(i, j)] - a[(i, j)]).abs() < 1e-12);
            }
        }
        assert!(s.windows(2).all(|w| w[0] >= w[1]));
        assert_eq!(truncation_rank(&[3.0, 1.0, 0.1, 0.01], 0.2, 10), 2);
        assert_eq!(truncation_rank(&[3.0, 1.0, 0.1, 0.01], 0.0, 3), 3);
        assert_eq!(truncation_rank(&[0.0, 0.0], 1.0, 3), 1);
    }
}
