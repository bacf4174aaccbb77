//! Batched, conditioned TTGO: `argmax_a T(s, a)` for many states `s` (policy retrieval,
//! paper A.12).
//!
//! Built once per TT: the extremes of `T` over its grid (A.10), the shift
//! `S = T - c >= 0` (A.11) and its right-orthogonalisation. Orthogonalisation keeps the
//! tensor, so folding a state's interpolated slices of the first `m` cores into a row
//! vector conditions `S` exactly as it would `T`; the cores after `m` are right-orthogonal,
//! so the beam over them ranks by sums of squares of completions. Because `S > 0`, the
//! largest `|S|` is the largest `S`, hence the largest `T` for that state.
//!
//! [`Ttgo::argmax_batch`] runs the beams of [`BATCH_ROWS`]`/ K` states together (see
//! [`super::beam`]); a state's result is the same as alone ([`Ttgo::argmax_with`]).

use super::beam::{gram_tables, Beam, BeamOutcome, Gram};
use super::refine::Refine;
use super::{extremes, shift_below, TtgoOptions, VarKind};
use crate::algebra::add_scalar;
use crate::error::{ensure_arg, ensure_shape, Result};
use crate::function::{EvalScratch, PrefixCache, TtFunction};
use crate::ortho::right_orthogonalize;

/// A TT prepared for repeated conditioned optimisation over its last `d - m` variables.
/// Queries take `&self`, so callers may split a batch over threads (one [`TtgoScratch`]
/// per thread).
#[derive(Clone, Debug)]
pub struct Ttgo {
    /// `T - shift`, right-orthogonalised, on the grids of `T`.
    shifted: TtFunction,
    shift: f64,
    n_prefix: usize,
    kinds: Vec<VarKind>,
    opts: TtgoOptions,
    /// Gram tables of the free cores where they pay ([`gram_tables`]).
    grams: Vec<Option<Gram>>,
    /// The refinement's window half-width per free site (0: every node).
    windows: Vec<usize>,
}

/// Beam rows per batch of states (`states = max(1, BATCH_ROWS / K)`): enough that each
/// core is read once for many rows, few enough that a site's product stays near the
/// cache.
pub const BATCH_ROWS: usize = 64;

thread_local! {
    /// [`Ttgo::argmax_batch`]'s buffers on this thread (a scratch and the batch's rows).
    static SCRATCH: std::cell::RefCell<(TtgoScratch, Vec<f64>)> = Default::default();
}

/// Per-thread buffers for [`Ttgo`] queries; after the first query nothing is allocated.
#[derive(Clone, Debug, Default)]
pub struct TtgoScratch {
    eval: EvalScratch,
    prefix: PrefixCache,
    row: Vec<f64>,
    beam: Beam,
    refine: Refine,
    idx: Vec<usize>,
    outs: Vec<BeamOutcome>,
}

impl Ttgo {
    /// Prepares `f` for conditioning on its first `n_prefix` variables (`n_prefix < d`).
    /// Variable kinds come from `opts.kinds` or, if empty, from the grids. Cost: three
    /// beams over the whole TT to find its extremes, one orthogonalisation of rank `r + 1`:
    /// O(d n r^3 + K d n r^2).
    pub fn new(f: &TtFunction, n_prefix: usize, opts: &TtgoOptions) -> Result<Self> {
        let d = f.dim();
        ensure_arg!(
            n_prefix < d,
            "{n_prefix} conditioned variables leave nothing to optimise in a TT of dimension {d}"
        );
        let kinds = opts.resolve_kinds(d, |k| VarKind::of_grid(&f.grids[k]))?;
        let mut beam = Beam::default();
        let ext = extremes(&f.tt, &kinds, opts, &mut beam);
        let shift = shift_below(&ext, opts.shift_margin);
        let mut s = add_scalar(&f.tt, -shift);
        right_orthogonalize(&mut s);
        let grams = gram_tables(&s.cores()[n_prefix..]);
        let shifted = TtFunction::new(s, f.grids.clone(), f.interp.clone())?;
        let windows = kinds[n_prefix..]
            .iter()
            .map(|&k| {
                if k == VarKind::Discrete {
                    0
                } else {
                    opts.refine_window
                }
            })
            .collect();
        Ok(Ttgo {
            windows,
            shifted,
            shift,
            n_prefix,
            kinds,
            opts: opts.clone(),
            grams,
        })
    }

    /// Number of conditioned (state) variables `m`.
    pub fn n_prefix(&self) -> usize {
        self.n_prefix
    }

    /// Number of optimised variables `d - m`.
    pub fn n_free(&self) -> usize {
        self.shifted.dim() - self.n_prefix
    }

    /// The constant `c` with `shifted() = T - c`.
    pub fn shift(&self) -> f64 {
        self.shift
    }

    /// The shifted, right-orthogonalised TT. Row vectors for [`Self::argmax_row_with`]
    /// must come from this TT (e.g. `shifted().prefix_into`), not from the original one,
    /// whose bond basis differs.
    pub fn shifted(&self) -> &TtFunction {
        &self.shifted
    }

