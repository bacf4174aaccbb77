//! The worker's request handling, without the network: one request frame in, one reply
//! frame out ([`Service::handle`]). The zenoh loop in [`crate::serve`] only moves bytes.
//!
//! Jobs (a system built by [`build_system`] from its name and parameters) and models
//! (decoded TT functions) are cached by id and content hash, in bounded caches that drop
//! the least recently used entry; a batch that names what the worker does not hold gets a
//! `Missing` reply, and the coordinator sends it. Batches (`batch.rs`) are evaluated by the very
//! functions of the in-process path ([`kernels::backup`], [`kernels::advantage`],
//! [`kernels::backup_max`], [`GreedyPolicy::act`]), on the same training model (the
//! system, or it held `ttpi.action_hold` steps), so values are bit-identical. Every input is untrusted: a frame
//! that is malformed, oversized, of another version or inconsistent with the job (shapes,
//! model dimensions) gets an [`ErrorReply`], and a panic inside a kernel is caught and
//! reported the same way. A cross job ([`proto::CrossQuery`], `cross_job.rs`) runs a whole
//! advantage cross here on the Advantage kernel and answers its TT and pivots.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use proto::{Ack, Digest, ErrorCode, ErrorReply, JobSpec, Limits, Message, ProtoError, WorkerHello};
use tt::TtFunction;

use crate::kernels;
use crate::policy::{GreedyPolicy, PolicyOptions};
use crate::systems::build_system;
use crate::System;

mod batch;
mod cross_job;

/// Job parameter carrying the TTGO beam width of the Policy kernel. Keys with the
/// `ttpi.` prefix are settings of the job, not of the system, and are not passed to
/// [`build_system`].
pub const BEAM_PARAM: &str = "ttpi.beam";
/// Job parameter: TTGO coordinate-refinement passes of the Policy kernel (default 3).
pub const REFINE_PARAM: &str = "ttpi.ttgo_refine";
/// Job parameter: the box guard of the Policy kernel, `true` or `false` (default false).
pub const GUARD_PARAM: &str = "ttpi.box_guard";
/// Job parameter: the training model holds each action this many steps
/// ([`crate::held::Held`]) in every kernel of the job (default 1: the system's step).
pub const HOLD_PARAM: &str = "ttpi.action_hold";
/// Job parameter: nodes per action variable of the BackupMax kernel's action table
/// ([`kernels::action_table`]; 0: every node). A job without it refuses BackupMax.
pub const BACKUP_ACTIONS_PARAM: &str = "ttpi.backup_actions";
/// Job parameter: coordinate passes of the Polish kernel ([`kernels::polish`],
/// 1..=[`kernels::MAX_POLISH_PASSES`]). A job without it refuses Polish.
pub const POLISH_PARAM: &str = "ttpi.polish_passes";
/// Longest hold a job may ask for.
pub const MAX_HOLD: usize = 1000;
/// Most refinement passes a job may ask for.
pub const MAX_REFINE: usize = 64;
/// Prefix of job parameters that are not system parameters.
pub const RESERVED_PREFIX: &str = "ttpi.";
/// Beam width used when a job does not set [`BEAM_PARAM`] (the trainer's default).
pub const DEFAULT_BEAM: usize = 10;
/// Widest beam a job may ask for (TTGO's cost grows linearly with it).
pub const MAX_BEAM: usize = 1024;

/// A job as the worker holds it.
struct Job {
    sys: Box<dyn System>,
    policy: PolicyOptions,
    /// Steps each action is held (1: the system itself).
    hold: usize,
    /// The BackupMax action table, when the job has one.
    table: Option<Vec<f64>>,
    /// Coordinate passes of the Polish kernel (0: the job refuses it).
    polish: usize,
    /// The system's state and action grids: what node-encoded points and actions index.
    state_grids: Vec<tt::Grid>,
    action_grids: Vec<tt::Grid>,
}

impl Job {
    /// Runs `f` on the job's training model: the system, or it held `hold` steps.
    fn with_model<R>(&self, f: impl FnOnce(&dyn System) -> R) -> R {
        if self.hold > 1 {
            f(&crate::held::Held::new(self.sys.as_ref(), self.hold))
        } else {
            f(self.sys.as_ref())
        }
    }
}

