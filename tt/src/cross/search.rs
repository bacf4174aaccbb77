//! Error search: before a cross says `Converged`, look for large `|f - f_TT|` where its
//! samples say nothing.
//!
//! The stopping rule's two witnesses, the pivot error and the hold-out error, only see
//! points near the pivots and a random sample. A narrow feature (a bump of a few grid
//! steps in 6 variables fills ~1e-7 of the box) escapes both, and the cross reports
//! `Converged` with an error of order one next to the feature.
//!
//! Where to look: a random point lies in a feature's tail far more often than in the
//! feature (needles6: tail above 1e-13 of max|f|, radius ~0.46, about 7e-4 of the box,
//! against ~1e-7 for the bump), and there its error stands out from the TT's error
//! elsewhere by orders of magnitude. So the search keeps a pool of points spread over
//! the box (the hold-out set and [`CrossOptions::error_search_probes`] more, drawn and
//! evaluated once) and ranks them by `|f - f_TT|`; the outliers ([`outliers`]) are its starts. From a
//! start it climbs the error coordinate by coordinate (each move: the whole fiber through
//! the current point along one variable, one batch): in a feature's tail the true
//! function keeps growing toward the feature while the TT does not, so the climb ends on
//! it. End points whose error exceeds `error_search_gate * tol * max|f|` become global
//! pivots, and the sweeps go on; the search runs again at the next convergence.
//!
//! One climb per feature ([`same_feature`]): every outlier in one bump's tail climbs to
//! the same end point, so before climbing from an outlier the search checks, by one
//! evaluation at the midpoint, whether it lies in the tail of a feature it has already
//! climbed to. That lets one search find every feature the pool has seen while the TT is
//! still the one that missed them all, whose error elsewhere is smallest: after a found
//! bump is fitted, `max|f|` and the TT's own rounding error grow, and the tail of a bump
//! still missing may no longer stand out (needles6, seed 12 of 32: a third search saw
//! only rounding errors).
//!
//! The probes are a randomly shifted Halton sequence ([`halton`]), not uniform random
//! points: a low-discrepancy set leaves fewer holes the size of a tail (in 6 variables,
//! 3,000 points and balls of radius 0.49 of the half-width: several times fewer empty
//! balls), so the same number of probes misses a feature less often (needles6 over 320
//! seeds: a bump missed on 2 seeds with 3,000 such probes, on 13 with 3,000 random
//! ones). The shift keeps it random: each probe is uniform on the grid.
//!
//! What it guarantees: nothing for a feature none of the pool's points lies in the tail
//! of; a feature whose detectable tail fills a fraction `v` of the box is missed by `P`
//! uniform random points with probability about `exp(-v P)`, by the Halton probes less
//! often. The search never starts from the
//! pivots or the TT's extrema: climbs from there found no bump of needles6 the outliers
//! did not, and cost every smooth function 2 climbs (sines30: 17k evaluations); they did
//! fix ackley10 seed 7's TTGO minimum (a TT wrong near the cusp), at ~530k evaluations
//! where the target allows 450k.
//!
//! Cost: the probes at the first run; per run at most `error_search` climbs of at most
//! `cycles * sum_k n_k` evaluations each (fewer: fibers are cached) and one evaluation
//! per feature test; as many TT evaluations, and one per pool point.

use super::cache::Cache;
use super::pivots::Pivots;
use super::sweep::{fetch_points, insert_global_pivots};
use super::CrossOptions;
use crate::error::Result;
use crate::rng::Rng;
use crate::tensor_train::TensorTrain;

/// The error search's state over one cross: what it has drawn, climbed and spent. Each
/// [`ErrorSearch::run`] is one search, at a convergence.
#[derive(Debug, Default)]
pub(crate) struct ErrorSearch {
    /// Start candidates: the hold-out set and the Halton probes
    /// ([`CrossOptions::error_search_probes`]), drawn and evaluated once, at the first run.
    pool: Option<(Vec<u32>, Vec<f64>)>,
    /// Every start climbed from so far (none is climbed twice).
    climbed: Vec<Vec<u32>>,
    /// Evaluations spent by every run (probes included).
    pub evals: usize,
    /// The last run's largest `|f - f_TT|` (over the pool and the climbs), relative to
    /// `max|f|`.
    pub error: Option<f64>,
}

