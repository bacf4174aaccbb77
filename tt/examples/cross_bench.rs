//! Cross-approximation benchmark on the functions of `shared/bench/cross-functions.json`.
//!
//! Run: `cargo run --release -p tt --example cross_bench [-- [--seeds N] [--only NAME]
//! [path/to/cross-functions.json]]` (or set `CROSS_FUNCTIONS`; default
//! `../shared/bench/cross-functions.json` relative to the workspace root). Every function
//! runs with cross seeds `0..N` (default 8): one line per seed, then the worst case.
//! `ERROR_SEARCH=K` (and `ERROR_SEARCH_CYCLES`, `ERROR_SEARCH_GATE`, `ERROR_SEARCH_PROBES`) set the cross's
//! error search (`CrossOptions::error_search`: up to `K` climbs per search, default 4 with
//! 3,000 probes; `ERROR_SEARCH=0 ERROR_SEARCH_PROBES=0` is the cross without it); `ROOK_PASSES`,
//! `GROWTH_DIVISOR` (4: the rank growth before session 19),
//! `PIVOT_MARGIN`, `MID_SWEEP_STOP=0` (off) and `BOND_ORDER=even-odd` override those options, `ANCHORED_WIDTH`
//! TTGO's (0: off), `QUADEXP_TOL` the
//! quadexp tolerance (1e-3, the target's error). JSON keys used: `grid_points_per_dim`, and per entry of `functions`:
//! `d`, `lo`, `hi`, `kind` (`gmm` | `ackley` | `rosenbrock` | `sines` | `quadexp`), and for
//! `gmm` also `mu` (K x d), `s2` (K), `w` (K), for `quadexp` `P` (d x d). Only the formulas
//! are written here.
//!
//! Per function: unique evaluations, wall time of the cross call, max rank, termination,
//! relative L2 error on 10,000 random grid points (fixed seed), TTGO extrema (wired in by
//! the lead) and reference extrema from a coordinate search on the true function, made
//! exact where a bound allows it (ackley's minimum, quadexp's maximum).

use std::time::Instant;

use serde_json::Value;
use tt::cross::{cross, BondOrder, CrossOptions};
use tt::rng::Rng;
use tt::ttgo::{maximize_from, minimize_from, TtgoOptions};
use tt::TensorTrain;

/// A benchmark function on the grid, with every per-coordinate factor precomputed so that a
/// point costs O(d) (O(K d) for mixtures).
enum Bench {
    /// `sum_k w_k prod_j g[k][j][i_j]`, `g = exp(-(x - mu)^2 / (2 s2 d))`.
    Gmm { w: Vec<f64>, g: Vec<Vec<Vec<f64>>> },
    /// Tables of `x^2` and `cos(2 pi x)` per grid node.
    Ackley { sq: Vec<f64>, cs: Vec<f64> },
    /// Grid nodes.
    Rosen { x: Vec<f64> },
    /// Table of `sin(x)`.
    Sines { s: Vec<f64> },
    /// `exp(-0.5 x^T P x)`, grid nodes `x` and the `d x d` matrix `P` (row-major).
    QuadExp { x: Vec<f64>, p: Vec<f64> },
}

