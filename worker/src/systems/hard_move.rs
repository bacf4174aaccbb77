//! Hard-Move(n): a point agent in the plane reaches the origin with n switched actuators.
//!
//! SYSTEMS.md, "Hard-Move(n)". Actuator i points at `theta_i = 2 pi i / n` and has an
//! acceleration `acc_i` in [-0.25, 0.25] and a switch `sw_i` in {0, 1}; the action
//! variables are interleaved `acc_0, sw_0, acc_1, sw_1, ...` so each pair stays adjacent
//! in the TT (a bad order multiplies ranks).
//!
//! Conventions fixed here:
//! - The velocity grid is [-0.25, 0.25] (the fix of SYSTEMS.md; the authors' [0, 0.25]
//!   read every negative velocity as 0).
//! - The reward is evaluated at the current state and action:
//!   `r = -1e3 (|p|/0.01)^2 - 1e4 sum_i |acc_i| sw_i`, then normalised by its largest
//!   magnitude over the grid and multiplied by dt: `R = (r / r_max) * dt`.
//! - `r_max` is computed analytically: both terms are non-positive and depend on disjoint
//!   variables, so |r| is largest where each term is, i.e. at a position corner
//!   (|p|^2 = 2 pos_max^2, a grid node since both ends are nodes) with every actuator on at
//!   |acc| = acc_max (also a node): `r_max = 1e3 * 2 pos_max^2 / 0.01^2 + 1e4 * n * acc_max`.
//!   This is the exact maximum over the grid nodes, independent of the node counts.
//! - **(defined here)** Actuator noise for stochastic TTPI (`fail_prob` = p > 0): each
//!   actuator independently fails for one step with probability p, i.e. gives no force
//!   whatever it was commanded. Noise variable `w_i` in {0 (works), 1 (fails)} sits right
//!   after `sw_i` in the TT order. The effort cost is charged on the command (the reward
//!   does not depend on the noise). `step` is the nominal model (nothing fails).

use std::collections::BTreeMap;
use std::f64::consts::PI;

use tt::rng::Rng;
use tt::Grid;

use super::nodes_param;
use crate::system::{EpisodeMonitor, EpisodeOutcome, ParamSpec, Params, System, SystemError};

/// Time step (s).
pub const DT: f64 = 0.01;
/// Velocity retention per step (`v' = 0.99 v + ...`).
pub const DAMPING: f64 = 0.99;
/// Position box half-width: x, y in [-1, 1].
pub const POS_MAX: f64 = 1.0;
/// Velocity box half-width: vx, vy in [-0.25, 0.25].
pub const VEL_MAX: f64 = 0.25;
/// Acceleration bound: acc_i in [-0.25, 0.25].
pub const ACC_MAX: f64 = 0.25;
/// Success radius of the evaluation protocol.
pub const GOAL_RADIUS: f64 = 0.02;
/// Discount per step.
pub const GAMMA: f64 = 0.99;
/// Evaluation horizon: 10 s.
pub const HORIZON: usize = 1000;
const W_POS: f64 = 1e3;
const POS_SCALE: f64 = 0.01;
const W_ACC: f64 = 1e4;

/// The `--set` keys of hard-move.
pub fn specs() -> Vec<ParamSpec> {
    let int = ParamSpec::int;
    vec![
        int(
            "actuators",
            8,
            "number of actuators n, 3..=32 (n = 2 cannot steer y)",
        ),
        int(
            "state_nodes",
            50,
            "nodes per state variable (100 for the paper comparison)",
        ),
        int(
            "pos_nodes",
            0,
            "nodes for x and y (0: state_nodes rounded up to odd, so a node sits on the goal)",
        ),
        int("vel_nodes", 0, "nodes for vx and vy (0: use state_nodes)"),
        int("acc_nodes", 100, "nodes per actuator acceleration"),
        ParamSpec::float(
            "fail_prob",
            0.0,
            "probability that an actuator fails (no force) in a step, in [0, 1); 0: deterministic",
        ),
    ]
}

/// Builds hard-move from resolved parameters; rejects n outside 3..=32 (n = 2 with its
/// own reason) and node counts below 2. Cost: O(n).
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    Ok(Box::new(HardMove::from_params(p)?))
}

