//! The cluster subcommands of `ttpi`: `sweep`, `serve`, `query` and `worker`, and the
//! `--workers zenoh` wiring of `train` (`policy-bench`: [`super::policy_bench`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::ttpi::acting_policy;
use worker::net::NetArgs;
use worker::serve::{run_worker, WorkerArgs};
use worker::systems::build_system;

pub use super::policy_bench::PolicyBenchCmd;
use super::serve::{query, serve, PolicyServer};
use super::{ClusterArgs, CounterSnapshot, Counters, RemoteEvaluator};
use crate::config::TtpiConfig;
use crate::dispatch::Evaluator;
use crate::policy_file::PolicyFile;
use crate::run::{init_threads, parse_sets, Run};
use crate::sweep::{grid_points, run_sweep, table};

/// The remote evaluator of a prepared run when `--workers zenoh` (None: in process).
pub fn remote_evaluator(cluster: &ClusterArgs, run: &Run) -> Result<Option<RemoteEvaluator>, String> {
    match cluster.open_pool()? {
        Some(pool) => evaluator_on(pool, run).map(Some),
        None => Ok(None),
    }
}

/// The evaluator of `run` on `pool`: its system and parameters, on its training model
/// (`action_hold`, the `backup = max` table).
pub fn evaluator_on(pool: Arc<super::Pool>, run: &Run) -> Result<RemoteEvaluator, String> {
    let max = run.cfg.max_backup().map_err(|e| e.to_string())?;
    Ok(RemoteEvaluator::new(pool, &run.system, &run.params)?
        .with_training_model(run.cfg.action_hold, max.then_some(run.cfg.backup_actions))
        .with_polish(run.cfg.train_lookahead))
}

/// Per-iteration dispatch figures for the log, and the run's summary line.
#[derive(Default)]
pub struct DispatchLog {
    last: CounterSnapshot,
}

impl DispatchLog {
    /// Logs (info) what iteration `k` sent and received.
    pub fn iteration(&mut self, k: usize, c: &Counters) {
        let now = c.snapshot();
        tracing::info!(
            iteration = k,
            bytes_sent = now.bytes_sent - self.last.bytes_sent,
            model_bytes_sent = now.model_bytes_sent - self.last.model_bytes_sent,
            bytes_received = now.bytes_received - self.last.bytes_received,
            batches = now.batches - self.last.batches,
            redispatched = now.redispatched - self.last.redispatched,
            hedged = now.hedged - self.last.hedged,
            local_batches = now.local_batches - self.last.local_batches,
            "dispatch"
        );
        self.last = now;
    }

    /// One line: totals and bytes per iteration of this session (`iterations`: those it
    /// ran, not a resumed checkpoint's), then a second: this process's CPU seconds
    /// against the workers' (the CPU their processes report in each reply), the coordinator's share of the two and the
    /// speed-up bound it implies (Amdahl: `(C + W) / (C + X)`, X the workers' seconds in
    /// cross jobs, which run on one worker each); a third: the request rounds (each waits
    /// for its slowest batch, so each pays a round trip) and the wall-time model they
    /// give, `T(N, rtt) = C + X + (W - X) / N + rounds * rtt` (C, W: the coordinator's
    /// and the workers' CPU seconds, N workers of one core).
    pub fn summary(&self, c: &Counters, iterations: usize) -> String {
        let s = c.snapshot();
        let per = s.bytes_sent / iterations.max(1) as u64;
        let coord = process_cpu_seconds();
        let work = s.worker_busy_nanos as f64 * 1e-9;
        let cross = s.cross_busy_nanos as f64 * 1e-9;
        let serial = coord + cross;
        let jobs = if s.cross_jobs > 0 {
            format!(
                " ({cross:.1} of them in {} cross jobs, each on one worker)",
                s.cross_jobs
            )
        } else {
            String::new()
        };
        let busy = format!(
            "busy: coordinator {coord:.1} CPU-s, workers {work:.1} CPU-s{jobs}; coordinator share {:.1} %, bound on the speed-up from more workers {:.1}x",
            100.0 * coord / (coord + work).max(1e-9),
            (coord + work) / serial.max(1e-9)
        );
        let line = format!(
            "dispatch: {} batches, {} points remote; sent {} bytes ({} of models), received {} bytes; \
             {per} bytes sent per iteration ({iterations} iterations); {} re-dispatched, {} hedged, {} evaluated in process; \
             {} puts pipelined, {} missing",
            s.batches,
            s.points,
            s.bytes_sent,
            s.model_bytes_sent,
            s.bytes_received,
            s.redispatched,
            s.hedged,
            s.local_batches,
            s.pipelined_puts,
            s.missing
        );
        let rounds = format!(
            "rounds: {} requests ({} per iteration), {:.1} s waited inside them; wall-time model T(N, rtt) = {serial:.1} s + {:.1} s / N + {} rtt",
            s.rounds,
            s.rounds / iterations.max(1) as u64,
            s.round_nanos as f64 * 1e-9,
            work - cross,
            s.rounds
        );
        format!("{line}\n{busy}\n{rounds}")
    }
}

