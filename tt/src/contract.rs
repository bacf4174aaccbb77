//! Contractions: inner products, norms, sums and marginals, all by sequential sweeps
//! over the cores (never Kronecker-product cores, never the dense tensor).
//!
//! The scalar results are tracked on a log scale: after each core the running matrix or
//! vector is divided by its largest entry and the logarithm of that factor accumulated,
//! so a TT of d = 40 cores with entries ~1e10 (a norm ~1e420) or ~1e-10 neither overflows
//! nor underflows. [`dot`], [`norm`] and [`sum`] are the exponentiated forms and overflow
//! to infinity (or underflow to zero) exactly when the true value is out of `f64` range.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::error::{ensure_arg, ensure_shape, Result, TtError};
use crate::linalg::{mul, qr_thin, to_vec, view};
use crate::tensor_train::{Core, TensorTrain};

/// `out = a * b` into a caller buffer of `a.nrows() * b.ncols()` values (column-major, no
/// padding, so the result can be reinterpreted as another unfolding without a copy).
fn mul_into(out: &mut [f64], a: MatRef<'_, f64>, b: MatRef<'_, f64>) {
    let c = MatMut::from_column_major_slice_mut(out, a.nrows(), b.ncols());
    matmul(c, Accum::Replace, a, b, 1.0, Par::Seq);
}

/// Divides `v` by its largest absolute entry and returns the natural log of that entry;
/// `None` if `v` is all zeros. Errors on a non-finite entry.
fn renormalize(v: &mut [f64]) -> Result<Option<f64>> {
    let m = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    if !m.is_finite() || v.iter().any(|x| x.is_nan()) {
        return Err(TtError::NonFinite(format!("contraction reached {m}")));
    }
    if m == 0.0 {
        return Ok(None);
    }
    v.iter_mut().for_each(|x| *x /= m);
    Ok(Some(m.ln()))
}

/// `(sign, ln |<a, b>|)` for the inner product `<a, b> = sum_i a_i b_i`; `(0.0, -inf)` when
/// it is exactly zero. The sweep keeps the `r_a x r_b` matrix
/// `W_k = sum_i A_k[:, i, :]^T W_{k-1} B_k[:, i, :]`, renormalised after every core.
///
/// Cost O(d n (r_a^2 r_b + r_a r_b^2)), memory O(n r_a r_b). Errors unless the sizes agree.
pub fn dot_log(a: &TensorTrain, b: &TensorTrain) -> Result<(f64, f64)> {
    ensure_shape!(
        a.sizes() == b.sizes(),
        "inner product of TTs with sizes {:?} and {:?}",
        a.sizes(),
        b.sizes()
    );
    let mut w = vec![1.0];
    let mut tmp = Vec::new();
    let mut log = 0.0;
    for (ca, cb) in a.cores().iter().zip(b.cores()) {
        let n = ca.n;
        // X = W B (r_a0 x n r_b1), read again as the left unfolding (r_a0 n) x r_b1.
        tmp.resize(ca.r0 * n * cb.r1, 0.0);
        mul_into(&mut tmp, view(&w, ca.r0, cb.r0), view(&cb.data, cb.r0, n * cb.r1));
        // W' = A_left^T X (r_a1 x r_b1).
        let mut next = vec![0.0; ca.r1 * cb.r1];
        mul_into(
            &mut next,
            view(&ca.data, ca.r0 * n, ca.r1).transpose(),
            view(&tmp, ca.r0 * n, cb.r1),
        );
        match renormalize(&mut next)? {
            Some(l) => log += l,
            None => return Ok((0.0, f64::NEG_INFINITY)),
        }
        w = next;
    }
    Ok((w[0].signum(), log + w[0].abs().ln()))
}

/// The inner product `<a, b>`; `±inf` if it is out of `f64` range. Cost as [`dot_log`].
pub fn dot(a: &TensorTrain, b: &TensorTrain) -> Result<f64> {
    let (s, l) = dot_log(a, b)?;
    Ok(if s == 0.0 { 0.0 } else { s * l.exp() })
}

