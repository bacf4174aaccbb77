//! [`RemoteEvaluator`]: the [`Evaluator`] of one job over a [`Pool`] of `ttpi-worker`s.
//!
//! A request (one cross block) becomes batches of `batch_size` points; the pool sends
//! them, re-dispatches failures and falls back to in process. Each point's value comes
//! from the same kernel functions whichever way it went, so the result is bit-identical
//! to [`crate::dispatch::InProcess`] whatever the split, the workers or the faults.
//!
//! The job id is the SHA3-256 of the job's canonical spec (system, sorted parameters,
//! policy options; [`JobSpec::content_id`]): two coordinators sharing workers and running
//! the same job agree on it, different jobs differ, and a worker checks it against the
//! spec it is sent, so nobody can put another spec under it.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use proto::{Digest, JobSpec, KernelKind, Message, ModelPut, ModelRef, ModelRole};
use tt::Grid;
use worker::held::Held;
use worker::kernels;
use worker::policy::PolicyOptions;
use worker::service::{
    BACKUP_ACTIONS_PARAM, BEAM_PARAM, DEFAULT_BEAM, GUARD_PARAM, HOLD_PARAM, POLISH_PARAM, REFINE_PARAM,
};
use worker::systems::build_system;
use worker::System;

use super::pool::{Counters, JobWire, ModelWire, Pool};

mod cross_job;
mod source;
use crate::dispatch::{grid_points, Evaluator, GreedyCache, Model};
pub use cross_job::CROSS_TIMEOUT;
use source::{Points, Source};

/// Models kept encoded for sending (the current V, its cubic copy, the policy).
const BLOB_CACHE: usize = 4;

/// The evaluator of one job (a system with its parameters) on the pool's workers.
pub struct RemoteEvaluator {
    pool: Arc<Pool>,
    system: String,
    params: BTreeMap<String, String>,
    /// The same system, for in-process fallback and shape checks.
    sys: Box<dyn System>,
    /// Its state then action grids, when every one has at most 2^16 nodes: what the
    /// workers map node indices through (see [`Evaluator::advantage_on_grid`]).
    node_grids: Option<Vec<Grid>>,
    /// The training model's hold (1: the system itself) and the max backup's nodes per
    /// action variable: job settings the workers apply too.
    hold: usize,
    backup_actions: Option<usize>,
    /// Coordinate passes of the Polish kernel (`train_lookahead`; 0: none), a job setting.
    polish_passes: usize,
    jobs: Mutex<BTreeMap<(usize, usize, bool), Arc<JobWire>>>,
    blobs: Mutex<Vec<(u64, Arc<ModelWire>)>>,
    /// The last kept cross result (its hash as the worker computed it, and the function).
    kept: Mutex<Option<(Digest, tt::TtFunction)>>,
    policy: GreedyCache,
    /// This job's traffic and faults.
    pub counters: Arc<Counters>,
}

impl RemoteEvaluator {
    /// An evaluator of `system` with `params` (system parameters only) on `pool`.
    /// Errors when the system cannot be built here (the workers would refuse it too).
    pub fn new(pool: Arc<Pool>, system: &str, params: &BTreeMap<String, String>) -> Result<Self, String> {
        let sys = build_system(system, params).map_err(|e| e.to_string())?;
        Ok(RemoteEvaluator {
            pool,
            system: system.to_string(),
            params: params.clone(),
            node_grids: {
                let g: Vec<Grid> = sys.state_grids().into_iter().chain(sys.action_grids()).collect();
                g.iter().all(|g| g.len() <= 1 << 16).then_some(g)
            },
            sys,
            hold: 1,
            backup_actions: None,
            polish_passes: 0,
            jobs: Mutex::new(BTreeMap::new()),
            blobs: Mutex::new(Vec::new()),
            kept: Mutex::new(None),
            policy: GreedyCache::default(),
            counters: Arc::new(Counters::default()),
        })
    }

