//! The benchmark systems of SYSTEMS.md and the registry that builds them by name.
//!
//! Each system lives in its own file and exposes two functions: `specs()` (its `--set`
//! keys with defaults and help) and `build(&Params)` (the system, after range checks).
//! [`registry`] lists them (the built-in ones, then those a program added with
//! [`register`]); [`build_system`] resolves `key=value` strings and builds one.

use std::collections::BTreeMap;
use std::sync::RwLock;

use crate::system::{EpisodeMonitor, EpisodeOutcome, ParamSpec, Params, System, SystemError};

/// Defines `fn step_lanes(states, actions, next, reward)`: the module's
/// `#[inline(always)] fn step_blocks` of the same signature, compiled for AVX-512 or AVX2
/// where the CPU has them and portable elsewhere. With plain IEEE operations (Rust never fuses a
/// multiply-add) both builds give the same bits, which each user tests with
/// `assert_lanes_agree`; the macro keeps the one `unsafe` dispatch in one place.
macro_rules! step_with_lanes {
    () => {
        fn step_lanes(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
            #[cfg(target_arch = "x86_64")]
            {
                if $crate::systems::has_avx512() {
                    // SAFETY: the CPU has the features (checked just above).
                    return unsafe { step_avx512(states, actions, next, reward) };
                }
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: the CPU has AVX2 (checked just above).
                    return unsafe { step_avx2(states, actions, next, reward) };
                }
            }
            step_blocks(states, actions, next, reward)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512dq,avx512vl")]
        unsafe fn step_avx512(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
            step_blocks(states, actions, next, reward)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        unsafe fn step_avx2(states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
            step_blocks(states, actions, next, reward)
        }
    };
}

/// Whether the CPU has the AVX-512 subsets the 8-lane builds of the steps enable
/// (`avx512f,avx512dq,avx512vl`: e.g. AMD Zen 4 and 5, Intel since Skylake-SP).
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx512() -> bool {
    std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512dq")
        && std::is_x86_feature_detected!("avx512vl")
}

/// A step function's signature (`states`, `actions`, `next`, `reward`).
#[cfg(test)]
pub(crate) type StepFn = fn(&[f64], &[f64], &mut [f64], &mut [f64]);

/// Asserts that `portable` and `lanes` (`step_with_lanes!`) give the same bits on the
/// rows of `states` (`sd` numbers each) and `actions`, and that every reward is finite
/// and at most 0; policy files must not depend on the CPU.
#[cfg(test)]
pub(crate) fn assert_lanes_agree(
    portable: StepFn,
    lanes: StepFn,
    states: &[f64],
    actions: &[f64],
    sd: usize,
) {
    let n = states.len() / sd;
    let (mut n1, mut r1) = (vec![0.0; sd * n], vec![0.0; n]);
    portable(states, actions, &mut n1, &mut r1);
    let (mut n2, mut r2) = (vec![0.0; sd * n], vec![0.0; n]);
    lanes(states, actions, &mut n2, &mut r2);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&n1), bits(&n2), "next states, {n} rows");
    assert_eq!(bits(&r1), bits(&r2), "rewards, {n} rows");
    assert!(r1.iter().all(|r| r.is_finite() && *r <= 0.0), "rewards {r1:?}");
}

pub mod cart_pole;
pub mod catch_point;
pub mod hard_move;
pub mod pendulum;
pub mod pivoting;
pub mod point_mass;
pub mod pushing;
pub mod trig;

/// One registered system: its name, a one-line summary, its parameters and its builder.
#[derive(Clone, Copy)]
pub struct SystemInfo {
    /// Registry name (`--system NAME`).
    pub name: &'static str,
    /// One line for `ttpi systems`.
    pub summary: &'static str,
    /// The system's `--set` keys with defaults and help.
    pub specs: fn() -> Vec<ParamSpec>,
    /// Builds the system from resolved parameters (range checks happen here).
    pub build: fn(&Params) -> Result<Box<dyn System>, SystemError>,
}

/// Systems added by the program at startup ([`register`]), after the built-in ones.
static REGISTERED: RwLock<Vec<SystemInfo>> = RwLock::new(Vec::new());

/// Adds a program's own systems to the registry, so every command that takes a system
/// name (`ttpi train`, `eval`, `sweep`, the workers' jobs) knows them. Call it once at
/// startup, before any system is built (`coordinator::app::main_with` and
/// `worker::serve::main_with` do). A name already taken (built in or registered) is an
/// error naming it, and nothing is added. Cost: O(systems^2), a handful.
pub fn register(systems: Vec<SystemInfo>) -> Result<(), SystemError> {
    let mut taken: Vec<&str> = registry().iter().map(|s| s.name).collect();
    for s in &systems {
        if s.name.is_empty() || s.name.contains(|c: char| c.is_whitespace() || c == '/') {
            return Err(SystemError(format!(
                "system name '{}' must be non-empty, without spaces or '/'",
                s.name
            )));
        }
        if taken.contains(&s.name) {
            return Err(SystemError(format!("system name '{}' is already taken", s.name)));
        }
        taken.push(s.name);
    }
    REGISTERED
        .write()
        .unwrap_or_else(|e| e.into_inner())
        .extend(systems);
    Ok(())
}

/// Every system: the built-in ones in a fixed order, then the [`register`]ed ones in
/// the order they were added. Cost: O(number of systems).
pub fn registry() -> Vec<SystemInfo> {
    let mut all = builtin();
    all.extend(
        REGISTERED
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .copied(),
    );
    all
}

