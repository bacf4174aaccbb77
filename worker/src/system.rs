//! The system trait: what TTPI needs to know about a robot, in batches.
//!
//! A system fixes its variables (state grids, then action grids, in TT order), its batched
//! dynamics and reward, its discount, and its evaluation protocol (initial states, horizon,
//! success test, metric). Users add their own system in their own crate: a
//! [`crate::spec::SystemSpec`] with its [`crate::spec::Dynamics`] (or [`System`] itself),
//! registered by `coordinator::app::main_with` / [`crate::serve::main_with`] (see
//! `examples/gearbox`); nothing else in ttpi needs to change.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use tt::rng::Rng;
use tt::Grid;

/// A system parameter: a `--set key=value` knob with its default and documentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ParamSpec {
    pub key: String,
    pub default: ParamValue,
    pub help: String,
}

impl ParamSpec {
    /// An integer parameter.
    pub fn int(key: &str, default: i64, help: &str) -> Self {
        ParamSpec {
            key: key.into(),
            default: ParamValue::Int(default),
            help: help.into(),
        }
    }
    /// A real-valued parameter.
    pub fn float(key: &str, default: f64, help: &str) -> Self {
        ParamSpec {
            key: key.into(),
            default: ParamValue::Float(default),
            help: help.into(),
        }
    }
    /// A text parameter (e.g. an external system's spec, JSON).
    pub fn text(key: &str, default: &str, help: &str) -> Self {
        ParamSpec {
            key: key.into(),
            default: ParamValue::Text(default.into()),
            help: help.into(),
        }
    }
    /// A list-of-numbers parameter.
    pub fn list(key: &str, default: Vec<f64>, help: &str) -> Self {
        ParamSpec {
            key: key.into(),
            default: ParamValue::List(default),
            help: help.into(),
        }
    }
}

/// The value of a system parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum ParamValue {
    Int(i64),
    Float(f64),
    Bool(bool),
    /// A list of numbers (e.g. obstacles as flat `cx, cy, r` triples).
    List(Vec<f64>),
    /// Text, taken as given (it is part of a job's identity byte for byte).
    Text(String),
}

/// The result of one evaluation episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    pub success: bool,
    /// The system's quality metric mu for a successful episode (None if it failed).
    pub mu: Option<f64>,
    /// Steps simulated.
    pub steps: usize,
    /// Extra per-episode figures (e.g. "collisions", "catch_attempts").
    pub extras: BTreeMap<String, f64>,
}

/// Watches one episode step by step and decides when it ends and how it went.
pub trait EpisodeMonitor: Send {
    /// Observes the transition `state --action--> next`; returns true when the episode ends
    /// (success reached where the protocol stops at success, or a failure condition).
    fn observe(&mut self, state: &[f64], action: &[f64], next: &[f64]) -> bool;
    /// The outcome once the episode ended (by `observe` or by the horizon).
    fn outcome(&self) -> EpisodeOutcome;
}

