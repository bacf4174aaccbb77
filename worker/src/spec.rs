//! A system's description: variables and grids, time step, discount, evaluation protocol.
//!
//! [`SystemSpec`] is everything about a system except its dynamics and reward. Paired
//! with a [`Dynamics`] in a [`SpecSystem`], it is a whole [`System`]: a system file then
//! holds its step (and, if the protocol's built-in rules do not fit, its monitor) and
//! nothing else. The external systems of `ttpi train external --spec FILE` are read into
//! the same type, from JSON:
//!
//! ```json
//! {
//!   "name": "pendulum-py",
//!   "dt": 0.01,
//!   "gamma": 0.999,
//!   "states": [
//!     {"name": "theta", "lo": -3.141592653589793, "hi": 3.141592653589793, "nodes": 100, "periodic": true},
//!     {"name": "omega", "lo": -12.566370614359172, "hi": 12.566370614359172, "nodes": 100}
//!   ],
//!   "actions": [{"name": "tau", "lo": -2.4525, "hi": 2.4525, "nodes": 101}],
//!   "protocol": {
//!     "episodes": 100,
//!     "horizon": 1000,
//!     "initial": [[-0.3, 0.3], [0.0, 0.0]],
//!     "success": {"rule": "goal", "goal": [3.141592653589793, null], "radius": 0.1, "hold": 100}
//!   },
//!   "training": {"value_tol": "1e-3", "value_updates": "40"}
//! }
//! ```
//!
//! - A variable is `lo, hi, nodes` (both ends are nodes; `"periodic": true`: an angle on
//!   `[lo, hi)`, `hi` not a node) or `values` (a discrete variable, e.g. a switch `[0, 1]`).
//! - `protocol.initial`: one `[lo, hi]` per state variable, drawn uniformly (`lo == hi`:
//!   fixed).
//! - `protocol.success`, `"rule": "goal"`: the distance from `goal` (Euclidean over the
//!   variables whose entry is not null; periodic ones wrap) at most `radius`; `hold` = 0:
//!   the episode ends at the first such state, `mu = 1 - steps / horizon`; `hold` = k > 0:
//!   the whole horizon runs and the last k states must all be within (no mu).
//!   `"rule": "external"`: an external system's own process decides (see
//!   [`crate::external`]); `"rule": "custom"`: the Rust system's own test
//!   ([`Dynamics::monitor`]).
//! - `training`: the system's training defaults (config keys and their text values),
//!   applied over the generic defaults and under `--config` and `--set`.
//! - `external` (external systems only): `timeout_s` per call (default 10), `max_rows`
//!   per call (default 16384), `connect_s` to wait for the process at start (default 20).

use std::collections::BTreeMap;
use std::sync::Mutex;

use serde::{Deserialize, Serialize};
use tt::rng::Rng;
use tt::Grid;

use crate::system::{EpisodeMonitor, EpisodeOutcome, System, SystemError};

/// One variable: a name and its grid.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariableSpec {
    pub name: String,
    /// Continuous: first node.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lo: Option<f64>,
    /// Continuous: last node (periodic: the end of the period, not a node).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hi: Option<f64>,
    /// Continuous: number of nodes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nodes: Option<usize>,
    /// Continuous: an angle on `[lo, hi)`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub periodic: bool,
    /// Discrete: the values, distinct.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<Vec<f64>>,
}

impl VariableSpec {
    /// A continuous variable with `nodes` nodes on `[lo, hi]`.
    pub fn uniform(name: &str, lo: f64, hi: f64, nodes: usize) -> Self {
        VariableSpec {
            name: name.into(),
            lo: Some(lo),
            hi: Some(hi),
            nodes: Some(nodes),
            periodic: false,
            values: None,
        }
    }
    /// A periodic variable with `nodes` nodes on `[lo, hi)`.
    pub fn periodic(name: &str, lo: f64, hi: f64, nodes: usize) -> Self {
        VariableSpec {
            periodic: true,
            ..VariableSpec::uniform(name, lo, hi, nodes)
        }
    }
    /// A discrete variable.
    pub fn discrete(name: &str, values: Vec<f64>) -> Self {
        VariableSpec {
            name: name.into(),
            lo: None,
            hi: None,
            nodes: None,
            periodic: false,
            values: Some(values),
        }
    }

