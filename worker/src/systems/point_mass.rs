//! Point mass with circular obstacles: `point-mass` (velocity control) and
//! `point-mass-acc` (acceleration control). SYSTEMS.md, "Point mass with obstacles".
//!
//! Both share the obstacle model and the evaluation monitor:
//! - penetration `pen(p) = sum_i min(0, |p - c_i| / (r_i + margin) - 1)`, in [-1, 0] per
//!   obstacle, 0 outside (the reward uses `|pen(p)|`);
//! - **(defined here)** "inside an obstacle" means inside its disc *with the margin*
//!   (`|p - c_i| < r_i + margin`, i.e. `pen(p) < 0`): the same region the initial states
//!   avoid ("outside the obstacles, margin included") and the reward penalises;
//! - evaluation: p0 uniform in [-1, 1]^2 outside every obstacle (rejection sampling),
//!   v0 = 0, horizon 10 s; the episode ends when `|p| <= 0.05` (checked on each next
//!   state); success = the goal was reached and no visited state was inside an obstacle.
//!   Extras, per episode (`ttpi eval` reports their means over the episodes):
//!   `collision_episodes` (1 if any visited state was inside an obstacle: its mean is
//!   the fraction of episodes that collided), `collision_steps` (the number of visited
//!   states inside an obstacle: its mean is steps per episode, not a fraction of
//!   episodes) and `reached` (1 if the goal was reached). **(defined here)** mu = (|p0| / path length)^2 capped
//!   at 1, as for Hard-Move (the spec names no metric for this system).
//!
//! Rewards are evaluated at the current state and action, `R = r * dt`, no
//! normalisation (the spec asks for none here).
//!
//! **(defined here)** Gusts for stochastic TTPI (`point-mass` only, `gust_prob` = p > 0):
//! in each step and on each axis independently, a gust adds `-gust_speed` or
//! `+gust_speed` to the commanded velocity, each with probability p / 2. Noise variable
//! `w_x` (`w_y`) in {-1, 0, 1} sits right after `vx` (`vy`) in the TT order. The reward is
//! charged on the command; `step` is the nominal model (no gust).

use std::collections::BTreeMap;

use tt::rng::Rng;
use tt::Grid;

use super::nodes_param;
use crate::system::{EpisodeMonitor, EpisodeOutcome, ParamSpec, Params, System, SystemError};

/// Time step (s), both variants.
pub const DT: f64 = 0.01;
/// Discount per step, both variants.
pub const GAMMA: f64 = 0.99;
/// Evaluation horizon: 10 s.
pub const HORIZON: usize = 1000;
/// Success radius around the origin.
pub const GOAL_RADIUS: f64 = 0.05;
/// Position box half-width: p in [-1, 1]^2.
pub const POS_MAX: f64 = 1.0;
/// Velocity bound (action of `point-mass`, state of `point-mass-acc`).
pub const VEL_MAX: f64 = 0.25;
/// Acceleration bound (action of `point-mass-acc`).
pub const ACC_MAX: f64 = 0.25;

/// Circular obstacles `(cx, cy, r)` with a common safety margin.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacles {
    discs: Vec<[f64; 3]>,
    margin: f64,
}

