//! The pool of workers a coordinator sees, shared by every job it runs (one training, or
//! the many of a sweep): one zenoh session, the workers found by liveliness, and the
//! scheduling of batches over them.
//!
//! Scheduling: each batch goes to the alive worker with the lowest `in_flight / slots`
//! (ties by id), at most `slots = min(--max-in-flight, the worker's announced capacity)`
//! batches per worker. Before a batch is sent, the worker is given the job and the model
//! it needs unless it acknowledged them already (each model is sent once per worker and
//! version; a `Missing` reply, after an eviction, sends it again). A batch whose query
//! ends without values (timeout, an error reply, the worker's liveliness loss, a bad
//! reply) is logged at warn level as re-dispatched and sent again, to another worker when
//! there is one; after [`MAX_ATTEMPTS`] failures it is evaluated in process. A straggler
//! is hedged (sent to a second worker) at the end of a request, and the first answer is
//! taken: [`super::schedule`]. A reply is taken only from an attempt of its batch, so
//! late replies change nothing.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use proto::{keys, Digest, Message};

use super::counters::add_both;

pub use super::counters::{CounterSnapshot, Counters};
pub use super::wire::{JobWire, ModelWire};
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// Smallest batch a request is split into to spread it over the workers (a batch of the
/// `batch_size` option may be smaller).
pub const MIN_SPLIT: usize = 64;

/// Largest batch a request is split into when it has more points than `batch_size` times
/// the slots of all alive workers (so that it goes out in one wave). 65,536 points of 22
/// f64 coordinates are 11.5 MB, within proto's 64 MB payload limit.
pub const MAX_BATCH: usize = 65_536;

/// Failed attempts after which a batch is evaluated in process instead.
pub const MAX_ATTEMPTS: u32 = 5;

/// How the pool schedules and waits.
#[derive(Clone, Debug)]
pub struct PoolOptions {
    /// Points per batch (a request smaller than `2 * workers * batch_size` is split into
    /// at least two batches per alive worker, of at least [`MIN_SPLIT`]; one larger than
    /// `batch_size` times all slots into one batch per slot, of at most [`MAX_BATCH`]).
    pub batch_size: usize,
    /// Batches in flight per worker at most.
    pub max_in_flight: usize,
    /// A batch not answered within this is re-dispatched.
    pub batch_timeout: Duration,
    /// With 0, requests are evaluated in process while no worker is alive; with N > 0,
    /// training waits for N workers before it starts, and for one whenever none is left.
    pub min_workers: usize,
    /// Run each advantage cross on one worker as a cross job (`--cross-on workers`)
    /// instead of here, asking for its batches.
    pub cross_jobs: bool,
}

impl Default for PoolOptions {
    fn default() -> Self {
        PoolOptions {
            batch_size: 4096,
            max_in_flight: 4,
            batch_timeout: Duration::from_secs(60),
            min_workers: 0,
            cross_jobs: false,
        }
    }
}

/// One worker as the pool knows it.
pub(super) struct WorkerState {
    pub(super) key: String,
    pub(super) in_flight: usize,
    pub(super) slots: usize,
    /// Jobs and models the worker acknowledged.
    jobs: HashSet<Digest>,
    models: HashSet<Digest>,
    /// Jobs and models the worker refused (it gets no batch that needs them).
    refused: HashSet<Digest>,
    /// The worker's reason for its latest refusal (its error message).
    refusal: Option<String>,
    /// A job or model put is in flight: no batch until it is answered.
    putting: bool,
    /// When the worker last answered a batch (hedging looks for silent workers).
    pub(super) last_answer: Option<Instant>,
    /// When its last load report arrived (`ttpi/load/<worker>`, every 250 ms while it
    /// runs, also while it computes a long cross job).
    pub(super) last_report: Option<Instant>,
    batches: u64,
}

/// What a worker is sent before a batch it cannot run yet.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Put {
    Job,
    Model,
}

/// One batch of a request: its first point and point count.
#[derive(Clone, Copy)]
pub(super) struct Part {
    pub(super) start: usize,
    pub(super) n: usize,
    pub(super) attempts: u32,
}

/// What a query delivered.
pub(super) enum Outcome {
    Reply(Vec<u8>),
    Failed(String),
}

pub(super) struct Event {
    pub(super) attempt: u64,
    pub(super) outcome: Outcome,
}

