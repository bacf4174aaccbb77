//! Sampling from `Pr ∝ T^2`: chi-square goodness of fit against the dense distribution.

use tt::rng::Rng;
use tt::sample::{sample, Sampler};
use tt::{Core, TensorTrain};

fn random_tt(sizes: &[usize], ranks: &[usize], seed: u64) -> TensorTrain {
    let mut rng = Rng::new(seed);
    let d = sizes.len();
    let mut r = vec![1];
    r.extend_from_slice(ranks);
    r.push(1);
    let cores = (0..d)
        .map(|k| Core::from_fn(r[k], sizes[k], r[k + 1], |_, _, _| rng.normal()))
        .collect();
    TensorTrain::new(cores).unwrap()
}

/// Upper `q` quantile of chi-square with `k` degrees of freedom (Wilson-Hilferty), for the
/// standard normal quantile `z` of `q`.
fn chi2_quantile(k: f64, z: f64) -> f64 {
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}
const Z_0999: f64 = 3.090_232;

/// Chi-square statistic of `counts` against probabilities `prob` (not necessarily
/// normalised), pooling cells of expected count < 5 into one; returns (statistic, dof).
fn chi2(counts: &[usize], prob: &[f64]) -> (f64, f64) {
    let n: usize = counts.iter().sum();
    let z: f64 = prob.iter().sum();
    let (mut stat, mut cells) = (0.0, 0usize);
    let (mut pool_obs, mut pool_exp) = (0.0, 0.0);
    for (&c, &p) in counts.iter().zip(prob) {
        let e = n as f64 * p / z;
        if e < 5.0 {
            pool_obs += c as f64;
            pool_exp += e;
        } else {
            stat += (c as f64 - e).powi(2) / e;
            cells += 1;
        }
    }
    if pool_exp > 0.0 {
        stat += (pool_obs - pool_exp).powi(2) / pool_exp.max(1e-300);
        cells += 1;
    }
    (stat, (cells - 1) as f64)
}

fn histogram(samples: &[u32], sizes: &[usize]) -> Vec<usize> {
    let total: usize = sizes.iter().product();
    let mut counts = vec![0; total];
    for s in samples.chunks_exact(sizes.len()) {
        let lin = s.iter().zip(sizes).fold(0, |acc, (&i, &n)| acc * n + i as usize);
        counts[lin] += 1;
    }
    counts
}

#[test]
fn samples_follow_the_squared_tt() {
    let sizes = [3, 4, 3];
    let tt = random_tt(&sizes, &[2, 2], 7);
    let mut rng = Rng::new(11);
    let samples = sample(&tt, 60_000, &mut rng).unwrap();
    assert_eq!(samples.len(), 180_000);
    let counts = histogram(&samples, &sizes);
    let dense = tt.to_dense();
    let p2: Vec<f64> = dense.iter().map(|x| x * x).collect();
    let (stat, dof) = chi2(&counts, &p2);
    let limit = chi2_quantile(dof, Z_0999);
    eprintln!("chi2 = {stat:.1} on {dof} dof, 0.999 quantile {limit:.1}");
    assert!(stat < limit, "chi2 {stat} >= {limit} ({dof} dof)");
    // The test has power: the same counts reject Pr ∝ |T|.
    let p1: Vec<f64> = dense.iter().map(|x| x.abs()).collect();
    let (stat1, dof1) = chi2(&counts, &p1);
    assert!(stat1 > chi2_quantile(dof1, Z_0999), "|T| not rejected: {stat1}");
}

#[test]
fn conditioned_samples_follow_the_conditional() {
    let sizes = [4, 3, 5];
    let tt = random_tt(&sizes, &[3, 2], 8);
    let s = Sampler::new(&tt);
    let row = s.tt().prefix_vector(&[2]).unwrap();
    let mut rng = Rng::new(12);
    let mut out = vec![0u32; 40_000 * 2];
    s.sample_from(&row, 40_000, &mut rng, &mut out).unwrap();
    let counts = histogram(&out, &sizes[1..]);
    let dense = tt.to_dense();
    let p: Vec<f64> = dense[2 * 15..3 * 15].iter().map(|x| x * x).collect();
    let (stat, dof) = chi2(&counts, &p);
    assert!(stat < chi2_quantile(dof, Z_0999), "chi2 {stat} ({dof} dof)");
}

#[test]
fn same_seed_same_samples_and_bad_input_errors() {
    let tt = random_tt(&[3, 3], &[2], 9);
    let a = sample(&tt, 50, &mut Rng::new(1)).unwrap();
    let b = sample(&tt, 50, &mut Rng::new(1)).unwrap();
    assert_eq!(a, b);
    assert!(a.iter().all(|&i| i < 3));
    let zero = TensorTrain::constant(&[2, 2], 0.0).unwrap();
    assert!(sample(&zero, 3, &mut Rng::new(1)).is_err());
    let s = Sampler::new(&tt);
    let mut out = vec![0; 4];
    assert!(s
        .sample_from(&[1.0, 2.0, 3.0], 4, &mut Rng::new(1), &mut out)
        .is_err());
    assert!(s.sample_from(&[1.0], 0, &mut Rng::new(1), &mut out).is_err());
    // A one-variable TT: the distribution is the squared vector.
    let one = TensorTrain::new(vec![Core::from_data(1, 3, 1, vec![0.0, 1.0, -2.0]).unwrap()]).unwrap();
    let x = sample(&one, 10_000, &mut Rng::new(3)).unwrap();
    assert!(!x.contains(&0));
    let twos = x.iter().filter(|&&i| i == 2).count();
    assert!((7_600..8_400).contains(&twos), "{twos}");
}
