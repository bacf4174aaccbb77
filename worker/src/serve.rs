//! The `ttpi-worker` serve loop: a zenoh queryable on `ttpi/work/<id>` answering request
//! frames with [`Service::handle`], a liveliness token `ttpi/workers/<id>` declared once
//! the queryable is up (alive means ready), and a load report ([`proto::WorkerHello`]) put
//! on `ttpi/load/<id>` every 250 ms ([`LOAD_REPORT_INTERVAL`]).
//!
//! Requests run on tokio's blocking pool, at most `2 * capacity` at once (beyond that a
//! request is answered `Overloaded` at once); kernels run on the rayon pool of
//! `--threads` threads. The coordinator keeps `capacity` batches in flight per worker, so
//! the bound is only hit by a misbehaving client.

use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use proto::{keys, ErrorCode, ErrorReply, Message};
use tokio::sync::Semaphore;

use crate::net::NetArgs;
use crate::service::Service;

/// Command-line arguments of `ttpi-worker` (and `ttpi worker`).
#[derive(clap::Args, Clone, Debug)]
pub struct WorkerArgs {
    #[command(flatten)]
    pub net: NetArgs,
    /// Zenoh configuration file (JSON5); the endpoint flags override it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Kernel threads (0 = all cores).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Worker id, the last chunk of its keys (default: `<hostname>-<pid>`).
    #[arg(long)]
    pub id: Option<String>,
    /// Batches accepted at once (announced to the coordinator in the hello).
    #[arg(long, default_value_t = 4)]
    pub capacity: u32,
    /// Testing aid: wait this many milliseconds before answering each batch (a slow
    /// worker, to exercise timeouts and faults in flight).
    #[arg(long, default_value_t = 0, hide = true)]
    pub debug_delay_ms: u64,
}

/// How often a worker puts its load report (`ttpi/load/<worker>`): a coordinator reads a
/// worker whose reports stopped for a few intervals as unreachable (a cross job on it is
/// hedged), so this bounds how long a partition holds one up.
pub const LOAD_REPORT_INTERVAL: Duration = Duration::from_millis(250);

/// The default worker id: host name and process id, with characters that cannot stand in
/// a key replaced by `_`.
pub fn default_id() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "worker".into());
    let host: String = host
        .trim()
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '.' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .take(100)
        .collect();
    let host = if host.is_empty() { "worker".into() } else { host };
    format!("{host}-{}", std::process::id())
}

/// `ttpi-worker`'s command line (the arguments of the process) with `extra` systems added
/// to the built-in ones ([`crate::systems::register`]): the entry point of a worker
/// binary of your own that knows your systems. Logs to stderr (`RUST_LOG`, default
/// `info,zenoh=warn`); errors are one line and a non-zero exit code.
pub fn main_with(extra: Vec<crate::systems::SystemInfo>) -> std::process::ExitCode {
    use clap::Parser;
    #[derive(clap::Parser)]
    #[command(
        name = "ttpi-worker",
        version,
        about = "Evaluates ttpi kernels for a coordinator over zenoh"
    )]
    struct Cli {
        #[command(flatten)]
        args: WorkerArgs,
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "info,zenoh=warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = crate::systems::register(extra) {
        eprintln!("error: {e}");
        return std::process::ExitCode::from(2);
    }
    let cli = Cli::parse();
    match run_worker(&cli.args) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Runs a worker until SIGINT / SIGTERM: builds the rayon pool and a tokio runtime,
/// opens the session and serves. Errors (bad id, bad config, no session) are one line.
pub fn run_worker(args: &WorkerArgs) -> Result<(), String> {
    let id = args.id.clone().unwrap_or_else(default_id);
    keys::validate_id(&id).map_err(|e| format!("--id: {e}"))?;
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(args.threads)
        .build_global();
    let threads = rayon::current_num_threads() as u32;
    let capacity = args.capacity.max(1);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| format!("tokio runtime: {e}"))?;
    let cfg = args
        .net
        .config(args.config.as_deref(), &[], &["tcp/127.0.0.1:7447"])?;
    rt.block_on(async move {
        // A client cannot open its session before its router is up: keep trying (a
        // worker started before the coordinator or router simply waits for it).
        let session = loop {
            match crate::net::open(cfg.clone(), Duration::from_secs(30)).await {
                Ok(s) => break s,
                Err(e) => {
                    tracing::warn!("{e}; retrying in 1 s (is the router up, and does this worker have the right credentials?)");
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_secs(1)) => {}
                        _ = shutdown_signal() => return Ok(()),
                    }
                }
            }
        };
        // External systems' jobs call their dynamics process through this session.
        crate::external::provide_session(session.clone());
        let svc = Arc::new(Service::new(&id, threads, capacity));
        let res = tokio::select! {
            r = serve(&session, svc, capacity, Duration::from_millis(args.debug_delay_ms)) => r,
            _ = shutdown_signal() => {
                tracing::info!(worker = %id, "shutting down");
                Ok(())
            }
        };
        let _ = tokio::time::timeout(Duration::from_secs(3), session.close()).await;
        res
    })
}

