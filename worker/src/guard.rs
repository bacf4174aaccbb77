//! The box guard: keeps a policy's next state inside the state box, where V is known.
//!
//! SYSTEMS.md reads V outside its box at the nearest point of the box (constant
//! extrapolation). A greedy policy then sees no cost in pushing a bounded variable past
//! the edge: at the edge of the velocity box of Hard-Move, accelerating further looks
//! free (the value read is that of the edge) and moves the agent faster, so the policy
//! keeps accelerating; from then on every decision is made for the clamped state and the
//! agent brakes too late and overshoots. The guard shrinks the continuous action
//! variables of such an action toward the system's baseline action, `b + lambda (a - b)`
//! with `lambda = 1, 0.8, 0.64, ...`, and keeps the first blend whose next state does not
//! leave the box (or, from outside the box, does not move further out); discrete action
//! variables keep the policy's choice. Periodic and discrete state variables are not
//! guarded. A policy that never leaves the box is one whose value V describes exactly.

use tt::Grid;

use crate::system::System;

/// Shrink factor per try and the number of tries before falling back to the baseline.
const SHRINK: f64 = 0.8;
const TRIES: usize = 30;

/// The guarded box of a system and which action variables are continuous.
#[derive(Clone, Debug)]
pub struct BoxGuard {
    /// `(lo, hi)` of each guarded state variable, `None` for unguarded ones.
    bounds: Vec<Option<(f64, f64)>>,
    continuous_action: Vec<bool>,
}

impl BoxGuard {
    /// The guard of `sys`: its non-periodic continuous state variables. O(d).
    pub fn new(sys: &dyn System) -> Self {
        let bounds = sys
            .state_grids()
            .iter()
            .map(|g| (!g.is_discrete() && !g.is_periodic()).then(|| g.bounds()))
            .collect();
        let continuous_action = sys
            .action_grids()
            .iter()
            .map(|g: &Grid| !g.is_discrete())
            .collect();
        BoxGuard {
            bounds,
            continuous_action,
        }
    }

    /// How far `s` is outside the box (sum over guarded variables). O(d).
    fn violation(&self, s: &[f64]) -> f64 {
        self.bounds
            .iter()
            .zip(s)
            .map(|(b, &x)| match b {
                Some((lo, hi)) => (lo - x).max(0.0) + (x - hi).max(0.0),
                None => 0.0,
            })
            .sum()
    }

    /// Replaces each action whose next state leaves the box by the largest blend toward
    /// the baseline that stays in (see the module doc). Each state is treated alone, so
    /// the result does not depend on the batch. Cost: one batched `step`, plus up to
    /// `TRIES` more for the states that need a blend.
    pub fn apply(&self, sys: &dyn System, states: &[f64], actions: &mut [f64]) {
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        let n = states.len() / ds;
        let mut next = vec![0.0; n * ds];
        let mut reward = vec![0.0; n];
        sys.step(states, actions, &mut next, &mut reward);
        // The states whose action must shrink, with their allowed violation.
        let todo: Vec<(usize, f64)> = (0..n)
            .filter_map(|p| {
                let allowed = self.violation(&states[p * ds..(p + 1) * ds]);
                (self.violation(&next[p * ds..(p + 1) * ds]) > allowed).then_some((p, allowed))
            })
            .collect();
        if todo.is_empty() {
            return;
        }
        let greedy: Vec<f64> = todo
            .iter()
            .flat_map(|&(p, _)| actions[p * da..(p + 1) * da].iter().copied())
            .collect();
        let mut base = vec![0.0; todo.len() * da];
        for (q, &(p, _)) in todo.iter().enumerate() {
            sys.baseline_action(&states[p * ds..(p + 1) * ds], &mut base[q * da..(q + 1) * da]);
        }
        // Rows of `todo` still looking for a blend, as indices into `todo`.
        let mut open: Vec<usize> = (0..todo.len()).collect();
        let mut lambda = 1.0;
        for t in 0..=TRIES {
            lambda = if t == TRIES { 0.0 } else { lambda * SHRINK };
            let m = open.len();
            let mut s = Vec::with_capacity(m * ds);
            let mut a = Vec::with_capacity(m * da);
            for &q in &open {
                let p = todo[q].0;
                s.extend_from_slice(&states[p * ds..(p + 1) * ds]);
                for k in 0..da {
                    let (g, b) = (greedy[q * da + k], base[q * da + k]);
                    a.push(if self.continuous_action[k] {
                        b + lambda * (g - b)
                    } else {
                        g
                    });
                }
            }
            let (next, reward) = (&mut next[..m * ds], &mut reward[..m]);
            sys.step(&s, &a, next, reward);
            let mut still = Vec::new();
            for (j, &q) in open.iter().enumerate() {
                let p = todo[q].0;
                if t == TRIES || self.violation(&next[j * ds..(j + 1) * ds]) <= todo[q].1 {
                    actions[p * da..(p + 1) * da].copy_from_slice(&a[j * da..(j + 1) * da]);
                } else {
                    still.push(q);
                }
            }
            open = still;
            if open.is_empty() {
                break;
            }
        }
    }
}
