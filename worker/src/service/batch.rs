//! A [`Batch`]: one kernel on a batch of points, by the very functions of the in-process
//! path ([`kernels::backup`], [`kernels::advantage`], [`kernels::advantage_noisy`],
//! [`kernels::backup_max`], [`kernels::polish`], [`crate::policy::GreedyPolicy::act`]) on
//! the job's training model, so the values are bit-identical. Shapes and model dimensions
//! are checked against the job, a panic is caught, and a non-finite value names its point.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::Ordering;
use std::sync::Arc;

use proto::{Array2, Batch, Digest, ErrorCode, KernelKind, Message, ModelRole, Values};
use tt::TtFunction;

use super::{missing_reply, poisoned, Busy, Failure, Service, BACKUP_ACTIONS_PARAM, POLISH_PARAM};
use crate::kernels;

impl Service {
    /// Evaluates one batch: `Values`, or `Missing` when the job or its model is not
    /// held, or a failure naming the problem.
    pub(super) fn batch(&self, b: Batch) -> Result<(Message, String), Failure> {
        let (jid, bid) = (b.job_id, b.batch_id);
        let err = |c: ErrorCode, m: String| (jid, bid, c, m);
        let job = self.jobs.lock().map_err(poisoned(jid))?.get(jid);
        let mut missing = Vec::new();
        let mut model = |role: ModelRole| -> Result<Option<Arc<TtFunction>>, _> {
            let Some(r) = b.models.iter().find(|m| m.role == role) else {
                return Err(err(
                    ErrorCode::Malformed,
                    format!("a {:?} batch needs a {role:?} model", b.kernel),
                ));
            };
            let got = self.models.lock().map_err(poisoned(jid))?.get(r.hash);
            if got.is_none() {
                missing.push(r.hash);
            }
            Ok(got)
        };
        let role = match b.kernel {
            KernelKind::Backup
            | KernelKind::Advantage
            | KernelKind::BackupMax
            | KernelKind::AdvantageNoisy
            | KernelKind::Polish => ModelRole::Value,
            KernelKind::Policy => ModelRole::Advantage,
            KernelKind::Dynamics => {
                return Err(err(
                    ErrorCode::Malformed,
                    "this worker does not serve the Dynamics kernel".into(),
                ))
            }
        };
        let f = model(role)?;
        let hash = b
            .models
            .iter()
            .find(|m| m.role == role)
            .map_or(Digest::NONE, |m| m.hash);
        let (Some(job), Some(f)) = (job.clone(), f) else {
            return Ok(missing_reply("batch", jid, bid, job.is_none(), missing));
        };
        let (ds, da) = (job.sys.state_dim(), job.sys.action_dim());
        let n = b.points.rows();
        if b.points.cols() != ds {
            return Err(err(
                ErrorCode::Malformed,
                format!(
                    "points have {} columns, the system has {ds} states",
                    b.points.cols()
                ),
            ));
        }
        let expect_dim = if role == ModelRole::Value { ds } else { ds + da };
        if f.dim() != expect_dim {
            return Err(err(
                ErrorCode::Malformed,
                format!(
                    "the {role:?} model has {} variables, {expect_dim} expected",
                    f.dim()
                ),
            ));
        }
        let mut out;
        let _busy = Busy::new(&self.stats.in_flight);
        let malformed = |e: proto::ProtoError| err(ErrorCode::Malformed, e.to_string());
        let pts = b.points.coords("points", &job.state_grids).map_err(malformed)?;
        let res = match b.kernel {
            KernelKind::Backup | KernelKind::Advantage => {
                let actions = match &b.actions {
                    Some(a) => a.coords("actions", &job.action_grids).map_err(malformed)?,
                    None if da == 0 => (&[][..]).into(),
                    None => return Err(err(ErrorCode::Malformed, "the batch has no actions".into())),
                };
                let actions = &actions[..];
                out = vec![0.0; n];
                let pts = &pts[..];
                let backup = b.kernel == KernelKind::Backup;
                catch_unwind(AssertUnwindSafe(|| {
                    job.with_model(|sys| {
                        if backup {
                            kernels::backup(sys, &f, pts, actions, &mut out);
                        } else {
                            kernels::advantage(sys, &f, pts, actions, &mut out);
                        }
                    })
                }))
                .map_err(|_| "the kernel panicked".to_string())
                .map(|()| 1)
            }
            KernelKind::AdvantageNoisy => {
                let dn = job.sys.noise_dim();
                if job.hold > 1 {
                    return Err(err(ErrorCode::BadParams, "the held model has no noise".into()));
                }
                let Some(proto::Columns::Coords(a)) = b.actions.as_ref().filter(|a| a.cols() == da + dn)
                else {
                    return Err(err(
                        ErrorCode::Malformed,
                        format!("an AdvantageNoisy batch needs {da} action and {dn} noise columns, as coordinates"),
                    ));
                };
                // Split each row into its action and its noise.
                let (mut acts, mut noise) = (Vec::with_capacity(n * da), Vec::with_capacity(n * dn));
                for row in a.data().chunks_exact(da + dn) {
                    acts.extend_from_slice(&row[..da]);
                    noise.extend_from_slice(&row[da..]);
                }
                out = vec![0.0; n];
                let (sys, pts) = (job.sys.as_ref(), &pts[..]);
                catch_unwind(AssertUnwindSafe(|| {
                    kernels::advantage_noisy(sys, &f, pts, &acts, &noise, &mut out)
                }))
                .map_err(|_| "the kernel panicked".to_string())
                .map(|_| 1)
            }
            KernelKind::BackupMax => {
                let Some(table) = &job.table else {
                    return Err(err(
                        ErrorCode::BadParams,
                        format!("a BackupMax batch needs a job with {BACKUP_ACTIONS_PARAM}"),
                    ));
                };
                if b.actions.is_some() {
                    return Err(err(
                        ErrorCode::Malformed,
                        "a BackupMax batch carries no actions".into(),
                    ));
                }
                out = vec![0.0; n];
                let pts = &pts[..];
                catch_unwind(AssertUnwindSafe(|| {
                    job.with_model(|sys| kernels::backup_max(sys, &f, table, pts, &mut out))
                }))
                .map_err(|_| "the kernel panicked".to_string())
                .map(|_| 1)
            }
            KernelKind::Polish => {
                if job.polish == 0 {
                    return Err(err(
                        ErrorCode::BadParams,
                        format!("a Polish batch needs a job with {POLISH_PARAM}"),
                    ));
                }
                out = match &b.actions {
                    Some(a) => a
                        .coords("actions", &job.action_grids)
                        .map_err(malformed)?
                        .into_owned(),
                    None => return Err(err(ErrorCode::Malformed, "a Polish batch needs actions".into())),
                };
                let pts = &pts[..];
                catch_unwind(AssertUnwindSafe(|| {
                    job.with_model(|sys| kernels::polish(sys, &f, job.polish, pts, &mut out))
                }))
                .map_err(|_| "the kernel panicked".to_string())
                .map(|()| da)
            }
            KernelKind::Policy => {
                out = vec![0.0; n * da];
                job.with_model(|sys| {
                    self.policy(&f, (hash, job.policy, job.hold), sys).and_then(|p| {
                        catch_unwind(AssertUnwindSafe(|| p.act(sys, &pts, &mut out)))
                            .map_err(|_| "the policy panicked".to_string())?
                            .map_err(|e| format!("policy: {e}"))
                            .map(|()| da)
                    })
                })
            }
            KernelKind::Dynamics => unreachable!("refused above"),
        };
        // A system whose step failed (external dynamics) says so; its rows are NaN.
        let res = job.sys.check_failure().and(res);
        let cols = res.map_err(|m| err(ErrorCode::KernelFailed, m))?;
        // Finite points far outside the system's range (1e308) overflow in the dynamics:
        // that is the request's fault, so it is a bad-input error naming the first such
        // point, not a reply that cannot be encoded.
        if let Some(k) = out.iter().position(|v| !v.is_finite()) {
            let row = k / cols.max(1);
            let shown: Vec<f64> = pts[row * ds..(row + 1) * ds].iter().copied().take(8).collect();
            return Err(err(
                ErrorCode::Malformed,
                format!(
                    "point {row} {shown:?} gives a non-finite {:?} value: it is outside the range this system can be evaluated on",
                    b.kernel
                ),
            ));
        }
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        self.stats.points.fetch_add(n as u64, Ordering::Relaxed);
        let values = Array2::new(n, cols, out).map_err(|e| err(ErrorCode::Internal, e.to_string()))?;
        Ok((
            Message::Values(Values {
                job_id: jid,
                batch_id: bid,
                busy_nanos: self.cpu_since_last_reply(),
                values,
            }),
            format!("batch {bid} of job {}: {:?} on {n} points", jid.short(), b.kernel),
        ))
    }
}