    /// Best completion of one state `x` (length `m`, continuous values, interpolated as the
    /// grids say): writes the `d - m` indices to `out_idx` and returns `T(x, a*)`.
    /// O(m r^2 s + K sum_{k>m} n_k r^2) with stencil size `s`; no allocation once `scratch`
    /// has grown.
    pub fn argmax_with(&self, x: &[f64], scratch: &mut TtgoScratch, out_idx: &mut [u32]) -> Result<f64> {
        ensure_shape!(
            x.len() == self.n_prefix,
            "state of {} values, expected {}",
            x.len(),
            self.n_prefix
        );
        let row = self.shifted.prefix_into(x, &mut scratch.eval);
        scratch.row.clear();
        scratch.row.extend_from_slice(row);
        let row = std::mem::take(&mut scratch.row);
        let out = self.argmax_row_with(&row, scratch, out_idx);
        scratch.row = row;
        out
    }

    /// Best completion from a row vector of `shifted()` conditioned on the first `m`
    /// variables (length `r_m`). Writes `d - m` indices, returns the value of `T`.
    pub fn argmax_row_with(
        &self,
        row: &[f64],
        scratch: &mut TtgoScratch,
        out_idx: &mut [u32],
    ) -> Result<f64> {
        let mut value = [0.0];
        self.argmax_rows_with(row, 1, scratch, out_idx, &mut value)?;
        Ok(value[0])
    }

    /// Best completions from `nb` row vectors (`nb x r_m`, row-major) of `shifted()`, all
    /// beams run together: indices row-major in `out_idx` (`d - m` each), values of `T`
    /// in `out_val`. Each state's result is the one [`Self::argmax_row_with`] gives it.
    pub fn argmax_rows_with(
        &self,
        rows: &[f64],
        nb: usize,
        scratch: &mut TtgoScratch,
        out_idx: &mut [u32],
        out_val: &mut [f64],
    ) -> Result<()> {
        let m = self.n_prefix;
        let cores = &self.shifted.tt.cores()[m..];
        let (r, f) = (cores[0].r0, cores.len());
        ensure_shape!(
            rows.len() == nb * r && out_val.len() == nb,
            "{} row values and {} value slots for {nb} rows of length {r}",
            rows.len(),
            out_val.len()
        );
        ensure_shape!(
            out_idx.len() == nb * f,
            "{} index slots for {nb} states of {f} free variables",
            out_idx.len()
        );
        let idx = &mut scratch.idx;
        idx.resize(nb * f, 0);
        scratch.beam.run(
            cores,
            &self.grams,
            &self.kinds[m..],
            rows,
            nb,
            self.opts.beam,
            self.opts.peak_eps,
            idx,
            None,
            &mut scratch.outs,
        );
        for p in 0..nb {
            let idx = &mut idx[p * f..(p + 1) * f];
            let mut value = scratch.outs[p].best;
            if self.opts.refine_passes > 0 {
                let first = Some(scratch.beam.first_product(p));
                value = scratch.refine.maximize(
                    cores,
                    &rows[p * r..(p + 1) * r],
                    idx,
                    self.opts.refine_passes,
                    first,
                    &self.windows,
                );
            }
            for (o, &i) in out_idx[p * f..(p + 1) * f].iter_mut().zip(idx.iter()) {
                *o = i as u32;
            }
            out_val[p] = value + self.shift;
        }
        Ok(())
    }

    /// Best completions of `out_val.len()` states stored row-major in `states` (`m`
    /// values each): indices row-major in `out_idx` (`d - m` each), values of `T` in
    /// `out_val`. The beams of `max(1, BATCH_ROWS / K)` states run together; the buffers
    /// are the thread's, kept between calls, so nothing is allocated per state.
    pub fn argmax_batch(&self, states: &[f64], out_idx: &mut [u32], out_val: &mut [f64]) -> Result<()> {
        let (m, f) = (self.n_prefix, self.n_free());
        let n = out_val.len();
        ensure_shape!(
            states.len() == n * m && out_idx.len() == n * f,
            "{} state values and {} index slots for {n} states ({m} values, {f} indices each)",
            states.len(),
            out_idx.len()
        );
        // One scratch per thread, kept between calls: a one-state query (acting) would
        // otherwise allocate and fault in every buffer of the beam each time.
        SCRATCH.with(|cell| match cell.try_borrow_mut() {
            Ok(mut guard) => {
                let (scratch, rows) = &mut *guard;
                self.argmax_batch_with(states, out_idx, out_val, scratch, rows)
            }
            // Re-entered on this thread (not done today): fresh buffers.
            Err(_) => {
                self.argmax_batch_with(states, out_idx, out_val, &mut Default::default(), &mut Vec::new())
            }
        })
    }

    /// [`Self::argmax_batch`] on given buffers (shapes already checked).
    fn argmax_batch_with(
        &self,
        states: &[f64],
        out_idx: &mut [u32],
        out_val: &mut [f64],
        scratch: &mut TtgoScratch,
        rows: &mut Vec<f64>,
    ) -> Result<()> {
        let (m, f) = (self.n_prefix, self.n_free());
        let n = out_val.len();
        let r = self.shifted.tt.cores()[m].r0;
        let per = (BATCH_ROWS / self.opts.beam.max(1)).max(1);
        // The thread's cache may hold a row of another TT.
        scratch.prefix.forget();
        rows.reserve(per * r);
        let mut start = 0;
        while start < n {
            let nb = per.min(n - start);
            rows.clear();
            for p in start..start + nb {
                let row = self
                    .shifted
                    .prefix_cached(&states[p * m..(p + 1) * m], &mut scratch.prefix);
                rows.extend_from_slice(row);
            }
            self.argmax_rows_with(
                rows,
                nb,
                scratch,
                &mut out_idx[start * f..(start + nb) * f],
                &mut out_val[start..start + nb],
            )?;
            start += nb;
        }
        Ok(())
    }
}