/// A controlled system in TT-ready form. All batched methods take row-major buffers:
/// `states` is `N x state_dim`, `actions` is `N x action_dim`.
pub trait System: Send + Sync {
    /// Registry name, e.g. `"hard-move"`.
    fn name(&self) -> &str;
    /// State variables' grids in TT order (each a [`Grid`]; angles periodic).
    fn state_grids(&self) -> Vec<Grid>;
    /// Action variables' grids in TT order (after the state variables).
    fn action_grids(&self) -> Vec<Grid>;
    /// Human-readable variable names, states then actions (same order as the grids).
    fn variable_names(&self) -> Vec<String>;
    /// Discount per step.
    fn gamma(&self) -> f64;
    /// Time step in seconds.
    fn dt(&self) -> f64;
    /// One step for a batch: writes the next states and the per-step reward
    /// `R(s, a) = r(s, a) * dt` (already normalised where the system says so).
    /// Next states are NOT clipped to the box unless the system's definition says so;
    /// the value function clamps on lookup.
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]);
    /// Evaluation protocol: number of episodes by default.
    fn episodes(&self) -> usize {
        100
    }
    /// Evaluation protocol: horizon in steps.
    fn horizon(&self) -> usize;
    /// Evaluation protocol: one initial state.
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64>;
    /// Evaluation protocol: a fresh monitor for an episode that starts at `s0`.
    fn monitor(&self, s0: &[f64]) -> Box<dyn EpisodeMonitor>;
    /// The trivial baseline action for a state (e.g. zero input), used by tests and
    /// `ttpi eval --baseline` to show that a policy beats doing nothing.
    fn baseline_action(&self, state: &[f64], action: &mut [f64]);

    /// TTPI hyperparameters this system trains well with, as `(config key, value)` text
    /// pairs. Applied over the generic defaults and under a config file or `--set`, so a
    /// user always has the last word. Empty unless a system needs more than the defaults
    /// (e.g. a value tolerance fine enough to resolve its O(dt) action effects).
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        Vec::new()
    }

    /// Discrete noise variables of the stochastic model (paper 2.9), e.g. actuator
    /// failures; empty (the default) for a deterministic system. The noise variables are
    /// independent, so their joint distribution is a rank-1 TT and the expectation over
    /// them is an exact TT contraction.
    fn noise_grids(&self) -> Vec<Grid> {
        Vec::new()
    }
    /// Per noise variable, the probability of each of its grid values (sums to 1), same
    /// order as [`System::noise_grids`].
    fn noise_probabilities(&self) -> Vec<Vec<f64>> {
        Vec::new()
    }
    /// Per noise variable, how many action variables precede it in the TT order of a
    /// function of (state, action, noise): a noise variable placed next to the actions it
    /// acts on keeps the ranks low (a failure `w_i` next to actuator `i`). Non-decreasing.
    /// Default: every noise variable after the actions.
    fn noise_slots(&self) -> Vec<usize> {
        vec![self.action_dim(); self.noise_grids().len()]
    }
    /// One step under given noise values (`noise` is `N x noise_dim`, row-major), writing
    /// next states and rewards as [`System::step`]. `step` itself is the nominal model.
    /// Default (no noise variables): `step`.
    fn step_noisy(
        &self,
        states: &[f64],
        actions: &[f64],
        noise: &[f64],
        next: &mut [f64],
        reward: &mut [f64],
    ) {
        let _ = noise;
        self.step(states, actions, next, reward)
    }
    /// The first failure of this system's dynamics, if any: a system whose step can fail
    /// (an external process that timed out, raised or returned a bad row) writes NaN for
    /// the rows it could not compute, keeps the first error here and fails fast from then
    /// on. Every kernel caller checks it after a batch and turns it into an error, so a
    /// failed step never becomes a value. Default: `None` (a step that cannot fail).
    fn failure(&self) -> Option<String> {
        None
    }
    /// [`System::failure`] as a result, for the kernel callers that check it.
    fn check_failure(&self) -> Result<(), String> {
        self.failure().map_or(Ok(()), Err)
    }
    /// `m >= 2` steps with each row's action held, in one call: `next` gets the state after
    /// the last, `reward` the discounted sum `sum_{i<m} gamma^i R(s_i, a)` accumulated as
    /// [`crate::held::Held`] does (the same bits as its `m` calls of [`System::step`]).
    /// Returns false, touching nothing, when the system has no such kernel (the default);
    /// `Held` then calls `step` `m` times.
    fn step_held(
        &self,
        _states: &[f64],
        _actions: &[f64],
        _m: usize,
        _next: &mut [f64],
        _reward: &mut [f64],
    ) -> bool {
        false
    }
    /// Rows per [`System::step`] call the kernels should give this system (None: their
    /// own chunk, 256). An external system asks for large calls, each a round trip.
    fn step_rows(&self) -> Option<usize> {
        None
    }
    /// Number of noise variables.
    fn noise_dim(&self) -> usize {
        self.noise_grids().len()
    }

    /// Number of state variables.
    fn state_dim(&self) -> usize {
        self.state_grids().len()
    }
    /// Number of action variables.
    fn action_dim(&self) -> usize {
        self.action_grids().len()
    }
}

/// Error for a bad system name or parameter, one line, naming the problem.
#[derive(Clone, Debug, PartialEq)]
pub struct SystemError(pub String);

impl std::fmt::Display for SystemError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for SystemError {}

/// Parameters given as `key=value` strings, checked against a system's [`ParamSpec`]s.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Params {
    pub values: BTreeMap<String, ParamValue>,
}

impl Params {
    /// Resolves `given` (key -> text) against `specs`: unknown keys, wrong types and
    /// unparsable values are errors; missing keys take their defaults.
    pub fn resolve(specs: &[ParamSpec], given: &BTreeMap<String, String>) -> Result<Params, SystemError> {
        for k in given.keys() {
            if !specs.iter().any(|s| &s.key == k) {
                let known: Vec<&str> = specs.iter().map(|s| s.key.as_str()).collect();
                return Err(SystemError(format!(
                    "unknown parameter '{k}' (known: {})",
                    known.join(", ")
                )));
            }
        }
        let mut values = BTreeMap::new();
        for s in specs {
            let v = match given.get(&s.key) {
                None => s.default.clone(),
                Some(text) => parse_value(&s.key, &s.default, text)?,
            };
            values.insert(s.key.clone(), v);
        }
        Ok(Params { values })
    }

    /// An integer parameter (panics only on a programming error: key not in the specs).
    pub fn int(&self, key: &str) -> i64 {
        match self.values.get(key) {
            Some(ParamValue::Int(v)) => *v,
            other => panic!("parameter {key} is not an integer: {other:?}"),
        }
    }
    /// A float parameter (ints are accepted).
    pub fn float(&self, key: &str) -> f64 {
        match self.values.get(key) {
            Some(ParamValue::Float(v)) => *v,
            Some(ParamValue::Int(v)) => *v as f64,
            other => panic!("parameter {key} is not a number: {other:?}"),
        }
    }
    /// A boolean parameter.
    pub fn bool(&self, key: &str) -> bool {
        match self.values.get(key) {
            Some(ParamValue::Bool(v)) => *v,
            other => panic!("parameter {key} is not a boolean: {other:?}"),
        }
    }
    /// A text parameter.
    pub fn text(&self, key: &str) -> &str {
        match self.values.get(key) {
            Some(ParamValue::Text(v)) => v,
            other => panic!("parameter {key} is not text: {other:?}"),
        }
    }
    /// A list parameter.
    pub fn list(&self, key: &str) -> Vec<f64> {
        match self.values.get(key) {
            Some(ParamValue::List(v)) => v.clone(),
            other => panic!("parameter {key} is not a list: {other:?}"),
        }
    }
}

