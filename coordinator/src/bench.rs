//! `ttpi bench`: trains each benchmark case in-process with its settings, evaluates it on
//! the system's protocol and reports success, mu, training time, the acting policy's
//! one-state latency and ranks.
//!
//! The settings of each case are `--set` strings in [`CASES`] (tuned there, nowhere else).
//! Training is deterministic, so repeated runs differ only in time: the figures of merit
//! come from the first run (a later run that disagrees is reported as an error), the times
//! are medians over the runs.

use serde::Serialize;

use crate::run::{evaluate_policy, parse_sets, Run};
use crate::ttpi::acting_policy;
use crate::ttpi::TrainState;

/// One benchmark case: a system and its `--set key=value` settings.
#[derive(Clone, Copy, Debug)]
pub struct BenchCase {
    pub system: &'static str,
    pub sets: &'static [&'static str],
}

/// The benchmark cases, in report order: the table of the single-machine issue (paper
/// Table 1 sizes), then the other six systems. Hyperparameters come from each system's
/// training defaults.
pub const CASES: &[BenchCase] = &[
    BenchCase {
        system: "catch-point",
        sets: &[],
    },
    BenchCase {
        system: "hard-move",
        sets: &["actuators=4"],
    },
    BenchCase {
        system: "hard-move",
        sets: &["actuators=8"],
    },
    BenchCase {
        system: "hard-move",
        sets: &["actuators=12"],
    },
    BenchCase {
        system: "hard-move",
        // 135 position nodes (0.015 apart, inside the 0.02 target): with 51, 83 % of the
        // episodes parked 0.04 from the goal, on the nodes next to it (17 % success); with
        // 101, 0.02-0.03 from it (62 %); with 135, 100 %.
        sets: &["actuators=16", "pos_nodes=135"],
    },
    BenchCase {
        system: "hard-move",
        // As n = 16; the training defaults of n >= 24 raise the cross budget to 6 M,
        // polish the training policy's actions (`train_lookahead`), and act on A rounded
        // to 1e-3 then one lookahead pass (`HardMove::training_defaults`).
        sets: &["actuators=24", "pos_nodes=135"],
    },
    BenchCase {
        system: "hard-move",
        // SYSTEMS.md's largest size, with the defaults of n >= 24.
        sets: &["actuators=32", "pos_nodes=135"],
    },
    // The six systems of the systems issue, at SYSTEMS.md's grids; each is evaluated on
    // its protocol's episode count (`System::episodes`: 1000 for pushing, else 100).
    BenchCase {
        system: "point-mass",
        sets: &[],
    },
    BenchCase {
        system: "point-mass-acc",
        sets: &[],
    },
    BenchCase {
        system: "pendulum",
        sets: &[],
    },
    BenchCase {
        system: "cart-pole",
        sets: &[],
    },
    BenchCase {
        system: "pivoting",
        sets: &[],
    },
    BenchCase {
        system: "pushing",
        sets: &[],
    },
];

/// One row of the report.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchRow {
    pub system: String,
    /// The case's system parameters (`key=value`, the non-config `--set` keys).
    pub params: String,
    /// All `--set` strings of the case.
    pub sets: Vec<String>,
    pub runs: usize,
    pub episodes: usize,
    pub success_rate: f64,
    pub mu: f64,
    /// The evaluation's per-episode extras, averaged (e.g. `collisions`, `return`).
    pub extras: std::collections::BTreeMap<String, f64>,
    pub iterations: usize,
    /// Median over runs of the training wall time (s).
    pub train_seconds: f64,
    /// Every run's training wall time (s).
    pub train_seconds_runs: Vec<f64>,
    /// Phase split of the median run, summed over its iterations (s). Dynamics is the
    /// thread-seconds inside the systems' `step`, a part of the value and advantage phases.
    pub seconds_value: f64,
    pub seconds_advantage: f64,
    pub seconds_policy: f64,
    pub seconds_dynamics: f64,
    /// One acting call on one state (the acting policy: TTGO and any lookahead or
    /// guard), p50 over [`ACT_STATES`] initial states of the protocol, in microseconds, on
    /// the calling thread.
    pub act_us: f64,
    /// Largest TT rank of the final V and A.
    pub value_rank: usize,
    pub advantage_rank: usize,
    /// The machine the times were measured on ([`machine`]).
    pub machine: String,
}

