//! `--cross-on workers`: each advantage cross as one cross job ([`proto::CrossQuery`])
//! on one worker, instead of one request round per rook pass from here.
//!
//! The worker runs `tt::cross::cross` with the options and warm-start pivots sent, on the
//! job's training model, with the kernel of an Advantage batch, so the TT and pivots it
//! answers are those the coordinator would have built. The pool treats a cross job as a
//! one-point request: sent after the job and the value model, re-dispatched to another
//! worker when it fails (its worker lost, an error reply, [`CROSS_TIMEOUT`]), run here
//! after [`super::super::pool::MAX_ATTEMPTS`] failures, and never hedged (a copy would
//! double a long computation whenever one cross takes longer than the ones before it).

use std::sync::Mutex;
use std::time::Duration;

use proto::{CrossQuery, CrossSpec, Digest, KernelKind, Message, ModelRef, ModelRole};
use tt::cross::{cross, CrossOptions, CrossResult, Pivots};

use super::super::pool::BatchSource;
use super::RemoteEvaluator;
use crate::dispatch::{grid_points, Model};
use worker::kernels;

/// A cross job in flight longer than this (or the batch timeout, when longer) is sent to
/// another worker. A worker that is lost is noticed by its liveliness long before.
pub const CROSS_TIMEOUT: Duration = Duration::from_secs(3600);

/// One cross job as the pool sees it.
struct CrossSource<'a> {
    job_id: Digest,
    model: ModelRef,
    spec: CrossSpec,
    warm: Option<&'a Pivots>,
    sizes: &'a [usize],
    out: Mutex<Option<CrossResult>>,
    local: &'a (dyn Fn() -> Result<CrossResult, String> + Sync),
}

impl BatchSource for CrossSource<'_> {
    fn points(&self) -> usize {
        1
    }

    fn kernel(&self) -> KernelKind {
        KernelKind::Advantage
    }

    fn frame(&self, batch_id: u64, _start: usize, _n: usize) -> Result<Vec<u8>, String> {
        proto::encode(&Message::CrossQuery(CrossQuery {
            job_id: self.job_id,
            batch_id,
            kernel: KernelKind::Advantage,
            models: vec![self.model],
            spec: self.spec.clone(),
            warm: self.warm.cloned(),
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
        *self.out.lock().map_err(|_| "cross result poisoned".to_string())? = Some(res);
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
    /// The advantage cross of `value` as a cross job (module doc); `None` unless the pool
    /// runs cross jobs and the workers' grids are the cross's (`sizes`).
    pub(super) fn cross_job(
        &self,
        value: &Model,
        sizes: &[usize],
        opts: &CrossOptions,
    ) -> Option<Result<CrossResult, String>> {
        let grids = self.node_grids.as_ref()?;
        if !self.pool.options().cross_jobs || grids.iter().map(tt::Grid::len).ne(sizes.iter().copied()) {
            return None;
        }
        let run = || -> Result<CrossResult, String> {
            let job = self.job(None)?;
            let model = self.blob(value)?;
            let ds = self.sys.state_dim();
            // The fallback: the same cross here, with the kernel of an Advantage batch.
            let local = || -> Result<CrossResult, String> {
                self.with_model(|sys| {
                    let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
                        let (st, ac) =
                            grid_points(grids, ds, idx, out.len()).map_err(tt::TtError::Function)?;
                        kernels::advantage(sys, &value.function, &st, &ac, out);
                        self.sys.check_failure().map_err(tt::TtError::Function)
                    };
                    cross(sizes, f, opts)
                })
                .map_err(|e| format!("advantage cross: {e}"))
            };
            let src = CrossSource {
                job_id: job.job_id,
                model: ModelRef {
                    role: ModelRole::Value,
                    hash: model.hash,
                },
                spec: CrossSpec::of(opts),
                warm: opts.initial_pivots.as_ref(),
                sizes,
                out: Mutex::new(None),
                local: &local,
            };
            self.pool.run(&job, &model, &src, &self.counters)?;
            src.out
                .into_inner()
                .map_err(|_| "cross result poisoned".to_string())?
                .ok_or_else(|| "the cross job ended without a result".to_string())
        };
        Some(run())
    }
}