    /// The variable's grid; a one-line error naming the variable otherwise.
    pub fn grid(&self) -> Result<Grid, SystemError> {
        let bad = |why: String| SystemError(format!("variable '{}': {why}", self.name));
        let g = match (self.lo, self.hi, self.nodes, &self.values) {
            (None, None, None, Some(v)) if !self.periodic => Grid::discrete(v.clone()),
            (Some(lo), Some(hi), Some(n), None) if self.periodic => Grid::periodic(lo, hi, n),
            (Some(lo), Some(hi), Some(n), None) => Grid::uniform(lo, hi, n),
            _ => {
                return Err(bad(
                    "give either lo, hi and nodes (and optionally periodic) or values".into(),
                ))
            }
        };
        g.map_err(|e| bad(e.to_string()))
    }
}

/// How an evaluation episode succeeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "lowercase", deny_unknown_fields)]
pub enum SuccessRule {
    /// Within `radius` of `goal` (null entries ignored), at the first step (`hold` 0,
    /// the episode ends there) or over the last `hold` steps of the horizon.
    Goal {
        goal: Vec<Option<f64>>,
        radius: f64,
        #[serde(default)]
        hold: usize,
    },
    /// The external process decides from the whole episode.
    External,
    /// The system's own test decides ([`Dynamics::monitor`]; a system written in Rust).
    Custom,
}

/// The evaluation protocol.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProtocolSpec {
    #[serde(default = "default_episodes")]
    pub episodes: usize,
    pub horizon: usize,
    /// `[lo, hi]` per state variable, drawn uniformly.
    pub initial: Vec<[f64; 2]>,
    pub success: SuccessRule,
}

fn default_episodes() -> usize {
    100
}

/// Settings of an external system's calls.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExternalSpec {
    /// Seconds a call may take before it is an error.
    #[serde(default = "default_timeout")]
    pub timeout_s: f64,
    /// Rows per call at most (larger batches are split).
    #[serde(default = "default_max_rows")]
    pub max_rows: usize,
    /// Seconds to wait for the process to appear when the system is built.
    #[serde(default = "default_connect")]
    pub connect_s: f64,
}

fn default_connect() -> f64 {
    20.0
}

fn default_timeout() -> f64 {
    10.0
}
fn default_max_rows() -> usize {
    16384
}

impl Default for ExternalSpec {
    fn default() -> Self {
        ExternalSpec {
            timeout_s: default_timeout(),
            max_rows: default_max_rows(),
            connect_s: default_connect(),
        }
    }
}

/// A system without its dynamics: see the module docs for the JSON form.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SystemSpec {
    pub name: String,
    pub dt: f64,
    pub gamma: f64,
    pub states: Vec<VariableSpec>,
    pub actions: Vec<VariableSpec>,
    pub protocol: ProtocolSpec,
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub training: BTreeMap<String, String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub external: Option<ExternalSpec>,
}

impl SystemSpec {
    /// Reads and checks a spec from JSON text; errors are one line and name the field.
    pub fn from_json(text: &str) -> Result<SystemSpec, SystemError> {
        let spec: SystemSpec =
            serde_json::from_str(text).map_err(|e| SystemError(format!("system spec: {e}")))?;
        spec.validate()?;
        Ok(spec)
    }