impl Obstacles {
    /// Parses a flat `cx, cy, r, ...` list; checks the length, `r > 0`, `margin >= 0`,
    /// that the goal (origin) is not inside an obstacle and that some of the box is free
    /// (so rejection sampling of initial states terminates). Cost: O(k) plus a
    /// 201 x 201 probe of the box.
    pub fn new(flat: &[f64], margin: f64) -> Result<Self, SystemError> {
        if !flat.chunks_exact(3).remainder().is_empty() {
            return Err(SystemError(format!(
                "parameter 'obstacles' needs cx,cy,r triples, got {} numbers",
                flat.len()
            )));
        }
        if !(margin >= 0.0 && margin.is_finite()) {
            return Err(SystemError(format!("parameter 'margin' = {margin} must be >= 0")));
        }
        let discs: Vec<[f64; 3]> = flat.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        for (i, d) in discs.iter().enumerate() {
            if d[2] <= 0.0 {
                return Err(SystemError(format!(
                    "parameter 'obstacles': obstacle {i} has radius {} (must be > 0)",
                    d[2]
                )));
            }
        }
        let obs = Obstacles { discs, margin };
        if let Some(i) = obs.containing(0.0, 0.0) {
            return Err(SystemError(format!(
                "parameter 'obstacles': the goal (origin) lies inside obstacle {i}"
            )));
        }
        let m = 200;
        let free = (0..=m).any(|i| {
            (0..=m).any(|j| {
                let x = -POS_MAX + 2.0 * POS_MAX * i as f64 / m as f64;
                let y = -POS_MAX + 2.0 * POS_MAX * j as f64 / m as f64;
                obs.containing(x, y).is_none()
            })
        });
        if !free {
            return Err(SystemError(
                "parameter 'obstacles': the obstacles cover the whole position box".into(),
            ));
        }
        Ok(obs)
    }

    /// Penetration `pen(x, y) = sum_i min(0, |p - c_i| / (r_i + margin) - 1)` (<= 0).
    /// Cost: O(k) for k obstacles.
    pub fn pen(&self, x: f64, y: f64) -> f64 {
        let mut s = 0.0;
        for d in &self.discs {
            let dist = ((x - d[0]).powi(2) + (y - d[1]).powi(2)).sqrt();
            s += (dist / (d[2] + self.margin) - 1.0).min(0.0);
        }
        s
    }

    /// Index of the first obstacle whose disc (margin included) strictly contains the
    /// point, if any. Cost: O(k).
    pub fn containing(&self, x: f64, y: f64) -> Option<usize> {
        self.discs.iter().position(|d| {
            let rr = d[2] + self.margin;
            (x - d[0]).powi(2) + (y - d[1]).powi(2) < rr * rr
        })
    }

    /// A position uniform in the box outside every obstacle (rejection sampling; `new`
    /// guaranteed some free area). Expected cost: O(k / free fraction).
    pub fn sample_free(&self, rng: &mut Rng) -> (f64, f64) {
        loop {
            let x = rng.range(-POS_MAX, POS_MAX);
            let y = rng.range(-POS_MAX, POS_MAX);
            if self.containing(x, y).is_none() {
                return (x, y);
            }
        }
    }
}

fn obstacle_specs() -> Vec<ParamSpec> {
    vec![
        ParamSpec::list(
            "obstacles",
            vec![0.0, -0.4, 0.2],
            "obstacles as a flat list cx,cy,r,... (empty: none)",
        ),
        ParamSpec::float(
            "margin",
            0.01,
            "safety margin added to every obstacle radius (>= 0)",
        ),
    ]
}

fn grid(lo: f64, hi: f64, n: usize) -> Grid {
    // Bounds are constants with lo < hi and n >= 2 was checked: this cannot fail.
    Grid::uniform(lo, hi, n).expect("valid constant grid")
}

/// The `--set` keys of `point-mass` (velocity control).
pub fn specs_vel() -> Vec<ParamSpec> {
    let mut v = vec![
        ParamSpec::int("state_nodes", 50, "nodes for x and y"),
        ParamSpec::int("action_nodes", 50, "nodes for vx and vy"),
        ParamSpec::float(
            "gust_prob",
            0.0,
            "probability of a gust per step and axis, in [0, 1); 0: deterministic",
        ),
        ParamSpec::float("gust_speed", 0.2, "speed a gust adds along its axis (> 0)"),
    ];
    v.extend(obstacle_specs());
    v
}

