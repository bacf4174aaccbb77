//! A system whose every action is held for `m` steps: the training model of `action_hold`.
//!
//! `Held(sys, m)` steps `sys` `m` times with the same action and returns the discounted
//! reward sum `R_m(s, a) = sum_{i<m} gamma^i R(s_i, a)` and the state `s_m`; its discount
//! is `gamma^m` and its time step `m dt`. Everything else (grids, protocol, noise-free
//! model) is the inner system's. Trained on it, V is the value of a policy that decides
//! every `m dt`, and A the `m`-step advantage; the acting policy still decides every
//! step on the inner system.
//!
//! Why: a backup on a grid interpolates V once per step. With a small time step next to
//! the grid spacing (cart-pole: one step moves the pole by about a tenth of a node), the
//! interpolation error is paid once per step over the whole horizon `1/(1 - gamma)`, and
//! `1/(1 - gamma)` backups are needed to see that far. Holding for `m` steps divides both
//! by `m`; the price is a policy that is coarser in time during training.

use std::cell::RefCell;

use tt::rng::Rng;
use tt::Grid;

use crate::system::{EpisodeMonitor, System};

thread_local! {
    /// The intermediate states and rewards of [`Held::step`], reused across calls: the
    /// kernels call it once per state and batch.
    static BUFFERS: RefCell<(Vec<f64>, Vec<f64>)> = const { RefCell::new((Vec::new(), Vec::new())) };
}

/// `inner` with every action held for `m >= 1` steps (see the module doc).
pub struct Held<'a> {
    inner: &'a dyn System,
    m: usize,
}

impl<'a> Held<'a> {
    /// `inner` held for `m` steps; `m = 0` is treated as 1. O(1).
    pub fn new(inner: &'a dyn System, m: usize) -> Self {
        Held { inner, m: m.max(1) }
    }
}

impl System for Held<'_> {
    fn name(&self) -> &str {
        self.inner.name()
    }
    fn state_grids(&self) -> Vec<Grid> {
        self.inner.state_grids()
    }
    fn action_grids(&self) -> Vec<Grid> {
        self.inner.action_grids()
    }
    fn variable_names(&self) -> Vec<String> {
        self.inner.variable_names()
    }
    fn gamma(&self) -> f64 {
        self.inner.gamma().powi(self.m as i32)
    }
    fn dt(&self) -> f64 {
        self.inner.dt() * self.m as f64
    }
    /// `m` inner steps. O(m N); allocates only while this thread's buffers grow.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        // A system's own held kernel keeps the rows in registers across the m steps.
        if self.m > 1 && self.inner.step_held(states, actions, self.m, next, reward) {
            return;
        }
        self.inner.step(states, actions, next, reward);
        if self.m == 1 {
            return;
        }
        // Taken out of the thread-local and put back, so that a nested `Held` (whose inner
        // step runs in between) finds its own.
        let (mut here, mut r) = BUFFERS.with(|b| std::mem::take(&mut *b.borrow_mut()));
        here.clear();
        here.extend_from_slice(next);
        r.resize(reward.len(), 0.0);
        let gamma = self.inner.gamma();
        let mut discount = 1.0;
        for _ in 1..self.m {
            discount *= gamma;
            self.inner.step(&here, actions, next, &mut r);
            for (acc, ri) in reward.iter_mut().zip(&r) {
                *acc += discount * ri;
            }
            here.copy_from_slice(next);
        }
        BUFFERS.with(|b| *b.borrow_mut() = (here, r));
    }
    fn episodes(&self) -> usize {
        self.inner.episodes()
    }
    fn horizon(&self) -> usize {
        self.inner.horizon()
    }
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        self.inner.initial_state(rng)
    }
    fn monitor(&self, s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        self.inner.monitor(s0)
    }
    fn baseline_action(&self, state: &[f64], action: &mut [f64]) {
        self.inner.baseline_action(state, action)
    }
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        self.inner.training_defaults()
    }
    fn failure(&self) -> Option<String> {
        self.inner.failure()
    }
    fn step_rows(&self) -> Option<usize> {
        self.inner.step_rows()
    }
}
