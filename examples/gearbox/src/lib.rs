//! # A system of your own: a double integrator with a two-speed gearbox
//!
//! This crate is the example of the README's "Add your own system": a hybrid system that
//! is not among the eight of SYSTEMS.md, defined outside the ttpi workspace's engine, with
//! the whole `ttpi` command line for free (`src/bin/gearbox-ttpi.rs` is one line, and so
//! is its worker, `src/bin/gearbox-worker.rs`). The system is a description
//! ([`SystemSpec`]: variables and grids, dt, gamma, protocol) plus its dynamics
//! ([`Dynamics`]: step, reward, success test); a system needing more (noise, a custom
//! baseline, its own training defaults) implements [`System`] itself.
//!
//! ## The system (`gearbox`)
//!
//! A cart on a rail, driven by a motor through a two-speed gearbox.
//! - State: position `x` in [-1, 1] m, velocity `v` in [-1, 1] m/s.
//! - Action: the gear `g` in {0 (low), 1 (high)} (discrete) and the motor command `u` in
//!   [-1, 1] (continuous), in this TT order: `x, v, g, u`.
//! - Dynamics (semi-implicit Euler, dt = 0.02 s): the gear ratio `k_g` multiplies the
//!   motor's force and, squared, its back-EMF damping:
//!   `a = k_g u - k_g^2 c v`, `v' = clamp(v + dt a, -1, 1)`, `x' = x + dt v'`; at a wall
//!   (`|x'| > 1`) the cart stops there (`x' = +-1`, `v' = 0`). Low gear `k = 2`: strong
//!   (2 m/s^2 from rest) but slow (top speed `1 / (k c) = 0.5` m/s); high gear `k = 0.5`:
//!   weak (0.5 m/s^2) but fast (top speed 2, so the 1 m/s limit). `c = 1`.
//!   Neither gear alone is best: a long move starts in low gear, shifts up, and brakes in
//!   low gear (its damping brakes hard).
//! - Reward: `r = -(x^2 + 0.1 v^2 + 0.01 u^2) / 1.11`, its largest magnitude over the box
//!   being 1.11, times dt: `R = r dt`. gamma = 0.99.
//!
//! ## Protocol
//! `x0` uniform in [-0.9, 0.9], `v0` uniform in [-0.3, 0.3]; horizon 6 s (300 steps);
//! success: `|x| <= 0.05` and `|v| <= 0.05` at some step (the episode ends there);
//! `mu = 1 - t_success / horizon`: 1 for an instant arrival, 0 for none.

use std::collections::BTreeMap;

use worker::spec::{Dynamics, ProtocolSpec, SpecSystem, SuccessRule, SystemSpec, VariableSpec};
use worker::system::{check_int_range, EpisodeMonitor, EpisodeOutcome, ParamSpec, Params, SystemError};
use worker::systems::SystemInfo;
use worker::System;

/// Time step (s).
pub const DT: f64 = 0.02;
/// Discount per step.
pub const GAMMA: f64 = 0.99;
/// Gear ratios: low (0), high (1).
pub const RATIOS: [f64; 2] = [2.0, 0.5];
/// Back-EMF damping constant `c`.
pub const BACK_EMF: f64 = 1.0;
/// Position and velocity box half-widths.
pub const X_MAX: f64 = 1.0;
pub const V_MAX: f64 = 1.0;
/// Success box half-widths around the origin.
pub const GOAL_X: f64 = 0.05;
pub const GOAL_V: f64 = 0.05;
/// Evaluation horizon (steps): 6 s.
pub const HORIZON: usize = 300;
const W_V: f64 = 0.1;
const W_U: f64 = 0.01;

/// The registry entry: pass it to `coordinator::app::main_with` and
/// `worker::serve::main_with` (or `worker::systems::register`).
pub fn info() -> SystemInfo {
    SystemInfo {
        name: "gearbox",
        summary: "double integrator with a two-speed gearbox (2 states, gear + force)",
        specs,
        build,
    }
}

/// The `--set` keys of `gearbox`.
pub fn specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec::int("x_nodes", 81, "nodes for x"),
        ParamSpec::int("v_nodes", 81, "nodes for v"),
        ParamSpec::int("u_nodes", 21, "nodes for the motor command"),
    ]
}

