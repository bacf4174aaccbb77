//! Box pivoting against a wall - `pivoting`. SYSTEMS.md, "Box pivoting against a wall".
//!
//! A box (half length l1 = 0.06, half height l2 = 0.02, m = 0.16, I = (8/3) m l1 l2,
//! pusher friction mu = 0.3) pivots about its corner; a pusher applies a normal force f1
//! and a tangential force f2 at height p_y and may slide along the face at speed v_y.
//!
//! State: theta in [0, pi/2], theta_dot in [-pi, pi], p_y in [-0.02, 0.02], theta_des in
//! [0, pi/2] (a task parameter carried as a constant state). Action: f1 in [0, 4 m g],
//! f2 in [-1.2 m g, 1.2 m g], v_y in [0, 0.05]. 50 nodes each by default.
//!
//! One step, dt = 0.001, in this order:
//! 1. `slide = |f2| >= mu f1` on the *requested* f2 **(fix: the authors clamped first, so
//!    v_y never acted)**;
//! 2. `f2 <- clamp(f2, -mu f1, mu f1)` (friction cone);
//! 3. `tau_g = m g sqrt(l1^2 + l2^2) cos(theta + atan(l2/l1))`,
//!    `tau = 2 l1 f2 + p_y f1 - tau_g`, `theta_acc = tau / I`;
//!    `p_y_dot = v_y sign(f2)` when sliding (sign(0) = 0), else 0;
//! 4. explicit Euler (`theta' = theta + dt theta_dot` with the old theta_dot), then theta,
//!    theta_dot and p_y clamped to their intervals; theta_des unchanged.
//!
//! Reward at the current state: `r = -(100 ((theta - theta_des)/0.1)^2 + 0.1 |(f1, f2)|)`
//! with the clamped f2 (the force actually applied), `R = r dt`.
//!
//! Evaluation: theta0 = 0, theta_dot0 = 0, p_y0 uniform in [-0.01, 0.01], theta_des
//! uniform in [0.2, pi/2] **(fix: the authors sampled from uninitialised memory)**,
//! horizon 2 s (2000 steps). Success: `|theta - theta_des| <= 0.05` at the end. No metric.

use std::f64::consts::FRAC_PI_2;

use super::trig::sin_cos_slice_portable;
use super::{nodes_param, HoldMonitor};
use crate::spec::{training, Dynamics, ProtocolSpec, SpecSystem, SuccessRule, SystemSpec, VariableSpec};
use crate::system::{EpisodeMonitor, ParamSpec, Params, System, SystemError};

/// Box half length (m).
pub const L1: f64 = 0.06;
/// Box half height (m).
pub const L2: f64 = 0.02;
/// Box mass (kg).
pub const M: f64 = 0.16;
/// Gravity (m/s^2).
pub const G: f64 = 9.81;
/// Pusher-box friction coefficient.
pub const MU: f64 = 0.3;
/// Moment of inertia as SYSTEMS.md gives it: (8/3) m l1 l2.
pub const INERTIA: f64 = 8.0 / 3.0 * M * L1 * L2;
/// Time step (s).
pub const DT: f64 = 0.001;
/// Discount per step.
pub const GAMMA: f64 = 0.99;
/// theta_dot bound: [-pi, pi].
pub const THETA_DOT_MAX: f64 = std::f64::consts::PI;
/// p_y bound: [-0.02, 0.02].
pub const PY_MAX: f64 = 0.02;
/// Upper bound of f1: 4 m g.
pub const F1_MAX: f64 = 4.0 * M * G;
/// Bound of f2: 1.2 m g.
pub const F2_MAX: f64 = 1.2 * M * G;
/// Upper bound of v_y.
pub const VY_MAX: f64 = 0.05;
/// Evaluation horizon: 2 s.
pub const HORIZON: usize = 2000;
/// Success tolerance on |theta - theta_des|.
pub const THETA_TOL: f64 = 0.05;

/// The `--set` keys of `pivoting`.
pub fn specs() -> Vec<ParamSpec> {
    let int = ParamSpec::int;
    vec![
        int(
            "state_nodes",
            50,
            "nodes per state variable (theta, theta_dot, p_y, theta_des)",
        ),
        int("action_nodes", 50, "nodes per action variable (f1, f2, v_y)"),
    ]
}

