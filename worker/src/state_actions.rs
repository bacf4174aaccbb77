//! The actions of grid states under one fixed policy, each computed once.
//!
//! Within a policy iteration the policy is fixed and the value crosses only ask for grid
//! states, many of them again and again (every update, every sweep); the TTGO query is by
//! far the dearest part of a backup, so each state's action is computed once and looked up
//! afterwards. The coordinator's policy cache and a worker's Backup cross jobs both keep
//! one of these.

use std::collections::HashMap;
use std::hash::BuildHasherDefault;

use tt::cross::KeyHasher;

/// Grid-state actions, computed on demand: a state's multi-index ([`state_key`]) -> its
/// row in a flat `n x action_dim` buffer.
#[derive(Debug, Default)]
pub struct StateActions {
    slots: HashMap<u128, usize, BuildHasherDefault<KeyHasher>>,
    actions: Vec<f64>,
}

impl StateActions {
    /// The actions of the grid states `idx` (rows of `ds` node indices) whose coordinates
    /// are `points` (rows of `ds`), into `out` (`da` per state). The states not seen
    /// before go to `compute(states, actions)` in one call, in order of first appearance;
    /// when it fails they are forgotten, so the cache stays consistent. Returns how many
    /// were new. O(N ds) lookups plus the call; no allocation for states already held.
    pub fn get(
        &mut self,
        ds: usize,
        da: usize,
        idx: &[u32],
        points: &[f64],
        out: &mut Vec<f64>,
        compute: impl FnOnce(&[f64], &mut [f64]) -> Result<(), String>,
    ) -> Result<usize, String> {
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
            let s: Vec<f64> = todo
                .iter()
                .flat_map(|&p| points[p * ds..(p + 1) * ds].iter().copied())
                .collect();
            let mut a = vec![0.0; todo.len() * da];
            if let Err(e) = compute(&s, &mut a) {
                let known = self.actions.len() / da.max(1);
                self.slots.retain(|_, slot| *slot < known);
                return Err(e);
            }
            self.actions.extend_from_slice(&a);
        }
        out.clear();
        for slot in slots {
            out.extend_from_slice(&self.actions[slot * da..(slot + 1) * da]);
        }
        Ok(todo.len())
    }

    /// States held.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// True when no state is held.
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }
}

/// A multi-index as one `u128`: exact (32 bits per index) for up to four variables, a
/// 128-bit multiply-xorshift hash beyond (collision odds ~ N^2 / 2^128 for N states).
pub fn state_key(idx: &[u32]) -> u128 {
    if idx.len() <= 4 {
        return idx.iter().fold(0u128, |k, &i| (k << 32) | i as u128);
    }
    idx.iter()
        .fold(0x9E37_79B9_7F4A_7C15_F39C_C060_5CED_C834u128, |k, &i| {
            let x = (k ^ i as u128).wrapping_mul(0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645);
            x ^ (x >> 67)
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// New states go to `compute` once, in order of first appearance; held ones are looked
    /// up; a failed call leaves nothing behind.
    #[test]
    fn each_state_is_computed_once_and_a_failure_is_forgotten() {
        let mut c = StateActions::default();
        // Action of a state: its coordinate times 10, twice (da = 2).
        fn act(calls: &mut Vec<Vec<f64>>) -> impl FnOnce(&[f64], &mut [f64]) -> Result<(), String> + '_ {
            move |s, a| {
                calls.push(s.to_vec());
                for (x, y) in s.iter().zip(a.chunks_exact_mut(2)) {
                    y.fill(10.0 * x);
                }
                Ok(())
            }
        }
        let (mut out, mut calls) = (Vec::new(), Vec::new());
        let n = c
            .get(1, 2, &[3, 1, 3], &[0.3, 0.1, 0.3], &mut out, act(&mut calls))
            .unwrap();
        assert_eq!((n, c.len()), (2, 2));
        assert_eq!(out, [3.0, 3.0, 1.0, 1.0, 3.0, 3.0]);
        let n = c
            .get(1, 2, &[1, 5], &[0.1, 0.5], &mut out, act(&mut calls))
            .unwrap();
        assert_eq!(n, 1);
        assert_eq!(out, [1.0, 1.0, 5.0, 5.0]);
        assert_eq!(calls, vec![vec![0.3, 0.1], vec![0.5]]);
        let e = c.get(1, 2, &[7, 3], &[0.7, 0.3], &mut out, |_, _| Err("no".into()));
        assert_eq!(e, Err("no".to_string()));
        assert_eq!(c.len(), 3, "the failed state 7 is forgotten");
        assert_eq!(state_key(&[1, 2]), (1u128 << 32) | 2);
        assert_ne!(state_key(&[1, 2, 3, 4, 5]), state_key(&[1, 2, 3, 5, 4]));
    }
}
