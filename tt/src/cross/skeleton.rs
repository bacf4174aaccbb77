//! Interpolation on fixed pivots: the TCI TT form of a new function through the index sets
//! of an earlier cross, with no pivot search.
//!
//! Why: a sequence of similar functions (the Bellman backups of one policy evaluation)
//! needs a pivot search only now and then; between searches the old skeleton fits the
//! next function at a fraction of the cost. A full 2-site cross visits `O(sweeps d n^2 r^2)`
//! entries (rook-searched); the skeleton needs only the `sum_k r_{k-1} n_k r_k` fibre
//! entries and the `sum_k r_k^2` pivot-matrix entries, and always the same ones, so a
//! caller may cache per-index work (a policy's actions) across the sequence. Whether the
//! old skeleton still fits is for the caller to judge from the hold-out error, measured
//! exactly as [`super::cross`] measures its own.

use super::cache::Cache;
use super::sweep::{build_tt, holdout_error, sample, single_variable};
use super::Pivots;
use crate::error::{Result, TtError};
use crate::rng::Rng;
use crate::tensor_train::TensorTrain;

/// The result of [`interpolate`].
#[derive(Clone, Debug)]
pub struct Skeleton {
    /// The interpolant (TCI TT form, exact at the pivot fibres).
    pub tt: TensorTrain,
    /// Unique evaluations of `f`, hold-out points included.
    pub evals: usize,
    /// Calls of `f` (rounds, as [`super::CrossResult::calls`]).
    pub calls: usize,
    /// Relative RMS error on the hold-out points (`None` when `holdout == 0`).
    pub holdout_error: Option<f64>,
}

/// `f` interpolated on `pivots` (from [`super::cross`] on the same `sizes`): cores
/// `T_k P_k^{-1}`, checked on `holdout` uniformly random grid points drawn from `seed`
/// (the same points for the same seed). Cost: at most `sum_k r_{k-1} n_k r_k + r_k^2 +
/// holdout` evaluations and `O(d n r^3 + holdout d r^2)` arithmetic. Errors: pivots that
/// do not fit `sizes`, a singular pivot matrix (`f` vanishes on a pivot set: rerun a full
/// cross), `ZeroFunction`, `NonFinite` values, `f`'s own errors unchanged.
pub fn interpolate<F>(sizes: &[usize], f: F, pivots: &Pivots, holdout: usize, seed: u64) -> Result<Skeleton>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    pivots.validate(sizes)?;
    let mut cache = Cache::new(sizes, 0, f);
    let (hidx, hval) = sample(&mut cache, &mut Rng::new(seed), sizes, holdout)?;
    if sizes.len() == 1 {
        let r = single_variable(sizes, &mut cache, &hidx, &hval)?;
        return Ok(Skeleton {
            tt: r.tt,
            evals: r.evals,
            calls: r.calls,
            holdout_error: r.holdout_error,
        });
    }
    let tt = build_tt(pivots, &mut cache, &[])?;
    if cache.max_abs() == 0.0 {
        return Err(TtError::ZeroFunction);
    }
    let holdout_error = holdout_error(&tt, &hidx, &hval, cache.max_abs())?;
    Ok(Skeleton {
        tt,
        evals: cache.evals(),
        calls: cache.calls(),
        holdout_error,
    })
}