fn parse_value(key: &str, default: &ParamValue, text: &str) -> Result<ParamValue, SystemError> {
    let bad = |what: &str| SystemError(format!("parameter '{key}': '{text}' is not {what}"));
    if let ParamValue::Text(_) = default {
        return Ok(ParamValue::Text(text.to_string()));
    }
    // One spelling per value: a parameter's text is part of a job's identity on the wire
    // (its content id), so " 3", "+3" and "03" must not silently mean 3.
    if text.trim() != text {
        return Err(bad("a value without leading or trailing spaces"));
    }
    let number = |t: &str| -> Result<f64, SystemError> {
        if t.starts_with('+') {
            return Err(bad("a number without a '+' sign"));
        }
        let v: f64 = t.parse().map_err(|_| bad("a number"))?;
        if !v.is_finite() {
            return Err(bad("a finite number"));
        }
        Ok(v)
    };
    Ok(match default {
        ParamValue::Int(_) => {
            let v: i64 = text.parse().map_err(|_| bad("an integer"))?;
            if v.to_string() != text {
                return Err(bad("an integer written plainly (no '+' sign, no leading zeros)"));
            }
            ParamValue::Int(v)
        }
        ParamValue::Float(_) => ParamValue::Float(number(text)?),
        ParamValue::Bool(_) => ParamValue::Bool(text.parse().map_err(|_| bad("true or false"))?),
        ParamValue::Text(_) => ParamValue::Text(text.to_string()),
        ParamValue::List(_) => {
            let t = text.trim_start_matches('[').trim_end_matches(']');
            let mut out = Vec::new();
            for part in t.split(',').map(str::trim).filter(|p| !p.is_empty()) {
                out.push(number(part).map_err(|_| bad("a comma-separated list of finite numbers"))?);
            }
            ParamValue::List(out)
        }
    })
}

/// Checks `lo <= value <= hi` for an integer parameter, with a one-line error.
pub fn check_int_range(key: &str, v: i64, lo: i64, hi: i64) -> Result<(), SystemError> {
    if v < lo || v > hi {
        return Err(SystemError(format!(
            "parameter '{key}' = {v} is out of range {lo}..={hi}"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn specs() -> Vec<ParamSpec> {
        vec![
            ParamSpec {
                key: "n".into(),
                default: ParamValue::Int(4),
                help: String::new(),
            },
            ParamSpec {
                key: "p".into(),
                default: ParamValue::Float(0.5),
                help: String::new(),
            },
            ParamSpec {
                key: "obs".into(),
                default: ParamValue::List(vec![]),
                help: String::new(),
            },
        ]
    }

    #[test]
    fn resolve_defaults_types_and_errors() {
        let mut g = BTreeMap::new();
        g.insert("n".to_string(), "8".to_string());
        g.insert("obs".to_string(), "[0, -0.4, 0.2]".to_string());
        let p = Params::resolve(&specs(), &g).unwrap();
        assert_eq!(p.int("n"), 8);
        assert_eq!(p.float("p"), 0.5);
        assert_eq!(p.list("obs"), vec![0.0, -0.4, 0.2]);
        g.insert("n".to_string(), "eight".to_string());
        assert!(Params::resolve(&specs(), &g)
            .unwrap_err()
            .0
            .contains("not an integer"));
        let mut g = BTreeMap::new();
        g.insert("q".to_string(), "1".to_string());
        assert!(Params::resolve(&specs(), &g)
            .unwrap_err()
            .0
            .contains("unknown parameter 'q'"));
        let mut g = BTreeMap::new();
        g.insert("p".to_string(), "NaN".to_string());
        assert!(Params::resolve(&specs(), &g).is_err());
        assert!(check_int_range("n", 2, 3, 32).is_err());
        // One spelling per value (the text is part of a job's content id).
        for (k, v) in [
            ("n", " 3"),
            ("n", "3 "),
            ("n", "+3"),
            ("n", "03"),
            ("n", "-0"),
            ("p", "+0.5"),
            ("p", " 0.5"),
        ] {
            let g = BTreeMap::from([(k.to_string(), v.to_string())]);
            let e = Params::resolve(&specs(), &g).unwrap_err().0;
            assert!(e.contains(&format!("'{v}'")), "{k}={v:?}: {e}");
        }
        for (k, v) in [("n", "3"), ("n", "-2"), ("n", "0"), ("p", "-0.25"), ("p", "1e-3")] {
            let g = BTreeMap::from([(k.to_string(), v.to_string())]);
            assert!(Params::resolve(&specs(), &g).is_ok(), "{k}={v:?}");
        }
    }
}