/// Checks the actuator count: 3..=32, with its own reason for the degenerate n = 2.
fn check_actuators(n: i64) -> Result<usize, SystemError> {
    if n == 2 {
        return Err(SystemError(
            "parameter 'actuators' = 2 is degenerate (actuators at 0 and pi cannot steer y); use 3..=32"
                .into(),
        ));
    }
    crate::system::check_int_range("actuators", n, 3, 32)?;
    Ok(n as usize)
}

/// The Hard-Move(n) system. Holds the actuator directions so `step` allocates nothing.
#[derive(Clone, Debug)]
pub struct HardMove {
    n: usize,
    pos_nodes: usize,
    vel_nodes: usize,
    acc_nodes: usize,
    /// (cos theta_i, sin theta_i).
    dirs: Vec<(f64, f64)>,
    r_max: f64,
    fail_prob: f64,
}

impl HardMove {
    /// Hard-Move with `n` actuators and the given node counts. Cost: O(n).
    pub fn new(n: usize, pos_nodes: usize, vel_nodes: usize, acc_nodes: usize) -> Result<Self, SystemError> {
        check_actuators(n as i64)?;
        for (key, v) in [
            ("pos_nodes", pos_nodes),
            ("vel_nodes", vel_nodes),
            ("acc_nodes", acc_nodes),
        ] {
            crate::system::check_int_range(key, v as i64, 2, 100_000)?;
        }
        let dirs = (0..n)
            .map(|i| {
                let th = 2.0 * PI * i as f64 / n as f64;
                (th.cos(), th.sin())
            })
            .collect();
        let r_max = W_POS * 2.0 * POS_MAX * POS_MAX / (POS_SCALE * POS_SCALE) + W_ACC * n as f64 * ACC_MAX;
        Ok(HardMove {
            n,
            pos_nodes,
            vel_nodes,
            acc_nodes,
            dirs,
            r_max,
            fail_prob: 0.0,
        })
    }

    /// The same system with actuator failure probability `p` in [0, 1). O(1).
    pub fn with_fail_prob(mut self, p: f64) -> Result<Self, SystemError> {
        if !(0.0..1.0).contains(&p) {
            return Err(SystemError(format!(
                "parameter 'fail_prob' = {p} is out of range [0, 1)"
            )));
        }
        self.fail_prob = p;
        Ok(self)
    }

    /// From resolved [`specs`] parameters. Cost: O(n).
    pub fn from_params(p: &Params) -> Result<Self, SystemError> {
        let state = nodes_param(p, "state_nodes")?;
        let or_state = |key: &str| -> Result<usize, SystemError> {
            if p.int(key) == 0 {
                Ok(state)
            } else {
                nodes_param(p, key)
            }
        };
        let n = check_actuators(p.int("actuators"))?;
        // Positions default to an odd count (51 for the 50 of state_nodes): an odd count
        // puts a node on the goal. With 50 the nearest nodes are 0.029 from it and linear
        // interpolation is flat across the goal's cell, so V showed no way in: at n = 12,
        // 33 % of the episodes parked at |p| = 0.028, outside the 0.02 target (67 %
        // success; 100 % with 51).
        let pos_nodes = match p.int("pos_nodes") {
            0 => state | 1,
            _ => nodes_param(p, "pos_nodes")?,
        };
        HardMove::new(n, pos_nodes, or_state("vel_nodes")?, nodes_param(p, "acc_nodes")?)?
            .with_fail_prob(p.float("fail_prob"))
    }

    /// Number of actuators.
    pub fn actuators(&self) -> usize {
        self.n
    }

    /// The normalisation constant `max |r|` over the grid (see the module doc). O(1).
    pub fn reward_scale(&self) -> f64 {
        self.r_max
    }

