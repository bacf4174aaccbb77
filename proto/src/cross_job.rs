//! Cross jobs: a whole cross interpolation run by a worker, next to the kernel it samples.
//!
//! A remote cross otherwise costs the coordinator one request round per rook pass (each
//! a round trip) and all of the cross's bookkeeping (the evaluation cache, index
//! assembly, the rrLU). A [`CrossQuery`] sends the cross's options and warm-start pivots
//! once; the worker runs `tt::cross::cross` on its own threads with the same kernel a
//! [`crate::Batch`] of that kind would run, and answers one [`CrossReply`]: the TT, its
//! pivots and the cross's report. The cross is deterministic given its options and its
//! function's values, so the reply is the TT the coordinator would have built.

use tt::cross::{BondOrder, CrossOptions, Pivots, Termination};
use tt::{Interp, TtFunction};

use crate::error::{check_limit, ProtoError, Result};
use crate::hash::{JobId, ModelHash};
use crate::limits::Limits;
use crate::message::{KernelKind, ModelRef};

/// Largest `max_evals` a cross job may ask for (2^30): a bound on the worker's memory
/// (its evaluation cache holds every value).
pub const MAX_CROSS_EVALS: u64 = 1 << 30;
/// Largest `max_rank` (the rrLU is cubic in it).
pub const MAX_CROSS_RANK: u64 = 4096;
/// Largest `max_sweeps`, `holdout`, `error_search_probes` and `error_search_cycles`
/// (each a loop or an allocation the worker pays for).
pub const MAX_CROSS_COUNT: u64 = 1 << 24;

/// A cross's options as they travel: every field of `tt::cross::CrossOptions` except the
/// warm-start pivots, which travel in the bulk ([`CrossQuery::warm`]).
#[derive(Clone, Debug, PartialEq)]
pub struct CrossSpec {
    pub tol: f64,
    pub pivot_margin: f64,
    pub min_pivot_margin: f64,
    pub max_rank: u64,
    pub max_evals: u64,
    pub max_sweeps: u64,
    pub holdout: u64,
    pub seed: u64,
    pub rook_passes: u64,
    pub expected_evals: u64,
    pub error_search: u64,
    pub error_search_gate: f64,
    pub error_search_cycles: u64,
    pub error_search_probes: u64,
    /// 0 sequential, 1 even-odd ([`BondOrder`]).
    pub bond_order: u8,
    pub growth_divisor: u64,
    pub mid_sweep_stop: bool,
}

impl CrossSpec {
    /// The options of `o` (its `initial_pivots` aside). O(1).
    pub fn of(o: &CrossOptions) -> Self {
        CrossSpec {
            tol: o.tol,
            pivot_margin: o.pivot_margin,
            min_pivot_margin: o.min_pivot_margin,
            max_rank: o.max_rank as u64,
            max_evals: o.max_evals as u64,
            max_sweeps: o.max_sweeps as u64,
            holdout: o.holdout as u64,
            seed: o.seed,
            rook_passes: o.rook_passes as u64,
            expected_evals: o.expected_evals as u64,
            error_search: o.error_search as u64,
            error_search_gate: o.error_search_gate,
            error_search_cycles: o.error_search_cycles as u64,
            error_search_probes: o.error_search_probes as u64,
            bond_order: match o.bond_order {
                BondOrder::Sequential => 0,
                BondOrder::EvenOdd => 1,
            },
            growth_divisor: o.growth_divisor as u64,
            mid_sweep_stop: o.mid_sweep_stop,
        }
    }

    /// The options back, with `warm` as the initial pivots. The counts were bounded by
    /// [`CrossSpec::validate`]; the cross checks the rest. O(1).
    pub fn options(&self, warm: Option<Pivots>) -> CrossOptions {
        let n = |x: u64| x as usize;
        CrossOptions {
            tol: self.tol,
            pivot_margin: self.pivot_margin,
            min_pivot_margin: self.min_pivot_margin,
            max_rank: n(self.max_rank),
            max_evals: n(self.max_evals),
            max_sweeps: n(self.max_sweeps),
            holdout: n(self.holdout),
            seed: self.seed,
            rook_passes: n(self.rook_passes),
            initial_pivots: warm,
            // A hint that sizes the cache: never more than the budget allows.
            expected_evals: n(self.expected_evals.min(self.max_evals)),
            error_search: n(self.error_search),
            error_search_gate: self.error_search_gate,
            error_search_cycles: n(self.error_search_cycles),
            error_search_probes: n(self.error_search_probes),
            bond_order: if self.bond_order == 1 {
                BondOrder::EvenOdd
            } else {
                BondOrder::Sequential
            },
            growth_divisor: n(self.growth_divisor),
            mid_sweep_stop: self.mid_sweep_stop,
        }
    }