    /// The same evaluator on the training model that holds each action `hold` steps, with
    /// a max backup over `backup_actions` nodes per action variable when given (the
    /// `action_hold` and `backup = max` training modes; the workers build the same).
    pub fn with_training_model(mut self, hold: usize, backup_actions: Option<usize>) -> Self {
        self.hold = hold.max(1);
        self.backup_actions = backup_actions;
        self
    }

    /// The same evaluator whose jobs polish the training policy's actions by `passes`
    /// coordinate passes (`train_lookahead`, the Polish kernel); 0: no polish.
    pub fn with_polish(mut self, passes: usize) -> Self {
        self.polish_passes = passes;
        self
    }

    /// Runs `f` on the training model: the system, or it held `hold` steps.
    fn with_model<R>(&self, f: impl FnOnce(&dyn System) -> R) -> R {
        if self.hold > 1 {
            f(&Held::new(self.sys.as_ref(), self.hold))
        } else {
            f(self.sys.as_ref())
        }
    }

    /// The shared counters of this job (keep a clone to read them after training).
    pub fn counters(&self) -> Arc<Counters> {
        self.counters.clone()
    }

    /// The job for policy options `opts`; `None` (kernels that read no policy): any job
    /// already made, else one with the worker's default policy options.
    fn job(&self, opts: Option<&PolicyOptions>) -> Result<Arc<JobWire>, String> {
        let mut jobs = self.jobs.lock().map_err(|_| "job cache poisoned".to_string())?;
        let key = match opts {
            Some(o) => (o.beam, o.refine_passes, o.box_guard),
            None => match jobs.values().next() {
                Some(j) => return Ok(j.clone()),
                None => (DEFAULT_BEAM, 3, false),
            },
        };
        if let Some(j) = jobs.get(&key) {
            return Ok(j.clone());
        }
        let mut params = self.params.clone();
        params.insert(BEAM_PARAM.into(), key.0.to_string());
        params.insert(REFINE_PARAM.into(), key.1.to_string());
        params.insert(GUARD_PARAM.into(), key.2.to_string());
        if self.hold > 1 {
            params.insert(HOLD_PARAM.into(), self.hold.to_string());
        }
        if let Some(k) = self.backup_actions {
            params.insert(BACKUP_ACTIONS_PARAM.into(), k.to_string());
        }
        if self.polish_passes > 0 {
            params.insert(POLISH_PARAM.into(), self.polish_passes.to_string());
        }
        let spec = JobSpec::new(&self.system, params, vec![]);
        let job_id = spec.job_id;
        let frame = proto::encode(&Message::JobPut(spec)).map_err(|e| format!("job spec: {e}"))?;
        let j = Arc::new(JobWire { job_id, frame });
        jobs.insert(key, j.clone());
        Ok(j)
    }

    /// A model a worker made and holds (a kept cross result): the next [`Self::blob`] of
    /// an equal function takes its hash instead of encoding and hashing it here.
    fn remember_kept(&self, hash: Digest, f: tt::TtFunction) -> Result<(), String> {
        *self.kept.lock().map_err(|_| "model cache poisoned".to_string())? = Some((hash, f));
        Ok(())
    }

