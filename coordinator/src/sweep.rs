//! Parameter sweeps: one training per point of a grid (`--grid actuators=2,4,8`, several
//! `--grid`s give their product), run concurrently (one thread per job; their kernels
//! share the rayon pool in process, or the worker pool remotely), one policy file and
//! report per job, and a summary table of success, mu, time and ranks.
//!
//! A job's policy is the one `ttpi train` writes for the same `--set` pairs: the same
//! configuration resolution, the same trainer, and kernels that give the same values
//! wherever they run.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::checkpoint::Checkpointer;
use crate::dispatch::Evaluator;
use crate::run::{evaluate_policy, Run};
use crate::ttpi::acting_policy;

/// The grid points of `--grid key=v1,v2,..` specs (cartesian product, keys in the order
/// given, values in the order given). Errors on a spec without `=` or values, or a key
/// given twice. O(product size).
pub fn grid_points(grid: &[String]) -> Result<Vec<BTreeMap<String, String>>, String> {
    let mut points = vec![BTreeMap::new()];
    for spec in grid {
        let (k, vs) = spec
            .split_once('=')
            .ok_or_else(|| format!("--grid '{spec}' is not of the form key=v1,v2,.."))?;
        let k = k.trim();
        let vs: Vec<&str> = vs.split(',').map(str::trim).filter(|v| !v.is_empty()).collect();
        if k.is_empty() || vs.is_empty() {
            return Err(format!("--grid '{spec}' needs a key and at least one value"));
        }
        if points[0].contains_key(k) {
            return Err(format!("--grid key '{k}' given twice"));
        }
        points = points
            .into_iter()
            .flat_map(|p| {
                vs.iter().map(move |v| {
                    let mut q = p.clone();
                    q.insert(k.to_string(), v.to_string());
                    q
                })
            })
            .collect();
    }
    Ok(points)
}

/// The file stem of a job: `system` then `key-value` per grid key, `_`-separated, with
/// characters unsafe in file names replaced.
pub fn job_name(system: &str, point: &BTreeMap<String, String>) -> String {
    let mut s = system.to_string();
    for (k, v) in point {
        s.push('_');
        s.push_str(k);
        s.push('-');
        s.push_str(v);
    }
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// One row of the summary.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct SweepRow {
    pub name: String,
    /// The grid point of this job.
    pub point: BTreeMap<String, String>,
    pub policy: PathBuf,
    pub iterations: usize,
    pub train_seconds: f64,
    pub success_rate: Option<f64>,
    pub mu: Option<f64>,
    pub value_rank: usize,
    pub advantage_rank: usize,
    /// Why the job failed, when it did (other jobs go on).
    pub error: Option<String>,
}

/// Makes the evaluator of a prepared run (None: in process).
pub type EvalFactory<'a> = dyn Fn(&Run) -> Result<Option<Box<dyn Evaluator>>, String> + Sync + 'a;

