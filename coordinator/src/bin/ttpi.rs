//! `ttpi`: train, evaluate, inspect and use TTPI policies.

use std::collections::BTreeMap;
use std::io::{BufRead, Write};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use coordinator::config::{TtpiConfig, CONFIG_KEYS};
use coordinator::policy::GreedyPolicy;
use coordinator::policy_file::{PolicyFile, POLICY_FORMAT, POLICY_VERSION};
use coordinator::ttpi::Trainer;
use indicatif::{ProgressBar, ProgressStyle};
use worker::rollout::{evaluate, EvalReport};
use worker::systems::{build_system, registry};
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
    Train {
        /// System name (see `ttpi systems`).
        system: String,
        /// Override a hyperparameter or system parameter: key=value (repeatable).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// TOML file of hyperparameters.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Policy file to write.
        #[arg(long, default_value = "policy.ttpi.json")]
        out: PathBuf,
        /// Continue from this checkpoint (a policy file written by an earlier run).
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Episodes of the evaluation run after training (0 = skip; default: the system's).
        #[arg(long)]
        eval_episodes: Option<usize>,
    },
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
    },
    /// Read states (one JSON array per line) on stdin, write actions on stdout.
    Act { policy: PathBuf },
    /// Show a policy file's system, grids, ranks, sizes and training summary.
    Inspect { policy: PathBuf },
    /// List the systems with their parameters and the hyperparameters.
    Systems,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let res = match cli.cmd {
        Cmd::Train {
            system,
            set,
            config,
            out,
            resume,
            eval_episodes,
        } => train(&system, &set, config, &out, resume, eval_episodes),
        Cmd::Eval {
            policy,
            episodes,
            seed,
            json,
            baseline,
        } => eval(&policy, episodes, seed, json, baseline),
        Cmd::Act { policy } => act(&policy),
        Cmd::Inspect { policy } => inspect(&policy),
        Cmd::Systems => {
            systems();
            Ok(())
        }
    };
    match res {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn parse_sets(set: &[String]) -> Result<BTreeMap<String, String>, String> {
    let mut m = BTreeMap::new();
    for s in set {
        let (k, v) = s
            .split_once('=')
            .ok_or_else(|| format!("--set '{s}' is not of the form key=value"))?;
        m.insert(k.trim().to_string(), v.trim().to_string());
    }
    Ok(m)
}

fn init_threads(n: usize) {
    // Ignore the error of a second initialisation (tests call in one process).
    let _ = rayon::ThreadPoolBuilder::new().num_threads(n).build_global();
}

fn load_system(f: &PolicyFile) -> Result<Box<dyn System>, String> {
    build_system(&f.system, &f.params).map_err(|e| e.to_string())
}

fn train(
    system: &str,
    set: &[String],
    config: Option<PathBuf>,
    out: &std::path::Path,
    resume: Option<PathBuf>,
    eval_episodes: Option<usize>,
) -> Result<(), String> {
    let pairs = parse_sets(set)?;
    let (mut cfg, params, mut state, mut secs) = match &resume {
        Some(p) => {
            let f = PolicyFile::load(p)?;
            if f.system != system {
                return Err(format!(
                    "checkpoint {} is for system '{}', not '{system}'",
                    p.display(),
                    f.system
                ));
            }
            (f.config, f.params, Some(f.state), f.train_seconds)
        }
        None => {
            let cfg = match config {
                Some(p) => TtpiConfig::from_toml(
                    &std::fs::read_to_string(&p).map_err(|e| format!("reading {}: {e}", p.display()))?,
                )?,
                None => TtpiConfig::default(),
            };
            (cfg, BTreeMap::new(), None, 0.0)
        }
    };
    let mut params = params;
    params.extend(cfg.apply(&pairs)?);
    let sys = build_system(system, &params).map_err(|e| e.to_string())?;
    init_threads(cfg.threads);
    let trainer = Trainer::new(sys.as_ref(), &cfg)?;
    let t0 = Instant::now();
    let mut st = match state.take() {
        Some(s) => s,
        None => trainer.initial_state()?,
    };
    let save = |st: &coordinator::ttpi::TrainState, secs: f64| {
        PolicyFile {
            format: POLICY_FORMAT.into(),
            version: POLICY_VERSION,
            system: system.to_string(),
            params: params.clone(),
            config: cfg.clone(),
            state: st.clone(),
            train_seconds: secs,
        }
        .save(out)
    };
    let bar = ProgressBar::new(cfg.max_iterations as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} iter {pos}/{len} [{elapsed_precise}] {msg}")
            .map_err(|e| e.to_string())?,
    );
    bar.set_position(st.history.len() as u64);
    while st.stop.is_none() {
        st = trainer.iterate(&st)?;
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
        save(&st, secs + t0.elapsed().as_secs_f64())?;
    }
    bar.finish();
    secs += t0.elapsed().as_secs_f64();
    save(&st, secs)?;
    let report = serde_json::json!({
        "system": system,
        "params": params,
        "config": cfg,
        "stop": st.stop,
        "train_seconds": secs,
        "iterations": st.history,
    });
    let report_path = out.with_extension("report.json");
    std::fs::write(
        &report_path,
        serde_json::to_vec_pretty(&report).map_err(|e| e.to_string())?,
    )
    .map_err(|e| format!("writing {}: {e}", report_path.display()))?;
    println!(
        "trained {system} in {secs:.1} s, {} iterations ({:?}); policy: {}",
        st.history.len(),
        st.stop.expect("loop ended"),
        out.display()
    );
    let episodes = eval_episodes.unwrap_or(sys.episodes());
    if episodes > 0 {
        let policy =
            GreedyPolicy::new(&st.advantage, sys.state_dim(), cfg.beam).map_err(|e| e.to_string())?;
        let rep = run_eval(sys.as_ref(), Some(&policy), episodes, 0);
        print_table(system, &rep);
    }
    Ok(())
}

