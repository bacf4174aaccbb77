//! Throughput of a system's batched `step` (optionally on its held model), at random
//! grid states and actions: the innermost loop of the max backup, the lookahead and the
//! rollouts.
//!
//! `cargo run --release -p worker --example step_throughput -- SYSTEM [ROWS] [HOLD] [REPEATS]`
//!
//! Prints nanoseconds per row and inner step (median of REPEATS, one thread) and an
//! FNV-1a hash of the next states and rewards, so that two builds can be compared for
//! identical results.

use std::collections::BTreeMap;
use std::time::Instant;

use worker::held::Held;
use worker::System;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let name = args
        .get(1)
        .expect("usage: step_throughput SYSTEM [ROWS] [HOLD] [REPEATS]");
    let rows: usize = args.get(2).map_or(4096, |s| s.parse().expect("ROWS"));
    let hold: usize = args.get(3).map_or(1, |s| s.parse().expect("HOLD"));
    let repeats: usize = args.get(4).map_or(9, |s| s.parse().expect("REPEATS"));
    let inner = worker::systems::build_system(name, &BTreeMap::new()).unwrap_or_else(|e| panic!("{e}"));
    let sys = Held::new(inner.as_ref(), hold);
    let (sg, ag) = (sys.state_grids(), sys.action_grids());
    // Random grid nodes, fixed seed (xorshift).
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    let mut node = |g: &tt::Grid| g.node((next() % g.len() as u64) as usize);
    let states: Vec<f64> = (0..rows)
        .flat_map(|_| sg.iter().map(&mut node).collect::<Vec<_>>())
        .collect();
    let actions: Vec<f64> = (0..rows)
        .flat_map(|_| ag.iter().map(&mut node).collect::<Vec<_>>())
        .collect();
    let (mut out, mut reward) = (vec![0.0; states.len()], vec![0.0; rows]);
    let mut ns = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        sys.step(&states, &actions, &mut out, &mut reward);
        ns.push(t.elapsed().as_secs_f64() * 1e9 / (rows * hold) as f64);
    }
    ns.sort_by(f64::total_cmp);
    let hash = out.iter().chain(&reward).fold(0xcbf2_9ce4_8422_2325u64, |h, a| {
        a.to_bits()
            .to_le_bytes()
            .iter()
            .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
    });
    println!(
        "{name}: {rows} rows, hold {hold}: {:.2} ns per row and step (median of {repeats}), hash {hash:016x}",
        ns[repeats / 2]
    );
}