/// Sends exactly one event per query: its first reply, or, when zenoh drops the callback
/// without one (query finished, timed out, worker gone), a failure.
pub(super) struct Slot {
    pub(super) tx: Mutex<Option<Sender<Event>>>,
    pub(super) attempt: u64,
    /// The pool's workers and its orphaned attempts: an attempt whose request no longer
    /// waits for it frees its worker's slot here, when it really ends.
    pub(super) workers: Arc<Mutex<BTreeMap<String, WorkerState>>>,
    pub(super) changed: Arc<Condvar>,
    pub(super) orphans: Arc<Mutex<HashMap<u64, String>>>,
}

impl Slot {
    pub(super) fn send(&self, outcome: Outcome) {
        if let Some(tx) = self.tx.lock().ok().and_then(|mut t| t.take()) {
            let _ = tx.send(Event {
                attempt: self.attempt,
                outcome,
            });
            let orphan = self.orphans.lock().ok().and_then(|mut o| o.remove(&self.attempt));
            if let Some(w) = orphan {
                release_slot(&self.workers, &self.changed, &w, false);
            }
        }
    }
}

/// The end of a job or model put: when zenoh drops the query's callback (after its
/// reply, its timeout or the worker's loss), records the outcome in the worker's state.
pub(super) struct PutDone {
    workers: Arc<Mutex<BTreeMap<String, WorkerState>>>,
    changed: Arc<Condvar>,
    worker: String,
    put: Put,
    id: Digest,
    outcome: Mutex<Option<Result<Message, String>>>,
}

impl Drop for PutDone {
    fn drop(&mut self) {
        let outcome = self
            .outcome
            .get_mut()
            .ok()
            .and_then(Option::take)
            .unwrap_or_else(|| Err("no reply".into()));
        let (worker, put) = (self.worker.as_str(), self.put);
        if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
            s.putting = false;
            if !matches!(&outcome, Ok(Message::Ack(a)) if a.id == self.id) {
                // A pipelined put was taken as held: it is not.
                match put {
                    Put::Job => s.jobs.remove(&self.id),
                    Put::Model => s.models.remove(&self.id),
                };
            }
            match outcome {
                Ok(Message::Ack(a)) if a.id == self.id => {
                    match put {
                        Put::Job => s.jobs.insert(self.id),
                        Put::Model => s.models.insert(self.id),
                    };
                }
                Ok(Message::Error(e)) => {
                    tracing::warn!(worker, what = ?put, code = ?e.code, "worker refused: {}", e.message);
                    s.refused.insert(self.id);
                    s.refusal = Some(e.message);
                }
                Ok(other) => {
                    tracing::warn!(worker, what = ?put, "unexpected reply {}", proto::codec::kind_name(&other));
                    s.refused.insert(self.id);
                }
                // Timeouts and losses are not refusals: the put is tried again.
                Err(e) => tracing::warn!(worker, what = ?put, "{e}"),
            }
        }
        self.changed.notify_all();
    }
}

/// Frees one slot of `worker` (counting an answered batch) and wakes the dispatchers.
pub(super) fn release_slot(
    workers: &Mutex<BTreeMap<String, WorkerState>>,
    changed: &Condvar,
    worker: &str,
    answered: bool,
) {
    if let Some(s) = workers.lock().expect("pool lock").get_mut(worker) {
        s.in_flight = s.in_flight.saturating_sub(1);
        if answered {
            s.batches += 1;
            s.last_answer = Some(Instant::now());
        }
    }
    changed.notify_all();
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.send(Outcome::Failed("the query ended without a reply".into()));
    }
}

/// The shared pool: session, workers, counters.
pub struct Pool {
    pub(super) session: zenoh::Session,
    pub(super) opts: PoolOptions,
    pub(super) workers: Arc<Mutex<BTreeMap<String, WorkerState>>>,
    pub(super) changed: Arc<Condvar>,
    pub(super) next_attempt: AtomicU64,
    /// True while requests are evaluated in process for want of workers (logged once).
    pub(super) local_mode: AtomicBool,
    /// Attempts still in flight whose request ended (hedged copies): attempt -> worker.
    pub(super) orphans: Arc<Mutex<HashMap<u64, String>>>,
    /// Seconds per point of the last answered batches (at most 64 per kernel), for hedging.
    pub(super) batch_times: Mutex<HashMap<proto::KernelKind, std::collections::VecDeque<f64>>>,
    /// Counters of every job together.
    pub counters: Counters,
    _liveliness: zenoh::pubsub::Subscriber<()>,
    _load: zenoh::pubsub::Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
    // Last: the runtime outlives the session's handles.
    _rt: tokio::runtime::Runtime,
}

