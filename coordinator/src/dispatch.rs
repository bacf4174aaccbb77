//! Where the kernels run. The policy iteration asks an [`Evaluator`] for batches of
//! Bellman backups, advantages and greedy actions; [`InProcess`] computes them with the
//! `worker` kernels on this machine's threads, a remote evaluator sends the same batches
//! to `ttpi-worker`s. Both call the same kernel functions, so results are bit-identical.
//!
//! Models (V, A) are wrapped in a [`Model`] that gives each version an identity: a
//! process-unique serial for caches on this side, and a content hash (computed once, on
//! first use) that names the version on the wire.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

use tt::cross::{CrossOptions, CrossResult};
use tt::TtFunction;
use worker::kernels;
use worker::policy::{GreedyPolicy, PolicyOptions};
use worker::System;

/// One version of a model a kernel reads.
#[derive(Debug)]
pub struct Model {
    pub function: TtFunction,
    serial: u64,
    hash: OnceLock<[u8; 32]>,
}

static NEXT_SERIAL: AtomicU64 = AtomicU64::new(1);

impl Model {
    /// Wraps a function as a new version. O(1).
    pub fn new(function: TtFunction) -> Self {
        Model {
            function,
            serial: NEXT_SERIAL.fetch_add(1, Ordering::Relaxed),
            hash: OnceLock::new(),
        }
    }

    /// Unique within this process; two `Model`s never share it.
    pub fn serial(&self) -> u64 {
        self.serial
    }

    /// The content hash (SHA3-256 of the wire blob), computed by `f` on first use and
    /// remembered (`f` is the wire encoder's hash; the cost is that of encoding the
    /// model once).
    pub fn hash_with(&self, f: impl FnOnce(&TtFunction) -> [u8; 32]) -> [u8; 32] {
        *self.hash.get_or_init(|| f(&self.function))
    }
}

/// Evaluates the kernels of policy iteration for one system, in batches. Row-major
/// buffers: `states` is `N x state_dim`, `actions` is `N x action_dim`, `out` has `N`
/// entries. Implementations must give the same value for a point whatever the batch it
/// comes in (the determinism of training rests on it).
pub trait Evaluator: Sync {
    /// `out[p] = R(s_p, a_p) + gamma V(f(s_p, a_p))`. Returns thread-seconds in `step`.
    fn backup(&self, value: &Model, states: &[f64], actions: &[f64], out: &mut [f64]) -> Result<f64, String>;
    /// `out[p] = R(s_p, a_p) + gamma (V(f(s_p, a_p)) - V(s_p))`. Returns thread-seconds in `step`.
    fn advantage(
        &self,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String>;
    /// [`Evaluator::advantage`] at grid points: row `p` of `idx` (`N x grids.len()`,
    /// row-major) holds node indices into `grids`, the first `state_dim` of them states,
    /// the rest actions (the cross's own indices). Default: the points' coordinates to
    /// [`Evaluator::advantage`]; a remote evaluator sends the indices themselves (2 bytes
    /// a variable instead of 8). Returns thread-seconds in `step`.
    fn advantage_on_grid(
        &self,
        value: &Model,
        grids: &[tt::Grid],
        state_dim: usize,
        idx: &[u32],
        out: &mut [f64],
    ) -> Result<f64, String> {
        let (states, actions) = grid_points(grids, state_dim, idx, out.len())?;
        self.advantage(value, &states, &actions, out)
    }
    /// `out[p] = R(s_p, a_p) + gamma (V(f(s_p, a_p, w_p)) - V(s_p))` under the noise rows
    /// `noise` (`N x noise_dim`; stochastic TTPI). Returns thread-seconds in `step_noisy`.
    fn advantage_noisy(
        &self,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        noise: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String>;
    /// `out[p] = max_a R(s_p, a) + gamma V(f(s_p, a))` over the rows of `table`
    /// (`backup = "max"`, [`kernels::action_table`]). Returns thread-seconds in `step`.
    /// Default: not supported.
    fn backup_max(
        &self,
        _value: &Model,
        _table: &[f64],
        _states: &[f64],
        _out: &mut [f64],
    ) -> Result<f64, String> {
        Err("this evaluator has no max backup".into())
    }
    /// The steps each action is held by the model this evaluator steps, when it builds
    /// that model itself (a remote evaluator: its workers' `ttpi.action_hold`); `None`
    /// when it steps the model it was given (in process).
    fn hold(&self) -> Option<usize> {
        None
    }
    /// The whole advantage cross of `value` on the state then action grids (`sizes`,
    /// [`Evaluator::advantage_on_grid`]'s function) with `opts`, run where the kernels
    /// run, when this evaluator does that (a remote one with `--cross-on workers`): the
    /// same result as `tt::cross::cross` here. `None`: the caller runs the cross and asks
    /// for its batches.
    /// The caller reads the TT with `interp` on every variable (a worker may keep it so).
    fn advantage_cross(
        &self,
        _value: &Model,
        _sizes: &[usize],
        _opts: &CrossOptions,
        _interp: tt::Interp,
    ) -> Option<Result<CrossResult, String>> {
        None
    }
    /// The whole value cross of one update: the Bellman backup of the greedy policy of
    /// `policy` (TTGO with `policy_opts`) on `value`, over the state grids (`sizes`),
    /// with `opts`, run where the kernels run when this evaluator does that (as
    /// [`Evaluator::advantage_cross`]; never with a polish or a max backup), with the
    /// TTGO queries it ran. `None`: the caller runs it.
    fn value_cross(
        &self,
        _value: &Model,
        _policy: &Model,
        _policy_opts: &PolicyOptions,
        _sizes: &[usize],
        _opts: &CrossOptions,
    ) -> Option<Result<(CrossResult, usize), String>> {
        None
    }
    /// Greedy actions `argmax_a A(s, a)` by TTGO, as `opts` say.
    fn policy(
        &self,
        advantage: &Model,
        opts: &PolicyOptions,
        states: &[f64],
        actions: &mut [f64],
    ) -> Result<(), String>;
    /// `actions` (in place) polished by `passes` coordinate passes on the exact one-step
    /// value on `value` ([`kernels::polish`]; the `train_lookahead` key).
    fn polish(&self, value: &Model, passes: usize, states: &[f64], actions: &mut [f64])
        -> Result<(), String>;
}

/// The coordinates of `n` grid points given as node indices (`idx`, `n x grids.len()`),
/// split into their states (the first `state_dim` variables) and actions. Errors on a
/// shape mismatch. O(n d).
pub(crate) fn grid_points(
    grids: &[tt::Grid],
    state_dim: usize,
    idx: &[u32],
    n: usize,
) -> Result<(Vec<f64>, Vec<f64>), String> {
    let d = grids.len();
    if idx.len() != n * d || state_dim > d {
        return Err(format!(
            "{} node indices for {n} points of {d} variables ({state_dim} states)",
            idx.len()
        ));
    }
    let mut states = Vec::with_capacity(n * state_dim);
    let mut actions = Vec::with_capacity(n * (d - state_dim));
    for p in idx.chunks_exact(d) {
        let (s, a) = p.split_at(state_dim);
        states.extend(s.iter().zip(grids).map(|(&i, g)| g.node(i as usize)));
        actions.extend(
            a.iter()
                .zip(&grids[state_dim..])
                .map(|(&i, g)| g.node(i as usize)),
        );
    }
    Ok((states, actions))
}

/// The TTGO set-up of the last advantage asked for (by model serial and options), reused
/// across the many batches of one iteration. Building one costs a pass over the TT.
#[derive(Default)]
pub struct GreedyCache {
    slot: Mutex<Option<(u64, PolicyOptions, Arc<GreedyPolicy>)>>,
}

impl GreedyCache {
    /// The greedy policy of `advantage` for `sys`, built on first use.
    pub fn get(
        &self,
        sys: &dyn System,
        advantage: &Model,
        opts: &PolicyOptions,
    ) -> Result<Arc<GreedyPolicy>, String> {
        let mut slot = self
            .slot
            .lock()
            .map_err(|_| "policy cache poisoned".to_string())?;
        if let Some((serial, o, p)) = slot.as_ref() {
            if *serial == advantage.serial() && o == opts {
                return Ok(p.clone());
            }
        }
        let p =
            Arc::new(GreedyPolicy::new(&advantage.function, sys, opts).map_err(|e| format!("policy: {e}"))?);
        *slot = Some((advantage.serial(), *opts, p.clone()));
        Ok(p)
    }
}

/// The kernels on this machine's rayon pool.
pub struct InProcess<'a> {
    sys: &'a dyn System,
    policy: GreedyCache,
}

impl<'a> InProcess<'a> {
    /// Evaluates `sys` here.
    pub fn new(sys: &'a dyn System) -> Self {
        InProcess {
            sys,
            policy: GreedyCache::default(),
        }
    }
}

impl InProcess<'_> {
    /// `seconds`, or the system's failure (external dynamics) if a step failed.
    fn checked(&self, seconds: f64) -> Result<f64, String> {
        self.sys.check_failure().map(|()| seconds)
    }
}