/// States whose one-state acting calls [`BenchRow::act_us`] times.
pub const ACT_STATES: usize = 200;

/// The p50 of one-state `act` calls over [`ACT_STATES`] initial states (seed 7), in
/// microseconds. Each call runs on this thread (a single state is one TTGO chunk).
fn act_latency_us(sys: &dyn worker::System, policy: &worker::policy::GreedyPolicy) -> Result<f64, String> {
    let mut rng = tt::rng::Rng::new(7);
    let mut action = vec![0.0; sys.action_dim()];
    let mut us = Vec::with_capacity(ACT_STATES);
    for _ in 0..ACT_STATES {
        let s = sys.initial_state(&mut rng);
        let t = std::time::Instant::now();
        policy
            .act(sys, &s, &mut action)
            .map_err(|e| format!("acting: {e}"))?;
        us.push(t.elapsed().as_secs_f64() * 1e6);
    }
    us.sort_by(f64::total_cmp);
    Ok(us[us.len() / 2])
}

/// The machine times are measured on, in one line: the CPU's model name (with its family
/// and model numbers, which tell CPU generations apart where the name does not, e.g. "AMD
/// EPYC" in a VM), the rayon threads, and the widest SIMD paths the kernels take
/// (`avx512`, `avx2` or `portable`). Sessions on different machines differ 2-6x in the
/// same binary's times, so a timing means little without it.
pub fn machine() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        info.lines()
            .find(|l| l.split(':').next().is_some_and(|k| k.trim() == key))
            .and_then(|l| l.split_once(':'))
            .map(|(_, v)| v.trim().to_string())
    };
    let cpu = match (field("model name"), field("cpu family"), field("model")) {
        (Some(name), Some(fam), Some(model)) => format!("{name} (family {fam}, model {model})"),
        (Some(name), _, _) => name,
        _ => std::env::consts::ARCH.to_string(),
    };
    #[allow(unused_mut)]
    let mut simd = "portable";
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            simd = "avx512";
        } else if std::is_x86_feature_detected!("avx2") {
            simd = "avx2";
        }
    }
    format!("{cpu}, {} threads, {simd}", rayon::current_num_threads())
}

/// The cases whose system is in `systems` (all when None); unknown names are an error.
pub fn select(systems: Option<&[String]>) -> Result<Vec<BenchCase>, String> {
    let Some(names) = systems else {
        return Ok(CASES.to_vec());
    };
    for n in names {
        if !CASES.iter().any(|c| c.system == n) {
            let mut known: Vec<&str> = CASES.iter().map(|c| c.system).collect();
            known.dedup();
            return Err(format!(
                "no benchmark case for system '{n}' (cases: {})",
                known.join(", ")
            ));
        }
    }
    Ok(CASES
        .iter()
        .filter(|c| names.iter().any(|n| n == c.system))
        .copied()
        .collect())
}