    /// The spec as compact JSON (what travels as an external job's `spec` parameter).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a spec serialises")
    }

    /// Checks every field: a one-line error naming the first bad one. O(variables).
    pub fn validate(&self) -> Result<(), SystemError> {
        let bad = |why: String| Err(SystemError(format!("system spec '{}': {why}", self.name)));
        if self.name.is_empty()
            || self
                .name
                .contains(|c: char| c.is_whitespace() || "/*$?#".contains(c))
        {
            return bad("name must be non-empty, without spaces or any of / * $ ? #".into());
        }
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return bad(format!("dt = {} must be positive", self.dt));
        }
        if !(self.gamma > 0.0 && self.gamma < 1.0) {
            return bad(format!("gamma = {} must be in (0, 1)", self.gamma));
        }
        if self.states.is_empty() || self.actions.is_empty() {
            return bad("needs at least one state and one action variable".into());
        }
        for v in self.states.iter().chain(&self.actions) {
            v.grid()
                .map_err(|e| SystemError(format!("system spec '{}': {e}", self.name)))?;
        }
        let p = &self.protocol;
        if p.episodes == 0 || p.horizon == 0 {
            return bad("protocol: episodes and horizon must be at least 1".into());
        }
        if p.initial.len() != self.states.len() {
            return bad(format!(
                "protocol.initial has {} ranges for {} state variables",
                p.initial.len(),
                self.states.len()
            ));
        }
        if let Some((i, r)) = p
            .initial
            .iter()
            .enumerate()
            .find(|(_, r)| !r.iter().all(|v| v.is_finite()) || r[0] > r[1])
        {
            return bad(format!(
                "protocol.initial[{i}] = {r:?} is not a finite range lo <= hi"
            ));
        }
        if let SuccessRule::Goal { goal, radius, hold } = &p.success {
            if goal.len() != self.states.len() || goal.iter().all(Option::is_none) {
                return bad(format!(
                    "protocol.success.goal needs one entry (number or null) per state variable, \
                     not all null ({} given for {})",
                    goal.len(),
                    self.states.len()
                ));
            }
            if !(*radius > 0.0 && radius.is_finite()) {
                return bad(format!("protocol.success.radius = {radius} must be positive"));
            }
            if *hold > p.horizon {
                return bad(format!("protocol.success.hold = {hold} exceeds the horizon"));
            }
        }
        if let Some(e) = &self.external {
            let secs = |t: f64| t > 0.0 && t <= 3600.0;
            if !secs(e.timeout_s) || !secs(e.connect_s) || e.max_rows == 0 {
                return bad(
                    "external: timeout_s and connect_s must be in (0, 3600], max_rows at least 1".into(),
                );
            }
        }
        Ok(())
    }

    /// State grids in TT order (the spec is valid).
    pub fn state_grids(&self) -> Vec<Grid> {
        self.states
            .iter()
            .map(|v| v.grid().expect("validated spec"))
            .collect()
    }
    /// Action grids in TT order.
    pub fn action_grids(&self) -> Vec<Grid> {
        self.actions
            .iter()
            .map(|v| v.grid().expect("validated spec"))
            .collect()
    }
    /// Variable names, states then actions.
    pub fn variable_names(&self) -> Vec<String> {
        self.states
            .iter()
            .chain(&self.actions)
            .map(|v| v.name.clone())
            .collect()
    }
    /// One initial state of the protocol (one uniform draw per variable, in order).
    pub fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        self.protocol
            .initial
            .iter()
            .map(|&[lo, hi]| if lo == hi { lo } else { rng.range(lo, hi) })
            .collect()
    }
    /// A monitor of the `goal` rule (None for the other rules).
    pub fn goal_monitor(&self) -> Option<Box<dyn EpisodeMonitor>> {
        let SuccessRule::Goal { goal, radius, hold } = &self.protocol.success else {
            return None;
        };
        let period = self
            .state_grids()
            .iter()
            .map(|g| match g {
                Grid::Periodic { lo, hi, .. } => Some(hi - lo),
                _ => None,
            })
            .collect();
        Some(Box::new(GoalMonitor {
            goal: goal.clone(),
            period,
            radius: *radius,
            hold: *hold,
            horizon: self.protocol.horizon,
            steps: 0,
            run: 0,
            success: false,
        }))
    }
    /// Training defaults as the `'static` pairs [`System::training_defaults`] returns
    /// (interned: each distinct text is kept once per process).
    pub fn training_pairs(&self) -> Vec<(&'static str, &'static str)> {
        self.training
            .iter()
            .map(|(k, v)| (intern(k), intern(v)))
            .collect()
    }
}

