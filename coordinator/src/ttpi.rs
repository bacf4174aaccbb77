//! Policy iteration with tensor trains (paper Algorithm 2), on one machine.
//!
//! Per iteration: the policy pi_k = argmax_a A_{k-1}(s, a) (TTGO); `value_updates` crosses
//! of the Bellman operator B^pi V, each warm-started from the previous pivots; rounding;
//! the advantage rebuilt by cross from the new V; the relative value change decides
//! convergence. Within an iteration the policy is fixed, and the value crosses only ask
//! for grid states, so each state's action is computed once per iteration and cached.
//!
//! With `backup = "max"` the value updates are value-iteration steps instead:
//! `max_a R + gamma V(f(s, a))` over a table of actions, no policy and no TTGO in
//! training (for a small action grid, e.g. cart-pole's one force). A is still built at
//! the end of each iteration for the acting policy. The system the trainer is given may be
//! a [`worker::held::Held`] model (`action_hold`).

use std::time::Instant;

use serde::{Deserialize, Serialize};
use tt::cross::{cross, CrossOptions, CrossResult, Pivots};
use tt::{Grid, TensorTrain, TtFunction};
use worker::System;

use crate::config::TtpiConfig;
use crate::dispatch::{Evaluator, InProcess, Model};
use crate::policy_cache::PolicyCache;

/// What one policy iteration did, for the report and the plots.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    pub iteration: usize,
    pub value_ranks: Vec<usize>,
    pub advantage_ranks: Vec<usize>,
    /// ||V_k - V_{k-1}|| / ||V_{k-1}||.
    pub residual: f64,
    pub value_evals: usize,
    pub advantage_evals: usize,
    /// Calls of the evaluator by the value crosses and skeleton updates (each a round
    /// trip on a cluster; the policy queries they trigger are extra rounds there).
    #[serde(default)]
    pub value_calls: usize,
    /// Calls of the evaluator by the advantage cross.
    #[serde(default)]
    pub advantage_calls: usize,
    pub policy_queries: usize,
    /// Backups done as skeleton updates (on fixed pivots) that passed their check.
    #[serde(default)]
    pub skeleton_updates: usize,
    pub seconds_value: f64,
    pub seconds_advantage: f64,
    pub seconds_policy: f64,
    /// Thread-seconds inside the system's `step` (part of the value and advantage
    /// phases, summed over the worker threads).
    pub seconds_dynamics: f64,
}

/// Why training stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum StopReason {
    Converged,
    MaxIterations,
}

/// The state of a training run: enough to resume it (a checkpoint) or to act.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    pub value: TtFunction,
    pub advantage: TtFunction,
    pub value_pivots: Option<Pivots>,
    pub advantage_pivots: Option<Pivots>,
    pub history: Vec<IterationRecord>,
    pub stop: Option<StopReason>,
}

/// Errors of a training run, one line each.
pub type TrainError = String;

/// Multi-indices (N x d, u32) to grid values (N x d, f64).
pub(crate) fn index_to_points(idx: &[u32], grids: &[Grid], out: &mut Vec<f64>) {
    out.clear();
    let d = grids.len();
    out.extend(
        idx.chunks_exact(d)
            .flat_map(|p| p.iter().zip(grids).map(|(&i, g)| g.node(i as usize))),
    );
}

