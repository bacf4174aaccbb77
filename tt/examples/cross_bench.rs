//! Cross-approximation benchmark on the functions of `shared/bench/cross-functions.json`.
//!
//! Run: `cargo run --release -p tt --example cross_bench [-- path/to/cross-functions.json]`
//! (or set `CROSS_FUNCTIONS`; default `../shared/bench/cross-functions.json` relative to the
//! workspace root). JSON keys used: `grid_points_per_dim`, and per entry of `functions`:
//! `d`, `lo`, `hi`, `kind` (`gmm` | `ackley` | `rosenbrock` | `sines`), and for `gmm` also
//! `mu` (K x d), `s2` (K), `w` (K). Only the formulas are written here.
//!
//! Per function: unique evaluations, wall time of the cross call, max rank, termination,
//! relative L2 error on 10,000 random grid points (fixed seed), TTGO extrema (wired in by
//! the lead) and reference extrema from a coordinate search on the true function.

use std::time::Instant;

use serde_json::Value;
use tt::cross::{cross, CrossOptions};
use tt::rng::Rng;
use tt::ttgo::{maximize, minimize, TtgoOptions};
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
        }
    }
}

/// TTGO extrema of the TT: to be wired to `tt::ttgo` by the lead. Returns None until then.
// TODO(lead): wire in tt::ttgo (max and min of `tt`).
/// TTGO max and min of the built TT (default options: beam 20, peak priority, three
/// refinement passes), each scored by the TRUE function at the index TTGO returned, and
/// the wall time of the two searches in milliseconds.
fn ttgo_extrema(tt: &TensorTrain, b: &Bench) -> Result<(f64, f64, f64), Box<dyn std::error::Error>> {
    let opts = TtgoOptions::default();
    let t0 = Instant::now();
    let hi = maximize(tt, &opts)?;
    let lo = minimize(tt, &opts)?;
    let ms = 1e3 * t0.elapsed().as_secs_f64() / 2.0;
    let idx = |o: &tt::ttgo::Optimum| o.index.iter().map(|&i| i as u32).collect::<Vec<u32>>();
    Ok((b.eval(&idx(&hi)), b.eval(&idx(&lo)), ms))
}

/// Cyclic coordinate search for the max (`sign = 1`) or min (`sign = -1`) over the grid,
/// from a few random starts; each variable in turn moves to its best of the `n` nodes,
/// until a full cycle changes nothing.
fn coordinate_search(b: &Bench, d: usize, n: usize, sign: f64, rng: &mut Rng) -> f64 {
    let mut best = f64::NEG_INFINITY;
    for _ in 0..5 {
        let mut p: Vec<u32> = (0..d).map(|_| rng.below(n) as u32).collect();
        let mut cur = sign * b.eval(&p);
        loop {
            let mut changed = false;
            for k in 0..d {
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
                break;
            }
        }
        best = best.max(cur);
    }
    sign * best
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let default = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../shared/bench/cross-functions.json"
    );
    let path = std::env::args()
        .nth(1)
        .or_else(|| std::env::var("CROSS_FUNCTIONS").ok())
        .unwrap_or_else(|| default.to_string());
    let spec: Value = serde_json::from_str(&std::fs::read_to_string(&path)?)?;
    let n = spec["grid_points_per_dim"]
        .as_u64()
        .ok_or("missing grid_points_per_dim")? as usize;
    let funcs = spec["functions"].as_object().ok_or("missing functions")?;
    let order = ["gmm10", "gmm20", "ackley10", "rosen10", "sines30"];
    let mut names: Vec<&String> = funcs.keys().collect();
    names.sort_by_key(|k| order.iter().position(|o| o == k).unwrap_or(order.len()));
    let mut json_lines = Vec::new();
    println!(
        "{:<10} {:>9} {:>9} {:>5} {:>11} {:>10} {:>6} {:>12} {:>12} {:>12} {:>12} {:>7}",
        "function",
        "evals",
        "seconds",
        "rank",
        "termination",
        "rel_error",
        "sweeps",
        "ttgo_max",
        "ref_max",
        "ttgo_min",
        "ref_min",
        "ttgo_ms"
    );
    for name in names {
        let (bench, d) = Bench::from_json(&funcs[name], n)?;
        let tol = if funcs[name]["kind"] == "ackley" {
            1e-6
        } else {
            1e-10
        };
        let opts = CrossOptions {
            tol,
            seed: 1,
            ..Default::default()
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
        let rel = (e2 / f2).sqrt();
        let ref_max = coordinate_search(&bench, d, n, 1.0, &mut rng);
        let ref_min = coordinate_search(&bench, d, n, -1.0, &mut rng);
        let (tmax, tmin, tms) = ttgo_extrema(&res.tt, &bench)?;
        let term = format!("{:?}", res.termination);
        println!(
            "{:<10} {:>9} {:>9.4} {:>5} {:>11} {:>10.2e} {:>6} {:>12.6} {:>12.6} {:>12.6} {:>12.6} {:>7.2}",
            name,
            res.evals,
            secs,
            res.tt.max_rank(),
            term,
            rel,
            res.sweeps,
            tmax,
            ref_max,
            tmin,
            ref_min,
            tms
        );
        json_lines.push(serde_json::json!({
            "name": name, "evals": res.evals, "seconds": secs, "max_rank": res.tt.max_rank(),
            "termination": term, "rel_error": rel,
            "ttgo_max": tmax, "ttgo_min": tmin, "ttgo_ms": tms,
            "ref_max": ref_max, "ref_min": ref_min,
        }));
    }
    for l in json_lines {
        println!("{l}");
    }
    Ok(())
}
