//! Cross approximation against dense brute force on small tensors.

use std::collections::HashSet;

use tt::cross::{cross, BondOrder, CrossOptions, Termination, MID_SWEEP_STOP_FACTOR};
use tt::rng::Rng;
use tt::{Core, TensorTrain, TtError};

fn random_tt(sizes: &[usize], ranks: &[usize], seed: u64) -> TensorTrain {
    let mut rng = Rng::new(seed);
    let mut r = vec![1];
    r.extend_from_slice(ranks);
    r.push(1);
    let cores = (0..sizes.len())
        .map(|k| Core::from_fn(r[k], sizes[k], r[k + 1], |_, _, _| rng.normal()))
        .collect();
    TensorTrain::new(cores).unwrap()
}

/// All multi-indices of `sizes`, row-major (last fastest), flat.
fn all_indices(sizes: &[usize]) -> Vec<u32> {
    let total: usize = sizes.iter().product();
    let mut out = Vec::with_capacity(total * sizes.len());
    let mut idx = vec![0usize; sizes.len()];
    for mut lin in 0..total {
        for k in (0..sizes.len()).rev() {
            idx[k] = lin % sizes[k];
            lin /= sizes[k];
        }
        out.extend(idx.iter().map(|&i| i as u32));
    }
    out
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let e: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
    let n: f64 = b.iter().map(|y| y * y).sum();
    (e / n).sqrt()
}

/// Wraps a TT as a black box that records every index asked for and panics on repeats.
fn counted<'a>(
    tt: &'a TensorTrain,
    seen: &'a mut HashSet<Vec<u32>>,
) -> impl FnMut(&[u32], &mut [f64]) -> tt::Result<()> + 'a {
    let d = tt.dim();
    move |idx, out| {
        for p in idx.chunks_exact(d) {
            assert!(seen.insert(p.to_vec()), "index {p:?} asked twice");
        }
        tt.eval_batch(idx, out)
    }
}

#[test]
fn recovers_exact_low_rank_tensors() {
    let cases: [(&[usize], &[usize]); 4] = [
        (&[5, 6, 7, 8], &[2, 3, 2]),
        (&[6, 5, 8, 7, 6], &[3, 4, 4, 2]),
        (&[5, 5, 6, 6, 7, 5], &[2, 4, 3, 4, 2]),
        (&[8, 7, 6, 5, 8, 6], &[4, 4, 4, 4, 4]),
    ];
    for (c, (sizes, ranks)) in cases.iter().enumerate() {
        let truth = random_tt(sizes, ranks, 100 + c as u64);
        let dense = truth.to_dense();
        let mut seen = HashSet::new();
        let opts = CrossOptions {
            holdout: 200,
            ..Default::default()
        };
        let res = cross(sizes, counted(&truth, &mut seen), &opts).unwrap();
        let approx = res.tt.to_dense();
        let err = rel_err(&approx, &dense);
        assert!(
            err <= 1e-10,
            "case {c}: error {err:e}, result {:?}",
            res.termination
        );
        assert_eq!(res.termination, Termination::Converged);
        assert_eq!(res.evals, seen.len(), "case {c}: evals must count unique indices");
        assert!(
            res.evals < dense.len(),
            "case {c}: {} evals for {} entries",
            res.evals,
            dense.len()
        );
        assert!(res.holdout_error.unwrap() <= 1e-10);
        // Ranks are those of the truth (a random TT has full TT ranks up to the cap).
        let got = res.tt.ranks();
        for (k, (&g, &t)) in got[1..sizes.len()].iter().zip(ranks.iter()).enumerate() {
            assert_eq!(g, t, "case {c}: bond {k} rank {g} vs true {t}");
        }
    }
}

