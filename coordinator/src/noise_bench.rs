//! `ttpi bench --stochastic`: the deterministic policy (trained on the nominal model)
//! against the stochastic one (trained on the expectation over the noise, paper 2.9),
//! both evaluated under the same noise.
//!
//! Per case, the deterministic policy trains with the case's system parameters alone
//! (noise off), the stochastic one with the noise parameters added and `stochastic=true`,
//! both with the system's training defaults. Both are evaluated on the noisy system with
//! the same seed, so episode `e` starts from the same state and draws the same noise
//! sequence for both ([`worker::rollout::evaluate`]); the return is therefore compared
//! episode by episode (a paired difference), whose standard error is far smaller than that
//! of either mean when the two policies behave alike.
//!
//! Measured (release, 2 loaded cores, 1000 episodes, seed 0; return diff = stoch - det
//! with its paired standard error): hard-move(8) fail_prob 0.1/0.2/0.3: +1.1e-5 +- 0.8e-5,
//! +4.8e-5 +- 0.7e-5, +8.9e-5 +- 1.0e-5 (stochastic better, growing with p), but mu lower
//! (0.922/0.906/0.894 vs 0.934/0.927/0.922); hard-move(4) fail_prob 0.1/0.2/0.3: -2.1e-5,
//! -4.3e-5, -2.0e-4 (each > 10 se: deterministic better), mu lower too; point-mass
//! gust_prob 0.2: -0.08 +- 0.04 (collision steps per episode 0.30 vs 0.08), 0.3: +0.05 +- 0.02, 0.5:
//! -0.51 +- 0.04 (but success 98.9 % vs 97.7 %, collision steps 0.13 vs 0.19). All
//! differences are below 0.1 % of the return: the expectation adds little the nominal
//! policy lacks (see the interpolation caveat in [`crate::stochastic`]). Session 15 (hard-move's
//! advantage crosses with one rook pass; the table's rounding): hard-move(8) +1e-5 +- 1e-5,
//! +5e-5 +- 1e-5, +1.0e-4 +- 1e-5, mu 0.927/0.902/0.894 vs 0.937/0.930/0.924; hard-move(4)
//! -2e-5, -5e-5, -5e-5 (se below 1e-5), mu 0.781/0.764/0.758 vs 0.800/0.796/0.794.

use serde::Serialize;
use worker::rollout::EvalReport;
use worker::System;

use crate::policy::GreedyPolicy;
use crate::run::{evaluate_policy, parse_sets, Run};

/// One comparison: a system, its nominal parameters and the noise parameters.
#[derive(Clone, Copy, Debug)]
pub struct NoiseCase {
    pub system: &'static str,
    /// `key=value` system parameters of both trainings.
    pub sets: &'static [&'static str],
    /// `key=value` noise parameters: of the stochastic training and of both evaluations.
    pub noise: &'static [&'static str],
}

/// The comparison cases, in report order: hard-move with actuator failures, point-mass
/// with gusts (default `gust_speed`).
pub const NOISE_CASES: &[NoiseCase] = &[
    NoiseCase {
        system: "hard-move",
        sets: &["actuators=4"],
        noise: &["fail_prob=0.1"],
    },
    NoiseCase {
        system: "hard-move",
        sets: &["actuators=4"],
        noise: &["fail_prob=0.2"],
    },
    NoiseCase {
        system: "hard-move",
        sets: &["actuators=4"],
        noise: &["fail_prob=0.3"],
    },
    NoiseCase {
        system: "hard-move",
        sets: &["actuators=8"],
        noise: &["fail_prob=0.1"],
    },
    NoiseCase {
        system: "hard-move",
        sets: &["actuators=8"],
        noise: &["fail_prob=0.2"],
    },
    NoiseCase {
        system: "hard-move",
        sets: &["actuators=8"],
        noise: &["fail_prob=0.3"],
    },
    NoiseCase {
        system: "point-mass",
        sets: &[],
        noise: &["gust_prob=0.2"],
    },
    NoiseCase {
        system: "point-mass",
        sets: &[],
        noise: &["gust_prob=0.3"],
    },
    NoiseCase {
        system: "point-mass",
        sets: &[],
        noise: &["gust_prob=0.5"],
    },
];

impl NoiseCase {
    /// `system sets... | noise...`, the text `--case` filters match. O(sets).
    pub fn label(&self) -> String {
        let mut s = self.system.to_string();
        for p in self.sets {
            s.push(' ');
            s.push_str(p);
        }
        s.push_str(" |");
        for p in self.noise {
            s.push(' ');
            s.push_str(p);
        }
        s
    }
}