/// What a pool asks of a request's evaluation: the bytes of one batch, and how to decode
/// and place its values.
pub trait BatchSource: Sync {
    /// Total points of the request.
    fn points(&self) -> usize;
    /// The kernel its batches ask for (batch times are compared per kernel).
    fn kernel(&self) -> proto::KernelKind;
    /// The `Batch` frame of points `start..start + n`, with `batch_id`.
    fn frame(&self, batch_id: u64, start: usize, n: usize) -> Result<Vec<u8>, String>;
    /// Takes the values of points `start..start + n` from a reply; an error makes the
    /// batch fail (and be re-dispatched).
    fn accept(&self, reply: &Message, batch_id: u64, start: usize, n: usize) -> Result<(), String>;
    /// Evaluates points `start..start + n` in process (the fallback).
    fn local(&self, start: usize, n: usize) -> Result<(), String>;
    /// How long one batch may be in flight before it is re-dispatched (default: the
    /// pool's `batch_timeout`).
    fn timeout(&self, batch_timeout: Duration) -> Duration {
        batch_timeout
    }
    /// Whether a straggler may be hedged, its time counting towards the kernel's median
    /// (default yes; a cross job, minutes of one worker's time, is not).
    fn hedged(&self) -> bool {
        true
    }
}

impl Pool {
    /// Opens the session with `config` and starts watching `ttpi/workers/*`. Cost: the
    /// session's start (tens of ms; bounded by 30 s).
    pub fn open(config: zenoh::Config, opts: PoolOptions) -> Result<Arc<Pool>, String> {
        if opts.batch_size == 0 || opts.max_in_flight == 0 {
            return Err("--batch-size and --max-in-flight must be at least 1".into());
        }
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| format!("tokio runtime: {e}"))?;
        let session = rt.block_on(worker::net::open(config, Duration::from_secs(30)))?;
        let workers: Arc<Mutex<BTreeMap<String, WorkerState>>> = Arc::default();
        let changed = Arc::new(Condvar::new());
        let slots = opts.max_in_flight;
        let sub = {
            let (workers, changed, session2) = (workers.clone(), changed.clone(), session.clone());
            let handle = rt.handle().clone();
            session
                .liveliness()
                .declare_subscriber(keys::WORKERS_ALL)
                .history(true)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str().to_string();
                    let Ok(id) = keys::parse_worker_token(&key).map(str::to_string) else {
                        tracing::warn!(key, "ignoring a liveliness token that is not a worker id");
                        return;
                    };
                    let mut w = workers.lock().expect("pool lock");
                    match sample.kind() {
                        SampleKind::Put => {
                            let Ok(work) = keys::work(&id) else { return };
                            tracing::info!(worker = %id, "worker joined");
                            w.insert(
                                id.clone(),
                                WorkerState {
                                    key: work.clone(),
                                    in_flight: 0,
                                    slots,
                                    jobs: HashSet::new(),
                                    models: HashSet::new(),
                                    refused: HashSet::new(),
                                    refusal: None,
                                    putting: false,
                                    last_answer: None,
                                    last_report: None,
                                    batches: 0,
                                },
                            );
                            handle.spawn(hello(session2.clone(), workers.clone(), id, work, slots));
                        }
                        SampleKind::Delete => {
                            if let Some(s) = w.remove(&id) {
                                tracing::warn!(
                                    worker = %id, in_flight = s.in_flight, batches = s.batches,
                                    "worker lost (liveliness); its batches will be re-dispatched"
                                );
                            }
                        }
                    }
                    changed.notify_all();
                })
                .wait()
                .map_err(|e| format!("liveliness subscriber: {e}"))?
        };
        // Load reports say a worker is alive and reachable now: a cross job on one that
        // stopped reporting is hedged (see `super::schedule`).
        let load = {
            let workers = workers.clone();
            session
                .declare_subscriber(keys::LOAD_ALL)
                .callback(move |sample| {
                    let key = sample.key_expr().as_str();
                    let Some(id) = key.strip_prefix("ttpi/load/") else {
                        return;
                    };
                    if let Some(s) = workers.lock().expect("pool lock").get_mut(id) {
                        s.last_report = Some(Instant::now());
                    }
                })
                .wait()
                .map_err(|e| format!("load subscriber: {e}"))?
        };
        // Workers log this token's arrival and loss: an operator sees from a worker's
        // log when it loses and regains its coordinator.
        let me = keys::coordinator_token(&session.zid().to_string()).map_err(|e| e.to_string())?;
        let token = session
            .liveliness()
            .declare_token(&me)
            .wait()
            .map_err(|e| format!("liveliness token {me}: {e}"))?;
        Ok(Arc::new(Pool {
            _token: token,
            session,
            opts,
            workers,
            changed,
            next_attempt: AtomicU64::new(1),
            local_mode: AtomicBool::new(false),
            orphans: Arc::default(),
            batch_times: Mutex::default(),
            counters: Counters::default(),
            _liveliness: sub,
            _load: load,
            _rt: rt,
        }))
    }

    /// The pool's zenoh session (shared: a handle to the same session).
    pub fn session(&self) -> zenoh::Session {
        self.session.clone()
    }

    /// The options the pool runs with.
    pub fn options(&self) -> &PoolOptions {
        &self.opts
    }

    /// The reason `worker` gave for its latest refusal of a job or model, if any.
    pub(super) fn refusal(&self, worker: &str) -> Option<String> {
        self.workers
            .lock()
            .expect("pool lock")
            .get(worker)?
            .refusal
            .clone()
    }

    /// Ids of the alive workers, sorted.
    pub fn alive(&self) -> Vec<String> {
        self.workers.lock().expect("pool lock").keys().cloned().collect()
    }

    /// Batches each alive worker answered so far.
    pub fn worker_batches(&self) -> BTreeMap<String, u64> {
        let w = self.workers.lock().expect("pool lock");
        w.iter().map(|(k, s)| (k.clone(), s.batches)).collect()
    }

    /// Blocks until `n` workers are alive or `timeout` passes (None: forever), logging
    /// every 5 s. Returns whether they are.
    pub fn wait_for_workers(&self, n: usize, timeout: Option<Duration>) -> bool {
        let t0 = Instant::now();
        let mut last_log = Instant::now();
        let mut w = self.workers.lock().expect("pool lock");
        while w.len() < n {
            if timeout.is_some_and(|t| t0.elapsed() >= t) {
                return false;
            }
            if last_log.elapsed() >= Duration::from_secs(5) {
                tracing::info!(alive = w.len(), wanted = n, "waiting for workers");
                last_log = Instant::now();
            }
            w = self
                .changed
                .wait_timeout(w, Duration::from_millis(200))
                .expect("pool lock")
                .0;
        }
        true
    }

    /// What `worker` lacks of `job` and `models`: `Some(None)` the job (first),
    /// `Some(Some(m))` the first model it lacks, or None when it holds them all (as far as
    /// it acknowledged); `Err` when it refused one of them or is gone (lost since its slot
    /// was taken: not a refusal, it may come back). O(models).
    pub(super) fn lacks<'m>(
        &self,
        worker: &str,
        job: &JobWire,
        models: &[&'m ModelWire],
    ) -> Result<Option<Option<&'m ModelWire>>, Unusable> {
        let w = self.workers.lock().expect("pool lock");
        let Some(s) = w.get(worker) else {
            return Err(Unusable::Gone);
        };
        if s.refused.contains(&job.job_id) || models.iter().any(|m| s.refused.contains(&m.hash)) {
            Err(Unusable::Refused)
        } else if !s.jobs.contains(&job.job_id) {
            Ok(Some(None))
        } else if let Some(m) = models.iter().find(|m| !s.models.contains(&m.hash)) {
            Ok(Some(Some(*m)))
        } else {
            Ok(None)
        }
    }

    /// Sends `worker` the model (`Some`) or else the job, without waiting: the reply is read in
    /// zenoh's callback, which records what the worker holds or refused and wakes the
    /// dispatchers. Not `pipelined`: the worker gets no batch while the put is in flight
    /// (a silent worker holds up nobody). `pipelined`: the worker is taken to hold it
    /// now, so that the request that needs it goes right behind it (proto's "Puts come
    /// first"); a put that fails is forgotten again, and that request gets `Missing`.
    /// O(frame).
    pub(super) fn start_put(
        &self,
        worker: &str,
        job: &JobWire,
        model: Option<&ModelWire>,
        counters: &Counters,
        pipelined: bool,
    ) {
        let (put, frame, id) = match model {
            Some(m) => (Put::Model, m.frame(), m.hash),
            None => (Put::Job, job.frame.clone(), job.job_id),
        };
        let key = {
            let mut w = self.workers.lock().expect("pool lock");
            let Some(s) = w.get_mut(worker) else { return };
            if pipelined {
                match put {
                    Put::Job => s.jobs.insert(id),
                    Put::Model => s.models.insert(id),
                };
            } else {
                s.putting = true;
            }
            s.key.clone()
        };
        if pipelined {
            add_both(&self.counters, counters, |c| &c.pipelined_puts, 1);
        }
        let len = frame.len() as u64;
        add_both(&self.counters, counters, |c| &c.bytes_sent, len);
        if put == Put::Model {
            add_both(&self.counters, counters, |c| &c.model_bytes_sent, len);
        }
        let done = PutDone {
            workers: self.workers.clone(),
            changed: self.changed.clone(),
            worker: worker.to_string(),
            put,
            id,
            outcome: Mutex::new(None),
        };
        let sent = self
            .session
            .get(&key)
            .payload(frame)
            .consolidation(ConsolidationMode::None)
            .timeout(self.opts.batch_timeout)
            .callback(move |reply| {
                let r = match reply.into_result() {
                    Ok(sample) => proto::decode(&sample.payload().to_bytes()).map_err(|e| e.to_string()),
                    Err(e) => Err(format!(
                        "error reply: {}",
                        String::from_utf8_lossy(&e.payload().to_bytes())
                    )),
                };
                if let Ok(mut o) = done.outcome.lock() {
                    o.get_or_insert(r);
                }
            })
            .wait();
        if let Err(e) = sent {
            tracing::warn!(worker, what = ?put, "sending failed: {e}");
        }
    }

    /// Picks the least loaded worker with a free slot, not in `skip`, and takes the slot.
    pub(super) fn take_slot(&self, skip: &HashSet<String>) -> Option<String> {
        let mut w = self.workers.lock().expect("pool lock");
        let best = w
            .iter()
            .filter(|(id, s)| s.in_flight < s.slots && !s.putting && !skip.contains(*id))
            .min_by(|a, b| {
                let la = a.1.in_flight as f64 / a.1.slots as f64;
                let lb = b.1.in_flight as f64 / b.1.slots as f64;
                la.total_cmp(&lb)
            })
            .map(|(id, _)| id.clone())?;
        if let Some(s) = w.get_mut(&best) {
            s.in_flight += 1;
        }
        Some(best)
    }

    pub(super) fn release(&self, worker: &str, answered: bool) {
        release_slot(&self.workers, &self.changed, worker, answered);
    }

    /// Records that `worker` holds model `hash` (it made it: a kept cross result).
    pub(super) fn holds(&self, worker: &str, hash: Digest) {
        if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
            s.models.insert(hash);
        }
    }

    pub(super) fn forget(&self, worker: &str, job: Digest, models: &[&ModelWire]) {
        if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
            s.jobs.remove(&job);
            for m in models {
                s.models.remove(&m.hash);
            }
        }
    }
}

