//! Planar pushing with face switching - `pushing`. SYSTEMS.md, "Planar pushing with face
//! switching".
//!
//! A round pusher (radius 0.005) pushes a square slider (half-width r_s = 0.06),
//! quasi-statically, and may switch the face it pushes. Pusher coordinates are in the
//! frame of the face; in contact the pusher sits at p_x = -(r_s + 0.005) = -0.065.
//!
//! State (TT order): s_x, s_y in [-0.5, 0.5]; s_theta periodic in [-pi, pi);
//! p_x in [-0.1, -0.065]; p_y in [-0.06, 0.06] (100 nodes each, monotone); face discrete
//! in {0, 1, 2, 3}. Action: next face in {0, 1, 2, 3}; v_n in [0, 0.1]; v_t in
//! [-0.1, 0.1] (50 nodes each).
//!
//! Limit surface: `c = (1/r_s^2) int_0^r_s int_0^r_s sqrt(x^2 + y^2) dx dy`, computed at
//! build time by a 600 x 600 midpoint rule: c = 0.765196 r_s = 0.0459117 m (closed form
//! `(sqrt 2 + ln(1 + sqrt 2)) / 3 * r_s`, agreement better than 1e-6 relative).
//! With mu = 0.3 and p_x fixed at P = -0.065 in every contact formula:
//! `gamma_t = (mu c^2 - P p_y + mu P^2)/(c^2 + p_y^2 - mu P p_y)`,
//! `gamma_b = (-mu c^2 - P p_y - mu P^2)/(c^2 + p_y^2 + mu P p_y)`,
//! `Q = [[c^2 + P^2, P p_y], [P p_y, c^2 + p_y^2]] / (c^2 + P^2 + p_y^2)`,
//! `k = 1/(c^2 + P^2 + p_y^2)`, u = (v_n, v_t).
//!
//! Modes, when touching (`|p_x + 0.065| <= 0.005`):
//! - sticking (`gamma_b v_n <= v_t <= gamma_t v_n`): slider velocity `R(s_theta) Q u`,
//!   `s_theta_dot = k (-p_y v_n + P v_t)`, the pusher at rest on the face;
//! - sliding up (`v_t > gamma_t v_n`): slider velocity `R(s_theta) Q (v_n, gamma_t v_n)`,
//!   `s_theta_dot = k (-p_y + gamma_t P) v_n`, `p_y_dot = v_t - gamma_t v_n`;
//! - sliding down (`v_t < gamma_b v_n`): the same with gamma_b;
//! - not touching: the slider is still, `(p_x, p_y)_dot = (v_n, v_t)`, and p_x is
//!   clamped to at most -0.065 (no penetration).
//!
//! The slider velocity is then rotated by the face angle beta = face * pi / 2 of the face
//! pushed during the step, which is the *action's* face (the face state becomes the
//! action's face; the authors' code also rotates by the next face). Explicit Euler with
//! dt = 0.025, s_theta wrapped. p_y is not clamped (the value function clamps on lookup).
//!
//! Reward: `r = -(0.5 pos + 0.5 ori + [face != next face])`,
//! `pos = (|s_xy| + |s'_xy|)/2 / (0.5 * 0.01)`, `ori = (|s_theta| + |s'_theta|)/2 / (0.01 pi)`,
//! `R = r dt`.
//!
//! Evaluation: 1000 episodes; s_xy uniform in [-0.4, 0.4]^2, s_theta uniform in
//! [-pi, pi), p_x = -0.065, p_y uniform in [-0.04, 0.04], face uniform; horizon 50 s
//! (2000 steps). Success at the end: `|s_x| <= 0.03`, `|s_y| <= 0.03`,
//! `|s_theta| <= 15 deg`. No metric.

use std::f64::consts::PI;

use tt::rng::Rng;
use tt::Grid;

use super::{nodes_param, wrap_pi, HoldMonitor};
use crate::system::{EpisodeMonitor, ParamSpec, Params, System, SystemError};

/// Slider half-width r_s (m).
pub const R_S: f64 = 0.06;
/// Pusher radius (m).
pub const R_P: f64 = 0.005;
/// Pusher x in contact: -(r_s + r_p).
pub const P_CONTACT: f64 = -(R_S + R_P);
/// Contact tolerance on |p_x - P_CONTACT|.
pub const CONTACT_TOL: f64 = 0.005;
/// Pusher-slider friction coefficient.
pub const MU: f64 = 0.3;
/// Time step (s).
pub const DT: f64 = 0.025;
/// Discount per step.
pub const GAMMA: f64 = 0.99;
/// Evaluation horizon: 50 s.
pub const HORIZON: usize = 2000;
/// Evaluation episodes (the paper's count).
pub const EPISODES: usize = 1000;
/// Number of faces.
pub const FACES: usize = 4;

