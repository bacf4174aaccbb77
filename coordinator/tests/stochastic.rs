//! End-to-end tests of stochastic TTPI through the `ttpi` command: a stochastic policy
//! trains on a small grid and beats the baseline under the noise it was trained for,
//! evaluation under noise is deterministic, training is deterministic and resumable, and
//! `ttpi eval --set` evaluates a policy under other noise but refuses anything else.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// hard-move(3) with actuator failures on a 12-node state grid (~1 s in a debug build).
const SPEC: &[&str] = &[
    "hard-move",
    "--set",
    "actuators=3",
    "--set",
    "state_nodes=12",
    "--set",
    "acc_nodes=7",
    "--set",
    "holdout=50",
    "--set",
    "fail_prob=0.3",
    "--set",
    "stochastic=true",
];

fn ttpi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ttpi"))
        .args(args)
        .output()
        .expect("ttpi runs")
}

fn ok(o: Output) -> Output {
    assert!(
        o.status.success(),
        "ttpi failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("stochastic")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn train(extra: &[&str], out: &Path) {
    let mut args = vec!["train"];
    args.extend_from_slice(SPEC);
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--eval-episodes", "0", "--out", out.to_str().unwrap()]);
    ok(ttpi(&args));
}

fn eval(policy: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec!["eval", policy.to_str().unwrap(), "--episodes", "20", "--json"];
    args.extend_from_slice(extra);
    let o = ok(ttpi(&args));
    serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).expect("one JSON object")
}

#[test]
fn stochastic_policy_trains_evaluates_under_noise_and_resumes_exactly() {
    let d = dir("train");
    let full = d.join("full.json");
    train(&["--set", "max_iterations=4"], &full);
    let rep = eval(&full, &[]);
    assert_eq!(rep["noise_dim"], 3, "evaluated under the noise of its parameters");
    let base = eval(&full, &["--baseline"]);
    let (s, b) = (
        rep["success_rate"].as_f64().unwrap(),
        base["success_rate"].as_f64().unwrap(),
    );
    assert!(s >= 0.9 && s > b, "policy {s} vs baseline {b}");
    assert_eq!(eval(&full, &[]), rep, "same seed, same noise, same report");
    // Determinism of training, and resume: 2 iterations, then 2 more, equals 4 at once.
    let again = d.join("again.json");
    train(&["--set", "max_iterations=4"], &again);
    assert_eq!(std::fs::read(&full).unwrap(), std::fs::read(&again).unwrap());
    let half = d.join("half.json");
    train(&["--set", "max_iterations=2"], &half);
    let resumed = d.join("resumed.json");
    let mut args = vec!["train"];
    args.extend_from_slice(SPEC);
    let h = half.to_str().unwrap();
    args.extend_from_slice(&["--set", "max_iterations=4", "--resume", h, "--eval-episodes", "0"]);
    args.extend_from_slice(&["--out", resumed.to_str().unwrap()]);
    ok(ttpi(&args));
    assert_eq!(std::fs::read(&full).unwrap(), std::fs::read(&resumed).unwrap());
}

#[test]
fn eval_set_changes_the_noise_only() {
    let d = dir("set");
    let p = d.join("p.json");
    train(&["--set", "max_iterations=3"], &p);
    let none = eval(&p, &["--set", "fail_prob=0"]);
    assert_eq!(none["noise_dim"], 0);
    let heavy = eval(&p, &["--set", "fail_prob=0.6"]);
    assert_eq!(heavy["noise_dim"], 3);
    assert_ne!(
        none["extras"]["steps"], heavy["extras"]["steps"],
        "the noise changes the episodes"
    );
    // Acting keys change the actions, not the trained functions: accepted.
    let polished = eval(
        &p,
        &["--set", "fail_prob=0", "--set", "lookahead=1", "--set", "beam=2"],
    );
    assert_eq!(polished["episodes"], none["episodes"]);
    for (set, needle) in [
        ("value_tol=0.1", "'value_tol' is a training hyperparameter"),
        ("lookahead=x", "'lookahead'"),
        ("state_nodes=13", "change the policy's grids"),
        ("speed=1", "unknown parameter 'speed'"),
        ("fail_prob=2", "fail_prob"),
    ] {
        let o = ttpi(&["eval", p.to_str().unwrap(), "--set", set]);
        assert!(!o.status.success(), "{set} accepted");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(needle) && e.trim().lines().count() == 1, "{set}: {e}");
    }
}
