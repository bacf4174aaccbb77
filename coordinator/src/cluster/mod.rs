//! Distributed evaluation over zenoh (feature `cluster`, on by default): the [`Pool`] of
//! `ttpi-worker`s shared by the jobs of one coordinator, the [`RemoteEvaluator`] of one
//! job, and the command-line options that choose them ([`ClusterArgs`]).
//!
//! Topologies (see deploy/README.md): peer mode on one machine or LAN, the coordinator
//! listening and the workers connecting to it (the default: `tcp/127.0.0.1:7447`);
//! client mode through a zenoh router (`--mode client --connect tcp/ROUTER:7447` for
//! every process); or the coordinator as the router (`--mode router --listen ..`).

pub mod cli;
pub mod counters;
pub mod policy_bench;
pub mod pool;
pub mod remote;
pub mod schedule;
pub mod serve;
pub mod wire;

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

pub use pool::{CounterSnapshot, Counters, Pool, PoolOptions};
pub use remote::RemoteEvaluator;
use worker::net::NetArgs;

/// Where the kernels of `ttpi train` / `ttpi sweep` run, and how remote workers are used.
#[derive(clap::Args, Clone, Debug)]
pub struct ClusterArgs {
    /// `in-process` (this machine's threads) or `zenoh` (remote `ttpi-worker`s).
    #[arg(long, default_value = "in-process", value_name = "KIND")]
    pub workers: String,
    #[command(flatten)]
    pub net: NetArgs,
    /// Zenoh configuration file (JSON5); the endpoint flags override it.
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Wait for this many workers before training, and for one whenever none is alive;
    /// 0: evaluate in process while no worker is alive.
    #[arg(long, default_value_t = 0)]
    pub min_workers: usize,
    /// Points per batch sent to a worker (smaller requests are split in at least two
    /// batches per worker, of 64 points or more; a request larger than this times every
    /// worker's slots goes out in one batch per slot, of up to 65,536 points).
    #[arg(long, default_value_t = 4096)]
    pub batch_size: usize,
    /// Batches in flight per worker at most.
    #[arg(long, default_value_t = 4)]
    pub max_in_flight: usize,
    /// Seconds before an unanswered batch is re-dispatched.
    #[arg(long, default_value_t = 60.0)]
    pub batch_timeout: f64,
    /// Where the crosses of training run: `coordinator` (here, their evaluations sent to
    /// the workers in batches: one request round per rook pass and per policy query) or
    /// `workers` (each advantage cross and each value update's cross whole on one worker,
    /// as a cross job: one round each, the bookkeeping off this process, the job's
    /// evaluations on that worker's threads only). The policy is the same bit for bit.
    #[arg(long, default_value = "coordinator", value_name = "WHERE")]
    pub cross_on: String,
}

impl ClusterArgs {
    /// True when the kernels run on remote workers; errors on an unknown kind.
    pub fn remote(&self) -> Result<bool, String> {
        let remote = match self.workers.as_str() {
            "in-process" | "local" => false,
            "zenoh" => true,
            w => return Err(format!("--workers {w:?}: expected in-process or zenoh")),
        };
        if !remote && self.cross_on != "coordinator" {
            return Err(format!("--cross-on {} needs --workers zenoh", self.cross_on));
        }
        Ok(remote)
    }

    /// The coordinator's session configuration: `--zenoh-config` and the endpoint flags,
    /// by default listening on `tcp/127.0.0.1:7447` (where workers and external dynamics
    /// processes connect by default).
    pub fn session_config(&self) -> Result<zenoh::Config, String> {
        self.net
            .config(self.zenoh_config.as_deref(), &["tcp/127.0.0.1:7447"], &[])
    }

    /// Opens the pool when `--workers zenoh` (None otherwise) and waits for
    /// `--min-workers`. Default endpoint: listen on `tcp/127.0.0.1:7447`.
    pub fn open_pool(&self) -> Result<Option<Arc<Pool>>, String> {
        if !self.remote()? {
            return Ok(None);
        }
        let cross_jobs = match self.cross_on.as_str() {
            "coordinator" => false,
            "workers" => true,
            w => return Err(format!("--cross-on {w:?}: expected coordinator or workers")),
        };
        if !(self.batch_timeout > 0.0 && self.batch_timeout.is_finite()) {
            return Err(format!("--batch-timeout {} must be positive", self.batch_timeout));
        }
        let pool = Pool::open(
            self.session_config()?,
            PoolOptions {
                batch_size: self.batch_size,
                max_in_flight: self.max_in_flight,
                batch_timeout: Duration::from_secs_f64(self.batch_timeout),
                min_workers: self.min_workers,
                cross_jobs,
            },
        )?;
        if self.min_workers > 0 {
            tracing::info!(wanted = self.min_workers, "waiting for workers");
            pool.wait_for_workers(self.min_workers, None);
        } else {
            // Give already running workers a moment to be discovered.
            pool.wait_for_workers(1, Some(Duration::from_millis(500)));
        }
        tracing::info!(alive = ?pool.alive(), "worker pool ready");
        Ok(Some(pool))
    }
}