    /// The batch step, nominal (`noise` None) or with failure switches (`N x n`). O(N n).
    fn step_impl(
        &self,
        states: &[f64],
        actions: &[f64],
        noise: Option<&[f64]>,
        next: &mut [f64],
        reward: &mut [f64],
    ) {
        let na = 2 * self.n;
        let count = reward.len();
        assert!(
            states.len() == 4 * count && next.len() == 4 * count && actions.len() == na * count,
            "hard-move step: buffer sizes do not match a batch of {count}"
        );
        if let Some(w) = noise {
            assert_eq!(w.len(), self.n * count, "hard-move step: noise buffer size");
        }
        let inv = DT / self.r_max;
        for k in 0..count {
            let s = &states[4 * k..4 * k + 4];
            let a = &actions[na * k..na * k + na];
            let (mut fx, mut fy, mut effort) = (0.0, 0.0, 0.0);
            for (i, &(c, sn)) in self.dirs.iter().enumerate() {
                let (acc, sw) = (a[2 * i], a[2 * i + 1]);
                // A failed actuator (w_i = 1) gives no force; its command is still paid.
                let works = noise.map_or(1.0, |w| 1.0 - w[self.n * k + i]);
                fx += acc * sw * works * c;
                fy += acc * sw * works * sn;
                effort += acc.abs() * sw;
            }
            let vx = DAMPING * s[2] + DT * fx;
            let vy = DAMPING * s[3] + DT * fy;
            let o = &mut next[4 * k..4 * k + 4];
            o[0] = s[0] + DT * vx;
            o[1] = s[1] + DT * vy;
            o[2] = vx;
            o[3] = vy;
            let p2 = s[0] * s[0] + s[1] * s[1];
            reward[k] = (-W_POS * p2 / (POS_SCALE * POS_SCALE) - W_ACC * effort) * inv;
        }
    }

    /// The raw (unnormalised, per-second) reward `r(s, a)` of one state. O(n).
    pub fn raw_reward(&self, s: &[f64], a: &[f64]) -> f64 {
        let p2 = s[0] * s[0] + s[1] * s[1];
        let mut effort = 0.0;
        for i in 0..self.n {
            effort += a[2 * i].abs() * a[2 * i + 1];
        }
        -W_POS * p2 / (POS_SCALE * POS_SCALE) - W_ACC * effort
    }
}

impl System for HardMove {
    fn name(&self) -> &str {
        "hard-move"
    }

    fn state_grids(&self) -> Vec<Grid> {
        // Node counts were checked in `new`, so construction cannot fail.
        let p = Grid::uniform(-POS_MAX, POS_MAX, self.pos_nodes).expect("checked grid");
        let v = Grid::uniform(-VEL_MAX, VEL_MAX, self.vel_nodes).expect("checked grid");
        vec![p.clone(), p, v.clone(), v]
    }

    fn action_grids(&self) -> Vec<Grid> {
        let acc = Grid::uniform(-ACC_MAX, ACC_MAX, self.acc_nodes).expect("checked grid");
        let sw = Grid::discrete(vec![0.0, 1.0]).expect("distinct values");
        (0..self.n).flat_map(|_| [acc.clone(), sw.clone()]).collect()
    }

    fn variable_names(&self) -> Vec<String> {
        let mut names: Vec<String> = ["x", "y", "vx", "vy"].iter().map(|s| s.to_string()).collect();
        for i in 0..self.n {
            names.push(format!("acc_{i}"));
            names.push(format!("sw_{i}"));
        }
        names
    }

    fn gamma(&self) -> f64 {
        GAMMA
    }

    fn dt(&self) -> f64 {
        DT
    }

