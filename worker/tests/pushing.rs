//! Planar pushing: each contact mode (sticking, sliding up, sliding down, separation) and
//! the face switch against velocities computed by hand from SYSTEMS.md, the s_theta wrap,
//! and the protocol.

mod common;

use std::f64::consts::{FRAC_PI_2, PI};

use common::*;
use tt::rng::Rng;
use worker::systems::pushing;
use worker::System;

// ---------------------------------------------------------------- pushing

/// Hand formulas of SYSTEMS.md for the contact quantities at p_x = -0.065.
struct Contact {
    gt: f64,
    gb: f64,
    q: [[f64; 2]; 2],
    k: f64,
}

fn contact(c: f64, py: f64) -> Contact {
    let (mu, px) = (0.3, -0.065);
    let c2 = c * c;
    let den = c2 + px * px + py * py;
    Contact {
        gt: (mu * c2 - px * py + mu * px * px) / (c2 + py * py - mu * px * py),
        gb: (-mu * c2 - px * py - mu * px * px) / (c2 + py * py + mu * px * py),
        q: [
            [(c2 + px * px) / den, px * py / den],
            [px * py / den, (c2 + py * py) / den],
        ],
        k: 1.0 / den,
    }
}

/// R(angle) Q w.
fn slider_velocity(ct: &Contact, angle: f64, w: [f64; 2]) -> [f64; 2] {
    let b = [
        ct.q[0][0] * w[0] + ct.q[0][1] * w[1],
        ct.q[1][0] * w[0] + ct.q[1][1] * w[1],
    ];
    [
        angle.cos() * b[0] - angle.sin() * b[1],
        angle.sin() * b[0] + angle.cos() * b[1],
    ]
}

fn pushing_sys() -> pushing::Pushing {
    pushing::Pushing::new(100, 50)
}

#[test]
fn pushing_limit_surface_constant() {
    let c = pushing_sys().c();
    let exact = 0.06 * (2f64.sqrt() + (1.0 + 2f64.sqrt()).ln()) / 3.0;
    close(c, exact, 1e-6, "c");
    close(c / 0.06, 0.7652, 1e-4, "c / r_s");
}

#[test]
fn pushing_sticking_by_hand() {
    let sys = pushing_sys();
    let ct = contact(sys.c(), 0.02);
    assert!(ct.gb * 0.05 <= 0.01 && 0.01 <= ct.gt * 0.05, "the case sticks");
    let s = [0.1, -0.2, 0.3, -0.065, 0.02, 0.0];
    let (next, _) = step(&sys, &s, &[0.0, 0.05, 0.01]);
    let v = slider_velocity(&ct, 0.3, [0.05, 0.01]);
    let th_dot = ct.k * (-0.02 * 0.05 + -0.065 * 0.01);
    let dt = 0.025;
    let expect = [
        0.1 + dt * v[0],
        -0.2 + dt * v[1],
        0.3 + dt * th_dot,
        -0.065,
        0.02,
        0.0,
    ];
    close_all(&next, &expect, 1e-13, "sticking");
    let mut o = [0.0; 6];
    assert_eq!(
        sys.transition(&s, &[0.0, 0.05, 0.01], &mut o),
        pushing::Mode::Sticking
    );
}