/// The options of one of TTPI's crosses: `value` picks the value crosses' rook passes, else
/// the advantage crosses'.
pub(crate) fn cross_opts(cfg: &TtpiConfig, value: bool, warm: Option<&Pivots>, seed: u64) -> CrossOptions {
    let (tol, rook_passes) = if value {
        (cfg.value_tol, cfg.value_rook_passes)
    } else {
        (cfg.advantage_tol, cfg.advantage_rook_passes)
    };
    CrossOptions {
        tol,
        max_rank: cfg.max_rank,
        max_evals: cfg.max_evals,
        max_sweeps: cfg.max_sweeps,
        holdout: cfg.holdout,
        seed,
        initial_pivots: if cfg.warm_start { warm.cloned() } else { None },
        // Validated with the config.
        bond_order: cfg.bond_order_kind().unwrap_or_default(),
        rook_passes,
        pivot_margin: cfg.cross_pivot_margin,
        // No stall rule: TTPI's crosses run few half-sweeps, and their policies were
        // validated without it.
        min_pivot_margin: cfg.cross_pivot_margin,
        // Nor the mid-sweep stop unless asked (session 21): off keeps every policy file
        // as it was.
        mid_sweep_stop: cfg.cross_mid_sweep_stop,
        // Nor the error search (the library's default since session 28): its probes
        // would cost every cross of every iteration, and the policies were validated
        // without it; a warm-started cross also starts from pivots that already hold
        // what the last iteration found.
        error_search: 0,
        error_search_probes: 0,
        ..CrossOptions::default()
    }
}

/// The seed of value cross `j` of iteration `k` (both trainers).
pub(crate) fn value_seed(cfg: &TtpiConfig, k: usize, j: usize) -> u64 {
    cfg.seed.wrapping_add(7919 * (k as u64 * 64 + j as u64))
}

/// `tt` on `grids` with `interp` for every continuous variable. O(d) plus a grid copy.
pub(crate) fn tt_function(
    tt: TensorTrain,
    grids: &[Grid],
    interp: tt::Interp,
) -> Result<TtFunction, TrainError> {
    TtFunction::with_interp(tt, grids.to_vec(), interp).map_err(|e| e.to_string())
}

/// `tt` rounded to `round_tol` and the value rank cap, as V on `grids` (both trainers). Rounding
/// after every update, not only after the last: each cross fits its input to `value_tol`,
/// and the residual noise, fed back through the next backup, would otherwise be fitted
/// too and inflate the ranks update by update. O(d n r^3).
pub(crate) fn rounded_value(
    cfg: &TtpiConfig,
    tt: &TensorTrain,
    grids: &[Grid],
    interp: tt::Interp,
) -> Result<TtFunction, TrainError> {
    let r = tt::round::round(tt, cfg.round_tol, cfg.value_rank_cap()).map_err(|e| e.to_string())?;
    tt_function(r, grids, interp)
}

/// V = 0 on `grids` (Alg. 2, line 1). O(d n).
pub(crate) fn zero_value(grids: &[Grid], interp: tt::Interp) -> Result<TtFunction, TrainError> {
    let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
    let tt = TensorTrain::constant(&sizes, 0.0).map_err(|e| e.to_string())?;
    tt_function(tt, grids, interp)
}

/// ||new - old|| / ||old||; the first iteration starts from V = 0 and reports 1.
/// O(d n r^3) for the difference's norm.
pub(crate) fn relative_change(new: &TensorTrain, old: &TensorTrain) -> Result<f64, TrainError> {
    let prev_norm = tt::contract::norm(old);
    if prev_norm <= 0.0 {
        return Ok(1.0);
    }
    let diff = tt::algebra::sub(new, old).map_err(|e| e.to_string())?;
    Ok(tt::contract::norm(&diff) / prev_norm)
}

/// The state after one more iteration `rec`: its history and the stop rule (converged
/// when the relative value change is below `convergence_tol`, else the iteration cap).
pub(crate) fn next_state(
    cfg: &TtpiConfig,
    st: &TrainState,
    rec: IterationRecord,
    value: TtFunction,
    advantage: TtFunction,
    value_pivots: Option<Pivots>,
    advantage_pivots: Pivots,
) -> TrainState {
    let mut history = st.history.clone();
    let converged = rec.residual < cfg.convergence_tol;
    history.push(rec);
    let stop = if converged {
        Some(StopReason::Converged)
    } else if history.len() >= cfg.max_iterations {
        Some(StopReason::MaxIterations)
    } else {
        None
    };
    TrainState {
        value,
        advantage,
        value_pivots,
        advantage_pivots: Some(advantage_pivots),
        history,
        stop,
    }
}

