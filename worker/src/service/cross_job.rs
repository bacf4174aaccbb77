//! A [`CrossQuery`]: a whole cross run here, on the job's training model, with the kernel
//! a batch of its kind runs, so the TT is the one the coordinator would have built from
//! batches: the advantage ([`kernels::advantage`]) on the state and action grids, or the
//! Bellman backup of the job's greedy policy ([`kernels::backup`] at the TTGO actions of
//! the role-2 model, as the Policy kernel computes them) on the state grids.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;

use proto::{CrossQuery, CrossReply, Digest, ErrorCode, KernelKind, Message, ModelRole};
use tt::cross::cross;
use tt::{Interp, TtFunction};

use super::{missing_reply, poisoned, Busy, Failure, Service, BACKUP_ACTIONS_PARAM, POLISH_PARAM};
use crate::kernels;
use crate::state_actions::StateActions;
use crate::System;

/// Grid-state actions of one policy (a job and an advantage model), kept across the
/// cross jobs of one policy iteration, which ask for the same states again and again:
/// each state's TTGO query runs once.
pub(super) struct ActionCache {
    key: (Digest, Digest),
    states: StateActions,
    /// TTGO queries run by the cross job now using the cache.
    queries: u64,
}

/// Action caches kept at once (one per policy in use: several for a sweep's jobs).
pub(super) const ACTION_CACHES: usize = 4;

