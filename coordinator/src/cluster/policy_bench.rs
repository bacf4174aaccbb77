//! `ttpi policy-bench`: the latency of a served policy, measured in one process.
//!
//! Phases, all against [`serve`] on a zenoh loopback link (server and clients are
//! separate sessions of this process):
//! 1. in process: one state per `act` call, and a batch of 1024 states;
//! 2. one-state JSON queries, one at a time;
//! 3. the same while `--load-clients` other sessions send `{"states": ..}` queries of
//!    `--load-states` states back to back (the server answers those on its blocking
//!    pool, so the one-state queries should barely notice);
//! 4. one-state queries sent just after one query of `--behind-bytes` bytes (over the
//!    server's default byte cap, so refused unread; `ttpi serve` measures the same from
//!    outside).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use worker::net::NetArgs;
use worker::systems::build_system;

use super::cli::{load_policy, runtime};
use super::serve::{query, serve};
use crate::run::init_threads;

/// `ttpi policy-bench`.
#[derive(clap::Args, Debug)]
pub struct PolicyBenchCmd {
    /// Policy file.
    pub policy: PathBuf,
    /// Queries (and in-process single-state calls) measured in each phase.
    #[arg(long, default_value_t = 2000)]
    pub queries: usize,
    /// States in each large query of the load phase (0: no load phase).
    #[arg(long, default_value_t = 4096)]
    pub load_states: usize,
    /// Sessions sending large queries back to back during the load phase.
    #[arg(long, default_value_t = 2)]
    pub load_clients: usize,
    /// Bytes of the one big query sent before the last phase's one-state queries (0: skip).
    #[arg(long, default_value_t = 50_000_000)]
    pub behind_bytes: usize,
    /// Print one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Acting key over the policy file's (as `serve --set`), key=value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// Largest big query the bench builds (1 GiB).
const MAX_BENCH_BYTES: usize = 1 << 30;
/// Most states in one load query.
const MAX_BENCH_STATES: usize = 1 << 20;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn p50_p99(mut v: Vec<f64>) -> serde_json::Value {
    v.sort_by(f64::total_cmp);
    serde_json::json!({"p50": percentile(&v, 0.5), "p99": percentile(&v, 0.99), "max": v.last()})
}

/// `{"states":[[0,..,0],..]}` of about `bytes` bytes for states of `dim` values.
fn zero_states_json(dim: usize, bytes: usize) -> Vec<u8> {
    let row = format!("[{}0]", "0,".repeat(dim.saturating_sub(1)));
    let n = (bytes / (row.len() + 1)).max(1);
    let mut s = String::with_capacity(n * (row.len() + 1) + 16);
    s.push_str("{\"states\":[");
    for k in 0..n {
        if k > 0 {
            s.push(',');
        }
        s.push_str(&row);
    }
    s.push_str("]}");
    s.into_bytes()
}

impl PolicyBenchCmd {
    /// Measures and prints the phases of the module doc.
    pub fn run(&self) -> Result<(), String> {
        // The bench builds these payloads in memory: bound them so a typo is an error.
        if self.behind_bytes > MAX_BENCH_BYTES
            || self.load_states > MAX_BENCH_STATES
            || self.load_clients > 64
        {
            return Err(format!(
                "--behind-bytes at most {MAX_BENCH_BYTES}, --load-states at most {MAX_BENCH_STATES}, --load-clients at most 64"
            ));
        }
        let (f, server) = load_policy(&self.policy, &self.set)?;
        init_threads(1);
        let sys = build_system(&f.system, &f.params).map_err(|e| e.to_string())?;
        let mut rng = tt::rng::Rng::new(7);
        let n = self.queries.max(10);
        let states: Vec<Vec<f64>> = (0..n).map(|_| sys.initial_state(&mut rng)).collect();
        let ds = sys.state_dim();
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
        let flat: Vec<f64> = states.iter().take(1024).flatten().copied().collect();
        let m = flat.len() / ds;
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
        let load_body: Vec<u8> = {
            let load: Vec<Vec<f64>> = (0..self.load_states)
                .map(|_| sys.initial_state(&mut rng))
                .collect();
            serde_json::to_vec(&serde_json::json!({ "states": load })).map_err(|e| e.to_string())?
        };
        let (lat, loaded, large, behind) = rt.block_on(async {
            let cfg = |listen: bool| {
                let mut a = NetArgs::default();
                if listen {
                    a.listen = vec![endpoint.clone()];
                } else {
                    a.connect = vec![endpoint.clone()];
                }
                a.config(None, &[], &[])
            };
            let srv = worker::net::open(cfg(true)?, Duration::from_secs(30)).await?;
            let (tx, rx) = tokio::sync::oneshot::channel();
            let (srv2, key2, server2) = (srv.clone(), key.clone(), server.clone());
            tokio::spawn(async move {
                let _ = serve(&srv2, &key2, server2, move || {
                    let _ = tx.send(());
                })
                .await;
            });
            let _ = rx.await;
            let cli = worker::net::open(cfg(false)?, Duration::from_secs(30)).await?;
            let timeout = Duration::from_secs(60);
            // Warm up (route discovery) until the first answer.
            let t0 = Instant::now();
            let req = |s: &[f64]| proto::encode_policy_json_query(s).map_err(|e| e.to_string());
            while query(&cli, &key, req(&states[0])?, Duration::from_secs(5))
                .await
                .is_err()
            {
                if t0.elapsed() > Duration::from_secs(10) {
                    return Err("the loopback server never answered".to_string());
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            let one_state_queries = |count: usize| {
                let (cli, key) = (cli.clone(), key.clone());
                let states = &states;
                async move {
                    let mut lat = Vec::with_capacity(count);
                    for s in states.iter().cycle().take(count) {
                        let body = req(s)?;
                        let t = Instant::now();
                        let r = query(&cli, &key, body, timeout).await?;
                        lat.push(t.elapsed().as_secs_f64() * 1e6);
                        proto::decode_policy_json_reply(&r, &proto::Limits::default())
                            .map_err(|e| e.to_string())?;
                    }
                    Ok::<_, String>(lat)
                }
            };
            let lat = one_state_queries(n).await?;
            // Phase 3: one-state queries while other sessions send large ones.
            let stop = Arc::new(AtomicBool::new(false));
            let (answered, busy) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
            let mut loaders = Vec::new();
            if self.load_states > 0 {
                for _ in 0..self.load_clients {
                    let s = worker::net::open(cfg(false)?, Duration::from_secs(30)).await?;
                    let (stop, answered, busy) = (stop.clone(), answered.clone(), busy.clone());
                    let (key, body) = (key.clone(), load_body.clone());
                    loaders.push(tokio::spawn(async move {
                        while !stop.load(Ordering::Relaxed) {
                            match query(&s, &key, body.clone(), timeout).await {
                                Ok(r) if r.starts_with(b"{\"actions\"") => {
                                    answered.fetch_add(1, Ordering::Relaxed)
                                }
                                _ => busy.fetch_add(1, Ordering::Relaxed),
                            };
                        }
                    }));
                }
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            let t_load = Instant::now();
            let loaded = if self.load_states > 0 {
                Some(one_state_queries(n).await?)
            } else {
                None
            };
            let load_seconds = t_load.elapsed().as_secs_f64();
            stop.store(true, Ordering::Relaxed);
            for l in loaders {
                let _ = l.await;
            }
            let large = (
                answered.load(Ordering::Relaxed),
                busy.load(Ordering::Relaxed),
                load_seconds,
            );
            // Phase 4: one-state queries right behind one big query.
            let behind = if self.behind_bytes > 0 {
                let big = zero_states_json(ds, self.behind_bytes);
                let s = worker::net::open(cfg(false)?, Duration::from_secs(30)).await?;
                let key2 = key.clone();
                let t_big = Instant::now();
                let big_task = tokio::spawn(async move {
                    let r = query(&s, &key2, big, timeout).await;
                    (
                        t_big.elapsed().as_secs_f64() * 1e3,
                        r.map(|b| String::from_utf8_lossy(&b).into_owned()),
                    )
                });
                tokio::time::sleep(Duration::from_millis(100)).await;
                let lat = one_state_queries(20).await?;
                let (big_ms, big_reply) = big_task.await.map_err(|e| e.to_string())?;
                let reply: String = big_reply.unwrap_or_else(|e| e).chars().take(120).collect();
                Some((lat, big_ms, reply))
            } else {
                None
            };
            Ok::<_, String>((lat, loaded, large, behind))
        })?;
        single.sort_by(f64::total_cmp);
        let v = serde_json::json!({
            "system": f.system, "params": f.params, "states": n,
            "in_process_single_us": {"p50": percentile(&single, 0.5), "p99": percentile(&single, 0.99)},
            "in_process_batched_us_per_state": batched,
            "loopback_json_query_us": p50_p99(lat),
            "under_load": loaded.map(|l| serde_json::json!({
                "one_state_query_us": p50_p99(l),
                "load_clients": self.load_clients, "states_per_large_query": self.load_states,
                "large_answered": large.0, "large_refused": large.1, "seconds": large.2,
            })),
            "behind_big_query": behind.map(|(l, ms, reply)| serde_json::json!({
                "bytes": self.behind_bytes, "one_state_query_us": p50_p99(l),
                "big_query_ms": ms, "big_query_reply": reply,
            })),
        });
        if self.json {
            println!("{v}");
            return Ok(());
        }
        let us = |k: &serde_json::Value| {
            format!(
                "p50 {:.1} us, p99 {:.1} us",
                k["p50"].as_f64().unwrap_or(f64::NAN),
                k["p99"].as_f64().unwrap_or(f64::NAN)
            )
        };
        println!("policy {} {:?}, {n} states", f.system, f.params);
        println!(
            "in process, one state per call: {}",
            us(&v["in_process_single_us"])
        );
        println!("in process, batch of {m}: {batched:.1} us per state");
        println!("zenoh loopback JSON query: {}", us(&v["loopback_json_query_us"]));
        let l = &v["under_load"];
        if !l.is_null() {
            println!(
                "  under load ({} sessions of {}-state queries: {} answered, {} refused as busy): {}",
                self.load_clients,
                self.load_states,
                l["large_answered"],
                l["large_refused"],
                us(&l["one_state_query_us"])
            );
        }
        let b = &v["behind_big_query"];
        if !b.is_null() {
            println!(
                "  behind a {}-byte query (answered in {:.1} ms: {}): {}, max {:.1} us",
                self.behind_bytes,
                b["big_query_ms"].as_f64().unwrap_or(f64::NAN),
                b["big_query_reply"].as_str().unwrap_or(""),
                us(&b["one_state_query_us"]),
                b["one_state_query_us"]["max"].as_f64().unwrap_or(f64::NAN)
            );
        }
        Ok(())
    }
}