#[test]
fn pushing_sliding_up_and_down_by_hand() {
    let sys = pushing_sys();
    let ct = contact(sys.c(), 0.0);
    let dt = 0.025;
    // p_y = 0: gamma_t = -gamma_b = mu (c^2 + P^2) / c^2; Q = diag(1, c^2/(c^2 + P^2)).
    let c2 = sys.c() * sys.c();
    close(
        ct.gt,
        0.3 * (c2 + 0.065 * 0.065) / c2,
        1e-14,
        "gamma_t at p_y = 0",
    );
    close(ct.gb, -ct.gt, 1e-14, "gamma_b at p_y = 0");
    for (vt, g, mode) in [
        (0.1f64, ct.gt, pushing::Mode::SlidingUp),
        (-0.1, ct.gb, pushing::Mode::SlidingDown),
    ] {
        assert!(vt.abs() > ct.gt * 0.02);
        let s = [0.0, 0.0, 0.0, -0.065, 0.0, 0.0];
        let mut o = [0.0; 6];
        assert_eq!(sys.transition(&s, &[0.0, 0.02, vt], &mut o), mode);
        // Slider velocity Q (v_n, g v_n) at s_theta = 0, face 0.
        let vy = c2 / (c2 + 0.065 * 0.065) * g * 0.02;
        let th_dot = ct.k * (-0.0 + g * -0.065) * 0.02;
        let expect = [dt * 0.02, dt * vy, dt * th_dot, -0.065, dt * (vt - g * 0.02), 0.0];
        close_all(&o, &expect, 1e-13, &format!("{mode:?}"));
    }
    // A general p_y, rotated: sliding down at p_y = -0.03, s_theta = -1, face 3.
    let ct = contact(sys.c(), -0.03);
    let s = [0.2, 0.3, -1.0, -0.062, -0.03, 3.0];
    let (next, _) = step(&sys, &s, &[3.0, 0.08, -0.1]);
    assert!(-0.1 < ct.gb * 0.08);
    let v = slider_velocity(&ct, -1.0 + 3.0 * FRAC_PI_2, [0.08, ct.gb * 0.08]);
    let th_dot = ct.k * (0.03 + ct.gb * -0.065) * 0.08;
    let expect = [
        0.2 + dt * v[0],
        0.3 + dt * v[1],
        -1.0 + dt * th_dot,
        -0.062,
        -0.03 + dt * (-0.1 - ct.gb * 0.08),
        3.0,
    ];
    close_all(&next, &expect, 1e-13, "rotated sliding down");
}

#[test]
fn pushing_separation_by_hand() {
    let sys = pushing_sys();
    let dt = 0.025;
    // Not touching (|p_x + 0.065| = 0.015 > 0.005): slider still, pusher moves.
    let s = [0.1, 0.2, 0.5, -0.08, 0.01, 2.0];
    let mut o = [0.0; 6];
    assert_eq!(
        sys.transition(&s, &[2.0, 0.05, -0.04], &mut o),
        pushing::Mode::Separated
    );
    close_all(
        &o,
        &[0.1, 0.2, 0.5, -0.08 + dt * 0.05, 0.01 - dt * 0.04, 2.0],
        1e-15,
        "separated",
    );
    // A fast approach is clamped at the face: -0.071 + 0.025 * 0.5 > -0.065.
    let s = [0.0, 0.0, 0.0, -0.071, 0.0, 0.0];
    sys.transition(&s, &[0.0, 0.5, 0.0], &mut o);
    assert_eq!(o[3], -0.065);
    // Just inside the tolerance (|p_x + 0.065| = 0.004) counts as touching.
    let s = [0.0, 0.0, 0.0, -0.069, 0.0, 0.0];
    assert_eq!(
        sys.transition(&s, &[0.0, 0.05, 0.0], &mut o),
        pushing::Mode::Sticking
    );
    assert_eq!(o[3], -0.069, "the pusher rests on the face while in contact");
}