/// Builds `point-mass` (velocity control) from resolved parameters. Cost: O(k) + probe.
pub fn build_vel(p: &Params) -> Result<Box<dyn System>, SystemError> {
    let gust_prob = p.float("gust_prob");
    if !(0.0..1.0).contains(&gust_prob) {
        return Err(SystemError(format!(
            "parameter 'gust_prob' = {gust_prob} is out of range [0, 1)"
        )));
    }
    Ok(Box::new(PointMassVel {
        n_state: nodes_param(p, "state_nodes")?,
        n_action: nodes_param(p, "action_nodes")?,
        obstacles: Obstacles::new(&p.list("obstacles"), p.float("margin"))?,
        gust_prob,
        gust_speed: super::positive_param(p, "gust_speed", 10.0)?,
    }))
}

/// The `--set` keys of `point-mass-acc` (acceleration control).
pub fn specs_acc() -> Vec<ParamSpec> {
    let mut v = vec![
        ParamSpec::int("pos_nodes", 100, "nodes for x and y"),
        ParamSpec::int("vel_nodes", 100, "nodes for vx and vy"),
        ParamSpec::int("acc_nodes", 100, "nodes for ax and ay"),
    ];
    v.extend(obstacle_specs());
    v
}

/// Builds `point-mass-acc` from resolved parameters. Cost: O(k) + probe.
pub fn build_acc(p: &Params) -> Result<Box<dyn System>, SystemError> {
    Ok(Box::new(PointMassAcc {
        n_pos: nodes_param(p, "pos_nodes")?,
        n_vel: nodes_param(p, "vel_nodes")?,
        n_acc: nodes_param(p, "acc_nodes")?,
        obstacles: Obstacles::new(&p.list("obstacles"), p.float("margin"))?,
    }))
}

/// `point-mass`: state (x, y), action (vx, vy); `p' = p + dt v`;
/// `r = -1e2 |p|/0.1 - 1e2 |pen(p)|/0.1 - 5e2 |v|`.
#[derive(Clone, Debug)]
pub struct PointMassVel {
    n_state: usize,
    n_action: usize,
    obstacles: Obstacles,
    gust_prob: f64,
    gust_speed: f64,
}

impl PointMassVel {
    /// The batch step, nominal (`noise` None) or with gusts (`N x 2`, values in
    /// {-1, 0, 1}). O(N k) for k obstacles; allocates nothing.
    fn step_impl(
        &self,
        states: &[f64],
        actions: &[f64],
        noise: Option<&[f64]>,
        next: &mut [f64],
        reward: &mut [f64],
    ) {
        debug_assert_eq!(states.len(), reward.len() * self.state_dim());
        debug_assert_eq!(actions.len(), reward.len() * self.action_dim());
        debug_assert_eq!(next.len(), states.len());
        for (i, r) in reward.iter_mut().enumerate() {
            let (x, y) = (states[2 * i], states[2 * i + 1]);
            let (vx, vy) = (actions[2 * i], actions[2 * i + 1]);
            let (gx, gy) = noise.map_or((0.0, 0.0), |w| {
                (self.gust_speed * w[2 * i], self.gust_speed * w[2 * i + 1])
            });
            next[2 * i] = x + DT * (vx + gx);
            next[2 * i + 1] = y + DT * (vy + gy);
            let pen = self.obstacles.pen(x, y);
            // sqrt of squares, not hypot: values are O(1), and hypot is several times slower.
            let rr = -1e2 * (x * x + y * y).sqrt() / 0.1
                - 1e2 * pen.abs() / 0.1
                - 5e2 * (vx * vx + vy * vy).sqrt();
            *r = rr * DT;
        }
    }
}

