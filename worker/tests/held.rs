//! The held training model (`Held`), the action table and the max backup, against
//! explicit step-by-step computations.

use std::collections::BTreeMap;

use tt::{Interp, TtFunction};
use worker::held::Held;
use worker::kernels::{action_table, backup, backup_max};
use worker::lookahead::Lookahead;
use worker::systems::build_system;
use worker::System;

fn cart_pole(force_nodes: usize) -> Box<dyn System> {
    let given: BTreeMap<String, String> = [("state_nodes", "9"), ("force_nodes", &*force_nodes.to_string())]
        .iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    build_system("cart-pole", &given).unwrap()
}

/// A smooth V on cart-pole's grid, exact in TT form (rank 2): V = -(x^2 + (1 - cos th))
/// sampled at the nodes, linearly interpolated.
fn value(sys: &dyn System) -> TtFunction {
    let grids = sys.state_grids();
    let nodes: Vec<Vec<f64>> = grids.iter().map(|g| g.nodes()).collect();
    let sizes: Vec<usize> = nodes.iter().map(Vec::len).collect();
    let mut dense = Vec::new();
    for &x in &nodes[0] {
        for &xd in &nodes[1] {
            for &th in &nodes[2] {
                for &thd in &nodes[3] {
                    dense.push(-(x * x + (1.0 - th.cos())) - 0.01 * xd * thd);
                }
            }
        }
    }
    let tt = tt::svd::tt_svd(&dense, &sizes, 1e-14, 20).unwrap();
    TtFunction::with_interp(tt, grids, Interp::Linear).unwrap()
}

const STATES: [[f64; 4]; 3] = [
    [0.3, -1.0, 3.0, 0.5],
    [-1.2, 2.0, -0.4, -3.0],
    [0.0, 0.0, 0.1, 0.0],
];

#[test]
fn held_step_is_m_steps_with_the_discounted_reward_sum() {
    let sys = cart_pole(5);
    let m = 7;
    let held = Held::new(sys.as_ref(), m);
    assert_eq!(held.gamma(), sys.gamma().powi(m as i32));
    assert!((held.dt() - m as f64 * sys.dt()).abs() < 1e-15);
    let s: Vec<f64> = STATES.concat();
    let a = vec![3.0, -10.0, 0.5];
    let (mut next, mut r) = (vec![0.0; s.len()], vec![0.0; 3]);
    held.step(&s, &a, &mut next, &mut r);
    for (p, st) in STATES.iter().enumerate() {
        let (mut here, mut sum, mut disc) = (st.to_vec(), 0.0, 1.0);
        for _ in 0..m {
            let (mut nx, mut ri) = (vec![0.0; 4], vec![0.0]);
            sys.step(&here, &a[p..p + 1], &mut nx, &mut ri);
            sum += disc * ri[0];
            disc *= sys.gamma();
            here = nx;
        }
        assert_eq!(&next[4 * p..4 * p + 4], &here[..], "state {p}");
        assert!(
            (r[p] - sum).abs() <= 1e-12 * sum.abs().max(1.0),
            "state {p}: {} vs {sum}",
            r[p]
        );
    }
    // Holding for one step is the system itself.
    let one = Held::new(sys.as_ref(), 1);
    let (mut n1, mut r1) = (vec![0.0; s.len()], vec![0.0; 3]);
    let (mut n2, mut r2) = (vec![0.0; s.len()], vec![0.0; 3]);
    one.step(&s, &a, &mut n1, &mut r1);
    sys.step(&s, &a, &mut n2, &mut r2);
    assert_eq!((n1, r1), (n2, r2));
}

#[test]
fn action_table_picks_evenly_spaced_nodes_with_both_ends() {
    let sys = cart_pole(101);
    let all = action_table(sys.as_ref(), 0, 4096).unwrap();
    assert_eq!(all, sys.action_grids()[0].nodes());
    let t = action_table(sys.as_ref(), 21, 4096).unwrap();
    assert_eq!(t.len(), 21);
    for (j, f) in t.iter().enumerate() {
        assert!((f - (-10.0 + j as f64)).abs() < 1e-12, "node {j}: {f}");
    }
    // More than the grid has: every node.
    assert_eq!(action_table(sys.as_ref(), 500, 4096).unwrap().len(), 101);
    let e = action_table(sys.as_ref(), 0, 100).unwrap_err();
    assert!(e.contains("more than 100"), "{e}");
    // Two action variables: the Cartesian product, first variable slowest.
    let pm = build_system("point-mass", &BTreeMap::new()).unwrap();
    let t = action_table(pm.as_ref(), 3, 4096).unwrap();
    let g = pm.action_grids();
    let (a, b) = (g[0].nodes(), g[1].nodes());
    let (la, lb) = (a.len() - 1, b.len() - 1);
    // The middle node rounds half up: index round(l / 2).
    let col = |n: &[f64], l: usize| [n[0], n[l.div_ceil(2)], n[l]];
    let (ca, cb) = (col(&a, la), col(&b, lb));
    let mut want = vec![];
    for x in ca {
        for y in cb {
            want.extend([x, y]);
        }
    }
    assert_eq!(t, want);
}

#[test]
fn max_backup_is_the_best_single_action_backup() {
    let sys = cart_pole(11);
    let held = Held::new(sys.as_ref(), 5);
    let v = value(sys.as_ref());
    let table = action_table(&held, 0, 4096).unwrap();
    let s: Vec<f64> = STATES.concat();
    let mut best = vec![0.0; 3];
    backup_max(&held, &v, &table, &s, &mut best);
    for (p, st) in STATES.iter().enumerate() {
        let mut top = f64::NEG_INFINITY;
        for &f in &table {
            let mut out = vec![0.0];
            backup(&held, &v, st, &[f], &mut out);
            top = top.max(out[0]);
        }
        // The max backup reads V through its node tables (worker::value_eval), the
        // policy backup through the row-vector contraction: equal to rounding.
        assert!(
            (best[p] - top).abs() <= 1e-12 * (1.0 + top.abs()),
            "state {p}: {} vs {top}",
            best[p]
        );
    }
}

#[test]
fn held_lookahead_maximises_the_held_q() {
    let sys = cart_pole(21);
    let m = 10;
    let held = Held::new(sys.as_ref(), m);
    let v = value(sys.as_ref());
    let grids = sys.action_grids();
    let s: Vec<f64> = STATES.concat();
    let mut a = vec![0.0; 3];
    Lookahead::new(v.clone(), &grids, 1)
        .with_hold(m)
        .polish(sys.as_ref(), &s, &mut a);
    let table = action_table(&held, 0, 4096).unwrap();
    let mut q = vec![0.0; 3];
    backup_max(&held, &v, &table, &s, &mut q);
    for p in 0..3 {
        let mut got = vec![0.0];
        backup(&held, &v, &s[4 * p..4 * p + 4], &a[p..p + 1], &mut got);
        // Equal to rounding: see max_backup_is_the_best_single_action_backup.
        assert!(
            (got[0] - q[p]).abs() <= 1e-12 * (1.0 + q[p].abs()),
            "state {p}: the polished action is not the held argmax ({} vs {})",
            got[0],
            q[p]
        );
    }
}
