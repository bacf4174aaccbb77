//! The acting policy's `round_tol`: TTGO on the rounded advantage.

use std::collections::BTreeMap;

use tt::{Interp, TtFunction};
use worker::policy::{GreedyPolicy, PolicyOptions};
use worker::systems::build_system;

/// Point-mass (velocity control, 2 states, 2 actions) on a small grid, and an advantage
/// A(x, y, vx, vy) with a distinct best action per state.
fn setup() -> (Box<dyn worker::System>, TtFunction) {
    let given: BTreeMap<String, String> = [("state_nodes", "11"), ("action_nodes", "9")]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let sys = build_system("point-mass", &given).unwrap();
    let grids: Vec<tt::Grid> = sys.state_grids().into_iter().chain(sys.action_grids()).collect();
    let nodes: Vec<Vec<f64>> = grids.iter().map(|g| g.nodes()).collect();
    let mut dense = Vec::new();
    // Column-major over (x, y, vx, vy): the first index runs fastest.
    for &vy in &nodes[3] {
        for &vx in &nodes[2] {
            for &y in &nodes[1] {
                for &x in &nodes[0] {
                    let a = -(vx + 0.7 * x - 0.1 * y).powi(2) - (vy - 0.6 * y + 0.05 * x * x).powi(2);
                    dense.push(a + 0.01 * (3.0 * x + vy).sin());
                }
            }
        }
    }
    let sizes: Vec<usize> = nodes.iter().map(|n| n.len()).collect();
    let tt = tt::svd::tt_svd(&dense, &sizes, 1e-14, 50).unwrap();
    (sys, TtFunction::with_interp(tt, grids, Interp::Linear).unwrap())
}

fn actions(sys: &dyn worker::System, a: &TtFunction, round_tol: f64, states: &[f64]) -> Vec<f64> {
    let opts = PolicyOptions {
        beam: 4,
        box_guard: false,
        refine_passes: 1,
        round_tol,
        refine_window: 0,
    };
    let p = GreedyPolicy::new(a, sys, &opts).unwrap();
    let mut out = vec![0.0; states.len()];
    p.act(sys, states, &mut out).unwrap();
    out
}

#[test]
fn a_rounded_advantage_gives_the_same_actions_when_rounding_loses_nothing() {
    let (sys, a) = setup();
    // A + A, halved: the same function at twice the ranks, which rounding undoes exactly.
    let doubled = tt::algebra::scale(&tt::algebra::add(&a.tt, &a.tt).unwrap(), 0.5);
    assert!(doubled.max_rank() == 2 * a.tt.max_rank());
    assert!(tt::round::round(&doubled, 1e-10, usize::MAX).unwrap().max_rank() <= a.tt.max_rank());
    let a2 = TtFunction::new(doubled, a.grids.clone(), a.interp.clone()).unwrap();
    let g = &a.grids;
    let mut states = Vec::new();
    for i in 0..11 {
        for j in 0..11 {
            states.extend([g[0].node(i), g[1].node(j)]);
        }
    }
    let plain = actions(sys.as_ref(), &a, 0.0, &states);
    assert_eq!(actions(sys.as_ref(), &a2, 1e-10, &states), plain);
    // A coarse rounding changes the function, and with it some actions: the option acts.
    let coarse = actions(sys.as_ref(), &a, 0.3, &states);
    assert_ne!(coarse, plain);
    // Out-of-range tolerances are refused, not ignored.
    let bad = PolicyOptions {
        beam: 4,
        box_guard: false,
        refine_passes: 1,
        round_tol: f64::NAN,
        refine_window: 0,
    };
    assert!(GreedyPolicy::new(&a, sys.as_ref(), &bad).is_err());
}