impl ErrorSearch {
    /// Whether no pool point is an outlier of `tt` ([`outliers`]): the check that lets a
    /// cross stop inside a half-sweep ([`CrossOptions::mid_sweep_stop`]) with the search
    /// on. No climb there: a TT assembled mid-sweep is left to the half-sweep's end,
    /// where the search runs. Draws the pool at the first call; then one TT evaluation
    /// per pool point.
    pub fn pool_is_quiet<F>(
        &mut self,
        tt: &TensorTrain,
        cache: &mut Cache<F>,
        holdout: (&[u32], &[f64]),
        opts: &CrossOptions,
    ) -> Result<bool>
    where
        F: FnMut(&[u32], &mut [f64]) -> Result<()>,
    {
        let before = cache.evals();
        let ranked = self.rank_pool(tt, cache, holdout, opts)?;
        self.evals += cache.evals() - before;
        self.error = Some(ranked.pool_max / cache.max_abs());
        Ok(ranked.points.is_empty())
    }

    /// The pool (drawn and evaluated at the first call) ranked by `|f - tt|`.
    fn rank_pool<F>(
        &mut self,
        tt: &TensorTrain,
        cache: &mut Cache<F>,
        holdout: (&[u32], &[f64]),
        opts: &CrossOptions,
    ) -> Result<Ranked>
    where
        F: FnMut(&[u32], &mut [f64]) -> Result<()>,
    {
        if self.pool.is_none() {
            let mut stream = Rng::new(opts.seed ^ PROBE_STREAM);
            let sizes = tt.sizes().to_vec();
            let pidx = halton(&sizes, opts.error_search_probes, &mut stream);
            let pval = fetch_points(cache, &pidx, sizes.len())?;
            self.pool = Some(([holdout.0, &pidx].concat(), [holdout.1, &pval].concat()));
        }
        let (pidx, pval) = self.pool.as_ref().expect("drawn above");
        outliers(tt, pidx, pval, cache.max_abs())
    }