/// User + system CPU seconds of this process so far (0 where unavailable).
pub fn process_cpu_seconds() -> f64 {
    worker::service::process_cpu_nanos() as f64 * 1e-9
}

/// `ttpi sweep`.
#[derive(clap::Args, Debug)]
pub struct SweepCmd {
    /// System name.
    pub system: String,
    /// A swept parameter: key=v1,v2,.. (repeatable: the product of all).
    #[arg(long, value_name = "KEY=V1,V2,..", required = true)]
    pub grid: Vec<String>,
    /// Applied to every job before its grid point (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// TOML file of hyperparameters.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Directory of the policies, reports and `summary.json`.
    #[arg(long, default_value = "sweep")]
    pub out_dir: PathBuf,
    /// Evaluation episodes per job (0 = skip; default: the system's).
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Print the summary as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    #[command(flatten)]
    pub checkpoint: crate::checkpoint::CheckpointArgs,
    #[command(flatten)]
    pub cluster: ClusterArgs,
}

impl SweepCmd {
    /// Runs the sweep, prints the summary and writes `summary.json`.
    pub fn run(&self) -> Result<(), String> {
        // Before any thread starts: Ctrl-C writes each job's last completed iteration.
        crate::checkpoint::flush_on_signal();
        self.checkpoint.every()?;
        let set = parse_sets(&self.set)?;
        let points = grid_points(&self.grid)?;
        let config = match &self.config {
            Some(p) => Some(std::fs::read_to_string(p).map_err(|e| format!("reading {}: {e}", p.display()))?),
            None => None,
        };
        let mut cfg = TtpiConfig::default();
        cfg.apply(&set)?;
        init_threads(cfg.threads);
        let pool = self.cluster.open_pool()?;
        let make = |run: &Run| -> Result<Option<Box<dyn Evaluator>>, String> {
            match &pool {
                Some(p) => Ok(Some(Box::new(evaluator_on(p.clone(), run)?))),
                None => Ok(None),
            }
        };
        let t0 = Instant::now();
        let rows = run_sweep(
            &self.system,
            &points,
            &set,
            config.as_deref(),
            &self.out_dir,
            self.eval_episodes,
            self.checkpoint.checkpoint_every,
            &make,
        )?;
        let summary = serde_json::json!({
            "system": self.system,
            "seconds": t0.elapsed().as_secs_f64(),
            "jobs": rows,
            "dispatch": pool.as_ref().map(|p| p.counters.snapshot()),
        });
        let path = self.out_dir.join("summary.json");
        let text = serde_json::to_vec_pretty(&summary).map_err(|e| e.to_string())?;
        std::fs::write(&path, text).map_err(|e| format!("writing {}: {e}", path.display()))?;
        if self.json {
            println!("{summary}");
        } else {
            print!("{}", table(&rows));
            println!("summary: {}", path.display());
        }
        match rows.iter().filter(|r| r.error.is_some()).count() {
            0 => Ok(()),
            n => Err(format!("{n} of {} sweep jobs failed", rows.len())),
        }
    }
}

pub(super) fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

pub(super) fn load_policy(path: &Path, set: &[String]) -> Result<(PolicyFile, PolicyServer), String> {
    let mut f = PolicyFile::load(path)?;
    let sets = crate::run::parse_sets(set)?;
    if let Some(k) = sets
        .keys()
        .find(|k| !crate::app::ACTING_KEYS.contains(&k.as_str()))
    {
        return Err(format!(
            "--set takes the acting keys {} only; '{k}' is not one",
            crate::app::ACTING_KEYS.join(", ")
        ));
    }
    f.config.apply(&sets)?;
    if f.system == "external" {
        worker::external::use_default_session()?;
    }
    let sys = build_system(&f.system, &f.params).map_err(|e| e.to_string())?;
    let p = acting_policy(&f.state, sys.as_ref(), &f.config)?;
    Ok((f, PolicyServer::new(p, sys)))
}

/// The default key of a policy file: `ttpi/policy/<file stem>` (unsafe characters as `_`).
pub fn default_policy_key(path: &Path) -> String {
    let stem = path
        .file_name()
        .and_then(|s| s.to_str())
        .map(|s| s.split('.').next().unwrap_or(s).to_string())
        .unwrap_or_default();
    let id: String = stem
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect();
    format!("ttpi/policy/{}", if id.is_empty() { "policy".into() } else { id })
}