/// Builds `pivoting` from resolved parameters: its description ([`SystemSpec`]) and its
/// dynamics. Cost: O(1).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    let (n, m) = (nodes_param(p, "state_nodes")?, nodes_param(p, "action_nodes")?);
    let spec = SystemSpec {
        name: "pivoting".into(),
        dt: DT,
        gamma: GAMMA,
        states: vec![
            VariableSpec::uniform("theta", 0.0, FRAC_PI_2, n),
            VariableSpec::uniform("theta_dot", -THETA_DOT_MAX, THETA_DOT_MAX, n),
            VariableSpec::uniform("p_y", -PY_MAX, PY_MAX, n),
            VariableSpec::uniform("theta_des", 0.0, FRAC_PI_2, n),
        ],
        actions: vec![
            VariableSpec::uniform("f1", 0.0, F1_MAX, m),
            VariableSpec::uniform("f2", -F2_MAX, F2_MAX, m),
            VariableSpec::uniform("v_y", 0.0, VY_MAX, m),
        ],
        protocol: ProtocolSpec {
            episodes: 100,
            horizon: HORIZON,
            initial: vec![[0.0, 0.0], [0.0, 0.0], [-0.01, 0.01], [0.2, FRAC_PI_2]],
            success: SuccessRule::Custom,
        },
        // Why this recipe (release, 2 cores): with `dt` = 1 ms one step moves theta by at
        // most a tenth of a node, and the paper's policy backup from `A_0 = R` evaluated
        // the zero-force policy (the box falls), then one greedy step on it: 29 %, the
        // acting policy full-speed back and forth through theta_des. Later iterations made
        // the policy bang-bang with friction-cone switches, and B^pi V rank 77-100. Here
        // instead: a 10-step held model ([`crate::held::Held`]), the max backup over 5
        // nodes per action variable (125 actions), 10 updates (0.1 s ahead, the discount's
        // horizon) keep V at rank 12 and A at the cap of 40; acting is TTGO on A, then the
        // best of the same 125-action table on the held model, then one lookahead pass
        // over the whole grid. Measured: 100 % of 1000 episodes after 21 s of training
        // (TTGO alone 59 %, without the table 96-100 % by seed). Dense value iteration on
        // a 50 x 50 x 9 grid per theta_des reaches 100 % with holds of 1, 5 or 10, so the
        // hold buys speed (10x fewer updates), not accuracy. Session 17's step (polynomial
        // cosine, square root for `hypot`, reciprocal products: other rounding, so a new
        // policy file): 100 % of 1000 episodes again, after 13.7 s of training.
        training: training(&[
            ("action_hold", "10"),
            ("backup", "max"),
            ("backup_actions", "5"),
            ("value_updates", "10"),
            ("max_iterations", "1"),
            ("value_tol", "1e-3"),
            ("round_tol", "1e-3"),
            ("advantage_tol", "1e-2"),
            ("max_rank", "40"),
            ("lookahead", "1"),
            ("lookahead_table", "5"),
        ]),
        external: None,
    };
    Ok(Box::new(SpecSystem::new(spec, Pivoting)?))
}

/// sign with sign(0) = 0 (`f64::signum` gives 1 for +0).
fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The box-pivoting dynamics, reward and success test; the rest is its [`SystemSpec`].
#[derive(Clone, Copy, Debug)]
pub struct Pivoting;

impl Dynamics for Pivoting {
    /// O(N); allocates nothing. In blocks of 64 states, in passes the compiler vectorises
    /// first: the cosines (a branch-free polynomial, [`super::trig`]; glibc's `cos` and
    /// `hypot` were 28 % of pivoting's acting, `perf`), the clamped forces and their norms
    /// (a scalar square root per element was then 45 % of this function), then the rest.
    /// 4 lanes wide where the CPU has AVX2 (the same IEEE operations, so the same bits).
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        debug_assert_eq!(states.len(), reward.len() * 4);
        debug_assert_eq!(actions.len(), reward.len() * 3);
        debug_assert_eq!(next.len(), states.len());
        step_lanes(states, actions, next, reward)
    }
    fn monitor(&self, _s0: &[f64]) -> Option<Box<dyn EpisodeMonitor>> {
        Some(Box::new(HoldMonitor::new(HORIZON, 1, |_s: &[f64], n: &[f64]| {
            (n[0] - n[3]).abs() <= THETA_TOL
        })))
    }
    /// No force (the zero action is a node only of f2's grid).
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) -> bool {
        action.fill(0.0);
        true
    }
}

