//! [`Pool::run`]: one request's batches over the pool's workers.
//!
//! The request is split into batches ([`MIN_SPLIT`] points at least, two per alive
//! worker at least; one per slot of all alive workers, up to [`MAX_BATCH`] points, when
//! it is too large to go out at once otherwise); each goes to the least loaded worker
//! with a free slot, after the worker is given what it lacks of the job and the model ([`Pool::start_put`]: in
//! flight like a batch, so a worker that does not answer holds up nobody else). A batch whose attempt
//! fails (timeout, error reply, liveliness loss, bad reply) goes back to the queue, to
//! another worker than the one it failed on while another is alive, and after
//! [`MAX_ATTEMPTS`] failures is evaluated in process.
//!
//! **Hedging.** A silent worker (partitioned, stopped, overloaded) holds its batches until
//! the batch timeout or its liveliness lease ends (10 s by zenoh's default), and at the
//! end of a request nothing else is left to do, so the whole training would wait. When
//! the queue is empty and a worker has a free slot, the oldest batch in flight longer
//! than [`HEDGE_FACTOR`] times what the pool's last 64 batches of its kernel took for its
//! number of points (median seconds per point; at least [`HEDGE_MIN`]), on a worker that
//! has answered nothing for as long (a busy worker that keeps answering is not silent),
//! is sent again to that worker, which must not be running it already;
//! the first answer of any attempt is taken and the others are ignored. Every attempt
//! runs the same kernel on the same points, so the values, and the policy, do not depend
//! on which answer came first.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::Ordering;
use std::sync::mpsc::{channel, RecvTimeoutError, Sender};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use proto::{KernelKind, Message};
use zenoh::query::ConsolidationMode;
use zenoh::Wait;

use super::counters::{add_both, Counters};

mod cross_rules;
use super::pool::{
    BatchSource, Event, JobWire, ModelWire, Outcome, Part, Pool, Slot, Unusable, MAX_ATTEMPTS, MAX_BATCH,
    MIN_SPLIT,
};
pub use cross_rules::CROSS_SILENCE;

/// A batch is hedged once in flight this many times the request's median batch time.
pub const HEDGE_FACTOR: f64 = 4.0;
/// ... and at least this long.
pub const HEDGE_MIN: Duration = Duration::from_millis(200);
/// Batches answered before the median is trusted for hedging.
const HEDGE_SAMPLES: usize = 3;
/// Attempts of one batch in flight at once at most (the first plus hedges).
const MAX_COPIES: usize = 2;

/// One attempt in flight.
struct Flight {
    part: Part,
    worker: String,
    sent: Instant,
    deadline: Instant,
}

impl Pool {
    /// Evaluates a whole request: splits it into batches of `batch_size` points, keeps
    /// them in flight over the workers, re-dispatches failures, hedges stragglers and
    /// falls back to [`BatchSource::local`] as the options say (module doc). Returns when
    /// every point has its value.
    pub fn run(
        &self,
        job: &JobWire,
        model: &ModelWire,
        src: &dyn BatchSource,
        counters: &Counters,
    ) -> Result<(), String> {
        self.run_with(job, &[model], src, counters)
    }

    /// [`Pool::run`] for a request that needs several models (a cross job of the
    /// backup reads the value and the policy): each worker is given all of them first.
    pub fn run_with(
        &self,
        job: &JobWire,
        models: &[&ModelWire],
        src: &dyn BatchSource,
        counters: &Counters,
    ) -> Result<(), String> {
        // One request is one sequential round of the caller (it waits for all of it).
        let t0 = Instant::now();
        let res = self.run_request(job, models, src, counters);
        add_both(&self.counters, counters, |c| &c.rounds, 1);
        let nanos = u64::try_from(t0.elapsed().as_nanos()).unwrap_or(u64::MAX);
        add_both(&self.counters, counters, |c| &c.round_nanos, nanos);
        res
    }