    /// Bounds the counts a worker would pay for; the cross itself refuses options
    /// outside their ranges (tolerances, margins). O(1).
    pub fn validate(&self) -> Result<()> {
        check_limit("cross max_evals", self.max_evals, MAX_CROSS_EVALS)?;
        check_limit("cross max_rank", self.max_rank, MAX_CROSS_RANK)?;
        for (what, x) in [
            ("cross max_sweeps", self.max_sweeps),
            ("cross holdout", self.holdout),
            ("cross rook_passes", self.rook_passes),
            ("cross error_search", self.error_search),
            ("cross error_search_cycles", self.error_search_cycles),
            ("cross error_search_probes", self.error_search_probes),
            ("cross growth_divisor", self.growth_divisor),
        ] {
            check_limit(what, x, MAX_CROSS_COUNT)?;
        }
        if self.bond_order > 1 {
            return Err(ProtoError::Malformed(format!(
                "unknown bond order {}",
                self.bond_order
            )));
        }
        Ok(())
    }
}

/// Run a cross of `kernel` (only [`KernelKind::Advantage`] for now: the advantage on
/// the job's state and action grids, reading the role-1 model) with `spec`, starting
/// from `warm` when given.
#[derive(Clone, Debug, PartialEq)]
pub struct CrossQuery {
    pub job_id: JobId,
    pub batch_id: u64,
    pub kernel: KernelKind,
    pub models: Vec<ModelRef>,
    pub spec: CrossSpec,
    pub warm: Option<Pivots>,
    /// For an Advantage cross: keep the result, with this interpolation on every
    /// variable, as a model the worker holds (the value crosses that follow read it as
    /// their policy, and it need not be sent back); the reply names it.
    pub keep: Option<Interp>,
}

/// A finished cross: the TT (as a model on the cross's grids, linear interpolation; the
/// caller keeps the TT), its pivots and the cross's report (`tt::cross::CrossResult`).
#[derive(Clone, Debug, PartialEq)]
pub struct CrossReply {
    pub job_id: JobId,
    pub batch_id: u64,
    /// The worker process's CPU nanoseconds since its previous reply, as in `Values`.
    pub busy_nanos: u64,
    pub tt: TtFunction,
    pub pivots: Pivots,
    pub evals: u64,
    pub calls: u64,
    pub termination: Termination,
    pub sweeps: u64,
    pub pivot_error: f64,
    pub holdout_error: Option<f64>,
    pub search_error: Option<f64>,
    pub search_evals: u64,
    /// TTGO queries the worker ran for a Backup cross (states whose action it did not
    /// hold yet); 0 for an Advantage cross.
    pub policy_queries: u64,
    /// The hash of `tt`'s blob when the worker kept it as a model ([`CrossQuery::keep`]).
    pub kept: Option<ModelHash>,
}

/// The wire byte of a kept model's interpolation: 0 not kept, 1 linear, 2 cubic.
pub fn keep_code(k: Option<Interp>) -> u8 {
    match k {
        None => 0,
        Some(Interp::Linear) => 1,
        Some(Interp::Cubic) => 2,
    }
}

/// The interpolation of a wire byte ([`keep_code`]).
pub fn keep_of(c: u8) -> Result<Option<Interp>> {
    Ok(match c {
        0 => None,
        1 => Some(Interp::Linear),
        2 => Some(Interp::Cubic),
        c => return Err(ProtoError::Malformed(format!("unknown keep code {c}"))),
    })
}

/// The wire byte of a termination: 1 converged, 2 evaluation budget, 3 rank cap, 4 sweep
/// budget.
pub fn termination_code(t: Termination) -> u8 {
    match t {
        Termination::Converged => 1,
        Termination::MaxEvals => 2,
        Termination::MaxRank => 3,
        Termination::MaxSweeps => 4,
    }
}

/// The termination of a wire byte.
pub fn termination_of(c: u8) -> Result<Termination> {
    Ok(match c {
        1 => Termination::Converged,
        2 => Termination::MaxEvals,
        3 => Termination::MaxRank,
        4 => Termination::MaxSweeps,
        c => return Err(ProtoError::Malformed(format!("unknown cross termination {c}"))),
    })
}

/// Pivot sets with every index below 2^16 and at most `max_points` pivots in all, as
/// [`crate::NodeArray`] packing needs them. O(pivots).
pub(crate) fn check_pivots(p: &Pivots, limits: &Limits) -> Result<()> {
    let d = p.dim();
    check_limit("pivot dimension", d as u64, limits.max_dim as u64)?;
    if p.rows.len() != d.saturating_sub(1) || p.cols.len() != p.rows.len() {
        return Err(ProtoError::Inconsistent(format!(
            "{} row and {} column pivot sets for {d} variables",
            p.rows.len(),
            p.cols.len()
        )));
    }
    let total: usize = p.rows.iter().zip(&p.cols).map(|(r, c)| r.len() + c.len()).sum();
    check_limit("pivot indices", total as u64, limits.max_points as u64)?;
    if let Some(i) = p
        .rows
        .iter()
        .chain(&p.cols)
        .flatten()
        .find(|&&i| i > u32::from(u16::MAX))
    {
        return Err(ProtoError::TooLarge {
            what: "pivot index",
            size: u64::from(*i),
            limit: u64::from(u16::MAX),
        });
    }
    Ok(())
}
