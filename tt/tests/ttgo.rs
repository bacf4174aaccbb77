//! TTGO against brute force on small random TTs of exact low rank.

use tt::rng::Rng;
use tt::tensor_train::unravel;
use tt::ttgo::{maximize, minimize, Ttgo, TtgoOptions, VarKind};
use tt::{Core, Grid, Interp, TensorTrain, TtFunction};

/// A random TT with the given sizes and inner ranks, standard normal entries.
fn random_tt(sizes: &[usize], ranks: &[usize], rng: &mut Rng) -> TensorTrain {
    let d = sizes.len();
    let mut r = vec![1];
    r.extend_from_slice(ranks);
    r.push(1);
    let cores = (0..d)
        .map(|k| Core::from_fn(r[k], sizes[k], r[k + 1], |_, _, _| rng.normal()))
        .collect();
    TensorTrain::new(cores).unwrap()
}

/// A random case: d in 1..=6, sizes in 2..=8, ranks in 1..=3.
fn random_case(rng: &mut Rng) -> TensorTrain {
    let d = 1 + rng.below(6);
    let sizes: Vec<usize> = (0..d).map(|_| 2 + rng.below(7)).collect();
    let ranks: Vec<usize> = (1..d).map(|_| 1 + rng.below(3)).collect();
    random_tt(&sizes, &ranks, rng)
}

fn dense_max_min(tt: &TensorTrain) -> (f64, f64) {
    let dense = tt.to_dense();
    let max = dense.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let min = dense.iter().copied().fold(f64::INFINITY, f64::min);
    (max, min)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-9 * (1.0 + b.abs())
}

/// Checks that `value` is the TT value at `index`.
fn consistent(tt: &TensorTrain, index: &[usize], value: f64) -> bool {
    close(tt.eval(index).unwrap(), value)
}

#[test]
fn exhaustive_beam_finds_the_exact_optimum() {
    let mut rng = Rng::new(1);
    for case in 0..150 {
        let tt = random_case(&mut rng);
        let sizes = tt.sizes();
        let prefixes: usize = sizes[..sizes.len() - 1].iter().product();
        let (max, min) = dense_max_min(&tt);
        // Refinement off: the beam alone must be exact when it cannot prune.
        for (refine, eps) in [(0, 1e-3), (0, 1.0), (2, 1e-3)] {
            let opts = TtgoOptions {
                beam: prefixes,
                refine_passes: refine,
                peak_eps: eps,
                ..Default::default()
            };
            let hi = maximize(&tt, &opts).unwrap();
            let lo = minimize(&tt, &opts).unwrap();
            assert!(
                close(hi.value, max),
                "case {case} {sizes:?}: max {} vs {max}",
                hi.value
            );
            assert!(
                close(lo.value, min),
                "case {case} {sizes:?}: min {} vs {min}",
                lo.value
            );
            assert!(consistent(&tt, &hi.index, hi.value) && consistent(&tt, &lo.index, lo.value));
        }
    }
}

#[test]
fn beam_of_ten_finds_the_optimum_in_most_cases() {
    let mut rng = Rng::new(2);
    let opts = TtgoOptions {
        beam: 10,
        ..Default::default()
    };
    let no_refine = TtgoOptions {
        refine_passes: 0,
        ..opts.clone()
    };
    let (mut hits, mut hits_min, mut hits_plain) = (0, 0, 0);
    let cases = 200;
    for _ in 0..cases {
        let tt = random_case(&mut rng);
        let (max, min) = dense_max_min(&tt);
        let hi = maximize(&tt, &opts).unwrap();
        let lo = minimize(&tt, &opts).unwrap();
        let plain = maximize(&tt, &no_refine).unwrap();
        assert!(hi.value <= max + 1e-9 * (1.0 + max.abs()) && consistent(&tt, &hi.index, hi.value));
        assert!(lo.value >= min - 1e-9 * (1.0 + min.abs()) && consistent(&tt, &lo.index, lo.value));
        // Refinement never loses what the beam found.
        assert!(hi.value >= plain.value - 1e-12 * (1.0 + plain.value.abs()));
        hits += close(hi.value, max) as usize;
        hits_min += close(lo.value, min) as usize;
        hits_plain += close(plain.value, max) as usize;
    }
    eprintln!(
        "K = 10: max {hits}/{cases}, min {hits_min}/{cases}, max without refinement {hits_plain}/{cases}"
    );
    assert!(hits >= 180, "maximize found the optimum in {hits}/{cases} cases");
    assert!(
        hits_min >= 180,
        "minimize found the optimum in {hits_min}/{cases} cases"
    );
}

