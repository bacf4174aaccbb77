//! Running a policy through a system: the evaluation protocol and single trajectories.
//!
//! A policy maps a batch of states (row-major `N x state_dim`) to a batch of actions
//! (`N x action_dim`). [`evaluate`] runs every episode in lock-step, so a TT policy is
//! asked for all live episodes' actions in one call per time step; finished episodes leave
//! the batch. Initial states are drawn in episode order from one seeded [`Rng`], and each
//! episode has its own monitor, so the report depends only on the seed (for a policy that
//! treats rows independently), not on how the batch shrinks.
//!
//! A system with noise variables ([`System::noise_grids`]) is evaluated under its noise:
//! each episode draws its noise from its own generator, seeded from the evaluation seed
//! and the episode's number, so an episode's noise sequence does not depend on which
//! other episodes are still running, and two policies evaluated with the same seed meet
//! the same noise as long as their episodes last equally long.

use std::collections::BTreeMap;

use serde::Serialize;
use tt::rng::Rng;

use crate::system::{EpisodeMonitor, EpisodeOutcome, System};

/// What an evaluation found.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that succeeded.
    pub successes: usize,
    /// `successes / episodes` (0 when no episode ran).
    pub success_rate: f64,
    /// Mean of mu over the successful episodes (0 if none succeeded).
    pub mu: f64,
    /// Mean over the episodes of each per-episode extra figure (over the episodes that
    /// report it). Always holds `"steps"` and `"return"` (the discounted sum of R).
    pub extras: BTreeMap<String, f64>,
    /// Every episode's outcome, in episode order.
    pub outcomes: Vec<EpisodeOutcome>,
}

/// The system's baseline action applied row by row, as a batched policy. O(N) per call.
pub fn baseline_policy(sys: &dyn System) -> impl Fn(&[f64], &mut [f64]) + Sync + '_ {
    let (sd, ad) = (sys.state_dim(), sys.action_dim());
    move |states: &[f64], actions: &mut [f64]| {
        for (s, a) in states.chunks_exact(sd).zip(actions.chunks_exact_mut(ad)) {
            sys.baseline_action(s, a);
        }
    }
}

/// Runs `episodes` episodes of the system's evaluation protocol under `policy`, all in
/// lock-step. Cost: at most `horizon` policy calls and `sys.step` calls, each on the
/// live episodes only; buffers are allocated once.
pub fn evaluate(
    sys: &dyn System,
    policy: &(dyn Fn(&[f64], &mut [f64]) + Sync),
    episodes: usize,
    seed: u64,
) -> EvalReport {
    let (sd, ad) = (sys.state_dim(), sys.action_dim());
    let mut rng = Rng::new(seed);
    let mut states = Vec::with_capacity(episodes * sd);
    let mut monitors: Vec<Box<dyn EpisodeMonitor>> = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let s0 = sys.initial_state(&mut rng);
        monitors.push(sys.monitor(&s0));
        states.extend_from_slice(&s0);
    }
    let noise_probs = sys.noise_probabilities();
    let noise_values: Vec<Vec<f64>> = sys.noise_grids().iter().map(|g| g.nodes()).collect();
    let dn = noise_values.len();
    let mut noise_rngs: Vec<Rng> = (0..episodes as u64).map(|e| noise_rng(seed, e)).collect();
    let mut noise = vec![0.0; episodes * dn];
    let mut actions = vec![0.0; episodes * ad];
    let mut next = vec![0.0; episodes * sd];
    let mut reward = vec![0.0; episodes];
    let mut returns = vec![0.0; episodes];
    // active[j] is the episode whose state is row j of `states`.
    let mut active: Vec<usize> = (0..episodes).collect();
    let (gamma, mut discount) = (sys.gamma(), 1.0);
    for _ in 0..sys.horizon() {
        let m = active.len();
        if m == 0 {
            break;
        }
        policy(&states[..m * sd], &mut actions[..m * ad]);
        if dn == 0 {
            sys.step(
                &states[..m * sd],
                &actions[..m * ad],
                &mut next[..m * sd],
                &mut reward[..m],
            );
        } else {
            for (j, &e) in active.iter().enumerate() {
                for k in 0..dn {
                    let u = noise_rngs[e].uniform();
                    noise[j * dn + k] = noise_values[k][pick(&noise_probs[k], u)];
                }
            }
            sys.step_noisy(
                &states[..m * sd],
                &actions[..m * ad],
                &noise[..m * dn],
                &mut next[..m * sd],
                &mut reward[..m],
            );
        }
        let mut kept = 0;
        for j in 0..m {
            let e = active[j];
            let row = j * sd..(j + 1) * sd;
            let done = monitors[e].observe(&states[row.clone()], &actions[j * ad..(j + 1) * ad], &next[row]);
            returns[e] += discount * reward[j];
            if !done {
                // Compact in place: row `kept <= j` of `states` has already been read.
                active[kept] = e;
                states[kept * sd..(kept + 1) * sd].copy_from_slice(&next[j * sd..(j + 1) * sd]);
                kept += 1;
            }
        }
        active.truncate(kept);
        discount *= gamma;
    }
    let outcomes: Vec<EpisodeOutcome> = monitors
        .iter()
        .zip(&returns)
        .map(|(m, &ret)| {
            let mut o = m.outcome();
            o.extras.insert("steps".to_string(), o.steps as f64);
            o.extras.insert("return".to_string(), ret);
            o
        })
        .collect();
    summarize(outcomes)
}