    /// Semi-implicit Euler for the batch, O(N n), no allocation.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        self.step_impl(states, actions, None, next, reward)
    }

    /// One failure switch per actuator when `fail_prob > 0`; none otherwise.
    fn noise_grids(&self) -> Vec<Grid> {
        if self.fail_prob == 0.0 {
            return Vec::new();
        }
        vec![Grid::discrete(vec![0.0, 1.0]).expect("distinct values"); self.n]
    }

    fn noise_probabilities(&self) -> Vec<Vec<f64>> {
        vec![vec![1.0 - self.fail_prob, self.fail_prob]; self.noise_grids().len()]
    }

    /// `w_i` right after `sw_i`.
    fn noise_slots(&self) -> Vec<usize> {
        (0..self.noise_grids().len()).map(|i| 2 * i + 2).collect()
    }

    fn step_noisy(
        &self,
        states: &[f64],
        actions: &[f64],
        noise: &[f64],
        next: &mut [f64],
        reward: &mut [f64],
    ) {
        if self.noise_dim() == 0 {
            return self.step_impl(states, actions, None, next, reward);
        }
        self.step_impl(states, actions, Some(noise), next, reward)
    }

    fn horizon(&self) -> usize {
        HORIZON
    }

    /// p0 uniform in [-1, 1]^2, v0 = 0.
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        let x = rng.range(-POS_MAX, POS_MAX);
        let y = rng.range(-POS_MAX, POS_MAX);
        vec![x, y, 0.0, 0.0]
    }

    fn monitor(&self, s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        Box::new(HardMoveMonitor::new(s0))
    }

    /// All switches off and zero accelerations: the agent coasts (and stays, from v0 = 0).
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) {
        action.fill(0.0);
    }

    /// The velocity's effect on V starts at O(dt) of its range: at the generic 1e-2 the
    /// value cross and the rounding cut it off, V became a function of position only, and
    /// the policy switched every actuator off (1 % success, n = 4). 1e-3 keeps it; 1e-4
    /// also worked for n = 4 but let the value ranks grow to ~80 within one policy
    /// evaluation at n = 8, and the policy queries of those crosses took minutes.
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        let mut d = vec![
            ("value_tol", "1e-3"),
            ("round_tol", "1e-3"),
            ("advantage_tol", "1e-3"),
            ("value_updates", "3"),
            // The advantage's rank across the actuator chain reached 85 at n = 8, and TTGO
            // (O(K sum n r^2) per state) then took 90 s an iteration; capped at 40 the same
            // training took 25 s with the same success and mu.
            ("max_rank", "40"),
            ("max_iterations", "15"),
            // V knows nothing past |v| = 0.25 (it reads the edge there), so the greedy
            // policy kept accelerating to |v| ~ 0.9 and braked too late: mu 0.745 at n = 8;
            // keeping the next state in the box, the same policy reached mu 0.933.
            ("box_guard", "true"),
            // TTGO over 2n action variables of 100 nodes at rank 40 costs ~1 ms a state
            // per beam item, and the policy queried inside training took most of the
            // training time; at n = 12, beam 4 without refinement made it 3x faster for
            // the same success (100 %) and mu (0.927). Acting kept beam 10 with 3
            // refinement passes until session 25 (at n = 16, 135 position nodes, mu 0.896
            // -> 0.912 then); it now has the held lookahead after TTGO (below).
            ("train_beam", "4"),
            ("train_ttgo_refine", "0"),
            // One rook pass per bond in the advantage cross (the library's default; TTPI's
            // is 3). Session 15, one training each, 100 episodes: n = 4 / 8 / 12 / 16
            // (135 position nodes) all 100 % with mu 0.799 / 0.936 / 0.950 / 0.945 against
            // 0.801 / 0.939 / 0.925 / 0.912 with 3, and hard-move(8) trains in about half the
            // time. From iteration 7 on, the advantage crosses of n >= 12 end on their
            // evaluation budget inside a half-sweep either way; n = 16 needed the cross to
            // drop a blown-up TT there (`tt::cross::MIXED_PIVOTS_BLOWUP`).
            ("advantage_rook_passes", "1"),
            // Acting: one pass of lookahead polish on the exact value, each trial action
            // held 10 steps (`Q = R_10 + gamma^10 V(f^10)`). One step moves the state by
            // dt^2 acc, and the actions' one-step values differ by less than V's error, so
            // a one-step polish follows V's error (n = 16: mu 0.945 -> 0.938); over 10
            // steps the exact rewards count 10x and the state moves ~50x further. Session
            // 25, the same trained policies, 100 episodes, TTGO alone -> with this polish:
            // n = 4 seeds 0 / 1: 100 % mu 0.799 / 0.809 -> 100 % 0.932 / 0.933; n = 8
            // seeds 0 / 1 / 2: 0.936 / 0.941 / 0.939 -> 0.999 / 1.000 / 0.999 (100 %);
            // n = 12 seed 0: 100 % 0.950 -> 100 % 1.000, seed 1: 61 % 0.930 -> 93 % 0.988;
            // n = 16 (135 position nodes): 100 % 0.945 -> 100 % 0.997. Holds tried on
            // n = 24 / 32 below.
            ("lookahead", "1"),
            ("lookahead_hold", "10"),
            // With the held polish after it, TTGO can be the fast one of session 23 (A
            // rounded to 1e-3, beam 4, one refinement pass over 5 nodes per continuous
            // action). Session 25, the same policies, 100 episodes, beam 10 with 3 full
            // passes on the unrounded A (rounded for n >= 24) -> these: n = 4 seeds 0 / 1
            // mu 0.932 / 0.933 -> 0.933 / 0.934; n = 8 seeds 0 / 1 / 2 0.999 / 1.000 /
            // 0.999 -> 0.999 / 0.999 / 0.998; n = 12 seed 0 1.000 -> 0.999, seed 1 93 %
            // 0.988 -> 98 % 0.981; n = 16 0.997 -> 0.999; n = 24 seeds 0 / 1 / 2 0.997 /
            // 0.999 / 63 % 0.984 -> 0.998 / 0.999 / 76 % 0.982; n = 32 0.979 -> 0.981 (100 %
            // unless named), in 2-4x less evaluation time.
            ("advantage_round", "1e-3"),
            ("beam", "4"),
            ("ttgo_refine", "1"),
            ("ttgo_refine_window", "2"),
        ];
        if self.n >= 24 {
            // n >= 24 (135 position nodes), measured in sessions 16-24, 100 episodes each.
            // - The 2 M default budget let iteration 7's value crosses run to rank 40; with
            //   6 M every advantage cross (ranks 40 over 52 variables) still ends on it.
            // - Before `train_lookahead` the value crosses blew up from iteration 7 or 8
            //   (2-4 M evaluations an iteration at n = 24 under `advantage_tol=3e-4`, 3 M
            //   at n = 32, every one a policy query): A's argmax jumps between neighbouring
            //   states, and V^pi of that policy is not low rank. n = 24 reached 76 % (mu
            //   0.657, seed 0), n = 32 trained to 1 of 10 episodes with value_max_rank=10.
            // - Session 24: each training action polished by one coordinate pass on the
            //   exact one-step value. V kept rank 3 through 15 iterations. n = 24, seeds
            //   0 / 1 / 2, acting with one lookahead pass: 100 % mu 0.922, 100 % 0.900,
            //   96 % 0.880 (rounded A alone: 100 % 0.908, 100 % 0.834, 83 % 0.758). Two
            //   passes: 100 % 0.890, 100 % 0.889, 100 % 0.925, training ~2x the policy
            //   phase. n = 32, seed 0, one pass: 100 %, mu 0.870.
            // - Acting on A rounded to 1e-3 costs ~6x less than unrounded (7.5 ms a step
            //   at n = 24); n = 16 was better unrounded with TTGO alone (1e-2: 62 %), so
            //   until session 25 only n >= 24 rounded.
            // - Session 25, the lookahead's 10-step hold (above): n = 24 seeds 0 / 1 / 2:
            //   100 % mu 0.997, 100 % 0.999, 63 % 0.984 (one-step lookahead: 100 % 0.922,
            //   100 % 0.900, 96 % 0.880; seed 2 now parks 0.02-0.03 from the goal, where V
            //   is off); n = 32 seed 0: 100 %, 0.979 (one step: 0.870). Holds 5 / 20 / 30
            //   on n = 24 seed 2: 86 % / 81 % / 66 %; on n = 32 seed 0: mu 0.964 / - /
            //   0.961.
            d.extend([("max_evals", "6000000"), ("train_lookahead", "1")]);
        }
        d
    }
}

