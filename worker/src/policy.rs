//! The greedy policy pi(s) = argmax_a A(s, a), retrieved by batched TTGO on the advantage
//! TT conditioned on the state (paper A.7, A.11, A.12).

use rayon::prelude::*;
use tt::ttgo::{Ttgo, TtgoOptions};
use tt::{Grid, TtFunction};

/// States per parallel TTGO chunk.
const CHUNK: usize = 64;

/// A policy read off an advantage function over (state, action) variables.
pub struct GreedyPolicy {
    ttgo: Ttgo,
    action_grids: Vec<Grid>,
    state_dim: usize,
}

impl GreedyPolicy {
    /// Prepares TTGO on `advantage`, whose first `state_dim` variables are the state.
    pub fn new(advantage: &TtFunction, state_dim: usize, beam: usize) -> tt::Result<Self> {
        let opts = TtgoOptions {
            beam,
            ..TtgoOptions::default()
        };
        let ttgo = Ttgo::new(advantage, state_dim, &opts)?;
        Ok(GreedyPolicy {
            ttgo,
            action_grids: advantage.grids[state_dim..].to_vec(),
            state_dim,
        })
    }

    /// Number of action variables.
    pub fn action_dim(&self) -> usize {
        self.action_grids.len()
    }

    /// Actions for a batch of states (row-major), in parallel chunks; the result does not
    /// depend on the chunking.
    pub fn act(&self, states: &[f64], actions: &mut [f64]) -> tt::Result<()> {
        let (ds, da) = (self.state_dim, self.action_dim());
        let n = states.len() / ds;
        assert_eq!(
            actions.len(),
            n * da,
            "actions buffer does not match the number of states"
        );
        actions
            .par_chunks_mut(CHUNK * da)
            .enumerate()
            .try_for_each(|(c, out)| {
                let m = out.len() / da;
                let s = &states[c * CHUNK * ds..(c * CHUNK + m) * ds];
                let mut idx = vec![0u32; m * da];
                let mut val = vec![0.0; m];
                self.ttgo.argmax_batch(s, &mut idx, &mut val)?;
                for p in 0..m {
                    for k in 0..da {
                        out[p * da + k] = self.action_grids[k].node(idx[p * da + k] as usize);
                    }
                }
                Ok(())
            })
    }
}