/// The acting policy of a trained state (eval, act, plot, serve, bench): TTGO on A with
/// the acting options, then `lookahead` passes of exact polish on V, each trial action
/// held [`TtpiConfig::acting_hold`] steps. O(that of
/// [`worker::policy::GreedyPolicy::new`]).
pub fn acting_policy(
    st: &TrainState,
    sys: &dyn System,
    cfg: &TtpiConfig,
) -> Result<worker::policy::GreedyPolicy, String> {
    let p = worker::policy::GreedyPolicy::new(&st.advantage, sys, &cfg.policy_options())
        .map_err(|e| format!("policy: {e}"))?;
    let p = p.with_lookahead(&st.value, cfg.lookahead, cfg.acting_hold());
    if cfg.lookahead_table == 0 {
        return Ok(p);
    }
    let table = worker::kernels::action_table(sys, cfg.lookahead_table, crate::config::MAX_BACKUP_ACTIONS)
        .map_err(|e| format!("lookahead_table: {e}"))?;
    Ok(p.with_lookahead_starts(table))
}

/// The trainer: a system, its grids and a configuration.
pub struct Trainer<'a> {
    pub sys: &'a dyn System,
    pub cfg: &'a TtpiConfig,
    eval: Box<dyn Evaluator + 'a>,
    state_grids: Vec<Grid>,
    all_grids: Vec<Grid>,
    interp: tt::Interp,
    advantage_interp: tt::Interp,
    /// The actions the max backup tries (`backup = "max"`), else None.
    backup_table: Option<Vec<f64>>,
}

impl<'a> Trainer<'a> {
    /// A trainer whose kernels run in this process.
    pub fn new(sys: &'a dyn System, cfg: &'a TtpiConfig) -> Result<Self, TrainError> {
        Self::with_evaluator(sys, cfg, Box::new(InProcess::new(sys)))
    }

    /// A trainer whose kernels run on `eval` (e.g. remote workers); `eval` must evaluate
    /// the same system as `sys`.
    pub fn with_evaluator(
        sys: &'a dyn System,
        cfg: &'a TtpiConfig,
        eval: Box<dyn Evaluator + 'a>,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        let state_grids = sys.state_grids();
        let mut all_grids = state_grids.clone();
        all_grids.extend(sys.action_grids());
        Ok(Trainer {
            sys,
            cfg,
            eval,
            state_grids,
            all_grids,
            interp: cfg.interp_kind()?,
            advantage_interp: cfg.advantage_interp_kind()?,
            backup_table: if cfg.max_backup()? {
                Some(worker::kernels::action_table(
                    sys,
                    cfg.backup_actions,
                    crate::config::MAX_BACKUP_ACTIONS,
                )?)
            } else {
                None
            },
        })
    }

    /// V = 0 and A_0 = cross(R) (Alg. 2, lines 1-3).
    pub fn initial_state(&self) -> Result<TrainState, TrainError> {
        let value = zero_value(&self.state_grids, self.interp)?;
        let mut rec = IterationRecord::default();
        let (advantage, pivots) = self.advantage_cross(&value, None, 0, &mut rec)?;
        Ok(TrainState {
            value,
            advantage,
            value_pivots: None,
            advantage_pivots: Some(pivots),
            history: vec![],
            stop: None,
        })
    }