/// Runs every job of the sweep concurrently and returns the rows in grid order. `set`:
/// pairs applied to every job before its grid point; `config`: TOML text as for `ttpi
/// train --config`. Each job writes `<out_dir>/<name>.json` and its report, then is
/// evaluated on `episodes` episodes (None: the system's; 0: skip); `checkpoint_every`:
/// seconds between a job's checkpoints (see [`crate::checkpoint`]). Cost: the trainings.
#[allow(clippy::too_many_arguments)]
pub fn run_sweep(
    system: &str,
    points: &[BTreeMap<String, String>],
    set: &BTreeMap<String, String>,
    config: Option<&str>,
    out_dir: &Path,
    episodes: Option<usize>,
    checkpoint_every: f64,
    make_eval: &EvalFactory<'_>,
) -> Result<Vec<SweepRow>, String> {
    std::fs::create_dir_all(out_dir).map_err(|e| format!("creating {}: {e}", out_dir.display()))?;
    let rows = std::thread::scope(|scope| {
        let handles: Vec<_> = points
            .iter()
            .map(|p| {
                scope.spawn(move || {
                    let name = job_name(system, p);
                    let path = out_dir.join(format!("{name}.json"));
                    let mut row = SweepRow {
                        name: name.clone(),
                        point: p.clone(),
                        policy: path.clone(),
                        iterations: 0,
                        train_seconds: 0.0,
                        success_rate: None,
                        mu: None,
                        value_rank: 0,
                        advantage_rank: 0,
                        error: None,
                    };
                    if let Err(e) = one_job(
                        system,
                        p,
                        set,
                        config,
                        &path,
                        episodes,
                        checkpoint_every,
                        make_eval,
                        &mut row,
                    ) {
                        tracing::warn!(job = %name, "sweep job failed: {e}");
                        row.error = Some(e);
                    }
                    row
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().map_err(|_| "a sweep job panicked".to_string()))
            .collect::<Result<Vec<_>, _>>()
    })?;
    Ok(rows)
}

#[allow(clippy::too_many_arguments)]
fn one_job(
    system: &str,
    point: &BTreeMap<String, String>,
    set: &BTreeMap<String, String>,
    config: Option<&str>,
    path: &Path,
    episodes: Option<usize>,
    checkpoint_every: f64,
    make_eval: &EvalFactory<'_>,
    row: &mut SweepRow,
) -> Result<(), String> {
    let mut pairs = set.clone();
    pairs.extend(point.iter().map(|(k, v)| (k.clone(), v.clone())));
    let mut run = Run::prepare(system, &pairs, config, None)?;
    let checkpoints = Checkpointer::new(&run, path, checkpoint_every)?;
    let eval = make_eval(&run)?;
    let t0 = Instant::now();
    let (st, secs) = run.train_with(eval, &mut |_, st, secs| {
        tracing::info!(job = %row.name, iteration = st.history.len(), "sweep iteration done");
        checkpoints.iteration(st, secs)
    })?;
    checkpoints.finish(&st, secs)?;
    row.iterations = st.history.len();
    row.train_seconds = t0.elapsed().as_secs_f64();
    row.value_rank = st.value.tt.ranks().into_iter().max().unwrap_or(1);
    row.advantage_rank = st.advantage.tt.ranks().into_iter().max().unwrap_or(1);
    let sys = run.sys.as_ref();
    let n = episodes.unwrap_or(sys.episodes());
    if n > 0 {
        let policy = acting_policy(&st, sys, &run.cfg)?;
        let rep = evaluate_policy(sys, Some(&policy), n, 0)?;
        row.success_rate = Some(rep.success_rate);
        row.mu = Some(rep.mu);
    }
    Ok(())
}

/// The summary as a text table, one line per job.
pub fn table(rows: &[SweepRow]) -> String {
    let mut s = format!(
        "{:<36} {:>5} {:>9} {:>9} {:>8} {:>7} {:>7}\n",
        "job", "iters", "time (s)", "success", "mu", "V rank", "A rank"
    );
    for r in rows {
        let opt = |v: Option<f64>, pct: bool| match v {
            Some(x) if pct => format!("{:.1}%", 100.0 * x),
            Some(x) => format!("{x:.3}"),
            None => "-".into(),
        };
        s.push_str(&format!(
            "{:<36} {:>5} {:>9.1} {:>9} {:>8} {:>7} {:>7}",
            r.name,
            r.iterations,
            r.train_seconds,
            opt(r.success_rate, true),
            opt(r.mu, false),
            r.value_rank,
            r.advantage_rank
        ));
        if let Some(e) = &r.error {
            s.push_str(&format!("  FAILED: {e}"));
        }
        s.push('\n');
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_the_product_in_order() {
        let g = grid_points(&["actuators=2,4".into(), "state_nodes=8, 16".into()]).unwrap();
        let pts: Vec<(String, String)> = g
            .iter()
            .map(|p| (p["actuators"].clone(), p["state_nodes"].clone()))
            .collect();
        assert_eq!(
            pts,
            [("2", "8"), ("2", "16"), ("4", "8"), ("4", "16")].map(|(a, b)| (a.to_string(), b.to_string()))
        );
        assert_eq!(
            job_name("hard-move", &g[1]),
            "hard-move_actuators-2_state_nodes-16"
        );
        assert!(grid_points(&["actuators".into()]).is_err());
        assert!(grid_points(&["actuators=".into()]).is_err());
        assert!(grid_points(&["a=1".into(), "a=2".into()]).is_err());
        assert_eq!(grid_points(&[]).unwrap().len(), 1);
    }
}
