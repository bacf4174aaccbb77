//! Throughput of the policy queried inside training: the training policy (`train_beam`,
//! `train_ttgo_refine`, no guard) of a policy file, asked for the actions of random grid
//! states, the way the value crosses ask for them.
//!
//! `cargo run --release -p coordinator --example policy_throughput -- POLICY [STATES] [REPEATS]`
//!
//! Prints the set-up time of the TTGO preparation, the states per second of the batched
//! query (median of REPEATS, on the rayon pool: set `RAYON_NUM_THREADS=1` for one
//! thread) and an FNV-1a hash of the actions, so that two builds can be compared for
//! identical results.

use std::path::Path;
use std::time::Instant;

use coordinator::policy_file::PolicyFile;

mod common;
use worker::policy::GreedyPolicy;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .expect("usage: policy_throughput POLICY [STATES] [REPEATS]");
    let n: usize = args.get(2).map_or(4096, |s| s.parse().expect("STATES"));
    let repeats: usize = args.get(3).map_or(3, |s| s.parse().expect("REPEATS"));
    let f = PolicyFile::load(Path::new(path)).unwrap_or_else(|e| panic!("{e}"));
    let sys = worker::systems::build_system(&f.system, &f.params).unwrap_or_else(|e| panic!("{e}"));
    let adv = &f.state.advantage;
    let ds = sys.state_dim();
    let states = common::random_grid_states(&adv.grids, ds, n);
    let t = Instant::now();
    let policy = GreedyPolicy::new(adv, sys.as_ref(), &f.config.training_policy_options()).unwrap();
    let setup = t.elapsed().as_secs_f64();
    let mut actions = vec![0.0; n * sys.action_dim()];
    let mut rates = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        policy.act(sys.as_ref(), &states, &mut actions).unwrap();
        rates.push(n as f64 / t.elapsed().as_secs_f64());
    }
    rates.sort_by(f64::total_cmp);
    let hash = actions.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, a| {
        a.to_bits()
            .to_le_bytes()
            .iter()
            .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
    });
    println!(
        "{}: advantage rank {}, beam {}, refine {}: set-up {:.1} ms, {:.0} states/s (median of {repeats}, {n} states), actions hash {hash:016x}",
        f.system,
        adv.tt.max_rank(),
        f.config.train_beam,
        f.config.train_ttgo_refine,
        setup * 1e3,
        rates[rates.len() / 2]
    );
}
