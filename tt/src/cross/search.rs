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