impl Bench {
    fn from_json(v: &Value, n: usize) -> Result<(Bench, usize), String> {
        let num = |k: &str| v[k].as_f64().ok_or(format!("missing number `{k}`"));
        let d = v["d"].as_u64().ok_or("missing `d`")? as usize;
        let (lo, hi) = (num("lo")?, num("hi")?);
        let x: Vec<f64> = (0..n)
            .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
            .collect();
        let vecf = |a: &Value| -> Result<Vec<f64>, String> {
            a.as_array()
                .ok_or("expected an array")?
                .iter()
                .map(|t| t.as_f64().ok_or("expected a number".to_string()))
                .collect()
        };
        let b = match v["kind"].as_str().ok_or("missing `kind`")? {
            "gmm" => {
                let w = vecf(&v["w"])?;
                let s2 = vecf(&v["s2"])?;
                let mu: Vec<Vec<f64>> = v["mu"]
                    .as_array()
                    .ok_or("missing `mu`")?
                    .iter()
                    .map(vecf)
                    .collect::<Result<_, _>>()?;
                let g = (0..w.len())
                    .map(|k| {
                        (0..d)
                            .map(|j| {
                                x.iter()
                                    .map(|&xi| (-(xi - mu[k][j]).powi(2) / (2.0 * s2[k] * d as f64)).exp())
                                    .collect()
                            })
                            .collect()
                    })
                    .collect();
                Bench::Gmm { w, g }
            }
            "ackley" => Bench::Ackley {
                sq: x.iter().map(|v| v * v).collect(),
                cs: x.iter().map(|v| (2.0 * std::f64::consts::PI * v).cos()).collect(),
            },
            "rosenbrock" => Bench::Rosen { x },
            "sines" => Bench::Sines {
                s: x.iter().map(|v| v.sin()).collect(),
            },
            "quadexp" => {
                let p: Vec<f64> = v["P"]
                    .as_array()
                    .ok_or("missing `P`")?
                    .iter()
                    .map(vecf)
                    .collect::<Result<Vec<_>, _>>()?
                    .concat();
                if p.len() != d * d {
                    return Err(format!("`P` has {} entries, not d^2 = {}", p.len(), d * d));
                }
                Bench::QuadExp { x, p }
            }
            k => return Err(format!("unknown kind `{k}`")),
        };
        Ok((b, d))
    }

    #[inline]
    fn eval(&self, p: &[u32]) -> f64 {
        match self {
            Bench::Gmm { w, g } => w
                .iter()
                .zip(g)
                .map(|(wk, gk)| wk * p.iter().zip(gk).map(|(&i, t)| t[i as usize]).product::<f64>())
                .sum(),
            Bench::Ackley { sq, cs } => {
                let d = p.len() as f64;
                let (s, c) = p
                    .iter()
                    .fold((0.0, 0.0), |(s, c), &i| (s + sq[i as usize], c + cs[i as usize]));
                -20.0 * (-0.2 * (s / d).sqrt()).exp() - (c / d).exp() + 20.0 + std::f64::consts::E
            }
            Bench::Rosen { x } => p
                .windows(2)
                .map(|w| {
                    let (a, b) = (x[w[0] as usize], x[w[1] as usize]);
                    100.0 * (b - a * a).powi(2) + (1.0 - a).powi(2)
                })
                .sum(),
            Bench::Sines { s } => p.iter().map(|&i| s[i as usize]).sum(),
            Bench::QuadExp { x, p: m } => {
                let d = p.len();
                let mut q = 0.0;
                for (a, &i) in p.iter().enumerate() {
                    let xa = x[i as usize];
                    let row: f64 = p
                        .iter()
                        .enumerate()
                        .map(|(b, &j)| m[a * d + b] * x[j as usize])
                        .sum();
                    q += xa * row;
                }
                (-0.5 * q).exp()
            }
        }
    }
}

/// TTGO max and min of the built TT (default options: beam 20, peak priority, three
/// refinement passes; also refined from `starts`, the cross's pivots), each scored by the TRUE function at the index TTGO returned, and
/// the wall time of the two searches in milliseconds.
fn ttgo_extrema(
    tt: &TensorTrain,
    b: &Bench,
    starts: &[Vec<usize>],
) -> Result<(f64, f64, f64), Box<dyn std::error::Error>> {
    let opts = TtgoOptions {
        anchored_width: env_or("ANCHORED_WIDTH", TtgoOptions::default().anchored_width),
        ..TtgoOptions::default()
    };
    let t0 = Instant::now();
    let hi = maximize_from(tt, &opts, starts)?;
    let lo = minimize_from(tt, &opts, starts)?;
    let ms = 1e3 * t0.elapsed().as_secs_f64() / 2.0;
    let idx = |o: &tt::ttgo::Optimum| o.index.iter().map(|&i| i as u32).collect::<Vec<u32>>();
    Ok((b.eval(&idx(&hi)), b.eval(&idx(&lo)), ms))
}

