//! Point mass (both variants), pendulum, cart-pole and pivoting: dynamics against steps
//! computed by hand from the SYSTEMS.md formulas written out here, monitors on scripted
//! trajectories, and parameter errors. Pushing has its own file.

mod common;

use std::f64::consts::{FRAC_PI_2, PI};

use common::*;
use tt::rng::Rng;
use worker::systems::{cart_pole, pendulum, pivoting, point_mass, pushing};
use worker::{System, SystemError};
// ---------------------------------------------------------------- point mass

#[test]
fn point_mass_velocity_step_by_hand() {
    let sys = build(point_mass::specs_vel, point_mass::build_vel, &[]).unwrap();
    assert_eq!(sys.name(), "point-mass");
    assert_eq!((sys.state_dim(), sys.action_dim()), (2, 2));
    assert_eq!(sys.state_grids()[0].len(), 50);
    assert_eq!(sys.action_grids()[1].bounds(), (-0.25, 0.25));
    // Row 0 outside the default obstacle (centre (0, -0.4), r 0.2, margin 0.01);
    // row 1 at distance 0.1 from its centre.
    let (next, rew) = step(&*sys, &[0.3, -0.2, 0.0, -0.3], &[0.1, -0.25, 0.0, 0.2]);
    close_all(&next, &[0.301, -0.2025, 0.0, -0.298], 1e-14, "next");
    let r0 = -1e2 * 0.13f64.sqrt() / 0.1 - 5e2 * (0.01f64 + 0.0625).sqrt();
    let r1 = -1e2 * 0.3 / 0.1 - 1e2 * (1.0 - 0.1 / 0.21) / 0.1 - 5e2 * 0.2;
    close_all(&rew, &[r0 * 0.01, r1 * 0.01], 1e-12, "reward");
    assert_eq!(sys.gamma(), 0.99);
    assert_eq!(sys.horizon(), 1000);
}

#[test]
fn point_mass_acc_step_by_hand() {
    let sys = build(point_mass::specs_acc, point_mass::build_acc, &[("obstacles", "")]).unwrap();
    assert_eq!(sys.variable_names(), ["x", "y", "vx", "vy", "ax", "ay"]);
    assert_eq!(sys.state_grids()[2].bounds(), (-0.25, 0.25));
    assert_eq!(sys.state_grids()[0].len(), 100);
    let (next, rew) = step(&*sys, &[0.5, 0.5, 0.1, -0.2], &[0.2, 0.1]);
    // p' = p + dt v (old v), v' = v + dt a.
    close_all(&next, &[0.501, 0.498, 0.102, -0.199], 1e-14, "next");
    let r = -1e3 * (0.25f64 + 0.25 + 0.01 + 0.04).sqrt() / 0.1 - (0.04f64 + 0.01).sqrt();
    close(rew[0], r * 0.01, 1e-12, "reward");
    // With the default obstacle, a state at its centre pays 1e3 * 1 / 0.1 more.
    let sys = build(point_mass::specs_acc, point_mass::build_acc, &[]).unwrap();
    let (_, rew) = step(&*sys, &[0.0, -0.4, 0.0, 0.0], &[0.0, 0.0]);
    close(
        rew[0],
        (-1e3 * 0.4 / 0.1 - 1e3 / 0.1) * 0.01,
        1e-12,
        "reward in obstacle",
    );
}

fn run_monitor(sys: &dyn System, path: &[[f64; 2]]) -> (worker::EpisodeOutcome, usize) {
    let mut m = sys.monitor(&path[0]);
    let mut steps = 0;
    for w in path.windows(2) {
        steps += 1;
        if m.observe(&w[0], &[0.0, 0.0], &w[1]) {
            break;
        }
    }
    (m.outcome(), steps)
}

