//! The box guard against hand-computed Hard-Move(8) steps.

use worker::guard::BoxGuard;
use worker::systems::hard_move::HardMove;
use worker::System;

/// Hard-Move(8) action with actuators 0 (+x), 1 (45 deg) and 7 (-45 deg) on at `acc`,
/// the others off: ax = acc (1 + 2 cos 45), ay = 0.
fn push_x(acc: f64) -> Vec<f64> {
    let mut a = vec![0.0; 16];
    for i in [0, 1, 7] {
        a[2 * i] = acc;
        a[2 * i + 1] = 1.0;
    }
    a
}

fn next_vx(sys: &dyn System, s: &[f64], a: &[f64]) -> f64 {
    let mut n = vec![0.0; 4];
    let mut r = vec![0.0; 1];
    sys.step(s, a, &mut n, &mut r);
    n[2]
}

#[test]
fn guard_shrinks_pushes_out_of_the_box_and_keeps_the_rest() {
    let sys = HardMove::new(8, 11, 11, 11).unwrap();
    let guard = BoxGuard::new(&sys);
    let states = [
        [0.0, 0.0, 0.25, 0.0], // at the edge: vx' = 0.2475 + 0.01 * 0.6036 > 0.25
        [0.5, -0.5, 0.0, 0.1], // inside, far from the edge: unchanged
        [0.0, 0.0, 0.30, 0.0], // outside already: vx' = 0.297 + 0.006 > 0.30 moves out
        [0.0, 0.0, 0.25, 0.0], // at the edge with a weak push: vx' = 0.2475 + 0.0012 inside
    ];
    let greedy = [push_x(0.25), push_x(0.25), push_x(0.25), push_x(0.05)];
    let flat_s: Vec<f64> = states.concat();
    let mut actions: Vec<f64> = greedy.concat();
    guard.apply(&sys, &flat_s, &mut actions);

    // Row 0: 0.2475 + 0.0060355 lambda <= 0.25 needs lambda <= 0.4142; the largest of
    // 0.8^k is 0.8^4 = 0.4096. Switches keep the policy's choice.
    let lambda = 0.8f64.powi(4);
    for k in 0..8 {
        assert!(
            (actions[2 * k] - lambda * greedy[0][2 * k]).abs() < 1e-12,
            "row 0 acc {k}"
        );
        assert_eq!(actions[2 * k + 1], greedy[0][2 * k + 1], "row 0 switch {k}");
    }
    assert!(next_vx(&sys, &states[0], &actions[0..16]) <= 0.25);
    // Row 1 and row 3: unchanged.
    assert_eq!(&actions[16..32], &greedy[1][..]);
    assert_eq!(&actions[48..64], &greedy[3][..]);
    // Row 2: 0.297 + 0.0060355 lambda <= 0.30 needs lambda <= 0.497: again 0.8^4.
    for k in 0..8 {
        assert!(
            (actions[32 + 2 * k] - lambda * greedy[2][2 * k]).abs() < 1e-12,
            "row 2 acc {k}"
        );
    }
    assert!(next_vx(&sys, &states[2], &actions[32..48]) <= 0.30);

    // Each state is guarded alone: one at a time gives the same actions.
    for (p, s) in states.iter().enumerate() {
        let mut a = greedy[p].clone();
        guard.apply(&sys, s, &mut a);
        assert_eq!(&a[..], &actions[p * 16..(p + 1) * 16], "row {p} alone");
    }
}
