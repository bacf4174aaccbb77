//! What the throughput examples share (not an example itself: Cargo builds only
//! `examples/*.rs` and `examples/*/main.rs`).

use tt::Grid;

/// `n` states row-major, each value a node of its grid (`grids[k]` for `k < ds`), drawn
/// by a fixed-seed xorshift so that every run and binary measures the same states.
pub fn random_grid_states(grids: &[Grid], ds: usize, n: usize) -> Vec<f64> {
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        x
    };
    (0..n)
        .flat_map(|_| {
            (0..ds)
                .map(|k| grids[k].node((next() % grids[k].len() as u64) as usize))
                .collect::<Vec<_>>()
        })
        .collect()
}
