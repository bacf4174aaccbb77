//! Catch-Point: an inertial point agent either moves in a chosen heading or halts and
//! tries to catch a target (SYSTEMS.md, "Catch-Point", after the HyAR benchmark).
//!
//! State `(dx, dy, vx, vy)`: position relative to the target and velocity, all in [-1, 1].
//! Action `(h, mode)`: heading `h` periodic on [0, 2 pi), mode discrete {0 = move, 1 = catch}.
//!
//! Conventions fixed here:
//! - A mode value >= 0.5 means catch (the grid only ever holds 0 and 1).
//! - The reward is evaluated at the current state and action:
//!   `r = -|d|^2 - 0.05 |v|^2 - 1 [catch, |d| > 0.05] + 2 [catch, |d| <= 0.05]`, and
//!   `R = r * dt` (no normalisation: SYSTEMS.md asks for none here).
//! - The catch test `|d| <= 0.05` is the same function in the reward and the monitor.
//! - Baseline action: the zero action vector, i.e. move with heading 0 (towards +x)
//!   forever; it never catches, so it never succeeds.

use std::collections::BTreeMap;
use std::f64::consts::PI;

use tt::rng::Rng;
use tt::Grid;

use super::nodes_param;
use crate::system::{EpisodeMonitor, EpisodeOutcome, ParamSpec, Params, System, SystemError};

/// Time step (s).
pub const DT: f64 = 0.05;
/// Velocity retention per move step.
pub const INERTIA: f64 = 0.75;
/// Thrust of a move step (`v' = 0.75 v + dt * 2.0 (cos h, sin h)`).
pub const THRUST: f64 = 2.0;
/// A catch succeeds within this distance of the target.
pub const CATCH_RADIUS: f64 = 0.05;
/// Discount per step.
pub const GAMMA: f64 = 0.98;
/// Evaluation horizon: 20 s.
pub const HORIZON: usize = 400;
/// The episode ends after this many failed catches.
pub const MAX_FAILED_CATCHES: usize = 10;
const W_VEL: f64 = 0.05;
const MISS_PENALTY: f64 = 1.0;
const CATCH_BONUS: f64 = 2.0;

/// True when a catch at relative position `(dx, dy)` succeeds: `|d| <= 0.05`.
pub fn catch_succeeds(dx: f64, dy: f64) -> bool {
    dx.hypot(dy) <= CATCH_RADIUS
}

/// The `--set` keys of catch-point.
pub fn specs() -> Vec<ParamSpec> {
    let int = ParamSpec::int;
    vec![
        int(
            "state_nodes",
            40,
            "nodes per state variable (dx, dy, vx, vy on [-1, 1])",
        ),
        int("heading_nodes", 100, "nodes of the periodic heading on [0, 2 pi)"),
    ]
}

/// Builds catch-point from resolved parameters (node counts >= 2). Cost: O(1).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    Ok(Box::new(CatchPoint::new(
        nodes_param(p, "state_nodes")?,
        nodes_param(p, "heading_nodes")?,
    )?))
}

/// The Catch-Point system.
#[derive(Clone, Debug)]
pub struct CatchPoint {
    state_nodes: usize,
    heading_nodes: usize,
}

impl CatchPoint {
    /// Catch-Point with the given node counts (each >= 2). Cost: O(1).
    pub fn new(state_nodes: usize, heading_nodes: usize) -> Result<Self, SystemError> {
        crate::system::check_int_range("state_nodes", state_nodes as i64, 2, 100_000)?;
        crate::system::check_int_range("heading_nodes", heading_nodes as i64, 2, 100_000)?;
        Ok(CatchPoint {
            state_nodes,
            heading_nodes,
        })
    }
}

impl System for CatchPoint {
    fn name(&self) -> &str {
        "catch-point"
    }

    fn state_grids(&self) -> Vec<Grid> {
        // Node counts were checked in `new`, so construction cannot fail.
        let g = Grid::uniform(-1.0, 1.0, self.state_nodes).expect("checked grid");
        vec![g.clone(), g.clone(), g.clone(), g]
    }

    fn action_grids(&self) -> Vec<Grid> {
        vec![
            Grid::periodic(0.0, 2.0 * PI, self.heading_nodes).expect("checked grid"),
            Grid::discrete(vec![0.0, 1.0]).expect("distinct values"),
        ]
    }