/// The cases whose system is in `systems` (all when None) and whose label contains every
/// string of `filters`; an unknown system, or nothing selected, is an error.
pub fn select(systems: Option<&[String]>, filters: &[String]) -> Result<Vec<NoiseCase>, String> {
    if let Some(names) = systems {
        if let Some(n) = names
            .iter()
            .find(|n| !NOISE_CASES.iter().any(|c| c.system == n.as_str()))
        {
            return Err(format!(
                "no noise case for system '{n}' (cases: hard-move, point-mass)"
            ));
        }
    }
    let picked: Vec<NoiseCase> = NOISE_CASES
        .iter()
        .filter(|c| systems.is_none_or(|ns| ns.iter().any(|n| n == c.system)))
        .filter(|c| {
            let l = c.label();
            filters.iter().all(|f| l.contains(f.as_str()))
        })
        .copied()
        .collect();
    if picked.is_empty() {
        return Err(format!("no noise case matches --case {}", filters.join(" ")));
    }
    Ok(picked)
}

/// One policy's evaluation under the noise.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PolicyFigures {
    pub success_rate: f64,
    /// Mean mu over the successful episodes.
    pub mu: f64,
    /// Mean discounted return over the episodes, and its standard error.
    pub return_mean: f64,
    pub return_se: f64,
    /// Mean number of steps per episode spent inside an obstacle (`collision_steps`),
    /// where the system reports it.
    pub collision_steps: Option<f64>,
    pub iterations: usize,
    /// Training wall time (s), one run.
    pub train_seconds: f64,
}

/// One row of the comparison.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct NoiseRow {
    pub system: String,
    /// The nominal system parameters (`key=value`), as resolved by the deterministic run.
    pub params: String,
    /// The noise parameters (`key=value`).
    pub noise: String,
    pub episodes: usize,
    pub seed: u64,
    /// The policy trained on the nominal model.
    pub deterministic: PolicyFigures,
    /// The policy trained on the expectation over the noise.
    pub stochastic: PolicyFigures,
    /// Mean over episodes of `return(stochastic) - return(deterministic)`, and its
    /// standard error (episodes are paired: same initial state and noise draws).
    pub return_diff: f64,
    pub return_diff_se: f64,
}

/// Mean and standard error of the mean (sample standard deviation / sqrt(n); 0 for
/// fewer than 2 values). O(n).
pub fn mean_se(x: &[f64]) -> (f64, f64) {
    let n = x.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = x.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, 0.0);
    }
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1) as f64;
    (mean, (var / n as f64).sqrt())
}

/// Every episode's value of the extra `key`, in episode order; an error if an episode
/// lacks it. O(episodes).
pub fn per_episode(rep: &EvalReport, key: &str) -> Result<Vec<f64>, String> {
    rep.outcomes
        .iter()
        .enumerate()
        .map(|(e, o)| {
            o.extras
                .get(key)
                .copied()
                .ok_or_else(|| format!("episode {e} has no '{key}'"))
        })
        .collect()
}

/// Mean and standard error of `b - a` for the extra `key`, episode by episode. Errors if
/// the reports have different episode counts (they would not be paired). O(episodes).
pub fn paired_diff(a: &EvalReport, b: &EvalReport, key: &str) -> Result<(f64, f64), String> {
    if a.episodes != b.episodes {
        return Err(format!(
            "paired difference of reports with {} and {} episodes",
            a.episodes, b.episodes
        ));
    }
    let (xa, xb) = (per_episode(a, key)?, per_episode(b, key)?);
    let d: Vec<f64> = xb.iter().zip(&xa).map(|(b, a)| b - a).collect();
    Ok(mean_se(&d))
}

/// The figures of one evaluation with its training's iterations and seconds.
fn figures(rep: &EvalReport, iterations: usize, train_seconds: f64) -> Result<PolicyFigures, String> {
    let (return_mean, return_se) = mean_se(&per_episode(rep, "return")?);
    Ok(PolicyFigures {
        success_rate: rep.success_rate,
        mu: rep.mu,
        return_mean,
        return_se,
        collision_steps: rep.extras.get("collision_steps").copied(),
        iterations,
        train_seconds,
    })
}

/// Trains one policy for `system` with `pairs`; returns the run, the policy's advantage
/// state, its iteration count and the training seconds.
fn train(
    system: &str,
    pairs: &std::collections::BTreeMap<String, String>,
) -> Result<(Run, crate::ttpi::TrainState, f64), String> {
    let mut run = Run::prepare(system, pairs, None, None)?;
    let (st, secs) = run.train(&mut |_, _, _| Ok(()))?;
    Ok((run, st, secs))
}

