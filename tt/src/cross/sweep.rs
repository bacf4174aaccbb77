//! The sweep driver: alternating half-sweeps of 2-site bond updates, the stopping rule, and
//! the assembly of the TCI TT form from the pivots.

use super::cache::Cache;
use super::lu::solve_right;
use super::memo::TBlock;
use super::pivots::Pivots;
use super::rook::{update_bonds, BondParams};
use super::search;
use super::{BondOrder, CrossOptions, CrossResult, Termination};
use crate::error::{Result, TtError};
use crate::rng::Rng;
use crate::tensor_train::{Core, TensorTrain};

/// Runs the cross approximation (arguments already validated by [`super::cross`]).
pub(crate) fn run<F>(sizes: &[usize], f: F, opts: &CrossOptions) -> Result<CrossResult>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let d = sizes.len();
    let mut cache = Cache::new(
        sizes,
        (opts.expected_evals + opts.expected_evals / 4).min(opts.max_evals),
        f,
    );
    let mut rng = Rng::new(opts.seed);
    let (hidx, hval) = sample(&mut cache, &mut rng, sizes, opts.holdout)?;
    if d == 1 {
        return single_variable(sizes, &mut cache, &hidx, &hval);
    }
    let mut piv = match &opts.initial_pivots {
        Some(p) => p.clone(),
        None => start_pivots(&mut cache, &mut rng, sizes, &hidx, &hval)?,
    };

    let bonds = d - 1;
    let mut bond_err = vec![f64::INFINITY; bonds];
    let mut capped = vec![false; bonds];
    let mut built: Option<(TensorTrain, Option<f64>)> = None;
    // The last finished half-sweep's TT, its hold-out error and the pivots after it (with
    // any global pivots that half-sweep inserted after building it). A budget that runs
    // out inside a half-sweep leaves some bonds updated and the rest not, and the TT of
    // such mixed pivots can blow up (hard-move(16)'s advantage with one rook pass: hold-out
    // error 106 where the half-sweep before had 1.4e-3); see `MIXED_PIVOTS_BLOWUP`.
    let mut finished: Option<(TensorTrain, Option<f64>, Pivots)> = None;
    let (mut sweeps, mut capped_streak) = (0usize, 0usize);
    let mut prev: Option<(f64, Vec<usize>)> = None;
    let mut missed_streak = 0usize;
    let mut margin = opts.pivot_margin;
    let mut searcher = search::ErrorSearch::default();
    let mut t_blocks: Vec<Option<TBlock>> = vec![None; d];
    let termination = 'outer: loop {
        let forward = sweeps % 2 == 0;
        // Even-odd only for the first sweep (forward and back): a warm-started cross that
        // converges there saves its rounds, and one that needs more sweeps gets the
        // sequential order's propagation (with every sweep even-odd, TTPI trained
        // hard-move(12) to 99 % and mu 0.654; this way to 100 % and mu 0.943).
        let order = match opts.bond_order {
            BondOrder::EvenOdd if sweeps >= EVEN_ODD_HALF_SWEEPS => BondOrder::Sequential,
            o => o,
        };
        let groups = bond_groups(bonds, forward, order);
        let n_groups = groups.len();
        for (g, group) in groups.into_iter().enumerate() {
            if cache.evals() >= opts.max_evals {
                break 'outer Termination::MaxEvals;
            }
            if let Some((tt, he)) = built.take() {
                finished = Some((tt, he, piv.clone()));
            }
            let prm = BondParams {
                abstol: opts.tol * margin * cache.max_abs(),
                max_rank: opts.max_rank,
                rook_passes: opts.rook_passes,
                growth_divisor: opts.growth_divisor,
            };
            let us = update_bonds(
                &mut piv,
                &mut cache,
                &group,
                forward,
                &prm,
                &mut rng,
                &mut t_blocks,
            )?;
            for (&b, u) in group.iter().zip(us) {
                bond_err[b] = u.error;
                capped[b] = u.capped;
            }
            // The last half-sweep only missed the hold-out: each bond update of this one
            // may be the one that settles it (ackley10's seed 1 paid a whole fourth
            // half-sweep for it). `CrossOptions::mid_sweep_stop`; not after the last group,
            // where that end's check (with `tol`, above this one's) builds the same TT.
            // With the error search, only where no pool point is an outlier: a TT
            // assembled mid-sweep has larger errors elsewhere, so a missed bump's tail
            // stands out less, and climbing there (session 25: a search at this stop)
            // missed a bump of needles6 on 2 of 32 seeds. Session 28, 96 seeds, 4,000
            // random probes: climbing here missed on seeds 73 and 78; leaving the climbs
            // to the half-sweep's end (this) only on 78, as with the stop off.
            if opts.mid_sweep_stop
                && g + 1 < n_groups
                && missed_streak >= 1
                && pivot_error(&bond_err, cache.max_abs()) <= opts.tol
            {
                let tt = build_tt(&piv, &mut cache, &t_blocks)?;
                let he = holdout_error(&tt, &hidx, &hval, cache.max_abs())?;
                if he.is_some_and(|e| e <= MID_SWEEP_STOP_FACTOR * opts.tol)
                    && (opts.error_search == 0
                        || searcher.pool_is_quiet(&tt, &mut cache, (&hidx, &hval), opts)?)
                {
                    sweeps += 1;
                    built = Some((tt, he));
                    break 'outer Termination::Converged;
                }
            }
        }
        sweeps += 1;
        if cache.max_abs() == 0.0 {
            return Err(TtError::ZeroFunction);
        }
        let pe = pivot_error(&bond_err, cache.max_abs());
        let tt = build_tt(&piv, &mut cache, &t_blocks)?;
        let he = holdout_error(&tt, &hidx, &hval, cache.max_abs())?;
        let ranks = piv.ranks();
        // Stopping rule. The pivot error only sees the blocks the rook search looked at and
        // is optimistic by orders of magnitude on hard functions (TT-NOTES: 1e-10 reported
        // vs 8e-4 true on ackley10), so it is necessary but not sufficient. The hold-out
        // error is an unbiased estimate of the relative L2 error the caller cares about,
        // on points the pivot search never chose; requiring both below `tol` costs only the
        // hold-out evaluations. Without a hold-out set we fall back to a pivot error below
        // `tol` on two consecutive half-sweeps with unchanged ranks.
        let converged = pe <= opts.tol
            && match he {
                Some(e) => e <= opts.tol,
                None => prev.as_ref().is_some_and(|(p, r)| *p <= opts.tol && *r == ranks),
            };
        if converged
            && opts.error_search > 0
            && searcher.run(&tt, &mut piv, &mut cache, (&hidx, &hval), opts)?
        {
            if sweeps >= opts.max_sweeps {
                break Termination::MaxSweeps;
            }
            prev = None;
            continue;
        }
        if converged {
            built = Some((tt, he));
            break Termination::Converged;
        }

        // Global pivots: the rook search only sees blocks near the current pivots and can
        // miss a feature entirely (a narrow peak), while the pivot error looks perfect.
        // Hold-out points with large errors are proof of what was missed: insert the worst
        // few into every bond's pivot sets, as TensorCrossInterpolation.jl does with its
        // global pivot search. The next half-sweep's rrLU keeps them only where they raise
        // the rank. (They then fit exactly, so the hold-out error is slightly optimistic
        // afterwards; a handful among hundreds of points barely moves it.)
        // Only when the local search has believed it was done (pivot error below tol) for
        // two half-sweeps in a row while the hold-out disagreed: that is a search stuck
        // away from a feature. A search still making progress (ackley10 needs one more
        // half-sweep) would pay ~20 % more evaluations for pivots it finds by itself.
        let missed = pe <= opts.tol && he.is_some_and(|e| e > opts.tol);
        missed_streak = if missed { missed_streak + 1 } else { 0 };
        // Global pivots did not settle it either: the truncation itself leaves too much
        // error (an L2 error near the max-norm cut), so cut finer from now on.
        if missed_streak >= STALL_HALF_SWEEPS {
            margin = (margin * 0.5).max(opts.min_pivot_margin);
        }
        if missed_streak >= 2 {
            insert_global_pivots(
                &mut piv,
                &tt,
                &hidx,
                &hval,
                opts.tol * cache.max_abs(),
                opts.max_rank,
                GLOBAL_PIVOTS,
            )?;
        }
        built = Some((tt, he));
        capped_streak = if capped.iter().any(|&c| c) {
            capped_streak + 1
        } else {
            0
        };
        if capped_streak >= 2 {
            break Termination::MaxRank;
        }
        if sweeps >= opts.max_sweeps {
            break Termination::MaxSweeps;
        }
        prev = Some((pe, ranks));
    };
    let (tt, holdout_error) = match built {
        Some(b) => b,
        None => {
            let tt = build_tt(&piv, &mut cache, &t_blocks)?;
            let he = holdout_error(&tt, &hidx, &hval, cache.max_abs())?;
            match (finished, he) {
                (Some((prev_tt, Some(prev_e), prev_piv)), Some(e))
                    if e > opts.tol && e > MIXED_PIVOTS_BLOWUP * prev_e =>
                {
                    piv = prev_piv;
                    (prev_tt, Some(prev_e))
                }
                _ => (tt, he),
            }
        }
    };
    if cache.max_abs() == 0.0 {
        return Err(TtError::ZeroFunction);
    }
    Ok(CrossResult {
        tt,
        evals: cache.evals(),
        calls: cache.calls(),
        termination,
        sweeps,
        pivot_error: pivot_error(&bond_err, cache.max_abs()),
        holdout_error,
        pivots: piv,
        search_error: searcher.error,
        search_evals: searcher.evals,
    })
}