/// Why [`Pool::lacks`] gives no batch to a worker.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Unusable {
    /// It refused the job or the model: not asked again in this request.
    Refused,
    /// Its liveliness went away: its batches wait for it or another worker.
    Gone,
}

/// Asks a new worker for its hello: protocol version (a mismatch is refused at once,
/// before any batch) and capacity (its slots).
async fn hello(
    session: zenoh::Session,
    workers: Arc<Mutex<BTreeMap<String, WorkerState>>>,
    id: String,
    key: String,
    max_slots: usize,
) {
    let me = proto::WorkerHello {
        worker_id: "coordinator".into(),
        protocol: proto::PROTOCOL_VERSION,
        threads: 0,
        in_flight: 0,
        capacity: 0,
    };
    let Ok(frame) = proto::encode(&Message::Hello(me)) else {
        return;
    };
    let res = async {
        let replies = session
            .get(&key)
            .payload(frame)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(10))
            .await
            .map_err(|e| e.to_string())?;
        let r = replies
            .recv_async()
            .await
            .map_err(|_| "no hello reply".to_string())?;
        let s = r.into_result().map_err(|_| "error reply to hello".to_string())?;
        proto::decode(&s.payload().to_bytes()).map_err(|e| e.to_string())
    }
    .await;
    let mut w = workers.lock().expect("pool lock");
    match res {
        Ok(Message::Hello(h)) => {
            if let Some(s) = w.get_mut(&id) {
                s.slots = (h.capacity as usize).clamp(1, max_slots);
                tracing::info!(worker = %id, threads = h.threads, slots = s.slots, "worker hello");
            }
        }
        Ok(Message::Error(e)) if e.code == proto::ErrorCode::Version => {
            tracing::error!(worker = %id, "worker speaks another protocol version, ignored: {}", e.message);
            w.remove(&id);
        }
        Err(e) if e.contains("version") => {
            tracing::error!(worker = %id, "worker speaks another protocol version, ignored: {e}");
            w.remove(&id);
        }
        Ok(_) | Err(_) => tracing::debug!(worker = %id, "no hello; using default slots"),
    }
}