    fn blob(&self, m: &Model) -> Result<Arc<ModelWire>, String> {
        let mut blobs = self
            .blobs
            .lock()
            .map_err(|_| "model cache poisoned".to_string())?;
        if let Some((_, w)) = blobs.iter().find(|(s, _)| *s == m.serial()) {
            return Ok(w.clone());
        }
        // A kept model: the same content (compared, O(parameters)), so the same blob.
        // Another model (a value cross job asks for its value first) leaves it kept.
        let mut kept = self.kept.lock().map_err(|_| "model cache poisoned".to_string())?;
        if kept.as_ref().is_some_and(|(_, f)| *f == m.function) {
            let (hash, f) = kept.take().expect("checked");
            let _ = m.hash_with(|_| hash.0);
            let w = Arc::new(ModelWire::deferred(hash, f));
            if blobs.len() >= BLOB_CACHE {
                blobs.remove(0);
            }
            blobs.push((m.serial(), w.clone()));
            return Ok(w);
        }
        drop(kept);
        let blob = proto::encode_model(&m.function).map_err(|e| format!("model: {e}"))?;
        let put = ModelPut::new(blob);
        let hash = put.hash;
        // The wire hash is the Model's content hash: remember it there too.
        let _ = m.hash_with(|_| hash.0);
        let frame = proto::encode(&Message::ModelPut(put)).map_err(|e| format!("model frame: {e}"))?;
        let w = Arc::new(ModelWire::new(hash, frame));
        if blobs.len() >= BLOB_CACHE {
            blobs.remove(0);
        }
        blobs.push((m.serial(), w.clone()));
        Ok(w)
    }

    fn q_request(
        &self,
        kernel: KernelKind,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        let (ds, da) = (self.sys.state_dim(), self.sys.action_dim());
        if states.len() != out.len() * ds || actions.len() != out.len() * da {
            return Err(format!(
                "{} states and {} actions for {} points",
                states.len(),
                actions.len(),
                out.len()
            ));
        }
        if out.is_empty() {
            return Ok(0.0);
        }
        let job = self.job(None)?;
        let model = self.blob(value)?;
        let src = Source {
            job_id: job.job_id,
            kernel,
            model: ModelRef {
                role: ModelRole::Value,
                hash: model.hash,
            },
            n: out.len(),
            points: Points::Coords {
                states,
                ds,
                actions: Some((actions, da)),
            },
            out: Mutex::new(out),
            cols: 1,
            local: &|s, n, o: &mut [f64]| {
                let (st, ac) = (&states[s * ds..(s + n) * ds], &actions[s * da..(s + n) * da]);
                self.with_model(|sys| {
                    if kernel == KernelKind::Backup {
                        kernels::backup(sys, &value.function, st, ac, o);
                    } else {
                        kernels::advantage(sys, &value.function, st, ac, o);
                    }
                });
                Ok(())
            },
        };
        self.pool.run(&job, &model, &src, &self.counters)?;
        // A batch that failed on every worker was evaluated here: its step may have failed.
        self.sys.check_failure()?;
        // Thread-seconds in `step` are the workers' and not reported back.
        Ok(0.0)
    }
}

impl Evaluator for RemoteEvaluator {
    fn backup(&self, value: &Model, states: &[f64], actions: &[f64], out: &mut [f64]) -> Result<f64, String> {
        self.q_request(KernelKind::Backup, value, states, actions, out)
    }

    fn advantage(
        &self,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        self.q_request(KernelKind::Advantage, value, states, actions, out)
    }

    fn advantage_on_grid(
        &self,
        value: &Model,
        grids: &[Grid],
        state_dim: usize,
        idx: &[u32],
        out: &mut [f64],
    ) -> Result<f64, String> {
        // Indices mean nodes of the workers' grids: only when the caller's are those.
        let ds = self.sys.state_dim();
        if self.node_grids.as_deref() != Some(grids) || state_dim != ds {
            let (states, actions) = grid_points(grids, state_dim, idx, out.len())?;
            return self.advantage(value, &states, &actions, out);
        }
        let d = grids.len();
        if idx.len() != out.len() * d {
            return Err(format!(
                "{} node indices for {} points of {d} variables",
                idx.len(),
                out.len()
            ));
        }
        if out.is_empty() {
            return Ok(0.0);
        }
        let job = self.job(None)?;
        let model = self.blob(value)?;
        let src = Source {
            job_id: job.job_id,
            kernel: KernelKind::Advantage,
            model: ModelRef {
                role: ModelRole::Value,
                hash: model.hash,
            },
            n: out.len(),
            points: Points::Nodes { idx, ds },
            out: Mutex::new(out),
            cols: 1,
            local: &|s, n, o: &mut [f64]| {
                let (st, ac) = grid_points(grids, ds, &idx[s * d..(s + n) * d], n)?;
                self.with_model(|sys| kernels::advantage(sys, &value.function, &st, &ac, o));
                Ok(())
            },
        };
        self.pool.run(&job, &model, &src, &self.counters)?;
        // A batch that failed on every worker was evaluated here: its step may have failed.
        self.sys.check_failure()?;
        Ok(0.0)
    }

