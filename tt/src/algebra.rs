//! Element-wise algebra on TTs: sum, difference, scaling, scalar shift, Hadamard product.
//!
//! Ranks add under `+` and multiply under the Hadamard product; follow with
//! [`crate::round`] to compress. All operations need equal mode sizes.

use crate::error::{ensure_shape, Result};
use crate::tensor_train::{Core, TensorTrain};

fn check_same_sizes(a: &TensorTrain, b: &TensorTrain) -> Result<()> {
    ensure_shape!(
        a.sizes() == b.sizes(),
        "mode sizes {:?} and {:?} differ",
        a.sizes(),
        b.sizes()
    );
    Ok(())
}

/// `alpha * a + beta * b`. Ranks `r_a + r_b` (inner bonds). O(d n (r_a + r_b)^2) memory.
pub fn axpby(alpha: f64, a: &TensorTrain, beta: f64, b: &TensorTrain) -> Result<TensorTrain> {
    check_same_sizes(a, b)?;
    let d = a.dim();
    let mut cores = Vec::with_capacity(d);
    for k in 0..d {
        let (ca, cb) = (&a.cores()[k], &b.cores()[k]);
        let n = ca.n;
        if d == 1 {
            cores.push(Core::from_fn(1, n, 1, |_, i, _| {
                alpha * ca.at(0, i, 0) + beta * cb.at(0, i, 0)
            }));
            continue;
        }
        let first = k == 0;
        let last = k == d - 1;
        let r0 = if first { 1 } else { ca.r0 + cb.r0 };
        let r1 = if last { 1 } else { ca.r1 + cb.r1 };
        // Scale the first core so the coefficients enter once.
        let (sa, sb) = if first { (alpha, beta) } else { (1.0, 1.0) };
        cores.push(Core::from_fn(r0, n, r1, |x, i, y| {
            // Block position of (x, y): A block at (x < ra0 or first) and (y < ra1 or last).
            let (xa, xb) = if first {
                (Some(0), Some(0))
            } else if x < ca.r0 {
                (Some(x), None)
            } else {
                (None, Some(x - ca.r0))
            };
            let (ya, yb) = if last {
                (Some(0), Some(0))
            } else if y < ca.r1 {
                (Some(y), None)
            } else {
                (None, Some(y - ca.r1))
            };
            let mut v = 0.0;
            if let (Some(p), Some(q)) = (xa, ya) {
                v += sa * ca.at(p, i, q);
            }
            if let (Some(p), Some(q)) = (xb, yb) {
                v += sb * cb.at(p, i, q);
            }
            v
        }));
    }
    TensorTrain::new(cores)
}

/// `a + b`.
pub fn add(a: &TensorTrain, b: &TensorTrain) -> Result<TensorTrain> {
    axpby(1.0, a, 1.0, b)
}

/// `a - b`.
pub fn sub(a: &TensorTrain, b: &TensorTrain) -> Result<TensorTrain> {
    axpby(1.0, a, -1.0, b)
}

/// `alpha * a`, by scaling the first core. O(n r).
pub fn scale(a: &TensorTrain, alpha: f64) -> TensorTrain {
    let mut t = a.clone();
    t.cores_mut()[0].data.iter_mut().for_each(|x| *x *= alpha);
    t
}

/// `a + c` for a scalar `c`: one extra rank on every bond.
pub fn add_scalar(a: &TensorTrain, c: f64) -> TensorTrain {
    let ones = TensorTrain::constant(&a.sizes(), c).expect("sizes of a valid TT");
    add(a, &ones).expect("same sizes")
}

/// Element-wise product. Ranks multiply: `r_a * r_b`. Slices are Kronecker products,
/// bond index `p + r_a * q` for `(p, q)`. O(d n r_a^2 r_b^2).
pub fn hadamard(a: &TensorTrain, b: &TensorTrain) -> Result<TensorTrain> {
    check_same_sizes(a, b)?;
    let cores = a
        .cores()
        .iter()
        .zip(b.cores())
        .map(|(ca, cb)| {
            Core::from_fn(ca.r0 * cb.r0, ca.n, ca.r1 * cb.r1, |x, i, y| {
                ca.at(x % ca.r0, i, y % ca.r1) * cb.at(x / ca.r0, i, y / ca.r1)
            })
        })
        .collect();
    TensorTrain::new(cores)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_train::tests::random_tt;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-10 * (1.0 + y.abs()))
    }

    #[test]
    fn algebra_matches_dense_identities() {
        for d in [1, 2, 4] {
            let sizes: Vec<usize> = (0..d).map(|k| 2 + k).collect();
            let ra: Vec<usize> = (1..d).map(|k| 1 + k % 3).collect();
            let rb: Vec<usize> = (1..d).map(|k| 2 + k % 2).collect();
            let a = random_tt(&sizes, &ra, 1);
            let b = random_tt(&sizes, &rb, 2);
            let (da, db) = (a.to_dense(), b.to_dense());
            let want: Vec<f64> = da.iter().zip(&db).map(|(x, y)| 2.0 * x - 0.5 * y).collect();
            assert!(close(&axpby(2.0, &a, -0.5, &b).unwrap().to_dense(), &want));
            let want: Vec<f64> = da.iter().zip(&db).map(|(x, y)| x * y).collect();
            assert!(close(&hadamard(&a, &b).unwrap().to_dense(), &want));
            let want: Vec<f64> = da.iter().map(|x| x + 3.25).collect();
            assert!(close(&add_scalar(&a, 3.25).to_dense(), &want));
            let want: Vec<f64> = da.iter().map(|x| -x).collect();
            assert!(close(&scale(&a, -1.0).to_dense(), &want));
            assert!(sub(&a, &a).unwrap().to_dense().iter().all(|x| x.abs() < 1e-12));
        }
        let a = random_tt(&[2, 3], &[2], 1);
        let b = random_tt(&[2, 4], &[2], 1);
        assert!(add(&a, &b).is_err());
    }
}
