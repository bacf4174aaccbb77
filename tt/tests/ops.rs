//! Property tests of the TT operations against dense brute force on small random trains
//! (d <= 4, n <= 4, ranks <= 3). 32 cases per property keep the debug suite fast.

use proptest::prelude::*;
use tt::algebra::{add, axpby, hadamard, scale};
use tt::condition::condition_on_indices;
use tt::contract::{dot, dot_log, log_norm, norm, sum, sum_over};
use tt::rng::Rng;
use tt::round::round;
use tt::svd::tt_svd;
use tt::tensor_train::unravel;
use tt::{Core, TensorTrain};

/// A TT with standard normal entries (the crate's own generator is test-private).
fn random_tt(sizes: &[usize], inner: &[usize], seed: u64) -> TensorTrain {
    let mut rng = Rng::new(seed);
    let mut r = vec![1];
    r.extend_from_slice(inner);
    r.push(1);
    let cores = (0..sizes.len())
        .map(|k| Core::from_fn(r[k], sizes[k], r[k + 1], |_, _, _| rng.normal()))
        .collect();
    TensorTrain::new(cores).unwrap()
}

/// Sizes, two rank profiles and two seeds: a pair of TTs with equal mode sizes.
fn pair() -> impl Strategy<Value = (TensorTrain, TensorTrain)> {
    (1usize..=4)
        .prop_flat_map(|d| {
            (
                prop::collection::vec(1usize..=4, d),
                prop::collection::vec(1usize..=3, d - 1),
                prop::collection::vec(1usize..=3, d - 1),
                any::<u64>(),
            )
        })
        .prop_map(|(sizes, ra, rb, seed)| {
            (
                random_tt(&sizes, &ra, seed),
                random_tt(&sizes, &rb, seed.wrapping_add(1)),
            )
        })
}

fn one() -> impl Strategy<Value = TensorTrain> {
    pair().prop_map(|(a, _)| a)
}

fn dense_dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Largest rank profile entry-wise allowed: rounding never increases a bond.
fn ranks_le(a: &TensorTrain, b: &TensorTrain) -> bool {
    a.ranks().iter().zip(b.ranks()).all(|(x, y)| *x <= y)
}

