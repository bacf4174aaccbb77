//! Batched evaluation kernels: the Bellman backup and the advantage.
//!
//! These are the functions the cross approximation asks for, in batches of thousands of
//! points. The same code runs in process and in a remote worker, so a distributed run is
//! bit-identical to a local one. Points are split into fixed-size chunks evaluated in
//! parallel (rayon); each point's value depends on that point alone, so the result does
//! not depend on the number of threads or on how a batch is split.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use rayon::prelude::*;
use tt::{PrefixCache, TtFunction};

use crate::system::System;
use crate::value_eval::{ValueEval, ValueScratch};

/// Points per parallel chunk. Large enough to amortise scheduling, small enough to keep
/// both cores busy on the smallest cross blocks.
pub const CHUNK: usize = 256;

/// At most this many actions in a max backup's action table (per state, each costs a
/// step and a V evaluation).
pub const MAX_TABLE_ACTIONS: usize = 4096;

/// Bellman backup of a fixed policy: `out[p] = R(s_p, a_p) + gamma * V(f(s_p, a_p))`.
/// `states` is `N x ds`, `actions` is `N x da`, row-major. O(N (step + d r^2)).
/// Returns the seconds spent in the system's `step`, summed over threads.
pub fn backup(sys: &dyn System, value: &TtFunction, states: &[f64], actions: &[f64], out: &mut [f64]) -> f64 {
    q_value(sys, value, states, actions, None, Kind::Backup, out)
}

/// Advantage `out[p] = R(s_p, a_p) + gamma * (V(f(s_p, a_p)) - V(s_p))` (paper Alg. 2, line 9).
/// Returns the seconds spent in the system's `step`, summed over threads.
pub fn advantage(
    sys: &dyn System,
    value: &TtFunction,
    states: &[f64],
    actions: &[f64],
    out: &mut [f64],
) -> f64 {
    q_value(sys, value, states, actions, None, Kind::Advantage, out)
}

/// The advantage under given noise, `out[p] = R(s_p, a_p) + gamma (V(f(s_p, a_p, w_p)) - V(s_p))`,
/// with `noise` `N x noise_dim` (stochastic TTPI: its expectation over w is the advantage
/// `R + gamma (W - V)`). Cost as [`backup`]. Returns the seconds spent in the system's
/// `step_noisy`, summed over threads.
pub fn advantage_noisy(
    sys: &dyn System,
    value: &TtFunction,
    states: &[f64],
    actions: &[f64],
    noise: &[f64],
    out: &mut [f64],
) -> f64 {
    assert_eq!(
        noise.len(),
        out.len() * sys.noise_dim(),
        "noise buffer does not match the output length"
    );
    q_value(sys, value, states, actions, Some(noise), Kind::Advantage, out)
}

/// What [`q_value`] computes from the reward and the values at the next and current state.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Backup,
    Advantage,
}