impl System for PointMassVel {
    fn name(&self) -> &str {
        "point-mass"
    }
    fn state_grids(&self) -> Vec<Grid> {
        vec![grid(-POS_MAX, POS_MAX, self.n_state); 2]
    }
    fn action_grids(&self) -> Vec<Grid> {
        vec![grid(-VEL_MAX, VEL_MAX, self.n_action); 2]
    }
    fn variable_names(&self) -> Vec<String> {
        ["x", "y", "vx", "vy"].map(String::from).to_vec()
    }
    fn gamma(&self) -> f64 {
        GAMMA
    }
    fn dt(&self) -> f64 {
        DT
    }
    /// O(N k) for N rows and k obstacles; allocates nothing.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        self.step_impl(states, actions, None, next, reward)
    }
    /// One gust variable per axis when `gust_prob > 0`; none otherwise.
    fn noise_grids(&self) -> Vec<Grid> {
        if self.gust_prob == 0.0 {
            return Vec::new();
        }
        vec![Grid::discrete(vec![-1.0, 0.0, 1.0]).expect("distinct values"); 2]
    }
    fn noise_probabilities(&self) -> Vec<Vec<f64>> {
        let p = self.gust_prob;
        vec![vec![p / 2.0, 1.0 - p, p / 2.0]; self.noise_grids().len()]
    }
    /// `w_x` after `vx`, `w_y` after `vy`.
    fn noise_slots(&self) -> Vec<usize> {
        (0..self.noise_grids().len()).map(|i| i + 1).collect()
    }
    fn step_noisy(
        &self,
        states: &[f64],
        actions: &[f64],
        noise: &[f64],
        next: &mut [f64],
        reward: &mut [f64],
    ) {
        let noise = (self.noise_dim() > 0).then_some(noise);
        self.step_impl(states, actions, noise, next, reward)
    }
    fn horizon(&self) -> usize {
        HORIZON
    }
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        let (x, y) = self.obstacles.sample_free(rng);
        vec![x, y]
    }
    fn monitor(&self, s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        Box::new(ReachMonitor::new(s0, self.obstacles.clone()))
    }
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) {
        action.fill(0.0);
    }
    /// Measured (release, 2 cores): with the generic 2 value updates per iteration V saw
    /// only ~50 steps ahead after 25 iterations, its slope stayed below the speed cost
    /// (5e2 |v| against 1e3 |p|) and the policy crept at the smallest speed (0 % success).
    /// 40 updates x 10 iterations: 100 % success, no collision, V rank 4, A rank 16, < 1 s.
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        vec![
            ("value_tol", "1e-3"),
            ("round_tol", "1e-3"),
            ("advantage_tol", "1e-3"),
            ("value_updates", "40"),
            ("max_iterations", "10"),
        ]
    }
}

/// `point-mass-acc`: state (x, y, vx, vy), action (ax, ay); `v' = v + dt a`,
/// `p' = p + dt v` (old v); `r = -1e3 |(p, v)|/0.1 - 1e3 |pen(p)|/0.1 - |a|`.
#[derive(Clone, Debug)]
pub struct PointMassAcc {
    n_pos: usize,
    n_vel: usize,
    n_acc: usize,
    obstacles: Obstacles,
}