#[test]
fn point_mass_monitor_success_and_collisions() {
    let sys = build(point_mass::specs_vel, point_mass::build_vel, &[]).unwrap();
    // Straight to the goal, stopping at the first |p| <= 0.05 (0.04 here).
    let path = [[0.5, 0.0], [0.3, 0.0], [0.1, 0.0], [0.04, 0.0], [0.0, 0.0]];
    let (out, steps) = run_monitor(&*sys, &path);
    assert!(out.success);
    assert_eq!(steps, 3, "ends at the first state inside the goal");
    assert_eq!(out.steps, 3);
    // mu = (|p0| / path length)^2 = (0.5 / 0.46)^2 capped at 1.
    assert_eq!(out.mu, Some(1.0));
    assert_eq!(out.extras["collision_steps"], 0.0);
    assert_eq!(out.extras["collision_episodes"], 0.0);
    assert_eq!(out.extras["reached"], 1.0);
    // A detour: path length 0.5 + 2 sqrt(0.125) for |p0| = 0.5.
    let path = [[0.5, 0.0], [0.5, 0.25], [0.5, 0.5], [0.25, 0.25], [0.0, 0.0]];
    let len = 0.5 + 2.0 * (0.25f64 * 0.25 * 2.0).sqrt();
    let (out, _) = run_monitor(&*sys, &path);
    close(out.mu.unwrap(), (0.5 / len).powi(2), 1e-12, "mu");
    // Through the obstacle (centre (0, -0.4), r + margin = 0.21): the states at
    // y = -0.6, -0.5, -0.4, -0.3, -0.2 are inside; the goal is reached but it fails.
    let path: Vec<[f64; 2]> = [-0.8, -0.7, -0.6, -0.5, -0.4, -0.3, -0.2, -0.1, 0.0]
        .iter()
        .map(|&y| [0.0, y])
        .collect();
    let (out, steps) = run_monitor(&*sys, &path);
    assert_eq!(steps, 8);
    assert!(!out.success);
    assert_eq!(out.mu, None);
    assert_eq!(out.extras["collision_steps"], 5.0);
    assert_eq!(
        out.extras["collision_episodes"], 1.0,
        "one colliding episode, not 5"
    );
    assert_eq!(out.extras["reached"], 1.0);
    // Never reaching the goal: failure without collisions.
    let (out, _) = run_monitor(&*sys, &[[0.9, 0.9], [0.8, 0.8], [0.7, 0.7]]);
    assert!(!out.success);
    assert_eq!(out.extras["reached"], 0.0);
    assert_eq!(out.extras["collision_steps"], 0.0);
    assert_eq!(out.extras["collision_episodes"], 0.0);
}

#[test]
fn point_mass_initial_states_avoid_obstacles() {
    let sys = build(
        point_mass::specs_acc,
        point_mass::build_acc,
        &[("obstacles", "0,-0.4,0.2,0.5,0.5,0.3"), ("margin", "0.05")],
    )
    .unwrap();
    let mut rng = Rng::new(11);
    for _ in 0..2000 {
        let s = sys.initial_state(&mut rng);
        assert_eq!(s.len(), 4);
        assert_eq!((s[2], s[3]), (0.0, 0.0));
        assert!(s[0].abs() <= 1.0 && s[1].abs() <= 1.0);
        assert!(s[0].hypot(s[1] + 0.4) >= 0.25, "{s:?}");
        assert!((s[0] - 0.5).hypot(s[1] - 0.5) >= 0.35, "{s:?}");
    }
}

// ---------------------------------------------------------------- pendulum

#[test]
fn pendulum_torque_grid_is_monotone_with_101_distinct_values() {
    let sys = build(pendulum::specs, pendulum::build, &[]).unwrap();
    let g = &sys.action_grids()[0];
    let nodes = g.nodes();
    assert_eq!(nodes.len(), 101);
    let tau_max: f64 = 0.25 * 9.81;
    close(nodes[0], -tau_max, 1e-15, "first node");
    close(nodes[100], tau_max, 1e-15, "last node");
    assert!(nodes.windows(2).all(|w| w[1] > w[0]), "strictly increasing");
    assert_eq!(nodes.iter().filter(|&&t| t == 0.0).count(), 1, "0 exactly once");
    assert_eq!(nodes[50], 0.0);
    assert!(sys.state_grids()[0].is_periodic());
    assert_eq!(sys.state_grids()[1].bounds(), (-4.0 * PI, 4.0 * PI));
}

