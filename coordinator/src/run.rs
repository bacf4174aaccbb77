//! One training run as `ttpi train` and `ttpi bench` do it: resolve the system and the
//! configuration, start fresh or resume a checkpoint, iterate to the stop, and write the
//! policy file with its run report. Also the evaluation of a policy (or the baseline) on
//! the system's protocol.
//!
//! The policy file is deterministic (see [`crate::policy_file`]); everything that depends
//! on the machine (wall-clock times, the thread count) goes to the [`RunReport`], written
//! next to it as `<policy>.report.json` after every iteration, like the checkpoint.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use worker::rollout::{evaluate, EvalReport};
use worker::systems::build_system;
use worker::System;

use crate::config::TtpiConfig;
use crate::dispatch::Evaluator;
use crate::policy::GreedyPolicy;
use crate::policy_file::{PolicyFile, POLICY_FORMAT, POLICY_VERSION};
use crate::stochastic::StochasticTrainer;
use crate::ttpi::{IterationRecord, StopReason, TrainError, TrainState, Trainer};

/// Called after each iteration with the run, the new state and the run's seconds so far
/// (all sessions).
pub type AfterIteration<'a> = dyn FnMut(&Run, &Arc<TrainState>, f64) -> Result<(), String> + 'a;

/// The two trainers behind one interface (`stochastic` picks one).
trait PolicyIteration {
    fn initial_state(&self) -> Result<TrainState, TrainError>;
    fn iterate(&self, st: &TrainState) -> Result<TrainState, TrainError>;
}

impl PolicyIteration for Trainer<'_> {
    fn initial_state(&self) -> Result<TrainState, TrainError> {
        Trainer::initial_state(self)
    }
    fn iterate(&self, st: &TrainState) -> Result<TrainState, TrainError> {
        Trainer::iterate(self, st)
    }
}

impl PolicyIteration for StochasticTrainer<'_> {
    fn initial_state(&self) -> Result<TrainState, TrainError> {
        StochasticTrainer::initial_state(self)
    }
    fn iterate(&self, st: &TrainState) -> Result<TrainState, TrainError> {
        StochasticTrainer::iterate(self, st)
    }
}

/// What a run measured: the wall-clock side of a policy file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunReport {
    pub system: String,
    pub params: BTreeMap<String, String>,
    /// The configuration as run (with the real `threads`).
    pub config: TtpiConfig,
    pub stop: Option<StopReason>,
    /// Wall-clock seconds of training, all sessions of a resumed run together.
    pub train_seconds: f64,
    /// Every iteration with its timings.
    pub iterations: Vec<IterationRecord>,
}

impl RunReport {
    /// The report path of a policy file: `a/p.json` -> `a/p.report.json`.
    pub fn path_for(policy: &Path) -> PathBuf {
        policy.with_extension("report.json")
    }

    /// Writes the report (pretty JSON). O(iterations).
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let text = serde_json::to_vec_pretty(self).map_err(|e| format!("encoding report: {e}"))?;
        std::fs::write(path, text).map_err(|e| format!("writing {}: {e}", path.display()))
    }

    /// Reads a report. O(file size).
    pub fn load(path: &Path) -> Result<Self, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        serde_json::from_slice(&bytes)
            .map_err(|e| format!("{} is not a ttpi run report ({e})", path.display()))
    }
}

/// Splits `key=value` strings into a map (later keys win). O(pairs).
pub fn parse_sets<S: AsRef<str>>(set: &[S]) -> Result<BTreeMap<String, String>, String> {
    let mut m = BTreeMap::new();
    for s in set {
        let s = s.as_ref();
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| format!("--set '{s}' is not of the form key=value"))?;
        m.insert(k.trim().to_string(), v.trim().to_string());
    }
    Ok(m)
}

/// Sets the global rayon pool to `n` threads (0 = all cores). Only the first call of a
/// process takes effect; later calls are ignored (the pool cannot be rebuilt).
pub fn init_threads(n: usize) {
    let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
}