impl Evaluator for InProcess<'_> {
    fn backup(&self, value: &Model, states: &[f64], actions: &[f64], out: &mut [f64]) -> Result<f64, String> {
        self.checked(kernels::backup(self.sys, &value.function, states, actions, out))
    }

    fn advantage(
        &self,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        self.checked(kernels::advantage(
            self.sys,
            &value.function,
            states,
            actions,
            out,
        ))
    }

    fn backup_max(
        &self,
        value: &Model,
        table: &[f64],
        states: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        self.checked(kernels::backup_max(self.sys, &value.function, table, states, out))
    }

    fn advantage_noisy(
        &self,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        noise: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        self.checked(kernels::advantage_noisy(
            self.sys,
            &value.function,
            states,
            actions,
            noise,
            out,
        ))
    }

    fn policy(
        &self,
        advantage: &Model,
        opts: &PolicyOptions,
        states: &[f64],
        actions: &mut [f64],
    ) -> Result<(), String> {
        self.policy
            .get(self.sys, advantage, opts)?
            .act(self.sys, states, actions)
            .map_err(|e| format!("policy: {e}"))?;
        self.sys.check_failure()
    }

    fn polish(
        &self,
        value: &Model,
        passes: usize,
        states: &[f64],
        actions: &mut [f64],
    ) -> Result<(), String> {
        check_polish(self.sys, passes, states, actions)?;
        kernels::polish(self.sys, &value.function, passes, states, actions);
        self.sys.check_failure()
    }
}

/// The shapes and pass count of an [`Evaluator::polish`] request, checked before any
/// kernel runs. O(1).
pub(crate) fn check_polish(
    sys: &dyn System,
    passes: usize,
    states: &[f64],
    actions: &[f64],
) -> Result<(), String> {
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let n = states.len() / ds.max(1);
    if states.len() != n * ds || actions.len() != n * da {
        return Err(format!(
            "{} states for {} action values",
            states.len(),
            actions.len()
        ));
    }
    if passes > kernels::MAX_POLISH_PASSES {
        return Err(format!(
            "{passes} polish passes: at most {} are allowed",
            kernels::MAX_POLISH_PASSES
        ));
    }
    Ok(())
}