impl Service {
    /// Runs the cross `q` asks for and answers its TT, pivots and report; `Missing` when
    /// the job or a model is not held. Cost: the whole cross (its evaluations on this
    /// worker's threads, and its bookkeeping).
    pub(super) fn cross(&self, q: CrossQuery) -> Result<(Message, String), Failure> {
        let (jid, bid) = (q.job_id, q.batch_id);
        let err = |c: ErrorCode, m: String| (jid, bid, c, m);
        let backup = match q.kernel {
            KernelKind::Advantage => false,
            KernelKind::Backup => true,
            k => {
                return Err(err(
                    ErrorCode::Malformed,
                    format!("a cross job runs the Advantage or Backup kernel, not {k:?}"),
                ))
            }
        };
        let find = |role: ModelRole| {
            q.models
                .iter()
                .find(|m| m.role == role)
                .map(|m| m.hash)
                .ok_or_else(|| {
                    err(
                        ErrorCode::Malformed,
                        format!("a {:?} cross job needs a {role:?} model", q.kernel),
                    )
                })
        };
        let value_hash = find(ModelRole::Value)?;
        let policy_hash = if backup {
            Some(find(ModelRole::Advantage)?)
        } else {
            None
        };
        let job = self.jobs.lock().map_err(poisoned(jid))?.get(jid);
        let (value, policy, missing) = {
            let mut models = self.models.lock().map_err(poisoned(jid))?;
            let v = models.get(value_hash);
            let a = policy_hash.and_then(|h| models.get(h));
            let mut missing = Vec::new();
            if v.is_none() {
                missing.push(value_hash);
            }
            if let (Some(h), None) = (policy_hash, &a) {
                missing.push(h);
            }
            (v, a, missing)
        };
        let (Some(job), Some(value), true) = (job.clone(), value, missing.is_empty()) else {
            return Ok(missing_reply("cross", jid, bid, job.is_none(), missing));
        };
        let (ds, da) = (job.sys.state_dim(), job.sys.action_dim());
        if value.dim() != ds || policy.as_ref().is_some_and(|a| a.dim() != ds + da) {
            return Err(err(
                ErrorCode::Malformed,
                format!("the models' dimensions do not fit {ds} states and {da} actions"),
            ));
        }
        if backup && (job.table.is_some() || job.polish > 0) {
            return Err(err(
                ErrorCode::BadParams,
                format!("a Backup cross job needs a job without {BACKUP_ACTIONS_PARAM} and {POLISH_PARAM}"),
            ));
        }
        let grids: Vec<tt::Grid> = if backup {
            job.state_grids.clone()
        } else {
            job.state_grids.iter().chain(&job.action_grids).cloned().collect()
        };
        let sizes: Vec<usize> = grids.iter().map(tt::Grid::len).collect();
        if let Some(p) = &q.warm {
            p.validate(&sizes)
                .map_err(|e| err(ErrorCode::Malformed, format!("warm-start pivots: {e}")))?;
        }
        let opts = q.spec.options(q.warm);
        let _busy = Busy::new(&self.stats.in_flight);
        let mut cache = match policy_hash {
            Some(h) => Some(self.take_actions((jid, h))?),
            None => None,
        };
        let (mut states, mut actions) = (Vec::new(), Vec::new());
        let run = |sys: &dyn System| -> Result<tt::cross::CrossResult, String> {
            let greedy = match (&policy, policy_hash) {
                (Some(a), Some(h)) => Some(self.policy(a, (h, job.policy, job.hold), sys)?),
                _ => None,
            };
            let black_box = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
                nodes_to_points(&grids, ds, idx, &mut states, &mut actions);
                match (&greedy, cache.as_mut()) {
                    (Some(g), Some(c)) => {
                        let act =
                            |s: &[f64], a: &mut [f64]| g.act(sys, s, a).map_err(|e| format!("policy: {e}"));
                        let new = c.states.get(ds, da, idx, &states, &mut actions, act);
                        c.queries += new.map_err(tt::TtError::Function)? as u64;
                        kernels::backup(sys, &value, &states, &actions, out);
                    }
                    _ => {
                        kernels::advantage(sys, &value, &states, &actions, out);
                    }
                }
                // A system whose step failed (external dynamics) says so.
                job.sys.check_failure().map_err(tt::TtError::Function)
            };
            cross(&sizes, black_box, &opts).map_err(|e| format!("{:?} cross: {e}", q.kernel))
        };
        let res = catch_unwind(AssertUnwindSafe(|| job.with_model(run)))
            .map_err(|_| err(ErrorCode::KernelFailed, "the cross panicked".into()))?
            .map_err(|e| err(ErrorCode::KernelFailed, e))?;
        let mut queries = 0;
        if let Some(c) = cache {
            queries = c.queries;
            self.keep_actions(c)?;
        }
        // A kept advantage is held as if it had been put: the value crosses that follow
        // read it as their policy under the hash the reply names.
        let keep = q.keep.filter(|_| !backup);
        let tt = TtFunction::with_interp(res.tt, grids, keep.unwrap_or(Interp::Linear))
            .map_err(|e| err(ErrorCode::Internal, e.to_string()))?;
        let kept = match keep {
            Some(_) => {
                let blob = proto::encode_model_with(&tt, &self.limits)
                    .map_err(|e| err(ErrorCode::Internal, format!("the kept model: {e}")))?;
                let hash = proto::ModelHash::of(&blob);
                self.models
                    .lock()
                    .map_err(poisoned(jid))?
                    .put(hash, std::sync::Arc::new(tt.clone()));
                Some(hash)
            }
            None => None,
        };
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        self.stats.points.fetch_add(res.evals as u64, Ordering::Relaxed);
        let summary = format!(
            "cross {bid} of job {}: {:?}, {} evaluations in {} calls, ranks {:?}, {:?}{}",
            jid.short(),
            q.kernel,
            res.evals,
            res.calls,
            tt.tt.ranks(),
            res.termination,
            kept.map_or(String::new(), |h| format!(", kept as model {}", h.short()))
        );
        let reply = CrossReply {
            job_id: jid,
            batch_id: bid,
            busy_nanos: self.cpu_since_last_reply(),
            tt,
            pivots: res.pivots,
            evals: res.evals as u64,
            calls: res.calls as u64,
            termination: res.termination,
            sweeps: res.sweeps as u64,
            pivot_error: res.pivot_error,
            holdout_error: res.holdout_error,
            search_error: res.search_error,
            search_evals: res.search_evals as u64,
            policy_queries: queries,
            kept,
        };
        Ok((Message::CrossReply(reply), summary))
    }

    /// The action cache of `key`, taken out (a new one if none is kept), so that no lock
    /// is held while the cross runs.
    fn take_actions(&self, key: (Digest, Digest)) -> Result<ActionCache, Failure> {
        let mut all = self.actions.lock().map_err(poisoned(key.0))?;
        Ok(match all.iter().position(|c| c.key == key) {
            Some(i) => ActionCache {
                queries: 0,
                ..all.remove(i)
            },
            None => ActionCache {
                key,
                states: StateActions::default(),
                queries: 0,
            },
        })
    }

    /// Keeps `c` as the most recent cache, dropping the oldest beyond [`ACTION_CACHES`].
    fn keep_actions(&self, c: ActionCache) -> Result<(), Failure> {
        let mut all = self.actions.lock().map_err(poisoned(c.key.0))?;
        all.retain(|o| o.key != c.key);
        all.push(c);
        if all.len() > ACTION_CACHES {
            all.remove(0);
        }
        Ok(())
    }
}

