//! TTGO: deterministic optimisation of a TT by beam search (paper 2.7, A.9-A.12).
//!
//! The TT is right-orthogonalised, so the squared norm of a partial contraction is the sum
//! of squares of all its completions (paper eq. 14 with `beta = I`); a beam keeps the `K`
//! heaviest prefixes site by site, preferring local peaks along continuous variables
//! (Algorithm 4). A norm beam finds `argmax |T|`, not `argmax T`, so:
//!
//! - [`maximize`] estimates the extremes first (A.10: a beam on `T`; if its largest
//!   `|value|` is positive, a second beam on `T - p_max` finds the minimum), then runs the
//!   beam on `T - c` with `c = p_min - margin (p_max - p_min)` (A.11), a scalar shift of
//!   rank one (squaring the TT would square the ranks). `T - c >= 0` makes the largest
//!   `|value|` the largest value. The whole final beam is scored by exact (signed) values
//!   and the best point is refined coordinate by coordinate on exact values, then by the
//!   anchored recursion ([`anchored`]), which may change every variable at once.
//! - [`minimize`] maximises `-T`.
//! - [`maximize_from`] / [`minimize_from`] also refine given starting points (a cross's
//!   pivots); the anchored recursion then starts from the best few candidates.
//!
//! What is guaranteed: the returned value is the TT's exact value at the returned point,
//! no coordinate change improves it (after refinement), with `K >= prod_{k<d} n_k` it is
//! the exact optimum, and so it is on chain sums `sum_k h_k(x_k, x_{k+1})` (rosenbrock:
//! the anchored recursion is Viterbi's there) whatever `K`. What is not: with a smaller
//! beam, a narrow peak whose completions carry little mass (a spike over a broad
//! background) can be missed by the beam; only a start near it ([`maximize_from`]) finds
//! it then.
//! - [`Ttgo`] does the same for many states at once (policy retrieval, A.12): the shifted,
//!   orthogonalised TT is built once; each state is folded into a row vector and the beam
//!   runs over the remaining variables.
//!
//! Not implemented: Algorithm 4's extra sweeps (`n_sweeps > 1`); coordinate refinement
//! plays their role at a lower cost.

mod anchored;
mod batch;
mod beam;
mod kernel;
mod refine;

pub use batch::{Ttgo, TtgoScratch};

use crate::algebra::{add_scalar, scale};
use crate::error::{ensure_arg, ensure_shape, Result};
use crate::grid::Grid;
use crate::ortho::right_orthogonalize;
use crate::tensor_train::TensorTrain;
use anchored::Anchored;
use beam::Beam;
use refine::Refine;

/// How the beam treats a variable's neighbours when it prefers local peaks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum VarKind {
    /// Never penalised: neighbouring indices are unrelated values.
    Discrete,
    /// A continuous variable on an interval: index `i` is compared with `i - 1` and
    /// `i + 1` (one neighbour at the ends).
    #[default]
    Continuous,
    /// A continuous variable on a circle: neighbours wrap (`0` and `n - 1` are adjacent).
    Periodic,
}

impl VarKind {
    /// The kind matching a grid.
    pub fn of_grid(g: &Grid) -> Self {
        match g {
            Grid::Discrete { .. } => VarKind::Discrete,
            Grid::Periodic { .. } => VarKind::Periodic,
            Grid::Uniform { .. } => VarKind::Continuous,
        }
    }
}

/// Parameters of TTGO.
#[derive(Clone, Debug, PartialEq)]
pub struct TtgoOptions {
    /// Beam width `K` (prefixes kept per site); each site keeps `min(K, candidates)`.
    pub beam: usize,
    /// Weight of a child that is not a local peak along a continuous variable, in [0, 1]
    /// (paper: 1e-3). 1 disables peak priority.
    pub peak_eps: f64,
    /// Maximum number of coordinate-refinement passes on the best point (0: none).
    pub refine_passes: usize,
    /// Half-width of the refinement's candidate window along continuous (and periodic)
    /// variables in [`Ttgo`]'s queries: the `2 w + 1` nodes nearest the current index
    /// (clamped at the ends, not wrapped) instead of all of them; 0: every node.
    /// Discrete variables always try every value. A window reads `(2 w + 1) / n` of each
    /// core, so one-state queries refine at a fraction of a pass's memory traffic.
    pub refine_window: usize,
    /// Shift margin as a fraction of the estimated range: the beam runs on
    /// `T - (p_min - margin (p_max - p_min))`. A positive margin keeps the shifted values
    /// positive even where the minimum estimate is slightly too high (or, in [`Ttgo`],
    /// where cubic interpolation in the state undershoots); a large one blurs the ranking
    /// towards averages over completions.
    pub shift_margin: f64,
    /// Kind of each variable; empty means all [`VarKind::Continuous`] for [`maximize`]
    /// and [`minimize`], and the kinds of the grids for [`Ttgo::new`].
    pub kinds: Vec<VarKind>,
    /// Prefixes kept per node by the anchored recursion that ends [`maximize`] and
    /// [`maximize_from`] ([`anchored`]: it may change every variable at once, and is
    /// exact on chain sums such as rosenbrock with width 1); 0 turns it off. [`Ttgo`]
    /// (policies) does not use it. Width 1 from 2 starts found what width 2 from 4 did on
    /// every benchmark function and seed (rosen10's and corrgauss5's true extrema), and
    /// costs `cross_bench`'s TTGO (max and min from the pivots) 3.2 -> 5.0 ms on gmm10,
    /// 11.6 -> 15.5 ms on gmm20, 3.4 -> 5.2 ms on sines30 (medians over 8 seeds).
    pub anchored_width: usize,
}

