//! Conditioning (paper A.7): fixing the first (or last) variables of a TT, by grid indices
//! or by continuous values, gives the TT of the remaining variables.
//!
//! Fixing a prefix `x_1..x_m` is the row vector `v = P^1(x_1) ... P^m(x_m)` (length `r_m`)
//! folded into core `m + 1`: its slices become `v P^{m+1}_{:, i, :}`, the later cores are
//! shared unchanged (eq. 12). For many prefixes at once (a state batch in TTPI, where the
//! state variables come first), [`prefix_vectors`] writes all row vectors into one flat
//! buffer; the caller then works with `v` and the remaining cores directly.

use crate::error::{ensure_arg, ensure_shape, Result};
use crate::function::{EvalScratch, TtFunction};
use crate::tensor_train::{Core, TensorTrain};

/// The core `(1, n, r1)` whose slice `i` is `v G[:, i, :]`. O(n r0 r1).
fn fold_row(v: &[f64], c: &Core) -> Core {
    let mut out = Core::zeros(1, c.n, c.r1);
    let mut row = vec![0.0; c.r1];
    for i in 0..c.n {
        c.row_times_slice(v, i, &mut row);
        for (b, &x) in row.iter().enumerate() {
            out.data[i + c.n * b] = x;
        }
    }
    out
}

/// The core `(r0, n, 1)` whose slice `i` is `G[:, i, :] u`. O(n r0 r1).
fn fold_col(c: &Core, u: &[f64]) -> Core {
    let mut out = Core::zeros(c.r0, c.n, 1);
    for i in 0..c.n {
        c.slice_times_col(i, u, &mut out.data[c.r0 * i..c.r0 * (i + 1)]);
    }
    out
}

fn check_fix_count(m: usize, d: usize, what: &str) -> Result<()> {
    ensure_shape!(
        m < d,
        "cannot fix {m} {what} of a TT with {d} variables: at least one must remain (use eval for a value)"
    );
    Ok(())
}

/// The TT over variables `m + 1..d` of `tt` with the first `m = prefix.len()` indices
/// fixed. `m = 0` returns a copy. Cost O(m r^2 + n r^2); the later cores are copied.
/// Errors if an index is out of range or `m >= d`.
pub fn condition_on_indices(tt: &TensorTrain, prefix: &[usize]) -> Result<TensorTrain> {
    let m = prefix.len();
    check_fix_count(m, tt.dim(), "leading indices")?;
    let v = tt.prefix_vector(prefix)?;
    let cores = &tt.cores()[m..];
    let mut out = Vec::with_capacity(cores.len());
    out.push(fold_row(&v, &cores[0]));
    out.extend_from_slice(&cores[1..]);
    TensorTrain::new(out)
}

/// The column vector `G_{d-s+1}[:, i, :] ... G_d[:, i, 0]` of a suffix of `s` indices
/// (length `r_{d-s}`). O(s r^2).
pub fn suffix_vector(tt: &TensorTrain, suffix: &[usize]) -> Result<Vec<f64>> {
    let d = tt.dim();
    let s = suffix.len();
    ensure_shape!(s <= d, "suffix of {s} indices for a TT of dimension {d}");
    let mut u = vec![1.0];
    for (c, &i) in tt.cores()[d - s..].iter().zip(suffix).rev() {
        ensure_shape!(i < c.n, "suffix index {i} out of range 0..{}", c.n);
        let mut w = vec![0.0; c.r0];
        c.slice_times_col(i, &u, &mut w);
        u = w;
    }
    Ok(u)
}

/// The TT over variables `1..d-s` of `tt` with the last `s = suffix.len()` indices fixed
/// (`suffix[j]` is the index of variable `d - s + j`). Cost O(s r^2 + n r^2).
pub fn condition_on_suffix_indices(tt: &TensorTrain, suffix: &[usize]) -> Result<TensorTrain> {
    let (d, s) = (tt.dim(), suffix.len());
    check_fix_count(s, d, "trailing indices")?;
    let u = suffix_vector(tt, suffix)?;
    let mut out = tt.cores()[..d - s].to_vec();
    let last = out.pop().expect("d - s >= 1");
    out.push(fold_col(&last, &u));
    TensorTrain::new(out)
}