/// Cyclic coordinate search for the max (`sign = 1`) or min (`sign = -1`) over the grid
/// from `start`; each variable in turn moves to its best of the `n` nodes, until a full
/// cycle changes nothing.
fn coordinate_search_from(b: &Bench, n: usize, sign: f64, mut p: Vec<u32>) -> f64 {
    let mut cur = sign * b.eval(&p);
    loop {
        let mut changed = false;
        for k in 0..p.len() {
            let keep = p[k];
            let (mut bi, mut bv) = (keep, cur);
            for i in 0..n as u32 {
                p[k] = i;
                let v = sign * b.eval(&p);
                if v > bv {
                    (bi, bv) = (i, v);
                }
            }
            p[k] = bi;
            if bi != keep {
                changed = true;
                cur = bv;
            }
        }
        if !changed {
            return sign * cur;
        }
    }
}

/// Reference extrema of the true function: coordinate search from 20 random starts, and
/// (for mixtures) from each component's centre, from the node nearest a known optimum
/// (quadexp and ackley: 0; rosenbrock: 1).
/// A narrow component is invisible from random starts (needles6), so the centre starts
/// are what makes the reference reliable there.
fn reference_extrema(b: &Bench, v: &Value, d: usize, n: usize) -> (f64, f64) {
    let (lo, hi) = (v["lo"].as_f64().unwrap_or(-1.0), v["hi"].as_f64().unwrap_or(1.0));
    let node = |x: f64| {
        (((x - lo) / (hi - lo) * (n - 1) as f64)
            .round()
            .clamp(0.0, (n - 1) as f64)) as u32
    };
    let mut starts: Vec<Vec<u32>> = Vec::new();
    let mut rng = Rng::new(777);
    for _ in 0..20 {
        starts.push((0..d).map(|_| rng.below(n) as u32).collect());
    }
    if let Some(mu) = v["mu"].as_array() {
        for m in mu {
            if let Some(c) = m.as_array() {
                starts.push(c.iter().map(|x| node(x.as_f64().unwrap_or(0.0))).collect());
            }
        }
    }
    // The known optima: quadexp and ackley at 0, rosenbrock at 1 (the grid's nearest node).
    match b {
        Bench::QuadExp { .. } | Bench::Ackley { .. } => starts.push(vec![node(0.0); d]),
        Bench::Rosen { .. } => starts.push(vec![node(1.0); d]),
        _ => {}
    }
    let best = |sign: f64| {
        starts
            .iter()
            .map(|s| coordinate_search_from(b, n, sign, s.clone()))
            .fold(f64::NEG_INFINITY, |acc, x| acc.max(sign * x))
            * sign
    };
    let (mut top, mut bottom) = (best(1.0), best(-1.0));
    match b {
        Bench::Ackley { .. } => bottom = bottom.min(ackley_grid_min(b, d, n, lo, hi)),
        Bench::QuadExp { .. } => top = top.max(quadexp_grid_max(b, d, n, lo, hi)),
        _ => {}
    }
    (top, bottom)
}

/// The exact grid minimum of ackley: its value depends only on the multiset of `|x_i|`,
/// and a coordinate with `|x| > 5` alone makes `mean(x^2) >= 25 / d`, so `f >= 20 (1 -
/// exp(-0.2 sqrt(25 / d)))` (5.42 for d = 10), above the minimum found near 0 (3.39). So
/// every multiset of the nodes with `0 <= x <= 5` is tried (d = 10: 19,448 of them).
fn ackley_grid_min(b: &Bench, d: usize, n: usize, lo: f64, hi: f64) -> f64 {
    let x = |i: usize| lo + (hi - lo) * i as f64 / (n - 1) as f64;
    let types: Vec<u32> = (0..n)
        .filter(|&i| (0.0..=5.0).contains(&x(i)))
        .map(|i| i as u32)
        .collect();
    assert!(
        20.0 * (1.0 - (-0.2 * (25.0 / d as f64).sqrt()).exp()) > 3.5,
        "the bound needs d <= 10"
    );
    fn rec(b: &Bench, types: &[u32], from: usize, p: &mut Vec<u32>, d: usize, best: &mut f64) {
        if p.len() == d {
            *best = best.min(b.eval(p));
            return;
        }
        for t in from..types.len() {
            p.push(types[t]);
            rec(b, types, t, p, d, best);
            p.pop();
        }
    }
    let mut best = f64::INFINITY;
    rec(b, &types, 0, &mut Vec::with_capacity(d), d, &mut best);
    best
}