impl System for PointMassAcc {
    fn name(&self) -> &str {
        "point-mass-acc"
    }
    fn state_grids(&self) -> Vec<Grid> {
        let p = grid(-POS_MAX, POS_MAX, self.n_pos);
        let v = grid(-VEL_MAX, VEL_MAX, self.n_vel);
        vec![p.clone(), p, v.clone(), v]
    }
    fn action_grids(&self) -> Vec<Grid> {
        vec![grid(-ACC_MAX, ACC_MAX, self.n_acc); 2]
    }
    fn variable_names(&self) -> Vec<String> {
        ["x", "y", "vx", "vy", "ax", "ay"].map(String::from).to_vec()
    }
    fn gamma(&self) -> f64 {
        GAMMA
    }
    fn dt(&self) -> f64 {
        DT
    }
    /// O(N k) for N rows and k obstacles; allocates nothing.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        debug_assert_eq!(states.len(), reward.len() * self.state_dim());
        debug_assert_eq!(actions.len(), reward.len() * self.action_dim());
        debug_assert_eq!(next.len(), states.len());
        for (i, r) in reward.iter_mut().enumerate() {
            let s = &states[4 * i..4 * i + 4];
            let (ax, ay) = (actions[2 * i], actions[2 * i + 1]);
            let o = &mut next[4 * i..4 * i + 4];
            o[0] = s[0] + DT * s[2];
            o[1] = s[1] + DT * s[3];
            o[2] = s[2] + DT * ax;
            o[3] = s[3] + DT * ay;
            let norm_pv = (s[0] * s[0] + s[1] * s[1] + s[2] * s[2] + s[3] * s[3]).sqrt();
            let pen = self.obstacles.pen(s[0], s[1]);
            let rr = -1e3 * norm_pv / 0.1 - 1e3 * pen.abs() / 0.1 - (ax * ax + ay * ay).sqrt();
            *r = rr * DT;
        }
    }
    fn horizon(&self) -> usize {
        HORIZON
    }
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        let (x, y) = self.obstacles.sample_free(rng);
        vec![x, y, 0.0, 0.0]
    }
    fn monitor(&self, s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        Box::new(ReachMonitor::new(s0, self.obstacles.clone()))
    }
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) {
        action.fill(0.0);
    }
    /// Measured (release, 2 cores, `ttpi bench --runs 3`): 100 % success, no collision,
    /// 54.5 s median for 8 iterations (V rank 16, A rank 30; target 60 s): value 10.2 s,
    /// advantage 8.3 s, the TTGO policy queries 35.8 s (1.2e6 per iteration, about 4 us
    /// each, most of it the 1 x 30 by 30 x 3000 product of the first action core; it was
    /// 47 s, 66 s in all, before the refinement reused the beam's first product). The
    /// failures of coarser settings stop 0.05-0.07 from the origin, just outside the 0.05 goal, when V is not accurate
    /// enough there: V's TT error is relative to max |V| (far corners) and largest at the
    /// cone tip of the reward |(p, v)|, i.e. at the goal; tolerances 1e-3 (V rank 8) gave
    /// 52 % in 24 s, and exact one-step lookahead over all 10^4 grid actions with that V
    /// only 40 %, so V, not A's argmax, was the limit (a 1-D value iteration on the same
    /// 100 x 100 (p, v) grid reaches the goal from every start: the grid is fine). 3e-4
    /// with 10 full value crosses per iteration reached 98 % but took 360 s, 4.4e6 TTGO
    /// queries per iteration (every state the crosses visit). Now each iteration has two
    /// crosses, each followed by up to 30 skeleton updates (backups on its fixed pivots,
    /// kept while a hold-out check at 6e-4 passes; 13-23 pass in the first two iterations,
    /// 1-3 later), which reuse the cached actions; max_rank 30 (the crosses hit 40 while
    /// rounding keeps 14-16). Other settings measured: 6 iterations 59 %; 40 rank 95 %
    /// (93 s, before this session's policy-cache speed-up);
    /// 3 crosses + 10 skeletons 95 % (161 s); 1 cross + 40 skeletons 24 %. Session 18
    /// (`ttpi train point-mass-acc`, 100 episodes, one run each; the default took 40.3 s,
    /// 100 %): one rook pass in the value crosses 77 % (27.1 s), one cross per iteration
    /// 27 % (10.7 s), `skeleton_tol` 1.2e-3 2 % (58.9 s: more skeletons kept, a worse V,
    /// longer crosses), 7 iterations 90 % (31.2 s). Session 19, the TTGO of the policy
    /// queried inside training (same protocol; the default took 32.3 s, 100 %, mu 0.996):
    /// `train_beam` 5 80 % (28.6 s), 3 86 % (27.0 s), 1 40 % (28.4 s), `train_ttgo_refine`
    /// 1 96 % (30.9 s), beam 3 with 1 refinement 65 % (28.2 s): the beam's width barely
    /// moves the time (the state prefix, V in the kernel and the first action core's
    /// product do not depend on it). So issue 16's < 20 s stays missed: every cheaper
    /// recipe measured loses success.
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        vec![
            ("value_tol", "3e-4"),
            ("round_tol", "3e-4"),
            ("advantage_tol", "1e-3"),
            ("value_updates", "2"),
            ("skeleton_updates", "30"),
            ("skeleton_tol", "6e-4"),
            ("max_iterations", "8"),
            ("max_rank", "30"),
        ]
    }
}

