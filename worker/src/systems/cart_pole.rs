//! Cart-pole swing-up - `cart-pole`. SYSTEMS.md, "Cart-pole swing-up" (defined there).
//!
//! State: x in [-2, 2], x_dot in [-4, 4], theta periodic in [-pi, pi) (0 = upright),
//! theta_dot in [-10, 10]. Action: force F in [-10, 10] (101 nodes by default).
//!
//! Frictionless cart-pole (m_c = 1, m_p = 0.1, half-length l = 0.5, g = 9.81):
//! `theta_acc = (g sin th - cos th (F + m_p l th_dot^2 sin th) / (m_c + m_p))
//!              / (l (4/3 - m_p cos^2 th / (m_c + m_p)))`,
//! `x_acc = (F + m_p l (th_dot^2 sin th - theta_acc cos th)) / (m_c + m_p)`;
//! semi-implicit Euler with dt = 0.01 (velocities first, positions with the new
//! velocities), theta wrapped into [-pi, pi).
//! Reward at the current state and action:
//! `r = -(10 (1 - cos th) + x^2 + 0.1 th_dot^2 + 0.01 x_dot^2 + 0.001 F^2)`, `R = r dt`.
//!
//! Evaluation: theta0 = wrap(pi + U[-0.2, 0.2]), x0 uniform in [-0.5, 0.5], zero
//! velocities, horizon 10 s (1000 steps). Success: `|wrap(theta)| <= 0.2` and
//! `|x| <= 1.5` on every next state of the last 2 s (200 steps). No metric.

use std::f64::consts::PI;

use tt::rng::Rng;
use tt::Grid;

use super::{nodes_param, wrap_pi, HoldMonitor};
use crate::system::{EpisodeMonitor, ParamSpec, Params, System, SystemError};

/// Time step (s).
pub const DT: f64 = 0.01;
/// Discount per step.
pub const GAMMA: f64 = 0.995;
/// Cart mass (kg).
pub const M_CART: f64 = 1.0;
/// Pole mass (kg).
pub const M_POLE: f64 = 0.1;
/// Pole half-length (m).
pub const HALF_LEN: f64 = 0.5;
/// Gravity (m/s^2).
pub const G: f64 = 9.81;
/// Force bound: F in [-10, 10].
pub const F_MAX: f64 = 10.0;
/// Evaluation horizon: 10 s.
pub const HORIZON: usize = 1000;
/// Success window: the last 2 s.
pub const HOLD_STEPS: usize = 200;

/// The `--set` keys of `cart-pole`.
pub fn specs() -> Vec<ParamSpec> {
    let int = ParamSpec::int;
    vec![
        int(
            "state_nodes",
            100,
            "nodes per state variable (x, x_dot, theta, theta_dot)",
        ),
        int("force_nodes", 101, "nodes for the force F (odd keeps 0 a node)"),
    ]
}

/// Builds `cart-pole` from resolved parameters. Cost: O(1).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    Ok(Box::new(CartPole {
        n_state: nodes_param(p, "state_nodes")?,
        n_force: nodes_param(p, "force_nodes")?,
    }))
}

/// Accelerations `(x_acc, theta_acc)` of the frictionless cart-pole. O(1).
pub fn accelerations(theta: f64, theta_dot: f64, force: f64) -> (f64, f64) {
    let (s, c) = theta.sin_cos();
    let mt = M_CART + M_POLE;
    let temp = (force + M_POLE * HALF_LEN * theta_dot * theta_dot * s) / mt;
    let theta_acc = (G * s - c * temp) / (HALF_LEN * (4.0 / 3.0 - M_POLE * c * c / mt));
    let x_acc = (force + M_POLE * HALF_LEN * (theta_dot * theta_dot * s - theta_acc * c)) / mt;
    (x_acc, theta_acc)
}

/// The cart-pole swing-up system.
#[derive(Clone, Debug)]
pub struct CartPole {
    n_state: usize,
    n_force: usize,
}

fn grid(lo: f64, hi: f64, n: usize) -> Grid {
    Grid::uniform(lo, hi, n).expect("valid constant grid")
}

impl System for CartPole {
    fn name(&self) -> &str {
        "cart-pole"
    }
    fn state_grids(&self) -> Vec<Grid> {
        let n = self.n_state;
        vec![
            grid(-2.0, 2.0, n),
            grid(-4.0, 4.0, n),
            Grid::periodic(-PI, PI, n).expect("valid constant grid"),
            grid(-10.0, 10.0, n),
        ]
    }
    fn action_grids(&self) -> Vec<Grid> {
        vec![grid(-F_MAX, F_MAX, self.n_force)]
    }
    fn variable_names(&self) -> Vec<String> {
        ["x", "x_dot", "theta", "theta_dot", "force"]
            .map(String::from)
            .to_vec()
    }
    fn gamma(&self) -> f64 {
        GAMMA
    }
    fn dt(&self) -> f64 {
        DT
    }
    /// O(N); allocates nothing.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        debug_assert_eq!(states.len(), reward.len() * self.state_dim());
        debug_assert_eq!(actions.len(), reward.len() * self.action_dim());
        debug_assert_eq!(next.len(), states.len());
        for (i, r) in reward.iter_mut().enumerate() {
            let s = &states[4 * i..4 * i + 4];
            let (x, x_dot, th, th_dot) = (s[0], s[1], s[2], s[3]);
            let f = actions[i];
            let (x_acc, th_acc) = accelerations(th, th_dot, f);
            let o = &mut next[4 * i..4 * i + 4];
            o[1] = x_dot + DT * x_acc;
            o[0] = x + DT * o[1];
            o[3] = th_dot + DT * th_acc;
            o[2] = wrap_pi(th + DT * o[3]);
            let cost = 10.0 * (1.0 - th.cos())
                + x * x
                + 0.1 * th_dot * th_dot
                + 0.01 * x_dot * x_dot
                + 0.001 * f * f;
            *r = -cost * DT;
        }
    }
    fn horizon(&self) -> usize {
        HORIZON
    }
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        let th = wrap_pi(PI + rng.range(-0.2, 0.2));
        let x = rng.range(-0.5, 0.5);
        vec![x, 0.0, th, 0.0]
    }
    fn monitor(&self, _s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        Box::new(HoldMonitor::new(HORIZON, HOLD_STEPS, |_s: &[f64], n: &[f64]| {
            wrap_pi(n[2]).abs() <= 0.2 && n[0].abs() <= 1.5
        }))
    }
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) {
        action.fill(0.0);
    }
    /// Not yet trainable to the target (90 %): measured (release, 2 cores, shared) 0 %
    /// after 5 iterations in 146 s with these settings. Under the greedy policy the value
    /// crosses' ranks climb within each iteration (1e-3: to the cap of 100, every cross
    /// stopping at the 2e6-evaluation budget; capped at 30: 4.8e6 evaluations and 3.3e6
    /// TTGO queries in iteration 5, and by iteration 8 the advantage's hold-out error was
    /// 1.9 and the value change 2.5, i.e. diverging). These settings at least stop within
    /// the 300 s budget.
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        vec![
            ("value_tol", "1e-3"),
            ("round_tol", "1e-3"),
            ("advantage_tol", "1e-3"),
            ("value_updates", "10"),
            ("max_iterations", "5"),
            ("max_rank", "30"),
        ]
    }
}