/// The even-odd order updates the bonds of one parity together: the same exact recovery
/// as the sequential order (same ranks, every index asked once), deterministic, in fewer
/// calls of `f` on every case, and far fewer once there are many bonds.
#[test]
fn even_odd_bond_order_recovers_exact_tensors_in_fewer_calls() {
    let cases: [(&[usize], &[usize]); 3] = [
        (&[6, 5, 8, 7, 6], &[3, 4, 4, 2]),
        (&[8, 7, 6, 5, 8, 6], &[4, 4, 4, 4, 4]),
        (&[4, 5, 4, 5, 4, 5, 4, 5, 4, 5], &[2, 3, 3, 3, 3, 3, 3, 3, 2]),
    ];
    for (c, (sizes, ranks)) in cases.iter().enumerate() {
        let truth = random_tt(sizes, ranks, 300 + c as u64);
        let dense = truth.to_dense();
        let run = |order| {
            let mut seen = HashSet::new();
            let opts = CrossOptions {
                holdout: 200,
                bond_order: order,
                ..Default::default()
            };
            let res = cross(sizes, counted(&truth, &mut seen), &opts).unwrap();
            assert_eq!(res.evals, seen.len(), "case {c}: evals must count unique indices");
            res
        };
        let seq = run(BondOrder::Sequential);
        let eo = run(BondOrder::EvenOdd);
        println!(
            "case {c}: calls {} sequential, {} even-odd; evals {} / {}",
            seq.calls, eo.calls, seq.evals, eo.evals
        );
        let err = rel_err(&eo.tt.to_dense(), &dense);
        assert!(
            err <= 1e-10,
            "case {c}: even-odd error {err:e} ({:?})",
            eo.termination
        );
        assert_eq!(eo.termination, Termination::Converged);
        assert_eq!(eo.tt.ranks(), seq.tt.ranks(), "case {c}");
        assert!(
            eo.calls < seq.calls,
            "case {c}: {} calls even-odd, {} sequential",
            eo.calls,
            seq.calls
        );
        if sizes.len() >= 10 {
            assert!(
                2 * eo.calls <= seq.calls,
                "case {c}: {} calls even-odd, {} sequential",
                eo.calls,
                seq.calls
            );
        }
        let again = run(BondOrder::EvenOdd);
        assert_eq!(
            (again.tt, again.pivots),
            (eo.tt, eo.pivots),
            "case {c}: not deterministic"
        );
    }
}

#[test]
fn interpolates_at_pivots_and_is_deterministic() {
    let sizes = [6, 7, 5, 6];
    let truth = random_tt(&sizes, &[3, 3, 3], 7);
    let f = |idx: &[u32], out: &mut [f64]| truth.eval_batch(idx, out);
    let opts = CrossOptions {
        seed: 11,
        ..Default::default()
    };
    let a = cross(&sizes, f, &opts).unwrap();
    let b = cross(&sizes, f, &opts).unwrap();
    assert_eq!(a.tt, b.tt);
    assert_eq!(a.pivots, b.pivots);
    assert_eq!(a.evals, b.evals);
    let json = serde_json::to_string(&a.pivots).unwrap();
    let back: tt::cross::Pivots = serde_json::from_str(&json).unwrap();
    assert_eq!(back, a.pivots);
}

#[test]
fn rank_shrinks_with_loose_tolerance() {
    // A rank-2 dominant part plus a small rank-2 perturbation (1e-4 relative).
    let sizes = [7, 6, 8, 7, 6];
    let big = random_tt(&sizes, &[2, 2, 2, 2], 1);
    let small = random_tt(&sizes, &[2, 2, 2, 2], 2);
    let f = |idx: &[u32], out: &mut [f64]| {
        let mut s = vec![0.0; out.len()];
        big.eval_batch(idx, out)?;
        small.eval_batch(idx, &mut s)?;
        out.iter_mut().zip(&s).for_each(|(o, v)| *o += 1e-4 * v);
        Ok(())
    };
    let tight = cross(&sizes, f, &CrossOptions::default()).unwrap();
    assert_eq!(tight.termination, Termination::Converged);
    assert!(tight.tt.max_rank() == 4, "tight ranks {:?}", tight.tt.ranks());
    let loose_opts = CrossOptions {
        tol: 1e-2,
        initial_pivots: Some(tight.pivots.clone()),
        ..Default::default()
    };
    let loose = cross(&sizes, f, &loose_opts).unwrap();
    assert_eq!(loose.tt.max_rank(), 2, "loose ranks {:?}", loose.tt.ranks());
    let dense: Vec<f64> = {
        let idx = all_indices(&sizes);
        let mut v = vec![0.0; idx.len() / sizes.len()];
        f(&idx, &mut v).unwrap();
        v
    };
    let err = rel_err(&loose.tt.to_dense(), &dense);
    assert!(err < 1e-2, "loose error {err}");
}