/// Builds `gearbox` from resolved parameters (node counts 3..=10001): its description
/// ([`SystemSpec`]: variables, dt, gamma, protocol) and its dynamics. Cost: O(1).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    let nodes = |key: &str| -> Result<usize, SystemError> {
        let n = p.int(key);
        check_int_range(key, n, 3, 10_001)?;
        Ok(n as usize)
    };
    let spec = SystemSpec {
        name: "gearbox".into(),
        dt: DT,
        gamma: GAMMA,
        states: vec![
            VariableSpec::uniform("x", -X_MAX, X_MAX, nodes("x_nodes")?),
            VariableSpec::uniform("v", -V_MAX, V_MAX, nodes("v_nodes")?),
        ],
        actions: vec![
            VariableSpec::discrete("gear", vec![0.0, 1.0]),
            VariableSpec::uniform("u", -1.0, 1.0, nodes("u_nodes")?),
        ],
        protocol: ProtocolSpec {
            episodes: 100,
            horizon: HORIZON,
            initial: vec![[-0.9, 0.9], [-0.3, 0.3]],
            success: SuccessRule::Custom,
        },
        training: Default::default(),
        external: None,
    };
    Ok(Box::new(SpecSystem::new(spec, Gearbox)?))
}

/// The gearbox's dynamics, reward and success test; everything else is its spec.
#[derive(Clone, Copy, Debug)]
pub struct Gearbox;

/// One step of one cart: `(x', v')` from `(x, v)`, gear `g` (0 or 1) and command `u`.
pub fn step_one(x: f64, v: f64, gear: f64, u: f64) -> (f64, f64) {
    let k = RATIOS[usize::from(gear >= 0.5)];
    let a = k * u - k * k * BACK_EMF * v;
    let v1 = (v + DT * a).clamp(-V_MAX, V_MAX);
    let x1 = x + DT * v1;
    if x1.abs() > X_MAX {
        (x1.clamp(-X_MAX, X_MAX), 0.0)
    } else {
        (x1, v1)
    }
}

impl Dynamics for Gearbox {
    /// O(N); allocates nothing.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        for (i, r) in reward.iter_mut().enumerate() {
            let (x, v) = (states[2 * i], states[2 * i + 1]);
            let (g, u) = (actions[2 * i], actions[2 * i + 1]);
            let (x1, v1) = step_one(x, v, g, u);
            next[2 * i] = x1;
            next[2 * i + 1] = v1;
            *r = -(x * x + W_V * v * v + W_U * u * u) / (1.0 + W_V + W_U) * DT;
        }
    }
    fn monitor(&self, _s0: &[f64]) -> Option<Box<dyn EpisodeMonitor>> {
        Some(Box::new(GoalMonitor::default()))
    }
}

/// Success at the first step inside the goal box; counts the steps in high gear.
#[derive(Clone, Debug, Default)]
pub struct GoalMonitor {
    steps: usize,
    high_gear: usize,
    success: bool,
}

impl EpisodeMonitor for GoalMonitor {
    fn observe(&mut self, _state: &[f64], action: &[f64], next: &[f64]) -> bool {
        self.steps += 1;
        self.high_gear += usize::from(action[0] >= 0.5);
        self.success = next[0].abs() <= GOAL_X && next[1].abs() <= GOAL_V;
        self.success
    }
    fn outcome(&self) -> EpisodeOutcome {
        let mut extras = BTreeMap::new();
        extras.insert("high_gear_steps".to_string(), self.high_gear as f64);
        EpisodeOutcome {
            success: self.success,
            mu: self.success.then(|| 1.0 - self.steps as f64 / HORIZON as f64),
            steps: self.steps,
            extras,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gears_trade_force_for_speed() {
        // From rest, full command: low gear accelerates 4x harder ...
        let (_, v_low) = step_one(0.0, 0.0, 0.0, 1.0);
        let (_, v_high) = step_one(0.0, 0.0, 1.0, 1.0);
        assert!((v_low - 4.0 * v_high).abs() < 1e-12, "{v_low} {v_high}");
        // ... but at 0.5 m/s it no longer accelerates (its top speed), while high gear does.
        let (_, v) = step_one(0.0, 0.5, 0.0, 1.0);
        assert!((v - 0.5).abs() < 1e-12);
        let (_, v) = step_one(0.0, 0.5, 1.0, 1.0);
        assert!(v > 0.5);
        // A wall stops the cart.
        assert_eq!(step_one(0.999, 1.0, 1.0, 1.0), (1.0, 0.0));
    }

    #[test]
    fn node_counts_are_range_checked() {
        let given = BTreeMap::from([("x_nodes".to_string(), "2".to_string())]);
        let p = Params::resolve(&specs(), &given).unwrap();
        let e = build(&p).err().unwrap().0;
        assert!(e.contains("'x_nodes' = 2 is out of range 3..=10001"), "{e}");
    }
}