    fn run_request(
        &self,
        job: &JobWire,
        models: &[&ModelWire],
        src: &dyn BatchSource,
        counters: &Counters,
    ) -> Result<(), String> {
        let total = src.points();
        let (alive, slots) = {
            let w = self.workers.lock().expect("pool lock");
            (w.len(), w.values().map(|s| s.slots).sum::<usize>())
        };
        let bs = batch_len(total, alive, slots, self.opts.batch_size);
        let mut queue: Vec<Part> = (0..total.div_ceil(bs))
            .rev()
            .map(|k| Part {
                start: k * bs,
                n: bs.min(total - k * bs),
                attempts: 0,
            })
            .collect();
        let (tx, rx) = channel::<Event>();
        let mut flying: HashMap<u64, Flight> = HashMap::new();
        // Batches answered (by first point).
        let mut answered: HashSet<usize> = HashSet::new();
        let mut done = 0usize;
        let mut last_wait_log = Instant::now();
        // Workers that refused this job or model: not asked again in this request.
        let mut refused: HashSet<String> = HashSet::new();
        // The worker a batch last failed on: avoided for it while another is alive.
        let mut avoid: HashMap<usize, String> = HashMap::new();
        while done < total {
            // Fill free slots: queued batches first, then hedges of stragglers.
            loop {
                let (part, skip) = match queue.last().copied() {
                    Some(part) if part.attempts >= MAX_ATTEMPTS => {
                        queue.pop();
                        tracing::warn!(
                            start = part.start,
                            n = part.n,
                            "batch failed {MAX_ATTEMPTS} times: evaluating it in process"
                        );
                        done += self.run_local(src, part, counters, &mut answered)?;
                        continue;
                    }
                    Some(part) => {
                        let mut skip = refused.clone();
                        if let Some(w) = avoid.get(&part.start) {
                            if self.alive().iter().any(|a| a != w && !refused.contains(a)) {
                                skip.insert(w.clone());
                            }
                        }
                        if !src.hedged() {
                            self.cross_job_skip(&mut skip, job, models);
                        }
                        (part, skip)
                    }
                    None => match if src.hedged() {
                        self.straggler(&flying, src.kernel())
                    } else {
                        self.unreachable(&flying)
                    } {
                        Some((part, on)) => {
                            let mut skip = refused.clone();
                            skip.extend(on);
                            (part, skip)
                        }
                        None => break,
                    },
                };
                let hedge = queue.is_empty();
                let Some(worker) = self.take_slot(&skip) else {
                    break;
                };
                if self.local_mode.swap(false, Ordering::Relaxed) {
                    tracing::info!(worker, "a worker is alive again: dispatching");
                }
                match self.lacks(&worker, job, models) {
                    Ok(None) => {}
                    Ok(Some(first)) if !src.hedged() => {
                        // A cross job: every put it lacks, and the job right behind them
                        // (one round trip; proto's "Puts come first").
                        let mut next = Some(first);
                        while let Some(m) = next {
                            self.start_put(&worker, job, m, counters, true);
                            next = self.lacks(&worker, job, models).ok().flatten();
                        }
                    }
                    Ok(Some(model)) => {
                        self.release(&worker, false);
                        self.start_put(&worker, job, model, counters, false);
                        continue;
                    }
                    Err(Unusable::Refused) => {
                        self.release(&worker, false);
                        refused.insert(worker);
                        continue;
                    }
                    // Lost since take_slot: its batch stays queued (CI once saw a lone
                    // worker lost here counted as a refusal, which ended the training).
                    Err(Unusable::Gone) => {
                        self.release(&worker, false);
                        continue;
                    }
                }
                if hedge {
                    let age = flying
                        .values()
                        .filter(|f| f.part.start == part.start)
                        .map(|f| f.sent.elapsed().as_secs_f64() * 1e3)
                        .fold(0.0, f64::max);
                    tracing::info!(
                        worker,
                        start = part.start,
                        n = part.n,
                        "hedging batch: {age:.0} ms in flight"
                    );
                    add_both(&self.counters, counters, |c| &c.hedged, 1);
                } else {
                    queue.pop();
                }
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
                        if !answered.contains(&part.start) {
                            done += self.run_local(src, part, counters, &mut answered)?;
                        }
                        continue;
                    }
                };
                let timeout = src.timeout(self.opts.batch_timeout);
                if !self.send(&worker, attempt, frame, timeout, &tx, counters) {
                    // Lost between the choice and now.
                    self.release(&worker, false);
                    if !hedge {
                        queue.push(part);
                    }
                    continue;
                }
                let now = Instant::now();
                let deadline = now + timeout + Duration::from_secs(2);
                flying.insert(
                    attempt,
                    Flight {
                        part,
                        worker,
                        sent: now,
                        deadline,
                    },
                );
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
                        done += self.run_local(src, part, counters, &mut answered)?;
                    }
                    continue;
                }
                // Only alive workers can have refused it all: with none alive, wait.
                if !usable && !alive.is_empty() && alive.iter().all(|w| refused.contains(w)) {
                    let why = refused
                        .iter()
                        .find_map(|w| self.refusal(w).map(|m| format!(": worker '{w}': {m}")))
                        .unwrap_or_default();
                    return Err(format!(
                        "every worker refused the job or its model ({refused:?}){why}"
                    ));
                }
                if last_wait_log.elapsed() >= Duration::from_secs(5) {
                    tracing::warn!(batches = queue.len(), "waiting for a worker");
                    last_wait_log = Instant::now();
                }
                let w = self.workers.lock().expect("pool lock");
                drop(self.changed.wait_timeout(w, Duration::from_millis(100)));
                continue;
            }
            // Short waits while something could be hedged, so that it is hedged in time.
            let wait = if queue.is_empty() && !flying.is_empty() {
                Duration::from_millis(20)
            } else {
                Duration::from_millis(100)
            };
            let ev = match rx.recv_timeout(wait) {
                Ok(ev) => Some(ev),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => return Err("dispatch channel closed".into()),
            };
            let now = Instant::now();
            let mut failed: Vec<(u64, String)> = flying
                .iter()
                .filter(|(_, f)| f.deadline <= now)
                .map(|(a, _)| (*a, "no reply before the batch timeout".to_string()))
                .collect();
            {
                // A worker whose liveliness token went away will not answer: do not wait
                // for the query's own end.
                let w = self.workers.lock().expect("pool lock");
                let lost: Vec<(u64, String)> = flying
                    .iter()
                    .filter(|(a, f)| !w.contains_key(&f.worker) && !failed.iter().any(|(x, _)| x == *a))
                    .map(|(a, f)| (*a, format!("worker {} lost (liveliness)", f.worker)))
                    .collect();
                failed.extend(lost);
            }
            if let Some(Event { attempt, outcome }) = ev {
                if let Some(f) = flying.get(&attempt) {
                    let (part, worker, sent) = (f.part, f.worker.clone(), f.sent);
                    match outcome {
                        Outcome::Failed(why) => failed.push((attempt, why)),
                        Outcome::Reply(bytes) => {
                            add_both(
                                &self.counters,
                                counters,
                                |c| &c.bytes_received,
                                bytes.len() as u64,
                            );
                            match proto::decode(&bytes) {
                                Ok(Message::Missing(m)) => {
                                    // Evicted (or never given): provision again; not a fault.
                                    tracing::debug!(worker, job = m.job, models = ?m.models, "worker misses");
                                    add_both(&self.counters, counters, |c| &c.missing, 1);
                                    self.forget(&worker, job.job_id, models);
                                    flying.remove(&attempt);
                                    self.release(&worker, false);
                                    if !answered.contains(&part.start) && !running(&flying, part.start) {
                                        queue.push(part);
                                    }
                                }
                                Ok(_) if answered.contains(&part.start) => {
                                    // A hedge's other copy answered first: nothing to take.
                                    flying.remove(&attempt);
                                    self.release(&worker, true);
                                }
                                Ok(msg) => match src.accept(&msg, attempt, part.start, part.n) {
                                    Ok(()) => {
                                        let busy = match &msg {
                                            Message::Values(v) => v.busy_nanos,
                                            Message::CrossReply(c) => {
                                                if let Some(h) = c.kept {
                                                    self.holds(&worker, h);
                                                }
                                                add_both(&self.counters, counters, |c| &c.cross_jobs, 1);
                                                add_both(
                                                    &self.counters,
                                                    counters,
                                                    |c| &c.cross_busy_nanos,
                                                    c.busy_nanos,
                                                );
                                                c.busy_nanos
                                            }
                                            _ => 0,
                                        };
                                        add_both(&self.counters, counters, |c| &c.worker_busy_nanos, busy);
                                        flying.remove(&attempt);
                                        self.release(&worker, true);
                                        add_both(&self.counters, counters, |c| &c.batches, 1);
                                        add_both(&self.counters, counters, |c| &c.points, part.n as u64);
                                        answered.insert(part.start);
                                        if src.hedged() {
                                            self.record_batch_time(
                                                src.kernel(),
                                                sent.elapsed().as_secs_f64() / part.n.max(1) as f64,
                                            );
                                        }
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
                let Some(f) = flying.remove(&attempt) else {
                    continue;
                };
                self.release(&f.worker, false);
                // Answered by another copy, or another copy still running: no retry.
                if answered.contains(&f.part.start) || running(&flying, f.part.start) {
                    continue;
                }
                let mut part = f.part;
                part.attempts += 1;
                avoid.insert(part.start, f.worker.clone());
                add_both(&self.counters, counters, |c| &c.redispatched, 1);
                tracing::warn!(
                    worker = f.worker,
                    start = part.start,
                    n = part.n,
                    attempt = part.attempts,
                    "re-dispatching batch: {why}"
                );
                queue.push(part);
            }
        }
        // Copies still in flight answer batches already answered. Their workers' slots
        // stay taken until they end (a silent worker gets no more batches meanwhile): the
        // attempt's own callback frees the slot then (`Slot::send`), or here if it
        // already sent its event.
        {
            let mut o = self.orphans.lock().expect("orphans lock");
            for (a, f) in &flying {
                o.insert(*a, f.worker.clone());
            }
        }
        while let Ok(ev) = rx.try_recv() {
            let orphan = self.orphans.lock().expect("orphans lock").remove(&ev.attempt);
            if let Some(w) = orphan {
                self.release(&w, false);
            }
        }
        Ok(())
    }
}

impl Pool {
    /// Evaluates `part` in process (the fallback), counts it and marks it answered;
    /// returns its points.
    fn run_local(
        &self,
        src: &dyn BatchSource,
        part: Part,
        counters: &Counters,
        answered: &mut HashSet<usize>,
    ) -> Result<usize, String> {
        src.local(part.start, part.n)?;
        add_both(&self.counters, counters, |c| &c.local_batches, 1);
        answered.insert(part.start);
        Ok(part.n)
    }

    fn record_batch_time(&self, kernel: KernelKind, seconds_per_point: f64) {
        let mut all = self.batch_times.lock().expect("times lock");
        let t = all.entry(kernel).or_default();
        if t.len() >= 64 {
            t.pop_front();
        }
        t.push_back(seconds_per_point);
    }

    /// The batch to hedge now, with the workers running it (module doc): among batches
    /// with fewer than [`MAX_COPIES`] copies, the one longest in flight, once it has been
    /// in flight longer than `HEDGE_FACTOR * median seconds per point * its points` (and
    /// [`HEDGE_MIN`]) on a worker that has answered nothing for as long. None before
    /// [`HEDGE_SAMPLES`] answers of this kernel. O(flying + times log times).
    fn straggler(&self, flying: &HashMap<u64, Flight>, kernel: KernelKind) -> Option<(Part, Vec<String>)> {
        let per_point = {
            let all = self.batch_times.lock().expect("times lock");
            let t = all.get(&kernel)?;
            if t.len() < HEDGE_SAMPLES {
                return None;
            }
            let mut sorted: Vec<f64> = t.iter().copied().collect();
            sorted.sort_by(f64::total_cmp);
            sorted[sorted.len() / 2]
        };
        let mut copies: HashMap<usize, usize> = HashMap::new();
        for f in flying.values() {
            *copies.entry(f.part.start).or_default() += 1;
        }
        let silent: HashMap<String, Option<Instant>> = {
            let w = self.workers.lock().expect("pool lock");
            flying
                .values()
                .map(|f| (f.worker.clone(), w.get(&f.worker).and_then(|s| s.last_answer)))
                .collect()
        };
        let oldest = flying
            .values()
            .filter(|f| {
                let after = (HEDGE_FACTOR * per_point * f.part.n as f64).max(HEDGE_MIN.as_secs_f64());
                let quiet = silent[&f.worker].is_none_or(|t| t.elapsed().as_secs_f64() > after);
                copies[&f.part.start] < MAX_COPIES && quiet && f.sent.elapsed().as_secs_f64() > after
            })
            .min_by_key(|f| f.sent)?;
        let on = flying
            .values()
            .filter(|f| f.part.start == oldest.part.start)
            .map(|f| f.worker.clone())
            .collect();
        Some((oldest.part, on))
    }

    /// Sends `frame` to `worker` as attempt `attempt`, its one reply (or failure) to
    /// `tx`; false when the worker is gone. Never waits for the reply.
    fn send(
        &self,
        worker: &str,
        attempt: u64,
        frame: Vec<u8>,
        timeout: Duration,
        tx: &Sender<Event>,
        counters: &Counters,
    ) -> bool {
        let key = self
            .workers
            .lock()
            .expect("pool lock")
            .get(worker)
            .map(|s| s.key.clone());
        let Some(key) = key else { return false };
        let len = frame.len() as u64;
        let slot = Slot {
            tx: Mutex::new(Some(tx.clone())),
            attempt,
            workers: self.workers.clone(),
            changed: self.changed.clone(),
            orphans: self.orphans.clone(),
        };
        let sent = self
            .session
            .get(&key)
            .payload(frame)
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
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
        add_both(&self.counters, counters, |c| &c.bytes_sent, len);
        if let Err(e) = sent {
            // The slot was dropped with the query: its failure event is on its way.
            tracing::warn!(worker, "sending a request failed: {e}");
        }
        true
    }
}

/// Points per batch of a request of `total` points over `alive` workers with `slots`
/// batch slots in all. Small requests are split further, so that every worker gets a
/// share: at least two batches per alive worker, down to [`MIN_SPLIT`] points. Large ones
/// go out in one wave: batches beyond the free slots wait for one, a round trip per wave,
/// so a batch grows past `batch_size` to one per slot, up to [`MAX_BATCH`].
pub(super) fn batch_len(total: usize, alive: usize, slots: usize, batch_size: usize) -> usize {
    // No slot known (no worker yet): no wave to fill.
    let wave = if slots == 0 {
        0
    } else {
        total.div_ceil(slots).min(MAX_BATCH)
    };
    batch_size
        .min(total.div_ceil(2 * alive.max(1)).max(MIN_SPLIT))
        .max(wave)
        .max(1)
}

/// True when an attempt of the batch starting at `start` is in flight.
fn running(flying: &HashMap<u64, Flight>, start: usize) -> bool {
    flying.values().any(|f| f.part.start == start)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_split_small_requests_and_fill_the_slots_with_large_ones() {
        // 2 workers, 4 slots each, 4096-point batches.
        let len = |total| batch_len(total, 2, 8, 4096);
        assert_eq!(len(10), 64, "at least MIN_SPLIT points");
        assert_eq!(len(1000), 250, "two batches per worker");
        assert_eq!(len(8 * 4096), 4096, "fits the slots: the option's size");
        // 100,000 points: 25 batches of 4096 would take 4 waves; 8 of 12,500 take one.
        assert_eq!(len(100_000), 12_500);
        assert_eq!(len(10_000_000), MAX_BATCH);
        assert_eq!(batch_len(100, 0, 0, 4096), 64, "no worker known yet");
    }
}