/// Trains `case` `runs` times, with the `key=value` strings of `extra` applied after the
/// case's own settings, and evaluates the first run on the protocol (system's episode
/// count, seed 0). Cost: `runs` trainings plus one evaluation.
pub fn run_case(case: &BenchCase, runs: usize, extra: &[String]) -> Result<BenchRow, String> {
    let runs = runs.max(1);
    let mut pairs = parse_sets(case.sets)?;
    pairs.extend(parse_sets(extra)?);
    let train_once = || -> Result<(Run, TrainState, f64), String> {
        let mut run = Run::prepare(case.system, &pairs, None, None)?;
        let (st, secs) = run.train(&mut |_, _, _| Ok(()))?;
        Ok((run, st, secs))
    };
    let split = |st: &TrainState| {
        st.history.iter().fold((0.0, 0.0, 0.0, 0.0), |s, r| {
            (
                s.0 + r.seconds_value,
                s.1 + r.seconds_advantage,
                s.2 + r.seconds_policy,
                s.3 + r.seconds_dynamics,
            )
        })
    };
    let (run, first, secs) = train_once()?;
    let mut timed = vec![(secs, split(&first))];
    for k in 1..runs {
        let (_, st, secs) = train_once()?;
        if st.value != first.value || st.advantage != first.advantage {
            return Err(format!(
                "{} {:?}: run {} trained a different policy than run 1 (training is not deterministic)",
                case.system,
                case.sets,
                k + 1
            ));
        }
        timed.push((secs, split(&st)));
    }
    let sys = run.sys.as_ref();
    let policy = acting_policy(&first, sys, &run.cfg)?;
    let rep = evaluate_policy(sys, Some(&policy), sys.episodes(), 0)?;
    let act_us = act_latency_us(sys, &policy)?;
    let params: Vec<String> = run.params.iter().map(|(k, v)| format!("{k}={v}")).collect();
    let mut sorted = timed.clone();
    sorted.sort_by(|a, b| a.0.total_cmp(&b.0));
    let median = sorted[(sorted.len() - 1) / 2];
    Ok(BenchRow {
        system: case.system.to_string(),
        params: params.join(" "),
        sets: case
            .sets
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().cloned())
            .collect(),
        runs,
        episodes: rep.episodes,
        success_rate: rep.success_rate,
        mu: rep.mu,
        extras: rep.extras.clone(),
        iterations: first.history.len(),
        train_seconds: median.0,
        train_seconds_runs: timed.iter().map(|t| t.0).collect(),
        seconds_value: median.1 .0,
        seconds_advantage: median.1 .1,
        seconds_policy: median.1 .2,
        seconds_dynamics: median.1 .3,
        act_us,
        value_rank: first.value.tt.max_rank(),
        advantage_rank: first.advantage.tt.max_rank(),
        machine: machine(),
    })
}

/// The table header line.
pub fn header() -> String {
    format!(
        "{:<14} {:>8} {:>7} {:>5} {:>9} {:>8} {:>8} {:>8} {:>6} {:>8} {:>6} {:>6}  params",
        "system",
        "success",
        "mu",
        "iters",
        "train_s",
        "value_s",
        "adv_s",
        "policy_s",
        "dyn_s",
        "act_us",
        "V_rank",
        "A_rank"
    )
}

/// One table line for a row (the parameters last: their width varies).
pub fn table_line(r: &BenchRow) -> String {
    format!(
        "{:<14} {:>7.1}% {:>7.3} {:>5} {:>9.2} {:>8.2} {:>8.2} {:>8.2} {:>6} {:>8.1} {:>6} {:>6}  {}",
        r.system,
        100.0 * r.success_rate,
        r.mu,
        r.iterations,
        r.train_seconds,
        r.seconds_value,
        r.seconds_advantage,
        r.seconds_policy,
        format!("{:.2}", r.seconds_dynamics),
        r.act_us,
        r.value_rank,
        r.advantage_rank,
        if r.params.is_empty() { "-" } else { &r.params },
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TtpiConfig;

    #[test]
    fn cases_are_valid_settings_and_selectable() {
        for c in CASES {
            let pairs = parse_sets(c.sets).unwrap();
            let mut cfg = TtpiConfig::default();
            let rest = cfg.apply(&pairs).unwrap();
            worker::systems::build_system(c.system, &rest).unwrap();
        }
        assert_eq!(select(Some(&["hard-move".to_string()])).unwrap().len(), 6);
        for sys in [
            "point-mass",
            "point-mass-acc",
            "pendulum",
            "cart-pole",
            "pivoting",
            "pushing",
        ] {
            assert_eq!(select(Some(&[sys.to_string()])).unwrap().len(), 1, "{sys}");
        }
        // The pushing protocol runs the paper's 1000 episodes.
        let pushing = worker::systems::build_system("pushing", &Default::default()).unwrap();
        assert_eq!(pushing.episodes(), 1000);
        assert!(select(Some(&["nope".to_string()])).unwrap_err().contains("nope"));
        assert_eq!(select(None).unwrap().len(), CASES.len());
    }

    /// The machine line names the CPU, the threads and a SIMD path.
    #[test]
    fn the_machine_line_names_cpu_threads_and_simd() {
        let m = machine();
        let threads = format!(", {} threads, ", rayon::current_num_threads());
        assert!(m.contains(&threads), "{m}");
        assert!(
            ["avx512", "avx2", "portable"].iter().any(|s| m.ends_with(s)),
            "{m}"
        );
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        if cpuinfo.contains("model name") && cpuinfo.contains("cpu family") {
            assert!(m.contains("(family "), "{m}");
        }
    }
}