/// The eight systems of SYSTEMS.md, then `external` (with feature `serve`).
fn builtin() -> Vec<SystemInfo> {
    #[allow(unused_mut)]
    let mut all = eight();
    #[cfg(feature = "serve")]
    all.push(SystemInfo {
        name: "external",
        summary: "dynamics answered by another process over zenoh (--spec FILE; see worker::external)",
        specs: crate::external::specs,
        build: crate::external::build,
    });
    all
}

fn eight() -> Vec<SystemInfo> {
    vec![
        SystemInfo {
            name: "hard-move",
            summary: "point agent reaching the origin with n switched actuators (4 states, 2n actions)",
            specs: hard_move::specs,
            build: hard_move::build,
        },
        SystemInfo {
            name: "catch-point",
            summary: "inertial point agent that moves or stops to catch a target (4 states, 2 actions)",
            specs: catch_point::specs,
            build: catch_point::build,
        },
        SystemInfo {
            name: "point-mass",
            summary: "velocity-controlled point reaching the origin around obstacles (2 states, 2 actions)",
            specs: point_mass::specs_vel,
            build: point_mass::build_vel,
        },
        SystemInfo {
            name: "point-mass-acc",
            summary:
                "acceleration-controlled point reaching the origin around obstacles (4 states, 2 actions)",
            specs: point_mass::specs_acc,
            build: point_mass::build_acc,
        },
        SystemInfo {
            name: "pendulum",
            summary: "torque-limited pendulum swing-up (2 states, 1 action)",
            specs: pendulum::specs,
            build: pendulum::build,
        },
        SystemInfo {
            name: "cart-pole",
            summary: "cart-pole swing-up (4 states, 1 action)",
            specs: cart_pole::specs,
            build: cart_pole::build,
        },
        SystemInfo {
            name: "pivoting",
            summary: "pivoting a box against a wall with a pusher (4 states, 3 actions)",
            specs: pivoting::specs,
            build: pivoting::build,
        },
        SystemInfo {
            name: "pushing",
            summary: "planar pushing with face switching (6 states incl. face, 3 actions incl. next face)",
            specs: pushing::specs,
            build: pushing::build,
        },
    ]
}

/// Builds the system `name` from `key=value` strings. Unknown names, unknown keys, bad
/// values and out-of-range values give a one-line [`SystemError`]. Cost: O(parameters).
pub fn build_system(name: &str, given: &BTreeMap<String, String>) -> Result<Box<dyn System>, SystemError> {
    let reg = registry();
    let Some(info) = reg.iter().find(|s| s.name == name) else {
        let known: Vec<&str> = reg.iter().map(|s| s.name).collect();
        return Err(SystemError(format!(
            "unknown system '{name}' (known: {})",
            known.join(", ")
        )));
    };
    let params = Params::resolve(&(info.specs)(), given)
        .map_err(|e| SystemError(format!("system '{name}': {}", e.0)))?;
    (info.build)(&params).map_err(|e| SystemError(format!("system '{name}': {}", e.0)))
}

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
    let t = theta + PI;
    // Within one period either side, rem_euclid is exactly a shift by one period (fmod is
    // exact, and so is t -/+ 2 pi there: Sterbenz), so the same bits without its libm
    // fmod, the dearest part of a cart-pole or pendulum step.
    const P: f64 = 2.0 * PI;
    let y = if (0.0..P).contains(&t) {
        t
    } else if (-P..0.0).contains(&t) {
        t + P
    } else if (P..2.0 * P).contains(&t) {
        t - P
    } else {
        t.rem_euclid(P)
    } - PI;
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

    /// The shortcuts within one period either side give rem_euclid's bits.
    #[test]
    fn wrap_gives_rem_euclids_bits() {
        use std::f64::consts::PI;
        let reference = |theta: f64| {
            let y = (theta + PI).rem_euclid(2.0 * PI) - PI;
            if y >= PI {
                -PI
            } else {
                y
            }
        };
        let mut rng = tt::rng::Rng::new(0x9e37_79b9);
        let edges = [
            -3.0 * PI,
            -PI,
            -PI - 1e-16,
            PI,
            PI + 1e-16,
            3.0 * PI,
            -1e-300,
            0.0,
            -0.0,
        ];
        let draws = (0..200_000).map(|_| rng.range(-15.0, 15.0));
        for t in edges.into_iter().chain(draws) {
            assert_eq!(wrap_pi(t).to_bits(), reference(t).to_bits(), "{t}");
        }
    }

    #[test]
    fn registered_systems_follow_the_builtin_ones_and_names_stay_unique() {
        let mine = SystemInfo {
            name: "my-pendulum",
            summary: "the pendulum under another name",
            specs: pendulum::specs,
            build: pendulum::build,
        };
        let n = builtin().len();
        register(vec![mine]).unwrap();
        let all = registry();
        assert_eq!(all.len(), n + 1);
        assert_eq!(all[n].name, "my-pendulum");
        assert!(build_system("my-pendulum", &BTreeMap::new()).is_ok());
        // A clash with a built-in or registered name, or a bad name, adds nothing.
        for name in ["pendulum", "my-pendulum", "", "a b", "a/b"] {
            let e = register(vec![SystemInfo { name, ..mine }]).unwrap_err().0;
            assert!(e.contains(&format!("'{name}'")), "{e}");
        }
        assert_eq!(registry().len(), n + 1);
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