#[test]
fn pendulum_step_by_hand_and_wrap() {
    let sys = build(pendulum::specs, pendulum::build, &[]).unwrap();
    let tau_max: f64 = 0.25 * 9.81;
    let (next, rew) = step(&*sys, &[0.5, 1.0, 3.1, 10.0], &[1.0, -2.0]);
    // Row 0: omega_dot = 1 - 9.81 sin 0.5 - 0.01 * 1; theta' = 0.5 + 0.01 * 1.
    let od = 1.0 - 9.81 * 0.5f64.sin() - 0.01;
    close(next[0], 0.51, 1e-14, "theta'");
    close(next[1], 1.0 + 0.01 * od, 1e-14, "omega'");
    let e = ((0.5 - PI).abs() + (0.51 - PI).abs()) / 2.0;
    let r = -((1.0 / 1.1) * (e / 0.1).powi(2) + (0.1 / 1.1) * (1.0 / tau_max).powi(2));
    close(rew[0], r * 0.01, 1e-13, "reward 0");
    // Row 1: theta + dt omega = 3.2 wraps to 3.2 - 2 pi.
    close(next[2], 3.2 - 2.0 * PI, 1e-14, "wrapped theta'");
    let od = -2.0 - 9.81 * 3.1f64.sin() - 0.01 * 10.0;
    close(next[3], 10.0 + 0.01 * od, 1e-14, "omega' 1");
    let e = ((3.1 - PI).abs() + (3.2 - 2.0 * PI + PI).abs()) / 2.0;
    let r = -((1.0 / 1.1) * (e / 0.1).powi(2) + (0.1 / 1.1) * (2.0 / tau_max).powi(2));
    close(rew[1], r * 0.01, 1e-12, "reward 1");
    // tau_max factor changes the grid and the reward's scale.
    let sys = build(pendulum::specs, pendulum::build, &[("tau_max_factor", "0.5")]).unwrap();
    close(sys.action_grids()[0].bounds().1, 0.5 * 9.81, 1e-15, "tau_max");
}

#[test]
fn pendulum_monitor_needs_the_last_second_upright() {
    let sys = build(pendulum::specs, pendulum::build, &[]).unwrap();
    let run = |bad_step: Option<usize>| {
        let mut m = sys.monitor(&[0.0, 0.0]);
        for t in 0..1000 {
            // Hanging for 900 steps, then upright (theta = +-pi alternately, e = 0).
            let (th, th_n) = if t < 900 {
                (0.0, 0.0)
            } else {
                (PI - 0.01, -PI + 0.01)
            };
            let th_n = if Some(t) == bad_step { 2.9 } else { th_n };
            assert!(!m.observe(&[th, 0.0], &[0.0], &[th_n, 0.0]));
        }
        m.outcome()
    };
    assert!(run(None).success);
    assert_eq!(run(None).steps, 1000);
    // e = (0.01 + (pi - 2.9)) / 2 = 0.126 > 0.1 once in the last second: failure.
    assert!(!run(Some(950)).success);
    assert!(
        run(Some(850)).success,
        "before the last second it does not matter"
    );
    let mut rng = Rng::new(5);
    for _ in 0..100 {
        let s = sys.initial_state(&mut rng);
        assert!(s[0].abs() <= 0.3 && s[1] == 0.0);
    }
}

// ---------------------------------------------------------------- cart-pole

#[test]
fn cart_pole_step_by_hand() {
    let sys = build(cart_pole::specs, cart_pole::build, &[]).unwrap();
    assert_eq!(
        sys.variable_names(),
        ["x", "x_dot", "theta", "theta_dot", "force"]
    );
    assert!(sys.state_grids()[2].is_periodic());
    assert_eq!(sys.action_grids()[0].len(), 101);
    // Upright at rest with F = 1.1 (row 0):
    // theta_acc = (0 - 1 * 1.1 / 1.1) / (0.5 (4/3 - 0.1/1.1)),
    // x_acc = (1.1 + 0.1 * 0.5 * (0 - theta_acc)) / 1.1.
    let ta = -1.0 / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
    let xa = (1.1 - 0.05 * ta) / 1.1;
    // General state (row 1): (x, x_dot, th, th_dot) = (0.1, 0.2, 0.3, -0.5), F = 2.
    let (s, c) = (0.3f64.sin(), 0.3f64.cos());
    let temp = (2.0 + 0.1 * 0.5 * 0.25 * s) / 1.1;
    let ta1 = (9.81 * s - c * temp) / (0.5 * (4.0 / 3.0 - 0.1 * c * c / 1.1));
    let xa1 = (2.0 + 0.1 * 0.5 * (0.25 * s - ta1 * c)) / 1.1;
    let (next, rew) = step(&*sys, &[0.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, -0.5], &[1.1, 2.0]);
    // Semi-implicit Euler: velocities first, positions with the new velocities.
    let xd = 0.01 * xa;
    let td = 0.01 * ta;
    close_all(&next[..4], &[0.01 * xd, xd, 0.01 * td, td], 1e-13, "row 0");
    let xd1 = 0.2 + 0.01 * xa1;
    let td1 = -0.5 + 0.01 * ta1;
    close_all(
        &next[4..],
        &[0.1 + 0.01 * xd1, xd1, 0.3 + 0.01 * td1, td1],
        1e-13,
        "row 1",
    );
    close(rew[0], -0.001 * 1.21 * 0.01, 1e-13, "reward 0");
    let r1 = -(10.0 * (1.0 - c) + 0.01 + 0.1 * 0.25 + 0.01 * 0.04 + 0.001 * 4.0);
    close(rew[1], r1 * 0.01, 1e-13, "reward 1");
    // Wrap: theta = pi - 0.001 moving at +5 rad/s crosses pi.
    let (next, _) = step(&*sys, &[0.0, 0.0, PI - 0.001, 5.0], &[0.0]);
    assert!(next[2] < 0.0 && next[2] > -PI, "wrapped: {}", next[2]);
    close(
        next[2],
        PI - 0.001 + 0.01 * next[3] - 2.0 * PI,
        1e-13,
        "wrapped theta",
    );
}