/// The exact grid maximum of `exp(-0.5 x^T P x)`: with `P - lam I` positive definite
/// (checked by a Cholesky; the benchmark's `P` has eigenvalues 0.99995 to 40), a point with
/// some `|x_i| >= w` has `x^T P x >= lam w^2`. So the nodes with `|x| < w` (8 per variable
/// for w = 0.08) hold the maximum once it exceeds `exp(-0.5 lam w'^2)`, `w'` the nearest
/// node outside (0.0909: 0.9959, against 0.9988 found): asserted.
fn quadexp_grid_max(b: &Bench, d: usize, n: usize, lo: f64, hi: f64) -> f64 {
    let Bench::QuadExp { p: m, .. } = b else {
        unreachable!("quadexp_grid_max of another kind")
    };
    let (lam, w) = (0.99, 0.08);
    let shifted = faer::Mat::from_fn(d, d, |i, j| m[i * d + j] - if i == j { lam } else { 0.0 });
    assert!(
        shifted.llt(faer::Side::Lower).is_ok(),
        "P - {lam} I is not positive definite"
    );
    let x = |i: usize| lo + (hi - lo) * i as f64 / (n - 1) as f64;
    let near: Vec<u32> = (0..n).filter(|&i| x(i).abs() < w).map(|i| i as u32).collect();
    let outside = (0..n)
        .map(x)
        .filter(|v| v.abs() >= w)
        .fold(f64::INFINITY, |a, v| a.min(v.abs()));
    let mut p = vec![0u32; d];
    let mut best = f64::NEG_INFINITY;
    for code in 0..near.len().pow(d as u32) {
        let mut c = code;
        for q in p.iter_mut() {
            *q = near[c % near.len()];
            c /= near.len();
        }
        best = best.max(b.eval(&p));
    }
    assert!(
        best > (-0.5 * lam * outside * outside).exp(),
        "the nodes near 0 may not hold the maximum"
    );
    best
}

/// For a mixture: the worst, over its components, relative L2 error of `tt` on 10,000
/// grid points drawn around the component's centre (normal with the component's spread,
/// rounded to the nearest node): whether each bump was found. None for other kinds.
fn near_centre_error(tt: &TensorTrain, b: &Bench, v: &Value, d: usize, n: usize) -> Option<f64> {
    let (mu, s2) = (v["mu"].as_array()?, v["s2"].as_array()?);
    let (lo, hi) = (v["lo"].as_f64()?, v["hi"].as_f64()?);
    let mut rng = Rng::new(4242);
    let mut worst: f64 = 0.0;
    for (m, s) in mu.iter().zip(s2) {
        let sd = (s.as_f64()? * d as f64).sqrt();
        let c: Vec<f64> = m.as_array()?.iter().filter_map(Value::as_f64).collect();
        let mut pts = Vec::with_capacity(10_000 * d);
        for _ in 0..10_000 {
            for &cj in &c {
                // Box-Muller.
                let (u1, u2) = (rng.uniform().max(1e-300), rng.uniform());
                let z = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
                let x = (cj + sd * z).clamp(lo, hi);
                pts.push(((x - lo) / (hi - lo) * (n - 1) as f64).round() as u32);
            }
        }
        let mut approx = vec![0.0; 10_000];
        tt.eval_batch(&pts, &mut approx).ok()?;
        let (mut e2, mut f2) = (0.0, 0.0);
        for (a, p) in approx.iter().zip(pts.chunks_exact(d)) {
            let f = b.eval(p);
            e2 += (a - f) * (a - f);
            f2 += f * f;
        }
        worst = worst.max((e2 / f2).sqrt());
    }
    Some(worst)
}

/// The environment variable `key` parsed as a `T`, or `default` when it is unset; a
/// value that does not parse ends the run with a one-line error (exit code 2) rather
/// than being ignored.
fn env_or<T: std::str::FromStr>(key: &str, default: T) -> T {
    match std::env::var(key) {
        Err(_) => default,
        Ok(t) => t.parse().unwrap_or_else(|_| {
            eprintln!("cross_bench: {key}={t:?} is not a valid value");
            std::process::exit(2)
        }),
    }
}

/// Tolerance of each function's cross: ackley10's target is 1e-6, corrgauss5's 1e-3
/// (error), the rest run to 1e-10.
fn tolerance(v: &Value) -> f64 {
    match v["kind"].as_str() {
        Some("ackley") => 1e-6,
        Some("quadexp") => env_or("QUADEXP_TOL", 1e-3),
        _ => 1e-10,
    }
}

