//! Pendulum swing-up - `pendulum`. SYSTEMS.md, "Pendulum swing-up".
//!
//! State: theta periodic in [-pi, pi) (0 = hanging down), omega in [-4 pi, 4 pi].
//! Action: torque on a uniform, monotone grid over [-tau_max, tau_max] (101 nodes by
//! default, so 0 is the middle node) **(fix: the authors' grid was non-monotone with 0
//! twice)**; tau_max = factor * m g l, factor 0.25 by default.
//!
//! Dynamics (explicit Euler, dt = 0.01, m = l = 1, g = 9.81, b = 0.01):
//! `omega_dot = tau - m g l sin(theta) - b omega`, `theta' = wrap(theta + dt omega)`,
//! `omega' = omega + dt omega_dot`.
//! Reward: `e = (| |theta| - pi | + | |theta'| - pi |) / 2`,
//! `r = -((1/1.1) (e/0.1)^2 + (0.1/1.1) (tau/tau_max)^2)`, `R = r dt` (no normalisation).
//! theta is wrapped into [-pi, pi) before `e` is taken, so `e` is the distance from
//! upright for any input angle.
//!
//! Evaluation: theta0 uniform in [-0.3, 0.3], omega0 = 0, horizon 10 s (1000 steps);
//! success: `e <= 0.1` on every transition of the last second (100 steps). No metric.
//!
//! The system is a [`SystemSpec`] (grids, dt, gamma, protocol, training defaults) and its
//! [`Dynamics`] (step, reward, success test): the same description an external system's
//! JSON file is read into (`python/examples/pendulum.json` is this system's).

use std::f64::consts::PI;

use super::{nodes_param, positive_param, wrap_pi as wrap, HoldMonitor};
use crate::spec::{training, Dynamics, ProtocolSpec, SpecSystem, SuccessRule, SystemSpec, VariableSpec};
use crate::system::{EpisodeMonitor, ParamSpec, Params, System, SystemError};

/// Time step (s).
pub const DT: f64 = 0.01;
/// Discount per step.
pub const GAMMA: f64 = 0.999;
/// Mass (kg).
pub const M: f64 = 1.0;
/// Length (m).
pub const L: f64 = 1.0;
/// Gravity (m/s^2).
pub const G: f64 = 9.81;
/// Viscous friction.
pub const B: f64 = 0.01;
/// Angular velocity bound: omega in [-4 pi, 4 pi].
pub const OMEGA_MAX: f64 = 4.0 * PI;
/// Evaluation horizon: 10 s.
pub const HORIZON: usize = 1000;
/// Success window: the last second.
pub const HOLD_STEPS: usize = 100;
/// Success threshold on the distance from upright.
pub const E_TOL: f64 = 0.1;

/// The `--set` keys of `pendulum`.
pub fn specs() -> Vec<ParamSpec> {
    let int = ParamSpec::int;
    vec![
        int("theta_nodes", 100, "nodes for theta (periodic)"),
        int("omega_nodes", 100, "nodes for omega"),
        int(
            "torque_nodes",
            101,
            "nodes of the monotone torque grid (odd keeps 0 a node)",
        ),
        ParamSpec::float("tau_max_factor", 0.25, "tau_max = factor * m g l, in (0, 10]"),
    ]
}

/// Builds `pendulum` from resolved parameters: its description ([`SystemSpec`]) and its
/// dynamics. Cost: O(1).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    let tau_max = positive_param(p, "tau_max_factor", 10.0)? * M * G * L;
    let spec = SystemSpec {
        name: "pendulum".into(),
        dt: DT,
        gamma: GAMMA,
        states: vec![
            VariableSpec::periodic("theta", -PI, PI, nodes_param(p, "theta_nodes")?),
            VariableSpec::uniform("omega", -OMEGA_MAX, OMEGA_MAX, nodes_param(p, "omega_nodes")?),
        ],
        actions: vec![VariableSpec::uniform(
            "tau",
            -tau_max,
            tau_max,
            nodes_param(p, "torque_nodes")?,
        )],
        protocol: ProtocolSpec {
            episodes: 100,
            horizon: HORIZON,
            initial: vec![[-0.3, 0.3], [0.0, 0.0]],
            success: SuccessRule::Custom,
        },
        // gamma = 0.999 and a swing-up of several pumps need V to look hundreds of steps
        // ahead: 40 value updates per iteration, 10 iterations. Measured (release, 2
        // cores): 100 % success (also on 1000 episodes, seeds 1 and 2), V rank 17, A rank
        // 60, ~4 s.
        training: training(&[
            ("value_tol", "1e-3"),
            ("round_tol", "1e-3"),
            ("advantage_tol", "1e-3"),
            ("value_updates", "40"),
            ("max_iterations", "10"),
        ]),
        external: None,
    };
    Ok(Box::new(SpecSystem::new(spec, Pendulum { tau_max })?))
}

/// Distance from upright of one transition: `(| |theta| - pi | + | |theta'| - pi |) / 2`.
pub fn upright_error(theta: f64, theta_next: f64) -> f64 {
    ((wrap(theta).abs() - PI).abs() + (wrap(theta_next).abs() - PI).abs()) / 2.0
}

/// The pendulum's dynamics, reward and success test; the rest is its [`SystemSpec`].
#[derive(Clone, Debug)]
pub struct Pendulum {
    tau_max: f64,
}

impl Pendulum {
    /// The torque bound tau_max.
    pub fn tau_max(&self) -> f64 {
        self.tau_max
    }
}

impl Dynamics for Pendulum {
    /// O(N); allocates nothing.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        debug_assert_eq!(states.len(), reward.len() * 2);
        debug_assert_eq!(actions.len(), reward.len());
        debug_assert_eq!(next.len(), states.len());
        for (i, r) in reward.iter_mut().enumerate() {
            let (theta, omega) = (states[2 * i], states[2 * i + 1]);
            let tau = actions[i];
            let omega_dot = tau - M * G * L * theta.sin() - B * omega;
            let theta_n = wrap(theta + DT * omega);
            next[2 * i] = theta_n;
            next[2 * i + 1] = omega + DT * omega_dot;
            let e = upright_error(theta, theta_n);
            let u = tau / self.tau_max;
            *r = -((1.0 / 1.1) * (e / 0.1).powi(2) + (0.1 / 1.1) * u * u) * DT;
        }
    }
    fn monitor(&self, _s0: &[f64]) -> Option<Box<dyn EpisodeMonitor>> {
        Some(Box::new(HoldMonitor::new(
            HORIZON,
            HOLD_STEPS,
            |s: &[f64], n: &[f64]| upright_error(s[0], n[0]) <= E_TOL,
        )))
    }
    /// Zero torque (also on a torque grid without a node at 0).
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) -> bool {
        action.fill(0.0);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn upright_error_by_hand() {
        // Hanging down: e = pi; upright (either sign): 0; theta = pi/2 then -pi/2: pi/2.
        assert!((upright_error(0.0, 0.0) - PI).abs() < 1e-15);
        assert!(upright_error(PI - 1e-12, -PI).abs() < 1e-11);
        assert!((upright_error(PI / 2.0, -PI / 2.0) - PI / 2.0).abs() < 1e-15);
        // An unwrapped angle 2 pi + 0.1 is the same as 0.1: e = (pi - 0.1 + pi - 0.1) / 2.
        assert!((upright_error(2.0 * PI + 0.1, 0.1) - (PI - 0.1)).abs() < 1e-12);
    }
}