    /// One search of `|f - tt|` (see the module doc). End points above
    /// `error_search_gate * tol * max|f|` become global pivots of `piv`; returns whether
    /// there were any (the cross then goes on).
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
        let ranked = self.rank_pool(tt, cache, holdout, opts)?;
        let abstol = opts.error_search_gate * opts.tol * cache.max_abs();
        let d = tt.dim();
        let mut found = Found {
            max_error: ranked.pool_max,
            ..Found::default()
        };
        // The points this run's climbs ended on, once each: an outlier in the tail of
        // one of them is not climbed from ([`same_feature`]). Per run: the next run's TT
        // fits them, and its error near them can hide a smaller tail (persisted, they
        // cost needles6 a bump on 3 more of 96 seeds).
        let mut ends: Vec<Vec<u32>> = Vec::new();
        let mut climbs = 0;
        for (start, err) in ranked.points.into_iter().take(FEATURE_TESTS) {
            if climbs == opts.error_search {
                break;
            }
            if self.climbed.contains(&start) {
                continue;
            }
            // Against twice the floor: for an outlier just above it, half its error
            // would let the TT's error elsewhere pass for a tail.
            let mut seen = false;
            for end in &ends {
                if same_feature(tt, cache, &start, err.max(2.0 * ranked.floor), end)? {
                    seen = true;
                    break;
                }
            }
            if seen {
                continue;
            }
            let (end, end_err, f_end) = climb(tt, cache, &start, opts.error_search_cycles)?;
            self.climbed.push(start);
            climbs += 1;
            found.max_error = found.max_error.max(end_err);
            if ends.contains(&end) {
                continue;
            }
            if end_err > abstol {
                found.idx.extend_from_slice(&end);
                found.val.push(f_end);
            }
            ends.push(end);
        }
        debug_assert_eq!(found.idx.len(), found.val.len() * d);
        self.evals += cache.evals() - before;
        self.error = Some(found.max_error / cache.max_abs());
        if found.val.is_empty() {
            return Ok(false);
        }
        // Every end point (one per feature): a search may find several features.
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
struct Found {
    /// Points (row-major, `d` each) whose error exceeds the threshold, with `f` there.
    idx: Vec<u32>,
    val: Vec<f64>,
    /// Largest `|f - f_TT|` the search met.
    max_error: f64,
}

/// A pool point is an outlier when its error exceeds this many times the pool's median
/// error (and a floor of a few rounding errors of `max|f|`). A feature's tail is off by
/// orders of magnitude; on a function the TT fits evenly (ackley10 at 1e-6) few points
/// pass. Session 28, 3,000 Halton probes: with 100, gmm20's TT at 1e-10 had outliers of
/// its own uneven error (100-200 times the median) on 4 of 8 seeds, and their climbs
/// found nothing (median 97.0k evaluations); with 300 none (92.6k), and needles6 missed
/// a bump on the same 2 of 320 seeds; 1,000 missed on 3, 3,000 on 6, 10,000 on 9.
pub(crate) const OUTLIER_FACTOR: f64 = 300.0;

/// The most outliers one search tests ([`same_feature`]) or climbs from, largest error
/// first: bounds a search's evaluations where the TT fits unevenly and many points pass.
pub(crate) const FEATURE_TESTS: usize = 256;

/// The pool's outliers, largest error first, and its largest error.
pub(crate) struct Ranked {
    pub points: Vec<(Vec<u32>, f64)>,
    pub pool_max: f64,
    /// The error an outlier exceeds.
    pub floor: f64,
}

/// The points of the pool (row-major grid points `idx`, `d` each, with `f` there in `val`)
/// whose `|f - tt|` exceeds [`OUTLIER_FACTOR`] times the pool's median error and
/// `16 eps max_abs`, with their errors, largest first (ties: pool order). Cost: one TT
/// evaluation per pool point, O(P log P) for the sort.
pub(crate) fn outliers(tt: &TensorTrain, idx: &[u32], val: &[f64], max_abs: f64) -> Result<Ranked> {
    let d = tt.dim();
    if val.is_empty() {
        return Ok(Ranked {
            points: Vec::new(),
            pool_max: 0.0,
            floor: 0.0,
        });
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
    Ok(Ranked {
        points: order
            .into_iter()
            .map(|i| (idx[i * d..(i + 1) * d].to_vec(), err[i]))
            .collect(),
        pool_max: err.iter().fold(0.0f64, |m, &e| m.max(e)),
        floor,
    })
}

/// Whether `start` (an outlier, error `err`) lies in the tail of the feature a climb
/// ended on at `end`: the error at the grid point halfway between them is at least half
/// of `err`. Inside one feature's tail the error grows toward its peak (the midpoint is
/// nearer to it than `start`); between two features it falls back to the TT's error
/// elsewhere, which is orders of magnitude below an outlier's. One evaluation. O(d r^2).
fn same_feature<F>(
    tt: &TensorTrain,
    cache: &mut Cache<F>,
    start: &[u32],
    err: f64,
    end: &[u32],
) -> Result<bool>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let mid: Vec<u32> = start
        .iter()
        .zip(end)
        .map(|(&a, &b)| ((a as u64 + b as u64) / 2) as u32)
        .collect();
    Ok(error_at(tt, cache, &mid)?.0 >= 0.5 * err)
}

/// `|f - tt|` and `f` at the grid point `p`. One evaluation (cached).
fn error_at<F>(tt: &TensorTrain, cache: &mut Cache<F>, p: &[u32]) -> Result<(f64, f64)>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let f = fetch_points(cache, p, p.len())?[0];
    let t = tt.eval(&p.iter().map(|&i| i as usize).collect::<Vec<_>>())?;
    Ok(((f - t).abs(), f))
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

/// Climbs `|f - tt|` from `start` (a grid point) for at most `cycles` passes over the
/// variables; returns the end point, its error and `f` there. Deterministic: ties go to
/// the lower index. At most `cycles * sum_k n_k` evaluations.
pub(crate) fn climb<F>(
    tt: &TensorTrain,
    cache: &mut Cache<F>,
    start: &[u32],
    cycles: usize,
) -> Result<(Vec<u32>, f64, f64)>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let sizes = tt.sizes();
    let mut bufs = ScanBuffers::default();
    let mut p = start.to_vec();
    let (mut cur, mut f_here) = error_at(tt, cache, &p)?;
    for _ in 0..cycles {
        let mut moved = false;
        for (k, &n) in sizes.iter().enumerate() {
            // Whole fibers: tried in session 25, every 2nd, 4th or 8th node and then the
            // best one's neighbours (3-4x cheaper climbs) lost a bump of needles6 on 1 of
            // 32 seeds (seed 17), where a climb that starts at errors near 1e-12 needs
            // every node.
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
    Ok((p, cur, f_here))
}

/// `count` grid points of the Halton sequence with a random shift (Cranley-Patterson
/// rotation): point `j` (from 1) has `u_k = frac(phi_{p_k}(j) + s_k)`, `phi_b` the
/// radical inverse in base `b`, `p_k` the `k`-th prime, `s_k` uniform from `rng`, and
/// node `floor(u_k n_k)`. Each point is uniform on the grid; together they leave fewer
/// large holes than random points. Why not the Kronecker sequence R_d (Roberts), which
/// left as few holes on needles6 (a bump missed on 6 of 320 seeds with 3,000 probes,
/// Halton 2, random 13): for 6 variables its 4th step, 0.652183, lies within 1e-5 of
/// 15/23, so 3,000 of its points take about 23 values of that variable (on 100 nodes:
/// 0 to 48 points per node). Row-major, `d` each. O(count d log count).
pub(crate) fn halton(sizes: &[usize], count: usize, rng: &mut Rng) -> Vec<u32> {
    let d = sizes.len();
    let primes = first_primes(d);
    let shift: Vec<f64> = (0..d).map(|_| rng.uniform()).collect();
    let mut idx = Vec::with_capacity(count * d);
    for j in 1..=count as u64 {
        for k in 0..d {
            let b = primes[k];
            let (mut i, mut f, mut r) = (j, 1.0f64, 0.0f64);
            while i > 0 {
                f /= b as f64;
                r += f * (i % b) as f64;
                i /= b;
            }
            let u = (r + shift[k]).fract();
            idx.push(((u * sizes[k] as f64) as usize).min(sizes[k] - 1) as u32);
        }
    }
    idx
}

/// The first `d` primes. O(d^2).
fn first_primes(d: usize) -> Vec<u64> {
    let mut p = Vec::with_capacity(d);
    let mut c = 2u64;
    while p.len() < d {
        if p.iter().all(|&q| !c.is_multiple_of(q)) {
            p.push(c);
        }
        c += 1;
    }
    p
}

/// Seeds the error search's probes (`seed ^ PROBE_STREAM`), apart from the hold-out
/// set's stream, so that the probes do not shift the cross's other random choices.
const PROBE_STREAM: u64 = 0x9e37_79b9_7f4a_7c15;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_train::Core;

    const N: usize = 40;
    const A: [f64; 3] = [10.0, 10.0, 10.0];
    const B: [f64; 3] = [30.0, 30.0, 30.0];

    /// A constant background 0.05 and two bumps (std 2 grid steps) at `A` and `B` on 40^3
    /// nodes.
    fn two_bumps(p: &[u32]) -> f64 {
        let bump = |c: &[f64; 3], w: f64| {
            let r2: f64 = p.iter().zip(c).map(|(&i, m)| (i as f64 - m).powi(2)).sum();
            w * (-r2 / 8.0).exp()
        };
        0.05 + bump(&A, 1.0) + bump(&B, 0.7)
    }

    fn cache() -> Cache<impl FnMut(&[u32], &mut [f64]) -> Result<()>> {
        Cache::new(&[N; 3], 0, |idx: &[u32], out: &mut [f64]| {
            for (o, p) in out.iter_mut().zip(idx.chunks_exact(3)) {
                *o = two_bumps(p);
            }
            Ok(())
        })
    }

    /// The TT of the background alone: what a cross that missed both bumps holds.
    fn background() -> TensorTrain {
        let c = 0.05f64.cbrt();
        TensorTrain::new(
            (0..3)
                .map(|_| Core::from_data(1, N, 1, vec![c; N]).unwrap())
                .collect(),
        )
        .unwrap()
    }

    /// Balls around `centres` (radius^2 `r2` in grid steps^2) that hold none of `pts`.
    fn empty_balls(pts: &[u32], centres: &[[f64; 6]], r2: f64) -> usize {
        centres
            .iter()
            .filter(|c| {
                !pts.chunks_exact(6).any(|p| {
                    p.iter()
                        .zip(c.iter())
                        .map(|(&i, m)| (i as f64 - m).powi(2))
                        .sum::<f64>()
                        < r2
                })
            })
            .count()
    }

    #[test]
    fn halton_probes_are_on_the_grid_seeded_and_leave_fewer_holes_than_random_ones() {
        let sizes = [100usize; 6];
        let a = halton(&sizes, 3000, &mut Rng::new(1));
        assert_eq!(a.len(), 3000 * 6);
        assert!(a.iter().all(|&i| i < 100));
        assert_eq!(
            a,
            halton(&sizes, 3000, &mut Rng::new(1)),
            "same seed, same probes"
        );
        assert_ne!(
            a,
            halton(&sizes, 3000, &mut Rng::new(2)),
            "the shift comes from the seed"
        );
        // Every node of each variable is used about equally (30 each, +-5; random points
        // spread 30 +- 16 over 100 nodes): uniform marginals.
        for k in 0..6 {
            let mut count = [0usize; 100];
            a.chunks_exact(6).for_each(|p| count[p[k] as usize] += 1);
            assert!(
                count.iter().all(|&c| (25..=35).contains(&c)),
                "variable {k}: {count:?}"
            );
        }
        // needles6's case: tails of radius ~0.49 of the half-width (24 grid steps)
        // inside the box. 300 ball centres: the random points leave several times as
        // many of them empty.
        let mut rng = Rng::new(7);
        let centres: Vec<[f64; 6]> = (0..300).map(|_| [(); 6].map(|_| rng.range(15.0, 85.0))).collect();
        let random: Vec<u32> = (0..3000 * 6).map(|_| rng.below(100) as u32).collect();
        let r2 = 24.0f64 * 24.0;
        let (holes_k, holes_r) = (empty_balls(&a, &centres, r2), empty_balls(&random, &centres, r2));
        assert!(
            2 * holes_k < holes_r,
            "Halton {holes_k} empty balls, random {holes_r}"
        );
    }

    #[test]
    fn the_midpoint_test_tells_one_bumps_tail_from_another_bumps() {
        let (tt, mut cache) = (background(), cache());
        let peak_a = [10, 10, 10];
        for (start, same) in [
            ([10, 10, 14], true),
            ([13, 8, 10], true),
            ([30, 27, 30], false),
            ([33, 30, 30], false),
        ] {
            let (err, _) = error_at(&tt, &mut cache, &start).unwrap();
            assert!(err > 1e-3, "{start:?} lies in a tail");
            assert_eq!(
                same_feature(&tt, &mut cache, &start, err, &peak_a).unwrap(),
                same,
                "{start:?}"
            );
        }
    }

    #[test]
    fn one_search_climbs_once_per_bump_and_finds_both() {
        let (tt, mut cache) = (background(), cache());
        // The pool: four points in the bumps' tails (two each, bump A's first by error)
        // among background points where the TT is exact.
        let tails: [[u32; 3]; 4] = [[10, 10, 13], [12, 9, 10], [30, 27, 30], [30, 31, 33]];
        let mut idx: Vec<u32> = tails.concat();
        let far = |p: &[u32; 3]| {
            [A, B]
                .iter()
                .all(|c| p.iter().zip(c).map(|(&i, m)| (i as f64 - m).powi(2)).sum::<f64>() >= 400.0)
        };
        let lattice = (0..27u32).map(|i| [i % 3 * 19, i / 3 % 3 * 19, i / 9 * 19]);
        lattice.filter(far).for_each(|p| idx.extend(p));
        let val: Vec<f64> = idx.chunks_exact(3).map(two_bumps).collect();
        let ranked = outliers(&tt, &idx, &val, 1.0).unwrap();
        assert_eq!(ranked.points.len(), 4, "exactly the tail points are outliers");
        let mut piv = Pivots::from_point(&[N; 3], &[0, 0, 0]);
        let opts = CrossOptions {
            tol: 1e-10,
            error_search: 4,
            error_search_probes: 0,
            ..CrossOptions::default()
        };
        let mut search = ErrorSearch::default();
        let found = search
            .run(&tt, &mut piv, &mut cache, (&idx, &val), &opts)
            .unwrap();
        assert!(found);
        // Two climbs, not four: each bump's second tail point was recognised.
        assert_eq!(search.climbed.len(), 2, "{:?}", search.climbed);
        let pts = piv.points();
        for c in [[10usize, 10, 10], [30, 30, 30]] {
            assert!(pts.contains(&c.to_vec()), "{c:?} not among {pts:?}");
        }
        // Relative to max|f| seen (1.05 at A's peak): the climbs ended where the TT is
        // off by A's height.
        assert!(search.error.is_some_and(|e| e > 0.9), "{:?}", search.error);
        // A second run never climbs from a start twice: on this TT, which still misses
        // both bumps, it climbs from the two other tail points (its feature test starts
        // afresh: the next TT of a cross fits what the last run found).
        search
            .run(&tt, &mut piv, &mut cache, (&idx, &val), &opts)
            .unwrap();
        let mut starts = search.climbed.clone();
        starts.sort();
        starts.dedup();
        assert_eq!(starts.len(), 4, "{:?}", search.climbed);
    }
}