/// The limit-surface constant `c = (1/r^2) int_0^r int_0^r sqrt(x^2 + y^2) dx dy` by the
/// `m x m` midpoint rule (error O(1/m^2): 600 nodes give ~2e-7 relative). Cost: O(m^2).
pub fn limit_surface_c(r: f64, m: usize) -> f64 {
    let h = r / m as f64;
    let mut sum = 0.0;
    for i in 0..m {
        let x = (i as f64 + 0.5) * h;
        for j in 0..m {
            let y = (j as f64 + 0.5) * h;
            sum += (x * x + y * y).sqrt();
        }
    }
    sum * h * h / (r * r)
}

/// The `--set` keys of `pushing`.
pub fn specs() -> Vec<ParamSpec> {
    let int = ParamSpec::int;
    vec![
        int(
            "state_nodes",
            100,
            "nodes per continuous state variable (s_x, s_y, s_theta, p_x, p_y)",
        ),
        int("vel_nodes", 50, "nodes for v_n and v_t"),
    ]
}

/// Builds `pushing` from resolved parameters. Cost: O(600^2) for the limit surface.
pub fn build(p: &Params) -> Result<Box<dyn System>, SystemError> {
    Ok(Box::new(Pushing::new(
        nodes_param(p, "state_nodes")?,
        nodes_param(p, "vel_nodes")?,
    )))
}

/// Which contact mode a step used (for tests and diagnostics).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Sticking,
    SlidingUp,
    SlidingDown,
    Separated,
}

/// The planar-pushing system.
#[derive(Clone, Debug)]
pub struct Pushing {
    n_state: usize,
    n_vel: usize,
    c: f64,
}

impl Pushing {
    /// The system with the given node counts (>= 2). Cost: O(600^2).
    pub fn new(n_state: usize, n_vel: usize) -> Self {
        Pushing {
            n_state,
            n_vel,
            c: limit_surface_c(R_S, 600),
        }
    }

    /// The limit-surface constant c (m).
    pub fn c(&self) -> f64 {
        self.c
    }

    /// One transition of one state (6 values) under one action (3 values); writes the
    /// next state and returns the contact mode. O(1), allocates nothing.
    pub fn transition(&self, s: &[f64], a: &[f64], o: &mut [f64]) -> Mode {
        let (sx, sy, th, px, py) = (s[0], s[1], s[2], s[3], s[4]);
        let face = face_index(a[0]);
        let (vn, vt) = (a[1], a[2]);
        let (mut vx, mut vy, mut th_dot, mut px_dot, mut py_dot) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let mode;
        if (px - P_CONTACT).abs() <= CONTACT_TOL {
            let p = P_CONTACT;
            let c2 = self.c * self.c;
            let gt = (MU * c2 - p * py + MU * p * p) / (c2 + py * py - MU * p * py);
            let gb = (-MU * c2 - p * py - MU * p * p) / (c2 + py * py + MU * p * py);
            let k = 1.0 / (c2 + p * p + py * py);
            // w = P u: the part of the pusher velocity the slider follows.
            let (w_n, w_t);
            if gb * vn <= vt && vt <= gt * vn {
                mode = Mode::Sticking;
                (w_n, w_t) = (vn, vt);
            } else {
                let g = if vt > gt * vn {
                    mode = Mode::SlidingUp;
                    gt
                } else {
                    mode = Mode::SlidingDown;
                    gb
                };
                (w_n, w_t) = (vn, g * vn);
                py_dot = vt - g * vn;
            }
            th_dot = k * (-py * w_n + p * w_t);
            // Q w in the face frame; Q = k [[c^2 + P^2, P p_y], [P p_y, c^2 + p_y^2]].
            let bx = k * ((c2 + p * p) * w_n + p * py * w_t);
            let by = k * (p * py * w_n + (c2 + py * py) * w_t);
            // Rotate by s_theta, then by the face angle: R(s_theta + beta).
            let (sn, cs) = (th + face as f64 * PI / 2.0).sin_cos();
            vx = cs * bx - sn * by;
            vy = sn * bx + cs * by;
        } else {
            mode = Mode::Separated;
            px_dot = vn;
            py_dot = vt;
        }
        o[0] = sx + DT * vx;
        o[1] = sy + DT * vy;
        o[2] = wrap_pi(th + DT * th_dot);
        o[3] = px + DT * px_dot;
        if mode == Mode::Separated {
            o[3] = o[3].min(P_CONTACT);
        }
        o[4] = py + DT * py_dot;
        o[5] = face as f64;
        mode
    }
}

/// A face value (0..=3, possibly off by rounding) as an index. O(1).
fn face_index(v: f64) -> usize {
    (v.round().max(0.0) as usize).min(FACES - 1)
}

fn grid(lo: f64, hi: f64, n: usize) -> Grid {
    Grid::uniform(lo, hi, n).expect("valid constant grid")
}

fn faces() -> Grid {
    Grid::discrete((0..FACES).map(|f| f as f64).collect()).expect("distinct faces")
}