/// `ln ||a||_F`; `-inf` for the zero tensor (and for a tensor with non-finite entries,
/// which has no norm, `NaN`).
///
/// Computed by a left-to-right QR sweep (`Q_1 ... Q_k R_k G_{k+1} ... G_d` with
/// left-orthogonal `Q`s has the norm of `R_k G_{k+1} ... G_d`), renormalising `R_k` at every
/// step. Unlike `sqrt(<a, a>)` this stays accurate to machine precision relative to the
/// norm of the terms when they cancel (e.g. the norm of `a - round(a)`), where the Gram
/// sweep only gets `sqrt(eps)`. Cost O(d n r^3).
pub fn log_norm(a: &TensorTrain) -> f64 {
    let d = a.dim();
    let mut carry = vec![1.0];
    let mut m = 1;
    let mut log = 0.0;
    for (k, c) in a.cores().iter().enumerate() {
        // carry (m x r0) times the core's right unfolding, read as (m n) x r1.
        let mut g = vec![0.0; m * c.n * c.r1];
        mul_into(&mut g, view(&carry, m, c.r0), view(&c.data, c.r0, c.n * c.r1));
        if k == d - 1 {
            let f = g.iter().map(|x| x * x).sum::<f64>().sqrt();
            return log + f.ln();
        }
        let (_, r) = qr_thin(view(&g, m * c.n, c.r1));
        let mut rv = to_vec(r.as_ref());
        m = r.nrows();
        match renormalize(&mut rv) {
            Ok(Some(l)) => log += l,
            Ok(None) => return f64::NEG_INFINITY,
            Err(_) => return f64::NAN,
        }
        carry = rv;
    }
    unreachable!("a tensor train has at least one core")
}

/// `||a||_F`; `inf` if it is out of `f64` range. Cost as [`log_norm`].
pub fn norm(a: &TensorTrain) -> f64 {
    log_norm(a).exp()
}

/// `(sign, ln |S|)` for the weighted sum `S = sum_i w_1[i_1] ... w_d[i_d] a_i`: one weight
/// vector per variable (e.g. quadrature weights). Cost O(d n r^2). Errors unless there
/// are `d` weight vectors of the mode sizes.
pub fn sum_weighted_log(a: &TensorTrain, weights: &[&[f64]]) -> Result<(f64, f64)> {
    ensure_shape!(
        weights.len() == a.dim(),
        "{} weight vectors for a TT of dimension {}",
        weights.len(),
        a.dim()
    );
    for (k, (w, c)) in weights.iter().zip(a.cores()).enumerate() {
        ensure_shape!(
            w.len() == c.n,
            "weights of variable {k} have length {}, size is {}",
            w.len(),
            c.n
        );
    }
    sum_log_with(a, |k, i| weights[k][i])
}

fn sum_log_with(a: &TensorTrain, w: impl Fn(usize, usize) -> f64) -> Result<(f64, f64)> {
    let mut v = vec![1.0];
    let mut log = 0.0;
    for (k, c) in a.cores().iter().enumerate() {
        let mut next = vec![0.0; c.r1];
        for i in 0..c.n {
            c.row_times_slice_acc(&v, i, w(k, i), &mut next);
        }
        match renormalize(&mut next)? {
            Some(l) => log += l,
            None => return Ok((0.0, f64::NEG_INFINITY)),
        }
        v = next;
    }
    Ok((v[0].signum(), log + v[0].abs().ln()))
}

/// The weighted sum of [`sum_weighted_log`], exponentiated.
pub fn sum_weighted(a: &TensorTrain, weights: &[&[f64]]) -> Result<f64> {
    let (s, l) = sum_weighted_log(a, weights)?;
    Ok(if s == 0.0 { 0.0 } else { s * l.exp() })
}

/// `(sign, ln |sum of all entries|)`; `(0.0, -inf)` for a zero sum, `(NaN, NaN)` if a core
/// holds a non-finite value. Cost O(d n r^2).
pub fn sum_log(a: &TensorTrain) -> (f64, f64) {
    // Unit weights keep every intermediate finite for a finite TT; only NaN/inf cores fail.
    sum_log_with(a, |_, _| 1.0).unwrap_or((f64::NAN, f64::NAN))
}

