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
        //   sin/cos: 60 updates now take 137 s). Session 20's held kernel and batched max
        //   backup (the same policy file): 219.7 -> 152.8 s on a slower day (medians of 3,
        //   alternating binaries); 38.1 M evaluations of 21 forces x 10 steps, so about
        //   8 G steps, and the step is still half of the backup's time.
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
        held_lanes(states, actions, 1, GAMMA, next, reward)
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
    /// The held model's `m` steps in one pass over each block (see [`held_blocks`]).
    fn step_held(
        &self,
        states: &[f64],
        actions: &[f64],
        m: usize,
        gamma: f64,
        next: &mut [f64],
        reward: &mut [f64],
    ) -> bool {
        debug_assert_eq!(states.len(), reward.len() * 4);
        debug_assert_eq!(actions.len(), reward.len());
        debug_assert_eq!(next.len(), states.len());
        held_lanes(states, actions, m, gamma, next, reward);
        true
    }
    /// Zero force (also on a force grid without a node at 0).
    fn baseline_action(&self, _state: &[f64], action: &mut [f64]) -> bool {
        action.fill(0.0);
        true
    }
}

/// [`held_blocks`] on 8 lanes where the CPU has AVX-512, on 4 where it has AVX2 (the
/// same IEEE operations, so the same bits): the plain step (`m = 1`) and the held model's.
fn held_lanes(states: &[f64], actions: &[f64], m: usize, gamma: f64, next: &mut [f64], reward: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if super::has_avx512() {
            // SAFETY: the CPU has the features (checked just above).
            return unsafe { held_avx512(states, actions, m, gamma, next, reward) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { held_avx2(states, actions, m, gamma, next, reward) };
        }
    }
    held_blocks(states, actions, m, gamma, next, reward)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx512vl")]
unsafe fn held_avx512(
    states: &[f64],
    actions: &[f64],
    m: usize,
    gamma: f64,
    next: &mut [f64],
    reward: &mut [f64],
) {
    held_blocks(states, actions, m, gamma, next, reward)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn held_avx2(
    states: &[f64],
    actions: &[f64],
    m: usize,
    gamma: f64,
    next: &mut [f64],
    reward: &mut [f64],
) {
    held_blocks(states, actions, m, gamma, next, reward)
}

/// `m >= 1` steps with each row's force held ([`crate::System::step_held`]; `m = 1` is
/// the plain step), compiled for whichever lanes the caller has.
#[inline(always)]
fn held_blocks(states: &[f64], actions: &[f64], m: usize, gamma: f64, next: &mut [f64], reward: &mut [f64]) {
    // In blocks of 64 states, transposed into one array per variable: the arithmetic
    // then runs lane by lane with no stride, branch or call (the sines and cosines, the
    // division and the wrap of theta all vectorise), and only the gather and scatter touch
    // the interleaved rows, once per block for all m steps. Each element's operations
    // are those of the scalar step in the same order, and the rewards are summed as
    // `Held` sums them, so the same bits (tests check both).
    const BLOCK: usize = 64;
    let mut v = [[0.0f64; BLOCK]; 5];
    let (mut sin, mut cos) = ([0.0; BLOCK], [0.0; BLOCK]);
    let mut out = [[0.0f64; BLOCK]; 4];
    let mut r = [0.0f64; BLOCK];
    for (b, rb) in reward.chunks_mut(BLOCK).enumerate() {
        let i0 = b * BLOCK;
        let len = rb.len();
        let rows = &states[4 * i0..4 * (i0 + len)];
        for (j, s) in rows.chunks_exact(4).enumerate() {
            (v[0][j], v[1][j], v[2][j], v[3][j]) = (s[0], s[1], s[2], s[3]);
        }
        v[4][..len].copy_from_slice(&actions[i0..i0 + len]);
        let mut discount = 1.0;
        for step in 0..m {
            sin_cos_slice_portable(&v[2][..len], &mut sin, &mut cos);
            let [x, x_dot, th, th_dot, f] = &v;
            let [nx, nx_dot, nth, nth_dot] = &mut out;
            for j in 0..len {
                let (x_acc, th_acc) = accelerations_sc(sin[j], cos[j], th_dot[j], f[j]);
                nx_dot[j] = x_dot[j] + DT * x_acc;
                nx[j] = x[j] + DT * nx_dot[j];
                nth_dot[j] = th_dot[j] + DT * th_acc;
                nth[j] = wrap_near_pi(th[j] + DT * nth_dot[j]);
                let cost = 10.0 * (1.0 - cos[j])
                    + x[j] * x[j]
                    + 0.1 * th_dot[j] * th_dot[j]
                    + 0.01 * x_dot[j] * x_dot[j]
                    + 0.001 * f[j] * f[j];
                r[j] = -cost * DT;
            }
            // NaN marks an angle more than a period outside: the scalar wrap then.
            for j in 0..len {
                if nth[j].is_nan() {
                    nth[j] = wrap_pi(th[j] + DT * nth_dot[j]);
                }
            }
            if step == 0 {
                rb.copy_from_slice(&r[..len]);
            } else {
                discount *= gamma;
                for (acc, &ri) in rb.iter_mut().zip(&r[..len]) {
                    *acc += discount * ri;
                }
            }
            for (dst, src) in v.iter_mut().zip(&out) {
                dst[..len].copy_from_slice(&src[..len]);
            }
        }
        for (j, o) in next[4 * i0..4 * (i0 + len)].chunks_exact_mut(4).enumerate() {
            (o[0], o[1], o[2], o[3]) = (v[0][j], v[1][j], v[2][j], v[3][j]);
        }
    }
}

/// [`wrap_pi`] for angles within one period of `[-pi, pi)` (the same bits there, by
/// selects a vector loop can take), NaN beyond, where the caller falls back to
/// [`wrap_pi`]. O(1).
#[inline(always)]
fn wrap_near_pi(theta: f64) -> f64 {
    const P: f64 = 2.0 * PI;
    let t = theta + PI;
    let shifted = if t < 0.0 {
        t + P
    } else if t >= P {
        t - P
    } else {
        t
    };
    let y = shifted - PI;
    let y = if y >= PI { -PI } else { y };
    if (-P..2.0 * P).contains(&t) {
        y
    } else {
        f64::NAN
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 build of the step and of the 10-step held model gives the portable
    /// build's bits (policy files must not depend on the CPU), on blocks of every length,
    /// angles on both sides of +-pi.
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
            crate::systems::assert_lanes_agree(held10_blocks, held10_lanes, &states, &actions, 4);
            // The dispatch takes the widest path; the 4-lane build is checked on its own.
            #[cfg(target_arch = "x86_64")]
            if std::is_x86_feature_detected!("avx2") {
                crate::systems::assert_lanes_agree(held10_blocks, held10_avx2, &states, &actions, 4);
            }
        }
    }

    /// The 10-step held model's AVX2 build (the caller checked the CPU has AVX2).
    #[cfg(target_arch = "x86_64")]
    fn held10_avx2(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        // SAFETY: called only where the CPU has AVX2.
        unsafe { held_avx2(states, actions, 10, GAMMA, next, reward) }
    }

    /// The plain step of the portable build and of the dispatched one.
    fn step_blocks(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        held_blocks(states, actions, 1, GAMMA, next, reward)
    }
    fn step_lanes(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        held_lanes(states, actions, 1, GAMMA, next, reward)
    }
    /// The 10-step held model, likewise.
    fn held10_blocks(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        held_blocks(states, actions, 10, GAMMA, next, reward)
    }
    fn held10_lanes(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        held_lanes(states, actions, 10, GAMMA, next, reward)
    }

    /// The step as written before the blocks were transposed, one state at a time.
    fn step_scalar(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        for (i, r) in reward.iter_mut().enumerate() {
            let s = &states[4 * i..4 * i + 4];
            let (x, x_dot, th, th_dot) = (s[0], s[1], s[2], s[3]);
            let f = actions[i];
            let (sin, cos) = sin_cos(th);
            let (x_acc, th_acc) = accelerations_sc(sin, cos, th_dot, f);
            let o = &mut next[4 * i..4 * i + 4];
            o[1] = x_dot + DT * x_acc;
            o[0] = x + DT * o[1];
            o[3] = th_dot + DT * th_acc;
            o[2] = wrap_pi(th + DT * o[3]);
            let cost =
                10.0 * (1.0 - cos) + x * x + 0.1 * th_dot * th_dot + 0.01 * x_dot * x_dot + 0.001 * f * f;
            *r = -cost * DT;
        }
    }

    /// The held kernel (through `Held`, as training calls it) gives the bits of `Held`'s
    /// own loop over the scalar step: `m` steps, rewards discounted and summed in order,
    /// on the portable and the AVX2 build, blocks of every length, wraps on the way.
    #[test]
    fn the_held_kernel_gives_the_bits_of_held_steps() {
        let sys = build(&Params::resolve(&specs(), &Default::default()).unwrap()).unwrap();
        let mut rng = Rng::new(31);
        for (n, m) in [(1usize, 2usize), (21, 10), (64, 3), (130, 10)] {
            let mut states = Vec::new();
            let mut actions = Vec::new();
            for k in 0..n {
                let th = if k % 3 == 0 { PI - 1e-3 } else { rng.range(-PI, PI) };
                let th_dot = if k % 7 == 0 {
                    rng.range(-1500.0, 1500.0)
                } else {
                    rng.range(-10.0, 10.0)
                };
                states.extend([rng.range(-2.0, 2.0), rng.range(-4.0, 4.0), th, th_dot]);
                actions.push(rng.range(-10.0, 10.0));
            }
            // Held's loop, by hand, over the scalar step.
            let (mut here, mut want_next, mut want_r, mut r) =
                (states.clone(), vec![0.0; 4 * n], vec![0.0; n], vec![0.0; n]);
            step_scalar(&here, &actions, &mut want_next, &mut want_r);
            let mut discount = 1.0;
            for _ in 1..m {
                discount *= GAMMA;
                here.copy_from_slice(&want_next);
                step_scalar(&here, &actions, &mut want_next, &mut r);
                for (acc, ri) in want_r.iter_mut().zip(&r) {
                    *acc += discount * ri;
                }
            }
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let held = crate::held::Held::new(sys.as_ref(), m);
            let (mut got_next, mut got_r) = (vec![0.0; 4 * n], vec![0.0; n]);
            held.step(&states, &actions, &mut got_next, &mut got_r);
            assert_eq!(bits(&got_next), bits(&want_next), "next, {n} rows, m {m}");
            assert_eq!(bits(&got_r), bits(&want_r), "rewards, {n} rows, m {m}");
            held_blocks(&states, &actions, m, GAMMA, &mut got_next, &mut got_r);
            assert_eq!(
                bits(&got_next),
                bits(&want_next),
                "portable next, {n} rows, m {m}"
            );
            assert_eq!(bits(&got_r), bits(&want_r), "portable rewards, {n} rows, m {m}");
        }
    }

    /// The transposed blocks give the scalar step's bits, the wrap included: angles at
    /// +-pi, and angular velocities that carry theta more than a period past the wrap
    /// (the scalar fallback), on blocks of every length.
    #[test]
    fn the_transposed_step_gives_the_scalar_bits() {
        let mut rng = Rng::new(29);
        for n in [1usize, 7, 64, 129] {
            let mut states = Vec::new();
            let mut actions = Vec::new();
            for k in 0..n {
                let th = match k % 4 {
                    0 => PI,
                    1 => -PI,
                    _ => rng.range(-3.3, 3.3),
                };
                let th_dot = if k % 5 == 0 {
                    rng.range(-2000.0, 2000.0)
                } else {
                    rng.range(-12.0, 12.0)
                };
                states.extend([rng.range(-3.0, 3.0), rng.range(-5.0, 5.0), th, th_dot]);
                actions.push(rng.range(-20.0, 20.0));
            }
            crate::systems::assert_lanes_agree(step_scalar, step_blocks, &states, &actions, 4);
        }
    }
}