/// The function of variables `m + 1..d` of `f` with the first `m = x.len()` variables set
/// to the continuous values `x` (interpolated as in [`TtFunction::eval`]); grids and
/// interpolation of the remaining variables are kept. Cost O(m r^2 s + n r^2), s <= 4
/// the stencil size. Errors if `m >= d`.
pub fn condition_on_values(f: &TtFunction, x: &[f64]) -> Result<TtFunction> {
    let m = x.len();
    check_fix_count(m, f.dim(), "leading values")?;
    ensure_arg!(
        x.iter().all(|v| v.is_finite()),
        "conditioning values {x:?} must be finite"
    );
    let v = f.prefix_vector(x)?;
    let cores = &f.tt.cores()[m..];
    let mut out = Vec::with_capacity(cores.len());
    out.push(fold_row(&v, &cores[0]));
    out.extend_from_slice(&cores[1..]);
    TtFunction::new(
        TensorTrain::new(out)?,
        f.grids[m..].to_vec(),
        f.interp[m..].to_vec(),
    )
}

/// The function of variables `1..d-s` of `f` with the last `s = x.len()` variables set to
/// the continuous values `x`. Cost O(s r^2 t + n r^2), t <= 4 the stencil size.
pub fn condition_on_suffix_values(f: &TtFunction, x: &[f64]) -> Result<TtFunction> {
    let (d, s) = (f.dim(), x.len());
    check_fix_count(s, d, "trailing values")?;
    ensure_arg!(
        x.iter().all(|v| v.is_finite()),
        "conditioning values {x:?} must be finite"
    );
    let mut u = vec![1.0];
    for (k, &xk) in (d - s..d).zip(x).rev() {
        let c = &f.tt.cores()[k];
        let mut w = vec![0.0; c.r0];
        let mut tmp = vec![0.0; c.r0];
        for (i, wt) in f.grids[k].stencil(xk, f.interp[k]).pairs() {
            c.slice_times_col(i, &u, &mut tmp);
            w.iter_mut().zip(&tmp).for_each(|(a, b)| *a += wt * b);
        }
        u = w;
    }
    let mut out = f.tt.cores()[..d - s].to_vec();
    let last = out.pop().expect("d - s >= 1");
    out.push(fold_col(&last, &u));
    TtFunction::new(
        TensorTrain::new(out)?,
        f.grids[..d - s].to_vec(),
        f.interp[..d - s].to_vec(),
    )
}

/// The prefix row vectors of many prefixes, `xs` row-major with `m` values per prefix:
/// `out[p * r_m..(p + 1) * r_m]` is the row vector of prefix `p` (`r_m` the rank after
/// variable `m`). See [`prefix_vectors_into`] to reuse the output buffer.
pub fn prefix_vectors(f: &TtFunction, xs: &[f64], m: usize) -> Result<Vec<f64>> {
    ensure_arg!(m >= 1, "prefix length must be at least 1");
    ensure_shape!(
        xs.chunks_exact(m).remainder().is_empty(),
        "{} values are not a whole number of prefixes of length {m}",
        xs.len()
    );
    ensure_shape!(
        m <= f.dim(),
        "prefix length {m} for a function of {} variables",
        f.dim()
    );
    let mut out = vec![0.0; xs.len() / m * f.tt.ranks()[m]];
    prefix_vectors_into(f, xs, m, &mut out)?;
    Ok(out)
}