#[test]
fn conditioned_batch_matches_brute_force_over_completions() {
    let mut rng = Rng::new(3);
    for case in 0..30 {
        // Two state variables (one uniform, one periodic), then a discrete, a uniform and
        // a periodic action variable.
        let sizes = [
            2 + rng.below(5),
            2 + rng.below(5),
            2 + rng.below(3),
            2 + rng.below(7),
            2 + rng.below(7),
        ];
        let ranks: Vec<usize> = (0..4).map(|_| 1 + rng.below(3)).collect();
        let tt = random_tt(&sizes, &ranks, &mut rng);
        let grids = vec![
            Grid::uniform(-1.0, 1.0, sizes[0]).unwrap(),
            Grid::periodic(0.0, 6.0, sizes[1]).unwrap(),
            Grid::discrete((0..sizes[2]).map(|i| i as f64 * 10.0).collect()).unwrap(),
            Grid::uniform(0.0, 1.0, sizes[3]).unwrap(),
            Grid::periodic(-3.0, 3.0, sizes[4]).unwrap(),
        ];
        let interp = if case % 2 == 0 {
            Interp::Linear
        } else {
            Interp::Cubic
        };
        let f = TtFunction::with_interp(tt.clone(), grids, interp).unwrap();
        let free = sizes[2] * sizes[3] * sizes[4];
        let opts = TtgoOptions {
            beam: sizes[2] * sizes[3],
            refine_passes: case % 3,
            ..Default::default()
        };
        let g = Ttgo::new(&f, 2, &opts).unwrap();
        assert_eq!((g.n_prefix(), g.n_free()), (2, 3));
        let dense = tt.to_dense();
        let n_states = sizes[0] * sizes[1];
        let mut states = Vec::new();
        for s in 0..n_states {
            states.extend(f.point_of(&[s / sizes[1], s % sizes[1]]));
        }
        let mut idx = vec![0u32; n_states * 3];
        let mut val = vec![0.0; n_states];
        g.argmax_batch(&states, &mut idx, &mut val).unwrap();
        for s in 0..n_states {
            let want = dense[s * free..(s + 1) * free]
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(close(val[s], want), "case {case} state {s}: {} vs {want}", val[s]);
            let full = [
                s / sizes[1],
                s % sizes[1],
                idx[3 * s] as usize,
                idx[3 * s + 1] as usize,
                idx[3 * s + 2] as usize,
            ];
            assert!(consistent(&tt, &full, val[s]), "case {case} state {s}");
        }
    }
}

#[test]
fn conditioned_rows_and_off_node_states_agree_with_the_function() {
    let mut rng = Rng::new(4);
    let tt = random_tt(&[5, 6, 4, 7], &[3, 2, 3], &mut rng);
    let grids = vec![
        Grid::uniform(0.0, 1.0, 5).unwrap(),
        Grid::uniform(0.0, 1.0, 6).unwrap(),
        Grid::uniform(0.0, 1.0, 4).unwrap(),
        Grid::periodic(0.0, 1.0, 7).unwrap(),
    ];
    let f = TtFunction::with_interp(tt, grids, Interp::Linear).unwrap();
    let g = Ttgo::new(
        &f,
        1,
        &TtgoOptions {
            beam: 24,
            ..Default::default()
        },
    )
    .unwrap();
    let mut scratch = Default::default();
    for p in 0..20 {
        let x = p as f64 / 19.0 * 1.1 - 0.05;
        let mut idx = [0u32; 3];
        let v = g.argmax_with(&[x], &mut scratch, &mut idx).unwrap();
        // The value is the function's at (x, chosen nodes) ...
        let pt = [x, idx[0] as f64 / 5.0, idx[1] as f64 / 3.0, idx[2] as f64 / 7.0];
        assert!(close(f.eval(&pt).unwrap(), v), "x = {x}");
        // ... and no completion on the grid beats it (exhaustive beam: 6 * 4 prefixes).
        let mut best = f64::NEG_INFINITY;
        let mut sub = [0usize; 3];
        for lin in 0..6 * 4 * 7 {
            unravel(lin, &[6, 4, 7], &mut sub);
            let q = [x, sub[0] as f64 / 5.0, sub[1] as f64 / 3.0, sub[2] as f64 / 7.0];
            best = best.max(f.eval(&q).unwrap());
        }
        assert!(close(v, best), "x = {x}: {v} vs {best}");
        // The row-vector entry point gives the same answer.
        let row = g.shifted().prefix_vector(&[x]).unwrap();
        let mut idx2 = [0u32; 3];
        let v2 = g.argmax_row_with(&row, &mut scratch, &mut idx2).unwrap();
        assert_eq!(idx, idx2);
        assert!(close(v, v2));
    }
}