/// Training defaults from `(key, value)` pairs, for a spec written in code.
pub fn training(pairs: &[(&str, &str)]) -> BTreeMap<String, String> {
    pairs
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

fn intern(s: &str) -> &'static str {
    static SEEN: Mutex<Vec<&'static str>> = Mutex::new(Vec::new());
    let mut seen = SEEN.lock().unwrap_or_else(|e| e.into_inner());
    if let Some(t) = seen.iter().find(|t| **t == s) {
        return t;
    }
    let t: &'static str = Box::leak(s.to_owned().into_boxed_str());
    seen.push(t);
    t
}

/// The `goal` rule of [`SuccessRule`].
struct GoalMonitor {
    goal: Vec<Option<f64>>,
    period: Vec<Option<f64>>,
    radius: f64,
    hold: usize,
    horizon: usize,
    steps: usize,
    run: usize,
    success: bool,
}

impl GoalMonitor {
    fn within(&self, s: &[f64]) -> bool {
        let mut d2 = 0.0;
        for ((g, p), &x) in self.goal.iter().zip(&self.period).zip(s) {
            if let Some(g) = g {
                let mut d = (x - g).abs();
                if let Some(p) = p {
                    d = d.rem_euclid(*p);
                    d = d.min(p - d);
                }
                d2 += d * d;
            }
        }
        d2 <= self.radius * self.radius
    }
}

impl EpisodeMonitor for GoalMonitor {
    fn observe(&mut self, _state: &[f64], _action: &[f64], next: &[f64]) -> bool {
        self.steps += 1;
        let inside = self.within(next);
        if self.hold == 0 {
            self.success = inside;
            return inside;
        }
        self.run = if inside { self.run + 1 } else { 0 };
        false
    }
    fn outcome(&self) -> EpisodeOutcome {
        let success = if self.hold == 0 {
            self.success
        } else {
            self.steps >= self.horizon && self.run >= self.hold
        };
        EpisodeOutcome {
            success,
            mu: (success && self.hold == 0).then(|| 1.0 - self.steps as f64 / self.horizon as f64),
            steps: self.steps,
            extras: Default::default(),
        }
    }
}

/// A system's dynamics and reward, for a [`SpecSystem`].
pub trait Dynamics: Send + Sync {
    /// One step for a batch, as [`System::step`].
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]);
    /// A monitor of the dynamics' own (None: the spec's rule).
    fn monitor(&self, _s0: &[f64]) -> Option<Box<dyn EpisodeMonitor>> {
        None
    }
    /// The baseline action (default: every action variable at its value nearest 0).
    fn baseline_action(&self, _state: &[f64], _action: &mut [f64]) -> bool {
        false
    }
    /// An initial state of the dynamics' own (None: the spec's box, one uniform draw per
    /// variable in order), for protocols a box cannot say (e.g. around an angle's wrap).
    fn initial_state(&self, _rng: &mut Rng) -> Option<Vec<f64>> {
        None
    }
    /// As [`System::failure`].
    fn failure(&self) -> Option<String> {
        None
    }
    /// As [`System::step_rows`].
    fn step_rows(&self) -> Option<usize> {
        None
    }
    /// As [`System::step_held`], with the spec's discount per step `gamma`.
    #[allow(clippy::too_many_arguments)]
    fn step_held(
        &self,
        _states: &[f64],
        _actions: &[f64],
        _m: usize,
        _gamma: f64,
        _next: &mut [f64],
        _reward: &mut [f64],
    ) -> bool {
        false
    }
}