fn q_value(
    sys: &dyn System,
    value: &TtFunction,
    states: &[f64],
    actions: &[f64],
    noise: Option<&[f64]>,
    kind: Kind,
    out: &mut [f64],
) -> f64 {
    let (ds, da, dn) = (sys.state_dim(), sys.action_dim(), sys.noise_dim());
    let step_nanos = AtomicU64::new(0);
    assert_eq!(
        states.len(),
        out.len() * ds,
        "states buffer does not match the output length"
    );
    assert_eq!(
        actions.len(),
        out.len() * da,
        "actions buffer does not match the output length"
    );
    let gamma = sys.gamma();
    // The row-vector contraction here, not the max backup's tables: a fiber's points
    // share most of it (prefix cache), and the trainings that call these kernels spend
    // their time in policy queries, not in V. Measured: with the tables here too (values
    // equal to rounding only), hard-move(16)'s training took another path, a value cross
    // at iteration 9 ran to rank 40, and the run took over 12 minutes instead of 32 s.
    let v_next_and_here = |s: &[f64], next: &[f64], reward: &[f64], o: &mut [f64]| {
        // One prefix cache each: the points of a chunk mostly share their state (a
        // fiber along an action variable), rarely their next state.
        let (mut next_cache, mut here_cache) = (PrefixCache::default(), PrefixCache::default());
        for p in 0..o.len() {
            let v_next = value.eval_cached(&next[p * ds..(p + 1) * ds], &mut next_cache);
            let v_here = if kind == Kind::Backup {
                0.0
            } else {
                value.eval_cached(&s[p * ds..(p + 1) * ds], &mut here_cache)
            };
            o[p] = reward[p] + gamma * (v_next - v_here);
        }
    };
    let step = |p0: usize, n: usize, next: &mut [f64], reward: &mut [f64]| {
        let s = &states[p0 * ds..(p0 + n) * ds];
        let a = &actions[p0 * da..(p0 + n) * da];
        let t0 = Instant::now();
        match noise {
            Some(w) => sys.step_noisy(s, a, &w[p0 * dn..(p0 + n) * dn], next, reward),
            None => sys.step(s, a, next, reward),
        }
        step_nanos.fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
    };
    match sys.step_rows() {
        // The common case: each chunk steps and evaluates its own points.
        None => out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
            let p0 = c * CHUNK;
            let mut next = vec![0.0; o.len() * ds];
            let mut reward = vec![0.0; o.len()];
            step(p0, o.len(), &mut next, &mut reward);
            v_next_and_here(&states[p0 * ds..(p0 + o.len()) * ds], &next, &reward, o);
        }),
        // A system that wants larger step calls (each a round trip): step in its chunks,
        // then evaluate V in ours. Same arithmetic per point, so the same values.
        Some(rows) => {
            let rows = rows.max(1);
            let n = out.len();
            let mut next = vec![0.0; n * ds];
            let mut reward = vec![0.0; n];
            next.par_chunks_mut(rows * ds)
                .zip(reward.par_chunks_mut(rows))
                .enumerate()
                .for_each(|(c, (nx, r))| step(c * rows, r.len(), nx, r));
            out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
                let p0 = c * CHUNK;
                let (s, nx) = (
                    &states[p0 * ds..(p0 + o.len()) * ds],
                    &next[p0 * ds..(p0 + o.len()) * ds],
                );
                v_next_and_here(s, nx, &reward[p0..p0 + o.len()], o);
            });
        }
    }
    step_nanos.into_inner() as f64 * 1e-9
}

/// The actions the max backup tries: per action variable `per_variable` evenly spaced
/// nodes of its grid (both ends included; 0 or more than the grid has = every node), their
/// Cartesian product (first variable slowest), `n_actions x da` row-major. Errors when
/// there are more than `limit`. O(n_actions da).
pub fn action_table(sys: &dyn System, per_variable: usize, limit: usize) -> Result<Vec<f64>, String> {
    let columns: Vec<Vec<f64>> = sys
        .action_grids()
        .iter()
        .map(|g| {
            let nodes = g.nodes();
            let n = nodes.len();
            if per_variable == 0 || per_variable >= n || n < 2 {
                return nodes;
            }
            let k = per_variable.max(2);
            (0..k)
                .map(|j| nodes[(j * (n - 1) + (k - 1) / 2) / (k - 1)])
                .collect()
        })
        .collect();
    let count = columns.iter().try_fold(1usize, |acc, c| acc.checked_mul(c.len()));
    if !matches!(count, Some(c) if c <= limit) {
        return Err(format!(
            "an action table of {per_variable} nodes per variable for {} has more than {limit} actions (choose fewer nodes)",
            sys.name()
        ));
    }
    let mut table: Vec<Vec<f64>> = vec![vec![]];
    for c in &columns {
        table = table
            .iter()
            .flat_map(|row| {
                c.iter().map(move |&x| {
                    let mut r = row.clone();
                    r.push(x);
                    r
                })
            })
            .collect();
    }
    Ok(table.concat())
}

/// Reusable buffers of [`q_at_state`]; they grow to the largest batch and stay.
#[derive(Default)]
pub struct QBuffers {
    states: Vec<f64>,
    actions: Vec<f64>,
    next: Vec<f64>,
    reward: Vec<f64>,
    scratch: ValueScratch,
    /// Nanoseconds spent in the system's `step`, summed over calls.
    pub step_nanos: u64,
}

/// `Q(s, a_j) = R(s, a_j) + gamma V(f(s, a_j))` at one state `s` for every row `a_j` of
/// `actions` (`n x da`, row-major), returned in a slice of `b`: [`q_at_states`] for one
/// state, the kernel of the lookahead polish. O(n (step + d r^2)); allocates only while
/// the buffers grow.
pub fn q_at_state<'b>(
    sys: &dyn System,
    value: &ValueEval,
    s: &[f64],
    actions: &[f64],
    b: &'b mut QBuffers,
) -> &'b [f64] {
    q_at_states(sys, value, s, actions, b)
}

