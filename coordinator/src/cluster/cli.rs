//! The cluster subcommands of `ttpi`: `sweep`, `serve`, `query`, `policy-bench` and
//! `worker`, and the `--workers zenoh` wiring of `train`.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::ttpi::acting_policy;
use worker::net::NetArgs;
use worker::serve::{run_worker, WorkerArgs};
use worker::systems::build_system;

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
        Some(pool) => Ok(Some(RemoteEvaluator::new(pool, &run.system, &run.params)?)),
        None => Ok(None),
    }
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
            local_batches = now.local_batches - self.last.local_batches,
            "dispatch"
        );
        self.last = now;
    }

    /// One line: totals and bytes per iteration.
    pub fn summary(&self, c: &Counters, iterations: usize) -> String {
        let s = c.snapshot();
        let per = s.bytes_sent / iterations.max(1) as u64;
        format!(
            "dispatch: {} batches, {} points remote; sent {} bytes ({} of models), received {} bytes; \
             {per} bytes sent per iteration; {} re-dispatched, {} evaluated in process",
            s.batches,
            s.points,
            s.bytes_sent,
            s.model_bytes_sent,
            s.bytes_received,
            s.redispatched,
            s.local_batches
        )
    }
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
    pub cluster: ClusterArgs,
}

impl SweepCmd {
    /// Runs the sweep, prints the summary and writes `summary.json`.
    pub fn run(&self) -> Result<(), String> {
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
                Some(p) => Ok(Some(Box::new(RemoteEvaluator::new(
                    p.clone(),
                    &run.system,
                    &run.params,
                )?))),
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

fn runtime() -> Result<tokio::runtime::Runtime, String> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))
}

fn load_policy(path: &Path) -> Result<(PolicyFile, PolicyServer), String> {
    let f = PolicyFile::load(path)?;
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
        let (_, server) = load_policy(&self.policy)?;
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
    /// The request: JSON such as `{"state":[0.1,0.2,0,0]}` or `{"states":[[..],..]}`.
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
        let rt = runtime()?;
        let timeout = Duration::from_secs_f64(self.timeout.max(0.1));
        let reply = rt.block_on(async {
            let session = worker::net::open(cfg, Duration::from_secs(30)).await?;
            // The route to the server may take a moment after connecting: retry briefly.
            let t0 = Instant::now();
            loop {
                let r = query(&session, &self.key, self.request.clone().into_bytes(), timeout).await;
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

/// `ttpi policy-bench`.
#[derive(clap::Args, Debug)]
pub struct PolicyBenchCmd {
    /// Policy file.
    pub policy: PathBuf,
    /// Queries (and in-process single-state calls) measured.
    #[arg(long, default_value_t = 2000)]
    pub queries: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

impl PolicyBenchCmd {
    /// Measures and prints: in-process latency per state (one state per call, and a
    /// batch of 1024), and JSON query latency over a zenoh loopback link.
    pub fn run(&self) -> Result<(), String> {
        let (f, server) = load_policy(&self.policy)?;
        init_threads(1);
        let sys = build_system(&f.system, &f.params).map_err(|e| e.to_string())?;
        let mut rng = tt::rng::Rng::new(7);
        let n = self.queries.max(10);
        let states: Vec<Vec<f64>> = (0..n).map(|_| sys.initial_state(&mut rng)).collect();
        let da = server.policy.action_dim();
        let mut a = vec![0.0; da];
        let mut single = Vec::with_capacity(n);
        for s in &states {
            let t = Instant::now();
            server
                .policy
                .act(server.sys.as_ref(), s, &mut a)
                .map_err(|e| e.to_string())?;
            single.push(t.elapsed().as_secs_f64() * 1e6);
        }
        single.sort_by(f64::total_cmp);
        let flat: Vec<f64> = states.iter().take(1024).flatten().copied().collect();
        let m = flat.len() / sys.state_dim();
        let mut out = vec![0.0; m * da];
        let t = Instant::now();
        server
            .policy
            .act(server.sys.as_ref(), &flat, &mut out)
            .map_err(|e| e.to_string())?;
        let batched = t.elapsed().as_secs_f64() * 1e6 / m as f64;
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| format!("free port: {e}"))?
            .port();
        let endpoint = format!("tcp/127.0.0.1:{port}");
        let key = "ttpi/policy/bench".to_string();
        let rt = runtime()?;
        let server = Arc::new(server);
        let lat = rt.block_on(async {
            let srv_cfg = NetArgs {
                listen: vec![endpoint.clone()],
                ..NetArgs::default()
            }
            .config(None, &[], &[])?;
            let cli_cfg = NetArgs {
                connect: vec![endpoint.clone()],
                ..NetArgs::default()
            }
            .config(None, &[], &[])?;
            let srv = worker::net::open(srv_cfg, Duration::from_secs(30)).await?;
            let (tx, rx) = tokio::sync::oneshot::channel();
            let (srv2, key2, server2) = (srv.clone(), key.clone(), server.clone());
            tokio::spawn(async move {
                let _ = serve(&srv2, &key2, server2, move || {
                    let _ = tx.send(());
                })
                .await;
            });
            let _ = rx.await;
            let cli = worker::net::open(cli_cfg, Duration::from_secs(30)).await?;
            let timeout = Duration::from_secs(5);
            // Warm up (route discovery) until the first answer.
            let t0 = Instant::now();
            let req = |s: &[f64]| proto::encode_policy_json_query(s).map_err(|e| e.to_string());
            while query(&cli, &key, req(&states[0])?, timeout).await.is_err() {
                if t0.elapsed() > Duration::from_secs(10) {
                    return Err("the loopback server never answered".to_string());
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            let mut lat = Vec::with_capacity(n);
            for s in &states {
                let body = req(s)?;
                let t = Instant::now();
                let r = query(&cli, &key, body, timeout).await?;
                lat.push(t.elapsed().as_secs_f64() * 1e6);
                proto::decode_policy_json_reply(&r, &proto::Limits::default()).map_err(|e| e.to_string())?;
            }
            Ok::<_, String>(lat)
        })?;
        let mut lat = lat;
        lat.sort_by(f64::total_cmp);
        let v = serde_json::json!({
            "system": f.system, "params": f.params, "states": n,
            "in_process_single_us": {"p50": percentile(&single, 0.5), "p99": percentile(&single, 0.99)},
            "in_process_batched_us_per_state": batched,
            "loopback_json_query_us": {"p50": percentile(&lat, 0.5), "p99": percentile(&lat, 0.99)},
        });
        if self.json {
            println!("{v}");
        } else {
            println!("policy {} {:?}, {n} states", f.system, f.params);
            println!(
                "in process, one state per call: p50 {:.1} us, p99 {:.1} us",
                percentile(&single, 0.5),
                percentile(&single, 0.99)
            );
            println!("in process, batch of {m}: {batched:.1} us per state");
            println!(
                "zenoh loopback JSON query: p50 {:.1} us, p99 {:.1} us",
                percentile(&lat, 0.5),
                percentile(&lat, 0.99)
            );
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
