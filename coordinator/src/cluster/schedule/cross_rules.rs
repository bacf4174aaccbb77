//! The scheduling rules of cross jobs (`--cross-on workers`): one-part requests that run
//! for seconds to minutes without an answer, so they are placed and hedged by other rules
//! than batches. A cross job goes to a worker that holds its job and models if one is free
//! (a worker that built a model need not be sent it), is sent right behind the puts it
//! needs (one round trip: proto's "Puts come first"; so its models go to the one worker
//! that runs it), never to a worker whose load reports stopped while another is alive,
//! and is hedged once its worker has been silent for [`CROSS_SILENCE`].

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use super::super::pool::{JobWire, ModelWire, Part, Pool};
use super::{Flight, MAX_COPIES};

/// A cross job is hedged once its worker's load reports (every
/// [`worker::serve::LOAD_REPORT_INTERVAL`], 250 ms) have stopped this long.
pub const CROSS_SILENCE: Duration = Duration::from_millis(800);

impl Pool {
    /// Adds to `skip` the workers a cross job must not go to now: silent ones (while
    /// another is alive), and those that lack what a free holder has. O(workers).
    pub(super) fn cross_job_skip(&self, skip: &mut HashSet<String>, job: &JobWire, models: &[&ModelWire]) {
        // Not to a worker that stopped reporting (its job would wait for the hedge),
        // while another is alive.
        let alive = self.alive();
        let quiet: Vec<String> = alive.iter().filter(|a| self.quiet(a)).cloned().collect();
        if quiet.len() < alive.len() {
            skip.extend(quiet);
        }
        // To a worker that holds the job and every model, if one is free: one that made a
        // model need not be sent it.
        let holders: Vec<&String> = alive
            .iter()
            .filter(|a| !skip.contains(*a) && matches!(self.lacks(a, job, models), Ok(None)))
            .collect();
        if !holders.is_empty() {
            let others: Vec<String> = alive.iter().filter(|a| !holders.contains(a)).cloned().collect();
            skip.extend(others);
        }
    }

    /// True when `worker`'s load reports and answers stopped more than [`CROSS_SILENCE`]
    /// ago (false for one never heard from: it has just joined). O(1).
    pub(super) fn quiet(&self, worker: &str) -> bool {
        let w = self.workers.lock().expect("pool lock");
        w.get(worker)
            .and_then(|s| s.last_report.max(s.last_answer))
            .is_some_and(|t| t.elapsed() > CROSS_SILENCE)
    }

    /// The cross job to hedge now, with the workers running it: one in flight longer
    /// than [`CROSS_SILENCE`] on a worker whose load reports stopped that
    /// long ago, with fewer than [`MAX_COPIES`] copies. A cross job runs for seconds to
    /// minutes without an answer, so silence is read from the reports instead. O(flying).
    pub(super) fn unreachable(&self, flying: &HashMap<u64, Flight>) -> Option<(Part, Vec<String>)> {
        let w = self.workers.lock().expect("pool lock");
        let quiet = |f: &Flight| {
            let last = w.get(&f.worker).and_then(|s| s.last_report.max(s.last_answer));
            f.sent.elapsed() > CROSS_SILENCE && last.is_none_or(|t| t.elapsed() > CROSS_SILENCE)
        };
        let copies = |start: usize| flying.values().filter(|f| f.part.start == start).count();
        let f = flying
            .values()
            .filter(|f| quiet(f) && copies(f.part.start) < MAX_COPIES)
            .min_by_key(|f| f.sent)?;
        let on = flying
            .values()
            .filter(|g| g.part.start == f.part.start)
            .map(|g| g.worker.clone())
            .collect();
        Some((f.part, on))
    }
}