#[test]
fn wide_beams_single_variables_and_ties_do_not_fail() {
    let mut rng = Rng::new(5);
    let wide = TtgoOptions {
        beam: 1000,
        ..Default::default()
    };
    // d = 1, K > n.
    let tt = random_tt(&[5], &[], &mut rng);
    let (max, min) = dense_max_min(&tt);
    assert!(close(maximize(&tt, &wide).unwrap().value, max));
    assert!(close(minimize(&tt, &wide).unwrap().value, min));
    // K > n_1 on a longer TT, and K = 1.
    let tt = random_tt(&[3, 4, 5], &[2, 2], &mut rng);
    let (max, _) = dense_max_min(&tt);
    assert!(close(maximize(&tt, &wide).unwrap().value, max));
    let narrow = TtgoOptions {
        beam: 1,
        ..Default::default()
    };
    let o = maximize(&tt, &narrow).unwrap();
    assert!(o.value <= max + 1e-12 && consistent(&tt, &o.index, o.value));
    // Ties everywhere: a constant, and a TT with identical slices.
    let c = TensorTrain::constant(&[3, 4, 2], -2.5).unwrap();
    let o = maximize(&c, &TtgoOptions::default()).unwrap();
    assert!(close(o.value, -2.5) && o.index.len() == 3);
    assert!(close(minimize(&c, &wide).unwrap().value, -2.5));
    let core = Core::from_fn(1, 4, 1, |_, i, _| [1.0, 3.0, 3.0, -3.0][i]);
    let tied = TensorTrain::new(vec![core.clone(), core.clone(), core]).unwrap();
    assert!(close(
        maximize(&tied, &TtgoOptions::default()).unwrap().value,
        27.0
    ));
    assert!(close(
        minimize(&tied, &TtgoOptions::default()).unwrap().value,
        -27.0
    ));
    // Sizes of one.
    let tt = random_tt(&[1, 3, 1], &[2, 2], &mut rng);
    let (max, _) = dense_max_min(&tt);
    assert!(close(maximize(&tt, &TtgoOptions::default()).unwrap().value, max));
    // Conditioned with one free variable and a wide beam; discrete kinds given explicitly.
    let f = TtFunction::with_interp(
        random_tt(&[3, 4], &[2], &mut rng),
        vec![
            Grid::uniform(0.0, 1.0, 3).unwrap(),
            Grid::uniform(0.0, 1.0, 4).unwrap(),
        ],
        Interp::Linear,
    )
    .unwrap();
    let opts = TtgoOptions {
        kinds: vec![VarKind::Discrete; 2],
        ..wide.clone()
    };
    let g = Ttgo::new(&f, 1, &opts).unwrap();
    let (mut idx, mut val) = ([0u32; 3], [0.0; 3]);
    g.argmax_batch(&[0.0, 0.5, 1.0], &mut idx, &mut val).unwrap();
    for (s, (&i, &v)) in idx.iter().zip(&val).enumerate() {
        let want = (0..4)
            .map(|j| f.tt.eval(&[s, j]).unwrap())
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(close(v, want) && close(f.tt.eval(&[s, i as usize]).unwrap(), want));
    }
}

#[test]
fn bad_arguments_are_errors() {
    let mut rng = Rng::new(6);
    let tt = random_tt(&[3, 4], &[2], &mut rng);
    let bad = |o: TtgoOptions| maximize(&tt, &o).is_err();
    assert!(bad(TtgoOptions {
        beam: 0,
        ..Default::default()
    }));
    assert!(bad(TtgoOptions {
        peak_eps: 2.0,
        ..Default::default()
    }));
    assert!(bad(TtgoOptions {
        shift_margin: -1.0,
        ..Default::default()
    }));
    assert!(bad(TtgoOptions {
        kinds: vec![VarKind::Discrete],
        ..Default::default()
    }));
    let f = TtFunction::with_interp(
        tt,
        vec![
            Grid::uniform(0.0, 1.0, 3).unwrap(),
            Grid::uniform(0.0, 1.0, 4).unwrap(),
        ],
        Interp::Linear,
    )
    .unwrap();
    assert!(Ttgo::new(&f, 2, &TtgoOptions::default()).is_err());
    let g = Ttgo::new(&f, 1, &TtgoOptions::default()).unwrap();
    let (mut idx, mut val) = ([0u32; 2], [0.0; 2]);
    assert!(g.argmax_batch(&[0.0], &mut idx, &mut val).is_err());
    assert!(g.argmax_batch(&[0.0, 1.0], &mut idx[..1], &mut val).is_err());
    assert!(g
        .argmax_row_with(&[1.0; 5], &mut Default::default(), &mut idx[..1])
        .is_err());
}