#[test]
fn pushing_face_switch_by_hand() {
    let sys = pushing_sys();
    let dt = 0.025;
    // Face 0 -> 1, pushing straight at p_y = 0: Q (v_n, 0) = (v_n, 0), rotated by
    // beta = pi/2 (s_theta = 0) to (0, v_n).
    let s = [0.1, 0.0, 0.0, -0.065, 0.0, 0.0];
    let (next, rew) = step(&sys, &s, &[1.0, 0.04, 0.0]);
    close_all(&next, &[0.1, dt * 0.04, 0.0, -0.065, 0.0, 1.0], 1e-15, "switched");
    let pos = (0.1 + (0.01f64 + (dt * 0.04).powi(2)).sqrt()) / 2.0 / (0.5 * 0.01);
    close(
        rew[0],
        -(0.5 * pos + 0.0 + 1.0) * dt,
        1e-13,
        "reward with switch penalty",
    );
    // The same push keeping face 0: no penalty, the slider moves along +x.
    let (next, rew) = step(&sys, &s, &[0.0, 0.04, 0.0]);
    close_all(
        &next,
        &[0.1 + dt * 0.04, 0.0, 0.0, -0.065, 0.0, 0.0],
        1e-15,
        "kept",
    );
    let pos = (0.1 + 0.1 + dt * 0.04) / 2.0 / (0.5 * 0.01);
    close(rew[0], -0.5 * pos * dt, 1e-13, "reward without penalty");
    // Orientation term: |s_theta| = 0.2 -> ori = 0.2 / (0.01 pi) (separated, still).
    let s = [0.0, 0.0, 0.2, -0.09, 0.0, 2.0];
    let (_, rew) = step(&sys, &s, &[2.0, 0.0, 0.0]);
    close(rew[0], -0.5 * 0.2 / (0.01 * PI) * dt, 1e-13, "orientation reward");
}

#[test]
fn pushing_wraps_s_theta() {
    let sys = pushing_sys();
    let ct = contact(sys.c(), -0.01);
    assert!(ct.gb * 0.1 <= 0.0 && 0.0 <= ct.gt * 0.1, "sticks");
    let th_dot = ct.k * (0.01 * 0.1);
    let s = [0.0, 0.0, PI - 0.001, -0.065, -0.01, 0.0];
    let (next, _) = step(&sys, &s, &[0.0, 0.1, 0.0]);
    assert!(PI - 0.001 + 0.025 * th_dot > PI);
    close(next[2], PI - 0.001 + 0.025 * th_dot - 2.0 * PI, 1e-13, "wrapped");
}

#[test]
fn pushing_protocol_baseline_and_monitor() {
    let sys = pushing_sys();
    assert_eq!(sys.episodes(), 1000);
    assert_eq!(sys.horizon(), 2000);
    assert_eq!(sys.state_grids()[5].nodes(), [0.0, 1.0, 2.0, 3.0]);
    assert_eq!(sys.action_grids()[0].nodes(), [0.0, 1.0, 2.0, 3.0]);
    let px = sys.state_grids()[3].nodes();
    assert!(px.windows(2).all(|w| w[1] > w[0]) && px.len() == 100);
    let mut rng = Rng::new(4);
    let mut faces = [0usize; 4];
    for _ in 0..400 {
        let s = sys.initial_state(&mut rng);
        assert!(s[0].abs() <= 0.4 && s[1].abs() <= 0.4 && (-PI..PI).contains(&s[2]));
        assert_eq!(s[3], -0.065);
        assert!(s[4].abs() <= 0.04);
        faces[s[5] as usize] += 1;
        // Baseline: keep the face, zero velocity: nothing moves, no switch penalty.
        let mut a = [9.0; 3];
        sys.baseline_action(&s, &mut a);
        assert_eq!(a, [s[5], 0.0, 0.0]);
        let (next, _) = step(&sys, &s, &a);
        close_all(&next, &s, 1e-15, "baseline keeps the state");
    }
    assert!(faces.iter().all(|&f| f > 50), "{faces:?}");
    let run = |end: [f64; 3]| {
        let mut m = sys.monitor(&[0.3, 0.3, 1.0, -0.065, 0.0, 0.0]);
        for t in 0..2000 {
            let n = if t == 1999 { end } else { [0.3, 0.3, 1.0] };
            m.observe(&[0.0; 6], &[0.0; 3], &[n[0], n[1], n[2], -0.065, 0.0, 0.0]);
        }
        m.outcome().success
    };
    assert!(run([0.02, -0.029, 0.25]));
    assert!(!run([0.031, 0.0, 0.0]));
    assert!(!run([0.0, 0.0, 0.27]), "15 deg = 0.2618 rad");
}
