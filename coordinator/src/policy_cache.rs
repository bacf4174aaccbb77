//! The actions of grid states under a fixed policy, each computed once.
//!
//! Within a policy iteration the policy is fixed and the value crosses only ask for grid
//! states, many of them again and again (every update, every sweep); the TTGO query is by
//! far the dearest part of a backup, so each state's action is computed once per
//! iteration and looked up afterwards.

use std::collections::HashMap;
use std::hash::BuildHasherDefault;

use std::time::Instant;
use tt::cross::KeyHasher;

use worker::policy::PolicyOptions;

use crate::dispatch::{Evaluator, Model};

/// Grid-state actions of one policy (one iteration's advantage), computed on demand.
pub struct PolicyCache<'e> {
    eval: &'e dyn Evaluator,
    advantage: Model,
    opts: PolicyOptions,
    state_dim: usize,
    action_dim: usize,
    /// Key of a grid state's multi-index ([`state_key`]) -> its row in `actions`.
    slots: HashMap<u128, usize, BuildHasherDefault<KeyHasher>>,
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
            slots: HashMap::default(),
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
        let mut slots = Vec::with_capacity(idx.len() / ds.max(1));
        for (p, state) in idx.chunks_exact(ds).enumerate() {
            // New states get the next slots in order of first appearance, which is the
            // order their actions are appended below.
            let next = self.slots.len();
            let slot = *self.slots.entry(state_key(state)).or_insert(next);
            if slot == next {
                todo.push(p);
            }
            slots.push(slot);
        }
        if !todo.is_empty() {
            let t0 = Instant::now();
            let s: Vec<f64> = todo
                .iter()
                .flat_map(|&p| points[p * ds..(p + 1) * ds].iter().copied())
                .collect();
            let mut a = vec![0.0; todo.len() * da];
            if let Err(e) = self.eval.policy(&self.advantage, &self.opts, &s, &mut a) {
                // Forget the states of the failed batch so the cache stays consistent.
                self.slots
                    .retain(|_, slot| *slot < self.actions.len() / da.max(1));
                return Err(e);
            }
            self.actions.extend_from_slice(&a);
            self.queries += todo.len();
            let secs = t0.elapsed().as_secs_f64();
            self.seconds += secs;
            tracing::trace!(
                new = todo.len(),
                cached = self.slots.len(),
                seconds = secs,
                "policy queries"
            );
        }
        out.clear();
        for slot in slots {
            out.extend_from_slice(&self.actions[slot * da..(slot + 1) * da]);
        }
        Ok(())
    }
}

/// A multi-index as one `u128`: exact (32 bits per index) for up to four variables, a
/// 128-bit multiply-xorshift hash beyond (collision odds ~ N^2 / 2^128 for N states).
fn state_key(idx: &[u32]) -> u128 {
    if idx.len() <= 4 {
        return idx.iter().fold(0u128, |k, &i| (k << 32) | i as u128);
    }
    idx.iter()
        .fold(0x9E37_79B9_7F4A_7C15_F39C_C060_5CED_C834u128, |k, &i| {
            let x = (k ^ i as u128).wrapping_mul(0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645);
            x ^ (x >> 67)
        })
}