/// A small least-recently-used map; `cap` entries at most. O(cap) per operation, which is
/// fine for the handful of jobs and models a worker holds.
struct Lru<K, V> {
    cap: usize,
    entries: Vec<(K, V)>,
}

impl<K: PartialEq + Copy, V: Clone> Lru<K, V> {
    fn new(cap: usize) -> Self {
        Lru {
            cap: cap.max(1),
            entries: Vec::new(),
        }
    }
    fn get(&mut self, k: K) -> Option<V> {
        let i = self.entries.iter().position(|(q, _)| *q == k)?;
        let e = self.entries.remove(i);
        let v = e.1.clone();
        self.entries.push(e);
        Some(v)
    }
    fn put(&mut self, k: K, v: V) {
        self.entries.retain(|(q, _)| *q != k);
        if self.entries.len() >= self.cap {
            self.entries.remove(0);
        }
        self.entries.push((k, v));
    }
    fn remove(&mut self, k: K) {
        self.entries.retain(|(q, _)| *q != k);
    }
}

/// Counters of a service, for load reports and logs.
#[derive(Default)]
pub struct ServiceStats {
    /// Batches being evaluated now.
    pub in_flight: AtomicU32,
    /// Batches answered with values.
    pub batches: AtomicU64,
    /// Points evaluated.
    pub points: AtomicU64,
    /// Requests answered with an error.
    pub errors: AtomicU64,
    /// Process CPU nanoseconds when the last `Values` reply was made.
    pub cpu_reported: AtomicU64,
}

/// User + system CPU nanoseconds of this process so far, all threads (0 where
/// unavailable). One `getrusage` call.
pub fn process_cpu_nanos() -> u64 {
    // SAFETY: getrusage writes one plain struct we own; RUSAGE_SELF is always valid.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return 0;
    }
    let t = |v: libc::timeval| v.tv_sec as u64 * 1_000_000_000 + v.tv_usec as u64 * 1000;
    t(u.ru_utime) + t(u.ru_stime)
}

/// Request handling of one worker: caches and counters. `Sync`: many requests may be
/// handled at once from different threads.
pub struct Service {
    id: String,
    threads: u32,
    capacity: u32,
    limits: Limits,
    jobs: Mutex<Lru<Digest, Arc<Job>>>,
    models: Mutex<Lru<Digest, Arc<TtFunction>>>,
    /// TTGO set-ups by (advantage hash, beam): building one costs a pass over the TT.
    policies: Mutex<Lru<(Digest, PolicyOptions, usize), Arc<GreedyPolicy>>>,
    /// Grid-state actions of the policies Backup cross jobs read, by (job, model).
    actions: Mutex<Vec<cross_job::ActionCache>>,
    /// Public counters.
    pub stats: ServiceStats,
}

/// What a handled request was, for the log line of the serve loop.
pub struct Handled {
    /// The reply frame.
    pub reply: Vec<u8>,
    /// A short description: "batch 3 of job 1: 512 points", "error: ...".
    pub summary: String,
    /// True when the reply is an error reply.
    pub error: bool,
    /// True for what an operator wants in the log at info level (a job or model put).
    pub notable: bool,
}

fn error_frame(job: Digest, batch: u64, code: ErrorCode, msg: &str) -> Vec<u8> {
    let e = ErrorReply::new(job, batch, code, msg);
    // An error reply made by ErrorReply::new always encodes (its message is bounded and
    // one line); fall back to an empty reply rather than panic if it ever did not.
    proto::encode(&Message::Error(e)).unwrap_or_default()
}

impl Service {
    /// A service named `id` (its key chunk) that evaluates with `threads` threads and
    /// accepts `capacity` batches at once. Caches: 64 jobs, 16 models, 8 policies.
    pub fn new(id: &str, threads: u32, capacity: u32) -> Self {
        Service {
            id: id.to_string(),
            threads,
            capacity,
            limits: Limits::default(),
            jobs: Mutex::new(Lru::new(64)),
            models: Mutex::new(Lru::new(16)),
            policies: Mutex::new(Lru::new(8)),
            actions: Mutex::new(Vec::new()),
            stats: ServiceStats {
                cpu_reported: AtomicU64::new(process_cpu_nanos()),
                ..ServiceStats::default()
            },
        }
    }

