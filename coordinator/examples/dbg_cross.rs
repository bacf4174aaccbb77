use tt::cross::{cross, CrossOptions};
use tt::{Grid, TensorTrain, TtFunction};
use worker::kernels;
fn main() {
    let sys = worker::systems::build_system("catch-point", &Default::default()).unwrap();
    let mut grids = sys.state_grids();
    let ds = grids.len();
    let sg = grids.clone();
    grids.extend(sys.action_grids());
    let d = grids.len();
    let sizes: Vec<usize> = grids.iter().map(Grid::len).collect();
    let v = TtFunction::with_interp(
        TensorTrain::constant(&sg.iter().map(Grid::len).collect::<Vec<_>>(), 0.0).unwrap(),
        sg,
        tt::Interp::Cubic,
    )
    .unwrap();
    for tol in [1e-2, 1e-3, 1e-4] {
        let f = |idx: &[u32], out: &mut [f64]| -> tt::Result<()> {
            let mut s = vec![];
            let mut a = vec![];
            for p in idx.chunks_exact(d) {
                for k in 0..d {
                    let x = grids[k].node(p[k] as usize);
                    if k < ds {
                        s.push(x)
                    } else {
                        a.push(x)
                    }
                }
            }
            kernels::advantage(sys.as_ref(), &v, &s, &a, out);
            Ok(())
        };
        let opts = CrossOptions {
            tol,
            max_rank: 100,
            holdout: 500,
            max_sweeps: 8,
            seed: 1_000_003,
            ..Default::default()
        };
        let r = cross(&sizes, f, &opts).unwrap();
        println!(
            "tol {tol}: ranks {:?} evals {} term {:?} sweeps {} piv {:.2e} hold {:?}",
            r.tt.ranks(),
            r.evals,
            r.termination,
            r.sweeps,
            r.pivot_error,
            r.holdout_error
        );
    }
}