    fn hold(&self) -> Option<usize> {
        Some(self.hold)
    }

    fn advantage_cross(
        &self,
        value: &Model,
        sizes: &[usize],
        opts: &tt::cross::CrossOptions,
        interp: tt::Interp,
    ) -> Option<Result<tt::cross::CrossResult, String>> {
        self.advantage_job(value, sizes, opts, interp)
    }

    fn value_cross(
        &self,
        value: &Model,
        policy: &Model,
        policy_opts: &PolicyOptions,
        sizes: &[usize],
        opts: &tt::cross::CrossOptions,
    ) -> Option<Result<(tt::cross::CrossResult, usize), String>> {
        self.value_job(value, policy, policy_opts, sizes, opts)
    }

    fn advantage_noisy(
        &self,
        value: &Model,
        states: &[f64],
        actions: &[f64],
        noise: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        let (ds, da, dn) = (self.sys.state_dim(), self.sys.action_dim(), self.sys.noise_dim());
        let n = out.len();
        if states.len() != n * ds || actions.len() != n * da || noise.len() != n * dn {
            return Err(format!(
                "{} states, {} actions and {} noise values for {n} points",
                states.len(),
                actions.len(),
                noise.len()
            ));
        }
        if self.hold > 1 {
            return Err("the held model has no noise (action_hold > 1 with stochastic training)".into());
        }
        if n == 0 {
            return Ok(0.0);
        }
        // On the wire each point's action row is its action, then its noise.
        let mut rows = Vec::with_capacity(n * (da + dn));
        for p in 0..n {
            rows.extend_from_slice(&actions[p * da..(p + 1) * da]);
            rows.extend_from_slice(&noise[p * dn..(p + 1) * dn]);
        }
        let job = self.job(None)?;
        let model = self.blob(value)?;
        let src = Source {
            job_id: job.job_id,
            kernel: KernelKind::AdvantageNoisy,
            model: ModelRef {
                role: ModelRole::Value,
                hash: model.hash,
            },
            n,
            points: Points::Coords {
                states,
                ds,
                actions: Some((&rows, da + dn)),
            },
            out: Mutex::new(out),
            cols: 1,
            local: &|s, m, o: &mut [f64]| {
                kernels::advantage_noisy(
                    self.sys.as_ref(),
                    &value.function,
                    &states[s * ds..(s + m) * ds],
                    &actions[s * da..(s + m) * da],
                    &noise[s * dn..(s + m) * dn],
                    o,
                );
                Ok(())
            },
        };
        self.pool.run(&job, &model, &src, &self.counters)?;
        // A batch that failed on every worker was evaluated here: its step may have failed.
        self.sys.check_failure()?;
        Ok(0.0)
    }

