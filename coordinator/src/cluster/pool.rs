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
//! there is one; after [`MAX_ATTEMPTS`] failures it is evaluated in process. A reply is
//! taken only from the attempt it answers, so late replies change nothing.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{channel, RecvTimeoutError, Sender};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use proto::{keys, Digest, Message};

use super::counters::add;
pub use super::counters::{CounterSnapshot, Counters};
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;
use zenoh::Wait;

/// Smallest batch a request is split into to spread it over the workers (a batch of the
/// `batch_size` option may be smaller).
pub const MIN_SPLIT: usize = 64;

/// Failed attempts after which a batch is evaluated in process instead.
pub const MAX_ATTEMPTS: u32 = 5;

/// How the pool schedules and waits.
#[derive(Clone, Debug)]
pub struct PoolOptions {
    /// Points per batch at most (a request smaller than `2 * workers * batch_size` is
    /// split into at least two batches per alive worker, of at least [`MIN_SPLIT`]).
    pub batch_size: usize,
    /// Batches in flight per worker at most.
    pub max_in_flight: usize,
    /// A batch not answered within this is re-dispatched.
    pub batch_timeout: Duration,
    /// With 0, requests are evaluated in process while no worker is alive; with N > 0,
    /// training waits for N workers before it starts, and for one whenever none is left.
    pub min_workers: usize,
}

impl Default for PoolOptions {
    fn default() -> Self {
        PoolOptions {
            batch_size: 4096,
            max_in_flight: 4,
            batch_timeout: Duration::from_secs(60),
            min_workers: 0,
        }
    }
}

/// One worker as the pool knows it.
struct WorkerState {
    key: String,
    in_flight: usize,
    slots: usize,
    /// Jobs and models the worker acknowledged.
    jobs: HashSet<Digest>,
    models: HashSet<Digest>,
    batches: u64,
}

/// A job's identity on the wire and its spec frame.
pub struct JobWire {
    pub job_id: Digest,
    pub frame: Vec<u8>,
}

/// A model version ready to send: its hash and its `ModelPut` frame.
pub struct ModelWire {
    pub hash: Digest,
    pub frame: Vec<u8>,
}

/// One batch of a request: its first point and point count.
#[derive(Clone, Copy)]
struct Part {
    start: usize,
    n: usize,
    attempts: u32,
}

/// What a query delivered.
enum Outcome {
    Reply(Vec<u8>),
    Failed(String),
}

struct Event {
    attempt: u64,
    outcome: Outcome,
}

/// Sends exactly one event per query: its first reply, or, when zenoh drops the callback
/// without one (query finished, timed out, worker gone), a failure.
struct Slot {
    tx: Mutex<Option<Sender<Event>>>,
    attempt: u64,
}

impl Slot {
    fn send(&self, outcome: Outcome) {
        if let Some(tx) = self.tx.lock().ok().and_then(|mut t| t.take()) {
            let _ = tx.send(Event {
                attempt: self.attempt,
                outcome,
            });
        }
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.send(Outcome::Failed("the query ended without a reply".into()));
    }
}

/// The shared pool: session, workers, counters.
pub struct Pool {
    session: zenoh::Session,
    opts: PoolOptions,
    workers: Arc<Mutex<BTreeMap<String, WorkerState>>>,
    changed: Arc<Condvar>,
    next_attempt: AtomicU64,
    /// True while requests are evaluated in process for want of workers (logged once).
    local_mode: AtomicBool,
    /// Counters of every job together.
    pub counters: Counters,
    _liveliness: zenoh::pubsub::Subscriber<()>,
    // Last: the runtime outlives the session's handles.
    _rt: tokio::runtime::Runtime,
}