/// A [`System`] made of a [`SystemSpec`] and a [`Dynamics`].
pub struct SpecSystem<D> {
    pub spec: SystemSpec,
    pub dynamics: D,
    state_grids: Vec<Grid>,
    action_grids: Vec<Grid>,
    /// Per action variable, the node nearest 0 (the default baseline action).
    zero_action: Vec<f64>,
}

impl<D: Dynamics> SpecSystem<D> {
    /// Checks `spec` and pairs it with `dynamics`.
    pub fn new(spec: SystemSpec, dynamics: D) -> Result<Self, SystemError> {
        spec.validate()?;
        let (state_grids, action_grids) = (spec.state_grids(), spec.action_grids());
        if spec.protocol.success == SuccessRule::External
            && dynamics.monitor(&vec![0.0; state_grids.len()]).is_none()
        {
            return Err(SystemError(format!(
                "system spec '{}': success rule 'external' needs dynamics that judge episodes",
                spec.name
            )));
        }
        let zero_action = action_grids.iter().map(|g| g.node(g.nearest(0.0))).collect();
        Ok(SpecSystem {
            spec,
            dynamics,
            state_grids,
            action_grids,
            zero_action,
        })
    }
}

impl<D: Dynamics> System for SpecSystem<D> {
    fn name(&self) -> &str {
        &self.spec.name
    }
    fn state_grids(&self) -> Vec<Grid> {
        self.state_grids.clone()
    }
    fn action_grids(&self) -> Vec<Grid> {
        self.action_grids.clone()
    }
    fn variable_names(&self) -> Vec<String> {
        self.spec.variable_names()
    }
    fn gamma(&self) -> f64 {
        self.spec.gamma
    }
    fn dt(&self) -> f64 {
        self.spec.dt
    }
    fn step(&self, states: &[f64], actions: &[f64], next: &mut [f64], reward: &mut [f64]) {
        self.dynamics.step(states, actions, next, reward)
    }
    fn episodes(&self) -> usize {
        self.spec.protocol.episodes
    }
    fn horizon(&self) -> usize {
        self.spec.protocol.horizon
    }
    fn initial_state(&self, rng: &mut Rng) -> Vec<f64> {
        match self.dynamics.initial_state(rng) {
            Some(s) => s,
            None => self.spec.initial_state(rng),
        }
    }
    fn monitor(&self, s0: &[f64]) -> Box<dyn EpisodeMonitor> {
        self.dynamics
            .monitor(s0)
            .or_else(|| self.spec.goal_monitor())
            .expect("an external rule comes with the dynamics' monitor")
    }
    fn baseline_action(&self, state: &[f64], action: &mut [f64]) {
        if !self.dynamics.baseline_action(state, action) {
            action.copy_from_slice(&self.zero_action);
        }
    }
    fn training_defaults(&self) -> Vec<(&'static str, &'static str)> {
        self.spec.training_pairs()
    }
    fn failure(&self) -> Option<String> {
        self.dynamics.failure()
    }
    fn step_rows(&self) -> Option<usize> {
        self.dynamics.step_rows()
    }
    fn step_held(
        &self,
        states: &[f64],
        actions: &[f64],
        m: usize,
        next: &mut [f64],
        reward: &mut [f64],
    ) -> bool {
        self.dynamics
            .step_held(states, actions, m, self.spec.gamma, next, reward)
    }
    fn state_dim(&self) -> usize {
        self.state_grids.len()
    }
    fn action_dim(&self) -> usize {
        self.action_grids.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PENDULUM: &str = r#"{
      "name": "pendulum-py", "dt": 0.01, "gamma": 0.999,
      "states": [
        {"name": "theta", "lo": -3.141592653589793, "hi": 3.141592653589793, "nodes": 100, "periodic": true},
        {"name": "omega", "lo": -12.566370614359172, "hi": 12.566370614359172, "nodes": 100}
      ],
      "actions": [{"name": "tau", "lo": -2.4525, "hi": 2.4525, "nodes": 101}],
      "protocol": {"horizon": 1000, "initial": [[-0.3, 0.3], [0.0, 0.0]],
        "success": {"rule": "goal", "goal": [3.141592653589793, null], "radius": 0.1, "hold": 100}},
      "training": {"value_tol": "1e-3"}
    }"#;