/// The coordinates of grid points given as node indices (`idx`, rows of `grids.len()`),
/// split into states (the first `ds` variables) and actions, into reused buffers. The
/// same `Grid::node` values the coordinator's `grid_points` gives. O(len).
fn nodes_to_points(
    grids: &[tt::Grid],
    ds: usize,
    idx: &[u32],
    states: &mut Vec<f64>,
    actions: &mut Vec<f64>,
) {
    states.clear();
    actions.clear();
    for p in idx.chunks_exact(grids.len()) {
        let (s, a) = p.split_at(ds);
        states.extend(s.iter().zip(grids).map(|(&i, g)| g.node(i as usize)));
        actions.extend(a.iter().zip(&grids[ds..]).map(|(&i, g)| g.node(i as usize)));
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use proto::{Ack, CrossSpec, JobSpec, ModelPut, ModelRef};
    use tt::cross::CrossOptions;
    use tt::{Grid, TensorTrain};

    use super::*;
    use crate::policy::GreedyPolicy;
    use crate::systems::build_system;

    fn reply(svc: &Service, m: Message) -> Message {
        proto::decode(&svc.handle(&proto::encode(&m).unwrap()).reply).unwrap()
    }

    /// A cross job gives the TT and pivots of the same cross run here on the kernel; it
    /// asks for the job and the model first, and a warm start that does not fit is refused.
    #[test]
    fn a_cross_job_gives_the_local_cross() {
        let params = BTreeMap::from([
            ("actuators".to_string(), "3".to_string()),
            ("state_nodes".to_string(), "9".to_string()),
            ("acc_nodes".to_string(), "5".to_string()),
        ]);
        let sys = build_system("hard-move", &params).unwrap();
        let sg = sys.state_grids();
        let sizes: Vec<usize> = sg.iter().map(Grid::len).collect();
        // V: a smooth rank-1 bowl on the state grids.
        let mut tt = TensorTrain::constant(&sizes, 1.0).unwrap();
        for c in tt.cores_mut() {
            let n = c.data.len() as f64;
            for (i, x) in c.data.iter_mut().enumerate() {
                *x = 1.0 + (i as f64 / n - 0.5).powi(2);
            }
        }
        let value = TtFunction::with_interp(tt, sg, Interp::Linear).unwrap();
        let put = ModelPut::new(proto::encode_model(&value).unwrap());
        let hash = put.hash;
        let job = JobSpec::new("hard-move", params.clone(), vec![]);
        let job_id = job.job_id;
        let opts = CrossOptions {
            tol: 1e-4,
            holdout: 64,
            seed: 5,
            ..CrossOptions::default()
        };
        let query = |warm| {
            Message::CrossQuery(CrossQuery {
                job_id,
                batch_id: 3,
                kernel: KernelKind::Advantage,
                models: vec![ModelRef {
                    role: ModelRole::Value,
                    hash,
                }],
                spec: CrossSpec::of(&opts),
                warm,
                keep: None,
            })
        };
        let svc = Service::new("t", 1, 2);
        match reply(&svc, query(None)) {
            Message::Missing(m) => assert!(m.job && m.models == vec![hash], "{m:?}"),
            other => panic!("expected missing, got {other:?}"),
        }
        assert_eq!(
            reply(&svc, Message::JobPut(job)),
            Message::Ack(Ack { id: job_id })
        );
        assert_eq!(
            reply(&svc, Message::ModelPut(put)),
            Message::Ack(Ack { id: hash })
        );
        // The same cross here, on the kernel an Advantage batch runs.
        let grids: Vec<Grid> = sys.state_grids().into_iter().chain(sys.action_grids()).collect();
        let all: Vec<usize> = grids.iter().map(Grid::len).collect();
        let local = |opts: &CrossOptions| {
            let (mut st, mut ac) = (Vec::new(), Vec::new());
            let f = |idx: &[u32], out: &mut [f64]| {
                nodes_to_points(&grids, sys.state_dim(), idx, &mut st, &mut ac);
                kernels::advantage(sys.as_ref(), &value, &st, &ac, out);
                Ok(())
            };
            cross(&all, f, opts).unwrap()
        };
        let want = local(&opts);
        let got = match reply(&svc, query(None)) {
            Message::CrossReply(c) => c,
            other => panic!("expected a cross reply, got {other:?}"),
        };
        assert_eq!((got.job_id, got.batch_id), (job_id, 3));
        assert_eq!(got.tt.tt, want.tt);
        assert_eq!(got.pivots, want.pivots);
        assert_eq!((got.evals, got.calls), (want.evals as u64, want.calls as u64));
        assert_eq!(got.termination, want.termination);
        assert_eq!(svc.stats.in_flight.load(Ordering::Relaxed), 0);
        // Warm-started from its own pivots: the same as a warm start here.
        let warm = CrossOptions {
            initial_pivots: Some(want.pivots.clone()),
            ..opts.clone()
        };
        let want2 = local(&warm);
        match reply(&svc, query(Some(want.pivots.clone()))) {
            Message::CrossReply(c) => assert_eq!((c.tt.tt, c.pivots), (want2.tt, want2.pivots)),
            other => panic!("expected a cross reply, got {other:?}"),
        }
        // Kept as the model of the value crosses that follow: named in the reply, held
        // under the hash of the blob it travels as, and read by a Backup job unasked.
        let mut keep = match query(None) {
            Message::CrossQuery(q) => q,
            _ => unreachable!(),
        };
        keep.keep = Some(Interp::Cubic);
        let kept = match reply(&svc, Message::CrossQuery(keep)) {
            Message::CrossReply(c) => c,
            other => panic!("expected a cross reply, got {other:?}"),
        };
        assert_eq!(kept.tt.tt, want.tt);
        assert_eq!(kept.tt.interp, vec![Interp::Cubic; all.len()]);
        let hash_of_blob = proto::ModelHash::of(&proto::encode_model(&kept.tt).unwrap());
        assert_eq!(kept.kept, Some(hash_of_blob));
        let backup = Message::CrossQuery(CrossQuery {
            job_id,
            batch_id: 4,
            kernel: KernelKind::Backup,
            models: vec![
                ModelRef {
                    role: ModelRole::Value,
                    hash,
                },
                ModelRef {
                    role: ModelRole::Advantage,
                    hash: hash_of_blob,
                },
            ],
            spec: CrossSpec::of(&opts),
            warm: None,
            keep: None,
        });
        match reply(&svc, backup) {
            Message::CrossReply(c) => assert_eq!((c.batch_id, c.kept), (4, None)),
            other => panic!("expected a cross reply, got {other:?}"),
        }
        // Pivots for other grids: an error reply that says so.
        let mut other = want.pivots.clone();
        other.sizes[0] += 1;
        match reply(&svc, query(Some(other))) {
            Message::Error(e) => {
                assert_eq!(e.code, ErrorCode::Malformed);
                assert!(e.message.contains("warm-start pivots"), "{}", e.message);
            }
            other => panic!("expected an error, got {other:?}"),
        }
    }

    /// A Backup cross job: the backup of the job's greedy policy (TTGO on the role-2
    /// model) over the state grids, as a local cross computes it; a second job on the same
    /// policy runs no TTGO query for the states it already answered.
    #[test]
    fn a_backup_cross_job_gives_the_local_cross_and_caches_actions() {
        let params = BTreeMap::from([
            ("actuators".to_string(), "3".to_string()),
            ("state_nodes".to_string(), "7".to_string()),
            ("acc_nodes".to_string(), "5".to_string()),
        ]);
        let sys = build_system("hard-move", &params).unwrap();
        let sg = sys.state_grids();
        let all: Vec<Grid> = sg.iter().cloned().chain(sys.action_grids()).collect();
        let bump = |grids: &[Grid], k0: usize| {
            let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
            let mut tt = TensorTrain::constant(&sizes, 1.0).unwrap();
            for (k, c) in tt.cores_mut().iter_mut().enumerate() {
                for (i, x) in c.data.iter_mut().enumerate() {
                    *x = 1.0 + ((i * 7 + (k + k0) * 3) % 5) as f64 / 4.0;
                }
            }
            TtFunction::with_interp(tt, grids.to_vec(), Interp::Linear).unwrap()
        };
        let (value, adv) = (bump(&sg, 0), bump(&all, 1));
        let (vput, aput) = (
            ModelPut::new(proto::encode_model(&value).unwrap()),
            ModelPut::new(proto::encode_model(&adv).unwrap()),
        );
        let (vh, ah) = (vput.hash, aput.hash);
        let mut p = params.clone();
        p.insert(crate::service::BEAM_PARAM.into(), "4".into());
        let job = JobSpec::new("hard-move", p, vec![]);
        let job_id = job.job_id;
        let opts = CrossOptions {
            tol: 1e-4,
            holdout: 40,
            seed: 2,
            ..CrossOptions::default()
        };
        let query = Message::CrossQuery(CrossQuery {
            job_id,
            batch_id: 1,
            kernel: KernelKind::Backup,
            models: vec![
                ModelRef {
                    role: ModelRole::Value,
                    hash: vh,
                },
                ModelRef {
                    role: ModelRole::Advantage,
                    hash: ah,
                },
            ],
            spec: CrossSpec::of(&opts),
            warm: None,
            keep: None,
        });
        let svc = Service::new("t", 1, 2);
        assert_eq!(
            reply(&svc, Message::JobPut(job)),
            Message::Ack(Ack { id: job_id })
        );
        assert_eq!(reply(&svc, Message::ModelPut(vput)), Message::Ack(Ack { id: vh }));
        match reply(&svc, query.clone()) {
            Message::Missing(m) => assert!(!m.job && m.models == vec![ah], "{m:?}"),
            other => panic!("expected missing, got {other:?}"),
        }
        assert_eq!(reply(&svc, Message::ModelPut(aput)), Message::Ack(Ack { id: ah }));
        let popts = crate::policy::PolicyOptions {
            beam: 4,
            box_guard: false,
            refine_passes: 3,
            round_tol: 0.0,
            refine_window: 0,
        };
        let greedy = GreedyPolicy::new(&adv, sys.as_ref(), &popts).unwrap();
        let sizes: Vec<usize> = sg.iter().map(Grid::len).collect();
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        let (mut st, mut unused) = (Vec::new(), Vec::new());
        let mut asked = 0;
        let want = cross(
            &sizes,
            |idx: &[u32], out: &mut [f64]| {
                nodes_to_points(&sg, ds, idx, &mut st, &mut unused);
                let mut a = vec![0.0; out.len() * da];
                greedy.act(sys.as_ref(), &st, &mut a).unwrap();
                asked += out.len();
                kernels::backup(sys.as_ref(), &value, &st, &a, out);
                Ok(())
            },
            &opts,
        )
        .unwrap();
        let first = match reply(&svc, query.clone()) {
            Message::CrossReply(c) => c,
            other => panic!("expected a cross reply, got {other:?}"),
        };
        assert_eq!((&first.tt.tt, &first.pivots), (&want.tt, &want.pivots));
        // The cross asks each state once: one TTGO query per evaluation.
        assert_eq!(first.policy_queries, asked as u64);
        let second = match reply(&svc, query) {
            Message::CrossReply(c) => c,
            other => panic!("expected a cross reply, got {other:?}"),
        };
        assert_eq!(second.tt.tt, want.tt);
        assert_eq!(second.policy_queries, 0, "the same states: all cached");
    }
}