impl Default for TtgoOptions {
    fn default() -> Self {
        TtgoOptions {
            beam: 20,
            peak_eps: 1e-3,
            refine_passes: 3,
            refine_window: 0,
            shift_margin: 0.05,
            kinds: Vec::new(),
            anchored_width: 1,
        }
    }
}

impl TtgoOptions {
    /// Checks the parameters for a TT of `d` variables and returns the kind of each.
    fn resolve_kinds(&self, d: usize, default: impl Fn(usize) -> VarKind) -> Result<Vec<VarKind>> {
        ensure_arg!(self.beam >= 1, "beam width must be at least 1");
        ensure_arg!(
            (0.0..=1.0).contains(&self.peak_eps),
            "peak_eps {} must lie in [0, 1]",
            self.peak_eps
        );
        ensure_arg!(
            self.shift_margin.is_finite() && self.shift_margin >= 0.0,
            "shift_margin {} must be finite and non-negative",
            self.shift_margin
        );
        ensure_shape!(
            self.kinds.is_empty() || self.kinds.len() == d,
            "{} variable kinds for a TT of dimension {d}",
            self.kinds.len()
        );
        Ok(if self.kinds.is_empty() {
            (0..d).map(default).collect()
        } else {
            self.kinds.clone()
        })
    }
}

/// A point of the grid and the TT value there.
#[derive(Clone, Debug, PartialEq)]
pub struct Optimum {
    pub index: Vec<usize>,
    pub value: f64,
}

/// Largest and smallest values found so far, with their points.
struct Extremes {
    max: Optimum,
    min: Optimum,
}

/// Runs one beam on `T - shift` (right-orthogonalised here, O(d n r^3)) and merges its
/// best and worst final candidates into `ext`.
fn probe(
    tt: &TensorTrain,
    shift: f64,
    kinds: &[VarKind],
    opts: &TtgoOptions,
    beam: &mut Beam,
    ext: &mut Extremes,
) {
    let mut s = if shift == 0.0 {
        tt.clone()
    } else {
        add_scalar(tt, -shift)
    };
    right_orthogonalize(&mut s);
    let d = tt.dim();
    let (mut hi, mut lo) = (vec![0; d], vec![0; d]);
    let mut outs = Vec::with_capacity(1);
    beam.run(
        s.cores(),
        &[],
        kinds,
        &[1.0],
        1,
        opts.beam,
        opts.peak_eps,
        &mut hi,
        Some(&mut lo),
        &mut outs,
    );
    let out = outs[0];
    // Exact values on the original TT: the shift cancels up to rounding.
    let (vh, vl) = (
        tt.eval(&hi).unwrap_or(out.best + shift),
        tt.eval(&lo).unwrap_or(out.worst + shift),
    );
    if vh > ext.max.value {
        ext.max = Optimum { index: hi, value: vh };
    }
    if vl < ext.min.value {
        ext.min = Optimum { index: lo, value: vl };
    }
}

/// Estimates both extremes of `T` (paper A.10): a beam on `T` finds the largest `|value|`;
/// when that is the maximum, a beam on `T - p_max` (non-positive) finds the minimum, and
/// symmetrically. Three beams at most. Returns the extremes found.
fn extremes(tt: &TensorTrain, kinds: &[VarKind], opts: &TtgoOptions, beam: &mut Beam) -> Extremes {
    let d = tt.dim();
    let mut ext = Extremes {
        max: Optimum {
            index: vec![0; d],
            value: f64::NEG_INFINITY,
        },
        min: Optimum {
            index: vec![0; d],
            value: f64::INFINITY,
        },
    };
    probe(tt, 0.0, kinds, opts, beam, &mut ext);
    if ext.max.value >= -ext.min.value {
        let c = ext.max.value;
        probe(tt, c, kinds, opts, beam, &mut ext);
    } else {
        let c = ext.min.value;
        probe(tt, c, kinds, opts, beam, &mut ext);
    }
    ext
}