    fn variable_names(&self) -> Vec<String> {
        ["dx", "dy", "vx", "vy", "heading", "mode"]
            .iter()
            .map(|s| s.to_string())
            .collect()
    }

    fn gamma(&self) -> f64 {
        GAMMA
    }

    fn dt(&self) -> f64 {
        DT
    }

    /// One step for the batch, O(N), no allocation.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        let count = reward.len();
        assert!(
            states.len() == 4 * count && next.len() == 4 * count && actions.len() == 2 * count,
            "catch-point step: buffer sizes do not match a batch of {count}"
        );
        for k in 0..count {
            let s = &states[4 * k..4 * k + 4];
            let (h, mode) = (actions[2 * k], actions[2 * k + 1]);
            let o = &mut next[4 * k..4 * k + 4];
            let mut r = -(s[0] * s[0] + s[1] * s[1]) - W_VEL * (s[2] * s[2] + s[3] * s[3]);
            if mode >= 0.5 {
                o[0] = s[0];
                o[1] = s[1];
                o[2] = 0.0;
                o[3] = 0.0;
                r += if catch_succeeds(s[0], s[1]) {
                    CATCH_BONUS
                } else {
                    -MISS_PENALTY
                };
            } else {
                let vx = INERTIA * s[2] + DT * THRUST * h.cos();
                let vy = INERTIA * s[3] + DT * THRUST * h.sin();
                o[0] = s[0] + DT * vx;
                o[1] = s[1] + DT * vy;
                o[2] = vx;
                o[3] = vy;
            }
            reward[k] = r * DT;
        }
    }

    fn horizon(&self) -> usize {
        HORIZON
    }

    /// d0 uniform in [-1, 1]^2, v0 = 0.
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        let dx = rng.range(-1.0, 1.0);
        let dy = rng.range(-1.0, 1.0);
        vec![dx, dy, 0.0, 0.0]
    }

    fn monitor(&self, _s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        Box::new(CatchPointMonitor::default())
    }

    /// The zero action: move towards +x (heading 0), never catch.
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) {
        action.fill(0.0);
    }

    /// Three policy iterations with one rook pass per bond update already give 100 %
    /// success with mu = 1: 1000 episodes for each of the training seeds 0-7 (seeds 3-7 at
    /// evaluation seeds 0 and 7 both), in 0.5-0.6 s (session 18). V is not converged then
    /// (relative change 0.44) but the greedy policy is: the generic 25 iterations took
    /// 53 s for the same result, 5 iterations with 3 rook passes 2.0 s. Two iterations
    /// fall short (99.9 % of 1000; 98.1 % for seed 2 with one rook pass).
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        vec![
            ("max_iterations", "3"),
            ("value_rook_passes", "1"),
            ("advantage_rook_passes", "1"),
        ]
    }
}

/// The Catch-Point evaluation: the episode ends at the first successful catch (success)
/// or after 10 failed catches; `mu = 1 / attempts` (the successful one included).
#[derive(Clone, Debug, Default)]
pub struct CatchPointMonitor {
    attempts: usize,
    failed: usize,
    steps: usize,
    success: bool,
}

impl EpisodeMonitor for CatchPointMonitor {
    fn observe(&mut self, state: &[f64], action: &[f64], _next: &[f64]) -> bool {
        self.steps += 1;
        if self.success || self.failed >= MAX_FAILED_CATCHES {
            return true;
        }
        if action[1] >= 0.5 {
            self.attempts += 1;
            if catch_succeeds(state[0], state[1]) {
                self.success = true;
            } else {
                self.failed += 1;
            }
        }
        self.success || self.failed >= MAX_FAILED_CATCHES
    }

    fn outcome(&self) -> EpisodeOutcome {
        let mut extras = BTreeMap::new();
        extras.insert("catch_attempts".to_string(), self.attempts as f64);
        extras.insert("failed_catches".to_string(), self.failed as f64);
        EpisodeOutcome {
            success: self.success,
            mu: self.success.then(|| 1.0 / self.attempts as f64),
            steps: self.steps,
            extras,
        }
    }
}