    /// The worker's hello / load report as it stands now.
    pub fn hello(&self) -> WorkerHello {
        WorkerHello {
            worker_id: self.id.clone(),
            protocol: proto::PROTOCOL_VERSION,
            threads: self.threads,
            in_flight: self.stats.in_flight.load(Ordering::Relaxed),
            capacity: self.capacity,
        }
    }

    /// Answers one request frame. Never panics; every failure is an error reply frame.
    /// Cost: that of the request (a batch: its kernel over its points).
    pub fn handle(&self, request: &[u8]) -> Handled {
        let out = match proto::decode_with(request, &self.limits) {
            Err(e) => {
                let code = match e {
                    ProtoError::Version { .. } => ErrorCode::Version,
                    _ => ErrorCode::Malformed,
                };
                Err((Digest::NONE, 0, code, e.to_string()))
            }
            Ok(msg) => self.dispatch(msg),
        };
        match out {
            Ok((msg, summary)) => match proto::encode_with(&msg, &self.limits) {
                Ok(reply) => Handled {
                    notable: matches!(msg, Message::Ack(_)),
                    reply,
                    summary,
                    error: false,
                },
                Err(e) => self.failed(
                    Digest::NONE,
                    0,
                    ErrorCode::Internal,
                    &format!("cannot encode the reply: {e}"),
                ),
            },
            Err((job, batch, code, msg)) => self.failed(job, batch, code, &msg),
        }
    }

    fn failed(&self, job: Digest, batch: u64, code: ErrorCode, msg: &str) -> Handled {
        self.stats.errors.fetch_add(1, Ordering::Relaxed);
        Handled {
            reply: error_frame(job, batch, code, msg),
            summary: format!("error ({code:?}): {msg}"),
            error: true,
            notable: true,
        }
    }

    fn dispatch(&self, msg: Message) -> Result<(Message, String), Failure> {
        match msg {
            Message::Hello(h) => Ok((
                Message::Hello(self.hello()),
                format!("hello from {}", h.worker_id),
            )),
            Message::JobPut(j) => {
                let id = j.job_id;
                let summary = format!("job {}: {} {:?}", id.short(), j.system, j.params);
                let job = build_job(&j).map_err(|(c, m)| (id, 0, c, m))?;
                self.jobs.lock().map_err(poisoned(id))?.put(id, Arc::new(job));
                Ok((Message::Ack(Ack { id }), summary))
            }
            Message::ModelPut(m) => {
                let f = proto::decode_model_with(&m.blob, &self.limits).map_err(|e| {
                    (
                        Digest::NONE,
                        0,
                        ErrorCode::Malformed,
                        format!("model {}: {e}", m.hash),
                    )
                })?;
                let summary = format!("model {} ({} bytes)", m.hash.short(), m.blob.len());
                self.models
                    .lock()
                    .map_err(poisoned(Digest::NONE))?
                    .put(m.hash, Arc::new(f));
                Ok((Message::Ack(Ack { id: m.hash }), summary))
            }
            Message::Batch(b) => self.batch(b),
            Message::CrossQuery(q) => self.cross(q),
            Message::Cancel(c) => {
                if c.batch_id.is_none() {
                    self.jobs.lock().map_err(poisoned(c.job_id))?.remove(c.job_id);
                }
                Ok((
                    Message::Ack(Ack { id: c.job_id }),
                    format!("cancel job {}", c.job_id.short()),
                ))
            }
            other => Err((
                Digest::NONE,
                0,
                ErrorCode::Malformed,
                format!(
                    "a worker does not accept {} frames",
                    proto::codec::kind_name(&other)
                ),
            )),
        }
    }

    /// The TTGO set-up of `f` for `key` = (its hash, policy options, hold) on `sys`.
    fn policy(
        &self,
        f: &TtFunction,
        key: (Digest, PolicyOptions, usize),
        sys: &dyn System,
    ) -> Result<Arc<GreedyPolicy>, String> {
        let opts = key.1;
        let mut cache = self
            .policies
            .lock()
            .map_err(|_| "policy cache poisoned".to_string())?;
        if let Some(p) = cache.get(key) {
            return Ok(p);
        }
        let p = Arc::new(GreedyPolicy::new(f, sys, &opts).map_err(|e| format!("policy: {e}"))?);
        cache.put(key, p.clone());
        Ok(p)
    }
}

