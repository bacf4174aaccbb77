//! The benchmark systems of SYSTEMS.md.
//!
//! Each system lives in its own file and exposes `specs()` (its `--set` keys with defaults
//! and help) and `build(&Params)` (the system, after range checks); `point_mass.rs` holds
//! two systems and exposes `specs_vel/build_vel` and `specs_acc/build_acc`.
//!
//! (This branch declares only point-mass, point-mass-acc, pendulum, cart-pole, pivoting
//! and pushing; the registry by name is merged in from the branch that writes it.)

use crate::system::{EpisodeMonitor, EpisodeOutcome, Params, SystemError};

pub mod cart_pole;
pub mod pendulum;
pub mod pivoting;
pub mod point_mass;
pub mod pushing;

/// Reads an integer node-count parameter and checks it (shared by the system files).
pub(crate) fn nodes_param(p: &Params, key: &str) -> Result<usize, SystemError> {
    let v = p.int(key);
    crate::system::check_int_range(key, v, 2, 100_000)?;
    Ok(v as usize)
}

/// Reads a float parameter and checks `lo < value <= hi` (one-line error otherwise).
pub(crate) fn positive_param(p: &Params, key: &str, hi: f64) -> Result<f64, SystemError> {
    let v = p.float(key);
    if !(v > 0.0 && v <= hi) {
        return Err(SystemError(format!(
            "parameter '{key}' = {v} is out of range (0, {hi}]"
        )));
    }
    Ok(v)
}

/// Wraps an angle into [-pi, pi) (periodic state variables). O(1).
pub(crate) fn wrap_pi(theta: f64) -> f64 {
    use std::f64::consts::PI;
    let y = (theta + PI).rem_euclid(2.0 * PI) - PI;
    // rem_euclid can round up to exactly 2 pi for tiny negative inputs.
    if y >= PI {
        -PI
    } else {
        y
    }
}

/// A monitor for protocols whose success is a condition that must hold over the final
/// `window` steps of a full-horizon episode (window 1: "at the end"). The episode never
/// ends early; `test(state, next)` is applied to each transition. No metric (mu = None):
/// these systems' protocols define none. Cost: O(test) per step, nothing allocated.
pub(crate) struct HoldMonitor<F> {
    test: F,
    horizon: usize,
    window: usize,
    steps: usize,
    run: usize,
}

impl<F: Fn(&[f64], &[f64]) -> bool + Send> HoldMonitor<F> {
    /// A monitor for an episode of `horizon` steps that succeeds when `test` held for the
    /// last `window` transitions.
    pub(crate) fn new(horizon: usize, window: usize, test: F) -> Self {
        HoldMonitor {
            test,
            horizon,
            window: window.max(1),
            steps: 0,
            run: 0,
        }
    }
}

impl<F: Fn(&[f64], &[f64]) -> bool + Send> EpisodeMonitor for HoldMonitor<F> {
    fn observe(&mut self, state: &[f64], _action: &[f64], next: &[f64]) -> bool {
        self.steps += 1;
        if (self.test)(state, next) {
            self.run += 1;
        } else {
            self.run = 0;
        }
        false
    }

    fn outcome(&self) -> EpisodeOutcome {
        EpisodeOutcome {
            // An episode cut short (fewer steps than the horizon) has not shown the hold.
            success: self.steps >= self.horizon && self.run >= self.window,
            mu: None,
            steps: self.steps,
            extras: Default::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_stays_in_range_and_keeps_the_angle() {
        use std::f64::consts::PI;
        for &t in &[-10.0, -PI, -1e-17, 0.0, 3.0, PI, 7.0, 100.0] {
            let w = wrap_pi(t);
            assert!((-PI..PI).contains(&w), "{t} -> {w}");
            let turns = (w - t) / (2.0 * PI);
            assert!((turns - turns.round()).abs() < 1e-12, "{t} -> {w}");
        }
        assert!((wrap_pi(PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert_eq!(wrap_pi(PI), -PI);
    }

    #[test]
    fn hold_monitor_needs_the_full_final_window() {
        // test: next[0] <= 1. Horizon 5, window 2.
        let run = |xs: &[f64]| {
            let mut m = HoldMonitor::new(5, 2, |_s: &[f64], n: &[f64]| n[0] <= 1.0);
            for &x in xs {
                assert!(!m.observe(&[0.0], &[], &[x]));
            }
            m.outcome()
        };
        assert!(run(&[5.0, 5.0, 5.0, 0.5, 0.5]).success);
        assert!(!run(&[0.5, 0.5, 0.5, 5.0, 0.5]).success);
        // Cut short: not a success even though the last two held.
        assert!(!run(&[5.0, 0.5, 0.5]).success);
        assert_eq!(run(&[5.0, 0.5, 0.5]).steps, 3);
        assert_eq!(run(&[0.5; 5]).mu, None);
    }
}
