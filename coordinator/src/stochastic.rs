//! Stochastic TTPI (paper 2.9): policy iteration on the expectation over a discrete noise
//! model, `V^k = cross(U^k)`, `U^k(s) = R(s, pi(s)) + gamma W^k(s, pi(s))`,
//! `W^k(s, a) = E_w V^k(f(s, a, w))`, `A = R + gamma (W - V)`, `pi = argmax_a A`.
//!
//! The transition model is a system's noise ([`worker::System::noise_grids`]):
//! independent discrete noise variables with known probabilities, so the noise density is
//! a rank-1 TT and the expectation over it is an exact TT contraction. What is a cross and
//! what is TT algebra, per step:
//! - `G(s, a, w) = R(s, a) + gamma (V(f(s, a, w)) - V(s))`: **one cross per value function
//!   whose advantage is needed**, over (state, action, noise) variables, each noise
//!   variable placed next to the actions it acts on ([`worker::System::noise_slots`]). This
//!   is the one place the dynamics run: the next-state distribution is a deterministic map
//!   of the noise, not itself a TT, so `P(s' | s, a)` never exists as a TT and the paper's
//!   `sum_s' P V` cannot be formed without it. R and V(s) are crossed together with V(f)
//!   (rather than crossing V(f) alone and adding the TTs R and V afterwards) because an
//!   action changes V by O(dt): a relative tolerance on V(f) would wipe out what the
//!   policy needs, and a tolerance on the difference alone is far stricter than the
//!   deterministic trainer's (measured: 15x the evaluations on hard-move(4)).
//! - `A = R + gamma (W - V) = sum_w P(w) G(s, a, w)`: contraction with the probabilities
//!   ([`tt::contract::sum_over_weighted`]); exact because R and V(s) do not depend on w and
//!   the probabilities sum to 1. The greedy policy is TTGO on A, as in the deterministic
//!   trainer.
//! - `V_j = cross(U)`, `U(s) = R(s, pi(s)) + gamma W_{j-1}(s, pi(s)) = gamma V_{j-1}(s) +
//!   A_{j-1}(s, pi(s))`, with `A_{j-1}` the advantage of `V_{j-1}` (TT algebra on the
//!   definition of A): **the value crosses evaluate TTs only**, no dynamics. The first
//!   update of an iteration reads the previous advantage itself, so an iteration needs
//!   `value_updates` crosses of G (one per later update, one for the new A), the count of
//!   the deterministic trainer's value crosses plus its advantage cross.
//!
//! The interpolation of V follows the deterministic trainer: `interp` inside the value
//! updates' G, `advantage_interp` inside the G of the new A (which the next iteration's
//! first update also reads). The state, checkpoints and reports are the deterministic
//! trainer's types; only the meaning of `advantage_pivots` differs (the last G cross's
//! pivots, over the noisy variables).
//!
//! Cost: every value update after the first needs a cross of G, where the deterministic
//! trainer's value cross calls the dynamics directly, so with many value updates the
//! stochastic trainer is slower (point-mass, 10 updates: 6.5 s against 1.7 s). A caveat on
//! what the expectation can see: with linear interpolation, a noise that moves the next
//! state by much less than a grid cell averages V linearly inside the cell, so
//! `E_w V(f(s, a, w)) ~ V(f(s, a, E w))` away from the cell boundaries; zero-mean noise
//! then changes little, and a failure noise acts mostly as its mean (weaker actuators).

use std::time::Instant;

use rayon::prelude::*;
use tt::contract::sum_over_weighted;
use tt::cross::{cross, CrossOptions, Pivots};
use tt::function::EvalScratch;
use tt::{Grid, TtFunction};
use worker::kernels;
use worker::System;

use crate::config::TtpiConfig;
use crate::dispatch::{Evaluator, InProcess, Model};
use crate::policy_cache::PolicyCache;
use crate::ttpi::{
    cross_opts, index_to_points, next_state, relative_change, rounded_value, tt_function, value_seed,
    zero_value, IterationRecord, TrainError, TrainState,
};