/// The sum of all entries (`NaN` if a core holds a non-finite value). Cost O(d n r^2).
pub fn sum(a: &TensorTrain) -> f64 {
    let (s, l) = sum_log(a);
    if s == 0.0 {
        0.0
    } else {
        s * l.exp()
    }
}

/// The marginal TT: `vars` summed out (unit weights), the remaining variables kept in
/// their order. See [`sum_over_weighted`].
pub fn sum_over(a: &TensorTrain, vars: &[usize]) -> Result<TensorTrain> {
    sum_over_with(a, vars, |_, _| 1.0)
}

/// The TT over the variables not in `vars` of `sum_{i_v, v in vars} prod_v w_v[i_v] a_i`,
/// with `weights[j]` the weights of variable `vars[j]` (e.g. quadrature weights for an
/// integral). `vars` may come in any order but without repeats.
///
/// Summing every variable is refused (a TT has at least one variable): use [`sum`] or
/// [`sum_weighted`] for the scalar. Each summed core becomes an `r0 x r1` matrix, each run of
/// them is multiplied out and folded into the next kept core (into the previous one for a
/// trailing run), so ranks are those of the kept bonds; follow with [`crate::round`] if
/// needed. Not log-scaled: the marginal's entries must be in `f64` range.
/// Cost O(d n r^2 + d r^3).
pub fn sum_over_weighted(a: &TensorTrain, vars: &[usize], weights: &[&[f64]]) -> Result<TensorTrain> {
    ensure_shape!(
        weights.len() == vars.len(),
        "{} weight vectors for {} summed variables",
        weights.len(),
        vars.len()
    );
    for (j, &v) in vars.iter().enumerate() {
        ensure_shape!(v < a.dim(), "variable {v} out of range 0..{}", a.dim());
        let n = a.cores()[v].n;
        ensure_shape!(
            weights[j].len() == n,
            "weights of variable {v} have length {}, size is {n}",
            weights[j].len()
        );
    }
    sum_over_with(a, vars, |v, i| {
        let j = vars.iter().position(|&x| x == v).expect("summed variable");
        weights[j][i]
    })
}