/// The greedy policy of `st` (trained by `run`) acting on `sys`, which must have the
/// run's grids. O(policy setup).
fn policy_on(run: &Run, st: &crate::ttpi::TrainState, sys: &dyn System) -> Result<GreedyPolicy, String> {
    let mut grids = sys.state_grids();
    grids.extend(sys.action_grids());
    if grids != st.advantage.grids {
        return Err(format!(
            "{}: the noise parameters change the grids; the policies cannot be compared",
            run.system
        ));
    }
    GreedyPolicy::new(&st.advantage, sys, &run.cfg.policy_options()).map_err(|e| e.to_string())
}

/// Trains both policies of `case` (with the `key=value` strings of `extra` after the
/// case's settings, for both) and evaluates them under the noise on `episodes` episodes
/// with `seed`. Cost: two trainings and two evaluations.
pub fn run_noise_case(
    case: &NoiseCase,
    episodes: usize,
    seed: u64,
    extra: &[String],
) -> Result<NoiseRow, String> {
    let mut nominal = parse_sets(case.sets)?;
    nominal.extend(parse_sets(extra)?);
    let noise = parse_sets(case.noise)?;
    if nominal.contains_key("stochastic") {
        return Err("bench --stochastic sets 'stochastic' itself; drop it from --set".into());
    }
    let mut noisy = nominal.clone();
    noisy.extend(noise.clone());
    noisy.insert("stochastic".into(), "true".into());
    let (det_run, det, det_secs) = train(case.system, &nominal)?;
    let (sto_run, sto, sto_secs) = train(case.system, &noisy)?;
    // The stochastic run's system is the noisy one: both policies act on it.
    let sys = sto_run.sys.as_ref();
    if sys.noise_dim() == 0 {
        return Err(format!(
            "{}: the case's noise parameters add no noise",
            case.label()
        ));
    }
    let det_rep = evaluate_policy(sys, Some(&policy_on(&det_run, &det, sys)?), episodes, seed)?;
    let sto_rep = evaluate_policy(sys, Some(&policy_on(&sto_run, &sto, sys)?), episodes, seed)?;
    let (return_diff, return_diff_se) = paired_diff(&det_rep, &sto_rep, "return")?;
    let kv = |m: &std::collections::BTreeMap<String, String>| {
        m.iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    Ok(NoiseRow {
        system: case.system.to_string(),
        params: kv(&det_run.params),
        noise: kv(&noise),
        episodes,
        seed,
        deterministic: figures(&det_rep, det.history.len(), det_secs)?,
        stochastic: figures(&sto_rep, sto.history.len(), sto_secs)?,
        return_diff,
        return_diff_se,
    })
}

/// The table header line.
pub fn header() -> String {
    format!(
        "{:<14} {:<15} {:<6} {:>8} {:>6} {:>20} {:>6} {:>6} {:>20} {:>8}  params",
        "system",
        "noise",
        "policy",
        "success",
        "mu",
        "return (+- se)",
        "coll",
        "iters",
        "diff s-d (+- se)",
        "train_s"
    )
}

/// Two table lines for a row: the deterministic policy, then the stochastic one with the
/// paired difference (the parameters last: their width varies).
pub fn table_lines(r: &NoiseRow) -> [String; 2] {
    let line = |name: &str, f: &PolicyFigures, diff: String| {
        format!(
            "{:<14} {:<15} {:<6} {:>7.1}% {:>6.3} {:>20} {:>6} {:>6} {:>20} {:>8.2}  {}",
            r.system,
            r.noise,
            name,
            100.0 * f.success_rate,
            f.mu,
            format!("{:.5} +- {:.5}", f.return_mean, f.return_se),
            f.collision_steps.map_or("-".to_string(), |c| format!("{c:.3}")),
            f.iterations,
            diff,
            f.train_seconds,
            if r.params.is_empty() { "-" } else { &r.params },
        )
    };
    [
        line("det", &r.deterministic, "-".into()),
        line(
            "stoch",
            &r.stochastic,
            format!("{:+.5} +- {:.5}", r.return_diff, r.return_diff_se),
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::TtpiConfig;

    #[test]
    fn cases_are_valid_noisy_settings_and_selectable() {
        for c in NOISE_CASES {
            let mut pairs = parse_sets(c.sets).unwrap();
            let mut cfg = TtpiConfig::default();
            let rest = cfg.apply(&pairs).unwrap();
            let nominal = worker::systems::build_system(c.system, &rest).unwrap();
            assert_eq!(nominal.noise_dim(), 0, "{}", c.label());
            pairs.extend(parse_sets(c.noise).unwrap());
            let noisy = worker::systems::build_system(c.system, &pairs).unwrap();
            assert!(noisy.noise_dim() > 0, "{}", c.label());
            assert_eq!(nominal.state_grids(), noisy.state_grids(), "{}", c.label());
        }
        assert_eq!(select(Some(&["hard-move".into()]), &[]).unwrap().len(), 6);
        let one = select(None, &["actuators=8".into(), "fail_prob=0.2".into()]).unwrap();
        assert_eq!(one.len(), 1);
        assert_eq!(one[0].label(), "hard-move actuators=8 | fail_prob=0.2");
        assert_eq!(select(None, &["gust_prob".into()]).unwrap().len(), 3);
        assert!(select(Some(&["pendulum".into()]), &[])
            .unwrap_err()
            .contains("pendulum"));
        assert!(select(None, &["nope".into()]).unwrap_err().contains("nope"));
    }

    /// hard-move(3) on a 12-node grid, 3 iterations: a few seconds in a debug build.
    const SMALL: &[&str] = &[
        "actuators=3",
        "state_nodes=12",
        "acc_nodes=7",
        "holdout=50",
        "max_iterations=3",
    ];

    #[test]
    fn episodes_are_paired_and_the_row_is_the_two_evaluations() {
        let extra: Vec<String> = SMALL.iter().map(|s| s.to_string()).collect();
        let case = select(None, &["actuators=4".into(), "fail_prob=0.2".into()]).unwrap()[0];
        let (episodes, seed) = (40, 3);
        let row = run_noise_case(&case, episodes, seed, &extra).unwrap();
        assert_eq!((row.episodes, row.seed), (episodes, seed));
        assert_eq!(row.noise, "fail_prob=0.2");
        assert!(row.params.contains("actuators=3") && !row.params.contains("fail_prob"));
        for f in [&row.deterministic, &row.stochastic] {
            assert!((0.0..=1.0).contains(&f.success_rate));
            assert!(f.iterations >= 1 && f.iterations <= 3 && f.train_seconds > 0.0);
            assert!(f.return_se > 0.0 && f.collision_steps.is_none());
        }
        let d = row.stochastic.return_mean - row.deterministic.return_mean;
        assert!((row.return_diff - d).abs() < 1e-12, "{} vs {d}", row.return_diff);
        let lines = table_lines(&row);
        assert!(lines[0].contains(" det ") && lines[0].contains("fail_prob=0.2"));
        assert!(lines[1].contains(" stoch ") && lines[1].matches("+-").count() == 2);
        assert!(header().contains("diff s-d"));

        // The deterministic row is its policy under the noise (not the nominal model),
        // and the same policy evaluated twice with one seed pairs to exactly 0.
        let mut nominal = parse_sets(case.sets).unwrap();
        nominal.extend(parse_sets(&extra).unwrap());
        let (run, st, _) = train(case.system, &nominal).unwrap();
        let mut noisy = run.params.clone();
        noisy.extend(parse_sets(case.noise).unwrap());
        let sys = worker::systems::build_system(case.system, &noisy).unwrap();
        let p = policy_on(&run, &st, sys.as_ref()).unwrap();
        let a = evaluate_policy(sys.as_ref(), Some(&p), episodes, seed).unwrap();
        let b = evaluate_policy(sys.as_ref(), Some(&p), episodes, seed).unwrap();
        assert_eq!(
            mean_se(&per_episode(&a, "return").unwrap()).0,
            row.deterministic.return_mean
        );
        assert_eq!(paired_diff(&a, &b, "return").unwrap(), (0.0, 0.0));
        let nominal_rep = evaluate_policy(run.sys.as_ref(), Some(&p), episodes, seed).unwrap();
        assert_ne!(
            paired_diff(&nominal_rep, &a, "return").unwrap().0,
            0.0,
            "noise changes returns"
        );
        let other = evaluate_policy(sys.as_ref(), Some(&p), episodes, seed + 1).unwrap();
        assert_ne!(
            paired_diff(&a, &other, "return").unwrap().0,
            0.0,
            "another seed, other episodes"
        );
        let short = evaluate_policy(sys.as_ref(), Some(&p), episodes - 1, seed).unwrap();
        assert!(paired_diff(&a, &short, "return")
            .unwrap_err()
            .contains("episodes"));
        assert!(per_episode(&a, "collision_steps")
            .unwrap_err()
            .contains("collision_steps"));
        let bad = ["stochastic=true".to_string()];
        assert!(run_noise_case(&case, 2, 0, &bad)
            .unwrap_err()
            .contains("stochastic"));
    }

    #[test]
    fn mean_and_standard_error() {
        assert_eq!(mean_se(&[]), (0.0, 0.0));
        assert_eq!(mean_se(&[2.0]), (2.0, 0.0));
        // Sample sd of (1, 2, 3, 4) is sqrt(5/3); se = sqrt(5/3 / 4).
        let (m, se) = mean_se(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((se - (5.0f64 / 12.0).sqrt()).abs() < 1e-15);
    }
}
