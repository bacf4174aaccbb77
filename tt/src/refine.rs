//! Refinement (paper A.5): the same function on finer (or coarser) grids, by evaluating
//! each interpolated core at the new nodes. No new function evaluations are needed: TTPI
//! learns on a coarse grid and runs TTGO on a refined one.
//!
//! The new slice at node `x` is `P^k(x) = sum_s w_s G_k[:, i_s, :]` with the stencil of `x`
//! on the old grid (the interpolation of [`TtFunction::eval`]). Ranks are unchanged, so the
//! refined function equals the old one at every new node; between new nodes it is
//! re-interpolated, exactly so for linear interpolation of functions linear in each
//! variable.

use crate::error::{ensure_shape, Result};
use crate::function::TtFunction;
use crate::grid::Grid;
use crate::tensor_train::{Core, TensorTrain};

/// `f` moved onto grids of `new_sizes[k]` nodes: continuous variables get the same kind of
/// grid over the same domain ([`Grid::with_len`]); discrete variables must keep their
/// size. Interpolation kinds are kept. Cost O(sum_k n'_k r^2 s), s <= 4 the stencil size.
/// Errors on a length mismatch, a changed discrete size or a continuous size below 2.
pub fn refine(f: &TtFunction, new_sizes: &[usize]) -> Result<TtFunction> {
    let d = f.dim();
    ensure_shape!(
        new_sizes.len() == d,
        "{} new sizes for a function of {d} variables",
        new_sizes.len()
    );
    let mut grids: Vec<Grid> = Vec::with_capacity(d);
    let mut cores: Vec<Core> = Vec::with_capacity(d);
    for (k, (c, &n)) in f.tt.cores().iter().zip(new_sizes).enumerate() {
        let g = &f.grids[k];
        if g.is_discrete() {
            ensure_shape!(
                n == g.len(),
                "variable {k} is discrete with {} values; it cannot be refined to {n}",
                g.len()
            );
            grids.push(g.clone());
            cores.push(c.clone());
            continue;
        }
        let ng = g.with_len(n)?;
        let mut out = Core::zeros(c.r0, n, c.r1);
        for j in 0..n {
            for (i, w) in g.stencil(ng.node(j), f.interp[k]).pairs() {
                if w == 0.0 {
                    continue;
                }
                // Slice j of the new core += w * slice i of the old one; slices are r0 x r1
                // blocks with stride r0 * n, so walk them column by column.
                for b in 0..c.r1 {
                    let src = &c.data[c.r0 * (i + c.n * b)..c.r0 * (i + c.n * b + 1)];
                    let dst = &mut out.data[c.r0 * (j + n * b)..c.r0 * (j + n * b + 1)];
                    dst.iter_mut().zip(src).for_each(|(o, s)| *o += w * s);
                }
            }
        }
        grids.push(ng);
        cores.push(out);
    }
    TtFunction::new(TensorTrain::new(cores)?, grids, f.interp.clone())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grid::Interp;
    use crate::tensor_train::tests::random_tt;

    /// `prod_k (a_k x_k + b_k)`: a rank-1 TT, linear in each variable.
    fn multilinear(grids: &[Grid], coef: &[(f64, f64)]) -> TtFunction {
        let cores = grids
            .iter()
            .zip(coef)
            .map(|(g, &(a, b))| Core::from_fn(1, g.len(), 1, |_, i, _| a * g.node(i) + b))
            .collect();
        TtFunction::with_interp(TensorTrain::new(cores).unwrap(), grids.to_vec(), Interp::Linear).unwrap()
    }

    #[test]
    fn linear_interpolation_of_a_multilinear_function_survives_refinement() {
        let grids = vec![
            Grid::uniform(-1.0, 1.0, 3).unwrap(),
            Grid::discrete(vec![0.0, 2.0]).unwrap(),
            Grid::uniform(0.0, 3.0, 4).unwrap(),
        ];
        let coef = [(2.0, 0.5), (1.0, 1.0), (-0.5, 2.0)];
        let f = multilinear(&grids, &coef);
        let truth = |x: &[f64]| x.iter().zip(&coef).map(|(x, (a, b))| a * x + b).product::<f64>();
        let r = refine(&f, &[17, 2, 10]).unwrap();
        assert_eq!(r.tt.sizes(), vec![17, 2, 10]);
        assert_eq!(r.grids[0], Grid::uniform(-1.0, 1.0, 17).unwrap());
        for p in 0..200 {
            let x = [
                -1.0 + 2.0 * (p as f64 / 199.0),
                2.0 * (p % 2) as f64,
                3.0 * ((p * 37 % 200) as f64 / 199.0),
            ];
            assert!((r.eval(&x).unwrap() - truth(&x)).abs() < 1e-12);
            assert!((r.eval(&x).unwrap() - f.eval(&x).unwrap()).abs() < 1e-12);
        }
    }

    #[test]
    fn coincident_nodes_keep_their_values() {
        let tt = random_tt(&[5, 4, 3], &[3, 2], 31);
        let grids = vec![
            Grid::uniform(0.0, 1.0, 5).unwrap(),
            Grid::periodic(-1.0, 1.0, 4).unwrap(),
            Grid::discrete(vec![1.0, 2.0, 3.0]).unwrap(),
        ];
        for interp in [Interp::Linear, Interp::Cubic] {
            let f = TtFunction::with_interp(tt.clone(), grids.clone(), interp).unwrap();
            // 5 -> 9 uniform nodes: new node 2j is old node j; 4 -> 12 periodic: 3j is j.
            let r = refine(&f, &[9, 12, 3]).unwrap();
            for i in 0..5 {
                for j in 0..4 {
                    for k in 0..3 {
                        let old = tt.eval(&[i, j, k]).unwrap();
                        let new = r.tt.eval(&[2 * i, 3 * j, k]).unwrap();
                        assert!((old - new).abs() < 1e-12, "{interp:?} {i} {j} {k}");
                    }
                }
            }
            // Every new node carries the old function's interpolated value there.
            for i in 0..9 {
                for j in 0..12 {
                    let x = r.point_of(&[i, j, 1]);
                    assert!((r.tt.eval(&[i, j, 1]).unwrap() - f.eval(&x).unwrap()).abs() < 1e-12);
                }
            }
        }
        let f = TtFunction::with_interp(tt, grids, Interp::Linear).unwrap();
        assert!(refine(&f, &[9, 12]).is_err());
        assert!(refine(&f, &[9, 12, 4]).is_err());
        assert!(refine(&f, &[1, 12, 3]).is_err());
    }
}