step_with_lanes!();

/// [`Pivoting`]'s step (see its doc), compiled for whichever lanes the caller has.
#[inline(always)]
fn step_blocks(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
    const BLOCK: usize = 64;
    let r_corner = M * G * (L1 * L1 + L2 * L2).sqrt();
    let corner_angle = (L2 / L1).atan();
    let mut angle = [0.0; BLOCK];
    let (mut sin, mut cos) = ([0.0; BLOCK], [0.0; BLOCK]);
    let (mut f2_cone, mut norm) = ([0.0; BLOCK], [0.0; BLOCK]);
    for (b, rb) in reward.chunks_mut(BLOCK).enumerate() {
        let i0 = b * BLOCK;
        let m = rb.len();
        for (j, t) in angle[..m].iter_mut().enumerate() {
            *t = states[4 * (i0 + j)] + corner_angle;
        }
        sin_cos_slice_portable(&angle[..m], &mut sin, &mut cos);
        for (j, (f, n)) in f2_cone[..m].iter_mut().zip(&mut norm[..m]).enumerate() {
            let a = &actions[3 * (i0 + j)..3 * (i0 + j) + 2];
            // The friction cone. f1 >= 0 on its grid, so min/max equal `clamp` here,
            // without its `min <= max` assertion in the loop the compiler vectorises.
            *f = a[1].max(-MU * a[0]).min(MU * a[0]);
            *n = a[0] * a[0] + *f * *f;
        }
        // |(f1, f2)| without `hypot`'s overflow guard: both are bounded by 4 m g.
        for n in &mut norm[..m] {
            *n = n.sqrt();
        }
        for (j, r) in rb.iter_mut().enumerate() {
            let i = i0 + j;
            let s = &states[4 * i..4 * i + 4];
            let (theta, theta_dot, p_y, theta_des) = (s[0], s[1], s[2], s[3]);
            let a = &actions[3 * i..3 * i + 3];
            let (f1, f2_req, v_y) = (a[0], a[1], a[2]);
            // The slide decision reads the requested force, before the cone clamp.
            let slide = f2_req.abs() >= MU * f1;
            let f2 = f2_cone[j];
            let tau_g = r_corner * cos[j];
            let tau = 2.0 * L1 * f2 + p_y * f1 - tau_g;
            let theta_acc = tau * (1.0 / INERTIA);
            let p_y_dot = if slide { v_y * sign(f2) } else { 0.0 };
            let o = &mut next[4 * i..4 * i + 4];
            o[0] = (theta + DT * theta_dot).clamp(0.0, FRAC_PI_2);
            o[1] = (theta_dot + DT * theta_acc).clamp(-THETA_DOT_MAX, THETA_DOT_MAX);
            o[2] = (p_y + DT * p_y_dot).clamp(-PY_MAX, PY_MAX);
            o[3] = theta_des;
            let d = (theta - theta_des) * 10.0;
            *r = -(100.0 * d * d + 0.1 * norm[j]) * DT;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of the step gives the portable build's bits (policy files must not
    /// depend on the CPU), on blocks of every length across the slide and clamp cases.
    #[test]
    fn the_avx2_step_gives_the_portable_bits() {
        let mut rng = tt::rng::Rng::new(17);
        for n in [1usize, 3, 64, 65, 200] {
            let mut states = Vec::new();
            let mut actions = Vec::new();
            for _ in 0..n {
                states.extend([
                    rng.range(-0.1, FRAC_PI_2 + 0.1),
                    rng.range(-4.0, 4.0),
                    rng.range(-0.03, 0.03),
                    rng.range(0.0, FRAC_PI_2),
                ]);
                actions.extend([
                    rng.range(0.0, F1_MAX),
                    rng.range(-F2_MAX, F2_MAX),
                    rng.range(0.0, VY_MAX),
                ]);
            }
            crate::systems::assert_lanes_agree(step_blocks, step_lanes, &states, &actions, 4);
            // The dispatch takes the widest path; the 4-lane build is checked on its own.
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                crate::systems::assert_lanes_agree(step_blocks, avx2_step, &states, &actions, 4);
            }
        }
    }

    /// The step's AVX2 build (the caller checked the CPU has AVX2).
    #[cfg(target_arch = "x86_64")]
    fn avx2_step(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        // SAFETY: called only where the CPU has AVX2.
        unsafe { step_avx2(states, actions, next, reward) }
    }
}
