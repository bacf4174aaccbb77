//! The actions of grid states under a fixed policy, each computed once.
//!
//! Within a policy iteration the policy is fixed and the value crosses only ask for grid
//! states, many of them again and again (every update, every sweep); the TTGO query is by
//! far the dearest part of a backup, so each state's action is computed once per
//! iteration and looked up afterwards.

use std::collections::HashMap;
use std::time::Instant;

use worker::policy::PolicyOptions;

use crate::dispatch::{Evaluator, Model};

/// Grid-state actions of one policy (one iteration's advantage), computed on demand.
pub struct PolicyCache<'e> {
    eval: &'e dyn Evaluator,
    advantage: Model,
    opts: PolicyOptions,
    state_dim: usize,
    action_dim: usize,
    /// Multi-index of a grid state -> its row in `actions`.
    slots: HashMap<Vec<u32>, usize>,
    actions: Vec<f64>,
    /// States sent to the policy so far.
    pub queries: usize,
    /// Seconds spent in policy queries so far.
    pub seconds: f64,
}

impl<'e> PolicyCache<'e> {
    /// An empty cache of the greedy policy of `advantage` on `eval`.
    pub fn new(
        eval: &'e dyn Evaluator,
        advantage: Model,
        opts: PolicyOptions,
        state_dim: usize,
        action_dim: usize,
    ) -> Self {
        PolicyCache {
            eval,
            advantage,
            opts,
            state_dim,
            action_dim,
            slots: HashMap::new(),
            actions: Vec::new(),
            queries: 0,
            seconds: 0.0,
        }
    }

    /// The actions of the grid states `idx` (`N x state_dim` indices) whose values are
    /// `points` (`N x state_dim`), into `out` (`N x action_dim`). States not seen before go
    /// to the policy in one batch, in order of first appearance. O(N d) lookups plus the
    /// new queries.
    pub fn actions(&mut self, idx: &[u32], points: &[f64], out: &mut Vec<f64>) -> Result<(), String> {
        let (ds, da) = (self.state_dim, self.action_dim);
        let mut todo: Vec<usize> = Vec::new();
        for (p, key) in idx.chunks_exact(ds).enumerate() {
            if !self.slots.contains_key(key) {
                self.slots.insert(key.to_vec(), usize::MAX);
                todo.push(p);
            }
        }
        if !todo.is_empty() {
            let t0 = Instant::now();
            let s: Vec<f64> = todo
                .iter()
                .flat_map(|&p| points[p * ds..(p + 1) * ds].iter().copied())
                .collect();
            let mut a = vec![0.0; todo.len() * da];
            self.eval.policy(&self.advantage, &self.opts, &s, &mut a)?;
            for (q, &p) in todo.iter().enumerate() {
                let slot = self.actions.len() / da;
                self.actions.extend_from_slice(&a[q * da..(q + 1) * da]);
                *self
                    .slots
                    .get_mut(&idx[p * ds..(p + 1) * ds])
                    .expect("inserted above") = slot;
            }
            self.queries += todo.len();
            self.seconds += t0.elapsed().as_secs_f64();
        }
        out.clear();
        for key in idx.chunks_exact(ds) {
            let slot = self.slots[key];
            out.extend_from_slice(&self.actions[slot * da..(slot + 1) * da]);
        }
        Ok(())
    }
}