#[test]
fn cart_pole_monitor_and_initial_states() {
    let sys = build(cart_pole::specs, cart_pole::build, &[]).unwrap();
    let run = |x_last: f64, th_last: f64| {
        let mut m = sys.monitor(&[0.0, 0.0, PI, 0.0]);
        for t in 0..1000 {
            let n = if t < 800 {
                [0.0, 0.0, PI, 0.0]
            } else {
                [x_last, 0.0, th_last, 0.0]
            };
            m.observe(&[0.0; 4], &[0.0], &n);
        }
        m.outcome().success
    };
    assert!(run(1.4, 0.19));
    assert!(run(-1.4, -0.19));
    assert!(!run(1.6, 0.0), "|x| > 1.5");
    assert!(!run(0.0, 0.25), "|theta| > 0.2");
    let mut rng = Rng::new(9);
    for _ in 0..200 {
        let s = sys.initial_state(&mut rng);
        assert!(s[0].abs() <= 0.5 && s[1] == 0.0 && s[3] == 0.0);
        assert!((-PI..PI).contains(&s[2]) && s[2].abs() >= PI - 0.2, "{s:?}");
    }
}

// ---------------------------------------------------------------- pivoting

const M: f64 = 0.16;
const G: f64 = 9.81;
const L1: f64 = 0.06;
const L2: f64 = 0.02;

/// theta_acc for the applied (clamped) f2, written out from SYSTEMS.md.
fn pivot_theta_acc(theta: f64, p_y: f64, f1: f64, f2: f64) -> f64 {
    let inertia = 8.0 / 3.0 * M * L1 * L2;
    let tau_g = M * G * (L1 * L1 + L2 * L2).sqrt() * (theta + (L2 / L1).atan()).cos();
    (2.0 * L1 * f2 + p_y * f1 - tau_g) / inertia
}

#[test]
fn pivoting_slide_decision_comes_before_the_clamp() {
    let sys = build(pivoting::specs, pivoting::build, &[]).unwrap();
    assert_eq!(sys.state_dim(), 4);
    close(sys.action_grids()[0].bounds().1, 4.0 * M * G, 1e-15, "f1 max");
    close(sys.action_grids()[1].bounds().0, -1.2 * M * G, 1e-15, "f2 min");
    // Rows: (theta, theta_dot, p_y, theta_des) = (0.3, 0.5, 0.005, 0.8).
    let s = [0.3, 0.5, 0.005, 0.8];
    let states: Vec<f64> = s.iter().chain(&s).chain(&s).copied().collect();
    // Row 0: requested f2 = 0.5 >= mu f1 = 0.3: slides up, applied f2 = 0.3.
    // Row 1: f2 = 0.2 < 0.3: sticks, p_y fixed, f2 = 0.2 applied.
    // Row 2: f2 = -0.3 = -mu f1 exactly: slides down.
    let actions = [1.0, 0.5, 0.04, 1.0, 0.2, 0.04, 1.0, -0.3, 0.04];
    let (next, rew) = step(&*sys, &states, &actions);
    let dt = 0.001;
    for (row, (f2_applied, py_dot)) in [(0.3, 0.04), (0.2, 0.0), (-0.3, -0.04)].into_iter().enumerate() {
        let ta = pivot_theta_acc(0.3, 0.005, 1.0, f2_applied);
        let expect = [0.3 + dt * 0.5, 0.5 + dt * ta, 0.005 + dt * py_dot, 0.8];
        close_all(&next[4 * row..4 * row + 4], &expect, 1e-13, &format!("row {row}"));
        let r = -(100.0 * ((0.3f64 - 0.8) / 0.1).powi(2) + 0.1 * (1.0f64 + f2_applied * f2_applied).sqrt());
        close(rew[row], r * dt, 1e-13, &format!("reward {row}"));
    }
    assert!(next[2] > 0.005 && next[10] < 0.005 && next[6] == 0.005);
}