/// Half-sweeps in a row with the pivots satisfied and the hold-out error above the
/// tolerance after which the pivot margin is halved ([`CrossOptions::pivot_margin`]).
pub const STALL_HALF_SWEEPS: usize = 3;

/// A cross whose budget ran out inside a half-sweep returns the last finished half-sweep's
/// TT instead of the mixed pivots' when the latter's hold-out error is above the tolerance
/// and this many times the former's. Measured on TTPI's hard-move advantage crosses: blown-up
/// mixed TTs at 3.85x, 300x, 1.7e4x and 7.6e4x (after the 3.85x and the 7.6e4x ones, the
/// next value crosses ran to their rank cap), ordinary cuts at 0.97-1.13x. Not on a smaller gap: the
/// mixed TT holds the updated bonds' pivots, and where the two differed by 7 % (1.42e-3
/// against 1.33e-3) the finished one's policy succeeded in 92 % of the episodes, the mixed
/// one's in 100 %.
pub const MIXED_PIVOTS_BLOWUP: f64 = 2.0;

/// Half-sweeps of a cross done in the even-odd order when it is asked for.
const EVEN_ODD_HALF_SWEEPS: usize = 2;

/// The bonds of one half-sweep, in groups updated together: one bond each in sweep order
/// (`Sequential`), or the even bonds then the odd ones (`EvenOdd`; odd first on backward
/// half-sweeps, each group in the sweep's direction).
pub(crate) fn bond_groups(bonds: usize, forward: bool, order: BondOrder) -> Vec<Vec<usize>> {
    match order {
        BondOrder::Sequential if forward => (0..bonds).map(|b| vec![b]).collect(),
        BondOrder::Sequential => (0..bonds).rev().map(|b| vec![b]).collect(),
        BondOrder::EvenOdd => {
            let even: Vec<usize> = (0..bonds).step_by(2).collect();
            let odd: Vec<usize> = (1..bonds).step_by(2).collect();
            let mut groups = vec![even, odd];
            if !forward {
                groups.reverse();
                groups.iter_mut().for_each(|g| g.reverse());
            }
            groups.retain(|g| !g.is_empty());
            groups
        }
    }
}

