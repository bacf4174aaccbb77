//! Interpolation on fixed pivots: the TCI TT form of a new function through the index sets
//! of an earlier cross, with no pivot search.
//!
//! Why: a sequence of similar functions (the Bellman backups of one policy evaluation)
//! needs a pivot search only now and then; between searches the old skeleton fits the
//! next function at a fraction of the cost. A full 2-site cross visits `O(sweeps d n^2 r^2)`
//! entries (rook-searched); the skeleton needs only the `sum_k r_{k-1} n_k r_k` fibre
//! entries and the `sum_k r_k^2` pivot-matrix entries, and always the same ones, so a
//! caller may cache per-index work (a policy's actions) across the sequence.

use super::cache::Cache;
use super::sweep::build_tt;
use super::Pivots;
use crate::error::{Result, TtError};
use crate::tensor_train::{Core, TensorTrain};

/// `f` interpolated on `pivots` (from [`super::cross`] on the same `sizes`): cores
/// `T_k P_k^{-1}`, exact at the pivot fibres. Returns the TT and the number of (unique)
/// evaluations. Cost: at most `sum_k r_{k-1} n_k r_k + r_k^2` evaluations and
/// `O(d n r^3)` arithmetic. Errors: pivots that do not fit `sizes`, a singular pivot
/// matrix (`f` vanishes on a pivot set: rerun a full cross), `NonFinite` values, `f`'s own.
pub fn interpolate<F>(sizes: &[usize], f: F, pivots: &Pivots) -> Result<(TensorTrain, usize)>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    pivots.validate(sizes)?;
    let mut cache = Cache::new(sizes, f);
    if sizes.len() == 1 {
        let n = sizes[0];
        let keys: Vec<u128> = (0..n).map(|i| cache.keys.single(0, i)).collect();
        let mut data = vec![0.0; n];
        cache.fetch(&keys, |e, buf| buf[0] = e as u32, &mut data)?;
        let tt = TensorTrain::new(vec![Core::from_data(1, n, 1, data)?])?;
        return Ok((tt, cache.evals()));
    }
    let tt = build_tt(pivots, &mut cache)?;
    if cache.max_abs() == 0.0 {
        return Err(TtError::ZeroFunction);
    }
    Ok((tt, cache.evals()))
}