/// A training run ready to go: system, parameters, configuration and starting state.
pub struct Run {
    pub system: String,
    /// System parameters (`key=value`, the non-config keys of `--set`).
    pub params: BTreeMap<String, String>,
    pub cfg: TtpiConfig,
    pub sys: Box<dyn System>,
    /// The checkpoint's state when resuming (None: start from V = 0).
    start: Option<TrainState>,
    /// Seconds already spent by earlier sessions (from the checkpoint's report).
    prior_seconds: f64,
}

impl Run {
    /// Iterations the checkpoint already holds (0 for a fresh run, and once training
    /// has started). O(1).
    pub fn resumed_iterations(&self) -> usize {
        self.start.as_ref().map_or(0, |s| s.history.len())
    }

    /// Resolves a fresh run or a resumed one. Fresh: the configuration by
    /// [`TtpiConfig::resolve`] (generic defaults < the system's training defaults <
    /// `config_file` (TOML text) < the config keys of `pairs`); the other keys of `pairs`
    /// are system parameters. Resumed: the checkpoint's config and parameters, then
    /// `pairs` (`config_file` is ignored); the timings of the checkpoint's iterations are
    /// taken from `report` when given (the file has them as 0), a stop by
    /// `max_iterations` is lifted when the new limit allows more, and a change of the
    /// system's grids is an error. Cost: O(parameters + iterations).
    pub fn prepare(
        system: &str,
        pairs: &BTreeMap<String, String>,
        config_file: Option<&str>,
        resume: Option<(PolicyFile, Option<RunReport>)>,
    ) -> Result<Run, String> {
        let Some((f, report)) = resume else {
            let params: BTreeMap<String, String> = pairs
                .iter()
                .filter(|(k, _)| !TtpiConfig::is_key(k))
                .map(|(k, v)| (k.clone(), v.clone()))
                .collect();
            let sys = build_system(system, &params).map_err(|e| e.to_string())?;
            let cfg = TtpiConfig::resolve(&sys.training_defaults(), config_file, pairs)?;
            return Ok(Run {
                system: system.to_string(),
                params,
                cfg,
                sys,
                start: None,
                prior_seconds: 0.0,
            });
        };
        if f.system != system {
            return Err(format!(
                "the checkpoint is for system '{}', not '{system}'",
                f.system
            ));
        }
        let mut st = f.state;
        let mut prior_seconds = 0.0;
        if let Some(rep) = report.filter(|r| r.system == f.system) {
            prior_seconds = rep.train_seconds;
            for r in &mut st.history {
                if let Some(t) = rep.iterations.iter().find(|t| t.iteration == r.iteration) {
                    r.seconds_value = t.seconds_value;
                    r.seconds_advantage = t.seconds_advantage;
                    r.seconds_policy = t.seconds_policy;
                    r.seconds_dynamics = t.seconds_dynamics;
                }
            }
        }
        let (mut cfg, mut params) = (f.config, f.params);
        params.extend(cfg.apply(pairs)?);
        let sys = build_system(system, &params).map_err(|e| e.to_string())?;
        let mut grids = sys.state_grids();
        grids.extend(sys.action_grids());
        if grids != st.advantage.grids {
            return Err(format!(
                "the checkpoint's grids do not match system '{system}' with parameters {params:?}"
            ));
        }
        if st.stop == Some(StopReason::MaxIterations) && st.history.len() < cfg.max_iterations {
            st.stop = None;
        }
        let start = Some(st);
        Ok(Run {
            system: system.to_string(),
            params,
            cfg,
            sys,
            start,
            prior_seconds,
        })
    }

    /// Iterates until the stop rule, calling `after(state, seconds)` after each iteration
    /// (seconds: all sessions so far). Returns the final state and the total seconds.
    /// Cost: the training itself; the callback's cost on top.
    pub fn train(&mut self, after: &mut AfterIteration<'_>) -> Result<(TrainState, f64), String> {
        let (st, secs) = self.train_with(None, after)?;
        Ok((Arc::try_unwrap(st).unwrap_or_else(|st| (*st).clone()), secs))
    }