fn run_eval(sys: &dyn System, policy: Option<&GreedyPolicy>, episodes: usize, seed: u64) -> EvalReport {
    let da = sys.action_dim();
    let ds = sys.state_dim();
    let act = |s: &[f64], a: &mut [f64]| match policy {
        Some(p) => p.act(s, a).expect("TTGO on a validated policy"),
        None => {
            for (sp, ap) in s.chunks_exact(ds).zip(a.chunks_exact_mut(da)) {
                sys.baseline_action(sp, ap);
            }
        }
    };
    evaluate(sys, &act, episodes, seed)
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
    for (k, v) in &r.extras {
        println!("  {k}: {v:.4}");
    }
}

fn eval(
    path: &std::path::Path,
    episodes: Option<usize>,
    seed: u64,
    json: bool,
    baseline: bool,
) -> Result<(), String> {
    let f = PolicyFile::load(path)?;
    let sys = load_system(&f)?;
    init_threads(f.config.threads);
    let policy = if baseline {
        None
    } else {
        Some(
            GreedyPolicy::new(&f.state.advantage, sys.state_dim(), f.config.beam)
                .map_err(|e| e.to_string())?,
        )
    };
    let rep = run_eval(
        sys.as_ref(),
        policy.as_ref(),
        episodes.unwrap_or(sys.episodes()),
        seed,
    );
    if json {
        let v = serde_json::json!({
            "system": f.system, "episodes": rep.episodes, "success_rate": rep.success_rate,
            "mu": rep.mu, "extras": rep.extras, "baseline": baseline,
        });
        println!("{v}");
    } else {
        print_table(&f.system, &rep);
    }
    Ok(())
}

fn act(path: &std::path::Path) -> Result<(), String> {
    let f = PolicyFile::load(path)?;
    let sys = load_system(&f)?;
    init_threads(1);
    let policy =
        GreedyPolicy::new(&f.state.advantage, sys.state_dim(), f.config.beam).map_err(|e| e.to_string())?;
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let stdin = std::io::stdin();
    let mut out = std::io::stdout().lock();
    let mut a = vec![0.0; da];
    for (n, line) in stdin.lock().lines().enumerate() {
        let line = line.map_err(|e| format!("reading stdin: {e}"))?;
        if line.trim().is_empty() {
            continue;
        }
        let s: Vec<f64> = match serde_json::from_str::<Vec<f64>>(&line) {
            Ok(s) if s.len() == ds && s.iter().all(|x| x.is_finite()) => s,
            Ok(s) if s.len() != ds => {
                eprintln!(
                    "line {}: state has {} values, {} expects {ds}",
                    n + 1,
                    s.len(),
                    f.system
                );
                continue;
            }
            Ok(_) => {
                eprintln!("line {}: state has a non-finite value", n + 1);
                continue;
            }
            Err(e) => {
                eprintln!("line {}: not a JSON array of numbers ({e})", n + 1);
                continue;
            }
        };
        policy.act(&s, &mut a).map_err(|e| e.to_string())?;
        let text = serde_json::to_string(&a).map_err(|e| e.to_string())?;
        writeln!(out, "{text}")
            .and_then(|_| out.flush())
            .map_err(|e| format!("writing stdout: {e}"))?;
    }
    Ok(())
}

fn inspect(path: &std::path::Path) -> Result<(), String> {
    let f = PolicyFile::load(path)?;
    let sys = load_system(&f)?;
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
    println!(
        "training: {} iterations, stop {:?}, {:.1} s",
        f.state.history.len(),
        f.state.stop,
        f.train_seconds
    );
    for r in &f.state.history {
        println!(
            "  iter {:>3} residual {:.3e} V evals {:>8} A evals {:>8} policy {:>7} time V {:.2}s A {:.2}s pi {:.2}s",
            r.iteration,
            r.residual,
            r.value_evals,
            r.advantage_evals,
            r.policy_queries,
            r.seconds_value,
            r.seconds_advantage,
            r.seconds_policy
        );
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
    let d = serde_json::to_value(TtpiConfig::default()).expect("serializable");
    for (k, help) in CONFIG_KEYS {
        println!("    {:<16} default {:<12} {}", k, d[k].to_string(), help);
    }
}