/// An Ackley-like function on [-4, 4]^d (n nodes per variable) shifted by `shift`: smooth,
/// not exactly low TT rank, and needing several half-sweeps from a cold start.
fn ackley(d: usize, n: usize, shift: f64) -> impl Fn(&[u32], &mut [f64]) -> tt::Result<()> + Copy {
    move |idx: &[u32], out: &mut [f64]| {
        for (o, p) in out.iter_mut().zip(idx.chunks_exact(d)) {
            let (mut s, mut c) = (0.0, 0.0);
            for &i in p {
                let x = -4.0 + 8.0 * i as f64 / (n - 1) as f64 - shift;
                s += x * x;
                c += (2.0 * std::f64::consts::PI * x).cos();
            }
            let dd = d as f64;
            *o = -20.0 * (-0.2 * (s / dd).sqrt()).exp() - (c / dd).exp() + 20.0 + std::f64::consts::E;
        }
        Ok(())
    }
}

#[test]
fn warm_start_needs_fewer_evaluations() {
    let (d, n) = (6, 30);
    let sizes = vec![n; d];
    let opts = CrossOptions {
        tol: 1e-6,
        holdout: 300,
        ..Default::default()
    };
    let first = cross(&sizes, ackley(d, n, 0.0), &opts).unwrap();
    let g = ackley(d, n, 0.01);
    let cold = cross(&sizes, g, &opts).unwrap();
    let warm_opts = CrossOptions {
        initial_pivots: Some(first.pivots.clone()),
        ..opts.clone()
    };
    let warm = cross(&sizes, g, &warm_opts).unwrap();
    assert_eq!(cold.termination, Termination::Converged);
    assert_eq!(warm.termination, Termination::Converged);
    // 30^6 is too big for a dense check: compare on 5000 independent random points.
    let mut rng = Rng::new(77);
    let idx: Vec<u32> = (0..5000 * d).map(|_| rng.below(n) as u32).collect();
    let mut truth = vec![0.0; 5000];
    g(&idx, &mut truth).unwrap();
    for r in [&cold, &warm] {
        let mut v = vec![0.0; 5000];
        r.tt.eval_batch(&idx, &mut v).unwrap();
        let e = rel_err(&v, &truth);
        assert!(e < 1e-5, "error {e:e}");
    }
    println!("warm start: {} evals vs cold {}", warm.evals, cold.evals);
    assert!(
        warm.evals < cold.evals,
        "warm {} ({} sweeps) vs cold {} ({} sweeps)",
        warm.evals,
        warm.sweeps,
        cold.evals,
        cold.sweeps
    );
}

#[test]
fn errors_zero_nan_function_error_and_bad_arguments() {
    let sizes = [5, 5, 5];
    let zero = cross(
        &sizes,
        |_: &[u32], o: &mut [f64]| {
            o.fill(0.0);
            Ok(())
        },
        &CrossOptions::default(),
    );
    assert_eq!(zero.unwrap_err(), TtError::ZeroFunction);
    let nan = cross(
        &sizes,
        |i: &[u32], o: &mut [f64]| {
            for (v, p) in o.iter_mut().zip(i.chunks(3)) {
                *v = if p == [2, 2, 2] {
                    f64::NAN
                } else {
                    1.0 + p[0] as f64
                };
            }
            Ok(())
        },
        &CrossOptions {
            holdout: 125 * 4,
            ..Default::default()
        },
    );
    assert!(matches!(nan, Err(TtError::NonFinite(_))), "{nan:?}");
    let own = cross(
        &sizes,
        |_: &[u32], _: &mut [f64]| Err(TtError::Function("boom".into())),
        &CrossOptions::default(),
    );
    assert_eq!(own.unwrap_err(), TtError::Function("boom".into()));
    let one = |_: &[u32], o: &mut [f64]| {
        o.fill(1.0);
        Ok(())
    };
    for bad in [
        CrossOptions {
            tol: 0.0,
            ..Default::default()
        },
        CrossOptions {
            max_rank: 0,
            ..Default::default()
        },
        CrossOptions {
            max_sweeps: 0,
            ..Default::default()
        },
        CrossOptions {
            pivot_margin: 0.0,
            ..Default::default()
        },
        CrossOptions {
            pivot_margin: 1.5,
            ..Default::default()
        },
        CrossOptions {
            pivot_margin: 0.25,
            min_pivot_margin: 0.5,
            ..Default::default()
        },
        CrossOptions {
            error_search_gate: 0.0,
            ..Default::default()
        },
        // More random points than an index can hold: an error, not a capacity panic.
        CrossOptions {
            error_search_probes: usize::MAX / 2,
            ..Default::default()
        },
        CrossOptions {
            holdout: usize::MAX / 2,
            ..Default::default()
        },
    ] {
        assert!(matches!(
            cross(&sizes, one, &bad),
            Err(TtError::InvalidArgument(_))
        ));
    }
    assert!(matches!(
        cross(&[], one, &CrossOptions::default()),
        Err(TtError::InvalidArgument(_))
    ));
    assert!(matches!(
        cross(&[3, 0], one, &CrossOptions::default()),
        Err(TtError::InvalidArgument(_))
    ));
    let wrong = tt::cross::Pivots::from_point(&[5, 5], &[0, 0]);
    let o = CrossOptions {
        initial_pivots: Some(wrong),
        ..Default::default()
    };
    assert!(matches!(cross(&sizes, one, &o), Err(TtError::InvalidArgument(_))));
}