fn pivot_error(bond_err: &[f64], max_abs: f64) -> f64 {
    bond_err.iter().fold(0.0f64, |m, &e| m.max(e)) / max_abs
}

/// `count` uniformly random grid points and their values (through the cache).
pub(crate) fn sample<F>(
    cache: &mut Cache<F>,
    rng: &mut Rng,
    sizes: &[usize],
    count: usize,
) -> Result<(Vec<u32>, Vec<f64>)>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let d = sizes.len();
    let mut idx = Vec::with_capacity(count * d);
    for _ in 0..count {
        idx.extend(sizes.iter().map(|&n| rng.below(n) as u32));
    }
    let val = fetch_points(cache, &idx, d)?;
    Ok((idx, val))
}

/// `f` at the grid points `idx` (row-major, `d >= 1` each), through the cache.
pub(crate) fn fetch_points<F>(cache: &mut Cache<F>, idx: &[u32], d: usize) -> Result<Vec<f64>>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let keys: Vec<u128> = idx.chunks_exact(d.max(1)).map(|p| cache.keys.key(0, p)).collect();
    let mut val = vec![0.0; keys.len()];
    cache.fetch(
        &keys,
        |e, buf| buf.copy_from_slice(&idx[e * d..(e + 1) * d]),
        &mut val,
    )?;
    Ok(val)
}

