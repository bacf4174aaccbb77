//! Rank-adaptive 2-site cross interpolation (TCI) of a black-box function on a grid.
//!
//! The design follows TensorCrossInterpolation.jl / xfac: pivots per bond are chosen by a
//! rank-revealing LU with full pivoting on candidate blocks of the 2-site matrix
//! `Pi_b = f((I_b x n_b), (n_{b+1} x J_{b+1}))`, found by rook search (a few alternating
//! row/column passes) instead of evaluating whole `Pi` matrices. Each bond update redoes
//! the truncated LU from scratch, so ranks grow and shrink with the tolerance. Old pivots
//! stay candidates (pivot history, non-strict nesting). The result is the TCI "TT form"
//! `T_1 P_1^{-1} T_2 ... T_d`, which interpolates `f` at the pivots.
//!
//! The function is called with large batches (whole blocks at once, only indices not yet
//! in the cache), so a caller may evaluate them in parallel or remotely.
//!
//! Modules: [`lu`] (rrLU and solves), [`cache`] (evaluation cache), [`slots`] (its key table), [`pivots`] (index sets),
//! [`rook`] (the rook search of a bond, alone or several in lockstep), [`sweep`] (the sweep driver, stopping rule and TT assembly),
//! [`search`] (the error search before convergence),
//! [`skeleton`] (a new function on fixed pivots, no search: [`interpolate`]).

mod cache;
mod lu;
mod memo;
mod pivots;
mod rook;
mod search;
mod skeleton;
mod slots;
mod sweep;

pub use cache::KeyHasher;
pub use pivots::Pivots;
pub use skeleton::{interpolate, Skeleton};
pub use sweep::{MID_SWEEP_STOP_FACTOR, MIXED_PIVOTS_BLOWUP, STALL_HALF_SWEEPS};

use crate::error::{ensure_arg, Result};
use crate::tensor_train::TensorTrain;