/// `cases` cases from a fixed seed (the same cases on every run), with no failure file.
fn fixed_config(cases: u32) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x0b5_5eed),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(fixed_config(32))]

    #[test]
    fn inner_products_are_symmetric_and_match_dense((a, b) in pair()) {
        let (da, db) = (a.to_dense(), b.to_dense());
        let want = dense_dot(&da, &db);
        let scale_ab = (dense_dot(&da, &da) * dense_dot(&db, &db)).sqrt();
        let ab = dot(&a, &b).unwrap();
        prop_assert!((ab - want).abs() <= 1e-12 * (1.0 + scale_ab));
        prop_assert!((ab - dot(&b, &a).unwrap()).abs() <= 1e-12 * (1.0 + scale_ab));
        let (s, l) = dot_log(&a, &b).unwrap();
        prop_assert!((s * l.exp() - want).abs() <= 1e-12 * (1.0 + scale_ab));
        let na = dense_dot(&da, &da).sqrt();
        prop_assert!((norm(&a) - na).abs() <= 1e-12 * na);
        prop_assert!((log_norm(&a) - na.ln()).abs() <= 1e-12 * (1.0 + na.ln().abs()));
    }

    #[test]
    fn norm_of_a_sum_expands((a, b) in pair()) {
        let lhs = norm(&add(&a, &b).unwrap()).powi(2);
        let (na, nb) = (norm(&a), norm(&b));
        let rhs = na * na + nb * nb + 2.0 * dot(&a, &b).unwrap();
        prop_assert!((lhs - rhs).abs() <= 1e-11 * (na + nb).powi(2));
    }

    #[test]
    fn hadamard_then_sum_is_the_inner_product((a, b) in pair()) {
        let h = sum(&hadamard(&a, &b).unwrap());
        let s = (norm(&a) * norm(&b)).max(1.0);
        prop_assert!((h - dot(&a, &b).unwrap()).abs() <= 1e-11 * s);
        prop_assert!((sum(&a) - a.to_dense().iter().sum::<f64>()).abs() <= 1e-11 * (1.0 + norm(&a)));
    }

    #[test]
    fn rounding_a_doubled_train_is_exact_and_no_larger(a in one()) {
        let doubled = add(&a, &a).unwrap();
        let r = round(&doubled, 1e-10, 64).unwrap();
        prop_assert!(ranks_le(&r, &a), "{:?} vs {:?}", r.ranks(), a.ranks());
        let want = scale(&a, 2.0).to_dense();
        prop_assert!(dist(&r.to_dense(), &want) <= 1e-9 * norm(&doubled));
    }

    #[test]
    fn rounding_meets_the_tolerance_and_the_cap((a, b) in pair(), tol in 0.0f64..0.5, cap in 1usize..=4) {
        let s = axpby(1.0, &a, 0.1, &b).unwrap();
        let dense = s.to_dense();
        let r = round(&s, tol, 64).unwrap();
        prop_assert!(dist(&r.to_dense(), &dense) <= tol * norm(&s) * (1.0 + 1e-9) + 1e-12);
        prop_assert!(ranks_le(&r, &s));
        prop_assert!(round(&s, tol, cap).unwrap().max_rank() <= cap);
    }

    #[test]
    fn tt_svd_of_a_train_recovers_it(a in one(), tol in 0.0f64..0.3) {
        let dense = a.to_dense();
        let exact = tt_svd(&dense, &a.sizes(), 1e-10, 64).unwrap();
        prop_assert!(ranks_le(&exact, &a));
        prop_assert!(dist(&exact.to_dense(), &dense) <= 1e-9 * norm(&a));
        let loose = tt_svd(&dense, &a.sizes(), tol, 64).unwrap();
        prop_assert!(dist(&loose.to_dense(), &dense) <= tol * norm(&a) * (1.0 + 1e-9) + 1e-12);
    }

    #[test]
    fn marginals_and_conditionals_match_dense(a in one(), mask in 0u32..16, pick in any::<u64>()) {
        let (d, sizes, dense) = (a.dim(), a.sizes(), a.to_dense());
        let vars: Vec<usize> = (0..d).filter(|k| mask >> k & 1 == 1).collect();
        let mut idx = vec![0; d];
        if vars.len() < d {
            let m = sum_over(&a, &vars).unwrap();
            let kept: Vec<usize> = (0..d).filter(|k| !vars.contains(k)).collect();
            let mut want = vec![0.0; m.to_dense().len()];
            for (l, &v) in dense.iter().enumerate() {
                unravel(l, &sizes, &mut idx);
                want[kept.iter().fold(0, |t, &k| t * sizes[k] + idx[k])] += v;
            }
            prop_assert!(dist(&m.to_dense(), &want) <= 1e-11 * (1.0 + norm(&a)));
        } else {
            prop_assert!(sum_over(&a, &vars).is_err());
        }
        // Condition on a random prefix of length 0..d.
        let mut rng = Rng::new(pick);
        let m = rng.below(d);
        let prefix: Vec<usize> = sizes[..m].iter().map(|&n| rng.below(n)).collect();
        let c = condition_on_indices(&a, &prefix).unwrap().to_dense();
        let slice: Vec<f64> = dense
            .iter()
            .enumerate()
            .filter(|(l, _)| {
                unravel(*l, &sizes, &mut idx);
                idx[..m] == prefix[..]
            })
            .map(|(_, &v)| v)
            .collect();
        prop_assert_eq!(c.len(), slice.len());
        prop_assert!(dist(&c, &slice) <= 1e-12 * (1.0 + norm(&a)));
    }
}
