//! `--cross-on workers`: each advantage cross, and each value update's cross, as one
//! cross job ([`proto::CrossQuery`]) on one worker, instead of one request round per rook
//! pass (and one per policy query) from here.
//!
//! The worker runs `tt::cross::cross` with the options and warm-start pivots sent, on the
//! job's training model, with the kernel of an Advantage batch (or of a Backup batch at
//! the actions its Policy kernel gives), so the TT and pivots it answers are those the
//! coordinator would have built. It keeps an advantage it built as the model the next
//! value crosses read (under the hash of the blob it answers), so that model is never
//! sent back: the pool records that the worker holds it and prefers it for those jobs,
//! and [`RemoteEvaluator`] names the equal function by that hash, encoding it only if
//! another worker must be given it. The pool treats a cross job as a
//! one-point request: sent after the job and the value model, re-dispatched to another
//! worker when it fails (its worker lost, an error reply, [`CROSS_TIMEOUT`]), run here
//! after [`super::super::pool::MAX_ATTEMPTS`] failures, and never hedged (a copy would
//! double a long computation whenever one cross takes longer than the ones before it).

use std::sync::Mutex;
use std::time::Duration;

use proto::{CrossQuery, CrossSpec, Digest, KernelKind, Message, ModelRef, ModelRole};
use tt::cross::{cross, CrossOptions, CrossResult, Pivots};
use tt::TtFunction;

use super::super::pool::{BatchSource, JobWire, ModelWire};
use super::RemoteEvaluator;
use crate::dispatch::{grid_points, Model};
use tt::Grid;
use worker::kernels;
use worker::policy::PolicyOptions;

/// A cross job in flight longer than this (or the batch timeout, when longer) is sent to
/// another worker. A worker that is lost is noticed by its liveliness long before.
pub const CROSS_TIMEOUT: Duration = Duration::from_secs(3600);

/// One cross job as the pool sees it.
struct CrossSource<'a> {
    job_id: Digest,
    kernel: KernelKind,
    models: Vec<ModelRef>,
    spec: CrossSpec,
    warm: Option<&'a Pivots>,
    sizes: &'a [usize],
    keep: Option<tt::Interp>,
    out: Mutex<Option<(CrossResult, u64)>>,
    /// The kept result's hash and function, when the worker kept it.
    kept: Mutex<Option<(Digest, TtFunction)>>,
    local: &'a (dyn Fn() -> Result<(CrossResult, u64), String> + Sync),
}

impl BatchSource for CrossSource<'_> {
    fn points(&self) -> usize {
        1
    }

    fn kernel(&self) -> KernelKind {
        self.kernel
    }

    fn frame(&self, batch_id: u64, _start: usize, _n: usize) -> Result<Vec<u8>, String> {
        proto::encode(&Message::CrossQuery(CrossQuery {
            job_id: self.job_id,
            batch_id,
            kernel: self.kernel,
            models: self.models.clone(),
            spec: self.spec.clone(),
            warm: self.warm.cloned(),
            keep: self.keep,
        }))
        .map_err(|e| format!("cross query: {e}"))
    }

    fn accept(&self, reply: &Message, batch_id: u64, _start: usize, _n: usize) -> Result<(), String> {
        let c = match reply {
            Message::CrossReply(c) if c.job_id == self.job_id && c.batch_id == batch_id => c,
            Message::CrossReply(c) => {
                return Err(format!(
                    "a cross reply for job {} batch {}, expected job {} batch {batch_id}",
                    c.job_id, c.batch_id, self.job_id
                ))
            }
            Message::Error(e) => return Err(format!("error reply ({:?}): {}", e.code, e.message)),
            other => return Err(format!("unexpected {} reply", proto::codec::kind_name(other))),
        };
        // The decoder checked the TT against the pivots; both must fit this cross.
        c.pivots
            .validate(self.sizes)
            .map_err(|e| format!("cross reply: {e}"))?;
        let res = CrossResult {
            tt: c.tt.tt.clone(),
            evals: c.evals as usize,
            calls: c.calls as usize,
            termination: c.termination,
            sweeps: c.sweeps as usize,
            pivot_error: c.pivot_error,
            holdout_error: c.holdout_error,
            pivots: c.pivots.clone(),
            search_error: c.search_error,
            search_evals: c.search_evals as usize,
        };
        *self.out.lock().map_err(|_| "cross result poisoned".to_string())? = Some((res, c.policy_queries));
        *self
            .kept
            .lock()
            .map_err(|_| "cross result poisoned".to_string())? = c.kept.map(|h| (h, c.tt.clone()));
        Ok(())
    }

    fn local(&self, _start: usize, _n: usize) -> Result<(), String> {
        let res = (self.local)()?;
        *self.out.lock().map_err(|_| "cross result poisoned".to_string())? = Some(res);
        Ok(())
    }

    fn timeout(&self, batch_timeout: Duration) -> Duration {
        batch_timeout.max(CROSS_TIMEOUT)
    }

    fn hedged(&self) -> bool {
        false
    }
}

impl RemoteEvaluator {
    /// True when this evaluator's crosses go to workers as cross jobs: the pool runs them
    /// and the workers' grids are the cross's (`grids` of them, `sizes`).
    fn runs_cross_jobs(&self, grids: usize, sizes: &[usize]) -> Option<&[Grid]> {
        let all = self.node_grids.as_deref()?;
        let g = &all[..grids.min(all.len())];
        (self.pool.options().cross_jobs
            && g.len() == grids
            && g.iter().map(Grid::len).eq(sizes.iter().copied()))
        .then_some(g)
    }