/// Options of [`cross`].
#[derive(Clone, Debug)]
pub struct CrossOptions {
    /// Relative tolerance: pivots are truncated at `pivot_margin * tol * max|f|` (max over
    /// all values seen), and convergence needs the hold-out relative RMS error below `tol`.
    pub tol: f64,
    /// The rrLU's truncation as a fraction of `tol`, in (0, 1]. Why below 1: truncating at
    /// `tol` in the max norm leaves a relative L2 error near `tol` itself, so the hold-out
    /// check sits on its threshold and the sweeps spin (corrgauss5 at 1e-3: 30 half-sweeps
    /// at unchanged ranks, hold-out 1.03e-3, 2.0 M evaluations; with 0.25 it converges in
    /// 0.5-0.7 M). When the hold-out still disagrees for [`STALL_HALF_SWEEPS`] half-sweeps
    /// in a row after the pivots were satisfied, the margin is halved, down to
    /// `min_pivot_margin`.
    pub pivot_margin: f64,
    /// The smallest margin the stall rule halves `pivot_margin` to, in (0, pivot_margin];
    /// `pivot_margin` itself turns the rule off.
    pub min_pivot_margin: f64,
    /// Largest bond rank.
    pub max_rank: usize,
    /// Budget of unique evaluations (hold-out points included). Checked before each bond
    /// update, so a run may exceed it by one bond update plus the final core assembly.
    pub max_evals: usize,
    /// Largest number of half-sweeps (one pass over the bonds in one direction).
    pub max_sweeps: usize,
    /// Random grid points for the hold-out check (evaluated once, counted in `evals`).
    pub holdout: usize,
    /// Seed of every random choice (hold-out set, rook extras): same seed, same result.
    pub seed: u64,
    /// Rook passes per bond update once the rank is revealed (rounded up to an odd count
    /// so the site's block stays cached). More are run while the rank grows. 1 (each
    /// half-sweep searches one side of every bond; the next half-sweep the other) took
    /// 25-40 % fewer evaluations than 3 on ackley10 and corrgauss5, the same elsewhere.
    pub rook_passes: usize,
    /// Pivots of an earlier run to start from (warm start); `None` starts from the
    /// largest `|f|` of a random sample.
    pub initial_pivots: Option<Pivots>,
    /// Unique evaluations the caller expects (e.g. the previous run's count on a similar
    /// function): sizes the evaluation cache (with a quarter more, as ranks grow between
    /// TTPI iterations) so that it does not rehash while it fills. A hint only; 0 starts
    /// small. Results do not depend on it.
    pub expected_evals: usize,
    /// Error search before `Converged` ([`search`]): at most this many climbs of
    /// `|f - f_TT|` per search, each from an outlier of a random pool (the hold-out set
    /// and `error_search_probes` more points; an outlier's error exceeds
    /// `search::OUTLIER_FACTOR` times the pool's median), largest first, one per feature
    /// (an outlier in the tail of a feature already climbed to is skipped). An end point
    /// whose error exceeds `error_search_gate * tol * max|f|` becomes a global pivot and
    /// the sweeps go on; the search repeats at the next convergence. 0: off, the stopping
    /// rule trusts its pivot and hold-out errors. Default 4 (session 28; needles6 has
    /// three bumps; a search with no outliers climbs nowhere and costs nothing beyond
    /// the probes).
    pub error_search: usize,
    /// The error search's threshold as a multiple of the tolerance. The tolerance bounds
    /// an RMS error, and pointwise errors of a good approximation exceed it (ackley10 at
    /// 1e-6: a gate of 1 "found" something every time, 4.8-5.4 M evaluations); a missed
    /// feature is off by orders of magnitude more (needles6: 20 times max|f| seen).
    pub error_search_gate: f64,
    /// Passes over the variables of each climb of the error search.
    pub error_search_cycles: usize,
    /// Grid points the error search draws (at its first run: a randomly shifted Halton
    /// sequence, [`search`]) and evaluates once, to find a missed feature's tail among
    /// them (counted in `evals` and `search_evals`). A feature whose detectable tail
    /// fills a fraction `v` of the box is missed by `P` uniform random points with
    /// probability about `exp(-v P)`, and less often by the sequence, which leaves fewer
    /// large holes (needles6, `v` ~ 1e-3 per bump, 320 seeds: a bump missed on 2 seeds
    /// with 3,000 of these probes, on 13 with 3,000 random ones and on 6 with 4,000
    /// random ones; session 28). The default 3,000 (a pool of 4,000 with the default
    /// hold-out) is what every function pays for that insurance. 0: the hold-out set
    /// alone.
    pub error_search_probes: usize,
    /// The order of the bond updates within a half-sweep ([`BondOrder`]).
    pub bond_order: BondOrder,
    /// While a bond's rank grows (its last rook pass kept every row and column of the
    /// block) and is at least 6, each pass adds `max(1, r / growth_divisor)` random extra
    /// lines instead of `r / 4` (4, the default, turns it off). Fewer evaluations, but
    /// the crosses stop nearer their tolerance. Session 19, `cross_bench` over seeds 0..32,
    /// 4 -> 2: ackley10 (1e-6) mean evaluations 412k -> 361k, max 555k -> 492k, worst
    /// relative error 1.11e-6 -> 1.87e-6; corrgauss5 (1e-3) mean 551k -> 519k, max
    /// 798k -> 680k, seeds above 1e-3 one (1.01e-3) -> three (up to 1.38e-3); gmm10,
    /// gmm20, rosen10, sines30 and needles6 (ranks up to 5) identical.
    pub growth_divisor: usize,
    /// After a half-sweep whose pivots were satisfied but whose hold-out error was not
    /// below `tol`, check the hold-out after each bond update of the next half-sweep and
    /// stop there (`Converged`) once it is below [`MID_SWEEP_STOP_FACTOR`] `* tol` (0.5: an
    /// early exit asks for a margin the half-sweep's own end does not). Costs a TT
    /// assembly per bond update of those half-sweeps (the cores' fibers the bond updates
    /// have not evaluated yet count as evaluations). Session 21, `cross_bench`: ackley10
    /// (1e-6), seeds 0..8, median / max evaluations 371k / 518k -> 279k / 394k (worst
    /// error 8.7e-7 -> 6.4e-7), seeds 0..32 390k / 555k -> 274k / 394k (worst error
    /// 1.11e-6 both); corrgauss5 (1e-3) 517k / 612k -> 542k / 630k (worst 9.2e-4 both),
    /// needles6 12.4k / 15.8k -> 10.6k / 16.6k; gmm10, gmm20, rosen10 and sines30 never
    /// meet the condition (identical). With the error search on, the stop also needs a
    /// pool without outliers (the search's climbs wait for the half-sweep's end). TTPI
    /// turns it off (its policies were validated without it).
    pub mid_sweep_stop: bool,
}

