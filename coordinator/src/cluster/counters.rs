//! Traffic and fault counters of the worker pool: bytes sent and received (models
//! apart), batches and points evaluated remotely, re-dispatches, hedges and in-process
//! fallbacks. Kept per pool and per job; relaxed atomics, read as a snapshot.

use std::sync::atomic::{AtomicU64, Ordering};

/// Traffic and fault counters (all jobs of the pool together, or one job's).
#[derive(Debug, Default)]
pub struct Counters {
    /// Request payload bytes sent (batches, jobs, models).
    pub bytes_sent: AtomicU64,
    /// Of which model blobs.
    pub model_bytes_sent: AtomicU64,
    /// Reply payload bytes received.
    pub bytes_received: AtomicU64,
    /// Batches answered with values by a worker.
    pub batches: AtomicU64,
    /// Points evaluated remotely.
    pub points: AtomicU64,
    /// Batch attempts that failed and were sent again.
    pub redispatched: AtomicU64,
    /// Copies of slow batches sent to another worker (hedges).
    pub hedged: AtomicU64,
    /// CPU nanoseconds the workers reported with the batches taken (their busy time).
    pub worker_busy_nanos: AtomicU64,
    /// Batches (or whole requests) evaluated in process.
    pub local_batches: AtomicU64,
    /// Requests (cross blocks, policy queries): each is one sequential round the caller
    /// waits for, so each pays at least one network round trip.
    pub rounds: AtomicU64,
    /// Wall nanoseconds spent inside those requests.
    pub round_nanos: AtomicU64,
    /// Cross jobs answered by a worker (`--cross-on workers`).
    pub cross_jobs: AtomicU64,
    /// Of `worker_busy_nanos`, the CPU reported with cross replies: work that ran on one
    /// worker, serially, whatever the number of workers.
    pub cross_busy_nanos: AtomicU64,
    /// Puts sent right ahead of the cross job that needs them, without waiting for their
    /// `Ack` (proto's "Puts come first").
    pub pipelined_puts: AtomicU64,
    /// `Missing` replies: a request that found its job or a model gone (evicted, or a put
    /// that failed), provisioned again.
    pub missing: AtomicU64,
}

/// A plain copy of [`Counters`], for reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct CounterSnapshot {
    pub bytes_sent: u64,
    pub model_bytes_sent: u64,
    pub bytes_received: u64,
    pub batches: u64,
    pub points: u64,
    pub redispatched: u64,
    #[serde(default)]
    pub hedged: u64,
    #[serde(default)]
    pub worker_busy_nanos: u64,
    pub local_batches: u64,
    #[serde(default)]
    pub rounds: u64,
    #[serde(default)]
    pub round_nanos: u64,
    #[serde(default)]
    pub cross_jobs: u64,
    #[serde(default)]
    pub cross_busy_nanos: u64,
    #[serde(default)]
    pub pipelined_puts: u64,
    #[serde(default)]
    pub missing: u64,
}

impl Counters {
    /// The current values.
    pub fn snapshot(&self) -> CounterSnapshot {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        CounterSnapshot {
            bytes_sent: l(&self.bytes_sent),
            model_bytes_sent: l(&self.model_bytes_sent),
            bytes_received: l(&self.bytes_received),
            batches: l(&self.batches),
            points: l(&self.points),
            redispatched: l(&self.redispatched),
            hedged: l(&self.hedged),
            worker_busy_nanos: l(&self.worker_busy_nanos),
            local_batches: l(&self.local_batches),
            rounds: l(&self.rounds),
            round_nanos: l(&self.round_nanos),
            cross_jobs: l(&self.cross_jobs),
            cross_busy_nanos: l(&self.cross_busy_nanos),
            pipelined_puts: l(&self.pipelined_puts),
            missing: l(&self.missing),
        }
    }
}

/// Adds `v` to the same counter (`field`) of the pool's and of the job's counters.
pub(crate) fn add_both(pool: &Counters, job: &Counters, field: impl Fn(&Counters) -> &AtomicU64, v: u64) {
    field(pool).fetch_add(v, Ordering::Relaxed);
    field(job).fetch_add(v, Ordering::Relaxed);
}
