//! The `ttpi` command line: train, evaluate, inspect, plot, benchmark and use TTPI
//! policies, run sweeps, serve policies and run workers.
//!
//! The `ttpi` binary is [`main_with`] with no extra systems. A program of your own gets
//! the whole command line with its own systems added by passing them in:
//!
//! ```no_run
//! fn main() -> std::process::ExitCode {
//!     // my_crate::info() -> worker::systems::SystemInfo
//!     coordinator::app::main_with(vec![/* my_crate::info() */])
//! }
//! ```
//!
//! (`examples/gearbox` in the repository is such a program.)

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use crate::bench;
use crate::checkpoint::{CheckpointArgs, Checkpointer};
use crate::cluster::cli as cli_cluster;
use crate::cluster::ClusterArgs;
use crate::config::{TtpiConfig, CONFIG_KEYS};
use crate::noise_bench;
use crate::plot_cmd::plot_policy;
use crate::policy_file::PolicyFile;
use crate::run::{evaluate_policy, init_threads, parse_sets, Run, RunReport};
use crate::ttpi::acting_policy;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use worker::rollout::EvalReport;
use worker::systems::{build_system, registry, SystemInfo};
use worker::System;

#[derive(Parser)]
#[command(
    name = "ttpi",
    version,
    about = "Policy iteration with tensor trains for hybrid robot control"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train a policy for a system.
    Train(TrainArgs),
    /// Run a policy through its system's evaluation protocol.
    Eval {
        policy: PathBuf,
        #[arg(long)]
        episodes: Option<usize>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
        /// Evaluate the system's trivial baseline action instead of the policy.
        #[arg(long)]
        baseline: bool,
        /// Override a system parameter or an acting key (beam, ttgo_refine, box_guard,
        /// lookahead, lookahead_table, lookahead_hold, advantage_round, ttgo_refine_window) for the evaluation only, key=value (repeatable),
        /// e.g. `fail_prob=0.2` to evaluate under noise the policy was not trained for, or
        /// `lookahead=1`.
        /// Training hyperparameters and parameters that change the grids are refused.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
    /// Read states (one JSON array per line) on stdin, write actions on stdout. A bad line
    /// is reported on stderr with its number and skipped; the exit status is then 1.
    Act { policy: PathBuf },
    /// Show a policy file's system, grids, ranks, sizes and training summary.
    Inspect { policy: PathBuf },
    /// Write PNG figures of a policy: value slice, rollouts, ranks and residuals.
    Plot {
        policy: PathBuf,
        /// Directory for the PNG files (created if missing).
        #[arg(long)]
        out: PathBuf,
        /// Number of rollouts drawn.
        #[arg(long, default_value_t = 8)]
        rollouts: usize,
        /// Seed of the rollouts' initial states (as `ttpi eval --seed`).
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Train and evaluate the benchmark cases, and print success, time and ranks.
    Bench {
        /// Comma-separated systems to run (default: every case).
        #[arg(long, value_delimiter = ',')]
        systems: Option<Vec<String>>,
        /// Trainings per case (the time is their median).
        #[arg(long, default_value_t = 3)]
        runs: usize,
        /// Print one JSON object per case instead of a table.
        #[arg(long)]
        json: bool,
        /// Extra key=value applied to every case after its own settings (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        #[command(flatten)]
        noise: NoiseBenchArgs,
    },
    /// List the systems with their parameters and the hyperparameters.
    Systems,
    /// Train one policy per point of a parameter grid, concurrently (over the shared
    /// worker pool with `--workers zenoh`), and print a summary table.
    Sweep(cli_cluster::SweepCmd),
    /// Serve a policy on a zenoh key: JSON `{"state":[..]}` / `{"states":[[..],..]}` or a
    /// binary PolicyQuery frame in, the action(s) out.
    Serve(cli_cluster::ServeCmd),
    /// Ask a served policy for actions (JSON query given as an argument).
    Query(cli_cluster::QueryCmd),
    /// Measure policy latency: per state in process, and per query over zenoh loopback.
    PolicyBench(cli_cluster::PolicyBenchCmd),
    /// Run a worker (the same as the `ttpi-worker` binary).
    Worker(cli_cluster::WorkerCmd),
}

/// `ttpi train` and its options.
#[derive(clap::Args)]
struct TrainArgs {
    /// System name (see `ttpi systems`).
    system: String,
    /// Override a hyperparameter or system parameter: key=value (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// TOML file of hyperparameters.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Policy file to write (its run report, with the timings, goes next to it as
    /// `<name>.report.json`).
    #[arg(long, default_value = "policy.ttpi.json")]
    out: PathBuf,
    /// Continue from this checkpoint (a policy file written by an earlier run): its
    /// configuration and parameters, then the --set overrides.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Episodes of the evaluation run after training (0 = skip; default: the system's).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// The spec of an `external` system (JSON; its dynamics answered by another
    /// process over zenoh, e.g. `python/` of the repository).
    #[arg(long, value_name = "FILE")]
    spec: Option<PathBuf>,
    #[command(flatten)]
    checkpoint: CheckpointArgs,
    #[command(flatten)]
    cluster: ClusterArgs,
}

/// `ttpi bench --stochastic` and its options.
#[derive(clap::Args)]
struct NoiseBenchArgs {
    /// Instead of the benchmark cases: per noise case, train the deterministic policy on
    /// the nominal model and the stochastic one on the noise (one training each, --runs
    /// ignored), evaluate both under the same noise with the same seed, and report both
    /// with the paired return difference (stochastic - deterministic).
    #[arg(long)]
    stochastic: bool,
    /// Episodes of each --stochastic evaluation.
    #[arg(long, default_value_t = 1000, requires = "stochastic")]
    episodes: usize,
    /// Seed of the --stochastic evaluations (initial states and noise draws).
    #[arg(long, default_value_t = 0, requires = "stochastic")]
    seed: u64,
    /// Keep only the --stochastic cases whose label (`system params | noise`) contains
    /// this text (repeatable: all must match), e.g. `--case actuators=8 --case fail_prob=0.2`.
    #[arg(long = "case", requires = "stochastic")]
    case: Vec<String>,
}

/// Runs the `ttpi` command line (arguments from the process) with `extra` systems added
/// to the built-in ones ([`worker::systems::register`]); returns the exit code. A name
/// that clashes with a built-in system is a one-line error and exit code 2.
pub fn main_with(extra: Vec<SystemInfo>) -> ExitCode {
    // Rust ignores SIGPIPE, so printing to a closed pipe (`ttpi eval ... | head`) would
    // panic in println!; the default action ends the process quietly, as for any filter.
    #[cfg(unix)]
    // SAFETY: setting a signal disposition before any thread is started.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if let Err(e) = worker::systems::register(extra) {
        eprintln!("error: {e}");
        return ExitCode::from(2);
    }
    let cli = Cli::parse();
    let ok = |r: Result<(), String>| r.map(|()| ExitCode::SUCCESS);
    let res = match cli.cmd {
        Cmd::Train(t) => ok(train(&t)),
        Cmd::Eval {
            policy,
            episodes,
            seed,
            json,
            baseline,
            set,
        } => ok(eval(&policy, episodes, seed, json, baseline, &set)),
        Cmd::Act { policy } => act(&policy),
        Cmd::Inspect { policy } => ok(inspect(&policy)),
        Cmd::Plot {
            policy,
            out,
            rollouts,
            seed,
        } => ok(plot(&policy, &out, rollouts, seed)),
        Cmd::Bench {
            systems,
            runs,
            json,
            set,
            noise,
        } => ok(if noise.stochastic {
            run_noise_bench(systems.as_deref(), &noise, json, &set)
        } else {
            run_bench(systems.as_deref(), runs, json, &set)
        }),
        Cmd::Systems => {
            systems();
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Sweep(c) => ok(c.run()),
        Cmd::Serve(c) => ok(c.run()),
        Cmd::Query(c) => ok(c.run()),
        Cmd::PolicyBench(c) => ok(c.run()),
        Cmd::Worker(c) => ok(c.run()),
    };
    match res {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn load_system(f: &PolicyFile) -> Result<Box<dyn System>, String> {
    system_of(&f.system, &f.params)
}

/// A policy file's system with `params`.
fn system_of(
    system: &str,
    params: &std::collections::BTreeMap<String, String>,
) -> Result<Box<dyn System>, String> {
    if system == "external" {
        // eval, act and plot of an external system call its process too: it connects to
        // this default endpoint, as for a training in process.
        worker::external::use_default_session()?;
    }
    build_system(system, params).map_err(|e| e.to_string())
}

fn train(a: &TrainArgs) -> Result<(), String> {
    let TrainArgs {
        system,
        set,
        config,
        out,
        resume,
        eval_episodes,
        spec,
        checkpoint,
        cluster,
    } = a;
    // Before any thread starts: Ctrl-C writes the last completed iteration.
    crate::checkpoint::flush_on_signal();
    checkpoint.every()?;
    let (system, out) = (system.as_str(), out.as_path());
    let mut pairs = parse_sets(set)?;
    let external = system == "external";
    if let Some(p) = spec {
        if !external {
            return Err(format!("--spec is for the system 'external', not '{system}'"));
        }
        let text = std::fs::read_to_string(p).map_err(|e| format!("reading {}: {e}", p.display()))?;
        let spec = worker::spec::SystemSpec::from_json(&text).map_err(|e| format!("{}: {e}", p.display()))?;
        // Canonical text: the same spec is the same job, however the file is laid out.
        pairs.insert("spec".into(), spec.to_json());
    }
    // External dynamics are called from this process too (its crosses' own points in
    // process, the evaluation after training): the pool's session, or one of its own.
    let pool = if external {
        let pool = cluster.open_pool()?;
        match &pool {
            Some(p) => worker::external::provide_session(p.session()),
            None => worker::external::set_session_config(cluster.session_config()?),
        }
        Some(pool)
    } else {
        None
    };
    let file = match &config {
        Some(p) => Some(std::fs::read_to_string(p).map_err(|e| format!("reading {}: {e}", p.display()))?),
        None => None,
    };
    let resume = match &resume {
        Some(p) => {
            let f = PolicyFile::load(p)?;
            // The timings of the checkpoint's iterations are in its report, if it is there.
            let rp = RunReport::path_for(p);
            let report = if rp.exists() {
                Some(RunReport::load(&rp)?)
            } else {
                None
            };
            Some((f, report))
        }
        None => None,
    };
    let mut run = Run::prepare(system, &pairs, file.as_deref(), resume)?;
    let checkpoints = Checkpointer::new(&run, out, checkpoint.checkpoint_every)?;
    init_threads(run.cfg.threads);
    let bar = ProgressBar::new(run.cfg.max_iterations as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} iter {pos}/{len} [{elapsed_precise}] {msg}")
            .map_err(|e| e.to_string())?,
    );
    let remote = match pool {
        Some(pool) => pool.map(|p| cli_cluster::evaluator_on(p, &run)).transpose()?,
        None => cli_cluster::remote_evaluator(cluster, &run)?,
    };
    let counters = remote.as_ref().map(|r| r.counters());
    let eval = remote.map(|r| Box::new(r) as Box<dyn crate::dispatch::Evaluator>);
    let mut dispatch_log = cli_cluster::DispatchLog::default();
    // The dispatch counters are this session's: so are the iterations they are divided by.
    let resumed = run.resumed_iterations();
    let (st, secs) = run.train_with(eval, &mut |_, st, secs| {
        let r = st.history.last().expect("one iteration done");
        bar.set_position(st.history.len() as u64);
        bar.set_message(format!(
            "residual {:.2e}  V rank {}  A rank {}  evals {}+{}",
            r.residual,
            r.value_ranks.iter().max().unwrap_or(&1),
            r.advantage_ranks.iter().max().unwrap_or(&1),
            r.value_evals,
            r.advantage_evals
        ));
        tracing::info!(
            iteration = r.iteration,
            residual = r.residual,
            "policy iteration done"
        );
        if let Some(c) = &counters {
            dispatch_log.iteration(r.iteration, c);
        }
        checkpoints.iteration(st, secs)
    })?;
    bar.finish();
    checkpoints.finish(&st, secs)?;
    println!(
        "trained {system} in {secs:.1} s, {} iterations ({:?}); policy: {}",
        st.history.len(),
        st.stop.expect("loop ended"),
        out.display()
    );
    if let Some(c) = &counters {
        println!("{}", dispatch_log.summary(c, st.history.len() - resumed));
    }
    let sys = run.sys.as_ref();
    let episodes = eval_episodes.unwrap_or(sys.episodes());
    if episodes > 0 {
        let policy = acting_policy(&st, sys, &run.cfg)?;
        let rep = evaluate_policy(sys, Some(&policy), episodes, 0)?;
        print_table(system, &rep);
    }
    Ok(())
}

fn print_table(name: &str, r: &EvalReport) {
    println!("{:<14} {:>9} {:>9} {:>8}", "system", "episodes", "success", "mu");
    println!(
        "{:<14} {:>9} {:>8.1}% {:>8.3}",
        name,
        r.episodes,
        100.0 * r.success_rate,
        r.mu
    );
    if !r.extras.is_empty() {
        println!("  per episode, mean over the {} episodes:", r.episodes);
    }
    for (k, v) in &r.extras {
        println!("  {k}: {v:.4}");
    }
}

/// The hyperparameters that only shape the acting policy (not the trained V and A), so
/// `eval --set` (and `serve`, `policy-bench`) may change them.
pub(crate) const ACTING_KEYS: &[&str] = &[
    "beam",
    "ttgo_refine",
    "box_guard",
    "lookahead",
    "lookahead_table",
    "advantage_round",
    "ttgo_refine_window",
    "lookahead_hold",
];

/// The policy's system with `set` over the policy's parameters, and its configuration
/// with the acting keys of `set` applied. Errors (one line) on a training hyperparameter,
/// an unknown parameter or changed grids.
fn eval_system(f: &PolicyFile, set: &[String]) -> Result<(Box<dyn System>, TtpiConfig), String> {
    let mut sets = parse_sets(set)?;
    if let Some(k) = sets
        .keys()
        .find(|k| TtpiConfig::is_key(k) && !ACTING_KEYS.contains(&k.as_str()))
    {
        return Err(format!(
            "eval --set takes system parameters and the acting keys {} only; '{k}' is a training hyperparameter",
            ACTING_KEYS.join(", ")
        ));
    }
    let acting: std::collections::BTreeMap<String, String> = sets
        .iter()
        .filter(|(k, _)| TtpiConfig::is_key(k))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    sets.retain(|k, _| !TtpiConfig::is_key(k));
    let mut cfg = f.config.clone();
    cfg.apply(&acting)?;
    let mut params = f.params.clone();
    params.extend(sets);
    let sys = system_of(&f.system, &params)?;
    let mut grids = sys.state_grids();
    grids.extend(sys.action_grids());
    if grids != f.state.advantage.grids {
        return Err(format!(
            "eval --set {}: the parameters change the policy's grids",
            set.join(" ")
        ));
    }
    Ok((sys, cfg))
}

fn eval(
    path: &Path,
    episodes: Option<usize>,
    seed: u64,
    json: bool,
    baseline: bool,
    set: &[String],
) -> Result<(), String> {
    let f = PolicyFile::load(path)?;
    let (sys, cfg) = eval_system(&f, set)?;
    init_threads(cfg.threads);
    let policy = if baseline {
        None
    } else {
        Some(acting_policy(&f.state, sys.as_ref(), &cfg)?)
    };
    let rep = evaluate_policy(
        sys.as_ref(),
        policy.as_ref(),
        episodes.unwrap_or(sys.episodes()),
        seed,
    )?;
    if json {
        let v = serde_json::json!({
            "system": f.system, "episodes": rep.episodes, "success_rate": rep.success_rate,
            "mu": rep.mu, "extras": rep.extras, "baseline": baseline,
            "noise_dim": sys.noise_dim(),
        });
        println!("{v}");
    } else {
        print_table(&f.system, &rep);
    }
    Ok(())
}

/// Answers each stdin line (a JSON array of `state_dim` finite numbers) with the action
/// as a JSON array. A bad line gets one `error: line N: ...` on stderr and no output line;
/// the stream goes on, and the exit status is 1 if any line was bad.
fn act(path: &Path) -> Result<ExitCode, String> {
    let f = PolicyFile::load(path)?;
    let sys = load_system(&f)?;
    init_threads(1);
    let policy = acting_policy(&f.state, sys.as_ref(), &f.config)?;
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let stdin = std::io::stdin();
    let mut out = std::io::stdout().lock();
    let mut a = vec![0.0; da];
    let mut bad = 0usize;
    for (n, line) in stdin.lock().lines().enumerate() {
        let line = line.map_err(|e| format!("reading stdin: {e}"))?;
        if line.trim().is_empty() {
            continue;
        }
        let problem = match serde_json::from_str::<Vec<f64>>(&line) {
            Ok(s) if s.len() != ds => {
                Some(format!("state has {} values, {} expects {ds}", s.len(), f.system))
            }
            Ok(s) if !s.iter().all(|x| x.is_finite()) => Some("state has a non-finite value".to_string()),
            Ok(s) => {
                policy.act(sys.as_ref(), &s, &mut a).map_err(|e| e.to_string())?;
                let text = serde_json::to_string(&a).map_err(|e| e.to_string())?;
                writeln!(out, "{text}")
                    .and_then(|_| out.flush())
                    .map_err(|e| format!("writing stdout: {e}"))?;
                None
            }
            // serde's message may name a column; keep it on one line.
            Err(e) => Some(format!("not a JSON array of numbers ({e})").replace('\n', " ")),
        };
        if let Some(p) = problem {
            eprintln!("error: line {}: {p}", n + 1);
            bad += 1;
        }
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn inspect(path: &Path) -> Result<(), String> {
    let f = PolicyFile::load(path)?;
    let sys = load_system(&f)?;
    // Timings are not in the policy file; the run report next to it has them.
    let rp = RunReport::path_for(path);
    let report = RunReport::load(&rp)
        .ok()
        .filter(|r| r.iterations.len() == f.state.history.len());
    println!("system: {}  params: {:?}", f.system, f.params);
    println!("format: {} v{}", f.format, f.version);
    let names = sys.variable_names();
    for (k, g) in f.state.advantage.grids.iter().enumerate() {
        println!(
            "  var {k:>2} {:<10} {:?}",
            names.get(k).map(String::as_str).unwrap_or("?"),
            g
        );
    }
    let v = &f.state.value.tt;
    let a = &f.state.advantage.tt;
    println!("value:     ranks {:?}  params {}", v.ranks(), v.num_params());
    println!("advantage: ranks {:?}  params {}", a.ranks(), a.num_params());
    match &report {
        Some(r) => println!(
            "training: {} iterations, stop {:?}, {:.1} s (from {})",
            f.state.history.len(),
            f.state.stop,
            r.train_seconds,
            rp.display()
        ),
        None => println!(
            "training: {} iterations, stop {:?} (no run report at {}: times unknown)",
            f.state.history.len(),
            f.state.stop,
            rp.display()
        ),
    }
    let history = report.as_ref().map_or(&f.state.history, |r| &r.iterations);
    for r in history {
        println!(
            "  iter {:>3} residual {:.3e} V evals {:>8} A evals {:>8} calls {:>4}+{:<4} policy {:>7} time V {:.2}s A {:.2}s pi {:.2}s",
            r.iteration,
            r.residual,
            r.value_evals,
            r.advantage_evals,
            r.value_calls,
            r.advantage_calls,
            r.policy_queries,
            r.seconds_value,
            r.seconds_advantage,
            r.seconds_policy
        );
    }
    Ok(())
}

fn plot(path: &Path, dir: &Path, rollouts: usize, seed: u64) -> Result<(), String> {
    let f = PolicyFile::load(path)?;
    init_threads(f.config.threads);
    for p in plot_policy(&f, dir, rollouts, seed)? {
        println!("wrote {}", p.display());
    }
    Ok(())
}

/// All bench cases share the process's pool, sized by `--set threads=N` (default: all
/// cores); the other keys of `set` are checked here, before any training.
fn bench_threads(set: &[String]) -> Result<(), String> {
    let mut cfg = TtpiConfig::default();
    cfg.apply(&parse_sets(set)?)?;
    init_threads(cfg.threads);
    Ok(())
}

fn run_bench(systems: Option<&[String]>, runs: usize, json: bool, set: &[String]) -> Result<(), String> {
    let cases = bench::select(systems)?;
    if runs == 0 {
        return Err("--runs must be at least 1".into());
    }
    bench_threads(set)?;
    if !json {
        println!("machine: {}", bench::machine());
        println!("{}", bench::header());
    }
    for c in &cases {
        let row = bench::run_case(c, runs, set)?;
        if json {
            println!("{}", serde_json::to_string(&row).map_err(|e| e.to_string())?);
        } else {
            println!("{}", bench::table_line(&row));
        }
    }
    Ok(())
}

fn run_noise_bench(
    systems: Option<&[String]>,
    args: &NoiseBenchArgs,
    json: bool,
    set: &[String],
) -> Result<(), String> {
    let cases = noise_bench::select(systems, &args.case)?;
    if args.episodes == 0 {
        return Err("--episodes must be at least 1".into());
    }
    bench_threads(set)?;
    if !json {
        println!("{}", noise_bench::header());
    }
    for c in &cases {
        let row = noise_bench::run_noise_case(c, args.episodes, args.seed, set)?;
        if json {
            println!("{}", serde_json::to_string(&row).map_err(|e| e.to_string())?);
        } else {
            for l in noise_bench::table_lines(&row) {
                println!("{l}");
            }
        }
    }
    Ok(())
}

fn systems() {
    for info in registry() {
        println!("{}: {}", info.name, info.summary);
        for s in (info.specs)() {
            println!(
                "    {:<16} default {:<12} {}",
                s.key,
                format!("{:?}", s.default),
                s.help
            );
        }
    }
    println!("hyperparameters (--set key=value), defaults:");
    let d = TtpiConfig::default().value_table().expect("serializable");
    for (k, help) in CONFIG_KEYS {
        let v = d.get(*k).map_or_else(|| "?".to_string(), |v| v.to_string());
        println!("    {:<16} default {:<12} {}", k, v, help);
    }
}