/// The Hard-Move evaluation: success when `|p| <= 0.02` at any step (the episode stops
/// there); `mu = (|p0| / path length until success)^2`, capped at 1.
#[derive(Clone, Debug)]
pub struct HardMoveMonitor {
    p0: f64,
    path: f64,
    steps: usize,
    success: bool,
    min_dist: f64,
    final_dist: f64,
}

impl HardMoveMonitor {
    /// A monitor for an episode starting at `s0` (already a success if `|p0| <= 0.02`).
    pub fn new(s0: &[f64]) -> Self {
        let d = s0[0].hypot(s0[1]);
        HardMoveMonitor {
            p0: d,
            path: 0.0,
            steps: 0,
            success: d <= GOAL_RADIUS,
            min_dist: d,
            final_dist: d,
        }
    }
}

impl EpisodeMonitor for HardMoveMonitor {
    fn observe(&mut self, state: &[f64], _action: &[f64], next: &[f64]) -> bool {
        self.steps += 1;
        if self.success {
            return true;
        }
        self.path += (next[0] - state[0]).hypot(next[1] - state[1]);
        let d = next[0].hypot(next[1]);
        self.final_dist = d;
        self.min_dist = self.min_dist.min(d);
        self.success = d <= GOAL_RADIUS;
        self.success
    }