/// A broad rank-1 background (max 0.05 at the centre) plus a spike of height 1 at one grid
/// point far from it: rank 2. The norm beam follows the background's mass.
fn spike_over_background(x: &[usize], n: usize) -> TensorTrain {
    let d = x.len();
    let centre = (n / 2) as f64;
    let background: Vec<Core> = (0..d)
        .map(|k| {
            let a = if k == 0 { 0.05 } else { 1.0 };
            Core::from_fn(1, n, 1, |_, i, _| {
                a * (-((i as f64 - centre) / 12.0).powi(2)).exp()
            })
        })
        .collect();
    let spike: Vec<Core> = (0..d)
        .map(|k| Core::from_fn(1, n, 1, |_, i, _| if i == x[k] { 1.0 } else { 0.0 }))
        .collect();
    let (b, s) = (
        TensorTrain::new(background).unwrap(),
        TensorTrain::new(spike).unwrap(),
    );
    tt::algebra::add(&b, &s).unwrap()
}

#[test]
fn a_spike_the_beam_misses_is_found_from_a_start_near_it() {
    let x = [2usize, 17, 3, 16, 1, 18];
    let tt = spike_over_background(&x, 20);
    let peak = tt.eval(&x).unwrap();
    assert!(peak > 1.0 && peak < 1.06, "{peak}");
    let opts = TtgoOptions::default();
    // The documented limitation: the beam (K = 20) keeps the background's heavy prefixes.
    let plain = maximize(&tt, &opts).unwrap();
    assert!(
        plain.value < 0.06,
        "the beam found the spike after all: {plain:?}"
    );
    // From a start on it (as a cross's pivot on a peak it found), refinement keeps it. (A
    // one-point spike is invisible one coordinate away; a smooth bump is climbed from near.)
    let found = tt::ttgo::maximize_from(&tt, &opts, &[vec![10; 6], x.to_vec()]).unwrap();
    assert_eq!(found.index, x.to_vec());
    assert!(close(found.value, peak));
    // Starts that lead nowhere better leave the beam's answer; a bad start is an error.
    let same = tt::ttgo::maximize_from(&tt, &opts, &[vec![10; 6]]).unwrap();
    assert!(close(same.value, plain.value));
    assert!(tt::ttgo::maximize_from(&tt, &opts, &[vec![20; 6]]).is_err());
    let low = tt::ttgo::minimize_from(&tt, &opts, &[x.to_vec()]).unwrap();
    assert!(low.value <= plain.value);
}

#[test]
fn pivot_points_are_the_pivots_prefix_then_suffix() {
    let sizes = [4usize, 5, 6];
    let p = tt::cross::Pivots::from_point(&sizes, &[1, 2, 3]);
    assert_eq!(p.points(), vec![vec![1usize, 2, 3]]);
    // Two pivots on bond 0 ((0 | 4, 5) and (3 | 1, 2)), one on bond 1 ((1, 2 | 3)).
    let p = tt::cross::Pivots {
        sizes: sizes.to_vec(),
        rows: vec![vec![0, 3], vec![1, 2]],
        cols: vec![vec![4, 5, 1, 2], vec![3]],
    };
    p.validate(&sizes).unwrap();
    assert_eq!(p.points(), vec![vec![0usize, 4, 5], vec![3, 1, 2], vec![1, 2, 3]]);
}

/// A state's policy is the same alone or in any batch, bit for bit (the beams of a batch
/// run together; ranks large enough for Gram-table sites).
#[test]
fn batched_queries_equal_single_queries_bit_for_bit() {
    let mut rng = Rng::new(21);
    // Free cores (8, 20, 12), (12, 20, 12), (12, 2, 6), (6, 20, 1): the second is scored
    // by its Gram table.
    let sizes = [9, 7, 20, 20, 2, 20];
    let tt = random_tt(&sizes, &[4, 8, 12, 12, 6], &mut rng);
    let grids: Vec<Grid> = sizes
        .iter()
        .enumerate()
        .map(|(k, &n)| {
            if n == 2 {
                Grid::discrete(vec![0.0, 1.0]).unwrap()
            } else {
                Grid::uniform(-1.0, 1.0 + k as f64, n).unwrap()
            }
        })
        .collect();
    let f = TtFunction::with_interp(tt, grids, Interp::Cubic).unwrap();
    let n = 37;
    let states: Vec<f64> = (0..2 * n)
        .map(|i| rng.range(-1.0, 1.0 + (i % 2) as f64))
        .collect();
    for (beam, refine) in [(1, 0), (4, 0), (10, 3), (30, 1)] {
        let opts = TtgoOptions {
            beam,
            refine_passes: refine,
            ..Default::default()
        };
        let g = Ttgo::new(&f, 2, &opts).unwrap();
        let (mut idx, mut val) = (vec![0u32; n * 4], vec![0.0; n]);
        g.argmax_batch(&states, &mut idx, &mut val).unwrap();
        let mut scratch = Default::default();
        for p in 0..n {
            let mut one = [0u32; 4];
            let v = g
                .argmax_with(&states[2 * p..2 * p + 2], &mut scratch, &mut one)
                .unwrap();
            assert_eq!(one, idx[4 * p..4 * p + 4], "beam {beam} state {p}");
            assert_eq!(v.to_bits(), val[p].to_bits(), "beam {beam} state {p}");
        }
    }
}