/// Reach-the-goal monitor for both variants (the position is the first two state
/// entries). Ends at the first next state with `|p| <= 0.05`; counts visited states
/// inside an obstacle. Cost: O(k) per step.
pub struct ReachMonitor {
    obstacles: Obstacles,
    r0: f64,
    path: f64,
    steps: usize,
    collisions: usize,
    reached: bool,
}

impl ReachMonitor {
    /// A monitor for an episode starting at `s0` (collisions of `s0` itself count too).
    pub fn new(s0: &[f64], obstacles: Obstacles) -> Self {
        let collisions = usize::from(obstacles.containing(s0[0], s0[1]).is_some());
        ReachMonitor {
            obstacles,
            r0: s0[0].hypot(s0[1]),
            path: 0.0,
            steps: 0,
            collisions,
            reached: false,
        }
    }
}

impl EpisodeMonitor for ReachMonitor {
    fn observe(&mut self, state: &[f64], _action: &[f64], next: &[f64]) -> bool {
        self.steps += 1;
        self.path += (next[0] - state[0]).hypot(next[1] - state[1]);
        if self.obstacles.containing(next[0], next[1]).is_some() {
            self.collisions += 1;
        }
        if next[0].hypot(next[1]) <= GOAL_RADIUS {
            self.reached = true;
        }
        self.reached
    }

    fn outcome(&self) -> EpisodeOutcome {
        let success = self.reached && self.collisions == 0;
        let mu = success.then(|| {
            if self.path > 0.0 {
                (self.r0 / self.path).powi(2).min(1.0)
            } else {
                1.0
            }
        });
        let mut extras = BTreeMap::new();
        extras.insert(
            "collision_episodes".to_string(),
            f64::from(u8::from(self.collisions > 0)),
        );
        extras.insert("collision_steps".to_string(), self.collisions as f64);
        extras.insert("reached".to_string(), f64::from(u8::from(self.reached)));
        EpisodeOutcome {
            success,
            mu,
            steps: self.steps,
            extras,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn penetration_by_hand() {
        let o = Obstacles::new(&[0.0, -0.4, 0.2], 0.01).unwrap();
        // At the centre: 0/0.21 - 1 = -1.
        assert!((o.pen(0.0, -0.4) + 1.0).abs() < 1e-15);
        // 0.105 from the centre: 0.105/0.21 - 1 = -0.5.
        assert!((o.pen(0.105, -0.4) + 0.5).abs() < 1e-12);
        assert_eq!(o.pen(0.5, 0.5), 0.0);
        assert_eq!(o.containing(0.0, -0.4), Some(0));
        assert_eq!(o.containing(0.0, -0.4 + 0.205), Some(0)); // in the margin ring
        assert_eq!(o.containing(0.0, -0.4 + 0.215), None);
    }

    #[test]
    fn obstacle_errors() {
        assert!(Obstacles::new(&[0.0, 0.5], 0.01)
            .unwrap_err()
            .0
            .contains("triples"));
        assert!(Obstacles::new(&[0.0, 0.5, -0.1], 0.01)
            .unwrap_err()
            .0
            .contains("radius"));
        assert!(Obstacles::new(&[0.0, 0.05, 0.1], 0.0)
            .unwrap_err()
            .0
            .contains("goal"));
        assert!(Obstacles::new(&[0.5, 0.5, 3.0], 0.0).is_err());
        assert!(Obstacles::new(&[], 0.0).is_ok());
    }

    #[test]
    fn sampled_starts_avoid_obstacles() {
        let o = Obstacles::new(&[0.0, -0.4, 0.2, 0.5, 0.5, 0.3], 0.01).unwrap();
        let mut rng = Rng::new(3);
        for _ in 0..2000 {
            let (x, y) = o.sample_free(&mut rng);
            assert!(o.containing(x, y).is_none());
            assert!((-1.0..1.0).contains(&x) && (-1.0..1.0).contains(&y));
        }
    }
}