/// The order of the 2-site bond updates within a half-sweep.
///
/// Bond `b`'s update reads the pivot sets of bonds `b - 1` and `b + 1` and writes its own,
/// so bonds of the same parity are independent and may be searched together.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BondOrder {
    /// One bond after the other, in the sweep's direction: each update sees its
    /// neighbour's new pivots. `(d - 1) x passes` calls of `f` per half-sweep.
    #[default]
    Sequential,
    /// In the first sweep (forward and back) all even bonds together, then all odd ones
    /// (odd first backward): the rook passes of one group share each call of `f`, about
    /// `2 x passes` calls per half-sweep whatever `d`, for a remote `f` where every call
    /// is a round trip. Later half-sweeps are sequential. Why only the first sweep: with
    /// every half-sweep even-odd, a new pivot travels two bonds per half-sweep instead of
    /// all of them, ranks zig-zag between even and odd bonds, and hard crosses needed far
    /// more evaluations (TTPI hard-move(12): 99 %, mu 0.654); a warm-started cross that
    /// converges in its first sweep keeps all the savings. Experimental: TTPI's pushing
    /// still trains to 77.6 % (100 % sequential).
    EvenOdd,
}

impl Default for CrossOptions {
    fn default() -> Self {
        CrossOptions {
            tol: 1e-10,
            max_rank: 100,
            max_evals: 10_000_000,
            max_sweeps: 40,
            holdout: 1000,
            seed: 0,
            rook_passes: 1,
            pivot_margin: 0.25,
            min_pivot_margin: 1.0 / 1024.0,
            initial_pivots: None,
            expected_evals: 0,
            error_search: 4,
            error_search_gate: 100.0,
            error_search_cycles: 3,
            error_search_probes: 3_000,
            bond_order: BondOrder::Sequential,
            growth_divisor: rook::EXTRAS_DIVISOR,
            mid_sweep_stop: true,
        }
    }
}

/// Why [`cross`] stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Termination {
    /// Pivot error and hold-out error both below the tolerance.
    Converged,
    /// The evaluation budget ran out. When it ran out inside a half-sweep, the result is
    /// the TT of the pivots then, unless its hold-out error shows it blew up (see
    /// [`MIXED_PIVOTS_BLOWUP`]): then the last finished half-sweep's.
    MaxEvals,
    /// The rank cap was hit on two consecutive half-sweeps without converging.
    MaxRank,
    /// The half-sweep budget ran out.
    MaxSweeps,
}