#[test]
fn pivoting_clamps_theta_theta_dot_and_p_y() {
    let sys = build(pivoting::specs, pivoting::build, &[]).unwrap();
    // Row 0: theta at pi/2 rotating on: theta stays pi/2.
    // Row 1: theta_dot at pi with a large torque (f1 = 6, f2 = 1.8, p_y = 0.02): stays pi.
    // Row 2: p_y at 0.02 sliding up: stays 0.02. Row 3: theta at 0 rotating back: stays 0.
    let states = [
        FRAC_PI_2, 3.0, 0.0, 1.0, //
        0.5, PI, 0.02, 1.0, //
        0.5, 0.0, 0.02, 1.0, //
        0.0, -3.0, 0.0, 1.0,
    ];
    let actions = [0.0, 0.0, 0.0, 6.0, 1.8, 0.0, 1.0, 0.5, 0.05, 0.0, 0.0, 0.0];
    let (next, _) = step(&*sys, &states, &actions);
    assert_eq!(next[0], FRAC_PI_2);
    assert!(pivot_theta_acc(0.5, 0.02, 6.0, 1.8) > 0.0);
    assert_eq!(next[5], PI);
    assert_eq!(next[10], 0.02);
    assert_eq!(next[12], 0.0);
    assert!(next.chunks(4).all(|s| s[3] == 1.0), "theta_des is constant");
}

#[test]
fn pivoting_monitor_and_initial_states() {
    let sys = build(pivoting::specs, pivoting::build, &[]).unwrap();
    assert_eq!(sys.horizon(), 2000);
    let run = |theta_end: f64| {
        let mut m = sys.monitor(&[0.0, 0.0, 0.0, 1.0]);
        for t in 0..2000 {
            let th = if t == 1999 { theta_end } else { 0.0 };
            m.observe(&[0.0, 0.0, 0.0, 1.0], &[0.0; 3], &[th, 0.0, 0.0, 1.0]);
        }
        m.outcome().success
    };
    assert!(run(1.04));
    assert!(run(0.96));
    assert!(!run(1.06));
    let mut rng = Rng::new(2);
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for _ in 0..500 {
        let s = sys.initial_state(&mut rng);
        assert_eq!((s[0], s[1]), (0.0, 0.0));
        assert!(s[2].abs() <= 0.01);
        assert!((0.2..FRAC_PI_2).contains(&s[3]));
        lo = lo.min(s[3]);
        hi = hi.max(s[3]);
    }
    assert!(lo < 0.25 && hi > FRAC_PI_2 - 0.05, "theta_des covers [0.2, pi/2]");
}

// ---------------------------------------------------------------- parameters

#[test]
fn parameter_errors_are_one_line() {
    let cases: Vec<Result<Box<dyn System>, SystemError>> = vec![
        build(
            point_mass::specs_vel,
            point_mass::build_vel,
            &[("state_nodes", "1")],
        ),
        build(
            point_mass::specs_vel,
            point_mass::build_vel,
            &[("obstacles", "0,0.5")],
        ),
        build(
            point_mass::specs_vel,
            point_mass::build_vel,
            &[("margin", "-0.1")],
        ),
        build(
            point_mass::specs_acc,
            point_mass::build_acc,
            &[("obstacles", "0,0,0.3")],
        ),
        build(
            point_mass::specs_acc,
            point_mass::build_acc,
            &[("acc_nodes", "x")],
        ),
        build(pendulum::specs, pendulum::build, &[("tau_max_factor", "0")]),
        build(pendulum::specs, pendulum::build, &[("torque_nodes", "1")]),
        build(cart_pole::specs, cart_pole::build, &[("masses", "2")]),
        build(pivoting::specs, pivoting::build, &[("action_nodes", "0")]),
        build(pushing::specs, pushing::build, &[("vel_nodes", "-3")]),
    ];
    for (i, r) in cases.into_iter().enumerate() {
        let e = r.err().unwrap_or_else(|| panic!("case {i} should fail"));
        assert!(!e.0.is_empty() && !e.0.contains('\n'), "case {i}: {e}");
    }
    // Good parameters resolve and build.
    let p = params(&pushing::specs(), &[("state_nodes", "20")]);
    let sys = pushing::build(&p).unwrap();
    assert_eq!(sys.state_grids()[0].len(), 20);
    let sys = build(pendulum::specs, pendulum::build, &[("torque_nodes", "11")]).unwrap();
    assert_eq!(sys.action_grids()[0].len(), 11);
}