#[test]
fn budgets_give_the_right_termination() {
    let sizes = [8, 8, 8, 8, 8];
    let truth = random_tt(&sizes, &[4, 4, 4, 4], 31);
    let f = |i: &[u32], o: &mut [f64]| truth.eval_batch(i, o);
    let r = cross(
        &sizes,
        f,
        &CrossOptions {
            max_rank: 2,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(r.termination, Termination::MaxRank);
    assert!(r.tt.max_rank() <= 2);
    let r = cross(
        &sizes,
        f,
        &CrossOptions {
            max_evals: 400,
            holdout: 100,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(r.termination, Termination::MaxEvals);
    assert!(r.evals < 2000, "{}", r.evals);
    let r = cross(
        &sizes,
        f,
        &CrossOptions {
            max_sweeps: 1,
            holdout: 100,
            ..Default::default()
        },
    )
    .unwrap();
    assert!(matches!(
        r.termination,
        Termination::MaxSweeps | Termination::Converged
    ));
    assert_eq!(r.sweeps, 1);
    // Noise cannot be compressed: one half-sweep ends on the sweep budget (the rank cap
    // needs two capped half-sweeps to count).
    let noisy = |i: &[u32], o: &mut [f64]| {
        for (v, p) in o.iter_mut().zip(i.chunks(4)) {
            let h = p
                .iter()
                .fold(17u64, |h, &x| h.wrapping_mul(31).wrapping_add(x as u64 + 1));
            *v = 1.0 + ((h.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as f64) * 1e-9;
        }
        Ok(())
    };
    let o = CrossOptions {
        tol: 1e-12,
        max_sweeps: 1,
        max_rank: 20,
        holdout: 100,
        ..Default::default()
    };
    let r = cross(&[30, 30, 30, 30], noisy, &o).unwrap();
    assert_eq!(r.termination, Termination::MaxSweeps);
    assert_eq!(r.sweeps, 1);
    assert!(r.holdout_error.unwrap() > 1e-12);
}

#[test]
fn single_variable_is_exact() {
    let f = |i: &[u32], o: &mut [f64]| {
        o.iter_mut()
            .zip(i)
            .for_each(|(v, &x)| *v = (x as f64).sin() + 2.0);
        Ok(())
    };
    let r = cross(&[9], f, &CrossOptions::default()).unwrap();
    for i in 0..9 {
        assert!((r.tt.eval(&[i]).unwrap() - ((i as f64).sin() + 2.0)).abs() < 1e-15);
    }
    assert_eq!(r.evals, 9);
}

#[test]
fn skeleton_interpolation_on_fixed_pivots() {
    let sizes = [6, 7, 5, 6];
    let truth = random_tt(&sizes, &[3, 3, 3], 21);
    let f = |idx: &[u32], out: &mut [f64]| truth.eval_batch(idx, out);
    let res = cross(&sizes, f, &CrossOptions::default()).unwrap();
    let bound: usize = {
        let r = [1, 3, 3, 3, 1];
        (0..4)
            .map(|k| r[k] * sizes[k] * r[k + 1] + r[k + 1] * r[k + 1])
            .sum()
    };
    // The function the pivots came from: reproduced, at a fraction of the cross's cost.
    let mut seen = HashSet::new();
    let same = tt::cross::interpolate(&sizes, counted(&truth, &mut seen), &res.pivots, 0, 0).unwrap();
    assert_eq!(same.evals, seen.len());
    assert!(
        same.evals <= bound && same.evals < res.evals,
        "{} evals (bound {bound}, cross {})",
        same.evals,
        res.evals
    );
    assert!(same.holdout_error.is_none());
    assert!(rel_err(&same.tt.to_dense(), &truth.to_dense()) <= 1e-10);
    // Another function of the same ranks: the skeleton fits it too (nonsingular pivot
    // matrices, exact ranks), with no search, and the hold-out error says so.
    let other = random_tt(&sizes, &[3, 3, 3], 22);
    let g = |idx: &[u32], out: &mut [f64]| other.eval_batch(idx, out);
    let fit = tt::cross::interpolate(&sizes, g, &res.pivots, 100, 5).unwrap();
    let err = rel_err(&fit.tt.to_dense(), &other.to_dense());
    assert!(err <= 1e-8, "error {err:e}");
    assert!(fit.holdout_error.unwrap() <= 1e-8);
    // A function of higher rank is not fitted exactly: the skeleton is no search, and the
    // hold-out error (measured on points of the dense tensor) shows it.
    let high = random_tt(&sizes, &[5, 5, 5], 23);
    let h = |idx: &[u32], out: &mut [f64]| high.eval_batch(idx, out);
    let fit = tt::cross::interpolate(&sizes, h, &res.pivots, 100, 5).unwrap();
    let dense_err = rel_err(&fit.tt.to_dense(), &high.to_dense());
    let held = fit.holdout_error.unwrap();
    assert!(
        dense_err > 1e-3 && held > 1e-3,
        "dense {dense_err:e}, hold-out {held:e}"
    );
    assert!(
        held < 3.0 * dense_err && dense_err < 3.0 * held,
        "dense {dense_err:e}, hold-out {held:e}"
    );
    // Pivots of another grid are refused.
    let err = tt::cross::interpolate(&[6, 7, 5], f, &res.pivots, 10, 0).unwrap_err();
    assert!(matches!(err, TtError::InvalidArgument(_)), "{err}");
}

/// needles6 of the cross benchmark: a broad background and three narrow bumps (std 0.06,
/// three grid steps) on 100^6 nodes.
fn needles(p: &[u32]) -> f64 {
    const MU: [[f64; 6]; 4] = [
        [0.0; 6],
        [-0.478, -0.096, 0.493, -0.429, -0.057, -0.547],
        [-0.286, -0.136, 0.361, -0.02, 0.11, 0.231],
        [0.303, 0.277, 0.561, 0.335, -0.559, -0.303],
    ];
    const S2: [f64; 4] = [1.0 / 3.0, 0.0006, 0.0006, 0.0006];
    const W: [f64; 4] = [0.05, 1.0, 0.8, 0.6];
    (0..4)
        .map(|k| {
            let e: f64 = p
                .iter()
                .zip(&MU[k])
                .map(|(&i, m)| (-1.0 + 2.0 * i as f64 / 99.0 - m).powi(2))
                .sum();
            W[k] * (-e / (2.0 * S2[k] * 6.0)).exp()
        })
        .sum()
}

fn node(x: f64) -> u32 {
    ((x + 1.0) / 2.0 * 99.0).round() as u32
}

#[test]
fn the_error_search_finds_bumps_the_stopping_rule_missed() {
    let f = |idx: &[u32], out: &mut [f64]| {
        for (o, p) in out.iter_mut().zip(idx.chunks_exact(6)) {
            *o = needles(p);
        }
        Ok(())
    };
    let bump1: Vec<u32> = [-0.478, -0.096, 0.493, -0.429, -0.057, -0.547].map(node).to_vec();
    let bump2: Vec<u32> = [-0.286, -0.136, 0.361, -0.02, 0.11, 0.231].map(node).to_vec();
    let at = |tt: &tt::TensorTrain, p: &[u32]| {
        tt.eval(&p.iter().map(|&i| i as usize).collect::<Vec<_>>())
            .unwrap()
    };
    let opts = CrossOptions {
        tol: 1e-10,
        seed: 2,
        ..Default::default()
    };
    // Without the search: "Converged", and the tallest bump is missing (~0 in the TT).
    let plain = cross(
        &[100; 6],
        f,
        &CrossOptions {
            error_search: 0,
            error_search_probes: 0,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(plain.termination, Termination::Converged);
    assert!(plain.search_error.is_none());
    assert!((at(&plain.tt, &bump1) - needles(&bump1)).abs() > 0.5 * needles(&bump1));
    // With the default options (the search on): both found, exact to 1e-6 at their
    // centres, within the benchmark's budget.
    let searched = cross(&[100; 6], f, &opts).unwrap();
    assert_eq!(searched.termination, Termination::Converged);
    for b in [&bump1, &bump2] {
        let (t, v) = (at(&searched.tt, b), needles(b));
        assert!((t - v).abs() <= 1e-6 * v, "bump {b:?}: TT {t} vs {v}");
    }
    assert!(searched.evals <= 50_000, "{} evaluations", searched.evals);
    assert!(searched.search_evals > 0 && searched.search_evals < searched.evals);
    // The last search found nothing above the tolerance, and says how far it looked.
    assert!(
        searched.search_error.is_some_and(|e| e <= 1e-10),
        "{:?}",
        searched.search_error
    );
}

/// needles6's third bump lies 1.4-1.6 (squared distance) from the other bumps' centres and
/// 1.0 from the background's, where its tail is below 1e-80: no climb from a pivot sees
/// it. Random probes do: ~7e-4 of the box lies in its tail above 1e-13 of `max|f|`, and
/// there `|f - f_TT|` is an outlier, so the search starts there first.
#[test]
fn error_search_probes_find_a_bump_far_from_every_pivot_on_every_seed() {
    let f = |idx: &[u32], out: &mut [f64]| {
        for (o, p) in out.iter_mut().zip(idx.chunks_exact(6)) {
            *o = needles(p);
        }
        Ok(())
    };
    let bumps: Vec<Vec<u32>> = [
        [-0.478, -0.096, 0.493, -0.429, -0.057, -0.547],
        [-0.286, -0.136, 0.361, -0.02, 0.11, 0.231],
        [0.303, 0.277, 0.561, 0.335, -0.559, -0.303],
    ]
    .iter()
    .map(|c| c.map(node).to_vec())
    .collect();
    let at = |tt: &tt::TensorTrain, p: &[u32]| {
        tt.eval(&p.iter().map(|&i| i as usize).collect::<Vec<_>>())
            .unwrap()
    };
    let mut plain_missed = 0;
    for seed in 0..4 {
        let opts = CrossOptions {
            tol: 1e-10,
            seed,
            ..Default::default()
        };
        let plain = cross(
            &[100; 6],
            f,
            &CrossOptions {
                error_search: 0,
                error_search_probes: 0,
                ..opts.clone()
            },
        )
        .unwrap();
        plain_missed += bumps
            .iter()
            .filter(|b| (at(&plain.tt, b) - needles(b)).abs() > 1e-6 * needles(b))
            .count();
        // The default options: the search with 3,000 probes.
        let searched = cross(&[100; 6], f, &opts).unwrap();
        assert_eq!(searched.termination, Termination::Converged, "seed {seed}");
        for b in &bumps {
            let (t, v) = (at(&searched.tt, b), needles(b));
            assert!(
                (t - v).abs() <= 1e-6 * v,
                "seed {seed}, bump {b:?}: TT {t} vs {v}"
            );
        }
        assert!(
            searched.evals <= 50_000,
            "seed {seed}: {} evaluations",
            searched.evals
        );
        // The probes are counted: the search drew 3,000 points of its own.
        assert!(
            searched.search_evals >= 3_000,
            "seed {seed}: {}",
            searched.search_evals
        );
    }
    // Without the search, seeds 0..4 miss bumps (the test would say nothing otherwise).
    assert!(
        plain_missed >= 4,
        "{plain_missed} (seed, bump) pairs missed without the search"
    );
}

/// `exp(-0.5 x^T P x)` on `[-1, 1]^4`, `n` nodes per variable, with corrgauss5's leading
/// 4 x 4 block of `P` (dense, strongly coupled: not low rank).
fn corrgauss4(n: usize) -> impl Fn(&[u32], &mut [f64]) -> tt::Result<()> + Copy {
    const P: [[f64; 4]; 4] = [
        [1.7594, -1.0445, -0.7062, 1.7961],
        [-1.0445, 10.5634, -9.3786, 8.1129],
        [-0.7062, -9.3786, 17.7908, -15.1664],
        [1.7961, 8.1129, -15.1664, 20.6237],
    ];
    move |idx, out| {
        for (o, p) in out.iter_mut().zip(idx.chunks_exact(4)) {
            let x: Vec<f64> = p
                .iter()
                .map(|&i| -1.0 + 2.0 * i as f64 / (n - 1) as f64)
                .collect();
            let q: f64 = (0..4)
                .map(|a| (0..4).map(|b| x[a] * P[a][b] * x[b]).sum::<f64>())
                .sum();
            *o = (-0.5 * q).exp();
        }
        Ok(())
    }
}

/// Truncating pivots at the tolerance itself leaves a relative L2 error near the
/// tolerance, so the hold-out check sits on its threshold: the cross spins at unchanged
/// ranks until its sweeps run out. The default margin converges, and with the margin at 1
/// the stall rule (halving it) does too.
#[test]
fn a_pivot_margin_below_one_ends_the_spinning_at_the_holdout_threshold() {
    let (n, tol) = (60, 1e-2);
    let base = CrossOptions {
        tol,
        max_sweeps: 16,
        holdout: 400,
        ..CrossOptions::default()
    };
    let run = |pivot_margin: f64, min_pivot_margin: f64| {
        let opts = CrossOptions {
            pivot_margin,
            min_pivot_margin,
            ..base.clone()
        };
        cross(&[n; 4], corrgauss4(n), &opts).unwrap()
    };
    let spin = run(1.0, 1.0);
    let new = run(base.pivot_margin, base.min_pivot_margin);
    let stall = run(1.0, base.min_pivot_margin);
    assert_eq!(spin.termination, Termination::MaxSweeps);
    assert!(spin.holdout_error.unwrap() > tol);
    for r in [&new, &stall] {
        assert_eq!(r.termination, Termination::Converged);
        assert!(r.holdout_error.unwrap() <= tol);
        assert!(r.evals < spin.evals, "{} vs {}", r.evals, spin.evals);
    }
    // The error on 20,000 random points (the dense tensor has 13 M).
    let mut rng = Rng::new(9);
    let all: Vec<u32> = (0..20_000 * 4).map(|_| rng.below(n) as u32).collect();
    let mut want = vec![0.0; all.len() / 4];
    corrgauss4(n)(&all, &mut want).unwrap();
    let mut got = vec![0.0; want.len()];
    new.tt.eval_batch(&all, &mut got).unwrap();
    assert!(rel_err(&got, &want) <= tol, "{}", rel_err(&got, &want));
}

/// A budget cut inside a half-sweep whose new values blow the mixed pivots' TT up (here:
/// after the first half-sweep, every new value is noise ten times the function's scale)
/// returns the last finished half-sweep's TT, bit for bit, with the pivots it was built
/// on; a cut without a blow-up keeps the mixed pivots' TT.
#[test]
fn a_budget_cut_inside_a_half_sweep_does_not_return_a_blown_up_tt() {
    let sizes = vec![30; 6];
    let smooth = ackley(6, 30, 0.3);
    let opts = CrossOptions {
        tol: 1e-6,
        rook_passes: 1,
        max_rank: 30,
        holdout: 200,
        ..Default::default()
    };
    let finished = cross(
        &sizes,
        smooth,
        &CrossOptions {
            max_sweeps: 1,
            ..opts.clone()
        },
    )
    .unwrap();
    assert_eq!(finished.termination, Termination::MaxSweeps);
    let two = cross(
        &sizes,
        smooth,
        &CrossOptions {
            max_sweeps: 2,
            ..opts.clone()
        },
    )
    .unwrap();
    let switch = finished.evals;
    let budget = (finished.evals + two.evals) / 2;
    let same_tt =
        |a: &TensorTrain, b: &TensorTrain| a.cores().iter().zip(b.cores()).all(|(x, y)| x.data == y.data);
    let run = |noisy: bool| {
        let mut seen = 0usize;
        let f = |idx: &[u32], out: &mut [f64]| {
            smooth(idx, out)?;
            for (o, p) in out.iter_mut().zip(idx.chunks_exact(6)) {
                if noisy && seen >= switch {
                    let h = p
                        .iter()
                        .fold(7u64, |h, &x| h.wrapping_mul(131).wrapping_add(x as u64 + 1));
                    *o = 100.0
                        * (((h.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 11) as f64) / (1u64 << 53) as f64
                            - 0.5);
                }
                seen += 1;
            }
            Ok(())
        };
        cross(
            &sizes,
            f,
            &CrossOptions {
                max_evals: budget,
                ..opts.clone()
            },
        )
        .unwrap()
    };
    let cut = run(false);
    assert_eq!(cut.termination, Termination::MaxEvals);
    assert_eq!(cut.sweeps, 1);
    assert!(
        !same_tt(&cut.tt, &finished.tt),
        "no blow-up: the mixed pivots' TT is kept"
    );
    let blown = run(true);
    assert_eq!(blown.termination, Termination::MaxEvals);
    assert!(
        same_tt(&blown.tt, &finished.tt),
        "the finished half-sweep's TT is returned"
    );
    assert_eq!(blown.pivots.ranks(), finished.pivots.ranks());
    assert_eq!(blown.holdout_error, finished.holdout_error);
}

/// `growth_divisor` 2 grows a bond's rank by r/2 per pass (from rank 6) instead of r/4:
/// on an exact rank-16 tensor it recovers the tensor (dense check) in fewer calls of `f`
/// than the default, and 0 or 5 are refused.
#[test]
fn faster_rank_growth_recovers_the_tensor_in_fewer_passes() {
    let sizes = [24, 24, 24, 24];
    let truth = random_tt(&sizes, &[16, 16, 16], 7);
    let dense = truth.to_dense();
    let idx = all_indices(&sizes);
    let run = |growth_divisor: usize| {
        let mut seen = HashSet::new();
        let res = cross(
            &sizes,
            counted(&truth, &mut seen),
            &CrossOptions {
                tol: 1e-10,
                growth_divisor,
                ..CrossOptions::default()
            },
        )
        .unwrap();
        let mut approx = vec![0.0; dense.len()];
        res.tt.eval_batch(&idx, &mut approx).unwrap();
        assert_eq!(
            res.termination,
            Termination::Converged,
            "divisor {growth_divisor}"
        );
        assert!(rel_err(&approx, &dense) < 1e-8, "divisor {growth_divisor}");
        res.calls
    };
    let (slow, fast) = (run(4), run(2));
    assert!(fast < slow, "calls: divisor 2 {fast}, divisor 4 {slow}");
    for bad in [0, 5] {
        let opts = CrossOptions {
            growth_divisor: bad,
            ..CrossOptions::default()
        };
        let err = cross(&sizes, |_: &[u32], _: &mut [f64]| Ok(()), &opts).unwrap_err();
        assert!(matches!(err, TtError::InvalidArgument(_)), "{bad}: {err}");
    }
}

/// `CrossOptions::mid_sweep_stop`: after a half-sweep that only missed the hold-out, the
/// cross stops at the bond update that settles it instead of finishing the half-sweep.
/// On ackley (5 variables of 16 nodes, tolerance 1e-6, seeds 0..8) it must fire on some
/// seed (fewer evaluations than without it), and every result must be as accurate as
/// the option asks, checked on all 16^5 points against the function itself.
#[test]
fn a_cross_stops_inside_a_half_sweep_once_the_hold_out_agrees() {
    let (d, n) = (5, 16);
    let sizes = vec![n; d];
    let f = ackley(d, n, 0.3);
    let all = all_indices(&sizes);
    let mut truth = vec![0.0; all.len() / d];
    f(&all, &mut truth).unwrap();
    let mut fired = 0;
    for seed in 0..8 {
        let opts = |stop: bool| CrossOptions {
            tol: 1e-6,
            holdout: 300,
            seed,
            mid_sweep_stop: stop,
            ..Default::default()
        };
        let on = cross(&sizes, f, &opts(true)).unwrap();
        let off = cross(&sizes, f, &opts(false)).unwrap();
        assert_eq!(on.termination, Termination::Converged, "seed {seed}");
        let err = rel_err(&on.tt.to_dense(), &truth);
        assert!(err <= 1e-6, "seed {seed}: error {err:e} on every point");
        if on.evals < off.evals {
            fired += 1;
            let he = on.holdout_error.expect("a hold-out set");
            assert!(he <= MID_SWEEP_STOP_FACTOR * 1e-6, "seed {seed}: hold-out {he:e}");
        } else {
            // Not fired: the same cross, bit for bit.
            assert_eq!(on.evals, off.evals, "seed {seed}");
            let same = on
                .tt
                .cores()
                .iter()
                .zip(off.tt.cores())
                .all(|(a, b)| a.data == b.data);
            assert!(same, "seed {seed}: another TT without a mid-sweep stop");
        }
    }
    // Seeds 2 and 5 when written (8,805 against 10,502 and 9,901 against 12,011).
    assert!(fired > 0);
}