/// `Q(s_p, a_j)` for `k` states (`states`: `k x ds`, row-major) and every row `a_j` of
/// `actions`, at position `p n + j` of the returned slice: the kernel of the max backup.
/// One call of the system's `step` for all `k n` pairs, so a held model's `m` steps and
/// its vector lanes run over long rows instead of `n` at a time (cart-pole's backup, 12
/// states a call, one thread: 88k -> 111k states/s). The step and V act row by row, so a pair's
/// bits do not depend on `k`. O(k n (step + d r^2)); allocates only while the buffers
/// grow.
pub fn q_at_states<'b>(
    sys: &dyn System,
    value: &ValueEval,
    states: &[f64],
    actions: &[f64],
    b: &'b mut QBuffers,
) -> &'b [f64] {
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let n = actions.len() / da;
    let k = states.len() / ds;
    b.states.clear();
    b.actions.clear();
    for s in states.chunks_exact(ds) {
        for _ in 0..n {
            b.states.extend_from_slice(s);
        }
        b.actions.extend_from_slice(actions);
    }
    b.next.resize(k * n * ds, 0.0);
    b.reward.resize(k * n, 0.0);
    let t0 = Instant::now();
    sys.step(&b.states, &b.actions, &mut b.next, &mut b.reward);
    b.step_nanos += t0.elapsed().as_nanos() as u64;
    let gamma = sys.gamma();
    for (r, nx) in b.reward.iter_mut().zip(b.next.chunks_exact(ds)) {
        *r += gamma * value.eval(nx, &mut b.scratch);
    }
    &b.reward
}

/// Bellman optimality backup: `out[p] = max_a R(s_p, a) + gamma V(f(s_p, a))` over the
/// rows of `table` (from [`action_table`]), i.e. one value-iteration step with the exact
/// greedy action instead of a policy's. O(N n_a (step + d r^2)). Returns the seconds spent
/// in the system's `step`, summed over threads.
pub fn backup_max(
    sys: &dyn System,
    value: &TtFunction,
    table: &[f64],
    states: &[f64],
    out: &mut [f64],
) -> f64 {
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    assert_eq!(
        states.len(),
        out.len() * ds,
        "states buffer does not match the output length"
    );
    assert!(
        da > 0 && table.len().is_multiple_of(da),
        "action table does not match the action dimension"
    );
    let na = table.len() / da;
    let step_nanos = AtomicU64::new(0);
    let value = ValueEval::new(value);
    // Fewer states per chunk: each one costs n_a steps. A chunk's states go to the step
    // together (`q_at_states`).
    let chunk = (CHUNK / na.max(1)).max(1);
    out.par_chunks_mut(chunk).enumerate().for_each(|(c, o)| {
        let mut b = QBuffers::default();
        let p0 = c * chunk;
        let qs = q_at_states(sys, &value, &states[p0 * ds..(p0 + o.len()) * ds], table, &mut b);
        for (op, q) in o.iter_mut().zip(qs.chunks_exact(na)) {
            // NaN never wins; an all-NaN row gives NaN, which the cross reports.
            let best = q
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, |m, v| if v > m { v } else { m });
            *op = if best == f64::NEG_INFINITY { f64::NAN } else { best };
        }
        step_nanos.fetch_add(b.step_nanos, Ordering::Relaxed);
    });
    step_nanos.into_inner() as f64 * 1e-9
}

/// Most coordinate passes a [`polish`] may ask for (a job's `ttpi.polish_passes`, the
/// trainer's `train_lookahead`).
pub const MAX_POLISH_PASSES: usize = 64;

/// The training policy's polish (`train_lookahead`): each action of `actions` (`N x da`,
/// row-major, in place) improved by up to `passes` passes of coordinate search on the
/// exact one-step value `R(s, a) + gamma V(f(s, a))` over `sys`'s action grids
/// ([`crate::lookahead::Lookahead`]; ties keep the current action). Each state is polished
/// on its own, so the result does not depend on the batch split. O(N passes sum(n_i)
/// (step + d r^2)).
pub fn polish(sys: &dyn System, value: &TtFunction, passes: usize, states: &[f64], actions: &mut [f64]) {
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    assert_eq!(
        states.len() * da,
        actions.len() * ds,
        "actions buffer does not match the states"
    );
    if passes == 0 || actions.is_empty() {
        return;
    }
    crate::lookahead::Lookahead::new(value.clone(), &sys.action_grids(), passes).polish(sys, states, actions);
}