/// [`prefix_vectors`] into a caller buffer of `xs.len() / m * r_m` values. One scratch for
/// the whole batch, nothing allocated per prefix: O(N m r^2 s), s <= 4 the stencil size.
pub fn prefix_vectors_into(f: &TtFunction, xs: &[f64], m: usize, out: &mut [f64]) -> Result<()> {
    ensure_arg!(m >= 1, "prefix length must be at least 1");
    ensure_shape!(
        m <= f.dim(),
        "prefix length {m} for a function of {} variables",
        f.dim()
    );
    ensure_shape!(
        xs.chunks_exact(m).remainder().is_empty(),
        "{} values are not a whole number of prefixes of length {m}",
        xs.len()
    );
    let r = f.tt.ranks()[m];
    let np = xs.len() / m;
    ensure_shape!(
        out.len() == np * r,
        "output holds {} values, {np} prefixes of rank {r} need {}",
        out.len(),
        np * r
    );
    let mut s = EvalScratch::default();
    for (o, x) in out.chunks_exact_mut(r).zip(xs.chunks_exact(m)) {
        o.copy_from_slice(f.prefix_into(x, &mut s));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::{Grid, Interp};
    use crate::tensor_train::tests::random_tt;
    use crate::tensor_train::unravel;

    fn grids() -> Vec<Grid> {
        vec![
            Grid::uniform(-1.0, 1.0, 4).unwrap(),
            Grid::periodic(0.0, 1.0, 5).unwrap(),
            Grid::discrete(vec![0.0, 1.0, 2.0]).unwrap(),
            Grid::uniform(0.0, 2.0, 4).unwrap(),
        ]
    }

    #[test]
    fn index_conditioning_matches_dense_slices() {
        let sizes = [4, 5, 3, 4];
        let tt = random_tt(&sizes, &[3, 4, 2], 17);
        let dense = tt.to_dense();
        let mut idx = [0; 4];
        for prefix in [vec![], vec![2], vec![3, 1], vec![0, 4, 2]] {
            let c = condition_on_indices(&tt, &prefix).unwrap();
            assert_eq!(c.sizes(), sizes[prefix.len()..].to_vec());
            let cd = c.to_dense();
            let mut seen = 0;
            for (l, &v) in dense.iter().enumerate() {
                unravel(l, &sizes, &mut idx);
                if idx[..prefix.len()] == prefix[..] {
                    assert!((cd[seen] - v).abs() < 1e-12);
                    seen += 1;
                }
            }
            assert_eq!(seen, cd.len());
        }
        for suffix in [vec![1], vec![2, 3], vec![4, 0, 1]] {
            let c = condition_on_suffix_indices(&tt, &suffix).unwrap();
            let m = 4 - suffix.len();
            let cd = c.to_dense();
            let mut seen = 0;
            for (l, &v) in dense.iter().enumerate() {
                unravel(l, &sizes, &mut idx);
                if idx[m..] == suffix[..] {
                    assert!((cd[seen] - v).abs() < 1e-12);
                    seen += 1;
                }
            }
            assert_eq!(seen, cd.len());
        }
        assert!(condition_on_indices(&tt, &[0, 0, 0, 0]).is_err());
        assert!(condition_on_indices(&tt, &[4]).is_err());
        assert!(condition_on_suffix_indices(&tt, &[9]).is_err());
    }

    #[test]
    fn value_conditioning_matches_full_evaluation() {
        let tt = random_tt(&[4, 5, 3, 4], &[3, 4, 2], 23);
        for interp in [Interp::Linear, Interp::Cubic] {
            let f = TtFunction::with_interp(tt.clone(), grids(), interp).unwrap();
            let pts = [
                [-0.3, 0.77, 1.0, 1.3],
                [0.9, 0.05, 2.0, 0.1],
                [-1.0, 0.5, 0.0, 2.0],
            ];
            for x in pts {
                let full = f.eval(&x).unwrap();
                for m in 1..4 {
                    let c = condition_on_values(&f, &x[..m]).unwrap();
                    assert_eq!(c.dim(), 4 - m);
                    assert!((c.eval(&x[m..]).unwrap() - full).abs() < 1e-12);
                    let s = condition_on_suffix_values(&f, &x[4 - m..]).unwrap();
                    assert!((s.eval(&x[..4 - m]).unwrap() - full).abs() < 1e-12);
                }
            }
            assert!(condition_on_values(&f, &[0.0; 4]).is_err());
            assert!(condition_on_values(&f, &[f64::NAN]).is_err());
        }
    }

    #[test]
    fn batched_prefix_vectors_match_single_ones() {
        let tt = random_tt(&[4, 5, 3, 4], &[3, 4, 2], 29);
        let f = TtFunction::with_interp(tt, grids(), Interp::Cubic).unwrap();
        let m = 2;
        let xs: Vec<f64> = (0..7)
            .flat_map(|p| [-1.0 + 0.3 * p as f64, 0.13 * p as f64])
            .collect();
        let out = prefix_vectors(&f, &xs, m).unwrap();
        assert_eq!(out.len(), 7 * 4);
        for (p, x) in xs.chunks_exact(m).enumerate() {
            let v = f.prefix_vector(x).unwrap();
            assert_eq!(&out[p * 4..(p + 1) * 4], &v[..]);
        }
        assert!(prefix_vectors(&f, &xs[..3], m).is_err());
        assert!(prefix_vectors(&f, &xs, 0).is_err());
        assert!(prefix_vectors(&f, &xs[..10], 5).is_err());
        let mut small = vec![0.0; 3];
        assert!(prefix_vectors_into(&f, &xs, m, &mut small).is_err());
    }
}