async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = term.recv() => {}
                _ = tokio::signal::ctrl_c() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

/// Serves `svc` on `session` until the session fails: declares the queryable, then the
/// liveliness token, then answers queries and puts a load report every second. `delay`
/// (testing only; normally zero) is waited before each reply.
pub async fn serve(
    session: &zenoh::Session,
    svc: Arc<Service>,
    capacity: u32,
    delay: Duration,
) -> Result<(), String> {
    let id = svc.hello().worker_id;
    let work = keys::work(&id).map_err(|e| e.to_string())?;
    let queryable = session
        .declare_queryable(&work)
        .await
        .map_err(|e| format!("declaring {work}: {e}"))?;
    let token_key = keys::worker_token(&id).map_err(|e| e.to_string())?;
    let _token = session
        .liveliness()
        .declare_token(&token_key)
        .await
        .map_err(|e| format!("declaring {token_key}: {e}"))?;
    // Log each coordinator's arrival and loss (partitions show up here first).
    let _coordinators = session
        .liveliness()
        .declare_subscriber(keys::COORDINATORS_ALL)
        .history(true)
        .callback(|sample| {
            let who = sample.key_expr().as_str().rsplit('/').next().unwrap_or("?").to_string();
            match sample.kind() {
                zenoh::sample::SampleKind::Put => tracing::info!(coordinator = %who, "coordinator connected"),
                zenoh::sample::SampleKind::Delete => {
                    tracing::warn!(coordinator = %who, "coordinator lost (liveliness): waiting for it or another")
                }
            }
        })
        .await
        .map_err(|e| format!("coordinator liveliness: {e}"))?;
    tracing::info!(worker = %id, threads = svc.hello().threads, capacity, key = %work, "worker ready");
    let load_key = keys::load(&id).map_err(|e| e.to_string())?;
    let reporter = {
        let (session, svc) = (session.clone(), svc.clone());
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(LOAD_REPORT_INTERVAL);
            loop {
                tick.tick().await;
                if let Ok(b) = proto::encode(&Message::Hello(svc.hello())) {
                    let _ = session.put(&load_key, b).await;
                }
            }
        })
    };
    let permits = Arc::new(Semaphore::new(2 * capacity as usize));
    let res = loop {
        let query = match queryable.recv_async().await {
            Ok(q) => q,
            Err(e) => break Err(format!("queryable closed: {e}")),
        };
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            let e = ErrorReply::new(
                proto::Digest::NONE,
                0,
                ErrorCode::Overloaded,
                "worker overloaded, try later",
            );
            let b = proto::encode(&Message::Error(e)).unwrap_or_default();
            let _ = query.reply(query.key_expr().clone(), b).await;
            continue;
        };
        let svc = svc.clone();
        let payload = query
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let put = proto::codec::is_put(&payload);
        let svc2 = svc.clone();
        let handling = tokio::task::spawn_blocking(move || svc2.handle(&payload));
        if put {
            // Stored before the next query is taken: a coordinator may send the requests
            // that need it right behind it (proto's crate docs, "Puts come first").
            let handled = handling.await;
            tokio::spawn(answer(query, handled, permit, delay, svc));
        } else {
            tokio::spawn(async move { answer(query, handling.await, permit, delay, svc).await });
        }
    };
    reporter.abort();
    res
}

/// Replies to `query` with what handling it gave (after the test `delay`), logging it.
async fn answer(
    query: zenoh::query::Query,
    handled: Result<crate::service::Handled, tokio::task::JoinError>,
    permit: tokio::sync::OwnedSemaphorePermit,
    delay: Duration,
    svc: Arc<Service>,
) {
    if !delay.is_zero() {
        tokio::time::sleep(delay).await;
    }
    drop(permit);
    let reply = match handled {
        Ok(h) => {
            if h.error {
                tracing::warn!("request refused: {}", h.summary);
            } else if h.notable {
                tracing::info!("{}", h.summary);
            } else {
                tracing::debug!("{}", h.summary);
            }
            h.reply
        }
        Err(e) => {
            let e = ErrorReply::new(
                proto::Digest::NONE,
                0,
                ErrorCode::Internal,
                &format!("request task failed: {e}"),
            );
            proto::encode(&Message::Error(e)).unwrap_or_default()
        }
    };
    if let Err(e) = query.reply(query.key_expr().clone(), reply).await {
        tracing::warn!("reply failed: {e}");
    }
    let s = &svc.stats;
    tracing::trace!(
        batches = s.batches.load(Ordering::Relaxed),
        points = s.points.load(Ordering::Relaxed),
        "served"
    );
}
