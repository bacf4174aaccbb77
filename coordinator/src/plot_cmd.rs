//! `ttpi plot`: PNG figures of a policy file (value slice, rollouts, convergence).
//!
//! Written into one directory:
//! - `value.png`: V over the first two state variables on a 100 x 100 grid, the other
//!   state variables at the middle of their grids;
//! - `rollouts.png`: rollouts from the protocol's first initial states (seed given), in
//!   the plane of the first two state variables, with the system's `obstacles` parameter
//!   drawn (radius plus `margin`: the collision region) when it has one and the origin
//!   marked as the goal when it lies in that plane's box; each rollout stops when the
//!   protocol's monitor ends its episode;
//! - `poses.png`, `poses_2.png` .. `poses_4.png` (pushing only): the slider outlines
//!   along each of the first four rollouts;
//! - `ranks.png` and `residual.png`: max TT ranks of V and A, and the relative value
//!   change (log scale), per iteration of the training history.

use std::path::{Path, PathBuf};

use tt::rng::Rng;
use tt::Grid;
use worker::systems::{build_system, registry};
use worker::{ParamValue, Params, System};

use crate::policy::GreedyPolicy;
use crate::policy_file::PolicyFile;
use crate::ttpi::acting_policy;

/// Points per axis of the value slice.
pub const SLICE_POINTS: usize = 100;

/// Pushing: rollouts drawn as slider poses, one figure each.
pub const POSE_FIGURES: usize = 4;

/// `n` increasing sample points covering a grid: its nodes if discrete, else `n` points
/// evenly over the interval (a periodic one without its wrap point). O(n).
fn axis_points(g: &Grid, n: usize) -> Vec<f64> {
    match g {
        Grid::Discrete { values } => {
            let mut v = values.clone();
            v.sort_by(f64::total_cmp);
            v
        }
        Grid::Uniform { lo, hi, .. } => (0..n)
            .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
            .collect(),
        Grid::Periodic { lo, hi, .. } => (0..n).map(|i| lo + (hi - lo) * i as f64 / n as f64).collect(),
    }
}

/// The middle of a grid: the middle node of a discrete grid, else the interval's centre.
fn middle(g: &Grid) -> f64 {
    match g {
        Grid::Discrete { .. } => g.node((g.len() - 1) / 2),
        _ => {
            let (lo, hi) = g.bounds();
            (lo + hi) / 2.0
        }
    }
}

/// The system's `obstacles` parameter as `(cx, cy, r)` circles, when it has one, each
/// radius grown by the `margin` parameter when there is one: the drawn disc is the region
/// the protocol counts as a collision.
fn obstacles(f: &PolicyFile) -> Vec<(f64, f64, f64)> {
    let Some(info) = registry().into_iter().find(|i| i.name == f.system) else {
        return vec![];
    };
    match Params::resolve(&(info.specs)(), &f.params) {
        Ok(p) => {
            let margin = match p.values.get("margin") {
                Some(ParamValue::Float(m)) => *m,
                _ => 0.0,
            };
            match p.values.get("obstacles") {
                Some(ParamValue::List(v)) => v.chunks_exact(3).map(|c| (c[0], c[1], c[2] + margin)).collect(),
                _ => vec![],
            }
        }
        Err(_) => vec![],
    }
}

/// Rollouts of `count` protocol initial states (drawn from `Rng::new(seed)` in episode
/// order, as `evaluate` does), stepped in lock-step with one batched policy call per
/// step; each is cut where its monitor ends the episode, else at the horizon.
/// Cost: horizon x (policy call + step) on `count` states.
fn rollouts(
    sys: &dyn System,
    policy: &GreedyPolicy,
    count: usize,
    seed: u64,
) -> Result<Vec<Vec<Vec<f64>>>, String> {
    let (ds, da) = (sys.state_dim(), sys.action_dim());
    let mut rng = Rng::new(seed);
    let mut states = Vec::with_capacity(count * ds);
    let mut monitors = Vec::with_capacity(count);
    let mut paths: Vec<Vec<Vec<f64>>> = Vec::with_capacity(count);
    for _ in 0..count {
        let s0 = sys.initial_state(&mut rng);
        monitors.push(sys.monitor(&s0));
        paths.push(vec![s0.clone()]);
        states.extend_from_slice(&s0);
    }
    let mut live = vec![true; count];
    let mut actions = vec![0.0; count * da];
    let mut next = vec![0.0; count * ds];
    let mut reward = vec![0.0; count];
    for _ in 0..sys.horizon() {
        if !live.iter().any(|&l| l) {
            break;
        }
        // Finished rollouts are stepped too (a batch of fixed shape); their steps are not kept.
        policy
            .act(sys, &states, &mut actions)
            .map_err(|e| format!("policy: {e}"))?;
        sys.step(&states, &actions, &mut next, &mut reward);
        for j in 0..count {
            if !live[j] {
                continue;
            }
            let (s, a, n) = (j * ds..(j + 1) * ds, j * da..(j + 1) * da, j * ds..(j + 1) * ds);
            let done = monitors[j].observe(&states[s], &actions[a], &next[n.clone()]);
            paths[j].push(next[n].to_vec());
            live[j] = !done;
        }
        std::mem::swap(&mut states, &mut next);
    }
    Ok(paths)
}