fn sum_over_with(a: &TensorTrain, vars: &[usize], w: impl Fn(usize, usize) -> f64) -> Result<TensorTrain> {
    let d = a.dim();
    let mut summed = vec![false; d];
    for &v in vars {
        ensure_shape!(v < d, "variable {v} out of range 0..{d}");
        ensure_arg!(!summed[v], "variable {v} is listed twice");
        summed[v] = true;
    }
    ensure_arg!(
        vars.len() < d,
        "summing all {d} variables leaves no tensor; use sum or sum_weighted for the scalar"
    );
    let mut out: Vec<Core> = Vec::with_capacity(d - vars.len());
    // Product of the summed matrices since the last kept core: (rows x cols) column-major.
    let mut pending: Option<(Vec<f64>, usize, usize)> = None;
    for (k, c) in a.cores().iter().enumerate() {
        if summed[k] {
            let mut m = vec![0.0; c.r0 * c.r1];
            for b in 0..c.r1 {
                for i in 0..c.n {
                    let wi = w(k, i);
                    let col = &c.data[c.r0 * (i + c.n * b)..c.r0 * (i + c.n * b + 1)];
                    for (x, &g) in m[c.r0 * b..c.r0 * (b + 1)].iter_mut().zip(col) {
                        *x += wi * g;
                    }
                }
            }
            pending = Some(match pending.take() {
                None => (m, c.r0, c.r1),
                Some((p, pr, _)) => {
                    let mut q = vec![0.0; pr * c.r1];
                    mul_into(&mut q, view(&p, pr, c.r0), view(&m, c.r0, c.r1));
                    (q, pr, c.r1)
                }
            });
        } else {
            let core = match pending.take() {
                None => c.clone(),
                Some((p, pr, _)) => {
                    let mut g = vec![0.0; pr * c.n * c.r1];
                    mul_into(&mut g, view(&p, pr, c.r0), view(&c.data, c.r0, c.n * c.r1));
                    Core::from_data(pr, c.n, c.r1, g)?
                }
            };
            out.push(core);
        }
    }
    if let Some((p, pr, pc)) = pending {
        // Trailing run: fold into the last kept core from the right (pc == 1).
        let last = out.last_mut().expect("at least one kept variable");
        let g = mul(view(&last.data, last.r0 * last.n, pr), view(&p, pr, pc));
        *last = Core::from_data(last.r0, last.n, pc, to_vec(g.as_ref()))?;
    }
    TensorTrain::new(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::algebra::{hadamard, sub};
    use crate::tensor_train::tests::random_tt;
    use crate::tensor_train::unravel;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    #[test]
    fn dot_norm_sum_match_dense() {
        for (d, seed) in [(1, 1), (2, 2), (3, 3), (5, 4)] {
            let sizes: Vec<usize> = (0..d).map(|k| 2 + (k % 3)).collect();
            let a = random_tt(&sizes, &vec![3; d - 1], seed);
            let b = random_tt(&sizes, &vec![2; d - 1], seed + 10);
            let (da, db) = (a.to_dense(), b.to_dense());
            let want: f64 = da.iter().zip(&db).map(|(x, y)| x * y).sum();
            assert!(close(dot(&a, &b).unwrap(), want, 1e-12));
            let (s, l) = dot_log(&a, &b).unwrap();
            assert!(close(s * l.exp(), want, 1e-12));
            let nn: f64 = da.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(close(norm(&a), nn, 1e-12));
            assert!(close(log_norm(&a), nn.ln(), 1e-12));
            assert!(close(sum(&a), da.iter().sum(), 1e-12));
            let ws: Vec<Vec<f64>> = sizes
                .iter()
                .map(|&n| (0..n).map(|i| 0.5 + i as f64).collect())
                .collect();
            let wr: Vec<&[f64]> = ws.iter().map(|v| v.as_slice()).collect();
            let mut idx = vec![0; d];
            let want: f64 = (0..da.len())
                .map(|l| {
                    unravel(l, &sizes, &mut idx);
                    da[l] * idx.iter().enumerate().map(|(k, &i)| ws[k][i]).product::<f64>()
                })
                .sum();
            assert!(close(sum_weighted(&a, &wr).unwrap(), want, 1e-12));
            // Hadamard then sum is the inner product.
            assert!(close(
                sum(&hadamard(&a, &b).unwrap()),
                dot(&a, &b).unwrap(),
                1e-12
            ));
        }
        let a = random_tt(&[2, 3], &[2], 1);
        assert!(dot(&a, &random_tt(&[3, 2], &[2], 1)).is_err());
        assert!(sum_weighted(&a, &[&[1.0, 1.0]]).is_err());
    }

    #[test]
    fn norm_of_a_difference_is_accurate_and_zero_is_handled() {
        let a = random_tt(&[3, 4, 3], &[3, 3], 8);
        assert!(norm(&sub(&a, &a).unwrap()) < 1e-13 * norm(&a));
        let mut z = a.clone();
        z.cores_mut()[1].data.fill(0.0);
        assert_eq!(log_norm(&z), f64::NEG_INFINITY);
        assert_eq!(norm(&z), 0.0);
        assert_eq!(dot_log(&z, &a).unwrap(), (0.0, f64::NEG_INFINITY));
        assert_eq!(sum(&z), 0.0);
    }

    #[test]
    fn forty_variables_neither_overflow_nor_underflow() {
        let sizes = vec![10; 40];
        let c = TensorTrain::constant(&sizes, 10.0).unwrap();
        // ||c|| = 10 * sqrt(10^40) = 1e21, the entry sum 10 * 10^40.
        assert!(close(log_norm(&c), 21.0 * 10f64.ln(), 1e-13));
        assert!(close(norm(&c), 1e21, 1e-12));
        assert!(close(sum_log(&c).1, 41.0 * 10f64.ln(), 1e-13));
        for scale in [1e10, 1e-10] {
            let mut big = c.clone();
            for core in big.cores_mut() {
                core.data.fill(scale);
            }
            // Entries scale^40 (1e400 or 1e-400: out of f64 range), norm scale^40 * 1e20.
            let want = 40.0 * scale.ln() + 20.0 * 10f64.ln();
            assert!(close(log_norm(&big), want, 1e-13), "{} vs {want}", log_norm(&big));
            let (s, l) = dot_log(&big, &big).unwrap();
            assert_eq!(s, 1.0);
            assert!(close(l, 2.0 * want, 1e-13));
        }
        // A random rank-3 train: scaling every core by 1e10 shifts ln norm by 40 ln 1e10,
        // and flipping one core's sign flips the inner product's sign.
        let a = random_tt(&sizes, &[3; 39], 5);
        let mut s = a.clone();
        for core in s.cores_mut() {
            core.data.iter_mut().for_each(|x| *x *= 1e10);
        }
        assert!(close(log_norm(&s), log_norm(&a) + 400.0 * 10f64.ln(), 1e-12));
        let (sa, la) = dot_log(&a, &s).unwrap();
        let mut neg = s.clone();
        neg.cores_mut()[7].data.iter_mut().for_each(|x| *x = -*x);
        let (sn, ln) = dot_log(&a, &neg).unwrap();
        assert_eq!(sa, 1.0);
        assert_eq!(sn, -1.0);
        assert!(close(la, 2.0 * log_norm(&a) + 400.0 * 10f64.ln(), 1e-12));
        assert!(close(ln, la, 1e-12));
    }

    #[test]
    fn marginals_match_dense() {
        let sizes = [2, 3, 4, 3, 2];
        let a = random_tt(&sizes, &[2, 3, 3, 2], 13);
        let da = a.to_dense();
        let ws: Vec<Vec<f64>> = sizes
            .iter()
            .map(|&n| (0..n).map(|i| 1.0 + 0.25 * i as f64).collect())
            .collect();
        for vars in [
            vec![0],
            vec![4],
            vec![1, 3],
            vec![0, 1],
            vec![3, 4],
            vec![4, 0, 2],
            vec![0, 1, 2, 3],
        ] {
            let wr: Vec<&[f64]> = vars.iter().map(|&v| ws[v].as_slice()).collect();
            let m = sum_over_weighted(&a, &vars, &wr).unwrap();
            let u = sum_over(&a, &vars).unwrap();
            let kept: Vec<usize> = (0..5).filter(|k| !vars.contains(k)).collect();
            let ksizes: Vec<usize> = kept.iter().map(|&k| sizes[k]).collect();
            assert_eq!(m.sizes(), ksizes);
            let (mut want, mut want_u) = (
                vec![0.0; ksizes.iter().product()],
                vec![0.0; ksizes.iter().product()],
            );
            let mut idx = [0; 5];
            for (l, &v) in da.iter().enumerate() {
                unravel(l, &sizes, &mut idx);
                let t = kept.iter().fold(0, |t, &k| t * sizes[k] + idx[k]);
                let w: f64 = vars.iter().map(|&k| ws[k][idx[k]]).product();
                want[t] += w * v;
                want_u[t] += v;
            }
            for (x, y) in m.to_dense().iter().zip(&want) {
                assert!(close(*x, *y, 1e-12), "vars {vars:?}");
            }
            for (x, y) in u.to_dense().iter().zip(&want_u) {
                assert!(close(*x, *y, 1e-12), "vars {vars:?}");
            }
        }
        assert!(sum_over(&a, &[0, 1, 2, 3, 4]).is_err());
        assert!(sum_over(&a, &[1, 1]).is_err());
        assert!(sum_over(&a, &[5]).is_err());
        assert!(sum_over_weighted(&a, &[1], &[&[1.0; 2]]).is_err());
    }
}
