//! Helpers shared by the training integration tests.

#![allow(dead_code)] // each test binary uses its own part

use std::net::TcpListener;
use std::process::{Child, Output};
use std::time::{Duration, Instant};

use coordinator::run::{evaluate_policy, parse_sets, Run};
use coordinator::ttpi::{acting_policy, TrainState};
use worker::rollout::EvalReport;

/// point-mass-acc on a grid small enough for a debug-build test: 15 x 15 x 9 x 9 states,
/// 5 x 5 accelerations, tolerances 1e-3.
pub const PMA_SMALL: [&str; 6] = [
    "pos_nodes=15",
    "vel_nodes=9",
    "acc_nodes=5",
    "value_tol=1e-3",
    "round_tol=1e-3",
    "advantage_tol=1e-3",
];

/// `base` followed by `extra` (later pairs of the same key win, as on the command line).
pub fn sets(base: &[&'static str], extra: &[&'static str]) -> Vec<&'static str> {
    base.iter().chain(extra).copied().collect()
}

/// Trains `system` in process, exactly as `ttpi train` does (the system's training
/// defaults, then the `key=value` strings `sets`), and evaluates its acting policy (as
/// `ttpi eval`: TTGO, then any lookahead polish of the configuration) on
/// `episodes` episodes of its protocol (seed 0). Returns the run too (its system carries
/// the parameters of `sets`).
pub fn train_and_evaluate(system: &str, sets: &[&str], episodes: usize) -> (Run, TrainState, EvalReport) {
    let pairs = parse_sets(sets).unwrap();
    let mut run = Run::prepare(system, &pairs, None, None).unwrap();
    let (st, _) = run.train(&mut |_, _, _| Ok(())).unwrap();
    let sys = run.sys.as_ref();
    let policy = acting_policy(&st, sys, &run.cfg).unwrap();
    let report = evaluate_policy(sys, Some(&policy), episodes, 0).unwrap();
    (run, st, report)
}

/// A free loopback TCP endpoint, `tcp/127.0.0.1:PORT`.
pub fn free_endpoint() -> String {
    let port = TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    format!("tcp/127.0.0.1:{port}")
}

/// Waits for `child` at most `timeout`; past that, kills it and fails with its stderr.
pub fn finish(mut child: Child, timeout: Duration) -> Output {
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t0.elapsed() > timeout {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("timed out; stderr: {}", String::from_utf8_lossy(&o.stderr));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}