    /// [`Run::train`] with the kernels on `eval` (None: in process), e.g. a
    /// `cluster::RemoteEvaluator` for the same system and parameters. The states are
    /// shared (`Arc`), so a callback may keep one (a [`crate::checkpoint::Checkpointer`]
    /// does) without copying it.
    pub fn train_with(
        &mut self,
        eval: Option<Box<dyn Evaluator>>,
        after: &mut AfterIteration<'_>,
    ) -> Result<(Arc<TrainState>, f64), String> {
        let t0 = Instant::now();
        // A remote evaluator runs the held model and the max backup as job settings of
        // its workers (RemoteEvaluator::with_training_model). (The stochastic trainer
        // refuses the max backup itself; `Held` has no noise model.)
        if let Some(h) = eval.as_ref().and_then(|e| e.hold()) {
            if h != self.cfg.action_hold.max(1) {
                return Err(format!(
                    "the evaluator holds actions {h} steps, the run's action_hold is {}",
                    self.cfg.action_hold
                ));
            }
        }
        if self.cfg.stochastic && self.cfg.action_hold > 1 {
            return Err("action_hold > 1 is not implemented for stochastic training".into());
        }
        let held = worker::held::Held::new(self.sys.as_ref(), self.cfg.action_hold);
        let model: &dyn System = if self.cfg.action_hold > 1 {
            &held
        } else {
            self.sys.as_ref()
        };
        let trainer: Box<dyn PolicyIteration + '_> = match (self.cfg.stochastic, eval) {
            (true, None) => Box::new(StochasticTrainer::new(model, &self.cfg)?),
            (true, Some(e)) => Box::new(StochasticTrainer::with_evaluator(model, &self.cfg, e)?),
            (false, Some(e)) => Box::new(Trainer::with_evaluator(model, &self.cfg, e)?),
            (false, None) => Box::new(Trainer::new(model, &self.cfg)?),
        };
        let mut st = Arc::new(match self.start.take() {
            Some(s) => s,
            None => trainer.initial_state()?,
        });
        while st.stop.is_none() {
            st = Arc::new(trainer.iterate(&st)?);
            after(self, &st, self.prior_seconds + t0.elapsed().as_secs_f64())?;
        }
        Ok((st, self.prior_seconds + t0.elapsed().as_secs_f64()))
    }

    /// The policy file of a state of this run.
    pub fn policy_file(&self, st: &TrainState) -> PolicyFile {
        PolicyFile {
            format: POLICY_FORMAT.into(),
            version: POLICY_VERSION,
            system: self.system.clone(),
            params: self.params.clone(),
            config: self.cfg.clone(),
            state: st.clone(),
        }
    }
}

/// Runs `episodes` episodes of the system's protocol under the greedy `policy`, or under
/// the system's baseline action when `policy` is None. A TTGO failure (not expected on a
/// validated policy) is returned as an error, not a panic. Cost: one batched policy call
/// and one step per time step of the protocol.
pub fn evaluate_policy(
    sys: &dyn System,
    policy: Option<&GreedyPolicy>,
    episodes: usize,
    seed: u64,
) -> Result<EvalReport, String> {
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let failure: Mutex<Option<String>> = Mutex::new(None);
    let act = |s: &[f64], a: &mut [f64]| match policy {
        Some(p) => {
            if let Err(e) = p.act(sys, s, a) {
                a.fill(0.0);
                failure
                    .lock()
                    .expect("no panics while held")
                    .get_or_insert(e.to_string());
            }
        }
        None => {
            for (sp, ap) in s.chunks_exact(ds).zip(a.chunks_exact_mut(da)) {
                sys.baseline_action(sp, ap);
            }
        }
    };
    let rep = evaluate(sys, &act, episodes, seed);
    sys.check_failure()
        .map_err(|e| format!("policy evaluation: {e}"))?;
    match failure.into_inner().expect("no panics while held") {
        Some(e) => Err(format!("policy evaluation: {e}")),
        None => Ok(rep),
    }
}

/// A hard-move(3) run on 12 state nodes, one thread: trains in well under a second, for
/// the tests of what a run writes.
#[cfg(test)]
pub(crate) fn small_test_run(max_iterations: usize) -> Run {
    let pairs: BTreeMap<String, String> = [
        ("actuators", "3".to_string()),
        ("state_nodes", "12".to_string()),
        ("max_iterations", max_iterations.to_string()),
        ("threads", "1".to_string()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    Run::prepare("hard-move", &pairs, None, None).unwrap()
}