/// One cross run's figures.
struct Run {
    evals: usize,
    /// Evaluations the error search spent (included in `evals`).
    search_evals: usize,
    calls: usize,
    secs: f64,
    rank: usize,
    term: String,
    rel: f64,
    near: Option<f64>,
    tmax: f64,
    tmin: f64,
    tms: f64,
}

fn run_one(
    bench: &Bench,
    v: &Value,
    d: usize,
    n: usize,
    seed: u64,
) -> Result<Run, Box<dyn std::error::Error>> {
    let base = CrossOptions::default();
    let opts = CrossOptions {
        tol: tolerance(v),
        seed,
        error_search: env_or("ERROR_SEARCH", base.error_search),
        rook_passes: env_or("ROOK_PASSES", base.rook_passes),
        growth_divisor: env_or("GROWTH_DIVISOR", base.growth_divisor),
        mid_sweep_stop: env_or("MID_SWEEP_STOP", base.mid_sweep_stop as usize) != 0,
        pivot_margin: env_or("PIVOT_MARGIN", base.pivot_margin),
        error_search_cycles: env_or("ERROR_SEARCH_CYCLES", base.error_search_cycles),
        error_search_gate: env_or("ERROR_SEARCH_GATE", base.error_search_gate),
        error_search_probes: env_or("ERROR_SEARCH_PROBES", base.error_search_probes),
        bond_order: match std::env::var("BOND_ORDER").as_deref() {
            Ok("even-odd") => BondOrder::EvenOdd,
            _ => BondOrder::Sequential,
        },
        ..base
    };
    let sizes = vec![n; d];
    let t0 = Instant::now();
    let res = cross(
        &sizes,
        |idx: &[u32], out: &mut [f64]| {
            for (o, p) in out.iter_mut().zip(idx.chunks_exact(d)) {
                *o = bench.eval(p);
            }
            Ok(())
        },
        &opts,
    )?;
    let secs = t0.elapsed().as_secs_f64();
    // Test error on 10,000 random grid points (fixed seed, independent of the hold-out).
    let mut rng = Rng::new(12345);
    let pts: Vec<u32> = (0..10_000 * d).map(|_| rng.below(n) as u32).collect();
    let mut approx = vec![0.0; 10_000];
    res.tt.eval_batch(&pts, &mut approx)?;
    let (mut e2, mut f2) = (0.0, 0.0);
    for (a, p) in approx.iter().zip(pts.chunks_exact(d)) {
        let f = bench.eval(p);
        e2 += (a - f) * (a - f);
        f2 += f * f;
    }
    // TTGO also refines from the cross's pivots (where the rrLU found |f| large).
    let (tmax, tmin, tms) = ttgo_extrema(&res.tt, bench, &res.pivots.points())?;
    Ok(Run {
        evals: res.evals,
        search_evals: res.search_evals,
        calls: res.calls,
        secs,
        rank: res.tt.max_rank(),
        term: format!("{:?}", res.termination),
        rel: (e2 / f2).sqrt(),
        near: near_centre_error(&res.tt, bench, v, d, n),
        tmax,
        tmin,
        tms,
    })
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let default = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/bench/cross-functions.json"
    );
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let mut seeds = 8u64;
    if let Some(k) = args.iter().position(|a| a == "--seeds") {
        seeds = args.get(k + 1).and_then(|s| s.parse().ok()).ok_or("--seeds N")?;
        args.drain(k..k + 2);
    }
    let mut only: Option<String> = None;
    if let Some(k) = args.iter().position(|a| a == "--only") {
        only = Some(args.get(k + 1).cloned().ok_or("--only NAME")?);
        args.drain(k..k + 2);
    }
    let path = args
        .first()
        .cloned()
        .or_else(|| std::env::var("CROSS_FUNCTIONS").ok())
        .unwrap_or_else(|| default.to_string());
    let spec: Value = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
    let n = spec["grid_points_per_dim"]
        .as_u64()
        .ok_or("missing grid_points_per_dim")? as usize;
    let funcs = spec["functions"].as_object().ok_or("missing functions")?;
    let order = [
        "gmm10",
        "gmm20",
        "ackley10",
        "rosen10",
        "sines30",
        "needles6",
        "corrgauss5",
    ];
    let mut names: Vec<&String> = funcs
        .keys()
        .filter(|k| only.as_ref().is_none_or(|o| o == *k))
        .collect();
    names.sort_by_key(|k| order.iter().position(|o| o == k).unwrap_or(order.len()));
    let mut json_lines = Vec::new();
    let mut summary = Vec::new();
    println!(
        "{:<10} {:>4} {:>9} {:>6} {:>8} {:>5} {:>11} {:>10} {:>10} {:>12} {:>12} {:>7}",
        "function",
        "seed",
        "evals",
        "calls",
        "seconds",
        "rank",
        "termination",
        "rel_error",
        "near_err",
        "ttgo_max",
        "ttgo_min",
        "ttgo_ms"
    );
    for name in names {
        let v = &funcs[name];
        let (bench, d) = Bench::from_json(v, n)?;
        let (ref_max, ref_min) = reference_extrema(&bench, v, d, n);
        let mut runs = Vec::new();
        for seed in 0..seeds {
            let r = run_one(&bench, v, d, n, seed)?;
            let near = r.near.map_or("-".to_string(), |e| format!("{e:.2e}"));
            println!(
                "{:<10} {:>4} {:>9} {:>6} {:>8.4} {:>5} {:>11} {:>10.2e} {:>10} {:>12.6} {:>12.6} {:>7.2}",
                name, seed, r.evals, r.calls, r.secs, r.rank, r.term, r.rel, near, r.tmax, r.tmin, r.tms
            );
            json_lines.push(serde_json::json!({
                "name": name, "seed": seed, "evals": r.evals, "search_evals": r.search_evals, "calls": r.calls, "seconds": r.secs, "max_rank": r.rank,
                "termination": r.term, "rel_error": r.rel, "near_centre_error": r.near,
                "ttgo_max": r.tmax, "ttgo_min": r.tmin, "ttgo_ms": r.tms,
                "ref_max": ref_max, "ref_min": ref_min,
            }));
            runs.push(r);
        }
        summary.push((name.clone(), ref_max, ref_min, runs));
    }
    println!("\nworst case over seeds 0..{seeds} (evals: median / max; errors and TTGO: the worst seed)");
    println!(
        "{:<10} {:>9} {:>9} {:>10} {:>9} {:>10} {:>10} {:>12} {:>12} {:>12} {:>12} {:>10}",
        "function",
        "evals_med",
        "evals_max",
        "search_med",
        "calls_med",
        "rel_error",
        "near_err",
        "ttgo_max",
        "true_max",
        "ttgo_min",
        "true_min",
        "not_conv"
    );
    for (name, ref_max, ref_min, runs) in summary {
        let mut ev: Vec<usize> = runs.iter().map(|r| r.evals).collect();
        ev.sort_unstable();
        let mut search: Vec<usize> = runs.iter().map(|r| r.search_evals).collect();
        search.sort_unstable();
        let mut calls: Vec<usize> = runs.iter().map(|r| r.calls).collect();
        calls.sort_unstable();
        let worst = |f: &dyn Fn(&Run) -> f64| runs.iter().map(f).fold(f64::NEG_INFINITY, f64::max);
        let near = runs
            .iter()
            .filter_map(|r| r.near)
            .fold(None, |a: Option<f64>, e| Some(a.map_or(e, |a| a.max(e))));
        println!(
            "{:<10} {:>9} {:>9} {:>10} {:>9} {:>10.2e} {:>10} {:>12.6} {:>12.6} {:>12.6} {:>12.6} {:>10}",
            name,
            ev[ev.len() / 2],
            ev[ev.len() - 1],
            search[search.len() / 2],
            calls[calls.len() / 2],
            worst(&|r| r.rel),
            near.map_or("-".to_string(), |e| format!("{e:.2e}")),
            runs.iter().map(|r| r.tmax).fold(f64::INFINITY, f64::min),
            ref_max,
            worst(&|r| r.tmin),
            ref_min,
            runs.iter().filter(|r| r.term != "Converged").count(),
        );
    }
    for l in json_lines {
        println!("{l}");
    }
    Ok(())
}
