//! TTGO throughput. `cargo run --release -p tt --example ttgo_bench`
//!
//! 1. Batched conditioned TTGO (policy retrieval): a random 36-variable TT of rank 10 with
//!    20 nodes per variable; the first 4 variables are states given as continuous values
//!    on uniform grids (linear interpolation), the other 32 are optimised with K = 20.
//!    Single-threaded states per second, median of 5 repeats.
//! 2. `maximize` on a random d = 10, rank 5, n = 100 TT: median time of 5 calls.

use std::time::Instant;

use tt::rng::Rng;
use tt::ttgo::{maximize, Ttgo, TtgoOptions};
use tt::{Core, Grid, Interp, TensorTrain, TtFunction};

fn random_tt(sizes: &[usize], rank: usize, seed: u64) -> TensorTrain {
    let mut rng = Rng::new(seed);
    let d = sizes.len();
    let cores = (0..d)
        .map(|k| {
            let (r0, r1) = (if k == 0 { 1 } else { rank }, if k + 1 == d { 1 } else { rank });
            // Scaled so values stay O(1) along the train.
            let s = 1.0 / ((r0 * sizes[k]) as f64).sqrt();
            Core::from_fn(r0, sizes[k], r1, |_, _, _| s * rng.normal())
        })
        .collect();
    TensorTrain::new(cores).unwrap()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let (d, n, rank, m) = (36, 20, 10, 4);
    let tt = random_tt(&vec![n; d], rank, 1);
    let grids = vec![Grid::uniform(-1.0, 1.0, n).unwrap(); d];
    let f = TtFunction::with_interp(tt, grids, Interp::Linear).unwrap();
    let n_states = 2_000;
    let mut rng = Rng::new(2);
    let states: Vec<f64> = (0..n_states * m).map(|_| rng.range(-1.0, 1.0)).collect();
    for refine in [0, 3] {
        let opts = TtgoOptions {
            beam: 20,
            refine_passes: refine,
            ..Default::default()
        };
        let t = Instant::now();
        let g = Ttgo::new(&f, m, &opts).unwrap();
        let setup = t.elapsed().as_secs_f64();
        let mut idx = vec![0u32; n_states * (d - m)];
        let mut val = vec![0.0; n_states];
        let rates: Vec<f64> = (0..5)
            .map(|_| {
                let t = Instant::now();
                g.argmax_batch(&states, &mut idx, &mut val).unwrap();
                n_states as f64 / t.elapsed().as_secs_f64()
            })
            .collect();
        println!(
            "conditioned TTGO d={d} n={n} r={rank} (shifted r={}) m={m} K=20 refine_passes={refine}: \
             {:.0} states/s (median of 5, {n_states} states, 1 thread); setup {:.1} ms",
            g.shifted().tt.max_rank(),
            median(rates),
            setup * 1e3
        );
    }
    let tt = random_tt(&[100; 10], 5, 3);
    let opts = TtgoOptions::default();
    let mut value = 0.0;
    let times: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            value = maximize(&tt, &opts).unwrap().value;
            t.elapsed().as_secs_f64()
        })
        .collect();
    println!(
        "maximize d=10 n=100 r=5 K=20 refine_passes=3: {:.2} ms (median of 5), value {value:.4e}",
        median(times) * 1e3
    );
}