    fn backup_max(
        &self,
        value: &Model,
        table: &[f64],
        states: &[f64],
        out: &mut [f64],
    ) -> Result<f64, String> {
        let ds = self.sys.state_dim();
        if states.len() != out.len() * ds {
            return Err(format!("{} state values for {} points", states.len(), out.len()));
        }
        // The workers rebuild the table from the job's node count: it must be this one.
        let Some(k) = self.backup_actions else {
            return Err("a max backup needs the evaluator's backup_actions (with_training_model)".into());
        };
        let mine = self.with_model(|sys| kernels::action_table(sys, k, kernels::MAX_TABLE_ACTIONS))?;
        if mine != table {
            return Err(format!(
                "the max backup's table is not the {k}-node table the workers build"
            ));
        }
        if out.is_empty() {
            return Ok(0.0);
        }
        let job = self.job(None)?;
        let model = self.blob(value)?;
        let src = Source {
            job_id: job.job_id,
            kernel: KernelKind::BackupMax,
            model: ModelRef {
                role: ModelRole::Value,
                hash: model.hash,
            },
            n: out.len(),
            points: Points::Coords {
                states,
                ds,
                actions: None,
            },
            out: Mutex::new(out),
            cols: 1,
            local: &|s, n, o: &mut [f64]| {
                self.with_model(|sys| {
                    kernels::backup_max(sys, &value.function, table, &states[s * ds..(s + n) * ds], o)
                });
                Ok(())
            },
        };
        self.pool.run(&job, &model, &src, &self.counters)?;
        // A batch that failed on every worker was evaluated here: its step may have failed.
        self.sys.check_failure()?;
        Ok(0.0)
    }

    fn policy(
        &self,
        advantage: &Model,
        opts: &PolicyOptions,
        states: &[f64],
        actions: &mut [f64],
    ) -> Result<(), String> {
        let (ds, da) = (self.sys.state_dim(), self.sys.action_dim());
        let n = states.len() / ds;
        if states.len() != n * ds || actions.len() != n * da {
            return Err(format!(
                "{} states for {} action values",
                states.len(),
                actions.len()
            ));
        }
        if n == 0 {
            return Ok(());
        }
        let job = self.job(Some(opts))?;
        let model = self.blob(advantage)?;
        let local = |s: usize, m: usize, o: &mut [f64]| -> Result<(), String> {
            self.with_model(|sys| {
                self.policy
                    .get(sys, advantage, opts)?
                    .act(sys, &states[s * ds..(s + m) * ds], o)
                    .map_err(|e| format!("policy: {e}"))
            })
        };
        let src = Source {
            job_id: job.job_id,
            kernel: KernelKind::Policy,
            model: ModelRef {
                role: ModelRole::Advantage,
                hash: model.hash,
            },
            n,
            points: Points::Coords {
                states,
                ds,
                actions: None,
            },
            out: Mutex::new(actions),
            cols: da,
            local: &local,
        };
        self.pool.run(&job, &model, &src, &self.counters)?;
        self.sys.check_failure()
    }

    fn polish(
        &self,
        value: &Model,
        passes: usize,
        states: &[f64],
        actions: &mut [f64],
    ) -> Result<(), String> {
        crate::dispatch::check_polish(self.sys.as_ref(), passes, states, actions)?;
        if passes != self.polish_passes {
            return Err(format!(
                "{passes} polish passes asked of an evaluator whose jobs polish with {}",
                self.polish_passes
            ));
        }
        let (ds, da) = (self.sys.state_dim(), self.sys.action_dim());
        let n = states.len() / ds;
        if n == 0 || passes == 0 {
            return Ok(());
        }
        let job = self.job(None)?;
        let model = self.blob(value)?;
        // The starting actions go out; the polished ones come back into `actions`.
        let start = actions.to_vec();
        let local = |s: usize, m: usize, o: &mut [f64]| -> Result<(), String> {
            o.copy_from_slice(&start[s * da..(s + m) * da]);
            self.with_model(|sys| {
                kernels::polish(sys, &value.function, passes, &states[s * ds..(s + m) * ds], o)
            });
            Ok(())
        };
        let src = Source {
            job_id: job.job_id,
            kernel: KernelKind::Polish,
            model: ModelRef {
                role: ModelRole::Value,
                hash: model.hash,
            },
            n,
            points: Points::Coords {
                states,
                ds,
                actions: Some((&start, da)),
            },
            out: Mutex::new(actions),
            cols: da,
            local: &local,
        };
        self.pool.run(&job, &model, &src, &self.counters)?;
        self.sys.check_failure()
    }
}