impl Service {
    /// This process's CPU nanoseconds since the previous reply that reported them (a
    /// reply's `busy_nanos`): concurrent requests share the threads, so a request's own
    /// wall time would count the same second twice. O(1).
    fn cpu_since_last_reply(&self) -> u64 {
        let now = process_cpu_nanos();
        now.saturating_sub(self.stats.cpu_reported.swap(now, Ordering::Relaxed))
    }
}

type Failure = (Digest, u64, ErrorCode, String);

/// The `Missing` reply to request `what` `bid` of job `jid` (`job`: its spec is not held;
/// `models`: the hashes not held), with its log summary. O(models).
fn missing_reply(what: &str, jid: Digest, bid: u64, job: bool, models: Vec<Digest>) -> (Message, String) {
    let summary = format!(
        "{what} {bid} of job {}: missing job {job} models {models:?}",
        jid.short()
    );
    (
        Message::Missing(proto::Missing {
            job_id: jid,
            job,
            models,
        }),
        summary,
    )
}

fn poisoned<T>(job: Digest) -> impl Fn(std::sync::PoisonError<T>) -> Failure {
    move |_| (job, 0, ErrorCode::Internal, "worker cache poisoned".into())
}

fn build_job(j: &JobSpec) -> Result<Job, (ErrorCode, String)> {
    let mut params = BTreeMap::new();
    let mut policy = PolicyOptions {
        beam: DEFAULT_BEAM,
        box_guard: false,
        refine_passes: 3,
        round_tol: 0.0,
        refine_window: 0,
    };
    let mut hold = 1;
    let mut backup_actions = None;
    let mut polish = 0;
    let bad = |k: &str, v: &str, what: &str| (ErrorCode::BadParams, format!("{k} = {v:?} is not {what}"));
    for (k, v) in &j.params {
        if k == BEAM_PARAM {
            policy.beam = v
                .parse::<usize>()
                .ok()
                .filter(|b| (1..=MAX_BEAM).contains(b))
                .ok_or_else(|| bad(k, v, &format!("in 1..={MAX_BEAM}")))?;
        } else if k == REFINE_PARAM {
            policy.refine_passes = v
                .parse::<usize>()
                .ok()
                .filter(|r| *r <= MAX_REFINE)
                .ok_or_else(|| bad(k, v, &format!("in 0..={MAX_REFINE}")))?;
        } else if k == GUARD_PARAM {
            policy.box_guard = v.parse::<bool>().map_err(|_| bad(k, v, "true or false"))?;
        } else if k == HOLD_PARAM {
            hold = v
                .parse::<usize>()
                .ok()
                .filter(|h| (1..=MAX_HOLD).contains(h))
                .ok_or_else(|| bad(k, v, &format!("in 1..={MAX_HOLD}")))?;
        } else if k == POLISH_PARAM {
            let max = kernels::MAX_POLISH_PASSES;
            polish = v
                .parse::<usize>()
                .ok()
                .filter(|p| (1..=max).contains(p))
                .ok_or_else(|| bad(k, v, &format!("in 1..={max}")))?;
        } else if k == BACKUP_ACTIONS_PARAM {
            backup_actions = Some(v.parse::<usize>().map_err(|_| bad(k, v, "a node count"))?);
        } else if k.starts_with(RESERVED_PREFIX) {
            return Err((ErrorCode::BadParams, format!("unknown job setting {k:?}")));
        } else {
            params.insert(k.clone(), v.clone());
        }
    }
    let sys = build_system(&j.system, &params).map_err(|e| {
        let code = if e.0.starts_with("unknown system") {
            ErrorCode::UnknownSystem
        } else {
            ErrorCode::BadParams
        };
        (code, e.0)
    })?;
    let table = backup_actions
        .map(|k| kernels::action_table(sys.as_ref(), k, kernels::MAX_TABLE_ACTIONS))
        .transpose()
        .map_err(|e| (ErrorCode::BadParams, e))?;
    Ok(Job {
        state_grids: sys.state_grids(),
        action_grids: sys.action_grids(),
        sys,
        policy,
        hold,
        table,
        polish,
    })
}