    fn outcome(&self) -> EpisodeOutcome {
        let mu = self.success.then(|| {
            if self.path <= 0.0 {
                1.0
            } else {
                ((self.p0 / self.path).powi(2)).min(1.0)
            }
        });
        let mut extras = BTreeMap::new();
        extras.insert("path_length".to_string(), self.path);
        extras.insert("min_distance".to_string(), self.min_dist);
        extras.insert("final_distance".to_string(), self.final_dist);
        EpisodeOutcome {
            success: self.success,
            mu,
            steps: self.steps,
            extras,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// n >= 24 trains with a 6 M budget and a polished training policy; smaller sizes keep
    /// the library's budget and TTGO's training actions. Every size acts with the fast
    /// TTGO on A rounded to 1e-3, then one lookahead pass holding 10 steps.
    #[test]
    fn large_sizes_get_their_budget_and_acting_rounding() {
        let get = |n: usize, k: &str| {
            HardMove::new(n, 11, 7, 5)
                .unwrap()
                .training_defaults()
                .into_iter()
                .find(|(key, _)| *key == k)
                .map(|(_, v)| v)
        };
        for n in [4, 16] {
            for k in ["max_evals", "train_lookahead"] {
                assert_eq!(get(n, k), None, "n = {n}: {k}");
            }
        }
        for n in [24, 32] {
            assert_eq!(get(n, "max_evals"), Some("6000000"), "n = {n}");
            assert_eq!(get(n, "train_lookahead"), Some("1"), "n = {n}");
        }
        for n in [4, 16, 24, 32] {
            assert_eq!(get(n, "lookahead"), Some("1"), "n = {n}");
            assert_eq!(get(n, "lookahead_hold"), Some("10"), "n = {n}");
            assert_eq!(get(n, "advantage_round"), Some("1e-3"), "n = {n}");
            assert_eq!(get(n, "beam"), Some("4"), "n = {n}");
            assert_eq!(get(n, "ttgo_refine"), Some("1"), "n = {n}");
            assert_eq!(get(n, "ttgo_refine_window"), Some("2"), "n = {n}");
        }
        assert_eq!(get(24, "advantage_rook_passes"), Some("1"));
    }

    #[test]
    fn grids_names_and_order() {
        let hm = HardMove::new(3, 11, 7, 5).unwrap();
        let names = hm.variable_names();
        assert_eq!(
            names,
            ["x", "y", "vx", "vy", "acc_0", "sw_0", "acc_1", "sw_1", "acc_2", "sw_2"]
        );
        let sg = hm.state_grids();
        assert_eq!(
            sg[0],
            Grid::Uniform {
                lo: -1.0,
                hi: 1.0,
                n: 11
            }
        );
        assert_eq!(
            sg[3],
            Grid::Uniform {
                lo: -0.25,
                hi: 0.25,
                n: 7
            }
        );
        let ag = hm.action_grids();
        assert_eq!(ag.len(), 6);
        assert_eq!(
            ag[0],
            Grid::Uniform {
                lo: -0.25,
                hi: 0.25,
                n: 5
            }
        );
        assert_eq!(
            ag[1],
            Grid::Discrete {
                values: vec![0.0, 1.0]
            }
        );
        assert_eq!(hm.state_dim(), 4);
        assert_eq!(hm.action_dim(), 6);
    }

    /// The analytic r_max equals the brute-force max of |r| over every grid node (n = 3,
    /// small grids, every combination of state and action nodes).
    #[test]
    fn reward_scale_is_the_grid_maximum() {
        let hm = HardMove::new(3, 5, 3, 4).unwrap();
        assert_eq!(hm.reward_scale(), 2e7 + 3.0 * 2500.0);
        let sg = hm.state_grids();
        let ag = hm.action_grids();
        let pos = sg[0].nodes();
        let acc = ag[0].nodes();
        let mut best: f64 = 0.0;
        for &x in &pos {
            for &y in &pos {
                let s = [x, y, 0.0, 0.0];
                for code in 0..(acc.len() * 2).pow(3) {
                    let mut a = [0.0; 6];
                    let mut c = code;
                    for i in 0..3 {
                        a[2 * i] = acc[c % acc.len()];
                        c /= acc.len();
                        a[2 * i + 1] = (c % 2) as f64;
                        c /= 2;
                    }
                    best = best.max(hm.raw_reward(&s, &a).abs());
                }
            }
        }
        assert!((best - hm.reward_scale()).abs() < 1e-6 * best, "{best}");
    }

    #[test]
    fn monitor_start_inside_goal_is_success_with_mu_one() {
        let mut m = HardMoveMonitor::new(&[0.01, 0.0, 0.0, 0.0]);
        assert!(m.observe(&[0.01, 0.0, 0.0, 0.0], &[], &[0.011, 0.0, 0.1, 0.0]));
        let o = m.outcome();
        assert!(o.success);
        assert_eq!(o.mu, Some(1.0));
    }
}
