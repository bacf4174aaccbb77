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
use super::pivots::Pivots;
use super::sweep::{insert_global_pivots, sample};
use super::CrossOptions;
use crate::error::Result;
use crate::rng::Rng;
use crate::tensor_train::TensorTrain;

/// The error search's state over one cross: what it has drawn, climbed and spent. Each
/// [`ErrorSearch::run`] is one search, at the end of a half-sweep that converged.
#[derive(Debug, Default)]
pub(crate) struct ErrorSearch {
    /// Start candidates: the hold-out set and the random probes
    /// ([`CrossOptions::error_search_probes`]), drawn and evaluated once, at the first run.
    pool: Option<(Vec<u32>, Vec<f64>)>,
    /// Every start climbed from so far (none is climbed twice).
    climbed: Vec<Vec<u32>>,
    /// Evaluations spent by every run (probes included).
    pub evals: usize,
    /// The last run's largest `|f - f_TT|`, relative to `max|f|`.
    pub error: Option<f64>,
}

impl ErrorSearch {
    /// One search of `|f - tt|` ([`CrossOptions::error_search`] starts, see the module
    /// doc). End points above `error_search_gate * tol * max|f|` become global pivots of
    /// `piv`; returns whether there were any (the cross then goes on). Cost: the probes at
    /// the first run, then [`error_search`]'s.
    pub fn run<F>(
        &mut self,
        tt: &TensorTrain,
        piv: &mut Pivots,
        cache: &mut Cache<F>,
        holdout: (&[u32], &[f64]),
        opts: &CrossOptions,
    ) -> Result<bool>
    where
        F: FnMut(&[u32], &mut [f64]) -> Result<()>,
    {
        let before = cache.evals();
        if self.pool.is_none() {
            let mut stream = Rng::new(opts.seed ^ PROBE_STREAM);
            let (pidx, pval) = sample(cache, &mut stream, &piv.sizes, opts.error_search_probes)?;
            self.pool = Some(([holdout.0, &pidx].concat(), [holdout.1, &pval].concat()));
        }
        let pool = self.pool.as_ref().expect("assembled above");
        let starts = search_starts(tt, piv, &self.climbed, opts.error_search, pool, cache.max_abs())?;
        self.climbed.extend(starts.iter().cloned());
        let abstol = opts.error_search_gate * opts.tol * cache.max_abs();
        let found = error_search(tt, cache, &starts, opts.error_search_cycles, abstol)?;
        self.evals += cache.evals() - before;
        self.error = Some(found.max_error / cache.max_abs());
        if found.val.is_empty() {
            return Ok(false);
        }
        // Every end point (one per start at most): two climbs may end on two features.
        let limit = found.val.len();
        insert_global_pivots(
            piv,
            tt,
            &found.idx,
            &found.val,
            opts.tol * cache.max_abs(),
            opts.max_rank,
            limit,
        )?;
        Ok(true)
    }
}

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

/// Reusable buffers of [`scan`].
#[derive(Default)]
struct ScanBuffers {
    fiber: Vec<u32>,
    keys: Vec<u128>,
    fv: Vec<f64>,
    tv: Vec<f64>,
}

/// Evaluates `f` and `tt` on the fiber through `p` along variable `k` (its `n` nodes, one
/// batch) and moves `best` (node, `|f - tt|`, `f`) to the node of the largest error above
/// it (the first of equal ones). O(n) evaluations.
fn scan<F>(
    tt: &TensorTrain,
    cache: &mut Cache<F>,
    p: &[u32],
    k: usize,
    n: usize,
    best: &mut (u32, f64, f64),
    b: &mut ScanBuffers,
) -> Result<()>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let d = p.len();
    b.fiber.clear();
    for i in 0..n {
        b.fiber.extend_from_slice(p);
        b.fiber[i * d + k] = i as u32;
    }
    b.keys.clear();
    b.keys
        .extend(b.fiber.chunks_exact(d).map(|q| cache.keys.key(0, q)));
    b.fv.resize(n, 0.0);
    b.tv.resize(n, 0.0);
    let fiber = &b.fiber;
    cache.fetch(
        &b.keys,
        |e, buf| buf.copy_from_slice(&fiber[e * d..(e + 1) * d]),
        &mut b.fv,
    )?;
    tt.eval_batch(&b.fiber, &mut b.tv)?;
    for i in 0..n {
        let e = (b.fv[i] - b.tv[i]).abs();
        if e > best.1 {
            *best = (i as u32, e, b.fv[i]);
        }
    }
    Ok(())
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
    let mut bufs = ScanBuffers::default();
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
                // Whole fibers: tried in session 25, every 2nd, 4th or 8th node and then
                // the best one's neighbours (3-4x cheaper climbs) lost a bump of needles6 on
                // 1 of 32 seeds (seed 17), where a climb that starts at errors near 1e-12
                // needs every node.
                let mut best = (p[k], cur, f_here);
                scan(tt, cache, &p, k, n, &mut best, &mut bufs)?;
                if best.0 != p[k] {
                    p[k] = best.0;
                    cur = best.1;
                    f_here = best.2;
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

/// The error search's starts: the current TT's TTGO maximum and minimum (where a TT that
/// is wrong near its extremum, e.g. at ackley's cusp, is wrong most), then pivot points,
/// `count` in all, none climbed from before. O(TTGO) plus O(count r d) per candidate.
fn search_starts(
    tt: &TensorTrain,
    piv: &Pivots,
    climbed: &[Vec<u32>],
    count: usize,
    pool: &(Vec<u32>, Vec<f64>),
    max_abs: f64,
) -> Result<Vec<Vec<u32>>> {
    let opts = crate::ttgo::TtgoOptions::default();
    let extrema = [
        crate::ttgo::maximize(tt, &opts)?,
        crate::ttgo::minimize(tt, &opts)?,
    ];
    let as_u32 = |x: Vec<usize>| x.into_iter().map(|i| i as u32).collect::<Vec<u32>>();
    let mut starts: Vec<Vec<u32>> = Vec::with_capacity(count);
    let mut outliers = outliers(tt, &pool.0, &pool.1, max_abs)?.into_iter();
    let mut firsts = Vec::new();
    for o in extrema {
        firsts.extend(outliers.next());
        firsts.push(as_u32(o.index));
    }
    let candidates = firsts.into_iter().chain(piv.points().into_iter().map(as_u32));
    for x in candidates {
        if starts.len() == count {
            break;
        }
        if !climbed.contains(&x) && !starts.contains(&x) {
            starts.push(x);
        }
    }
    Ok(starts)
}

/// Seeds the error search's probes (`seed ^ PROBE_STREAM`), apart from the hold-out
/// set's stream, so that the probes do not shift the cross's other random choices.
const PROBE_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;