/// Writes the figures of policy file `f` into `dir` (created if missing) and returns their
/// paths. `count` rollouts from protocol seed `seed`. Errors are one line.
/// Cost: a 100 x 100 value evaluation, `count` rollouts of at most the horizon, and PNG
/// encoding of each figure.
pub fn plot_policy(f: &PolicyFile, dir: &Path, count: usize, seed: u64) -> Result<Vec<PathBuf>, String> {
    let sys = build_system(&f.system, &f.params).map_err(|e| e.to_string())?;
    let (ds, names) = (sys.state_dim(), sys.variable_names());
    if ds < 2 {
        return Err(format!("system '{}' has fewer than 2 state variables", f.system));
    }
    if dir.exists() && !dir.is_dir() {
        return Err(format!("{} exists and is not a directory", dir.display()));
    }
    std::fs::create_dir_all(dir).map_err(|e| format!("creating {}: {e}", dir.display()))?;
    let name = |k: usize| names.get(k).cloned().unwrap_or_else(|| format!("s{k}"));
    let perr = |e: plot::PlotError| e.to_string();
    let mut written = Vec::new();

    // (a) Value slice.
    let grids = &f.state.value.grids;
    let (xs, ys) = (
        axis_points(&grids[0], SLICE_POINTS),
        axis_points(&grids[1], SLICE_POINTS),
    );
    let mids: Vec<f64> = grids.iter().map(middle).collect();
    let mut pts = Vec::with_capacity(xs.len() * ys.len() * ds);
    for &y in &ys {
        for &x in &xs {
            pts.push(x);
            pts.push(y);
            pts.extend_from_slice(&mids[2..]);
        }
    }
    let mut values = vec![0.0; xs.len() * ys.len()];
    f.state
        .value
        .eval_batch(&pts, &mut values)
        .map_err(|e| format!("evaluating the value function: {e}"))?;
    let fixed: Vec<String> = (2..ds).map(|k| format!("{}={:.3}", name(k), mids[k])).collect();
    let title = if fixed.is_empty() {
        format!("{}: value V", f.system)
    } else {
        format!("{}: value V at {}", f.system, fixed.join(", "))
    };
    let p = dir.join("value.png");
    plot::heatmap(&p, &title, &name(0), &name(1), &xs, &ys, &values).map_err(perr)?;
    written.push(p);

    // (b) Rollouts.
    if count > 0 {
        let policy = acting_policy(&f.state, sys.as_ref(), &f.config)?;
        let paths = rollouts(sys.as_ref(), &policy, count, seed)?;
        let planar: Vec<Vec<(f64, f64)>> = paths
            .iter()
            .map(|p| p.iter().map(|s| (s[0], s[1])).collect())
            .collect();
        let (b0, b1) = (grids[0].bounds(), grids[1].bounds());
        let goal = (b0.0 <= 0.0 && 0.0 <= b0.1 && b1.0 <= 0.0 && 0.0 <= b1.1).then_some((0.0, 0.0));
        let title = format!("{}: {count} rollouts (seed {seed})", f.system);
        let p = dir.join("rollouts.png");
        plot::trajectories(&p, &title, &name(0), &name(1), &planar, &obstacles(f), goal, None)
            .map_err(perr)?;
        written.push(p);
        if f.system == "pushing" {
            // One figure per rollout (the first POSE_FIGURES): outlines of several rollouts
            // in one frame would overlap into a blot.
            for (k, path) in paths.iter().take(POSE_FIGURES).enumerate() {
                let poses: Vec<(f64, f64, f64)> = path.iter().map(|s| (s[0], s[1], s[2])).collect();
                let p = if k == 0 {
                    dir.join("poses.png")
                } else {
                    dir.join(format!("poses_{}.png", k + 1))
                };
                let title = format!("pushing: slider poses along rollout {}", k + 1);
                plot::poses(
                    &p,
                    &title,
                    &poses,
                    worker::systems::pushing::R_S,
                    Some((0.0, 0.0, 0.0)),
                )
                .map_err(perr)?;
                written.push(p);
            }
        }
    }

    // (c) Convergence.
    let h = &f.state.history;
    if !h.is_empty() {
        let at = |g: &dyn Fn(&crate::ttpi::IterationRecord) -> f64| -> Vec<(f64, f64)> {
            h.iter().map(|r| (r.iteration as f64, g(r))).collect()
        };
        let max = |v: &[usize]| v.iter().copied().max().unwrap_or(1) as f64;
        let lines = [
            ("max rank of V", at(&|r| max(&r.value_ranks))),
            ("max rank of A", at(&|r| max(&r.advantage_ranks))),
        ];
        let p = dir.join("ranks.png");
        plot::series(&p, &format!("{}: TT ranks", f.system), "iteration", &lines, false).map_err(perr)?;
        written.push(p);
        let lines = [("||V_k - V_k-1|| / ||V_k-1||", at(&|r| r.residual))];
        let p = dir.join("residual.png");
        plot::series(
            &p,
            &format!("{}: value change", f.system),
            "iteration",
            &lines,
            true,
        )
        .map_err(perr)?;
        written.push(p);
    }
    Ok(written)
}