/// One variable of the noisy (state, action, noise) TT order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Var {
    State(usize),
    Action(usize),
    Noise(usize),
}

/// The (state, action, noise) order: states, then actions with each noise variable
/// inserted after `slots[k]` actions. Errors unless the slots fit and do not decrease.
fn noisy_layout(ds: usize, da: usize, slots: &[usize]) -> Result<Vec<Var>, TrainError> {
    if slots.windows(2).any(|w| w[0] > w[1]) || slots.iter().any(|&s| s > da) {
        return Err(format!(
            "noise slots {slots:?} must be non-decreasing and at most {da}"
        ));
    }
    let mut vars: Vec<Var> = (0..ds).map(Var::State).collect();
    let mut k = 0;
    for slot in 0..=da {
        while k < slots.len() && slots[k] == slot {
            vars.push(Var::Noise(k));
            k += 1;
        }
        if slot < da {
            vars.push(Var::Action(slot));
        }
    }
    Ok(vars)
}

/// The stochastic trainer: a system with noise, its grids, a configuration and `R`.
pub struct StochasticTrainer<'a> {
    pub sys: &'a dyn System,
    pub cfg: &'a TtpiConfig,
    eval: Box<dyn Evaluator + 'a>,
    state_grids: Vec<Grid>,
    all_grids: Vec<Grid>,
    noisy_grids: Vec<Grid>,
    layout: Vec<Var>,
    /// TT positions of the noise variables in the noisy order, and their probabilities.
    noise_pos: Vec<usize>,
    probs: Vec<Vec<f64>>,
    interp: tt::Interp,
    advantage_interp: tt::Interp,
}

impl<'a> StochasticTrainer<'a> {
    /// Checks the noise model and lays out the noisy variables; kernels in process. O(d).
    pub fn new(sys: &'a dyn System, cfg: &'a TtpiConfig) -> Result<Self, TrainError> {
        Self::with_evaluator(sys, cfg, Box::new(InProcess::new(sys)))
    }

    /// [`StochasticTrainer::new`] with the kernels (the noisy advantage, the policy) on
    /// `eval`, e.g. remote workers; `eval` must evaluate the same system as `sys`.
    pub fn with_evaluator(
        sys: &'a dyn System,
        cfg: &'a TtpiConfig,
        eval: Box<dyn Evaluator + 'a>,
    ) -> Result<Self, TrainError> {
        cfg.validate()?;
        if cfg.max_backup()? {
            return Err("backup = max is not implemented for stochastic training".into());
        }
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        let noise_grids = sys.noise_grids();
        let probs = sys.noise_probabilities();
        if probs.len() != noise_grids.len() || probs.iter().zip(&noise_grids).any(|(p, g)| p.len() != g.len())
        {
            return Err(format!(
                "system '{}': noise probabilities do not match its noise grids",
                sys.name()
            ));
        }
        for (k, p) in probs.iter().enumerate() {
            let total: f64 = p.iter().sum();
            if p.iter().any(|x| x.is_nan() || *x < 0.0) || (total - 1.0).abs() > 1e-9 {
                return Err(format!(
                    "system '{}': noise variable {k} has probabilities {p:?}",
                    sys.name()
                ));
            }
        }
        let slots = sys.noise_slots();
        if slots.len() != noise_grids.len() {
            return Err(format!(
                "system '{}': {} noise slots for {} noise variables",
                sys.name(),
                slots.len(),
                noise_grids.len()
            ));
        }
        let layout = noisy_layout(ds, da, &slots)?;
        let state_grids = sys.state_grids();
        let action_grids = sys.action_grids();
        let mut all_grids = state_grids.clone();
        all_grids.extend(action_grids.iter().cloned());
        let noisy_grids = layout
            .iter()
            .map(|v| match *v {
                Var::State(k) => state_grids[k].clone(),
                Var::Action(k) => action_grids[k].clone(),
                Var::Noise(k) => noise_grids[k].clone(),
            })
            .collect();
        let noise_pos = (0..noise_grids.len())
            .map(|k| {
                layout
                    .iter()
                    .position(|v| *v == Var::Noise(k))
                    .expect("every noise variable placed")
            })
            .collect();
        Ok(StochasticTrainer {
            sys,
            cfg,
            eval,
            state_grids,
            all_grids,
            noisy_grids,
            layout,
            noise_pos,
            probs,
            interp: cfg.interp_kind()?,
            advantage_interp: cfg.advantage_interp_kind()?,
        })
    }

