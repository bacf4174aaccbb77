//! Left and right orthogonalisation of a TT by sweeps of thin QR.
//!
//! After [`right_orthogonalize`], cores 2..d have orthonormal rows in their right
//! unfolding (`G_k G_k^T = I`), so the whole norm sits in core 1. TTGO and sampling need
//! this: the partial contraction's norm then equals the norm of the completed tensor.
//! Cost O(d n r^3). Ranks can only shrink (to `min(r0, n r1)`), never grow.

use faer::Mat;

use crate::linalg::{mul, qr_thin, to_vec, view};
use crate::tensor_train::{Core, TensorTrain};

/// Makes cores `0..d-1` left-orthogonal (`G_k^T G_k = I` on the left unfolding); the
/// last core carries the norm. The tensor is unchanged.
pub fn left_orthogonalize(tt: &mut TensorTrain) {
    let d = tt.dim();
    for k in 0..d - 1 {
        let c = &tt.cores()[k];
        let (r0, n, r1) = (c.r0, c.n, c.r1);
        let (q, r) = qr_thin(view(&c.data, r0 * n, r1));
        let rk = q.ncols();
        let next = &tt.cores()[k + 1];
        let nd = mul(r.as_ref(), view(&next.data, next.r0, next.n * next.r1));
        let (nn, nr1) = (next.n, next.r1);
        let cores = tt.cores_mut();
        cores[k] = Core {
            r0,
            n,
            r1: rk,
            data: to_vec(q.as_ref()),
        };
        cores[k + 1] = Core {
            r0: rk,
            n: nn,
            r1: nr1,
            data: to_vec(nd.as_ref()),
        };
    }
}

/// Makes cores `1..d` right-orthogonal; the first core carries the norm. The tensor is
/// unchanged.
pub fn right_orthogonalize(tt: &mut TensorTrain) {
    let d = tt.dim();
    for k in (1..d).rev() {
        let c = &tt.cores()[k];
        let (r0, n, r1) = (c.r0, c.n, c.r1);
        // G = R^T Q^T with G^T = Q R.
        let gt: Mat<f64> = view(&c.data, r0, n * r1).transpose().to_owned();
        let (q, r) = qr_thin(gt.as_ref());
        let rk = q.ncols();
        let prev = &tt.cores()[k - 1];
        let pd = mul(
            view(&prev.data, prev.r0 * prev.n, prev.r1),
            r.as_ref().transpose(),
        );
        let (pr0, pn) = (prev.r0, prev.n);
        let cores = tt.cores_mut();
        cores[k] = Core {
            r0: rk,
            n,
            r1,
            data: to_vec(q.as_ref().transpose()),
        };
        cores[k - 1] = Core {
            r0: pr0,
            n: pn,
            r1: rk,
            data: to_vec(pd.as_ref()),
        };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_train::tests::random_tt;

    fn max_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    #[test]
    fn orthogonalisation_keeps_tensor_and_makes_cores_orthonormal() {
        let tt = random_tt(&[3, 4, 5, 2], &[3, 6, 2], 9);
        let dense = tt.to_dense();
        let mut r = tt.clone();
        right_orthogonalize(&mut r);
        assert!(max_diff(&r.to_dense(), &dense) < 1e-10);
        for c in &r.cores()[1..] {
            let g = view(&c.data, c.r0, c.n * c.r1);
            let ggt = mul(g, g.transpose());
            for i in 0..c.r0 {
                for j in 0..c.r0 {
                    assert!((ggt[(i, j)] - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
                }
            }
        }
        // Rank 6 between modes 2 and 3 exceeds 4 * 3 = 12? No, but rank 3 at the first
        // bond is capped by n_1 = 3, and the last bond by n_4 = 2.
        assert!(r.ranks().iter().zip(tt.ranks()).all(|(a, b)| *a <= b));
        let mut l = tt.clone();
        left_orthogonalize(&mut l);
        assert!(max_diff(&l.to_dense(), &dense) < 1e-10);
        for c in &l.cores()[..3] {
            let g = view(&c.data, c.r0 * c.n, c.r1);
            let gtg = mul(g.transpose(), g);
            for i in 0..c.r1 {
                assert!((gtg[(i, i)] - 1.0).abs() < 1e-12);
            }
        }
    }
}