    /// The advantage cross of `value` as a cross job (module doc); `None` unless the pool
    /// runs cross jobs and the workers' grids are the cross's (`sizes`).
    pub(super) fn advantage_job(
        &self,
        value: &Model,
        sizes: &[usize],
        opts: &CrossOptions,
        interp: tt::Interp,
    ) -> Option<Result<CrossResult, String>> {
        let grids = self.runs_cross_jobs(sizes.len(), sizes)?;
        let ds = self.sys.state_dim();
        let run = || -> Result<CrossResult, String> {
            let job = self.job(None)?;
            let model = self.blob(value)?;
            // The fallback: the same cross here, with the kernel of an Advantage batch.
            let local = || -> Result<(CrossResult, u64), String> {
                self.with_model(|sys| {
                    let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
                        let (st, ac) =
                            grid_points(grids, ds, idx, out.len()).map_err(tt::TtError::Function)?;
                        kernels::advantage(sys, &value.function, &st, &ac, out);
                        self.sys.check_failure().map_err(tt::TtError::Function)
                    };
                    cross(sizes, f, opts)
                })
                .map(|r| (r, 0))
                .map_err(|e| format!("advantage cross: {e}"))
            };
            self.run_job(
                &job,
                &[(ModelRole::Value, &model)],
                KernelKind::Advantage,
                sizes,
                opts,
                Some(interp),
                &local,
            )
            .map(|(r, _)| r)
        };
        Some(run())
    }

    /// The value cross of one update (the backup of `policy`'s greedy actions on
    /// `value`) as a cross job, with the TTGO queries it ran; `None` as for
    /// [`RemoteEvaluator::advantage_job`], and for a job that polishes or takes the max
    /// backup.
    pub(super) fn value_job(
        &self,
        value: &Model,
        policy: &Model,
        policy_opts: &PolicyOptions,
        sizes: &[usize],
        opts: &CrossOptions,
    ) -> Option<Result<(CrossResult, usize), String>> {
        let ds = self.sys.state_dim();
        if self.polish_passes > 0 || self.backup_actions.is_some() {
            return None;
        }
        let grids = self.runs_cross_jobs(ds, sizes)?;
        let run = || -> Result<(CrossResult, usize), String> {
            let job = self.job(Some(policy_opts))?;
            let vblob = self.blob(value)?;
            let ablob = self.blob(policy)?;
            // The fallback: the same cross here, the greedy actions by the same TTGO.
            let local = || -> Result<(CrossResult, u64), String> {
                self.with_model(|sys| {
                    let greedy = self
                        .policy
                        .get(sys, policy, policy_opts)
                        .map_err(tt::TtError::Function)?;
                    let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
                        let (st, _) =
                            grid_points(grids, ds, idx, out.len()).map_err(tt::TtError::Function)?;
                        let mut ac = vec![0.0; out.len() * self.sys.action_dim()];
                        greedy
                            .act(sys, &st, &mut ac)
                            .map_err(|e| tt::TtError::Function(format!("policy: {e}")))?;
                        kernels::backup(sys, &value.function, &st, &ac, out);
                        self.sys.check_failure().map_err(tt::TtError::Function)
                    };
                    cross(sizes, f, opts)
                })
                .map(|r| {
                    let n = r.evals as u64;
                    (r, n)
                })
                .map_err(|e| format!("value cross: {e}"))
            };
            self.run_job(
                &job,
                &[(ModelRole::Value, &vblob), (ModelRole::Advantage, &ablob)],
                KernelKind::Backup,
                sizes,
                opts,
                None,
                &local,
            )
            .map(|(r, q)| (r, q as usize))
        };
        Some(run())
    }

    /// Sends one cross job reading `models` (each with its role) over the pool and
    /// returns its result.
    #[allow(clippy::too_many_arguments)]
    fn run_job(
        &self,
        job: &JobWire,
        models: &[(ModelRole, &ModelWire)],
        kernel: KernelKind,
        sizes: &[usize],
        opts: &CrossOptions,
        keep: Option<tt::Interp>,
        local: &(dyn Fn() -> Result<(CrossResult, u64), String> + Sync),
    ) -> Result<(CrossResult, u64), String> {
        let src = CrossSource {
            job_id: job.job_id,
            kernel,
            models: models
                .iter()
                .map(|&(role, m)| ModelRef { role, hash: m.hash })
                .collect(),
            spec: CrossSpec::of(opts),
            warm: opts.initial_pivots.as_ref(),
            sizes,
            keep,
            out: Mutex::new(None),
            kept: Mutex::new(None),
            local,
        };
        let blobs: Vec<&ModelWire> = models.iter().map(|&(_, m)| m).collect();
        self.pool.run_with(job, &blobs, &src, &self.counters)?;
        // The model the value crosses will read: named as the worker named it, sent to
        // another worker only if one needs it.
        if let Some((hash, f)) = src
            .kept
            .into_inner()
            .map_err(|_| "cross result poisoned".to_string())?
        {
            self.remember_kept(hash, f)?;
        }
        src.out
            .into_inner()
            .map_err(|_| "cross result poisoned".to_string())?
            .ok_or_else(|| "the cross job ended without a result".to_string())
    }
}