/// `ttpi serve`.
#[derive(clap::Args, Debug)]
pub struct ServeCmd {
    /// Policy file to serve.
    pub policy: PathBuf,
    /// Key to serve on (default: `ttpi/policy/<file stem>`).
    #[arg(long)]
    pub key: Option<String>,
    #[command(flatten)]
    pub net: NetArgs,
    /// Zenoh configuration file (JSON5).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Policy threads (0 = all cores).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Largest query payload in bytes (JSON or binary); larger ones are refused unread.
    #[arg(long, default_value_t = super::serve::MAX_QUERY_BYTES)]
    pub max_query_bytes: usize,
    /// Most states in one query.
    #[arg(long, default_value_t = super::serve::MAX_STATES)]
    pub max_states: usize,
    /// Large queries (over 64 states or 4 KiB) answered at once; more are refused as busy.
    #[arg(long, default_value_t = super::serve::MAX_LARGE)]
    pub max_large: usize,
    /// Acting key over the policy file's (beam, ttgo_refine, box_guard, lookahead,
    /// lookahead_table, lookahead_hold, advantage_round, ttgo_refine_window), key=value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

impl ServeCmd {
    /// Serves until killed. Prints `serving <key>` on stdout once ready.
    pub fn run(&self) -> Result<(), String> {
        if self.max_query_bytes == 0 || self.max_states == 0 || self.max_large == 0 {
            return Err("--max-query-bytes, --max-states and --max-large must be at least 1".into());
        }
        let limits = super::serve::ServeLimits {
            max_query_bytes: self.max_query_bytes,
            max_states: self.max_states,
            max_large: self.max_large,
        };
        let (_, server) = load_policy(&self.policy, &self.set)?;
        let server = server.with_limits(limits);
        init_threads(self.threads);
        let key = self
            .key
            .clone()
            .unwrap_or_else(|| default_policy_key(&self.policy));
        let cfg = self
            .net
            .config(self.zenoh_config.as_deref(), &["tcp/127.0.0.1:7450"], &[])?;
        let rt = runtime()?;
        rt.block_on(async {
            let session = worker::net::open(cfg, Duration::from_secs(30)).await?;
            serve(&session, &key, Arc::new(server), || {
                use std::io::Write;
                println!("serving {key}");
                let _ = std::io::stdout().flush();
            })
            .await
        })
    }
}

/// `ttpi query`.
#[derive(clap::Args, Debug)]
pub struct QueryCmd {
    /// The request: JSON such as `{"state":[0.1,0.2,0,0]}` or `{"states":[[..],..]}`;
    /// `-` reads it from standard input (large queries).
    pub request: String,
    /// Key of the served policy.
    #[arg(long, default_value = "ttpi/policy/policy")]
    pub key: String,
    #[command(flatten)]
    pub net: NetArgs,
    /// Zenoh configuration file (JSON5).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
    /// Seconds to wait for the reply (and for the server to be found).
    #[arg(long, default_value_t = 10.0)]
    pub timeout: f64,
}

impl QueryCmd {
    /// Prints the reply (JSON) on stdout; an `{"error":..}` reply is an error.
    pub fn run(&self) -> Result<(), String> {
        let cfg = self
            .net
            .config(self.zenoh_config.as_deref(), &[], &["tcp/127.0.0.1:7450"])?;
        let request = if self.request == "-" {
            let mut b = Vec::new();
            std::io::Read::read_to_end(&mut std::io::stdin(), &mut b)
                .map_err(|e| format!("reading the request from stdin: {e}"))?;
            b
        } else {
            self.request.clone().into_bytes()
        };
        let rt = runtime()?;
        let timeout = Duration::from_secs_f64(self.timeout.max(0.1));
        let reply = rt.block_on(async {
            let session = worker::net::open(cfg, Duration::from_secs(30)).await?;
            // The route to the server may take a moment after connecting: retry briefly.
            let t0 = Instant::now();
            loop {
                let r = query(&session, &self.key, request.clone(), timeout).await;
                match r {
                    Err(_) if t0.elapsed() < timeout => tokio::time::sleep(Duration::from_millis(100)).await,
                    r => break r,
                }
            }
        })?;
        let text = String::from_utf8_lossy(&reply).into_owned();
        println!("{text}");
        if text.starts_with("{\"error\"") {
            return Err(format!("the server answered {text}"));
        }
        Ok(())
    }
}

/// `ttpi worker`: the `ttpi-worker` binary inside `ttpi`.
#[derive(clap::Args, Debug)]
pub struct WorkerCmd {
    #[command(flatten)]
    pub args: WorkerArgs,
}

impl WorkerCmd {
    /// Serves until SIGINT / SIGTERM.
    pub fn run(&self) -> Result<(), String> {
        run_worker(&self.args)
    }
}