impl System for Pushing {
    fn name(&self) -> &str {
        "pushing"
    }
    fn state_grids(&self) -> Vec<Grid> {
        let n = self.n_state;
        vec![
            grid(-0.5, 0.5, n),
            grid(-0.5, 0.5, n),
            Grid::periodic(-PI, PI, n).expect("valid constant grid"),
            grid(-0.1, P_CONTACT, n),
            grid(-0.06, 0.06, n),
            faces(),
        ]
    }
    fn action_grids(&self) -> Vec<Grid> {
        vec![faces(), grid(0.0, 0.1, self.n_vel), grid(-0.1, 0.1, self.n_vel)]
    }
    fn variable_names(&self) -> Vec<String> {
        [
            "s_x",
            "s_y",
            "s_theta",
            "p_x",
            "p_y",
            "face",
            "next_face",
            "v_n",
            "v_t",
        ]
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
            let s = &states[6 * i..6 * i + 6];
            let a = &actions[3 * i..3 * i + 3];
            let o = &mut next[6 * i..6 * i + 6];
            self.transition(s, a, o);
            // sqrt of squares, not hypot (several times slower; values are O(1)).
            let pos = ((s[0] * s[0] + s[1] * s[1]).sqrt() + (o[0] * o[0] + o[1] * o[1]).sqrt())
                / 2.0
                / (0.5 * 0.01);
            let ori = (wrap_pi(s[2]).abs() + o[2].abs()) / 2.0 / (0.01 * PI);
            let switch = if face_index(s[5]) != face_index(a[0]) {
                1.0
            } else {
                0.0
            };
            *r = -(0.5 * pos + 0.5 * ori + switch) * DT;
        }
    }
    fn episodes(&self) -> usize {
        EPISODES
    }
    fn horizon(&self) -> usize {
        HORIZON
    }
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        let sx = rng.range(-0.4, 0.4);
        let sy = rng.range(-0.4, 0.4);
        let th = rng.range(-PI, PI);
        let py = rng.range(-0.04, 0.04);
        let face = rng.below(FACES) as f64;
        vec![sx, sy, th, P_CONTACT, py, face]
    }
    fn monitor(&self, _s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        Box::new(HoldMonitor::new(HORIZON, 1, |_s: &[f64], n: &[f64]| {
            n[0].abs() <= 0.03 && n[1].abs() <= 0.03 && wrap_pi(n[2]).abs() <= 15f64.to_radians()
        }))
    }
    fn baseline_action(&self, state: &[f64], action: &mut [f64]) {
        action[0] = state[5];
        action[1] = 0.0;
        action[2] = 0.0;
    }
    /// Measured (release, 2 cores, shared; 1000 episodes): 99.3 % success in 21 s of
    /// training, V rank 3, A rank 38 (target 100 %). Within an iteration the value crosses'
    /// ranks grow with every update under the fixed (discontinuous) greedy policy: past
    /// ~25 updates they jumped from 10 to the cap of 40 and an iteration took minutes, hence
    /// 10 updates and more iterations. Tried: tolerances 1e-2 with 20 updates x 10
    /// iterations: 94.5 % (20 iterations: 93.9 %, beam 30: 94.0 %); a linear V in the
    /// advantage: 89.3 % (300 episodes); value tolerance 3e-3 or advantage tolerance 1e-3:
    /// A at the rank cap and over 150 s. The paper's A rank 40 is the cap here.
    /// The 7 failures (of 1000) all stalled with v_n = 0, the pusher sliding along a face
    /// without pushing: A's argmax, not V, was wrong there (exact lookahead over all grid
    /// actions with the same V solved each of them); one pass of one-step lookahead polish
    /// (`lookahead`, worker::lookahead) when acting gives 100 %.
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        vec![
            ("lookahead", "1"),
            ("value_tol", "5e-3"),
            ("round_tol", "5e-3"),
            ("max_rank", "40"),
            ("value_updates", "10"),
            ("max_iterations", "20"),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limit_surface_matches_the_closed_form() {
        // int_0^1 int_0^1 sqrt(x^2 + y^2) = (sqrt 2 + asinh 1) / 3.
        let exact = (2f64.sqrt() + 1f64.asinh()) / 3.0;
        let c = limit_surface_c(R_S, 600) / R_S;
        assert!((c - exact).abs() < 1e-6 * exact, "{c} vs {exact}");
        assert!((c - 0.7652).abs() < 1e-4);
        // The rule converges: a coarse grid is visibly worse.
        assert!((limit_surface_c(R_S, 4) / R_S - exact).abs() > 1e-5);
    }

    #[test]
    fn face_index_rounds_and_clamps() {
        assert_eq!(face_index(2.0000001), 2);
        assert_eq!(face_index(-0.3), 0);
        assert_eq!(face_index(7.0), 3);
    }
}