/// What a pool asks of a request's evaluation: the bytes of one batch, and how to decode
/// and place its values.
pub trait BatchSource: Sync {
    /// Total points of the request.
    fn points(&self) -> usize;
    /// The `Batch` frame of points `start..start + n`, with `batch_id`.
    fn frame(&self, batch_id: u64, start: usize, n: usize) -> Result<Vec<u8>, String>;
    /// Takes the values of points `start..start + n` from a reply; an error makes the
    /// batch fail (and be re-dispatched).
    fn accept(&self, reply: &Message, batch_id: u64, start: usize, n: usize) -> Result<(), String>;
    /// Evaluates points `start..start + n` in process (the fallback).
    fn local(&self, start: usize, n: usize) -> Result<(), String>;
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
        Ok(Arc::new(Pool {
            session,
            opts,
            workers,
            changed,
            next_attempt: AtomicU64::new(1),
            local_mode: AtomicBool::new(false),
            counters: Counters::default(),
            _liveliness: sub,
            _rt: rt,
        }))
    }

    /// The options the pool runs with.
    pub fn options(&self) -> &PoolOptions {
        &self.opts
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

    /// Sends one request frame to `key` and waits for the reply frame (job and model
    /// puts). O(frame).
    fn call(&self, key: &str, frame: Vec<u8>, counters: &Counters) -> Result<Message, String> {
        let len = frame.len() as u64;
        let replies = self
            .session
            .get(key)
            .payload(frame)
            .consolidation(ConsolidationMode::None)
            .timeout(self.opts.batch_timeout)
            .wait()
            .map_err(|e| format!("query {key}: {e}"))?;
        add(&self.counters.bytes_sent, len);
        add(&counters.bytes_sent, len);
        let reply = replies
            .recv()
            .map_err(|_| format!("no reply from {key}"))?
            .into_result()
            .map_err(|e| {
                format!(
                    "error reply from {key}: {}",
                    String::from_utf8_lossy(&e.payload().to_bytes())
                )
            })?;
        let bytes = reply.payload().to_bytes();
        add(&self.counters.bytes_received, bytes.len() as u64);
        add(&counters.bytes_received, bytes.len() as u64);
        proto::decode(&bytes).map_err(|e| format!("reply from {key}: {e}"))
    }

    /// Makes sure `worker` holds the job and the model; false (logged) when it refused.
    fn provision(&self, worker: &str, job: &JobWire, model: &ModelWire, counters: &Counters) -> bool {
        let (key, has_job, has_model) = {
            let w = self.workers.lock().expect("pool lock");
            let Some(s) = w.get(worker) else { return false };
            (
                s.key.clone(),
                s.jobs.contains(&job.job_id),
                s.models.contains(&model.hash),
            )
        };
        let put = |frame: &[u8], id: Digest, what: &str, model_bytes: bool| -> bool {
            if model_bytes {
                add(&self.counters.model_bytes_sent, frame.len() as u64);
                add(&counters.model_bytes_sent, frame.len() as u64);
            }
            match self.call(&key, frame.to_vec(), counters) {
                Ok(Message::Ack(a)) if a.id == id => true,
                Ok(Message::Error(e)) => {
                    tracing::warn!(worker, what, code = ?e.code, "worker refused: {}", e.message);
                    false
                }
                Ok(other) => {
                    tracing::warn!(
                        worker,
                        what,
                        "unexpected reply {}",
                        proto::codec::kind_name(&other)
                    );
                    false
                }
                Err(e) => {
                    tracing::warn!(worker, what, "{e}");
                    false
                }
            }
        };
        if !has_job {
            if !put(&job.frame, job.job_id, "job", false) {
                return false;
            }
            if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
                s.jobs.insert(job.job_id);
            }
        }
        if !has_model {
            if !put(&model.frame, model.hash, "model", true) {
                return false;
            }
            if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
                s.models.insert(model.hash);
            }
        }
        true
    }

    /// Picks the least loaded worker with a free slot, not in `skip`, and takes the slot.
    fn take_slot(&self, skip: &HashSet<String>) -> Option<String> {
        let mut w = self.workers.lock().expect("pool lock");
        let best = w
            .iter()
            .filter(|(id, s)| s.in_flight < s.slots && !skip.contains(*id))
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

    fn release(&self, worker: &str, answered: bool) {
        if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
            s.in_flight = s.in_flight.saturating_sub(1);
            if answered {
                s.batches += 1;
            }
        }
        self.changed.notify_all();
    }

    fn forget(&self, worker: &str, job: Digest, model: Digest) {
        if let Some(s) = self.workers.lock().expect("pool lock").get_mut(worker) {
            s.jobs.remove(&job);
            s.models.remove(&model);
        }
    }

    /// Evaluates a whole request: splits it into batches of `batch_size` points, keeps
    /// them in flight over the workers, re-dispatches failures, and falls back to
    /// [`BatchSource::local`] as the options say. Returns when every point has its value.
    pub fn run(
        &self,
        job: &JobWire,
        model: &ModelWire,
        src: &dyn BatchSource,
        counters: &Counters,
    ) -> Result<(), String> {
        let total = src.points();
        // Small requests are split further, so that every worker gets a share: at least
        // two batches per alive worker, down to MIN_SPLIT points.
        let alive = self.workers.lock().expect("pool lock").len().max(1);
        let bs = self
            .opts
            .batch_size
            .min(total.div_ceil(2 * alive).max(MIN_SPLIT))
            .max(1);
        let mut queue: Vec<Part> = (0..total.div_ceil(bs))
            .rev()
            .map(|k| Part {
                start: k * bs,
                n: bs.min(total - k * bs),
                attempts: 0,
            })
            .collect();
        let (tx, rx) = channel::<Event>();
        // attempt -> (part, worker, deadline)
        let mut flying: HashMap<u64, (Part, String, Instant)> = HashMap::new();
        let mut done = 0usize;
        let mut last_wait_log = Instant::now();
        // Workers that refused this job or model: not asked again in this request.
        let mut refused: HashSet<String> = HashSet::new();
        while done < total {
            // Fill free slots.
            while let Some(part) = queue.last().copied() {
                if part.attempts >= MAX_ATTEMPTS {
                    queue.pop();
                    tracing::warn!(
                        start = part.start,
                        n = part.n,
                        "batch failed {MAX_ATTEMPTS} times: evaluating it in process"
                    );
                    src.local(part.start, part.n)?;
                    add(&self.counters.local_batches, 1);
                    add(&counters.local_batches, 1);
                    done += part.n;
                    continue;
                }
                let Some(worker) = self.take_slot(&refused) else {
                    break;
                };
                if self.local_mode.swap(false, Ordering::Relaxed) {
                    tracing::info!(worker, "a worker is alive again: dispatching");
                }
                if !self.provision(&worker, job, model, counters) {
                    self.release(&worker, false);
                    refused.insert(worker);
                    continue;
                }
                queue.pop();
                let attempt = self.next_attempt.fetch_add(1, Ordering::Relaxed);
                let frame = match src.frame(attempt, part.start, part.n) {
                    Ok(f) => f,
                    Err(e) => {
                        // Points the wire refuses (non-finite values): the same kernel here.
                        tracing::warn!(
                            start = part.start,
                            n = part.n,
                            "{e}: evaluating the batch in process"
                        );
                        self.release(&worker, false);
                        src.local(part.start, part.n)?;
                        add(&self.counters.local_batches, 1);
                        add(&counters.local_batches, 1);
                        done += part.n;
                        continue;
                    }
                };
                let len = frame.len() as u64;
                let key = self
                    .workers
                    .lock()
                    .expect("pool lock")
                    .get(&worker)
                    .map(|s| s.key.clone());
                let Some(key) = key else {
                    // Lost between the choice and now.
                    queue.push(part);
                    continue;
                };
                let slot = Slot {
                    tx: Mutex::new(Some(tx.clone())),
                    attempt,
                };
                let sent = self
                    .session
                    .get(&key)
                    .payload(frame)
                    .consolidation(ConsolidationMode::None)
                    .timeout(self.opts.batch_timeout)
                    .callback(move |reply| {
                        let outcome = match reply.into_result() {
                            Ok(sample) => Outcome::Reply(sample.payload().to_bytes().into_owned()),
                            Err(e) => Outcome::Failed(format!(
                                "error reply: {}",
                                String::from_utf8_lossy(&e.payload().to_bytes())
                            )),
                        };
                        slot.send(outcome);
                    })
                    .wait();
                add(&self.counters.bytes_sent, len);
                add(&counters.bytes_sent, len);
                let deadline = Instant::now() + self.opts.batch_timeout + Duration::from_secs(2);
                flying.insert(attempt, (part, worker, deadline));
                if let Err(e) = sent {
                    tracing::warn!("sending a batch failed: {e}");
                }
            }
            // Nothing in flight and work left: no worker can take it.
            if flying.is_empty() && !queue.is_empty() {
                let alive = self.alive();
                let usable = alive.iter().any(|w| !refused.contains(w));
                if !usable && self.opts.min_workers == 0 {
                    if !self.local_mode.swap(true, Ordering::Relaxed) {
                        tracing::info!("no usable worker alive: evaluating in process until one is");
                    }
                    for part in queue.drain(..) {
                        src.local(part.start, part.n)?;
                        add(&self.counters.local_batches, 1);
                        add(&counters.local_batches, 1);
                        done += part.n;
                    }
                    continue;
                }
                if !usable && !refused.is_empty() && alive.iter().all(|w| refused.contains(w)) {
                    return Err(format!("every worker refused the job or its model ({refused:?})"));
                }
                if last_wait_log.elapsed() >= Duration::from_secs(5) {
                    tracing::warn!(batches = queue.len(), "waiting for a worker");
                    last_wait_log = Instant::now();
                }
                let w = self.workers.lock().expect("pool lock");
                drop(self.changed.wait_timeout(w, Duration::from_millis(100)));
                continue;
            }
            let ev = match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(ev) => Some(ev),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => return Err("dispatch channel closed".into()),
            };
            let now = Instant::now();
            let mut failed: Vec<(u64, String)> = flying
                .iter()
                .filter(|(_, (_, _, d))| *d <= now)
                .map(|(a, _)| (*a, "no reply before the batch timeout".to_string()))
                .collect();
            {
                // A worker whose liveliness token went away will not answer: do not wait
                // for the query's own end.
                let w = self.workers.lock().expect("pool lock");
                let lost: Vec<(u64, String)> = flying
                    .iter()
                    .filter(|(a, (_, id, _))| !w.contains_key(id) && !failed.iter().any(|(f, _)| f == *a))
                    .map(|(a, (_, id, _))| (*a, format!("worker {id} lost (liveliness)")))
                    .collect();
                failed.extend(lost);
            }
            if let Some(Event { attempt, outcome }) = ev {
                if let Some((part, worker, _)) = flying.get(&attempt) {
                    let (part, worker) = (*part, worker.clone());
                    match outcome {
                        Outcome::Failed(why) => failed.push((attempt, why)),
                        Outcome::Reply(bytes) => {
                            add(&self.counters.bytes_received, bytes.len() as u64);
                            add(&counters.bytes_received, bytes.len() as u64);
                            match proto::decode(&bytes) {
                                Ok(Message::Missing(m)) => {
                                    // Evicted (or never given): provision again; not a fault.
                                    tracing::debug!(worker, job = m.job, models = ?m.models, "worker misses");
                                    self.forget(&worker, job.job_id, model.hash);
                                    flying.remove(&attempt);
                                    self.release(&worker, false);
                                    queue.push(part);
                                }
                                Ok(msg) => match src.accept(&msg, attempt, part.start, part.n) {
                                    Ok(()) => {
                                        flying.remove(&attempt);
                                        self.release(&worker, true);
                                        add(&self.counters.batches, 1);
                                        add(&counters.batches, 1);
                                        add(&self.counters.points, part.n as u64);
                                        add(&counters.points, part.n as u64);
                                        done += part.n;
                                    }
                                    Err(why) => failed.push((attempt, why)),
                                },
                                Err(e) => failed.push((attempt, format!("undecodable reply: {e}"))),
                            }
                        }
                    }
                }
            }
            for (attempt, why) in failed {
                if let Some((mut part, worker, _)) = flying.remove(&attempt) {
                    self.release(&worker, false);
                    part.attempts += 1;
                    add(&self.counters.redispatched, 1);
                    add(&counters.redispatched, 1);
                    tracing::warn!(
                        worker,
                        start = part.start,
                        n = part.n,
                        attempt = part.attempts,
                        "re-dispatching batch: {why}"
                    );
                    queue.push(part);
                }
            }
        }
        Ok(())
    }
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