    fn advantage_cross(
        &self,
        value: &TtFunction,
        warm: Option<&Pivots>,
        expected_evals: usize,
        rec: &mut IterationRecord,
    ) -> Result<(TtFunction, Pivots), TrainError> {
        let t0 = Instant::now();
        let ds = self.sys.state_dim();
        let sizes: Vec<usize> = self.all_grids.iter().map(Grid::len).collect();
        // V read with the advantage's own interpolation: A only ranks actions (it feeds no
        // backup, so the contraction argument for linear weights does not apply), and a
        // linearly interpolated V puts a kink into A wherever the next state crosses a
        // cell boundary; across a chain of actuators those kinks cost rank (hard-move(8):
        // advantage ranks grew from 12 to 57 over 13 iterations with V at rank 3).
        let mut value = value.clone();
        value.interp = vec![self.advantage_interp; value.interp.len()];
        let value = Model::new(value);
        let mut dynamics = 0.0;
        let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
            dynamics += self
                .eval
                .advantage_on_grid(&value, &self.all_grids, ds, idx, out)
                .map_err(tt::TtError::Function)?;
            Ok(())
        };
        let seed = self.cfg.seed.wrapping_add(1_000_003 * (rec.iteration as u64 + 1));
        let opts = CrossOptions {
            expected_evals,
            ..cross_opts(self.cfg, false, warm, seed)
        };
        // A cross job on a worker gives the same result; its kernel seconds stay there.
        let res = match self.eval.advantage_cross(&value, &sizes, &opts, self.interp) {
            Some(res) => res?,
            None => cross(&sizes, f, &opts).map_err(|e| format!("advantage cross: {e}"))?,
        };
        tracing::debug!(
            ranks = ?res.tt.ranks(), evals = res.evals, calls = res.calls, termination = ?res.termination,
            sweeps = res.sweeps, holdout = ?res.holdout_error, "advantage cross"
        );
        rec.advantage_evals += res.evals;
        rec.advantage_calls += res.calls;
        rec.advantage_ranks = res.tt.ranks();
        rec.seconds_advantage += t0.elapsed().as_secs_f64();
        rec.seconds_dynamics += dynamics;
        Ok((tt_function(res.tt, &self.all_grids, self.interp)?, res.pivots))
    }

    /// The Bellman backup of the cached policy on `v_prev` as a cross black box: grid
    /// indices in, `R(s, pi(s)) + gamma V(f(s, pi(s)))` out; adds the dynamics
    /// thread-seconds to `dynamics`.
    fn backup_fn<'c, 'e: 'c>(
        &'c self,
        cache: &'c mut PolicyCache<'e>,
        v_prev: &'c Model,
        dynamics: &'c mut f64,
    ) -> impl FnMut(&[u32], &mut [f64]) -> tt::Result<()> + use<'c, 'e, 'a> {
        let mut pts = Vec::new();
        let mut a = Vec::new();
        move |idx: &[u32], out: &mut [f64]| {
            index_to_points(idx, &self.state_grids, &mut pts);
            if let Some(table) = &self.backup_table {
                *dynamics += self
                    .eval
                    .backup_max(v_prev, table, &pts, out)
                    .map_err(tt::TtError::Function)?;
                return Ok(());
            }
            cache.actions(idx, &pts, &mut a).map_err(tt::TtError::Function)?;
            *dynamics += self
                .eval
                .backup(v_prev, &pts, &a, out)
                .map_err(tt::TtError::Function)?;
            Ok(())
        }
    }

    /// One policy iteration (Alg. 2, lines 2-11). Returns the new state.
    pub fn iterate(&self, st: &TrainState) -> Result<TrainState, TrainError> {
        let k = st.history.len() + 1;
        let mut rec = IterationRecord {
            iteration: k,
            ..Default::default()
        };
        let ds = self.sys.state_dim();
        let da = self.sys.action_dim();
        let policy = Model::new(st.advantage.clone());
        // Training queries its own, cheaper TTGO and never the box guard (see
        // the `box_guard` key).
        let policy_opts = self.cfg.training_policy_options();
        // With `train_lookahead`, each action is polished on V_{k-1}, the value A_{k-1}
        // was built from: the policy stays fixed within the iteration.
        let mut cache = PolicyCache::new(self.eval.as_ref(), policy, policy_opts, ds, da);
        if self.cfg.train_lookahead > 0 {
            cache = cache.with_polish(Model::new(st.value.clone()), self.cfg.train_lookahead);
        }
        let sizes: Vec<usize> = self.state_grids.iter().map(Grid::len).collect();
        let mut value = st.value.clone();
        let mut pivots = st.value_pivots.clone();
        let t_value = Instant::now();
        for j in 0..self.cfg.value_updates {
            let res: CrossResult = {
                let v_prev = Model::new(value.clone());
                let seed = value_seed(self.cfg, k, j);
                let opts = CrossOptions {
                    max_rank: self.cfg.value_rank_cap(),
                    ..cross_opts(self.cfg, true, pivots.as_ref(), seed)
                };
                let mut dynamics = 0.0;
                let context = |e| format!("value cross (iteration {k}, update {}): {e}", j + 1);
                // A cross job on a worker gives the same result (not with a polish, whose
                // value is another model, nor the max backup).
                let (advantage, popts, polished) = cache.policy();
                let job = match (polished, &self.backup_table) {
                    (false, None) => self.eval.value_cross(&v_prev, advantage, popts, &sizes, &opts),
                    _ => None,
                };
                let res = match job {
                    Some(res) => {
                        let (res, queries) = res.map_err(context)?;
                        rec.policy_queries += queries;
                        res
                    }
                    None => cross(&sizes, self.backup_fn(&mut cache, &v_prev, &mut dynamics), &opts)
                        .map_err(|e| context(e.to_string()))?,
                };
                rec.seconds_dynamics += dynamics;
                res
            };
            tracing::debug!(
                update = j + 1, ranks = ?res.tt.ranks(), evals = res.evals, calls = res.calls, termination = ?res.termination,
                sweeps = res.sweeps, holdout = ?res.holdout_error, "value cross"
            );
            rec.value_evals += res.evals;
            rec.value_calls += res.calls;
            value = rounded_value(self.cfg, &res.tt, &self.state_grids, self.interp)?;
            // Skeleton updates: more backups on this cross's pivots, no search, while a
            // fixed hold-out sample confirms them. They ask for the same grid states every
            // time (the hold-out's too), so the policy cache answers them after the first.
            // Pivots chosen for one function can be ill-conditioned for the next (cart-pole's
            // first iteration: rank-2 pivots under a rank-6 backup blew up to inf within
            // 20 updates), hence the check: a failed one is dropped and the next full cross
            // takes over.
            // The same hold-out points for every skeleton update of this cross.
            let check_seed = value_seed(self.cfg, k, j) ^ 0x5C31_E70A;
            for u in 0..self.cfg.skeleton_updates {
                let v_prev = Model::new(value.clone());
                let mut dynamics = 0.0;
                let skel = tt::cross::interpolate(
                    &sizes,
                    self.backup_fn(&mut cache, &v_prev, &mut dynamics),
                    &res.pivots,
                    self.cfg.holdout.max(64),
                    check_seed,
                );
                rec.seconds_dynamics += dynamics;
                let skel = match skel {
                    Ok(x) => x,
                    Err(tt::TtError::Function(e)) => {
                        return Err(format!("skeleton update (iteration {k}): {e}"))
                    }
                    Err(e) => {
                        tracing::debug!(update = j + 1, skeleton = u + 1, error = %e, "skeleton update failed");
                        break;
                    }
                };
                rec.value_evals += skel.evals;
                rec.value_calls += skel.calls;
                let err = skel.holdout_error.unwrap_or(f64::NAN);
                tracing::debug!(
                    update = j + 1,
                    skeleton = u + 1,
                    evals = skel.evals,
                    calls = skel.calls,
                    error = err,
                    "skeleton update"
                );
                // NaN fails the check too.
                if err.is_nan() || err > self.cfg.skeleton_check_tol() {
                    break;
                }
                rec.skeleton_updates += 1;
                value = rounded_value(self.cfg, &skel.tt, &self.state_grids, self.interp)?;
            }
            pivots = Some(res.pivots);
        }
        rec.value_ranks = value.tt.ranks();
        rec.seconds_value = t_value.elapsed().as_secs_f64() - cache.seconds;
        rec.seconds_policy = cache.seconds;
        rec.policy_queries += cache.queries;
        rec.residual = relative_change(&value.tt, &st.value.tt)?;
        let (advantage, apiv) = self.advantage_cross(
            &value,
            st.advantage_pivots.as_ref(),
            st.history.last().map_or(0, |r| r.advantage_evals),
            &mut rec,
        )?;
        Ok(next_state(self.cfg, st, rec, value, advantage, pivots, apiv))
    }
}