    #[test]
    fn a_spec_reads_into_grids_and_back() {
        let s = SystemSpec::from_json(PENDULUM).unwrap();
        assert_eq!(s.protocol.episodes, 100);
        let g = s.state_grids();
        assert!(g[0].is_periodic() && g[0].len() == 100 && g[1].len() == 100);
        assert_eq!(s.action_grids()[0].node(50), 0.0);
        assert_eq!(s.variable_names(), ["theta", "omega", "tau"]);
        assert_eq!(SystemSpec::from_json(&s.to_json()).unwrap(), s);
        assert_eq!(s.training_pairs(), vec![("value_tol", "1e-3")]);
        let mut rng = Rng::new(1);
        let s0 = s.initial_state(&mut rng);
        assert!(s0[0].abs() <= 0.3 && s0[1] == 0.0);
    }

    #[test]
    fn bad_specs_name_their_field() {
        let cases = [
            (PENDULUM.replace("\"dt\": 0.01", "\"dt\": -1"), "dt = -1"),
            (PENDULUM.replace("0.999", "1.5"), "gamma = 1.5"),
            (
                PENDULUM.replace("\"nodes\": 101", "\"nodes\": 1"),
                "variable 'tau'",
            ),
            (
                PENDULUM.replace("[0.0, 0.0]]", "[0.0, 0.0], [1, 2]]"),
                "3 ranges for 2",
            ),
            (PENDULUM.replace("[-0.3, 0.3]", "[0.3, -0.3]"), "initial[0]"),
            (PENDULUM.replace("\"radius\": 0.1", "\"radius\": 0"), "radius = 0"),
            (PENDULUM.replace(", null]", "]"), "one entry"),
            (PENDULUM.replace("\"gamma\"", "\"gama\""), "unknown field `gama`"),
            (PENDULUM.replace("pendulum-py", "a/b"), "name must be"),
            (
                PENDULUM.replace("\"nodes\": 101", "\"values\": [0, 1]"),
                "variable 'tau': give either",
            ),
        ];
        for (text, want) in cases {
            let e = SystemSpec::from_json(&text).unwrap_err().0;
            assert!(e.contains(want), "{want}: {e}");
            assert!(!e.contains('\n'), "one line: {e}");
        }
    }

    #[test]
    fn the_goal_rule_wraps_periodic_variables_and_holds() {
        let s = SystemSpec::from_json(PENDULUM).unwrap();
        let mut m = s.goal_monitor().unwrap();
        // -pi + 0.05 is 0.05 from pi across the wrap; omega is ignored (null).
        for k in 0..1000 {
            let x = if k < 900 {
                0.0
            } else {
                -std::f64::consts::PI + 0.05
            };
            assert!(!m.observe(&[0.0, 0.0], &[0.0], &[x, 7.0]));
        }
        let o = m.outcome();
        assert!(o.success && o.mu.is_none() && o.steps == 1000);
        // hold 0: ends at the first state within, mu = 1 - steps / horizon.
        let text = PENDULUM.replace("\"hold\": 100", "\"hold\": 0");
        let mut m = SystemSpec::from_json(&text).unwrap().goal_monitor().unwrap();
        assert!(!m.observe(&[0.0, 0.0], &[0.0], &[0.0, 0.0]));
        assert!(m.observe(&[0.0, 0.0], &[0.0], &[3.1, 0.0]));
        assert_eq!(m.outcome().mu, Some(1.0 - 2.0 / 1000.0));
    }
}
