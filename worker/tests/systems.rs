//! Hard-Move and Catch-Point against hand-computed steps, their evaluation protocols on
//! scripted policies and trajectories, the registry's parameter errors, and determinism.

use std::collections::BTreeMap;
use std::f64::consts::PI;

use worker::rollout::{baseline_policy, evaluate, rollout};
use worker::systems::build_system;
use worker::systems::catch_point::{CatchPoint, CatchPointMonitor};
use worker::systems::hard_move::{HardMove, HardMoveMonitor};
use worker::{EpisodeMonitor, System};

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn assert_all_close(got: &[f64], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(close(*g, *w, tol), "entry {i}: got {g}, want {w}");
    }
}

fn set(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

// ---------------------------------------------------------------- hard-move dynamics

/// Two states of one batch, numbers worked out by hand from SYSTEMS.md's formulas.
#[test]
fn hard_move_steps_match_hand_computation() {
    // n = 4: directions (1,0), (0,1), (-1,0), (0,-1).
    // s = (0.5, -0.2, 0.1, -0.05); actuator 2 is switched off.
    // force = 0.2 (1,0) - 0.1 (0,1) + 0.05 (0,-1) = (0.2, -0.15)
    // v' = 0.99 (0.1, -0.05) + 0.01 (0.2, -0.15) = (0.101, -0.051)
    // p' = (0.5, -0.2) + 0.01 v' = (0.50101, -0.20051)
    // r = -1e3 * 0.29 / 1e-4 - 1e4 * (0.2 + 0.1 + 0.05) = -2_903_500
    // r_max(4) = 1e3 * 2 / 1e-4 + 1e4 * 4 * 0.25 = 20_010_000; R = r / r_max * 0.01
    let hm4 = HardMove::new(4, 50, 50, 100).unwrap();
    let s = [0.5, -0.2, 0.1, -0.05, 0.5, -0.2, 0.1, -0.05];
    let a = [
        0.2, 1.0, -0.1, 1.0, 0.25, 0.0, 0.05, 1.0, // second row: everything off
        0.2, 0.0, -0.1, 0.0, 0.25, 0.0, 0.05, 0.0,
    ];
    let mut next = [0.0; 8];
    let mut r = [0.0; 2];
    hm4.step(&s, &a, &mut next, &mut r);
    assert_all_close(&next[..4], &[0.50101, -0.20051, 0.101, -0.051], 1e-14);
    assert!(close(r[0], -2_903_500.0 / 20_010_000.0 * 0.01, 1e-15), "{}", r[0]);
    // all off: v' = 0.99 v = (0.099, -0.0495), p' = (0.50099, -0.200495), r = -2_900_000
    assert_all_close(&next[4..], &[0.50099, -0.200495, 0.099, -0.0495], 1e-14);
    assert!(close(r[1], -2_900_000.0 / 20_010_000.0 * 0.01, 1e-15));

    // n = 3: directions (1, 0), (-1/2, sqrt3/2), (-1/2, -sqrt3/2).
    // s = (-0.3, 0.4, -0.2, 0.25), acc = (0.1, 0.2, -0.25), all on.
    // force = (0.1 - 0.1 + 0.125, 0.1 sqrt3 + 0.125 sqrt3) = (0.125, 0.225 sqrt3)
    // v' = (-0.198 + 0.00125, 0.2475 + 0.00225 sqrt3) = (-0.19675, 0.25139711431702997)
    //   (vy' > 0.25: the dynamics are not clipped to the box)
    // p' = (-0.3019675, 0.4025139711431703)
    // r = -1e3 * 0.25 / 1e-4 - 1e4 * 0.55 = -2_505_500; r_max(3) = 20_007_500
    let hm3 = HardMove::new(3, 50, 50, 100).unwrap();
    let sqrt3 = 1.7320508075688772;
    let mut next = [0.0; 4];
    let mut r = [0.0];
    hm3.step(
        &[-0.3, 0.4, -0.2, 0.25],
        &[0.1, 1.0, 0.2, 1.0, -0.25, 1.0],
        &mut next,
        &mut r,
    );
    let vy = 0.2475 + 0.00225 * sqrt3;
    assert_all_close(&next, &[-0.3019675, 0.4 + 0.01 * vy, -0.19675, vy], 1e-14);
    assert!(next[3] > 0.25);
    assert!(close(r[0], -2_505_500.0 / 20_007_500.0 * 0.01, 1e-15));
}

#[test]
fn hard_move_reward_normalisation() {
    let hm = HardMove::new(8, 50, 50, 100).unwrap();
    // max |r| = 1e3 * (sqrt2 / 0.01)^2 + 1e4 * 8 * 0.25 = 2e7 + 2e4
    assert_eq!(hm.reward_scale(), 20_020_000.0);
    // At the grid's worst node (corner, all actuators on at |acc| = 0.25) R = -dt exactly;
    // at the origin with everything off R = 0; everywhere else on the grid |R| <= dt.
    let mut s = vec![1.0, -1.0, 0.25, -0.25];
    let mut a: Vec<f64> = (0..8)
        .flat_map(|i| [if i % 2 == 0 { 0.25 } else { -0.25 }, 1.0])
        .collect();
    let mut next = [0.0; 4];
    let mut r = [0.0];
    hm.step(&s, &a, &mut next, &mut r);
    assert!(close(r[0], -0.01, 1e-16), "{}", r[0]);
    s[..2].copy_from_slice(&[0.0, 0.0]);
    a.fill(0.0);
    hm.step(&s, &a, &mut next, &mut r);
    assert_eq!(r[0], 0.0);
}

// ---------------------------------------------------------------- hard-move protocol

/// A scripted L-shaped path: |p0| = 1, path 0.4 + 0.4 + 0.3 + 0.29 = 1.39, mu = (1 / 1.39)^2.
#[test]
fn hard_move_monitor_mu_and_success_on_scripted_path() {
    let mut m = HardMoveMonitor::new(&[0.6, 0.8, 0.0, 0.0]);
    let path = [[0.6, 0.8], [0.6, 0.4], [0.6, 0.0], [0.3, 0.0], [0.01, 0.0]];
    let mut ended = false;
    for w in path.windows(2) {
        assert!(!ended);
        ended = m.observe(&[w[0][0], w[0][1], 0.0, 0.0], &[], &[w[1][0], w[1][1], 0.0, 0.0]);
    }
    assert!(ended, "|p| = 0.01 <= 0.02 ends the episode");
    let o = m.outcome();
    assert!(o.success);
    assert_eq!(o.steps, 4);
    assert!(close(o.mu.unwrap(), 1.0 / (1.39f64 * 1.39), 1e-12), "{:?}", o.mu);
    assert!(close(o.extras["path_length"], 1.39, 1e-12));

    // Never closer than 0.021: no success, no mu.
    let mut m = HardMoveMonitor::new(&[0.5, 0.0, 0.0, 0.0]);
    assert!(!m.observe(&[0.5, 0.0, 0.0, 0.0], &[], &[0.021, 0.0, 0.0, 0.0]));
    assert!(!m.observe(&[0.021, 0.0, 0.0, 0.0], &[], &[0.0, 0.0205, 0.0, 0.0]));
    let o = m.outcome();
    assert!(!o.success);
    assert_eq!(o.mu, None);
    assert!(close(o.extras["min_distance"], 0.0205, 1e-15));
}

/// A hand-written PD controller that accelerates straight at the origin with the
/// actuators at 0 and 90 degrees (n = 8): every episode succeeds, and because the path is
/// straight mu is capped at 1.
#[test]
fn hard_move_straight_controller_succeeds_and_baseline_fails() {
    let hm = build_system("hard-move", &set(&[("actuators", "8")])).unwrap();
    assert_eq!(hm.action_dim(), 16);
    let controller = |states: &[f64], actions: &mut [f64]| {
        for (s, a) in states.chunks_exact(4).zip(actions.chunks_exact_mut(16)) {
            let (mut ax, mut ay) = (-2.0 * s[0] - 2.0 * s[2], -2.0 * s[1] - 2.0 * s[3]);
            let norm = ax.hypot(ay);
            if norm > 0.25 {
                ax *= 0.25 / norm;
                ay *= 0.25 / norm;
            }
            a.fill(0.0);
            a[0] = ax; // actuator 0 points along +x
            a[1] = 1.0;
            a[4] = ay; // actuator 2 points along +y
            a[5] = 1.0;
        }
    };
    let rep = evaluate(hm.as_ref(), &controller, 100, 7);
    assert_eq!(rep.episodes, 100);
    assert_eq!(
        rep.successes,
        100,
        "{:?}",
        rep.outcomes.iter().find(|o| !o.success)
    );
    assert_eq!(rep.success_rate, 1.0);
    assert!(close(rep.mu, 1.0, 1e-9), "mu {}", rep.mu);
    assert!(rep
        .outcomes
        .iter()
        .all(|o| o.steps < 1000 && o.extras["final_distance"] <= 0.02));

    let base = baseline_policy(hm.as_ref());
    let rep = evaluate(hm.as_ref(), &base, 100, 7);
    assert_eq!(rep.successes, 0);
    assert_eq!(rep.success_rate, 0.0);
    assert_eq!(rep.mu, 0.0);
    assert!(rep.outcomes.iter().all(|o| o.steps == 1000 && o.mu.is_none()));
}

// ---------------------------------------------------------------- catch-point

#[test]
fn catch_point_steps_match_hand_computation() {
    let cp = CatchPoint::new(40, 100).unwrap();
    // Row 0, move with h = pi/2 from s = (0.3, -0.4, 0.2, 0.1):
    //   v' = 0.75 (0.2, 0.1) + 0.05 * 2 (0, 1) = (0.15, 0.175)
    //   d' = (0.3 + 0.0075, -0.4 + 0.00875) = (0.3075, -0.39125)
    //   r = -(0.09 + 0.16) - 0.05 (0.04 + 0.01) = -0.2525, R = -0.012625
    // Row 1, catch at the same state (|d| = 0.5 > 0.05): d' = d, v' = 0,
    //   r = -0.2525 - 1 = -1.2525, R = -0.062625
    // Row 2, catch at d = (0.03, -0.02), v = (0.1, 0) (|d| = 0.036 <= 0.05):
    //   r = -(0.0009 + 0.0004) - 0.05 * 0.01 + 2 = 1.9982, R = 0.09991
    // Row 3, move with h = pi from (0, 0, 0, 0): v' = (-0.1, 0), d' = (-0.005, 0), R = 0
    let s = [
        0.3, -0.4, 0.2, 0.1, 0.3, -0.4, 0.2, 0.1, 0.03, -0.02, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0,
    ];
    let a = [PI / 2.0, 0.0, PI / 2.0, 1.0, 0.0, 1.0, PI, 0.0];
    let mut next = [0.0; 16];
    let mut r = [0.0; 4];
    cp.step(&s, &a, &mut next, &mut r);
    assert_all_close(&next[..4], &[0.3075, -0.39125, 0.15, 0.175], 1e-15);
    assert_all_close(&next[4..8], &[0.3, -0.4, 0.0, 0.0], 0.0);
    assert_all_close(&next[8..12], &[0.03, -0.02, 0.0, 0.0], 0.0);
    assert_all_close(&next[12..], &[-0.005, 0.0, -0.1, 0.0], 1e-15);
    assert_all_close(&r, &[-0.012625, -0.062625, 0.09991, 0.0], 1e-15);
}

#[test]
fn catch_point_monitor_counts_attempts_and_stops_after_ten_failures() {
    let (mv, catch) = ([0.0, 0.0], [0.0, 1.0]);
    // Three misses at |d| = 0.06, one move, then a catch at |d| = 0.04: mu = 1/4.
    let mut m = CatchPointMonitor::default();
    let far = [0.06, 0.0, 0.0, 0.0];
    let near = [0.0, 0.04, 0.0, 0.0];
    for _ in 0..3 {
        assert!(!m.observe(&far, &catch, &far));
    }
    assert!(!m.observe(&far, &mv, &near));
    assert!(m.observe(&near, &catch, &near));
    let o = m.outcome();
    assert!(o.success);
    assert_eq!(o.steps, 5);
    assert_eq!(o.mu, Some(0.25));
    assert_eq!(o.extras["catch_attempts"], 4.0);
    assert_eq!(o.extras["failed_catches"], 3.0);

    // Ten misses end the episode as a failure.
    let mut m = CatchPointMonitor::default();
    for k in 1..=10 {
        let ended = m.observe(&far, &catch, &far);
        assert_eq!(ended, k == 10, "attempt {k}");
    }
    let o = m.outcome();
    assert!(!o.success);
    assert_eq!(o.mu, None);
    assert_eq!(o.extras["failed_catches"], 10.0);

    // Through evaluate: always catching fails in exactly 10 steps unless d0 is already
    // inside the catch radius.
    let cp = CatchPoint::new(40, 100).unwrap();
    let always_catch = |s: &[f64], a: &mut [f64]| {
        for a in a.chunks_exact_mut(2) {
            a.copy_from_slice(&[0.0, 1.0]);
        }
        assert_eq!(s.len() * 2, a.len() * 4);
    };
    let rep = evaluate(&cp, &always_catch, 50, 3);
    for o in &rep.outcomes {
        if o.success {
            assert_eq!((o.steps, o.mu), (1, Some(1.0)));
        } else {
            assert_eq!(o.steps, 10);
            assert_eq!(o.extras["catch_attempts"], 10.0);
        }
    }
}

/// Heading straight at the target and catching once within 0.045 succeeds at the first
/// attempt from every initial state; the baseline (move towards +x) never catches.
#[test]
fn catch_point_chaser_succeeds_and_baseline_fails() {
    let cp = build_system("catch-point", &BTreeMap::new()).unwrap();
    let chaser = |states: &[f64], actions: &mut [f64]| {
        for (s, a) in states.chunks_exact(4).zip(actions.chunks_exact_mut(2)) {
            if s[0].hypot(s[1]) <= 0.045 {
                a.copy_from_slice(&[0.0, 1.0]);
            } else {
                a.copy_from_slice(&[(-s[1]).atan2(-s[0]).rem_euclid(2.0 * PI), 0.0]);
            }
        }
    };
    let rep = evaluate(cp.as_ref(), &chaser, 100, 11);
    assert_eq!(rep.successes, 100);
    assert_eq!(rep.mu, 1.0);
    assert_eq!(rep.extras["catch_attempts"], 1.0);
    assert!(rep.outcomes.iter().all(|o| o.steps < 400));

    let base = baseline_policy(cp.as_ref());
    let brep = evaluate(cp.as_ref(), &base, 100, 11);
    assert_eq!(brep.successes, 0);
    assert!(brep.outcomes.iter().all(|o| o.steps == 400));
    assert_eq!(brep.extras["catch_attempts"], 0.0);
    assert!(
        rep.extras["return"] > brep.extras["return"],
        "chasing beats drifting away"
    );
}

// ---------------------------------------------------------------- registry and evaluate

#[test]
fn parameter_errors_are_one_line() {
    type Case = (&'static str, Vec<(&'static str, &'static str)>, &'static str);
    let cases: [Case; 6] = [
        ("hard-move", vec![("actuators", "2")], "degenerate"),
        ("hard-move", vec![("actuators", "40")], "out of range 3..=32"),
        ("hard-move", vec![("actuators", "1")], "out of range 3..=32"),
        ("hard-move", vec![("foo", "1")], "unknown parameter 'foo'"),
        ("catch-point", vec![("state_nodes", "1")], "out of range"),
        ("hard-mvoe", vec![], "known: hard-move, catch-point"),
    ];
    for (name, kv, want) in cases {
        let e = build_system(name, &set(&kv)).err().expect("must fail").0;
        assert!(e.contains(want), "{name} {kv:?}: {e}");
        assert!(!e.contains('\n'), "{e}");
    }
    let hm = build_system("hard-move", &set(&[("actuators", "12"), ("pos_nodes", "80")])).unwrap();
    assert_eq!(hm.name(), "hard-move");
    assert_eq!(hm.state_grids()[0].len(), 80);
    assert_eq!(hm.state_grids()[2].len(), 50);
    assert_eq!(hm.action_grids()[0].len(), 100);
    assert_eq!(hm.action_dim(), 24);
    assert_eq!(hm.gamma(), 0.99);
    // Positions default to an odd count, so a node sits on the goal.
    let hm = build_system("hard-move", &set(&[])).unwrap();
    let x = &hm.state_grids()[0];
    assert_eq!((x.len(), hm.state_grids()[2].len()), (51, 50));
    assert_eq!(x.node(25), 0.0);
    let hm = build_system("hard-move", &set(&[("state_nodes", "17")])).unwrap();
    assert_eq!(hm.state_grids()[1].len(), 17);
}

#[test]
fn evaluate_is_deterministic_and_independent_of_batch_size() {
    let cp = CatchPoint::new(40, 100).unwrap();
    // A state-dependent policy that sometimes catches too early.
    let policy = |states: &[f64], actions: &mut [f64]| {
        for (s, a) in states.chunks_exact(4).zip(actions.chunks_exact_mut(2)) {
            let d = s[0].hypot(s[1]);
            let mode = if d <= 0.12 && s[2] > 0.0 { 1.0 } else { 0.0 };
            a.copy_from_slice(&[(-s[1]).atan2(-s[0]).rem_euclid(2.0 * PI) + 0.3, mode]);
        }
    };
    let a = evaluate(&cp, &policy, 30, 5);
    let b = evaluate(&cp, &policy, 30, 5);
    assert_eq!(a, b);
    let c = evaluate(&cp, &policy, 30, 6);
    assert_ne!(a.outcomes, c.outcomes);
    // The first 10 episodes of a 30-episode run are the same as a 10-episode run.
    let small = evaluate(&cp, &policy, 10, 5);
    assert_eq!(small.outcomes[..], a.outcomes[..10]);
    assert_eq!(a.episodes, 30);
    assert!(
        a.successes > 0 && a.successes < 30,
        "the test policy should mix outcomes"
    );
}

#[test]
fn rollout_trajectory_follows_step() {
    let hm = HardMove::new(4, 50, 50, 100).unwrap();
    // Actuator 0 always on at 0.25: vx_k = 0.25 * 0.01 * (1 - 0.99^k) / 0.01.
    let push = |_s: &[f64], a: &mut [f64]| {
        a.fill(0.0);
        a[0] = 0.25;
        a[1] = 1.0;
    };
    let traj = rollout(&hm, &push, &[0.0, 0.0, 0.0, 0.0], 3);
    assert_eq!(traj.len(), 4);
    assert_eq!(traj[0], vec![0.0; 4]);
    for (k, s) in traj.iter().enumerate() {
        let vx = 0.25 * (1.0 - 0.99f64.powi(k as i32));
        assert!(close(s[2], vx, 1e-15), "step {k}: {}", s[2]);
    }
    // x_3 = 0.01 (v1 + v2 + v3) = 0.01 * 0.0025 * (1 + 1.99 + 2.9701)
    assert!(close(traj[3][0], 0.01 * 0.0025 * 5.9601, 1e-16));
}