/// Rank-1 start through the largest `|f|` among the all-zero index and the hold-out
/// sample (or 64 random points when there is no hold-out set).
fn start_pivots<F>(
    cache: &mut Cache<F>,
    rng: &mut Rng,
    sizes: &[usize],
    hidx: &[u32],
    hval: &[f64],
) -> Result<Pivots>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let d = sizes.len();
    let (mut idx, mut val) = if hval.is_empty() {
        sample(cache, rng, sizes, 64)?
    } else {
        (hidx.to_vec(), hval.to_vec())
    };
    let zero = vec![0u32; d];
    let mut z = [0.0];
    let zkey = cache.keys.key(0, &zero);
    cache.fetch(&[zkey], |_, buf| buf.fill(0), &mut z)?;
    idx.extend_from_slice(&zero);
    val.push(z[0]);
    let best = (0..val.len()).fold(0, |b, p| if val[p].abs() > val[b].abs() { p } else { b });
    Ok(Pivots::from_point(sizes, &idx[best * d..(best + 1) * d]))
}

/// One variable: the TT is the vector of all values.
pub(crate) fn single_variable<F>(
    sizes: &[usize],
    cache: &mut Cache<F>,
    hidx: &[u32],
    hval: &[f64],
) -> Result<CrossResult>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let n = sizes[0];
    let keys: Vec<u128> = (0..n).map(|i| cache.keys.single(0, i)).collect();
    let mut data = vec![0.0; n];
    cache.fetch(&keys, |e, buf| buf[0] = e as u32, &mut data)?;
    if cache.max_abs() == 0.0 {
        return Err(TtError::ZeroFunction);
    }
    let tt = TensorTrain::new(vec![Core::from_data(1, n, 1, data)?])?;
    let he = holdout_error(&tt, hidx, hval, cache.max_abs())?;
    Ok(CrossResult {
        tt,
        evals: cache.evals(),
        calls: cache.calls(),
        termination: Termination::Converged,
        sweeps: 0,
        pivot_error: 0.0,
        holdout_error: he,
        pivots: Pivots {
            sizes: sizes.to_vec(),
            rows: vec![],
            cols: vec![],
        },
        search_error: None,
        search_evals: 0,
    })
}

/// The hold-out error, as a fraction of `tol`, that stops a cross inside a half-sweep
/// ([`CrossOptions::mid_sweep_stop`]). 1 (no margin) let one ackley10 seed of 32 end at
/// 2.7e-6 on the test points for a tolerance of 1e-6; 0.5 and 0.3 kept the worst error
/// without the stop (1.11e-6), 0.5 with slightly fewer evaluations (32 seeds: median
/// 274k against 279k).
pub const MID_SWEEP_STOP_FACTOR: f64 = 0.5;

/// Most hold-out points inserted as global pivots per half-sweep.
const GLOBAL_PIVOTS: usize = 2;

/// Adds the (at most `limit`, [`GLOBAL_PIVOTS`] for the hold-out set) hold-out points whose error exceeds `abstol` most
/// to the pivot sets of every bond that is below `max_rank` and lacks them. O(N d r^2).
pub(crate) fn insert_global_pivots(
    piv: &mut Pivots,
    tt: &TensorTrain,
    hidx: &[u32],
    hval: &[f64],
    abstol: f64,
    max_rank: usize,
    limit: usize,
) -> Result<()> {
    let d = piv.dim();
    let mut out = vec![0.0; hval.len()];
    tt.eval_batch(hidx, &mut out)?;
    let mut worst: Vec<(f64, usize)> = out
        .iter()
        .zip(hval)
        .enumerate()
        .map(|(p, (a, b))| ((a - b).abs(), p))
        .filter(|&(e, _)| e > abstol)
        .collect();
    // Largest error first; ties by position, so the choice is deterministic.
    worst.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
    for &(_, p) in worst.iter().take(limit) {
        let x = &hidx[p * d..(p + 1) * d];
        for b in 0..d - 1 {
            let (pre, suf) = (&x[..=b], &x[b + 1..]);
            let r = piv.rows[b].len() / (b + 1);
            if r >= max_rank {
                continue;
            }
            let has_pre = piv.rows[b].chunks_exact(b + 1).any(|q| q == pre);
            let has_suf = piv.cols[b].chunks_exact(d - 1 - b).any(|q| q == suf);
            // A prefix or suffix already present would duplicate a row or column of P.
            if has_pre || has_suf {
                continue;
            }
            piv.rows[b].extend_from_slice(pre);
            piv.cols[b].extend_from_slice(suf);
        }
    }
    Ok(())
}

