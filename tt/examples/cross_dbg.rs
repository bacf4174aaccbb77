use tt::cross::{cross, CrossOptions};
use tt::rng::Rng;
use tt::{Core, TensorTrain};
fn random_tt(sizes: &[usize], ranks: &[usize], seed: u64) -> TensorTrain {
    let mut rng = Rng::new(seed);
    let mut r = vec![1];
    r.extend_from_slice(ranks);
    r.push(1);
    let cores = (0..sizes.len()).map(|k| Core::from_fn(r[k], sizes[k], r[k + 1], |_, _, _| rng.normal())).collect();
    TensorTrain::new(cores).unwrap()
}
fn main() {
    let sizes: Vec<usize> = std::env::args().nth(1).unwrap().split(',').map(|x| x.parse().unwrap()).collect();
    let ranks: Vec<usize> = std::env::args().nth(2).unwrap().split(',').map(|x| x.parse().unwrap()).collect();
    let base = random_tt(&sizes, &ranks, 21);
    let noise = random_tt(&sizes, &ranks, 22);
    let mut pert = base.clone();
    for (c, z) in pert.cores_mut().iter_mut().zip(noise.cores()) { for (x, y) in c.data.iter_mut().zip(&z.data) { *x += 1e-2 * y; } }
    let opts = CrossOptions { holdout: 300, ..Default::default() };
    let cold = cross(&sizes, |i: &[u32], o: &mut [f64]| base.eval_batch(i, o), &opts).unwrap();
    println!("cold base {} {:?} {} {:?} {:?}", cold.evals, cold.termination, cold.sweeps, cold.tt.ranks(), cold.holdout_error);
    let g = |idx: &[u32], out: &mut [f64]| {
        pert.eval_batch(idx, out)
    };
    let c2 = cross(&sizes, g, &opts).unwrap();
    println!("cold pert {} {:?} {} {:?} {:?}", c2.evals, c2.termination, c2.sweeps, c2.tt.ranks(), c2.holdout_error);
    let w = cross(&sizes, g, &CrossOptions { initial_pivots: Some(cold.pivots.clone()), ..opts.clone() }).unwrap();
    println!("warm pert {} {:?} {} {:?} {:?}", w.evals, w.termination, w.sweeps, w.tt.ranks(), w.holdout_error);
}
