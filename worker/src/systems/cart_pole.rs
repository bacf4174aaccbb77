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

use super::trig::{sin_cos, sin_cos_slice_portable};
use super::{nodes_param, wrap_pi, HoldMonitor};
use crate::spec::{training, Dynamics, ProtocolSpec, SpecSystem, SuccessRule, SystemSpec, VariableSpec};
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

/// Builds `cart-pole` from resolved parameters: its description ([`SystemSpec`]) and its
/// dynamics. Cost: O(1).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    let n = nodes_param(p, "state_nodes")?;
    let spec = SystemSpec {
        name: "cart-pole".into(),
        dt: DT,
        gamma: GAMMA,
        states: vec![
            VariableSpec::uniform("x", -2.0, 2.0, n),
            VariableSpec::uniform("x_dot", -4.0, 4.0, n),
            VariableSpec::periodic("theta", -PI, PI, n),
            VariableSpec::uniform("theta_dot", -10.0, 10.0, n),
        ],
        actions: vec![VariableSpec::uniform(
            "force",
            -F_MAX,
            F_MAX,
            nodes_param(p, "force_nodes")?,
        )],
        protocol: ProtocolSpec {
            episodes: 100,
            horizon: HORIZON,
            // Drawn by [`CartPole::initial_state`] (theta first, around its wrap).
            initial: vec![[-0.5, 0.5], [0.0, 0.0], [-PI, PI], [0.0, 0.0]],
            success: SuccessRule::Custom,
        },
        // Value iteration on the 10-step held model, acting by exact lookahead on V.
        //
        // - `action_hold = 10`: a backup on the grid interpolates V once per step, and one
        //   step (0.01 s) moves the pole by about a tenth of a node, so the interpolation
        //   error is paid 200 times over the horizon `1/(1 - gamma)`. Measured by dense
        //   value iteration on a 20^4 grid (21 forces, converged): 16 % success with one
        //   step, 100 % with the action held for 5 or 10 steps.
        // - `backup = "max"` over 21 forces (`backup_actions`; 11 gave 0 %): the policy
        //   backup of a TTGO policy is rough, and under it the value crosses' ranks reached
        //   the cap every time (0 % in all earlier settings). The optimal V is smooth: the
        //   dense 40^4 V has TT ranks 3/5/18 at 3e-2.
        // - One iteration of 60 updates (release, 2 cores): 100 % in 220 s; 40 gave 81 %,
        //   80 gave 100 % in 388 s (times before session 12's V tables and polynomial
        //   sin/cos: 60 updates now take 137 s).
        // - Session 18 (one run each, 100 episodes): 20 crosses with up to 2 skeleton
        //   updates after each (`skeleton_updates`) 0 % in 28.3 s, 30 with 1 0 % in 47.1 s;
        //   one skeleton update of either run passed its check (hold-out 1e-2; the crosses
        //   end at rank 40 with hold-out errors 0.02-0.04), so they were 20 and 30 value
        //   iterations, too few: issue 16's < 60 s stays missed.
        // - `lookahead = 1`: TTGO on A alone reached 1 % with the same V; one pass of the
        //   polish on the held model is exact over the 101 forces.
        // - `round_tol` 3e-2 above `value_tol` 1e-2: with both at 1e-2 the ranks climbed
        //   to 80 and a cross took 1 min; with both at 3e-2 V was wrong (0 %).
        training: training(&[
            ("action_hold", "10"),
            ("backup", "max"),
            ("backup_actions", "21"),
            ("value_updates", "60"),
            ("max_iterations", "1"),
            ("value_tol", "1e-2"),
            ("round_tol", "3e-2"),
            ("advantage_tol", "1e-3"),
            ("max_rank", "40"),
            ("lookahead", "1"),
        ]),
        external: None,
    };
    Ok(Box::new(SpecSystem::new(spec, CartPole)?))
}

/// Accelerations `(x_acc, theta_acc)` of the frictionless cart-pole. O(1).
pub fn accelerations(theta: f64, theta_dot: f64, force: f64) -> (f64, f64) {
    let (s, c) = sin_cos(theta);
    accelerations_sc(s, c, theta_dot, force)
}