/// The shift `c = p_min - margin (p_max - p_min)` that makes `T - c` non-negative.
fn shift_below(ext: &Extremes, margin: f64) -> f64 {
    ext.min.value - margin * (ext.max.value - ext.min.value)
}

/// Largest value of `tt` over its grid: extremes (two beams), a beam on the shifted TT,
/// then coordinate refinement on exact values and the anchored recursion. Exact whenever
/// `K >= prod_{k<d} n_k`, and on chain sums. Cost O(d n r^3) for three
/// orthogonalisations of rank `r + 1` plus three beams of O(K d n r^2),
/// O(refine_passes d n r^2) for the refinement and O(d w n^2 r) per anchored pass
/// (`w = anchored_width`, at most 4 passes).
pub fn maximize(tt: &TensorTrain, opts: &TtgoOptions) -> Result<Optimum> {
    let kinds = opts.resolve_kinds(tt.dim(), |_| VarKind::Continuous)?;
    let mut beam = Beam::default();
    let mut ext = extremes(tt, &kinds, opts, &mut beam);
    let c = shift_below(&ext, opts.shift_margin);
    probe(tt, c, &kinds, opts, &mut beam, &mut ext);
    let mut best = ext.max;
    if opts.refine_passes > 0 {
        let mut r = Refine::default();
        best.value = r.maximize(tt.cores(), &[1.0], &mut best.index, opts.refine_passes, None, &[]);
    }
    Ok(anchored_best(tt, opts, vec![best]))
}

/// Candidates the anchored recursion starts from in [`maximize_from`]: the best distinct
/// ones after refinement (each costs about as much as a beam of width `n`).
const ANCHORED_STARTS: usize = 2;

/// Passes of the anchored recursion per start (it stops earlier once a pass gains nothing).
const ANCHORED_PASSES: usize = 4;

/// The best of `cands` after the anchored recursion from the [`ANCHORED_STARTS`] best
/// distinct ones (`cands` non-empty; unchanged when `anchored_width` is 0).
fn anchored_best(tt: &TensorTrain, opts: &TtgoOptions, mut cands: Vec<Optimum>) -> Optimum {
    cands.sort_by(|a, b| b.value.total_cmp(&a.value).then_with(|| a.index.cmp(&b.index)));
    cands.dedup_by(|a, b| a.index == b.index);
    if opts.anchored_width > 0 {
        let mut a = Anchored::default();
        for c in cands.iter_mut().take(ANCHORED_STARTS) {
            c.value = a.maximize(
                tt.cores(),
                &[1.0],
                &mut c.index,
                opts.anchored_width,
                ANCHORED_PASSES,
            );
        }
        cands.sort_by(|a, b| b.value.total_cmp(&a.value).then_with(|| a.index.cmp(&b.index)));
    }
    cands.swap_remove(0)
}

/// Smallest value of `tt` over its grid: [`maximize`] of `-tt`. Same cost.
pub fn minimize(tt: &TensorTrain, opts: &TtgoOptions) -> Result<Optimum> {
    minimize_from(tt, opts, &[])
}

/// [`maximize`], then also each of `starts` (grid points, e.g. a cross's pivots:
/// `tt::cross::Pivots::points`) refined on exact values; the best of all. A norm beam
/// weighs the mass of completions, so a tall narrow peak loses to a broad background
/// even when the TT holds the peak exactly; the cross's rrLU picked its pivots where
/// `|f|` stood out, so a peak the cross found is among them. The anchored recursion then
/// runs from the 2 best distinct candidates. Cost: that of [`maximize`] plus
/// O(refine_passes d n r^2) per start and 2 anchored recursions.
pub fn maximize_from(tt: &TensorTrain, opts: &TtgoOptions, starts: &[Vec<usize>]) -> Result<Optimum> {
    let plain = TtgoOptions {
        anchored_width: 0,
        ..opts.clone()
    };
    let mut cands = vec![maximize(tt, &plain)?];
    let sizes = tt.sizes();
    let mut r = Refine::default();
    for s in starts {
        ensure_shape!(
            s.len() == sizes.len() && s.iter().zip(&sizes).all(|(&i, &n)| i < n),
            "start {s:?} is not a point of a grid of sizes {sizes:?}"
        );
        let mut idx = s.clone();
        let value = if opts.refine_passes > 0 {
            r.maximize(tt.cores(), &[1.0], &mut idx, opts.refine_passes, None, &[])
        } else {
            tt.eval(&idx)?
        };
        cands.push(Optimum { index: idx, value });
    }
    Ok(anchored_best(tt, opts, cands))
}

/// [`minimize`] with `starts`, as [`maximize_from`].
pub fn minimize_from(tt: &TensorTrain, opts: &TtgoOptions, starts: &[Vec<usize>]) -> Result<Optimum> {
    let mut o = maximize_from(&scale(tt, -1.0), opts, starts)?;
    o.value = -o.value;
    Ok(o)
}