/// The result of [`cross`].
#[derive(Clone, Debug)]
pub struct CrossResult {
    /// The approximation (TCI TT form, interpolating `f` at the pivots).
    pub tt: TensorTrain,
    /// Unique evaluations of `f`, hold-out points included.
    pub evals: usize,
    /// Calls of `f` (each a batch the cross waits for: one round trip when `f` is remote).
    pub calls: usize,
    pub termination: Termination,
    /// Half-sweeps performed.
    pub sweeps: usize,
    /// Largest residual over the bonds' last rrLU blocks, relative to `max|f|` seen.
    pub pivot_error: f64,
    /// Relative RMS error on the hold-out points (`None` when `holdout == 0`).
    pub holdout_error: Option<f64>,
    /// The final pivots, for a warm start of a later call: those `tt` was built on, plus
    /// any global pivots inserted after it was built. When the last finished half-sweep's
    /// TT is kept ([`Termination::MaxEvals`]), that half-sweep's pivots (and its inserted
    /// global pivots).
    pub pivots: Pivots,
    /// The last error search ([`CrossOptions::error_search`]): the largest `|f - f_TT|` it
    /// met, relative to `max|f|` (`None`: no search ran).
    pub search_error: Option<f64>,
    /// Evaluations spent by the error searches (included in `evals`).
    pub search_evals: usize,
}

/// Cross approximation of `f` on the grid `sizes` (`n_k >= 1` values of variable `k`).
///
/// `f(idx, out)` receives `out.len()` multi-indices, row-major (`sizes.len()` entries each)
/// and fills `out`; it is never asked for the same index twice. Cost: about
/// `O(sweeps * d * passes * n r^2)` evaluations and `O(sweeps * d * passes * n r^3)`
/// arithmetic for ranks `r`.
///
/// Errors: `InvalidArgument` for empty sizes, `tol` not in (0, 1), zero `max_rank` or
/// `max_sweeps` or `rook_passes`, `growth_divisor` outside 1..=4, a `holdout` or
/// `error_search_probes` whose index array cannot exist, or pivots that do not fit;
/// `ZeroFunction` when every value seen is zero; `NonFinite` for NaN/inf values; `f`'s
/// own errors unchanged.
pub fn cross<F>(sizes: &[usize], f: F, opts: &CrossOptions) -> Result<CrossResult>
where
    F: FnMut(&[u32], &mut [f64]) -> Result<()>,
{
    ensure_arg!(
        !sizes.is_empty() && sizes.iter().all(|&n| n >= 1 && n <= u32::MAX as usize),
        "sizes {sizes:?} must be non-empty and positive"
    );
    ensure_arg!(
        opts.tol > 0.0 && opts.tol < 1.0,
        "tol {} must lie in (0, 1)",
        opts.tol
    );
    ensure_arg!(opts.max_rank >= 1, "max_rank must be at least 1");
    ensure_arg!(opts.max_sweeps >= 1, "max_sweeps must be at least 1");
    ensure_arg!(opts.rook_passes >= 1, "rook_passes must be at least 1");
    ensure_arg!(
        (1..=rook::EXTRAS_DIVISOR).contains(&opts.growth_divisor),
        "growth_divisor {} must lie in 1..={}",
        opts.growth_divisor,
        rook::EXTRAS_DIVISOR
    );
    ensure_arg!(
        opts.pivot_margin > 0.0 && opts.pivot_margin <= 1.0,
        "pivot_margin {} must lie in (0, 1]",
        opts.pivot_margin
    );
    ensure_arg!(
        opts.error_search_gate.is_finite() && opts.error_search_gate > 0.0,
        "error_search_gate {} must be positive",
        opts.error_search_gate
    );
    ensure_arg!(
        opts.min_pivot_margin > 0.0 && opts.min_pivot_margin <= opts.pivot_margin,
        "min_pivot_margin {} must lie in (0, pivot_margin = {}]",
        opts.min_pivot_margin,
        opts.pivot_margin
    );
    // The hold-out points and the probes are drawn as one index array each.
    for (what, n) in [
        ("holdout", opts.holdout),
        ("error_search_probes", opts.error_search_probes),
    ] {
        ensure_arg!(
            n.checked_mul(sizes.len())
                .is_some_and(|m| m <= isize::MAX as usize / 4),
            "{what} {n}: too many points of {} variables to index",
            sizes.len()
        );
    }
    if let Some(p) = &opts.initial_pivots {
        p.validate(sizes)?;
    }
    sweep::run(sizes, f, opts)
}