/// Relative RMS error of `tt` on the hold-out points (relative to their RMS, or to
/// `max_abs` when they are all zero). O(N d r^2).
pub(crate) fn holdout_error(
    tt: &TensorTrain,
    hidx: &[u32],
    hval: &[f64],
    max_abs: f64,
) -> Result<Option<f64>> {
    if hval.is_empty() {
        return Ok(None);
    }
    let mut out = vec![0.0; hval.len()];
    tt.eval_batch(hidx, &mut out)?;
    let err2: f64 = out.iter().zip(hval).map(|(a, b)| (a - b) * (a - b)).sum();
    let ref2: f64 = hval.iter().map(|v| v * v).sum();
    let e = if ref2 > 0.0 {
        (err2 / ref2).sqrt()
    } else {
        (err2 / hval.len() as f64).sqrt() / max_abs.max(f64::MIN_POSITIVE)
    };
    Ok(Some(e))
}

/// The TCI TT form `G_k = T_k P_k^{-1}` (`G_d = T_d`) with `T_k = f(I_k, n_k, J_k)` and
/// `P_k = f(I_{k+1}, J_k)`, values through the cache (mostly hits after a sweep). The
/// product applies `P_k^{-1}` by LU solves. O(d n r^2) evaluations at most, O(d n r^3).
pub(crate) fn build_tt<F>(
    piv: &Pivots,
    cache: &mut Cache<F>,
    blocks: &[Option<TBlock>],
) -> Result<TensorTrain>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    let d = piv.dim();
    let mut cores = Vec::with_capacity(d);
    let mut keys = Vec::new();
    for k in 0..d {
        let (r0, n, r1) = (piv.left_count(k), piv.sizes[k], piv.right_count(k));
        let rk: Vec<u128> = (0..r1).map(|b| cache.keys.key(k + 1, piv.right(k, b))).collect();
        let cut = blocks.get(k).and_then(Option::as_ref).filter(|t| t.fits(piv, k));
        let mut data = match cut {
            // The values the cache holds for these entries: the search fetched them.
            Some(t) => t.data.clone(),
            None => {
                let lk: Vec<u128> = (0..r0).map(|a| cache.keys.key(0, piv.left(k, a))).collect();
                keys.clear();
                for &kb in &rk {
                    for i in 0..n {
                        let ki = cache.keys.single(k, i).wrapping_add(kb);
                        keys.extend(lk.iter().map(|&ka| ka.wrapping_add(ki)));
                    }
                }
                let mut data = vec![0.0; r0 * n * r1];
                cache.fetch(
                    &keys,
                    |e, buf| {
                        let (a, i, b) = (e % r0, (e / r0) % n, e / (r0 * n));
                        buf[..k].copy_from_slice(piv.left(k, a));
                        buf[k] = i as u32;
                        buf[k + 1..].copy_from_slice(piv.right(k, b));
                    },
                    &mut data,
                )?;
                data
            }
        };
        if k + 1 < d {
            // P_k[p, q] = f(I_{k+1}[p], J_k[q]), square since the pivot sets pair up.
            let lp: Vec<u128> = (0..r1).map(|p| cache.keys.key(0, piv.left(k + 1, p))).collect();
            keys.clear();
            for &kq in &rk {
                keys.extend(lp.iter().map(|&kp| kp.wrapping_add(kq)));
            }
            let mut pm = vec![0.0; r1 * r1];
            cache.fetch(
                &keys,
                |e, buf| {
                    buf[..k + 1].copy_from_slice(piv.left(k + 1, e % r1));
                    buf[k + 1..].copy_from_slice(piv.right(k, e / r1));
                },
                &mut pm,
            )?;
            solve_right(&pm, r1, &mut data, r0 * n)?;
        }
        cores.push(Core::from_data(r0, n, r1, data)?);
    }
    TensorTrain::new(cores)
}
