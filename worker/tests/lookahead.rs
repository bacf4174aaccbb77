//! The one-step lookahead polish against brute force over every grid action.

use std::collections::BTreeMap;

use tt::{Interp, TtFunction};
use worker::lookahead::Lookahead;
use worker::systems::build_system;
use worker::System;

/// Point-mass (velocity control) on a small grid with an exact TT of
/// V(p) = -((x - 0.3)^2 + 2 (y + 0.2)^2) - 0.5 x y.
fn setup() -> (Box<dyn System>, TtFunction) {
    let given: BTreeMap<String, String> = [("state_nodes", "21"), ("action_nodes", "9")]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    let sys = build_system("point-mass", &given).unwrap();
    let grids = sys.state_grids();
    let (xs, ys) = (grids[0].nodes(), grids[1].nodes());
    let mut dense = Vec::new();
    for &x in &xs {
        for &y in &ys {
            dense.push(-((x - 0.3f64).powi(2) + 2.0 * (y + 0.2f64).powi(2)) - 0.5 * x * y);
        }
    }
    let tt = tt::svd::tt_svd(&dense, &[xs.len(), ys.len()], 1e-14, 10).unwrap();
    let v = TtFunction::with_interp(tt, grids, Interp::Linear).unwrap();
    (sys, v)
}

fn q(sys: &dyn System, v: &TtFunction, s: &[f64], a: &[f64]) -> f64 {
    let mut next = vec![0.0; s.len()];
    let mut r = vec![0.0; 1];
    sys.step(s, a, &mut next, &mut r);
    r[0] + sys.gamma() * v.eval(&next).unwrap()
}

const STATES: [[f64; 2]; 4] = [[0.5, 0.5], [-0.8, 0.1], [0.31, -0.21], [0.0, -0.9]];

#[test]
fn polish_never_worsens_and_stops_at_a_coordinatewise_maximum() {
    let (sys, v) = setup();
    let grids = sys.action_grids();
    let la = Lookahead::new(v.clone(), &grids, 20);
    let nodes: Vec<Vec<f64>> = grids.iter().map(|g| g.nodes()).collect();
    let s: Vec<f64> = STATES.concat();
    // Start from the corner action (-0.25, -0.25).
    let start: Vec<f64> = [nodes[0][0], nodes[1][0]].repeat(STATES.len());
    let mut a = start.clone();
    la.polish(sys.as_ref(), &s, &mut a);
    for (p, st) in STATES.iter().enumerate() {
        let ap = &a[2 * p..2 * p + 2];
        let qp = q(sys.as_ref(), &v, st, ap);
        assert!(
            qp >= q(sys.as_ref(), &v, st, &start[2 * p..2 * p + 2]),
            "state {p}: worse"
        );
        assert!(
            ap.iter().zip(&nodes).all(|(x, n)| n.contains(x)),
            "state {p}: off the grid"
        );
        // No single coordinate change improves it.
        for k in 0..2 {
            for &x in &nodes[k] {
                let mut b = ap.to_vec();
                b[k] = x;
                assert!(
                    q(sys.as_ref(), &v, st, &b) <= qp,
                    "state {p}: coordinate {k} = {x} is better"
                );
            }
        }
    }
}

#[test]
fn polish_keeps_the_brute_force_optimum_and_zero_passes_change_nothing() {
    let (sys, v) = setup();
    let grids = sys.action_grids();
    let nodes: Vec<Vec<f64>> = grids.iter().map(|g| g.nodes()).collect();
    let s: Vec<f64> = STATES.concat();
    // Brute force over all 81 grid actions.
    let mut best = Vec::new();
    for st in &STATES {
        let mut top = (f64::NEG_INFINITY, vec![]);
        for &x in &nodes[0] {
            for &y in &nodes[1] {
                let qa = q(sys.as_ref(), &v, st, &[x, y]);
                if qa > top.0 {
                    top = (qa, vec![x, y]);
                }
            }
        }
        best.extend(top.1);
    }
    let mut a = best.clone();
    Lookahead::new(v.clone(), &grids, 3).polish(sys.as_ref(), &s, &mut a);
    assert_eq!(a, best, "the optimum is a fixed point");
    let start: Vec<f64> = [0.1, -0.2].repeat(STATES.len());
    let mut a = start.clone();
    Lookahead::new(v, &grids, 0).polish(sys.as_ref(), &s, &mut a);
    assert_eq!(a, start);
}

#[test]
fn a_start_table_of_every_action_gives_the_brute_force_optimum() {
    let (sys, v) = setup();
    let grids = sys.action_grids();
    let table = worker::kernels::action_table(sys.as_ref(), 0, 1000).unwrap();
    assert_eq!(table.len(), 81 * 2);
    let s: Vec<f64> = STATES.concat();
    // A poor proposal (the corner), no coordinate passes: the table alone decides.
    let mut a: Vec<f64> = [-0.25, -0.25].repeat(STATES.len());
    Lookahead::new(v.clone(), &grids, 0)
        .with_starts(table.clone())
        .polish(sys.as_ref(), &s, &mut a);
    for (p, st) in STATES.iter().enumerate() {
        let best = table
            .chunks_exact(2)
            .map(|row| q(sys.as_ref(), &v, st, row))
            .fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(q(sys.as_ref(), &v, st, &a[2 * p..2 * p + 2]), best, "state {p}");
    }
    // A coarse table (3 x 3) never makes the proposal worse.
    let coarse = worker::kernels::action_table(sys.as_ref(), 3, 1000).unwrap();
    assert_eq!(coarse.len(), 9 * 2);
    let start: Vec<f64> = [0.1, -0.2].repeat(STATES.len());
    let mut b = start.clone();
    Lookahead::new(v.clone(), &grids, 0)
        .with_starts(coarse)
        .polish(sys.as_ref(), &s, &mut b);
    for (p, st) in STATES.iter().enumerate() {
        let (qb, q0) = (
            q(sys.as_ref(), &v, st, &b[2 * p..2 * p + 2]),
            q(sys.as_ref(), &v, st, &start[2 * p..2 * p + 2]),
        );
        assert!(qb >= q0, "state {p}: {qb} < {q0}");
    }
}
