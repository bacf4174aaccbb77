//! A [`CrossQuery`]: the whole advantage cross run here, on the job's training model,
//! with the kernel an Advantage batch runs ([`kernels::advantage`] on grid nodes), so the
//! TT is the one the coordinator would have built from batches.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;

use proto::{CrossQuery, CrossReply, ErrorCode, KernelKind, Message, Missing, ModelRole};
use tt::cross::cross;
use tt::{Interp, TtFunction};

use super::{poisoned, process_cpu_nanos, Busy, Failure, Service};
use crate::kernels;
use crate::System;

impl Service {
    /// Runs the cross `q` asks for and answers its TT, pivots and report; `Missing` when
    /// the job or the value model is not held. Cost: the whole cross (its evaluations on
    /// this worker's threads, and its bookkeeping).
    pub(super) fn cross(&self, q: CrossQuery) -> Result<(Message, String), Failure> {
        let (jid, bid) = (q.job_id, q.batch_id);
        let err = |c: ErrorCode, m: String| (jid, bid, c, m);
        if q.kernel != KernelKind::Advantage {
            return Err(err(
                ErrorCode::Malformed,
                format!("a cross job runs the Advantage kernel, not {:?}", q.kernel),
            ));
        }
        let Some(r) = q.models.iter().find(|m| m.role == ModelRole::Value) else {
            return Err(err(
                ErrorCode::Malformed,
                "a cross job needs a Value model".into(),
            ));
        };
        let job = self.jobs.lock().map_err(poisoned(jid))?.get(jid);
        let f = self.models.lock().map_err(poisoned(jid))?.get(r.hash);
        let (Some(job), Some(f)) = (job.clone(), f.clone()) else {
            let m = Missing {
                job_id: jid,
                job: job.is_none(),
                models: if f.is_none() { vec![r.hash] } else { vec![] },
            };
            let summary = format!(
                "cross {bid} of job {}: missing job {} models {:?}",
                jid.short(),
                m.job,
                m.models
            );
            return Ok((Message::Missing(m), summary));
        };
        let ds = job.sys.state_dim();
        if f.dim() != ds {
            return Err(err(
                ErrorCode::Malformed,
                format!("the Value model has {} variables, {ds} expected", f.dim()),
            ));
        }
        let grids: Vec<tt::Grid> = job.state_grids.iter().chain(&job.action_grids).cloned().collect();
        let sizes: Vec<usize> = grids.iter().map(tt::Grid::len).collect();
        if let Some(p) = &q.warm {
            p.validate(&sizes)
                .map_err(|e| err(ErrorCode::Malformed, format!("warm-start pivots: {e}")))?;
        }
        let opts = q.spec.options(q.warm);
        let _busy = Busy::new(&self.stats.in_flight);
        let (mut states, mut actions) = (Vec::new(), Vec::new());
        let run = |sys: &dyn System| {
            let black_box = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
                nodes_to_points(&grids, ds, idx, &mut states, &mut actions);
                kernels::advantage(sys, &f, &states, &actions, out);
                // A system whose step failed (external dynamics) says so.
                job.sys.check_failure().map_err(tt::TtError::Function)
            };
            cross(&sizes, black_box, &opts)
        };
        let res = catch_unwind(AssertUnwindSafe(|| job.with_model(run)))
            .map_err(|_| err(ErrorCode::KernelFailed, "the cross panicked".into()))?
            .map_err(|e| err(ErrorCode::KernelFailed, format!("advantage cross: {e}")))?;
        let tt = TtFunction::new(res.tt, grids, vec![Interp::Linear; sizes.len()])
            .map_err(|e| err(ErrorCode::Internal, e.to_string()))?;
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        self.stats.points.fetch_add(res.evals as u64, Ordering::Relaxed);
        let summary = format!(
            "cross {bid} of job {}: {} evaluations in {} calls, ranks {:?}, {:?}",
            jid.short(),
            res.evals,
            res.calls,
            tt.tt.ranks(),
            res.termination
        );
        let reply = CrossReply {
            job_id: jid,
            batch_id: bid,
            busy_nanos: {
                let now = process_cpu_nanos();
                now.saturating_sub(self.stats.cpu_reported.swap(now, Ordering::Relaxed))
            },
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
        };
        Ok((Message::CrossReply(reply), summary))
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
        let ds = sys.state_dim();
        let (mut st, mut ac) = (Vec::new(), Vec::new());
        let want = cross(
            &all,
            |idx: &[u32], out: &mut [f64]| {
                nodes_to_points(&grids, ds, idx, &mut st, &mut ac);
                kernels::advantage(sys.as_ref(), &value, &st, &ac, out);
                Ok(())
            },
            &opts,
        )
        .unwrap();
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
        let (mut st, mut ac) = (Vec::new(), Vec::new());
        let want2 = cross(
            &all,
            |idx: &[u32], out: &mut [f64]| {
                nodes_to_points(&grids, ds, idx, &mut st, &mut ac);
                kernels::advantage(sys.as_ref(), &value, &st, &ac, out);
                Ok(())
            },
            &warm,
        )
        .unwrap();
        match reply(&svc, query(Some(want.pivots.clone()))) {
            Message::CrossReply(c) => assert_eq!((c.tt.tt, c.pivots), (want2.tt, want2.pivots)),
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
}