/// Counts a batch in flight while alive, so that every early return uncounts it.
struct Busy<'a>(&'a AtomicU32);

impl<'a> Busy<'a> {
    fn new(c: &'a AtomicU32) -> Self {
        c.fetch_add(1, Ordering::Relaxed);
        Busy(c)
    }
}

impl Drop for Busy<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::{Array2, Batch, KernelKind, ModelPut, ModelRef, ModelRole};
    use tt::{Grid, TensorTrain};

    #[test]
    fn lru_keeps_the_most_recent() {
        let mut l = Lru::new(2);
        l.put(1, 'a');
        l.put(2, 'b');
        assert_eq!(l.get(1), Some('a')); // 1 is now the most recent
        l.put(3, 'c');
        assert_eq!(l.get(2), None);
        assert_eq!((l.get(1), l.get(3)), (Some('a'), Some('c')));
        l.remove(1);
        assert_eq!(l.get(1), None);
    }

    fn reply(svc: &Service, m: Message) -> Message {
        proto::decode(&svc.handle(&proto::encode(&m).unwrap()).reply).unwrap()
    }

    #[test]
    fn a_policy_batch_gives_the_greedy_actions() {
        let params = BTreeMap::from([("actuators".to_string(), "3".to_string())]);
        let sys = build_system("hard-move", &params).unwrap();
        let (ds, da) = (sys.state_dim(), sys.action_dim());
        let mut grids = sys.state_grids();
        grids.extend(sys.action_grids());
        let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
        // An advantage with a unique maximiser: a rank-1 product of per-variable bumps.
        let mut tt = TensorTrain::constant(&sizes, 1.0).unwrap();
        for (k, c) in tt.cores_mut().iter_mut().enumerate() {
            for (i, x) in c.data.iter_mut().enumerate() {
                *x = 1.0 + ((i * 7 + k * 3) % 5) as f64;
            }
        }
        let adv = TtFunction::with_interp(tt, grids, tt::Interp::Linear).unwrap();
        let put = ModelPut::new(proto::encode_model(&adv).unwrap());
        let hash = put.hash;
        let svc = Service::new("t", 1, 2);
        let mut p = params.clone();
        p.insert(BEAM_PARAM.into(), "4".into());
        let job = JobSpec::new("hard-move", p, vec![]);
        let job_id = job.job_id;
        assert_eq!(
            reply(&svc, Message::JobPut(job)),
            Message::Ack(Ack { id: job_id })
        );
        assert_eq!(
            reply(&svc, Message::ModelPut(put)),
            Message::Ack(Ack { id: hash })
        );
        let n = 9;
        let states: Vec<f64> = (0..n * ds).map(|k| ((k * 13 % 11) as f64 / 11.0) - 0.5).collect();
        let b = Batch {
            job_id,
            batch_id: 1,
            kernel: KernelKind::Policy,
            models: vec![ModelRef {
                role: ModelRole::Advantage,
                hash,
            }],
            points: Array2::new(n, ds, states.clone()).unwrap().into(),
            actions: None,
        };
        let mut want = vec![0.0; n * da];
        let sys = build_system("hard-move", &params).unwrap();
        let opts = PolicyOptions {
            beam: 4,
            box_guard: false,
            refine_passes: 3,
            round_tol: 0.0,
            refine_window: 0,
        };
        GreedyPolicy::new(&adv, sys.as_ref(), &opts)
            .unwrap()
            .act(sys.as_ref(), &states, &mut want)
            .unwrap();
        match reply(&svc, Message::Batch(b)) {
            Message::Values(v) => {
                assert_eq!((v.values.rows(), v.values.cols()), (n, da));
                assert_eq!(v.values.data(), &want[..]);
            }
            other => panic!("expected values, got {other:?}"),
        }
        assert_eq!(svc.stats.batches.load(Ordering::Relaxed), 1);
        assert_eq!(svc.stats.in_flight.load(Ordering::Relaxed), 0);
        // A beam out of range is refused with the key named.
        let bad = JobSpec::new(
            "hard-move",
            BTreeMap::from([("actuators".into(), "3".into()), (BEAM_PARAM.into(), "0".into())]),
            vec![],
        );
        match reply(&svc, Message::JobPut(bad)) {
            Message::Error(e) => {
                assert_eq!(e.code, ErrorCode::BadParams);
                assert!(e.message.contains(BEAM_PARAM), "{}", e.message);
            }
            other => panic!("expected an error, got {other:?}"),
        }
    }

    #[test]
    fn held_jobs_and_backup_max_batches() {
        let svc = Service::new("t", 1, 2);
        let base = BTreeMap::from([("actuators".to_string(), "3".to_string())]);
        let with = |extra: &[(&str, &str)]| {
            let mut p = base.clone();
            p.extend(extra.iter().map(|(k, v)| (k.to_string(), v.to_string())));
            JobSpec::new("hard-move", p, vec![])
        };
        for bad in [
            &[(HOLD_PARAM, "0")][..],
            &[(HOLD_PARAM, "1001")],
            &[(BACKUP_ACTIONS_PARAM, "x")],
        ] {
            match reply(&svc, Message::JobPut(with(bad))) {
                Message::Error(e) => assert_eq!(e.code, ErrorCode::BadParams, "{bad:?}: {}", e.message),
                other => panic!("{bad:?} accepted: {other:?}"),
            }
        }
        let sys = build_system("hard-move", &base).unwrap();
        let grids = sys.state_grids();
        let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
        let mut tt = TensorTrain::constant(&sizes, 1.0).unwrap();
        for c in tt.cores_mut().iter_mut() {
            for (i, x) in c.data.iter_mut().enumerate() {
                *x = 1.0 + (i % 3) as f64;
            }
        }
        let v = TtFunction::with_interp(tt, grids, tt::Interp::Linear).unwrap();
        let put = ModelPut::new(proto::encode_model(&v).unwrap());
        let hash = put.hash;
        assert!(matches!(reply(&svc, Message::ModelPut(put)), Message::Ack(_)));
        let n = 5;
        let ds = sys.state_dim();
        let states: Vec<f64> = (0..n * ds).map(|k| ((k * 7 % 9) as f64 / 9.0) - 0.4).collect();
        let batch = |job_id| {
            Message::Batch(Batch {
                job_id,
                batch_id: 1,
                kernel: KernelKind::BackupMax,
                models: vec![ModelRef {
                    role: ModelRole::Value,
                    hash,
                }],
                points: Array2::new(n, ds, states.clone()).unwrap().into(),
                actions: None,
            })
        };
        // Without a table: refused, naming the setting.
        let plain = with(&[]);
        let plain_id = plain.job_id;
        assert!(matches!(reply(&svc, Message::JobPut(plain)), Message::Ack(_)));
        match reply(&svc, batch(plain_id)) {
            Message::Error(e) => assert!(e.message.contains(BACKUP_ACTIONS_PARAM), "{}", e.message),
            other => panic!("a BackupMax batch without a table ran: {other:?}"),
        }
        // Held 4 steps, 2 nodes per action variable: the in-process kernel on Held.
        let job = with(&[(HOLD_PARAM, "4"), (BACKUP_ACTIONS_PARAM, "2")]);
        let id = job.job_id;
        assert!(matches!(reply(&svc, Message::JobPut(job)), Message::Ack(_)));
        let held = crate::held::Held::new(sys.as_ref(), 4);
        let table = kernels::action_table(&held, 2, kernels::MAX_TABLE_ACTIONS).unwrap();
        let mut want = vec![0.0; n];
        kernels::backup_max(&held, &v, &table, &states, &mut want);
        match reply(&svc, batch(id)) {
            Message::Values(got) => assert_eq!(got.values.data(), &want[..]),
            other => panic!("expected values, got {other:?}"),
        }
        // The held values differ from the system's own: the setting is applied.
        let mut one = vec![0.0; n];
        kernels::backup_max(sys.as_ref(), &v, &table, &states, &mut one);
        assert_ne!(one, want);
    }
}
