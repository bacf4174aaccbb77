//! The noise models of stochastic TTPI (hard-move actuator failures, point-mass gusts)
//! against hand-computed steps, and the evaluation under noise: deterministic per seed,
//! with the noise frequencies the probabilities say.

use std::collections::BTreeMap;

use worker::rollout::evaluate;
use worker::systems::build_system;
use worker::System;

fn sys(name: &str, pairs: &[(&str, &str)]) -> Box<dyn System> {
    let m: BTreeMap<String, String> = pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    build_system(name, &m).unwrap()
}

#[test]
fn hard_move_failure_removes_the_force_but_not_the_cost() {
    let hm = sys("hard-move", &[("actuators", "4"), ("fail_prob", "0.25")]);
    assert_eq!(hm.noise_dim(), 4);
    assert_eq!(hm.noise_probabilities(), vec![vec![0.75, 0.25]; 4]);
    assert_eq!(hm.noise_slots(), vec![2, 4, 6, 8]);
    let s = [0.5, -0.2, 0.1, -0.05];
    // Actuators 0 (+x) and 1 (+y) on at 0.2 and 0.1.
    let a = [0.2, 1.0, 0.1, 1.0, 0.0, 0.0, 0.0, 0.0];
    let (mut n0, mut r0) = ([0.0; 4], [0.0]);
    hm.step(&s, &a, &mut n0, &mut r0);
    let (mut n1, mut r1) = ([0.0; 4], [0.0]);
    hm.step_noisy(&s, &a, &[0.0; 4], &mut n1, &mut r1);
    assert_eq!((n0, r0), (n1, r1), "no failure is the nominal step");
    // Actuator 0 fails: vx' = 0.99 * 0.1 (no force), vy' = 0.99 * -0.05 + 0.01 * 0.1.
    hm.step_noisy(&s, &a, &[1.0, 0.0, 0.0, 0.0], &mut n1, &mut r1);
    let want = [0.5 + 0.01 * 0.099, -0.2 + 0.01 * -0.0485, 0.099, -0.0485];
    for (g, w) in n1.iter().zip(&want) {
        assert!((g - w).abs() < 1e-12, "{n1:?} vs {want:?}");
    }
    assert_eq!(r1, r0, "the command is paid whether or not it acts");
    // Without fail_prob the system has no noise.
    assert_eq!(sys("hard-move", &[]).noise_dim(), 0);
    let bad = build_system("hard-move", &[("fail_prob".to_string(), "1".to_string())].into());
    assert!(bad.err().unwrap().0.contains("fail_prob"));
}

#[test]
fn point_mass_gusts_add_to_the_commanded_velocity() {
    let pm = sys("point-mass", &[("gust_prob", "0.4"), ("gust_speed", "0.2")]);
    assert_eq!(pm.noise_probabilities(), vec![vec![0.2, 0.6, 0.2]; 2]);
    assert_eq!(pm.noise_slots(), vec![1, 2]);
    let (s, a) = ([0.3, 0.5], [0.1, -0.05]);
    let (mut n0, mut r0) = ([0.0; 2], [0.0]);
    pm.step(&s, &a, &mut n0, &mut r0);
    let (mut n1, mut r1) = ([0.0; 2], [0.0]);
    pm.step_noisy(&s, &a, &[1.0, -1.0], &mut n1, &mut r1);
    assert!((n1[0] - (0.3 + 0.01 * 0.3)).abs() < 1e-12 && (n1[1] - (0.5 + 0.01 * -0.25)).abs() < 1e-12);
    assert_eq!(r1, r0);
    pm.step_noisy(&s, &a, &[0.0, 0.0], &mut n1, &mut r1);
    assert_eq!(n1, n0);
}

/// Thrust along +x with actuator 0 only.
fn push_x(_states: &[f64], actions: &mut [f64]) {
    for a in actions.chunks_exact_mut(8) {
        a.fill(0.0);
        a[0] = 0.25;
        a[1] = 1.0;
    }
}

#[test]
fn evaluation_under_noise_is_deterministic_and_follows_the_probabilities() {
    let det = sys("hard-move", &[("actuators", "4")]);
    let noisy = sys("hard-move", &[("actuators", "4"), ("fail_prob", "0.3")]);
    let a = evaluate(noisy.as_ref(), &push_x, 20, 5);
    let b = evaluate(noisy.as_ref(), &push_x, 20, 5);
    assert_eq!(a, b, "same seed, same noise");
    let c = evaluate(noisy.as_ref(), &push_x, 20, 6);
    assert_ne!(a.outcomes, c.outcomes);
    // Same initial states as the nominal run (the noise has its own stream), but the
    // failures slow the push: with p = 0.3 the mean force is 0.7 of the nominal one, so
    // over a full episode (1000 steps, the goal missed) the path is about 0.7 as long
    // (its relative spread over the episode's failures is ~2 %).
    let d = evaluate(det.as_ref(), &push_x, 20, 5);
    let full = |r: &worker::rollout::EvalReport| -> Vec<(usize, f64)> {
        r.outcomes
            .iter()
            .enumerate()
            .filter(|(_, o)| o.steps == 1000)
            .map(|(i, o)| (i, o.extras["path_length"]))
            .collect()
    };
    let (fa, fd) = (full(&a), full(&d));
    assert!(!fa.is_empty());
    for (i, pa) in &fa {
        let pd = fd
            .iter()
            .find(|(j, _)| j == i)
            .map(|x| x.1)
            .expect("nominal run is full too");
        let ratio = pa / pd;
        assert!((ratio - 0.7).abs() < 0.1, "episode {i}: path ratio {ratio}");
    }
}
