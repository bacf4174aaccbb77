//! Helpers shared by the system test files: building systems from `key=value` pairs,
//! one batched step, and tolerance checks with a label.
#![allow(dead_code)] // each test crate uses its own subset

use std::collections::BTreeMap;

use worker::{ParamSpec, Params, System, SystemError};

pub fn params(specs: &[ParamSpec], kv: &[(&str, &str)]) -> Params {
    let given: BTreeMap<String, String> = kv.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    Params::resolve(specs, &given).unwrap()
}

pub fn build(
    specs: fn() -> Vec<ParamSpec>,
    build: fn(&Params) -> Result<Box<dyn System>, SystemError>,
    kv: &[(&str, &str)],
) -> Result<Box<dyn System>, SystemError> {
    let given: BTreeMap<String, String> = kv.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    build(&Params::resolve(&specs(), &given)?)
}

/// One step of a batch; returns (next, reward).
pub fn step(sys: &dyn System, states: &[f64], actions: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let n = states.len() / sys.state_dim();
    assert_eq!(actions.len(), n * sys.action_dim());
    let mut next = vec![f64::NAN; states.len()];
    let mut reward = vec![f64::NAN; n];
    sys.step(states, actions, &mut next, &mut reward);
    (next, reward)
}

pub fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * (1.0 + b.abs()),
        "{what}: got {a}, expected {b}"
    );
}

pub fn close_all(a: &[f64], b: &[f64], tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        close(*x, *y, tol, &format!("{what}[{i}]"));
    }
}