    /// V = 0 and its advantage A_0 = E_w G = R (Alg. 2, lines 1-3): one cross of G.
    pub fn initial_state(&self) -> Result<TrainState, TrainError> {
        let value = zero_value(&self.state_grids, self.interp)?;
        let mut rec = IterationRecord::default();
        let seed = self.cfg.seed.wrapping_add(1_000_003);
        let (advantage, pivots) =
            self.noisy_advantage(&value, self.advantage_interp, None, seed, &mut rec)?;
        Ok(TrainState {
            value,
            advantage,
            value_pivots: None,
            advantage_pivots: Some(pivots),
            history: vec![],
            stop: None,
        })
    }

    /// `A = R + gamma (W - V) = E_w G(s, a, w)` over (state, action): one cross of G over
    /// the noisy variables (V read with `interp`) and the contraction with the
    /// probabilities. Returns A with the cross's pivots.
    fn noisy_advantage(
        &self,
        value: &TtFunction,
        interp: tt::Interp,
        warm: Option<&Pivots>,
        seed: u64,
        rec: &mut IterationRecord,
    ) -> Result<(TtFunction, Pivots), TrainError> {
        let (ds, da, dn) = (self.sys.state_dim(), self.sys.action_dim(), self.sys.noise_dim());
        let mut value = value.clone();
        value.interp = vec![interp; value.interp.len()];
        // One version for the whole cross: a remote evaluator sends it once per worker.
        let value = Model::new(value);
        let sizes: Vec<usize> = self.noisy_grids.iter().map(Grid::len).collect();
        let d = sizes.len();
        let mut dynamics = 0.0;
        let mut pts = Vec::new();
        let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
            index_to_points(idx, &self.noisy_grids, &mut pts);
            let n = out.len();
            let (mut s, mut a, mut w) = (vec![0.0; n * ds], vec![0.0; n * da], vec![0.0; n * dn]);
            for (p, x) in pts.chunks_exact(d).enumerate() {
                for (v, &xv) in self.layout.iter().zip(x) {
                    match *v {
                        Var::State(k) => s[p * ds + k] = xv,
                        Var::Action(k) => a[p * da + k] = xv,
                        Var::Noise(k) => w[p * dn + k] = xv,
                    }
                }
            }
            dynamics += self
                .eval
                .advantage_noisy(&value, &s, &a, &w, out)
                .map_err(tt::TtError::Function)?;
            Ok(())
        };
        // Warm pivots from another layout (a deterministic checkpoint) do not fit: start cold.
        let warm = warm.filter(|p| p.validate(&sizes).is_ok());
        let res = cross(&sizes, f, &cross_opts(self.cfg, false, warm, seed))
            .map_err(|e| format!("expected value change cross (iteration {}): {e}", rec.iteration))?;
        tracing::debug!(
            ranks = ?res.tt.ranks(), evals = res.evals, termination = ?res.termination,
            sweeps = res.sweeps, holdout = ?res.holdout_error, "noisy advantage cross"
        );
        rec.advantage_evals += res.evals;
        rec.advantage_calls += res.calls;
        rec.seconds_dynamics += dynamics;
        let probs: Vec<&[f64]> = self.probs.iter().map(Vec::as_slice).collect();
        // The contraction never raises a rank, so A needs no rounding (the deterministic
        // trainer's A, the cross output, has none either).
        let a = sum_over_weighted(&res.tt, &self.noise_pos, &probs).map_err(|e| e.to_string())?;
        Ok((tt_function(a, &self.all_grids, self.interp)?, res.pivots))
    }

    /// One policy iteration: the policy from the current advantage, `value_updates` value
    /// crosses of TT evaluations, the new advantage by cross and contraction.
    pub fn iterate(&self, st: &TrainState) -> Result<TrainState, TrainError> {
        let k = st.history.len() + 1;
        let mut rec = IterationRecord {
            iteration: k,
            ..Default::default()
        };
        let (ds, da) = (self.sys.state_dim(), self.sys.action_dim());
        let gamma = self.sys.gamma();
        let policy = Model::new(st.advantage.clone());
        // Training queries the plain greedy policy (the box guard is for acting only).
        let policy_opts = self.cfg.training_policy_options();
        let mut cache = PolicyCache::new(self.eval.as_ref(), policy, policy_opts, ds, da);
        let sizes: Vec<usize> = self.state_grids.iter().map(Grid::len).collect();
        let mut value = st.value.clone();
        let mut pivots = st.value_pivots.clone();
        let mut dpiv = st.advantage_pivots.clone();
        let mut t_change = 0.0;
        let t_value = Instant::now();
        for j in 0..self.cfg.value_updates {
            // A = R + gamma (W - V) of the current V: the previous advantage for the first update.
            let excess = if j == 0 {
                st.advantage.clone()
            } else {
                let tc = Instant::now();
                let seed = self.cfg.seed.wrapping_add(104_729 * (k as u64 * 64 + j as u64));
                let (a, p) = self.noisy_advantage(&value, self.interp, dpiv.as_ref(), seed, &mut rec)?;
                dpiv = Some(p);
                t_change += tc.elapsed().as_secs_f64();
                a
            };
            let v_prev = value.clone();
            let mut pts = Vec::new();
            let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
                index_to_points(idx, &self.state_grids, &mut pts);
                let mut actions = Vec::new();
                cache
                    .actions(idx, &pts, &mut actions)
                    .map_err(tt::TtError::Function)?;
                let actions = &actions;
                out.par_chunks_mut(kernels::CHUNK).enumerate().for_each(|(c, o)| {
                    let mut scratch = EvalScratch::default();
                    let mut sa = vec![0.0; ds + da];
                    for (q, op) in o.iter_mut().enumerate() {
                        let p = c * kernels::CHUNK + q;
                        sa[..ds].copy_from_slice(&pts[p * ds..(p + 1) * ds]);
                        sa[ds..].copy_from_slice(&actions[p * da..(p + 1) * da]);
                        *op = gamma * v_prev.eval_with(&sa[..ds], &mut scratch)
                            + excess.eval_with(&sa, &mut scratch);
                    }
                });
                Ok(())
            };
            let seed = value_seed(self.cfg, k, j);
            let res = cross(
                &sizes,
                f,
                &CrossOptions {
                    max_rank: self.cfg.value_rank_cap(),
                    ..cross_opts(self.cfg, true, pivots.as_ref(), seed)
                },
            )
            .map_err(|e| format!("value cross (iteration {k}, update {}): {e}", j + 1))?;
            tracing::debug!(
                update = j + 1, ranks = ?res.tt.ranks(), evals = res.evals, termination = ?res.termination,
                sweeps = res.sweeps, holdout = ?res.holdout_error, "stochastic value cross"
            );
            rec.value_evals += res.evals;
            rec.value_calls += res.calls;
            pivots = Some(res.pivots);
            value = rounded_value(self.cfg, &res.tt, &self.state_grids, self.interp)?;
        }
        rec.value_ranks = value.tt.ranks();
        rec.seconds_value = t_value.elapsed().as_secs_f64() - cache.seconds - t_change;
        rec.seconds_policy = cache.seconds;
        rec.policy_queries = cache.queries;
        rec.residual = relative_change(&value.tt, &st.value.tt)?;
        let ta = Instant::now();
        let seed = self.cfg.seed.wrapping_add(1_000_003 * (k as u64 + 1));
        let (advantage, p) =
            self.noisy_advantage(&value, self.advantage_interp, dpiv.as_ref(), seed, &mut rec)?;
        rec.advantage_ranks = advantage.tt.ranks();
        rec.seconds_advantage = ta.elapsed().as_secs_f64() + t_change;
        Ok(next_state(self.cfg, st, rec, value, advantage, pivots, p))
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use tt::cross::CrossOptions;
    use tt::rng::Rng;
    use worker::systems::build_system;

    use super::*;

    #[test]
    fn layout_puts_noise_after_its_actions() {
        use Var::*;
        assert_eq!(
            noisy_layout(1, 2, &[1, 2]).unwrap(),
            vec![State(0), Action(0), Noise(0), Action(1), Noise(1)]
        );
        assert_eq!(
            noisy_layout(1, 1, &[0]).unwrap(),
            vec![State(0), Noise(0), Action(0)]
        );
        assert!(noisy_layout(1, 2, &[2, 1]).is_err());
        assert!(noisy_layout(1, 2, &[3]).is_err());
    }

    /// The advantage by cross and contraction against the brute-force
    /// sum over all 2^3 failure outcomes, at random (state, action) grid points.
    #[test]
    fn expectation_and_advantage_match_the_sum_over_all_noise_outcomes() {
        let params: BTreeMap<String, String> = [
            ("actuators", "3"),
            ("state_nodes", "7"),
            ("acc_nodes", "5"),
            ("fail_prob", "0.3"),
        ]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        let sys = build_system("hard-move", &params).unwrap();
        let cfg = TtpiConfig {
            value_tol: 1e-6,
            advantage_tol: 1e-8,
            round_tol: 1e-9,
            holdout: 50,
            stochastic: true,
            ..TtpiConfig::default()
        };
        let tr = StochasticTrainer::new(sys.as_ref(), &cfg).unwrap();
        // A V with coupled position and velocity, as a TT over the state grids.
        let sg = sys.state_grids();
        let sizes: Vec<usize> = sg.iter().map(Grid::len).collect();
        let vfun = |x: &[f64]| -((x[0] + 2.0 * x[2]).powi(2) + (x[1] - x[3]).powi(2)) + 0.3 * x[0] * x[1];
        let res = cross(
            &sizes,
            |idx: &[u32], out: &mut [f64]| {
                for (o, p) in out.iter_mut().zip(idx.chunks_exact(4)) {
                    let x: Vec<f64> = p.iter().zip(&sg).map(|(&i, g)| g.node(i as usize)).collect();
                    *o = vfun(&x);
                }
                Ok(())
            },
            &CrossOptions {
                tol: 1e-10,
                ..CrossOptions::default()
            },
        )
        .unwrap();
        let value = TtFunction::with_interp(res.tt, sg.clone(), tt::Interp::Linear).unwrap();
        let mut rec = IterationRecord::default();
        let (adv, _) = tr
            .noisy_advantage(&value, tt::Interp::Linear, None, 3, &mut rec)
            .unwrap();
        let grids = &tr.all_grids;
        let (ds, dn) = (4, 3);
        let mut rng = Rng::new(9);
        let mut worst: f64 = 0.0;
        let mut scale: f64 = 0.0;
        for _ in 0..200 {
            let x: Vec<f64> = grids.iter().map(|g| g.node(rng.below(g.len()))).collect();
            let (s, a) = (&x[..ds], &x[ds..]);
            let (mut want, mut reward) = (0.0, [0.0]);
            for code in 0..1usize << dn {
                let w: Vec<f64> = (0..dn).map(|i| ((code >> i) & 1) as f64).collect();
                let pw: f64 = w.iter().map(|&wi| if wi == 1.0 { 0.3 } else { 0.7 }).product();
                let mut next = [0.0; 4];
                sys.step_noisy(s, a, &w, &mut next, &mut reward);
                want += pw * (value.eval(&next).unwrap() - value.eval(s).unwrap());
            }
            // A = R + gamma (W - V), R the (noise-free) reward of the step.
            let want_a = reward[0] + sys.gamma() * want;
            let got_a = adv.eval(&x).unwrap();
            worst = worst.max((got_a - want_a).abs());
            scale = scale.max((sys.gamma() * want).abs());
        }
        assert!(scale > 1e-4, "the test function must change under the dynamics");
        // Within a small part of the change itself, not only of A's (larger) scale.
        assert!(worst < 1e-4 * scale, "worst error {worst} against scale {scale}");
    }
}
