//! Error search: before a cross says `Converged`, look for large `|f - f_TT|` where its
//! samples say nothing.
//!
//! The stopping rule's two witnesses, the pivot error and the hold-out error, only see
//! points near the pivots and a random sample. A narrow feature (a bump of a few grid
//! steps in 6 variables fills ~1e-7 of the box) escapes both, and the cross reports
//! `Converged` with an error of order one next to the feature. The search climbs the
//! error coordinate by coordinate from the pivot points (each move: the whole fiber
//! through the current point along one variable, one batch): from a point in a
//! feature's tail, the true function keeps growing toward the feature while the TT does
//! not, so the climb ends on it. Points whose error exceeds the tolerance become global
//! pivots, and the sweeps go on.
//!
//! Where to start: a climb only ends on a feature if it starts in the feature's tail, and
//! the pivots may all lie far from it (needles6's third bump: 1.4-1.6 in squared distance
//! from every pivot, where its tail is below 1e-80). A random point lies in a bump's
//! tail far more often than in the bump (tail above 1e-13 of max|f|: radius ~0.46, about
//! 7e-4 of needles6's box, against ~1e-7 for the bump), and there its error stands out
//! from the TT's error elsewhere by orders of magnitude. So the search ranks a pool of
//! random points it already has (the hold-out set, and `error_search_probes` more) by
//! their error and starts from two outliers ([`outliers`]), one before each TTGO extremum,
//! before the pivots. Only two: every outlier in one bump's tail climbs to the same end
//! point (climbing them all took needles6 with 32 starts to 50k-62k evaluations), and
//! the search runs again at the next convergence, when the found bump's tail no longer
//! stands out.
//!
//! Cost: at most `starts * cycles * sum_k n_k` evaluations (fewer: fibers through pivots
//! are mostly cached) and as many TT evaluations.

use super::cache::Cache;
use crate::error::Result;
use crate::tensor_train::TensorTrain;

/// What a search found.
#[derive(Clone, Debug, Default)]
pub(crate) struct Found {
    /// Points (row-major, `d` each) whose error exceeds the threshold, with `f` there.
    pub idx: Vec<u32>,
    pub val: Vec<f64>,
    /// Largest `|f - f_TT|` the search met.
    pub max_error: f64,
}

/// A pool point is an outlier when its error exceeds this many times the pool's median
/// error (and a floor of a few rounding errors of `max|f|`). A feature's tail is off by
/// orders of magnitude; on a function the TT fits evenly (ackley10 at 1e-6) few points
/// pass, so the search starts from the pivots as before.
pub(crate) const OUTLIER_FACTOR: f64 = 100.0;

/// The points of `pool` (row-major grid points `idx`, `d` each, with `f` there in `val`)
/// whose `|f - tt|` exceeds [`OUTLIER_FACTOR`] times the pool's median error and
/// `16 eps max_abs`, largest error first (ties: pool order). Cost: one TT evaluation per
/// pool point, O(P log P) for the sort.
pub(crate) fn outliers(tt: &TensorTrain, idx: &[u32], val: &[f64], max_abs: f64) -> Result<Vec<Vec<u32>>> {
    let d = tt.dim();
    if val.is_empty() {
        return Ok(Vec::new());
    }
    let mut approx = vec![0.0; val.len()];
    tt.eval_batch(idx, &mut approx)?;
    let err: Vec<f64> = val.iter().zip(&approx).map(|(f, t)| (f - t).abs()).collect();
    let mut sorted = err.clone();
    let mid = sorted.len() / 2;
    let median = *sorted.select_nth_unstable_by(mid, f64::total_cmp).1;
    let floor = (OUTLIER_FACTOR * median).max(16.0 * f64::EPSILON * max_abs);
    let mut order: Vec<usize> = (0..err.len()).filter(|&i| err[i] > floor).collect();
    order.sort_by(|&a, &b| err[b].total_cmp(&err[a]).then(a.cmp(&b)));
    Ok(order
        .into_iter()
        .map(|i| idx[i * d..(i + 1) * d].to_vec())
        .collect())
}

/// Climbs `|f - tt|` from each of `starts` (grid points) for at most `cycles` passes over
/// the variables; returns the end points whose error exceeds `abstol`. Deterministic:
/// ties go to the lower index.
pub(crate) fn error_search<F>(
    tt: &TensorTrain,
    cache: &mut Cache<F>,
    starts: &[Vec<u32>],
    cycles: usize,
    abstol: f64,
) -> Result<Found>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let sizes = tt.sizes();
    let d = sizes.len();
    let mut found = Found::default();
    let (mut fiber, mut keys, mut fv, mut tv) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for start in starts {
        let mut p = start.clone();
        let mut here = [0.0];
        cache.fetch(
            &[cache.keys.key(0, &p)],
            |_, buf| buf.copy_from_slice(&p),
            &mut here,
        )?;
        let mut f_here = here[0];
        let mut cur = (f_here - tt.eval(&p.iter().map(|&i| i as usize).collect::<Vec<_>>())?).abs();
        for _ in 0..cycles {
            let mut moved = false;
            for k in 0..d {
                let n = sizes[k];
                fiber.clear();
                for i in 0..n as u32 {
                    fiber.extend_from_slice(&p);
                    fiber[i as usize * d + k] = i;
                }
                keys.clear();
                keys.extend(fiber.chunks_exact(d).map(|q| cache.keys.key(0, q)));
                fv.resize(n, 0.0);
                tv.resize(n, 0.0);
                cache.fetch(
                    &keys,
                    |e, buf| buf.copy_from_slice(&fiber[e * d..(e + 1) * d]),
                    &mut fv,
                )?;
                tt.eval_batch(&fiber, &mut tv)?;
                let (mut bi, mut be) = (p[k], cur);
                for i in 0..n {
                    let e = (fv[i] - tv[i]).abs();
                    if e > be {
                        (bi, be) = (i as u32, e);
                    }
                }
                if bi != p[k] {
                    p[k] = bi;
                    cur = be;
                    f_here = fv[bi as usize];
                    moved = true;
                }
            }
            if !moved {
                break;
            }
        }
        found.max_error = found.max_error.max(cur);
        let dup = found.idx.chunks_exact(d).any(|q| q == p.as_slice());
        if cur > abstol && !dup {
            found.idx.extend_from_slice(&p);
            found.val.push(f_here);
        }
    }
    Ok(found)
}
