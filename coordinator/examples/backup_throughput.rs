//! Throughput of the max backup (`backup = "max"`: cart-pole's and pivoting's training hot
//! loop) on a policy file's value function: `max_a R_m(s, a) + gamma^m V(s_m)` over the
//! training action table, on the held model of the file's `action_hold`, at random grid
//! states, the way a value cross asks for them.
//!
//! `cargo run --release -p coordinator --example backup_throughput -- POLICY [STATES] [REPEATS]`
//!
//! Prints the states per second (median of REPEATS, on the rayon pool: set
//! `RAYON_NUM_THREADS=1` for one thread), the share of the time in the system's step, and
//! an FNV-1a hash of the backed-up values, so that two builds can be compared for
//! identical results.

use std::path::Path;
use std::time::Instant;

use coordinator::policy_file::PolicyFile;

mod common;
use worker::held::Held;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let path = args
        .get(1)
        .expect("usage: backup_throughput POLICY [STATES] [REPEATS]");
    let n: usize = args.get(2).map_or(4096, |s| s.parse().expect("STATES"));
    let repeats: usize = args.get(3).map_or(3, |s| s.parse().expect("REPEATS"));
    let f = PolicyFile::load(Path::new(path)).unwrap_or_else(|e| panic!("{e}"));
    let inner = worker::systems::build_system(&f.system, &f.params).unwrap_or_else(|e| panic!("{e}"));
    let sys = Held::new(inner.as_ref(), f.config.action_hold);
    let value = &f.state.value;
    let table = worker::kernels::action_table(&sys, f.config.backup_actions, usize::MAX)
        .unwrap_or_else(|e| panic!("{e}"));
    let ds = worker::system::System::state_dim(&sys);
    let states = common::random_grid_states(&value.grids, ds, n);
    let mut out = vec![0.0; n];
    let mut runs = Vec::new();
    for _ in 0..repeats {
        let t = Instant::now();
        let step_secs = worker::kernels::backup_max(&sys, value, &table, &states, &mut out);
        runs.push((t.elapsed().as_secs_f64(), step_secs));
    }
    runs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (secs, step_secs) = runs[repeats / 2];
    let hash = out.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, a| {
        a.to_bits()
            .to_le_bytes()
            .iter()
            .fold(h, |h, &b| (h ^ b as u64).wrapping_mul(0x100_0000_01b3))
    });
    println!(
        "{}: {} states x {} actions, hold {}: {:.0} states/s (median of {repeats}), step {:.3} thread-s of {:.3} s, values hash {hash:016x}",
        f.system,
        n,
        table.len() / worker::system::System::action_dim(&sys),
        f.config.action_hold,
        n as f64 / secs,
        step_secs,
        secs
    );
}
