//! The greedy policy pi(s) = argmax_a A(s, a), retrieved by batched TTGO on the advantage
//! TT conditioned on the state (paper A.7, A.11, A.12), optionally kept in the state box
//! by the [`BoxGuard`].

use rayon::prelude::*;
use tt::ttgo::{Ttgo, TtgoOptions};
use tt::{Grid, TtFunction};

use crate::guard::BoxGuard;
use crate::lookahead::Lookahead;
use crate::system::System;

/// How a policy is read off the advantage.
#[derive(Clone, Copy, Debug)]
pub struct PolicyOptions {
    /// TTGO beam width K.
    pub beam: usize,
    /// Shrink actions that would leave the state box (see [`crate::guard`]).
    pub box_guard: bool,
    /// TTGO coordinate-refinement passes after the beam.
    pub refine_passes: usize,
    /// Round the advantage to this relative Frobenius accuracy before TTGO
    /// (`tt::round::round`, no rank cap); 0 = use it as it is.
    pub round_tol: f64,
    /// The refinement's window half-width along continuous action variables
    /// ([`tt::ttgo::TtgoOptions::refine_window`]); 0 = every node.
    pub refine_window: usize,
}

/// Options are cache keys (the worker's policy cache): equal when every field has the
/// same bits.
impl PartialEq for PolicyOptions {
    fn eq(&self, o: &Self) -> bool {
        self.key() == o.key()
    }
}

impl Eq for PolicyOptions {}

impl std::hash::Hash for PolicyOptions {
    fn hash<H: std::hash::Hasher>(&self, h: &mut H) {
        self.key().hash(h)
    }
}

impl PolicyOptions {
    fn key(&self) -> (usize, bool, usize, u64, usize) {
        (
            self.beam,
            self.box_guard,
            self.refine_passes,
            self.round_tol.to_bits(),
            self.refine_window,
        )
    }
}

/// States per parallel TTGO chunk.
const CHUNK: usize = 64;

/// A policy read off an advantage function over (state, action) variables.
pub struct GreedyPolicy {
    ttgo: Ttgo,
    action_grids: Vec<Grid>,
    state_dim: usize,
    guard: Option<BoxGuard>,
    lookahead: Option<Lookahead>,
}

impl GreedyPolicy {
    /// Prepares TTGO on `advantage`, a TT over the state then the action variables of
    /// `sys`, rounded first when `opts.round_tol > 0`. Cost: that of [`Ttgo::new`] (plus
    /// O(d n r^3) for the rounding).
    pub fn new(advantage: &TtFunction, sys: &dyn System, opts: &PolicyOptions) -> tt::Result<Self> {
        let state_dim = sys.state_dim();
        if advantage.dim() != state_dim + sys.action_dim() {
            return Err(tt::TtError::Shape(format!(
                "an advantage over {} variables for a system with {} state and {} action variables",
                advantage.dim(),
                state_dim,
                sys.action_dim()
            )));
        }
        let ttgo_opts = TtgoOptions {
            beam: opts.beam,
            refine_passes: opts.refine_passes,
            refine_window: opts.refine_window,
            ..TtgoOptions::default()
        };
        // `contains` is false for NaN and infinities as well.
        if !(0.0..1.0).contains(&opts.round_tol) {
            return Err(tt::TtError::InvalidArgument(format!(
                "advantage rounding tolerance {} must be in [0, 1)",
                opts.round_tol
            )));
        }
        let rounded;
        let advantage = if opts.round_tol > 0.0 {
            let tt = tt::round::round(&advantage.tt, opts.round_tol, usize::MAX)?;
            rounded = TtFunction::new(tt, advantage.grids.clone(), advantage.interp.clone())?;
            &rounded
        } else {
            advantage
        };
        let ttgo = Ttgo::new(advantage, state_dim, &ttgo_opts)?;
        Ok(GreedyPolicy {
            ttgo,
            action_grids: advantage.grids[state_dim..].to_vec(),
            state_dim,
            guard: opts.box_guard.then(|| BoxGuard::new(sys)),
            lookahead: None,
        })
    }

    /// This policy with `passes` of lookahead polish on `value` after TTGO, each trial
    /// action held for `hold` steps (before the box guard; see [`crate::lookahead`]);
    /// 0 passes: unchanged. O(sum n_i).
    pub fn with_lookahead(mut self, value: &TtFunction, passes: usize, hold: usize) -> Self {
        self.lookahead =
            (passes > 0).then(|| Lookahead::new(value.clone(), &self.action_grids, passes).with_hold(hold));
        self
    }

    /// This policy's lookahead also trying every row of `table` (`n x da`) before its
    /// coordinate search ([`Lookahead::with_starts`]); no effect without a lookahead or
    /// with an empty table. O(1).
    pub fn with_lookahead_starts(mut self, table: Vec<f64>) -> Self {
        if !table.is_empty() {
            self.lookahead = self.lookahead.take().map(|l| l.with_starts(table));
        }
        self
    }

    /// Number of action variables.
    pub fn action_dim(&self) -> usize {
        self.action_grids.len()
    }

    /// Actions of `sys` (the system the policy was built for) for a batch of states
    /// (row-major), in parallel chunks; the result does not depend on the chunking. A
    /// batch of one chunk or less runs on the calling thread, never queued behind other
    /// work in the rayon pool (a policy server answers one-state queries that way while
    /// a large query keeps the pool busy).
    pub fn act(&self, sys: &dyn System, states: &[f64], actions: &mut [f64]) -> tt::Result<()> {
        let (ds, da) = (self.state_dim, self.action_dim());
        let n = states.len() / ds;
        assert_eq!(
            actions.len(),
            n * da,
            "actions buffer does not match the number of states"
        );
        if n <= CHUNK {
            return self.act_chunk(sys, states, actions);
        }
        actions
            .par_chunks_mut(CHUNK * da)
            .enumerate()
            .try_for_each(|(c, out)| {
                let m = out.len() / da;
                self.act_chunk(sys, &states[c * CHUNK * ds..(c * CHUNK + m) * ds], out)
            })
    }

    /// [`GreedyPolicy::act`] on at most [`CHUNK`] states, on this thread.
    fn act_chunk(&self, sys: &dyn System, s: &[f64], out: &mut [f64]) -> tt::Result<()> {
        let da = self.action_dim();
        let m = out.len() / da.max(1);
        let mut idx = vec![0u32; m * da];
        let mut val = vec![0.0; m];
        self.ttgo.argmax_batch(s, &mut idx, &mut val)?;
        for p in 0..m {
            for k in 0..da {
                out[p * da + k] = self.action_grids[k].node(idx[p * da + k] as usize);
            }
        }
        if let Some(l) = &self.lookahead {
            l.polish_serial(sys, s, out);
        }
        if let Some(g) = &self.guard {
            g.apply(sys, s, out);
        }
        Ok(())
    }
}