/// `argmax_batch` keeps its buffers per thread between calls; alternating one-state calls
/// of two TTs of the same shape on the same state (where a kept prefix row of the other
/// TT would be reused if the cache were not reset) give each TT its own result.
#[test]
fn per_thread_buffers_do_not_leak_between_two_tts() {
    let mut rng = Rng::new(33);
    let sizes = [9, 7, 20, 2, 20];
    let grids: Vec<Grid> = sizes
        .iter()
        .map(|&n| {
            if n == 2 {
                Grid::discrete(vec![0.0, 1.0]).unwrap()
            } else {
                Grid::uniform(-1.0, 1.0, n).unwrap()
            }
        })
        .collect();
    let opts = TtgoOptions {
        beam: 4,
        ..Default::default()
    };
    let ttgos: Vec<Ttgo> = (0..2)
        .map(|_| {
            let tt = random_tt(&sizes, &[3, 6, 6, 4], &mut rng);
            let f = TtFunction::new(tt, grids.clone(), vec![Interp::Linear; 5]).unwrap();
            Ttgo::new(&f, 2, &opts).unwrap()
        })
        .collect();
    for _ in 0..20 {
        let state = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        for g in ttgos.iter().chain(ttgos.iter().rev()) {
            let (mut idx, mut val) = ([0u32; 3], [0.0]);
            g.argmax_batch(&state, &mut idx, &mut val).unwrap();
            let mut fresh = Default::default();
            let mut want = [0u32; 3];
            let v = g.argmax_with(&state, &mut fresh, &mut want).unwrap();
            assert_eq!(idx, want);
            assert_eq!(val[0].to_bits(), v.to_bits());
        }
    }
}

/// Rosenbrock's function on `[-2.048, 2.048]^d`, `n` nodes per variable, built by the
/// cross (exact: rank 4).
fn rosenbrock_tt(d: usize, n: usize) -> TensorTrain {
    let x = move |i: u32| -2.048 + 4.096 * i as f64 / (n - 1) as f64;
    let f = move |idx: &[u32], out: &mut [f64]| {
        for (o, p) in out.iter_mut().zip(idx.chunks_exact(d)) {
            *o = p
                .windows(2)
                .map(|w| 100.0 * (x(w[1]) - x(w[0]).powi(2)).powi(2) + (1.0 - x(w[0])).powi(2))
                .sum();
        }
        Ok(())
    };
    let opts = tt::cross::CrossOptions {
        tol: 1e-12,
        ..Default::default()
    };
    tt::cross::cross(&vec![n; d], f, &opts).unwrap().tt
}

/// The minimum of rosenbrock lies at the end of a narrow curved valley where no single
/// coordinate move helps; the anchored recursion is exact on such chain sums, so
/// `minimize` finds the brute-force minimum, which the beam with coordinate refinement
/// alone misses.
#[test]
fn minimize_finds_rosenbrocks_minimum_at_the_end_of_its_valley() {
    let mut missed = 0;
    for (d, n) in [(5, 24), (6, 14), (4, 40)] {
        let tt = rosenbrock_tt(d, n);
        let (_, min) = dense_max_min(&tt);
        let got = minimize(&tt, &TtgoOptions::default()).unwrap();
        assert!(close(got.value, min), "d {d} n {n}: {} vs {min}", got.value);
        assert!(consistent(&tt, &got.index, got.value));
        let plain = TtgoOptions {
            anchored_width: 0,
            ..TtgoOptions::default()
        };
        let p = minimize(&tt, &plain).unwrap();
        assert!(p.value >= got.value - 1e-9);
        missed += usize::from(!close(p.value, min));
    }
    assert!(
        missed > 0,
        "the beam alone found every minimum: the test shows nothing"
    );
}