/// The noise generator of episode `e` of an evaluation with `seed`. O(1).
fn noise_rng(seed: u64, e: u64) -> Rng {
    // A different stream from the initial states' (seeded with `seed` itself).
    Rng::new(seed ^ 0x6E6F_6973_6500_0000 ^ e.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// The outcome index of a uniform draw `u` in [0, 1) for the probabilities `p`
/// (inverse CDF; the last outcome takes any rounding remainder). O(len).
fn pick(p: &[f64], u: f64) -> usize {
    let mut c = 0.0;
    for (i, &pi) in p.iter().enumerate() {
        c += pi;
        if u < c {
            return i;
        }
    }
    // Rounding left u above the total: the last outcome that can happen.
    p.iter().rposition(|&pi| pi > 0.0).unwrap_or(p.len() - 1)
}

/// Aggregates episode outcomes into a report. O(episodes * extras).
pub fn summarize(outcomes: Vec<EpisodeOutcome>) -> EvalReport {
    let episodes = outcomes.len();
    let successes = outcomes.iter().filter(|o| o.success).count();
    let mus: Vec<f64> = outcomes
        .iter()
        .filter(|o| o.success)
        .filter_map(|o| o.mu)
        .collect();
    let mu = if mus.is_empty() {
        0.0
    } else {
        mus.iter().sum::<f64>() / mus.len() as f64
    };
    let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
    for o in &outcomes {
        for (k, v) in &o.extras {
            let e = sums.entry(k.clone()).or_insert((0.0, 0));
            e.0 += v;
            e.1 += 1;
        }
    }
    let extras = sums.into_iter().map(|(k, (s, c))| (k, s / c as f64)).collect();
    EvalReport {
        episodes,
        successes,
        success_rate: if episodes == 0 {
            0.0
        } else {
            successes as f64 / episodes as f64
        },
        mu,
        extras,
        outcomes,
    }
}

/// One trajectory of `steps` steps from `s0` under `policy` (batch of one), for plots:
/// returns `steps + 1` states, `s0` first. The protocol's stopping rules are not applied,
/// and the nominal model is used (no noise).
/// Cost: `steps` policy and step calls.
pub fn rollout(
    sys: &dyn System,
    policy: &(dyn Fn(&[f64], &mut [f64]) + Sync),
    s0: &[f64],
    steps: usize,
) -> Vec<Vec<f64>> {
    let mut traj = Vec::with_capacity(steps + 1);
    traj.push(s0.to_vec());
    let mut action = vec![0.0; sys.action_dim()];
    let mut next = vec![0.0; s0.len()];
    let mut reward = [0.0];
    for _ in 0..steps {
        let s = traj.last().expect("non-empty");
        policy(s, &mut action);
        sys.step(s, &action, &mut next, &mut reward);
        traj.push(next.clone());
    }
    traj
}

#[cfg(test)]
mod tests {
    use super::pick;

    #[test]
    fn pick_inverts_the_cumulative_probabilities() {
        let p = [0.25, 0.5, 0.25];
        assert_eq!(pick(&p, 0.0), 0);
        assert_eq!(pick(&p, 0.2499), 0);
        assert_eq!(pick(&p, 0.25), 1);
        assert_eq!(pick(&p, 0.7499), 1);
        assert_eq!(pick(&p, 0.9999), 2);
        // A total a rounding short of 1 never yields an outcome of probability 0.
        assert_eq!(pick(&[0.3, 0.7 - 1e-12, 0.0], 0.999_999_999_999_9), 1);
    }
}