/// [`accelerations`] from `sin theta` and `cos theta`, with one division: the module
/// doc's `theta_acc` with numerator and denominator times `m_c + m_p` (three dependent
/// divisions were most of a step's latency).
fn accelerations_sc(s: f64, c: f64, theta_dot: f64, force: f64) -> (f64, f64) {
    const MT: f64 = M_CART + M_POLE;
    const INV_MT: f64 = 1.0 / MT;
    let w2s = theta_dot * theta_dot * s;
    let push = force + M_POLE * HALF_LEN * w2s;
    let theta_acc = (G * MT * s - c * push) / (HALF_LEN * (4.0 / 3.0 * MT - M_POLE * c * c));
    let x_acc = (force + M_POLE * HALF_LEN * (w2s - theta_acc * c)) * INV_MT;
    (x_acc, theta_acc)
}

/// The cart-pole's dynamics, reward, initial states and success test; the rest is its
/// [`SystemSpec`].
#[derive(Clone, Copy, Debug)]
pub struct CartPole;

impl Dynamics for CartPole {
    /// O(N); allocates nothing. 4 lanes wide where the CPU has AVX2 (the same IEEE
    /// operations, so the same bits).
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        debug_assert_eq!(states.len(), reward.len() * 4);
        debug_assert_eq!(actions.len(), reward.len());
        debug_assert_eq!(next.len(), states.len());
        step_lanes(states, actions, next, reward)
    }
    fn initial_state(&self, rng: &mut Rng) -> Option<Vec<f64>> {
        let th = wrap_pi(PI + rng.range(-0.2, 0.2));
        let x = rng.range(-0.5, 0.5);
        Some(vec![x, 0.0, th, 0.0])
    }
    fn monitor(&self, _s0: &[f64]) -> Option<Box<dyn EpisodeMonitor>> {
        Some(Box::new(HoldMonitor::new(
            HORIZON,
            HOLD_STEPS,
            |_s: &[f64], n: &[f64]| wrap_pi(n[2]).abs() <= 0.2 && n[0].abs() <= 1.5,
        )))
    }
    /// Zero force (also on a force grid without a node at 0).
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) -> bool {
        action.fill(0.0);
        true
    }
}

step_with_lanes!();

/// [`CartPole`]'s step (see its doc), compiled for whichever lanes the caller has.
#[inline(always)]
fn step_blocks(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
    // In blocks: the sines and cosines of a block first (a vectorised loop), then the
    // rest, so that independent elements overlap instead of one long chain of
    // polynomial, division and update per element.
    const BLOCK: usize = 64;
    let (mut th, mut sin, mut cos) = ([0.0; BLOCK], [0.0; BLOCK], [0.0; BLOCK]);
    for (b, rb) in reward.chunks_mut(BLOCK).enumerate() {
        let i0 = b * BLOCK;
        let m = rb.len();
        for (j, t) in th[..m].iter_mut().enumerate() {
            *t = states[4 * (i0 + j) + 2];
        }
        sin_cos_slice_portable(&th[..m], &mut sin, &mut cos);
        for (j, r) in rb.iter_mut().enumerate() {
            let i = i0 + j;
            let s = &states[4 * i..4 * i + 4];
            let (x, x_dot, th, th_dot) = (s[0], s[1], s[2], s[3]);
            let f = actions[i];
            let (x_acc, th_acc) = accelerations_sc(sin[j], cos[j], th_dot, f);
            let o = &mut next[4 * i..4 * i + 4];
            o[1] = x_dot + DT * x_acc;
            o[0] = x + DT * o[1];
            o[3] = th_dot + DT * th_acc;
            o[2] = wrap_pi(th + DT * o[3]);
            let cost =
                10.0 * (1.0 - cos[j]) + x * x + 0.1 * th_dot * th_dot + 0.01 * x_dot * x_dot + 0.001 * f * f;
            *r = -cost * DT;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of the step gives the portable build's bits (policy files must not
    /// depend on the CPU), on blocks of every length, angles on both sides of +-pi.
    #[test]
    fn the_avx2_step_gives_the_portable_bits() {
        let mut rng = Rng::new(23);
        for n in [1usize, 5, 64, 65, 300] {
            let mut states = Vec::new();
            let mut actions = Vec::new();
            for _ in 0..n {
                states.extend([
                    rng.range(-3.0, 3.0),
                    rng.range(-5.0, 5.0),
                    rng.range(-3.3, 3.3),
                    rng.range(-9.0, 9.0),
                ]);
                actions.push(rng.range(-20.0, 20.0));
            }
            crate::systems::assert_lanes_agree(step_blocks, step_lanes, &states, &actions, 4);
        }
    }
}
